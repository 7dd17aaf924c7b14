use candle_core::{Device, Tensor};
use tokens::{Normalisation, Sample, TokenConfig, TokenDesign, WINDOW};

use super::*;

const J: usize = 4;

/// The largest absolute difference of two tensors of the same shape.
fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

use tokens::synthetic::OwnedWindow as Owned;

fn owned(n: usize) -> Vec<Owned> {
    tokens::synthetic::smooth_windows(n, J)
}

fn samples(owned: &[Owned]) -> Vec<Sample<'_>> {
    tokens::synthetic::samples(owned)
}

fn checkpoint_config(tokens: TokenConfig, samples: &[Sample]) -> CheckpointConfig {
    CheckpointConfig {
        model: Config::tiny(tokens, J),
        normalisation: Normalisation::from_samples(samples).unwrap(),
        joint_names: (0..J).map(|j| format!("joint{j}")).collect(),
        joint_depths: vec![0, 1, 2, 1],
        dataset: "synthetic".into(),
        seed: 0,
        morphology_range: None,
        data_protocol: None,
    }
}

/// A frozen model of `config`, seed 0, its output layer zero (`zero_head`) or random.
fn model_of(config: CheckpointConfig, zero_head: bool) -> Model {
    Model::initialised(config, 0, zero_head, &Device::Cpu).unwrap()
}

/// The initial model of seed `seed` for `tokens` (a random output layer, so that untrained
/// predictions depend on every input).
fn initial_model(tokens: TokenConfig, samples: &[Sample], seed: u64) -> Model {
    Model::initialised(
        checkpoint_config(tokens, samples),
        seed,
        false,
        &Device::Cpu,
    )
    .unwrap()
}

/// The cubic Hermite curve (end velocities from frames 8 to 9 and 30 to 31) blended with the
/// straight line by `share`, on raw values: what a base should produce, written independently.
fn expected_base(values: &[f32], width: usize, i: usize, frame: usize, share: f32) -> f32 {
    let span = 21.0f32;
    let t = (frame - 9) as f32 / span;
    let (p0, p1) = (values[9 * width + i], values[30 * width + i]);
    let m0 = (p0 - values[8 * width + i]) * span;
    let m1 = (values[31 * width + i] - p1) * span;
    let cubic = (2.0 * t.powi(3) - 3.0 * t * t + 1.0) * p0
        + (t.powi(3) - 2.0 * t * t + t) * m0
        + (-2.0 * t.powi(3) + 3.0 * t * t) * p1
        + (t.powi(3) - t * t) * m1;
    let linear = p0 + (p1 - p0) * t;
    linear + share * (cubic - linear)
}

#[test]
fn a_zero_head_starts_exactly_at_its_base_curve() {
    let data = owned(3);
    let samples = samples(&data);
    let tokens = TokenConfig {
        design: TokenDesign::Bone,
        radius: true,
    };
    let bases = [
        (Base::linear(), 0.0, 0.0),
        (Base::cubic_default(), 0.5, 1.0),
        (
            Base::Hermite {
                angle_share: 1.0,
                root_share: 1.0,
            },
            1.0,
            1.0,
        ),
    ];
    let mut curves = Vec::new();
    for (base, angle_share, root_share) in bases {
        let mut config = checkpoint_config(tokens, &samples);
        config.model.base = base;
        let model = model_of(config, true);
        let predictions = model.predict(&samples).unwrap();
        for (p, s) in predictions.iter().zip(&samples) {
            for frame in tokens::FIRST_MASKED..tokens::END_MASKED {
                for i in 0..J * 3 {
                    let want = expected_base(s.euler, J * 3, i, frame, angle_share);
                    let got = p.euler[frame * J * 3 + i];
                    assert!(
                        (got - want).abs() < 1e-4,
                        "{base:?} frame {frame} angle {i}: {got} vs {want}"
                    );
                }
                for i in 0..3 {
                    let want = expected_base(s.root, 3, i, frame, root_share);
                    let got = p.root[frame * 3 + i];
                    assert!(
                        (got - want).abs() < 1e-4,
                        "{base:?} frame {frame} root {i}: {got} vs {want}"
                    );
                }
            }
        }
        curves.push(predictions[0].euler.clone());
    }
    // The three bases are different curves on this motion.
    assert_ne!(curves[0], curves[1]);
    assert_ne!(curves[1], curves[2]);
}

#[test]
fn the_frozen_forward_computes_the_kernels_values_bit_for_bit() {
    // The paper's widths (several panels per product, a feed-forward deeper than one sum block),
    // random weights; one sequence (the frozen stack, threads sharing each phase) and three (one
    // shard per thread, each stack serial), against the layers run one kernel at a time.
    let data = owned(3);
    let samples = samples(&data);
    let bases = [Base::None, Base::cubic_default()];
    let frozen_packed = kernels::kernel_path() != kernels::KernelPath::General;
    for (tokens, base) in TokenConfig::all()
        .into_iter()
        .flat_map(|t| bases.iter().map(move |b| (t, *b)))
    {
        let mut config = checkpoint_config(tokens, &samples);
        config.model = Config::paper(tokens, J);
        config.model.base = base;
        let model = model_of(config, false);
        let batch = tokens::make_batch(tokens, &model.config.normalisation, &samples).unwrap();
        let tensors = BatchTensors::new(&batch, &Device::Cpu).unwrap();
        for n in [1, 3] {
            let part = tensors.narrow(0, n).unwrap();
            let values =
                |t: candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let stacked = values(model.forward(&part).unwrap());
            let kernels = values(
                kernels::ops::on_worker(|| {
                    model
                        .encoder()
                        .forward_whole_with(&part, Mode::Predict, false)
                })
                .unwrap(),
            );
            let single = values(model.encoder().forward_whole(&part, Mode::Predict).unwrap());
            assert_eq!(stacked.len(), n * WINDOW * (3 * J + 3), "{tokens:?}");
            assert!(stacked.iter().all(|v| v.is_finite()), "{tokens:?}");
            // The frozen pass itself, not a fallback, must take these shapes, in each version
            // of the kernel this CPU runs (the narrower with the wider capped; the versions give
            // the same values, so a test running meanwhile sees no difference).
            for path in [kernels::KernelPath::Avx512, kernels::KernelPath::Avx2] {
                // A model frozen with the kernel capped off (`INBETWEEN_KERNEL=general`) has no
                // packed weights and no frozen pass.
                if path > kernels::detected_kernel_path() || !frozen_packed {
                    continue;
                }
                kernels::cap_kernel_path(path);
                let frozen = kernels::ops::on_worker(|| model.encoder().forward_frozen(&part));
                kernels::cap_kernel_path(kernels::KernelPath::Avx512);
                let frozen = frozen.unwrap().unwrap_or_else(|| {
                    panic!("{tokens:?}: no frozen pass for {n} sequences on {path:?}")
                });
                assert_eq!(
                    values(frozen),
                    kernels,
                    "{tokens:?}, {base:?}, {n}, {path:?}"
                );
            }
            assert_eq!(stacked, kernels, "{tokens:?}, {base:?}, {n} sequences");
            assert_eq!(
                single, kernels,
                "{tokens:?}, {base:?}, {n} sequences, unsharded"
            );
        }
    }
}

#[test]
fn a_frozen_model_refuses_another_designs_tokens() {
    // The frozen path must fall back or fail with an error, never panic, on tokens made for
    // another design (other morphology tokens, other widths).
    let data = owned(2);
    let samples = samples(&data);
    for model_tokens in TokenConfig::all() {
        let mut config = checkpoint_config(model_tokens, &samples);
        config.model = Config::paper(model_tokens, J);
        let model = model_of(config, false);
        for batch_tokens in TokenConfig::all() {
            let batch =
                tokens::make_batch(batch_tokens, &model.config.normalisation, &samples).unwrap();
            let tensors = BatchTensors::new(&batch, &Device::Cpu).unwrap();
            let same_shapes = batch_tokens.design == model_tokens.design
                && batch_tokens.radius == model_tokens.radius;
            for n in [1, 2] {
                let out = model.forward(&tensors.narrow(0, n).unwrap());
                assert_eq!(
                    out.is_ok(),
                    same_shapes,
                    "model {model_tokens:?}, batch {batch_tokens:?}: {:?}",
                    out.err()
                );
            }
        }
    }
}

#[test]
fn every_design_predicts_every_frame() {
    let data = owned(3);
    let samples = samples(&data);
    for tokens in TokenConfig::all() {
        let model = initial_model(tokens, &samples, 0);
        let batch = tokens::make_batch(tokens, &model.config.normalisation, &samples).unwrap();
        let out = model
            .forward(&BatchTensors::new(&batch, &Device::Cpu).unwrap())
            .unwrap();
        assert_eq!(out.dims(), &[3, WINDOW, 3 * J + 3], "{tokens:?}");
        let predictions = model.predict(&samples).unwrap();
        assert_eq!(predictions.len(), 3);
        // Observed frames are the input's, exactly.
        assert_eq!(&predictions[1].euler[..J * 3], &samples[1].euler[..J * 3]);
        assert_ne!(
            &predictions[1].euler[15 * J * 3..16 * J * 3],
            &samples[1].euler[15 * J * 3..16 * J * 3]
        );
    }
}

#[test]
fn inference_in_shards_equals_the_whole_batch_at_once() {
    let data = owned(5);
    let samples = samples(&data);
    for tokens in TokenConfig::all() {
        let model = initial_model(tokens, &samples, 1);
        let batch = tokens::make_batch(tokens, &model.config.normalisation, &samples).unwrap();
        let tensors = BatchTensors::new(&batch, &Device::Cpu).unwrap();
        let whole = kernels::ops::serially(|| model.forward(&tensors)).unwrap();
        let sharded = model
            .encoder()
            .predict_in_shards(&tensors, &[(0, 2), (2, 1), (3, 2)])
            .unwrap();
        assert_eq!(sharded.dims(), whole.dims());
        let diff = max_diff(&sharded, &whole);
        assert!(diff < 1e-5, "{tokens:?}: shards differ by {diff}");
        // The second shard is really the third sequence: not a copy of another one.
        let third = whole
            .get(2)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let second = whole
            .get(1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_ne!(third, second);
    }
}

#[test]
fn inference_of_the_masked_frames_alone_in_the_last_layer_equals_the_full_pass() {
    let data = owned(3);
    let samples = samples(&data);
    let (first, n_masked) = (
        tokens::FIRST_MASKED,
        tokens::END_MASKED - tokens::FIRST_MASKED,
    );
    for tokens in TokenConfig::all() {
        // Two layers (the first runs every token, the last only the masked frames), no dropout.
        let mut config = checkpoint_config(tokens, &samples);
        config.model.n_layers = 2;
        let model = model_of(config, false);
        let batch = tokens::make_batch(tokens, &model.config.normalisation, &samples).unwrap();
        let tensors = BatchTensors::new(&batch, &Device::Cpu).unwrap();
        let predicted = kernels::ops::serially(|| model.forward(&tensors)).unwrap();
        // A training pass without dropout computes every token of every layer.
        let mut rng = kernels::Rng::new(0);
        let full = model
            .encoder()
            .forward_whole(&tensors, Mode::Train(&mut rng))
            .unwrap();
        assert_eq!(predicted.dims(), full.dims());
        let masked = |t: &candle_core::Tensor| t.narrow(1, first, n_masked).unwrap();
        let diff = max_diff(&masked(&predicted), &masked(&full));
        assert!(diff < 1e-5, "{tokens:?}: differs by {diff}");
        // The observed frames are the input's values; the training pass's head output there is
        // something else (it is never read).
        let n_out = model.config.model.n_outputs();
        let input = tensors.frames.narrow(2, 0, n_out).unwrap();
        for (start, len) in [
            (0, first),
            (first + n_masked, tokens::WINDOW - first - n_masked),
        ] {
            let observed = |t: &candle_core::Tensor| t.narrow(1, start, len).unwrap();
            assert_eq!(max_diff(&observed(&predicted), &observed(&input)), 0.0);
            assert!(max_diff(&observed(&full), &observed(&input)) > 1e-3);
        }
    }
}

#[test]
fn masked_inputs_do_not_change_the_output() {
    let data = owned(2);
    let mut changed = owned(2);
    for o in &mut changed {
        for f in tokens::FIRST_MASKED..tokens::END_MASKED {
            for v in &mut o.euler[f * J * 3..(f + 1) * J * 3] {
                *v = 9.0;
            }
            o.root[f * 3 + 1] = -4.0;
        }
    }
    let a = samples(&data);
    let b = samples(&changed);
    for tokens in TokenConfig::all() {
        let model = initial_model(tokens, &a, 3);
        assert_eq!(
            model.predict(&a).unwrap(),
            model.predict(&b).unwrap(),
            "{tokens:?}"
        );
    }
}

#[test]
fn radius_changes_the_output_only_with_radius() {
    let data = owned(1);
    let mut fat = owned(1);
    for r in &mut fat[0].radii {
        *r += 0.05;
    }
    let a = samples(&data);
    let b = samples(&fat);
    let stats_samples = samples(&data);
    let all = owned(4);
    let all_samples = samples(&all);
    let _ = stats_samples;
    for design in TokenDesign::ALL {
        let with = initial_model(
            TokenConfig {
                design,
                radius: true,
            },
            &all_samples,
            1,
        );
        let without = initial_model(
            TokenConfig {
                design,
                radius: false,
            },
            &all_samples,
            1,
        );
        assert_ne!(
            with.predict(&a).unwrap(),
            with.predict(&b).unwrap(),
            "{design}"
        );
        assert_eq!(
            without.predict(&a).unwrap(),
            without.predict(&b).unwrap(),
            "{design}"
        );
    }
}

#[test]
fn mismatches_are_clear_errors() {
    let data = owned(2);
    let samples = samples(&data);
    let tokens = TokenConfig {
        design: TokenDesign::Bone,
        radius: false,
    };
    let config = checkpoint_config(tokens, &samples);
    let names: Vec<String> = (0..J).map(|j| format!("joint{j}")).collect();
    assert!(config.check_compatible(&names, Some(tokens)).is_ok());
    let err = config
        .check_compatible(&names[..3], None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("4 joints") && err.contains("3"), "{err}");
    let other = TokenConfig {
        design: TokenDesign::Bone,
        radius: true,
    };
    let err = config
        .check_compatible(&names, Some(other))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bone-noradius") && err.contains("bone-radius"),
        "{err}"
    );
    let dir = tempfile::tempdir().unwrap();
    let err = Model::load(dir.path(), &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("config.json"), "{err}");
}

#[test]
fn with_relative_input_a_constant_offset_moves_the_prediction_by_itself() {
    let data = owned(4);
    let stats = samples(&data);
    // Joint 2's second channel turned by 0.7 rad in every frame of every window.
    let channel = 2 * 3 + 1;
    let mut turned = owned(4);
    for o in &mut turned {
        for f in 0..WINDOW {
            o.euler[f * J * 3 + channel] += 0.7;
        }
    }
    let a = samples(&data);
    let b = samples(&turned);
    for tokens in TokenConfig::all() {
        for relative in [true, false] {
            let mut config = checkpoint_config(tokens, &stats);
            config.model.relative_input = relative;
            let model = model_of(config, false);
            let (pa, pb) = (model.predict(&a).unwrap(), model.predict(&b).unwrap());
            let mut worst = 0.0f32;
            for (x, y) in pa.iter().zip(&pb) {
                for f in tokens::FIRST_MASKED..tokens::END_MASKED {
                    for c in 0..J * 3 {
                        let offset = if c == channel { 0.7 } else { 0.0 };
                        let i = f * J * 3 + c;
                        worst = worst.max((y.euler[i] - x.euler[i] - offset).abs());
                    }
                }
            }
            if relative {
                assert!(worst < 1e-4, "{tokens:?}: off by {worst}");
            } else {
                assert!(
                    worst > 1e-3,
                    "{tokens:?}: without it the correction moves too"
                );
            }
        }
    }
}

#[test]
fn in_the_heading_frame_a_window_turned_about_the_vertical_is_predicted_turned() {
    let data = owned(4);
    let stats = samples(&data);
    let angle = 1.9f32;
    let about = glam::Quat::from_rotation_y(angle);
    let mut turned = owned(4);
    for o in &mut turned {
        for f in 0..WINDOW {
            o.euler[f * J * 3] += angle;
            let p = glam::Vec3::from_slice(&o.root[f * 3..f * 3 + 3]);
            o.root[f * 3..f * 3 + 3].copy_from_slice(&(about * p).to_array());
        }
    }
    let (a, b) = (samples(&data), samples(&turned));
    for framing in [tokens::Framing::Heading, tokens::Framing::World] {
        let mut config = checkpoint_config(
            TokenConfig {
                design: TokenDesign::One,
                radius: true,
            },
            &stats,
        );
        config.normalisation =
            Normalisation::from_samples_framed(&stats, tokens::RadiusInput::Absolute, framing)
                .unwrap();
        let model = model_of(config, false);
        let (pa, pb) = (model.predict(&a).unwrap(), model.predict(&b).unwrap());
        let mut worst = 0.0f32;
        for (x, y) in pa.iter().zip(&pb) {
            for f in tokens::FIRST_MASKED..tokens::END_MASKED {
                // The prediction of the turned window is the turned prediction.
                let yaw = y.euler[f * J * 3] - x.euler[f * J * 3] - angle;
                worst = worst.max(yaw.abs());
                for c in 1..J * 3 {
                    let i = f * J * 3 + c;
                    worst = worst.max((y.euler[i] - x.euler[i]).abs());
                }
                let p = glam::Vec3::from_slice(&x.root[f * 3..f * 3 + 3]);
                let q = glam::Vec3::from_slice(&y.root[f * 3..f * 3 + 3]);
                worst = worst.max((about * p - q).length());
            }
        }
        match framing {
            tokens::Framing::Heading => assert!(worst < 1e-4, "off by {worst}"),
            tokens::Framing::World => assert!(worst > 1e-3, "the world frame sees the turn"),
        }
    }
}

use candle_core::{Device, Tensor};
use tokens::{Normalisation, Sample, TokenConfig, TokenDesign, WINDOW};

use super::*;
use crate::checkpoint::write_tensors;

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

fn trainer(tokens: TokenConfig, samples: &[Sample], seed: u64) -> Trainer {
    // A random output layer, so that untrained predictions depend on every input.
    let train = TrainConfig {
        seed,
        batch_size: 4,
        zero_head: false,
        ..TrainConfig::default()
    };
    Trainer::new(checkpoint_config(tokens, samples), train, &Device::Cpu).unwrap()
}

/// A frozen model of `config`, seed 0, its output layer zero (`zero_head`) or random.
fn model_of(config: CheckpointConfig, zero_head: bool) -> Model {
    let train = TrainConfig {
        batch_size: 4,
        zero_head,
        ..TrainConfig::default()
    };
    Trainer::new(config, train, &Device::Cpu)
        .unwrap()
        .to_model()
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
            Base::Cubic {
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
        let model = trainer(tokens, &samples, 0).to_model().unwrap();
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
        let model = trainer(tokens, &samples, 1).to_model().unwrap();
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
        let train = TrainConfig {
            zero_head: false,
            ..TrainConfig::default()
        };
        let model = Trainer::new(config, train, &Device::Cpu)
            .unwrap()
            .to_model()
            .unwrap();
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
fn a_training_step_in_shards_equals_the_step_on_the_whole_batch() {
    let data = owned(5);
    let samples = samples(&data);
    let tokens = TokenConfig {
        design: TokenDesign::Bone,
        radius: true,
    };
    let make = || {
        let mut config = checkpoint_config(tokens, &samples);
        // Dropout on, so that the shards' masks are compared too.
        config.model.dropout = 0.3;
        let train = TrainConfig {
            seed: 4,
            batch_size: 5,
            ..TrainConfig::default()
        };
        Trainer::new(config, train, &Device::Cpu).unwrap()
    };
    let batch = tokens::make_batch(tokens, &make().config().normalisation, &samples).unwrap();
    let (mut whole, mut sharded) = (make(), make());
    for step in 0..3 {
        if step == 1 {
            // The gradient norms of step 2, summed over the shards, are the whole batch's.
            whole.measure_gradients();
            sharded.measure_gradients();
        }
        let a = whole.train_step_in_shards(&batch, &[(0, 5)]).unwrap();
        let b = sharded
            .train_step_in_shards(&batch, &[(0, 2), (2, 3)])
            .unwrap();
        assert!(
            (a - b).abs() < 1e-6 * a.abs().max(1.0),
            "step {step}: {a} vs {b}"
        );
        assert_eq!(whole.state().rng, sharded.state().rng);
    }
    let (na, nb) = (
        &whole.state().gradient_norms,
        &sharded.state().gradient_norms,
    );
    assert_eq!(na.len(), 1, "only the measured step is recorded");
    assert_eq!((na[0].step, nb[0].step), (2, 2));
    let names: Vec<&str> = na[0].layers.iter().map(|(l, _)| l.as_str()).collect();
    assert!(
        names.contains(&"layers.0") && names.contains(&"head") && names.contains(&"frame_in"),
        "{names:?}"
    );
    assert_eq!(
        names.len(),
        names
            .iter()
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        "one entry per layer: {names:?}"
    );
    for ((layer, a), (other, b)) in na[0].layers.iter().zip(&nb[0].layers) {
        assert_eq!(layer, other);
        assert!(a.is_finite() && *a > 0.0, "{layer}: {a}");
        assert!((a - b).abs() <= 1e-4 * a.max(1e-6), "{layer}: {a} vs {b}");
    }
    // The weights moved, and moved alike.
    let (pa, pb) = (
        whole.predict(&samples).unwrap(),
        sharded.predict(&samples).unwrap(),
    );
    let fresh = make().predict(&samples).unwrap();
    let frame = 15 * J * 3;
    assert_ne!(pa[0].euler[frame], fresh[0].euler[frame]);
    for (x, y) in pa.iter().zip(&pb) {
        for (u, v) in x.euler.iter().zip(&y.euler) {
            assert!((u - v).abs() < 1e-4, "{u} vs {v}");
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
        let model = trainer(tokens, &a, 3).to_model().unwrap();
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
        let with = trainer(
            TokenConfig {
                design,
                radius: true,
            },
            &all_samples,
            1,
        )
        .to_model()
        .unwrap();
        let without = trainer(
            TokenConfig {
                design,
                radius: false,
            },
            &all_samples,
            1,
        )
        .to_model()
        .unwrap();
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

fn losses(seed: u64, epochs: usize) -> Vec<f32> {
    let data = owned(8);
    let samples = samples(&data);
    let tokens = TokenConfig {
        design: TokenDesign::Bone,
        radius: true,
    };
    let mut config = checkpoint_config(tokens, &samples);
    config.model.dropout = 0.1;
    let train = TrainConfig {
        seed,
        batch_size: 4,
        ..TrainConfig::default()
    };
    let mut trainer = Trainer::new(config, train, &Device::Cpu).unwrap();
    (0..epochs)
        .map(|_| trainer.train_epoch(&samples, |_, _, _| {}).unwrap())
        .collect()
}

#[test]
fn same_seed_same_losses() {
    let first = losses(7, 3);
    assert_eq!(first, losses(7, 3));
    assert_ne!(first, losses(8, 3));
}

#[test]
fn a_tiny_model_overfits_a_tiny_dataset() {
    let data = owned(8);
    let samples = samples(&data);
    let tokens = TokenConfig {
        design: TokenDesign::One,
        radius: true,
    };
    let mut trainer = trainer(tokens, &samples, 0);
    let before = trainer.loss(&samples).unwrap();
    for _ in 0..150 {
        trainer.train_epoch(&samples, |_, _, _| {}).unwrap();
    }
    let after = trainer.loss(&samples).unwrap();
    assert!(after < before / 5.0, "loss {before} -> {after}");
}

#[test]
fn checkpoints_round_trip_and_resume_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let data = owned(8);
    let samples = samples(&data);
    let tokens = TokenConfig {
        design: TokenDesign::TimeBone,
        radius: true,
    };
    let mut config = checkpoint_config(tokens, &samples);
    config.model.dropout = 0.1;
    let train = TrainConfig {
        seed: 5,
        batch_size: 4,
        ..TrainConfig::default()
    };
    let mut straight = Trainer::new(config.clone(), train.clone(), &Device::Cpu).unwrap();
    let mut resumed = Trainer::new(config, train, &Device::Cpu).unwrap();
    straight.train_epoch(&samples, |_, _, _| {}).unwrap();
    let second = straight.train_epoch(&samples, |_, _, _| {}).unwrap();

    resumed.train_epoch(&samples, |_, _, _| {}).unwrap();
    resumed.save(dir.path()).unwrap();
    let loaded = Model::load(dir.path(), &Device::Cpu).unwrap();
    assert_eq!(
        loaded.predict(&samples).unwrap(),
        resumed.predict(&samples).unwrap()
    );
    let mut resumed = Trainer::resume(dir.path(), &Device::Cpu).unwrap();
    assert_eq!(resumed.state().epoch, 1);
    assert_eq!(resumed.train_epoch(&samples, |_, _, _| {}).unwrap(), second);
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

/// Rest offsets of the synthetic skeleton (parents of depths 0, 1, 2, 1: a chain and a branch).
const OFFSETS: [[f32; 3]; J] = [
    [0.0, 0.0, 0.0],
    [0.0, 0.3, 0.02],
    [0.1, 0.25, 0.0],
    [-0.2, 0.1, 0.05],
];
const PARENTS: [Option<usize>; J] = [None, Some(0), Some(1), Some(0)];

#[test]
fn the_position_term_is_the_mean_joint_distance_and_shards_agree() {
    let data = owned(4);
    let samples = samples(&data);
    let tokens = TokenConfig {
        design: TokenDesign::One,
        radius: true,
    };
    let make = |weight: Option<f32>| {
        let mut config = checkpoint_config(tokens, &samples);
        // No dropout: the training step's predictions are the predict path's.
        config.model.dropout = 0.0;
        let train = TrainConfig {
            seed: 3,
            batch_size: 4,
            zero_head: false,
            position_loss: weight.map(|weight| crate::fk::PositionLoss {
                weight,
                parents: PARENTS.to_vec(),
            }),
            ..TrainConfig::default()
        };
        Trainer::new(config, train, &Device::Cpu).unwrap()
    };
    let batch = tokens::make_batch(tokens, &make(None).config().normalisation, &samples).unwrap();
    let offsets: Vec<f32> = (0..samples.len())
        .flat_map(|_| OFFSETS.iter().flatten().copied())
        .collect();
    // Without offsets the position term cannot be computed: a clear error, not a silent skip.
    assert!(make(Some(1.0))
        .train_step_in_shards(&batch, &[(0, 4)])
        .is_err());
    // The mean distance of the untrained model's masked frames from the truth, by the
    // quaternion forward kinematics the evaluation uses.
    let predictions = make(None).predict(&samples).unwrap();
    let mut total = 0.0f64;
    let mut count = 0usize;
    for (prediction, sample) in predictions.iter().zip(&samples) {
        for frame in tokens::FIRST_MASKED..tokens::END_MASKED {
            let pose = |euler: &[f32], root: &[f32]| {
                contract::forward_kinematics(
                    &PARENTS,
                    |k| glam::Vec3::from_array(OFFSETS[k]),
                    |k| {
                        let at = (frame * J + k) * 3;
                        contract::euler_to_quat(&euler[at..at + 3])
                    },
                    glam::Vec3::from_slice(&root[frame * 3..frame * 3 + 3]),
                )
                .1
            };
            let (p, t) = (
                pose(&prediction.euler, &prediction.root),
                pose(sample.euler, sample.root),
            );
            for (a, b) in p.iter().zip(&t) {
                total += a.distance(*b) as f64;
                count += 1;
            }
        }
    }
    let expected = (total / count as f64) as f32;
    assert!(expected > 1e-3, "the untrained model is off the truth");
    let paper = make(None)
        .train_step_in_shards_with(&batch, &[(0, 4)], Some(&offsets))
        .unwrap();
    let weight = 2.5f32;
    let whole = make(Some(weight))
        .train_step_in_shards_with(&batch, &[(0, 4)], Some(&offsets))
        .unwrap();
    let sharded = make(Some(weight))
        .train_step_in_shards_with(&batch, &[(0, 1), (1, 3)], Some(&offsets))
        .unwrap();
    let term = whole - paper;
    assert!(
        (term - weight * expected).abs() < 1e-4 * (weight * expected),
        "position term {term} vs {weight} x {expected}"
    );
    assert!(
        (whole - sharded).abs() < 1e-6 * whole,
        "{whole} vs {sharded}"
    );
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
fn a_checkpoint_whose_weights_do_not_fit_its_config_is_refused_by_name() {
    let data = owned(2);
    let samples = samples(&data);
    let tokens = TokenConfig {
        design: TokenDesign::One,
        radius: true,
    };
    let mut config = checkpoint_config(tokens, &samples);
    config.model.n_layers = 2;
    let train = TrainConfig {
        batch_size: 4,
        ..TrainConfig::default()
    };
    let trainer = Trainer::new(config, train, &Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();
    trainer.save(dir.path()).unwrap();
    assert!(Model::load(dir.path(), &Device::Cpu).is_ok());
    let weights_path = dir.path().join(WEIGHTS_FILE);
    let original = read_tensors(&weights_path, &Device::Cpu).unwrap();
    let refused = |expected: &str| {
        let err = Model::load(dir.path(), &Device::Cpu)
            .err()
            .expect("a damaged checkpoint loaded")
            .to_string();
        assert!(
            err.contains("model.safetensors") && err.contains(expected),
            "'{expected}' not in: {err}"
        );
    };

    // config.json says one layer; the file holds two.
    let config_path = dir.path().join(CONFIG_FILE);
    let text = std::fs::read_to_string(&config_path).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["model"]["n_layers"] = 1.into();
    std::fs::write(&config_path, serde_json::to_string(&json).unwrap()).unwrap();
    refused("weight 'layers.1.");
    std::fs::write(&config_path, &text).unwrap();

    // The head's weights stored as integers, or one of them at 3e38.
    let mut tensors = original.clone();
    let head = tensors["head.weight"].clone();
    tensors.insert(
        "head.weight".into(),
        head.to_dtype(candle_core::DType::U32).unwrap(),
    );
    candle_core::safetensors::save(
        &tensors
            .into_iter()
            .collect::<std::collections::HashMap<_, _>>(),
        &weights_path,
    )
    .unwrap();
    refused("stored as U32");
    let mut values = head.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    values[0] = 3e38;
    let mut tensors = original.clone();
    tensors.insert(
        "head.weight".into(),
        Tensor::from_vec(values, head.dims(), &Device::Cpu).unwrap(),
    );
    write_tensors(&weights_path, &tensors).unwrap();
    refused("beyond 1e6 in magnitude");
    // A weight of another shape.
    let mut tensors = original;
    tensors.insert(
        "head.bias".into(),
        Tensor::zeros(7, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    write_tensors(&weights_path, &tensors).unwrap();
    refused("weight 'head.bias' has shape [7]");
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

//! The trainer: deterministic losses, overfitting a tiny set, checkpoints that resume exactly,
//! training steps in shards equal to the whole batch, the position term, and checkpoints whose
//! weights do not fit their config.

use candle_core::{Device, Tensor};
use model::{
    read_tensors, write_tensors, CheckpointConfig, Config, Model, CONFIG_FILE, WEIGHTS_FILE,
};
use tokens::{Normalisation, Sample, TokenConfig, TokenDesign};
use training::{TrainConfig, Trainer};

use tokens::synthetic::OwnedWindow as Owned;

const J: usize = 4;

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
            position_loss: weight.map(|weight| training::fk::PositionLoss {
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

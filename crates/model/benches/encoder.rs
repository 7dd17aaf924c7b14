//! Criterion benchmarks of the paper-sized encoder: inference at batch 1 and 64, and one training
//! step at batch 32, for the One-token design with radius (`cargo bench -p model`).

use candle_core::Device;
use criterion::{criterion_group, criterion_main, Criterion};
use model::{BatchTensors, CheckpointConfig, Config, TrainConfig, Trainer};
use tokens::{Normalisation, Sample, TokenConfig, TokenDesign, WINDOW};

const J: usize = 22;

fn bench_encoder(c: &mut Criterion) {
    model::configure_process();
    let device = Device::Cpu;
    let mut rng = model::Rng::new(3);
    let euler: Vec<Vec<f32>> = (0..64)
        .map(|_| {
            (0..WINDOW * J * 3)
                .map(|_| rng.uniform(-1.0, 1.0))
                .collect()
        })
        .collect();
    let root: Vec<f32> = (0..WINDOW * 3).map(|i| i as f32 * 0.01).collect();
    let lengths = vec![0.2; J];
    let radii = vec![0.05; J];
    let samples: Vec<Sample> = euler
        .iter()
        .map(|e| Sample {
            euler: e,
            root: &root,
            bone_lengths_m: &lengths,
            radii_m: &radii,
        })
        .collect();
    for design in [TokenDesign::One, TokenDesign::Bone] {
        let tokens = TokenConfig {
            design,
            radius: true,
        };
        let config = CheckpointConfig {
            model: Config::paper(tokens, J),
            normalisation: Normalisation::identity(J),
            joint_names: (0..J).map(|j| format!("j{j}")).collect(),
            joint_depths: vec![1; J],
            dataset: "bench".into(),
            seed: 0,
            morphology_range: None,
        };
        let mut trainer = Trainer::new(config, TrainConfig::default(), &device).unwrap();
        let model = trainer.to_model().unwrap();
        let norm = Normalisation::identity(J);
        let one = BatchTensors::new(
            &tokens::make_batch(tokens, &norm, &samples[..1]).unwrap(),
            &device,
        )
        .unwrap();
        let many = BatchTensors::new(
            &tokens::make_batch(tokens, &norm, &samples).unwrap(),
            &device,
        )
        .unwrap();
        let train = tokens::make_batch(tokens, &norm, &samples[..32]).unwrap();
        c.bench_function(&format!("{}/batch1", tokens.name()), |b| {
            b.iter(|| model.forward(&one).unwrap())
        });
        c.bench_function(&format!("{}/batch64", tokens.name()), |b| {
            b.iter(|| model.forward(&many).unwrap())
        });
        c.bench_function(&format!("{}/train-step-b32", tokens.name()), |b| {
            b.iter(|| trainer.train_step(&train).unwrap())
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench_encoder
}
criterion_main!(benches);

//! Criterion benchmark of one training step at batch 32 of the paper-sized encoder, for the
//! One-token and Bone-token designs with radius (`cargo bench -p training --bench step`).

#[path = "../../model/benches/common/mod.rs"]
mod common;

use candle_core::Device;
use criterion::{criterion_group, criterion_main, Criterion};
use tokens::{Normalisation, TokenConfig, TokenDesign};
use training::{TrainConfig, Trainer};

use common::J;

fn bench_step(c: &mut Criterion) {
    kernels::configure_process();
    let device = Device::Cpu;
    let windows = common::Windows::new(64);
    let samples = windows.samples();
    for design in [TokenDesign::One, TokenDesign::Bone] {
        let tokens = TokenConfig {
            design,
            radius: true,
        };
        let config = common::config(tokens, "bench");
        let mut trainer = Trainer::new(config, TrainConfig::default(), &device).unwrap();
        let train =
            tokens::make_batch(tokens, &Normalisation::identity(J), &samples[..32]).unwrap();
        c.bench_function(&format!("{}/train-step-b32", tokens.name()), |b| {
            b.iter(|| trainer.train_step(&train).unwrap())
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench_step
}
criterion_main!(benches);

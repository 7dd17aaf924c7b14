//! Criterion benchmarks of the paper-sized encoder's inference at batch 1 and 64, for the
//! One-token and Bone-token designs with radius, batch 1 on each version of the packed kernel the
//! CPU runs and on gemm (`cargo bench -p model`; the training step: `cargo bench -p training`).

mod common;

use candle_core::Device;
use criterion::{criterion_group, criterion_main, Criterion};
use model::{BatchTensors, Model};
use tokens::{Normalisation, TokenConfig, TokenDesign};

use common::J;

fn bench_encoder(c: &mut Criterion) {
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
        // The initial weights of seed 0 with the output layer zero (a trainer's defaults).
        let model = Model::initialised(config, 0, true, &device).unwrap();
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
        // Batch 1 on each version of the packed kernel this CPU runs, and without it (gemm).
        for path in [
            kernels::KernelPath::Avx512,
            kernels::KernelPath::Avx2,
            kernels::KernelPath::General,
        ] {
            if path > kernels::detected_kernel_path() {
                continue;
            }
            kernels::cap_kernel_path(path);
            c.bench_function(&format!("{}/batch1/{}", tokens.name(), path.name()), |b| {
                b.iter(|| model.forward(&one).unwrap())
            });
        }
        kernels::cap_kernel_path(kernels::KernelPath::Avx512);
        c.bench_function(&format!("{}/batch64", tokens.name()), |b| {
            b.iter(|| model.forward(&many).unwrap())
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench_encoder
}
criterion_main!(benches);

//! Criterion benchmark of the position term's forward kinematics (`training::fk`): global joint
//! positions of one training batch's masked frames (32 windows x 20 frames x 22 joints), forward
//! and backward, as every step of a run with `--position-loss` computes them
//! (`cargo bench -p training --bench fk`).

use candle_core::{DType, Device, Tensor, Var};
use criterion::{criterion_group, criterion_main, Criterion};

/// The canonical 22-joint skeleton's parents (hips, spine, legs and arms), as the datasets list them.
const PARENTS: [Option<usize>; 22] = [
    None,
    Some(0),
    Some(1),
    Some(2),
    Some(3),
    Some(4),
    Some(3),
    Some(6),
    Some(7),
    Some(8),
    Some(3),
    Some(10),
    Some(11),
    Some(12),
    Some(0),
    Some(14),
    Some(15),
    Some(16),
    Some(0),
    Some(18),
    Some(19),
    Some(20),
];

fn bench_fk(c: &mut Criterion) {
    kernels::configure_process();
    let device = Device::Cpu;
    let (b, f, j) = (32, 20, PARENTS.len());
    let angles = Var::from_tensor(
        &(Tensor::rand(0f32, 1f32, (b, f, j, 3), &device).unwrap() - 0.5).unwrap(),
    )
    .unwrap();
    let root = Tensor::rand(0f32, 1f32, (b, f, 3), &device).unwrap();
    let offsets = Tensor::rand(0f32, 0.2f32, (b, j, 3), &device).unwrap();
    let truth = Tensor::zeros((b, f, j, 3), DType::F32, &device).unwrap();
    c.bench_function("fk/positions b32 f20 j22 forward", |bench| {
        bench.iter(|| {
            training::fk::global_positions(angles.as_tensor(), &root, &offsets, &PARENTS).unwrap()
        })
    });
    c.bench_function("fk/positions b32 f20 j22 forward+backward", |bench| {
        bench.iter(|| {
            let p = training::fk::global_positions(angles.as_tensor(), &root, &offsets, &PARENTS)
                .unwrap();
            let loss = (p - &truth).unwrap().sqr().unwrap().sum_all().unwrap();
            loss.backward().unwrap()
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(4));
    targets = bench_fk
}
criterion_main!(benches);

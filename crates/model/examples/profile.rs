//! A loop to profile under `perf`: `cargo run --release -p model --example profile -- MODE DESIGN
//! SECONDS [BATCH]`, with MODE `b1`, `b64` or `train` and DESIGN `one`, `bone` or `time-bone` (radius on).
//! Prints the mean time per call; for timings to report use `cargo xtask bench`.

use std::time::Instant;

use candle_core::Device;
use model::{BatchTensors, CheckpointConfig, Config, TrainConfig, Trainer};
use tokens::{Normalisation, Sample, TokenConfig, TokenDesign, WINDOW};

const J: usize = 22;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    model::configure_process();
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map(String::as_str).unwrap_or("b64");
    let design: TokenDesign = args.get(2).map(String::as_str).unwrap_or("one").parse()?;
    let seconds: f64 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(10.0);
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
    let tokens = TokenConfig {
        design,
        radius: true,
    };
    let config = CheckpointConfig {
        model: Config::paper(tokens, J),
        normalisation: Normalisation::identity(J),
        joint_names: (0..J).map(|j| format!("j{j}")).collect(),
        joint_depths: vec![1; J],
        dataset: "profile".into(),
        seed: 0,
        morphology_range: None,
    };
    let mut trainer = Trainer::new(config, TrainConfig::default(), &device)?;
    let model = trainer.to_model()?;
    let norm = Normalisation::identity(J);
    let n = match mode {
        "b1" => 1,
        "b64" => 64,
        "train" => 32,
        other => return Err(format!("unknown mode {other} (b1, b64 or train)").into()),
    };
    // An optional fourth argument overrides the batch size.
    let n: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(n);
    let batch = tokens::make_batch(tokens, &norm, &samples[..n])?;
    let tensors = BatchTensors::new(&batch, &device)?;
    let start = Instant::now();
    let mut calls = 0usize;
    while start.elapsed().as_secs_f64() < seconds {
        if mode == "train" {
            trainer.train_step(&batch)?;
        } else {
            model.forward(&tensors)?;
        }
        calls += 1;
    }
    let ms = start.elapsed().as_secs_f64() * 1e3 / calls as f64;
    println!(
        "{mode} {}: {calls} calls, {ms:.3} ms per call",
        tokens.name()
    );
    Ok(())
}

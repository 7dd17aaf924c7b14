//! A loop to profile under `perf`: `cargo run --release -p training --example profile -- MODE DESIGN
//! SECONDS [BATCH]`, with MODE `b1`, `b64` or `train` and DESIGN `one`, `bone` or `time-bone` (radius on).
//! Prints the mean time per call; for timings to report use `cargo xtask bench`. `PRECISION=bf16`
//! runs the products in bf16 (on AMX, where the CPU has it).

#[path = "../../model/benches/common/mod.rs"]
mod common;

use std::time::Instant;

use candle_core::Device;
use model::BatchTensors;
use tokens::{Normalisation, TokenConfig, TokenDesign};
use training::{TrainConfig, Trainer};

use common::J;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    kernels::configure_process();
    if std::env::var("PRECISION").as_deref() == Ok("bf16") {
        eprintln!(
            "precision: {}",
            kernels::set_precision(kernels::Precision::Bf16).name()
        );
    }
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map(String::as_str).unwrap_or("b64");
    let design: TokenDesign = args.get(2).map(String::as_str).unwrap_or("one").parse()?;
    let seconds: f64 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(10.0);
    let device = Device::Cpu;
    let windows = common::Windows::new(64);
    let samples = windows.samples();
    let tokens = TokenConfig {
        design,
        radius: true,
    };
    let config = common::config(tokens, "profile");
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
    let chosen = samples.get(..n).ok_or("the batch size is at most 64")?;
    let batch = tokens::make_batch(tokens, &norm, chosen)?;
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

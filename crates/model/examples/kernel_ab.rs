//! Batch-1 inference on each version of the packed kernel this CPU runs and on gemm, interleaved
//! round by round so that the machine's drift falls on every version alike:
//! `cargo run --release -p model --example kernel_ab -- [ROUNDS] [BATCH]`. Prints the median over
//! rounds of the mean time per call, per design (radius on) and version; for timings to report
//! next to the peers use `cargo xtask bench`.

#[path = "../benches/common/mod.rs"]
mod common;

use std::time::Instant;

use candle_core::Device;
use kernels::KernelPath;
use model::{BatchTensors, Model};
use tokens::{Normalisation, TokenConfig, TokenDesign};

use common::J;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    kernels::configure_process();
    let args: Vec<String> = std::env::args().collect();
    let rounds: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(20);
    let batch: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let paths: Vec<KernelPath> = [KernelPath::Avx512, KernelPath::Avx2, KernelPath::General]
        .into_iter()
        .filter(|&p| p <= kernels::detected_kernel_path())
        .collect();
    let device = Device::Cpu;
    let windows = common::Windows::new(batch);
    let samples = windows.samples();
    println!("batch {batch}, {rounds} rounds; ms per call, median over rounds\n");
    println!(
        "| design | {} |",
        paths
            .iter()
            .map(|p| p.name())
            .collect::<Vec<_>>()
            .join(" | ")
    );
    println!("|---|{}", "---:|".repeat(paths.len()));
    for design in TokenDesign::ALL {
        let tokens = TokenConfig {
            design,
            radius: true,
        };
        // The initial weights of seed 0 with the output layer zero (a trainer's defaults).
        let model = Model::initialised(common::config(tokens, "kernel-ab"), 0, true, &device)?;
        let batch = BatchTensors::new(
            &tokens::make_batch(tokens, &Normalisation::identity(J), &samples)?,
            &device,
        )?;
        let calls = 40;
        let mut times = vec![Vec::with_capacity(rounds); paths.len()];
        for _ in 0..rounds {
            for (p, &path) in paths.iter().enumerate() {
                kernels::cap_kernel_path(path);
                model.forward(&batch)?;
                let start = Instant::now();
                for _ in 0..calls {
                    model.forward(&batch)?;
                }
                times[p].push(start.elapsed().as_secs_f64() * 1e3 / calls as f64);
            }
        }
        kernels::cap_kernel_path(KernelPath::Avx512);
        let medians: Vec<String> = times
            .into_iter()
            .map(|mut t| {
                t.sort_by(f64::total_cmp);
                format!("{:.3}", t[t.len() / 2])
            })
            .collect();
        println!("| {} | {} |", tokens.name(), medians.join(" | "));
    }
    Ok(())
}

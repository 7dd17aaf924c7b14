//! `cargo xtask bench`: inference time per 40-frame sequence (batch 1 and 64) for the six
//! configurations and the time of one training step at batch 32, paper-sized model, 22 joints.

use std::time::Instant;

use anyhow::Result;
use candle_core::Device;
use model::{BatchTensors, CheckpointConfig, Config, Model, TrainConfig, Trainer};
use serde::Serialize;
use tokens::{Normalisation, Sample, TokenConfig, TokenDesign, WINDOW};

/// Options of `cargo xtask bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Also write the table as the `bench` section of this Markdown file (e.g. docs/RESULTS.md).
    #[arg(long)]
    results: Option<std::path::PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Joints per frame.
    #[arg(long, default_value_t = 22)]
    joints: usize,
    /// Timed repetitions at batch 1 (batch 64 and training use fewer).
    #[arg(long, default_value_t = 200)]
    repeats: usize,
    /// Designs to time (default: all).
    #[arg(long, value_delimiter = ',')]
    designs: Vec<TokenDesign>,
}

/// Timings of one configuration.
#[derive(Serialize)]
pub struct BenchRow {
    /// Configuration name.
    pub config: String,
    /// Milliseconds per sequence at batch 1 (median).
    pub batch1_ms: f64,
    /// Milliseconds per sequence at batch 64 (median over batches, divided by 64).
    pub batch64_ms_per_seq: f64,
    /// Milliseconds of one training step at batch 32 (median).
    pub train_step_ms: f64,
}

/// Synthetic owned windows for timing.
pub struct Synthetic {
    euler: Vec<Vec<f32>>,
    root: Vec<f32>,
    lengths: Vec<f32>,
    radii: Vec<f32>,
}

impl Synthetic {
    /// `n` windows of `n_joints` joints.
    pub fn new(n: usize, n_joints: usize) -> Synthetic {
        let mut rng = model::Rng::new(1);
        Synthetic {
            euler: (0..n)
                .map(|_| {
                    (0..WINDOW * n_joints * 3)
                        .map(|_| rng.uniform(-1.0, 1.0))
                        .collect()
                })
                .collect(),
            root: (0..WINDOW * 3).map(|i| i as f32 * 0.01).collect(),
            lengths: (0..n_joints).map(|j| 0.1 + 0.01 * j as f32).collect(),
            radii: (0..n_joints).map(|j| 0.04 + 0.002 * j as f32).collect(),
        }
    }

    /// The windows as samples.
    pub fn samples(&self) -> Vec<Sample<'_>> {
        self.euler
            .iter()
            .map(|euler| Sample {
                euler,
                root: &self.root,
                bone_lengths_m: &self.lengths,
                radii_m: &self.radii,
            })
            .collect()
    }
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(|a, b| a.total_cmp(b));
    values[values.len() / 2]
}

fn time_ms(repeats: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..repeats.div_ceil(10).max(2) {
        f()?;
    }
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(times))
}

/// Times one configuration.
pub fn bench_config(tokens: TokenConfig, n_joints: usize, repeats: usize) -> Result<BenchRow> {
    let device = Device::Cpu;
    let data = Synthetic::new(64, n_joints);
    let samples = data.samples();
    let config = CheckpointConfig {
        model: Config::paper(tokens, n_joints),
        normalisation: Normalisation::identity(n_joints),
        joint_names: (0..n_joints).map(|j| format!("j{j}")).collect(),
        joint_depths: (0..n_joints).map(|j| j.min(5)).collect(),
        dataset: "bench".into(),
        seed: 0,
        morphology_range: None,
    };
    let mut trainer = Trainer::new(config, TrainConfig::default(), &device)?;
    let model: Model = trainer.to_model()?;
    let norm = &model.config.normalisation;
    let one = BatchTensors::new(&tokens::make_batch(tokens, norm, &samples[..1])?, &device)?;
    let many = BatchTensors::new(&tokens::make_batch(tokens, norm, &samples)?, &device)?;
    let batch1_ms = time_ms(repeats, || {
        model.forward(&one)?;
        Ok(())
    })?;
    let batch64_ms = time_ms((repeats / 10).max(5), || {
        model.forward(&many)?;
        Ok(())
    })?;
    let train_batch = tokens::make_batch(tokens, norm, &samples[..32])?;
    let train_step_ms = time_ms((repeats / 20).max(5), || {
        trainer.train_step(&train_batch)?;
        Ok(())
    })?;
    Ok(BenchRow {
        config: tokens.name(),
        batch1_ms,
        batch64_ms_per_seq: batch64_ms / 64.0,
        train_step_ms,
    })
}

/// Runs `cargo xtask bench`.
pub fn run(args: Args) -> Result<()> {
    let designs = if args.designs.is_empty() {
        TokenDesign::ALL.to_vec()
    } else {
        args.designs.clone()
    };
    let mut rows = Vec::new();
    for design in designs {
        for radius in [false, true] {
            let tokens = TokenConfig { design, radius };
            tracing::info!("timing {}", tokens.name());
            rows.push(bench_config(tokens, args.joints, args.repeats)?);
        }
    }
    let mut table = format!(
        "threads: {} (RAYON_NUM_THREADS), avx512: {}\n\n| configuration | batch 1 (ms/seq) | batch 64 (ms/seq) | train step b32 (ms) |\n|---|---:|---:|---:|\n",
        candle_core::utils::get_num_threads(),
        has_avx512()
    );
    for row in &rows {
        table.push_str(&format!(
            "| {} | {:.3} | {:.3} | {:.1} |\n",
            row.config, row.batch1_ms, row.batch64_ms_per_seq, row.train_step_ms
        ));
    }
    table.push_str("\nTargets: batch 1 <= 1.5 ms, batch 64 <= 1.0 ms/seq (One, Bone), train step <= 200 ms (One).\n");
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print!("{table}");
    }
    if let Some(results) = &args.results {
        let body = format!(
            "## Benchmarks\n\nMade by `cargo xtask bench --repeats {} --results {}` (release build, this 2-core machine, idle).\n\n{table}",
            args.repeats,
            results.display()
        );
        crate::results::update_section(results, "bench", &body)?;
        eprintln!("updated {}", results.display());
    }
    Ok(())
}

fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

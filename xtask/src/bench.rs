//! `cargo xtask bench`: inference time per 40-frame sequence (batch 1 and 64) for the six
//! configurations and the time of one training step at batch 32, paper-sized model, 22 joints.

use std::time::Instant;

use anyhow::Result;
use candle_core::Device;
use model::{BatchTensors, CheckpointConfig, Config, Model};
use serde::Serialize;
use tokens::{Normalisation, Sample, TokenConfig, TokenDesign};
use training::{TrainConfig, Trainer};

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
    /// Rounds over the configurations (the repetitions are spread over them).
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Precision of the matrix products (bf16: on AMX, where the CPU has it).
    #[arg(long, value_enum, default_value_t = inbetween::train::PrecisionArg::Fp32)]
    precision: inbetween::train::PrecisionArg,
    /// Instead of the encoder, time the project's own dense kernel on large products (the
    /// training step's largest and 4096^3) in each precision this CPU runs: the limit the
    /// encoder's timings are held to.
    #[arg(long)]
    limit: bool,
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
    /// The same step with the position term of the loss (`--position-loss 1`: forward
    /// kinematics of the predicted and true masked frames), milliseconds (median).
    pub train_step_position_ms: f64,
}

/// Synthetic owned windows for timing (`tokens::synthetic`, values irrelevant).
pub struct Synthetic(Vec<tokens::synthetic::OwnedWindow>);

impl Synthetic {
    /// `n` windows of `n_joints` joints.
    pub fn new(n: usize, n_joints: usize) -> Synthetic {
        Synthetic(tokens::synthetic::random_windows(n, n_joints, 1))
    }

    /// The windows as samples.
    pub fn samples(&self) -> Vec<Sample<'_>> {
        tokens::synthetic::samples(&self.0)
    }
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(|a, b| a.total_cmp(b));
    values[values.len() / 2]
}

/// Milliseconds of each of `repeats` calls of `f`, after two untimed calls (which bring this
/// configuration's weights back into the caches).
fn time_calls(repeats: usize, mut f: impl FnMut() -> Result<()>) -> Result<Vec<f64>> {
    for _ in 0..2 {
        f()?;
    }
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(times)
}

/// One configuration ready to time: a paper-sized model with its batches.
struct Bench {
    tokens: TokenConfig,
    trainer: Trainer,
    /// The same model and batch with the position term in the loss.
    trainer_position: Trainer,
    /// The training batch's rest offsets, `[32, J, 3]` metres.
    offsets: Vec<f32>,
    model: Model,
    one: BatchTensors,
    many: BatchTensors,
    train_batch: tokens::TokenBatch,
}

impl Bench {
    fn new(tokens: TokenConfig, n_joints: usize, data: &Synthetic) -> Result<Bench> {
        let device = Device::Cpu;
        let samples = data.samples();
        let config = CheckpointConfig {
            model: Config::paper(tokens, n_joints),
            normalisation: Normalisation::identity(n_joints),
            joint_names: (0..n_joints).map(|j| format!("j{j}")).collect(),
            joint_depths: (0..n_joints).map(|j| j.min(5)).collect(),
            dataset: "bench".into(),
            seed: 0,
            morphology_range: None,
            data_protocol: None,
        };
        let trainer = Trainer::new(config.clone(), TrainConfig::default(), &device)?;
        let trainer_position = Trainer::new(
            config,
            TrainConfig {
                position_loss: Some(training::fk::PositionLoss {
                    weight: 1.0,
                    parents: bench_parents(n_joints),
                }),
                ..TrainConfig::default()
            },
            &device,
        )?;
        // A limb's length in every direction: the values do not change the work.
        let offsets = vec![0.1f32; 32 * n_joints * 3];
        let model: Model = trainer.to_model()?;
        let norm = &model.config.normalisation;
        let one = BatchTensors::new(&tokens::make_batch(tokens, norm, &samples[..1])?, &device)?;
        let many = BatchTensors::new(&tokens::make_batch(tokens, norm, &samples)?, &device)?;
        let train_batch = tokens::make_batch(tokens, norm, &samples[..32])?;
        Ok(Bench {
            tokens,
            trainer,
            trainer_position,
            offsets,
            model,
            one,
            many,
            train_batch,
        })
    }

    /// One round: `[batch 1 ms, batch 64 ms per sequence, train step ms, train step with the
    /// position term ms]`, each a median.
    fn round(&mut self, repeats: usize) -> Result<[f64; 4]> {
        let (model, one, many) = (&self.model, &self.one, &self.many);
        let batch1 = time_calls(repeats, || {
            model.forward(one)?;
            Ok(())
        })?;
        let batch64 = time_calls((repeats / 10).max(3), || {
            model.forward(many)?;
            Ok(())
        })?;
        let (trainer, train_batch) = (&mut self.trainer, &self.train_batch);
        let train = time_calls((repeats / 20).max(2), || {
            trainer.train_step(train_batch)?;
            Ok(())
        })?;
        let (trainer, offsets) = (&mut self.trainer_position, &self.offsets);
        let train_position = time_calls((repeats / 20).max(2), || {
            trainer.train_step_with_offsets(train_batch, offsets)?;
            Ok(())
        })?;
        Ok([
            median(batch1),
            median(batch64) / 64.0,
            median(train),
            median(train_position),
        ])
    }
}

/// Times every configuration, in `rounds` rounds that take each configuration in turn, so that
/// a change of the machine's speed (this one drifts by 10 to 20% from minute to minute) falls on
/// all of them alike. A row holds the medians of the rounds' medians.
pub fn bench_configs(
    configs: &[TokenConfig],
    n_joints: usize,
    repeats: usize,
    rounds: usize,
) -> Result<(Vec<BenchRow>, Vec<RadiusCost>)> {
    let data = Synthetic::new(64, n_joints);
    let mut benches = configs
        .iter()
        .map(|&tokens| Bench::new(tokens, n_joints, &data))
        .collect::<Result<Vec<_>>>()?;
    let rounds = rounds.max(1);
    let per_round = repeats.div_ceil(rounds).max(1);
    let mut results: Vec<Vec<[f64; 4]>> = vec![Vec::new(); benches.len()];
    for round in 0..rounds {
        tracing::info!("round {} of {rounds}", round + 1);
        for (bench, result) in benches.iter_mut().zip(&mut results) {
            result.push(bench.round(per_round)?);
        }
    }
    let column = |rounds: &[[f64; 4]], i: usize| median(rounds.iter().map(|r| r[i]).collect());
    let rows = benches
        .iter()
        .zip(&results)
        .map(|(bench, rounds)| BenchRow {
            config: bench.tokens.name(),
            batch1_ms: column(rounds, 0),
            batch64_ms_per_seq: column(rounds, 1),
            train_step_ms: column(rounds, 2),
            train_step_position_ms: column(rounds, 3),
        })
        .collect();
    // Radius cost: per round, the radius twin's time over the no-radius one's (measured
    // seconds apart), then the median over rounds.
    let mut costs = Vec::new();
    for (i, bench) in benches.iter().enumerate() {
        if !bench.tokens.radius {
            continue;
        }
        let twin = TokenConfig {
            radius: false,
            ..bench.tokens
        };
        let Some(j) = benches.iter().position(|b| b.tokens == twin) else {
            continue;
        };
        let cost = |m: usize| {
            let ratios = results[i]
                .iter()
                .zip(&results[j])
                .map(|(with, without)| (with[m] / without[m] - 1.0) * 100.0)
                .collect();
            median(ratios)
        };
        costs.push(RadiusCost {
            design: bench.tokens.design.to_string(),
            batch1_pct: cost(0),
            batch64_pct: cost(1),
            train_step_pct: cost(2),
        });
    }
    Ok((rows, costs))
}

/// Extra time of radius on over radius off, per design, in percent.
#[derive(Serialize)]
pub struct RadiusCost {
    /// Token design.
    pub design: String,
    /// At batch 1.
    pub batch1_pct: f64,
    /// At batch 64.
    pub batch64_pct: f64,
    /// One training step at batch 32.
    pub train_step_pct: f64,
}

/// Runs `cargo xtask bench`.
pub fn run(args: Args) -> Result<()> {
    if args.limit {
        return limit(args.json);
    }
    let precision = args.precision.apply();
    let designs = if args.designs.is_empty() {
        TokenDesign::ALL.to_vec()
    } else {
        args.designs.clone()
    };
    let configs: Vec<TokenConfig> = designs
        .iter()
        .flat_map(|&design| [false, true].map(|radius| TokenConfig { design, radius }))
        .collect();
    let (rows, costs) = bench_configs(&configs, args.joints, args.repeats, args.rounds)?;
    let mut table = format!(
        "CPU: {}, threads: {} (RAYON_NUM_THREADS), packed kernel: {}, precision: {}, {} rounds over the configurations\n\n| configuration | batch 1 (ms/seq) | batch 64 (ms/seq) | train step b32 (ms) | + position term (ms) |\n|---|---:|---:|---:|---:|\n",
        cpu_name(),
        candle_core::utils::get_num_threads(),
        kernels::kernel_path().name(),
        precision.name(),
        args.rounds.max(1)
    );
    for row in &rows {
        table.push_str(&format!(
            "| {} | {:.3} | {:.3} | {:.1} | {:.1} |\n",
            row.config,
            row.batch1_ms,
            row.batch64_ms_per_seq,
            row.train_step_ms,
            row.train_step_position_ms
        ));
    }
    table.push_str("\nTargets: batch 1 <= 1.5 ms, batch 64 <= 1.0 ms/seq (One, Bone), train step <= 200 ms (One).\n");
    if !costs.is_empty() {
        table.push_str("\nExtra time with radius (median over rounds of the radius twin's time over the no-radius one's; target at most 3%):\n\n| design | batch 1 | batch 64 | train step |\n|---|---:|---:|---:|\n");
        for cost in &costs {
            table.push_str(&format!(
                "| {} | {:+.1}% | {:+.1}% | {:+.1}% |\n",
                cost.design, cost.batch1_pct, cost.batch64_pct, cost.train_step_pct
            ));
        }
    }
    if args.json {
        let json = serde_json::json!({
            "cpu": cpu_name(),
            "kernel": kernels::kernel_path().name(),
            "precision": precision.name(),
            "rows": rows,
            "radius_cost": costs,
        });
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print!("{table}");
    }
    if let Some(results) = &args.results {
        let body = format!(
            "## Benchmarks\n\nMade by `cargo xtask bench --repeats {} --rounds {} --results {}` (release build, this 2-core machine, idle).\n\n{table}",
            args.repeats,
            args.rounds,
            results.display()
        );
        if inbetween::results::update_section(results, "bench", &body)? {
            eprintln!("updated {}", results.display());
        }
    }
    Ok(())
}

/// One large product's throughput.
#[derive(Serialize)]
pub struct LimitRow {
    /// Precision of the product.
    pub precision: String,
    /// `m x k x n`: `[m, k] · [k, n]`.
    pub shape: String,
    /// Milliseconds per product (median).
    pub ms: f64,
    /// Multiply-adds counted twice, per second, in billions.
    pub gflops: f64,
}

/// `cargo xtask bench --limit`: the dense kernel (`kernels::ops::linear`, which the training
/// step's products run) on a feed-forward product of the encoder's widths (`[2624, 256] ·
/// [256, 1024]`: 64 sequences of 41 tokens) and on 4096^3, in fp32 and, where the CPU has AMX,
/// bf16.
fn limit(json: bool) -> Result<()> {
    let device = Device::Cpu;
    let mut precisions = vec![kernels::Precision::Fp32];
    if kernels::bf16_available() {
        precisions.push(kernels::Precision::Bf16);
    }
    let shapes = [(2 * 32 * 41, 256, 1024), (4096, 4096, 4096)];
    let mut rows = Vec::new();
    for precision in precisions {
        kernels::set_precision(precision);
        for (m, k, n) in shapes {
            let values = |len: usize, seed: usize| -> Vec<f32> {
                (0..len)
                    .map(|i| ((i * 2654435761 + seed) % 2001) as f32 / 1000.0 - 1.0)
                    .collect()
            };
            let x = candle_core::Tensor::from_vec(values(m * k, 1), (m, k), &device)?;
            let w = candle_core::Tensor::from_vec(values(n * k, 2), (n, k), &device)?;
            let b = candle_core::Tensor::zeros(n, candle_core::DType::F32, &device)?;
            let flops = 2.0 * (m * k * n) as f64;
            // About two seconds of products, at least three.
            let probe = time_calls(1, || {
                Ok(kernels::ops::linear(&x, &w, &b, false).map(|_| ())?)
            })?;
            let repeats = ((2000.0 / probe[0].max(1e-3)) as usize).clamp(3, 200);
            let times = time_calls(repeats, || {
                Ok(kernels::ops::linear(&x, &w, &b, false).map(|_| ())?)
            })?;
            let ms = median(times);
            rows.push(LimitRow {
                precision: precision.name().to_string(),
                shape: format!("{m} x {k} x {n}"),
                ms,
                gflops: flops / (ms * 1e-3) / 1e9,
            });
        }
    }
    kernels::set_precision(kernels::Precision::Fp32);
    if json {
        let json = serde_json::json!({
            "cpu": cpu_name(),
            "threads": candle_core::utils::get_num_threads(),
            "limit": rows,
        });
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        println!(
            "CPU: {}, threads: {} (RAYON_NUM_THREADS)\n\n| precision | product m x k x n | ms | GFLOP/s |\n|---|---|---:|---:|",
            cpu_name(),
            candle_core::utils::get_num_threads()
        );
        for row in &rows {
            println!(
                "| {} | {} | {:.2} | {:.0} |",
                row.precision, row.shape, row.ms, row.gflops
            );
        }
    }
    Ok(())
}

/// The parents of the benchmark's skeleton: the canonical one for its 22 joints, else a chain.
fn bench_parents(n_joints: usize) -> Vec<Option<usize>> {
    let canonical = makehuman::CANONICAL_JOINTS;
    if n_joints == canonical.len() {
        canonical
            .iter()
            .map(|(_, parent)| {
                parent.and_then(|p| canonical.iter().position(|(name, _)| *name == p))
            })
            .collect()
    } else {
        (0..n_joints).map(|j| j.checked_sub(1)).collect()
    }
}

/// The CPU's model name (Linux's `/proc/cpuinfo`; `unknown` elsewhere) and its vector
/// extensions that matter here.
fn cpu_name() -> String {
    let name = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".to_string());
    let mut features = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            features.push("AVX2+FMA");
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            features.push("AVX-512");
        }
    }
    if kernels::bf16_available() {
        features.push("AMX");
    }
    if features.is_empty() {
        name
    } else {
        format!("{name} ({})", features.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_configuration_gets_a_row_and_every_design_a_radius_cost() {
        let configs: Vec<TokenConfig> = [false, true]
            .map(|radius| TokenConfig {
                design: TokenDesign::One,
                radius,
            })
            .to_vec();
        let (rows, costs) = bench_configs(&configs, 4, 2, 2).unwrap();
        let names: Vec<&str> = rows.iter().map(|r| r.config.as_str()).collect();
        assert_eq!(names, ["one-noradius", "one-radius"]);
        for row in &rows {
            for ms in [
                row.batch1_ms,
                row.batch64_ms_per_seq,
                row.train_step_ms,
                row.train_step_position_ms,
            ] {
                assert!(ms.is_finite() && ms > 0.0, "{}: {ms}", row.config);
            }
        }
        assert_eq!(costs.len(), 1);
        // The canonical skeleton's parents come before their children.
        let parents = bench_parents(22);
        assert_eq!(parents[0], None);
        assert!(parents
            .iter()
            .enumerate()
            .skip(1)
            .all(|(j, p)| p.is_some_and(|p| p < j)));
        assert_eq!(costs[0].design, "one");
        // Every cost is a finite percentage (its value scatters with the machine: no bound).
        let c = &costs[0];
        for pct in [c.batch1_pct, c.batch64_pct, c.train_step_pct] {
            assert!(pct.is_finite(), "{pct}");
        }
    }
}

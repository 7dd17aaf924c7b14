//! `cargo xtask ablation`: three designs, radius off and on, several seeds; the paper's Table 1
//! plus the baseline and the other metrics, written to `results/<dataset>/` and `docs/RESULTS.md`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use eval::{MeanStd, Metrics, Motion, PositionStats, Summary, SummaryRow};
use tokens::{TokenConfig, TokenDesign};

use crate::train::{load_dataset, make_splits, samples, train_run, ArchArgs, Protocol, RunSpec};

/// Options of `cargo xtask ablation`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (from `cargo xtask dataset`).
    #[arg(long, default_value = "data/cmu/morph")]
    dataset: PathBuf,
    /// Folder of the dataset's character `.glb` files (for the self-penetration metric, and to
    /// build the dataset when it is missing).
    #[arg(long, default_value = "fixtures/characters")]
    characters: PathBuf,
    /// paper (one window per take and character, 150 epochs) or full (every window).
    #[arg(long, value_enum, default_value_t = Protocol::Paper)]
    protocol: Protocol,
    /// Epochs per run (default 150; 3 with --quick).
    #[arg(long)]
    epochs: Option<usize>,
    /// Seeds per configuration (default 3; 1 with --quick).
    #[arg(long)]
    seeds: Option<usize>,
    /// Designs (default all three).
    #[arg(long, value_delimiter = ',')]
    designs: Vec<TokenDesign>,
    /// Train on the other characters and test on this one.
    #[arg(long)]
    holdout_character: Option<String>,
    /// Report on the test windows of this source only (a dataset spec's source name, e.g.
    /// `bandai2`); training is unchanged, so with `--reuse` this re-evaluates the same runs.
    #[arg(long)]
    test_source: Option<String>,
    /// Report on the test windows listed in this file only (`take character start` per line, as
    /// `correction-gap --subset-out` writes the body-dependent subset); training is unchanged.
    #[arg(long)]
    test_windows: Option<PathBuf>,
    /// One seed, few epochs: a whole table in a few minutes.
    #[arg(long)]
    quick: bool,
    /// Reuse runs already trained to the requested epochs (their `best/` and `last/` checkpoints
    /// under the runs folder) instead of training them again; the others are trained.
    #[arg(long)]
    reuse: bool,
    /// Markdown file whose generated section receives the table (`none` to skip).
    #[arg(long, default_value = "docs/RESULTS.md")]
    results: PathBuf,
    /// Folder of the tables (default `results/<dataset name>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Folder of the run checkpoints (default `runs/ablation-<dataset name>`).
    #[arg(long)]
    runs: Option<PathBuf>,
    #[command(flatten)]
    arch: ArchArgs,
}

fn to_motion(prediction: model::Prediction) -> Motion {
    Motion {
        euler: prediction.euler,
        root: prediction.root,
    }
}

fn summarise(name: String, metrics: &[Metrics]) -> SummaryRow {
    let of = |f: fn(&Metrics) -> f64| MeanStd::of(&metrics.iter().map(f).collect::<Vec<_>>());
    SummaryRow {
        name,
        loss: of(|m| m.paper_loss),
        rotation_deg: of(|m| m.rotation_error_deg),
        position_cm: of(|m| m.position_error_cm),
        root_cm: of(|m| m.root_error_cm),
        l2q: of(|m| m.l2q),
        l2p: of(|m| m.l2p),
        npss: of(|m| m.npss),
        penetration_mm: if metrics.iter().all(|m| m.penetration_mm.is_some()) && !metrics.is_empty()
        {
            Some(MeanStd::of(
                &metrics
                    .iter()
                    .filter_map(|m| m.penetration_mm)
                    .collect::<Vec<_>>(),
            ))
        } else {
            None
        },
        ..SummaryRow::default()
    }
}

/// Runs `cargo xtask ablation`.
/// A run already trained to `epochs` epochs: its best model and its history.
fn finished_run(spec: &RunSpec, epochs: usize) -> Option<crate::train::RunResult> {
    let text = std::fs::read_to_string(spec.out.join("last").join(model::TRAINER_FILE)).ok()?;
    let state: model::TrainerState = serde_json::from_str(&text).ok()?;
    let finished = match spec.protocol {
        Protocol::Scale => state.step >= spec.arch.steps,
        _ => {
            state.epoch >= epochs || crate::train::stopped_early(&state.history, spec.arch.patience)
        }
    };
    if !finished {
        return None;
    }
    let best = model::Model::load(&spec.out.join("best"), &candle_core::Device::Cpu).ok()?;
    best.config
        .check_compatible(
            &spec
                .dataset
                .manifest
                .joints
                .iter()
                .map(|j| j.name.clone())
                .collect::<Vec<_>>(),
            Some(spec.tokens),
        )
        .ok()?;
    let seconds = state.history.iter().map(|h| h.seconds).sum();
    Some(crate::train::RunResult {
        best,
        history: state.history,
        seconds,
    })
}

pub fn run(args: Args) -> Result<()> {
    let variant = args
        .dataset
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    if !args.dataset.join("manifest.json").exists() && (variant == "morph" || variant == "plain") {
        let root = args.dataset.parent().unwrap_or(std::path::Path::new("."));
        eprintln!(
            "no dataset at {}: building {}/plain and {}/morph first",
            args.dataset.display(),
            root.display(),
            root.display()
        );
        crate::dataset::build_default(root, &args.characters)?;
    }
    let dataset = load_dataset(&args.dataset)?;
    let meter = match crate::meter::HullMeter::for_dataset(&dataset, &args.characters) {
        Ok(meter) => Some(meter),
        Err(err) => {
            eprintln!("note: the self-penetration metric is left out: {err:#}");
            None
        }
    };
    let meter = meter.as_ref().map(|m| m as &dyn eval::PenetrationMeter);
    let name = args
        .dataset
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| dataset.manifest.variant.clone());
    let epochs = args.epochs.unwrap_or(if args.quick { 3 } else { 150 });
    let n_seeds = args.seeds.unwrap_or(if args.quick { 1 } else { 3 });
    if n_seeds == 0 || epochs == 0 {
        bail!("--seeds and --epochs must be at least 1");
    }
    let designs = if args.designs.is_empty() {
        TokenDesign::ALL.to_vec()
    } else {
        args.designs.clone()
    };
    let mut splits = make_splits(&dataset, args.protocol, args.holdout_character.as_deref())?;
    if args.protocol == Protocol::Scale {
        splits.val = crate::train::thin_out(&splits.val, args.arch.val_windows);
    }
    if let Some(source) = &args.test_source {
        if !dataset.manifest.takes.iter().any(|t| &t.source == source) {
            bail!(
                "--test-source {source}: no take of the dataset comes from a source of that name"
            );
        }
        splits
            .test
            .retain(|&w| &dataset.manifest.takes[dataset.take[w] as usize].source == source);
    }
    if let Some(path) = &args.test_windows {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the test window list {}", path.display()))?;
        let mut wanted = std::collections::BTreeSet::new();
        for (idx, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = line.split_whitespace().collect();
            let start = fields.get(2).and_then(|s| s.parse::<u32>().ok());
            match (fields.len(), start) {
                (3, Some(start)) => {
                    wanted.insert((fields[0].to_string(), fields[1].to_string(), start));
                }
                _ => bail!(
                    "{}:{}: expected 'take character start', found '{line}'",
                    path.display(),
                    idx + 1
                ),
            }
        }
        splits.test.retain(|&w| {
            wanted.contains(&(
                dataset.manifest.takes[dataset.take[w] as usize].id.clone(),
                dataset.manifest.characters[dataset.character[w] as usize]
                    .name
                    .clone(),
                dataset.start[w],
            ))
        });
    }
    if splits.test.is_empty() {
        bail!("the dataset has no test windows for this protocol");
    }
    // Tables and runs of other protocols and held-out characters live beside the default ones.
    let suffix = format!(
        "{}{}",
        match args.protocol {
            Protocol::Full => "-full",
            Protocol::Scale => "-scale",
            Protocol::Paper => "",
        },
        args.holdout_character
            .as_ref()
            .map(|c| format!("-holdout-{c}"))
            .unwrap_or_default()
    );
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(&name));
    let runs = args
        .runs
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("ablation-{name}{suffix}")));
    std::fs::create_dir_all(&out)?;
    let position_stats = PositionStats::from_windows(&dataset, &splits.train);
    let test_samples = samples(&dataset, &splits.test);
    let started = Instant::now();
    let mut rows = Vec::new();
    let mut losses_by_config = Vec::new();
    let mut trained_epochs = Vec::new();
    let (mut n_runs, mut n_reused, mut reused_seconds) = (0usize, 0usize, 0.0f64);
    let swap_pairs = match eval::SwapPairs::find(&dataset, &splits.test, SWAP.0, SWAP.1) {
        Ok(pairs) => Some(pairs),
        Err(err) => {
            eprintln!("note: the radius-swap report is left out: {err}");
            None
        }
    };
    let mut swap_report = match &swap_pairs {
        Some(pairs) => Some(eval::SwapReport::new(&dataset, pairs)?),
        None => None,
    };
    for &design in &designs {
        for radius in [false, true] {
            let tokens = TokenConfig { design, radius };
            let mut metrics = Vec::new();
            let mut curves = Vec::new();
            let mut runtime = Vec::new();
            let mut minutes = Vec::new();
            let mut swaps = Vec::new();
            for seed in 0..n_seeds as u64 {
                let spec = RunSpec {
                    dataset: &dataset,
                    splits: &splits,
                    tokens,
                    seed,
                    epochs,
                    arch: args.arch.clone(),
                    out: runs.join(format!("{}-seed{seed}", tokens.name())),
                    resume: false,
                    label: format!("{} s{seed}", tokens.name()),
                    protocol: args.protocol,
                };
                n_runs += 1;
                let result = match finished_run(&spec, epochs).filter(|_| args.reuse) {
                    Some(result) => {
                        eprintln!("reusing {}", spec.out.display());
                        n_reused += 1;
                        reused_seconds += result.seconds;
                        result
                    }
                    None => {
                        // An interrupted scale run continues from its last checkpoint.
                        let resumable = args.protocol == Protocol::Scale
                            && args.reuse
                            && spec.out.join("last").join(model::TRAINER_FILE).exists();
                        train_run(&RunSpec {
                            resume: resumable,
                            ..spec
                        })?
                    }
                };
                minutes.push(result.seconds / 60.0);
                trained_epochs.push(format!(
                    "{} s{seed} {}/{}",
                    tokens.name(),
                    best_epoch(&result.history),
                    result.history.last().map_or(0, |h| h.epoch)
                ));
                let predictions: Vec<Motion> = result
                    .best
                    .predict(&test_samples)?
                    .into_iter()
                    .map(to_motion)
                    .collect();
                metrics.push(eval::evaluate(
                    &dataset,
                    &splits.test,
                    &predictions,
                    &position_stats,
                    meter,
                )?);
                if let (true, Some(pairs)) = (radius, &swap_pairs) {
                    swaps.push(measure_swap(
                        &dataset,
                        pairs,
                        &result.best,
                        &splits.test,
                        &predictions,
                        &position_stats,
                        meter,
                    )?);
                }
                runtime.push(batch1_ms(&result.best, &test_samples[..1])?);
                curves.extend(crate::train::loss_series(
                    &result.history,
                    &format!("S{seed} TRAIN"),
                    &format!("S{seed} VAL"),
                ));
            }
            eval::plot_loss_curves(
                &out.join(format!("curves-{}{suffix}.png", tokens.name())),
                &tokens.name().to_uppercase(),
                &curves,
            )?;
            let label = format!(
                "{}{}",
                design.paper_name(),
                if radius { " + radius" } else { "" }
            );
            if let (false, Some(report)) = (swaps.is_empty(), swap_report.as_mut()) {
                report.rows.push(eval::SwapRow {
                    name: label.clone(),
                    measures: swaps,
                });
            }
            let mut row = summarise(label, &metrics);
            runtime.sort_by(|a, b| a.total_cmp(b));
            row.runtime_ms = Some(runtime[runtime.len() / 2]);
            row.train_minutes = Some(minutes.iter().sum::<f64>() / minutes.len() as f64);
            losses_by_config.push((tokens, row.loss.mean));
            rows.push(row);
        }
    }
    // Decrement with radius: (loss without - loss with) / loss without.
    for row_idx in 0..rows.len() {
        let (tokens, loss) = losses_by_config[row_idx];
        if tokens.radius {
            if let Some((_, without)) = losses_by_config
                .iter()
                .find(|(t, _)| t.design == tokens.design && !t.radius)
            {
                rows[row_idx].decrement_pct = Some(100.0 * (without - loss) / without);
            }
        }
    }
    let n = dataset.n_joints();
    type Interpolation = Box<dyn Fn(&Motion, usize) -> Motion>;
    // The classical curves: SLERP (the paper's baseline), and what the encoder starts from and
    // corrects (its base, with a zero-initialised output layer the untrained model exactly).
    let (angle_share, root_share, cubic_label) = match args.arch.base.base() {
        model::Base::Cubic {
            angle_share,
            root_share,
        } => (
            angle_share,
            root_share,
            "Cubic interpolation (the models' base)",
        ),
        model::Base::None => (0.5, 1.0, "Cubic interpolation"),
    };
    let baselines: [(&str, Interpolation); 3] = [
        ("SLERP baseline", Box::new(eval::slerp_baseline)),
        ("Linear interpolation", Box::new(eval::linear_baseline)),
        (
            cubic_label,
            Box::new(move |m, n| eval::cubic_baseline(m, n, angle_share, root_share)),
        ),
    ];
    for (name, interpolate) in baselines {
        let predictions: Vec<Motion> = splits
            .test
            .iter()
            .map(|&w| interpolate(&Motion::from_dataset(&dataset, w), n))
            .collect();
        let metrics = eval::evaluate(&dataset, &splits.test, &predictions, &position_stats, meter)?;
        rows.push(summarise(name.into(), &[metrics]));
    }
    let protocol = format!(
        "protocol {:?}{}{}{}, {} train / {} validation / {} test windows, {}, {n_seeds} seed(s), d_model {}, {} layers",
        args.protocol,
        args.holdout_character
            .as_ref()
            .map(|c| format!(" (held-out character {c})"))
            .unwrap_or_default(),
        args.test_source
            .as_ref()
            .map(|s| format!(" (test windows of source {s} only)"))
            .unwrap_or_default(),
        args.test_windows
            .as_ref()
            .map(|p| format!(" (the test windows listed in {})", p.display()))
            .unwrap_or_default(),
        splits.train.len(),
        splits.val.len(),
        splits.test.len(),
        if args.protocol == Protocol::Scale {
            format!(
                "{} steps of batch {} (warm-up {}, cosine decay of the learning rate {} to {}x), validation every {} steps, mirror {}, dropout {}, the best validation checkpoint evaluated",
                args.arch.steps,
                args.arch.batch_size,
                args.arch.warmup,
                args.arch.learning_rate,
                args.arch.final_lr_ratio,
                args.arch.eval_every,
                if args.arch.mirror { "on" } else { "off" },
                args.arch.dropout
            )
        } else if args.arch.patience > 0 {
            format!(
                "up to {epochs} epochs (stopping {} epochs after the best validation loss)",
                args.arch.patience
            )
        } else {
            format!("{epochs} epochs")
        },
        args.arch.d_model,
        args.arch.layers,
    )
    .to_lowercase();
    let summary = Summary {
        dataset: name.clone(),
        protocol,
        rows,
        notes: vec![
            "Loss: the paper's depth-weighted L1 on Euler angles (radians) over the 20 masked frames of the test windows; mean ± standard deviation over seeds. Runtime: batch-1 inference per 40-frame sequence on this machine. Position: mean distance of global joint positions; Root: of the root (hips) position alone. Self-penetration: per masked frame, the deepest overlap of limb and body hulls (motion-data's convex hulls of each character, beyond the rest-pose contact), averaged in mm.".into(),
            if args.protocol == Protocol::Scale {
                format!(
                    "Best validation step / steps trained: {}.",
                    trained_epochs.join(", ")
                )
            } else {
                format!(
                    "Best validation epoch / epochs trained: {}.",
                    trained_epochs.join(", ")
                )
            },
            if n_reused > 0 {
                format!(
                    "Total wall time {:.1} min; {n_reused} of {n_runs} runs were reused from earlier training (`--reuse`; their logged epochs took {:.1} min).",
                    started.elapsed().as_secs_f64() / 60.0,
                    reused_seconds / 60.0
                )
            } else {
                format!("Total wall time {:.1} min.", started.elapsed().as_secs_f64() / 60.0)
            },
        ],
    };
    let stem = format!(
        "ablation{suffix}{}{}{}",
        args.test_source
            .as_ref()
            .map(|s| format!("-source-{s}"))
            .unwrap_or_default(),
        args.test_windows
            .as_ref()
            .and_then(|p| p.file_stem())
            .map(|s| format!("-windows-{}", s.to_string_lossy()))
            .unwrap_or_default(),
        if args.quick { "-quick" } else { "" }
    );
    let mut paths = eval::write_tables(&out, &stem, &summary)?;
    let mut markdown = summary.markdown();
    if let Some(report) = &swap_report {
        markdown.push('\n');
        markdown.push_str(&report.markdown());
        let path = out.join(format!("{stem}-swap.json"));
        makehuman::write_atomically(&path, serde_json::to_string_pretty(report)?.as_bytes())?;
        paths.push(path);
    }
    println!("{markdown}");
    if args.results.as_os_str() != "none" {
        crate::results::update_section(&args.results, &format!("{stem}-{name}"), &markdown)?;
        println!("updated {}", args.results.display());
    }
    for path in paths {
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// The characters of the radius-swap report: heavy's test windows predicted with slim's radii.
const SWAP: (&str, &str) = ("heavy", "slim");

/// One model's radius-swap measurements; `predictions` are its predictions of `test`.
fn measure_swap(
    dataset: &motion_data::Dataset,
    pairs: &eval::SwapPairs,
    model: &model::Model,
    test: &[usize],
    predictions: &[Motion],
    position_stats: &PositionStats,
    meter: Option<&dyn eval::PenetrationMeter>,
) -> Result<eval::SwapMeasure> {
    let own = |w: usize| -> Result<Motion> {
        let i = test
            .iter()
            .position(|&t| t == w)
            .ok_or_else(|| anyhow::anyhow!("window {w} is not a test window"))?;
        Ok(predictions[i].clone())
    };
    let heavy: Vec<usize> = pairs.pairs.iter().map(|p| p.0).collect();
    let light: Vec<usize> = pairs.pairs.iter().map(|p| p.1).collect();
    let light_radii = &dataset.manifest.characters[pairs.light].radii_m;
    let swapped_samples: Vec<tokens::Sample> = heavy
        .iter()
        .map(|&w| tokens::Sample {
            radii_m: light_radii,
            ..tokens::Sample::from_dataset(dataset, w)
        })
        .collect();
    let swapped: Vec<Motion> = model
        .predict(&swapped_samples)?
        .into_iter()
        .map(to_motion)
        .collect();
    let own_heavy: Vec<Motion> = heavy.iter().map(|&w| own(w)).collect::<Result<_>>()?;
    let own_light: Vec<Motion> = light.iter().map(|&w| own(w)).collect::<Result<_>>()?;
    let elevation = |windows: &[usize], motions: &[Motion]| -> Result<f64> {
        let mut total = 0.0;
        for (&w, m) in windows.iter().zip(motions) {
            total += eval::arm_elevation_deg(dataset, w, m)?;
        }
        Ok(total / windows.len().max(1) as f64)
    };
    let penetration = |motions: &[Motion]| -> Result<Option<f64>> {
        Ok(eval::evaluate(dataset, &heavy, motions, position_stats, meter)?.penetration_mm)
    };
    Ok(eval::SwapMeasure {
        own_deg: elevation(&heavy, &own_heavy)?,
        swapped_deg: elevation(&heavy, &swapped)?,
        light_deg: elevation(&light, &own_light)?,
        own_penetration_mm: penetration(&own_heavy)?,
        swapped_penetration_mm: penetration(&swapped)?,
    })
}

/// The epoch of the lowest validation loss (the last epoch without validation windows).
fn best_epoch(history: &[model::EpochLog]) -> usize {
    history
        .iter()
        .filter(|h| h.val_loss.is_finite())
        .min_by(|a, b| a.val_loss.total_cmp(&b.val_loss))
        .or(history.last())
        .map_or(0, |h| h.epoch)
}

fn batch1_ms(model: &model::Model, one: &[tokens::Sample]) -> Result<f64> {
    let batch = tokens::make_batch(model.config.model.tokens, &model.config.normalisation, one)?;
    let tensors = model::BatchTensors::new(&batch, model.device())?;
    model.forward(&tensors)?;
    let mut times = Vec::new();
    for _ in 0..20 {
        let start = Instant::now();
        model.forward(&tensors)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    Ok(times[times.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_arch() -> ArchArgs {
        ArchArgs {
            d_model: 16,
            layers: 1,
            heads: 2,
            d_ff: 32,
            batch_size: 8,
            patience: 20,
            learning_rate: 1e-3,
            base: crate::train::BaseArg::Cubic,
            // The synthetic skeleton has no left-right pairs (the mirror is tested on real
            // data in motion-data's tests).
            mirror: false,
            reverse: true,
            dropout: 0.1,
            steps: 30,
            warmup: 5,
            eval_every: 10,
            final_lr_ratio: 0.05,
            stop_at: None,
            val_windows: 1024,
        }
    }

    /// The trainer can still learn: 32 real windows (embedded CMU takes on one body) fitted to
    /// at most 30% of their base's loss in 800 steps. Guards against a recipe or a
    /// kernel change that silently stops the encoder from fitting anything.
    #[test]
    fn the_trainer_overfits_32_real_windows() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut takes = motion_data::list_takes(&root.join("fixtures/mocap/cmu")).unwrap();
        takes.retain(|t| t.id.starts_with("005_"));
        let (character, _) = rig_proxy::load_character(
            &root.join("fixtures/characters/slim.glb"),
            &Default::default(),
        )
        .unwrap();
        let config = motion_data::BuildConfig {
            test_fraction: 0.0,
            ..Default::default()
        };
        let built = motion_data::build(
            &takes,
            &[character],
            &motion_data::JointMap::cmu(),
            &config,
            &|| {},
        )
        .unwrap();
        let dataset = built.plain;
        let windows: Vec<usize> = (0..dataset.n_windows())
            .filter(|&w| dataset.split_of(w) == motion_data::Split::Train)
            .take(32)
            .collect();
        assert_eq!(windows.len(), 32);
        let splits = crate::train::Splits {
            train: windows.clone(),
            val: windows,
            test: Vec::new(),
        };
        let dir = tempfile::tempdir().unwrap();
        let spec = RunSpec {
            dataset: &dataset,
            splits: &splits,
            tokens: TokenConfig {
                design: TokenDesign::TimeBone,
                radius: true,
            },
            seed: 0,
            epochs: 1,
            arch: ArchArgs {
                d_model: 64,
                layers: 2,
                heads: 4,
                d_ff: 128,
                batch_size: 32,
                mirror: false,
                reverse: false,
                dropout: 0.0,
                steps: 800,
                warmup: 20,
                eval_every: 800,
                final_lr_ratio: 0.05,
                ..tiny_arch()
            },
            out: dir.path().to_path_buf(),
            resume: false,
            label: "overfit".into(),
            protocol: Protocol::Scale,
        };
        let result = train_run(&spec).unwrap();
        let base = result.history[0].val_loss;
        let fitted = result.history.last().unwrap().val_loss;
        assert!(
            fitted <= 0.3 * base,
            "32 windows fitted to {fitted} against their base's {base}"
        );
    }

    #[test]
    fn a_scale_run_interrupted_and_resumed_ends_where_an_uninterrupted_one_does() {
        let dataset = eval::synthetic_dataset(8, 3);
        let splits = make_splits(&dataset, Protocol::Scale, None).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let tokens = TokenConfig {
            design: TokenDesign::TimeBone,
            radius: true,
        };
        let arch = ArchArgs {
            reverse: false,
            ..tiny_arch()
        };
        let spec = |out: &str, stop_at: Option<usize>, resume: bool| RunSpec {
            dataset: &dataset,
            splits: &splits,
            tokens,
            seed: 3,
            epochs: 1,
            arch: ArchArgs {
                stop_at,
                ..arch.clone()
            },
            out: dir.path().join(out),
            resume,
            label: "scale".into(),
            protocol: Protocol::Scale,
        };
        let whole = train_run(&spec("whole", None, false)).unwrap();
        let first = train_run(&spec("split", Some(17), false)).unwrap();
        assert_eq!(first.history.last().unwrap().epoch, 17);
        let resumed = train_run(&spec("split", None, true)).unwrap();
        // Step 0 is the base; the schedule and the batches depend only on the step.
        assert_eq!(whole.history[0].epoch, 0);
        assert_eq!(whole.history.last().unwrap().epoch, 30);
        let last = |h: &[model::EpochLog]| h.last().unwrap().val_loss;
        assert_eq!(last(&whole.history), last(&resumed.history));
        let log = std::fs::read_to_string(dir.path().join("whole/log.csv")).unwrap();
        assert!(log.starts_with("step,"), "{log}");
        assert_eq!(log.lines().count(), 1 + 4, "{log}");
        assert!(dir.path().join("whole/curves.png").exists());
    }

    #[test]
    fn a_tiny_ablation_writes_its_tables() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("synthetic");
        eval::synthetic_dataset(8, 2).write(&data).unwrap();
        let args = Args {
            dataset: data.clone(),
            characters: PathBuf::from("fixtures/characters"),
            protocol: Protocol::Full,
            epochs: Some(2),
            seeds: Some(2),
            designs: vec![TokenDesign::One, TokenDesign::TimeBone],
            holdout_character: None,
            test_source: None,
            test_windows: None,
            quick: false,
            reuse: false,
            results: dir.path().join("RESULTS.md"),
            out: Some(dir.path().join("results")),
            runs: Some(dir.path().join("runs")),
            arch: tiny_arch(),
        };
        run(args).unwrap();
        let md = std::fs::read_to_string(dir.path().join("results/ablation-full.md")).unwrap();
        assert!(
            md.contains("| One-token + radius |") && md.contains("SLERP baseline"),
            "{md}"
        );
        let csv = std::fs::read_to_string(dir.path().join("results/ablation-full.csv")).unwrap();
        assert_eq!(
            csv.lines().count(),
            1 + 4 + 3,
            "header, 4 models, 3 baselines"
        );
        assert!(dir
            .path()
            .join("results/curves-one-radius-full.png")
            .exists());
        let results = std::fs::read_to_string(dir.path().join("RESULTS.md")).unwrap();
        assert!(results.contains("BEGIN ablation-full-synthetic"));
        // The swap report: a row per configuration with radius, measured on heavy's windows.
        assert!(results.contains("Radius swap ("), "{results}");
        assert!(results.contains("| One-token + radius | "), "{results}");
        let swap: eval::SwapReport = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("results/ablation-full-swap.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(swap.rows.len(), 2);
        assert!(swap.rows.iter().all(|r| r.measures.len() == 2
            && r.measures
                .iter()
                .all(|m| m.own_deg.is_finite() && m.swapped_deg.is_finite())));
        let log =
            std::fs::read_to_string(dir.path().join("runs/one-radius-seed1/log.csv")).unwrap();
        assert_eq!(log.lines().count(), 3);
    }

    #[test]
    fn early_stopping_counts_epochs_since_the_best_validation_loss() {
        let log = |val: &[f32]| -> Vec<model::EpochLog> {
            val.iter()
                .enumerate()
                .map(|(i, &v)| model::EpochLog {
                    epoch: i + 1,
                    train_loss: 1.0,
                    val_loss: v,
                    seconds: 0.0,
                })
                .collect()
        };
        let history = log(&[0.5, 0.3, 0.4, 0.35, 0.3]);
        // Best at epoch 2 (a tie later is not an improvement): 3 epochs since.
        assert!(crate::train::stopped_early(&history, 3));
        assert!(!crate::train::stopped_early(&history, 4));
        assert!(!crate::train::stopped_early(&history, 0));
        assert_eq!(best_epoch(&history), 2);
        assert!(!crate::train::stopped_early(&log(&[f32::NAN; 5]), 1));
        assert_eq!(best_epoch(&log(&[f32::NAN; 5])), 5);
    }

    #[test]
    fn holdout_and_resume_and_mismatch() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("synthetic");
        let dataset = eval::synthetic_dataset(8, 2);
        dataset.write(&data).unwrap();
        let splits = make_splits(&dataset, Protocol::Paper, Some("heavy")).unwrap();
        assert!(splits.test.iter().all(|&w| dataset.character[w] == 1));
        assert!(splits
            .train
            .iter()
            .chain(&splits.val)
            .all(|&w| dataset.character[w] == 0));
        assert!(make_splits(&dataset, Protocol::Full, Some("nobody")).is_err());
        let full = make_splits(&dataset, Protocol::Full, None).unwrap();
        assert!(!full.val.is_empty() && full.train.len() > splits.train.len());
        let out = dir.path().join("run");
        let mut train_args = crate::train::Args {
            dataset: data.clone(),
            design: TokenDesign::Bone,
            radius: true,
            seed: 0,
            out: out.clone(),
            epochs: 1,
            protocol: Protocol::Full,
            holdout_character: None,
            resume: false,
            arch: tiny_arch(),
        };
        crate::train::run(train_args.clone_for_test()).unwrap();
        train_args.epochs = 2;
        train_args.resume = true;
        crate::train::run(train_args.clone_for_test()).unwrap();
        let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
        assert_eq!(log.lines().count(), 3, "{log}");
        train_args.radius = false;
        let err = crate::train::run(train_args.clone_for_test()).unwrap_err();
        assert!(format!("{err:#}").contains("bone-radius"), "{err:#}");
        let missing = load_dataset(&dir.path().join("nothing")).unwrap_err();
        assert!(missing.to_string().contains("cargo xtask dataset"));
    }
}

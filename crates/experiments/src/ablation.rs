//! The paper's ablation: three designs, radius off and on, several seeds; Table 1 plus the
//! baselines and the other metrics, and the radius-swap report.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Result};
use eval::{MeanStd, Metrics, Motion, PositionStats, Summary, SummaryRow};
use tokens::{TokenConfig, TokenDesign};

use crate::data::{load_dataset_for_speed, samples};
use crate::run::{best_epoch, finished_run, train_run, Progress, RunSpec};
use crate::{Protocol, Schedule, TrainOptions};

/// What to run.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Dataset folder.
    pub dataset: PathBuf,
    /// Folder of the dataset's character `.glb` files (for the self-penetration metric).
    pub characters: PathBuf,
    /// Which windows and loop, with the options only that protocol takes.
    pub schedule: Schedule,
    /// Seeds per configuration.
    pub seeds: usize,
    /// Designs whose seed count differs from `seeds`.
    pub seeds_of: Vec<(TokenDesign, usize)>,
    /// Designs (empty: all three).
    pub designs: Vec<TokenDesign>,
    /// Only the models with (`Some(true)`) or without (`Some(false)`) radius; `None`: both.
    pub radius: Option<bool>,
    /// Train on the other characters and test on this one.
    pub holdout_character: Option<String>,
    /// Train on every source but this one and test on its test windows (leave one source out).
    pub leave_out_source: Option<String>,
    /// Report on the test windows of this source only.
    pub test_source: Option<String>,
    /// Report on the test windows of this character only (training is unchanged: with
    /// `--reuse`, how models trained on every body do on the one a held-out run tests on).
    pub test_character: Option<String>,
    /// Report on the test windows listed in this file only (`take character start` per line).
    pub test_windows: Option<PathBuf>,
    /// The radius swap's bodies: the heavy one's test windows predicted with the light one's
    /// radii (default [`SWAP`], the paper's heavy and slim).
    pub swap: (String, String),
    /// Names the tables `-quick`.
    pub quick: bool,
    /// Reuse runs already trained (and continue interrupted scale runs).
    pub reuse: bool,
    /// Folder of the tables (default `results/<dataset name>`).
    pub out: Option<PathBuf>,
    /// Folder of the run checkpoints (default `runs/ablation-<dataset name><suffix>`).
    pub runs: Option<PathBuf>,
    /// Architecture and training options of every run.
    pub options: TrainOptions,
}

impl Plan {
    /// The seeds of one design.
    pub fn seeds_for(&self, design: TokenDesign) -> usize {
        self.seeds_of
            .iter()
            .rev()
            .find(|(d, _)| *d == design)
            .map_or(self.seeds, |&(_, n)| n)
    }
}

/// What the ablation measured and wrote.
pub struct Report {
    /// The table.
    pub summary: Summary,
    /// The radius-swap report, when the dataset has its characters.
    pub swap: Option<eval::SwapReport>,
    /// Position error and penetration per test body, when the test windows hold two or more.
    pub bodies: Option<eval::BodyReport>,
    /// Table and swap report as Markdown.
    pub markdown: String,
    /// The name of the generated RESULTS.md section it belongs in.
    pub section: String,
    /// The files written.
    pub paths: Vec<PathBuf>,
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

/// Runs the ablation: trains (or reuses) every configuration, evaluates it on the test windows
/// beside the interpolation baselines, and writes the tables (`<stem>.json`, `.csv`, `.md`, the
/// swap report and the loss curves) to the plan's output folder.
pub fn run(plan: &Plan, progress: &dyn Progress) -> Result<Report> {
    let args = plan;
    let dataset = load_dataset_for_speed(&args.dataset, args.schedule.speed())?;
    let meter = match crate::meter::HullMeter::for_dataset(&dataset, &args.characters) {
        Ok(meter) => Some(meter),
        Err(err) => {
            progress.note(&format!(
                "note: the self-penetration metric is left out: {err:#}"
            ));
            None
        }
    };
    let meter = meter.as_ref().map(|m| m as &dyn eval::PenetrationMeter);
    let name = args
        .dataset
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| dataset.manifest.variant.clone());
    let no_epochs = args.schedule.epochs().is_some_and(|e| e.epochs == 0);
    if args.seeds == 0 || no_epochs || args.seeds_of.iter().any(|&(_, n)| n == 0) {
        bail!("--seeds and --epochs must be at least 1");
    }
    let designs = if args.designs.is_empty() {
        TokenDesign::ALL.to_vec()
    } else {
        args.designs.clone()
    };
    let splits = plan_splits(args, &dataset)?;
    let suffix = suffix_of(args);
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
    let swap_pairs = match eval::SwapPairs::find(&dataset, &splits.test, &args.swap.0, &args.swap.1)
    {
        Ok(pairs) => Some(pairs),
        Err(err) => {
            progress.note(&format!("note: the radius-swap report is left out: {err}"));
            None
        }
    };
    let mut swap_report = match &swap_pairs {
        Some(pairs) => Some(eval::SwapReport::new(&dataset, pairs)?),
        None => None,
    };
    let groups = Some(eval::BodyGroups::of(&dataset, &splits.test)).filter(|g| g.len() >= 2);
    let mut body_rows = Vec::new();
    let bench = Bench {
        args,
        dataset: &dataset,
        splits: &splits,
        runs: &runs,
        out: &out,
        suffix: &suffix,
        test_samples: &test_samples,
        position_stats: &position_stats,
        meter,
        swap_pairs: swap_pairs.as_ref(),
        groups: groups.as_ref(),
        progress,
    };
    let mut tally = Tally::default();
    let mut rows = Vec::new();
    let mut losses_by_config = Vec::new();
    for &design in &designs {
        for radius in [false, true]
            .into_iter()
            .filter(|&r| args.radius.is_none_or(|only| only == r))
        {
            let tokens = TokenConfig { design, radius };
            let (label, row, swaps, bodies) = bench.configuration(tokens, &mut tally)?;
            body_rows.extend(bodies);
            if let (false, Some(report)) = (swaps.is_empty(), swap_report.as_mut()) {
                report.rows.push(eval::SwapRow {
                    name: label,
                    measures: swaps,
                });
            }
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
    let (curves, curve_bodies) = baseline_rows(
        args,
        &dataset,
        &splits,
        &position_stats,
        meter,
        groups.as_ref(),
    )?;
    rows.extend(curves);
    body_rows.extend(curve_bodies);
    let protocol = protocol_text(args, &splits, &designs);
    let summary = Summary {
        dataset: name.clone(),
        protocol,
        rows,
        notes: notes(args, &tally, started),
    };
    let stem = stem_of(args, &suffix);
    let mut paths = eval::write_tables(&out, &stem, &summary)?;
    let mut markdown = summary.markdown();
    if let Some(report) = &swap_report {
        let path = out.join(format!("{stem}-swap.json"));
        attach(&mut markdown, &mut paths, report.markdown(), path, report)?;
    }
    let bodies = groups.map(|g| eval::BodyReport {
        bodies: g.bodies(&dataset),
        rows: body_rows,
    });
    if let Some(report) = &bodies {
        let path = out.join(format!("{stem}-bodies.json"));
        attach(&mut markdown, &mut paths, report.markdown(), path, report)?;
    }
    Ok(Report {
        summary,
        swap: swap_report,
        bodies,
        markdown,
        section: format!("{stem}-{name}"),
        paths,
    })
}

/// What every configuration of one ablation is trained and measured with.
struct Bench<'a> {
    args: &'a Plan,
    dataset: &'a motion_data::Dataset,
    splits: &'a crate::Splits,
    runs: &'a std::path::Path,
    out: &'a std::path::Path,
    suffix: &'a str,
    test_samples: &'a [tokens::Sample<'a>],
    position_stats: &'a PositionStats,
    meter: Option<&'a dyn eval::PenetrationMeter>,
    swap_pairs: Option<&'a eval::SwapPairs>,
    groups: Option<&'a eval::BodyGroups>,
    progress: &'a dyn Progress,
}

/// The runs of one ablation, counted for its notes.
#[derive(Default)]
struct Tally {
    n_runs: usize,
    n_reused: usize,
    reused_seconds: f64,
    /// Per run: its name, best epoch (or step) and the last one trained.
    trained_epochs: Vec<String>,
}

impl Bench<'_> {
    /// Trains (or reuses) every seed of `tokens`, measures each on the test windows (and the
    /// radius swap, with radius), draws the loss curves; returns the row's label, the row, the
    /// swap measures and the row per test body (with two or more bodies).
    fn configuration(
        &self,
        tokens: TokenConfig,
        tally: &mut Tally,
    ) -> Result<(
        String,
        SummaryRow,
        Vec<eval::SwapMeasure>,
        Option<eval::BodyRow>,
    )> {
        let Bench {
            args,
            dataset,
            splits,
            runs,
            out,
            suffix,
            test_samples,
            position_stats,
            meter,
            swap_pairs,
            groups,
            progress,
        } = *self;
        let (design, radius) = (tokens.design, tokens.radius);
        let mut metrics = Vec::new();
        let mut curves = Vec::new();
        let mut runtime = Vec::new();
        let mut minutes = Vec::new();
        let mut swaps = Vec::new();
        let mut per_body = Vec::new();
        for seed in 0..args.seeds_for(design) as u64 {
            let spec = RunSpec {
                dataset,
                splits,
                tokens,
                seed,
                options: args.options.clone(),
                schedule: args.schedule.clone(),
                // bf16 runs live beside the fp32 ones, so `--reuse` never mixes them.
                out: runs.join(format!(
                    "{}-seed{seed}{}",
                    tokens.name(),
                    match args.options.precision {
                        kernels::Precision::Fp32 => "",
                        kernels::Precision::Bf16 => "-bf16",
                    }
                )),
                resume: false,
                label: format!("{} s{seed}", tokens.name()),
            };
            tally.n_runs += 1;
            let result = match finished_run(&spec).filter(|_| args.reuse) {
                Some(result) => {
                    progress.note(&format!("reusing {}", spec.out.display()));
                    tally.n_reused += 1;
                    tally.reused_seconds += result.seconds;
                    result
                }
                None => {
                    // An interrupted scale run continues from its last checkpoint.
                    let resumable = args.schedule.scale().is_some()
                        && args.reuse
                        && spec.out.join("last").join(training::TRAINER_FILE).exists();
                    train_run(
                        &RunSpec {
                            resume: resumable,
                            ..spec
                        },
                        progress,
                    )?
                }
            };
            minutes.push(result.seconds / 60.0);
            tally.trained_epochs.push(format!(
                "{} s{seed} {}/{}",
                tokens.name(),
                best_epoch(&result.history),
                result.history.last().map_or(0, |h| h.epoch)
            ));
            let predictions: Vec<Motion> = result
                .best
                .predict(test_samples)?
                .into_iter()
                .map(to_motion)
                .collect();
            metrics.push(eval::evaluate(
                dataset,
                &splits.test,
                &predictions,
                position_stats,
                meter,
            )?);
            if let Some(groups) = groups {
                per_body.push(groups.evaluate(
                    dataset,
                    &splits.test,
                    &predictions,
                    position_stats,
                    meter,
                )?);
            }
            if let (true, Some(pairs)) = (radius, swap_pairs) {
                swaps.push(measure_swap(
                    dataset,
                    pairs,
                    &result.best,
                    &splits.test,
                    &predictions,
                    position_stats,
                    meter,
                )?);
            }
            runtime.push(batch1_ms(&result.best, &test_samples[..1])?);
            curves.extend(crate::run::loss_series(
                &result.history,
                &format!("S{seed} TRAIN"),
                &format!("S{seed} VAL"),
            ));
        }
        pictures::plot_loss_curves(
            &out.join(format!("curves-{}{suffix}.png", tokens.name())),
            &tokens.name().to_uppercase(),
            &curves,
        )?;
        let label = format!(
            "{}{}",
            design.paper_name(),
            if radius { " + radius" } else { "" }
        );
        let mut row = summarise(label.clone(), &metrics);
        runtime.sort_by(|a, b| a.total_cmp(b));
        row.runtime_ms = Some(runtime[runtime.len() / 2]);
        row.train_minutes = Some(minutes.iter().sum::<f64>() / minutes.len() as f64);
        let bodies = groups.map(|_| eval::BodyRow::of_seeds(label.clone(), &per_body));
        Ok((label, row, swaps, bodies))
    }
}

/// The tables' and runs' suffix for other protocols, a held-out character or a left-out source.
fn suffix_of(args: &Plan) -> String {
    format!(
        "{}{}",
        match args.schedule.protocol() {
            Protocol::Full => "-full",
            Protocol::Scale => "-scale",
            Protocol::Paper => "",
        },
        args.holdout_character
            .as_ref()
            .map(|c| format!("-holdout-{c}"))
            .unwrap_or_default()
            + &args
                .leave_out_source
                .as_ref()
                .map(|s| format!("-without-{s}"))
                .unwrap_or_default()
    )
}

/// The classical curves' rows: SLERP (the paper's baseline), linear, and the cubic curve the
/// encoder starts from and corrects (its base; with a zero-initialised output layer the
/// untrained model exactly); with body groups, their rows per body and the ground truth's.
fn baseline_rows(
    args: &Plan,
    dataset: &motion_data::Dataset,
    splits: &crate::Splits,
    position_stats: &PositionStats,
    meter: Option<&dyn eval::PenetrationMeter>,
    groups: Option<&eval::BodyGroups>,
) -> Result<(Vec<SummaryRow>, Vec<eval::BodyRow>)> {
    let mut rows = Vec::new();
    let mut body_rows = Vec::new();
    let n = dataset.n_joints();
    type Interpolation = Box<dyn Fn(&Motion, usize) -> Motion>;
    let (angle_share, root_share, cubic_label) = match args.options.base.base() {
        model::Base::Hermite {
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
            .map(|&w| interpolate(&Motion::from_dataset(dataset, w), n))
            .collect();
        let metrics = eval::evaluate(dataset, &splits.test, &predictions, position_stats, meter)?;
        rows.push(summarise(name.into(), &[metrics]));
        if let Some(groups) = groups {
            let per_body =
                groups.evaluate(dataset, &splits.test, &predictions, position_stats, meter)?;
            body_rows.push(eval::BodyRow::of_seeds(name.into(), &[per_body]));
        }
    }
    if let Some(groups) = groups {
        let truth: Vec<Motion> = splits
            .test
            .iter()
            .map(|&w| Motion::from_dataset(dataset, w))
            .collect();
        let per_body = groups.evaluate(dataset, &splits.test, &truth, position_stats, meter)?;
        body_rows.push(eval::BodyRow::of_seeds(eval::TRUTH_ROW.into(), &[per_body]));
    }
    Ok((rows, body_rows))
}

/// The table's notes: what each column measures, the best epoch (or step) of every run, the wall
/// time and the runs reused.
fn notes(args: &Plan, tally: &Tally, started: Instant) -> Vec<String> {
    vec![
        "Loss: the paper's depth-weighted L1 on Euler angles (radians) over the 20 masked frames of the test windows; mean ± standard deviation over seeds. Runtime: batch-1 inference per 40-frame sequence on this machine. Position: mean distance of global joint positions; Root: of the root (hips) position alone. Self-penetration: per masked frame, the deepest overlap of limb and body hulls (motion-data's convex hulls of each character, beyond the rest-pose contact), averaged in mm.".into(),
        if args.schedule.scale().is_some() {
            format!(
                "Best validation step / steps trained: {}.",
                tally.trained_epochs.join(", ")
            )
        } else {
            format!(
                "Best validation epoch / epochs trained: {}.",
                tally.trained_epochs.join(", ")
            )
        },
        if tally.n_reused > 0 {
            format!(
                "Total wall time {:.1} min; {} of {} runs were reused from earlier training (`--reuse`; their logged epochs took {:.1} min).",
                started.elapsed().as_secs_f64() / 60.0,
                tally.n_reused,
                tally.n_runs,
                tally.reused_seconds / 60.0
            )
        } else {
            format!("Total wall time {:.1} min.", started.elapsed().as_secs_f64() / 60.0)
        },
    ]
}

/// A report beside the table: its markdown after the table's, its JSON written to `path`.
fn attach(
    markdown: &mut String,
    paths: &mut Vec<PathBuf>,
    text: String,
    path: PathBuf,
    report: &impl serde::Serialize,
) -> Result<()> {
    markdown.push('\n');
    markdown.push_str(&text);
    makehuman::write_atomically(&path, serde_json::to_string_pretty(report)?.as_bytes())?;
    paths.push(path);
    Ok(())
}

/// The tables' file stem: the suffix, then the test windows' narrowing and the quick flag.
fn stem_of(args: &Plan, suffix: &str) -> String {
    format!(
        "ablation{suffix}{}{}{}{}",
        args.test_source
            .as_ref()
            .map(|s| format!("-source-{s}"))
            .unwrap_or_default(),
        args.test_character
            .as_ref()
            .map(|c| format!("-character-{c}"))
            .unwrap_or_default(),
        args.test_windows
            .as_ref()
            .and_then(|p| p.file_stem())
            .map(|s| format!("-windows-{}", s.to_string_lossy()))
            .unwrap_or_default(),
        if args.quick { "-quick" } else { "" }
    )
}

/// The plan's splits: its protocol's, less a held-out character or a left-out source, the
/// validation windows thinned at scale, the test windows narrowed to a source, a character or a
/// listed few.
fn plan_splits(args: &Plan, dataset: &motion_data::Dataset) -> Result<crate::Splits> {
    let mut splits = crate::data::make_splits_leaving_out(
        dataset,
        args.schedule.protocol(),
        args.holdout_character.as_deref(),
        args.leave_out_source.as_deref(),
    )?;
    if let Schedule::Scale(scale) = &args.schedule {
        splits.val = crate::data::thin_out(&splits.val, scale.val_windows);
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
    if let Some(name) = &args.test_character {
        let Some(c) = dataset
            .manifest
            .characters
            .iter()
            .position(|c| &c.name == name)
        else {
            bail!("--test-character {name}: the dataset has no character of that name");
        };
        splits.test.retain(|&w| dataset.character[w] as usize == c);
    }
    if let Some(path) = &args.test_windows {
        crate::WindowList::read(path)?.retain_listed(dataset, &mut splits.test);
    }
    if splits.test.is_empty() {
        bail!("the dataset has no test windows for this protocol");
    }
    Ok(splits)
}

/// The table's protocol line: windows, budget, recipe and departures of the plan.
fn protocol_text(args: &Plan, splits: &crate::Splits, designs: &[TokenDesign]) -> String {
    let n_seeds = args.seeds;
    let seeds_text = if args.seeds_of.is_empty() {
        format!("{n_seeds} seed(s)")
    } else {
        let overrides: Vec<String> = designs
            .iter()
            .map(|&d| format!("{} {}", d.paper_name(), args.seeds_for(d)))
            .collect();
        format!("seeds per design: {}", overrides.join(", "))
    };
    format!(
        "protocol {:?}{}{}{}{}, {} train / {} validation / {} test windows, {}, {}, d_model {}, {} layers",
        args.schedule.protocol(),
        args.holdout_character
            .as_ref()
            .map(|c| format!(" (held-out character {c})"))
            .unwrap_or_default()
            + &args
                .leave_out_source
                .as_ref()
                .map(|s| format!(" (source {s} left out of training, its test windows tested)"))
                .unwrap_or_default(),
        args.test_source
            .as_ref()
            .map(|s| format!(" (test windows of source {s} only)"))
            .unwrap_or_default(),
        args.test_character
            .as_ref()
            .map(|c| format!(" (test windows of character {c} only)"))
            .unwrap_or_default(),
        args.test_windows
            .as_ref()
            .map(|p| format!(" (the test windows listed in {})", p.display()))
            .unwrap_or_default(),
        splits.train.len(),
        splits.val.len(),
        splits.test.len(),
        budget_text(args),
        seeds_text,
        args.options.d_model,
        args.options.layers,
    )
    .to_lowercase()
}

/// The protocol line's budget and recipe.
fn budget_text(args: &Plan) -> String {
    let o = &args.options;
    match &args.schedule {
        Schedule::Scale(scale) => format!(
            "{} steps of batch {} (warm-up {}, cosine decay of the learning rate {} to {}x), validation every {} steps, mirror {}, dropout {}, base {}{}{}{}{}{}{}, the best validation checkpoint evaluated",
            scale.steps,
            o.batch_size,
            scale.warmup,
            o.learning_rate,
            scale.final_lr_ratio,
            scale.eval_every,
            if o.mirror { "on" } else { "off" },
            o.dropout,
            match o.base {
                crate::BaseChoice::None => "none",
                crate::BaseChoice::Linear => "linear",
                crate::BaseChoice::Cubic => "cubic",
            },
            if scale.position_loss > 0.0 {
                format!(
                    ", position loss {} x mean joint distance (m)",
                    scale.position_loss
                )
            } else {
                String::new()
            },
            if o.radius_input.is_absolute() {
                String::new()
            } else {
                ", radius inputs: radius over bone length".to_string()
            },
            if o.framing.is_world() {
                ""
            } else {
                ", windows in their heading frame"
            },
            if scale.speed.is_recorded() {
                String::new()
            } else {
                format!(
                    ", each window read at {} to {} times its recorded speed",
                    scale.speed.slowest, scale.speed.fastest
                )
            },
            match scale.sampling {
                crate::Sampling::Windows => "",
                crate::Sampling::Sources => ", batches drawn evenly over the sources",
            },
            if o.std_floor_deg > 0.0 {
                format!(
                    ", angle statistics' standard deviations at least {} deg",
                    o.std_floor_deg
                )
            } else {
                String::new()
            }
        ),
        Schedule::Paper(e) | Schedule::Full(e) if e.patience > 0 => format!(
            "up to {} epochs (stopping {} epochs after the best validation loss)",
            e.epochs, e.patience
        ),
        Schedule::Paper(e) | Schedule::Full(e) => format!("{} epochs", e.epochs),
    }
}

/// The characters of the radius-swap report unless a plan names others: heavy's test windows
/// predicted with slim's radii.
pub const SWAP: (&str, &str) = ("heavy", "slim");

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

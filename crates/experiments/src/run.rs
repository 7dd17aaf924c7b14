//! One training run: augmentation, the epoch loop with early stopping, the scale protocol's step
//! loop, checkpoints, the CSV log and the loss curves.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::Device;
use model::{CheckpointConfig, Config, Model};
use motion_data::Dataset;
use tokens::{Normalisation, Sample, TokenConfig};
use training::{EpochLog, TrainConfig, Trainer};

use crate::data::{samples, thin_out, Splits};
use crate::{Schedule, TrainOptions};

/// What a long computation reports as it goes (the command line draws a progress bar; a library
/// user may ignore it: [`Silent`]).
pub trait Progress {
    /// A new phase of `total` steps begins.
    fn start(&self, _label: &str, _total: u64) {}
    /// One step of the phase is done.
    fn step(&self, _message: &str) {}
    /// The phase is over.
    fn finish(&self) {}
    /// A line for the user (a run reused, a metric left out).
    fn note(&self, _text: &str) {}
}

/// Reports nothing.
pub struct Silent;

impl Progress for Silent {}

/// Everything one training run needs.
pub struct RunSpec<'a> {
    /// The dataset.
    pub dataset: &'a Dataset,
    /// Its splits.
    pub splits: &'a Splits,
    /// Token design and radius.
    pub tokens: TokenConfig,
    /// Seed.
    pub seed: u64,
    /// Architecture and training options.
    pub options: TrainOptions,
    /// The protocol: epochs or a step budget, with its own options.
    pub schedule: Schedule,
    /// Output folder (log.csv, best/, last/, curves.png).
    pub out: PathBuf,
    /// Continue from `out/last`.
    pub resume: bool,
    /// Label of the progress reports.
    pub label: String,
}

/// What a run leaves behind.
pub struct RunResult {
    /// The model of the best validation epoch (the last one without validation windows).
    pub best: Model,
    /// The log.
    pub history: Vec<EpochLog>,
    /// Wall time of this invocation's training, seconds.
    pub seconds: f64,
}

/// Trains one configuration.
pub fn train_run(spec: &RunSpec, progress: &dyn Progress) -> Result<RunResult> {
    let device = Device::Cpu;
    // The products' precision is the process's; a run asks for its own.
    let precision = kernels::set_precision(spec.options.precision);
    if precision != spec.options.precision {
        progress.note(&format!(
            "{} products need AMX bf16, which this machine does not offer: training in {}",
            spec.options.precision.name(),
            precision.name()
        ));
    }
    check_options(spec)?;
    let dataset = spec.dataset;
    let scale = spec.schedule.scale().is_some();
    // The scale protocol draws its batches from the splits directly; its statistics come from
    // up to 20,000 training windows (and their mirror images), so only the epoch protocols
    // list every training window.
    let stats_windows = thin_out(&spec.splits.train, 20_000);
    let augmented = augmentation(spec, &stats_windows)?;
    let mut train = samples(
        dataset,
        if scale {
            &stats_windows
        } else {
            &spec.splits.train
        },
    );
    for (w, (euler, root)) in &augmented {
        let mut sample = Sample::from_dataset(dataset, *w);
        sample.euler = euler;
        sample.root = root;
        train.push(sample);
    }
    let val = samples(dataset, &spec.splits.val);
    let trainer = if spec.resume {
        resumed_trainer(spec, &device)?
    } else {
        fresh_trainer(spec, &train, &device)?
    };
    match &spec.schedule {
        Schedule::Scale(scale) => {
            drop(train);
            train_scale(spec, scale, trainer, &val, &device, progress)
        }
        Schedule::Paper(epochs) | Schedule::Full(epochs) => {
            train_epochs(spec, epochs, trainer, &train, &val, &device, progress)
        }
    }
}

/// Options that the dataset's layout cannot honour, refused before anything is read (those
/// that only one protocol takes are carried by its [`Schedule`]).
fn check_options(spec: &RunSpec) -> Result<()> {
    if !spec.schedule.speed().is_recorded()
        && spec.dataset.manifest.layout != motion_data::Layout::Sequences
        && spec.dataset.sequences.is_none()
    {
        bail!(
            "speed augmentation (--speed) reads frames outside each window, which a dataset in the windows layout does not keep: build it with layout = \"sequences\""
        );
    }
    Ok(())
}

/// An extra training window: the window it is made from, its Euler angles and root positions.
type Augmented = (usize, (Vec<f32>, Vec<f32>));

/// The extra training windows. The left-right mirror image of every training window
/// (`motion_data::mirror_window`; exact for these symmetric characters) and, with `--reverse`,
/// each of those played backwards (`motion_data::reverse_window`). The scale protocol mirrors on
/// the fly, so there only `stats_windows`' images are made, for the input statistics.
fn augmentation(spec: &RunSpec, stats_windows: &[usize]) -> Result<Vec<Augmented>> {
    let dataset = spec.dataset;
    let scale = spec.schedule.scale().is_some();
    let mut augmented: Vec<Augmented> = Vec::new();
    if spec.options.mirror {
        let map = motion_data::mirror_map(&dataset.manifest.joints)
            .context("mirror augmentation (train without it with --mirror off)")?;
        let mirrored = if scale {
            stats_windows
        } else {
            &spec.splits.train
        };
        for &w in mirrored {
            augmented.push((
                w,
                motion_data::mirror_window(dataset.window_euler(w), dataset.window_root(w), &map),
            ));
        }
    }
    if spec.schedule.reverse() {
        let reversed: Vec<Augmented> = spec
            .splits
            .train
            .iter()
            .map(|&w| (w, (dataset.window_euler(w), dataset.window_root(w))))
            .chain(
                augmented
                    .iter()
                    .map(|(w, (euler, root))| (*w, (&euler[..], &root[..]))),
            )
            .map(|(w, (euler, root))| (w, motion_data::reverse_window(euler, root)))
            .collect();
        augmented.extend(reversed);
    }
    Ok(augmented)
}

/// The trainer of an interrupted run, from its `last` checkpoint, checked against this run's
/// joints, tokens and recipe.
fn resumed_trainer(spec: &RunSpec, device: &Device) -> Result<Trainer> {
    let last_dir = spec.out.join("last");
    let trainer = Trainer::resume(&last_dir, device)
        .with_context(|| format!("resuming from {}", last_dir.display()))?;
    trainer
        .config()
        .check_compatible(&joint_names_of(spec.dataset), Some(spec.tokens))
        .with_context(|| {
            format!(
                "resuming {} on {}",
                last_dir.display(),
                spec.dataset.manifest.variant
            )
        })?;
    // Everything else that decides the training, the radius input among it (the folder's
    // recipe.json, or for a folder from before recipes what its checkpoint records).
    crate::recipe::check(spec)?;
    Ok(trainer)
}

fn joint_names_of(dataset: &motion_data::Dataset) -> Vec<String> {
    dataset
        .manifest
        .joints
        .iter()
        .map(|j| j.name.clone())
        .collect()
}

/// A new trainer: the input statistics from `train`, the model's configuration, the recipe
/// written and the untrained state saved as `last`.
fn fresh_trainer(spec: &RunSpec, train: &[Sample], device: &Device) -> Result<Trainer> {
    let dataset = spec.dataset;
    let normalisation =
        Normalisation::from_samples_framed(train, spec.options.radius_input, spec.options.framing)?
            .with_angle_floor(spec.options.std_floor_deg.to_radians());
    let config = CheckpointConfig {
        model: Config {
            d_model: spec.options.d_model,
            n_layers: spec.options.layers,
            n_heads: spec.options.heads,
            d_ff: spec.options.d_ff,
            dropout: spec.options.dropout,
            base: spec.options.base.base(),
            relative_input: spec.options.relative_input,
            ..Config::paper(spec.tokens, dataset.n_joints())
        },
        normalisation,
        joint_names: joint_names_of(dataset),
        joint_depths: dataset.manifest.joints.iter().map(|j| j.depth).collect(),
        dataset: dataset.manifest.variant.clone(),
        seed: spec.seed,
        morphology_range: training_morphology_range(spec),
        data_protocol: (!dataset.manifest.protocol.is_v1())
            .then(|| dataset.manifest.protocol.number()),
    };
    let position_loss = spec.schedule.position_loss();
    let train_config = TrainConfig {
        seed: spec.seed,
        batch_size: spec.options.batch_size,
        learning_rate: spec.options.learning_rate,
        zero_head: true,
        position_loss: (position_loss != 0.0).then(|| training::fk::PositionLoss {
            weight: position_loss,
            parents: dataset.manifest.joints.iter().map(|j| j.parent).collect(),
        }),
    };
    std::fs::create_dir_all(&spec.out)
        .with_context(|| format!("creating {}", spec.out.display()))?;
    crate::recipe::write(spec)?;
    let trainer = Trainer::new(config, train_config, device)?;
    // A fresh run replaces whatever the folder held at once, so a `last/` left by another
    // run can never pass for this one's (its recipe is already this run's).
    trainer.save(&spec.out.join("last"))?;
    Ok(trainer)
}

/// The lengths and radii of the characters the training windows come from, for `predict`'s
/// note on a body outside them.
fn training_morphology_range(spec: &RunSpec) -> Option<model::MorphologyRange> {
    let dataset = spec.dataset;
    let mut used: Vec<usize> = spec
        .splits
        .train
        .iter()
        .map(|&w| dataset.character[w] as usize)
        .collect();
    used.sort();
    used.dedup();
    let characters: Vec<(&[f32], &[f32])> = used
        .iter()
        .map(|&c| {
            (
                &dataset.manifest.characters[c].bone_lengths_m[..],
                &dataset.manifest.characters[c].radii_m[..],
            )
        })
        .collect();
    model::MorphologyRange::of(&characters)
}

/// The epoch protocols' loop: an epoch over `train`, the validation loss, the best and last
/// checkpoints, the log and the loss curves.
fn train_epochs(
    spec: &RunSpec,
    epochs: &crate::EpochOptions,
    mut trainer: Trainer,
    train: &[Sample],
    val: &[Sample],
    device: &Device,
    progress: &dyn Progress,
) -> Result<RunResult> {
    let last_dir = spec.out.join("last");
    let best_dir = spec.out.join("best");
    let start_epoch = trainer.state().epoch;
    let steps_per_epoch = train.len().div_ceil(spec.options.batch_size.max(1));
    progress.start(
        &spec.label,
        ((epochs.epochs.saturating_sub(start_epoch)) * steps_per_epoch) as u64,
    );
    let started = Instant::now();
    let mut best_val = best_val_loss(&trainer.state().history);
    for epoch in start_epoch..epochs.epochs {
        if stopped_early(&trainer.state().history, epochs.patience) {
            break;
        }
        let epoch_start = Instant::now();
        let train_loss = trainer.train_epoch(train, |_, _, loss| {
            progress.step(&format!("epoch {} loss {loss:.4}", epoch + 1));
        })?;
        if !train_loss.is_finite() {
            bail!(
                "epoch {}: the training loss is {train_loss} (the learning rate, or a non-finite value in the data); the last good checkpoint is in {}",
                epoch + 1,
                last_dir.display()
            );
        }
        let val_loss = validation_loss(&trainer, val)?;
        trainer.record(EpochLog {
            epoch: epoch + 1,
            train_loss,
            val_loss,
            seconds: epoch_start.elapsed().as_secs_f64(),
        });
        let improved = val.is_empty() || val_loss < best_val;
        if improved {
            best_val = val_loss;
            trainer.save(&best_dir)?;
        }
        let last =
            epoch + 1 == epochs.epochs || stopped_early(&trainer.state().history, epochs.patience);
        if last || (epoch + 1) % 10 == 0 {
            trainer.save(&last_dir)?;
        }
        write_log(&spec.out.join("log.csv"), &trainer.state().history)?;
    }
    progress.finish();
    let history = trainer.state().history.clone();
    if !best_dir.join(model::WEIGHTS_FILE).exists() {
        trainer.save(&best_dir)?;
    }
    let series = loss_series(&history, "TRAIN", "VALIDATION");
    pictures::plot_loss_curves(
        &spec.out.join("curves.png"),
        &spec.label.to_uppercase(),
        &series,
    )?;
    let best = Model::load(&best_dir, device)?;
    Ok(RunResult {
        best,
        history,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The scale protocol's loop (see [`crate::Protocol::Scale`]); the log's `epoch` column is the step.
fn train_scale(
    spec: &RunSpec,
    scale: &crate::ScaleOptions,
    mut trainer: Trainer,
    val: &[Sample],
    device: &Device,
    progress: &dyn Progress,
) -> Result<RunResult> {
    let dataset = spec.dataset;
    let total = scale.steps;
    let eval_every = scale.eval_every.max(1);
    let schedule = training::Schedule {
        peak: spec.options.learning_rate,
        warmup: scale.warmup,
        total,
        final_ratio: scale.final_lr_ratio,
    };
    let map = if spec.options.mirror {
        Some(motion_data::mirror_map(&dataset.manifest.joints)?)
    } else {
        None
    };
    let last_dir = spec.out.join("last");
    let best_dir = spec.out.join("best");
    let started = Instant::now();
    if trainer.state().history.is_empty() {
        // Step 0: the untrained model is its base (zero-initialised output layer).
        let base = validation_loss(&trainer, val)?;
        trainer.record(EpochLog {
            epoch: 0,
            train_loss: f32::NAN,
            val_loss: base,
            seconds: 0.0,
        });
        trainer.save(&best_dir)?;
    }
    let mut best_val = best_val_loss(&trainer.state().history);
    let first_step = trainer.state().step;
    progress.start(&spec.label, total.saturating_sub(first_step) as u64);
    let train = &spec.splits.train;
    // Sampling by source: the training windows of each source.
    let by_source: Vec<Vec<usize>> = match scale.sampling {
        crate::Sampling::Windows => Vec::new(),
        crate::Sampling::Sources => windows_by_source(dataset, train),
    };
    let (mut loss_sum, mut loss_count) = (0.0f64, 0usize);
    let mut interval_start = Instant::now();
    let timing_path = spec.out.join(TIMING_FILE);
    // Earlier sittings' intervals stay; any past this run's restart point are redone.
    let mut timings: Vec<IntervalTiming> = read_timings(&timing_path);
    timings.retain(|t| t.step <= first_step);
    let mut interval = IntervalTiming::starting(first_step);
    let end = scale.stop_at.map_or(total, |s| s.clamp(first_step, total));
    for step in first_step..end {
        let batch_start = Instant::now();
        trainer.set_learning_rate(schedule.at(step));
        let picks = draw_picks(spec, scale.speed, step, train, &by_source, map.is_some());
        let changed = changed_windows(dataset, &picks, map.as_deref());
        let mut changed_iter = changed.iter();
        let batch_samples: Vec<Sample> = picks
            .iter()
            .map(|&(w, flip, speed)| {
                let mut sample = Sample::from_dataset(dataset, w);
                if flip || speed != 1.0 {
                    let (euler, root) = changed_iter.next().expect("one window per change");
                    sample.euler = euler;
                    sample.root = root;
                }
                sample
            })
            .collect();
        let batch = tokens::make_batch(
            trainer.config().model.tokens,
            &trainer.config().normalisation,
            &batch_samples,
        )?;
        interval.batch_s += batch_start.elapsed().as_secs_f64();
        let done = step + 1;
        let evaluate = done % eval_every == 0 || done == total || done == end;
        let step_start = Instant::now();
        if evaluate {
            // The gradient of the step before each validation, per layer: gradient_norms.csv.
            trainer.measure_gradients();
        }
        let loss = if trainer.has_position_loss() {
            trainer.train_step_with_offsets(&batch, &rest_offsets(dataset, &picks))?
        } else {
            trainer.train_step(&batch)?
        };
        if !loss.is_finite() {
            bail!(
                "step {}: the training loss is {loss} (the learning rate {:.2e}, or a non-finite value in the data); the last good checkpoint is in {}",
                step + 1,
                schedule.at(step),
                last_dir.display()
            );
        }
        interval.train_s += step_start.elapsed().as_secs_f64();
        interval.steps += 1;
        loss_sum += loss as f64;
        loss_count += 1;
        progress.step(&format!("loss {loss:.4} lr {:.2e}", schedule.at(step)));
        if evaluate {
            let validation_start = Instant::now();
            let val_loss = validation_loss(&trainer, val)?;
            interval.validation_s = validation_start.elapsed().as_secs_f64();
            let checkpoint_start = Instant::now();
            trainer.record(EpochLog {
                epoch: done,
                train_loss: (loss_sum / loss_count.max(1) as f64) as f32,
                val_loss,
                seconds: interval_start.elapsed().as_secs_f64(),
            });
            (loss_sum, loss_count) = (0.0, 0);
            interval_start = Instant::now();
            if val.is_empty() || val_loss < best_val {
                best_val = val_loss;
                trainer.save(&best_dir)?;
            }
            trainer.save(&last_dir)?;
            write_step_log(&spec.out.join("log.csv"), &trainer.state().history)?;
            write_gradient_norms(
                &spec.out.join("gradient_norms.csv"),
                &trainer.state().gradient_norms,
            )?;
            plot_scale_curves(spec, &trainer.state().history)?;
            interval.step = done;
            interval.checkpoint_s = checkpoint_start.elapsed().as_secs_f64();
            timings.push(interval);
            write_timings(&timing_path, &timings)?;
            interval = IntervalTiming::starting(done);
        }
    }
    progress.finish();
    if !last_dir.join(model::WEIGHTS_FILE).exists() {
        trainer.save(&last_dir)?;
    }
    let history = trainer.state().history.clone();
    plot_scale_curves(spec, &history)?;
    let best = Model::load(&best_dir, device)?;
    Ok(RunResult {
        best,
        history,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The loss on the validation windows `val` (NaN when there are none).
fn validation_loss(trainer: &Trainer, val: &[Sample]) -> Result<f32> {
    Ok(if val.is_empty() {
        f32::NAN
    } else {
        trainer.loss(val)?
    })
}

/// The training windows `train` of each source, sources in the order of the manifest's takes.
fn windows_by_source(dataset: &motion_data::Dataset, train: &[usize]) -> Vec<Vec<usize>> {
    let mut names: Vec<&str> = Vec::new();
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for &w in train {
        let source = dataset.manifest.takes[dataset.take[w] as usize]
            .source
            .as_str();
        let at = match names.iter().position(|n| *n == source) {
            Some(at) => at,
            None => {
                names.push(source);
                groups.push(Vec::new());
                names.len() - 1
            }
        };
        groups[at].push(w);
    }
    groups
}

/// The batch of scale step `step` as (window, mirrored, speed), drawn from a generator of the
/// run's seed and the step alone, so that a resumed run draws the same batches; by source first
/// when `by_source` is not empty. Nothing more is drawn for an option left at its default, so a
/// run without it draws the batches it always did.
fn draw_picks(
    spec: &RunSpec,
    speeds: crate::SpeedRange,
    step: usize,
    train: &[usize],
    by_source: &[Vec<usize>],
    mirror: bool,
) -> Vec<(usize, bool, f32)> {
    let mut rng = kernels::Rng::new(
        spec.seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(step as u64 + 1),
    );
    (0..spec.options.batch_size.max(1))
        .map(|_| {
            let w = if by_source.is_empty() {
                train[rng.below(train.len())]
            } else {
                let group = &by_source[rng.below(by_source.len())];
                group[rng.below(group.len())]
            };
            let flip = mirror && rng.next_f32() < 0.5;
            let speed = if speeds.is_recorded() {
                1.0
            } else {
                speeds.at(rng.next_f32())
            };
            (w, flip, speed)
        })
        .collect()
}

/// The windows of `picks` that are not read as stored (at another speed, mirrored with `map`,
/// or both), in the picks' order.
fn changed_windows(
    dataset: &motion_data::Dataset,
    picks: &[(usize, bool, f32)],
    map: Option<&[usize]>,
) -> Vec<(Vec<f32>, Vec<f32>)> {
    picks
        .iter()
        .filter(|p| p.1 || p.2 != 1.0)
        .map(|&(w, flip, speed)| {
            let mirror = |euler: &[f32], root: &[f32]| {
                motion_data::mirror_window(euler, root, map.expect("mirror map"))
            };
            if speed == 1.0 {
                // Only mirrored: straight from the stored window.
                return mirror(dataset.window_euler(w), dataset.window_root(w));
            }
            let (euler, root, _) = dataset
                .window_at_rate(w, speed)
                .expect("a sequences-layout dataset (checked before training)");
            if flip {
                mirror(&euler, &root)
            } else {
                (euler, root)
            }
        })
        .collect()
}

/// The rest offsets of each picked window's character, in order (the position term's input).
fn rest_offsets(dataset: &motion_data::Dataset, picks: &[(usize, bool, f32)]) -> Vec<f32> {
    picks
        .iter()
        .flat_map(|&(w, _, _)| {
            dataset.manifest.characters[dataset.character[w] as usize]
                .rest_offsets_m
                .iter()
                .flatten()
                .copied()
        })
        .collect()
}

fn plot_scale_curves(spec: &RunSpec, history: &[EpochLog]) -> Result<()> {
    let base = history.first().map(|h| h.val_loss).unwrap_or(f32::NAN);
    let last_step = history.last().map(|h| h.epoch).unwrap_or(0) as f32;
    let mut series = vec![
        pictures::CurveSeries {
            label: "TRAIN".into(),
            points: history
                .iter()
                .filter(|h| h.train_loss.is_finite())
                .map(|h| (h.epoch as f32, h.train_loss))
                .collect(),
        },
        pictures::CurveSeries {
            label: "VALIDATION".into(),
            points: history
                .iter()
                .map(|h| (h.epoch as f32, h.val_loss))
                .collect(),
        },
    ];
    if base.is_finite() {
        series.push(pictures::CurveSeries {
            label: "BASE (VAL)".into(),
            points: vec![(0.0, base), (last_step.max(1.0), base)],
        });
    }
    pictures::plot_curves(
        &spec.out.join("curves.png"),
        &format!("{} BY STEP", spec.label.to_uppercase()),
        "STEP",
        &series,
    )?;
    Ok(())
}

/// The measured gradient norms as CSV: a `step` column, then one per layer (empty where a
/// step lacks a layer).
fn write_gradient_norms(path: &Path, norms: &[training::GradientNorms]) -> Result<()> {
    let mut layers: Vec<&str> = Vec::new();
    for record in norms {
        for (layer, _) in &record.layers {
            if !layers.contains(&layer.as_str()) {
                layers.push(layer);
            }
        }
    }
    let mut text = format!("step,{}\n", layers.join(","));
    for record in norms {
        let cells: Vec<String> = layers
            .iter()
            .map(|&layer| {
                record
                    .layers
                    .iter()
                    .find(|(l, _)| l == layer)
                    .map_or(String::new(), |(_, norm)| format!("{norm:.6e}"))
            })
            .collect();
        text.push_str(&format!("{},{}\n", record.step, cells.join(",")));
    }
    makehuman::write_atomically(path, text.as_bytes())?;
    Ok(())
}

/// Where the scale loop writes where each validation interval's time went.
pub const TIMING_FILE: &str = "timing.csv";

/// Where the time of one validation interval of the scale loop went (`timing.csv`), so that a
/// run shows whether preparing batches stalls training.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntervalTiming {
    /// The step (from 1) that ended the interval.
    pub step: usize,
    /// Adam steps in the interval.
    pub steps: usize,
    /// Seconds spent drawing, mirroring and tokenising batches.
    pub batch_s: f64,
    /// Seconds spent in the training steps themselves (forward, backward, Adam).
    pub train_s: f64,
    /// Seconds of the validation pass.
    pub validation_s: f64,
    /// Seconds spent saving checkpoints, the log and the curves.
    pub checkpoint_s: f64,
}

impl IntervalTiming {
    fn starting(step: usize) -> Self {
        Self {
            step,
            steps: 0,
            batch_s: 0.0,
            train_s: 0.0,
            validation_s: 0.0,
            checkpoint_s: 0.0,
        }
    }

    /// Share of the interval's wall time spent preparing batches.
    pub fn batch_share(&self) -> f64 {
        let all = self.batch_s + self.train_s + self.validation_s + self.checkpoint_s;
        if all > 0.0 {
            self.batch_s / all
        } else {
            0.0
        }
    }
}

const TIMING_HEADER: &str = "step,steps,batch_s,train_s,validation_s,checkpoint_s";

/// The intervals of `timing.csv`; none where the file is missing or unreadable (it is a report,
/// and a run must not fail over it).
pub fn read_timings(path: &Path) -> Vec<IntervalTiming> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let mut lines = text.lines();
    if lines.next() != Some(TIMING_HEADER) {
        return Vec::new();
    }
    lines
        .map_while(|line| {
            let cells: Vec<&str> = line.split(',').collect();
            if cells.len() != 6 {
                return None;
            }
            let number = |i: usize| cells[i].parse::<f64>().ok().filter(|v| v.is_finite());
            Some(IntervalTiming {
                step: cells[0].parse().ok()?,
                steps: cells[1].parse().ok()?,
                batch_s: number(2)?,
                train_s: number(3)?,
                validation_s: number(4)?,
                checkpoint_s: number(5)?,
            })
        })
        .collect()
}

fn write_timings(path: &Path, timings: &[IntervalTiming]) -> Result<()> {
    let mut text = format!("{TIMING_HEADER}\n");
    for t in timings {
        text.push_str(&format!(
            "{},{},{:.6},{:.6},{:.6},{:.6}\n",
            t.step, t.steps, t.batch_s, t.train_s, t.validation_s, t.checkpoint_s
        ));
    }
    makehuman::write_atomically(path, text.as_bytes())?;
    Ok(())
}

fn write_step_log(path: &Path, history: &[EpochLog]) -> Result<()> {
    write_log_as(path, history, "step")
}

/// The lowest finite validation loss of a log (infinity when there is none).
fn best_val_loss(history: &[EpochLog]) -> f32 {
    history
        .iter()
        .map(|h| h.val_loss)
        .filter(|v| v.is_finite())
        .fold(f32::INFINITY, f32::min)
}

/// Whether a run with this log has stopped: `patience` epochs since its best validation loss.
pub fn stopped_early(history: &[EpochLog], patience: usize) -> bool {
    if patience == 0 {
        return false;
    }
    let best = history
        .iter()
        .filter(|h| h.val_loss.is_finite())
        .min_by(|a, b| a.val_loss.total_cmp(&b.val_loss));
    match (best, history.last()) {
        (Some(best), Some(last)) => last.epoch - best.epoch >= patience,
        _ => false,
    }
}

/// The training and validation curves of a log, labelled.
pub fn loss_series(
    history: &[EpochLog],
    train_label: &str,
    val_label: &str,
) -> Vec<pictures::CurveSeries> {
    let series = |label: &str, value: fn(&EpochLog) -> f32| pictures::CurveSeries {
        label: label.to_string(),
        points: history.iter().map(|h| (h.epoch as f32, value(h))).collect(),
    };
    vec![
        series(train_label, |h| h.train_loss),
        series(val_label, |h| h.val_loss),
    ]
}

fn write_log(path: &Path, history: &[EpochLog]) -> Result<()> {
    write_log_as(path, history, "epoch")
}

/// The log as CSV; `first` names the first column (epochs, or steps in the scale protocol).
fn write_log_as(path: &Path, history: &[EpochLog], first: &str) -> Result<()> {
    let mut text = format!("{first},train_loss,val_loss,seconds\n");
    for h in history {
        text.push_str(&format!(
            "{},{},{},{:.3}\n",
            h.epoch, h.train_loss, h.val_loss, h.seconds
        ));
    }
    makehuman::write_atomically(path, text.as_bytes())?;
    Ok(())
}

/// A run already trained to its epochs (or to its step budget, in the scale protocol) whose
/// best model fits the spec's dataset and tokens: its best model and its history.
pub fn finished_run(spec: &RunSpec) -> Option<RunResult> {
    let text = std::fs::read_to_string(spec.out.join("last").join(training::TRAINER_FILE)).ok()?;
    let state: training::TrainerState = serde_json::from_str(&text).ok()?;
    let finished = match &spec.schedule {
        Schedule::Scale(scale) => state.step >= scale.steps,
        Schedule::Paper(e) | Schedule::Full(e) => {
            state.epoch >= e.epochs || stopped_early(&state.history, e.patience)
        }
    };
    if !finished || !crate::recipe::differences(spec).ok()?.is_empty() {
        return None;
    }
    let best = Model::load(&spec.out.join("best"), &Device::Cpu).ok()?;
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
    Some(RunResult {
        best,
        history: state.history,
        seconds,
    })
}

/// The epoch (or step) of the lowest validation loss (the last one without validation windows).
pub fn best_epoch(history: &[EpochLog]) -> usize {
    best_entry(history)
        .or(history.last())
        .map_or(0, |h| h.epoch)
}

/// The entry of the lowest finite validation loss, if any has one.
pub fn best_entry(history: &[EpochLog]) -> Option<&EpochLog> {
    history
        .iter()
        .filter(|h| h.val_loss.is_finite())
        .min_by(|a, b| a.val_loss.total_cmp(&b.val_loss))
}

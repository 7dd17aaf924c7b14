//! `cargo xtask train`: trains one encoder, with a progress bar, a CSV log, best and last
//! checkpoints, and `--resume`. Also the shared pieces of `ablation`: splits, protocols, one run.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::Device;
use indicatif::{ProgressBar, ProgressStyle};
use model::{CheckpointConfig, Config, EpochLog, Model, TrainConfig, Trainer};
use motion_data::{Dataset, Split};
use tokens::{Normalisation, Sample, TokenConfig, TokenDesign};

/// Which windows a run uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Protocol {
    /// The paper's scale: one window per take and character (the middle one), 150 epochs.
    Paper,
    /// Every window, by epochs (the paper's loop).
    Full,
    /// Every training window of every take and body, by a step budget: batches drawn at random
    /// (seeded per step, each window mirrored with probability 1/2), a warm-up then cosine-decay
    /// learning rate, validation every `--eval-every` steps on held-out training-split takes
    /// (at most `--val-windows`), checkpoints at each, resumable.
    Scale,
}

/// Options of `cargo xtask train`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (from `cargo xtask dataset`).
    #[arg(long, default_value = "data/cmu/morph")]
    pub dataset: PathBuf,
    /// Token design: one, bone or time-bone.
    #[arg(long, default_value = "bone")]
    pub design: TokenDesign,
    /// Whether radii are in the input: on or off.
    #[arg(long, default_value = "on", value_parser = parse_on_off, action = clap::ArgAction::Set)]
    pub radius: bool,
    /// Seed of initialisation, shuffling and dropout.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (log.csv, best/, last/, curves.png).
    #[arg(long)]
    pub out: PathBuf,
    /// Epochs (in total, counting resumed ones).
    #[arg(long, default_value_t = 150)]
    pub epochs: usize,
    /// Windows used: paper (one per take and character) or full.
    #[arg(long, value_enum, default_value_t = Protocol::Full)]
    pub protocol: Protocol,
    /// Train on the other characters and test on this one.
    #[arg(long)]
    pub holdout_character: Option<String>,
    /// Continue from `OUT/last`.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub arch: ArchArgs,
}

/// Architecture overrides (paper defaults).
#[derive(clap::Args, Clone, Debug)]
pub struct ArchArgs {
    /// Model width.
    #[arg(long, default_value_t = 256)]
    pub d_model: usize,
    /// Encoder layers.
    #[arg(long, default_value_t = 3)]
    pub layers: usize,
    /// Attention heads.
    #[arg(long, default_value_t = 8)]
    pub heads: usize,
    /// Feed-forward width.
    #[arg(long, default_value_t = 1024)]
    pub d_ff: usize,
    /// Windows per step.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Stop once this many epochs pass without a better validation loss (0: train every epoch).
    /// The best-validation checkpoint is the one evaluated either way.
    #[arg(long, default_value_t = 20)]
    pub patience: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub learning_rate: f64,
    /// What the encoder corrects: none, linear (straight lines between frames 9 and 30) or
    /// cubic (the root's cubic Hermite curve through the observed velocities, half of it for the
    /// angles).
    #[arg(long, value_enum, default_value_t = BaseArg::Cubic)]
    pub base: BaseArg,
    /// Also train on the left-right mirror image of every training window (on or off).
    #[arg(long, default_value = "on", value_parser = parse_on_off, action = clap::ArgAction::Set)]
    pub mirror: bool,
    /// Also train on every training window (and mirror image) played backwards (on or off).
    #[arg(long, default_value = "off", value_parser = parse_on_off, action = clap::ArgAction::Set)]
    pub reverse: bool,
    /// Dropout probability (attention weights, residual branches, feed-forward).
    #[arg(long, default_value_t = 0.1)]
    pub dropout: f32,
    /// Scale protocol: the step budget (Adam steps in all, counting resumed ones).
    #[arg(long, default_value_t = 12_000)]
    pub steps: usize,
    /// Scale protocol: linear warm-up steps.
    #[arg(long, default_value_t = 500)]
    pub warmup: usize,
    /// Scale protocol: validate (and checkpoint) every N steps.
    #[arg(long, default_value_t = 500)]
    pub eval_every: usize,
    /// Scale protocol: the learning rate at the end of the cosine decay, as a share of the peak.
    #[arg(long, default_value_t = 0.05)]
    pub final_lr_ratio: f64,
    /// Scale protocol: stop after this step as if interrupted (the run continues with --resume;
    /// a way to split one budget over several sittings).
    #[arg(long)]
    pub stop_at: Option<usize>,
    /// Scale protocol: at most this many validation windows (evenly spaced over the held-out
    /// training takes).
    #[arg(long, default_value_t = 1024)]
    pub val_windows: usize,
}

/// The interpolation the encoder corrects (`--base`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BaseArg {
    /// Predict the masked frames from scratch.
    None,
    /// Straight lines between frames 9 and 30.
    Linear,
    /// The default cubic curve ([`model::Base::cubic_default`]).
    Cubic,
}

impl BaseArg {
    /// The model's setting.
    pub fn base(self) -> model::Base {
        match self {
            BaseArg::None => model::Base::None,
            BaseArg::Linear => model::Base::linear(),
            BaseArg::Cubic => model::Base::cubic_default(),
        }
    }
}

#[cfg(test)]
impl Args {
    pub fn clone_for_test(&self) -> Args {
        Args {
            dataset: self.dataset.clone(),
            design: self.design,
            radius: self.radius,
            seed: self.seed,
            out: self.out.clone(),
            epochs: self.epochs,
            protocol: self.protocol,
            holdout_character: self.holdout_character.clone(),
            resume: self.resume,
            arch: self.arch.clone(),
        }
    }
}

fn parse_on_off(text: &str) -> Result<bool, String> {
    match text {
        "on" | "true" | "yes" => Ok(true),
        "off" | "false" | "no" => Ok(false),
        _ => Err(format!("'{text}' is not on or off")),
    }
}

/// Reads a dataset folder, with a hint when it is missing. A dataset stored as sequences is cut
/// into its windows here (each re-wrapped as the windows layout stores it), so that everything
/// downstream sees one layout; at 3.6 hours on six bodies that is about 2.5 GB of windows.
pub fn load_dataset(dir: &Path) -> Result<Dataset> {
    if !dir.join("manifest.json").exists() {
        bail!(
            "no dataset at {} (expected manifest.json and dataset.safetensors); build it with `cargo xtask dataset`",
            dir.display()
        );
    }
    let dataset =
        Dataset::read(dir).with_context(|| format!("reading dataset {}", dir.display()))?;
    Ok(match dataset.manifest.layout {
        motion_data::Layout::Windows => dataset,
        motion_data::Layout::Sequences => {
            let all: Vec<usize> = (0..dataset.n_windows()).collect();
            dataset.materialise(&all)
        }
    })
}

/// Window indices of training, validation and test.
#[derive(Clone, Debug, Default)]
pub struct Splits {
    /// Training windows.
    pub train: Vec<usize>,
    /// Validation windows (about 10% of the training takes, never test takes).
    pub val: Vec<usize>,
    /// Test windows.
    pub test: Vec<usize>,
}

fn fnv(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Splits windows by the dataset's take split; validation takes are a deterministic ~10% of the
/// training takes (by a hash of the take id). The paper protocol keeps the middle window of each
/// take and character. With a held-out character, it alone is tested and it never trains.
pub fn make_splits(dataset: &Dataset, protocol: Protocol, holdout: Option<&str>) -> Result<Splits> {
    let holdout_idx = match holdout {
        Some(name) => Some(
            dataset
                .manifest
                .character_index(name)
                .map_err(anyhow::Error::msg)?,
        ),
        None => None,
    };
    let mut train_takes: Vec<usize> = (0..dataset.manifest.takes.len())
        .filter(|&t| dataset.manifest.takes[t].split == Split::Train)
        .collect();
    // Known bias, kept for now: FNV-1a's high bits follow the shared prefixes of similar names,
    // so at scale this picks no locomotion take of bandai2's for validation (see DECISIONS.md,
    // seventh session). Mixing the hash would change the split of the scale runs already trained
    // and evaluated; it waits for the next full set of runs.
    train_takes.sort_by_key(|&t| (fnv(&dataset.manifest.takes[t].id), t));
    let n_val = if train_takes.len() >= 2 {
        (train_takes.len() / 10).max(1)
    } else {
        0
    };
    let val_takes: std::collections::BTreeSet<usize> =
        train_takes[..n_val].iter().copied().collect();
    let mut windows: Vec<usize> = (0..dataset.n_windows()).collect();
    if protocol == Protocol::Paper {
        let mut groups: std::collections::BTreeMap<(u32, u32), Vec<usize>> = Default::default();
        for w in windows {
            groups
                .entry((dataset.take[w], dataset.character[w]))
                .or_default()
                .push(w);
        }
        windows = groups
            .into_values()
            .map(|mut group| {
                group.sort_by_key(|&w| dataset.start[w]);
                group[group.len() / 2]
            })
            .collect();
        windows.sort();
    }
    let mut splits = Splits::default();
    for w in windows {
        let character = dataset.character[w] as usize;
        let take = dataset.take[w] as usize;
        let held_out = holdout_idx == Some(character);
        match dataset.manifest.takes[take].split {
            Split::Test if holdout_idx.is_none() || held_out => splits.test.push(w),
            Split::Train if !held_out => {
                if val_takes.contains(&take) {
                    splits.val.push(w)
                } else {
                    splits.train.push(w)
                }
            }
            _ => {}
        }
    }
    if splits.train.is_empty() {
        bail!("the dataset has no training windows for this protocol");
    }
    Ok(splits)
}

/// Keeps at most `max` of `windows`, evenly spaced (all of them when there are fewer).
pub fn thin_out(windows: &[usize], max: usize) -> Vec<usize> {
    if windows.len() <= max || max == 0 {
        return windows.to_vec();
    }
    (0..max).map(|k| windows[k * windows.len() / max]).collect()
}

/// The samples of some windows.
pub fn samples<'a>(dataset: &'a Dataset, windows: &[usize]) -> Vec<Sample<'a>> {
    windows
        .iter()
        .map(|&w| Sample::from_dataset(dataset, w))
        .collect()
}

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
    /// Total epochs.
    pub epochs: usize,
    /// Architecture.
    pub arch: ArchArgs,
    /// Output folder (log.csv, best/, last/, curves.png).
    pub out: PathBuf,
    /// Continue from `out/last`.
    pub resume: bool,
    /// Label of the progress bar.
    pub label: String,
    /// Epochs or a step budget.
    pub protocol: Protocol,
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
pub fn train_run(spec: &RunSpec) -> Result<RunResult> {
    let device = Device::Cpu;
    let dataset = spec.dataset;
    let joint_names: Vec<String> = dataset
        .manifest
        .joints
        .iter()
        .map(|j| j.name.clone())
        .collect();
    // Augmentation: the left-right mirror image of every training window is a second training
    // window (motion_data::mirror_window; exact for these symmetric characters), and with
    // `--reverse` each of those played backwards is another (motion_data::reverse_window).
    // (window, (Euler angles, root positions)) of each extra training window.
    type Owned = (usize, (Vec<f32>, Vec<f32>));
    let mut augmented: Vec<Owned> = Vec::new();
    let scale = spec.protocol == Protocol::Scale;
    if scale && spec.arch.reverse {
        bail!("--reverse is not available with --protocol scale");
    }
    if spec.arch.mirror && !scale {
        let map = motion_data::mirror_map(&dataset.manifest.joints)
            .context("mirror augmentation (train without it with --mirror off)")?;
        for &w in &spec.splits.train {
            augmented.push((
                w,
                motion_data::mirror_window(dataset.window_euler(w), dataset.window_root(w), &map),
            ));
        }
    }
    if spec.arch.reverse {
        type Borrowed<'a> = (usize, (&'a [f32], &'a [f32]));
        let forward: Vec<Borrowed> = spec
            .splits
            .train
            .iter()
            .map(|&w| (w, (dataset.window_euler(w), dataset.window_root(w))))
            .chain(
                augmented
                    .iter()
                    .map(|(w, (euler, root))| (*w, (&euler[..], &root[..]))),
            )
            .collect();
        let reversed: Vec<Owned> = forward
            .into_iter()
            .map(|(w, (euler, root))| (w, motion_data::reverse_window(euler, root)))
            .collect();
        augmented.extend(reversed);
    }
    // The scale protocol draws its batches from the splits directly; its statistics come from up to
    // 20,000 training windows (below), so only the epoch protocols list every training window.
    let mut train = if scale {
        Vec::new()
    } else {
        samples(dataset, &spec.splits.train)
    };
    // The scale protocol mirrors on the fly; its statistics come from up to 20,000 training
    // windows and their mirror images.
    let stats_windows = thin_out(&spec.splits.train, 20_000);
    if scale && spec.arch.mirror {
        let map = motion_data::mirror_map(&dataset.manifest.joints)
            .context("mirror augmentation (train without it with --mirror off)")?;
        for &w in &stats_windows {
            augmented.push((
                w,
                motion_data::mirror_window(dataset.window_euler(w), dataset.window_root(w), &map),
            ));
        }
    }
    if scale {
        train = samples(dataset, &stats_windows);
    }
    for (w, (euler, root)) in &augmented {
        let mut sample = Sample::from_dataset(dataset, *w);
        sample.euler = euler;
        sample.root = root;
        train.push(sample);
    }
    let val = samples(dataset, &spec.splits.val);
    let last_dir = spec.out.join("last");
    let best_dir = spec.out.join("best");
    let mut trainer = if spec.resume {
        let trainer = Trainer::resume(&last_dir, &device)
            .with_context(|| format!("resuming from {}", last_dir.display()))?;
        trainer
            .config()
            .check_compatible(&joint_names, Some(spec.tokens))
            .with_context(|| {
                format!(
                    "resuming {} on {}",
                    last_dir.display(),
                    dataset.manifest.variant
                )
            })?;
        trainer
    } else {
        let normalisation = Normalisation::from_samples(&train)?;
        let config = CheckpointConfig {
            model: Config {
                d_model: spec.arch.d_model,
                n_layers: spec.arch.layers,
                n_heads: spec.arch.heads,
                d_ff: spec.arch.d_ff,
                dropout: spec.arch.dropout,
                base: spec.arch.base.base(),
                ..Config::paper(spec.tokens, dataset.n_joints())
            },
            normalisation,
            joint_names,
            joint_depths: dataset.manifest.joints.iter().map(|j| j.depth).collect(),
            dataset: dataset.manifest.variant.clone(),
            seed: spec.seed,
            morphology_range: {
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
            },
        };
        let train_config = TrainConfig {
            seed: spec.seed,
            batch_size: spec.arch.batch_size,
            learning_rate: spec.arch.learning_rate,
            zero_head: true,
        };
        Trainer::new(config, train_config, &device)?
    };
    if scale {
        drop(train);
        return train_scale(spec, trainer, &val, &device);
    }
    let start_epoch = trainer.state().epoch;
    let steps_per_epoch = train.len().div_ceil(spec.arch.batch_size.max(1));
    let bar =
        ProgressBar::new(((spec.epochs.saturating_sub(start_epoch)) * steps_per_epoch) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>22} [{bar:30}] {pos}/{len} steps {per_sec} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(spec.label.clone());
    let started = Instant::now();
    let mut best_val = trainer
        .state()
        .history
        .iter()
        .map(|h| h.val_loss)
        .filter(|v| v.is_finite())
        .fold(f32::INFINITY, f32::min);
    for epoch in start_epoch..spec.epochs {
        if stopped_early(&trainer.state().history, spec.arch.patience) {
            break;
        }
        let epoch_start = Instant::now();
        let train_loss = trainer.train_epoch(&train, |_, _, loss| {
            bar.inc(1);
            bar.set_message(format!("epoch {} loss {loss:.4}", epoch + 1));
        })?;
        let val_loss = if val.is_empty() {
            f32::NAN
        } else {
            trainer.loss(&val)?
        };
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
            epoch + 1 == spec.epochs || stopped_early(&trainer.state().history, spec.arch.patience);
        if last || (epoch + 1) % 10 == 0 {
            trainer.save(&last_dir)?;
        }
        write_log(&spec.out.join("log.csv"), &trainer.state().history)?;
    }
    bar.finish_and_clear();
    let history = trainer.state().history.clone();
    if !best_dir.join(model::WEIGHTS_FILE).exists() {
        trainer.save(&best_dir)?;
    }
    let series = loss_series(&history, "TRAIN", "VALIDATION");
    eval::plot_loss_curves(
        &spec.out.join("curves.png"),
        &spec.label.to_uppercase(),
        &series,
    )?;
    let best = Model::load(&best_dir, &device)?;
    Ok(RunResult {
        best,
        history,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The scale protocol's loop (see [`Protocol::Scale`]); the log's `epoch` column is the step.
fn train_scale(
    spec: &RunSpec,
    mut trainer: Trainer,
    val: &[Sample],
    device: &Device,
) -> Result<RunResult> {
    let dataset = spec.dataset;
    let arch = &spec.arch;
    let total = arch.steps;
    let eval_every = arch.eval_every.max(1);
    let schedule = model::Schedule {
        peak: arch.learning_rate,
        warmup: arch.warmup,
        total,
        final_ratio: arch.final_lr_ratio,
    };
    let map = if arch.mirror {
        Some(motion_data::mirror_map(&dataset.manifest.joints)?)
    } else {
        None
    };
    let last_dir = spec.out.join("last");
    let best_dir = spec.out.join("best");
    let started = Instant::now();
    if trainer.state().history.is_empty() {
        // Step 0: the untrained model is its base (zero-initialised output layer).
        let base = if val.is_empty() {
            f32::NAN
        } else {
            trainer.loss(val)?
        };
        trainer.record(EpochLog {
            epoch: 0,
            train_loss: f32::NAN,
            val_loss: base,
            seconds: 0.0,
        });
        trainer.save(&best_dir)?;
    }
    let mut best_val = trainer
        .state()
        .history
        .iter()
        .map(|h| h.val_loss)
        .filter(|v| v.is_finite())
        .fold(f32::INFINITY, f32::min);
    let first_step = trainer.state().step;
    let bar = ProgressBar::new(total.saturating_sub(first_step) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>22} [{bar:30}] {pos}/{len} steps {per_sec} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(spec.label.clone());
    let train = &spec.splits.train;
    let batch_size = arch.batch_size.max(1);
    let (mut loss_sum, mut loss_count) = (0.0f64, 0usize);
    let mut interval_start = Instant::now();
    let end = arch.stop_at.map_or(total, |s| s.clamp(first_step, total));
    for step in first_step..end {
        trainer.set_learning_rate(schedule.at(step));
        // The batch of this step depends only on the seed and the step: a resumed run draws the
        // same batches.
        let mut rng = model::Rng::new(
            spec.seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(step as u64 + 1),
        );
        let picks: Vec<(usize, bool)> = (0..batch_size)
            .map(|_| {
                let w = train[rng.below(train.len())];
                (w, map.is_some() && rng.next_f32() < 0.5)
            })
            .collect();
        let mirrored: Vec<(Vec<f32>, Vec<f32>)> = picks
            .iter()
            .filter(|p| p.1)
            .map(|&(w, _)| {
                motion_data::mirror_window(
                    dataset.window_euler(w),
                    dataset.window_root(w),
                    map.as_ref().expect("mirror map"),
                )
            })
            .collect();
        let mut mirrored_iter = mirrored.iter();
        let batch_samples: Vec<Sample> = picks
            .iter()
            .map(|&(w, flip)| {
                let mut sample = Sample::from_dataset(dataset, w);
                if flip {
                    let (euler, root) = mirrored_iter.next().expect("one mirror per flip");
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
        let loss = trainer.train_step(&batch)?;
        loss_sum += loss as f64;
        loss_count += 1;
        bar.inc(1);
        bar.set_message(format!("loss {loss:.4} lr {:.2e}", schedule.at(step)));
        let done = step + 1;
        if done % eval_every == 0 || done == total || done == end {
            let val_loss = if val.is_empty() {
                f32::NAN
            } else {
                trainer.loss(val)?
            };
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
            plot_scale_curves(spec, &trainer.state().history)?;
        }
    }
    bar.finish_and_clear();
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

fn plot_scale_curves(spec: &RunSpec, history: &[EpochLog]) -> Result<()> {
    let base = history.first().map(|h| h.val_loss).unwrap_or(f32::NAN);
    let last_step = history.last().map(|h| h.epoch).unwrap_or(0) as f32;
    let mut series = vec![
        eval::CurveSeries {
            label: "TRAIN".into(),
            points: history
                .iter()
                .filter(|h| h.train_loss.is_finite())
                .map(|h| (h.epoch as f32, h.train_loss))
                .collect(),
        },
        eval::CurveSeries {
            label: "VALIDATION".into(),
            points: history
                .iter()
                .map(|h| (h.epoch as f32, h.val_loss))
                .collect(),
        },
    ];
    if base.is_finite() {
        series.push(eval::CurveSeries {
            label: "BASE (VAL)".into(),
            points: vec![(0.0, base), (last_step.max(1.0), base)],
        });
    }
    eval::plot_loss_curves(
        &spec.out.join("curves.png"),
        &format!("{} BY STEP", spec.label.to_uppercase()),
        &series,
    )?;
    Ok(())
}

fn write_step_log(path: &Path, history: &[EpochLog]) -> Result<()> {
    write_log_as(path, history, "step")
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
) -> Vec<eval::CurveSeries> {
    let series = |label: &str, value: fn(&EpochLog) -> f32| eval::CurveSeries {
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

/// Runs `cargo xtask train`.
pub fn run(args: Args) -> Result<()> {
    let dataset = load_dataset(&args.dataset)?;
    let splits = make_splits(&dataset, args.protocol, args.holdout_character.as_deref())?;
    let splits = if args.protocol == Protocol::Scale {
        Splits {
            val: thin_out(&splits.val, args.arch.val_windows),
            ..splits
        }
    } else {
        splits
    };
    let tokens = TokenConfig {
        design: args.design,
        radius: args.radius,
    };
    if args.resume && !args.out.join("last").join(model::CONFIG_FILE).exists() {
        bail!(
            "--resume: no checkpoint at {}",
            args.out.join("last").display()
        );
    }
    let spec = RunSpec {
        dataset: &dataset,
        splits: &splits,
        tokens,
        seed: args.seed,
        epochs: args.epochs,
        arch: args.arch.clone(),
        out: args.out.clone(),
        resume: args.resume,
        label: format!("{} seed {}", tokens.name(), args.seed),
        protocol: args.protocol,
    };
    let result = train_run(&spec)?;
    let last = result.history.last();
    println!(
        "trained {} on {} ({} train / {} validation windows) in {:.1} s",
        tokens.name(),
        args.dataset.display(),
        splits.train.len(),
        splits.val.len(),
        result.seconds
    );
    if let Some(last) = last {
        println!(
            "epoch {}: train loss {:.5}, validation loss {:.5}",
            last.epoch, last.train_loss, last.val_loss
        );
    }
    println!(
        "wrote {}/log.csv, best/, last/, curves.png",
        args.out.display()
    );
    Ok(())
}

//! `inbetween train`: trains one encoder (`experiments::train_run`), with a progress bar, a CSV
//! log, best and last checkpoints, and `--resume`. Also the options shared with `ablation`.

use std::path::PathBuf;

use anyhow::{bail, Result};
use experiments::{
    load_dataset_for_speed, thin_out, BaseChoice, EpochOptions, Progress, Protocol, RunSpec,
    Sampling, ScaleOptions, Schedule, SpeedRange, Splits, TrainOptions,
};
use indicatif::{ProgressBar, ProgressStyle};
use tokens::{TokenConfig, TokenDesign};

/// Options of `inbetween train`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (from `inbetween dataset`).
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
    /// Output folder (log.csv, best/, last/, curves.png; scale runs also gradient_norms.csv and timing.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Epochs (in total, counting resumed ones).
    #[arg(long, default_value_t = experiments::PAPER_EPOCHS)]
    pub epochs: usize,
    /// Windows used: paper (one per take and character) or full.
    #[arg(long, value_enum, default_value_t = Protocol::Full)]
    pub protocol: Protocol,
    /// Train on the other characters and test on this one.
    #[arg(long)]
    pub holdout_character: Option<String>,
    /// Leave one source out: train on every other source of the dataset and test on this one.
    #[arg(long)]
    pub leave_out_source: Option<String>,
    /// Continue from `OUT/last`.
    #[arg(long)]
    pub resume: bool,
    /// Start afresh in an `OUT` that already holds a trained run, replacing its checkpoints
    /// (without it such a folder is refused, so that no run's `best/` is lost by mistake).
    #[arg(long, conflicts_with = "resume")]
    pub overwrite: bool,
    #[command(flatten)]
    pub arch: ArchArgs,
}

/// Architecture and training options (defaults: `experiments::TrainOptions::default()`, the
/// paper's model and recipe).
#[derive(clap::Args, Clone, Debug)]
pub struct ArchArgs {
    /// Model width.
    #[arg(long, default_value_t = TrainOptions::default().d_model)]
    pub d_model: usize,
    /// Encoder layers.
    #[arg(long, default_value_t = TrainOptions::default().layers)]
    pub layers: usize,
    /// Attention heads.
    #[arg(long, default_value_t = TrainOptions::default().heads)]
    pub heads: usize,
    /// Feed-forward width.
    #[arg(long, default_value_t = TrainOptions::default().d_ff)]
    pub d_ff: usize,
    /// Windows per step.
    #[arg(long, default_value_t = TrainOptions::default().batch_size)]
    pub batch_size: usize,
    /// Stop once this many epochs pass without a better validation loss (0: train every epoch).
    /// The best-validation checkpoint is the one evaluated either way.
    #[arg(long, default_value_t = EpochOptions::default().patience)]
    pub patience: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = TrainOptions::default().learning_rate, value_parser = parse_learning_rate)]
    pub learning_rate: f64,
    /// What the encoder corrects: none, linear (straight lines between frames 9 and 30) or
    /// cubic (the root's cubic Hermite curve through the observed velocities, half of it for the
    /// angles).
    #[arg(long, value_enum, default_value_t = TrainOptions::default().base)]
    pub base: BaseChoice,
    /// Also train on the left-right mirror image of every training window (on or off).
    #[arg(long, default_value = on_off(TrainOptions::default().mirror), value_parser = parse_on_off, action = clap::ArgAction::Set)]
    pub mirror: bool,
    /// Also train on every training window (and mirror image) played backwards (on or off).
    #[arg(long, default_value = on_off(EpochOptions::default().reverse), value_parser = parse_on_off, action = clap::ArgAction::Set)]
    pub reverse: bool,
    /// Dropout probability (attention weights, residual branches, feed-forward).
    #[arg(long, default_value_t = TrainOptions::default().dropout, value_parser = parse_dropout)]
    pub dropout: f32,
    /// Scale protocol: the step budget (Adam steps in all, counting resumed ones).
    #[arg(long, default_value_t = ScaleOptions::default().steps)]
    pub steps: usize,
    /// Scale protocol: linear warm-up steps.
    #[arg(long, default_value_t = ScaleOptions::default().warmup)]
    pub warmup: usize,
    /// Scale protocol: validate (and checkpoint) every N steps.
    #[arg(long, default_value_t = ScaleOptions::default().eval_every)]
    pub eval_every: usize,
    /// Scale protocol: the learning rate at the end of the cosine decay, as a share of the peak.
    #[arg(long, default_value_t = ScaleOptions::default().final_lr_ratio, value_parser = parse_ratio)]
    pub final_lr_ratio: f64,
    /// Scale protocol: stop after this step as if interrupted (the run continues with --resume;
    /// a way to split one budget over several sittings).
    #[arg(long)]
    pub stop_at: Option<usize>,
    /// Scale protocol: at most this many validation windows (evenly spaced over the held-out
    /// training takes).
    #[arg(long, default_value_t = ScaleOptions::default().val_windows)]
    pub val_windows: usize,
    /// Precision of the matrix products: fp32 (the reference), or bf16 with fp32 accumulation on
    /// the CPU's matrix units (AMX; fp32 where the CPU has none). Weights and Adam stay fp32.
    #[arg(long, value_enum, default_value_t = PrecisionArg::from(TrainOptions::default().precision))]
    pub precision: PrecisionArg,
    /// Scale protocol, a departure from the paper: add W times the mean distance (metres)
    /// between predicted and true global joint positions over the masked frames (forward
    /// kinematics through each window's rest offsets) to the loss; 0 (default): the paper's loss.
    #[arg(long, default_value_t = ScaleOptions::default().position_loss, value_parser = parse_weight)]
    pub position_loss: f32,
    /// A departure from the paper: what the radius inputs measure. absolute (default): the
    /// proxy radius in metres (the paper's); over-length: the radius over the bone's length, a
    /// girth that does not grow with overall size (which the lengths already carry).
    #[arg(long, value_enum, default_value_t = RadiusInputArg::from(TrainOptions::default().radius_input))]
    pub radius_input: RadiusInputArg,
    /// A departure from the paper: the encoder sees each window's observed frames relative to
    /// the mean of the gap's two ends (frames 9 and 30), channel by channel, so that a constant
    /// offset of a channel (another source rig's conventions, the heading) leaves its correction
    /// unchanged; the base curve still uses the absolute values.
    #[arg(long)]
    pub relative_input: bool,
    /// A departure from the paper: the frame of each window's values. world (default): the
    /// world's axes; heading: the window turned about the vertical so that the root's yaw is 0
    /// at the last observed frame (as the LAFAN1 benchmark's code does), so that the direction
    /// a take travels in never reaches the encoder. Predictions are turned back.
    #[arg(long, value_enum, default_value_t = FramingArg::from(TrainOptions::default().framing))]
    pub framing: FramingArg,
    /// Scale protocol, a departure from the paper: read each training window from its take at
    /// a playback speed drawn log-uniformly between SLOWEST and FASTEST times the recorded one
    /// (`0.7:1.6`; one number for a single speed), each channel interpolated between the take's
    /// frames, so that the model sees quicker and slower motion than the takes hold. 1:1
    /// (default): as recorded. Needs a dataset in the sequences layout.
    #[arg(long, default_value_t = ScaleOptions::default().speed, value_parser = SpeedRange::parse, value_name = "SLOWEST:FASTEST")]
    pub speed: SpeedRange,
    /// Scale protocol: how each batch draws its windows. windows (default): every training
    /// window equally likely, so a source weighs by its windows; sources (a departure): a source
    /// first, each equally likely, then one of its windows.
    #[arg(long, value_enum, default_value_t = ScaleOptions::default().sampling)]
    pub sampling: Sampling,
    /// A departure from the paper: the least standard deviation, in degrees, of an angle
    /// channel in the input statistics, so that a channel that barely moves in the training
    /// windows (a joint one source's rig lacks) does not turn another rig's few degrees there
    /// into tens of standard deviations. 0 (default): the statistics as measured.
    #[arg(long, default_value_t = TrainOptions::default().std_floor_deg, value_parser = parse_floor, value_name = "DEGREES")]
    pub std_floor: f32,
}

fn parse_floor(text: &str) -> Result<f32, String> {
    match text.parse::<f32>() {
        Ok(d) if d.is_finite() && (0.0..=90.0).contains(&d) => Ok(d),
        _ => Err(format!(
            "'{text}' is not a standard deviation floor (degrees, 0 to 90)"
        )),
    }
}

/// `--framing` of train and ablation.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FramingArg {
    /// World axes (the paper's).
    World,
    /// The heading of the last observed frame.
    Heading,
}

impl From<tokens::Framing> for FramingArg {
    fn from(framing: tokens::Framing) -> Self {
        match framing {
            tokens::Framing::World => FramingArg::World,
            tokens::Framing::Heading => FramingArg::Heading,
        }
    }
}

impl FramingArg {
    /// The tokens' value.
    pub fn framing(self) -> tokens::Framing {
        match self {
            FramingArg::World => tokens::Framing::World,
            FramingArg::Heading => tokens::Framing::Heading,
        }
    }
}

/// `--radius-input` of train and ablation.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum RadiusInputArg {
    /// The proxy cylinder's radius (the paper's).
    Absolute,
    /// The radius over the bone's length.
    OverLength,
}

impl From<tokens::RadiusInput> for RadiusInputArg {
    fn from(input: tokens::RadiusInput) -> Self {
        match input {
            tokens::RadiusInput::Absolute => RadiusInputArg::Absolute,
            tokens::RadiusInput::OverLength => RadiusInputArg::OverLength,
        }
    }
}

impl RadiusInputArg {
    /// The tokens' value.
    pub fn input(self) -> tokens::RadiusInput {
        match self {
            RadiusInputArg::Absolute => tokens::RadiusInput::Absolute,
            RadiusInputArg::OverLength => tokens::RadiusInput::OverLength,
        }
    }
}

fn parse_learning_rate(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(r) if r.is_finite() && r > 0.0 && r <= 1.0 => Ok(r),
        _ => Err(format!(
            "'{text}' is not a learning rate (a number above 0, at most 1)"
        )),
    }
}

fn parse_dropout(text: &str) -> Result<f32, String> {
    match text.parse::<f32>() {
        Ok(p) if (0.0..1.0).contains(&p) => Ok(p),
        _ => Err(format!(
            "'{text}' is not a dropout probability (0 or more, below 1)"
        )),
    }
}

fn parse_ratio(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(r) if (0.0..=1.0).contains(&r) => Ok(r),
        _ => Err(format!(
            "'{text}' is not a share of the peak learning rate (0 to 1)"
        )),
    }
}

fn parse_weight(text: &str) -> Result<f32, String> {
    match text.parse::<f32>() {
        Ok(w) if w.is_finite() && w >= 0.0 => Ok(w),
        _ => Err(format!("'{text}' is not a finite weight of 0 or more")),
    }
}

/// `--precision` of train, ablation, predict and bench.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum PrecisionArg {
    /// fp32 products (gemm).
    Fp32,
    /// bf16 products with fp32 accumulation on AMX.
    Bf16,
}

impl From<kernels::Precision> for PrecisionArg {
    fn from(precision: kernels::Precision) -> Self {
        match precision {
            kernels::Precision::Fp32 => PrecisionArg::Fp32,
            kernels::Precision::Bf16 => PrecisionArg::Bf16,
        }
    }
}

impl PrecisionArg {
    /// The model's precision.
    pub fn precision(self) -> kernels::Precision {
        match self {
            PrecisionArg::Fp32 => kernels::Precision::Fp32,
            PrecisionArg::Bf16 => kernels::Precision::Bf16,
        }
    }

    /// Sets it for this process, saying so when bf16 is not available here.
    pub fn apply(self) -> kernels::Precision {
        let effective = kernels::set_precision(self.precision());
        if effective != self.precision() {
            eprintln!(
                "note: --precision {} needs AMX bf16, which this CPU or OS does not offer; the products run in {}",
                self.precision().name(),
                effective.name()
            );
        }
        effective
    }
}

impl ArchArgs {
    /// The library's options.
    pub fn options(&self) -> TrainOptions {
        TrainOptions {
            d_model: self.d_model,
            layers: self.layers,
            heads: self.heads,
            d_ff: self.d_ff,
            batch_size: self.batch_size,
            learning_rate: self.learning_rate,
            base: self.base,
            mirror: self.mirror,
            dropout: self.dropout,
            precision: self.precision.precision(),
            radius_input: self.radius_input.input(),
            relative_input: self.relative_input,
            framing: self.framing.framing(),
            std_floor_deg: self.std_floor,
        }
    }

    /// The protocol with the options only it takes (`epochs` for the epoch protocols), or why
    /// the options given do not fit it: a scale-only departure asked of an epoch protocol, or
    /// reversed windows of the scale protocol.
    pub fn schedule(&self, protocol: Protocol, epochs: usize) -> Result<Schedule> {
        let scale = protocol == Protocol::Scale;
        if scale && self.reverse {
            bail!("reverse augmentation (--reverse) is not available with the scale protocol");
        }
        if !scale && !self.speed.is_recorded() {
            bail!("speed augmentation (--speed) needs the scale protocol (--protocol scale)");
        }
        if !scale && self.sampling != Sampling::Windows {
            bail!("--sampling sources needs the scale protocol (--protocol scale)");
        }
        if !scale && self.position_loss != 0.0 {
            bail!("the position loss (--position-loss) is a departure of the scale protocol only");
        }
        let by_epochs = EpochOptions {
            epochs,
            patience: self.patience,
            reverse: self.reverse,
        };
        Ok(match protocol {
            Protocol::Paper => Schedule::Paper(by_epochs),
            Protocol::Full => Schedule::Full(by_epochs),
            Protocol::Scale => Schedule::Scale(ScaleOptions {
                steps: self.steps,
                warmup: self.warmup,
                eval_every: self.eval_every,
                final_lr_ratio: self.final_lr_ratio,
                stop_at: self.stop_at,
                val_windows: self.val_windows,
                position_loss: self.position_loss,
                speed: self.speed,
                sampling: self.sampling,
            }),
        })
    }
}

fn on_off(value: bool) -> &'static str {
    if value {
        "on"
    } else {
        "off"
    }
}

pub fn parse_on_off(text: &str) -> Result<bool, String> {
    match text {
        "on" | "true" | "yes" => Ok(true),
        "off" | "false" | "no" => Ok(false),
        _ => Err(format!("'{text}' is not on or off")),
    }
}

/// Progress of a run as a terminal progress bar (one per phase); notes print above it.
#[derive(Default)]
pub struct Bars {
    bar: std::sync::Mutex<Option<ProgressBar>>,
}

impl Progress for Bars {
    fn start(&self, label: &str, total: u64) {
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>22} [{bar:30}] {pos}/{len} steps {per_sec} ETA {eta} {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_prefix(label.to_string());
        if let Ok(mut slot) = self.bar.lock() {
            *slot = Some(bar);
        }
    }

    fn step(&self, message: &str) {
        if let Ok(slot) = self.bar.lock() {
            if let Some(bar) = slot.as_ref() {
                bar.inc(1);
                bar.set_message(message.to_string());
            }
        }
    }

    fn finish(&self) {
        if let Ok(mut slot) = self.bar.lock() {
            if let Some(bar) = slot.take() {
                bar.finish_and_clear();
            }
        }
    }

    fn note(&self, text: &str) {
        match self.bar.lock().ok().as_ref().and_then(|slot| slot.as_ref()) {
            Some(bar) => bar.println(text),
            None => eprintln!("{text}"),
        }
    }
}

/// Runs `inbetween train`.
pub fn run(args: Args) -> Result<()> {
    if args.protocol == Protocol::Scale && args.arch.steps == 0 {
        bail!("--steps must be at least 1");
    }
    if args.protocol != Protocol::Scale && args.epochs == 0 {
        bail!("--epochs must be at least 1");
    }
    let held = ["best", "last"]
        .iter()
        .map(|name| args.out.join(name).join(model::CONFIG_FILE))
        .find(|config| config.exists());
    if let (Some(config), false, false) = (held, args.resume, args.overwrite) {
        bail!(
            "{} already holds a trained run ({}): continue it with --resume, replace it with \
             --overwrite, or choose another --out",
            args.out.display(),
            config.parent().unwrap_or(&args.out).display()
        );
    }
    let schedule = args.arch.schedule(args.protocol, args.epochs)?;
    let dataset = load_dataset_for_speed(&args.dataset, schedule.speed())?;
    let splits = experiments::make_splits_leaving_out(
        &dataset,
        args.protocol,
        args.holdout_character.as_deref(),
        args.leave_out_source.as_deref(),
    )?;
    let splits = match &schedule {
        Schedule::Scale(scale) => Splits {
            val: thin_out(&splits.val, scale.val_windows),
            ..splits
        },
        _ => splits,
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
        options: args.arch.options(),
        schedule,
        out: args.out.clone(),
        resume: args.resume,
        label: format!("{} seed {}", tokens.name(), args.seed),
    };
    let result = experiments::train_run(&spec, &Bars::default())?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Line {
        #[command(flatten)]
        arch: ArchArgs,
    }

    fn schedule(protocol: Protocol, flags: &[&str]) -> Result<Schedule> {
        let line = Line::try_parse_from(std::iter::once("train").chain(flags.iter().copied()))
            .expect("the flags parse");
        line.arch.schedule(protocol, 7)
    }

    /// The options only one protocol takes reach that protocol's type; asked of another they
    /// are refused naming the flag and the protocol it needs.
    #[test]
    fn protocol_only_options_are_refused_elsewhere_and_carried_by_their_protocol() {
        for (flags, needs) in [
            (&["--speed", "0.8:2"][..], "--speed"),
            (&["--sampling", "sources"][..], "--sampling"),
            (&["--position-loss", "1"][..], "--position-loss"),
        ] {
            for protocol in [Protocol::Paper, Protocol::Full] {
                let err = schedule(protocol, flags).unwrap_err().to_string();
                assert!(
                    err.contains(needs) && err.contains("scale protocol"),
                    "{err}"
                );
            }
            assert!(schedule(Protocol::Scale, flags).is_ok());
        }
        let err = schedule(Protocol::Scale, &["--reverse", "on"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("--reverse"), "{err}");
        let Schedule::Full(epochs) = schedule(Protocol::Full, &["--reverse", "on"]).unwrap() else {
            panic!("the full protocol's schedule is another");
        };
        assert_eq!((epochs.epochs, epochs.reverse), (7, true));
        let Schedule::Scale(scale) = schedule(
            Protocol::Scale,
            &[
                "--steps",
                "40",
                "--speed",
                "0.8:2",
                "--position-loss",
                "0.5",
            ],
        )
        .unwrap() else {
            panic!("the scale protocol's schedule is another");
        };
        assert_eq!(scale.steps, 40);
        assert_eq!(scale.speed, SpeedRange::new(0.8, 2.0).unwrap());
        assert_eq!(scale.position_loss, 0.5);
        assert_eq!(scale.warmup, ScaleOptions::default().warmup);
    }
}

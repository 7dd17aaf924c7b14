//! The options of a training run and their defaults (the model's from [`model::Config::paper`]).

use tokens::{TokenConfig, TokenDesign};

/// The paper's training length in epochs (the default of the epoch-based protocols).
pub const PAPER_EPOCHS: usize = 150;

/// Which windows a run uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Protocol {
    /// The paper's scale: one window per take and character (the middle one), 150 epochs.
    Paper,
    /// Every window, by epochs (the paper's loop).
    Full,
    /// Every training window of every take and body, by a step budget: batches drawn at random
    /// (seeded per step, each window mirrored with probability 1/2), a warm-up then cosine-decay
    /// learning rate, validation every `eval_every` steps on held-out training-split takes
    /// (at most `val_windows`), checkpoints at each, resumable.
    Scale,
}

/// The interpolation the encoder corrects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum BaseChoice {
    /// Predict the masked frames from scratch.
    None,
    /// Straight lines between frames 9 and 30.
    Linear,
    /// The default cubic curve ([`model::Base::cubic_default`]).
    Cubic,
}

impl BaseChoice {
    /// The model's setting.
    pub fn base(self) -> model::Base {
        match self {
            BaseChoice::None => model::Base::None,
            BaseChoice::Linear => model::Base::linear(),
            BaseChoice::Cubic => model::Base::cubic_default(),
        }
    }
}

/// Architecture and training options of one run, whatever its protocol (the options only one
/// protocol takes are its [`Schedule`]'s).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOptions {
    /// Model width.
    pub d_model: usize,
    /// Encoder layers.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Feed-forward width.
    pub d_ff: usize,
    /// Windows per step.
    pub batch_size: usize,
    /// Adam learning rate (the peak of the scale protocol's schedule).
    pub learning_rate: f64,
    /// What the encoder corrects.
    pub base: BaseChoice,
    /// Also train on the left-right mirror image of every training window.
    pub mirror: bool,
    /// Dropout probability (attention weights, residual branches, feed-forward).
    pub dropout: f32,
    /// Precision of the matrix products (bf16 on AMX where the CPU has it; fp32 otherwise).
    pub precision: kernels::Precision,
    /// What the radius inputs measure: the paper's radius, or the radius over the bone's length
    /// (a departure; it reaches the checkpoint's normalisation, so predict uses it too).
    pub radius_input: tokens::RadiusInput,
    /// The encoder sees the observed frames relative to the mean of the gap's two ends
    /// ([`model::Config::relative_input`]; a departure).
    pub relative_input: bool,
    /// The frame of each window's values: the world's (the paper's) or the window's heading at
    /// its last observed frame ([`tokens::Framing`]; a departure; it reaches the checkpoint's
    /// normalisation, so predict uses it too).
    pub framing: tokens::Framing,
    /// The least standard deviation of an angle channel in the normalisation, degrees
    /// ([`tokens::Normalisation::with_angle_floor`]; a departure); 0, the statistics as
    /// measured. It reaches the checkpoint's statistics, so predict uses it too.
    pub std_floor_deg: f32,
}

/// The epoch protocols' own options ([`Protocol::Paper`], [`Protocol::Full`]).
#[derive(Clone, Debug, PartialEq)]
pub struct EpochOptions {
    /// Total epochs.
    pub epochs: usize,
    /// Stop once this many epochs pass without a better validation loss (0: train every
    /// epoch). The best-validation checkpoint is the one evaluated either way.
    pub patience: usize,
    /// Also train on every training window (and mirror image) played backwards.
    pub reverse: bool,
}

impl Default for EpochOptions {
    /// The paper's 150 epochs, patience 20, no reversed windows.
    fn default() -> Self {
        EpochOptions {
            epochs: PAPER_EPOCHS,
            patience: 20,
            reverse: false,
        }
    }
}

/// The scale protocol's own options ([`Protocol::Scale`]): its budget and schedule, and the
/// departures only its loop can draw.
#[derive(Clone, Debug, PartialEq)]
pub struct ScaleOptions {
    /// The step budget (Adam steps in all, counting resumed ones).
    pub steps: usize,
    /// Linear warm-up steps.
    pub warmup: usize,
    /// Validate (and checkpoint) every N steps.
    pub eval_every: usize,
    /// The learning rate at the end of the cosine decay, as a share of the peak.
    pub final_lr_ratio: f64,
    /// Stop after this step as if interrupted (the run continues when resumed).
    pub stop_at: Option<usize>,
    /// At most this many validation windows (evenly spaced over the held-out training takes).
    pub val_windows: usize,
    /// Weight of the position term of the loss (the mean distance in metres between predicted
    /// and true global joint positions over the masked frames, by forward kinematics through
    /// each window's rest offsets); 0, the paper's loss alone.
    pub position_loss: f32,
    /// Each training window read from its take at a speed drawn log-uniformly between these
    /// two multiples of the recorded one ([`SpeedRange`]; a departure).
    pub speed: SpeedRange,
    /// How each batch draws its windows ([`Sampling`]).
    pub sampling: Sampling,
}

impl Default for ScaleOptions {
    /// 12,000 steps, 500 of warm-up, validation every 500 on at most 1,024 windows, the
    /// learning rate decayed to 5% of its peak; the paper's loss, windows as recorded, drawn
    /// alike.
    fn default() -> Self {
        ScaleOptions {
            steps: 12_000,
            warmup: 500,
            eval_every: 500,
            final_lr_ratio: 0.05,
            stop_at: None,
            val_windows: 1024,
            position_loss: 0.0,
            speed: SpeedRange::RECORDED,
            sampling: Sampling::Windows,
        }
    }
}

/// How long and on what a run trains: one of the protocols, with the options that only it
/// takes (so that a scale-only departure cannot be asked of an epoch protocol, nor reversed
/// windows of the scale protocol).
#[derive(Clone, Debug, PartialEq)]
pub enum Schedule {
    /// [`Protocol::Paper`], by epochs.
    Paper(EpochOptions),
    /// [`Protocol::Full`], by epochs.
    Full(EpochOptions),
    /// [`Protocol::Scale`], by a step budget.
    Scale(ScaleOptions),
}

impl Schedule {
    /// The protocol.
    pub fn protocol(&self) -> Protocol {
        match self {
            Schedule::Paper(_) => Protocol::Paper,
            Schedule::Full(_) => Protocol::Full,
            Schedule::Scale(_) => Protocol::Scale,
        }
    }

    /// The scale protocol's options, if it is that protocol.
    pub fn scale(&self) -> Option<&ScaleOptions> {
        match self {
            Schedule::Scale(scale) => Some(scale),
            _ => None,
        }
    }

    /// An epoch protocol's options, if it is one.
    pub fn epochs(&self) -> Option<&EpochOptions> {
        match self {
            Schedule::Paper(epochs) | Schedule::Full(epochs) => Some(epochs),
            Schedule::Scale(_) => None,
        }
    }

    /// The playback speeds of the training windows (as recorded but under the scale protocol).
    pub fn speed(&self) -> SpeedRange {
        self.scale().map_or(SpeedRange::RECORDED, |s| s.speed)
    }

    /// The position term's weight (0 but under the scale protocol).
    pub fn position_loss(&self) -> f32 {
        self.scale().map_or(0.0, |s| s.position_loss)
    }

    /// Whether reversed windows are trained on (never under the scale protocol).
    pub fn reverse(&self) -> bool {
        self.epochs().is_some_and(|e| e.reverse)
    }
}

/// Scale protocol: the range of playback speeds a training window is read at, as multiples of
/// the speed its take was recorded at ([`motion_data::Dataset::window_at_rate`]): a window at
/// speed 2 spans 80 of the take's frames, at 0.5 twenty. `1:1` (the default) reads every window
/// as recorded and draws nothing, so a run without it draws the batches it always did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeedRange {
    /// The slowest speed, above 0.
    pub slowest: f32,
    /// The fastest speed, at least `slowest`.
    pub fastest: f32,
}

impl std::fmt::Display for SpeedRange {
    /// `slowest:fastest`, as the command line takes it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.slowest, self.fastest)
    }
}

impl SpeedRange {
    /// Every window as recorded.
    pub const RECORDED: SpeedRange = SpeedRange {
        slowest: 1.0,
        fastest: 1.0,
    };

    /// A range from `slowest` to `fastest`, or why it is not one.
    pub fn new(slowest: f32, fastest: f32) -> Result<SpeedRange, String> {
        if !(slowest.is_finite() && fastest.is_finite() && slowest > 0.0) {
            return Err(format!(
                "speeds must be finite numbers above 0 (got {slowest} and {fastest})"
            ));
        }
        if fastest < slowest {
            return Err(format!(
                "the fastest speed ({fastest}) is below the slowest ({slowest})"
            ));
        }
        if fastest > 8.0 || slowest < 0.125 {
            return Err(format!(
                "speeds from {slowest} to {fastest} leave the range 0.125 to 8 that a 40-frame window of a take can be read at"
            ));
        }
        Ok(SpeedRange { slowest, fastest })
    }

    /// Whether every window is read as recorded.
    pub fn is_recorded(&self) -> bool {
        self.slowest == 1.0 && self.fastest == 1.0
    }

    /// The speed at `u` in [0, 1): log-uniform between the two ends.
    pub fn at(&self, u: f32) -> f32 {
        let (lo, hi) = (self.slowest.ln(), self.fastest.ln());
        (lo + (hi - lo) * u).exp()
    }

    /// `slowest:fastest`, as the command line takes it and the recipe records it.
    pub fn name(&self) -> String {
        self.to_string()
    }

    /// Parses `slowest:fastest` (or one number, for a single speed).
    pub fn parse(text: &str) -> Result<SpeedRange, String> {
        let number = |t: &str| {
            t.trim()
                .parse::<f32>()
                .map_err(|_| format!("'{t}' is not a speed (a number such as 0.8)"))
        };
        match text.split_once(':') {
            Some((lo, hi)) => SpeedRange::new(number(lo)?, number(hi)?),
            None => {
                let speed = number(text)?;
                SpeedRange::new(speed, speed)
            }
        }
    }
}

/// Scale protocol: how a batch draws its windows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Sampling {
    /// Every training window equally likely (a source weighs by its windows).
    Windows,
    /// A source first, each equally likely, then one of its training windows: every source
    /// weighs the same however few windows it has (a departure).
    Sources,
}

impl Sampling {
    /// The command line's and the recipe's name.
    pub fn name(self) -> &'static str {
        match self {
            Sampling::Windows => "windows",
            Sampling::Sources => "sources",
        }
    }
}

impl Default for TrainOptions {
    /// The paper's model ([`model::Config::paper`]) and training recipe.
    fn default() -> Self {
        let paper = model::Config::paper(
            TokenConfig {
                design: TokenDesign::TimeBone,
                radius: true,
            },
            1,
        );
        TrainOptions {
            d_model: paper.d_model,
            layers: paper.n_layers,
            heads: paper.n_heads,
            d_ff: paper.d_ff,
            batch_size: 32,
            learning_rate: 1e-3,
            base: BaseChoice::Cubic,
            mirror: true,
            dropout: paper.dropout,
            precision: kernels::Precision::Fp32,
            radius_input: tokens::RadiusInput::Absolute,
            relative_input: false,
            framing: tokens::Framing::World,
            std_floor_deg: 0.0,
        }
    }
}

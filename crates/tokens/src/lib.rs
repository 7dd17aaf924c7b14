//! This crate provides the token designs of the paper: it turns 40-frame dataset windows into the
//! inputs of the in-betweening encoder, for each [`TokenDesign`] with or without radius.
//!
//! - [`TokenConfig`] names a design and whether radii are present, and knows every width and count.
//! - [`Sample`] is one window as plain slices (Euler angles, root positions, morphology).
//! - [`Normalisation`] holds per-channel statistics, computed on training windows only
//!   ([`Normalisation::from_samples`]) and saved with the model.
//! - [`make_batch`] builds a [`TokenBatch`]: normalised frame tokens with the masked frames
//!   zeroed, morphology tokens, targets, and the [`TokenLayout`] (type ids, position ids, mask).
//!
//! ```
//! use tokens::{TokenConfig, TokenDesign};
//! let config = TokenConfig { design: TokenDesign::Bone, radius: true };
//! assert_eq!(config.n_tokens(22), 40 + 22);
//! assert_eq!(config.morph_token_width(22), 2);
//! ```
//!
//! Design choices: each frame carries D = 3J + 3 values, the Euler angles of every joint and the
//! root translation relative to the root at frame 9 (the last observed frame), so the model never
//! sees absolute positions. Frames 10..30 are masked: their motion values are replaced by zeros
//! here, before normalised data leaves this crate, so no masked value can reach a model (the model
//! adds a learned mask embedding). "No radius" removes every radius from the input (narrower
//! tokens), it never zeroes them. This crate knows nothing of candle: batches are plain `Vec<f32>`.
#![deny(missing_docs)]

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// The window and its gap (defined in `contract`; the root translation is relative to the root
/// at `LAST_OBSERVED`).
pub use contract::{is_masked, END_MASKED, FIRST_MASKED, LAST_OBSERVED, WINDOW};

/// Token type id of a frame token.
pub const TYPE_FRAME: u32 = 0;
/// Token type id of a morphology token.
pub const TYPE_MORPHOLOGY: u32 = 1;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A sample does not agree with the configuration or the statistics.
    #[error("sample {sample_idx}: {problem}")]
    BadSample {
        /// Index of the sample in the batch.
        sample_idx: usize,
        /// What is wrong.
        problem: String,
    },
    /// A name that is not a token design.
    #[error("unknown token design '{0}' (expected one, bone or time-bone)")]
    UnknownDesign(String),
    /// Statistics asked of no samples.
    #[error("cannot compute normalisation statistics from no training windows")]
    NoSamples,
}

/// What the radius inputs measure: the paper's radius, or the radius over the bone's length (a
/// girth that does not grow with overall size, which the lengths already carry; a departure from
/// the paper, docs/DECISIONS.md).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RadiusInput {
    /// The proxy cylinder's radius, metres (the paper's).
    #[default]
    Absolute,
    /// The radius divided by the bone's length (at least [`RadiusInput::MIN_LENGTH_M`]).
    OverLength,
}

impl RadiusInput {
    /// The shortest length a radius is divided by, metres (no bone of a humanoid is shorter).
    pub const MIN_LENGTH_M: f32 = 0.01;

    /// Whether this is the paper's radius (kept out of written configs, which then stay as
    /// they were before the choice existed).
    pub fn is_absolute(&self) -> bool {
        *self == RadiusInput::Absolute
    }

    /// The command-line name (`absolute`, `over-length`).
    pub fn name(self) -> &'static str {
        match self {
            RadiusInput::Absolute => "absolute",
            RadiusInput::OverLength => "over-length",
        }
    }
}

/// How morphology enters the token sequence (the paper's three designs; docs/DECISIONS.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TokenDesign {
    /// 40 frame tokens and one morphology token (all lengths, then all radii).
    One,
    /// 40 frame tokens and one token per bone (its length and radius).
    Bone,
    /// 40 tokens, each a frame's values concatenated with all lengths and radii.
    TimeBone,
}

impl TokenDesign {
    /// All designs, in the paper's order.
    pub const ALL: [TokenDesign; 3] = [TokenDesign::One, TokenDesign::Bone, TokenDesign::TimeBone];

    /// The command-line name (`one`, `bone`, `time-bone`).
    pub fn name(self) -> &'static str {
        match self {
            TokenDesign::One => "one",
            TokenDesign::Bone => "bone",
            TokenDesign::TimeBone => "time-bone",
        }
    }

    /// The paper's name (`One-token`, ...).
    pub fn paper_name(self) -> &'static str {
        match self {
            TokenDesign::One => "One-token",
            TokenDesign::Bone => "Bone-token",
            TokenDesign::TimeBone => "Time-Bone-token",
        }
    }
}

impl fmt::Display for TokenDesign {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TokenDesign {
    type Err = Error;
    fn from_str(text: &str) -> Result<Self, Error> {
        match text.to_ascii_lowercase().replace('_', "-").as_str() {
            "one" | "one-token" => Ok(TokenDesign::One),
            "bone" | "bone-token" => Ok(TokenDesign::Bone),
            "time-bone" | "timebone" | "time-bone-token" => Ok(TokenDesign::TimeBone),
            _ => Err(Error::UnknownDesign(text.to_string())),
        }
    }
}

/// A token design and whether radii are part of the input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct TokenConfig {
    /// The design.
    pub design: TokenDesign,
    /// Whether the proxy radii are in the input (bone lengths always are).
    pub radius: bool,
}

impl TokenConfig {
    /// All six configurations: designs in order, radius off then on.
    pub fn all() -> Vec<TokenConfig> {
        TokenDesign::ALL
            .iter()
            .flat_map(|&design| {
                [false, true]
                    .into_iter()
                    .map(move |radius| TokenConfig { design, radius })
            })
            .collect()
    }

    /// A short name such as `bone-radius` or `one-noradius`.
    pub fn name(&self) -> String {
        format!(
            "{}-{}",
            self.design.name(),
            if self.radius { "radius" } else { "noradius" }
        )
    }

    /// Morphology values per joint: the length, and the radius when present.
    pub fn morph_per_joint(&self) -> usize {
        if self.radius {
            2
        } else {
            1
        }
    }

    /// Width of a frame token: D = 3J + 3, plus all morphology values for Time-Bone.
    pub fn frame_token_width(&self, n_joints: usize) -> usize {
        let motion = frame_values_width(n_joints);
        match self.design {
            TokenDesign::TimeBone => motion + n_joints * self.morph_per_joint(),
            _ => motion,
        }
    }

    /// Number of morphology tokens: 1 (One), J (Bone), 0 (Time-Bone).
    pub fn n_morph_tokens(&self, n_joints: usize) -> usize {
        match self.design {
            TokenDesign::One => 1,
            TokenDesign::Bone => n_joints,
            TokenDesign::TimeBone => 0,
        }
    }

    /// Width of a morphology token (0 when there are none).
    pub fn morph_token_width(&self, n_joints: usize) -> usize {
        match self.design {
            TokenDesign::One => n_joints * self.morph_per_joint(),
            TokenDesign::Bone => self.morph_per_joint(),
            TokenDesign::TimeBone => 0,
        }
    }

    /// Tokens in the sequence: the 40 frames, then the morphology tokens.
    pub fn n_tokens(&self, n_joints: usize) -> usize {
        WINDOW + self.n_morph_tokens(n_joints)
    }

    /// Type ids, position ids and mask flags of the sequence.
    pub fn layout(&self, n_joints: usize) -> TokenLayout {
        let n_morph = self.n_morph_tokens(n_joints);
        let mut layout = TokenLayout {
            type_ids: vec![TYPE_FRAME; WINDOW],
            position_ids: (0..WINDOW as u32).collect(),
            masked: (0..WINDOW).map(is_masked).collect(),
        };
        layout
            .type_ids
            .extend(std::iter::repeat_n(TYPE_MORPHOLOGY, n_morph));
        layout.position_ids.extend(0..n_morph as u32);
        layout.masked.extend(std::iter::repeat_n(false, n_morph));
        layout
    }
}

/// Per-token ids of a sequence (the same for every sample of a configuration).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TokenLayout {
    /// [`TYPE_FRAME`] or [`TYPE_MORPHOLOGY`] per token.
    pub type_ids: Vec<u32>,
    /// Frame index for frame tokens, bone index for Bone tokens, 0 for the One token.
    pub position_ids: Vec<u32>,
    /// Whether the token is a masked frame (gets the mask embedding).
    pub masked: Vec<bool>,
}

/// Values per frame: Euler angles of every joint, then the root translation (D = 3J + 3).
pub fn frame_values_width(n_joints: usize) -> usize {
    3 * n_joints + 3
}

/// Loss weight of each frame value: 1 / (1 + depth) for a joint's three angles, the root's
/// weight (depth 0, so 1) for the root translation.
pub fn loss_weights(depths: &[usize]) -> Vec<f32> {
    let mut weights: Vec<f32> = depths
        .iter()
        .flat_map(|&depth| [1.0 / (1.0 + depth as f32); 3])
        .collect();
    weights.extend([1.0; 3]);
    weights
}

/// The frame of reference of a window's frame values: the world's, or the window's own heading
/// (the root turned about the vertical so that its yaw, the first angle of its YXZ Euler triple,
/// is zero at the last observed frame; the root translation turned with it). In either frame the
/// root translation is relative to the root at the last observed frame. Turning about the vertical
/// is rigid, so joint positions, their errors and the cubic base are the same in both; what
/// changes is that a window's heading no longer reaches the encoder (a departure from the paper,
/// as in the LAFAN1 benchmark's own code).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Framing {
    /// World axes (the paper's).
    #[default]
    World,
    /// The heading of the last observed frame.
    Heading,
}

impl Framing {
    /// Whether this is the paper's world frame (what an old checkpoint implies).
    pub fn is_world(&self) -> bool {
        *self == Framing::World
    }

    /// The name of the option's value.
    pub fn name(self) -> &'static str {
        match self {
            Framing::World => "world",
            Framing::Heading => "heading",
        }
    }
}

/// Turns a root offset `[x, y, z]` by `angle` radians about the vertical (Y), as
/// `Quat::from_rotation_y(angle)` does.
fn turn_about_vertical(offset: [f32; 3], angle: f32) -> [f32; 3] {
    let (sin, cos) = angle.sin_cos();
    [
        cos * offset[0] + sin * offset[2],
        offset[1],
        -sin * offset[0] + cos * offset[2],
    ]
}

/// One window as plain slices.
#[derive(Clone, Copy, Debug)]
pub struct Sample<'a> {
    /// `[40, J, 3]` Euler angles, radians.
    pub euler: &'a [f32],
    /// `[40, 3]` root positions, metres.
    pub root: &'a [f32],
    /// `[J]` bone lengths, metres.
    pub bone_lengths_m: &'a [f32],
    /// `[J]` proxy radii, metres.
    pub radii_m: &'a [f32],
}

impl<'a> Sample<'a> {
    /// Window `window_idx` of a dataset, with its character's lengths and radii.
    pub fn from_dataset(dataset: &'a motion_data::Dataset, window_idx: usize) -> Sample<'a> {
        let character = &dataset.manifest.characters[dataset.character[window_idx] as usize];
        Sample {
            euler: dataset.window_euler(window_idx),
            root: dataset.window_root(window_idx),
            bone_lengths_m: &character.bone_lengths_m,
            radii_m: &character.radii_m,
        }
    }

    /// Number of joints (from the lengths).
    pub fn n_joints(&self) -> usize {
        self.bone_lengths_m.len()
    }

    fn check(&self, sample_idx: usize, n_joints: usize) -> Result<(), Error> {
        let bad = |problem: String| {
            Err(Error::BadSample {
                sample_idx,
                problem,
            })
        };
        if self.bone_lengths_m.len() != n_joints || self.radii_m.len() != n_joints {
            return bad(format!(
                "{} lengths and {} radii, expected {n_joints} joints",
                self.bone_lengths_m.len(),
                self.radii_m.len()
            ));
        }
        if self.euler.len() != WINDOW * n_joints * 3 || self.root.len() != WINDOW * 3 {
            return bad(format!(
                "{} Euler values and {} root values, expected {} and {}",
                self.euler.len(),
                self.root.len(),
                WINDOW * n_joints * 3,
                WINDOW * 3
            ));
        }
        Ok(())
    }

    /// Raw (unnormalised) frame values `[40, D]`: Euler angles, then root minus root at frame 9.
    pub fn frame_values(&self) -> Vec<f32> {
        self.frame_values_in(Framing::World)
    }

    /// [`Sample::frame_values`] in `framing`: under [`Framing::Heading`] the root's yaw has the
    /// window's [`Sample::heading`] taken off at every frame and the root translation is turned
    /// back by it.
    pub fn frame_values_in(&self, framing: Framing) -> Vec<f32> {
        let n_joints = self.n_joints();
        let width = frame_values_width(n_joints);
        let anchor = self.root_anchor();
        let heading = self.heading_in(framing);
        let mut values = Vec::with_capacity(WINDOW * width);
        for frame in 0..WINDOW {
            let start = values.len();
            values.extend_from_slice(&self.euler[frame * n_joints * 3..(frame + 1) * n_joints * 3]);
            let offset: [f32; 3] =
                std::array::from_fn(|axis| self.root[frame * 3 + axis] - anchor[axis]);
            match framing {
                Framing::World => values.extend_from_slice(&offset),
                Framing::Heading => {
                    values[start] -= heading;
                    values.extend_from_slice(&turn_about_vertical(offset, -heading));
                }
            }
        }
        values
    }

    /// The root's yaw at the last observed frame (radians, the first angle of its Euler triple):
    /// what [`Framing::Heading`] takes off.
    pub fn heading(&self) -> f32 {
        self.euler[LAST_OBSERVED * self.n_joints() * 3]
    }

    /// The angle `framing` takes off the window: its heading, or 0 in the world frame.
    pub fn heading_in(&self, framing: Framing) -> f32 {
        match framing {
            Framing::World => 0.0,
            Framing::Heading => self.heading(),
        }
    }

    /// The root position at the last observed frame, which root translations are relative to.
    pub fn root_anchor(&self) -> [f32; 3] {
        let at = LAST_OBSERVED * 3;
        [self.root[at], self.root[at + 1], self.root[at + 2]]
    }

    /// Raw morphology values `[2J]`: all lengths, then all radii.
    pub fn morph_values(&self) -> Vec<f32> {
        self.morph_values_as(RadiusInput::Absolute)
    }

    /// Raw morphology values `[2J]`: all lengths, then all radii measured as `input` says.
    pub fn morph_values_as(&self, input: RadiusInput) -> Vec<f32> {
        let mut values = self.bone_lengths_m.to_vec();
        match input {
            RadiusInput::Absolute => values.extend_from_slice(self.radii_m),
            RadiusInput::OverLength => values.extend(
                self.radii_m
                    .iter()
                    .zip(self.bone_lengths_m)
                    .map(|(r, l)| r / l.max(RadiusInput::MIN_LENGTH_M)),
            ),
        }
        values
    }
}

/// Converts frame values `[40, D]` back to Euler angles `[40, J, 3]` and root positions `[40, 3]`.
pub fn frame_values_to_motion(
    values: &[f32],
    n_joints: usize,
    root_anchor: [f32; 3],
) -> (Vec<f32>, Vec<f32>) {
    frame_values_to_motion_turned(values, n_joints, root_anchor, 0.0)
}

/// [`frame_values_to_motion`] for values in a window's heading frame: the `heading` that
/// [`Sample::frame_values_in`] took off is put back (0: the world frame, values as they are).
pub fn frame_values_to_motion_turned(
    values: &[f32],
    n_joints: usize,
    root_anchor: [f32; 3],
    heading: f32,
) -> (Vec<f32>, Vec<f32>) {
    let width = frame_values_width(n_joints);
    let n_frames = values.len() / width;
    let mut euler = Vec::with_capacity(n_frames * n_joints * 3);
    let mut root = Vec::with_capacity(n_frames * 3);
    for frame in values.chunks_exact(width) {
        let start = euler.len();
        euler.extend_from_slice(&frame[..n_joints * 3]);
        let mut offset: [f32; 3] = std::array::from_fn(|axis| frame[n_joints * 3 + axis]);
        if heading != 0.0 {
            euler[start] += heading;
            offset = turn_about_vertical(offset, heading);
        }
        for (offset, anchor) in offset.iter().zip(&root_anchor) {
            root.push(offset + anchor);
        }
    }
    (euler, root)
}

/// Per-channel normalisation statistics (computed on the training split only).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Mean of each frame value, `[D]`.
    pub frame_mean: Vec<f32>,
    /// Standard deviation of each frame value, `[D]` (never below [`Normalisation::MIN_STD`]).
    pub frame_std: Vec<f32>,
    /// Mean of each morphology value, `[2J]` (lengths, then radii).
    pub morph_mean: Vec<f32>,
    /// Standard deviation of each morphology value, `[2J]`.
    pub morph_std: Vec<f32>,
    /// What the radius values (and their statistics) measure; absent in a config: the paper's.
    #[serde(default, skip_serializing_if = "RadiusInput::is_absolute")]
    pub radius_input: RadiusInput,
    /// The frame the frame values (and their statistics) are in; absent in a config: the world's.
    #[serde(default, skip_serializing_if = "Framing::is_world")]
    pub framing: Framing,
}

impl Normalisation {
    /// Floor of the standard deviations (a constant channel is centred, not blown up).
    pub const MIN_STD: f32 = 1e-3;

    /// Statistics over every frame of the given (training) samples.
    pub fn from_samples(samples: &[Sample]) -> Result<Normalisation, Error> {
        Self::from_samples_with(samples, RadiusInput::Absolute)
    }

    /// [`Normalisation::from_samples`] with the radius inputs measured as `radius_input` says.
    pub fn from_samples_with(
        samples: &[Sample],
        radius_input: RadiusInput,
    ) -> Result<Normalisation, Error> {
        Self::from_samples_framed(samples, radius_input, Framing::World)
    }

    /// [`Normalisation::from_samples_with`] over the frame values in `framing`.
    pub fn from_samples_framed(
        samples: &[Sample],
        radius_input: RadiusInput,
        framing: Framing,
    ) -> Result<Normalisation, Error> {
        let first = samples.first().ok_or(Error::NoSamples)?;
        let n_joints = first.n_joints();
        for (idx, sample) in samples.iter().enumerate() {
            sample.check(idx, n_joints)?;
        }
        let width = frame_values_width(n_joints);
        let mut frame = Moments::new(width);
        let mut morph = Moments::new(2 * n_joints);
        for sample in samples {
            for values in sample.frame_values_in(framing).chunks_exact(width) {
                frame.add(values);
            }
            morph.add(&sample.morph_values_as(radius_input));
        }
        let (frame_mean, frame_std) = frame.finish();
        let (morph_mean, morph_std) = morph.finish();
        Ok(Normalisation {
            frame_mean,
            frame_std,
            morph_mean,
            morph_std,
            radius_input,
            framing,
        })
    }

    /// The statistics with every angle channel's standard deviation raised to at least
    /// `floor` radians (the root channels keep theirs). A channel that barely moves in the
    /// training windows (a joint one source's rig lacks, placed on a straight bone: its
    /// spread is a degree or less) would otherwise turn another rig's few degrees there into
    /// tens of standard deviations, far outside anything the encoder trained on. The loss is
    /// unchanged by it (its weights undo the scale); what changes is how far the encoder's
    /// inputs reach on such channels. `floor` 0 leaves the statistics as they are.
    pub fn with_angle_floor(mut self, floor: f32) -> Normalisation {
        let angles = 3 * self.n_joints();
        for std in &mut self.frame_std[..angles] {
            *std = std.max(floor);
        }
        self
    }

    /// Identity statistics for `n_joints` (mean 0, std 1).
    pub fn identity(n_joints: usize) -> Normalisation {
        let width = frame_values_width(n_joints);
        Normalisation {
            frame_mean: vec![0.0; width],
            frame_std: vec![1.0; width],
            morph_mean: vec![0.0; 2 * n_joints],
            morph_std: vec![1.0; 2 * n_joints],
            radius_input: RadiusInput::Absolute,
            framing: Framing::World,
        }
    }

    /// Number of joints the statistics are for.
    pub fn n_joints(&self) -> usize {
        self.morph_mean.len() / 2
    }

    /// Turns normalised frame values (any number of frames) back into raw values, in place.
    pub fn denormalise_frames(&self, values: &mut [f32]) {
        let width = self.frame_mean.len();
        for frame in values.chunks_exact_mut(width) {
            for ((v, mean), std) in frame.iter_mut().zip(&self.frame_mean).zip(&self.frame_std) {
                *v = *v * std + mean;
            }
        }
    }
}

/// Running mean and variance (two sums in f64).
struct Moments {
    count: f64,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
}

impl Moments {
    fn new(width: usize) -> Self {
        Moments {
            count: 0.0,
            sum: vec![0.0; width],
            sum_sq: vec![0.0; width],
        }
    }

    fn add(&mut self, values: &[f32]) {
        self.count += 1.0;
        for ((s, q), &v) in self.sum.iter_mut().zip(&mut self.sum_sq).zip(values) {
            *s += v as f64;
            *q += (v as f64) * (v as f64);
        }
    }

    fn finish(&self) -> (Vec<f32>, Vec<f32>) {
        let mean: Vec<f64> = self.sum.iter().map(|s| s / self.count).collect();
        let std = self
            .sum_sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| {
                let var = (q / self.count - m * m).max(0.0);
                (var.sqrt() as f32).max(Normalisation::MIN_STD)
            })
            .collect();
        (mean.iter().map(|&m| m as f32).collect(), std)
    }
}

/// A batch of token sequences, row-major plain data.
#[derive(Clone, Debug, PartialEq)]
pub struct TokenBatch {
    /// The configuration the batch was built for.
    pub config: TokenConfig,
    /// Joints per frame.
    pub n_joints: usize,
    /// Samples in the batch.
    pub batch_size: usize,
    /// `[B, 40, frame_token_width]` normalised frame tokens; masked frames' motion values are 0.
    pub frames: Vec<f32>,
    /// `[B, n_morph_tokens, morph_token_width]` normalised morphology tokens (empty for Time-Bone).
    pub morph: Vec<f32>,
    /// `[B, 40, D]` normalised frame values of every frame (what the model should output).
    pub targets: Vec<f32>,
    /// `[B, 3]` root position at frame 9 of each sample (to turn predictions back into motion).
    pub root_anchors: Vec<[f32; 3]>,
    /// `[B]` the heading each sample's values were turned by (0 in the world frame; to turn
    /// predictions back, [`frame_values_to_motion_turned`]).
    pub headings: Vec<f32>,
    /// Type and position ids, mask flags.
    pub layout: TokenLayout,
}

impl TokenBatch {
    /// Width of a frame token.
    pub fn frame_width(&self) -> usize {
        self.config.frame_token_width(self.n_joints)
    }

    /// Width of a morphology token.
    pub fn morph_width(&self) -> usize {
        self.config.morph_token_width(self.n_joints)
    }

    /// Number of morphology tokens per sample.
    pub fn n_morph_tokens(&self) -> usize {
        self.config.n_morph_tokens(self.n_joints)
    }
}

/// Builds the tokens of `samples` for `config`, normalised with `normalisation`.
pub fn make_batch(
    config: TokenConfig,
    normalisation: &Normalisation,
    samples: &[Sample],
) -> Result<TokenBatch, Error> {
    let n_joints = normalisation.n_joints();
    let motion_width = frame_values_width(n_joints);
    let frame_width = config.frame_token_width(n_joints);
    let n_morph_tokens = config.n_morph_tokens(n_joints);
    let per_joint = config.morph_per_joint();
    let mut frames = Vec::with_capacity(samples.len() * WINDOW * frame_width);
    let mut morph = Vec::with_capacity(samples.len() * n_joints * per_joint);
    let mut targets = Vec::with_capacity(samples.len() * WINDOW * motion_width);
    let mut root_anchors = Vec::with_capacity(samples.len());
    let mut headings = Vec::with_capacity(samples.len());
    for (sample_idx, sample) in samples.iter().enumerate() {
        sample.check(sample_idx, n_joints)?;
        let mut values = sample.frame_values_in(normalisation.framing);
        for frame in values.chunks_exact_mut(motion_width) {
            for ((v, mean), std) in frame
                .iter_mut()
                .zip(&normalisation.frame_mean)
                .zip(&normalisation.frame_std)
            {
                *v = (*v - mean) / std;
            }
        }
        let raw_morph = sample.morph_values_as(normalisation.radius_input);
        let norm_morph: Vec<f32> = raw_morph
            .iter()
            .zip(&normalisation.morph_mean)
            .zip(&normalisation.morph_std)
            .map(|((v, mean), std)| (v - mean) / std)
            .collect();
        let (lengths, radii) = norm_morph.split_at(n_joints);
        // All lengths, then (with radius) all radii: the One token and the Time-Bone suffix.
        let mut all_morph = lengths.to_vec();
        if config.radius {
            all_morph.extend_from_slice(radii);
        }
        for (frame_idx, frame) in values.chunks_exact(motion_width).enumerate() {
            if is_masked(frame_idx) {
                frames.extend(std::iter::repeat_n(0.0, motion_width));
            } else {
                frames.extend_from_slice(frame);
            }
            if config.design == TokenDesign::TimeBone {
                frames.extend_from_slice(&all_morph);
            }
        }
        match config.design {
            TokenDesign::One => morph.extend_from_slice(&all_morph),
            TokenDesign::Bone => {
                for joint in 0..n_joints {
                    morph.push(lengths[joint]);
                    if config.radius {
                        morph.push(radii[joint]);
                    }
                }
            }
            TokenDesign::TimeBone => {}
        }
        targets.extend_from_slice(&values);
        root_anchors.push(sample.root_anchor());
        headings.push(sample.heading_in(normalisation.framing));
    }
    debug_assert_eq!(
        morph.len(),
        samples.len() * n_morph_tokens * config.morph_token_width(n_joints)
    );
    Ok(TokenBatch {
        config,
        n_joints,
        batch_size: samples.len(),
        frames,
        morph,
        targets,
        root_anchors,
        headings,
        layout: config.layout(n_joints),
    })
}

pub mod synthetic;

#[cfg(test)]
mod tests;

//! The encoder's configuration (`config.json`'s `model`): its sizes, its token design and the
//! curve its output corrects.

use serde::{Deserialize, Serialize};
use tokens::{TokenConfig, WINDOW};

/// Architecture and token configuration, saved as part of `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Token design and radius flag.
    pub tokens: TokenConfig,
    /// Joints per frame.
    pub n_joints: usize,
    /// Model width.
    #[serde(default = "default_d_model")]
    pub d_model: usize,
    /// Encoder layers.
    #[serde(default = "default_n_layers")]
    pub n_layers: usize,
    /// Attention heads.
    #[serde(default = "default_n_heads")]
    pub n_heads: usize,
    /// Feed-forward width.
    #[serde(default = "default_d_ff")]
    pub d_ff: usize,
    /// Dropout probability (attention weights, residual branches, feed-forward).
    #[serde(default = "default_dropout")]
    pub dropout: f32,
    /// Layer-norm epsilon.
    #[serde(default = "default_eps")]
    pub layer_norm_eps: f64,
    /// What the encoder's output is added to on the masked frames (an interpolation of the
    /// observed frames around the gap, or nothing).
    #[serde(default = "Base::linear")]
    pub base: Base,
    /// The encoder sees each window's observed frames relative to the mean of the gap's two
    /// ends (frames 9 and 30), channel by channel (a departure, `--relative-input`): a constant
    /// offset of a channel over the window (a source rig's rest conventions, the heading) leaves
    /// the encoder's correction unchanged. The base curve still uses the absolute values.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub relative_input: bool,
}

/// The interpolation of the observed frames that the encoder corrects: its output on a masked
/// frame is added to this curve (in normalised values; both curves are affine, so normalising
/// commutes with them).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Base {
    /// Nothing: the masked frames are predicted from scratch.
    None,
    /// A cubic Hermite curve between frames 9 and 30 whose end velocities are those of the
    /// observed motion (frames 8 to 9 and 30 to 31), blended with the straight line between
    /// them: `angle_share` for the joint angles, `root_share` for the root (0: the line, 1:
    /// the cubic). The straight lines ([`Base::linear`]) and our default
    /// ([`Base::cubic_default`]) are two of its settings. Written `cubic` in checkpoints.
    #[serde(rename = "cubic")]
    Hermite {
        /// Weight of the cubic for the Euler angles (0: linear, 1: cubic).
        angle_share: f32,
        /// Weight of the cubic for the root translation.
        root_share: f32,
    },
}

impl Base {
    /// Straight lines between frames 9 and 30 (the base of checkpoints written before `base`).
    pub fn linear() -> Base {
        Base::Hermite {
            angle_share: 0.0,
            root_share: 0.0,
        }
    }

    /// Our default (the paper does not describe a base): the cubic for the root, half
    /// of it for the angles. Chosen on the training windows of `data/cmu/morph` as a fixed
    /// interpolation (depth-weighted L1 of the angles 0.0276 linear, 0.0288 cubic, 0.0254 half;
    /// root error 3.71 cm linear, 2.42 cm cubic; docs/DECISIONS.md).
    pub fn cubic_default() -> Base {
        Base::Hermite {
            angle_share: 0.5,
            root_share: 1.0,
        }
    }

    /// Per masked frame and value, the weights of frames 8, 9, 30 and 31: `[4][40 * D]`.
    pub(crate) fn weights(self, n_values: usize) -> Option<[Vec<f32>; 4]> {
        let Base::Hermite {
            angle_share,
            root_share,
        } = self
        else {
            return None;
        };
        let span = (tokens::END_MASKED - tokens::LAST_OBSERVED) as f32;
        let mut w: [Vec<f32>; 4] = Default::default();
        for frame in 0..WINDOW {
            let t = if tokens::is_masked(frame) {
                (frame - tokens::LAST_OBSERVED) as f32 / span
            } else {
                0.0
            };
            // Hermite basis with velocities m0 = span (p9 - p8), m1 = span (p31 - p30).
            let [h00, h10, h01, h11] = contract::hermite_basis(t);
            let cubic = [-span * h10, h00 + span * h10, h01 - span * h11, span * h11];
            let linear = [0.0, 1.0 - t, t, 0.0];
            for value in 0..n_values {
                let share = if value + 3 >= n_values {
                    root_share
                } else {
                    angle_share
                };
                for k in 0..4 {
                    w[k].push(if tokens::is_masked(frame) {
                        linear[k] + share * (cubic[k] - linear[k])
                    } else {
                        0.0
                    });
                }
            }
        }
        Some(w)
    }
}

fn default_d_model() -> usize {
    256
}
fn default_n_layers() -> usize {
    3
}
fn default_n_heads() -> usize {
    8
}
fn default_d_ff() -> usize {
    1024
}
fn default_dropout() -> f32 {
    0.1
}
fn default_eps() -> f64 {
    1e-5
}

impl Config {
    /// Checks the sizes before anything is allocated for them: joints 1 to
    /// `contract::limits::MAX_JOINTS`, width 1 to 8,192 and a multiple of the heads, 1 to 64
    /// layers, feed-forward 1 to 65,536, dropout in [0, 1), a positive finite layer-norm epsilon.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let mut problems = Vec::new();
        if self.n_joints == 0 || self.n_joints > contract::limits::MAX_JOINTS {
            problems.push(format!(
                "n_joints {} (1 to {})",
                self.n_joints,
                contract::limits::MAX_JOINTS
            ));
        }
        if self.d_model == 0 || self.d_model > 8192 {
            problems.push(format!("d_model {} (1 to 8192)", self.d_model));
        }
        if self.n_heads == 0
            || (self.d_model / self.n_heads.max(1)) * self.n_heads.max(1) != self.d_model
        {
            problems.push(format!(
                "n_heads {} (at least 1, dividing d_model {})",
                self.n_heads, self.d_model
            ));
        }
        if self.n_layers == 0 || self.n_layers > 64 {
            problems.push(format!("n_layers {} (1 to 64)", self.n_layers));
        }
        if self.d_ff == 0 || self.d_ff > 65_536 {
            problems.push(format!("d_ff {} (1 to 65536)", self.d_ff));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            problems.push(format!("dropout {} (0 to below 1)", self.dropout));
        }
        if !(self.layer_norm_eps > 0.0 && self.layer_norm_eps.is_finite()) {
            problems.push(format!("layer_norm_eps {} (positive)", self.layer_norm_eps));
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems.join(", "))
        }
    }

    /// The paper's defaults (3 layers, 256 wide, 8 heads, feed-forward 1024, dropout 0.1), with
    /// our cubic base ([`Base::cubic_default`]).
    pub fn paper(tokens: TokenConfig, n_joints: usize) -> Config {
        Config {
            tokens,
            n_joints,
            d_model: default_d_model(),
            n_layers: default_n_layers(),
            n_heads: default_n_heads(),
            d_ff: default_d_ff(),
            dropout: default_dropout(),
            layer_norm_eps: default_eps(),
            base: Base::cubic_default(),
            relative_input: false,
        }
    }

    /// A tiny model for tests (1 layer, 32 wide, 4 heads, feed-forward 64, no dropout).
    pub fn tiny(tokens: TokenConfig, n_joints: usize) -> Config {
        Config {
            d_model: 32,
            n_layers: 1,
            n_heads: 4,
            d_ff: 64,
            dropout: 0.0,
            ..Config::paper(tokens, n_joints)
        }
    }

    /// Values predicted per frame (D = 3J + 3).
    pub fn n_outputs(&self) -> usize {
        tokens::frame_values_width(self.n_joints)
    }
}

//! Synthetic paper-sized inputs shared by the criterion benches and `examples/profile.rs`.

use model::{CheckpointConfig, Config};
use tokens::{Normalisation, Sample, TokenConfig, WINDOW};

/// Joints per frame (the CMU body model).
pub const J: usize = 22;

/// Random windows of `J` joints (owned; [`Windows::samples`] borrows them).
pub struct Windows {
    euler: Vec<Vec<f32>>,
    root: Vec<f32>,
    lengths: Vec<f32>,
    radii: Vec<f32>,
}

impl Windows {
    /// `n` windows with angles uniform in [-1, 1), a drifting root and fixed bones.
    pub fn new(n: usize) -> Windows {
        let mut rng = model::Rng::new(3);
        Windows {
            euler: (0..n)
                .map(|_| {
                    (0..WINDOW * J * 3)
                        .map(|_| rng.uniform(-1.0, 1.0))
                        .collect()
                })
                .collect(),
            root: (0..WINDOW * 3).map(|i| i as f32 * 0.01).collect(),
            lengths: vec![0.2; J],
            radii: vec![0.05; J],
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

/// A paper-sized checkpoint configuration for `tokens` with identity normalisation.
pub fn config(tokens: TokenConfig, dataset: &str) -> CheckpointConfig {
    CheckpointConfig {
        model: Config::paper(tokens, J),
        normalisation: Normalisation::identity(J),
        joint_names: (0..J).map(|j| format!("j{j}")).collect(),
        joint_depths: vec![1; J],
        dataset: dataset.into(),
        seed: 0,
        morphology_range: None,
    }
}

//! Synthetic paper-sized inputs shared by the criterion benches and `examples/profile.rs`.

use model::{CheckpointConfig, Config};
use tokens::{Normalisation, Sample, TokenConfig};

/// Joints per frame (the CMU body model).
pub const J: usize = 22;

/// Random windows of `J` joints (`tokens::synthetic`; [`Windows::samples`] borrows them).
pub struct Windows(Vec<tokens::synthetic::OwnedWindow>);

impl Windows {
    /// `n` windows with angles uniform in [-1, 1), a drifting root and fixed bones.
    pub fn new(n: usize) -> Windows {
        Windows(tokens::synthetic::random_windows(n, J, 3))
    }

    /// The windows as samples.
    pub fn samples(&self) -> Vec<Sample<'_>> {
        tokens::synthetic::samples(&self.0)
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
        data_protocol: None,
    }
}

//! What the run tests share.

use std::path::PathBuf;

use experiments::{Protocol, RunSpec, Splits, TrainOptions};
use tokens::{TokenConfig, TokenDesign};

/// A scale-protocol run of One-token with radius, one epoch's worth of bookkeeping.
pub fn one_token_scale<'a>(
    dataset: &'a motion_data::Dataset,
    splits: &'a Splits,
    seed: u64,
    options: TrainOptions,
    out: PathBuf,
    resume: bool,
    label: &str,
) -> RunSpec<'a> {
    RunSpec {
        dataset,
        splits,
        tokens: TokenConfig {
            design: TokenDesign::One,
            radius: true,
        },
        seed,
        epochs: 1,
        options,
        out,
        resume,
        label: label.into(),
        protocol: Protocol::Scale,
    }
}

//! What the run tests share.

use std::path::PathBuf;

use experiments::{RunSpec, ScaleOptions, Schedule, Splits, TrainOptions};
use tokens::{TokenConfig, TokenDesign};

/// A scale-protocol run of One-token with radius.
pub fn one_token_scale<'a>(
    dataset: &'a motion_data::Dataset,
    splits: &'a Splits,
    seed: u64,
    options: TrainOptions,
    scale: ScaleOptions,
    out: PathBuf,
    resume: bool,
) -> RunSpec<'a> {
    RunSpec {
        dataset,
        splits,
        tokens: TokenConfig {
            design: TokenDesign::One,
            radius: true,
        },
        seed,
        options,
        schedule: Schedule::Scale(scale),
        out,
        resume,
        label: "one-token scale".into(),
    }
}

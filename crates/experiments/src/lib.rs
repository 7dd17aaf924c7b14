//! The experiments as a library: protocols and splits, augmentation, one training run (the
//! paper's epoch loop with early stopping, the scale protocol's step loop; checkpoints, logs,
//! curves, resume), the ablation runner returning its tables, the self-penetration meter and
//! how far a body lies from the training family. The measures of data and of finished runs
//! that train nothing (the correction gap, the asymmetry, the stored channels, the departures
//! tables) are the `reports` crate; the user's pipeline (predict and what it writes) is the
//! `pipeline` crate. The `inbetween` and `xtask` binaries parse arguments, show progress and
//! print.
//!
//! **Invariant:** no command-line parsing (the optional `clap` feature only derives `ValueEnum`
//! for the option enums), no printing to the terminal (progress and notes go through
//! [`Progress`]), no network or subprocess work.

pub mod ablation;
mod data;
mod family;
mod meter;
mod options;
mod recipe;
mod run;
mod windows;

pub use data::{
    load_dataset, load_dataset_for_speed, make_splits, make_splits_leaving_out, samples, thin_out,
    Splits,
};
pub use family::{BoneDistance, FamilyDistance};
pub use meter::{BodyMeter, HullMeter};
pub use options::{
    BaseChoice, EpochOptions, Protocol, Sampling, ScaleOptions, Schedule, SpeedRange, TrainOptions,
    PAPER_EPOCHS,
};
pub use recipe::RECIPE_FILE;
pub use run::{
    best_entry, best_epoch, finished_run, loss_series, read_timings, stopped_early, train_run,
    IntervalTiming, Progress, RunResult, RunSpec, Silent, TIMING_FILE,
};
pub use windows::WindowList;

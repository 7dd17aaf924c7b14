//! This crate provides the evaluation of in-betweening on the masked frames of a dataset's test
//! windows: the metrics of the paper and of in-betweening practice (docs/DECISIONS.md, "tokens, model and evaluation"), the spherical-interpolation baseline, summary
//! tables (Markdown, JSON, CSV).
//!
//! - [`Motion`] is one predicted or true window (Euler angles and root positions).
//! - [`evaluate`] compares predictions with the dataset and returns [`Metrics`]: the paper's loss,
//!   geodesic rotation error, global position error (forward kinematics on each character's own
//!   skeleton), and LAFAN1's L2Q, L2P and NPSS ([`PositionStats`] holds L2P's normalisation).
//! - [`slerp_baseline`] interpolates local rotations between frames 9 and 30 and the root linearly.
//! - [`PenetrationMeter`] is the hook for the self-penetration metric: the collision hulls belong to
//!   `motion-data`, so the caller passes a meter (or `None`, and the metric is left out).
//! - [`Summary`] and [`write_tables`] render rows of mean and standard deviation over seeds.
//! - [`SwapPairs`], [`SwapReport`] and [`arm_elevation_deg`] are the radius-swap test of the
//!   paper's Figure 6 over the test windows (a heavy body predicted with a light body's radii).
//! - [`BodyGroups`] and [`BodyReport`] break the test windows down per character (position error
//!   and self-penetration per body, for every model and curve, beside the ground truth's own).
//! - [`synthetic_dataset`] is a tiny deterministic dataset for tests and smoke runs.
//!
//! Design choices: everything is plain `f32` data and `glam` quaternions, no candle; predicted
//! Euler angles are compared with the dataset's unwrapped angles as they are (the paper's loss), and
//! the baseline picks, per frame, the Euler solution nearest the previous frame so that it is not
//! penalised for wrapping.
#![deny(missing_docs)]

mod bodies;
mod metrics;
mod swap;
mod synthetic;
mod table;

pub use bodies::{BodyGroups, BodyReport, BodyRow, BodyWindows, TRUTH_ROW};
pub use contract::Topology;
pub use metrics::{
    cubic_baseline, evaluate, evaluate_windows, forward_kinematics, linear_baseline,
    slerp_baseline, topology_of, Metrics, Motion, PenetrationMeter, PositionStats, Window,
};
pub use swap::{arm_elevation_deg, arm_elevation_of, SwapMeasure, SwapPairs, SwapReport, SwapRow};
pub use synthetic::synthetic_dataset;
pub use table::{write_tables, MeanStd, Summary, SummaryRow};

use std::path::PathBuf;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Predictions and windows do not agree.
    #[error("evaluation: {0}")]
    Mismatch(String),
    /// Writing an output failed.
    #[error(transparent)]
    Write(#[from] makehuman::Error),
    /// Serialising failed.
    #[error("cannot serialise {path}: {problem}")]
    Serialise {
        /// The output.
        path: PathBuf,
        /// What went wrong.
        problem: String,
    },
}

//! Pictures: a small deterministic raster canvas (points, lines, translucent polygons, a 5x7 font)
//! with PNG output ([`Canvas`]), the paper's Figure 2 (mesh, skeleton and proxy cylinders, front
//! and side views: [`figure2`]), picture strips of posed skeletons with their cylinders
//! ([`picture_strip`]) and loss curves ([`plot_loss_curves`]).
//!
//! **Invariant:** draws what it is given (characters, morphologies, posed joint positions, curves);
//! knows nothing of datasets, tokens or learning.

use std::path::PathBuf;

mod curves;
mod draw;

pub use curves::{plot_curves, plot_loss_curves, CurveSeries};
pub use draw::{
    bone_color, draw_cylinders, figure2, picture_strip, posed_segments, Canvas, StripRow, View,
};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Encoding the PNG failed.
    #[error("cannot encode the PNG {path}: {problem}")]
    Encode {
        /// The output path.
        path: PathBuf,
        /// What went wrong.
        problem: String,
    },
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] contract::WriteError),
}

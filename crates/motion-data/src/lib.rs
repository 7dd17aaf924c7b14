//! This crate provides motion import and export (BVH, glTF), retargeting of source motion to the
//! canonical skeleton of any character, the self-collision-aware adaptation of DESIGN.md section 4,
//! and the windowed dataset written to disk ([`Dataset`], [`Manifest`]).
//!
//! It knows nothing of tokens, candle or learning: the dataset is plain tensors plus a manifest.
#![deny(missing_docs)]

mod dataset;

use std::path::PathBuf;

pub use dataset::{
    CharacterInfo, CorrectionStats, Dataset, JointInfo, Manifest, Split, TakeInfo, EULER_ORDER,
    WINDOW,
};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A dataset folder or file is missing or malformed.
    #[error("dataset {path}: {problem}")]
    Dataset {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] makehuman::Error),
}

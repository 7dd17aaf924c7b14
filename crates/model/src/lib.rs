//! This crate provides the transformer encoder of the paper in candle, its deterministic
//! initialisation, the paper's loss, checkpoints, and prediction (training is the `training`
//! crate's).
//!
//! - [`Config`] is the architecture (paper defaults: 3 layers, d_model 256, 8 heads, feed-forward
//!   1024, ReLU, dropout 0.1) plus the token design; [`Encoder`] is built from a `VarBuilder`.
//! - [`initialise`] draws every weight from a seed ([`Model::initialised`]: a model of those
//!   weights).
//! - [`Model`] loads a checkpoint (`model.safetensors` + `config.json`, see [`CheckpointConfig`])
//!   and predicts ([`Prediction`]).
//!
//! ```no_run
//! # fn main() -> Result<(), model::Error> {
//! let device = candle_core::Device::Cpu;
//! let model = model::Model::load(std::path::Path::new("runs/bone/best"), &device)?;
//! println!("{}", model.config.model.tokens.name());
//! # Ok(()) }
//! ```
//!
//! Design choices: candle's CPU generator cannot be seeded, so every random number
//! (initialisation, shuffling, dropout) comes from [`kernels::Rng`], whose state is saved with
//! the checkpoint; same seed and same thread count give the same losses. Dense layers flatten the
//! batch so each is one matrix multiplication; products, norms and attention run through the fused
//! operations of [`kernels::ops`], which have backward passes, in training and inference. The
//! `avx512` feature (default) lets the kernels'
//! `gemm` pick AVX-512 kernels where the CPU has them (detected at run time); the `cuda` feature
//! forwards candle's.
#![deny(missing_docs)]

mod checkpoint;
mod config;
mod encoder;
mod frozen;
mod init;

use std::path::PathBuf;

pub use checkpoint::{
    loss as loss_with, predict as predict_with, read_config, read_tensors, write_json,
    write_tensors, CheckpointConfig, Model, MorphologyRange, Prediction, CONFIG_FILE, WEIGHTS_FILE,
};
pub use encoder::{
    loss_weight_tensor, masked_l1, masked_l1_over, Base, BatchTensors, Config, Encoder, Mode,
};
pub use init::{initialise, sorted_vars};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// Tokens could not be built.
    #[error(transparent)]
    Tokens(#[from] tokens::Error),
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A checkpoint file is malformed.
    #[error("checkpoint {path}: {problem}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A checkpoint does not fit the dataset or the asked-for design.
    #[error("checkpoint mismatch: {0}")]
    Mismatch(String),
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] contract::WriteError),
    /// The model computed a value that is not a finite number (nothing is written from it).
    #[error("the model's prediction of window {window} is not finite (the checkpoint's weights or the window's values are out of range)")]
    NotFinite {
        /// The window's index among those predicted.
        window: usize,
    },
}

#[cfg(test)]
mod tests;

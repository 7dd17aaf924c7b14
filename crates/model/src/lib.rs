//! This crate provides the transformer encoder of the paper in candle, its training with the
//! paper's loss, checkpoints, and prediction.
//!
//! - [`Config`] is the architecture (paper defaults: 3 layers, d_model 256, 8 heads, feed-forward
//!   1024, ReLU, dropout 0.1) plus the token design; [`Encoder`] is built from a `VarBuilder`.
//! - [`Trainer`] initialises deterministically from a seed, steps Adam (learning rate 1e-3) on
//!   the depth-weighted L1 loss of the masked frames, and saves resumable checkpoints.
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
//! (initialisation, shuffling, dropout) comes from this crate's [`Rng`], whose state is saved with
//! the checkpoint; same seed and same thread count give the same losses. Dense layers flatten the
//! batch so each is one matrix multiplication; training uses candle's differentiable softmax and
//! layer norm, inference the fused kernels. Adam is written out so that its moments can be saved.
//! The `avx512` feature (default) lets `gemm` pick AVX-512 kernels where the CPU has them (detected
//! at run time); the `cuda` feature forwards candle's.
#![deny(missing_docs)]

mod checkpoint;
mod encoder;
pub mod ops;
mod packed;
mod rng;
mod simd;
mod train;

use std::path::PathBuf;

pub use checkpoint::{
    CheckpointConfig, Model, MorphologyRange, Prediction, CONFIG_FILE, WEIGHTS_FILE,
};
pub use encoder::{loss_weight_tensor, masked_l1, Base, BatchTensors, Config, Encoder, Mode};
pub use rng::Rng;
pub use train::{EpochLog, TrainConfig, Trainer, TrainerState, OPTIMIZER_FILE, TRAINER_FILE};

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
    Write(#[from] makehuman::Error),
}

#[cfg(test)]
mod tests;

/// Sets up the process for fast CPU work; call it first thing in `main`, before any other
/// thread exists. Binaries that run the model call it (the xtask commands, the benches); without
/// it everything works, slower.
///
/// - It asks glibc to keep freed memory in the process (a no-op elsewhere). Each forward pass
///   allocates and frees buffers of several megabytes; by default glibc hands them back to the
///   kernel and the next pass pays a page fault for every 4 KiB it touches again (about a tenth
///   of an inference batch of 64 here). The mmap threshold goes to its maximum (32 MiB) and
///   trimming is turned off.
/// - Unless `CANDLE_NUM_THREADS` is set, it sets it to 1. Batches are split into one shard per
///   thread (rayon's, `RAYON_NUM_THREADS`), and candle's own pool for element-wise operations
///   would otherwise compete with the shards for the same cores (training steps about 25%
///   slower on 2 cores).
pub fn configure_process() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
        }
        const M_TRIM_THRESHOLD: std::ffi::c_int = -1;
        const M_MMAP_THRESHOLD: std::ffi::c_int = -3;
        // Safety: mallopt only changes allocator parameters; both values are in range.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, std::ffi::c_int::MAX);
        }
    }
}

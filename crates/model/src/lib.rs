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
mod config;
mod encoder;
pub mod fk;
mod frozen;
mod ops;
mod packed;
mod precision;
mod rng;
mod simd;
mod train;

use std::path::PathBuf;

pub use checkpoint::{
    read_tensors, CheckpointConfig, Model, MorphologyRange, Prediction, CONFIG_FILE, WEIGHTS_FILE,
};
pub use encoder::{loss_weight_tensor, masked_l1, Base, BatchTensors, Config, Encoder, Mode};
/// The CPU kernels' public face: the dense layer the encoder and the training step run (for
/// benchmarks that time it on other shapes).
pub mod kernels {
    pub use crate::ops::dense::{linear, linear_transposed};
}
pub use packed::{cap_kernel_path, detected_kernel_path, kernel_path, KernelPath};
pub use precision::{bf16_available, precision, set_precision, Precision};
pub use rng::Rng;
pub use train::{
    EpochLog, GradientNorms, Schedule, TrainConfig, Trainer, TrainerState, OPTIMIZER_FILE,
    TRAINER_FILE,
};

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

/// Sets up the process for fast CPU work; call it first thing in `main`, before any other
/// thread exists. Binaries that run the model call it (the xtask commands, the benches); without
/// it everything works, slower.
///
/// - It asks glibc to keep freed memory in the process (a no-op elsewhere). Each forward pass
///   allocates and frees buffers of several megabytes; by default glibc hands them back to the
///   kernel and the next pass pays a page fault for every 4 KiB it touches again (about a tenth
///   of an inference batch of 64 here). The mmap threshold goes to its maximum (32 MiB) and
///   trimming is turned off. That is not enough where several threads allocate: a worker
///   thread's arena lives in 64 MiB heaps that glibc 2.36 unmaps whenever all of one is free,
///   and a training step whose buffers straddle two heaps faulted the second back in every step
///   (a position-loss step at 206 to 280 ms instead of 130, 5.9 million page faults in 250
///   steps instead of 1.1 million, in six runs of eight). One arena for all threads ends that
///   but slows batch-1 inference (median +17% over six paired runs), so the xtask binary uses
///   mimalloc as its global allocator instead; a library user's binary may do the same.
/// - Unless `CANDLE_NUM_THREADS` is set, it sets it to 1. Batches are split into one shard per
///   thread (rayon's, `RAYON_NUM_THREADS`), and candle's own pool for element-wise operations
///   would otherwise compete with the shards for the same cores (training steps about 25%
///   slower on 2 cores).
/// - It sets flush-to-zero and denormals-are-zero (MXCSR) on this thread and on every thread of
///   rayon's global pool, which it builds here with a start handler (see [`flush_denormals`]).
///   Subnormal floats arise as training goes on (attention probabilities sharpen) and each costs
///   a microcode assist: a full-protocol training slowed from 36 s to 92 s per epoch without it.
pub fn configure_process() {
    // Before any thread exists (rayon's below): a thread's first allocation picks its arena.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
        }
        const M_TRIM_THRESHOLD: std::ffi::c_int = -1;
        const M_MMAP_THRESHOLD: std::ffi::c_int = -3;
        // Safety: mallopt only changes allocator parameters; the values are in range.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, std::ffi::c_int::MAX);
        }
    }
    flush_denormals();
    // Fails only when the global pool already exists (a second call, or a test harness that
    // used rayon first); its threads then keep their modes, and `flush_denormals` per shard
    // covers the model's own parallel work.
    let _ = rayon::ThreadPoolBuilder::new()
        .start_handler(|_| flush_denormals())
        .build_global();
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}

/// Sets flush-to-zero and denormals-are-zero in this thread's MXCSR (x86-64; a no-op elsewhere):
/// subnormal results become 0 and subnormal inputs read as 0. Idempotent and cheap.
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        const FTZ: u32 = 1 << 15;
        const DAZ: u32 = 1 << 6;
        let mut csr: u32 = 0;
        // Safety: stmxcsr/ldmxcsr read and write this thread's SSE control register only; the
        // value written is the current one with two mode bits set (every x86-64 CPU has DAZ).
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags));
            if csr & (FTZ | DAZ) != FTZ | DAZ {
                csr |= FTZ | DAZ;
                std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, preserves_flags));
            }
        }
    }
}

/// Whether this thread flushes subnormal results to zero (what [`flush_denormals`] sets).
pub fn denormals_flushed() -> bool {
    let tiny = std::hint::black_box(1e-30f32);
    let scale = std::hint::black_box(1e-10f32);
    tiny * scale == 0.0
}

//! The CPU kernels the encoder runs on, its generator, and the process set-up they want.
//!
//! - [`ops`]: fused candle operations with backward passes (the dense layer, layer norm of a
//!   residual sum, softmax, attention, a bias add with optional ReLU), each tested against
//!   candle's composite operations; the threads' shards ([`ops::batch_shards`], [`ops::serially`]).
//! - [`simd`]: their row loops, compiled for AVX-512, AVX2 + FMA and baseline x86-64 and picked at
//!   run time, bit for bit the same values on each.
//! - [`packed`]: dense products over weights packed once for a frozen model (batch 1 and small
//!   batches), in an AVX-512 and an AVX2 version ([`KernelPath`], picked at run time, capped by
//!   `INBETWEEN_KERNEL`).
//! - [`Precision`]: fp32, or bf16 products on Intel's matrix units (AMX) where the CPU and OS
//!   allow it, chosen once per process.
//! - [`Rng`]: the seeded generator of initialisation, shuffling and dropout (candle's CPU
//!   generator cannot be seeded), with a vectorised dropout mask.
//! - [`configure_process`]: allocator, thread and floating-point settings, called first by binaries.
//!
//! Knows nothing of tokens, the encoder or training: shapes and slices in, values out.
#![deny(missing_docs)]

pub mod ops;
pub mod packed;
mod precision;
mod rng;
pub mod simd;

pub use packed::{cap_kernel_path, detected_kernel_path, kernel_path, KernelPath};
pub use precision::{bf16_available, precision, set_precision, Precision};
pub use rng::Rng;

/// Sets up the process for fast CPU work; call it first thing in `main`, before any other
/// thread exists. Binaries that run the model call it (`inbetween`, xtask, the benches); without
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
///   but slows batch-1 inference (median +17% over six paired runs), so the `inbetween` and xtask binaries use
///   mimalloc as their global allocator instead; a library user's binary may do the same.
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

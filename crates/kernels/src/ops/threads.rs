//! The thread policy of the kernels: one shard of a data-parallel batch per worker, kernels
//! serial inside a shard, parallel rows for large inputs otherwise.

#[allow(unused_imports)]
use super::*;

/// Rows per parallel task; below `PARALLEL_MIN` values a kernel runs on the calling thread.
pub(super) const CHUNK_ROWS: usize = 32;
pub(super) const PARALLEL_MIN: usize = 1 << 17;

thread_local! {
    /// Set on threads that already run one shard of a data-parallel batch: kernels stay serial.
    static SERIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with every kernel on this thread serial (for one shard of a batch split over threads).
pub fn serially<R>(f: impl FnOnce() -> R) -> R {
    // Shards run here on rayon's threads: make sure they flush subnormals even where the pool
    // was built without `configure_process`'s start handler (tests, libraries).
    crate::flush_denormals();
    let before = SERIAL.with(|s| s.replace(true));
    let out = f();
    SERIAL.with(|s| s.set(before));
    out
}

/// `(start, len)` shards of a batch of `batch` sequences, one per thread (a single shard when
/// the batch, the device or the thread count does not allow more).
pub fn batch_shards(batch: usize, device: &candle_core::Device) -> Vec<(usize, usize)> {
    let shards = if device.is_cpu() && may_parallelise() {
        num_threads().min(batch).max(1)
    } else {
        1
    };
    (0..shards)
        .map(|i| {
            let start = batch * i / shards;
            (start, batch * (i + 1) / shards - start)
        })
        .collect()
}

/// Runs `f` on one of rayon's worker threads (at once when already on one).
///
/// A parallel kernel called from a thread outside the pool queues its tasks and puts the caller
/// to sleep until they finish: one sleep and wake-up per kernel, which at batch 1 costs as much
/// as the small products themselves. From a worker, a kernel runs one part itself while the
/// other workers, still awake from the previous kernel, steal the rest.
pub fn on_worker<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() || !may_parallelise() || num_threads() < 2 {
        f()
    } else {
        rayon::join(f, || ()).0
    }
}

/// Whether kernels on this thread may spread work over rayon's threads.
pub fn may_parallelise() -> bool {
    !SERIAL.with(|s| s.get())
}

/// Whether a kernel over `len` values should spread over threads.
pub(super) fn parallel(len: usize) -> bool {
    len >= PARALLEL_MIN && may_parallelise()
}

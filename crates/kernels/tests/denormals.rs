//! `configure_process` turns on flush-to-zero and denormals-are-zero on the calling thread and
//! on every thread of rayon's global pool (its own process: the pool is built here first).

#[test]
fn configure_process_flushes_subnormals_on_every_compute_thread() {
    // A fresh thread starts with IEEE gradual underflow: the check can fail.
    let fresh = std::thread::spawn(kernels::denormals_flushed)
        .join()
        .unwrap();
    assert!(
        !fresh,
        "a new thread already flushes subnormals: the check below proves nothing"
    );
    kernels::configure_process();
    assert!(kernels::denormals_flushed(), "main thread");
    let workers = rayon::broadcast(|_| kernels::denormals_flushed());
    assert!(!workers.is_empty());
    assert!(workers.iter().all(|&f| f), "rayon workers: {workers:?}");
    // And flush_denormals alone works on any thread.
    let later = std::thread::spawn(|| {
        kernels::flush_denormals();
        kernels::denormals_flushed()
    })
    .join()
    .unwrap();
    assert!(later);
}

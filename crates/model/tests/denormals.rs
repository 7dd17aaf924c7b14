//! `configure_process` turns on flush-to-zero and denormals-are-zero on the calling thread and
//! on every thread of rayon's global pool (its own process: the pool is built here first).

#[test]
fn configure_process_flushes_subnormals_on_every_compute_thread() {
    // A fresh thread starts with IEEE gradual underflow: the check can fail.
    let fresh = std::thread::spawn(model::denormals_flushed).join().unwrap();
    assert!(
        !fresh,
        "a new thread already flushes subnormals: the check below proves nothing"
    );
    model::configure_process();
    assert!(model::denormals_flushed(), "main thread");
    let workers = rayon::broadcast(|_| model::denormals_flushed());
    assert!(!workers.is_empty());
    assert!(workers.iter().all(|&f| f), "rayon workers: {workers:?}");
    // And flush_denormals alone works on any thread.
    let later = std::thread::spawn(|| {
        model::flush_denormals();
        model::denormals_flushed()
    })
    .join()
    .unwrap();
    assert!(later);
}

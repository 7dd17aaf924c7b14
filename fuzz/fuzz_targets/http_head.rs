#![no_main]
//! Fuzz target `http_head`: see `experiments::fuzzing`.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    experiments::fuzzing::run("http_head", data);
});

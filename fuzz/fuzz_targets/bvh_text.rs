#![no_main]
//! Fuzz target `bvh_text`: see `experiments::fuzzing`.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    experiments::fuzzing::run("bvh_text", data);
});

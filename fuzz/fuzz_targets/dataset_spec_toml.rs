#![no_main]
//! Fuzz target `dataset_spec_toml`: see `experiments::fuzzing`.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    experiments::fuzzing::run("dataset_spec_toml", data);
});

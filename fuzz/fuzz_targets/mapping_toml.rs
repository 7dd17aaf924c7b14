#![no_main]
//! Fuzz target `mapping_toml`: see `experiments::fuzzing`.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    experiments::fuzzing::run("mapping_toml", data);
});

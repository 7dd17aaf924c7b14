#![no_main]
//! Fuzz target `mapping_toml`: see the `fuzzing` crate.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    fuzzing::run("mapping_toml", data);
});

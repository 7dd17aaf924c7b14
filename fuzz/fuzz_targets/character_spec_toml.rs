#![no_main]
//! Fuzz target `character_spec_toml`: see the `fuzzing` crate.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    fuzzing::run("character_spec_toml", data);
});

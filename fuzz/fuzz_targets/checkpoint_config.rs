#![no_main]
//! Fuzz target `checkpoint_config`: see the `fuzzing` crate.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    fuzzing::run("checkpoint_config", data);
});

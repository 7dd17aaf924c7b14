#![no_main]
//! Fuzz target `checkpoint_config`: see `experiments::fuzzing`.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    experiments::fuzzing::run("checkpoint_config", data);
});

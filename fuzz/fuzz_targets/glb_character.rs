#![no_main]
//! Fuzz target `glb_character`: see `experiments::fuzzing`.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    experiments::fuzzing::run("glb_character", data);
});

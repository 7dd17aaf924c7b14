#![no_main]
//! Fuzz target `glb_character`: see the `fuzzing` crate.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    fuzzing::run("glb_character", data);
});

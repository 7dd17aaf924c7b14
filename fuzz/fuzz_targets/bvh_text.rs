#![no_main]
//! Fuzz target `bvh_text`: see the `fuzzing` crate.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    fuzzing::run("bvh_text", data);
});

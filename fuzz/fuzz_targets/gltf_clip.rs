#![no_main]
//! Fuzz target `gltf_clip`: see the `fuzzing` crate.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    fuzzing::run("gltf_clip", data);
});

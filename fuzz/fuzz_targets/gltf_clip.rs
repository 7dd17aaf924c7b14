#![no_main]
//! Fuzz target `gltf_clip`: see `experiments::fuzzing`.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    experiments::fuzzing::run("gltf_clip", data);
});

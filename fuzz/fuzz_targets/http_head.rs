#![no_main]
//! Fuzz target `http_head`: see the `fuzzing` crate.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    fuzzing::run("http_head", data);
});

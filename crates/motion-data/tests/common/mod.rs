//! What the integration tests of this crate share.

use std::path::Path;

/// A committed character of `fixtures/characters`.
pub fn character(name: &str) -> makehuman::Character {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../fixtures/characters/{name}.glb"));
    rig_proxy::load_character(&path, &Default::default())
        .unwrap()
        .0
}

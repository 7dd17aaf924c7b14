//! This crate provides the paper's proxy cylinders for any skinned glTF character.
//!
//! - [`load_character`] reads a skinned glTF (`.glb`, or `.gltf` with external buffers) into a
//!   [`makehuman::Character`]: the skin's joints as a skeleton (bind pose from the inverse bind
//!   matrices), the bind-pose mesh and its weights, with clear errors for files without a skin,
//!   with several skins (choose one with [`LoadConfig::skin`]), with non-finite values, and a
//!   warning (once) when weights need normalising.
//! - [`fit_proxies`] assigns each vertex to its highest-weight joint and fits, per bone, a cylinder
//!   around the bone segment: the paper's radius (largest distance) and a robust 95th percentile,
//!   collected in a [`Morphology`].
//!
//! ```no_run
//! # fn main() -> Result<(), rig_proxy::Error> {
//! let (character, _report) = rig_proxy::load_character("fixtures/characters/heavy.glb".as_ref(), &Default::default())?;
//! let morphology = rig_proxy::fit_proxies(&character);
//! println!("chest radius: {:.3} m", morphology.get("chest").unwrap().radius_m);
//! # Ok(()) }
//! ```
//!
//! This crate knows nothing of motion or learning. A bone with no vertices gets radius 0 and
//! `no_vertices = true`, never an invented value.
#![deny(missing_docs)]

mod check;
mod load;
mod proxy;

use std::path::PathBuf;

pub use load::{load_character, load_character_from, read_document, LoadConfig, LoadReport};
pub use proxy::{
    bone_segments, distance_to_segment, fit_proxies, primary_children, Morphology, Proxy,
};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file is not a usable glTF.
    #[error("{path}: {problem}")]
    Gltf {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The file has no skin.
    #[error("{path}: the file has no skin; a rigged character needs a skin (joints, inverse bind matrices, JOINTS_0/WEIGHTS_0)")]
    NoSkin {
        /// The file.
        path: PathBuf,
    },
    /// The file has several skins and none was chosen.
    #[error("{path}: the file has several skins ({listing}); choose one with --skin N")]
    SeveralSkins {
        /// The file.
        path: PathBuf,
        /// The skins, as `index: 'name' (n joints)`.
        listing: String,
    },
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] makehuman::Error),
}

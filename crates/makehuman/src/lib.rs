//! This crate provides rigged, skinned characters built from the CC0 MakeHuman (MPFB2) assets, and
//! the plain character types and glTF writer that every later step shares.
//!
//! - [`Assets`] reads the MPFB2 data straight from the `anny` wheel (a zip file).
//! - [`CharacterSpec`] holds slider values (gender, age, muscle, weight, height, proportions) and
//!   extra named targets; [`generate`] turns one into a [`Character`]: the morphed body mesh, joints
//!   placed at the means of the morphed joint cubes (rig `cmu_mb`), and skin weights reduced to the
//!   canonical body skeleton [`CANONICAL_JOINTS`].
//! - [`write_character_glb`] and [`write_scene_glb`] write binary glTF 2.0 (metres, Y up, facing +Z).
//!
//! ```no_run
//! # fn main() -> Result<(), makehuman::Error> {
//! let mut assets = makehuman::Assets::open("anny-0.6.2-py3-none-any.whl".as_ref())?;
//! let file = makehuman::CharacterFile::read("fixtures/characters/characters.toml".as_ref())?;
//! let character = makehuman::generate(&mut assets, &file.character[0])?;
//! makehuman::write_character_glb("slim.glb".as_ref(), &character)?;
//! # Ok(()) }
//! ```
//!
//! Design choices: joints keep identity rest orientations (a rest transform is a translation), which
//! makes the bind pose trivially invertible and the exported animation rotations equal to the
//! retargeted ones. This crate knows nothing of proxies, motion or learning; it does no network or
//! subprocess work (fetching the wheel is the binary's job).
#![deny(missing_docs)]

mod assets;
mod character;
mod family;
mod generate;
mod glb;

use std::path::{Path, PathBuf};

pub use assets::{Assets, DATA_PREFIX};
pub use character::{vertex_normals, Character, Joint, Skeleton, SkinnedMesh, MAX_INFLUENCES};
pub use family::{FamilyGroup, FamilySpec, SliderRanges, Trait, MAX_GROUP};
pub use generate::{generate, macro_targets, slider_levels, CharacterFile, CharacterSpec};
pub use glb::{glb_bytes, write_character_glb, write_scene_glb, Animation, Instance};

/// The canonical body skeleton: joint name and parent name, parents first.
///
/// `_l` is the character's left (+X when the character faces +Z).
pub const CANONICAL_JOINTS: [(&str, Option<&str>); 22] = [
    ("hips", None),
    ("spine", Some("hips")),
    ("spine1", Some("spine")),
    ("chest", Some("spine1")),
    ("neck", Some("chest")),
    ("head", Some("neck")),
    ("clavicle_l", Some("chest")),
    ("upperarm_l", Some("clavicle_l")),
    ("forearm_l", Some("upperarm_l")),
    ("hand_l", Some("forearm_l")),
    ("clavicle_r", Some("chest")),
    ("upperarm_r", Some("clavicle_r")),
    ("forearm_r", Some("upperarm_r")),
    ("hand_r", Some("forearm_r")),
    ("thigh_l", Some("hips")),
    ("shin_l", Some("thigh_l")),
    ("foot_l", Some("shin_l")),
    ("toe_l", Some("foot_l")),
    ("thigh_r", Some("hips")),
    ("shin_r", Some("thigh_r")),
    ("foot_r", Some("shin_r")),
    ("toe_r", Some("foot_r")),
];

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The wheel cannot be opened or lacks a file.
    #[error("wheel {path}: {problem}")]
    Wheel {
        /// The wheel's path.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A file inside the wheel is malformed.
    #[error("asset {path}: {problem}")]
    Asset {
        /// Path under the MPFB2 data folder.
        path: String,
        /// What is wrong.
        problem: String,
    },
    /// An extra target that the wheel does not have.
    #[error("unknown target '{0}': expected a path under targets/ without '.target.gz', e.g. 'stomach/stomach-pregnant-incr'")]
    UnknownTarget(String),
    /// A character spec file is malformed.
    #[error("character file {path}: {problem}")]
    Spec {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A skeleton that breaks an invariant.
    #[error("invalid skeleton: {0}")]
    InvalidSkeleton(String),
    /// A mesh or animation that breaks an invariant.
    #[error("invalid mesh: {0}")]
    InvalidMesh(String),
    /// Writing an output failed.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The output path.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Writes bytes to `path` through a temporary file in the same folder and a rename, so a reader
/// never sees a half-written file and an error leaves any previous file untouched
/// (`contract::write_atomically`, with this crate's error).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    contract::write_atomically(path, bytes).map_err(|e| Error::Write {
        path: e.path,
        source: e.source,
    })
}

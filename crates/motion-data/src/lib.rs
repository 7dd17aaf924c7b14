//! This crate provides motion import and export (BVH, glTF), retargeting of source motion to the
//! canonical skeleton of any character, the self-collision-aware adaptation (docs/DECISIONS.md, "motion, retargeting and adaptation"),
//! and the windowed dataset written to disk ([`Dataset`], [`Manifest`]).
//!
//! It knows nothing of tokens, candle or learning: the dataset is plain tensors plus a manifest.
#![deny(missing_docs)]

mod automap;
mod build;
mod bvh;
mod canonical;
mod collide;
mod dataset;
mod floor;
mod gltf_anim;
mod mirror;
mod retarget;
mod spec;

use std::path::PathBuf;

pub use automap::{guess, mapping_toml, name_words, Guess, RigTree, Up};
pub use build::{
    build, build_sources, character_info, joint_infos, list_takes, planned_jobs, process_take,
    split_takes, window_euler, window_starts, BadTakes, BodyPlan, BuildConfig, BuildReport, Built,
    SkippedTake, SourceReport, SourceTakes, TakeSource,
};
pub use bvh::{Bvh, BvhJoint, Channel, Pose, PositionChannels};
pub use canonical::canonicalize_character;
pub use collide::{BodyHulls, CollisionConfig};
pub use floor::stand_on_rest_floor;
pub use gltf_anim::{
    gltf_animation_names, read_gltf_animation, read_gltf_animation_bytes,
    read_gltf_animation_document,
};
pub use mirror::{mirror_map, mirror_window, reverse_window};
pub use retarget::{
    check_position_channels, forward_kinematics, frame_align, from_euler, primary_children,
    resample, retarget, retarget_as, retarget_floor, source_positions, to_euler_unwrapped,
    DataProtocol, Floor, JointMap, Roll, SourceJoint, SourceRig, BANDAI_MAPPING, CMU_MAPPING,
    LAFAN1_MAPPING, MIXAMO_MAPPING,
};
pub use spec::{DatasetSpec, SpecSource};

/// A motion on a canonical skeleton: local rotations relative to the rest pose and root positions.
pub type Clip = makehuman::Animation;

pub use dataset::{
    rewrap_window, CharacterInfo, CorrectionStats, Dataset, JointInfo, Layout, Manifest, Sequences,
    Split, TakeInfo, EULER_ORDER, WINDOW,
};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A dataset folder or file is missing or malformed.
    #[error("dataset {path}: {problem}")]
    Dataset {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A BVH file is malformed.
    #[error("{path}:{line}: {problem}")]
    Bvh {
        /// The file.
        path: PathBuf,
        /// Line number (1-based; 0 when not about one line).
        line: usize,
        /// What is wrong.
        problem: String,
    },
    /// A joint mapping is malformed or does not fit a file.
    #[error("mapping {path}:{line}: {problem}")]
    Mapping {
        /// The mapping file.
        path: PathBuf,
        /// Line number (0 when not about one line).
        line: usize,
        /// What is wrong.
        problem: String,
    },
    /// Motion input is missing or unusable.
    #[error("{path}: {problem}")]
    Motion {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A glTF file could not be read as a character (the reader's own error, which names the
    /// file).
    #[error(transparent)]
    Gltf(#[from] rig_proxy::Error),
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] makehuman::Error),
}

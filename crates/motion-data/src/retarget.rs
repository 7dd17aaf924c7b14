//! Joint mappings, retargeting by world-space bone directions, resampling and Euler conversion.

use std::collections::BTreeMap;
use std::path::Path;

use glam::{EulerRot, Mat3, Quat, Vec3};
use makehuman::Skeleton;
use serde::Deserialize;

use crate::bvh::Bvh;
use crate::{Clip, Error};

/// A mapping from canonical joint names to a source skeleton's joint names.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointMap {
    /// Name of the mapping.
    pub name: String,
    /// Source length units per metre (100 for centimetres).
    pub units_per_metre: f64,
    /// Canonical joint -> source joint.
    pub joints: BTreeMap<String, String>,
    /// The file it came from and its text, for error messages.
    #[serde(skip)]
    pub origin: Option<(std::path::PathBuf, String)>,
}

/// The mapping shipped for the CMU subset.
pub const CMU_MAPPING: &str = include_str!("../mappings/cmu.toml");
/// The mapping shipped for Mixamo rigs.
pub const MIXAMO_MAPPING: &str = include_str!("../mappings/mixamo.toml");
/// The mapping shipped for LAFAN1 BVH files.
pub const LAFAN1_MAPPING: &str = include_str!("../mappings/lafan1.toml");

impl JointMap {
    /// Parses a mapping; `origin` names it in errors.
    pub fn parse(text: &str, origin: &Path) -> Result<Self, Error> {
        let mut map: JointMap = toml::from_str(text).map_err(|err| Error::Mapping {
            path: origin.to_path_buf(),
            line: err
                .span()
                .map(|s| text[..s.start].lines().count().max(1))
                .unwrap_or(0),
            problem: err.message().to_string(),
        })?;
        map.origin = Some((origin.to_path_buf(), text.to_string()));
        Ok(map)
    }

    /// Reads a mapping file.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let text = std::fs::read_to_string(path).map_err(|err| Error::Mapping {
            path: path.to_path_buf(),
            line: 0,
            problem: format!("cannot read: {err}"),
        })?;
        Self::parse(&text, path)
    }

    /// The CMU mapping shipped with the crate.
    pub fn cmu() -> Self {
        Self::parse(
            CMU_MAPPING,
            Path::new("crates/motion-data/mappings/cmu.toml"),
        )
        .expect("shipped mapping parses")
    }

    fn line_of(&self, key: &str) -> usize {
        self.origin
            .as_ref()
            .and_then(|(_, text)| {
                text.lines()
                    .position(|l| l.trim_start().starts_with(&format!("{key} ")))
            })
            .map(|i| i + 1)
            .unwrap_or(0)
    }

    fn error(&self, key: &str, problem: String) -> Error {
        Error::Mapping {
            path: self
                .origin
                .as_ref()
                .map(|(p, _)| p.clone())
                .unwrap_or_default(),
            line: self.line_of(key),
            problem,
        }
    }

    /// Source joint index of every canonical joint of `skeleton`, checked against the file.
    pub fn resolve(
        &self,
        skeleton: &Skeleton,
        bvh: &Bvh,
        bvh_path: &Path,
    ) -> Result<Vec<usize>, Error> {
        let missing: Vec<String> = skeleton
            .joints()
            .iter()
            .filter(|j| !self.joints.contains_key(&j.name))
            .map(|j| j.name.clone())
            .collect();
        if !missing.is_empty() {
            return Err(self.error(
                "[joints]",
                format!(
                    "the mapping does not name a source joint for: {}",
                    missing.join(", ")
                ),
            ));
        }
        skeleton
            .joints()
            .iter()
            .map(|joint| {
                let source = &self.joints[&joint.name];
                bvh.find(source).ok_or_else(|| {
                    self.error(
                        &joint.name,
                        format!(
                            "maps '{}' to '{source}', which {} does not have",
                            joint.name,
                            bvh_path.display()
                        ),
                    )
                })
            })
            .collect()
    }
}

pub use rig_proxy::primary_children;

/// The rotation taking the frame `(a1, b1)` onto `(a2, b2)`: `a1` exactly onto `a2`, and the part
/// of `b1` perpendicular to `a1` onto that of `b2`.
pub fn frame_align(a1: Vec3, b1: Vec3, a2: Vec3, b2: Vec3) -> Quat {
    let basis = |a: Vec3, b: Vec3| {
        let e1 = a.normalize();
        let e2 = (b - e1 * b.dot(e1))
            .try_normalize()
            .unwrap_or_else(|| e1.any_orthonormal_vector());
        Mat3::from_cols(e1, e2, e1.cross(e2))
    };
    Quat::from_mat3(&(basis(a2, b2) * basis(a1, b1).transpose())).normalize()
}

/// Pairs of (joint, lateral reference pair) aligned as frames: hips by the thighs, chest by the
/// upper arms, so that every child of a branching joint lands where the source's does.
fn lateral_pair(name: &str) -> Option<(&'static str, &'static str)> {
    match name {
        "hips" => Some(("thigh_l", "thigh_r")),
        "chest" => Some(("upperarm_l", "upperarm_r")),
        _ => None,
    }
}

/// Retargets a BVH take onto a canonical skeleton.
///
/// Each target joint's world rotation is the source joint's world rotation relative to a common
/// rest pose (the source posed so that its bones point like the target's rest bones), then swung so
/// that the bone points exactly like the source bone. Branching joints (hips, chest) are aligned as
/// frames (bone direction plus the left-right axis between their lateral children). Leaves keep the
/// source's twist and swing relative to that common rest. The root trajectory is scaled by the
/// ratio of leg lengths (thigh plus shin).
pub fn retarget(
    bvh: &Bvh,
    bvh_path: &Path,
    map: &JointMap,
    skeleton: &Skeleton,
) -> Result<Clip, Error> {
    let source_of = map.resolve(skeleton, bvh, bvh_path)?;
    let joints = skeleton.joints();
    let n = joints.len();
    let primary = primary_children(skeleton);
    let index = |name: &str| skeleton.find(name);
    let to_m = 1.0 / map.units_per_metre;

    // The source's zero pose (all channels 0): every world rotation is identity.
    let zero = bvh.pose(&vec![0.0; bvh.frames.first().map(|f| f.len()).unwrap_or(0)]);
    let zero_pos = |j: usize| (zero.positions[source_of[j]] * to_m).as_vec3();
    let rest = |j: usize| joints[j].rest_position;

    // Rotation of each source joint in the common rest pose.
    let mut reference = vec![Quat::IDENTITY; n];
    for j in 0..n {
        let parent_ref = joints[j]
            .parent
            .map(|p| reference[p])
            .unwrap_or(Quat::IDENTITY);
        reference[j] = match (
            primary[j],
            lateral_pair(&joints[j].name).and_then(|(l, r)| Some((index(l)?, index(r)?))),
        ) {
            (Some(child), Some((left, right))) => frame_align(
                zero_pos(child) - zero_pos(j),
                zero_pos(left) - zero_pos(right),
                rest(child) - rest(j),
                rest(left) - rest(right),
            ),
            (Some(child), None) => {
                let source_dir = parent_ref * (zero_pos(child) - zero_pos(j)).normalize_or_zero();
                let target_dir = (rest(child) - rest(j)).normalize_or_zero();
                Quat::from_rotation_arc(source_dir, target_dir) * parent_ref
            }
            (None, _) => parent_ref,
        };
    }
    let inverse_reference: Vec<Quat> = reference.iter().map(|q| q.inverse()).collect();

    let leg = |pos: &dyn Fn(usize) -> Vec3| -> f32 {
        ["l", "r"]
            .iter()
            .filter_map(|side| {
                let (t, s, f) = (
                    index(&format!("thigh_{side}"))?,
                    index(&format!("shin_{side}"))?,
                    index(&format!("foot_{side}"))?,
                );
                Some((pos(s) - pos(t)).length() + (pos(f) - pos(s)).length())
            })
            .sum()
    };
    let source_leg = leg(&zero_pos);
    let target_leg = leg(&rest);
    let scale = if source_leg > 1e-6 {
        target_leg / source_leg
    } else {
        1.0
    };

    let mut rotations = Vec::with_capacity(bvh.frames.len());
    let mut root_positions = Vec::with_capacity(bvh.frames.len());
    let mut world = vec![Quat::IDENTITY; n];
    for frame in &bvh.frames {
        let pose = bvh.pose(frame);
        let position = |j: usize| -> Vec3 { (pose.positions[source_of[j]] * to_m).as_vec3() };
        for j in 0..n {
            let source_rotation = pose.rotations[source_of[j]].as_quat();
            let mut rotation = (source_rotation * inverse_reference[j]).normalize();
            if let Some(child) = primary[j] {
                let source_dir = (position(child) - position(j)).normalize_or_zero();
                let rest_dir = (rest(child) - rest(j)).normalize_or_zero();
                if let Some((left, right)) =
                    lateral_pair(&joints[j].name).and_then(|(l, r)| Some((index(l)?, index(r)?)))
                {
                    rotation = frame_align(
                        rest_dir,
                        rest(left) - rest(right),
                        source_dir,
                        position(left) - position(right),
                    );
                } else if source_dir != Vec3::ZERO {
                    rotation = (Quat::from_rotation_arc(rotation * rest_dir, source_dir)
                        * rotation)
                        .normalize();
                }
            }
            world[j] = rotation;
        }
        let locals: Vec<Quat> = (0..n)
            .map(|j| match joints[j].parent {
                Some(p) => (world[p].inverse() * world[j]).normalize(),
                None => world[j],
            })
            .collect();
        rotations.push(locals);
        root_positions.push(position(0) * scale);
    }
    Ok(Clip {
        fps: bvh.fps() as f32,
        rotations,
        root_positions,
    })
}

/// World rotations and positions of a canonical clip's frame (forward kinematics).
pub fn forward_kinematics(
    skeleton: &Skeleton,
    rotations: &[Quat],
    root_position: Vec3,
) -> (Vec<Quat>, Vec<Vec3>) {
    let n = skeleton.len();
    let mut world_rotations = vec![Quat::IDENTITY; n];
    let mut world_positions = vec![Vec3::ZERO; n];
    for (j, joint) in skeleton.joints().iter().enumerate() {
        match joint.parent {
            Some(p) => {
                world_rotations[j] = world_rotations[p] * rotations[j];
                world_positions[j] =
                    world_positions[p] + world_rotations[p] * skeleton.rest_offset(j);
            }
            None => {
                world_rotations[j] = rotations[j];
                world_positions[j] = root_position;
            }
        }
    }
    (world_rotations, world_positions)
}

/// Resamples a clip to `fps` with spherical interpolation of rotations and linear root motion.
pub fn resample(clip: &Clip, fps: f32) -> Clip {
    let n = clip.n_frames();
    if n == 0 || (clip.fps - fps).abs() < 1e-6 {
        return Clip {
            fps,
            ..clip.clone()
        };
    }
    let duration = (n - 1) as f64 / clip.fps as f64;
    let n_out = (duration * fps as f64 + 1e-9).floor() as usize + 1;
    let mut rotations = Vec::with_capacity(n_out);
    let mut root_positions = Vec::with_capacity(n_out);
    for k in 0..n_out {
        let s = k as f64 / fps as f64 * clip.fps as f64;
        let i = (s.floor() as usize).min(n - 1);
        let i1 = (i + 1).min(n - 1);
        let t = (s - i as f64) as f32;
        rotations.push(
            clip.rotations[i]
                .iter()
                .zip(&clip.rotations[i1])
                .map(|(a, b)| a.slerp(*b, t))
                .collect(),
        );
        root_positions.push(clip.root_positions[i].lerp(clip.root_positions[i1], t));
    }
    Clip {
        fps,
        rotations,
        root_positions,
    }
}

/// Euler angles (radians, [`crate::EULER_ORDER`]) of every frame and joint, unwrapped along time
/// so that no channel jumps by more than pi between frames. Returns `[frame][joint][3]`.
pub fn to_euler_unwrapped(clip: &Clip) -> Vec<Vec<[f32; 3]>> {
    let mut out: Vec<Vec<[f32; 3]>> = Vec::with_capacity(clip.n_frames());
    for (frame_idx, frame) in clip.rotations.iter().enumerate() {
        let mut angles: Vec<[f32; 3]> = frame
            .iter()
            .map(|q| {
                let (a, b, c) = q.to_euler(EulerRot::YXZ);
                [a, b, c]
            })
            .collect();
        if frame_idx > 0 {
            for (joint_idx, values) in angles.iter_mut().enumerate() {
                for (channel, value) in values.iter_mut().enumerate() {
                    let previous = out[frame_idx - 1][joint_idx][channel];
                    let turns = ((previous - *value) / std::f32::consts::TAU).round();
                    *value += turns * std::f32::consts::TAU;
                }
            }
        }
        out.push(angles);
    }
    out
}

/// The rotation of Euler angles in [`crate::EULER_ORDER`].
pub fn from_euler(angles: [f32; 3]) -> Quat {
    Quat::from_euler(EulerRot::YXZ, angles[0], angles[1], angles[2])
}

/// Source world positions of the mapped joints of one BVH frame, in metres.
pub fn source_positions(
    bvh: &Bvh,
    frame: &[f64],
    source_of: &[usize],
    units_per_metre: f64,
) -> Vec<Vec3> {
    let pose = bvh.pose(frame);
    source_of
        .iter()
        .map(|&s| (pose.positions[s] / units_per_metre).as_vec3())
        .collect()
}

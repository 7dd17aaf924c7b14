//! Joint mappings, retargeting by world-space bone directions, resampling and Euler conversion.

use std::collections::BTreeMap;
use std::path::Path;

use glam::{Mat3, Quat, Vec3};
use makehuman::Skeleton;
use serde::Deserialize;

use crate::bvh::{Bvh, Pose, PositionChannels};
use crate::{Clip, Error};

/// A mapping from canonical joint names to a source skeleton's joint names.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointMap {
    /// Name of the mapping.
    pub name: String,
    /// Source length units per metre (100 for centimetres).
    pub units_per_metre: f64,
    /// What the source's position channels mean (`offset`, the default: they add to the OFFSET;
    /// `absolute`: they replace it).
    #[serde(default)]
    pub position_channels: PositionChannels,
    /// The source's up axis (`y`, the default; `z` for Blender's and 3ds Max's convention; `x`,
    /// `-x`, `-y`, `-z`): the motion is turned so that it is +Y.
    #[serde(default)]
    pub up: crate::Up,
    /// Canonical joint -> source joint. A canonical joint between two mapped joints of one chain
    /// may be left out (a source with fewer spine joints): see [`SourceJoint::Between`].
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
/// The mapping shipped for the Bandai-Namco research motion datasets 1 and 2.
pub const BANDAI_MAPPING: &str = include_str!("../mappings/bandai.toml");

/// Where a canonical joint's motion comes from in a source skeleton.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SourceJoint {
    /// A source joint (index in the BVH hierarchy).
    Mapped(usize),
    /// A canonical joint the source lacks, on the chain from the mapped canonical joint `above`
    /// (an ancestor) to the mapped canonical joint `below` (its only descendant chain). It sits on
    /// the source bone between the two at the share `t` of the canonical rest chain's length, and
    /// turns with `above`: every canonical bone between them points along that one source bone,
    /// so the mapped joints' world bone directions stay the source's.
    Between {
        /// Canonical index of the mapped ancestor.
        above: usize,
        /// Canonical index of the mapped descendant.
        below: usize,
        /// Share of the rest chain length from `above`, in (0, 1).
        t: f32,
    },
    /// A canonical leaf the source lacks (toes): it turns with its parent, at its parent's place.
    Rigid {
        /// Canonical index of the parent.
        parent: usize,
    },
}

/// The source joints of every canonical joint of a skeleton, with the source's conventions.
#[derive(Clone, Debug)]
pub struct SourceRig {
    /// Per canonical joint.
    pub joints: Vec<SourceJoint>,
    /// Source units per metre.
    pub units_per_metre: f64,
    /// The source's position channel convention.
    pub position_channels: PositionChannels,
    /// The turn taking the source's up axis to +Y.
    pub to_y_up: Quat,
}

impl SourceRig {
    /// World positions (metres) and rotations of the canonical joints in a source pose.
    pub fn world(&self, pose: &Pose) -> (Vec<Vec3>, Vec<Quat>) {
        let to_m = 1.0 / self.units_per_metre;
        let mut positions = vec![Vec3::ZERO; self.joints.len()];
        let mut rotations = vec![Quat::IDENTITY; self.joints.len()];
        let turn = self.to_y_up;
        let unturn = turn.inverse();
        for (j, source) in self.joints.iter().enumerate() {
            if let SourceJoint::Mapped(s) = *source {
                positions[j] = (pose.positions[s] * to_m).as_vec3();
                rotations[j] = pose.rotations[s].as_quat();
                // Y-up sources (nearly all) keep their values bit for bit.
                if turn != Quat::IDENTITY {
                    positions[j] = turn * positions[j];
                    rotations[j] = (turn * rotations[j] * unturn).normalize();
                }
            }
        }
        for (j, source) in self.joints.iter().enumerate() {
            if let SourceJoint::Between { above, below, t } = *source {
                positions[j] = positions[above].lerp(positions[below], t);
                rotations[j] = rotations[above];
            }
        }
        for (j, source) in self.joints.iter().enumerate() {
            if let SourceJoint::Rigid { parent } = *source {
                positions[j] = positions[parent];
                rotations[j] = rotations[parent];
            }
        }
        (positions, rotations)
    }

    /// World positions and rotations of one BVH frame.
    pub fn frame(&self, bvh: &Bvh, frame: &[f64]) -> (Vec<Vec3>, Vec<Quat>) {
        self.world(&bvh.pose_as(frame, self.position_channels))
    }
}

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
        if !(map.units_per_metre.is_finite() && (1e-3..=1e6).contains(&map.units_per_metre)) {
            return Err(map.error(
                "units_per_metre",
                format!(
                    "units_per_metre {} is not a unit scale (1 for metres, 100 for centimetres; 0.001 to 1e6)",
                    map.units_per_metre
                ),
            ));
        }
        // A key that is not a canonical joint (a typo) would be ignored: name it.
        if let Some(unknown) = map
            .joints
            .keys()
            .find(|key| !makehuman::CANONICAL_JOINTS.iter().any(|(n, _)| n == key))
        {
            return Err(map.error(
                unknown,
                format!(
                    "'{unknown}' is not a canonical joint (they are: {})",
                    makehuman::CANONICAL_JOINTS
                        .iter()
                        .map(|(n, _)| *n)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        // Two canonical joints driven by one source joint would move as one.
        let mut seen: std::collections::BTreeMap<&str, &str> = Default::default();
        for (canonical, source) in &map.joints {
            if let Some(first) = seen.insert(source.as_str(), canonical.as_str()) {
                return Err(map.error(
                    canonical,
                    format!("'{first}' and '{canonical}' both map to the source joint '{source}'"),
                ));
            }
        }
        Ok(map)
    }

    /// Reads a mapping file.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let bytes = contract::read_regular_file(path, contract::limits::MAX_INPUT_BYTES).map_err(
            |err| Error::Mapping {
                path: path.to_path_buf(),
                line: 0,
                problem: format!("cannot read: {err}"),
            },
        )?;
        let text = String::from_utf8(bytes).map_err(|_| Error::Mapping {
            path: path.to_path_buf(),
            line: 0,
            problem: "not UTF-8 text".into(),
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

    /// The identity mapping of a source that already uses the canonical joint names
    /// (`makehuman::CANONICAL_JOINTS`), in centimetres, offset position channels: what an animated
    /// glTF on the canonical skeleton reads as.
    pub fn canonical() -> Self {
        JointMap {
            name: "canonical".into(),
            units_per_metre: 100.0,
            position_channels: PositionChannels::Offset,
            up: crate::Up::PosY,
            joints: makehuman::CANONICAL_JOINTS
                .iter()
                .map(|(n, _)| (n.to_string(), n.to_string()))
                .collect(),
            origin: None,
        }
    }

    /// The mapping a [`crate::Guess`] chose, with the source's units.
    pub fn from_guess(name: &str, guess: &crate::Guess, units_per_metre: f64) -> Self {
        JointMap {
            name: name.into(),
            units_per_metre,
            position_channels: PositionChannels::Offset,
            up: guess.up,
            joints: guess.joints.clone(),
            origin: None,
        }
    }

    /// This mapping as a TOML file (`source` names what it was made for, in its comment).
    pub fn to_toml(&self, source: &str) -> String {
        let missing: Vec<String> = makehuman::CANONICAL_JOINTS
            .iter()
            .map(|(c, _)| c.to_string())
            .filter(|c| !self.joints.contains_key(c))
            .collect();
        let mut text = crate::mapping_toml(
            &self.name,
            self.units_per_metre,
            self.up,
            &self.joints,
            &missing,
            source,
        );
        if self.position_channels == PositionChannels::Absolute {
            text = text.replacen(
                "\n[joints]",
                "# The position channels replace the OFFSET.\nposition_channels = \"absolute\"\n\n[joints]",
                1,
            );
        }
        text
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

    /// Source joint of every canonical joint of `skeleton`, checked against the file. A
    /// canonical joint left out of the mapping must lie between two mapped joints of one chain
    /// (one child on the way down); anything else is an error naming the joint.
    pub fn resolve(
        &self,
        skeleton: &Skeleton,
        bvh: &Bvh,
        bvh_path: &Path,
    ) -> Result<SourceRig, Error> {
        let joints = skeleton.joints();
        let mapped = |j: usize| self.joints.contains_key(&joints[j].name);
        let mut unplaceable = Vec::new();
        let mut sources = Vec::with_capacity(joints.len());
        for (j, joint) in joints.iter().enumerate() {
            if let Some(source) = self.joints.get(&joint.name) {
                let idx = bvh.find(source).ok_or_else(|| {
                    self.error(
                        &joint.name,
                        format!(
                            "maps '{}' to '{source}', which {} does not have",
                            joint.name,
                            bvh_path.display()
                        ),
                    )
                })?;
                // Two source joints of that name: which one is meant is unknown.
                if bvh.joints[idx + 1..]
                    .iter()
                    .any(|other| other.name == *source)
                {
                    return Err(Error::Motion {
                        path: bvh_path.to_path_buf(),
                        problem: format!(
                            "two joints are named '{source}', which the mapping's '{}' names; \
                             rename one in the file",
                            joint.name
                        ),
                    });
                }
                sources.push(SourceJoint::Mapped(idx));
                continue;
            }
            // Up to the nearest mapped ancestor, down the single-child chain to a mapped joint.
            let mut above = joint.parent;
            while let Some(a) = above.filter(|&a| !mapped(a)) {
                above = joints[a].parent;
            }
            let mut below = None;
            let mut cursor = j;
            loop {
                let children = skeleton.children(cursor);
                if children.len() != 1 {
                    break;
                }
                cursor = children[0];
                if mapped(cursor) {
                    below = Some(cursor);
                    break;
                }
            }
            match (above, below) {
                (Some(above), None)
                    if skeleton.children(j).is_empty() && joint.parent == Some(above) =>
                {
                    sources.push(SourceJoint::Rigid { parent: above });
                }
                (Some(above), Some(below)) => {
                    // Rest chain lengths from `above` to `j` and to `below`.
                    let chain_length = |to: usize| -> f32 {
                        let mut length = 0.0;
                        let mut k = to;
                        while k != above {
                            length += skeleton.rest_offset(k).length();
                            match joints[k].parent {
                                Some(p) => k = p,
                                None => break,
                            }
                        }
                        length
                    };
                    let total = chain_length(below);
                    let t = if total > 1e-9 {
                        (chain_length(j) / total).clamp(0.0, 1.0)
                    } else {
                        0.5
                    };
                    sources.push(SourceJoint::Between { above, below, t });
                }
                _ => {
                    unplaceable.push(joint.name.clone());
                    sources.push(SourceJoint::Mapped(0));
                }
            }
        }
        if !unplaceable.is_empty() {
            return Err(self.error(
                "[joints]",
                format!(
                    "the mapping does not name a source joint for: {} (a joint may be left out only \
                     between two mapped joints of one chain, or as a leaf whose parent is mapped)",
                    unplaceable.join(", ")
                ),
            ));
        }
        Ok(SourceRig {
            joints: sources,
            units_per_metre: self.units_per_metre,
            position_channels: self.position_channels,
            to_y_up: self.up.to_y_up(),
        })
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

/// How the retargeting sets each bone's roll (its rotation about its own direction), which the
/// world positions of the joints do not fix.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Roll {
    /// Protocol v1: each bone keeps the source joint's rotation relative to a common rest pose, so
    /// its roll is whatever the source rig's bone frames make it (the Bandai-Namco rigs put a
    /// 90-degree roll into the spine that the chest takes out again).
    #[default]
    Source,
    /// Protocol v2: every joint with a child is placed from the joints' world positions alone: the
    /// branching joints (hips, chest) as frames of their bone and lateral children, every other
    /// such joint by the smallest swing from its parent's frame (no roll of its own). The same
    /// world pose gives the same angles whatever the source rig's bone frames; only the leaves
    /// (head, hands, toes), which have no child to orient them, keep the source's rotation.
    Canonical,
}

/// The data protocol: how takes become canonical motion. Every table made before v2 was made under
/// v1 and reproduces under it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(try_from = "u32", into = "u32")]
pub enum DataProtocol {
    /// The source rig's roll ([`Roll::Source`]); a take is resampled unless its rate is within
    /// 1e-6 fps of the output's; the validation takes are the first by FNV-1a of their ids.
    #[default]
    V1,
    /// The canonical roll ([`Roll::Canonical`]); a rate within 0.1% of an integer multiple of the
    /// output's is taken as exact (every n-th frame, no interpolation: the CMU files' 0.016667 s
    /// and the Bandai-Namco files' 0.0333333 s); the validation takes are drawn by a mixed hash
    /// of their ids (FNV-1a's high bits follow shared prefixes, which left bandai2's locomotion
    /// out of validation).
    V2,
}

impl TryFrom<u32> for DataProtocol {
    type Error = String;
    fn try_from(number: u32) -> Result<Self, String> {
        match number {
            1 => Ok(DataProtocol::V1),
            2 => Ok(DataProtocol::V2),
            other => Err(format!(
                "data protocol {other} is not known (1: the source rig's bone roll; 2: the canonical roll)"
            )),
        }
    }
}

impl From<DataProtocol> for u32 {
    fn from(protocol: DataProtocol) -> u32 {
        protocol.number()
    }
}

impl DataProtocol {
    /// 1 or 2.
    pub fn number(self) -> u32 {
        match self {
            DataProtocol::V1 => 1,
            DataProtocol::V2 => 2,
        }
    }

    /// Whether this is v1 (for `skip_serializing_if`).
    pub fn is_v1(&self) -> bool {
        *self == DataProtocol::V1
    }

    /// The retargeting's roll.
    pub fn roll(self) -> Roll {
        match self {
            DataProtocol::V1 => Roll::Source,
            DataProtocol::V2 => Roll::Canonical,
        }
    }

    /// Resamples a clip to `fps` as this protocol does.
    pub fn resample(self, clip: &Clip, fps: f32) -> Clip {
        if self == DataProtocol::V2 {
            let ratio = clip.fps as f64 / fps as f64;
            let step = ratio.round();
            if step >= 1.0 && (ratio - step).abs() < 1e-3 * step {
                let step = step as usize;
                return Clip {
                    fps,
                    rotations: clip.rotations.iter().step_by(step).cloned().collect(),
                    root_positions: clip.root_positions.iter().step_by(step).copied().collect(),
                };
            }
        }
        resample(clip, fps)
    }
}

/// Retargets a BVH take onto a canonical skeleton with the v1 roll ([`Roll::Source`]); see
/// [`retarget_as`].
pub fn retarget(
    bvh: &Bvh,
    bvh_path: &Path,
    map: &JointMap,
    skeleton: &Skeleton,
) -> Result<Clip, Error> {
    retarget_as(bvh, bvh_path, map, skeleton, Roll::Source)
}

/// Retargets a BVH take onto a canonical skeleton.
///
/// Each target joint's world rotation is the source joint's world rotation relative to a common
/// rest pose (the source posed so that its bones point like the target's rest bones), then swung so
/// that the bone points exactly like the source bone. Branching joints (hips, chest) are aligned as
/// frames (bone direction plus the left-right axis between their lateral children). Leaves keep the
/// source's twist and swing relative to that common rest. The root trajectory is scaled by the
/// ratio of leg lengths (thigh plus shin). Under [`Roll::Canonical`] a non-branching joint with a
/// child takes no twist from the source: its world rotation is its parent's, swung so that its
/// bone points like the source bone.
pub fn retarget_as(
    bvh: &Bvh,
    bvh_path: &Path,
    map: &JointMap,
    skeleton: &Skeleton,
    roll: Roll,
) -> Result<Clip, Error> {
    retarget_floor(bvh, bvh_path, map, skeleton, roll, Floor::Required).map(|(clip, _)| clip)
}

/// Whether a retargeted take must come near the floor ([`retarget_as`] refuses one that never
/// does: the position channels read under the wrong convention) or may stand anywhere (a user's
/// take recorded with its hips at the origin, to be placed on a floor afterwards).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Floor {
    /// The take must come within half a leg's length of the floor somewhere.
    Required,
    /// The take may stand anywhere.
    Anywhere,
}

/// [`retarget_as`] under a floor rule; with [`Floor::Anywhere`], also how far from the floor the
/// take's lowest source joint is when that is more than the check allows (the figure to place).
pub fn retarget_floor(
    bvh: &Bvh,
    bvh_path: &Path,
    map: &JointMap,
    skeleton: &Skeleton,
    roll: Roll,
    floor: Floor,
) -> Result<(Clip, Option<f32>), Error> {
    let rig = map.resolve(skeleton, bvh, bvh_path)?;
    let joints = skeleton.joints();
    let n = joints.len();
    // A joint whose primary child the source lacks (held with it) is a leaf of the source.
    let primary: Vec<Option<usize>> = primary_children(skeleton)
        .into_iter()
        .map(|child| child.filter(|&c| !matches!(rig.joints[c], SourceJoint::Rigid { .. })))
        .collect();
    let index = |name: &str| skeleton.find(name);
    if let SourceJoint::Mapped(top) = rig.joints[0] {
        check_position_channels(bvh, bvh_path, map, top)?;
    }

    // The source's rest pose (all rotations identity).
    let (zero_positions, _) = rig.world(&bvh.rest_pose(map.position_channels));
    let zero_pos = |j: usize| zero_positions[j];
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
    let mut lowest = f32::INFINITY;
    for frame in &bvh.frames {
        let (positions, source_rotations) = rig.frame(bvh, frame);
        lowest = positions.iter().map(|p| p.y).fold(lowest, f32::min);
        let position = |j: usize| -> Vec3 { positions[j] };
        for j in 0..n {
            let source_rotation = source_rotations[j];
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
                } else if source_dir == Vec3::ZERO && roll == Roll::Canonical {
                    // A zero-length source bone says nothing of its direction: no turn of its own.
                    rotation = joints[j].parent.map(|p| world[p]).unwrap_or(Quat::IDENTITY);
                } else if source_dir != Vec3::ZERO {
                    if roll == Roll::Canonical {
                        // Parents come first: world[p] is this frame's.
                        rotation = joints[j].parent.map(|p| world[p]).unwrap_or(Quat::IDENTITY);
                    }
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
    let off_floor = off_floor(lowest, source_leg);
    check_retargeted(
        bvh,
        bvh_path,
        map,
        skeleton,
        (&rotations, &root_positions),
        (lowest, source_leg),
        floor,
    )?;
    let clip = Clip {
        fps: bvh.fps() as f32,
        rotations,
        root_positions,
    };
    Ok((clip, off_floor))
}

/// The lowest source joint's height over the take when it is further from the floor (y = 0) than
/// half a leg's length (half of `source_leg`, the two legs at rest): the figure never stands on
/// it. A root whose position channels are read under the wrong convention floats a leg's length
/// above it or sinks as far below.
fn off_floor(lowest: f32, source_leg: f32) -> Option<f32> {
    let half_leg = 0.5 * source_leg / 2.0;
    (source_leg > 1e-6 && lowest.is_finite() && lowest.abs() > half_leg).then_some(lowest)
}

/// Refuses a retargeted take that cannot be right: one that never comes near the floor (the
/// position channels read under the wrong convention), a value that is not finite, a frame time
/// that is not a positive number. `lowest` is the lowest source joint over the take, `source_leg`
/// the source's two legs' length at rest; under [`Floor::Anywhere`] the floor is not checked.
fn check_retargeted(
    bvh: &Bvh,
    bvh_path: &Path,
    map: &JointMap,
    skeleton: &Skeleton,
    (rotations, root_positions): (&[Vec<Quat>], &[Vec3]),
    (lowest, source_leg): (f32, f32),
    floor: Floor,
) -> Result<(), Error> {
    let joints = skeleton.joints();
    // The figure must touch the floor (y = 0) somewhere in the take.
    let half_leg = 0.5 * source_leg / 2.0;
    if floor == Floor::Required && off_floor(lowest, source_leg).is_some() {
        return Err(Error::Motion {
            path: bvh_path.to_path_buf(),
            problem: format!(
                "implausible under position_channels = \"{}\" of mapping '{}': the lowest joint \
                 over the take is {:.2} m from the floor, more than half a leg's length ({:.2} m); \
                 is the convention the source's, or does the take never stand on a floor?",
                convention_name(map.position_channels),
                map.name,
                lowest,
                half_leg
            ),
        });
    }
    // A value that is not finite (a source of zero-length bones, offsets or channels of 1e308)
    // is refused here, so that no dataset, prediction or export ever carries it.
    for (frame, (locals, root)) in rotations.iter().zip(root_positions).enumerate() {
        let bad = locals
            .iter()
            .position(|q| !(q.is_finite() && (q.length() - 1.0).abs() < 1e-3))
            .map(|j| joints[j].name.as_str())
            .or((!root.is_finite()).then_some("the root position"));
        if let Some(what) = bad {
            return Err(Error::Motion {
                path: bvh_path.to_path_buf(),
                problem: format!(
                    "retargeting gives a value that is not finite at frame {} ({what}): the take's \
                     offsets or channels are degenerate (all OFFSETs 0, or values beyond range)",
                    frame + 1
                ),
            });
        }
    }
    if !bvh.fps().is_finite() || bvh.fps() <= 0.0 {
        return Err(Error::Motion {
            path: bvh_path.to_path_buf(),
            problem: format!(
                "the frame time {} s is not a positive number",
                bvh.frame_time
            ),
        });
    }
    Ok(())
}

/// World rotations and positions of a canonical clip's frame (forward kinematics).
pub fn forward_kinematics(
    skeleton: &Skeleton,
    rotations: &[Quat],
    root_position: Vec3,
) -> (Vec<Quat>, Vec<Vec3>) {
    let parents: Vec<Option<usize>> = skeleton.joints().iter().map(|j| j.parent).collect();
    contract::forward_kinematics(
        &parents,
        |j| skeleton.rest_offset(j),
        |j| rotations[j],
        root_position,
    )
}

/// Resamples a clip to `fps` with spherical interpolation of rotations and linear root motion.
pub fn resample(clip: &Clip, fps: f32) -> Clip {
    let n = clip.n_frames();
    // A rate read from key times in f32 (30.000002 for 40 keys over 1.3 s) is the rate itself,
    // and a span within a thousandth of a frame of a whole number of frames is that number: a
    // 40-frame clip stays 40 frames.
    if n == 0 || (clip.fps - fps).abs() < 1e-5 * fps {
        return Clip {
            fps,
            ..clip.clone()
        };
    }
    let duration = (n - 1) as f64 / clip.fps as f64;
    let n_out = (duration * fps as f64 + 1e-3).floor() as usize + 1;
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
        let mut angles: Vec<[f32; 3]> = frame.iter().map(|&q| contract::quat_to_euler(q)).collect();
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
    contract::euler_to_quat(&angles)
}

/// Source world positions of the canonical joints of one BVH frame, in metres.
pub fn source_positions(bvh: &Bvh, frame: &[f64], rig: &SourceRig) -> Vec<Vec3> {
    rig.frame(bvh, frame).0
}

fn convention_name(convention: PositionChannels) -> &'static str {
    match convention {
        PositionChannels::Offset => "offset",
        PositionChannels::Absolute => "absolute",
    }
}

/// Refuses a take whose first frame's position channels do not fit the mapping's convention
/// ([`Bvh::implausible_bone`] below the source joint `top` of the canonical root, bones of at
/// least 1 cm).
pub fn check_position_channels(
    bvh: &Bvh,
    bvh_path: &Path,
    map: &JointMap,
    top: usize,
) -> Result<(), Error> {
    let Some(first) = bvh.frames.first() else {
        return Ok(());
    };
    match bvh.implausible_bone(
        first,
        map.position_channels,
        0.01 * map.units_per_metre,
        top,
    ) {
        Some((joint, posed, rest)) => Err(Error::Motion {
            path: bvh_path.to_path_buf(),
            problem: format!(
                "implausible under position_channels = \"{}\" of mapping '{}': joint '{joint}' \
                 is {posed:.3} units from its parent in frame 1 but its OFFSET is {rest:.3}; is \
                 the convention the source's (\"offset\" adds the channels to the OFFSET, \
                 \"absolute\" replaces it)?",
                convention_name(map.position_channels),
                map.name,
            ),
        }),
        None => Ok(()),
    }
}

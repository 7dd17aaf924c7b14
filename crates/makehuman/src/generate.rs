//! MakeHuman's macro modifiers, extra targets, joint placement and skin weights, from the data.

use std::collections::BTreeMap;
use std::path::Path;

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::assets::Assets;
use crate::character::{vertex_normals, Character, Joint, Skeleton, SkinnedMesh, MAX_INFLUENCES};
use crate::{Error, CANONICAL_JOINTS};

/// Slider values (MakeHuman's 0..1 ranges) and extra targets of one character.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CharacterSpec {
    /// Character name, used as the file stem.
    pub name: String,
    /// 0 female, 1 male.
    pub gender: f32,
    /// 0 baby, 0.1875 child, 0.5 young adult, 1 old.
    pub age: f32,
    /// 0 thin, 0.5 average, 1 heavy.
    pub weight: f32,
    /// 0 little, 0.5 average, 1 much muscle.
    pub muscle: f32,
    /// 0 short, 0.5 average, 1 tall.
    pub height: f32,
    /// 0 uncommon, 0.5 neutral, 1 ideal proportions.
    #[serde(default = "half")]
    pub proportions: f32,
    /// Extra targets: path under `targets/` without `.target.gz`, and weight.
    #[serde(default)]
    pub targets: BTreeMap<String, f32>,
}

fn half() -> f32 {
    0.5
}

/// A TOML file of character specs: `[[character]]` tables.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CharacterFile {
    /// The characters, in file order.
    pub character: Vec<CharacterSpec>,
}

impl CharacterFile {
    /// Reads and validates a character TOML file.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let text = std::fs::read_to_string(path).map_err(|err| Error::Spec {
            path: path.to_path_buf(),
            problem: format!("cannot read: {err}"),
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates a character TOML file's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, Error> {
        let file: CharacterFile = toml::from_str(text).map_err(|err| Error::Spec {
            path: path.to_path_buf(),
            problem: err.to_string(),
        })?;
        let mut names = std::collections::BTreeSet::new();
        for spec in &file.character {
            spec.validate().map_err(|problem| Error::Spec {
                path: path.to_path_buf(),
                problem,
            })?;
            // Two characters of one name would be written to one file, the second over the first.
            if !names.insert(spec.name.as_str()) {
                return Err(Error::Spec {
                    path: path.to_path_buf(),
                    problem: format!("two characters are named '{}'", spec.name),
                });
            }
        }
        Ok(file)
    }
}

impl CharacterSpec {
    /// Checks slider ranges and names.
    pub fn validate(&self) -> Result<(), String> {
        let sliders = [
            ("gender", self.gender),
            ("age", self.age),
            ("weight", self.weight),
            ("muscle", self.muscle),
            ("height", self.height),
            ("proportions", self.proportions),
        ];
        for (name, value) in sliders {
            if !(0.0..=1.0).contains(&value) {
                return Err(format!(
                    "character '{}': {name} = {value} is outside 0..1",
                    self.name
                ));
            }
        }
        for (target, weight) in &self.targets {
            if !(weight.is_finite() && (-1.0..=1.0).contains(weight)) {
                return Err(format!(
                    "character '{}': target '{target}' has weight {weight}, outside -1..1",
                    self.name
                ));
            }
        }
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(format!(
                "character name '{}' must be non-empty letters, digits, '_' or '-'",
                self.name
            ));
        }
        Ok(())
    }
}

/// Rounds a padded part bound of `macro.json` (e.g. -0.01, 0.49998, 0.51) to the grid of 1/16 it
/// stands for, so that values at a bound get the full weight of that level.
fn nominal_bound(bound: f32) -> f32 {
    (bound * 16.0).round() / 16.0
}

/// Weights of a slider's levels for a value: at most two levels, weights summing to 1.
/// The empty level name stands for "no target".
pub fn slider_levels(
    assets: &Assets,
    slider: &str,
    value: f32,
) -> Result<Vec<(String, f32)>, Error> {
    let description = assets
        .macros
        .macrotargets
        .get(slider)
        .ok_or_else(|| Error::Asset {
            path: "targets/macrodetails/macro.json".into(),
            problem: format!("no slider '{slider}'"),
        })?;
    let value = value.clamp(0.0, 1.0);
    for part in &description.parts {
        let (low, high) = (nominal_bound(part.lowest), nominal_bound(part.highest));
        if value >= low && value <= high {
            let t = if high > low {
                (value - low) / (high - low)
            } else {
                0.0
            };
            let mut levels = vec![(part.low.clone(), 1.0 - t), (part.high.clone(), t)];
            levels.retain(|(_, weight)| *weight > 0.0);
            return Ok(levels);
        }
    }
    Err(Error::Asset {
        path: "targets/macrodetails/macro.json".into(),
        problem: format!("slider '{slider}' has no part containing {value}"),
    })
}

/// The macro targets and their weights for a spec (ethnic blend at its default, one third each).
/// Combinations without a file in the data are skipped, as MakeHuman does.
pub fn macro_targets(assets: &Assets, spec: &CharacterSpec) -> Result<Vec<(String, f32)>, Error> {
    let gender = slider_levels(assets, "gender", spec.gender)?;
    let age = slider_levels(assets, "age", spec.age)?;
    let muscle = slider_levels(assets, "muscle", spec.muscle)?;
    let weight = slider_levels(assets, "weight", spec.weight)?;
    let height = slider_levels(assets, "height", spec.height)?;
    let proportions = slider_levels(assets, "proportions", spec.proportions)?;
    let mut targets = Vec::new();
    for (g, wg) in &gender {
        for (a, wa) in &age {
            for race in ["african", "asian", "caucasian"] {
                targets.push((format!("macrodetails/{race}-{g}-{a}"), wg * wa / 3.0));
            }
            for (m, wm) in &muscle {
                for (w, ww) in &weight {
                    let base = wg * wa * wm * ww;
                    targets.push((format!("macrodetails/universal-{g}-{a}-{m}-{w}"), base));
                    for (h, wh) in &height {
                        if !h.is_empty() {
                            targets.push((
                                format!("macrodetails/height/{g}-{a}-{m}-{w}-{h}"),
                                base * wh,
                            ));
                        }
                    }
                    for (p, wp) in &proportions {
                        if !p.is_empty() {
                            targets.push((
                                format!("macrodetails/proportions/{g}-{a}-{m}-{w}-{p}"),
                                base * wp,
                            ));
                        }
                    }
                }
            }
        }
    }
    // MakeHuman skips combinations the data lacks (there are no proportion targets for babies).
    targets.retain(|(target, weight)| *weight > 1e-6 && assets.has_target(target));
    Ok(targets)
}

/// How the `cmu_mb` rig's bones map onto the canonical skeleton: canonical joint, rig bone whose
/// head places it. Bones not listed hand their weights to their nearest listed ancestor.
const CMU_MB_BONES: [(&str, &str); 22] = [
    ("hips", "Hips"),
    ("spine", "LowerBack"),
    ("spine1", "Spine"),
    ("chest", "Spine1"),
    ("neck", "Neck"),
    ("head", "Head"),
    ("clavicle_l", "LeftShoulder"),
    ("upperarm_l", "LeftArm"),
    ("forearm_l", "LeftForeArm"),
    ("hand_l", "LeftHand"),
    ("clavicle_r", "RightShoulder"),
    ("upperarm_r", "RightArm"),
    ("forearm_r", "RightForeArm"),
    ("hand_r", "RightHand"),
    ("thigh_l", "LeftUpLeg"),
    ("shin_l", "LeftLeg"),
    ("foot_l", "LeftFoot"),
    ("toe_l", "LeftToeBase"),
    ("thigh_r", "RightUpLeg"),
    ("shin_r", "RightLeg"),
    ("foot_r", "RightFoot"),
    ("toe_r", "RightToeBase"),
];

fn point_position(
    assets: &Assets,
    positions: &[Vec3],
    point: &crate::assets::RigPoint,
    bone: &str,
) -> Result<Vec3, Error> {
    let vertices = match (
        point.strategy.as_str(),
        &point.cube_name,
        &point.vertex_indices,
    ) {
        ("CUBE", Some(cube), _) => assets.group_vertices(cube)?,
        ("MEAN", _, Some(indices)) => indices.clone(),
        (strategy, _, _) => {
            return Err(Error::Asset {
                path: "rigs/standard/rig.cmu_mb.json".into(),
                problem: format!(
                "bone '{bone}': unsupported placement strategy '{strategy}' or missing vertices"
            ),
            })
        }
    };
    let mut sum = Vec3::ZERO;
    for &vertex in &vertices {
        sum += *positions.get(vertex as usize).ok_or_else(|| Error::Asset {
            path: "rigs/standard/rig.cmu_mb.json".into(),
            problem: format!("bone '{bone}' uses vertex {vertex}, past the end of the mesh"),
        })?;
    }
    Ok(sum / vertices.len().max(1) as f32)
}

/// Builds one character: morphs the base mesh, places the joints on the morphed mesh, and skins the
/// body mesh to the canonical skeleton.
pub fn generate(assets: &mut Assets, spec: &CharacterSpec) -> Result<Character, Error> {
    spec.validate().map_err(|problem| Error::Spec {
        path: "<spec>".into(),
        problem,
    })?;
    let mut positions = assets.base_positions.clone();
    let mut all_targets = macro_targets(assets, spec)?;
    for (target, weight) in &spec.targets {
        if !assets.has_target(target) {
            return Err(Error::UnknownTarget(target.clone()));
        }
        all_targets.push((target.clone(), *weight));
    }
    for (target, weight) in &all_targets {
        for (vertex, offset) in assets.read_target(target)? {
            if let Some(position) = positions.get_mut(vertex as usize) {
                *position += offset * *weight;
            }
        }
    }

    // Joints: the head of each mapped rig bone, on the morphed mesh.
    let canonical_of_bone: BTreeMap<&str, usize> = CMU_MB_BONES
        .iter()
        .enumerate()
        .map(|(idx, (_, bone))| (*bone, idx))
        .collect();
    let mut joint_positions = Vec::with_capacity(CMU_MB_BONES.len());
    for (_, bone) in CMU_MB_BONES {
        let rig_bone = assets.rig.get(bone).ok_or_else(|| Error::Asset {
            path: "rigs/standard/rig.cmu_mb.json".into(),
            problem: format!("no bone '{bone}'"),
        })?;
        joint_positions.push(point_position(assets, &positions, &rig_bone.head, bone)?);
    }

    // Body vertices only; put the lowest one on the floor (y = 0).
    let body = assets.group_vertices("body")?;
    let mut new_index = vec![u32::MAX; positions.len()];
    for (new, &old) in body.iter().enumerate() {
        new_index[old as usize] = new as u32;
    }
    let floor = body
        .iter()
        .map(|&v| positions[v as usize].y)
        .fold(f32::INFINITY, f32::min);
    let lift = Vec3::new(0.0, -floor, 0.0);
    let body_positions: Vec<Vec3> = body.iter().map(|&v| positions[v as usize] + lift).collect();
    let mut indices = Vec::new();
    for face in &assets.body_faces {
        let mapped: Option<Vec<u32>> = face
            .iter()
            .map(|&v| {
                new_index
                    .get(v as usize)
                    .copied()
                    .filter(|&i| i != u32::MAX)
            })
            .collect();
        let Some(mapped) = mapped else { continue };
        for corner in 1..mapped.len().saturating_sub(1) {
            indices.extend_from_slice(&[mapped[0], mapped[corner], mapped[corner + 1]]);
        }
    }

    let mut joints = Vec::with_capacity(CANONICAL_JOINTS.len());
    for (joint_idx, (name, parent)) in CANONICAL_JOINTS.iter().enumerate() {
        debug_assert_eq!(*name, CMU_MB_BONES[joint_idx].0);
        let parent = parent.map(|parent| {
            CANONICAL_JOINTS
                .iter()
                .position(|(n, _)| *n == parent)
                .expect("parent listed")
        });
        joints.push(Joint {
            name: name.to_string(),
            parent,
            rest_position: joint_positions[joint_idx] + lift,
        });
    }
    let skeleton = Skeleton::new(joints)?;

    // Skin weights: every rig bone's weights go to its canonical joint or nearest mapped ancestor.
    let mut per_vertex: Vec<BTreeMap<usize, f32>> = vec![BTreeMap::new(); body.len()];
    for (bone, list) in &assets.rig_weights {
        let mut current = bone.as_str();
        let target = loop {
            if let Some(&joint_idx) = canonical_of_bone.get(current) {
                break joint_idx;
            }
            match assets.rig.get(current) {
                Some(rig_bone) if !rig_bone.parent.is_empty() => current = rig_bone.parent.as_str(),
                _ => break 0,
            }
        };
        for &(vertex, weight) in list {
            let new = new_index.get(vertex as usize).copied().unwrap_or(u32::MAX);
            if new != u32::MAX && weight > 0.0 {
                *per_vertex[new as usize].entry(target).or_insert(0.0) += weight;
            }
        }
    }
    let mut skin_joints = Vec::with_capacity(body.len());
    let mut skin_weights = Vec::with_capacity(body.len());
    for (vertex, influences) in per_vertex.iter().enumerate() {
        let mut sorted: Vec<(usize, f32)> = influences.iter().map(|(j, w)| (*j, *w)).collect();
        sorted.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        sorted.truncate(MAX_INFLUENCES);
        let total: f32 = sorted.iter().map(|(_, w)| w).sum();
        if total <= 0.0 {
            return Err(Error::InvalidMesh(format!(
                "body vertex {vertex} has no skin weight"
            )));
        }
        let mut joints = [0u16; MAX_INFLUENCES];
        let mut weights = [0f32; MAX_INFLUENCES];
        for (slot, (joint_idx, weight)) in sorted.iter().enumerate() {
            joints[slot] = *joint_idx as u16;
            weights[slot] = weight / total;
        }
        // Make the f32 sum exactly 1 by giving the rounding rest to the largest weight.
        let sum: f32 = weights.iter().sum();
        weights[0] += 1.0 - sum;
        skin_joints.push(joints);
        skin_weights.push(weights);
    }

    let normals = vertex_normals(&body_positions, &indices);
    Ok(Character {
        name: spec.name.clone(),
        skeleton,
        mesh: SkinnedMesh {
            positions: body_positions,
            normals,
            indices,
            joints: skin_joints,
            weights: skin_weights,
        },
    })
}

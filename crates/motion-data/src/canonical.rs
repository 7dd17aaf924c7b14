//! Reducing any rigged character to the canonical body skeleton.

use std::collections::BTreeMap;

use glam::Vec3;
use makehuman::{Character, Joint, Skeleton, SkinnedMesh, CANONICAL_JOINTS, MAX_INFLUENCES};

use crate::{Error, JointMap};

/// The canonical joints a character may lack when a mapping leaves them out: placed between their
/// neighbours (spine joints, neck, clavicles) or at the ball of the foot (toes), with the parent's
/// weights beyond them along the bone.
pub const SYNTHESIZABLE: &[&str] = &[
    "spine",
    "spine1",
    "neck",
    "clavicle_l",
    "clavicle_r",
    "toe_l",
    "toe_r",
];

fn unplaceable(character: &Character, name: &str, why: &str) -> Error {
    Error::Motion {
        path: character.name.clone().into(),
        problem: format!("the canonical joint {name} cannot be placed: {why}"),
    }
}

/// Reduces a character to the canonical skeleton ([`CANONICAL_JOINTS`]).
///
/// With `map`, canonical joint `c` is the character's joint `map.joints[c]`; without, the
/// character's joint named `c`. Joints that are not kept hand their skin weights to their nearest
/// kept ancestor (the root if none). A joint the mapping leaves out that the character lacks
/// ([`SYNTHESIZABLE`]) is placed from its neighbours. An error lists every canonical joint that
/// cannot be found.
pub fn canonicalize_character(
    character: &Character,
    map: Option<&JointMap>,
) -> Result<Character, Error> {
    let skeleton = &character.skeleton;
    let source_of = source_joints(character, map)?;
    let canonical_parent = |c: usize| {
        CANONICAL_JOINTS[c].1.map(|p| {
            CANONICAL_JOINTS
                .iter()
                .position(|(n, _)| *n == p)
                .expect("listed parent")
        })
    };
    // Rest positions: the character's joints, then the joints it lacks placed from them.
    let mut rest: Vec<Option<Vec3>> = source_of
        .iter()
        .map(|s| s.map(|idx| skeleton.joints()[idx].rest_position))
        .collect();
    let mut influences = influences_on(character, &source_of);
    for c in 0..CANONICAL_JOINTS.len() {
        if rest[c].is_some() {
            continue;
        }
        let name = CANONICAL_JOINTS[c].0;
        let parent = canonical_parent(c).expect("the root is never synthesized");
        let Some(parent_rest) = rest[parent] else {
            return Err(unplaceable(character, name, "its parent is missing too"));
        };
        // The canonical joints below, down the single-child chain, to the first one present.
        let children = |j: usize| -> Vec<usize> {
            (0..CANONICAL_JOINTS.len())
                .filter(|&k| canonical_parent(k) == Some(j))
                .collect()
        };
        let mut chain = vec![c];
        let mut below = None;
        loop {
            let next = children(*chain.last().expect("non-empty"));
            if next.len() != 1 {
                break;
            }
            if rest[next[0]].is_some() {
                below = Some(next[0]);
                break;
            }
            chain.push(next[0]);
        }
        let (position, cut) = match below {
            // Evenly between the present joints above and below.
            Some(below) => {
                let below_rest = rest[below].expect("present");
                let t = 1.0 / (chain.len() + 1) as f32;
                let axis = below_rest - parent_rest;
                let position = parent_rest + axis * t;
                (position, Some((parent_rest, axis, t)))
            }
            // A leaf (toes): at the ball of the foot, from the vertices the parent carries.
            None if children(c).is_empty() => {
                match toe_place(character, &influences, &rest, parent) {
                    Some(place) => place,
                    None => {
                        rest[c] = Some(no_skin_toe(&rest, parent_rest));
                        continue;
                    }
                }
            }
            None => {
                return Err(unplaceable(
                    character,
                    name,
                    "no joint below it is present to place it between",
                ))
            }
        };
        if !position.is_finite() {
            return Err(unplaceable(character, name, "its place is not finite"));
        }
        rest[c] = Some(position);
        // The parent's weights beyond the new joint along the bone go to it.
        if let Some((origin, axis, t)) = cut {
            let length_sq = axis.length_squared();
            if length_sq > 0.0 {
                for (inf, p) in influences.iter_mut().zip(&character.mesh.positions) {
                    let share = (*p - origin).dot(axis) / length_sq;
                    if share >= t {
                        for slot in inf.iter_mut().filter(|slot| slot.0 == parent) {
                            slot.0 = c;
                        }
                    }
                }
            }
        }
    }
    let joints: Vec<Joint> = CANONICAL_JOINTS
        .iter()
        .enumerate()
        .map(|(j, (name, _))| Joint {
            name: name.to_string(),
            parent: canonical_parent(j),
            rest_position: rest[j].expect("every joint placed"),
        })
        .collect();
    let canonical = Skeleton::new(joints).map_err(|e| Error::Motion {
        path: character.name.clone().into(),
        problem: e.to_string(),
    })?;
    let (joints_out, weights_out) = packed_weights(&influences);
    Ok(Character {
        name: character.name.clone(),
        skeleton: canonical,
        mesh: SkinnedMesh {
            positions: character.mesh.positions.clone(),
            normals: character.mesh.normals.clone(),
            indices: character.mesh.indices.clone(),
            joints: joints_out,
            weights: weights_out,
        },
    })
}

/// Per canonical joint: the character's joint, or None where the mapping leaves it out (a joint
/// that can be placed from its neighbours); an error names the joints that cannot be found.
fn source_joints(
    character: &Character,
    map: Option<&JointMap>,
) -> Result<Vec<Option<usize>>, Error> {
    let skeleton = &character.skeleton;
    let mut source_of: Vec<Option<usize>> = Vec::with_capacity(CANONICAL_JOINTS.len());
    let mut missing = Vec::new();
    for (name, _) in CANONICAL_JOINTS {
        let source_name = match map {
            Some(m) => match m.joints.get(name) {
                Some(source) => source.as_str(),
                None if skeleton.find(name).is_none() && SYNTHESIZABLE.contains(&name) => {
                    source_of.push(None);
                    continue;
                }
                None => name,
            },
            None => name,
        };
        match skeleton.find(source_name) {
            Some(idx) => source_of.push(Some(idx)),
            None => {
                source_of.push(None);
                missing.push(if source_name == name {
                    name.to_string()
                } else {
                    format!("{name} (mapped to '{source_name}')")
                })
            }
        }
    }
    if !missing.is_empty() {
        return Err(Error::Motion {
            path: character.name.clone().into(),
            problem: format!(
                "the skeleton cannot be mapped to the canonical joints; missing: {}. Its joints are: {}. \
                 Give a joint mapping TOML (like crates/motion-data/mappings/mixamo.toml) that names them",
                missing.join(", "),
                skeleton.names().join(", ")
            ),
        });
    }
    Ok(source_of)
}

/// Each vertex's influences with every joint the canonical skeleton does not keep handed to its
/// nearest kept ancestor (canonical indices).
fn influences_on(character: &Character, source_of: &[Option<usize>]) -> Vec<Vec<(usize, f32)>> {
    let skeleton = &character.skeleton;
    // Joints that are not kept, and where their weights go (nearest kept ancestor; itself if kept).
    let kept: BTreeMap<usize, usize> = source_of
        .iter()
        .enumerate()
        .filter_map(|(c, s)| s.map(|s| (s, c)))
        .collect();
    let target_of: Vec<usize> = (0..skeleton.len())
        .map(|s| {
            let mut current = Some(s);
            while let Some(joint) = current {
                if let Some(&c) = kept.get(&joint) {
                    return c;
                }
                current = skeleton.joints()[joint].parent;
            }
            0
        })
        .collect();
    character
        .mesh
        .joints
        .iter()
        .zip(&character.mesh.weights)
        .map(|(joint_set, weight_set)| {
            (0..MAX_INFLUENCES)
                .filter(|&k| weight_set[k] > 0.0)
                .map(|k| (target_of[joint_set[k] as usize], weight_set[k]))
                .collect()
        })
        .collect()
}

/// A leaf joint (a toe) at the ball of the foot, from the vertices its parent carries most: its
/// place and the cut of the parent's bone; None when the parent has too little skin of its own.
#[allow(clippy::type_complexity)]
fn toe_place(
    character: &Character,
    influences: &[Vec<(usize, f32)>],
    rest: &[Option<Vec3>],
    parent: usize,
) -> Option<(Vec3, Option<(Vec3, Vec3, f32)>)> {
    let parent_rest = rest[parent]?;
    let vertices: Vec<Vec3> = influences
        .iter()
        .zip(&character.mesh.positions)
        .filter(|(inf, _)| {
            inf.iter()
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .is_some_and(|&(j, _)| j == parent)
        })
        .map(|(_, p)| *p)
        .collect();
    if vertices.len() < 4 {
        return None;
    }
    let centroid = vertices.iter().copied().sum::<Vec3>() / vertices.len() as f32;
    let mut forward = centroid - parent_rest;
    forward.y = 0.0;
    let forward = forward.try_normalize().unwrap_or(Vec3::Z);
    let reach = vertices
        .iter()
        .map(|v| (*v - parent_rest).dot(forward))
        .fold(0.0f32, f32::max);
    let floor = vertices.iter().map(|v| v.y).fold(f32::INFINITY, f32::min);
    let mut position = parent_rest + forward * (0.7 * reach);
    position.y = floor + 0.25 * (parent_rest.y - floor).max(0.0);
    let axis = position - parent_rest;
    Some((position, Some((parent_rest, axis, 1.0))))
}

/// A toe under a parent with no skin of its own (a game rig's IK foot): ahead of it (glTF faces
/// +Z) at a twelfth of the skeleton's height, at the floor.
fn no_skin_toe(rest: &[Option<Vec3>], parent_rest: Vec3) -> Vec3 {
    let (low, high) = rest
        .iter()
        .flatten()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        });
    let height = (high - low).max(0.0);
    let mut position = parent_rest + Vec3::Z * (height / 12.0);
    position.y = low.min(parent_rest.y);
    position
}

/// Each vertex's influences merged per joint, the strongest `MAX_INFLUENCES` kept and
/// normalised, as glTF's joint and weight sets.
#[allow(clippy::type_complexity)]
fn packed_weights(
    influences: &[Vec<(usize, f32)>],
) -> (Vec<[u16; MAX_INFLUENCES]>, Vec<[f32; MAX_INFLUENCES]>) {
    let mut joints_out = Vec::with_capacity(influences.len());
    let mut weights_out = Vec::with_capacity(influences.len());
    for inf in influences {
        let mut merged: BTreeMap<usize, f32> = BTreeMap::new();
        for &(j, w) in inf {
            *merged.entry(j).or_insert(0.0) += w;
        }
        let mut sorted: Vec<(usize, f32)> = merged.into_iter().collect();
        sorted.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let total: f32 = sorted
            .iter()
            .map(|x| x.1)
            .sum::<f32>()
            .max(f32::MIN_POSITIVE);
        let mut js = [0u16; MAX_INFLUENCES];
        let mut ws = [0f32; MAX_INFLUENCES];
        for (slot, (j, w)) in sorted.iter().take(MAX_INFLUENCES).enumerate() {
            js[slot] = *j as u16;
            ws[slot] = w / total;
        }
        joints_out.push(js);
        weights_out.push(ws);
    }
    (joints_out, weights_out)
}

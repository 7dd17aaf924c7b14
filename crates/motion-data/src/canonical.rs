//! Reducing any rigged character to the canonical body skeleton.

use std::collections::BTreeMap;

use makehuman::{Character, Joint, Skeleton, SkinnedMesh, CANONICAL_JOINTS, MAX_INFLUENCES};

use crate::{Error, JointMap};

/// Reduces a character to the canonical skeleton ([`CANONICAL_JOINTS`]).
///
/// With `map`, canonical joint `c` is the character's joint `map.joints[c]`; without, the
/// character's joint named `c`. Joints that are not kept hand their skin weights to their nearest
/// kept ancestor (the root if none). An error lists every canonical joint that cannot be found.
pub fn canonicalize_character(
    character: &Character,
    map: Option<&JointMap>,
) -> Result<Character, Error> {
    let skeleton = &character.skeleton;
    let mut source_of = Vec::with_capacity(CANONICAL_JOINTS.len());
    let mut missing = Vec::new();
    for (name, _) in CANONICAL_JOINTS {
        let source_name = map
            .and_then(|m| m.joints.get(name))
            .map(String::as_str)
            .unwrap_or(name);
        match skeleton.find(source_name) {
            Some(idx) => source_of.push(idx),
            None => missing.push(if source_name == name {
                name.to_string()
            } else {
                format!("{name} (mapped to '{source_name}')")
            }),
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
    let joints: Vec<Joint> = CANONICAL_JOINTS
        .iter()
        .enumerate()
        .map(|(j, (name, parent))| Joint {
            name: name.to_string(),
            parent: parent.map(|p| {
                CANONICAL_JOINTS
                    .iter()
                    .position(|(n, _)| *n == p)
                    .expect("listed parent")
            }),
            rest_position: skeleton.joints()[source_of[j]].rest_position,
        })
        .collect();
    let canonical = Skeleton::new(joints).map_err(|e| Error::Motion {
        path: character.name.clone().into(),
        problem: e.to_string(),
    })?;
    // Each source joint's weights go to the nearest kept ancestor (itself if kept).
    let kept: BTreeMap<usize, usize> = source_of.iter().enumerate().map(|(c, &s)| (s, c)).collect();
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
    let mut joints_out = Vec::with_capacity(character.mesh.joints.len());
    let mut weights_out = Vec::with_capacity(character.mesh.joints.len());
    for (joint_set, weight_set) in character.mesh.joints.iter().zip(&character.mesh.weights) {
        let mut merged: BTreeMap<usize, f32> = BTreeMap::new();
        for k in 0..MAX_INFLUENCES {
            if weight_set[k] > 0.0 {
                *merged
                    .entry(target_of[joint_set[k] as usize])
                    .or_insert(0.0) += weight_set[k];
            }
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

//! Importing a glTF animation as a [`Clip`] on the file's own skinned character.

use std::path::Path;

use glam::{Mat4, Quat, Vec3};

use crate::{Clip, Error};

/// One animated property: node, path (`rotation`, `translation`, `scale`), times, values.
type Track = (usize, String, Vec<f32>, Vec<[f32; 4]>);

fn err(path: &Path, problem: impl Into<String>) -> Error {
    Error::Motion {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

/// Reads the character of a skinned glTF and one of its animations (`animation`: index, default the
/// first), sampled at the keyframe times of its first channel.
///
/// Rotations are returned in this project's convention (relative to the bind pose, see
/// [`crate::Clip`]): with `G_j(t)` a joint's world rotation and `B_j` its bind rotation, the
/// relative world rotation is `G_j(t) * B_j^-1` and the local one is that of the parent, inverted,
/// times that of the joint. Files written by this project (identity rest orientations) come back
/// exactly as written.
pub fn read_gltf_animation(
    path: &Path,
    animation: Option<usize>,
) -> Result<(makehuman::Character, Clip), Error> {
    // One read and one check of the file, for the character and its animation.
    let bytes = contract::read_regular_file(path, contract::limits::MAX_INPUT_BYTES)
        .map_err(|e| err(path, format!("cannot read: {e}")))?;
    read_gltf_animation_bytes(path, &bytes, animation)
}

/// [`read_gltf_animation`] of a file's bytes already read (`path` names it in errors and
/// locates its external buffers).
pub fn read_gltf_animation_bytes(
    path: &Path,
    bytes: &[u8],
    animation: Option<usize>,
) -> Result<(makehuman::Character, Clip), Error> {
    let document = rig_proxy::read_document(path, bytes).map_err(|e| err(path, e.to_string()))?;
    let (character, _) = rig_proxy::load_character_from(path, &document, &Default::default())
        .map_err(|e| err(path, e.to_string()))?;
    let blob = document.blob.clone().unwrap_or_default();
    let buffer_data = |buffer: gltf::Buffer<'_>| -> Option<&[u8]> {
        match buffer.source() {
            gltf::buffer::Source::Bin => Some(&blob[..]),
            _ => None,
        }
    };
    let animations: Vec<gltf::Animation> = document.animations().collect();
    let chosen = animation.unwrap_or(0);
    let anim = animations.get(chosen).ok_or_else(|| {
        err(
            path,
            format!(
                "has {} animations; animation {chosen} does not exist",
                animations.len()
            ),
        )
    })?;
    let skin = document
        .skins()
        .next()
        .ok_or_else(|| err(path, "has no skin"))?;
    let joint_nodes: Vec<usize> = skin.joints().map(|n| n.index()).collect();

    // Static TRS of every node, then animated overrides per frame.
    let nodes: Vec<gltf::Node> = document.nodes().collect();
    let mut parent = vec![None; nodes.len()];
    for node in &nodes {
        for child in node.children() {
            parent[child.index()] = Some(node.index());
        }
    }
    let base: Vec<(Vec3, Quat, Vec3)> = nodes
        .iter()
        .map(|n| {
            let (t, r, s) = n.transform().decomposed();
            (Vec3::from(t), Quat::from_array(r), Vec3::from(s))
        })
        .collect();
    let mut times: Vec<f32> = Vec::new();
    let mut tracks: Vec<Track> = Vec::new();
    for channel in anim.channels() {
        let reader = channel.reader(buffer_data);
        let input: Vec<f32> = reader
            .read_inputs()
            .ok_or_else(|| err(path, "animation sampler without input"))?
            .collect();
        let node = channel.target().node().index();
        let (kind, values): (&str, Vec<[f32; 4]>) = match reader
            .read_outputs()
            .ok_or_else(|| err(path, "animation sampler without output"))?
        {
            gltf::animation::util::ReadOutputs::Rotations(r) => {
                ("rotation", r.into_f32().collect())
            }
            gltf::animation::util::ReadOutputs::Translations(t) => {
                ("translation", t.map(|v| [v[0], v[1], v[2], 0.0]).collect())
            }
            gltf::animation::util::ReadOutputs::Scales(s) => {
                ("scale", s.map(|v| [v[0], v[1], v[2], 0.0]).collect())
            }
            _ => continue,
        };
        // Keys: finite, increasing times, one value each, finite values, no zero rotation.
        let channel_name = format!("animation {chosen}, the {kind} channel of node {node}");
        if input.is_empty() || values.len() < input.len() {
            return Err(err(
                path,
                format!(
                    "{channel_name} has {} key times and {} values",
                    input.len(),
                    values.len()
                ),
            ));
        }
        if input
            .iter()
            .any(|t| !t.is_finite() || t.abs() as f64 > contract::limits::MAX_DURATION_S)
            || input.windows(2).any(|w| w[1] < w[0])
        {
            return Err(err(
                path,
                format!(
                    "{channel_name} has key times that are not finite, increasing and within {} s",
                    contract::limits::MAX_DURATION_S
                ),
            ));
        }
        if values.iter().flatten().any(|v| !v.is_finite())
            || (kind == "rotation"
                && values
                    .iter()
                    .any(|q| Quat::from_array(*q).length_squared() < 1e-12))
        {
            return Err(err(
                path,
                format!("{channel_name} has a value that is not finite (or a zero rotation)"),
            ));
        }
        if times.is_empty() {
            times = input.clone();
        }
        tracks.push((node, kind.to_string(), input, values));
    }
    if times.is_empty() {
        return Err(err(
            path,
            format!("animation {chosen} has no usable channels"),
        ));
    }
    let sample = |input: &[f32], values: &[[f32; 4]], t: f32, rotation: bool| -> [f32; 4] {
        let k = input
            .partition_point(|&x| x <= t)
            .saturating_sub(1)
            .min(values.len() - 1);
        let k1 = (k + 1).min(values.len() - 1);
        let span = input.get(k1).copied().unwrap_or(0.0) - input[k];
        let u = if span > 0.0 {
            ((t - input[k]) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        if rotation {
            Quat::from_array(values[k])
                .slerp(Quat::from_array(values[k1]), u)
                .to_array()
        } else {
            let (a, b) = (
                glam::Vec4::from_array(values[k]),
                glam::Vec4::from_array(values[k1]),
            );
            a.lerp(b, u).to_array()
        }
    };

    let inverse_binds: Vec<Mat4> = {
        let reader = skin.reader(buffer_data);
        match reader.read_inverse_bind_matrices() {
            Some(iter) => iter.map(|m| Mat4::from_cols_array_2d(&m)).collect(),
            None => vec![Mat4::IDENTITY; joint_nodes.len()],
        }
    };
    // The character's joints are in loader order; map them to skin order by name.
    let names: Vec<String> = skin
        .joints()
        .map(|n| {
            n.name()
                .map(str::to_string)
                .unwrap_or_else(|| format!("joint{}", n.index()))
        })
        .collect();
    let order: Vec<usize> = character
        .skeleton
        .joints()
        .iter()
        .map(|j| {
            names
                .iter()
                .position(|n| *n == j.name)
                .ok_or_else(|| err(path, format!("joint '{}' not in the skin", j.name)))
        })
        .collect::<Result<_, _>>()?;
    let bind_rotations: Vec<Quat> = order
        .iter()
        .map(|&s| Quat::from_mat4(&inverse_binds[s].inverse()).normalize())
        .collect();

    let fps = if times.len() > 1 {
        (times.len() - 1) as f32 / (times[times.len() - 1] - times[0]).max(1e-6)
    } else {
        30.0
    };
    let mut rotations = Vec::with_capacity(times.len());
    let mut root_positions = Vec::with_capacity(times.len());
    for &t in &times {
        let mut trs = base.clone();
        for (node, kind, input, values) in &tracks {
            let v = sample(input, values, t, kind == "rotation");
            match kind.as_str() {
                "rotation" => trs[*node].1 = Quat::from_array(v).normalize(),
                "translation" => trs[*node].0 = Vec3::new(v[0], v[1], v[2]),
                _ => trs[*node].2 = Vec3::new(v[0], v[1], v[2]),
            }
        }
        let world = |node: usize| -> Mat4 {
            let mut m =
                Mat4::from_scale_rotation_translation(trs[node].2, trs[node].1, trs[node].0);
            let mut current = parent[node];
            while let Some(p) = current {
                m = Mat4::from_scale_rotation_translation(trs[p].2, trs[p].1, trs[p].0) * m;
                current = parent[p];
            }
            m
        };
        let worlds: Vec<Mat4> = order.iter().map(|&s| world(joint_nodes[s])).collect();
        let relative: Vec<Quat> = worlds
            .iter()
            .zip(&bind_rotations)
            .map(|(w, b)| (Quat::from_mat4(w).normalize() * b.inverse()).normalize())
            .collect();
        let locals: Vec<Quat> = character
            .skeleton
            .joints()
            .iter()
            .enumerate()
            .map(|(j, joint)| match joint.parent {
                Some(p) => (relative[p].inverse() * relative[j]).normalize(),
                None => relative[j],
            })
            .collect();
        rotations.push(locals);
        root_positions.push(worlds[0].w_axis.truncate());
    }
    Ok((
        character,
        Clip {
            fps,
            rotations,
            root_positions,
        },
    ))
}

//! Importing a glTF animation as a [`Clip`] on the file's own skinned character.

use std::path::Path;

use glam::{Mat4, Quat, Vec3};

use crate::{Clip, Error};

/// One animated property: node, path (`rotation`, `translation`, `scale`), times, values.
type Track = (
    usize,
    String,
    gltf::animation::Interpolation,
    Vec<f32>,
    Vec<[f32; 4]>,
);

/// The bytes of a file's buffers: the binary blob the parsed document holds.
type BufferData<'s> = dyn for<'b> Fn(gltf::Buffer<'b>) -> Option<&'s [u8]> + 's;

fn err(path: &Path, problem: impl Into<String>) -> Error {
    Error::Motion {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

/// Reads the character of a skinned glTF and one of its animations (`animation`: index, default the
/// first), sampled at the keyframe times of its densest channel (the one with the most keys).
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
    let document = rig_proxy::read_document(path, bytes)?;
    read_gltf_animation_document(path, &document, animation)
}

/// The animations of a parsed glTF file, by name (`animationN` for an unnamed one).
pub fn gltf_animation_names(document: &gltf::Gltf) -> Vec<String> {
    document
        .animations()
        .map(|a| {
            a.name()
                .map(str::to_string)
                .unwrap_or_else(|| format!("animation{}", a.index()))
        })
        .collect()
}

/// [`read_gltf_animation`] of a file already parsed (`path` names it in errors).
pub fn read_gltf_animation_document(
    path: &Path,
    document: &gltf::Gltf,
    animation: Option<usize>,
) -> Result<(makehuman::Character, Clip), Error> {
    let (character, _) = rig_proxy::load_character_from(path, document, &Default::default())?;
    let blob = document.blob.clone().unwrap_or_default();
    let buffer_data = |buffer: gltf::Buffer<'_>| -> Option<&[u8]> {
        match buffer.source() {
            gltf::buffer::Source::Bin => Some(&blob[..]),
            _ => None,
        }
    };
    let animations: Vec<gltf::Animation> = document.animations().collect();
    let chosen = animation.unwrap_or(0);
    if animations.is_empty() {
        return Err(err(
            path,
            "has no animation, so it is no clip (a rigged character without motion: it can be a \
             --character)",
        ));
    }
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
    let inverse_binds = inverse_binds_of(&skin, &buffer_data);
    let scene = Scene::of(document, &skin, &inverse_binds);
    let (times, tracks) = read_tracks(path, anim, chosen, &buffer_data)?;
    let rig = Rig::of(path, document, &character, &skin, &inverse_binds, &scene)?;
    let (fps, frame_times) = frame_times(path, chosen, &times, &tracks)?;
    let mut rotations = Vec::with_capacity(frame_times.len());
    let mut root_positions = Vec::with_capacity(frame_times.len());
    for &t in &frame_times {
        let (locals, root) = scene.pose_at(&tracks, t, &rig, &character);
        rotations.push(locals);
        root_positions.push(root);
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

/// The nodes of a file: each one's parent and static transform, and the transform that takes the
/// scene into the skin's bind space (where the inverse bind matrices, and so the character's rest
/// pose, live).
///
/// Exporters differ on that space. The glTF specification ignores the skinned mesh node's
/// transform, so the bind space is the scene's: Blender's exports of Mixamo rigs (an `Armature`
/// node turned 90 degrees and scaled 0.01 above both the hips and the meshes) are written so.
/// Other files give the inverse bind matrices in the skinned mesh node's own space (CesiumMan, a
/// Z-up rig under a turning node; game assets under a scaled armature). The file says which: of
/// the two, the space in which the joints' static transforms put them nearer their bind positions.
struct Scene {
    parent: Vec<Option<usize>>,
    base: Vec<(Vec3, Quat, Vec3)>,
    scene_to_bind: Mat4,
}

/// The skin's joints in the character's (loader) order: their nodes and bind rotations.
struct Rig {
    joint_nodes: Vec<usize>,
    bind_rotations: Vec<Quat>,
    /// When the root is a node the loader added above several trees of joints: the top joint of
    /// the largest tree (the body), whose motion the root carries, as a clip moves by its root
    /// alone.
    carrier: Option<usize>,
}

/// The skin's inverse bind matrices, identity where it has none (the loader's reading; it has
/// checked that there is one per joint).
fn inverse_binds_of<'s>(skin: &gltf::Skin<'_>, buffer_data: &BufferData<'s>) -> Vec<Mat4> {
    let n = skin.joints().count();
    let reader = skin.reader(buffer_data);
    match reader.read_inverse_bind_matrices() {
        Some(iter) => iter.map(|m| Mat4::from_cols_array_2d(&m)).collect(),
        None => vec![Mat4::IDENTITY; n],
    }
}

impl Rig {
    /// The character's joints (loader order) as nodes with their bind rotations. A joint that is
    /// not one of the skin's is the node the loader added above several trees of joints (IK
    /// targets or props beside the body): its bind is its static transform.
    fn of(
        path: &Path,
        document: &gltf::Gltf,
        character: &makehuman::Character,
        skin: &gltf::Skin<'_>,
        inverse_binds: &[Mat4],
        scene: &Scene,
    ) -> Result<Rig, Error> {
        let skin_nodes: Vec<usize> = skin.joints().map(|n| n.index()).collect();
        let name_of = |n: &gltf::Node, default: &str| {
            n.name()
                .map(str::to_string)
                .unwrap_or_else(|| format!("{default}{}", n.index()))
        };
        let names: Vec<String> = skin.joints().map(|n| name_of(&n, "joint")).collect();
        let mut joint_nodes = Vec::with_capacity(character.skeleton.len());
        let mut bind_rotations = Vec::with_capacity(character.skeleton.len());
        let mut carrier = None;
        for (j, joint) in character.skeleton.joints().iter().enumerate() {
            let (node, bind) = match names.iter().position(|n| *n == joint.name) {
                Some(s) => (skin_nodes[s], inverse_binds.get(s).map(|m| m.inverse())),
                None => {
                    if j == 0 {
                        carrier = largest_tree(&character.skeleton);
                    }
                    let node = document
                        .nodes()
                        .find(|n| name_of(n, "node") == joint.name)
                        .map(|n| n.index())
                        .ok_or_else(|| {
                            err(path, format!("joint '{}' not in the skin", joint.name))
                        })?;
                    (node, Some(scene.scene_to_bind * scene.rest_world(node)))
                }
            };
            let bind = bind.unwrap_or(Mat4::IDENTITY);
            joint_nodes.push(node);
            bind_rotations.push(Quat::from_mat4(&bind).normalize());
        }
        Ok(Rig {
            joint_nodes,
            bind_rotations,
            carrier,
        })
    }
}

/// The root's child with the most joints below it.
fn largest_tree(skeleton: &makehuman::Skeleton) -> Option<usize> {
    let n = skeleton.len();
    let mut below = vec![1usize; n];
    // Parents come before their children in a skeleton: sum from the leaves up.
    for j in (1..n).rev() {
        if let Some(p) = skeleton.joints()[j].parent {
            below[p] += below[j];
        }
    }
    skeleton.children(0).into_iter().max_by_key(|&c| below[c])
}

/// A node's world transform under the nodes' transforms `trs` (translation, rotation, scale).
fn world_of(trs: &[(Vec3, Quat, Vec3)], parent: &[Option<usize>], node: usize) -> Mat4 {
    let mut m = Mat4::from_scale_rotation_translation(trs[node].2, trs[node].1, trs[node].0);
    let mut current = parent[node];
    while let Some(p) = current {
        m = Mat4::from_scale_rotation_translation(trs[p].2, trs[p].1, trs[p].0) * m;
        current = parent[p];
    }
    m
}

impl Scene {
    fn of(document: &gltf::Gltf, skin: &gltf::Skin<'_>, inverse_binds: &[Mat4]) -> Scene {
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
        let mesh_node = nodes
            .iter()
            .find(|n| n.skin().is_some_and(|k| k.index() == skin.index()) && n.mesh().is_some());
        let mesh_space = mesh_node
            .map(|n| world_of(&base, &parent, n.index()))
            .filter(|m| m.is_finite() && m.determinant().abs() > 1e-12)
            .map(|m| m.inverse());
        // How far the joints' static transforms, taken into a candidate space, put them from
        // their bind positions (summed over the joints, in bind units).
        let departure = |to_bind: &Mat4| -> f32 {
            skin.joints()
                .zip(inverse_binds)
                .map(|(node, ib)| {
                    let at = (*to_bind * world_of(&base, &parent, node.index())).w_axis;
                    at.truncate().distance(ib.inverse().w_axis.truncate())
                })
                .sum()
        };
        let scene_to_bind = match mesh_space {
            Some(m) if departure(&m) < departure(&Mat4::IDENTITY) => m,
            _ => Mat4::IDENTITY,
        };
        Scene {
            parent,
            base,
            scene_to_bind,
        }
    }

    /// A node's world transform under the nodes' static transforms.
    fn rest_world(&self, node: usize) -> Mat4 {
        world_of(&self.base, &self.parent, node)
    }

    /// The character's local rotations (relative to its bind pose) and root position at time
    /// `t`: every node's static transform with the tracks' values at `t` over it.
    fn pose_at(
        &self,
        tracks: &[Track],
        t: f32,
        rig: &Rig,
        character: &makehuman::Character,
    ) -> (Vec<Quat>, Vec3) {
        let mut trs = self.base.clone();
        for (node, kind, interpolation, input, values) in tracks {
            let v = sample(*interpolation, input, values, t, kind == "rotation");
            match kind.as_str() {
                "rotation" => trs[*node].1 = Quat::from_array(v).normalize(),
                "translation" => trs[*node].0 = Vec3::new(v[0], v[1], v[2]),
                _ => trs[*node].2 = Vec3::new(v[0], v[1], v[2]),
            }
        }
        // In the skin's bind space, where the skeleton's rest pose lives.
        let worlds: Vec<Mat4> = rig
            .joint_nodes
            .iter()
            .map(|&node| self.scene_to_bind * world_of(&trs, &self.parent, node))
            .collect();
        let relative: Vec<Quat> = worlds
            .iter()
            .zip(&rig.bind_rotations)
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
        // The root where the forward kinematics of these rotations put the carrier where it is.
        let root = match rig.carrier {
            Some(c) => {
                let offset = character.skeleton.rest_offset(c);
                worlds[c].w_axis.truncate() - relative[0] * offset
            }
            None => worlds[0].w_axis.truncate(),
        };
        (locals, root)
    }
}

/// The animation's tracks, each checked, and the key times of the channel with the most keys
/// (which set the frame rate).
fn read_tracks<'a, 's>(
    path: &Path,
    anim: &gltf::Animation<'a>,
    chosen: usize,
    buffer_data: &BufferData<'s>,
) -> Result<(Vec<f32>, Vec<Track>), Error> {
    let mut times: Vec<f32> = Vec::new();
    let mut tracks: Vec<Track> = Vec::new();
    let mut total_keys = 0usize;
    for channel in anim.channels() {
        let interpolation = channel.sampler().interpolation();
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
        total_keys += input.len();
        check_track(
            path,
            chosen,
            node,
            kind,
            interpolation,
            &input,
            &values,
            total_keys,
        )?;
        // The channel with the most keys sets the frame times: a channel of two keys (a bone
        // that holds still) says nothing of the take's rate.
        if input.len() > times.len() {
            times = input.clone();
        }
        tracks.push((node, kind.to_string(), interpolation, input, values));
    }
    if times.is_empty() {
        return Err(err(
            path,
            format!("animation {chosen} has no usable channels"),
        ));
    }
    Ok((times, tracks))
}

/// A channel's keys: finite, increasing times, one value each (three for a cubic spline:
/// in-tangent, value, out-tangent), finite values, no zero rotation; at most as many as a take
/// may have frames (`total_keys`: the animation's keys so far, this channel's included).
#[allow(clippy::too_many_arguments)]
fn check_track(
    path: &Path,
    chosen: usize,
    node: usize,
    kind: &str,
    interpolation: gltf::animation::Interpolation,
    input: &[f32],
    values: &[[f32; 4]],
    total_keys: usize,
) -> Result<(), Error> {
    let channel_name = format!("animation {chosen}, the {kind} channel of node {node}");
    let per_key = match interpolation {
        gltf::animation::Interpolation::CubicSpline => 3,
        _ => 1,
    };
    if input.is_empty() || values.len() != per_key * input.len() {
        return Err(err(
            path,
            format!(
                "{channel_name} has {} key times and {} values ({per_key} per key under {:?} \
                 interpolation)",
                input.len(),
                values.len(),
                interpolation
            ),
        ));
    }
    if input.len() > contract::limits::MAX_FRAMES || total_keys > 4 * contract::limits::MAX_FRAMES {
        return Err(err(
            path,
            format!(
                "animation {chosen} has more than {} keys in one channel or {} in all",
                contract::limits::MAX_FRAMES,
                4 * contract::limits::MAX_FRAMES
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
    if values
        .iter()
        .flatten()
        .any(|v| !v.is_finite() || v.abs() as f64 > contract::limits::MAX_ABS_VALUE)
        || (kind == "rotation"
            && values
                .iter()
                .skip(per_key / 2)
                .step_by(per_key)
                .any(|q| Quat::from_array(*q).length_squared() < 1e-12))
    {
        return Err(err(
            path,
            format!(
                "{channel_name} has a value that is not finite or beyond {:e} (or a zero \
                 rotation)",
                contract::limits::MAX_ABS_VALUE
            ),
        ));
    }
    Ok(())
}

/// The glTF sampler's own interpolation at time `t`: STEP holds a key, LINEAR blends (slerp for
/// rotations), CUBICSPLINE is the Hermite curve of its values and tangents.
fn sample(
    interpolation: gltf::animation::Interpolation,
    input: &[f32],
    values: &[[f32; 4]],
    t: f32,
    rotation: bool,
) -> [f32; 4] {
    let n = input.len();
    let k = input
        .partition_point(|&x| x <= t)
        .saturating_sub(1)
        .min(n - 1);
    let k1 = (k + 1).min(n - 1);
    let span = input[k1] - input[k];
    let u = if span > 0.0 {
        ((t - input[k]) / span).clamp(0.0, 1.0)
    } else {
        0.0
    };
    use gltf::animation::Interpolation;
    if interpolation == Interpolation::CubicSpline {
        let v = |i: usize| glam::Vec4::from_array(values[i]);
        let (p0, m0, m1, p1) = (
            v(3 * k + 1),
            v(3 * k + 2) * span,
            v(3 * k1) * span,
            v(3 * k1 + 1),
        );
        let [h00, h10, h01, h11] = contract::hermite_basis(u);
        let p = p0 * h00 + m0 * h10 + p1 * h01 + m1 * h11;
        return if rotation {
            Quat::from_vec4(p).normalize().to_array()
        } else {
            p.to_array()
        };
    }
    let u = if interpolation == Interpolation::Step {
        0.0
    } else {
        u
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
}

/// The frame rate and the times of the frames: the densest channel's mean key rate, evenly
/// spaced over the span of every channel's keys (keys need not be evenly spaced, nor shared by
/// the channels); evenly spaced keys over the whole span (what this project and most exporters
/// write) are the frames themselves.
fn frame_times(
    path: &Path,
    chosen: usize,
    times: &[f32],
    tracks: &[Track],
) -> Result<(f32, Vec<f32>), Error> {
    let first = tracks.iter().map(|t| t.3[0]).fold(f32::INFINITY, f32::min);
    let last = tracks
        .iter()
        .map(|t| t.3[t.3.len() - 1])
        .fold(f32::NEG_INFINITY, f32::max);
    let duration = (last - first) as f64;
    if times.len() < 2 || duration <= 0.0 {
        return Err(err(
            path,
            format!(
                "animation {chosen}'s keys span no time (one key time, or all equal): there is no \
                 motion to play"
            ),
        ));
    }
    let key_span = (times[times.len() - 1] - times[0]) as f64;
    let fps = if key_span > 0.0 {
        (times.len() - 1) as f64 / key_span
    } else {
        30.0
    };
    if !contract::limits::FPS_RANGE.contains(&fps) {
        return Err(err(
            path,
            format!(
                "animation {chosen}'s keys come at {fps:.3} per second; a take runs at {} to {} \
                 frames per second",
                contract::limits::FPS_RANGE.start(),
                contract::limits::FPS_RANGE.end()
            ),
        ));
    }
    let step = key_span / (times.len() - 1) as f64;
    let regular = times[0] == first
        && times[times.len() - 1] == last
        && times
            .windows(2)
            .all(|w| ((w[1] - w[0]) as f64 - step).abs() <= 0.01 * step);
    let n_frames = if regular {
        times.len()
    } else {
        (duration * fps).round() as usize + 1
    };
    if n_frames > contract::limits::MAX_FRAMES {
        return Err(err(
            path,
            format!(
                "animation {chosen} would be {n_frames} frames at {fps:.1} fps, more than {}",
                contract::limits::MAX_FRAMES
            ),
        ));
    }
    let fps = fps as f32;
    let frame_times = if regular {
        times.to_vec()
    } else {
        (0..n_frames)
            .map(|frame| first + frame as f32 / fps)
            .collect()
    };
    Ok((fps, frame_times))
}

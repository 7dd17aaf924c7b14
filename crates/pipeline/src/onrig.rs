//! The prediction put back onto the user's own character: their GLB as it came (every joint,
//! name, mesh, material and animation), with one more animation, first, that moves their skeleton
//! as the predicted canonical motion moves ours.
//!
//! Each joint the mapping names turns, from its bind pose, as its canonical joint turns from the
//! canonical rest pose (the canonical body was made from the user's bind pose, so the two rests
//! coincide); a joint the mapping leaves out (a twist, a finger, a helper) keeps its bind pose
//! relative to its parent; the hips go where the canonical root goes. Everything is computed in
//! the skin's bind space and taken to the scene through the skinned mesh node's transform, so a
//! Z-up rig under a turning or scaling node comes back in its own frame.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use glam::{Mat4, Quat, Vec3};
use serde_json::{json, Value};

/// Where a canonical body came from, to write results back onto it.
#[derive(Clone, Debug)]
pub struct RigSource {
    /// The user's character file (GLB).
    pub path: PathBuf,
    /// The skin chosen (None: the first, or all skins over its joints).
    pub skin: Option<usize>,
    /// Canonical joint -> the user's joint name (canonical joints the rig lacks are absent).
    pub joints: BTreeMap<String, String>,
    /// The turn taken from the user's bind space to the canonical (Y-up) frame.
    pub turn: Quat,
    /// The scale taken from the user's bind units to metres.
    pub scale: f32,
}

fn split_glb(bytes: &[u8], path: &Path) -> Result<(Value, Vec<u8>)> {
    let word = |at: usize| -> Option<u32> {
        bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    if bytes.get(0..4) != Some(b"glTF") {
        bail!(
            "{}: the result goes back onto a binary glTF (.glb, .vrm) character; convert a .gltf \
             to .glb first",
            path.display()
        );
    }
    let json_len = word(12).ok_or_else(|| anyhow!("{}: truncated", path.display()))? as usize;
    let json_bytes = bytes
        .get(20..20 + json_len)
        .ok_or_else(|| anyhow!("{}: truncated JSON chunk", path.display()))?;
    let json: Value = serde_json::from_slice(json_bytes)
        .with_context(|| format!("{}: the JSON chunk", path.display()))?;
    let bin_at = 20 + json_len;
    let bin = match (word(bin_at), bytes.get(bin_at + 4..bin_at + 8)) {
        (Some(len), Some(b"BIN\0")) => bytes
            .get(bin_at + 8..bin_at + 8 + len as usize)
            .ok_or_else(|| anyhow!("{}: truncated BIN chunk", path.display()))?
            .to_vec(),
        _ => Vec::new(),
    };
    Ok((json, bin))
}

/// The GLB of `source` with the canonical `clip` (on `skeleton`, `fps` frames) as its first
/// animation, named `name`.
pub fn glb_on_user_rig(
    source: &RigSource,
    skeleton: &makehuman::Skeleton,
    clip: &motion_data::Clip,
    name: &str,
) -> Result<Vec<u8>> {
    let path = &source.path;
    let bytes = contract::read_regular_file(path, contract::limits::MAX_INPUT_BYTES)
        .map_err(|e| anyhow!("{}: cannot read: {e}", path.display()))?;
    let document = rig_proxy::read_document(path, &bytes)?;
    let (mut json, mut bin) = split_glb(&bytes, path)?;
    let rig = UserRig::read(&document, source, skeleton)?;
    let tracks = rig.tracks(source, skeleton, clip)?;
    append_animation(
        &mut json,
        &mut bin,
        &tracks,
        &rig.joint_nodes,
        (clip.n_frames(), clip.fps),
        name,
        path,
    )?;
    let text = serde_json::to_vec(&json)?;
    Ok(contract::glb_container(&text, &bin))
}

/// The user's skin as the motion is put onto it: its joints (slots, in the skin's order), their
/// nodes and tree, bind poses, and the canonical joint each is mapped to.
struct UserRig {
    path: PathBuf,
    /// Each node's parent node.
    node_parent: Vec<Option<usize>>,
    /// Every node's static scene transform.
    static_globals: Vec<Mat4>,
    /// The scene transform of the skin's bind space: the skinned mesh node's.
    mesh_global: Mat4,
    /// Per slot: its node, its name, its parent slot, its canonical joint.
    joint_nodes: Vec<usize>,
    names: Vec<String>,
    joint_parent: Vec<Option<usize>>,
    canonical_of: Vec<Option<usize>>,
    slot_of_node: BTreeMap<usize, usize>,
    /// The slots, parents first.
    order: Vec<usize>,
    /// Per slot: mapped, and its canonical parent's joint is not among its own ancestors.
    detached: Vec<bool>,
    /// Per slot: the bind pose's scale, rotation and position in bind space.
    binds: Vec<(Vec3, Quat, Vec3)>,
    /// The canonical hips and the slot mapped to them.
    hips: usize,
    hips_slot: Option<usize>,
}

impl UserRig {
    fn read(
        document: &gltf::Gltf,
        source: &RigSource,
        skeleton: &makehuman::Skeleton,
    ) -> Result<UserRig> {
        let path = &source.path;
        let blob = document.blob.clone().unwrap_or_default();
        let skin = document
            .skins()
            .nth(source.skin.unwrap_or(0))
            .ok_or_else(|| {
                anyhow!(
                    "{}: has no skin {}",
                    path.display(),
                    source.skin.unwrap_or(0)
                )
            })?;
        let nodes: Vec<gltf::Node> = document.nodes().collect();
        let mut node_parent = vec![None; nodes.len()];
        for node in &nodes {
            for child in node.children() {
                node_parent[child.index()] = Some(node.index());
            }
        }
        // Every node's static scene transform, once.
        let local_of =
            |n: usize| -> Mat4 { Mat4::from_cols_array_2d(&nodes[n].transform().matrix()) };
        let static_globals: Vec<Mat4> = (0..nodes.len())
            .map(|n| {
                let mut m = local_of(n);
                let mut cursor = node_parent[n];
                while let Some(p) = cursor {
                    m = local_of(p) * m;
                    cursor = node_parent[p];
                }
                m
            })
            .collect();
        let joint_nodes: Vec<usize> = skin.joints().map(|n| n.index()).collect();
        let inverse_binds: Vec<Mat4> = skin
            .reader(|_| Some(&blob[..]))
            .read_inverse_bind_matrices()
            .map(|m| m.map(|c| Mat4::from_cols_array_2d(&c)).collect())
            .unwrap_or_else(|| vec![Mat4::IDENTITY; joint_nodes.len()]);
        let mesh_global = nodes
            .iter()
            .find(|n| n.skin().is_some_and(|s| s.index() == skin.index()) && n.mesh().is_some())
            .map(|n| static_globals[n.index()])
            .unwrap_or(Mat4::IDENTITY);
        let slot_of_node: BTreeMap<usize, usize> = joint_nodes
            .iter()
            .enumerate()
            .map(|(slot, &n)| (n, slot))
            .collect();
        let joint_parent: Vec<Option<usize>> = joint_nodes
            .iter()
            .map(|&n| {
                let mut cursor = node_parent[n];
                while let Some(p) = cursor {
                    if let Some(&slot) = slot_of_node.get(&p) {
                        return Some(slot);
                    }
                    cursor = node_parent[p];
                }
                None
            })
            .collect();
        let order = parents_first(&joint_parent)
            .ok_or_else(|| anyhow!("{}: the skin's joints form a cycle", path.display()))?;
        let names: Vec<String> = joint_nodes
            .iter()
            .map(|&n| {
                nodes[n]
                    .name()
                    .map(str::to_string)
                    .unwrap_or_else(|| format!("joint{n}"))
            })
            .collect();
        let canonical_of: Vec<Option<usize>> = names
            .iter()
            .map(|n| {
                source
                    .joints
                    .iter()
                    .find(|(_, user)| *user == n)
                    .and_then(|(c, _)| skeleton.find(c))
            })
            .collect();
        let hips = skeleton.find("hips").ok_or_else(|| anyhow!("no hips"))?;
        let hips_slot = canonical_of.iter().position(|c| *c == Some(hips));
        let mut rig = UserRig {
            path: path.clone(),
            node_parent,
            static_globals,
            mesh_global,
            names,
            joint_parent,
            canonical_of,
            slot_of_node,
            order,
            detached: Vec::new(),
            binds: inverse_binds
                .iter()
                .map(|ibm| ibm.inverse().to_scale_rotation_translation())
                .collect(),
            hips,
            hips_slot,
            joint_nodes,
        };
        rig.detached = (0..rig.joint_nodes.len())
            .map(|slot| {
                let Some(parent_c) =
                    rig.canonical_of[slot].and_then(|c| skeleton.joints()[c].parent)
                else {
                    return false;
                };
                let Some(parent_slot) = rig.canonical_of.iter().position(|c| *c == Some(parent_c))
                else {
                    return false;
                };
                !rig.is_above(parent_slot, slot)
            })
            .collect();
        Ok(rig)
    }

    /// Whether slot `top` is `below` or one of its ancestors.
    fn is_above(&self, top: usize, below: usize) -> bool {
        let mut cursor = Some(below);
        while let Some(k) = cursor {
            if k == top {
                return true;
            }
            cursor = self.joint_parent[k];
        }
        false
    }

    /// Per joint slot, per frame of `clip`: the node's local translation, rotation and scale.
    fn tracks(
        &self,
        source: &RigSource,
        skeleton: &makehuman::Skeleton,
        clip: &motion_data::Clip,
    ) -> Result<Vec<Vec<(Vec3, Quat, Vec3)>>> {
        let slots = self.joint_nodes.len();
        let (binds, hips) = (&self.binds, self.hips);
        let unturn = source.turn.inverse();
        let n_frames = clip.n_frames();
        let mut tracks: Vec<Vec<(Vec3, Quat, Vec3)>> = vec![Vec::with_capacity(n_frames); slots];
        for frame in 0..n_frames {
            let (world_rotations, world_positions) = motion_data::forward_kinematics(
                skeleton,
                &clip.rotations[frame],
                clip.root_positions[frame],
            );
            let mut orientation = vec![Quat::IDENTITY; slots];
            let mut position = vec![Vec3::ZERO; slots];
            let mut global = vec![Mat4::IDENTITY; slots];
            for &slot in &self.order {
                let (bind_scale, bind_rotation, bind_position) = binds[slot];
                orientation[slot] = match (self.canonical_of[slot], self.joint_parent[slot]) {
                    (Some(c), _) => {
                        (unturn * world_rotations[c] * source.turn * bind_rotation).normalize()
                    }
                    (None, Some(p)) => {
                        (orientation[p] * binds[p].1.inverse() * bind_rotation).normalize()
                    }
                    (None, None) => bind_rotation,
                };
                // The root of the skin carries the motion over the floor: where the hips are below
                // it (a "Root" joint at the feet), it moves so that the hips land where ours are, and
                // readers that keep only the root's translation see the same motion.
                let hips_target = unturn * world_positions[hips] / source.scale;
                position[slot] = match (self.canonical_of[slot], self.joint_parent[slot]) {
                    (Some(c), None) if c == hips => hips_target,
                    // A joint that hangs apart from its canonical parent's (a game rig's IK foot
                    // under the root) goes where ours is.
                    (Some(c), Some(_)) if self.detached[slot] => {
                        unturn * world_positions[c] / source.scale
                    }
                    (_, Some(p)) => {
                        position[p]
                            + orientation[p] * binds[p].1.inverse() * (bind_position - binds[p].2)
                    }
                    (_, None) => match self.hips_slot {
                        Some(h) if self.is_above(slot, h) => {
                            bind_position + (hips_target - binds[h].2)
                        }
                        _ => bind_position,
                    },
                };
                global[slot] = self.mesh_global
                    * Mat4::from_scale_rotation_translation(
                        bind_scale,
                        orientation[slot],
                        position[slot],
                    );
            }
            for slot in 0..slots {
                let parent_global = match self.node_parent[self.joint_nodes[slot]] {
                    Some(p) => match self.slot_of_node.get(&p) {
                        Some(&ps) => global[ps],
                        None => self.static_globals[p],
                    },
                    None => Mat4::IDENTITY,
                };
                let (s, r, t) =
                    (parent_global.inverse() * global[slot]).to_scale_rotation_translation();
                if !(s.is_finite() && r.is_finite() && t.is_finite()) {
                    bail!(
                        "{}: the motion of joint '{}' on this rig is not finite at frame {frame}",
                        self.path.display(),
                        self.names[slot]
                    );
                }
                tracks[slot].push((t, r.normalize(), s));
            }
        }
        Ok(tracks)
    }
}

/// The slots of a tree given by `parent`, parents first; None when they form a cycle.
fn parents_first(parent: &[Option<usize>]) -> Option<Vec<usize>> {
    let mut order: Vec<usize> = Vec::with_capacity(parent.len());
    let mut placed = vec![false; parent.len()];
    while order.len() < parent.len() {
        let before = order.len();
        for slot in 0..parent.len() {
            if !placed[slot] && parent[slot].is_none_or(|p| placed[p]) {
                placed[slot] = true;
                order.push(slot);
            }
        }
        if order.len() == before {
            return None;
        }
    }
    Some(order)
}

/// Appends `tracks` (per slot, the local translation, rotation and scale of node
/// `joint_nodes[slot]` for each of `n_frames` frames at `fps`) to the BIN chunk, one buffer view and accessor per
/// channel, and inserts them as the first animation, named `name`.
fn append_animation(
    json: &mut Value,
    bin: &mut Vec<u8>,
    tracks: &[Vec<(Vec3, Quat, Vec3)>],
    joint_nodes: &[usize],
    (n_frames, fps): (usize, f32),
    name: &str,
    path: &Path,
) -> Result<()> {
    let fps = fps.max(f32::MIN_POSITIVE);
    let push_accessor = |json: &mut Value,
                         bin: &mut Vec<u8>,
                         values: &[f32],
                         kind: &str,
                         count: usize,
                         bounds: Option<(f32, f32)>|
     -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let offset = bin.len();
        for v in values {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        let views = json["bufferViews"]
            .as_array_mut()
            .expect("bufferViews array");
        views.push(json!({"buffer": 0, "byteOffset": offset, "byteLength": values.len() * 4}));
        let view = views.len() - 1;
        let mut accessor = json!({
            "bufferView": view, "componentType": 5126, "count": count, "type": kind
        });
        if let Some((lo, hi)) = bounds {
            accessor["min"] = json!([lo]);
            accessor["max"] = json!([hi]);
        }
        let accessors = json["accessors"].as_array_mut().expect("accessors array");
        accessors.push(accessor);
        accessors.len() - 1
    };
    for key in ["bufferViews", "accessors", "animations", "buffers"] {
        if !json[key].is_array() {
            json[key] = json!([]);
        }
    }
    if json["buffers"].as_array().is_some_and(|b| b.is_empty()) {
        json["buffers"] = json!([{"byteLength": 0}]);
    }
    if json["buffers"][0].get("uri").is_some() {
        bail!(
            "{}: its first buffer is an external file; the result goes into the GLB's own buffer",
            path.display()
        );
    }
    let times: Vec<f32> = (0..n_frames).map(|f| f as f32 / fps).collect();
    let time_accessor = push_accessor(
        json,
        bin,
        &times,
        "SCALAR",
        n_frames,
        Some((0.0, times[n_frames - 1])),
    );
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    for slot in 0..joint_nodes.len() {
        for (path_name, kind) in [
            ("translation", "VEC3"),
            ("rotation", "VEC4"),
            ("scale", "VEC3"),
        ] {
            let values: Vec<f32> = tracks[slot]
                .iter()
                .flat_map(|(t, r, s)| match path_name {
                    "translation" => t.to_array().to_vec(),
                    "rotation" => r.to_array().to_vec(),
                    _ => s.to_array().to_vec(),
                })
                .collect();
            let output = push_accessor(json, bin, &values, kind, n_frames, None);
            samplers
                .push(json!({"input": time_accessor, "output": output, "interpolation": "LINEAR"}));
            channels.push(json!({
                "sampler": samplers.len() - 1,
                "target": {"node": joint_nodes[slot], "path": path_name}
            }));
        }
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    json["buffers"][0]["byteLength"] = json!(bin.len());
    json["animations"]
        .as_array_mut()
        .expect("animations array")
        .insert(
            0,
            json!({"name": name, "samplers": samplers, "channels": channels}),
        );
    Ok(())
}

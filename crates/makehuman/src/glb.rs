//! Binary glTF 2.0 writer for skinned characters, optionally animated, optionally several side by side.
//!
//! The JSON is built with `serde_json` (sorted keys, so the same input gives the same bytes) rather
//! than `gltf-json`'s builder: see `docs/DECISIONS.md`.

use std::path::Path;

use glam::{Mat4, Quat, Vec3};
use serde_json::{json, Value};

use crate::{write_atomically, Character, Error, SkinnedMesh};

/// A joint animation on a character's skeleton, sampled at a fixed rate.
#[derive(Clone, Debug, PartialEq)]
pub struct Animation {
    /// Frames per second of the samples.
    pub fps: f32,
    /// Local joint rotations relative to the rest pose, `[frame][joint]`.
    pub rotations: Vec<Vec<Quat>>,
    /// Root joint position per frame, in character space (metres).
    pub root_positions: Vec<Vec3>,
}

impl Animation {
    /// Number of frames.
    pub fn n_frames(&self) -> usize {
        self.rotations.len()
    }
}

/// One copy of a character in the written scene.
#[derive(Clone, Debug)]
pub struct Instance<'a> {
    /// The character to write.
    pub character: &'a Character,
    /// Node name of this copy (also prefixes its joint names when several copies are written).
    pub label: String,
    /// Where the copy stands, added to every joint position (metres).
    pub offset: Vec3,
    /// Optional animation; all animated copies share one glTF animation named `name`.
    pub animation: Option<&'a Animation>,
}

const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut view =
            json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(target) = target {
            view["target"] = json!(target);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(view);
        self.views.len() - 1
    }

    fn accessor(
        &mut self,
        view: usize,
        component: u32,
        count: usize,
        kind: &str,
        extra: Value,
    ) -> usize {
        let mut accessor =
            json!({"bufferView": view, "componentType": component, "count": count, "type": kind});
        if let Value::Object(extra) = extra {
            for (key, value) in extra {
                accessor[key] = value;
            }
        }
        self.accessors.push(accessor);
        self.accessors.len() - 1
    }

    fn floats(
        &mut self,
        values: &[f32],
        n_components: usize,
        kind: &str,
        target: Option<u32>,
        min_max: bool,
    ) -> usize {
        let bytes: Vec<u8> = values
            .iter()
            .flat_map(|value| value.to_le_bytes())
            .collect();
        let view = self.view(&bytes, target);
        let extra = if min_max {
            let mut min = vec![f32::INFINITY; n_components];
            let mut max = vec![f32::NEG_INFINITY; n_components];
            for chunk in values.chunks_exact(n_components) {
                for (component, value) in chunk.iter().enumerate() {
                    min[component] = min[component].min(*value);
                    max[component] = max[component].max(*value);
                }
            }
            json!({"min": min, "max": max})
        } else {
            json!({})
        };
        self.accessor(view, FLOAT, values.len() / n_components, kind, extra)
    }
}

impl Builder {
    /// The accessors of a skinned mesh, in the order they are stored: positions, normals,
    /// joints, weights, indices (joints in bytes up to 256 joints, indices in 16 bits up to
    /// 65,535 vertices).
    fn mesh(&mut self, mesh: &SkinnedMesh, n_joints: usize) -> [usize; 5] {
        let positions: Vec<f32> = mesh.positions.iter().flat_map(|p| p.to_array()).collect();
        let normals: Vec<f32> = mesh.normals.iter().flat_map(|n| n.to_array()).collect();
        let position_acc = self.floats(&positions, 3, "VEC3", Some(ARRAY_BUFFER), true);
        let normal_acc = self.floats(&normals, 3, "VEC3", Some(ARRAY_BUFFER), false);
        let joints_acc = if n_joints <= 256 {
            let bytes: Vec<u8> = mesh
                .joints
                .iter()
                .flat_map(|j| j.map(|x| x as u8))
                .collect();
            let view = self.view(&bytes, Some(ARRAY_BUFFER));
            self.accessor(view, UNSIGNED_BYTE, mesh.joints.len(), "VEC4", json!({}))
        } else {
            let bytes: Vec<u8> = mesh
                .joints
                .iter()
                .flat_map(|j| j.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>())
                .collect();
            let view = self.view(&bytes, Some(ARRAY_BUFFER));
            self.accessor(view, UNSIGNED_SHORT, mesh.joints.len(), "VEC4", json!({}))
        };
        let weights: Vec<f32> = mesh.weights.iter().flat_map(|w| *w).collect();
        let weights_acc = self.floats(&weights, 4, "VEC4", Some(ARRAY_BUFFER), false);
        let indices_acc = if mesh.positions.len() <= u16::MAX as usize {
            let bytes: Vec<u8> = mesh
                .indices
                .iter()
                .flat_map(|i| (*i as u16).to_le_bytes())
                .collect();
            let view = self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
            self.accessor(
                view,
                UNSIGNED_SHORT,
                mesh.indices.len(),
                "SCALAR",
                json!({}),
            )
        } else {
            let bytes: Vec<u8> = mesh.indices.iter().flat_map(|i| i.to_le_bytes()).collect();
            let view = self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
            self.accessor(view, UNSIGNED_INT, mesh.indices.len(), "SCALAR", json!({}))
        };
        [
            position_acc,
            normal_acc,
            joints_acc,
            weights_acc,
            indices_acc,
        ]
    }
}

/// Serialises the instances as one binary glTF scene.
pub fn glb_bytes(instances: &[Instance<'_>], animation_name: &str) -> Result<Vec<u8>, Error> {
    let mut builder = Builder::default();
    let mut nodes: Vec<Value> = Vec::new();
    let mut meshes = Vec::new();
    let mut skins = Vec::new();
    let mut scene_nodes = Vec::new();
    let mut channels = Vec::new();
    let mut samplers = Vec::new();
    let several = instances.len() > 1;

    for instance in instances {
        let character = instance.character;
        let skeleton = &character.skeleton;
        let mesh = &character.mesh;
        let n_joints = skeleton.len();
        if mesh.positions.len() != mesh.normals.len()
            || mesh.positions.len() != mesh.joints.len()
            || mesh.positions.len() != mesh.weights.len()
        {
            return Err(Error::InvalidMesh(format!(
                "character '{}': positions, normals, joints and weights differ in length",
                character.name
            )));
        }

        // Nodes: an instance root carrying the offset, then the joints, then the mesh node.
        let instance_root = nodes.len();
        let first_joint = instance_root + 1;
        nodes.push(json!({"name": instance.label, "translation": instance.offset.to_array(), "children": [first_joint]}));
        for (joint_idx, joint) in skeleton.joints().iter().enumerate() {
            let children: Vec<usize> = skeleton
                .children(joint_idx)
                .iter()
                .map(|child| first_joint + child)
                .collect();
            let name = if several {
                format!("{}:{}", instance.label, joint.name)
            } else {
                joint.name.clone()
            };
            let mut node =
                json!({"name": name, "translation": skeleton.rest_offset(joint_idx).to_array()});
            if !children.is_empty() {
                node["children"] = json!(children);
            }
            nodes.push(node);
        }

        let [position_acc, normal_acc, joints_acc, weights_acc, indices_acc] =
            builder.mesh(mesh, n_joints);
        let inverse_binds: Vec<f32> = skeleton
            .joints()
            .iter()
            .flat_map(|joint| Mat4::from_translation(-joint.rest_position).to_cols_array())
            .collect();
        let ibm_acc = builder.floats(&inverse_binds, 16, "MAT4", None, false);

        meshes.push(json!({
            "name": format!("{}-body", instance.label),
            "primitives": [{
                "attributes": {"POSITION": position_acc, "NORMAL": normal_acc, "JOINTS_0": joints_acc, "WEIGHTS_0": weights_acc},
                "indices": indices_acc,
                "mode": 4
            }]
        }));
        skins.push(json!({
            "name": format!("{}-skin", instance.label),
            "joints": (first_joint..first_joint + n_joints).collect::<Vec<_>>(),
            "inverseBindMatrices": ibm_acc,
            "skeleton": first_joint
        }));
        let mesh_node = nodes.len();
        nodes.push(json!({"name": format!("{}-mesh", instance.label), "mesh": meshes.len() - 1, "skin": skins.len() - 1}));
        scene_nodes.push(instance_root);
        scene_nodes.push(mesh_node);

        if let Some(animation) = instance.animation {
            let n_frames = animation.n_frames();
            if n_frames == 0
                || animation.root_positions.len() != n_frames
                || animation
                    .rotations
                    .iter()
                    .any(|frame| frame.len() != n_joints)
            {
                return Err(Error::InvalidMesh(format!(
                    "animation for '{}' must have, per frame, one rotation per joint ({n_joints}) and one root position",
                    character.name
                )));
            }
            let times: Vec<f32> = (0..n_frames)
                .map(|frame| frame as f32 / animation.fps)
                .collect();
            let time_acc = builder.floats(&times, 1, "SCALAR", None, true);
            for joint_idx in 0..n_joints {
                let rotations: Vec<f32> = animation
                    .rotations
                    .iter()
                    .flat_map(|frame| frame[joint_idx].normalize().to_array())
                    .collect();
                let output = builder.floats(&rotations, 4, "VEC4", None, false);
                samplers
                    .push(json!({"input": time_acc, "output": output, "interpolation": "LINEAR"}));
                channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": first_joint + joint_idx, "path": "rotation"}}));
            }
            let translations: Vec<f32> = animation
                .root_positions
                .iter()
                .flat_map(|p| p.to_array())
                .collect();
            let output = builder.floats(&translations, 3, "VEC3", None, false);
            samplers.push(json!({"input": time_acc, "output": output, "interpolation": "LINEAR"}));
            channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": first_joint, "path": "translation"}}));
        }
    }

    while !builder.bin.len().is_multiple_of(4) {
        builder.bin.push(0);
    }
    let mut root = json!({
        "asset": {"version": "2.0", "generator": "morphology-aware motion (makehuman crate)"},
        "scene": 0,
        "scenes": [{"nodes": scene_nodes}],
        "nodes": nodes,
        "meshes": meshes,
        "skins": skins,
        "accessors": builder.accessors,
        "bufferViews": builder.views,
        "buffers": [{"byteLength": builder.bin.len()}]
    });
    if !channels.is_empty() {
        root["animations"] =
            json!([{"name": animation_name, "channels": channels, "samplers": samplers}]);
    }
    let json_bytes =
        serde_json::to_vec(&root).map_err(|err| Error::InvalidMesh(err.to_string()))?;
    let out = contract::glb_container(&json_bytes, &builder.bin);
    Ok(out)
}

/// Writes one character, unanimated, as a `.glb` file (atomically).
pub fn write_character_glb(path: &Path, character: &Character) -> Result<(), Error> {
    let instance = Instance {
        character,
        label: character.name.clone(),
        offset: Vec3::ZERO,
        animation: None,
    };
    let bytes = glb_bytes(&[instance], "")?;
    write_atomically(path, &bytes)
}

/// Writes a scene of (possibly animated) character copies as a `.glb` file (atomically).
pub fn write_scene_glb(
    path: &Path,
    instances: &[Instance<'_>],
    animation_name: &str,
) -> Result<(), Error> {
    let bytes = glb_bytes(instances, animation_name)?;
    write_atomically(path, &bytes)
}

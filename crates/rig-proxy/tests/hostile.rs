//! Damaged glTF characters: each is refused with the file and the problem, without a panic or an
//! endless loop. They are the real `slim.glb` fixture with one thing changed in its JSON.

use std::path::{Path, PathBuf};

use serde_json::{json, Value};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/characters/slim.glb")
}

/// The fixture's JSON and binary chunk.
fn parts() -> (Value, Vec<u8>) {
    let bytes = std::fs::read(fixture()).unwrap();
    let glb = gltf::Glb::from_slice(&bytes).unwrap();
    (
        serde_json::from_slice(&glb.json).unwrap(),
        glb.bin.unwrap().into_owned(),
    )
}

/// A GLB of this JSON and binary chunk.
fn glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    contract::glb_container(&serde_json::to_vec(json).unwrap(), bin)
}

fn refused_with(edit: impl Fn(&mut Value), expected: &str) {
    let (mut json, bin) = parts();
    edit(&mut json);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.glb");
    std::fs::write(&path, glb(&json, &bin)).unwrap();
    match rig_proxy::load_character(&path, &Default::default()) {
        Ok(_) => panic!("loaded a file where {expected}"),
        Err(err) => {
            let message = err.to_string();
            assert!(
                message.contains("damaged.glb") && message.contains(expected),
                "'{expected}' not in: {message}"
            );
        }
    }
}

fn position_accessor(json: &Value) -> usize {
    json["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        .as_u64()
        .unwrap() as usize
}

#[test]
fn the_unchanged_fixture_loads_through_the_same_path() {
    let (json, bin) = parts();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("same.glb");
    std::fs::write(&path, glb(&json, &bin)).unwrap();
    let (character, _) = rig_proxy::load_character(&path, &Default::default()).unwrap();
    assert_eq!(character.skeleton.len(), 22);
}

#[test]
fn an_attribute_pointing_past_the_accessors_is_named() {
    refused_with(
        |j| j["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(99),
        "attribute POSITION refers to 99",
    );
}

#[test]
fn a_stride_smaller_than_the_element_is_named() {
    refused_with(
        |j| {
            let view = j["accessors"][position_accessor(j)]["bufferView"]
                .as_u64()
                .unwrap() as usize;
            j["bufferViews"][view]["byteStride"] = json!(4);
        },
        "byteStride is 4",
    );
}

#[test]
fn an_accessor_past_its_view_is_named() {
    refused_with(
        |j| {
            let a = position_accessor(j);
            let count = j["accessors"][a]["count"].as_u64().unwrap();
            j["accessors"][a]["count"] = json!(count * 2);
        },
        "bytes of its bufferView",
    );
}

#[test]
fn a_cycle_in_the_node_tree_is_named_not_followed() {
    refused_with(
        |j| {
            // A root node that has children becomes a child of its own first child.
            let nodes = j["nodes"].as_array().unwrap().clone();
            let is_child = |n: usize| {
                nodes.iter().any(|node| {
                    node["children"]
                        .as_array()
                        .is_some_and(|c| c.iter().any(|x| x.as_u64() == Some(n as u64)))
                })
            };
            let (parent, child) = nodes
                .iter()
                .enumerate()
                .filter(|(n, _)| !is_child(*n))
                .find_map(|(n, node)| {
                    node["children"]
                        .as_array()
                        .and_then(|c| c.first())
                        .map(|c| (n, c.as_u64().unwrap() as usize))
                })
                .unwrap();
            let children = j["nodes"][child]["children"]
                .as_array()
                .cloned()
                .unwrap_or_default();
            let mut children = children;
            children.push(json!(parent));
            j["nodes"][child]["children"] = Value::Array(children);
        },
        "the node hierarchy has a cycle",
    );
}

#[test]
fn two_joints_of_one_name_are_named() {
    refused_with(
        |j| {
            let joints = j["skins"][0]["joints"].as_array().unwrap().clone();
            let first = j["nodes"][joints[1].as_u64().unwrap() as usize]["name"].clone();
            j["nodes"][joints[2].as_u64().unwrap() as usize]["name"] = first;
        },
        "are named",
    );
}

#[test]
fn a_skin_without_joints_is_named() {
    refused_with(
        |j| {
            j["skins"][0]["joints"] = json!([]);
            j["skins"][0]
                .as_object_mut()
                .unwrap()
                .remove("inverseBindMatrices");
        },
        "no joints",
    );
}

#[test]
fn a_buffer_outside_the_folder_is_refused_and_a_glb_without_magic_is_named() {
    let (mut json, bin) = parts();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("body.bin"), &bin).unwrap();
    json["buffers"][0]["uri"] = json!("body.bin");
    // A .gltf beside its .bin loads ...
    let gltf_path = dir.path().join("body.gltf");
    std::fs::write(&gltf_path, serde_json::to_vec(&json).unwrap()).unwrap();
    assert!(rig_proxy::load_character(&gltf_path, &Default::default()).is_ok());
    // ... one that reaches for a device or a parent folder does not.
    // The load's error with the buffer at `uri`.
    let with_uri = |json: &mut Value, uri: &str| {
        json["buffers"][0]["uri"] = json!(uri);
        std::fs::write(&gltf_path, serde_json::to_vec(json).unwrap()).unwrap();
        rig_proxy::load_character(&gltf_path, &Default::default())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };
    for uri in ["/dev/zero", "../body.bin", "file:///etc/passwd"] {
        let message = with_uri(&mut json, uri);
        assert!(
            message.contains("does not name a file beside"),
            "{uri}: {message}"
        );
    }
    // A link beside the glTF, to a file outside or to a folder on the way, is not followed.
    let outside = tempfile::tempdir().unwrap();
    let secret = outside.path().join("secret.bin");
    std::fs::write(&secret, &bin).unwrap();
    std::os::unix::fs::symlink(&secret, dir.path().join("link.bin")).unwrap();
    std::os::unix::fs::symlink(outside.path(), dir.path().join("sub")).unwrap();
    for uri in ["link.bin", "sub/secret.bin"] {
        let message = with_uri(&mut json, uri);
        assert!(
            message.contains("symbolic link") && message.contains("body.gltf"),
            "{uri}: {message}"
        );
    }
    let fake = dir.path().join("fake.glb");
    std::fs::write(&fake, b"{\"asset\":{\"version\":\"2.0\"}}").unwrap();
    let message = rig_proxy::load_character(&fake, &Default::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        message.contains("fake.glb") && message.contains("magic"),
        "{message}"
    );
}

#[test]
fn an_accessor_of_the_wrong_kind_for_its_use_is_named() {
    // The indices read from the positions' accessor (VEC3 floats): the gltf crate would panic.
    refused_with(
        |j| {
            let positions = position_accessor(j);
            j["meshes"][0]["primitives"][0]["indices"] = json!(positions);
        },
        "which indices cannot be",
    );
    refused_with(
        |j| j["meshes"][0]["primitives"][0]["mode"] = json!(9),
        "unknown mode 9",
    );
}

#[test]
fn joints_under_a_long_chain_of_plain_nodes_keep_their_joint_parent() {
    // 10,000 nodes without transforms between the root joint and its children: the skeleton,
    // and so the proxies, are the fixture's.
    let (mut json, bin) = parts();
    let root_joint = json["skins"][0]["joints"][0].as_u64().unwrap() as usize;
    let children = json["nodes"][root_joint]["children"].clone();
    let nodes = json["nodes"].as_array_mut().unwrap();
    let first = nodes.len();
    const CHAIN: usize = 10_000;
    for i in 0..CHAIN {
        let next = if i + 1 < CHAIN {
            json!([first + i + 1])
        } else {
            children.clone()
        };
        nodes.push(json!({"name": format!("plain{i}"), "children": next}));
    }
    json["nodes"][root_joint]["children"] = json!([first]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("chain.glb");
    std::fs::write(&path, glb(&json, &bin)).unwrap();
    let (chained, _) = rig_proxy::load_character(&path, &Default::default()).unwrap();
    let (original, _) = rig_proxy::load_character(&fixture(), &Default::default()).unwrap();
    let parents = |c: &makehuman::Character| -> Vec<Option<usize>> {
        c.skeleton.joints().iter().map(|j| j.parent).collect()
    };
    assert_eq!(parents(&chained), parents(&original));
    let (a, b) = (
        rig_proxy::fit_proxies(&chained),
        rig_proxy::fit_proxies(&original),
    );
    assert_eq!(a.radii(), b.radii());
    assert_eq!(a.bone_lengths(), b.bone_lengths());
}

#[test]
fn a_second_influence_set_shorter_than_the_positions_is_named() {
    // JOINTS_1 / WEIGHTS_1: the first ten entries of the first set's accessors.
    refused_with(
        |j| {
            let attributes = j["meshes"][0]["primitives"][0]["attributes"].clone();
            for (set, name) in [("JOINTS_0", "JOINTS_1"), ("WEIGHTS_0", "WEIGHTS_1")] {
                let source = attributes[set].as_u64().unwrap() as usize;
                let mut short = j["accessors"][source].clone();
                short["count"] = json!(10);
                let accessors = j["accessors"].as_array_mut().unwrap();
                accessors.push(short);
                let index = accessors.len() - 1;
                j["meshes"][0]["primitives"][0]["attributes"][name] = json!(index);
            }
        },
        "JOINTS_1/WEIGHTS_1 have 10 and 10 entries",
    );
}

#[test]
fn a_sparse_accessor_whose_index_is_past_its_count_is_named() {
    // POSITION made sparse: one index read from the positions' own bytes (a float's bits as a
    // u32, far past the vertex count).
    refused_with(
        |j| {
            let positions = position_accessor(j);
            let view = j["accessors"][positions]["bufferView"].clone();
            j["accessors"][positions]["sparse"] = json!({
                "count": 1,
                "indices": {"bufferView": view, "componentType": 5125},
                "values": {"bufferView": view}
            });
        },
        "sparse accessor",
    );
}

#[test]
fn a_bind_matrix_that_scales_its_axes_unequally_is_named() {
    let (json, mut bin) = parts();
    let ibm = json["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize;
    let accessor = &json["accessors"][ibm];
    let view = &json["bufferViews"][accessor["bufferView"].as_u64().unwrap() as usize];
    let start = view["byteOffset"].as_u64().unwrap_or(0) as usize
        + accessor["byteOffset"].as_u64().unwrap_or(0) as usize;
    // The first matrix's x column doubled (column-major: floats 0..3).
    for k in 0..3 {
        let at = start + 4 * k;
        let value = f32::from_le_bytes(bin[at..at + 4].try_into().unwrap()) * 2.0;
        bin[at..at + 4].copy_from_slice(&value.to_le_bytes());
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sheared.glb");
    std::fs::write(&path, glb(&json, &bin)).unwrap();
    let err = match rig_proxy::load_character(&path, &Default::default()) {
        Ok(_) => panic!("a sheared bind pose loaded"),
        Err(err) => err.to_string(),
    };
    assert!(
        err.contains("sheared.glb") && err.contains("scales its axes unequally"),
        "{err}"
    );
}

/// The fixture with `thigh_l` taken from under the hips and put under `holder` (a node index)
/// or, with `None`, among the scene's top nodes: the skin's joints then form two trees.
fn with_thigh_moved(holder: Option<usize>) -> (Value, Vec<u8>) {
    let (mut json, bin) = parts();
    let nodes = json["nodes"].as_array().unwrap().clone();
    let find = |name: &str| nodes.iter().position(|n| n["name"] == name).unwrap();
    let (hips, thigh) = (find("hips"), find("thigh_l"));
    let children: Vec<Value> = json["nodes"][hips]["children"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c.as_u64() != Some(thigh as u64))
        .cloned()
        .collect();
    json["nodes"][hips]["children"] = json!(children);
    let list = match holder {
        Some(node) => &mut json["nodes"][node]["children"],
        None => &mut json["scenes"][0]["nodes"],
    };
    list.as_array_mut().unwrap().push(json!(thigh));
    (json, bin)
}

#[test]
fn several_trees_of_joints_are_joined_by_the_node_above_them_or_named() {
    let (original, _) = rig_proxy::load_character(&fixture(), &Default::default()).unwrap();
    // The node above the hips (the character's own) holds both trees: it becomes the root.
    let (mut json, bin) = with_thigh_moved(Some(0));
    let holder = json["nodes"][0]["name"].as_str().unwrap().to_string();
    json["nodes"][0]["translation"] = json!([0.1, 0.0, 0.2]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("trees.glb");
    std::fs::write(&path, glb(&json, &bin)).unwrap();
    let (joined, report) = rig_proxy::load_character(&path, &Default::default()).unwrap();
    let joints = joined.skeleton.joints();
    assert_eq!(joints.len(), original.skeleton.len() + 1);
    assert_eq!(joints[0].name, holder);
    assert_eq!(joints[0].parent, None);
    assert!((joints[0].rest_position - glam::Vec3::new(0.1, 0.0, 0.2)).length() < 1e-6);
    let index = |c: &makehuman::Character, name: &str| {
        c.skeleton
            .joints()
            .iter()
            .position(|j| j.name == name)
            .unwrap()
    };
    for name in ["hips", "thigh_l"] {
        assert_eq!(joints[index(&joined, name)].parent, Some(0), "{name}");
    }
    // Every joint of the file stands where it did: the bind matrices say where.
    for joint in original.skeleton.joints() {
        let moved = &joints[index(&joined, &joint.name)];
        assert!(
            (moved.rest_position - joint.rest_position).length() < 1e-6,
            "{}",
            joint.name
        );
    }
    assert_eq!(joined.mesh.positions.len(), original.mesh.positions.len());
    assert!(
        report.notes.len() == 1 && report.notes[0].contains("2 trees"),
        "{:?}",
        report.notes
    );
    // Two trees with no node above both are refused, naming their top joints.
    refused_with(
        |json| *json = with_thigh_moved(None).0,
        "form 2 trees (top joints hips, thigh_l)",
    );
}

#[test]
fn a_file_that_needs_mesh_compression_is_refused_naming_the_extension() {
    refused_with(
        |json| {
            json["extensionsUsed"] = json!(["KHR_draco_mesh_compression"]);
            json["extensionsRequired"] = json!(["KHR_draco_mesh_compression"]);
        },
        "needs KHR_draco_mesh_compression (Draco-compressed meshes)",
    );
}

//! Proxy cylinders on hand-made skinned glTF files and on the six generated characters.

use std::path::{Path, PathBuf};

use glam::Vec3;
use makehuman::{Character, Joint, Skeleton, SkinnedMesh};
use rig_proxy::{fit_proxies, load_character, Error, LoadConfig};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/characters")
}

/// A cylinder of `radius` around a two-bone chain along +Y (root at 0, knee at 1 m, tip at 2 m):
/// rings of vertices every 5 cm, the lower half skinned to the root, the upper half to the knee.
fn cylinder_character(radius: f32) -> Character {
    let joints = vec![
        Joint {
            name: "root".into(),
            parent: None,
            rest_position: Vec3::ZERO,
        },
        Joint {
            name: "knee".into(),
            parent: Some(0),
            rest_position: Vec3::new(0.0, 1.0, 0.0),
        },
        Joint {
            name: "tip".into(),
            parent: Some(1),
            rest_position: Vec3::new(0.0, 2.0, 0.0),
        },
    ];
    let (n_rings, n_around) = (41, 16);
    let mut positions = Vec::new();
    let mut skin_joints = Vec::new();
    for ring in 0..n_rings {
        let y = ring as f32 * 0.05;
        for k in 0..n_around {
            let angle = k as f32 / n_around as f32 * std::f32::consts::TAU;
            positions.push(Vec3::new(radius * angle.cos(), y, radius * angle.sin()));
            skin_joints.push(if y < 1.0 { [0, 1, 0, 0] } else { [1, 0, 0, 0] });
        }
    }
    let mut indices = Vec::new();
    for ring in 0..n_rings - 1 {
        for k in 0..n_around {
            let a = (ring * n_around + k) as u32;
            let b = (ring * n_around + (k + 1) % n_around) as u32;
            let (c, d) = (a + n_around as u32, b + n_around as u32);
            indices.extend_from_slice(&[a, c, b, b, c, d]);
        }
    }
    let weights = vec![[1.0, 0.0, 0.0, 0.0]; positions.len()];
    let normals = makehuman::vertex_normals(&positions, &indices);
    Character {
        name: "cylinder".into(),
        skeleton: Skeleton::new(joints).unwrap(),
        mesh: SkinnedMesh {
            positions,
            normals,
            indices,
            joints: skin_joints,
            weights,
        },
    }
}

fn write(dir: &Path, name: &str, character: &Character) -> PathBuf {
    let path = dir.join(name);
    makehuman::write_character_glb(&path, character).unwrap();
    path
}

/// Splits a `.glb` into its JSON and binary chunks.
fn split_glb(bytes: &[u8]) -> (serde_json::Value, Vec<u8>) {
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let json = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let bin = bytes[20 + json_len + 8..].to_vec();
    (json, bin)
}

fn join_glb(json: &serde_json::Value, bin: &[u8]) -> Vec<u8> {
    let mut json_bytes = serde_json::to_vec(json).unwrap();
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(bin);
    out
}

#[test]
fn cylinder_of_known_radius_gives_that_radius() {
    let dir = tempfile::tempdir().unwrap();
    for radius in [0.05f32, 0.2] {
        let path = write(dir.path(), "cylinder.glb", &cylinder_character(radius));
        let (character, report) = load_character(&path, &LoadConfig::default()).unwrap();
        assert_eq!(report, Default::default());
        let morphology = fit_proxies(&character);
        for name in ["root", "knee"] {
            let proxy = morphology.get(name).unwrap();
            assert!(
                (proxy.radius_m - radius).abs() <= 0.01 * radius,
                "{name}: {} vs {radius}",
                proxy.radius_m
            );
            assert!(
                (proxy.length_m - 1.0).abs() < 1e-5,
                "{name} length {}",
                proxy.length_m
            );
            assert!(!proxy.no_vertices);
        }
        assert_eq!(morphology.get("root").unwrap().vertices, 20 * 16);
        assert_eq!(morphology.get("knee").unwrap().depth, 1);
        let tip = morphology.get("tip").unwrap();
        assert!(
            tip.no_vertices,
            "the tip has no vertices and must be flagged"
        );
        assert_eq!((tip.radius_m, tip.vertices), (0.0, 0));
    }
}

#[test]
fn file_without_skin_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "c.glb", &cylinder_character(0.1));
    let (mut json, bin) = split_glb(&std::fs::read(&path).unwrap());
    json.as_object_mut().unwrap().remove("skins");
    for node in json["nodes"].as_array_mut().unwrap() {
        node.as_object_mut().unwrap().remove("skin");
    }
    let bad = dir.path().join("noskin.glb");
    std::fs::write(&bad, join_glb(&json, &bin)).unwrap();
    let err = load_character(&bad, &LoadConfig::default()).unwrap_err();
    assert!(matches!(err, Error::NoSkin { .. }), "{err}");
    assert!(
        err.to_string().contains("noskin.glb") && err.to_string().contains("no skin"),
        "{err}"
    );
}

#[test]
fn several_skins_need_a_choice_unless_they_bind_the_same_joints() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "c.glb", &cylinder_character(0.1));
    let (mut json, bin) = split_glb(&std::fs::read(&path).unwrap());
    // A second skin over the same joints with the same bind pose (one per mesh, as game assets
    // have): the file is one body.
    let mut same = json["skins"][0].clone();
    same["name"] = "same".into();
    let mut joined = json.clone();
    joined["skins"].as_array_mut().unwrap().push(same);
    let joined_path = dir.path().join("sameskins.glb");
    std::fs::write(&joined_path, join_glb(&joined, &bin)).unwrap();
    let (character, _) = load_character(&joined_path, &LoadConfig::default()).unwrap();
    assert_eq!(character.skeleton.len(), 3);
    // A second skin over the joints in another order: which one is meant is unknown.
    let mut second = json["skins"][0].clone();
    second["name"] = "second".into();
    let mut joints = second["joints"].as_array().unwrap().clone();
    joints.reverse();
    second["joints"] = joints.into();
    json["skins"].as_array_mut().unwrap().push(second);
    let bad = dir.path().join("twoskins.glb");
    std::fs::write(&bad, join_glb(&json, &bin)).unwrap();
    let err = load_character(&bad, &LoadConfig::default()).unwrap_err();
    let message = err.to_string();
    assert!(matches!(err, Error::SeveralSkins { .. }), "{message}");
    assert!(
        message.contains("0: 'cylinder-skin' (3 joints)")
            && message.contains("1: 'second'")
            && message.contains("--skin"),
        "{message}"
    );
    // The first skin is bound to the mesh; choosing it works, choosing a missing one says why.
    let (character, _) = load_character(&bad, &LoadConfig { skin: Some(0) }).unwrap();
    assert_eq!(character.skeleton.len(), 3);
    let err = load_character(&bad, &LoadConfig { skin: Some(5) }).unwrap_err();
    assert!(err.to_string().contains("out of range"), "{err}");
    // The second skin has no mesh bound to it.
    let err = load_character(&bad, &LoadConfig { skin: Some(1) }).unwrap_err();
    assert!(
        err.to_string().contains("no triangle mesh is bound"),
        "{err}"
    );
}

#[test]
fn weights_not_summing_to_one_are_normalised_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let mut character = cylinder_character(0.1);
    for weights in character.mesh.weights.iter_mut().take(10) {
        *weights = [0.5, 0.0, 0.0, 0.0];
    }
    let path = write(dir.path(), "light.glb", &character);
    let (loaded, report) = load_character(&path, &LoadConfig::default()).unwrap();
    assert_eq!(report.weights_normalised, 10);
    assert!(loaded
        .mesh
        .weights
        .iter()
        .all(|w| (w.iter().sum::<f32>() - 1.0).abs() < 1e-6));
}

#[test]
fn non_finite_values_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mut character = cylinder_character(0.1);
    character.mesh.weights[7] = [f32::NAN, 0.0, 0.0, 0.0];
    let path = write(dir.path(), "nan.glb", &character);
    let err = load_character(&path, &LoadConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("nan.glb") && err.contains("vertex 7") && err.contains("invalid weight"),
        "{err}"
    );
}

#[test]
fn garbage_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("garbage.glb");
    std::fs::write(&path, b"this is not gltf").unwrap();
    let err = load_character(&path, &LoadConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("garbage.glb") && err.contains("not a binary glTF file"),
        "{err}"
    );
    let json = dir.path().join("garbage.gltf");
    std::fs::write(&json, b"this is not json").unwrap();
    let err = load_character(&json, &LoadConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("garbage.gltf") && err.contains("JSON does not parse"),
        "{err}"
    );
}

fn morphology_of(name: &str) -> rig_proxy::Morphology {
    let path = fixtures().join(format!("{name}.glb"));
    let (character, report) = load_character(&path, &LoadConfig::default()).unwrap_or_else(|err| {
        panic!("fixture {name} must load (regenerate with `inbetween characters`): {err}")
    });
    assert_eq!(report.weights_normalised, 0, "{name}");
    assert_eq!(
        character.skeleton.names(),
        makehuman::CANONICAL_JOINTS
            .map(|(n, _)| n.to_string())
            .to_vec()
    );
    fit_proxies(&character)
}

#[test]
fn six_fixtures_load_with_vertices_on_every_bone() {
    for name in ["slim", "average", "heavy", "athletic", "stout", "tall"] {
        let morphology = morphology_of(name);
        for proxy in &morphology.joints {
            assert!(
                !proxy.no_vertices && proxy.vertices > 0,
                "{name}/{}: no vertices",
                proxy.name
            );
            assert!(
                proxy.radius_m > 0.0
                    && proxy.radius_p95_m > 0.0
                    && proxy.radius_p95_m <= proxy.radius_m,
                "{name}/{}",
                proxy.name
            );
            assert!(proxy.length_m > 0.0, "{name}/{}", proxy.name);
        }
    }
}

#[test]
fn heavy_torso_and_tall_thigh_differ_as_designed() {
    let torso = |m: &rig_proxy::Morphology| {
        ["spine", "spine1", "chest"]
            .iter()
            .map(|n| m.get(n).unwrap().radius_m)
            .fold(0.0, f32::max)
    };
    let (slim, heavy, tall) = (
        morphology_of("slim"),
        morphology_of("heavy"),
        morphology_of("tall"),
    );
    assert!(
        torso(&heavy) >= 1.4 * torso(&slim),
        "heavy torso {} vs slim {}",
        torso(&heavy),
        torso(&slim)
    );
    let thigh = |m: &rig_proxy::Morphology| m.get("thigh_l").unwrap().length_m;
    assert!(
        thigh(&tall) >= 1.1 * thigh(&slim),
        "tall thigh {} vs slim {}",
        thigh(&tall),
        thigh(&slim)
    );
}

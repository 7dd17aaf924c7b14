//! makehuman without the asset wheel: the skeleton's validation, vertex normals, and the glTF it
//! writes for a small hand-made character (read back with the gltf crate), animation included.

use glam::{Quat, Vec3};
use makehuman::{
    glb_bytes, vertex_normals, write_character_glb, Animation, Character, Instance, Joint,
    Skeleton, SkinnedMesh,
};

/// A GLB's document and its one buffer (the binary chunk).
fn open(bytes: &[u8]) -> (gltf::Document, Vec<Vec<u8>>) {
    let gltf = gltf::Gltf::from_slice(bytes).unwrap();
    let blob = gltf.blob.clone().unwrap();
    (gltf.document, vec![blob])
}

fn joint(name: &str, parent: Option<usize>, y: f32) -> Joint {
    Joint {
        name: name.into(),
        parent,
        rest_position: Vec3::new(0.0, y, 0.0),
    }
}

/// Two joints (hips at 1 m, head at 1.5 m) and a quad per joint, each vertex bound to one joint.
fn tiny() -> Character {
    let skeleton =
        Skeleton::new(vec![joint("hips", None, 1.0), joint("head", Some(0), 1.5)]).unwrap();
    let positions = vec![
        Vec3::new(-0.1, 0.9, 0.0),
        Vec3::new(0.1, 0.9, 0.0),
        Vec3::new(0.1, 1.1, 0.0),
        Vec3::new(-0.1, 1.1, 0.0),
        Vec3::new(-0.1, 1.4, 0.0),
        Vec3::new(0.1, 1.4, 0.0),
        Vec3::new(0.1, 1.6, 0.0),
        Vec3::new(-0.1, 1.6, 0.0),
    ];
    let indices = vec![0, 1, 2, 0, 2, 3, 4, 5, 6, 4, 6, 7];
    let normals = vertex_normals(&positions, &indices);
    let joints = (0..8).map(|v| [(v / 4) as u16, 0, 0, 0]).collect();
    let weights = (0..8).map(|_| [1.0, 0.0, 0.0, 0.0]).collect();
    Character {
        name: "tiny".into(),
        skeleton,
        mesh: SkinnedMesh {
            positions,
            normals,
            indices,
            joints,
            weights,
        },
    }
}

#[test]
fn the_skeleton_refuses_what_later_steps_assume_away() {
    assert!(Skeleton::new(vec![]).is_err());
    let two_roots = Skeleton::new(vec![joint("a", None, 0.0), joint("b", None, 1.0)]);
    assert!(two_roots.unwrap_err().to_string().contains("only one root"));
    let child_first = Skeleton::new(vec![
        joint("a", None, 0.0),
        joint("b", Some(2), 1.0),
        joint("c", Some(0), 1.0),
    ]);
    assert!(child_first
        .unwrap_err()
        .to_string()
        .contains("before its parent"));
    let mut nan = joint("b", Some(0), 1.0);
    nan.rest_position.x = f32::NAN;
    assert!(Skeleton::new(vec![joint("a", None, 0.0), nan]).is_err());
    let twice = Skeleton::new(vec![joint("a", None, 0.0), joint("a", Some(0), 1.0)]);
    assert!(twice.is_err());
}

#[test]
fn normals_of_a_flat_quad_face_its_winding() {
    let positions = [Vec3::ZERO, Vec3::X, Vec3::X + Vec3::Y, Vec3::Y];
    let normals = vertex_normals(&positions, &[0, 1, 2, 0, 2, 3]);
    for n in normals {
        assert!((n - Vec3::Z).length() < 1e-6, "{n}");
    }
}

#[test]
fn the_written_glb_holds_the_skeleton_mesh_and_skin() {
    let character = tiny();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tiny.glb");
    write_character_glb(&path, &character).unwrap();
    let (document, buffers) = open(&std::fs::read(&path).unwrap());
    let skin = document.skins().next().unwrap();
    let names: Vec<&str> = skin.joints().map(|n| n.name().unwrap()).collect();
    assert_eq!(names, vec!["hips", "head"]);
    let reader = skin.reader(|b| Some(&buffers[b.index()]));
    let inverse: Vec<[[f32; 4]; 4]> = reader.read_inverse_bind_matrices().unwrap().collect();
    // Identity rest orientations: each inverse bind matrix translates by minus the rest position.
    assert!((inverse[1][3][1] + 1.5).abs() < 1e-6, "{:?}", inverse[1]);
    let primitive = document
        .meshes()
        .next()
        .unwrap()
        .primitives()
        .next()
        .unwrap();
    let reader = primitive.reader(|b| Some(&buffers[b.index()]));
    let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    assert_eq!(positions.len(), 8);
    assert_eq!(positions[6], [0.1, 1.6, 0.0]);
    let joints: Vec<[u16; 4]> = reader.read_joints(0).unwrap().into_u16().collect();
    assert_eq!(joints[5][0], 1);
    let indices: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
    assert_eq!(indices, character.mesh.indices);
    // The same character gives the same bytes.
    let again = dir.path().join("again.glb");
    write_character_glb(&again, &character).unwrap();
    assert_eq!(
        std::fs::read(&path).unwrap(),
        std::fs::read(&again).unwrap()
    );
}

#[test]
fn an_animated_scene_keys_every_frame_of_every_joint() {
    let character = tiny();
    let turn = Quat::from_rotation_y(0.5);
    let animation = Animation {
        fps: 30.0,
        rotations: vec![
            vec![Quat::IDENTITY, Quat::IDENTITY],
            vec![turn, Quat::IDENTITY],
            vec![turn, turn],
        ],
        root_positions: vec![Vec3::new(0.0, 1.0, 0.0); 3],
    };
    let bytes = glb_bytes(
        &[Instance {
            character: &character,
            label: "tiny".into(),
            offset: Vec3::ZERO,
            animation: Some(&animation),
        }],
        "walk",
    )
    .unwrap();
    let (document, buffers) = open(&bytes);
    let anim = document.animations().next().unwrap();
    assert_eq!(anim.name(), Some("walk"));
    let mut rotation_channels = 0;
    let mut hips_checked = false;
    for channel in anim.channels() {
        let reader = channel.reader(|b| Some(&buffers[b.index()]));
        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
        assert_eq!(times.len(), 3);
        assert!((times[2] - 2.0 / 30.0).abs() < 1e-6);
        if let Some(gltf::animation::util::ReadOutputs::Rotations(r)) = reader.read_outputs() {
            rotation_channels += 1;
            let values: Vec<[f32; 4]> = r.into_f32().collect();
            assert_eq!(values.len(), 3);
            if channel.target().node().name() == Some("hips") {
                assert!(Quat::from_array(values[1]).dot(turn).abs() > 1.0 - 1e-6);
                hips_checked = true;
            }
        }
    }
    assert_eq!(rotation_channels, 2);
    assert!(hips_checked, "no rotation channel targets the node 'hips'");
}

#[test]
fn a_spec_with_an_absurd_target_weight_or_two_characters_of_one_name_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    let body = |name: &str, weight: &str| {
        format!(
            "[[character]]\nname = \"{name}\"\ngender = 0.5\nage = 0.5\nweight = 0.5\nmuscle = 0.5\nheight = 0.5\n[character.targets]\n\"arms/l-upperarm-fat-decr\" = {weight}\n"
        )
    };
    let good = write("good.toml", &body("a", "1.0"));
    assert!(makehuman::CharacterFile::read(&good).is_ok());
    for weight in ["nan", "1e30", "-2.0"] {
        let path = write("weight.toml", &body("a", weight));
        let err = makehuman::CharacterFile::read(&path)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("weight.toml") && err.contains("arms/l-upperarm-fat-decr"),
            "{weight}: {err}"
        );
    }
    let twice = write(
        "twice.toml",
        &format!("{}{}", body("a", "0.5"), body("a", "0.2")),
    );
    let err = makehuman::CharacterFile::read(&twice)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("twice.toml") && err.contains("two characters are named 'a'"),
        "{err}"
    );
}

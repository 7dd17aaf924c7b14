//! The motion put back onto a user's own rig: the written GLB, played, moves the user's joints as
//! the canonical motion moves ours, in the file's own frame and units, and keeps the file's own
//! nodes, names and animations.

use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec3};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Node globals at key `frame` of animation 0 (keys are frames), the static TRS elsewhere.
fn globals_at(document: &gltf::Gltf, frame: usize) -> Vec<Mat4> {
    let blob = document.blob.clone().unwrap();
    let nodes: Vec<gltf::Node> = document.nodes().collect();
    let mut trs: Vec<(Vec3, Quat, Vec3)> = nodes
        .iter()
        .map(|n| {
            let (t, r, s) = n.transform().decomposed();
            (Vec3::from(t), Quat::from_array(r), Vec3::from(s))
        })
        .collect();
    let animation = document.animations().next().unwrap();
    for channel in animation.channels() {
        let reader = channel.reader(|_| Some(&blob[..]));
        let node = channel.target().node().index();
        match reader.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Translations(t) => {
                trs[node].0 = Vec3::from(t.collect::<Vec<_>>()[frame])
            }
            gltf::animation::util::ReadOutputs::Rotations(r) => {
                trs[node].1 = Quat::from_array(r.into_f32().collect::<Vec<_>>()[frame])
            }
            gltf::animation::util::ReadOutputs::Scales(s) => {
                trs[node].2 = Vec3::from(s.collect::<Vec<_>>()[frame])
            }
            _ => {}
        }
    }
    let mut parent = vec![None; nodes.len()];
    for node in &nodes {
        for child in node.children() {
            parent[child.index()] = Some(node.index());
        }
    }
    (0..nodes.len())
        .map(|n| {
            let local =
                |k: usize| Mat4::from_scale_rotation_translation(trs[k].2, trs[k].1, trs[k].0);
            let mut m = local(n);
            let mut cursor = parent[n];
            while let Some(p) = cursor {
                m = local(p) * m;
                cursor = parent[p];
            }
            m
        })
        .collect()
}

/// Whether every canonical joint from `c` up to the root is one of the rig's own (none placed for
/// a joint it lacks).
fn chain_is_the_rigs(
    source: &pipeline::onrig::RigSource,
    skeleton: &makehuman::Skeleton,
    c: usize,
) -> bool {
    let mut chain = Some(c);
    while let Some(k) = chain {
        if !source.joints.contains_key(&skeleton.joints()[k].name) {
            return false;
        }
        chain = skeleton.joints()[k].parent;
    }
    true
}

fn check(character: &str) {
    let path = root().join(character);
    let body = pipeline::predict::load_body(&path, None, None).unwrap();
    let clip = pipeline::predict::load_clip(
        &root().join("fixtures/mocap/cmu/002_01.bvh.gz"),
        None,
        &body,
        motion_data::DataProtocol::V2,
    )
    .unwrap();
    let window = motion_data::Clip {
        fps: clip.fps,
        rotations: clip.rotations[30..70].to_vec(),
        root_positions: clip.root_positions[30..70].to_vec(),
    };
    let skeleton = &body.character.skeleton;
    let bytes =
        pipeline::onrig::glb_on_user_rig(&body.source, skeleton, &window, "prediction").unwrap();
    let original = gltf::Gltf::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let written = gltf::Gltf::from_slice(&bytes).unwrap();
    // The file as it came, one animation more, first.
    assert_eq!(written.nodes().count(), original.nodes().count());
    assert_eq!(written.meshes().count(), original.meshes().count());
    assert_eq!(
        written.animations().count(),
        original.animations().count() + 1
    );
    assert_eq!(
        written.animations().next().unwrap().name(),
        Some("prediction")
    );
    let names = |d: &gltf::Gltf| {
        d.nodes()
            .map(|n| n.name().map(str::to_string))
            .collect::<Vec<_>>()
    };
    assert_eq!(names(&written), names(&original));

    let skin = written.skins().next().unwrap();
    let node_of = |user: &str| {
        skin.joints()
            .find(|n| n.name() == Some(user))
            .unwrap()
            .index()
    };
    let mesh_node = written
        .nodes()
        .find(|n| n.skin().is_some() && n.mesh().is_some())
        .unwrap()
        .index();
    let source = &body.source;
    let unturn = source.turn.inverse();
    // Joints whose canonical chain up to the hips is all the user's (no joint placed for a
    // missing one) land exactly where ours do; every joint the mapping names turns as ours.
    let mut checked_positions = 0;
    for frame in [0, 17, 39] {
        let globals = globals_at(&written, frame);
        let mesh_global = globals[mesh_node];
        let (world_rotations, world_positions) = motion_data::forward_kinematics(
            skeleton,
            &window.rotations[frame],
            window.root_positions[frame],
        );
        let height = 1.7 / source.scale;
        let scene_scale = mesh_global.to_scale_rotation_translation().0.x;
        for (c, joint) in skeleton.joints().iter().enumerate() {
            let Some(user) = source.joints.get(&joint.name) else {
                continue;
            };
            let global = globals[node_of(user)];
            if chain_is_the_rigs(source, skeleton, c) {
                let expected =
                    mesh_global.transform_point3(unturn * world_positions[c] / source.scale);
                let actual = global.w_axis.truncate();
                assert!(
                    expected.distance(actual) < 1e-3 * height * scene_scale,
                    "{character} frame {frame} {}: {actual} vs {expected}",
                    joint.name
                );
                checked_positions += 1;
            }
            // Its turn from the bind pose is ours, brought into the file's frame.
            let ibm = {
                let blob = written.blob.clone().unwrap();
                let slot = skin.joints().position(|n| n.name() == Some(user)).unwrap();
                Mat4::from_cols_array_2d(
                    &skin
                        .reader(|_| Some(&blob[..]))
                        .read_inverse_bind_matrices()
                        .unwrap()
                        .nth(slot)
                        .unwrap(),
                )
            };
            let bind_rotation = ibm.inverse().to_scale_rotation_translation().1;
            let mesh_rotation = mesh_global.to_scale_rotation_translation().1;
            let expected =
                mesh_rotation * unturn * world_rotations[c] * source.turn * bind_rotation;
            let actual = global.to_scale_rotation_translation().1;
            assert!(
                expected.angle_between(actual) < 2e-3,
                "{character} frame {frame} {}: turned {} rad off",
                joint.name,
                expected.angle_between(actual)
            );
        }
    }
    assert!(checked_positions >= 3 * 9, "{checked_positions}");

    // Retargeted forward again from the written file (read as a clip, mapped by its guess), the
    // motion is ours: every joint whose chain the rig has fully within 1 cm of where the canonical
    // motion puts it (a joint above one the rig lacks moves by the rig's own chain).
    let dir = tempfile::tempdir().unwrap();
    let written_path = dir.path().join("on-rig.glb");
    std::fs::write(&written_path, &bytes).unwrap();
    let again =
        pipeline::predict::load_clip(&written_path, None, &body, motion_data::DataProtocol::V2)
            .unwrap();
    assert_eq!(again.n_frames(), window.n_frames());
    let mut worst = 0.0f32;
    for frame in 0..window.n_frames() {
        let (_, ours) = motion_data::forward_kinematics(
            skeleton,
            &window.rotations[frame],
            window.root_positions[frame],
        );
        let (_, back) = motion_data::forward_kinematics(
            skeleton,
            &again.rotations[frame],
            again.root_positions[frame],
        );
        for (c, (p, q)) in ours.iter().zip(&back).enumerate() {
            if chain_is_the_rigs(source, skeleton, c) {
                worst = worst.max(p.distance(*q));
            }
        }
    }
    assert!(
        worst < 0.01,
        "{character}: {worst} m apart after the round trip"
    );
}

#[test]
fn a_z_up_rig_with_numbered_joints_gets_the_motion_on_its_own_skeleton() {
    check("fixtures/public/CesiumMan.glb");
}

#[test]
fn a_game_asset_under_a_scaled_armature_gets_the_motion_on_its_own_skeleton() {
    check("fixtures/public/Quaternius_HumanoidRig.glb");
}

#[test]
fn a_character_on_the_canonical_skeleton_gets_the_motion_on_its_own_skeleton() {
    check("fixtures/characters/heavy.glb");
}

#[test]
fn a_transition_keeps_both_ends_and_places_the_second_clip_where_the_first_leaves_off() {
    let body =
        pipeline::predict::load_body(&root().join("fixtures/characters/heavy.glb"), None, None)
            .unwrap();
    let load = |name: &str| {
        let path = root().join("fixtures/mocap/cmu").join(name);
        let clip = pipeline::predict::load_clip(&path, None, &body, motion_data::DataProtocol::V2)
            .unwrap();
        (path, clip)
    };
    let (a_path, a) = load("002_01.bvh.gz");
    let (b_path, b) = load("005_02.bvh.gz");
    let window = pipeline::predict::transition(&a, &b, &a_path, &b_path).unwrap();
    assert_eq!(window.n_frames(), 40);
    let n = a.n_frames();
    for f in 0..10 {
        assert_eq!(window.rotations[f], a.rotations[n - 10 + f]);
        assert_eq!(window.root_positions[f], a.root_positions[n - 10 + f]);
        assert_eq!(window.rotations[30 + f], b.rotations[f]);
    }
    // B moved on the floor plane only, by one shift, to where A's last velocity carries it.
    let shift = window.root_positions[30] - b.root_positions[0];
    assert_eq!(shift.y, 0.0);
    for f in 0..10 {
        let moved = window.root_positions[30 + f] - b.root_positions[f];
        assert!((moved - shift).length() < 1e-5);
    }
    let carried =
        a.root_positions[n - 1] + (a.root_positions[n - 1] - a.root_positions[n - 2]) * 21.0;
    assert!((window.root_positions[30].x - carried.x).abs() < 1e-4);
    assert!((window.root_positions[30].z - carried.z).abs() < 1e-4);
    // A clip too short to keep 10 frames of is refused by name.
    let short = motion_data::Clip {
        fps: 30.0,
        rotations: a.rotations[..5].to_vec(),
        root_positions: a.root_positions[..5].to_vec(),
    };
    let err = pipeline::predict::transition(&short, &b, Path::new("short.bvh"), &b_path)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("short.bvh") && err.contains("keeps 10"),
        "{err}"
    );
}

/// The lowest of the feet and toes over a clip, and in the skeleton's rest pose.
fn lowest_contact(skeleton: &makehuman::Skeleton, clip: &motion_data::Clip) -> (f32, f32) {
    let contacts: Vec<usize> = ["foot_l", "foot_r", "toe_l", "toe_r"]
        .iter()
        .filter_map(|n| skeleton.find(n))
        .collect();
    let mut lowest = f32::INFINITY;
    for (rotations, root) in clip.rotations.iter().zip(&clip.root_positions) {
        let (_, positions) = motion_data::forward_kinematics(skeleton, rotations, *root);
        for &c in &contacts {
            lowest = lowest.min(positions[c].y);
        }
    }
    let rest = contacts
        .iter()
        .map(|&c| skeleton.joints()[c].rest_position.y)
        .fold(f32::INFINITY, f32::min);
    (lowest, rest)
}

#[test]
fn a_cartoon_walks_on_its_own_floor_not_above_it() {
    let path = root().join("fixtures/public/Quaternius_HumanoidRig.glb");
    let body = pipeline::predict::load_body(&path, None, None).unwrap();
    let take = root().join("fixtures/mocap/cmu/002_01.bvh.gz");
    let skeleton = &body.character.skeleton;
    // Retargeted alone, the root scaled by the ratio of leg lengths, this body's short legs under
    // a long pelvis leave the walk well above the floor its rest pose stands on.
    let bvh = motion_data::Bvh::read(&take).unwrap();
    let raw = motion_data::retarget_as(
        &bvh,
        &take,
        &motion_data::JointMap::cmu(),
        skeleton,
        motion_data::Roll::Canonical,
    )
    .unwrap();
    let (lowest, rest) = lowest_contact(skeleton, &raw);
    assert!(lowest - rest > 0.1, "{lowest} against {rest}");
    // As predict reads it, the feet come down to where the rest pose has them.
    let clip =
        pipeline::predict::load_clip(&take, None, &body, motion_data::DataProtocol::V2).unwrap();
    let (lowest, rest) = lowest_contact(skeleton, &clip);
    assert!((lowest - rest).abs() < 2e-3, "{lowest} against {rest}");
}

//! The guessed joint mapping: by names in every common convention, by shape when names say
//! nothing, for clips as for characters, with joints missing and the up axis turned.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::character;
use glam::{DQuat, DVec3, Vec3};
use motion_data::{
    canonicalize_character, guess, retarget_as, Bvh, Channel, JointMap, RigTree, Roll, Up,
};

/// The largest angle (radians) between the joint rotations of `bvh` through `map` and of
/// `reference` through `reference_map`, both retargeted onto the average body.
fn worst_angle(bvh: &Bvh, map: &JointMap, reference: &Bvh, reference_map: &JointMap) -> f32 {
    let (path, _) = cmu_take();
    let skeleton = character("average").skeleton;
    let a = retarget_as(bvh, &path, map, &skeleton, Roll::Canonical).unwrap();
    let b = retarget_as(reference, &path, reference_map, &skeleton, Roll::Canonical).unwrap();
    a.rotations
        .iter()
        .zip(&b.rotations)
        .flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| p.angle_between(*q)))
        .fold(0.0f32, f32::max)
}

fn cmu_take() -> (PathBuf, Bvh) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mocap/cmu/002_01.bvh.gz");
    let bvh = Bvh::read(&path).unwrap();
    (path, bvh)
}

/// The names of the 22 canonical joints in a convention (`side` puts L or R into a pattern).
fn convention(name: &str) -> BTreeMap<&'static str, String> {
    let limbs = |pattern: &dyn Fn(&str, &str) -> String, roles: [&str; 8]| {
        let mut out = Vec::new();
        for (side_word, side) in [("l", "L"), ("r", "R")] {
            let canonical = [
                "clavicle", "upperarm", "forearm", "hand", "thigh", "shin", "foot", "toe",
            ];
            for (c, role) in canonical.iter().zip(roles) {
                out.push((format!("{c}_{side_word}"), pattern(side, role)));
            }
        }
        out
    };
    let (trunk, limbs): ([&str; 6], Vec<(String, String)>) = match name {
        "unreal" => (
            [
                "pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head",
            ],
            limbs(
                &|s, r| format!("{r}_{}", s.to_lowercase()),
                [
                    "clavicle", "upperarm", "lowerarm", "hand", "thigh", "calf", "foot", "ball",
                ],
            ),
        ),
        "rigify" => (
            [
                "DEF-spine",
                "DEF-spine.001",
                "DEF-spine.002",
                "DEF-spine.003",
                "DEF-spine.004",
                "DEF-spine.006",
            ],
            limbs(
                &|s, r| format!("DEF-{r}.{s}"),
                [
                    "shoulder",
                    "upper_arm",
                    "forearm",
                    "hand",
                    "thigh",
                    "shin",
                    "foot",
                    "toe",
                ],
            ),
        ),
        "vrm" => (
            [
                "J_Bip_C_Hips",
                "J_Bip_C_Spine",
                "J_Bip_C_Chest",
                "J_Bip_C_UpperChest",
                "J_Bip_C_Neck",
                "J_Bip_C_Head",
            ],
            limbs(
                &|s, r| format!("J_Bip_{s}_{r}"),
                [
                    "Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot",
                    "ToeBase",
                ],
            ),
        ),
        "second-life" => (
            ["mPelvis", "mTorso", "mSpine2", "mChest", "mNeck", "mHead"],
            limbs(
                &|s, r| format!("m{r}{}", if s == "L" { "Left" } else { "Right" }),
                [
                    "Collar", "Shoulder", "Elbow", "Wrist", "Hip", "Knee", "Ankle", "Toe",
                ],
            ),
        ),
        "bip01" => (
            [
                "Bip01 Pelvis",
                "Bip01 Spine",
                "Bip01 Spine1",
                "Bip01 Spine2",
                "Bip01 Neck",
                "Bip01 Head",
            ],
            limbs(
                &|s, r| format!("Bip01 {s} {r}"),
                [
                    "Clavicle", "UpperArm", "Forearm", "Hand", "Thigh", "Calf", "Foot", "Toe0",
                ],
            ),
        ),
        "poser" => (
            ["hip", "abdomen", "abdomen2", "chest", "neck", "head"],
            limbs(
                &|s, r| format!("{}{r}", s.to_lowercase()),
                [
                    "Collar", "Shldr", "ForeArm", "Hand", "Thigh", "Shin", "Foot", "Toe",
                ],
            ),
        ),
        "classic-bvh" => (
            ["Hips", "Spine", "Spine1", "Chest", "Neck", "Head"],
            limbs(
                &|s, r| format!("{}{r}", if s == "L" { "Left" } else { "Right" }),
                [
                    "Collar", "UpArm", "LowArm", "Hand", "UpLeg", "LowLeg", "Foot", "Toe",
                ],
            ),
        ),
        // Quaternius' game characters: hands named for the palm.
        "quaternius" => (
            ["Hips", "Abdomen", "Abdomen2", "Torso", "Neck", "Head"],
            limbs(
                &|s, r| format!("{r}.{s}"),
                [
                    "Shoulder", "UpperArm", "LowerArm", "Palm", "UpperLeg", "LowerLeg", "Foot",
                    "Toes",
                ],
            ),
        ),
        other => panic!("no convention {other}"),
    };
    let mut out: BTreeMap<&'static str, String> = BTreeMap::new();
    for (c, n) in ["hips", "spine", "spine1", "chest", "neck", "head"]
        .iter()
        .zip(trunk)
    {
        out.insert(c, n.to_string());
    }
    for (c, n) in limbs {
        let key = makehuman::CANONICAL_JOINTS
            .iter()
            .map(|(k, _)| *k)
            .find(|k| *k == c)
            .unwrap();
        out.insert(key, n);
    }
    out
}

#[test]
fn the_shipped_cmu_mapping_is_what_the_guess_finds_in_the_cmu_files() {
    let (_, bvh) = cmu_take();
    let found = guess(&RigTree::of_bvh(&bvh)).unwrap();
    let shipped = JointMap::cmu();
    assert_eq!(found.joints, shipped.joints);
    assert_eq!(found.up, Up::PosY);
    assert!(found.missing.is_empty(), "{:?}", found.missing);
    // A 1.7-ish m figure in centimetres.
    assert!((120.0..220.0).contains(&found.height), "{}", found.height);
}

#[test]
fn every_common_naming_convention_is_mapped_by_name() {
    let (_, original) = cmu_take();
    let shipped = JointMap::cmu();
    for name in [
        "unreal",
        "rigify",
        "vrm",
        "second-life",
        "bip01",
        "poser",
        "classic-bvh",
        "quaternius",
    ] {
        let names = convention(name);
        let mut bvh = original.clone();
        for (canonical, source) in &shipped.joints {
            let idx = bvh.find(source).unwrap();
            bvh.joints[idx].name = names[canonical.as_str()].clone();
        }
        let found = guess(&RigTree::of_bvh(&bvh)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let expected: BTreeMap<String, String> = names
            .iter()
            .map(|(c, n)| (c.to_string(), n.clone()))
            .collect();
        assert_eq!(found.joints, expected, "{name}");
        // Rigify's head is DEF-spine.006: the head is found by shape there.
        let by = if name == "rigify" {
            "names and shape"
        } else {
            "names"
        };
        assert_eq!(found.found_by, by, "{name}: how its joints were found");
    }
}

#[test]
fn a_rig_whose_names_say_nothing_is_mapped_by_its_shape() {
    let (_, original) = cmu_take();
    let shipped = JointMap::cmu();
    let mut bvh = original.clone();
    for (i, joint) in bvh.joints.iter_mut().enumerate() {
        joint.name = format!("joint{i}");
    }
    let found = guess(&RigTree::of_bvh(&bvh)).unwrap();
    assert_eq!(found.found_by, "shape");
    // Retargeted through the guess, the take moves as through the shipped mapping.
    let by_shape = JointMap::from_guess("shape", &found, 100.0);
    let worst = worst_angle(&bvh, &by_shape, &original, &shipped);
    let names: Vec<String> = found
        .joints
        .iter()
        .map(|(c, s)| format!("{c}={s}"))
        .collect();
    assert!(
        worst < 2e-3,
        "worst joint angle {worst} rad; guessed {names:?}"
    );
    // Joint for joint, the shipped mapping's.
    let expected: BTreeMap<String, String> = shipped
        .joints
        .iter()
        .map(|(c, s)| (c.clone(), format!("joint{}", original.find(s).unwrap())))
        .collect();
    assert_eq!(found.joints, expected);
}

/// The take turned so that +Z is up (Blender's convention): offsets, root positions and rotation
/// axes turned by +90 degrees about X.
fn z_up(bvh: &Bvh) -> Bvh {
    let turn = DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2);
    let mut out = bvh.clone();
    for joint in &mut out.joints {
        joint.offset = turn * joint.offset;
        joint.end_site = joint.end_site.map(|e| turn * e);
    }
    // Rotation channels: the turned frame's world rotations are turn * q * turn^-1, so a rotation
    // about Y becomes one about +Z, one about Z one about -Y; positions likewise.
    let mut column = 0;
    let mut remaps = Vec::new();
    for joint in &mut out.joints {
        for channel in &mut joint.channels {
            let (new, sign) = match *channel {
                Channel::Yrotation => (Channel::Zrotation, 1.0),
                Channel::Zrotation => (Channel::Yrotation, -1.0),
                Channel::Yposition => (Channel::Zposition, 1.0),
                Channel::Zposition => (Channel::Yposition, -1.0),
                other => (other, 1.0),
            };
            *channel = new;
            remaps.push((column, sign));
            column += 1;
        }
    }
    for frame in &mut out.frames {
        for &(c, sign) in &remaps {
            frame[c] *= sign;
        }
    }
    let _ = DVec3::ZERO;
    out
}

#[test]
fn a_z_up_take_is_detected_and_turned_upright() {
    let (path, original) = cmu_take();
    let turned = z_up(&original);
    let found = guess(&RigTree::of_bvh(&turned)).unwrap();
    assert_eq!(found.up, Up::PosZ);
    let map = JointMap::from_guess("z-up", &found, 100.0);
    let skeleton = character("average").skeleton;
    let a = retarget_as(&turned, &path, &map, &skeleton, Roll::Canonical).unwrap();
    let b = retarget_as(
        &original,
        &path,
        &JointMap::cmu(),
        &skeleton,
        Roll::Canonical,
    )
    .unwrap();
    for (x, y) in a.root_positions.iter().zip(&b.root_positions) {
        assert!(x.distance(*y) < 1e-3, "{x} vs {y}");
    }
    let worst = worst_angle(&turned, &map, &original, &JointMap::cmu());
    assert!(worst < 1e-3, "{worst}");
}

#[test]
fn a_clip_without_toes_or_second_spine_joint_is_retargeted_finite() {
    let (path, original) = cmu_take();
    let character = character("average");
    let mut map = JointMap::cmu();
    for gone in ["toe_l", "toe_r", "spine1", "clavicle_l"] {
        map.joints.remove(gone);
    }
    let clip = retarget_as(&original, &path, &map, &character.skeleton, Roll::Canonical).unwrap();
    let toe = character.skeleton.find("toe_l").unwrap();
    for frame in &clip.rotations {
        assert!(frame.iter().all(|q| q.is_finite()));
        // The toe turns with its foot.
        assert!(frame[toe].angle_between(glam::Quat::IDENTITY) < 1e-3);
    }
}

#[test]
fn a_character_without_clavicles_toes_or_second_spine_joint_gets_them_placed() {
    let slim = character("slim");
    // The body with its clavicles, toes and spine1 removed: their weights go to their parents.
    let drop = ["clavicle_l", "clavicle_r", "toe_l", "toe_r", "spine1"];
    let joints = slim.skeleton.joints();
    let kept: Vec<usize> = (0..joints.len())
        .filter(|&j| !drop.contains(&joints[j].name.as_str()))
        .collect();
    let new_index = |old: usize| -> usize {
        let mut j = Some(old);
        while let Some(k) = j {
            if let Some(pos) = kept.iter().position(|&x| x == k) {
                return pos;
            }
            j = joints[k].parent;
        }
        0
    };
    let reduced_joints: Vec<makehuman::Joint> = kept
        .iter()
        .map(|&j| makehuman::Joint {
            name: format!("bone_{}", joints[j].name.to_uppercase()),
            parent: joints[j].parent.map(new_index),
            rest_position: joints[j].rest_position,
        })
        .collect();
    let mut mesh = slim.mesh.clone();
    for set in &mut mesh.joints {
        for j in set.iter_mut() {
            *j = new_index(*j as usize) as u16;
        }
    }
    let reduced = makehuman::Character {
        name: "reduced".into(),
        skeleton: makehuman::Skeleton::new(reduced_joints).unwrap(),
        mesh,
    };
    let found = guess(&RigTree::of_character(&reduced)).unwrap();
    let mut missing = found.missing.clone();
    missing.sort();
    let mut expected: Vec<String> = drop.iter().map(|s| s.to_string()).collect();
    expected.sort();
    assert_eq!(missing, expected);
    let map = JointMap::from_guess("reduced", &found, 1.0);
    let back = canonicalize_character(&reduced, Some(&map)).unwrap();
    let at = |c: &makehuman::Character, n: &str| -> Vec3 {
        c.skeleton.joints()[c.skeleton.find(n).unwrap()].rest_position
    };
    // Placed between their neighbours, the toes ahead of the feet and below the ankles.
    for side in ["l", "r"] {
        let clavicle = at(&back, &format!("clavicle_{side}"));
        let chest = at(&back, "chest");
        let upper = at(&back, &format!("upperarm_{side}"));
        assert!((clavicle - chest.lerp(upper, 0.5)).length() < 1e-4);
        let toe = at(&back, &format!("toe_{side}"));
        let foot = at(&back, &format!("foot_{side}"));
        let true_toe = at(&slim, &format!("toe_{side}"));
        assert!(toe.y < foot.y && toe.z > foot.z, "toe {toe} foot {foot}");
        assert!(
            toe.distance(true_toe) < 0.08,
            "toe {toe} vs the body's {true_toe}"
        );
    }
    let proxies = rig_proxy::fit_proxies(&back);
    for (j, proxy) in proxies.joints.iter().enumerate() {
        assert!(proxy.radius_m.is_finite(), "joint {j}");
    }
    // The toes and clavicles carry vertices again.
    let radius = |n: &str| proxies.joints[back.skeleton.find(n).unwrap()].radius_m;
    assert!(radius("toe_l") > 0.0 && radius("clavicle_r") > 0.0);
}

#[test]
fn a_game_rig_whose_feet_hang_from_its_root_is_mapped_and_placed() {
    // Slim with Mixamo-like names, its feet re-parented to the hips as a game rig's IK feet (and
    // carrying no skin), its toes gone: the legs are the shins', the feet join them.
    let slim = character("slim");
    let joints = slim.skeleton.joints();
    let gone = ["toe_l", "toe_r"];
    let kept: Vec<usize> = (0..joints.len())
        .filter(|&j| !gone.contains(&joints[j].name.as_str()))
        .collect();
    let index_of = |old: usize| kept.iter().position(|&k| k == old).unwrap();
    let hips = slim.skeleton.find("hips").unwrap();
    let names = convention("vrm");
    let reduced: Vec<makehuman::Joint> = kept
        .iter()
        .map(|&j| {
            let name = &joints[j].name;
            let parent = if name.starts_with("foot_") {
                Some(index_of(hips))
            } else {
                joints[j].parent.map(index_of)
            };
            makehuman::Joint {
                name: names[name.as_str()].clone(),
                parent,
                rest_position: joints[j].rest_position,
            }
        })
        .collect();
    let mut mesh = slim.mesh.clone();
    for set in &mut mesh.joints {
        for j in set.iter_mut() {
            let name = joints[*j as usize].name.as_str();
            // The feet's and toes' vertices go to the shins.
            let owner = match name {
                "foot_l" | "toe_l" => "shin_l",
                "foot_r" | "toe_r" => "shin_r",
                other => other,
            };
            *j = index_of(slim.skeleton.find(owner).unwrap()) as u16;
        }
    }
    let rig = makehuman::Character {
        name: "ik-feet".into(),
        skeleton: makehuman::Skeleton::new(reduced).unwrap(),
        mesh,
    };
    let found = guess(&RigTree::of_character(&rig)).unwrap();
    assert_eq!(found.joints["foot_l"], names["foot_l"]);
    assert_eq!(found.joints["shin_r"], names["shin_r"]);
    assert_eq!(found.joints["hips"], names["hips"]);
    let map = JointMap::from_guess("ik-feet", &found, 1.0);
    let back = canonicalize_character(&rig, Some(&map)).unwrap();
    let at = |c: &makehuman::Character, n: &str| {
        c.skeleton.joints()[c.skeleton.find(n).unwrap()].rest_position
    };
    for side in ["l", "r"] {
        let foot = format!("foot_{side}");
        assert_eq!(at(&back, &foot), at(&slim, &foot));
        // The toe, with no skin to place it from, ahead of the foot at the floor.
        let toe = at(&back, &format!("toe_{side}"));
        assert!(
            toe.z > at(&back, &foot).z && toe.y <= at(&back, &foot).y,
            "{toe}"
        );
    }
    let proxies = rig_proxy::fit_proxies(&back);
    assert!(proxies.joints.iter().all(|p| p.radius_m.is_finite()));
}

#[test]
fn a_control_rigs_joints_named_like_the_bodys_give_way_to_those_that_move_the_skin() {
    // Slim with Unreal names and, as Blender rigs exported with their controls have, IK feet
    // named as feet ("Foot_IK_Left") nearer the root than the body's own feet and moving no
    // vertex: the guess takes the feet that move the skin, by name.
    let slim = character("slim");
    let names = convention("unreal");
    let mut joints: Vec<makehuman::Joint> = slim
        .skeleton
        .joints()
        .iter()
        .map(|j| makehuman::Joint {
            name: names[j.name.as_str()].clone(),
            ..j.clone()
        })
        .collect();
    let hips = slim.skeleton.find("hips").unwrap();
    for (side, foot) in [("Left", "foot_l"), ("Right", "foot_r")] {
        let at = slim.skeleton.joints()[slim.skeleton.find(foot).unwrap()].rest_position;
        joints.push(makehuman::Joint {
            name: format!("Ctrl_Foot_IK_{side}"),
            parent: Some(hips),
            rest_position: at,
        });
        joints.push(makehuman::Joint {
            name: format!("Foot_IK_{side}"),
            parent: Some(joints.len() - 1),
            rest_position: at + Vec3::new(0.0, 0.0, 0.05),
        });
    }
    let rig = makehuman::Character {
        name: "with-controls".into(),
        skeleton: makehuman::Skeleton::new(joints).unwrap(),
        mesh: slim.mesh.clone(),
    };
    let found = guess(&RigTree::of_character(&rig)).unwrap();
    assert_eq!(found.found_by, "names");
    for canonical in ["foot_l", "foot_r", "shin_l", "thigh_r", "hips"] {
        assert_eq!(found.joints[canonical], names[canonical], "{canonical}");
    }
}

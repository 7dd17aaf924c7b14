//! The canonical roll (retargeting protocol v2): the same world pose gives the same canonical
//! angles whatever the source rig's bone frames, a canonical take read back as a source gives
//! itself, and the canonical rest pose gives zero rotations. Each check also runs under the v1 roll
//! where it fails there, so that it can fail.

use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3, Quat};
use motion_data::*;

fn take(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../fixtures/mocap/cmu/{name}.bvh.gz"))
}

mod common;
use common::character;

/// Angle between two rotations, degrees (from the sine of the half angle, which keeps its
/// precision near zero, where the cosine's is lost).
fn angle_deg(a: Quat, b: Quat) -> f32 {
    let d = (a.inverse() * b).normalize();
    (2.0 * d.xyz().length().min(1.0).asin()).to_degrees()
}

/// The largest angle between the local rotations of two clips, per canonical joint.
fn worst_per_joint(a: &Clip, b: &Clip) -> Vec<f32> {
    let n = a.rotations[0].len();
    (0..n)
        .map(|j| {
            a.rotations
                .iter()
                .zip(&b.rotations)
                .map(|(fa, fb)| angle_deg(fa[j], fb[j]))
                .fold(0.0, f32::max)
        })
        .collect()
}

/// A short stretch of a real take (every frame would only slow the test).
fn short(mut bvh: Bvh, frames: usize) -> Bvh {
    bvh.frames.truncate(frames);
    bvh
}

/// The same motion on a rig whose every joint's frame is turned by `frames[j]`: offsets and end
/// sites re-expressed in the turned frames, local rotations `C_parent^-1 * L * C_j`, every joint
/// written with `Z Y X` rotation channels (the root with its translation first). World positions
/// are the same in every frame; only the rig's bone frames differ.
fn rerigged(bvh: &Bvh, frames: &[DQuat]) -> Bvh {
    let turn_of_parent = |j: usize| {
        bvh.joints[j]
            .parent
            .map(|p| frames[p])
            .unwrap_or(DQuat::IDENTITY)
    };
    let joints = bvh
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let mut channels = vec![Channel::Zrotation, Channel::Yrotation, Channel::Xrotation];
            if joint.parent.is_none() {
                channels.splice(
                    0..0,
                    [Channel::Xposition, Channel::Yposition, Channel::Zposition],
                );
            }
            BvhJoint {
                name: joint.name.clone(),
                parent: joint.parent,
                offset: if joint.parent.is_none() {
                    DVec3::ZERO
                } else {
                    turn_of_parent(j).inverse() * joint.offset
                },
                channels,
                end_site: joint.end_site.map(|e| frames[j].inverse() * e),
            }
        })
        .collect();
    let motion = bvh
        .frames
        .iter()
        .map(|frame| {
            let locals = bvh.local_transforms(frame);
            let mut values = Vec::new();
            for (j, (rotation, translation)) in locals.iter().enumerate() {
                if bvh.joints[j].parent.is_none() {
                    values.extend(translation.to_array());
                }
                let turned = turn_of_parent(j).inverse() * *rotation * frames[j];
                let (z, y, x) = turned.to_euler(glam::EulerRot::ZYX);
                values.extend([z.to_degrees(), y.to_degrees(), x.to_degrees()]);
            }
            values
        })
        .collect();
    Bvh {
        joints,
        frame_time: bvh.frame_time,
        frames: motion,
    }
}

/// Source joints that the CMU mapping sends to a canonical leaf (head, hands, toes): their own
/// frame is the only thing that orients the leaf, so the rolled rig leaves it alone.
fn leaf_sources(bvh: &Bvh) -> Vec<usize> {
    let map = JointMap::cmu();
    ["head", "hand_l", "hand_r", "toe_l", "toe_r"]
        .iter()
        .map(|c| bvh.find(&map.joints[*c]).unwrap())
        .collect()
}

/// Deterministic angles in (-pi, pi) for the test's turns.
fn angle(seed: usize) -> f64 {
    let mut state = seed as u64 ^ 0x5eed;
    let x = contract::splitmix64(&mut state);
    (x as f64 / u64::MAX as f64 * 2.0 - 1.0) * std::f64::consts::PI * 0.95
}

/// Rolls about each bone: a joint with exactly one child joint (and no end site) turns about the
/// offset of that child, so the rest pose keeps its shape; other joints and the leaves' sources
/// keep their frames.
fn bone_rolls(bvh: &Bvh) -> Vec<DQuat> {
    let leaves = leaf_sources(bvh);
    (0..bvh.joints.len())
        .map(|j| {
            let children: Vec<usize> = (0..bvh.joints.len())
                .filter(|&c| bvh.joints[c].parent == Some(j))
                .collect();
            match children.as_slice() {
                [child]
                    if bvh.joints[j].end_site.is_none()
                        && !leaves.contains(&j)
                        && bvh.joints[*child].offset.length() > 1e-6 =>
                {
                    DQuat::from_axis_angle(bvh.joints[*child].offset.normalize(), angle(j))
                }
                _ => DQuat::IDENTITY,
            }
        })
        .collect()
}

const NON_LEAVES: [&str; 17] = [
    "hips",
    "spine",
    "spine1",
    "chest",
    "neck",
    "clavicle_l",
    "upperarm_l",
    "forearm_l",
    "clavicle_r",
    "upperarm_r",
    "forearm_r",
    "thigh_l",
    "shin_l",
    "foot_l",
    "thigh_r",
    "shin_r",
    "foot_r",
];

#[test]
fn rolled_bone_frames_give_the_same_canonical_angles() {
    let path = take("002_01");
    let bvh = short(Bvh::read(&path).unwrap(), 120);
    let rolled = rerigged(&bvh, &bone_rolls(&bvh));
    // The re-rigged file describes the same world motion.
    for frame in [0, 60, 119] {
        let (a, b) = (
            bvh.pose(&bvh.frames[frame]),
            rolled.pose(&rolled.frames[frame]),
        );
        for (pa, pb) in a.positions.iter().zip(&b.positions) {
            assert!((*pa - *pb).length() < 1e-6, "{pa} vs {pb}");
        }
    }
    let skeleton = character("heavy").skeleton;
    let map = JointMap::cmu();
    let canonical = |b: &Bvh| retarget_as(b, &path, &map, &skeleton, Roll::Canonical).unwrap();
    let worst = worst_per_joint(&canonical(&bvh), &canonical(&rolled));
    for (j, w) in worst.iter().enumerate() {
        assert!(
            *w < 0.05,
            "joint {}: {w} deg apart under the canonical roll",
            skeleton.joints()[j].name
        );
    }
    // Under v1 the rig's bone frames leak into the angles.
    let source = |b: &Bvh| retarget_as(b, &path, &map, &skeleton, Roll::Source).unwrap();
    let worst_v1 = worst_per_joint(&source(&bvh), &source(&rolled));
    assert!(
        worst_v1.iter().cloned().fold(0.0, f32::max) > 10.0,
        "the rolled rig should change v1's angles: {worst_v1:?}"
    );
}

#[test]
fn any_turn_of_the_inner_frames_leaves_every_joint_with_a_child_unchanged() {
    // Arbitrary turns of every source frame but the leaves' sources: the rest pose changes shape,
    // the motion's world positions do not, and every canonical joint with a child is placed from
    // those positions alone.
    let path = take("005_02");
    let bvh = short(Bvh::read(&path).unwrap(), 90);
    let leaves = leaf_sources(&bvh);
    let turns: Vec<DQuat> = (0..bvh.joints.len())
        .map(|j| {
            if leaves.contains(&j) {
                DQuat::IDENTITY
            } else {
                DQuat::from_euler(
                    glam::EulerRot::YXZ,
                    angle(3 * j),
                    angle(3 * j + 1) * 0.5,
                    angle(3 * j + 2),
                )
            }
        })
        .collect();
    let turned = rerigged(&bvh, &turns);
    let skeleton = character("slim").skeleton;
    let map = JointMap::cmu();
    let a = retarget_as(&bvh, &path, &map, &skeleton, Roll::Canonical).unwrap();
    let b = retarget_as(&turned, &path, &map, &skeleton, Roll::Canonical).unwrap();
    let worst = worst_per_joint(&a, &b);
    for name in NON_LEAVES {
        let j = skeleton.find(name).unwrap();
        assert!(worst[j] < 0.05, "{name}: {} deg apart", worst[j]);
    }
    for (pa, pb) in a.root_positions.iter().zip(&b.root_positions) {
        assert!((*pa - *pb).length() < 1e-4);
    }
}

#[test]
fn a_canonical_take_read_back_as_a_source_gives_the_same_angles() {
    let path = take("006_14");
    let bvh = short(Bvh::read(&path).unwrap(), 150);
    let heavy = character("heavy");
    let clip = retarget_as(
        &bvh,
        &path,
        &JointMap::cmu(),
        &heavy.skeleton,
        Roll::Canonical,
    )
    .unwrap();
    let ends: Vec<glam::Vec3> = rig_proxy::fit_proxies(&heavy)
        .joints
        .iter()
        .map(|p| glam::Vec3::from(p.end))
        .collect();
    let written = Bvh::parse(
        &Bvh::from_clip(&heavy.skeleton, &clip, &ends).to_text(),
        Path::new("canonical.bvh"),
    )
    .unwrap();
    let again = retarget_as(
        &written,
        Path::new("canonical.bvh"),
        &JointMap::canonical(),
        &heavy.skeleton,
        Roll::Canonical,
    )
    .unwrap();
    // The chest is oriented by its bone and the line between the upper arms, which the clavicles'
    // own turns move a little on the canonical skeleton: the round trip keeps it to a fraction of
    // a degree (the clavicles and arms below it follow), every other joint to rounding.
    let worst = worst_per_joint(&clip, &again);
    for (j, w) in worst.iter().enumerate() {
        assert!(
            *w < 0.5,
            "joint {}: {w} deg apart after the round trip",
            heavy.skeleton.joints()[j].name
        );
    }
}

#[test]
fn the_canonical_rest_pose_retargets_to_zero_rotations() {
    let slim = character("slim");
    let rest = Clip {
        fps: 30.0,
        rotations: vec![vec![Quat::IDENTITY; slim.skeleton.len()]; 3],
        root_positions: vec![slim.skeleton.joints()[0].rest_position; 3],
    };
    let ends: Vec<glam::Vec3> = rig_proxy::fit_proxies(&slim)
        .joints
        .iter()
        .map(|p| glam::Vec3::from(p.end))
        .collect();
    let bvh = Bvh::from_clip(&slim.skeleton, &rest, &ends);
    // Onto another body (whose rest bones point a little otherwise): v1 and v2 agree at rest.
    let heavy = character("heavy");
    let on_heavy = |roll| {
        retarget_as(
            &bvh,
            Path::new("rest.bvh"),
            &JointMap::canonical(),
            &heavy.skeleton,
            roll,
        )
        .unwrap()
    };
    let worst = worst_per_joint(&on_heavy(Roll::Source), &on_heavy(Roll::Canonical));
    for (j, w) in worst.iter().enumerate() {
        assert!(
            *w < 0.01,
            "joint {}: v1 and v2 differ by {w} deg at rest",
            heavy.skeleton.joints()[j].name
        );
    }
    // Onto itself: exactly zero.
    let clip = retarget_as(
        &bvh,
        Path::new("rest.bvh"),
        &JointMap::canonical(),
        &slim.skeleton,
        Roll::Canonical,
    )
    .unwrap();
    for frame in &clip.rotations {
        for q in frame {
            assert!(angle_deg(*q, Quat::IDENTITY) < 0.01);
        }
    }
}

#[test]
fn protocol_v2_takes_every_second_frame_of_a_nearly_60_fps_take() {
    // The CMU files' frame time 0.016667 s is 59.9988 fps: v1 interpolates between frames,
    // further from them the longer the take; v2 takes every second frame as it is.
    let path = take("002_01");
    let bvh = Bvh::read(&path).unwrap();
    assert!((bvh.fps() - 60.0).abs() > 1e-6 && (bvh.fps() - 60.0).abs() < 0.01);
    let clip = retarget_as(
        &bvh,
        &path,
        &JointMap::cmu(),
        &character("slim").skeleton,
        Roll::Canonical,
    )
    .unwrap();
    let v2 = DataProtocol::V2.resample(&clip, 30.0);
    assert_eq!(v2.n_frames(), clip.n_frames().div_ceil(2));
    for (k, frame) in v2.rotations.iter().enumerate() {
        assert_eq!(frame, &clip.rotations[2 * k]);
    }
    let v1 = DataProtocol::V1.resample(&clip, 30.0);
    let last = v1.n_frames().min(v2.n_frames()) - 1;
    let drift = worst_per_joint(
        &Clip {
            fps: 30.0,
            rotations: v1.rotations[last - 5..=last].to_vec(),
            root_positions: v1.root_positions[last - 5..=last].to_vec(),
        },
        &Clip {
            fps: 30.0,
            rotations: v2.rotations[last - 5..=last].to_vec(),
            root_positions: v2.root_positions[last - 5..=last].to_vec(),
        },
    );
    assert!(
        drift.iter().cloned().fold(0.0, f32::max) > 0.0,
        "v1 should interpolate"
    );
    // A rate that is no multiple is resampled under either protocol.
    let odd = Clip {
        fps: 47.0,
        ..clip.clone()
    };
    assert_eq!(
        DataProtocol::V2.resample(&odd, 30.0).n_frames(),
        DataProtocol::V1.resample(&odd, 30.0).n_frames()
    );
}

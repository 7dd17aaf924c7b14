//! The prediction written back onto the clip's own skeleton (`predict --bvh`): given the clip's
//! own window as the "prediction", the written BVH must retarget forward to that window again and
//! put the source's mapped joints back where the take had them, under both data protocols and
//! for sources of either position-channel convention.

use std::path::{Path, PathBuf};

use glam::Quat;
use motion_data::{Clip, DataProtocol};
use pipeline::onclip::{bounding_frames, bvh_on_clip_skeleton};
use pipeline::predict::{load_body, load_clip_source};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn angle_deg(a: Quat, b: Quat) -> f64 {
    let d = (a.as_dquat().inverse() * b.as_dquat()).normalize();
    2.0 * d.w.abs().min(1.0).acos().to_degrees()
}

/// Writes the window of `clip_path` at `start` back onto the clip's skeleton with the window
/// itself as the prediction; returns the worst joint angle (degrees) between the window and the
/// result retargeted forward again, the worst root distance (m), and the worst distance of a
/// mapped source joint from where the take had it (source units over its leg length).
/// With `bend`, the "prediction" is the window with the left forearm bent by up to 25 degrees and
/// the root moved by up to 12 cm over the gap, so that the result differs from the take.
fn round_trip(
    clip_path: &Path,
    start: usize,
    protocol: DataProtocol,
    bend: bool,
) -> (f64, f32, f64) {
    let body = load_body(&root().join("fixtures/characters/heavy.glb"), None, None).unwrap();
    let (clip, _, source) = load_clip_source(clip_path, None, &body, protocol, None).unwrap();
    let window = Clip {
        fps: clip.fps,
        rotations: clip.rotations[start..start + 40].to_vec(),
        root_positions: clip.root_positions[start..start + 40].to_vec(),
    };
    let mut window = window;
    if bend {
        let forearm = body.character.skeleton.find("forearm_l").unwrap();
        for f in 10..30 {
            let bump = (std::f32::consts::PI * (f as f32 - 9.0) / 21.0).sin();
            let turn = Quat::from_rotation_z(bump * 25f32.to_radians());
            window.rotations[f][forearm] = (window.rotations[f][forearm] * turn).normalize();
            window.root_positions[f].x += 0.12 * bump;
        }
    }
    let written = bvh_on_clip_skeleton(&source, &body, &window, start).unwrap();
    assert_eq!(written.joints, source.bvh.joints);
    assert_eq!(written.frames.len(), source.bvh.frames.len());
    let (before, after) = bounding_frames(&source.bvh, start);
    for f in (0..=before).chain(after..written.frames.len()) {
        assert_eq!(
            written.frames[f], source.bvh.frames[f],
            "frame {f} is outside the gap"
        );
    }
    // Read again as predict reads a clip: retargeted, stood on the character's floor.
    let mut again = motion_data::retarget_as(
        &written,
        clip_path,
        &source.map,
        &body.character.skeleton,
        protocol.roll(),
    )
    .unwrap();
    motion_data::stand_on_rest_floor(&mut again, &body.character.skeleton);
    let again = protocol.resample(&again, 30.0);
    // Joint angles (protocol 1 keeps every turn; protocol 2 places each joint with a child
    // from positions alone, so a turn of a bone about itself is not its to keep) and joint
    // positions, which both keep.
    let skeleton = &body.character.skeleton;
    let positions = |clip: &Clip, f: usize| -> Vec<glam::Vec3> {
        let mut world: Vec<Quat> = Vec::new();
        let mut at: Vec<glam::Vec3> = Vec::new();
        for (j, joint) in skeleton.joints().iter().enumerate() {
            let (w, p) = match joint.parent {
                Some(p) => (
                    world[p] * clip.rotations[f][j],
                    at[p] + world[p] * (joint.rest_position - skeleton.joints()[p].rest_position),
                ),
                None => (clip.rotations[f][j], clip.root_positions[f]),
            };
            world.push(w);
            at.push(p);
        }
        at
    };
    let (mut angle, mut root) = (0.0f64, 0.0f32);
    for f in 10..30 {
        if protocol == DataProtocol::V1 {
            for j in 0..skeleton.len() {
                angle = angle.max(angle_deg(
                    window.rotations[f][j],
                    again.rotations[start + f][j],
                ));
            }
        }
        let (a, b) = (positions(&window, f), positions(&again, start + f));
        for (p, q) in a.iter().zip(&b) {
            root = root.max((*p - *q).length());
        }
    }
    let rig = source
        .map
        .resolve(&body.character.skeleton, &source.bvh, clip_path)
        .unwrap();
    let mapped: Vec<usize> = rig
        .joints
        .iter()
        .filter_map(|s| match s {
            motion_data::SourceJoint::Mapped(i) => Some(*i),
            _ => None,
        })
        .collect();
    let convention = source.map.position_channels;
    let rest = source.bvh.rest_pose(convention);
    let leg = (rest.positions[mapped[0]] - rest.positions[*mapped.last().unwrap()]).length();
    // At the source frames that fall on the window's 30 fps frames (between them the window
    // itself is an interpolation of the take).
    let on_window = |f: usize| {
        let at = f as f64 * 30.0 / source.bvh.fps();
        (at - at.round()).abs() < 0.01
    };
    let compared: Vec<usize> = (before + 1..after).filter(|&f| on_window(f)).collect();
    assert!(
        compared.len() >= 19,
        "compared only {} frames",
        compared.len()
    );
    let mut moved = 0.0f64;
    for f in compared {
        let a = source.bvh.pose_as(&source.bvh.frames[f], convention);
        let b = written.pose_as(&written.frames[f], convention);
        for &s in &mapped {
            moved = moved.max((a.positions[s] - b.positions[s]).length() / leg);
        }
    }
    (angle, root, moved)
}

fn check(take: &Path, start: usize) {
    for protocol in [DataProtocol::V1, DataProtocol::V2] {
        let (angle, root, moved) = round_trip(take, start, protocol, false);
        eprintln!("{protocol:?}: {angle:.4} deg, joints {root:.6} m, joints moved {moved:.5} legs");
        assert!(angle < 0.25, "{protocol:?}: {angle} deg off the window");
        assert!(root < 2e-3, "{protocol:?}: a joint {root} m off");
        assert!(
            moved < 0.005,
            "{protocol:?}: a joint moved {moved} legs from the take"
        );
        let (angle, root, moved) = round_trip(take, start, protocol, true);
        eprintln!("{protocol:?} bent: {angle:.4} deg, joints {root:.6} m, moved {moved:.3} legs");
        assert!(
            angle < 0.25,
            "{protocol:?}: {angle} deg off the bent window"
        );
        assert!(
            root < 2e-3,
            "{protocol:?}: a joint {root} m off the bent window"
        );
        assert!(
            moved > 0.02,
            "{protocol:?}: the bent window did not move the take's joints"
        );
    }
}

#[test]
fn an_embedded_cmu_take_comes_back_onto_its_own_skeleton_under_both_protocols() {
    let take = root().join("fixtures/mocap/cmu/005_02.bvh.gz");
    check(&take, 30);
}

#[test]
#[ignore = "needs the Bandai-Namco sets in ../shared/mocap (every joint has position channels)"]
fn a_bandai_namco_take_comes_back_onto_its_own_skeleton() {
    let dir = root().join("../shared/mocap/bandai1");
    let take = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(".bvh.gz"))
        .min()
        .unwrap();
    check(&take, 20);
}

#[test]
fn a_take_recorded_with_its_hips_at_the_origin_is_placed_on_the_floor() {
    // As pose estimators write takes: the hips at the origin, the feet a leg's length below the
    // floor under either convention of the position channels. With a guessed mapping the take
    // is placed on the character's floor and said so; the motion is the take's.
    let take = root().join("fixtures/mocap/cmu/005_02.bvh.gz");
    let body = load_body(&root().join("fixtures/characters/heavy.glb"), None, None).unwrap();
    let (reference, _, _) = load_clip_source(&take, None, &body, DataProtocol::V2, None).unwrap();
    let mut bvh = motion_data::Bvh::read(&take).unwrap();
    for joint in &mut bvh.joints {
        joint.name = format!("take:{}", joint.name);
    }
    let y = bvh.joints[0]
        .channels
        .iter()
        .position(|c| *c == motion_data::Channel::Yposition)
        .unwrap();
    let hips = bvh.frames[0][y];
    for frame in &mut bvh.frames {
        frame[y] -= hips;
    }
    bvh.joints[0].offset = glam::DVec3::ZERO;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("origin.bvh");
    bvh.write(&path).unwrap();
    let (clip, guessed, _) = load_clip_source(&path, None, &body, DataProtocol::V2, None).unwrap();
    let line = guessed.expect("a guessed mapping").1;
    assert!(line.contains("never stands on a floor"), "{line}");
    assert_eq!(clip.n_frames(), reference.n_frames());
    let rise = clip.root_positions[0].y - reference.root_positions[0].y;
    for f in 0..clip.n_frames() {
        for (a, b) in clip.rotations[f].iter().zip(&reference.rotations[f]) {
            assert!(
                angle_deg(*a, *b) < 0.05,
                "frame {f}: {} deg",
                angle_deg(*a, *b)
            );
        }
        let apart = clip.root_positions[f] - reference.root_positions[f];
        assert!(
            apart.x.abs() < 1e-3 && apart.z.abs() < 1e-3 && (apart.y - rise).abs() < 1e-3,
            "frame {f}: root {apart}"
        );
    }
    // The take on the character's floor, as the original is: the same height.
    assert!(rise.abs() < 0.02, "placed {rise} m from the original");
}

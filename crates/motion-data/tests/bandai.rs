//! The Bandai-Namco research sets (`../shared/mocap/bandai1`, `bandai2`, or `$MOCAP_ROOT/...`):
//! both position-channel conventions, the mapping with a canonical joint the source lacks, the
//! plausibility checks and a small multi-source build.

use std::path::{Path, PathBuf};

use glam::Vec3;
use motion_data::*;

fn mocap_root() -> PathBuf {
    let dir = std::env::var_os("MOCAP_ROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/mocap"));
    assert!(
        dir.join("bandai1").is_dir(),
        "motion capture not found at {}: these tests need ../shared/mocap/bandai1 beside the project \
         (or MOCAP_ROOT pointing at the folder that holds bandai1/)",
        dir.display()
    );
    dir
}

fn take(folder: &str, id: &str) -> PathBuf {
    mocap_root().join(folder).join(format!("{id}.bvh.gz"))
}

fn bandai() -> JointMap {
    JointMap::parse(BANDAI_MAPPING, Path::new("bandai.toml")).unwrap()
}

mod common;
use common::character;

fn height_of(bvh: &Bvh, pose: &Pose, joint: &str) -> f64 {
    pose.positions[bvh.find(joint).unwrap()].y / 100.0
}

#[test]
#[ignore = "needs ../shared/mocap (the Bandai-Namco sets are CC BY-NC and never committed); .ci/run runs it with --include-ignored"]
fn absolute_position_channels_give_the_documented_heights() {
    let bvh = Bvh::read(&take("bandai1", "dataset-1_walk_normal_001")).unwrap();
    let pose = bvh.pose_as(&bvh.frames[0], PositionChannels::Absolute);
    // The folder README: hips about 0.90 m, head about 1.38 m, right toes about 4 cm.
    assert!((height_of(&bvh, &pose, "Hips") - 0.90).abs() < 0.03);
    assert!((height_of(&bvh, &pose, "Head") - 1.38).abs() < 0.03);
    assert!(height_of(&bvh, &pose, "Toes_R").abs() < 0.08);
    // Adding the channels to the offsets doubles the bones: the hips float near 1.8 m.
    let doubled = bvh.pose_as(&bvh.frames[0], PositionChannels::Offset);
    assert!(height_of(&bvh, &doubled, "Hips") > 1.5);
}

#[test]
#[ignore = "needs ../shared/mocap (the Bandai-Namco sets are CC BY-NC and never committed); .ci/run runs it with --include-ignored"]
fn the_wrong_convention_is_refused_with_the_file_named() {
    let path = take("bandai1", "dataset-1_walk_normal_001");
    let bvh = Bvh::read(&path).unwrap();
    let wrong = JointMap {
        position_channels: PositionChannels::Offset,
        ..bandai()
    };
    let err = retarget(&bvh, &path, &wrong, &character("average").skeleton)
        .unwrap_err()
        .to_string();
    assert!(err.contains("dataset-1_walk_normal_001"), "{err}");
    assert!(err.contains("implausible"), "{err}");
    // The CMU files under "absolute" sink a leg's length below the floor.
    let cmu = mocap_root().join("cmu/005_01.bvh.gz");
    let cmu_bvh = Bvh::read(&cmu).unwrap();
    let cmu_absolute = JointMap {
        position_channels: PositionChannels::Absolute,
        ..JointMap::cmu()
    };
    let err = retarget(
        &cmu_bvh,
        &cmu,
        &cmu_absolute,
        &character("average").skeleton,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("floor"), "{err}");
    // And the right convention is accepted for both.
    retarget(&bvh, &path, &bandai(), &character("average").skeleton).unwrap();
    retarget(
        &cmu_bvh,
        &cmu,
        &JointMap::cmu(),
        &character("average").skeleton,
    )
    .unwrap();
}

#[test]
#[ignore = "needs ../shared/mocap (the Bandai-Namco sets are CC BY-NC and never committed); .ci/run runs it with --include-ignored"]
fn the_missing_spine_joint_lies_on_the_source_spine_and_bone_directions_match() {
    let path = take("bandai1", "dataset-1_dance-short_normal_001");
    let bvh = Bvh::read(&path).unwrap();
    let skeleton = character("heavy").skeleton;
    let map = bandai();
    let rig = map.resolve(&skeleton, &bvh, &path).unwrap();
    let spine1 = skeleton.find("spine1").unwrap();
    match rig.joints[spine1] {
        SourceJoint::Between { above, below, t } => {
            assert_eq!(skeleton.joints()[above].name, "spine");
            assert_eq!(skeleton.joints()[below].name, "chest");
            assert!(t > 0.0 && t < 1.0, "{t}");
        }
        other => panic!("spine1 should be placed between spine and chest, is {other:?}"),
    }
    let clip = retarget(&bvh, &path, &map, &skeleton).unwrap();
    let primary = primary_children(&skeleton);
    let mut worst = 0.0f32;
    for frame in (0..bvh.frames.len()).step_by(7) {
        let source = source_positions(&bvh, &bvh.frames[frame], &rig);
        let (_, target) = forward_kinematics(
            &skeleton,
            &clip.rotations[frame],
            clip.root_positions[frame],
        );
        for (j, child) in primary.iter().enumerate() {
            if let Some(c) = *child {
                let a = (source[c] - source[j]).normalize();
                let b = (target[c] - target[j]).normalize();
                worst = worst.max(a.dot(b).clamp(-1.0, 1.0).acos().to_degrees());
            }
        }
    }
    assert!(worst < 0.5, "worst bone-direction error {worst} deg");
}

#[test]
#[ignore = "needs ../shared/mocap (the Bandai-Namco sets are CC BY-NC and never committed); .ci/run runs it with --include-ignored"]
fn left_is_left_the_raised_hand_is_the_characters_left() {
    let path = take("bandai2", "dataset-2_raise-up-left-hand_normal_001");
    let bvh = Bvh::read(&path).unwrap();
    let skeleton = character("average").skeleton;
    let clip = retarget(&bvh, &path, &bandai(), &skeleton).unwrap();
    let (hand_l, hand_r) = (
        skeleton.find("hand_l").unwrap(),
        skeleton.find("hand_r").unwrap(),
    );
    let (thigh_l, thigh_r, toe_l, foot_l) = (
        skeleton.find("thigh_l").unwrap(),
        skeleton.find("thigh_r").unwrap(),
        skeleton.find("toe_l").unwrap(),
        skeleton.find("foot_l").unwrap(),
    );
    let mut highest_gap = f32::MIN;
    for frame in 0..clip.n_frames() {
        let (_, p) = forward_kinematics(
            &skeleton,
            &clip.rotations[frame],
            clip.root_positions[frame],
        );
        highest_gap = highest_gap.max(p[hand_l].y - p[hand_r].y);
        if frame == 0 {
            // The character's left (+X in its rest pose) is up x forward (the foot's toe direction).
            let forward = (p[toe_l] - p[foot_l]) * Vec3::new(1.0, 0.0, 1.0);
            let left = Vec3::Y.cross(forward.normalize());
            assert!((p[thigh_l] - p[thigh_r]).dot(left) > 0.0);
        }
    }
    assert!(
        highest_gap > 0.4,
        "left hand above the right by {highest_gap} m at most"
    );
}

#[test]
#[ignore = "needs ../shared/mocap (the Bandai-Namco sets are CC BY-NC and never committed); .ci/run runs it with --include-ignored"]
fn a_small_spec_build_splits_by_take_within_each_source_and_cuts_windows_on_reading() {
    let root = mocap_root();
    let characters = vec![character("slim"), character("heavy")];
    let mut sources = Vec::new();
    for (name, folder, map) in [
        ("cmu", "cmu", JointMap::cmu()),
        ("bandai1", "bandai1", bandai()),
    ] {
        let mut takes = list_takes(&root.join(folder)).unwrap();
        takes.truncate(5);
        sources.push(SourceTakes {
            name: name.into(),
            takes,
            map,
        });
    }
    // A truncated gzip among the takes is skipped with its reason, the rest built.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("broken.bvh.gz");
    let bytes = std::fs::read(&sources[1].takes[0].path).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    sources[1].takes.push(TakeSource {
        path: bad.clone(),
        id: "broken".into(),
        description: String::new(),
        content: String::new(),
        style: String::new(),
    });
    let config = BuildConfig {
        layout: Layout::Sequences,
        ..BuildConfig::default()
    };
    let built = build_sources(&sources, &characters, &config, BadTakes::Skip, &|| {}).unwrap();
    assert_eq!(built.report.skipped.len(), 1);
    assert_eq!(built.report.skipped[0].path, bad);
    assert!(built.report.skipped[0].reason.contains("broken.bvh.gz"));
    let morph = &built.morph;
    assert_eq!(morph.manifest.takes.len(), 10);
    for source in ["cmu", "bandai1"] {
        let takes: Vec<&TakeInfo> = morph
            .manifest
            .takes
            .iter()
            .filter(|t| t.source == source)
            .collect();
        assert_eq!(takes.len(), 5);
        assert_eq!(takes.iter().filter(|t| t.split == Split::Test).count(), 1);
    }
    let bandai_take = morph
        .manifest
        .takes
        .iter()
        .find(|t| t.source == "bandai1")
        .unwrap();
    assert!(!bandai_take.content.is_empty() && !bandai_take.style.is_empty());
    // Written and read back; every window cut from the sequences equals the windows layout's.
    morph.write(dir.path()).unwrap();
    let read = Dataset::read(dir.path()).unwrap();
    assert_eq!(read.manifest.layout, Layout::Sequences);
    let windowed = build_sources(
        &sources,
        &characters,
        &BuildConfig::default(),
        BadTakes::Skip,
        &|| {},
    )
    .unwrap()
    .morph;
    assert_eq!(windowed.n_windows(), read.n_windows());
    for w in 0..read.n_windows() {
        let (euler, root) = read.wrapped_window(w);
        assert_eq!(euler, windowed.window_euler(w), "window {w}");
        assert_eq!(root, windowed.window_root(w), "window {w}");
    }
    let materialised = read.materialise(&[3, 1]);
    assert_eq!(materialised.window_euler(0), windowed.window_euler(3));
    assert_eq!(materialised.window_euler(1), windowed.window_euler(1));
}

#[test]
#[ignore = "needs ../shared/mocap (the Bandai-Namco sets are CC BY-NC and never committed); .ci/run runs it with --include-ignored"]
fn a_bandai_take_round_trips_through_bvh_export() {
    // The source file itself: written and read back, the same pose under its convention.
    let path = take("bandai1", "dataset-1_walk_normal_001");
    let bvh = Bvh::read(&path).unwrap();
    let again = Bvh::parse(&bvh.to_text(), Path::new("again.bvh")).unwrap();
    assert_eq!(again.joints.len(), bvh.joints.len());
    assert_eq!(again.frames.len(), bvh.frames.len());
    for frame in [0, bvh.frames.len() / 2, bvh.frames.len() - 1] {
        let (a, b) = (
            bvh.pose_as(&bvh.frames[frame], PositionChannels::Absolute),
            again.pose_as(&again.frames[frame], PositionChannels::Absolute),
        );
        for (p, q) in a.positions.iter().zip(&b.positions) {
            assert!((*p - *q).length() < 1e-4, "frame {frame}: {p} against {q}");
        }
    }
    // Retargeted to a body and exported on its canonical skeleton: the same rotations back.
    let heavy = character("heavy");
    let mut clip = retarget(&bvh, &path, &bandai(), &heavy.skeleton).unwrap();
    clip.rotations.truncate(40);
    clip.root_positions.truncate(40);
    let ends: Vec<Vec3> = rig_proxy::fit_proxies(&heavy)
        .joints
        .iter()
        .map(|p| Vec3::from(p.end))
        .collect();
    let exported = Bvh::from_clip(&heavy.skeleton, &clip, &ends);
    let back = Bvh::parse(&exported.to_text(), Path::new("clip.bvh"))
        .unwrap()
        .to_canonical_clip(&heavy.skeleton.names())
        .unwrap();
    for f in 0..40 {
        for j in 0..heavy.skeleton.len() {
            let q = (clip.rotations[f][j].inverse() * back.rotations[f][j]).normalize();
            // From the vector part, precise for small angles where acos(w) in f32 is not.
            let d = (2.0 * q.xyz().length().atan2(q.w.abs())).to_degrees();
            assert!(d < 1e-3, "frame {f} joint {j}: {d} degrees");
        }
        assert!((clip.root_positions[f] - back.root_positions[f]).length() < 1e-5);
    }
}

#![allow(clippy::needless_range_loop)]
//! BVH import and export, retargeting, adaptation, the split and the dataset build, on the real
//! CMU takes (`../shared/mocap/cmu`, or `$MOCAP_DIR`) and the committed characters.

use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};
use motion_data::*;

/// `$MOCAP_DIR`, else the project's CMU subset in `../shared/mocap/cmu`, else the 18 takes embedded
/// in `fixtures/mocap/cmu` (every test here runs on either).
fn mocap_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("MOCAP_DIR") {
        return PathBuf::from(dir);
    }
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/mocap/cmu");
    if shared.is_dir() {
        return shared;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mocap/cmu")
}

mod common;
use common::character;

fn angle_deg(a: Quat, b: Quat) -> f32 {
    (a.inverse() * b)
        .normalize()
        .to_axis_angle()
        .1
        .to_degrees()
        .min(360.0 - (a.inverse() * b).normalize().to_axis_angle().1.to_degrees())
}

#[test]
fn every_cmu_take_parses_with_its_frame_count_and_a_plausible_head() {
    let takes = list_takes(&mocap_dir()).unwrap();
    // Every take INDEX.tsv lists (46 in ../shared, 18 embedded), read independently.
    let index = std::fs::read_to_string(mocap_dir().join("INDEX.tsv")).unwrap();
    assert_eq!(
        takes.len(),
        index.lines().skip(1).filter(|l| !l.is_empty()).count()
    );
    assert!(takes.len() >= 18);
    for take in &takes {
        let bvh = Bvh::read(&take.path).unwrap();
        // The header's frame count, read independently of the parser.
        let mut text = String::new();
        std::io::Read::read_to_string(
            &mut flate2::read::GzDecoder::new(std::fs::File::open(&take.path).unwrap()),
            &mut text,
        )
        .unwrap();
        let header: usize = text
            .lines()
            .find_map(|l| l.strip_prefix("Frames:"))
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        assert_eq!(bvh.frames.len(), header, "{}", take.id);
        assert!(
            (bvh.fps() - 60.0).abs() < 0.1,
            "{}: {} fps",
            take.id,
            bvh.fps()
        );
        let pose = bvh.pose(&bvh.frames[0]);
        let (hip, head) = (
            bvh.find("CC_Base_Hip").unwrap(),
            bvh.find("CC_Base_Head").unwrap(),
        );
        let height_cm = pose.positions[head].y - pose.positions[hip].y;
        assert!(
            (40.0..=70.0).contains(&height_cm),
            "{}: head {height_cm:.1} cm above the hips",
            take.id
        );
    }
}

#[test]
fn first_take_round_trips_through_bvh_export() {
    let take = &list_takes(&mocap_dir()).unwrap()[0];
    let bvh = Bvh::read(&take.path).unwrap();
    let reread = Bvh::parse(&bvh.to_text(), Path::new("roundtrip.bvh")).unwrap();
    assert_eq!(reread.joints.len(), bvh.joints.len());
    assert_eq!(reread.frames.len(), bvh.frames.len());
    let mut worst = 0.0f32;
    for (a, b) in bvh.frames.iter().zip(&reread.frames) {
        for ((qa, _), (qb, _)) in bvh
            .local_transforms(a)
            .iter()
            .zip(reread.local_transforms(b).iter())
        {
            worst = worst.max(angle_deg(qa.as_quat(), qb.as_quat()));
        }
    }
    assert!(
        worst < 1e-4,
        "worst joint rotation difference {worst} degrees"
    );
}

/// The first 40 frames of take 005_02 retargeted to heavy at 30 fps, and heavy.
fn heavy_005_02() -> (makehuman::Character, Clip) {
    let heavy = character("heavy");
    let take = list_takes(&mocap_dir())
        .unwrap()
        .into_iter()
        .find(|t| t.id == "005_02")
        .unwrap();
    let bvh = Bvh::read(&take.path).unwrap();
    let mut clip = resample(
        &retarget(&bvh, &take.path, &JointMap::cmu(), &heavy.skeleton).unwrap(),
        30.0,
    );
    clip.rotations.truncate(40);
    clip.root_positions.truncate(40);
    (heavy, clip)
}

#[test]
fn canonical_clip_round_trips_through_bvh_and_gltf() {
    let (heavy, clip) = heavy_005_02();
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
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("clip.glb");
    let instance = makehuman::Instance {
        character: &heavy,
        label: "heavy".into(),
        offset: Vec3::ZERO,
        animation: Some(&clip),
    };
    makehuman::write_scene_glb(&glb, &[instance], "005_02").unwrap();
    let (_, from_gltf) = read_gltf_animation(&glb, None).unwrap();
    assert_eq!(from_gltf.n_frames(), 40);
    assert!((from_gltf.fps - 30.0).abs() < 1e-3);
    for (label, other, tolerance_deg) in [("bvh", &back, 1e-3f32), ("gltf", &from_gltf, 1e-3)] {
        for f in 0..40 {
            for j in 0..heavy.skeleton.len() {
                let d = angle_deg(clip.rotations[f][j], other.rotations[f][j]);
                assert!(
                    d < tolerance_deg,
                    "{label}: frame {f} joint {j}: {d} degrees"
                );
            }
            assert!(
                (clip.root_positions[f] - other.root_positions[f]).length() < 1e-5,
                "{label}: root at frame {f}"
            );
        }
    }
}

fn write_temp(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

const TINY: &str = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n  JOINT Head\n  {\n    OFFSET 0 50 0\n    CHANNELS 3 Zrotation Yrotation Xrotation\n    End Site\n    {\n      OFFSET 0 10 0\n    }\n  }\n}\nMOTION\nFrames: 2\nFrame Time: 0.033333\n";

#[test]
fn malformed_bvh_files_name_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let check = |name: &str, text: &str, line: usize, needle: &str| {
        let path = write_temp(dir.path(), name, text);
        let message = Bvh::read(&path).unwrap_err().to_string();
        assert!(
            message.contains(name)
                && message.contains(&format!(":{line}:"))
                && message.contains(needle),
            "{name}: {message}"
        );
    };
    let good = format!("{TINY}0 90 0 0 0 0 1 2 3\n0 91 0 0 0 0 1 2 3\n");
    assert_eq!(
        Bvh::parse(&good, Path::new("good.bvh"))
            .unwrap()
            .frames
            .len(),
        2
    );
    // A whole frame past the announced count (as assimp's test files have) is left; a line that
    // is no frame is refused, naming it.
    let one_more = format!("{good}0 92 0 0 0 0 1 2 3\n");
    let read = Bvh::parse(&one_more, Path::new("one-more.bvh")).unwrap();
    assert_eq!(
        read.frames,
        Bvh::parse(&good, Path::new("good.bvh")).unwrap().frames
    );
    check(
        "trailing.bvh",
        &format!("{good}0 92 0 0 0 0 1 2 3\n0 93 0\n"),
        22,
        "more data after the 2 frames the header announces, and not a frame of 9 values",
    );
    check(
        "truncated.bvh",
        &format!("{TINY}0 90 0 0 0 0 1 2 3\n"),
        // The frame count's line: it announces more frames than the file holds.
        17,
        "announces 2 frames but only 1 lines follow (the file is truncated)",
    );
    check(
        "channels.bvh",
        &TINY.replace(
            "CHANNELS 3 Zrotation Yrotation Xrotation",
            "CHANNELS 4 Zrotation Yrotation Xrotation",
        ),
        9,
        "CHANNELS says 4",
    );
    check(
        "nan.bvh",
        &format!("{TINY}0 90 0 0 0 0 1 2 3\n0 91 zero 0 0 0 1 2 3\n"),
        20,
        "'zero' is not a finite number",
    );
    check(
        "short.bvh",
        &format!("{TINY}0 90 0 0 0 0 1 2 3\n0 91 0 0 0 0 1 2\n"),
        20,
        "has 8 values, but the hierarchy has 9",
    );
    // A gzip file cut short.
    let bytes = std::fs::read(mocap_dir().join("002_01.bvh.gz")).unwrap();
    let cut = dir.path().join("cut.bvh.gz");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let message = Bvh::read(&cut).unwrap_err().to_string();
    assert!(message.contains("cut.bvh.gz"), "{message}");
}

#[test]
fn mapping_naming_a_missing_joint_names_the_mapping_line_and_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let text = motion_data::CMU_MAPPING.replace("\"CC_Base_L_Hand\"", "\"CC_Base_L_Paw\"");
    let mapping_path = write_temp(dir.path(), "mine.toml", &text);
    let map = JointMap::read(&mapping_path).unwrap();
    let take = mocap_dir().join("005_01.bvh.gz");
    let bvh = Bvh::read(&take).unwrap();
    let message = retarget(&bvh, &take, &map, &character("slim").skeleton)
        .unwrap_err()
        .to_string();
    let line = text
        .lines()
        .position(|l| l.contains("CC_Base_L_Paw"))
        .unwrap()
        + 1;
    assert!(
        message.contains("mine.toml")
            && message.contains(&format!(":{line}:"))
            && message.contains("CC_Base_L_Paw")
            && message.contains("005_01.bvh.gz"),
        "{message}"
    );
}

#[test]
fn retargeting_keeps_bone_directions_and_scales_the_root() {
    let average = character("average");
    let take = mocap_dir().join("005_02.bvh.gz");
    let bvh = Bvh::read(&take).unwrap();
    let map = JointMap::cmu();
    let hulls = BodyHulls::new(&average, &CollisionConfig::default());
    let (plain, _, _, direction_error) =
        process_take(&bvh, &take, &map, &average, &hulls, &BuildConfig::default()).unwrap();
    assert!(
        direction_error < 2.0,
        "mean bone direction error {direction_error} degrees"
    );
    assert_eq!(
        plain.n_frames(),
        (bvh.frames.len() - 1) / 2 + 1,
        "60 fps resampled to 30"
    );
    // Euler angles convert back to the same rotations, and are continuous in time.
    let euler = to_euler_unwrapped(&plain);
    for f in 0..plain.n_frames() {
        for j in 0..average.skeleton.len() {
            assert!(angle_deg(from_euler(euler[f][j]), plain.rotations[f][j]) < 1e-2);
            if f > 0 {
                for c in 0..3 {
                    assert!(
                        (euler[f][j][c] - euler[f - 1][j][c]).abs() <= std::f32::consts::PI,
                        "jump at frame {f}"
                    );
                }
            }
        }
    }
}

#[test]
fn heavier_bodies_need_more_correction_and_none_stays_inside() {
    let takes = list_takes(&mocap_dir()).unwrap();
    let chosen: Vec<&TakeSource> = takes
        .iter()
        .filter(|t| ["002_05", "002_10", "005_02", "005_03"].contains(&t.id.as_str()))
        .collect();
    let config = BuildConfig::default();
    let mut stats = Vec::new();
    for name in ["slim", "heavy", "stout"] {
        let c = character(name);
        let hulls = BodyHulls::new(&c, &config.collision);
        let (mut corrected, mut frames, mut angle, mut worst) = (0.0, 0usize, 0.0, 0.0f32);
        for take in &chosen {
            let bvh = Bvh::read(&take.path).unwrap();
            let (_, _, s, _) =
                process_take(&bvh, &take.path, &JointMap::cmu(), &c, &hulls, &config).unwrap();
            corrected += s.share_corrected * s.frames as f32;
            frames += s.frames;
            angle += s.mean_angle_deg * s.share_corrected * s.frames as f32;
            worst = worst.max(s.max_penetration_after_m);
        }
        stats.push((
            name,
            corrected / frames as f32,
            angle / corrected.max(1.0),
            worst,
        ));
    }
    let (slim, heavy, stout) = (stats[0], stats[1], stats[2]);
    for other in [heavy, stout] {
        assert!(
            other.1 > slim.1 && other.2 > slim.2,
            "{other:?} vs {slim:?}"
        );
    }
    for s in &stats {
        assert!(s.3 <= 0.005, "remaining penetration {:?}", s);
    }
}

#[test]
fn split_is_by_take_and_the_build_is_deterministic() {
    let splits = split_takes(46, 0.2, 7);
    assert_eq!(splits.iter().filter(|s| **s == Split::Test).count(), 9);
    assert_eq!(splits, split_takes(46, 0.2, 7));
    assert_ne!(splits, split_takes(46, 0.2, 8));
    let takes: Vec<TakeSource> = list_takes(&mocap_dir())
        .unwrap()
        .into_iter()
        .filter(|t| ["002_01", "002_05", "005_02", "006_01"].contains(&t.id.as_str()))
        .collect();
    let characters = vec![character("slim"), character("heavy")];
    let config = BuildConfig {
        test_fraction: 0.25,
        ..BuildConfig::default()
    };
    let a = build(&takes, &characters, &JointMap::cmu(), &config, &|| ()).unwrap();
    let b = build(&takes, &characters, &JointMap::cmu(), &config, &|| ()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    a.morph.write(&dir.path().join("a")).unwrap();
    b.morph.write(&dir.path().join("b")).unwrap();
    for file in ["dataset.safetensors", "manifest.json"] {
        assert!(
            std::fs::read(dir.path().join("a").join(file)).unwrap()
                == std::fs::read(dir.path().join("b").join(file)).unwrap(),
            "{file} differs"
        );
    }
    let read = Dataset::read(&dir.path().join("a")).unwrap();
    assert_eq!(read, a.morph);
    // Variants of one build read; a variant beside one of another build (a swap cut short) is
    // refused, naming its sibling.
    let build = dir.path().join("build");
    let id = Dataset::build_id(&[&a.plain, &a.morph]);
    a.plain.write_as_build(&build.join("plain"), &id).unwrap();
    a.morph.write_as_build(&build.join("morph"), &id).unwrap();
    assert!(Dataset::read(&build.join("morph")).is_ok());
    a.plain
        .write_as_build(&build.join("plain"), "0123456789abcdef")
        .unwrap();
    let err = Dataset::read(&build.join("morph")).unwrap_err().to_string();
    assert!(
        err.contains("comes from another build") && err.contains("plain"),
        "{err}"
    );
    for dataset in [&a.plain, &a.morph] {
        // Every window of a take is on its take's side, for every character, and test windows
        // of one take and character never overlap.
        for w in 0..dataset.n_windows() {
            assert_eq!(
                dataset.split_of(w),
                dataset.manifest.takes[dataset.take[w] as usize].split
            );
            if dataset.split_of(w) == Split::Test {
                for v in 0..w {
                    if dataset.take[v] == dataset.take[w]
                        && dataset.character[v] == dataset.character[w]
                    {
                        assert!((dataset.start[w] as i64 - dataset.start[v] as i64).abs() >= 40);
                    }
                }
            }
        }
        let test_takes: Vec<u32> = (0..dataset.n_windows())
            .filter(|&w| dataset.split_of(w) == Split::Test)
            .map(|w| dataset.take[w])
            .collect();
        assert!(!test_takes.is_empty());
        assert!((0..dataset.n_windows())
            .all(|w| dataset.split_of(w) == Split::Test || !test_takes.contains(&dataset.take[w])));
        assert_eq!(dataset.euler.len(), dataset.n_windows() * 40 * 22 * 3);
    }
}

#[test]
fn characters_with_other_joint_names_are_canonicalised_through_a_mapping() {
    let slim = character("slim");
    let mixamo = JointMap::parse(motion_data::MIXAMO_MAPPING, Path::new("mixamo.toml")).unwrap();
    // The same body with Mixamo joint names and one extra finger joint under the left hand.
    let mut joints: Vec<makehuman::Joint> = slim.skeleton.joints().to_vec();
    for joint in &mut joints {
        joint.name = mixamo.joints[&joint.name].clone();
    }
    let hand = joints
        .iter()
        .position(|j| j.name == "mixamorig:LeftHand")
        .unwrap();
    joints.push(makehuman::Joint {
        name: "mixamorig:LeftHandIndex1".into(),
        parent: Some(hand),
        rest_position: joints[hand].rest_position + Vec3::new(0.08, 0.0, 0.0),
    });
    let finger = joints.len() - 1;
    let mut renamed = makehuman::Character {
        name: "renamed".into(),
        skeleton: makehuman::Skeleton::new(joints).unwrap(),
        mesh: slim.mesh.clone(),
    };
    // Move the left hand's weights to the finger: canonicalising must give them back to the hand.
    for (js, ws) in renamed.mesh.joints.iter_mut().zip(&renamed.mesh.weights) {
        for k in 0..4 {
            if js[k] as usize == hand && ws[k] > 0.0 {
                js[k] = finger as u16;
            }
        }
    }
    let back = canonicalize_character(&renamed, Some(&mixamo)).unwrap();
    assert_eq!(back.skeleton, slim.skeleton);
    assert_eq!(
        rig_proxy::fit_proxies(&back).radii(),
        rig_proxy::fit_proxies(&slim).radii()
    );
    let message = canonicalize_character(&renamed, None)
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("missing: hips, spine") && message.contains("mixamorig:Hips"),
        "{message}"
    );
}

#[test]
fn mirrored_windows_pose_the_mirror_image_of_the_body() {
    // A real take on a real character: the mirrored Euler angles and root, posed by forward
    // kinematics on the same skeleton, put every joint at the mirror image (x -> -x) of its
    // opposite-side joint. This holds only if the rest frames are world-aligned and the
    // character is left-right symmetric, which is what mirror augmentation relies on.
    let average = character("average");
    let take = mocap_dir().join("005_02.bvh.gz");
    let bvh = Bvh::read(&take).unwrap();
    let hulls = BodyHulls::new(&average, &CollisionConfig::default());
    let (plain, _, _, _) = process_take(
        &bvh,
        &take,
        &JointMap::cmu(),
        &average,
        &hulls,
        &BuildConfig::default(),
    )
    .unwrap();
    let skeleton = &average.skeleton;
    let n = skeleton.len();
    let map = mirror_map(&joint_infos(skeleton)).unwrap();
    assert!(map.iter().enumerate().any(|(j, &m)| m != j));
    let euler: Vec<f32> = to_euler_unwrapped(&plain)
        .iter()
        .flat_map(|frame| frame.iter().flat_map(|e| *e))
        .collect();
    let root: Vec<f32> = plain
        .root_positions
        .iter()
        .flat_map(|p| p.to_array())
        .collect();
    let (m_euler, m_root) = mirror_window(&euler, &root, &map);
    let flip = Vec3::new(-1.0, 1.0, 1.0);
    let mut worst = 0.0f32;
    let mut moved = 0.0f32;
    for f in (0..plain.n_frames()).step_by(7) {
        let pose = |e: &[f32]| -> Vec<Quat> {
            (0..n)
                .map(|j| {
                    from_euler([
                        e[(f * n + j) * 3],
                        e[(f * n + j) * 3 + 1],
                        e[(f * n + j) * 3 + 2],
                    ])
                })
                .collect()
        };
        let at = |r: &[f32]| Vec3::new(r[f * 3], r[f * 3 + 1], r[f * 3 + 2]);
        let (_, original) = forward_kinematics(skeleton, &pose(&euler), at(&root));
        let (_, mirrored) = forward_kinematics(skeleton, &pose(&m_euler), at(&m_root));
        for j in 0..n {
            worst = worst.max((mirrored[j] - original[map[j]] * flip).length());
            moved = moved.max((mirrored[j] - original[j]).length());
        }
    }
    assert!(
        worst < 0.005,
        "mirrored joints {worst} m from the mirror image"
    );
    assert!(
        moved > 0.05,
        "the mirror image should differ from the motion"
    );
}

/// The GLB of the first 40 frames of take 005_02 on heavy, as JSON and binary chunk, and the clip.
fn exported_clip() -> (serde_json::Value, Vec<u8>, Clip) {
    let (heavy, clip) = heavy_005_02();
    let instance = makehuman::Instance {
        character: &heavy,
        label: "heavy".into(),
        offset: Vec3::ZERO,
        animation: Some(&clip),
    };
    let bytes = makehuman::glb_bytes(&[instance], "005_02").unwrap();
    let glb = gltf::Glb::from_slice(&bytes).unwrap();
    (
        serde_json::from_slice(&glb.json).unwrap(),
        glb.bin.unwrap().into_owned(),
        clip,
    )
}

fn read_back(json: &serde_json::Value, bin: &[u8]) -> Result<Clip, motion_data::Error> {
    let bytes = contract::glb_container(&serde_json::to_vec(json).unwrap(), bin);
    read_gltf_animation_bytes(Path::new("edited.glb"), &bytes, None).map(|(_, clip)| clip)
}

/// The f32 values of accessor `index` (tightly packed, as this project writes them).
fn accessor_floats(json: &serde_json::Value, bin: &[u8], index: usize) -> Vec<f32> {
    let accessor = &json["accessors"][index];
    let view = &json["bufferViews"][accessor["bufferView"].as_u64().unwrap() as usize];
    let start = view["byteOffset"].as_u64().unwrap_or(0) as usize
        + accessor["byteOffset"].as_u64().unwrap_or(0) as usize;
    let width = match accessor["type"].as_str().unwrap() {
        "SCALAR" => 1,
        "VEC3" => 3,
        "VEC4" => 4,
        "MAT4" => 16,
        other => panic!("{other}"),
    };
    let n = accessor["count"].as_u64().unwrap() as usize * width;
    bin[start..start + 4 * n]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

/// Appends `values` to the binary chunk as a new view and accessor of `kind`; returns its index.
fn push_accessor(
    json: &mut serde_json::Value,
    bin: &mut Vec<u8>,
    values: &[f32],
    kind: &str,
) -> usize {
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let width = match kind {
        "MAT4" => 16,
        "VEC4" => 4,
        "VEC3" => 3,
        _ => 1,
    };
    let offset = bin.len();
    bin.extend(values.iter().flat_map(|v| v.to_le_bytes()));
    let views = json["bufferViews"].as_array_mut().unwrap();
    views.push(
        serde_json::json!({"buffer": 0, "byteOffset": offset, "byteLength": 4 * values.len()}),
    );
    let view = views.len() - 1;
    let accessors = json["accessors"].as_array_mut().unwrap();
    accessors.push(serde_json::json!({
        "bufferView": view, "componentType": 5126, "count": values.len() / width, "type": kind
    }));
    let index = accessors.len() - 1;
    json["buffers"][0]["byteLength"] = serde_json::json!(bin.len());
    index
}

#[test]
fn a_gltf_clips_cubic_spline_and_step_samplers_are_read_as_gltf_defines_them() {
    let (json, bin, clip) = exported_clip();
    let worst = |other: &Clip| -> f32 {
        (0..40)
            .flat_map(|f| (0..clip.rotations[f].len()).map(move |j| (f, j)))
            .map(|(f, j)| angle_deg(clip.rotations[f][j], other.rotations[f][j]))
            .fold(0.0, f32::max)
    };
    assert!(worst(&read_back(&json, &bin).unwrap()) < 1e-3);
    // Every sampler as CUBICSPLINE with zero tangents: the keys are the values, not the tangents.
    let (mut cubic, mut cubic_bin) = (json.clone(), bin.clone());
    let samplers = json["animations"][0]["samplers"].as_array().unwrap().len();
    for s in 0..samplers {
        let output = json["animations"][0]["samplers"][s]["output"]
            .as_u64()
            .unwrap() as usize;
        let kind = json["accessors"][output]["type"]
            .as_str()
            .unwrap()
            .to_string();
        let width = if kind == "VEC4" { 4 } else { 3 };
        let values = accessor_floats(&json, &bin, output);
        let mut triplets = Vec::with_capacity(3 * values.len());
        for key in values.chunks_exact(width) {
            triplets.extend(std::iter::repeat_n(0.0, width));
            triplets.extend_from_slice(key);
            triplets.extend(std::iter::repeat_n(0.0, width));
        }
        let index = push_accessor(&mut cubic, &mut cubic_bin, &triplets, &kind);
        cubic["animations"][0]["samplers"][s]["output"] = serde_json::json!(index);
        cubic["animations"][0]["samplers"][s]["interpolation"] = serde_json::json!("CUBICSPLINE");
    }
    let from_cubic = read_back(&cubic, &cubic_bin).unwrap();
    assert_eq!(from_cubic.n_frames(), 40);
    assert!(worst(&from_cubic) < 1e-3, "{}", worst(&from_cubic));
    // The first sampler as it is (40 keys: 30 fps); every other one STEP with a key at every
    // other frame: on the frames between, each of those joints holds the key before.
    let (mut step, mut step_bin) = (json.clone(), bin.clone());
    let first_output = json["animations"][0]["samplers"][0]["output"]
        .as_u64()
        .unwrap() as usize;
    let n_keys = json["accessors"][first_output]["count"].as_u64().unwrap() as usize;
    assert_eq!(n_keys, 40);
    for s in 1..samplers {
        let sampler = &json["animations"][0]["samplers"][s];
        let (input, output) = (
            sampler["input"].as_u64().unwrap() as usize,
            sampler["output"].as_u64().unwrap() as usize,
        );
        let kind = json["accessors"][output]["type"]
            .as_str()
            .unwrap()
            .to_string();
        let width = if kind == "VEC4" { 4 } else { 3 };
        let times: Vec<f32> = accessor_floats(&json, &bin, input)
            .into_iter()
            .step_by(2)
            .collect();
        let values: Vec<f32> = accessor_floats(&json, &bin, output)
            .chunks_exact(width)
            .step_by(2)
            .flatten()
            .copied()
            .collect();
        let times_index = push_accessor(&mut step, &mut step_bin, &times, "SCALAR");
        step["accessors"][times_index]["min"] = serde_json::json!([times[0]]);
        step["accessors"][times_index]["max"] = serde_json::json!([times[times.len() - 1]]);
        let values_index = push_accessor(&mut step, &mut step_bin, &values, &kind);
        step["animations"][0]["samplers"][s]["input"] = serde_json::json!(times_index);
        step["animations"][0]["samplers"][s]["output"] = serde_json::json!(values_index);
        step["animations"][0]["samplers"][s]["interpolation"] = serde_json::json!("STEP");
    }
    // The joints whose rotation the first sampler drives keep every frame.
    let heavy = character("heavy");
    let kept: Vec<usize> = json["animations"][0]["channels"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["sampler"] == 0 && c["target"]["path"] == "rotation")
        .filter_map(|c| {
            let node = c["target"]["node"].as_u64().unwrap() as usize;
            heavy.skeleton.find(json["nodes"][node]["name"].as_str()?)
        })
        .collect();
    let from_step = read_back(&step, &step_bin).unwrap();
    assert_eq!(from_step.n_frames(), 40);
    let mut held = 0;
    for f in 0..40 {
        for j in (0..clip.rotations[0].len()).filter(|j| !kept.contains(j)) {
            let d = angle_deg(clip.rotations[f - f % 2][j], from_step.rotations[f][j]);
            assert!(d < 1e-3, "frame {f} joint {j}: {d}");
            held += usize::from(
                f % 2 == 1 && angle_deg(clip.rotations[f][j], clip.rotations[f - 1][j]) > 0.01,
            );
        }
    }
    assert!(held > 100, "the take moves between frames: {held}");
    // Every key at one time: refused, not read as a clip of one frame per key.
    let (mut equal, mut equal_bin) = (json.clone(), bin.clone());
    for s in 0..samplers {
        let input = json["animations"][0]["samplers"][s]["input"]
            .as_u64()
            .unwrap() as usize;
        let index = push_accessor(&mut equal, &mut equal_bin, &vec![0.5; n_keys], "SCALAR");
        equal["accessors"][index]["min"] = serde_json::json!([0.5]);
        equal["accessors"][index]["max"] = serde_json::json!([0.5]);
        let _ = input;
        equal["animations"][0]["samplers"][s]["input"] = serde_json::json!(index);
    }
    let message = read_back(&equal, &equal_bin).unwrap_err().to_string();
    assert!(
        message.contains("edited.glb") && message.contains("span no time"),
        "{message}"
    );
}

#[test]
fn a_rig_under_a_turned_scaled_armature_reads_in_the_space_of_its_bind_matrices() {
    // As Blender exports a Mixamo rig: an `Armature` node turned 90 degrees about x and scaled
    // 0.01 above both the hips and the skinned mesh, the hips' own transform undoing it, the bind
    // matrices in the scene's space (the glTF specification ignores the mesh node's transform).
    // The clip is the one written, not one seen from the armature's turned, scaled space.
    let (mut json, mut bin, clip) = exported_clip();
    let armature = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
    let hips = json["nodes"][0]["children"][0].as_u64().unwrap() as usize;
    let mesh = json["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .position(|n| n.get("skin").is_some())
        .unwrap();
    json["nodes"][0]["name"] = serde_json::json!("Armature");
    json["nodes"][0]["rotation"] = serde_json::json!(armature.to_array());
    json["nodes"][0]["scale"] = serde_json::json!([0.01, 0.01, 0.01]);
    json["nodes"][0]["children"] = serde_json::json!([hips, mesh]);
    json["scenes"][0]["nodes"] = serde_json::json!([0]);
    let undo = |t: Vec3| armature.inverse() * t * 100.0;
    let rest = &json["nodes"][hips]["translation"];
    let rest = Vec3::new(
        rest[0].as_f64().unwrap() as f32,
        rest[1].as_f64().unwrap() as f32,
        rest[2].as_f64().unwrap() as f32,
    );
    json["nodes"][hips]["translation"] = serde_json::json!(undo(rest).to_array());
    json["nodes"][hips]["rotation"] = serde_json::json!(armature.inverse().to_array());
    json["nodes"][hips]["scale"] = serde_json::json!([100.0, 100.0, 100.0]);
    let channels = json["animations"][0]["channels"]
        .as_array()
        .unwrap()
        .clone();
    for channel in channels.iter().filter(|c| c["target"]["node"] == hips) {
        let sampler = channel["sampler"].as_u64().unwrap() as usize;
        let output = json["animations"][0]["samplers"][sampler]["output"]
            .as_u64()
            .unwrap() as usize;
        let values = accessor_floats(&json, &bin, output);
        let (undone, kind): (Vec<f32>, &str) = if channel["target"]["path"] == "rotation" {
            let turned = values.chunks_exact(4).flat_map(|q| {
                (armature.inverse() * Quat::from_slice(q))
                    .normalize()
                    .to_array()
            });
            (turned.collect(), "VEC4")
        } else {
            let moved = values
                .chunks_exact(3)
                .flat_map(|t| undo(Vec3::from_slice(t)).to_array());
            (moved.collect(), "VEC3")
        };
        let index = push_accessor(&mut json, &mut bin, &undone, kind);
        json["animations"][0]["samplers"][sampler]["output"] = serde_json::json!(index);
    }
    let back = read_back(&json, &bin).unwrap();
    assert_eq!(back.n_frames(), 40);
    for f in 0..40 {
        for j in 0..clip.rotations[f].len() {
            let d = angle_deg(clip.rotations[f][j], back.rotations[f][j]);
            assert!(d < 1e-2, "frame {f} joint {j}: {d} degrees");
        }
        let apart = (clip.root_positions[f] - back.root_positions[f]).length();
        assert!(apart < 1e-4, "root at frame {f}: {apart} m");
    }
}

#[test]
fn a_clip_whose_skin_has_two_trees_moves_by_its_body() {
    // A second tree in the skin (an IK target beside the body, as game rigs have): the loader
    // joins the trees under the node above them, and the clip's root, that node, carries the
    // body's motion (the hips' travel is the take's, not lost to a root that stands still).
    let (mut json, mut bin, clip) = exported_clip();
    let target = json["nodes"].as_array().unwrap().len();
    json["nodes"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({"name": "ik_target", "translation": [0.3, 0.0, 0.0]}));
    json["nodes"][0]["children"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!(target));
    json["skins"][0]["joints"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!(target));
    json["skins"][0].as_object_mut().unwrap().remove("skeleton");
    let ibm = json["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize;
    let mut binds = accessor_floats(&json, &bin, ibm);
    binds.extend(glam::Mat4::from_translation(Vec3::new(-0.3, 0.0, 0.0)).to_cols_array());
    let index = push_accessor(&mut json, &mut bin, &binds, "MAT4");
    json["skins"][0]["inverseBindMatrices"] = serde_json::json!(index);
    let bytes = contract::glb_container(&serde_json::to_vec(&json).unwrap(), &bin);
    let (rig, back) = read_gltf_animation_bytes(Path::new("two-trees.glb"), &bytes, None).unwrap();
    let heavy = character("heavy");
    assert_eq!(rig.skeleton.len(), heavy.skeleton.len() + 2);
    let hips = rig.skeleton.find("hips").unwrap();
    assert_eq!(rig.skeleton.joints()[hips].parent, Some(0));
    let mut travel = 0.0f32;
    for f in 0..40 {
        let (_, ours) =
            forward_kinematics(&heavy.skeleton, &clip.rotations[f], clip.root_positions[f]);
        let (_, theirs) =
            forward_kinematics(&rig.skeleton, &back.rotations[f], back.root_positions[f]);
        for (j, joint) in heavy.skeleton.joints().iter().enumerate() {
            let k = rig.skeleton.find(&joint.name).unwrap();
            let apart = ours[j].distance(theirs[k]);
            assert!(apart < 1e-4, "frame {f} {}: {apart} m", joint.name);
        }
        let rest = heavy.skeleton.joints()[0].rest_position;
        travel = travel.max(clip.root_positions[f].distance(rest));
    }
    // A root that stood still would leave the hips at rest, this far from the take's.
    assert!(travel > 0.02, "the take's hips from their rest: {travel} m");
}

#[test]
fn a_character_without_motion_given_as_a_clip_is_refused_saying_so() {
    let (mut json, bin, _) = exported_clip();
    json.as_object_mut().unwrap().remove("animations");
    let message = read_back(&json, &bin).unwrap_err().to_string();
    assert!(
        message.contains("edited.glb") && message.contains("has no animation, so it is no clip"),
        "{message}"
    );
}

//! Hostile motion files: every one is refused with the file, the line where it applies, and the
//! problem, without panicking and without allocating for what the file only claims to hold.

use std::io::Write;
use std::path::Path;

use motion_data::Bvh;

fn bvh(offset: &str, frames_line: &str, frame_time: &str, rows: &[&str]) -> String {
    format!(
        "HIERARCHY\nROOT Hips\n{{\n  OFFSET {offset}\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n  End Site\n  {{\n    OFFSET 0 10 0\n  }}\n}}\nMOTION\n{frames_line}\nFrame Time: {frame_time}\n{}",
        rows.iter().map(|r| format!("{r}\n")).collect::<String>()
    )
}

fn refused(text: &str, expected: &[&str]) {
    let path = Path::new("hostile.bvh");
    match Bvh::parse(text, path) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(err) => {
            let message = err.to_string();
            assert!(message.contains("hostile.bvh"), "{message}");
            for part in expected {
                assert!(message.contains(part), "'{part}' not in: {message}");
            }
        }
    }
}

const ROW: &str = "0 90 0 0 0 0";

#[test]
fn a_sound_file_parses() {
    let parsed = Bvh::parse(
        &bvh("0 0 0", "Frames: 2", "0.0333333", &[ROW, ROW]),
        Path::new("ok.bvh"),
    )
    .unwrap();
    assert_eq!(parsed.frames.len(), 2);
}

#[test]
fn frame_counts_that_are_zero_huge_or_beyond_the_file_are_refused() {
    refused(
        &bvh("0 0 0", "Frames: 0", "0.0333333", &[]),
        &["hostile.bvh:12:", "frame count 0"],
    );
    refused(
        &bvh("0 0 0", "Frames: 99999999999", "0.0333333", &[ROW]),
        &["frame count 99999999999"],
    );
    refused(
        &bvh("0 0 0", "Frames: 18446744073709551615", "0.0333333", &[ROW]),
        &["frame count"],
    );
    refused(
        &bvh("0 0 0", "Frames: 5000", "0.0333333", &[ROW]),
        &["announces 5000 frames but only 1"],
    );
}

#[test]
fn frame_times_outside_the_rates_of_motion_capture_are_refused() {
    for time in ["1e6", "1000", "0.00001", "0", "-0.03", "nan"] {
        refused(
            &bvh("0 0 0", "Frames: 1", time, &[ROW]),
            &["hostile.bvh:13:"],
        );
    }
    // Over ten hours at one frame per second: each frame is fine, the take is not.
    let rows = vec![ROW; 36_001];
    refused(
        &bvh("0 0 0", "Frames: 36001", "1", &rows),
        &["36001 s of motion"],
    );
}

#[test]
fn non_finite_or_absurd_numbers_are_refused_where_they_stand() {
    refused(
        &bvh("nan 0 0", "Frames: 1", "0.0333333", &[ROW]),
        &["hostile.bvh:4:", "offset value 'nan'"],
    );
    refused(
        &bvh("1e308 0 0", "Frames: 1", "0.0333333", &[ROW]),
        &["hostile.bvh:4:", "'1e308'"],
    );
    refused(
        &bvh("0 0 0", "Frames: 1", "0.0333333", &["1e30 90 0 0 0 0"]),
        &["hostile.bvh:14:", "'1e30'"],
    );
    refused(
        &bvh("0 0 0", "Frames: 1", "0.0333333", &["0 inf 0 0 0 0"]),
        &["hostile.bvh:14:", "'inf'"],
    );
}

#[test]
fn a_compressed_file_that_inflates_without_bound_or_to_binary_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bomb = dir.path().join("bomb.bvh.gz");
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    let zeros = vec![b' '; 1 << 20];
    for _ in 0..(contract::limits::MAX_DECOMPRESSED_BYTES >> 20) + 1 {
        encoder.write_all(&zeros).unwrap();
    }
    std::fs::write(&bomb, encoder.finish().unwrap()).unwrap();
    let err = Bvh::read(&bomb).unwrap_err().to_string();
    assert!(
        err.contains("bomb.bvh.gz") && err.contains("inflates to more than"),
        "{err}"
    );
    let binary = dir.path().join("binary.bvh.gz");
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    encoder.write_all(&[0xff, 0xfe, 0x00, 0x80]).unwrap();
    std::fs::write(&binary, encoder.finish().unwrap()).unwrap();
    let err = Bvh::read(&binary).unwrap_err().to_string();
    assert!(
        err.contains("binary.bvh.gz") && err.contains("not UTF-8"),
        "{err}"
    );
}

#[test]
fn a_hierarchy_past_the_joint_limit_is_refused() {
    let n = contract::limits::MAX_JOINTS + 1;
    let mut text = String::from(
        "HIERARCHY\nROOT j0\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n",
    );
    for k in 1..n {
        text.push_str(&format!(
            "JOINT j{k}\n{{\n OFFSET 0 1 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n"
        ));
    }
    text.push_str("End Site\n{\n OFFSET 0 1 0\n}\n");
    for _ in 0..n {
        text.push_str("}\n");
    }
    text.push_str("MOTION\nFrames: 1\nFrame Time: 0.0333333\n");
    text.push_str(&vec!["0"; 3 * n].join(" "));
    text.push('\n');
    refused(&text, &["more than 4096 joints"]);
}

#[test]
fn a_mapping_without_a_unit_scale_or_with_one_source_for_two_joints_is_refused() {
    let good =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("mappings/cmu.toml"))
            .unwrap();
    assert!(motion_data::JointMap::parse(&good, Path::new("cmu.toml")).is_ok());
    for units in ["0.0", "nan", "-100.0", "1e300"] {
        let text = good.replace(
            "units_per_metre = 100.0",
            &format!("units_per_metre = {units}"),
        );
        assert_ne!(text, good);
        let err = motion_data::JointMap::parse(&text, Path::new("m.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("m.toml") && err.contains("units_per_metre"),
            "{err}"
        );
    }
    // Every joint sent to the hips: refused at the second one, naming both.
    let map = motion_data::JointMap::cmu();
    let hips = map.joints["hips"].clone();
    let mut text = String::from("name = \"one\"\nunits_per_metre = 100.0\n[joints]\n");
    for canonical in map.joints.keys() {
        text.push_str(&format!("{canonical} = \"{hips}\"\n"));
    }
    let err = motion_data::JointMap::parse(&text, Path::new("one.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("one.toml") && err.contains("both map to the source joint"),
        "{err}"
    );
}

#[test]
fn a_fifo_or_a_device_given_as_a_take_is_refused_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("take.bvh");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    // No writer ever opens the FIFO: a blocking open would hang here.
    for path in [fifo.as_path(), Path::new("/dev/zero"), dir.path()] {
        let message = Bvh::read(path).unwrap_err().to_string();
        assert!(
            message.contains("not a regular file") && message.contains(&*path.to_string_lossy()),
            "{message}"
        );
        let message = motion_data::JointMap::read(path).unwrap_err().to_string();
        assert!(message.contains("not a regular file"), "{message}");
    }
}

#[test]
fn a_take_whose_offsets_are_all_zero_is_refused_by_the_retargeting_not_written_as_nan() {
    // Every OFFSET of a real take set to 0: the joints collapse onto the root.
    let take = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mocap/cmu/002_01.bvh.gz");
    let mut bvh = Bvh::read(&take).unwrap();
    for joint in &mut bvh.joints {
        joint.offset = glam::DVec3::ZERO;
        joint.end_site = joint.end_site.map(|_| glam::DVec3::ZERO);
    }
    bvh.frames.truncate(60);
    let slim = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/characters/slim.glb");
    let skeleton = rig_proxy::load_character(&slim, &Default::default())
        .unwrap()
        .0
        .skeleton;
    for roll in [motion_data::Roll::Source, motion_data::Roll::Canonical] {
        match motion_data::retarget_as(&bvh, &take, &motion_data::JointMap::cmu(), &skeleton, roll)
        {
            Ok(clip) => {
                // Accepted only if every value is finite.
                assert!(clip
                    .rotations
                    .iter()
                    .flatten()
                    .all(|q| q.is_finite() && (q.length() - 1.0).abs() < 1e-3));
                assert!(clip.root_positions.iter().all(|p| p.is_finite()));
            }
            Err(err) => {
                let message = err.to_string();
                assert!(message.contains("002_01"), "{message}");
            }
        }
    }
}

#[test]
fn a_byte_order_mark_cr_line_ends_and_a_multi_member_gzip_read_as_the_plain_file() {
    let plain = bvh("0 0 0", "Frames: 2", "0.0333333", &[ROW, "0 91 0 0 0 0"]);
    let expected = Bvh::parse(&plain, Path::new("plain.bvh")).unwrap();
    for (label, text) in [
        ("BOM", format!("\u{feff}{plain}")),
        ("CR", plain.replace('\n', "\r")),
        ("CR LF", plain.replace('\n', "\r\n")),
    ] {
        let parsed = Bvh::parse(&text, Path::new("other.bvh"))
            .unwrap_or_else(|err| panic!("{label}: {err}"));
        assert_eq!(parsed.frames, expected.frames, "{label}");
        assert_eq!(parsed.joints.len(), expected.joints.len(), "{label}");
    }
    // A CR-only file's errors still name the right line.
    let broken = plain
        .replace("OFFSET 0 0 0", "OFFSET 0 x 0")
        .replace('\n', "\r");
    refused(&broken, &["hostile.bvh:4:"]);
    // The text cut in two, each half its own gzip member (as `cat a.gz b.gz` makes).
    let (first, second) = plain.split_at(plain.len() / 2);
    let mut bytes = Vec::new();
    for part in [first, second] {
        let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        encoder.write_all(part.as_bytes()).unwrap();
        bytes.extend(encoder.finish().unwrap());
    }
    let parsed = Bvh::from_bytes(&bytes, Path::new("two.bvh.gz")).unwrap();
    assert_eq!(parsed.frames, expected.frames);
}

#[test]
fn a_joint_inside_an_end_site_is_refused_and_a_mapped_name_held_twice_is_named() {
    let inside = "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n End Site\n {\n  OFFSET 0 1 0\n  JOINT Lost\n  {\n   OFFSET 0 1 0\n   CHANNELS 3 Zrotation Xrotation Yrotation\n  }\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n0 0 0 0 0 0\n";
    refused(inside, &["hostile.bvh:9:", "inside an End Site"]);
    // A real take whose right forearm is renamed to the left one's name.
    let take = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mocap/cmu/005_01.bvh.gz");
    let mut bvh = Bvh::read(&take).unwrap();
    bvh.frames.truncate(40);
    let map = motion_data::JointMap::cmu();
    let slim = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/characters/slim.glb");
    let skeleton = rig_proxy::load_character(&slim, &Default::default())
        .unwrap()
        .0
        .skeleton;
    assert!(motion_data::retarget(&bvh, &take, &map, &skeleton).is_ok());
    let right = bvh.find(&map.joints["forearm_r"]).unwrap();
    bvh.joints[right].name = map.joints["forearm_l"].clone();
    let err = motion_data::retarget(&bvh, &take, &map, &skeleton)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("005_01") && err.contains("two joints are named 'CC_Base_L_Forearm'"),
        "{err}"
    );
}

#[test]
fn a_mapping_key_that_is_not_a_canonical_joint_is_named() {
    let good =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("mappings/cmu.toml"))
            .unwrap();
    let typo = good.replace("forearm_l =", "forarm_l =");
    assert_ne!(typo, good);
    let err = motion_data::JointMap::parse(&typo, Path::new("typo.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("typo.toml") && err.contains("'forarm_l' is not a canonical joint"),
        "{err}"
    );
}

#[test]
fn a_dataset_spec_with_a_rate_no_take_can_have_is_refused_naming_it() {
    let spec = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/all-v2.toml"),
    )
    .unwrap();
    assert!(motion_data::DatasetSpec::parse(&spec, Path::new("spec.toml")).is_ok());
    for fps in ["100000.0", "0.001", "nan"] {
        let text = spec.replace("fps = 30.0", &format!("fps = {fps}"));
        assert_ne!(text, spec);
        let err = motion_data::DatasetSpec::parse(&text, Path::new("spec.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("spec.toml") && err.contains("fps within 1 to 1000"),
            "{err}"
        );
    }
}

/// A glTF clip with no skin is refused as such, the file named once.
#[test]
fn a_gltf_clip_without_a_skin_is_refused_naming_the_file_once() {
    let glb = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/characters/average.glb"),
    )
    .unwrap();
    // The GLB's JSON chunk without its skins, the binary chunk as it was.
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let mut json: serde_json::Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    json.as_object_mut().unwrap().remove("skins");
    for node in json["nodes"].as_array_mut().unwrap() {
        node.as_object_mut().unwrap().remove("skin");
    }
    let mut text = serde_json::to_vec(&json).unwrap();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let rest = &glb[20 + json_len..];
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((20 + text.len() + rest.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(rest);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("noskin.glb");
    std::fs::write(&path, out).unwrap();
    let message = motion_data::read_gltf_animation(&path, None)
        .unwrap_err()
        .to_string();
    assert!(message.contains("no skin"), "{message}");
    assert_eq!(message.matches("noskin.glb").count(), 1, "{message}");
}

#[test]
fn a_take_that_never_stands_on_a_floor_is_refused_saying_how_far_and_half_a_leg() {
    // A real take with its hips at the origin (root OFFSET and height channel zeroed): its feet a
    // leg's length below the floor. A dataset refuses it; the error gives the lowest joint and
    // half of one leg, the limit it is compared with; under Floor::Anywhere it is retargeted and
    // the same height is returned for the caller to place.
    let take = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mocap/cmu/005_02.bvh.gz");
    let mut bvh = Bvh::read(&take).unwrap();
    bvh.joints[0].offset = glam::DVec3::ZERO;
    let y = bvh.joints[0]
        .channels
        .iter()
        .position(|c| *c == motion_data::Channel::Yposition)
        .unwrap();
    let height = bvh.frames[0][y];
    for frame in &mut bvh.frames {
        frame[y] -= height;
    }
    let slim = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/characters/slim.glb");
    let skeleton = rig_proxy::load_character(&slim, &Default::default())
        .unwrap()
        .0
        .skeleton;
    let map = motion_data::JointMap::cmu();
    let roll = motion_data::Roll::Canonical;
    let message = motion_data::retarget_as(&bvh, &take, &map, &skeleton, roll)
        .unwrap_err()
        .to_string();
    let number_after = |key: &str| -> f32 {
        let rest = &message[message.find(key).unwrap_or_else(|| panic!("{message}")) + key.len()..];
        let end = rest.find(|c: char| c != '-' && c != '.' && !c.is_ascii_digit());
        rest[..end.unwrap_or(rest.len())].parse().unwrap()
    };
    let lowest = number_after("the lowest joint over the take is ");
    let half_leg = number_after("half a leg's length (");
    assert!(message.contains("005_02"), "{message}");
    assert!(lowest < -0.6, "{message}");
    // Half of one adult leg (thigh and shin, 0.8 to 1 m), not of two.
    assert!((0.35..0.55).contains(&half_leg), "{message}");
    let (clip, off) = motion_data::retarget_floor(
        &bvh,
        &take,
        &map,
        &skeleton,
        roll,
        motion_data::Floor::Anywhere,
    )
    .unwrap();
    assert_eq!(clip.n_frames(), bvh.frames.len());
    let off = off.expect("off the floor");
    assert!((off - lowest).abs() < 0.01, "{off} against {lowest}");
}

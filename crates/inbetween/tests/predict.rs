//! `inbetween predict` end to end, one behaviour per test: with a tiny model trained once here (or the
//! shipped one), a generated character and an embedded CMU take, it writes a valid animated glTF
//! that keeps the observed frames exactly, a BVH with the same rotations, a picture strip, a
//! three-copy comparison, and clear errors that write nothing.

mod common;

use std::path::Path;
use std::process::Command;

use common::*;
use glam::Vec3;

#[test]
fn predict_writes_a_valid_glb_that_keeps_the_observed_frames_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("pred.glb");
    let result = predict(&out, &[]);
    ok(&result);
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(
        stdout.contains("paper loss") && stdout.contains("baseline"),
        "{stdout}"
    );
    validator(&out);
    let (_, predicted) = motion_data::read_gltf_animation(&out, None).unwrap();
    assert_eq!(predicted.n_frames(), 40);
    let (heavy, truth) = truth();
    for f in (0..10).chain(30..40) {
        for j in 0..heavy.skeleton.len() {
            assert!(
                angle_deg(predicted.rotations[f][j], truth.rotations[30 + f][j]) < 1e-3,
                "frame {f} joint {j}"
            );
        }
        assert!((predicted.root_positions[f] - truth.root_positions[30 + f]).length() < 1e-5);
    }
}

#[test]
fn predict_writes_the_same_motion_as_bvh_and_a_picture_strip() {
    let tmp = tempfile::tempdir().unwrap();
    let (out, bvh, png) = (
        tmp.path().join("pred.glb"),
        tmp.path().join("pred.bvh"),
        tmp.path().join("strip.png"),
    );
    ok(&predict(
        &out,
        &["--canonical-bvh", &s(&bvh), "--png", &s(&png)],
    ));
    assert!(png.metadata().unwrap().len() > 1000);
    let (_, predicted) = motion_data::read_gltf_animation(&out, None).unwrap();
    let (heavy, _) = truth();
    let from_bvh = motion_data::Bvh::read(&bvh)
        .unwrap()
        .to_canonical_clip(&heavy.skeleton.names())
        .unwrap();
    assert_eq!(from_bvh.n_frames(), 40);
    for f in 0..40 {
        for j in 0..heavy.skeleton.len() {
            assert!(
                angle_deg(predicted.rotations[f][j], from_bvh.rotations[f][j]) < 1e-3,
                "bvh frame {f} joint {j}"
            );
        }
    }
}

#[test]
fn predict_writes_the_clip_back_on_its_own_skeleton_at_its_own_rate() {
    let tmp = tempfile::tempdir().unwrap();
    let (out, back) = (tmp.path().join("pred.glb"), tmp.path().join("back.bvh"));
    let result = predict(&out, &["--bvh", &s(&back)]);
    ok(&result);
    assert!(
        String::from_utf8_lossy(&result.stdout).contains("the clip on its own skeleton"),
        "{}",
        String::from_utf8_lossy(&result.stdout)
    );
    let source = motion_data::Bvh::read(&take()).unwrap();
    let written = motion_data::Bvh::read(&back).unwrap();
    // The clip's own hierarchy and rate, every frame.
    assert_eq!(written.joints, source.joints);
    assert!((written.frame_time - source.frame_time).abs() < 1e-9);
    assert_eq!(written.frames.len(), source.frames.len());
    let (before, after) = pipeline::onclip::bounding_frames(&source, 30);
    assert!(after > before + 1);
    let mut changed = 0;
    for (f, (a, b)) in written.frames.iter().zip(&source.frames).enumerate() {
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        if f <= before || f >= after {
            assert!(worst < 1e-4, "frame {f} outside the gap moved by {worst}");
        } else if worst > 1e-3 {
            changed += 1;
        }
    }
    assert!(
        changed > (after - before) / 2,
        "only {changed} frames of the gap changed"
    );
    // Retargeted forward again, it is the prediction.
    let (_, predicted) = motion_data::read_gltf_animation(&out, None).unwrap();
    let (heavy, _) = truth();
    let again = motion_data::resample(
        &on_floor(
            motion_data::retarget(
                &written,
                &back,
                &motion_data::JointMap::cmu(),
                &heavy.skeleton,
            )
            .unwrap(),
            &heavy.skeleton,
        ),
        30.0,
    );
    let mut worst = 0.0f32;
    let mut root = 0.0f32;
    for f in 10..30 {
        for j in 0..heavy.skeleton.len() {
            worst = worst.max(angle_deg(
                predicted.rotations[f][j],
                again.rotations[30 + f][j],
            ));
        }
        root = root.max((predicted.root_positions[f] - again.root_positions[30 + f]).length());
    }
    eprintln!("worst {worst} deg, root {root} m");
    assert!(
        worst < 0.5,
        "the clip's skeleton, retargeted again, is {worst} deg off the prediction"
    );
    assert!(root < 1e-3, "its root is {root} m off the prediction's");
}

#[test]
fn predict_compares_three_copies_and_says_when_radii_are_swapped() {
    let tmp = tempfile::tempdir().unwrap();
    let compare = tmp.path().join("compare.glb");
    let slim = root().join("fixtures/characters/slim.glb");
    let result = predict(&compare, &["--compare", "--radius-from", &s(&slim)]);
    ok(&result);
    assert!(
        String::from_utf8_lossy(&result.stdout).contains("with the radii of slim (radius swap)")
    );
    validator(&compare);
}

#[test]
fn predict_writes_the_viewers_sidecar_matching_the_glb_and_the_printed_measures() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("cmp.glb");
    let result = predict(&out, &["--compare"]);
    ok(&result);
    let sidecar = tmp.path().join("cmp.view.json");
    let view: pipeline::view::ViewData =
        serde_json::from_slice(&std::fs::read(&sidecar).unwrap()).unwrap();
    assert_eq!(
        (view.format, view.frames, view.first_masked, view.end_masked),
        (1, 40, 10, 30)
    );
    assert_eq!(view.character, "heavy");
    let roles: Vec<&str> = view.copies.iter().map(|c| c.role.as_str()).collect();
    assert_eq!(roles, ["model", "truth", "baseline"]);
    // The GLB holds a node per copy label (the page finds the copies by these names).
    let glb = std::fs::read(&out).unwrap();
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let json: serde_json::Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    for copy in &view.copies {
        assert!(
            json["nodes"]
                .as_array()
                .unwrap()
                .iter()
                .any(|n| n["name"] == copy.label.as_str()),
            "no node {}",
            copy.label
        );
    }
    // The summaries are the measures predict printed.
    let stdout = String::from_utf8_lossy(&result.stdout);
    let model = &view.copies[0];
    let printed = format!(
        "paper loss {:.4}",
        model.summary.as_ref().unwrap().paper_loss
    );
    assert!(stdout.contains(&printed), "{printed} not in {stdout}");
    // Per-frame errors: zero outside the gap, for the truth everywhere, positive inside it for the
    // model and the baseline; their mean over the gap is the summary's position error.
    for copy in &view.copies {
        for (f, e) in copy.position_error_cm.iter().enumerate() {
            let inside = (10..30).contains(&f) && copy.role != "truth";
            assert!(
                if inside { *e > 0.0 } else { *e == 0.0 },
                "{} frame {f}: {e}",
                copy.label
            );
        }
        if let Some(summary) = &copy.summary {
            let mean: f32 = copy.position_error_cm[10..30].iter().sum::<f32>() / 20.0;
            assert!(
                (mean as f64 - summary.position_error_cm).abs() < 0.01,
                "{}: {mean} vs {}",
                copy.label,
                summary.position_error_cm
            );
        }
        // The observed frames are the truth's, so their penetration is the truth's.
        for f in (0..10).chain(30..40) {
            assert!((copy.penetration_cm[f] - view.copies[1].penetration_cm[f]).abs() < 1e-4);
            assert_eq!(copy.penetrating[f], view.copies[1].penetrating[f]);
        }
        for (f, limbs) in copy.penetrating.iter().enumerate() {
            assert_eq!(
                !limbs.is_empty(),
                copy.penetration_cm[f] > view.penetration_threshold_cm,
                "{} frame {f}",
                copy.label
            );
        }
    }
    assert_eq!(view.proxies.len(), 22);
    assert!(view
        .proxies
        .iter()
        .all(|p| p.radius_m > 0.0 && p.radius_m < 0.5));
}

#[test]
fn predict_refuses_a_clip_shorter_than_a_window() {
    let tmp = tempfile::tempdir().unwrap();
    let mut text = String::new();
    std::io::Read::read_to_string(
        &mut flate2::read::GzDecoder::new(std::fs::File::open(take()).unwrap()),
        &mut text,
    )
    .unwrap();
    let (head, motion) = text.split_once("MOTION").unwrap();
    let frames: Vec<&str> = motion.lines().skip(3).take(50).collect();
    let short = tmp.path().join("short.bvh");
    std::fs::write(
        &short,
        format!(
            "{head}MOTION\nFrames: 50\nFrame Time: 0.016667\n{}\n",
            frames.join("\n")
        ),
    )
    .unwrap();
    let nothing = tmp.path().join("nothing.glb");
    let result = xtask(&[
        "predict",
        "--checkpoint",
        &s(&trained_run().join("run")),
        "--character",
        &s(&heavy()),
        "--clip",
        &s(&short),
        "--out",
        &s(&nothing),
    ]);
    assert!(!result.status.success());
    assert!(
        String::from_utf8_lossy(&result.stderr).contains("needs a window of 40"),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    assert!(!nothing.exists());
}

#[test]
fn predict_guesses_the_mapping_of_other_joint_names_and_predicts_the_same() {
    let tmp = tempfile::tempdir().unwrap();
    let (heavy_body, _) = truth();
    // The body with names no convention has: the guess must find the joints by shape.
    let rename = |body: &makehuman::Character, f: &dyn Fn(usize, &str) -> String| {
        let joints: Vec<makehuman::Joint> = body
            .skeleton
            .joints()
            .iter()
            .enumerate()
            .map(|(i, j)| makehuman::Joint {
                name: f(i, &j.name),
                ..j.clone()
            })
            .collect();
        makehuman::Character {
            skeleton: makehuman::Skeleton::new(joints).unwrap(),
            ..body.clone()
        }
    };
    let renamed = rename(&heavy_body, &|i, _| format!("bone{i:02}"));
    let renamed_path = tmp.path().join("renamed.glb");
    makehuman::write_character_glb(&renamed_path, &renamed).unwrap();
    let run = |character: &Path, out: &Path| {
        xtask(&[
            "predict",
            "--checkpoint",
            &s(&trained_run().join("run")),
            "--character",
            &s(character),
            "--clip",
            &s(&take()),
            "--start",
            "30",
            "--out",
            &s(out),
        ])
    };
    let guessed = run(&renamed_path, &tmp.path().join("guessed.glb"));
    ok(&guessed);
    let original = run(&heavy(), &tmp.path().join("original.glb"));
    ok(&original);
    let text = String::from_utf8_lossy(&guessed.stdout).to_string();
    assert!(text.contains("joints mapped by shape"), "{text}");
    // The same joints, so the same prediction to the printed digit.
    let measures = |out: &str| -> Vec<String> {
        out.lines()
            .filter(|l| l.starts_with("prediction:") || l.trim_start().starts_with("baseline:"))
            .map(str::to_string)
            .collect()
    };
    assert_eq!(
        measures(&text),
        measures(&String::from_utf8_lossy(&original.stdout))
    );
    assert_eq!(measures(&text).len(), 2, "{text}");

    // A skeleton that is no body (every joint in one chain) is refused, its joints listed and the
    // mapping flag named, and nothing is written.
    let chain: Vec<makehuman::Joint> = heavy_body
        .skeleton
        .joints()
        .iter()
        .enumerate()
        .map(|(i, j)| makehuman::Joint {
            name: format!("link{i}"),
            parent: i.checked_sub(1),
            rest_position: Vec3::new(0.0, 0.1 * i as f32, 0.0) + 0.0 * j.rest_position,
        })
        .collect();
    let snake = makehuman::Character {
        skeleton: makehuman::Skeleton::new(chain).unwrap(),
        ..heavy_body.clone()
    };
    let snake_path = tmp.path().join("snake.glb");
    makehuman::write_character_glb(&snake_path, &snake).unwrap();
    let nothing = tmp.path().join("nothing.glb");
    let result = run(&snake_path, &nothing);
    assert!(!result.status.success());
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        stderr.contains("no joint mapping could be guessed")
            && stderr.contains("link0, link1")
            && stderr.contains("--character-mapping"),
        "{stderr}"
    );
    assert!(!nothing.exists());
}

#[test]
fn predict_refuses_a_checkpoint_trained_on_another_joint_list() {
    // A copy of the trained run with one joint renamed in its config.
    let tmp = tempfile::tempdir().unwrap();
    let best = tmp.path().join("run/best");
    std::fs::create_dir_all(&best).unwrap();
    for file in ["model.safetensors", "config.json"] {
        std::fs::copy(trained_run().join("run/best").join(file), best.join(file)).unwrap();
    }
    let config = std::fs::read_to_string(best.join("config.json"))
        .unwrap()
        .replace("\"toe_r\"", "\"toe_right\"");
    std::fs::write(best.join("config.json"), config).unwrap();
    let nothing = tmp.path().join("nothing.glb");
    let result = xtask(&[
        "predict",
        "--checkpoint",
        &s(&tmp.path().join("run")),
        "--character",
        &s(&heavy()),
        "--clip",
        &s(&take()),
        "--out",
        &s(&nothing),
    ]);
    assert!(!result.status.success());
    assert!(
        String::from_utf8_lossy(&result.stderr).contains("another joint list"),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    assert!(!nothing.exists(), "nothing is written on error");
}

/// With the shipped model: a start past the end of the clip (even one that would overflow) and an
/// output path that is one of the inputs are refused, naming the flag, and write nothing.
#[test]
fn predict_refuses_a_start_past_the_end_and_an_output_that_is_an_input() {
    let dir = tempfile::tempdir().unwrap();
    let clip = mocap().join("005_01.bvh.gz");
    let character = root().join("fixtures/characters/slim.glb");
    let out = dir.path().join("pred.glb");
    for start in ["18446744073709551615", "100000"] {
        let output = xtask(&[
            "predict",
            "--character",
            character.to_str().unwrap(),
            "--clip",
            clip.to_str().unwrap(),
            "--start",
            start,
            "--out",
            out.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{stderr}");
        assert!(
            stderr.contains("--start") && stderr.contains("past the end"),
            "{stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!out.exists());
    }
    // The clip given again as --bvh: refused before anything is written, the clip intact.
    let copy = dir.path().join("clip.bvh.gz");
    std::fs::copy(&clip, &copy).unwrap();
    let before = std::fs::read(&copy).unwrap();
    let output = xtask(&[
        "predict",
        "--character",
        character.to_str().unwrap(),
        "--clip",
        copy.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--bvh",
        copy.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains("--bvh") && stderr.contains("one of this command's inputs"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(&copy).unwrap(), before);
    assert!(!out.exists());
    // Two outputs naming one file (--out p.glb --bvh ./p.glb): refused, nothing written.
    let output = xtask(&[
        "predict",
        "--character",
        character.to_str().unwrap(),
        "--clip",
        clip.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--bvh",
        dir.path().join(".").join("pred.glb").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains("two outputs cannot share a file"),
        "{stderr}"
    );
    assert!(!out.exists());
}

#[test]
fn train_refuses_to_start_afresh_over_a_trained_run() {
    let run = trained_run().join("run");
    let best = run.join("best").join("model.safetensors");
    let before = std::fs::read(&best).unwrap();
    let output = xtask(&[
        "train",
        "--dataset",
        &s(&trained_run().join("data").join("morph")),
        "--epochs",
        "1",
        "--out",
        &s(&run),
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains("already holds a trained run") && stderr.contains("--overwrite"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(&best).unwrap(), before);
}

#[test]
fn predict_prints_the_models_own_base_and_its_gain_over_it() {
    let tmp = tempfile::tempdir().unwrap();
    let result = predict(&tmp.path().join("base.glb"), &[]);
    ok(&result);
    let stdout = String::from_utf8_lossy(&result.stdout);
    let position = |label: &str| -> f64 {
        let line = stdout
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{label}:")))
            .unwrap_or_else(|| panic!("no '{label}:' line in {stdout}"));
        let at = line.find("position ").unwrap() + "position ".len();
        line[at..]
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let (model, base, slerp) = (
        position("prediction"),
        position("its base"),
        position("baseline"),
    );
    // The body's distance from the training bodies, per bone, is printed.
    let family = stdout
        .lines()
        .find(|l| l.starts_with("against the training bodies"))
        .unwrap_or_else(|| panic!("no line on the training bodies in {stdout}"));
    assert!(
        family.contains("lengths within") && family.contains("sd (farthest: "),
        "{family}"
    );
    // The cubic base is not SLERP, and the gain printed is the model's over its base.
    assert!((base - slerp).abs() > 1e-3, "{stdout}");
    let gain = format!("{:.1}% below its base", 100.0 * (1.0 - model / base));
    let printed_gain = stdout
        .lines()
        .find(|l| l.starts_with("the model's own gain"))
        .unwrap_or_else(|| panic!("no gain line in {stdout}"));
    // The printed positions are rounded to 0.01 cm: allow the last digit of the percentage.
    let value = |text: &str| -> f64 {
        text.split('%')
            .next()
            .unwrap()
            .split_whitespace()
            .last()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(
        (value(printed_gain) - value(&gain)).abs() < 0.5,
        "{printed_gain} against {gain}"
    );
}

#[test]
fn training_options_out_of_range_are_refused_naming_the_flag() {
    for (flag, value) in [
        ("--final-lr-ratio", "NaN"),
        ("--learning-rate", "-1"),
        ("--dropout", "1.5"),
    ] {
        let given = format!("{flag}={value}");
        let output = xtask(&["train", "--dataset", "nowhere", "--out", "nowhere", &given]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{flag} {value}: {stderr}");
        assert!(stderr.contains(flag) && stderr.contains(value), "{stderr}");
    }
}

/// A public character whose joints follow no naming convention (CesiumMan: numbered joints, Z-up,
/// no clavicles) is mapped by its shape with no mapping file, from outside the repository, and
/// the guess prints as a mapping that reads back.
#[test]
fn a_public_character_with_no_convention_s_names_is_mapped_and_predicted() {
    let outside = std::env::temp_dir().join(format!("automap-{}", std::process::id()));
    std::fs::create_dir_all(&outside).unwrap();
    let character = root().join("fixtures/public/CesiumMan.glb");
    let clip = mocap().join("002_01.bvh.gz");
    let out = outside.join("cesium.glb");
    // `predict` with the shipped model, run from `outside`.
    let predict_outside = |character: &Path, out: &Path| {
        let run = Command::new(env!("CARGO_BIN_EXE_inbetween"))
            .current_dir(&outside)
            .env("INBETWEEN_MODEL", root().join("models/one-radius"))
            .args(["predict", "--character"])
            .arg(character)
            .arg("--clip")
            .arg(&clip)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        ok(&run);
        run
    };
    let run = predict_outside(&character, &out);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        stdout.contains("joints mapped by shape, up axis z"),
        "{stdout}"
    );
    assert!(
        stdout.contains("no spine1, clavicle_l, clavicle_r"),
        "{stdout}"
    );
    assert!(out.is_file());
    let mapping = xtask(&["mapping", character.to_str().unwrap()]);
    ok(&mapping);
    let text = String::from_utf8_lossy(&mapping.stdout).to_string();
    let map = motion_data::JointMap::parse(&text, Path::new("guessed.toml")).unwrap();
    assert_eq!(map.up, motion_data::Up::PosZ);
    assert_eq!(map.joints["head"], "Skeleton_neck_joint_2");
    assert_eq!(map.joints["hand_l"], "Skeleton_arm_joint_L__2_");
    assert_eq!(map.joints["foot_r"], "leg_joint_R_3");
    assert_eq!(map.joints["toe_r"], "leg_joint_R_5");

    // A game asset: four meshes with a skin each over one skeleton, a Z-up bind pose under an
    // armature scaled by 100, no toes. The meshes join as one body (all four carry vertices).
    let quaternius = root().join("fixtures/public/Quaternius_HumanoidRig.glb");
    let run = predict_outside(&quaternius, &outside.join("quaternius.glb"));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        stdout.contains("up axis z; it has no toe_l, toe_r")
            && stdout.contains("read as units of 100 m"),
        "{stdout}"
    );
    let (one_skin, _) =
        rig_proxy::load_character(&quaternius, &rig_proxy::LoadConfig { skin: Some(0) }).unwrap();
    let (all, _) = rig_proxy::load_character(&quaternius, &Default::default()).unwrap();
    assert!(all.mesh.positions.len() > one_skin.mesh.positions.len());
    std::fs::remove_dir_all(&outside).ok();
}

/// A transition from the end of one take to the start of another: no truth, so no errors, and
/// no ground-truth copy.
#[test]
fn predict_makes_a_transition_between_two_clips_with_no_truth_to_measure() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("transition.glb");
    let result = xtask(&[
        "predict",
        "--character",
        &s(&heavy()),
        "--clip",
        &s(&mocap().join("002_01.bvh.gz")),
        "--to",
        &s(&take()),
        "--compare",
        "--out",
        &s(&out),
    ]);
    ok(&result);
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(stdout.contains("no truth to measure against"), "{stdout}");
    assert!(!stdout.contains("paper loss"), "{stdout}");
    let view: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("transition.view.json")).unwrap())
            .unwrap();
    let roles: Vec<&str> = view["copies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["role"].as_str().unwrap())
        .collect();
    assert_eq!(roles, ["model", "baseline"]);
    // --to and --start together are refused.
    let both = xtask(&[
        "predict",
        "--character",
        &s(&heavy()),
        "--clip",
        &s(&take()),
        "--to",
        &s(&take()),
        "--start",
        "5",
        "--out",
        &s(&out),
    ]);
    assert!(!both.status.success());
}

/// A glTF clip of several animations: the on-rig output of CesiumMan holds the 40 predicted
/// frames (`prediction`) and CesiumMan's own walk. Used as a clip, it says which it plays and
/// lists the others; `--animation` chooses by name, and an unknown name is refused with the
/// list. The 40-frame animation reads back as 40 frames (its key rate, from f32 times, is not
/// exactly 30).
#[test]
fn a_clip_of_several_animations_lists_them_and_plays_the_one_named() {
    let dir = tempfile::tempdir().unwrap();
    let rig = dir.path().join("rig.glb");
    let run = trained_run().join("run");
    let cesium = root().join("fixtures/public/CesiumMan.glb");
    let first = xtask(&[
        "predict",
        "--checkpoint",
        &s(&run),
        "--character",
        &s(&cesium),
        "--clip",
        &s(&take()),
        "--start",
        "20",
        "--out",
        &s(&dir.path().join("c.glb")),
        "--on-rig",
        &s(&rig),
    ]);
    ok(&first);
    let from_rig = |animation: Option<&str>, out: &str| {
        let mut args = vec![
            "predict".to_string(),
            "--checkpoint".into(),
            s(&run),
            "--character".into(),
            s(&heavy()),
            "--clip".into(),
            s(&rig),
            "--out".into(),
            s(&dir.path().join(out)),
        ];
        if let Some(name) = animation {
            args.extend(["--animation".to_string(), name.to_string()]);
        }
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        xtask(&refs)
    };
    let played = from_rig(None, "first.glb");
    ok(&played);
    let stdout = String::from_utf8_lossy(&played.stdout);
    assert!(
        stdout.contains(
            "the clip has 2 animations; using the first, 'prediction' (choose with --animation \
             NAME): prediction, animation1"
        ),
        "{stdout}"
    );
    let (_, clip) = motion_data::read_gltf_animation(&rig, None).unwrap();
    assert_eq!(clip.n_frames(), 40);
    let other = from_rig(Some("animation1"), "walk.glb");
    ok(&other);
    assert!(!String::from_utf8_lossy(&other.stdout).contains("the clip has 2 animations"));
    let refused = from_rig(Some("nope"), "nope.glb");
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("has no animation 'nope'; it has: prediction, animation1"),
        "{stderr}"
    );
    assert!(!dir.path().join("nope.glb").exists());
}

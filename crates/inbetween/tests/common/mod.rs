//! What the tests of `inbetween predict` share: the repository's paths, the command, a tiny model
//! trained once per test binary, the character and take they predict on, the validator.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use glam::Quat;

pub fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// The 18 CMU takes embedded in the project: this test needs nothing beside the clone.
pub fn mocap() -> PathBuf {
    root().join("fixtures/mocap/cmu")
}

pub fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_inbetween"))
        .current_dir(root())
        .args(args)
        .output()
        .unwrap()
}

pub fn ok(output: &Output) {
    assert!(
        output.status.success(),
        "failed:\n{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}

pub fn angle_deg(a: Quat, b: Quat) -> f32 {
    let d = (a.inverse() * b).normalize();
    2.0 * d.w.abs().min(1.0).acos().to_degrees()
}

/// Installs the pinned Khronos validator (npm, once per checkout) when it is missing.
pub fn ensure_validator() {
    static INSTALL: std::sync::Once = std::sync::Once::new();
    INSTALL.call_once(|| {
        let dir = root().join("tools/gltf-validator");
        if dir.join("node_modules/gltf-validator").is_dir() {
            return;
        }
        let status = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--silent"])
            .current_dir(&dir)
            .status()
            .expect("the glTF validator needs Node.js with npm on PATH (npm was not found)");
        assert!(
            status.success(),
            "`npm ci` in tools/gltf-validator failed (the npm registry must be reachable)"
        );
    });
}

pub fn validator(file: &Path) {
    ensure_validator();
    let script = root().join("tools/gltf-validator/validate.mjs");
    let out = Command::new("node")
        .arg(script)
        .arg(file)
        .output()
        .expect("node must be installed for the glTF validator");
    assert!(
        out.status.success(),
        "validator: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains(": 0 errors"));
}

/// A tiny model trained once for all the tests of this file (3 embedded takes, 2 epochs).
pub fn trained_run() -> &'static Path {
    static RUN: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    RUN.get_or_init(|| {
        // Statics are not dropped: the folder lives under the build's scratch space.
        let tmp = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
        let s = |p: &Path| p.to_str().unwrap().to_string();
        let data = tmp.path().join("data");
        ok(&xtask(&[
            "dataset",
            "--mocap",
            &s(&mocap()),
            "--out",
            &s(&data),
            "--limit-takes",
            "3",
        ]));
        ok(&xtask(&[
            "train",
            "--dataset",
            &s(&data.join("morph")),
            "--design",
            "bone",
            "--radius",
            "on",
            "--epochs",
            "2",
            "--d-model",
            "32",
            "--layers",
            "1",
            "--heads",
            "4",
            "--d-ff",
            "64",
            "--out",
            &s(&tmp.path().join("run")),
        ]));
        tmp
    })
    .path()
}

pub fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

pub fn take() -> PathBuf {
    mocap().join("005_02.bvh.gz")
}

pub fn heavy() -> PathBuf {
    root().join("fixtures/characters/heavy.glb")
}

/// `predict` with the trained run on heavy, 005_02 from frame 30, and these extra arguments.
pub fn predict(out: &Path, extra: &[&str]) -> Output {
    let run = trained_run().join("run");
    let mut args = vec![
        "predict".to_string(),
        "--checkpoint".into(),
        s(&run),
        "--character".into(),
        s(&heavy()),
        "--clip".into(),
        s(&take()),
        "--start".into(),
        "30".into(),
        "--out".into(),
        s(out),
    ];
    args.extend(extra.iter().map(|a| a.to_string()));
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    xtask(&refs)
}

/// The take retargeted to heavy at 30 fps (what predict's window is cut from).
pub fn truth() -> (makehuman::Character, motion_data::Clip) {
    let (heavy, _) = rig_proxy::load_character(&heavy(), &Default::default()).unwrap();
    let source = motion_data::Bvh::read(&take()).unwrap();
    let clip = motion_data::resample(
        &on_floor(
            motion_data::retarget(
                &source,
                &take(),
                &motion_data::JointMap::cmu(),
                &heavy.skeleton,
            )
            .unwrap(),
            &heavy.skeleton,
        ),
        30.0,
    );
    (heavy, clip)
}

/// A retargeted clip stood on the character's floor, as predict reads it.
pub fn on_floor(mut clip: motion_data::Clip, skeleton: &makehuman::Skeleton) -> motion_data::Clip {
    motion_data::stand_on_rest_floor(&mut clip, skeleton);
    clip
}

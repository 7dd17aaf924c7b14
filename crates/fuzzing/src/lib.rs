//! The entry points of the fuzz targets (`fuzz/`, cargo-fuzz on nightly) and of the stable test
//! that replays their corpora and crash files (`crates/fuzzing/tests/fuzz_corpus.rs`): each
//! takes the bytes of one file a user could hand the project and sends them through the reader
//! that file reaches, then on through what the commands do next with a value that reads. Errors
//! are the expected outcome of bad bytes; a panic, an abort or a hang is the bug a target finds.
//!
//! The targets read the project's own fixtures (the slim character, the CMU take 005_01, the
//! shipped model's weights) once per process, from the source tree this crate was built in.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use candle_core::{Device, Tensor};

/// The fuzz targets, by name (a folder of `fuzz/corpus/` each).
pub const TARGETS: [&str; 9] = [
    "bvh_text",
    "bvh_gzip",
    "glb_character",
    "gltf_clip",
    "mapping_toml",
    "character_spec_toml",
    "dataset_spec_toml",
    "checkpoint_config",
    "http_head",
];

/// Runs one target on `data`: `None` when `target` is not one of [`TARGETS`], else whether the
/// input got through the target's first reader (the seeds must; most mutants do not).
pub fn run(target: &str, data: &[u8]) -> Option<bool> {
    Some(match target {
        "bvh_text" => bvh(data, Path::new("fuzz.bvh")),
        "bvh_gzip" => bvh(data, Path::new("fuzz.bvh.gz")),
        "glb_character" => glb_character(data),
        "gltf_clip" => gltf_clip(data),
        "mapping_toml" => mapping_toml(data),
        "character_spec_toml" => character_spec_toml(data),
        "dataset_spec_toml" => dataset_spec_toml(data),
        "checkpoint_config" => checkpoint_config(data),
        "http_head" => http_head(data),
        _ => return None,
    })
}

/// The project's source tree (fixtures and the shipped model).
pub fn source_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A path in a folder that does not exist: a glTF's external buffer never resolves to a real
/// file next to a fuzz input.
fn input_path(name: &str) -> PathBuf {
    Path::new("/nonexistent-fuzz-input").join(name)
}

/// The slim fixture, canonicalised: the skeleton BVH takes are retargeted onto.
fn slim() -> &'static makehuman::Character {
    static SLIM: OnceLock<makehuman::Character> = OnceLock::new();
    SLIM.get_or_init(|| {
        let path = source_root().join("fixtures/characters/slim.glb");
        let (character, _) = rig_proxy::load_character(&path, &Default::default())
            .unwrap_or_else(|e| panic!("fuzz fixture: {e}"));
        motion_data::canonicalize_character(&character, None)
            .unwrap_or_else(|e| panic!("fuzz fixture: {e}"))
    })
}

/// `character` (a canonical one) as binary glTF animated by the first `frames` frames of the CMU
/// take 005_01 retargeted onto it: the animated-clip seed of the glTF target, and the clip the
/// mutation tests start from. Panics when a fixture is missing or broken.
pub fn animated_glb(character: &makehuman::Character, frames: usize) -> Vec<u8> {
    let fixture = |e: &dyn std::fmt::Display| -> ! { panic!("fuzz fixture: {e}") };
    let path = source_root().join("fixtures/mocap/cmu/005_01.bvh.gz");
    let bvh = motion_data::Bvh::read(&path).unwrap_or_else(|e| fixture(&e));
    let clip = motion_data::retarget(
        &bvh,
        Path::new("005_01"),
        &motion_data::JointMap::cmu(),
        &character.skeleton,
    )
    .unwrap_or_else(|e| fixture(&e));
    let frames = frames.min(clip.rotations.len());
    let clip = motion_data::Clip {
        fps: clip.fps,
        rotations: clip.rotations[..frames].to_vec(),
        root_positions: clip.root_positions[..frames].to_vec(),
    };
    makehuman::glb_bytes(
        &[makehuman::Instance {
            character,
            label: "slim".into(),
            offset: glam::Vec3::ZERO,
            animation: Some(&clip),
        }],
        "take",
    )
    .unwrap_or_else(|e| fixture(&e))
}

/// The first 10 frames of the CMU take 005_01 as BVH text (the seed of the BVH targets, and the
/// take a fuzzed mapping is resolved against).
pub fn short_cmu_take() -> &'static str {
    static TAKE: OnceLock<String> = OnceLock::new();
    TAKE.get_or_init(|| {
        let path = source_root().join("fixtures/mocap/cmu/005_01.bvh.gz");
        let bvh = motion_data::Bvh::read(&path).unwrap_or_else(|e| panic!("fuzz fixture: {e}"));
        let text = bvh.to_text();
        let header = text
            .lines()
            .position(|l| l.starts_with("Frame Time"))
            .unwrap_or(0);
        let mut short = text
            .lines()
            .take(header + 11)
            .collect::<Vec<_>>()
            .join("\n")
            .replace(&format!("Frames: {}", bvh.frames.len()), "Frames: 10");
        short.push('\n');
        short
    })
}

fn short_cmu_bvh() -> &'static motion_data::Bvh {
    static BVH: OnceLock<motion_data::Bvh> = OnceLock::new();
    BVH.get_or_init(|| {
        motion_data::Bvh::parse(short_cmu_take(), Path::new("005_01-short.bvh"))
            .unwrap_or_else(|e| panic!("fuzz fixture: {e}"))
    })
}

/// A BVH file: read (decompressed when `path` ends in `.gz`), then retargeted onto the slim
/// character and turned into the dataset's Euler angles, as `dataset` and `predict` do.
fn bvh(data: &[u8], path: &Path) -> bool {
    let Ok(bvh) = motion_data::Bvh::from_bytes(data, path) else {
        return false;
    };
    let _ = bvh.to_text();
    if let Ok(clip) =
        motion_data::retarget(&bvh, path, &motion_data::JointMap::cmu(), &slim().skeleton)
    {
        let clip = motion_data::resample(&clip, contract::WINDOW_FPS);
        let _ = motion_data::to_euler_unwrapped(&clip);
    }
    true
}

/// A glTF or GLB character: checked, loaded, its proxies fitted and its skeleton canonicalised,
/// as `proxies`, `dataset` and `predict` do.
fn glb_character(data: &[u8]) -> bool {
    let path = input_path("character.glb");
    let Ok(document) = rig_proxy::read_document(&path, data) else {
        return false;
    };
    let Ok((character, _)) = rig_proxy::load_character_from(&path, &document, &Default::default())
    else {
        return false;
    };
    let _ = rig_proxy::fit_proxies(&character);
    let _ = motion_data::canonicalize_character(&character, None);
    true
}

/// An animated glTF clip (`predict --clip x.glb`): the character and its first animation.
fn gltf_clip(data: &[u8]) -> bool {
    motion_data::read_gltf_animation_bytes(&input_path("clip.glb"), data, None).is_ok()
}

/// A joint mapping: parsed, then used to retarget the short CMU take onto slim.
fn mapping_toml(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let path = input_path("mapping.toml");
    let Ok(map) = motion_data::JointMap::parse(text, &path) else {
        return false;
    };
    let _ = motion_data::retarget(short_cmu_bvh(), &path, &map, &slim().skeleton);
    true
}

/// A character spec (`inbetween characters --spec`): parsed and validated.
fn character_spec_toml(data: &[u8]) -> bool {
    std::str::from_utf8(data).is_ok_and(|text| {
        makehuman::CharacterFile::parse(text, &input_path("characters.toml")).is_ok()
    })
}

/// A dataset spec (`inbetween dataset --spec`): parsed and checked.
fn dataset_spec_toml(data: &[u8]) -> bool {
    std::str::from_utf8(data).is_ok_and(|text| {
        motion_data::DatasetSpec::parse(text, &input_path("dataset.toml")).is_ok()
    })
}

/// The shipped model's weights, read once.
fn shipped_weights() -> &'static BTreeMap<String, Tensor> {
    static WEIGHTS: OnceLock<BTreeMap<String, Tensor>> = OnceLock::new();
    WEIGHTS.get_or_init(|| {
        let path = source_root()
            .join("models/one-radius")
            .join(model::WEIGHTS_FILE);
        model::read_tensors(&path, &Device::Cpu).unwrap_or_else(|e| panic!("fuzz fixture: {e}"))
    })
}

/// A checkpoint's `config.json`: parsed and validated; one that passes is built with the shipped
/// model's weights and predicts one window, as `predict` does.
fn checkpoint_config(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let path = input_path(model::CONFIG_FILE);
    let Ok(config) = model::CheckpointConfig::parse(text, &path) else {
        return false;
    };
    let Ok(model) = model::Model::from_tensors(
        config,
        shipped_weights().clone(),
        &Device::Cpu,
        &input_path(model::WEIGHTS_FILE),
    ) else {
        return true;
    };
    if let Ok(predicted) = predict_one_window(&model) {
        assert!(
            predicted
                .iter()
                .all(|p| p.euler.iter().chain(&p.root).all(|v| v.is_finite())),
            "a prediction that is not finite came back as a result"
        );
    }
    true
}

/// The bytes a client sends the viewer: read as the server reads a connection (bounded), then
/// parsed.
fn http_head(data: &[u8]) -> bool {
    let mut stream = std::io::Cursor::new(data);
    pipeline::http::read_head(&mut stream)
        .and_then(|head| pipeline::http::parse_head(&head))
        .is_ok()
}

/// Predicts one plain window (every angle 0.1 rad, root at the origin, bones 0.2 m long and
/// 0.05 m wide) for each of `model`'s joints: what a model that loads must survive.
pub fn predict_one_window(model: &model::Model) -> Result<Vec<model::Prediction>, model::Error> {
    let n = model.config.joint_names.len();
    let euler = vec![0.1f32; contract::WINDOW * n * 3];
    let root = vec![0.0f32; contract::WINDOW * 3];
    let lengths = vec![0.2f32; n];
    let radii = vec![0.05f32; n];
    let sample = tokens::Sample {
        euler: &euler,
        root: &root,
        bone_lengths_m: &lengths,
        radii_m: &radii,
    };
    model.predict(&[sample])
}

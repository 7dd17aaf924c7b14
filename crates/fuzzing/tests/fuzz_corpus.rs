//! Replays the fuzz corpora and crash files (`fuzz/corpus/TARGET/`, `fuzz/artifacts/TARGET/`)
//! through the fuzz targets' own entry points (the `fuzzing` crate), on stable Rust, so CI
//! checks every input a fuzzer run kept without running the fuzzer. Also checks that the
//! seed files are what the fixtures give today (`WRITE_FUZZ_SEEDS=1` rewrites them).

use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use fuzzing::TARGETS;

fn fuzz_dir() -> PathBuf {
    fuzzing::source_root().join("fuzz")
}

fn files_in(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file())
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

#[test]
fn every_corpus_and_crash_file_runs_through_its_target_without_a_panic() {
    let mut failures = Vec::new();
    for target in TARGETS {
        let corpus = files_in(&fuzz_dir().join("corpus").join(target));
        assert!(
            corpus.iter().any(|p| p
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("seed-"))),
            "fuzz/corpus/{target} holds no seed file"
        );
        let artifacts = files_in(&fuzz_dir().join("artifacts").join(target));
        for file in corpus.iter().chain(&artifacts) {
            let data = std::fs::read(file).unwrap();
            let outcome = catch_unwind(AssertUnwindSafe(|| fuzzing::run(target, &data)));
            match outcome {
                Ok(Some(_)) => {}
                Ok(None) => failures.push(format!("{target}: not a target")),
                Err(_) => failures.push(format!("{target}: {} panicked", file.display())),
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn an_unknown_target_is_refused() {
    assert_eq!(fuzzing::run("no_such_target", b""), None);
}

/// A small real character: slim with every 64th triangle of its body (the vertices those use),
/// so that the fuzzer runs many inputs a second; with eight frames of CMU 005_01 for the clip.
fn small_slim_glbs() -> (Vec<u8>, Vec<u8>) {
    let root = fuzzing::source_root();
    let (slim, _) = rig_proxy::load_character(
        &root.join("fixtures/characters/slim.glb"),
        &Default::default(),
    )
    .unwrap();
    let mut slim = motion_data::canonicalize_character(&slim, None).unwrap();
    let mesh = &slim.mesh;
    let mut remap = vec![u32::MAX; mesh.positions.len()];
    let mut small = makehuman::SkinnedMesh {
        positions: Vec::new(),
        normals: Vec::new(),
        indices: Vec::new(),
        joints: Vec::new(),
        weights: Vec::new(),
    };
    for triangle in mesh.indices.chunks(3).step_by(64) {
        for &v in triangle {
            let v = v as usize;
            if remap[v] == u32::MAX {
                remap[v] = small.positions.len() as u32;
                small.positions.push(mesh.positions[v]);
                small.normals.push(mesh.normals[v]);
                small.joints.push(mesh.joints[v]);
                small.weights.push(mesh.weights[v]);
            }
            small.indices.push(remap[v]);
        }
    }
    slim.mesh = small;
    let character = makehuman::glb_bytes(
        &[makehuman::Instance {
            character: &slim,
            label: "slim".into(),
            offset: glam::Vec3::ZERO,
            animation: None,
        }],
        "",
    )
    .unwrap();
    let animated = fuzzing::animated_glb(&slim, 8);
    (character, animated)
}

/// The seed files of every target, from the project's own files.
fn seeds() -> Vec<(&'static str, &'static str, Vec<u8>)> {
    let root = fuzzing::source_root();
    let read = |p: &str| std::fs::read(root.join(p)).unwrap();
    let take = fuzzing::short_cmu_take().as_bytes().to_vec();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&take).unwrap();
    let gz = gz.finish().unwrap();
    let (character, clip) = small_slim_glbs();
    vec![
        ("bvh_text", "seed-005_01-short.bvh", take),
        ("bvh_gzip", "seed-005_01-short.bvh.gz", gz),
        ("glb_character", "seed-slim-small.glb", character),
        ("gltf_clip", "seed-slim-small-005_01.glb", clip),
        (
            "mapping_toml",
            "seed-cmu.toml",
            read("crates/motion-data/mappings/cmu.toml"),
        ),
        (
            "mapping_toml",
            "seed-bandai.toml",
            read("crates/motion-data/mappings/bandai.toml"),
        ),
        (
            "character_spec_toml",
            "seed-characters.toml",
            read("fixtures/characters/characters.toml"),
        ),
        (
            "dataset_spec_toml",
            "seed-all.toml",
            read("datasets/all.toml"),
        ),
        (
            "checkpoint_config",
            "seed-one-radius.json",
            read("models/one-radius/config.json"),
        ),
        (
            "http_head",
            "seed-get.txt",
            b"GET /clip.glb?v=1 HTTP/1.1\r\nHost: 127.0.0.1:8080\r\nUser-Agent: Mozilla/5.0\r\nAccept: */*\r\n\r\n".to_vec(),
        ),
    ]
}

#[test]
fn the_seed_files_are_what_the_fixtures_give() {
    let write = std::env::var_os("WRITE_FUZZ_SEEDS").is_some();
    let mut stale = Vec::new();
    for (target, name, bytes) in seeds() {
        // Every seed reads cleanly through its own target's first reader.
        assert_eq!(fuzzing::run(target, &bytes), Some(true), "{target}/{name}");
        let path = fuzz_dir().join("corpus").join(target).join(name);
        if write {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, &bytes).unwrap();
        } else if std::fs::read(&path).ok().as_deref() != Some(&bytes[..]) {
            stale.push(path.display().to_string());
        }
    }
    assert!(
        stale.is_empty(),
        "seed files differ from the fixtures (rewrite them with WRITE_FUZZ_SEEDS=1): {}",
        stale.join(", ")
    );
}

#[test]
fn the_small_seeds_load_as_characters_and_clips() {
    let (character, clip) = small_slim_glbs();
    let path = Path::new("small.glb");
    let document = rig_proxy::read_document(path, &character).unwrap();
    let (loaded, _) = rig_proxy::load_character_from(path, &document, &Default::default()).unwrap();
    assert_eq!(loaded.skeleton.len(), 22);
    assert!(loaded.mesh.positions.len() > 100);
    let (_, read) = motion_data::read_gltf_animation_bytes(path, &clip, None).unwrap();
    assert_eq!(read.rotations.len(), 8);
}

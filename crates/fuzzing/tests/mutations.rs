//! Seeded mutations of real input files, fed through the readers a user's files reach: the BVH
//! reader, the glTF character loader, the animated-glTF clip reader, joint mappings, dataset specs
//! and checkpoint configs. Every mutant must come back as a value or an error, never a panic. The
//! mutations are the kinds a damaged or hostile file has: cut short, lines dropped or repeated,
//! numbers replaced by NaN, huge, negative or garbage, bytes flipped, JSON values swapped for
//! out-of-range indices. A stable-Rust complement to fuzzing, run by the test suite.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use contract::splitmix64;
use serde_json::Value;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Mutants per reader: the counts below times `$MUTATION_ROUNDS` (default 1) for a longer search.
fn rounds(n: usize) -> usize {
    n * std::env::var("MUTATION_ROUNDS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or(1)
        .max(1)
}

struct Gen(u64);

impl Gen {
    fn below(&mut self, n: usize) -> usize {
        (splitmix64(&mut self.0) % n.max(1) as u64) as usize
    }
}

const NUMBERS: [&str; 10] = [
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "0",
    "-0",
    "99999999999",
    "18446744073709551615",
    "x",
];

/// One mutation of a text: a cut, a dropped or repeated line, a number replaced, bytes flipped.
fn mutate_text(text: &str, g: &mut Gen) -> String {
    let lines: Vec<&str> = text.lines().collect();
    match g.below(6) {
        0 => {
            let mut cut = g.below(text.len());
            while !text.is_char_boundary(cut) {
                cut -= 1;
            }
            text[..cut].to_string()
        }
        1 => {
            let k = g.below(lines.len());
            let mut out = lines.clone();
            out.remove(k);
            out.join("\n")
        }
        2 => {
            let k = g.below(lines.len());
            let mut out = lines.clone();
            out.insert(k, lines[k]);
            out.join("\n")
        }
        3 | 4 => {
            // Replace one whitespace-separated field of one line.
            let k = g.below(lines.len());
            let mut fields: Vec<String> = lines[k].split_whitespace().map(String::from).collect();
            if !fields.is_empty() {
                let f = g.below(fields.len());
                fields[f] = NUMBERS[g.below(NUMBERS.len())].to_string();
            }
            let mut out: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
            out[k] = fields.join(" ");
            out.join("\n")
        }
        _ => {
            let mut bytes = text.as_bytes().to_vec();
            for _ in 0..1 + g.below(4) {
                let i = g.below(bytes.len());
                bytes[i] ^= 1 << g.below(7);
            }
            String::from_utf8_lossy(&bytes).into_owned()
        }
    }
}

/// Replaces one value somewhere in a JSON document: an index out of range, a negative or huge
/// number, a wrong type, an emptied array.
fn mutate_json(value: &mut Value, g: &mut Gen) {
    // Collect the paths of every leaf and array, pick one.
    fn walk(v: &Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
        match v {
            Value::Object(map) => {
                for (k, child) in map {
                    path.push(k.clone());
                    walk(child, path, out);
                    path.pop();
                }
            }
            Value::Array(items) => {
                out.push(path.clone());
                for (i, child) in items.iter().enumerate().take(64) {
                    path.push(i.to_string());
                    walk(child, path, out);
                    path.pop();
                }
            }
            _ => out.push(path.clone()),
        }
    }
    let mut paths = Vec::new();
    walk(value, &mut Vec::new(), &mut paths);
    if paths.is_empty() {
        return;
    }
    let path = &paths[g.below(paths.len())];
    let mut target = &mut *value;
    for key in path {
        target = match target {
            Value::Object(map) => map.get_mut(key).unwrap(),
            Value::Array(items) => &mut items[key.parse::<usize>().unwrap()],
            _ => return,
        };
    }
    *target = match g.below(7) {
        0 => Value::from(99_999u64),
        1 => Value::from(-1i64),
        2 => Value::from(1e30),
        3 => Value::from(0u64),
        4 => Value::String("x".into()),
        5 => Value::Array(Vec::new()),
        _ => Value::Null,
    };
}

fn no_panic<T>(what: &str, k: usize, f: impl FnOnce() -> T) {
    if catch_unwind(AssertUnwindSafe(f)).is_err() {
        panic!("{what}: mutant {k} panicked (rerun with this index to see it)");
    }
}

#[test]
fn mutated_bvh_files_never_panic() {
    let take = root().join("fixtures/mocap/cmu/005_01.bvh.gz");
    let bvh = motion_data::Bvh::read(&take).unwrap();
    // A shorter real take: the hierarchy and the first frames of 005_01.
    let text = bvh.to_text();
    let keep: Vec<&str> = text
        .lines()
        .take(
            text.lines()
                .position(|l| l.starts_with("Frame Time"))
                .unwrap()
                + 30,
        )
        .collect();
    let mut short = keep
        .join("\n")
        .replace(&format!("Frames: {}", bvh.frames.len()), "Frames: 29");
    short.push('\n');
    assert!(motion_data::Bvh::parse(&short, Path::new("short.bvh")).is_ok());
    let character = {
        let (c, _) = rig_proxy::load_character(
            &root().join("fixtures/characters/slim.glb"),
            &Default::default(),
        )
        .unwrap();
        motion_data::canonicalize_character(&c, None).unwrap()
    };
    let mut g = Gen(17);
    for k in 0..rounds(600) {
        let mutant = mutate_text(&short, &mut g);
        no_panic("BVH", k, || {
            if let Ok(parsed) = motion_data::Bvh::parse(&mutant, Path::new("mutant.bvh")) {
                // What parses goes on through retargeting, as the dataset build and predict do.
                let _ = motion_data::retarget(
                    &parsed,
                    Path::new("mutant.bvh"),
                    &motion_data::JointMap::cmu(),
                    &character.skeleton,
                );
            }
        });
    }
}

/// The fixture's JSON and binary chunk, and a GLB writer for mutants.
fn glb_parts() -> (Value, Vec<u8>) {
    let bytes = std::fs::read(root().join("fixtures/characters/slim.glb")).unwrap();
    let glb = gltf::Glb::from_slice(&bytes).unwrap();
    (
        serde_json::from_slice(&glb.json).unwrap(),
        glb.bin.unwrap().into_owned(),
    )
}

fn glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    contract::glb_container(&serde_json::to_vec(json).unwrap(), bin)
}

#[test]
fn mutated_gltf_characters_never_panic() {
    let (json, bin) = glb_parts();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mutant.glb");
    let mut g = Gen(29);
    for k in 0..rounds(300) {
        let bytes = if k % 5 == 4 {
            // Raw damage: flipped bytes anywhere, or a cut.
            let mut bytes = glb(&json, &bin);
            if g.below(2) == 0 {
                bytes.truncate(g.below(bytes.len()));
            } else {
                for _ in 0..8 {
                    let i = g.below(bytes.len());
                    bytes[i] ^= 1 << g.below(8);
                }
            }
            bytes
        } else {
            let mut mutant = json.clone();
            for _ in 0..1 + g.below(3) {
                mutate_json(&mut mutant, &mut g);
            }
            glb(&mutant, &bin)
        };
        std::fs::write(&path, &bytes).unwrap();
        no_panic("glTF character", k, || {
            if let Ok((character, _)) = rig_proxy::load_character(&path, &Default::default()) {
                let _ = rig_proxy::fit_proxies(&character);
                let _ = motion_data::canonicalize_character(&character, None);
            }
        });
    }
}

#[test]
fn mutated_animated_gltf_clips_never_panic() {
    // An animated GLB made by the project: the slim body with a few frames of 005_01.
    let (slim, _) = rig_proxy::load_character(
        &root().join("fixtures/characters/slim.glb"),
        &Default::default(),
    )
    .unwrap();
    let slim = motion_data::canonicalize_character(&slim, None).unwrap();
    let bytes = fuzzing::animated_glb(&slim, 8);
    let glb_file = gltf::Glb::from_slice(&bytes).unwrap();
    let json: Value = serde_json::from_slice(&glb_file.json).unwrap();
    let bin = glb_file.bin.unwrap().into_owned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("clip.glb");
    std::fs::write(&path, glb(&json, &bin)).unwrap();
    assert!(motion_data::read_gltf_animation(&path, None).is_ok());
    let mut g = Gen(41);
    for k in 0..rounds(200) {
        let mut mutant = json.clone();
        mutate_json(&mut mutant, &mut g);
        std::fs::write(&path, glb(&mutant, &bin)).unwrap();
        no_panic("animated glTF", k, || {
            let _ = motion_data::read_gltf_animation(&path, None);
        });
    }
}

#[test]
fn mutated_mappings_specs_and_checkpoint_configs_never_panic() {
    let mapping =
        std::fs::read_to_string(root().join("crates/motion-data/mappings/bandai.toml")).unwrap();
    let mut g = Gen(53);
    for k in 0..rounds(300) {
        let mutant = mutate_text(&mapping, &mut g);
        no_panic("mapping", k, || {
            let _ = motion_data::JointMap::parse(&mutant, Path::new("mutant.toml"));
        });
    }
    let config: Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("models/one-radius/config.json")).unwrap(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        root().join("models/one-radius").join(model::WEIGHTS_FILE),
        dir.path().join(model::WEIGHTS_FILE),
    )
    .unwrap();
    for k in 0..rounds(150) {
        let mut mutant = config.clone();
        mutate_json(&mut mutant, &mut g);
        std::fs::write(
            dir.path().join(model::CONFIG_FILE),
            serde_json::to_vec(&mutant).unwrap(),
        )
        .unwrap();
        no_panic("checkpoint config", k, || {
            if let Ok(model) = model::Model::load(dir.path(), &candle_core::Device::Cpu) {
                // A model that loads must also predict one window without panicking.
                let _ = fuzzing::predict_one_window(&model);
            }
        });
    }
}

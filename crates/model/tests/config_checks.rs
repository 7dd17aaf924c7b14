//! A damaged or hand-edited checkpoint config is refused where it is read, naming the file and
//! the field, instead of a panic or garbage later; absurd sizes are refused before allocating.

use std::path::Path;

fn shipped() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/one-radius")
}

/// A copy of the shipped checkpoint with its config.json edited by `edit`.
fn edited(edit: impl Fn(&mut serde_json::Value)) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for file in [model::WEIGHTS_FILE, model::CONFIG_FILE] {
        std::fs::copy(shipped().join(file), dir.path().join(file)).unwrap();
    }
    let path = dir.path().join(model::CONFIG_FILE);
    let mut config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut config);
    std::fs::write(&path, serde_json::to_string(&config).unwrap()).unwrap();
    dir
}

fn refused(dir: &Path, expected: &str) {
    match model::Model::load(dir, &candle_core::Device::Cpu) {
        Ok(_) => panic!("loaded"),
        Err(err) => {
            let message = err.to_string();
            assert!(
                message.contains("config.json") && message.contains(expected),
                "{message}"
            );
        }
    }
}

#[test]
fn the_shipped_config_is_sound() {
    let dir = edited(|_| {});
    assert!(model::Model::load(dir.path(), &candle_core::Device::Cpu).is_ok());
}

#[test]
fn short_lists_and_bad_statistics_are_named() {
    let dir = edited(|c| c["morphology_range"]["lengths_min_m"] = serde_json::json!([]));
    refused(dir.path(), "morphology_range.lengths_min_m has 0 values");
    let dir = edited(|c| {
        let std = c["normalisation"]["frame_std"].as_array_mut().unwrap();
        std[0] = serde_json::json!(0.0);
    });
    refused(dir.path(), "standard deviation is not positive");
    let dir = edited(|c| {
        c["normalisation"]["frame_mean"]
            .as_array_mut()
            .unwrap()
            .pop();
    });
    refused(dir.path(), "normalisation.frame_mean has");
}

#[test]
fn absurd_sizes_are_refused_before_allocating() {
    let dir = edited(|c| c["model"]["d_model"] = serde_json::json!(1_000_000_000u64));
    refused(dir.path(), "d_model 1000000000");
    let dir = edited(|c| c["model"]["n_heads"] = serde_json::json!(7));
    refused(dir.path(), "n_heads 7");
}

#[test]
fn a_weight_file_with_nan_values_is_refused() {
    let dir = edited(|_| {});
    let path = dir.path().join(model::WEIGHTS_FILE);
    let tensors = candle_core::safetensors::load(&path, &candle_core::Device::Cpu).unwrap();
    let mut tensors: Vec<(String, candle_core::Tensor)> = tensors.into_iter().collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let (name, first) = tensors[0].clone();
    let mut values = first.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    values[0] = f32::NAN;
    tensors[0].1 =
        candle_core::Tensor::from_vec(values, first.shape(), &candle_core::Device::Cpu).unwrap();
    candle_core::safetensors::save(&tensors.into_iter().collect(), &path).unwrap();
    match model::Model::load(dir.path(), &candle_core::Device::Cpu) {
        Ok(_) => panic!("loaded NaN weights"),
        Err(err) => {
            let message = err.to_string();
            assert!(
                message.contains("model.safetensors") && message.contains(&name),
                "{message}"
            );
        }
    }
}

//! Checkpoints (`model.safetensors` + `config.json`), loading, and prediction.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};
use tokens::{Normalisation, Sample, TokenConfig, WINDOW};

use crate::encoder::{loss_weight_tensor, masked_l1, BatchTensors, Config, Encoder, Mode};
use crate::Error;

/// File name of the weights in a checkpoint folder.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// File name of the configuration in a checkpoint folder.
pub const CONFIG_FILE: &str = "config.json";

/// Everything besides the weights that a saved model needs: `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    /// Architecture and token design.
    pub model: Config,
    /// Normalisation statistics of the training split.
    pub normalisation: Normalisation,
    /// Joint names, in the dataset's order.
    pub joint_names: Vec<String>,
    /// Joint depths (edges from the root), for the loss weights.
    pub joint_depths: Vec<usize>,
    /// Name of the dataset it was trained on (its variant, e.g. `morph`).
    pub dataset: String,
    /// The training seed.
    pub seed: u64,
    /// Per joint, the smallest and largest bone length and radius among the training characters,
    /// so a prediction can say when a character lies outside what the model has seen.
    #[serde(default)]
    pub morphology_range: Option<MorphologyRange>,
    /// The data protocol of the training data (motion-data's `DataProtocol`: 2 for the canonical
    /// roll), absent for v1. A clip must be retargeted the same way to be predicted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_protocol: Option<u32>,
}

/// Per-joint ranges of the training characters' morphology (metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MorphologyRange {
    /// Smallest bone length per joint.
    pub lengths_min_m: Vec<f32>,
    /// Largest bone length per joint.
    pub lengths_max_m: Vec<f32>,
    /// Smallest radius per joint.
    pub radii_min_m: Vec<f32>,
    /// Largest radius per joint.
    pub radii_max_m: Vec<f32>,
}

impl MorphologyRange {
    /// The range over these characters' `(lengths, radii)`.
    pub fn of(characters: &[(&[f32], &[f32])]) -> Option<MorphologyRange> {
        let n = characters.first()?.0.len();
        let column = |radii: bool, j: usize| {
            characters
                .iter()
                .map(move |c| if radii { c.1[j] } else { c.0[j] })
        };
        let min = |radii: bool| {
            (0..n)
                .map(|j| column(radii, j).fold(f32::INFINITY, f32::min))
                .collect()
        };
        let max = |radii: bool| {
            (0..n)
                .map(|j| column(radii, j).fold(f32::NEG_INFINITY, f32::max))
                .collect()
        };
        Some(MorphologyRange {
            lengths_min_m: min(false),
            lengths_max_m: max(false),
            radii_min_m: min(true),
            radii_max_m: max(true),
        })
    }
}

impl CheckpointConfig {
    /// Checks that every per-joint list has the model's joint count and every statistic is finite
    /// (standard deviations positive), so that a hand-edited or damaged `config.json` is refused
    /// where it is read instead of producing garbage or a panic later.
    pub fn validate(&self) -> std::result::Result<(), String> {
        self.model.validate()?;
        let n = self.model.n_joints;
        let width = tokens::frame_values_width(n);
        let mut problems = Vec::new();
        let mut sized = |name: &str, len: usize, want: usize| {
            if len != want {
                problems.push(format!("{name} has {len} values, the model needs {want}"));
            }
        };
        sized("joint_names", self.joint_names.len(), n);
        sized("joint_depths", self.joint_depths.len(), n);
        let norm = &self.normalisation;
        sized("normalisation.frame_mean", norm.frame_mean.len(), width);
        sized("normalisation.frame_std", norm.frame_std.len(), width);
        sized("normalisation.morph_mean", norm.morph_mean.len(), 2 * n);
        sized("normalisation.morph_std", norm.morph_std.len(), 2 * n);
        if let Some(range) = &self.morphology_range {
            sized(
                "morphology_range.lengths_min_m",
                range.lengths_min_m.len(),
                n,
            );
            sized(
                "morphology_range.lengths_max_m",
                range.lengths_max_m.len(),
                n,
            );
            sized("morphology_range.radii_min_m", range.radii_min_m.len(), n);
            sized("morphology_range.radii_max_m", range.radii_max_m.len(), n);
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        let positive = |v: &[f32]| v.iter().all(|x| x.is_finite() && *x > 0.0);
        if !finite(&norm.frame_mean) || !finite(&norm.morph_mean) {
            problems.push("a normalisation mean is not finite".into());
        }
        if !positive(&norm.frame_std) || !positive(&norm.morph_std) {
            problems.push("a normalisation standard deviation is not positive and finite".into());
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems.join("; "))
        }
    }

    /// Errors unless the checkpoint fits a dataset with these joints (and, if given, this design).
    pub fn check_compatible(
        &self,
        joint_names: &[String],
        tokens: Option<TokenConfig>,
    ) -> Result<(), Error> {
        if self.joint_names != joint_names {
            return Err(Error::Mismatch(format!(
                "the checkpoint has {} joints ({}), the dataset {} ({})",
                self.joint_names.len(),
                self.joint_names.join(", "),
                joint_names.len(),
                joint_names.join(", ")
            )));
        }
        if let Some(tokens) = tokens {
            if tokens != self.model.tokens {
                return Err(Error::Mismatch(format!(
                    "the checkpoint is '{}' but '{}' was asked for",
                    self.model.tokens.name(),
                    tokens.name()
                )));
            }
        }
        Ok(())
    }
}

/// A predicted window: the observed frames copied from the input, the masked frames predicted.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    /// `[40, J, 3]` Euler angles, radians.
    pub euler: Vec<f32>,
    /// `[40, 3]` root positions, metres.
    pub root: Vec<f32>,
}

/// A trained model, ready to predict.
pub struct Model {
    /// The saved configuration.
    pub config: CheckpointConfig,
    encoder: Encoder,
    device: Device,
}

/// The largest weight magnitude a checkpoint may hold (trained weights stay below 100).
const MAX_WEIGHT: f32 = 1e6;

impl Model {
    /// Loads a checkpoint folder (`model.safetensors` + `config.json`) onto `device`.
    pub fn load(dir: &Path, device: &Device) -> Result<Model, Error> {
        let config = read_config(dir)?;
        let weights = dir.join(WEIGHTS_FILE);
        let tensors = read_tensors(&weights, device)?;
        Model::from_tensors(config, tensors, device, &weights)
    }

    /// A model of a checked config and its weights already read (`weights` names their file in
    /// errors): refuses non-finite weights and weights that do not fit the config.
    pub fn from_tensors(
        config: CheckpointConfig,
        tensors: BTreeMap<String, Tensor>,
        device: &Device,
        weights: &Path,
    ) -> Result<Model, Error> {
        let refuse = |problem: String| Error::Checkpoint {
            path: weights.to_path_buf(),
            problem,
        };
        // Every weight the config's model has, and no other: a weight the model would not read
        // (a third layer under `n_layers: 2`) means the file and config.json disagree.
        let expected = {
            let varmap = candle_nn::VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu);
            Encoder::new(&config.model, vb)
                .map_err(|err| refuse(format!("config.json describes no model: {err}")))?;
            let data = varmap
                .data()
                .lock()
                .expect("a fresh VarMap is not poisoned");
            data.iter()
                .map(|(name, var)| (name.clone(), var.dims().to_vec()))
                .collect::<BTreeMap<String, Vec<usize>>>()
        };
        if let Some(name) = tensors.keys().find(|name| !expected.contains_key(*name)) {
            return Err(refuse(format!(
                "weight '{name}' is not part of the model config.json describes ({} layers, {}):                  the file and the config disagree",
                config.model.n_layers,
                config.model.tokens.name()
            )));
        }
        for (name, tensor) in &tensors {
            if tensor.dtype() != candle_core::DType::F32 {
                return Err(refuse(format!(
                    "weight '{name}' is stored as {:?}; the model's weights are F32",
                    tensor.dtype()
                )));
            }
            if let Some(dims) = expected.get(name).filter(|dims| *dims != tensor.dims()) {
                return Err(refuse(format!(
                    "weight '{name}' has shape {:?}; config.json's model needs {dims:?}",
                    tensor.dims()
                )));
            }
        }
        // A damaged weight file predicts NaN everywhere: refuse it where it is read. Trained
        // weights stay far below 1e6; beyond it the products overflow.
        for (name, tensor) in &tensors {
            let finite = tensor
                .flatten_all()
                .and_then(|t| t.to_dtype(candle_core::DType::F32))
                .and_then(|t| t.to_vec1::<f32>())
                .map(|v| v.iter().all(|x| x.is_finite() && x.abs() <= MAX_WEIGHT))
                .unwrap_or(false);
            if !finite {
                return Err(refuse(format!(
                    "weight '{name}' holds values that are not finite numbers or beyond \
                     {MAX_WEIGHT:e} in magnitude"
                )));
            }
        }
        let vb = VarBuilder::from_tensors(
            tensors.into_iter().collect(),
            candle_core::DType::F32,
            device,
        );
        let encoder = Encoder::new(&config.model, vb).map_err(|err| Error::Checkpoint {
            path: weights.to_path_buf(),
            problem: format!("weights do not fit config.json: {err}"),
        })?;
        Model::from_parts(config, encoder, device.clone())
    }

    /// Builds a model from parts (used by the trainer).
    pub fn from_parts(
        config: CheckpointConfig,
        mut encoder: Encoder,
        device: Device,
    ) -> Result<Model, Error> {
        encoder.freeze()?;
        Ok(Model {
            config,
            encoder,
            device,
        })
    }

    /// The encoder.
    pub fn encoder(&self) -> &Encoder {
        &self.encoder
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Predicts the masked frames of each sample (batches of 64).
    pub fn predict(&self, samples: &[Sample]) -> Result<Vec<Prediction>, Error> {
        predict(&self.encoder, &self.config, &self.device, samples)
    }

    /// The training loss (without dropout) averaged over `samples`.
    pub fn loss(&self, samples: &[Sample]) -> Result<f32, Error> {
        loss(&self.encoder, &self.config, &self.device, samples)
    }

    /// Normalised outputs `[B, 40, D]` for a prepared batch (what the benchmarks time): the
    /// observed frames as given, the masked frames predicted.
    pub fn forward(&self, batch: &BatchTensors) -> Result<Tensor, Error> {
        Ok(self.encoder.forward(batch, Mode::Predict)?)
    }
}

/// Samples per inference batch.
const PREDICT_BATCH: usize = 64;

/// Predicts the masked frames of each sample with `encoder` under `config`'s tokens and
/// normalisation (batches of 64); the observed frames are the sample's own. (What
/// [`Model::predict`] does, for an encoder in training.)
pub fn predict(
    encoder: &Encoder,
    config: &CheckpointConfig,
    device: &Device,
    samples: &[Sample],
) -> Result<Vec<Prediction>, Error> {
    let n_joints = config.model.n_joints;
    let width = tokens::frame_values_width(n_joints);
    let mut out = Vec::with_capacity(samples.len());
    for chunk in samples.chunks(PREDICT_BATCH) {
        let batch = tokens::make_batch(config.model.tokens, &config.normalisation, chunk)?;
        let tensors = BatchTensors::new(&batch, device)?;
        let mut values = encoder
            .forward(&tensors, Mode::Predict)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        config.normalisation.denormalise_frames(&mut values);
        for (sample_idx, sample) in chunk.iter().enumerate() {
            let predicted = &values[sample_idx * WINDOW * width..(sample_idx + 1) * WINDOW * width];
            let (mut euler, mut root) = tokens::frame_values_to_motion_turned(
                predicted,
                n_joints,
                batch.root_anchors[sample_idx],
                batch.headings[sample_idx],
            );
            for frame in (0..WINDOW).filter(|&f| !tokens::is_masked(f)) {
                let e = frame * n_joints * 3..(frame + 1) * n_joints * 3;
                euler[e.clone()].copy_from_slice(&sample.euler[e]);
                root[frame * 3..frame * 3 + 3]
                    .copy_from_slice(&sample.root[frame * 3..frame * 3 + 3]);
            }
            if !euler.iter().chain(&root).all(|v| v.is_finite()) {
                return Err(Error::NotFinite { window: out.len() });
            }
            out.push(Prediction { euler, root });
        }
    }
    Ok(out)
}

/// The paper's loss (without dropout) of `encoder` averaged over `samples` (NaN when there are
/// none). (What [`Model::loss`] does, for an encoder in training.)
pub fn loss(
    encoder: &Encoder,
    config: &CheckpointConfig,
    device: &Device,
    samples: &[Sample],
) -> Result<f32, Error> {
    if samples.is_empty() {
        return Ok(f32::NAN);
    }
    let weights = loss_weight_tensor(
        &config.joint_depths,
        &config.normalisation.frame_std,
        device,
    )?;
    let mut total = 0.0f64;
    for chunk in samples.chunks(PREDICT_BATCH) {
        let batch = tokens::make_batch(config.model.tokens, &config.normalisation, chunk)?;
        let tensors = BatchTensors::new(&batch, device)?;
        let predicted = encoder.forward(&tensors, Mode::Predict)?;
        let value = masked_l1(&predicted, &tensors.targets, &weights)?.to_scalar::<f32>()?;
        total += value as f64 * chunk.len() as f64;
    }
    Ok((total / samples.len() as f64) as f32)
}

/// Reads and checks the `config.json` of checkpoint folder `dir`.
pub fn read_config(dir: &Path) -> Result<CheckpointConfig, Error> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
        path: path.clone(),
        source,
    })?;
    CheckpointConfig::parse(&text, &path)
}

impl CheckpointConfig {
    /// Parses and validates a checkpoint's `config.json` text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, Error> {
        let config: CheckpointConfig =
            serde_json::from_str(text).map_err(|err| Error::Checkpoint {
                path: path.to_path_buf(),
                problem: format!("not a model config: {err}"),
            })?;
        config.validate().map_err(|problem| Error::Checkpoint {
            path: path.to_path_buf(),
            problem,
        })?;
        Ok(config)
    }
}

/// Reads a safetensors weight file onto `device`.
pub fn read_tensors(path: &Path, device: &Device) -> Result<BTreeMap<String, Tensor>, Error> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let tensors =
        candle_core::safetensors::load_buffer(&bytes, device).map_err(|err| Error::Checkpoint {
            path: path.to_path_buf(),
            problem: format!("not a safetensors file: {err}"),
        })?;
    Ok(tensors.into_iter().collect())
}

/// Writes f32 tensors as safetensors, atomically.
pub fn write_tensors(path: &Path, tensors: &BTreeMap<String, Tensor>) -> Result<(), Error> {
    let mut data = Vec::with_capacity(tensors.len());
    for (name, tensor) in tensors {
        let values = tensor.flatten_all()?.to_vec1::<f32>()?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        data.push((name.clone(), tensor.dims().to_vec(), bytes));
    }
    let views = data
        .iter()
        .map(|(name, shape, bytes)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes)
                .map(|view| (name.clone(), view))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|err| Error::Checkpoint {
            path: path.to_path_buf(),
            problem: format!("cannot serialise: {err}"),
        })?;
    let bytes = safetensors::serialize(views, None).map_err(|err| Error::Checkpoint {
        path: path.to_path_buf(),
        problem: format!("cannot serialise: {err}"),
    })?;
    contract::write_atomically(path, &bytes)?;
    Ok(())
}

/// Writes a JSON value atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), Error> {
    let text = serde_json::to_vec_pretty(value).map_err(|err| Error::Checkpoint {
        path: path.to_path_buf(),
        problem: format!("cannot serialise: {err}"),
    })?;
    contract::write_atomically(path, &text)?;
    Ok(())
}

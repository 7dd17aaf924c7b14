//! Dataset spec files (`inbetween dataset --spec FILE`): the sources of a dataset, each a folder
//! of takes and the joint mapping that reads them, and the build settings.

use std::path::{Path, PathBuf};

use crate::{BuildConfig, Error, Layout};

/// A dataset spec file.
#[derive(serde::Deserialize, Debug)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    /// Seed of the per-source take split.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Share of each source's takes in the test split.
    #[serde(default = "default_test_fraction")]
    pub test_fraction: f32,
    /// Output frame rate.
    #[serde(default = "default_fps")]
    pub fps: f32,
    /// Stride of training windows (frames).
    #[serde(default = "default_stride")]
    pub train_stride: usize,
    /// Storage of the motion (`sequences` or `windows`).
    #[serde(default = "default_layout")]
    pub layout: Layout,
    /// Data protocol: 1 (the default; each bone keeps the source rig's roll) or 2 (the canonical
    /// roll, exact rates: [`crate::DataProtocol`]). Every table made before v2 reproduces under v1.
    #[serde(default)]
    pub protocol: crate::DataProtocol,
    /// Which bodies each take goes to (`[bodies]`: `per_take`, `test_prefix`); absent: every
    /// take on every body.
    #[serde(default)]
    pub bodies: crate::BodyPlan,
    /// The sources, in order.
    pub source: Vec<SpecSource>,
}

/// One source of a spec.
#[derive(serde::Deserialize, Debug)]
#[serde(deny_unknown_fields)]
pub struct SpecSource {
    /// Name recorded per take in the manifest.
    pub name: String,
    /// Folder of takes, relative to the mocap root (or absolute).
    pub folder: PathBuf,
    /// A shipped mapping (`cmu`, `bandai`, `mixamo`, `lafan1`) or a TOML file relative to the spec.
    pub mapping: String,
}

fn default_seed() -> u64 {
    BuildConfig::default().seed
}
fn default_test_fraction() -> f32 {
    BuildConfig::default().test_fraction
}
fn default_fps() -> f32 {
    BuildConfig::default().fps
}
fn default_stride() -> usize {
    BuildConfig::default().train_stride
}
fn default_layout() -> Layout {
    Layout::Sequences
}

fn spec_error(path: &Path, problem: impl Into<String>) -> Error {
    Error::Motion {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

impl DatasetSpec {
    /// Reads a spec file, with errors naming it.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let bytes = contract::read_regular_file(path, contract::limits::MAX_INPUT_BYTES)
            .map_err(|e| spec_error(path, format!("cannot read the dataset spec: {e}")))?;
        let text = String::from_utf8(bytes)
            .map_err(|_| spec_error(path, "the dataset spec is not UTF-8 text"))?;
        Self::parse(&text, path)
    }

    /// Parses and checks a spec's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, Error> {
        let spec: DatasetSpec = toml::from_str(text)
            .map_err(|e| spec_error(path, format!("the dataset spec is malformed: {e}")))?;
        if spec.source.is_empty() {
            return Err(spec_error(path, "the dataset spec lists no [[source]]"));
        }
        let mut names: Vec<&str> = spec.source.iter().map(|s| s.name.as_str()).collect();
        names.sort();
        names.dedup();
        if names.len() != spec.source.len() {
            return Err(spec_error(path, "dataset spec: two sources share a name"));
        }
        if spec.train_stride == 0
            || !contract::limits::FPS_RANGE.contains(&(spec.fps as f64))
            || !(0.0..1.0).contains(&spec.test_fraction)
        {
            return Err(spec_error(
                path,
                format!(
                    "dataset spec: train_stride must be positive, fps within {} to {} (the \
                     model's windows are at 30) and test_fraction in [0, 1); it has {}, {} and {}",
                    contract::limits::FPS_RANGE.start(),
                    contract::limits::FPS_RANGE.end(),
                    spec.train_stride,
                    spec.fps,
                    spec.test_fraction
                ),
            ));
        }
        Ok(spec)
    }
}

//! The windowed dataset on disk: `dataset.safetensors` plus `manifest.json`.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{DataProtocol, Error};

/// Frames per window (`contract::WINDOW`).
pub use contract::WINDOW;

/// The Euler convention of `euler`: `q = Ry(e[0]) * Rx(e[1]) * Rz(e[2])` (glam `EulerRot::YXZ`),
/// radians, relative to the character's rest pose, unwrapped along time.
pub const EULER_ORDER: &str = "YXZ";

/// A joint of the dataset's skeleton.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointInfo {
    /// Canonical joint name.
    pub name: String,
    /// Parent index (`null` for the root).
    pub parent: Option<usize>,
    /// Edges from the root.
    pub depth: usize,
}

/// A character's morphology and rest skeleton.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CharacterInfo {
    /// Character name.
    pub name: String,
    /// Bone (proxy segment) lengths per joint, metres.
    pub bone_lengths_m: Vec<f32>,
    /// Proxy cylinder radii per joint (the paper's max distance), metres.
    pub radii_m: Vec<f32>,
    /// Robust p95 radii per joint, metres.
    pub radii_p95_m: Vec<f32>,
    /// Rest offset of each joint from its parent (the root's: its rest position), metres.
    pub rest_offsets_m: Vec<[f32; 3]>,
}

/// Which side of the split a take is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training takes.
    Train,
    /// Test takes.
    Test,
}

/// One source take.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TakeInfo {
    /// Name of the source it came from (a dataset spec's source; empty for a one-folder build).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub source: String,
    /// Content of the take where the source names it (Bandai-Namco: `walk`, `wave-left-hand`...).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub content: String,
    /// Style of the take where the source names it (`normal`, `elderly`...).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub style: String,
    /// File name of the take (e.g. `005_02.bvh.gz`).
    pub file: String,
    /// Take id (e.g. `005_02`).
    pub id: String,
    /// Description from the source index.
    pub description: String,
    /// Its side of the split.
    pub split: Split,
    /// Frames after resampling.
    pub frames: usize,
}

/// Self-collision correction statistics of one character.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CorrectionStats {
    /// Character name.
    pub character: String,
    /// Frames examined.
    pub frames: usize,
    /// Share of frames where a correction was applied.
    pub share_corrected: f32,
    /// Mean correction angle over corrected joint-frames, degrees.
    pub mean_angle_deg: f32,
    /// Largest correction angle, degrees.
    pub max_angle_deg: f32,
    /// Largest penetration before correction, metres.
    pub max_penetration_before_m: f32,
    /// Largest penetration remaining after correction, metres.
    pub max_penetration_after_m: f32,
}

/// `manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Dataset variant (`plain` or `morph`).
    pub variant: String,
    /// The skeleton shared by all characters.
    pub joints: Vec<JointInfo>,
    /// The characters, indexed by the `character` tensor.
    pub characters: Vec<CharacterInfo>,
    /// The takes, indexed by the `take` tensor.
    pub takes: Vec<TakeInfo>,
    /// Frames per second.
    pub fps: f32,
    /// Frames per window.
    pub window: usize,
    /// Stride between training windows (frames; they overlap).
    pub train_stride: usize,
    /// Stride between test windows (frames; equal to the window, no overlap).
    pub test_stride: usize,
    /// Euler convention, see [`EULER_ORDER`].
    pub euler_order: String,
    /// Seed of the take split.
    pub seed: u64,
    /// Correction statistics per character (empty for `plain`).
    pub correction: Vec<CorrectionStats>,
    /// How the tensors hold the motion: `windows` (the default: every window's frames, re-wrapped)
    /// or `sequences` (every take-character sequence's frames once; windows cut when read).
    #[serde(default, skip_serializing_if = "Layout::is_windows")]
    pub layout: Layout,
    /// The data protocol it was built under (absent in v1 manifests).
    #[serde(default, skip_serializing_if = "DataProtocol::is_v1")]
    pub protocol: DataProtocol,
    /// Which bodies each take was retargeted to (absent: every take on every body).
    #[serde(default, skip_serializing_if = "crate::BodyPlan::is_all")]
    pub bodies: crate::BodyPlan,
    /// The build that wrote this folder and its sibling variants (a hash of their content): a
    /// reader refuses a folder whose sibling (`../plain` beside `../morph`) names another build, as
    /// an interrupted swap of the folders would leave. Absent in folders written one by one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub build: Option<String>,
}

/// How a dataset's tensors hold the motion.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `euler [N, 40, J, 3]`, `root [N, 40, 3]`: each window stored whole, its angles re-wrapped
    /// so that its first frame lies in (-pi, pi].
    #[default]
    Windows,
    /// `euler [F, J, 3]`, `root [F, 3]`: the frames of every take-character sequence once, angles
    /// unwrapped along the take; `frame [N]` is each window's first frame in them. A window read
    /// with [`Dataset::wrapped_window`] is re-wrapped exactly as the windows layout stores it.
    Sequences,
}

impl Layout {
    fn is_windows(&self) -> bool {
        *self == Layout::Windows
    }
}

impl Manifest {
    /// Index of the character called `name`, or an error message that lists the characters.
    pub fn character_index(&self, name: &str) -> Result<usize, String> {
        self.characters
            .iter()
            .position(|c| c.name == name)
            .ok_or_else(|| {
                format!(
                    "no character '{name}' in the dataset (it has {})",
                    self.characters
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })
    }
}

/// A dataset in memory. Tensors are row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// The manifest.
    pub manifest: Manifest,
    /// `[N, 40, J, 3]` Euler angles, radians (see [`EULER_ORDER`]).
    pub euler: Vec<f32>,
    /// `[N, 40, 3]` root position, metres.
    pub root: Vec<f32>,
    /// `[N]` character index.
    pub character: Vec<u32>,
    /// `[N]` take index.
    pub take: Vec<u32>,
    /// `[N]` first frame of the window in the take.
    pub start: Vec<u32>,
    /// `[N]` first frame of the window in `euler` / `root` (sequence layout; empty otherwise).
    pub frame: Vec<u32>,
    /// The take-body sequences a windows-layout dataset was cut from, where it was read with
    /// [`Dataset::materialise_keeping_sequences`]: what [`Dataset::window_at_rate`] reads.
    pub sequences: Option<std::sync::Arc<Sequences>>,
}

/// The frames of every take-body sequence once (as the sequences layout stores them), kept
/// beside the windows cut from them.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequences {
    /// `[F, J, 3]` Euler angles, unwrapped along each take.
    pub euler: Vec<f32>,
    /// `[F, 3]` root positions.
    pub root: Vec<f32>,
    /// `[N]` first frame of each window in them.
    pub frame: Vec<u32>,
}

impl Dataset {
    /// Number of windows.
    pub fn n_windows(&self) -> usize {
        self.character.len()
    }

    /// Number of joints.
    pub fn n_joints(&self) -> usize {
        self.manifest.joints.len()
    }

    /// The split side of a window.
    pub fn split_of(&self, window_idx: usize) -> Split {
        self.manifest.takes[self.take[window_idx] as usize].split
    }

    /// Euler angles of one window, `[40, J, 3]`, as stored: in the sequence layout the take's
    /// unwrapped angles, which may lie whole turns away from (-pi, pi] (see
    /// [`Dataset::wrapped_window`]).
    pub fn window_euler(&self, window_idx: usize) -> &[f32] {
        let size = WINDOW * self.n_joints() * 3;
        let first = self.first_frame(window_idx) * self.n_joints() * 3;
        &self.euler[first..first + size]
    }

    /// Root positions of one window, `[40, 3]`.
    pub fn window_root(&self, window_idx: usize) -> &[f32] {
        let first = self.first_frame(window_idx) * 3;
        &self.root[first..first + WINDOW * 3]
    }

    fn first_frame(&self, window_idx: usize) -> usize {
        match self.manifest.layout {
            Layout::Windows => window_idx * WINDOW,
            Layout::Sequences => self.frame[window_idx] as usize,
        }
    }

    /// One window's Euler angles (re-wrapped so that its first frame lies in (-pi, pi] per
    /// channel, as the windows layout stores them) and root positions, owned.
    pub fn wrapped_window(&self, window_idx: usize) -> (Vec<f32>, Vec<f32>) {
        let euler = self.window_euler(window_idx);
        let root = self.window_root(window_idx).to_vec();
        match self.manifest.layout {
            Layout::Windows => (euler.to_vec(), root),
            Layout::Sequences => (rewrap_window(euler, self.n_joints() * 3), root),
        }
    }

    /// One window read from its take at `rate` times the speed it was recorded at: frame `i`
    /// of the result is the take's frame `start + rate * i`, each channel interpolated linearly
    /// between the two frames around it (on the take's unwrapped angles, so never across a
    /// wrap), then re-wrapped as [`Dataset::wrapped_window`] does. `rate` is lowered to the
    /// fastest that the take's frames after the window's start allow; the rate used is returned
    /// with the angles (`[40, J, 3]`) and root positions (`[40, 3]`). `None` for a dataset that
    /// keeps no frame outside its windows (the windows layout, unless read with
    /// [`Dataset::materialise_keeping_sequences`]) or a rate that is not a positive number.
    pub fn window_at_rate(
        &self,
        window_idx: usize,
        rate: f32,
    ) -> Option<(Vec<f32>, Vec<f32>, f32)> {
        if !(rate.is_finite() && rate > 0.0) {
            return None;
        }
        let (all_euler, all_root, first) = match (&self.manifest.layout, &self.sequences) {
            (Layout::Sequences, _) => (&self.euler, &self.root, self.frame[window_idx]),
            (Layout::Windows, Some(kept)) => (&kept.euler, &kept.root, kept.frame[window_idx]),
            (Layout::Windows, None) => return None,
        };
        let first = first as usize;
        let take = &self.manifest.takes[self.take[window_idx] as usize];
        // Frames of the sequence from the window's first one on.
        let available = take
            .frames
            .saturating_sub(self.start[window_idx] as usize)
            .min((all_root.len() / 3).saturating_sub(first));
        if available < WINDOW {
            return None;
        }
        let rate = rate.min((available - 1) as f32 / (WINDOW - 1) as f32);
        let width = self.n_joints() * 3;
        let mut euler = Vec::with_capacity(WINDOW * width);
        let mut root = Vec::with_capacity(WINDOW * 3);
        for i in 0..WINDOW {
            let at = rate * i as f32;
            let below = (at.floor() as usize).min(available - 1);
            let above = (below + 1).min(available - 1);
            let t = at - below as f32;
            let mix = |values: &[f32], size: usize, out: &mut Vec<f32>| {
                let a = &values[(first + below) * size..(first + below + 1) * size];
                let b = &values[(first + above) * size..(first + above + 1) * size];
                out.extend(a.iter().zip(b).map(|(a, b)| a + (b - a) * t));
            };
            mix(all_euler, width, &mut euler);
            mix(all_root, 3, &mut root);
        }
        Some((rewrap_window(&euler, width), root, rate))
    }

    /// [`Dataset::materialise`] of every window, keeping the sequences beside the windows so
    /// that [`Dataset::window_at_rate`] can still read frames outside them. A dataset already
    /// in the windows layout is returned as it is.
    pub fn materialise_keeping_sequences(self) -> Dataset {
        if self.manifest.layout.is_windows() {
            return self;
        }
        let all: Vec<usize> = (0..self.n_windows()).collect();
        let mut out = self.materialise(&all);
        out.sequences = Some(std::sync::Arc::new(Sequences {
            euler: self.euler,
            root: self.root,
            frame: self.frame,
        }));
        out
    }

    /// A dataset in the windows layout holding only `windows` (in that order), re-wrapped; the
    /// manifest is the same but for its layout.
    pub fn materialise(&self, windows: &[usize]) -> Dataset {
        let mut out = Dataset {
            manifest: Manifest {
                layout: Layout::Windows,
                ..self.manifest.clone()
            },
            euler: Vec::with_capacity(windows.len() * WINDOW * self.n_joints() * 3),
            root: Vec::with_capacity(windows.len() * WINDOW * 3),
            character: Vec::with_capacity(windows.len()),
            take: Vec::with_capacity(windows.len()),
            start: Vec::with_capacity(windows.len()),
            frame: Vec::new(),
            sequences: None,
        };
        for &w in windows {
            let (euler, root) = self.wrapped_window(w);
            out.euler.extend(euler);
            out.root.extend(root);
            out.character.push(self.character[w]);
            out.take.push(self.take[w]);
            out.start.push(self.start[w]);
        }
        out
    }

    /// Checks that tensor sizes agree with the manifest.
    pub fn validate(&self, origin: &Path) -> Result<(), Error> {
        let n = self.n_windows();
        let j = self.n_joints();
        let bad = |problem: String| Error::Dataset {
            path: origin.to_path_buf(),
            problem,
        };
        if self.take.len() != n || self.start.len() != n {
            return Err(bad(format!(
                "tensor sizes do not match {n} windows of {WINDOW} frames and {j} joints"
            )));
        }
        match self.manifest.layout {
            Layout::Windows => {
                if self.euler.len() != n * WINDOW * j * 3 || self.root.len() != n * WINDOW * 3 {
                    return Err(bad(format!(
                        "tensor sizes do not match {n} windows of {WINDOW} frames and {j} joints"
                    )));
                }
            }
            Layout::Sequences => {
                let frames = self.root.len() / 3;
                if self.frame.len() != n
                    || !self.root.len().is_multiple_of(3)
                    || self.euler.len() != frames * j * 3
                {
                    return Err(bad(format!(
                        "sequence tensors do not match {n} windows and {j} joints"
                    )));
                }
                if let Some(f) = self.frame.iter().find(|&&f| f as usize + WINDOW > frames) {
                    return Err(bad(format!(
                        "a window starts at frame {f}, past the {frames} stored frames"
                    )));
                }
            }
        }
        if let Some(c) = self
            .character
            .iter()
            .find(|&&c| c as usize >= self.manifest.characters.len())
        {
            return Err(bad(format!(
                "character index {c} but the manifest lists {}",
                self.manifest.characters.len()
            )));
        }
        if let Some(t) = self
            .take
            .iter()
            .find(|&&t| t as usize >= self.manifest.takes.len())
        {
            return Err(bad(format!(
                "take index {t} but the manifest lists {}",
                self.manifest.takes.len()
            )));
        }
        for character in &self.manifest.characters {
            if character.bone_lengths_m.len() != j
                || character.radii_m.len() != j
                || character.rest_offsets_m.len() != j
            {
                return Err(bad(format!(
                    "character '{}' does not have one value per joint",
                    character.name
                )));
            }
        }
        Ok(())
    }

    /// Writes `dataset.safetensors` and `manifest.json` into `dir` (each atomically).
    pub fn write(&self, dir: &Path) -> Result<(), Error> {
        self.write_with(dir, &self.manifest)
    }

    fn write_with(&self, dir: &Path, manifest: &Manifest) -> Result<(), Error> {
        self.validate(dir)?;
        let n = self.n_windows();
        let j = self.n_joints();
        let (euler_shape, root_shape) = match self.manifest.layout {
            Layout::Windows => (vec![n, WINDOW, j, 3], vec![n, WINDOW, 3]),
            Layout::Sequences => {
                let frames = self.root.len() / 3;
                (vec![frames, j, 3], vec![frames, 3])
            }
        };
        let f32_bytes = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let u32_bytes = |v: &[u32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let tensors: Vec<(&str, safetensors::Dtype, Vec<usize>, Vec<u8>)> = vec![
            (
                "character",
                safetensors::Dtype::U32,
                vec![n],
                u32_bytes(&self.character),
            ),
            (
                "euler",
                safetensors::Dtype::F32,
                euler_shape,
                f32_bytes(&self.euler),
            ),
            (
                "root",
                safetensors::Dtype::F32,
                root_shape,
                f32_bytes(&self.root),
            ),
            (
                "start",
                safetensors::Dtype::U32,
                vec![n],
                u32_bytes(&self.start),
            ),
            (
                "take",
                safetensors::Dtype::U32,
                vec![n],
                u32_bytes(&self.take),
            ),
        ];
        let mut tensors = tensors;
        if self.manifest.layout == Layout::Sequences {
            tensors.push((
                "frame",
                safetensors::Dtype::U32,
                vec![n],
                u32_bytes(&self.frame),
            ));
        }
        let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                (
                    name.to_string(),
                    safetensors::tensor::TensorView::new(*dtype, shape.clone(), bytes)
                        .expect("consistent tensor"),
                )
            })
            .collect();
        let mut metadata = HashMap::new();
        metadata.insert("euler_order".to_string(), EULER_ORDER.to_string());
        let bytes =
            safetensors::serialize(views, Some(metadata)).map_err(|err| Error::Dataset {
                path: dir.to_path_buf(),
                problem: format!("cannot serialise tensors: {err}"),
            })?;
        let manifest = serde_json::to_vec_pretty(manifest).expect("serialisable manifest");
        makehuman::write_atomically(&dir.join("dataset.safetensors"), &bytes)?;
        makehuman::write_atomically(&dir.join("manifest.json"), &manifest)?;
        Ok(())
    }

    /// Reads a dataset folder written by [`Dataset::write`].
    pub fn read(dir: &Path) -> Result<Self, Error> {
        let dataset = Self::read_alone(dir)?;
        dataset.check_siblings(dir)?;
        Ok(dataset)
    }

    /// The build id of a group of datasets written together: FNV-1a over their manifests and
    /// motion, so the same build gives the same id and any difference another.
    pub fn build_id(datasets: &[&Dataset]) -> String {
        let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for &b in bytes {
                hash ^= b as u64;
                hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for dataset in datasets {
            let manifest = Manifest {
                build: None,
                ..dataset.manifest.clone()
            };
            eat(serde_json::to_string(&manifest)
                .unwrap_or_default()
                .as_bytes());
            for v in dataset.euler.iter().chain(&dataset.root) {
                eat(&v.to_bits().to_le_bytes());
            }
        }
        format!("{hash:016x}")
    }

    /// Writes the dataset into `dir` as part of the build `build` (see [`Manifest::build`]).
    pub fn write_as_build(&self, dir: &Path, build: &str) -> Result<(), Error> {
        let manifest = Manifest {
            build: Some(build.to_string()),
            ..self.manifest.clone()
        };
        self.write_with(dir, &manifest)
    }

    /// Refuses a folder whose sibling variant comes from another build.
    fn check_siblings(&self, dir: &Path) -> Result<(), Error> {
        let Some(build) = &self.manifest.build else {
            return Ok(());
        };
        let Some(parent) = dir.parent() else {
            return Ok(());
        };
        for variant in ["plain", "morph"] {
            if variant == self.manifest.variant {
                continue;
            }
            let sibling = parent.join(variant).join("manifest.json");
            let Ok(text) = std::fs::read_to_string(&sibling) else {
                continue;
            };
            let other: Option<String> = serde_json::from_str::<serde_json::Value>(&text)
                .ok()
                .and_then(|v| v.get("build").and_then(|b| b.as_str().map(str::to_string)));
            if other.as_deref() != Some(build.as_str()) {
                return Err(Error::Dataset {
                    path: dir.to_path_buf(),
                    problem: format!(
                        "its sibling {} comes from another build ({} against this folder's {build}): \
                         a build of the dataset was interrupted while swapping its folders; build it \
                         again with `inbetween dataset`",
                        sibling.parent().unwrap_or(parent).display(),
                        other.as_deref().unwrap_or("none recorded"),
                    ),
                });
            }
        }
        Ok(())
    }

    /// Reads one dataset folder without looking at its siblings.
    pub fn read_alone(dir: &Path) -> Result<Self, Error> {
        let manifest_path = dir.join("manifest.json");
        let tensors_path = dir.join("dataset.safetensors");
        let hint = "build it with `inbetween dataset`";
        let manifest_text =
            std::fs::read_to_string(&manifest_path).map_err(|err| Error::Dataset {
                path: manifest_path.clone(),
                problem: format!("cannot read ({err}); {hint}"),
            })?;
        let manifest: Manifest =
            serde_json::from_str(&manifest_text).map_err(|err| Error::Dataset {
                path: manifest_path.clone(),
                problem: format!("not a dataset manifest: {err}"),
            })?;
        let bytes = std::fs::read(&tensors_path).map_err(|err| Error::Dataset {
            path: tensors_path.clone(),
            problem: format!("cannot read ({err}); {hint}"),
        })?;
        let tensors =
            safetensors::SafeTensors::deserialize(&bytes).map_err(|err| Error::Dataset {
                path: tensors_path.clone(),
                problem: format!("not a safetensors file: {err}"),
            })?;
        let get_f32 = |name: &str| -> Result<Vec<f32>, Error> {
            let view = tensors.tensor(name).map_err(|_| Error::Dataset {
                path: tensors_path.clone(),
                problem: format!("no tensor '{name}'"),
            })?;
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(Error::Dataset {
                    path: tensors_path.clone(),
                    problem: format!("tensor '{name}' is not f32"),
                });
            }
            Ok(view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect())
        };
        let get_u32 = |name: &str| -> Result<Vec<u32>, Error> {
            let view = tensors.tensor(name).map_err(|_| Error::Dataset {
                path: tensors_path.clone(),
                problem: format!("no tensor '{name}'"),
            })?;
            if view.dtype() != safetensors::Dtype::U32 {
                return Err(Error::Dataset {
                    path: tensors_path.clone(),
                    problem: format!("tensor '{name}' is not u32"),
                });
            }
            Ok(view
                .data()
                .chunks_exact(4)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect())
        };
        let dataset = Dataset {
            euler: get_f32("euler")?,
            root: get_f32("root")?,
            character: get_u32("character")?,
            take: get_u32("take")?,
            start: get_u32("start")?,
            frame: match manifest.layout {
                Layout::Windows => Vec::new(),
                Layout::Sequences => get_u32("frame")?,
            },
            sequences: None,
            manifest,
        };
        dataset.validate(&tensors_path)?;
        Ok(dataset)
    }
}

/// Re-wraps a window's angles `[40, width]` so that its first frame lies in (-pi, pi] per
/// channel: every channel shifted by the same whole number of turns.
pub fn rewrap_window(euler: &[f32], width: usize) -> Vec<f32> {
    let tau = std::f32::consts::TAU;
    let shift: Vec<f32> = euler[..width]
        .iter()
        .map(|v| -(v / tau).round() * tau)
        .collect();
    euler
        .chunks_exact(width)
        .flat_map(|frame| frame.iter().zip(&shift).map(|(v, s)| v + s))
        .collect()
}

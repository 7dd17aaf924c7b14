//! The dataset build: every take retargeted to every character, plain and adapted, windowed.

use std::path::{Path, PathBuf};

use makehuman::Character;
use rayon::prelude::*;

use crate::collide::{BodyHulls, CollisionConfig};
use crate::dataset::{
    CharacterInfo, CorrectionStats, Dataset, JointInfo, Manifest, Split, TakeInfo, EULER_ORDER,
    WINDOW,
};
use crate::retarget::{
    forward_kinematics, primary_children, resample, retarget, source_positions, to_euler_unwrapped,
    JointMap,
};
use crate::{Bvh, Clip, Error};

/// Options of the build.
#[derive(Clone, Debug)]
pub struct BuildConfig {
    /// Output frame rate.
    pub fps: f32,
    /// Stride of training windows (frames).
    pub train_stride: usize,
    /// Share of takes in the test split.
    pub test_fraction: f32,
    /// Seed of the split.
    pub seed: u64,
    /// Adaptation options.
    pub collision: CollisionConfig,
}

impl Default for BuildConfig {
    fn default() -> Self {
        Self {
            fps: 30.0,
            train_stride: 10,
            test_fraction: 0.2,
            seed: 20261214,
            collision: CollisionConfig::default(),
        }
    }
}

/// One source take.
#[derive(Clone, Debug)]
pub struct TakeSource {
    /// The file.
    pub path: PathBuf,
    /// Take id (file name without `.bvh` / `.bvh.gz`).
    pub id: String,
    /// Description (from `INDEX.tsv` when present).
    pub description: String,
}

/// What the build measured besides the datasets.
#[derive(Clone, Debug)]
pub struct BuildReport {
    /// Per character: mean angle (degrees) between retargeted and source bone directions, plain.
    pub direction_error_deg: Vec<(String, f32)>,
}

/// The two variants of the dataset.
pub struct Built {
    /// Retargeting only.
    pub plain: Dataset,
    /// Retargeting plus self-collision adaptation.
    pub morph: Dataset,
    /// Measurements.
    pub report: BuildReport,
}

/// Lists the takes of a motion folder (`*.bvh`, `*.bvh.gz`), sorted by id, with descriptions from
/// `INDEX.tsv` when it exists.
pub fn list_takes(dir: &Path) -> Result<Vec<TakeSource>, Error> {
    let entries = std::fs::read_dir(dir).map_err(|err| Error::Motion {
        path: dir.to_path_buf(),
        problem: format!(
            "cannot read the motion folder ({err}). The CMU takes live in ../shared/mocap/cmu beside the project \
             (set MOCAP_DIR to use another place); they come from mocap.cs.cmu.edu (subjects 2, 3, 5, 6, converted to BVH)"
        ),
    })?;
    let index = std::fs::read_to_string(dir.join("INDEX.tsv")).unwrap_or_default();
    let mut takes = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let id = name
            .strip_suffix(".bvh.gz")
            .or_else(|| name.strip_suffix(".bvh"));
        if let Some(id) = id {
            let description = index
                .lines()
                .find(|l| l.split('\t').next() == Some(name.as_str()))
                .and_then(|l| l.split('\t').nth(3))
                .unwrap_or("")
                .to_string();
            takes.push(TakeSource {
                path: entry.path(),
                id: id.to_string(),
                description,
            });
        }
    }
    takes.sort_by(|a, b| a.id.cmp(&b.id));
    if takes.is_empty() {
        return Err(Error::Motion {
            path: dir.to_path_buf(),
            problem: "no .bvh or .bvh.gz files".into(),
        });
    }
    Ok(takes)
}

/// SplitMix64, a small fixed generator so the split never depends on a library's version.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The split of takes (by take, never by window): a seeded shuffle, the first
/// `round(test_fraction * n)` takes (at least one) go to test.
pub fn split_takes(n_takes: usize, test_fraction: f32, seed: u64) -> Vec<Split> {
    let mut order: Vec<usize> = (0..n_takes).collect();
    let mut state = seed;
    for i in (1..n_takes).rev() {
        let j = (splitmix64(&mut state) % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    let n_test = ((n_takes as f32 * test_fraction).round() as usize).clamp(1.min(n_takes), n_takes);
    let mut split = vec![Split::Train; n_takes];
    for &t in &order[..n_test] {
        split[t] = Split::Test;
    }
    split
}

/// Window start frames of a take of `n_frames` frames.
pub fn window_starts(n_frames: usize, stride: usize) -> Vec<usize> {
    if n_frames < WINDOW {
        return Vec::new();
    }
    (0..=n_frames - WINDOW).step_by(stride.max(1)).collect()
}

/// The manifest's joint list of a skeleton.
pub fn joint_infos(skeleton: &makehuman::Skeleton) -> Vec<JointInfo> {
    skeleton
        .joints()
        .iter()
        .enumerate()
        .map(|(j, joint)| JointInfo {
            name: joint.name.clone(),
            parent: joint.parent,
            depth: skeleton.depth(j),
        })
        .collect()
}

/// Morphology and rest skeleton of a character, as the manifest stores them.
pub fn character_info(character: &Character) -> CharacterInfo {
    let morphology = rig_proxy::fit_proxies(character);
    CharacterInfo {
        name: character.name.clone(),
        bone_lengths_m: morphology.bone_lengths(),
        radii_m: morphology.radii(),
        radii_p95_m: morphology.radii_p95(),
        rest_offsets_m: (0..character.skeleton.len())
            .map(|j| character.skeleton.rest_offset(j).to_array())
            .collect(),
    }
}

/// Retargets one take to one character at the output rate, and adapts it; returns
/// `(plain, morph, stats, mean direction error in degrees)`.
pub fn process_take(
    bvh: &Bvh,
    bvh_path: &Path,
    map: &JointMap,
    character: &Character,
    hulls: &BodyHulls,
    config: &BuildConfig,
) -> Result<(Clip, Clip, CorrectionStats, f32), Error> {
    let raw = retarget(bvh, bvh_path, map, &character.skeleton)?;
    let source_of = map.resolve(&character.skeleton, bvh, bvh_path)?;
    let primary = primary_children(&character.skeleton);
    let (mut error_sum, mut error_count) = (0.0f64, 0usize);
    for frame in (0..bvh.frames.len()).step_by(5) {
        let source = source_positions(bvh, &bvh.frames[frame], &source_of, map.units_per_metre);
        let (_, target) = forward_kinematics(
            &character.skeleton,
            &raw.rotations[frame],
            raw.root_positions[frame],
        );
        for (j, child) in primary.iter().enumerate() {
            if let Some(c) = *child {
                let (a, b) = (
                    (source[c] - source[j]).normalize_or_zero(),
                    (target[c] - target[j]).normalize_or_zero(),
                );
                error_sum += a.dot(b).clamp(-1.0, 1.0).acos().to_degrees() as f64;
                error_count += 1;
            }
        }
    }
    let plain = resample(&raw, config.fps);
    let (morph, stats) = hulls.adapt(&plain, &config.collision);
    Ok((
        plain,
        morph,
        stats,
        (error_sum / error_count.max(1) as f64) as f32,
    ))
}

/// The Euler angles `[40, J, 3]` of the window starting at `start` of a take's unwrapped angles
/// (see [`to_euler_unwrapped`]), re-wrapped so that its first frame lies in (-pi, pi] per channel.
pub fn window_euler(angles: &[Vec<[f32; 3]>], start: usize) -> Vec<f32> {
    let tau = std::f32::consts::TAU;
    let shift: Vec<[f32; 3]> = angles[start]
        .iter()
        .map(|a| a.map(|v| -(v / tau).round() * tau))
        .collect();
    let mut euler = Vec::with_capacity(WINDOW * shift.len() * 3);
    for frame in &angles[start..start + WINDOW] {
        for (joint, values) in frame.iter().enumerate() {
            euler.extend((0..3).map(|c| values[c] + shift[joint][c]));
        }
    }
    euler
}

fn windows_of(clip: &Clip, starts: &[usize], euler: &mut Vec<f32>, root: &mut Vec<f32>) {
    let angles = to_euler_unwrapped(clip);
    for &start in starts {
        euler.extend(window_euler(&angles, start));
        for p in &clip.root_positions[start..start + WINDOW] {
            root.extend_from_slice(&p.to_array());
        }
    }
}

/// Builds both dataset variants. `progress` is called once per finished (take, character).
pub fn build(
    takes: &[TakeSource],
    characters: &[Character],
    map: &JointMap,
    config: &BuildConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<Built, Error> {
    let first = characters.first().ok_or_else(|| Error::Motion {
        path: PathBuf::new(),
        problem: "no characters".into(),
    })?;
    for character in characters {
        if character.skeleton.names() != first.skeleton.names() {
            return Err(Error::Motion {
                path: PathBuf::from(&character.name),
                problem: format!(
                    "character '{}' has another joint list than '{}'",
                    character.name, first.name
                ),
            });
        }
    }
    let bvhs: Vec<Bvh> = takes
        .par_iter()
        .map(|t| Bvh::read(&t.path))
        .collect::<Result<_, _>>()?;
    let hulls: Vec<BodyHulls> = characters
        .par_iter()
        .map(|c| BodyHulls::new(c, &config.collision))
        .collect();
    let jobs: Vec<(usize, usize)> = (0..takes.len())
        .flat_map(|t| (0..characters.len()).map(move |c| (t, c)))
        .collect();
    type Job = (Clip, Clip, CorrectionStats, f32);
    let results: Vec<Job> = jobs
        .par_iter()
        .map(|&(t, c)| {
            let result = process_take(
                &bvhs[t],
                &takes[t].path,
                map,
                &characters[c],
                &hulls[c],
                config,
            );
            progress();
            result
        })
        .collect::<Result<_, _>>()?;

    let splits = split_takes(takes.len(), config.test_fraction, config.seed);
    let take_infos: Vec<TakeInfo> = takes
        .iter()
        .enumerate()
        .map(|(t, take)| TakeInfo {
            file: take
                .path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            id: take.id.clone(),
            description: take.description.clone(),
            split: splits[t],
            frames: results[t * characters.len()].0.n_frames(),
        })
        .collect();
    let character_infos: Vec<CharacterInfo> = characters.iter().map(character_info).collect();

    let make = |variant: &str,
                pick: &dyn Fn(&Job) -> &Clip,
                correction: Vec<CorrectionStats>|
     -> Dataset {
        let (mut euler, mut root, mut character, mut take, mut start) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (job_idx, &(t, c)) in jobs.iter().enumerate() {
            let clip = pick(&results[job_idx]);
            let stride = if splits[t] == Split::Test {
                WINDOW
            } else {
                config.train_stride
            };
            let starts = window_starts(clip.n_frames(), stride);
            windows_of(clip, &starts, &mut euler, &mut root);
            for &s in &starts {
                character.push(c as u32);
                take.push(t as u32);
                start.push(s as u32);
            }
        }
        Dataset {
            manifest: Manifest {
                variant: variant.to_string(),
                joints: joint_infos(&first.skeleton),
                characters: character_infos.clone(),
                takes: take_infos.clone(),
                fps: config.fps,
                window: WINDOW,
                train_stride: config.train_stride,
                test_stride: WINDOW,
                euler_order: EULER_ORDER.to_string(),
                seed: config.seed,
                correction,
            },
            euler,
            root,
            character,
            take,
            start,
        }
    };

    // Per-character correction statistics over all takes.
    let correction: Vec<CorrectionStats> = characters
        .iter()
        .enumerate()
        .map(|(c, character)| {
            let stats: Vec<&CorrectionStats> = jobs
                .iter()
                .enumerate()
                .filter(|(_, j)| j.1 == c)
                .map(|(i, _)| &results[i].2)
                .collect();
            let frames: usize = stats.iter().map(|s| s.frames).sum();
            let corrected: f32 = stats
                .iter()
                .map(|s| s.share_corrected * s.frames as f32)
                .sum();
            let angle_weight: f32 = stats
                .iter()
                .map(|s| s.share_corrected * s.frames as f32)
                .sum();
            CorrectionStats {
                character: character.name.clone(),
                frames,
                share_corrected: corrected / frames.max(1) as f32,
                mean_angle_deg: if angle_weight > 0.0 {
                    stats
                        .iter()
                        .map(|s| s.mean_angle_deg * s.share_corrected * s.frames as f32)
                        .sum::<f32>()
                        / angle_weight
                } else {
                    0.0
                },
                max_angle_deg: stats.iter().map(|s| s.max_angle_deg).fold(0.0, f32::max),
                max_penetration_before_m: stats
                    .iter()
                    .map(|s| s.max_penetration_before_m)
                    .fold(0.0, f32::max),
                max_penetration_after_m: stats
                    .iter()
                    .map(|s| s.max_penetration_after_m)
                    .fold(0.0, f32::max),
            }
        })
        .collect();
    let direction_error_deg = characters
        .iter()
        .enumerate()
        .map(|(c, character)| {
            let errors: Vec<f32> = jobs
                .iter()
                .enumerate()
                .filter(|(_, j)| j.1 == c)
                .map(|(i, _)| results[i].3)
                .collect();
            (
                character.name.clone(),
                errors.iter().sum::<f32>() / errors.len().max(1) as f32,
            )
        })
        .collect();
    let plain = make("plain", &|r| &r.0, Vec::new());
    let morph = make("morph", &|r| &r.1, correction);
    Ok(Built {
        plain,
        morph,
        report: BuildReport {
            direction_error_deg,
        },
    })
}

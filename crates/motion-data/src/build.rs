//! The dataset build: every take retargeted to every character, plain and adapted, windowed.

use std::path::{Path, PathBuf};

use makehuman::Character;
use rayon::prelude::*;

use crate::collide::{BodyHulls, CollisionConfig};
use crate::dataset::{
    rewrap_window, CharacterInfo, CorrectionStats, Dataset, JointInfo, Layout, Manifest, Split,
    TakeInfo, EULER_ORDER, WINDOW,
};
use crate::retarget::{
    forward_kinematics, primary_children, retarget_as, source_positions, to_euler_unwrapped,
    DataProtocol, JointMap,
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
    /// How the datasets store their motion.
    pub layout: Layout,
    /// The data protocol (v1: the source rig's roll; v2: the canonical roll, exact rates).
    pub protocol: DataProtocol,
    /// Which bodies each take is retargeted to (default: every body).
    pub bodies: BodyPlan,
}

/// Which bodies each take is retargeted to: every body (the default), or, for a dataset of many
/// bodies, a seeded subset per training take and a set of test bodies that only test takes use.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct BodyPlan {
    /// Bodies per take, drawn per take (seeded by the build's seed, the source and the take)
    /// from the training bodies for a training take; absent: every training body.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub per_take: Option<usize>,
    /// Bodies whose name starts with this are test bodies: every test take is retargeted to each
    /// of them and to nothing else, and no training take to any. Absent: no test bodies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_prefix: Option<String>,
}

impl BodyPlan {
    /// Whether it is the default plan (every take on every body).
    pub fn is_all(&self) -> bool {
        self == &BodyPlan::default()
    }

    /// Whether the body of this name is a test body.
    pub fn is_test_body(&self, name: &str) -> bool {
        self.test_prefix
            .as_deref()
            .is_some_and(|prefix| name.starts_with(prefix))
    }

    /// The bodies of every listed take (`(source, take, split)`, in order), by index into
    /// `names`; an error names what cannot be drawn.
    pub fn assign(
        &self,
        names: &[String],
        listed: &[(usize, usize, Split)],
        seed: u64,
    ) -> Result<Vec<Vec<usize>>, Error> {
        let plan_error = |problem: String| Error::Motion {
            path: PathBuf::from("bodies"),
            problem,
        };
        let (test, train): (Vec<usize>, Vec<usize>) =
            (0..names.len()).partition(|&c| self.is_test_body(&names[c]));
        if let Some(prefix) = &self.test_prefix {
            if test.is_empty() || train.is_empty() {
                return Err(plan_error(format!(
                    "test_prefix '{prefix}' must name some of the bodies and leave some to train on \
                     ({} of {} match)",
                    test.len(),
                    names.len()
                )));
            }
        }
        if let Some(n) = self.per_take {
            if n == 0 || n > train.len() {
                return Err(plan_error(format!(
                    "per_take = {n}: it must lie within 1..={} (the training bodies)",
                    train.len()
                )));
            }
        }
        Ok(listed
            .iter()
            .map(|&(s, t, split)| {
                if split == Split::Test && !test.is_empty() {
                    return test.clone();
                }
                let Some(n) = self.per_take else {
                    return train.clone();
                };
                // A partial Fisher-Yates shuffle of the training bodies, seeded per take.
                let mut state = contract::splitmix_mix(
                    seed ^ contract::splitmix_mix(((s as u64) << 32) ^ t as u64 ^ 0xb0d1e5),
                );
                let mut pool = train.clone();
                for i in 0..n {
                    let j =
                        i + (contract::splitmix64(&mut state) % (pool.len() - i) as u64) as usize;
                    pool.swap(i, j);
                }
                let mut picked = pool[..n].to_vec();
                picked.sort_unstable();
                picked
            })
            .collect())
    }
}

impl Default for BuildConfig {
    fn default() -> Self {
        Self {
            fps: contract::WINDOW_FPS,
            train_stride: 10,
            test_fraction: 0.2,
            seed: 20261214,
            collision: CollisionConfig::default(),
            layout: Layout::Windows,
            protocol: DataProtocol::V1,
            bodies: BodyPlan::default(),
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
    /// Content (from `INDEX.tsv` when it has a `content` column).
    pub content: String,
    /// Style (from `INDEX.tsv` when it has a `style` column).
    pub style: String,
}

/// What the build measured besides the datasets.
#[derive(Clone, Debug)]
pub struct BuildReport {
    /// Per character: mean angle (degrees) between retargeted and source bone directions, plain.
    pub direction_error_deg: Vec<(String, f32)>,
    /// The same and the adaptation statistics, per source.
    pub by_source: Vec<SourceReport>,
    /// Takes left out (only with [`BadTakes::Skip`]).
    pub skipped: Vec<SkippedTake>,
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
            "cannot read the motion folder ({err}); it should hold .bvh or .bvh.gz takes"
        ),
    })?;
    let index = std::fs::read_to_string(dir.join("INDEX.tsv")).unwrap_or_default();
    // Columns by their header: the first names the take (file name or id); `description`,
    // `content` and `style` are read where present.
    let header: Vec<&str> = index.lines().next().unwrap_or("").split('\t').collect();
    let column = |name: &str| header.iter().position(|h| *h == name);
    let (description_col, content_col, style_col) =
        (column("description"), column("content"), column("style"));
    let mut takes = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let id = name
            .strip_suffix(".bvh.gz")
            .or_else(|| name.strip_suffix(".bvh"));
        if let Some(id) = id {
            let row: Vec<&str> = index
                .lines()
                .skip(1)
                .map(|l| l.split('\t').collect::<Vec<_>>())
                .find(|cells| cells.first().is_some_and(|c| *c == name || *c == id))
                .unwrap_or_default();
            let cell = |col: Option<usize>| {
                col.and_then(|c| row.get(c))
                    .map(|v| v.to_string())
                    .unwrap_or_default()
            };
            takes.push(TakeSource {
                path: entry.path(),
                id: id.to_string(),
                description: cell(description_col),
                content: cell(content_col),
                style: cell(style_col),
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

use contract::splitmix64;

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
    let raw = retarget_as(
        bvh,
        bvh_path,
        map,
        &character.skeleton,
        config.protocol.roll(),
    )?;
    let rig = map.resolve(&character.skeleton, bvh, bvh_path)?;
    let primary = primary_children(&character.skeleton);
    let (mut error_sum, mut error_count) = (0.0f64, 0usize);
    for frame in (0..bvh.frames.len()).step_by(5) {
        let source = source_positions(bvh, &bvh.frames[frame], &rig);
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
    let plain = config.protocol.resample(&raw, config.fps);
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

/// One source of a dataset build: its takes and the mapping that reads them.
#[derive(Clone, Debug)]
pub struct SourceTakes {
    /// Name recorded in the manifest's takes (empty for a one-folder build).
    pub name: String,
    /// The takes.
    pub takes: Vec<TakeSource>,
    /// Joint mapping (and position channel convention) of the source.
    pub map: JointMap,
}

/// A take the build left out, and why.
#[derive(Clone, Debug)]
pub struct SkippedTake {
    /// Its source's name.
    pub source: String,
    /// The file.
    pub path: PathBuf,
    /// The error that stopped it, with its file and line where known.
    pub reason: String,
}

/// Per source and character: adaptation and retargeting measurements.
#[derive(Clone, Debug)]
pub struct SourceReport {
    /// Source name.
    pub source: String,
    /// Takes built.
    pub takes: usize,
    /// Frames per character (after resampling).
    pub frames: usize,
    /// Correction statistics per character.
    pub correction: Vec<CorrectionStats>,
    /// Mean bone-direction error (degrees) per character, plain.
    pub direction_error_deg: Vec<(String, f32)>,
}

/// Unwrapped Euler angles `[F, J, 3]` and root positions `[F, 3]` of one sequence.
type Frames = (Vec<f32>, Vec<f32>);

/// One (take, character) of the build: both variants as unwrapped Euler angles `[F, J, 3]` and
/// root positions `[F, 3]`.
struct JobOut {
    /// The body, by index into the characters.
    character: usize,
    plain: Frames,
    morph: Frames,
    stats: CorrectionStats,
    direction_error: f32,
    frames: usize,
}

fn flatten(clip: &Clip) -> Frames {
    let angles = to_euler_unwrapped(clip);
    let euler = angles.iter().flatten().flatten().copied().collect();
    let root = clip
        .root_positions
        .iter()
        .flat_map(|p| p.to_array())
        .collect();
    (euler, root)
}

/// Aggregated correction statistics of several (take) statistics of one character.
fn merge_stats(name: &str, stats: &[&CorrectionStats]) -> CorrectionStats {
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
        character: name.to_string(),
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
}

/// Builds both dataset variants from one folder's takes; stops at the first take that does not
/// load. `progress` is called once per finished (take, character).
pub fn build(
    takes: &[TakeSource],
    characters: &[Character],
    map: &JointMap,
    config: &BuildConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<Built, Error> {
    let source = SourceTakes {
        name: String::new(),
        takes: takes.to_vec(),
        map: map.clone(),
    };
    let built = build_sources(&[source], characters, config, BadTakes::Stop, progress)?;
    Ok(built)
}

/// What a build does with a take that does not read, map or retarget.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BadTakes {
    /// Stop the build there, with the take's error.
    Stop,
    /// Leave it out, listed in [`BuildReport::skipped`] with its reason.
    Skip,
}

/// `(source, take, split)` of every listed take, with its split drawn per source.
fn listed_takes(sources: &[SourceTakes], config: &BuildConfig) -> Vec<(usize, usize, Split)> {
    let mut listed = Vec::new();
    for (s, source) in sources.iter().enumerate() {
        let splits = split_takes(source.takes.len(), config.test_fraction, config.seed);
        listed.extend(
            splits
                .into_iter()
                .enumerate()
                .map(|(t, split)| (s, t, split)),
        );
    }
    listed
}

/// How many (take, body) jobs [`build_sources`] will run (its progress calls), or why the body
/// plan cannot be drawn for these characters.
pub fn planned_jobs(
    sources: &[SourceTakes],
    characters: &[Character],
    config: &BuildConfig,
) -> Result<usize, Error> {
    let names: Vec<String> = characters.iter().map(|c| c.name.clone()).collect();
    let bodies = config
        .bodies
        .assign(&names, &listed_takes(sources, config), config.seed)?;
    Ok(bodies.iter().map(Vec::len).sum())
}

/// Builds both dataset variants from several sources. The split is by take, within each source
/// (`config.test_fraction` of its listed takes, seeded by `config.seed`), so a take never has
/// windows on both sides. A take that does not read, map or retarget is left out or stops the
/// build, as `bad_takes` says.
/// `progress` is called once per finished (take, character).
pub fn build_sources(
    sources: &[SourceTakes],
    characters: &[Character],
    config: &BuildConfig,
    bad_takes: BadTakes,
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
    let hulls: Vec<BodyHulls> = characters
        .par_iter()
        .map(|c| BodyHulls::new(c, &config.collision))
        .collect();
    let listed = listed_takes(sources, config);
    let names: Vec<String> = characters.iter().map(|c| c.name.clone()).collect();
    let bodies = config.bodies.assign(&names, &listed, config.seed)?;
    // Each take: read once, then retargeted and adapted for each of its bodies; its results are
    // flattened at once so that only Euler angles and roots stay in memory.
    let outcomes: Vec<Result<Vec<JobOut>, Error>> = listed
        .par_iter()
        .zip(&bodies)
        .map(|(&(s, t, _), bodies)| {
            let source = &sources[s];
            let take = &source.takes[t];
            let bvh = match Bvh::read(&take.path) {
                Ok(bvh) => bvh,
                Err(err) => {
                    bodies.iter().for_each(|_| progress());
                    return Err(err);
                }
            };
            bodies
                .par_iter()
                .map(|&c| {
                    let result = process_take(
                        &bvh,
                        &take.path,
                        &source.map,
                        &characters[c],
                        &hulls[c],
                        config,
                    )
                    .map(|(plain, morph, stats, direction_error)| JobOut {
                        character: c,
                        frames: plain.n_frames(),
                        plain: flatten(&plain),
                        morph: flatten(&morph),
                        stats,
                        direction_error,
                    });
                    progress();
                    result
                })
                .collect()
        })
        .collect();
    let mut kept: Vec<Kept> = Vec::new();
    let mut skipped = Vec::new();
    for (&(s, t, split), outcome) in listed.iter().zip(outcomes) {
        match outcome {
            Ok(jobs) => kept.push((s, t, split, jobs)),
            Err(err) if bad_takes == BadTakes::Skip => skipped.push(SkippedTake {
                source: sources[s].name.clone(),
                path: sources[s].takes[t].path.clone(),
                reason: err.to_string(),
            }),
            Err(err) => return Err(err),
        }
    }

    let assembly = Assembly {
        kept: &kept,
        config,
        skeleton: &first.skeleton,
        characters: characters.iter().map(character_info).collect(),
        takes: take_infos(sources, &kept),
    };

    let (correction, direction_error_deg, by_source) =
        adaptation_report(sources, characters, &kept);
    let plain = assembly.dataset("plain", &|r| &r.plain, Vec::new());
    let morph = assembly.dataset("morph", &|r| &r.morph, correction);
    Ok(Built {
        plain,
        morph,
        report: BuildReport {
            direction_error_deg,
            by_source,
            skipped,
        },
    })
}

/// A kept take of the build: its source, its index there, its split, and its bodies' results.
type Kept = (usize, usize, Split, Vec<JobOut>);

/// What both variants of a build share: the kept takes and the manifest's parts.
struct Assembly<'a> {
    kept: &'a [Kept],
    config: &'a BuildConfig,
    skeleton: &'a makehuman::Skeleton,
    characters: Vec<CharacterInfo>,
    takes: Vec<TakeInfo>,
}

impl Assembly<'_> {
    /// One variant's dataset: the windows of every kept take on each of its bodies (`pick` chooses
    /// the variant's frames), with its manifest.
    fn dataset(
        &self,
        variant: &str,
        pick: &dyn Fn(&JobOut) -> &Frames,
        correction: Vec<CorrectionStats>,
    ) -> Dataset {
        let (mut euler, mut root, mut character, mut take, mut start, mut frame) = (
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        );
        for (take_idx, (_, _, split, jobs)) in self.kept.iter().enumerate() {
            for job in jobs {
                let c = job.character;
                let (angles, roots) = pick(job);
                let stride = if *split == Split::Test {
                    WINDOW
                } else {
                    self.config.train_stride
                };
                let starts = window_starts(job.frames, stride);
                let first_frame = root.len() / 3;
                match self.config.layout {
                    Layout::Windows => {
                        for &st in &starts {
                            let width = self.skeleton.len() * 3;
                            euler.extend(rewrap_window(
                                &angles[st * width..(st + WINDOW) * width],
                                width,
                            ));
                            root.extend_from_slice(&roots[st * 3..(st + WINDOW) * 3]);
                        }
                    }
                    Layout::Sequences => {
                        if !starts.is_empty() {
                            euler.extend_from_slice(angles);
                            root.extend_from_slice(roots);
                        }
                    }
                }
                for &st in &starts {
                    character.push(c as u32);
                    take.push(take_idx as u32);
                    start.push(st as u32);
                    if self.config.layout == Layout::Sequences {
                        frame.push((first_frame + st) as u32);
                    }
                }
            }
        }
        Dataset {
            manifest: Manifest {
                variant: variant.to_string(),
                joints: joint_infos(self.skeleton),
                characters: self.characters.clone(),
                takes: self.takes.clone(),
                fps: self.config.fps,
                window: WINDOW,
                train_stride: self.config.train_stride,
                test_stride: WINDOW,
                euler_order: EULER_ORDER.to_string(),
                seed: self.config.seed,
                correction,
                layout: self.config.layout,
                protocol: self.config.protocol,
                bodies: self.config.bodies.clone(),
                build: None,
            },
            euler,
            root,
            character,
            take,
            start,
            frame,
            sequences: None,
        }
    }
}

/// The manifest's takes: each kept take's source, names and split, and its length.
fn take_infos(sources: &[SourceTakes], kept: &[Kept]) -> Vec<TakeInfo> {
    kept.iter()
        .map(|(s, t, split, jobs)| {
            let take = &sources[*s].takes[*t];
            TakeInfo {
                source: sources[*s].name.clone(),
                content: take.content.clone(),
                style: take.style.clone(),
                file: take
                    .path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                id: take.id.clone(),
                description: take.description.clone(),
                split: *split,
                frames: jobs.first().map(|j| j.frames).unwrap_or(0),
            }
        })
        .collect()
}

/// Per character the adaptation statistics and the mean retargeting direction error, over all
/// kept takes and per source.
#[allow(clippy::type_complexity)]
fn adaptation_report(
    sources: &[SourceTakes],
    characters: &[Character],
    kept: &[Kept],
) -> (Vec<CorrectionStats>, Vec<(String, f32)>, Vec<SourceReport>) {
    // Per-character correction statistics over all takes, and per source.
    let stats_of = |c: usize, source: Option<usize>| -> Vec<&CorrectionStats> {
        kept.iter()
            .filter(|k| source.is_none_or(|s| k.0 == s))
            .flat_map(|k| k.3.iter().filter(|j| j.character == c).map(|j| &j.stats))
            .collect()
    };
    let direction_of = |c: usize, source: Option<usize>| -> f32 {
        let errors: Vec<f32> = kept
            .iter()
            .filter(|k| source.is_none_or(|s| k.0 == s))
            .flat_map(|k| {
                k.3.iter()
                    .filter(|j| j.character == c)
                    .map(|j| j.direction_error)
            })
            .collect();
        errors.iter().sum::<f32>() / errors.len().max(1) as f32
    };
    let correction: Vec<CorrectionStats> = characters
        .iter()
        .enumerate()
        .map(|(c, character)| merge_stats(&character.name, &stats_of(c, None)))
        .collect();
    let direction_error_deg = characters
        .iter()
        .enumerate()
        .map(|(c, character)| (character.name.clone(), direction_of(c, None)))
        .collect();
    let by_source = sources
        .iter()
        .enumerate()
        .map(|(s, source)| SourceReport {
            source: source.name.clone(),
            takes: kept.iter().filter(|k| k.0 == s).count(),
            frames: kept
                .iter()
                .filter(|k| k.0 == s)
                .map(|k| k.3.first().map(|j| j.frames).unwrap_or(0))
                .sum(),
            correction: characters
                .iter()
                .enumerate()
                .map(|(c, character)| merge_stats(&character.name, &stats_of(c, Some(s))))
                .collect(),
            direction_error_deg: characters
                .iter()
                .enumerate()
                .map(|(c, character)| (character.name.clone(), direction_of(c, Some(s))))
                .collect(),
        })
        .collect();
    (correction, direction_error_deg, by_source)
}

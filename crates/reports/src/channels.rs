//! What the stored angles look like per source: the statistics that say whether one source's
//! windows sit in another input space than the rest (the cause measurements of "motion from
//! anywhere").
//!
//! Over every frame of every window of a dataset, per source:
//! - per joint and Euler channel, the mean and standard deviation of the angle (degrees);
//! - the share of joint-frames whose middle Euler angle (`x` of YXZ) lies within 10 degrees of
//!   +-90 (near the gimbal lock, where the outer two angles swing wildly for a small turn);
//! - the share of joint-frames with a channel that jumps by more than 30 degrees in one frame;
//! - with a checkpoint, how far the frames sit from its normalisation: the mean |z| of the frame
//!   values (angles and root offsets) and the share beyond 5 standard deviations.

use std::collections::BTreeMap;

use anyhow::Result;
use motion_data::Dataset;
use rayon::prelude::*;

/// Near the gimbal lock: the middle angle within this many degrees of +-90.
const GIMBAL_DEG: f32 = 10.0;
/// A jump: a channel changing by more than this many degrees between consecutive frames.
const JUMP_DEG: f32 = 30.0;
/// The frequency above which a window's changes count as quick (Hz).
pub const HIGH_HZ: f64 = 5.0;
/// Beyond this many standard deviations of the normalisation.
const FAR_Z: f32 = 5.0;

/// The statistics of one source.
#[derive(Clone, Debug)]
pub struct SourceChannels {
    /// The source (`all` for every source together).
    pub source: String,
    /// Windows measured.
    pub windows: usize,
    /// Per joint and channel: mean angle (degrees).
    pub mean_deg: Vec<[f64; 3]>,
    /// Per joint and channel: standard deviation (degrees).
    pub std_deg: Vec<[f64; 3]>,
    /// Share of joint-frames near the gimbal lock.
    pub near_gimbal: f64,
    /// Share of joint-frames with a jump.
    pub jumps: f64,
    /// Mean magnitude of the second difference of every channel (degrees per frame squared): how
    /// sharply the motion changes, which no smooth curve through the observed frames follows.
    pub acceleration_deg: f64,
    /// Root mean square of every channel's part above [`HIGH_HZ`] over a window (degrees; the
    /// channel detrended by the line through its first and last frame, then a discrete Fourier
    /// transform over the 40 frames): quick changes, whether motion or noise.
    pub high_frequency_deg: f64,
    /// Mean |z| under the checkpoint's normalisation (None without one).
    pub mean_abs_z: Option<f64>,
    /// Share of values beyond [`FAR_Z`] (None without a checkpoint).
    pub far: Option<f64>,
}

#[derive(Clone)]
struct Sums {
    windows: usize,
    frames: f64,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
    gimbal: f64,
    jumps: f64,
    joint_frames: f64,
    joint_steps: f64,
    accel: f64,
    accel_count: f64,
    high: f64,
    high_count: f64,
    abs_z: f64,
    far: f64,
    values: f64,
}

impl Sums {
    fn new(n_joints: usize) -> Self {
        Self {
            windows: 0,
            frames: 0.0,
            sum: vec![0.0; n_joints * 3],
            sum_sq: vec![0.0; n_joints * 3],
            gimbal: 0.0,
            jumps: 0.0,
            joint_frames: 0.0,
            joint_steps: 0.0,
            accel: 0.0,
            accel_count: 0.0,
            high: 0.0,
            high_count: 0.0,
            abs_z: 0.0,
            far: 0.0,
            values: 0.0,
        }
    }

    fn absorb(mut self, other: &Sums) -> Self {
        self.windows += other.windows;
        self.frames += other.frames;
        for (a, b) in self.sum.iter_mut().zip(&other.sum) {
            *a += b;
        }
        for (a, b) in self.sum_sq.iter_mut().zip(&other.sum_sq) {
            *a += b;
        }
        self.gimbal += other.gimbal;
        self.jumps += other.jumps;
        self.joint_frames += other.joint_frames;
        self.joint_steps += other.joint_steps;
        self.accel += other.accel;
        self.accel_count += other.accel_count;
        self.high += other.high;
        self.high_count += other.high_count;
        self.abs_z += other.abs_z;
        self.far += other.far;
        self.values += other.values;
        self
    }

    fn finish(&self, source: String, normalised: bool) -> SourceChannels {
        let n = self.frames.max(1.0);
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std: Vec<f64> = self
            .sum_sq
            .iter()
            .zip(&mean)
            .map(|(sq, m)| (sq / n - m * m).max(0.0).sqrt())
            .collect();
        let triples = |v: &[f64]| {
            v.chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect::<Vec<_>>()
        };
        SourceChannels {
            source,
            windows: self.windows,
            mean_deg: triples(&mean),
            std_deg: triples(&std),
            near_gimbal: self.gimbal / self.joint_frames.max(1.0),
            jumps: self.jumps / self.joint_steps.max(1.0),
            acceleration_deg: self.accel / self.accel_count.max(1.0),
            high_frequency_deg: self.high / self.high_count.max(1.0),
            mean_abs_z: normalised.then(|| self.abs_z / self.values.max(1.0)),
            far: normalised.then(|| self.far / self.values.max(1.0)),
        }
    }
}

/// Measures every window of `dataset`, per source and over all of them (the last row), with the
/// frame normalisation of a checkpoint when given.
pub fn measure(
    dataset: &Dataset,
    normalisation: Option<&tokens::Normalisation>,
) -> Result<Vec<SourceChannels>> {
    measure_matching(dataset, normalisation, None)
}

impl Sums {
    /// Adds one window (`euler` and `root` as stored) of `n_joints` joints: the angles' sums,
    /// gimbal-lock, jump and acceleration counts, the energy in the Fourier `bins`, and with a
    /// `normalisation` the distance of its values from the checkpoint's statistics.
    fn add_window(
        &mut self,
        (euler, root): (&[f32], &[f32]),
        n_joints: usize,
        bins: &[(Vec<f64>, Vec<f64>)],
        normalisation: Option<&tokens::Normalisation>,
        no_morphology: &[f32],
    ) {
        let s = self;
        let n = contract::WINDOW;
        s.windows += 1;
        for frame in 0..contract::WINDOW {
            s.frames += 1.0;
            for j in 0..n_joints {
                let at = (frame * n_joints + j) * 3;
                for c in 0..3 {
                    let deg = euler[at + c].to_degrees() as f64;
                    s.sum[j * 3 + c] += deg;
                    s.sum_sq[j * 3 + c] += deg * deg;
                }
                let middle = euler[at + 1].to_degrees().abs() % 180.0;
                if (middle - 90.0).abs() < GIMBAL_DEG {
                    s.gimbal += 1.0;
                }
                s.joint_frames += 1.0;
                if frame > 0 {
                    let before = at - n_joints * 3;
                    let jump = (0..3)
                        .any(|c| (euler[at + c] - euler[before + c]).to_degrees().abs() > JUMP_DEG);
                    s.jumps += jump as u8 as f64;
                    s.joint_steps += 1.0;
                }
                if frame > 1 {
                    let (b1, b2) = (at - n_joints * 3, at - 2 * n_joints * 3);
                    for c in 0..3 {
                        let second = euler[at + c] - 2.0 * euler[b1 + c] + euler[b2 + c];
                        s.accel += second.to_degrees().abs() as f64;
                        s.accel_count += 1.0;
                    }
                }
            }
        }
        let mut channel = vec![0.0f64; n];
        for c in 0..n_joints * 3 {
            for (t, x) in channel.iter_mut().enumerate() {
                *x = euler[t * n_joints * 3 + c].to_degrees() as f64;
            }
            let (first, last) = (channel[0], channel[n - 1]);
            for (t, x) in channel.iter_mut().enumerate() {
                *x -= first + (last - first) * t as f64 / (n - 1) as f64;
            }
            let energy: f64 = bins
                .iter()
                .map(|(cos, sin)| {
                    let re: f64 = channel.iter().zip(cos).map(|(x, c)| x * c).sum();
                    let im: f64 = channel.iter().zip(sin).map(|(x, s)| x * s).sum();
                    re * re + im * im
                })
                .sum();
            s.high += (2.0 * energy).sqrt() / n as f64;
            s.high_count += 1.0;
        }
        if let Some(norm) = normalisation {
            let sample = tokens::Sample {
                euler,
                root,
                bone_lengths_m: no_morphology,
                radii_m: no_morphology,
            };
            let values = sample.frame_values_in(norm.framing);
            let width = norm.frame_mean.len();
            for frame in values.chunks_exact(width) {
                for ((v, mean), std) in frame.iter().zip(&norm.frame_mean).zip(&norm.frame_std) {
                    let z = ((v - mean) / std).abs() as f64;
                    s.abs_z += z;
                    s.far += (z > FAR_Z as f64) as u8 as f64;
                    s.values += 1.0;
                }
            }
        }
    }
}

/// [`measure`] over the windows of the takes whose description or file name contains `matching`
/// (ignoring case), every window when `None`.
pub fn measure_matching(
    dataset: &Dataset,
    normalisation: Option<&tokens::Normalisation>,
    matching: Option<&str>,
) -> Result<Vec<SourceChannels>> {
    let matching = matching.map(str::to_lowercase);
    let kept: Vec<bool> = dataset
        .manifest
        .takes
        .iter()
        .map(|t| {
            matching.as_deref().is_none_or(|m| {
                t.description.to_lowercase().contains(m) || t.file.to_lowercase().contains(m)
            })
        })
        .collect();
    let n_joints = dataset.n_joints();
    if let Some(norm) = normalisation {
        if norm.n_joints() != n_joints {
            anyhow::bail!(
                "the checkpoint's normalisation is for {} joints, the dataset has {n_joints}",
                norm.n_joints()
            );
        }
    }
    let sources: Vec<String> = dataset
        .manifest
        .takes
        .iter()
        .map(|t| {
            if t.source.is_empty() {
                "(one source)".to_string()
            } else {
                t.source.clone()
            }
        })
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let index: BTreeMap<&str, usize> = sources
        .iter()
        .enumerate()
        .map(|(i, s)| (s.as_str(), i))
        .collect();
    let source_of = |w: usize| {
        let take = &dataset.manifest.takes[dataset.take[w] as usize];
        let name = if take.source.is_empty() {
            "(one source)"
        } else {
            take.source.as_str()
        };
        index[name]
    };
    // Fourier bins of a window above HIGH_HZ at the dataset's rate: (cos, sin) per frame.
    let n = contract::WINDOW;
    let fps = dataset.manifest.fps as f64;
    let bins: Vec<(Vec<f64>, Vec<f64>)> = (1..=n / 2)
        .filter(|&k| k as f64 * fps / n as f64 > HIGH_HZ)
        .map(|k| {
            let phase = |t: usize| 2.0 * std::f64::consts::PI * (k * t) as f64 / n as f64;
            (
                (0..n).map(|t| phase(t).cos()).collect(),
                (0..n).map(|t| phase(t).sin()).collect(),
            )
        })
        .collect();
    let empty = vec![Sums::new(n_joints); sources.len()];
    let no_morphology = vec![0.0f32; n_joints];
    let sums = (0..dataset.n_windows())
        .into_par_iter()
        .fold(
            || empty.clone(),
            |mut acc, w| {
                if !kept[dataset.take[w] as usize] {
                    return acc;
                }
                let (euler, root) = dataset.wrapped_window(w);
                acc[source_of(w)].add_window(
                    (&euler, &root),
                    n_joints,
                    &bins,
                    normalisation,
                    &no_morphology,
                );
                acc
            },
        )
        .reduce(
            || empty.clone(),
            |a, b| a.into_iter().zip(&b).map(|(x, y)| x.absorb(y)).collect(),
        );
    let normalised = normalisation.is_some();
    let all = sums
        .iter()
        .fold(Sums::new(n_joints), |acc, s| acc.absorb(s));
    let mut rows: Vec<SourceChannels> = sums
        .iter()
        .zip(&sources)
        .map(|(s, name)| s.finish(name.clone(), normalised))
        .collect();
    if rows.len() > 1 {
        rows.push(all.finish("all".into(), normalised));
    }
    Ok(rows)
}

fn pct(v: f64) -> String {
    format!("{:.2}%", 100.0 * v)
}

/// The tables: one row per source, then per joint the mean and spread of every channel per source.
pub fn markdown(rows: &[SourceChannels], joint_names: &[String], command: &str) -> String {
    let mut out = format!(
        "Made by `{command}`. Over every frame of every window (40 frames), per source: joint-frames whose middle Euler angle (x of YXZ) lies within {GIMBAL_DEG:.0} deg of +-90, joint-frames with a channel jumping more than {JUMP_DEG:.0} deg in one frame, the mean magnitude of every channel's second difference (angular acceleration), the root mean square of every channel's part above {HIGH_HZ:.0} Hz over a window (detrended by the line through its ends; quick changes, motion or noise), and under the checkpoint's normalisation (when given) the mean |z| of the frame values and the share beyond {FAR_Z:.0} standard deviations.\n\n"
    );
    out.push_str("| source | windows | near the gimbal lock | jumps > 30 deg/frame | angular acceleration (deg/frame^2) | above 5 Hz (deg rms) | mean abs z | beyond 5 sd |\n|---|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {:.3} | {:.3} | {} | {} |\n",
            r.source,
            r.windows,
            pct(r.near_gimbal),
            pct(r.jumps),
            r.acceleration_deg,
            r.high_frequency_deg,
            r.mean_abs_z.map_or("".into(), |z| format!("{z:.2}")),
            r.far.map_or("".into(), pct),
        ));
    }
    out.push_str("\nMean ± standard deviation of each channel (degrees; Euler YXZ stored as y, x, z):\n\n| joint |");
    for r in rows {
        out.push_str(&format!(" {} |", r.source));
    }
    out.push_str("\n|---|");
    for _ in rows {
        out.push_str("---|");
    }
    out.push('\n');
    for (j, name) in joint_names.iter().enumerate() {
        out.push_str(&format!("| {name} |"));
        for r in rows {
            let cell: Vec<String> = (0..3)
                .map(|c| format!("{:.0} ± {:.0}", r.mean_deg[j][c], r.std_deg[j][c]))
                .collect();
            out.push_str(&format!(" {} |", cell.join(", ")));
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_offset_shows_in_the_mean_and_in_the_distance_from_the_normalisation() {
        let d = eval::synthetic_dataset(6, 2);
        let samples: Vec<(Vec<f32>, Vec<f32>)> =
            (0..d.n_windows()).map(|w| d.wrapped_window(w)).collect();
        let tokens_samples: Vec<tokens::Sample> = samples
            .iter()
            .map(|(e, r)| tokens::Sample {
                euler: e,
                root: r,
                bone_lengths_m: &d.manifest.characters[0].bone_lengths_m,
                radii_m: &d.manifest.characters[0].radii_m,
            })
            .collect();
        let norm = tokens::Normalisation::from_samples(&tokens_samples).unwrap();
        let before = measure(&d, Some(&norm)).unwrap();
        // Every frame of joint 1 turned by 60 degrees about its first channel.
        let mut shifted = d.clone();
        let j = shifted.n_joints();
        for (i, v) in shifted.euler.iter_mut().enumerate() {
            if (i / 3) % j == 1 && i % 3 == 0 {
                *v += 60f32.to_radians();
            }
        }
        let after = measure(&shifted, Some(&norm)).unwrap();
        assert_eq!(before.len(), 1);
        let shift = after[0].mean_deg[1][0] - before[0].mean_deg[1][0];
        assert!((shift - 60.0).abs() < 1e-2, "{shift}");
        assert!((after[0].std_deg[1][0] - before[0].std_deg[1][0]).abs() < 1e-2);
        assert!(
            after[0].mean_abs_z.unwrap() > before[0].mean_abs_z.unwrap() + 0.1,
            "{:?} {:?}",
            after[0].mean_abs_z,
            before[0].mean_abs_z
        );
        // A 9 Hz sine of 6 degrees on one channel: its root mean square, 6 / sqrt(2), spread
        // over every channel's mean.
        let mut quick = d.clone();
        for (i, v) in quick.euler.iter_mut().enumerate() {
            if (i / 3) % j == 1 && i % 3 == 2 {
                let row = (i / (3 * j)) as f32;
                *v += 6f32.to_radians() * (2.0 * std::f32::consts::PI * 12.0 * row / 40.0).sin();
            }
        }
        let none = measure_matching(&quick, None, Some("no take is named so")).unwrap();
        assert_eq!(none[0].windows, 0);
        let every = measure_matching(&quick, None, Some("")).unwrap();
        assert_eq!(every[0].windows, quick.n_windows());
        let with_sine = measure(&quick, None).unwrap();
        let added = with_sine[0].high_frequency_deg - before[0].high_frequency_deg;
        let expected = 6.0 / 2f64.sqrt() / (3 * j) as f64;
        assert!(
            (added - expected).abs() < 0.1 * expected,
            "{added} against {expected} (before {})",
            before[0].high_frequency_deg
        );
        let names: Vec<String> = d.manifest.joints.iter().map(|j| j.name.clone()).collect();
        let md = markdown(&after, &names, "cmd");
        let row = format!("| (one source) | {} |", d.n_windows());
        assert!(md.contains(&row), "{md}");
    }
}

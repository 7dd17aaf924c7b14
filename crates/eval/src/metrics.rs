//! Metrics on masked frames, forward kinematics, and the SLERP baseline.

use glam::{Quat, Vec3};
use motion_data::Dataset;
use serde::{Deserialize, Serialize};

use crate::Error;

use contract::{masked_frames, Topology, WINDOW};
/// Last observed frame before the gap.
const BEFORE: usize = contract::LAST_OBSERVED;
/// First observed frame after the gap.
const AFTER: usize = contract::END_MASKED;

/// One window of motion: `[40, J, 3]` Euler angles (YXZ, radians) and `[40, 3]` root positions.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    /// Euler angles.
    pub euler: Vec<f32>,
    /// Root positions, metres.
    pub root: Vec<f32>,
}

impl Motion {
    /// Window `window_idx` of a dataset.
    pub fn from_dataset(dataset: &Dataset, window_idx: usize) -> Motion {
        Motion {
            euler: dataset.window_euler(window_idx).to_vec(),
            root: dataset.window_root(window_idx).to_vec(),
        }
    }

    fn local(&self, frame: usize, joint: usize, n_joints: usize) -> Quat {
        let e = &self.euler[(frame * n_joints + joint) * 3..(frame * n_joints + joint) * 3 + 3];
        contract::euler_to_quat(e)
    }

    fn root_at(&self, frame: usize) -> Vec3 {
        Vec3::from_slice(&self.root[frame * 3..frame * 3 + 3])
    }
}

/// One window to measure: its true motion and the body it is on.
#[derive(Clone, Debug, PartialEq)]
pub struct Window<'a> {
    /// The captured motion of the window.
    pub truth: Motion,
    /// The body's index (what a [`PenetrationMeter`] is asked about).
    pub character: usize,
    /// The body's rest offsets of every joint from its parent (metres).
    pub rest_offsets_m: &'a [[f32; 3]],
}

impl<'a> Window<'a> {
    /// Window `window_idx` of a dataset.
    pub fn of_dataset(dataset: &'a Dataset, window_idx: usize) -> Window<'a> {
        let character = dataset.character[window_idx] as usize;
        Window {
            truth: Motion::from_dataset(dataset, window_idx),
            character,
            rest_offsets_m: &dataset.manifest.characters[character].rest_offsets_m,
        }
    }
}

/// The skeleton of a dataset (its manifest's joints).
pub fn topology_of(dataset: &Dataset) -> Topology {
    Topology {
        parents: dataset.manifest.joints.iter().map(|j| j.parent).collect(),
        depths: dataset.manifest.joints.iter().map(|j| j.depth).collect(),
    }
}

/// Global rotations and positions of one frame.
pub fn forward_kinematics(
    skeleton: &Topology,
    rest_offsets_m: &[[f32; 3]],
    motion: &Motion,
    frame: usize,
) -> (Vec<Quat>, Vec<Vec3>) {
    let n = skeleton.parents.len();
    contract::forward_kinematics(
        &skeleton.parents,
        |j| Vec3::from(rest_offsets_m[j]),
        |j| motion.local(frame, j, n),
        motion.root_at(frame),
    )
}

/// Hook for the self-penetration metric: how deep the body penetrates itself in one frame.
pub trait PenetrationMeter {
    /// Deepest penetration in metres of character `character_idx` posed at these global joint
    /// rotations and positions (0 when there is none).
    fn penetration_m(&self, character_idx: usize, rotations: &[Quat], positions: &[Vec3]) -> f32;
}

/// L2P's normalisation: per-channel (joint and axis) mean and standard deviation of global joint
/// positions on the training windows, with each window's horizontal root position at frame 9
/// removed (LAFAN1 normalises raw global positions; our windows start anywhere on the floor).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PositionStats {
    /// `[J * 3]` means, metres.
    pub mean: Vec<f32>,
    /// `[J * 3]` standard deviations, metres.
    pub std: Vec<f32>,
}

impl PositionStats {
    /// Statistics over every frame of the given (training) windows.
    pub fn from_windows(dataset: &Dataset, window_idx: &[usize]) -> PositionStats {
        let windows: Vec<Window> = window_idx
            .iter()
            .map(|&w| Window::of_dataset(dataset, w))
            .collect();
        PositionStats::of_windows(&topology_of(dataset), &windows)
    }

    /// The statistics of these windows' global joint positions.
    pub fn of_windows(skeleton: &Topology, windows: &[Window]) -> PositionStats {
        let n = skeleton.parents.len();
        let mut sum = vec![0.0f64; n * 3];
        let mut sum_sq = vec![0.0f64; n * 3];
        let mut count = 0.0f64;
        for window in windows {
            let motion = &window.truth;
            let anchor = horizontal_anchor(motion);
            for frame in 0..WINDOW {
                let (_, positions) =
                    forward_kinematics(skeleton, window.rest_offsets_m, motion, frame);
                for (j, p) in positions.iter().enumerate() {
                    for (axis, v) in (*p - anchor).to_array().into_iter().enumerate() {
                        sum[j * 3 + axis] += v as f64;
                        sum_sq[j * 3 + axis] += (v as f64) * (v as f64);
                    }
                }
                count += 1.0;
            }
        }
        let count = count.max(1.0);
        let mean: Vec<f32> = sum.iter().map(|s| (s / count) as f32).collect();
        let std = sum_sq
            .iter()
            .zip(&mean)
            .map(|(q, &m)| ((q / count - (m as f64).powi(2)).max(0.0).sqrt() as f32).max(1e-3))
            .collect();
        PositionStats { mean, std }
    }
}

fn horizontal_anchor(motion: &Motion) -> Vec3 {
    let root = motion.root_at(BEFORE);
    Vec3::new(root.x, 0.0, root.z)
}

/// Metrics over the masked frames of a set of windows (means over windows).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// The paper's loss: mean over masked frames, joints and angles of `|Δ euler| / (1 + depth)`.
    pub paper_loss: f64,
    /// Mean geodesic angle between predicted and true local rotations, degrees.
    pub rotation_error_deg: f64,
    /// Mean distance between predicted and true global joint positions, centimetres.
    pub position_error_cm: f64,
    /// Mean distance between predicted and true root positions, centimetres (the part of the
    /// position error that the root's translation makes).
    #[serde(default)]
    pub root_error_cm: f64,
    /// LAFAN1 L2Q: per frame, the L2 norm over joints of global quaternion differences; mean.
    pub l2q: f64,
    /// LAFAN1 L2P: the same on normalised global positions.
    pub l2p: f64,
    /// LAFAN1 NPSS on global quaternions of the masked frames.
    pub npss: f64,
    /// Mean over masked frames of the deepest self-penetration, millimetres (with a meter).
    pub penetration_mm: Option<f64>,
    /// Share of masked frames with any penetration above 1 mm (with a meter).
    pub penetration_share: Option<f64>,
    /// Windows evaluated.
    pub n_windows: usize,
}

/// Evaluates `predictions[i]` against dataset window `window_idx[i]` on the masked frames.
pub fn evaluate(
    dataset: &Dataset,
    window_idx: &[usize],
    predictions: &[Motion],
    position_stats: &PositionStats,
    meter: Option<&dyn PenetrationMeter>,
) -> Result<Metrics, Error> {
    let windows: Vec<Window> = window_idx
        .iter()
        .map(|&w| Window::of_dataset(dataset, w))
        .collect();
    evaluate_windows(
        &topology_of(dataset),
        &windows,
        predictions,
        position_stats,
        meter,
    )
}

/// Evaluates `predictions[i]` against `windows[i]` on the masked frames, on `skeleton`.
pub fn evaluate_windows(
    skeleton: &Topology,
    windows: &[Window],
    predictions: &[Motion],
    position_stats: &PositionStats,
    meter: Option<&dyn PenetrationMeter>,
) -> Result<Metrics, Error> {
    if windows.len() != predictions.len() {
        return Err(Error::Mismatch(format!(
            "{} windows but {} predictions",
            windows.len(),
            predictions.len()
        )));
    }
    let n = skeleton.parents.len();
    if position_stats.std.len() != n * 3 {
        return Err(Error::Mismatch(format!(
            "position statistics for {} joints, skeleton of {n}",
            position_stats.std.len() / 3
        )));
    }
    let masked = masked_frames();
    let n_masked = masked.len();
    let mut total = Metrics::default();
    let mut npss_emd_weighted = 0.0f64;
    let mut npss_weight = 0.0f64;
    let mut pen_mm = 0.0f64;
    let mut pen_frames = 0usize;
    for (w, (window, predicted)) in windows.iter().zip(predictions).enumerate() {
        if predicted.euler.len() != WINDOW * n * 3 || predicted.root.len() != WINDOW * 3 {
            return Err(Error::Mismatch(format!(
                "prediction for window {w} has {} Euler and {} root values, expected {} and {}",
                predicted.euler.len(),
                predicted.root.len(),
                WINDOW * n * 3,
                WINDOW * 3
            )));
        }
        if window.truth.euler.len() != WINDOW * n * 3
            || window.truth.root.len() != WINDOW * 3
            || window.rest_offsets_m.len() != n
        {
            return Err(Error::Mismatch(format!(
                "window {w} does not fit a skeleton of {n} joints"
            )));
        }
        let truth = &window.truth;
        let character = window.character;
        let offsets = window.rest_offsets_m;
        let anchor = horizontal_anchor(truth);
        let mut loss = 0.0f64;
        let mut rot = 0.0f64;
        let mut pos = 0.0f64;
        let mut root = 0.0f64;
        let mut l2q = 0.0f64;
        let mut l2p = 0.0f64;
        let mut true_quats: Vec<Vec<f32>> = Vec::with_capacity(n_masked);
        let mut pred_quats: Vec<Vec<f32>> = Vec::with_capacity(n_masked);
        for frame in masked.clone() {
            for joint in 0..n {
                let weight = 1.0 / (1.0 + skeleton.depths[joint] as f64);
                for axis in 0..3 {
                    let i = (frame * n + joint) * 3 + axis;
                    loss += weight * (predicted.euler[i] - truth.euler[i]).abs() as f64;
                }
                let a = predicted.local(frame, joint, n);
                let b = truth.local(frame, joint, n);
                rot += geodesic_deg(a, b);
            }
            root += (predicted.root_at(frame) - truth.root_at(frame)).length() as f64 * 100.0;
            let (true_rot, true_pos) = forward_kinematics(skeleton, offsets, truth, frame);
            let (pred_rot, pred_pos) = forward_kinematics(skeleton, offsets, predicted, frame);
            let mut q_sq = 0.0f64;
            let mut p_sq = 0.0f64;
            let mut tq = Vec::with_capacity(n * 4);
            let mut pq = Vec::with_capacity(n * 4);
            for joint in 0..n {
                pos += (pred_pos[joint] - true_pos[joint]).length() as f64 * 100.0;
                let t = true_rot[joint].normalize();
                let mut p = pred_rot[joint].normalize();
                if t.dot(p) < 0.0 {
                    p = -p;
                }
                q_sq += (p - t).length_squared() as f64;
                tq.extend_from_slice(&t.to_array());
                pq.extend_from_slice(&p.to_array());
                let tp = true_pos[joint] - anchor;
                let pp = pred_pos[joint] - anchor;
                for axis in 0..3 {
                    let c = joint * 3 + axis;
                    let d = (pp[axis] - tp[axis]) / position_stats.std[c];
                    p_sq += (d as f64) * (d as f64);
                }
            }
            l2q += q_sq.sqrt();
            l2p += p_sq.sqrt();
            true_quats.push(tq);
            pred_quats.push(pq);
            if let Some(meter) = meter {
                let depth = meter.penetration_m(character, &pred_rot, &pred_pos) as f64;
                pen_mm += depth * 1000.0;
                if depth > contract::PENETRATION_THRESHOLD_M as f64 {
                    pen_frames += 1;
                }
            }
        }
        total.paper_loss += loss / (n_masked * n * 3) as f64;
        total.rotation_error_deg += rot / (n_masked * n) as f64;
        total.position_error_cm += pos / (n_masked * n) as f64;
        total.root_error_cm += root / n_masked as f64;
        total.l2q += l2q / n_masked as f64;
        total.l2p += l2p / n_masked as f64;
        let (emd, weight) = npss_terms(&true_quats, &pred_quats);
        npss_emd_weighted += emd;
        npss_weight += weight;
        total.n_windows += 1;
    }
    let count = total.n_windows.max(1) as f64;
    total.paper_loss /= count;
    total.rotation_error_deg /= count;
    total.position_error_cm /= count;
    total.root_error_cm /= count;
    total.l2q /= count;
    total.l2p /= count;
    total.npss = if npss_weight > 0.0 {
        npss_emd_weighted / npss_weight
    } else {
        0.0
    };
    if meter.is_some() {
        let frames = (total.n_windows * n_masked).max(1) as f64;
        total.penetration_mm = Some(pen_mm / frames);
        total.penetration_share = Some(pen_frames as f64 / frames);
    }
    Ok(total)
}

fn geodesic_deg(a: Quat, b: Quat) -> f64 {
    let dot = a.normalize().dot(b.normalize()).abs().min(1.0) as f64;
    (2.0 * dot.acos()).to_degrees()
}

/// NPSS of one sequence as in LAFAN1's `benchmarks.py`: real parts of the DFT along time, their
/// squares normalised per channel, the L1 distance of the cumulative spectra (EMD), weighted by
/// each true channel's total power. Returns (sum of weight * EMD, sum of weights) so that windows
/// can be pooled as `np.average` pools the batch.
fn npss_terms(truth: &[Vec<f32>], predicted: &[Vec<f32>]) -> (f64, f64) {
    let t = truth.len();
    if t == 0 {
        return (0.0, 0.0);
    }
    let channels = truth[0].len();
    let mut emd_weighted = 0.0;
    let mut weights = 0.0;
    for c in 0..channels {
        let power = |seq: &[Vec<f32>]| -> Vec<f64> {
            (0..t)
                .map(|k| {
                    let re: f64 = (0..t)
                        .map(|n| {
                            seq[n][c] as f64
                                * (std::f64::consts::TAU * (k * n) as f64 / t as f64).cos()
                        })
                        .sum();
                    re * re
                })
                .collect()
        };
        let gt = power(truth);
        let pr = power(predicted);
        let gt_total: f64 = gt.iter().sum();
        let pr_total: f64 = pr.iter().sum();
        if gt_total <= 0.0 {
            continue;
        }
        let mut cdf_gt = 0.0;
        let mut cdf_pr = 0.0;
        let mut emd = 0.0;
        for k in 0..t {
            cdf_gt += gt[k] / gt_total;
            cdf_pr += if pr_total > 0.0 {
                pr[k] / pr_total
            } else {
                0.0
            };
            emd += (cdf_pr - cdf_gt).abs();
        }
        emd_weighted += emd * gt_total;
        weights += gt_total;
    }
    (emd_weighted, weights)
}

/// The baseline: local rotations slerped between frames 9 and 30, the root interpolated linearly;
/// observed frames are copied. Euler angles are converted back choosing, per frame, the solution
/// nearest the previous frame's.
pub fn slerp_baseline(truth: &Motion, n_joints: usize) -> Motion {
    let mut out = truth.clone();
    let span = (AFTER - BEFORE) as f32;
    for frame in masked_frames() {
        let t = (frame - BEFORE) as f32 / span;
        for joint in 0..n_joints {
            let a = truth.local(BEFORE, joint, n_joints);
            let b = truth.local(AFTER, joint, n_joints);
            let q = a.slerp(b, t);
            let i = (frame * n_joints + joint) * 3;
            let previous = [
                out.euler[i - n_joints * 3],
                out.euler[i - n_joints * 3 + 1],
                out.euler[i - n_joints * 3 + 2],
            ];
            let e = euler_near(q, previous);
            out.euler[i..i + 3].copy_from_slice(&e);
        }
        let a = truth.root_at(BEFORE);
        let b = truth.root_at(AFTER);
        let r = a.lerp(b, t);
        out.root[frame * 3..frame * 3 + 3].copy_from_slice(&r.to_array());
    }
    out
}

/// The model's starting point: every Euler angle and the root interpolated linearly between
/// frames 9 and 30 (what the encoder's residual is added to); observed frames are copied.
pub fn linear_baseline(truth: &Motion, n_joints: usize) -> Motion {
    let mut out = truth.clone();
    let span = (AFTER - BEFORE) as f32;
    let width = n_joints * 3;
    for frame in masked_frames() {
        let t = (frame - BEFORE) as f32 / span;
        for i in 0..width {
            let a = truth.euler[BEFORE * width + i];
            let b = truth.euler[AFTER * width + i];
            out.euler[frame * width + i] = a + (b - a) * t;
        }
        for i in 0..3 {
            let a = truth.root[BEFORE * 3 + i];
            let b = truth.root[AFTER * 3 + i];
            out.root[frame * 3 + i] = a + (b - a) * t;
        }
    }
    out
}

/// Cubic Hermite interpolation between frames 9 and 30 with the end velocities of the observed
/// motion (frames 8 to 9 and 30 to 31), so the curve leaves and joins the motion at its own
/// speed; `angle_share` and `root_share` blend the Euler angles and the root between the straight
/// line (0) and the cubic (1). The encoder's default base is `(0.5, 1.0)` (model::Base).
pub fn cubic_baseline(
    truth: &Motion,
    n_joints: usize,
    angle_share: f32,
    root_share: f32,
) -> Motion {
    let mut out = truth.clone();
    let span = (AFTER - BEFORE) as f32;
    let curve = |values: &[f32], width: usize, i: usize, t: f32| {
        let p0 = values[BEFORE * width + i];
        let p1 = values[AFTER * width + i];
        // Velocities per frame, scaled to the unit interval of the gap.
        let m0 = (p0 - values[(BEFORE - 1) * width + i]) * span;
        let m1 = (values[(AFTER + 1) * width + i] - p1) * span;
        let [h00, h10, h01, h11] = contract::hermite_basis(t);
        let cubic = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1;
        (cubic, p0 + (p1 - p0) * t)
    };
    let width = n_joints * 3;
    for frame in masked_frames() {
        let t = (frame - BEFORE) as f32 / span;
        for i in 0..width {
            let (cubic, linear) = curve(&truth.euler, width, i, t);
            out.euler[frame * width + i] = linear + angle_share * (cubic - linear);
        }
        for i in 0..3 {
            let (cubic, linear) = curve(&truth.root, 3, i, t);
            out.root[frame * 3 + i] = linear + root_share * (cubic - linear);
        }
    }
    out
}

/// The YXZ Euler angles of `q` nearest (L1) to `reference`, over both solutions and 2π shifts.
fn euler_near(q: Quat, reference: [f32; 3]) -> [f32; 3] {
    use std::f32::consts::{PI, TAU};
    let [y, x, z] = contract::quat_to_euler(q);
    let candidates = [[y, x, z], [y + PI, PI - x, z + PI]];
    let wrap = |v: f32, r: f32| v + TAU * ((r - v) / TAU).round();
    candidates
        .iter()
        .map(|c| {
            let e = [
                wrap(c[0], reference[0]),
                wrap(c[1], reference[1]),
                wrap(c[2], reference[2]),
            ];
            let d: f32 = (0..3).map(|i| (e[i] - reference[i]).abs()).sum();
            (d, e)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, e)| e)
        .unwrap_or([y, x, z])
}

#[cfg(test)]
mod tests;

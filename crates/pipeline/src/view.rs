//! What the browser viewer (`inbetween view`) shows beside a predict result: per-frame errors and
//! self-penetration of every copy (by the evaluation's own hull meter), the copies' labels and
//! places, and the character's proxy cylinders. Written as `<out>.view.json` next to the GLB.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use contract::{END_MASKED, FIRST_MASKED, WINDOW};
use glam::Vec3;
use motion_data::Clip;
use serde::{Deserialize, Serialize};

/// The version of the sidecar's layout; the page refuses any other.
pub const FORMAT: u32 = 1;

/// A frame counts as penetrating when the deepest limb-body penetration beyond the rest pose exceeds
/// this (the evaluation's `penetration_share` threshold: 1 mm).
pub use contract::PENETRATION_THRESHOLD_M;

/// The sidecar document.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ViewData {
    /// Layout version ([`FORMAT`]).
    pub format: u32,
    /// Frames per second of the animation.
    pub fps: f32,
    /// Frames in the clip.
    pub frames: usize,
    /// First predicted frame.
    pub first_masked: usize,
    /// One past the last predicted frame.
    pub end_masked: usize,
    /// The character's name.
    pub character: String,
    /// What predicted (the model's design), for the page's title.
    pub model: String,
    /// Where the window came from (the clip file and its first frame).
    pub source: String,
    /// Penetration threshold (centimetres) behind `penetrating`.
    pub penetration_threshold_cm: f32,
    /// The copies, in the GLB's order.
    pub copies: Vec<SceneCopy>,
    /// The character's proxy cylinders, in skeleton order (rest pose, character space).
    pub proxies: Vec<ProxyCylinder>,
}

/// One animated copy of the character in the scene.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SceneCopy {
    /// The GLB node name of the copy's root (its joints are `<label>:<joint>` when there are several).
    pub label: String,
    /// `truth`, `model` or `baseline`.
    pub role: String,
    /// The copy's offset in the scene (metres).
    pub offset: [f32; 3],
    /// Summary over the predicted frames (none for the truth).
    pub summary: Option<Summary>,
    /// Mean joint position error against the truth per frame (centimetres; 0 outside the gap).
    pub position_error_cm: Vec<f32>,
    /// Deepest penetration beyond the rest pose per frame (centimetres).
    pub penetration_cm: Vec<f32>,
    /// Per frame, the limb joints penetrating the body beyond the threshold.
    pub penetrating: Vec<Vec<String>>,
}

/// The evaluation's measures of one copy over the predicted frames.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    /// The paper's loss.
    pub paper_loss: f64,
    /// Mean joint position error (cm).
    pub position_error_cm: f64,
    /// Mean rotation error (degrees).
    pub rotation_error_deg: f64,
    /// Mean deepest penetration over the gap (mm).
    pub penetration_mm: Option<f64>,
}

impl From<&eval::Metrics> for Summary {
    fn from(m: &eval::Metrics) -> Self {
        Self {
            paper_loss: m.paper_loss,
            position_error_cm: m.position_error_cm,
            rotation_error_deg: m.rotation_error_deg,
            penetration_mm: m.penetration_mm,
        }
    }
}

/// One proxy cylinder: from the joint to the segment end, in the rest pose.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ProxyCylinder {
    /// Joint name.
    pub joint: String,
    /// Radius (metres).
    pub radius_m: f32,
    /// Segment start (the joint), character space, rest pose.
    pub start: [f32; 3],
    /// Segment end, character space, rest pose.
    pub end: [f32; 3],
}

/// A copy to describe: its label, role, offset, clip and (for predictions) its summary.
pub struct CopyInput<'a> {
    /// GLB label.
    pub label: &'a str,
    /// `truth`, `model` or `baseline`.
    pub role: &'a str,
    /// Offset in the scene.
    pub offset: Vec3,
    /// The copy's motion (40 frames).
    pub clip: &'a Clip,
    /// Its measures (none for the truth).
    pub metrics: Option<&'a eval::Metrics>,
}

/// Describes the copies of one predict result for the viewer. `truth` is the reference of the
/// per-frame errors (None where there is no truth, a gap or a transition: the errors are 0).
pub fn view_data(
    body: &crate::predict::Body,
    truth: Option<&Clip>,
    copies: &[CopyInput<'_>],
    model: &str,
    source: &str,
) -> Result<ViewData> {
    let skeleton = &body.character.skeleton;
    let hulls = body.hulls();
    let world = |clip: &Clip, frame: usize| {
        motion_data::forward_kinematics(
            skeleton,
            &clip.rotations[frame],
            clip.root_positions[frame],
        )
        .1
    };
    if let Some(truth) = truth.filter(|t| t.n_frames() != WINDOW) {
        bail!(
            "the viewer describes {WINDOW}-frame windows; the truth has {} frames",
            truth.n_frames()
        );
    }
    // The truth's joint positions, once for every copy's errors.
    let truth_positions: Vec<Option<Vec<Vec3>>> =
        (0..WINDOW).map(|f| truth.map(|t| world(t, f))).collect();
    let mut described = Vec::with_capacity(copies.len());
    for copy in copies {
        if copy.clip.n_frames() != WINDOW {
            bail!(
                "the viewer describes {WINDOW}-frame windows; the copy '{}' has {} frames",
                copy.label,
                copy.clip.n_frames()
            );
        }
        let mut position_error_cm = Vec::with_capacity(WINDOW);
        let mut penetration_cm = Vec::with_capacity(WINDOW);
        let mut penetrating = Vec::with_capacity(WINDOW);
        for (frame, b) in truth_positions.iter().enumerate() {
            let error = match b {
                Some(b) if (FIRST_MASKED..END_MASKED).contains(&frame) => {
                    let a = world(copy.clip, frame);
                    let sum: f32 = a.iter().zip(b).map(|(p, q)| (*p - *q).length()).sum();
                    100.0 * sum / a.len().max(1) as f32
                }
                _ => 0.0,
            };
            position_error_cm.push(error);
            let pairs = hulls
                .pair_penetrations(&copy.clip.rotations[frame], copy.clip.root_positions[frame]);
            let deepest = pairs.iter().map(|p| p.2).fold(0.0, f32::max);
            penetration_cm.push(100.0 * deepest);
            let mut limbs: Vec<String> = pairs
                .into_iter()
                .filter(|p| p.2 > PENETRATION_THRESHOLD_M)
                .map(|p| p.0)
                .collect();
            limbs.sort();
            limbs.dedup();
            penetrating.push(limbs);
        }
        described.push(SceneCopy {
            label: copy.label.to_string(),
            role: copy.role.to_string(),
            offset: copy.offset.to_array(),
            summary: copy.metrics.map(Summary::from),
            position_error_cm,
            penetration_cm,
            penetrating,
        });
    }
    let proxies = body
        .morphology
        .joints
        .iter()
        .map(|p| ProxyCylinder {
            joint: p.name.clone(),
            radius_m: p.radius_m,
            start: p.start,
            end: p.end,
        })
        .collect();
    Ok(ViewData {
        format: FORMAT,
        fps: copies
            .first()
            .map(|c| c.clip.fps)
            .unwrap_or(contract::WINDOW_FPS),
        frames: WINDOW,
        first_masked: FIRST_MASKED,
        end_masked: END_MASKED,
        character: body.character.name.clone(),
        model: model.to_string(),
        source: source.to_string(),
        penetration_threshold_cm: 100.0 * PENETRATION_THRESHOLD_M,
        copies: described,
        proxies,
    })
}

/// Where the sidecar of `glb` lives: `pred.glb` -> `pred.view.json`.
pub fn sidecar_path(glb: &Path) -> PathBuf {
    glb.with_extension("view.json")
}

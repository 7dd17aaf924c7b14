//! In-betweening on a user's own character and clip: load any skinned glTF body and any BVH or
//! animated glTF clip, retarget, fill the gap of one window with a trained model, and measure it
//! against the truth and the SLERP baseline.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use contract::{END_MASKED, FIRST_MASKED, WINDOW};
use glam::Vec3;
use motion_data::{Bvh, Clip, JointMap};

/// A loaded character reduced to the canonical skeleton, with its morphology.
pub struct Body {
    /// The character on the canonical skeleton.
    pub character: makehuman::Character,
    /// Its bone lengths and proxy radii.
    pub morphology: rig_proxy::Morphology,
    /// Its collision hulls, built on first use (the measures and the viewer's sidecar share them).
    hulls: std::sync::OnceLock<motion_data::BodyHulls>,
}

impl Body {
    /// The character's collision hulls (the evaluation's), built once.
    pub fn hulls(&self) -> &motion_data::BodyHulls {
        self.hulls
            .get_or_init(|| motion_data::BodyHulls::new(&self.character, &Default::default()))
    }
}

/// Loads any skinned glTF character, reduces it to the canonical skeleton (through `mapping` when its
/// joints have other names) and fits its proxies; `skin` picks one of a file's several skins.
pub fn load_body(path: &Path, mapping: Option<&Path>, skin: Option<usize>) -> Result<Body> {
    let config = rig_proxy::LoadConfig { skin };
    let (character, _) = rig_proxy::load_character(path, &config)?;
    let map = mapping.map(JointMap::read).transpose()?;
    let character = motion_data::canonicalize_character(&character, map.as_ref())
        .with_context(|| format!("character {}", path.display()))?;
    let morphology = rig_proxy::fit_proxies(&character);
    Ok(Body {
        character,
        morphology,
        hulls: std::sync::OnceLock::new(),
    })
}

/// The data protocol of a checkpoint's training data (v1 when it records none): a clip to predict
/// must be retargeted and resampled the same way.
pub fn protocol_of(config: &model::CheckpointConfig) -> Result<motion_data::DataProtocol> {
    motion_data::DataProtocol::try_from(config.data_protocol.unwrap_or(1))
        .map_err(|e| anyhow::anyhow!("the checkpoint's {e}: a newer version wrote it?"))
}

/// Reads a clip and retargets it to the character at 30 fps under `protocol` (the model's:
/// [`protocol_of`]).
pub fn load_clip(
    path: &Path,
    mapping: Option<&Path>,
    body: &Body,
    protocol: motion_data::DataProtocol,
) -> Result<Clip> {
    let name = path.to_string_lossy().to_lowercase();
    let (bvh, default_map) = if name.ends_with(".glb") || name.ends_with(".gltf") {
        let (source, clip) = motion_data::read_gltf_animation(path, None)?;
        let ends: Vec<Vec3> = rig_proxy::fit_proxies(&source)
            .joints
            .iter()
            .map(|p| Vec3::from(p.end))
            .collect();
        (
            Bvh::from_clip(&source.skeleton, &clip, &ends),
            JointMap::canonical(),
        )
    } else {
        (Bvh::read(path)?, JointMap::cmu())
    };
    let map = match mapping {
        Some(m) => JointMap::read(m)?,
        None => default_map,
    };
    let clip =
        motion_data::retarget_as(&bvh, path, &map, &body.character.skeleton, protocol.roll())?;
    Ok(protocol.resample(&clip, 30.0))
}

fn window(clip: &Clip, start: usize) -> Clip {
    Clip {
        fps: clip.fps,
        rotations: clip.rotations[start..start + WINDOW].to_vec(),
        root_positions: clip.root_positions[start..start + WINDOW].to_vec(),
    }
}

/// Euler angles `[40, J, 3]` of a window, unwrapped and re-wrapped so frame 0 is in (-pi, pi].
fn euler_of(clip: &Clip) -> Vec<f32> {
    motion_data::window_euler(&motion_data::to_euler_unwrapped(clip), 0)
}

fn root_of(clip: &Clip) -> Vec<f32> {
    clip.root_positions
        .iter()
        .flat_map(|p| p.to_array())
        .collect()
}

/// A clip whose masked frames come from `euler`/`root` and whose kept frames are `truth`'s, exactly.
fn merge(truth: &Clip, euler: &[f32], root: &[f32]) -> Clip {
    let n_joints = truth.rotations[0].len();
    let mut out = truth.clone();
    for frame in FIRST_MASKED..END_MASKED {
        for j in 0..n_joints {
            let e = &euler[(frame * n_joints + j) * 3..(frame * n_joints + j) * 3 + 3];
            out.rotations[frame][j] = motion_data::from_euler([e[0], e[1], e[2]]);
        }
        out.root_positions[frame] = Vec3::from_slice(&root[frame * 3..frame * 3 + 3]);
    }
    out
}

/// Resolves a run folder to its best checkpoint.
/// (A checkpoint folder is returned as it is.)
pub fn checkpoint_dir(path: &Path) -> PathBuf {
    if path.join(model::CONFIG_FILE).is_file() {
        path.to_path_buf()
    } else {
        path.join("best")
    }
}

/// What [`in_between`] computed for one window.
pub struct InBetween {
    /// The window as captured (retargeted to the body).
    pub truth: Clip,
    /// The model's prediction of the masked frames (the kept frames are the truth's, exactly).
    pub predicted: Clip,
    /// The SLERP baseline of the masked frames.
    pub baseline: Clip,
    /// The radii given to the model (the body's, or the swap body's).
    pub radii: Vec<f32>,
    /// The prediction's measures against the truth.
    pub metrics: eval::Metrics,
    /// The baseline's measures against the truth.
    pub baseline_metrics: eval::Metrics,
    /// The measures of the model's own base curve, the prediction with no correction (None for
    /// a model without a base): what the encoder adds is the difference to [`InBetween::metrics`].
    pub base_metrics: Option<eval::Metrics>,
    /// Mean upper-arm elevation over the gap (degrees from hanging down): truth, prediction,
    /// baseline.
    pub arm_elevation_deg: [f64; 3],
    /// Where the body lies outside the training characters' range.
    pub warnings: Vec<String>,
}

/// Checks that a model was trained on the body's (canonical) joints.
pub fn check_model_fits(model: &model::Model, body: &Body, checkpoint: &Path) -> Result<()> {
    let names = body.character.skeleton.names();
    if model.config.joint_names != names {
        bail!(
            "the checkpoint {} was trained with another joint list ({}) than this character's canonical skeleton ({}); \
             use a checkpoint trained on the canonical skeleton",
            checkpoint.display(),
            model.config.joint_names.join(", "),
            names.join(", ")
        );
    }
    Ok(())
}

/// Fills the masked frames of the window of `clip` starting at `start` (30 fps frames) with the
/// model, on `body` (with `radius_body`'s radii for the swap test), and measures the prediction
/// and the SLERP baseline against the truth. `clip_path` names the clip in errors.
pub fn in_between(
    model: &model::Model,
    body: &Body,
    clip: &Clip,
    clip_path: &Path,
    start: usize,
    radius_body: Option<&Body>,
) -> Result<InBetween> {
    if clip.n_frames() < WINDOW {
        bail!(
            "the clip {} has {} frames at 30 fps; in-betweening needs a window of {WINDOW}",
            clip_path.display(),
            clip.n_frames()
        );
    }
    if start > clip.n_frames() - WINDOW {
        bail!(
            "--start {} is past the end: the clip {} has {} frames at 30 fps, so the last valid start is {}",
            start,
            clip_path.display(),
            clip.n_frames(),
            clip.n_frames() - WINDOW
        );
    }
    let n_joints = body.character.skeleton.len();
    let truth = window(clip, start);
    let truth_euler = euler_of(&truth);
    let truth_root = root_of(&truth);
    let lengths = body.morphology.bone_lengths();
    let radii = radius_body
        .map(|b| b.morphology.radii())
        .unwrap_or_else(|| body.morphology.radii());
    let sample = tokens::Sample {
        euler: &truth_euler,
        root: &truth_root,
        bone_lengths_m: &lengths,
        radii_m: &radii,
    };
    if let Some(bad) = lengths.iter().chain(&radii).find(|v| !v.is_finite()) {
        bail!(
            "the character's bone lengths or proxy radii are not finite ({bad}): its joints or \
             vertices hold values beyond range; nothing predicted"
        );
    }
    let prediction = model.predict(&[sample])?.remove(0);
    if prediction
        .euler
        .iter()
        .chain(&prediction.root)
        .any(|v| !v.is_finite())
    {
        bail!(
            "the model's prediction for the window at {start} of {} is not finite (the checkpoint's \
             weights or the clip's values are out of range); nothing written",
            clip_path.display()
        );
    }
    let predicted = merge(&truth, &prediction.euler, &prediction.root);
    let truth_motion = eval::Motion {
        euler: truth_euler.clone(),
        root: truth_root.clone(),
    };
    let baseline_motion = eval::slerp_baseline(&truth_motion, n_joints);
    let baseline = merge(&truth, &baseline_motion.euler, &baseline_motion.root);
    // The measures of one window on this body (eval's, as for a test set).
    let skeleton = &body.character.skeleton;
    let eval_skeleton = skeleton.topology();
    let rest_offsets_m = motion_data::character_info(&body.character).rest_offsets_m;
    let window = eval::Window {
        truth: truth_motion.clone(),
        character: 0,
        rest_offsets_m: &rest_offsets_m,
    };
    let stats = eval::PositionStats::of_windows(&eval_skeleton, std::slice::from_ref(&window));
    let meter = crate::BodyMeter(body.hulls());
    let predicted_motion = eval::Motion {
        euler: prediction.euler.clone(),
        root: prediction.root.clone(),
    };
    let measure = |motion: &eval::Motion| {
        eval::evaluate_windows(
            &eval_skeleton,
            std::slice::from_ref(&window),
            std::slice::from_ref(motion),
            &stats,
            Some(&meter),
        )
    };
    let metrics = measure(&predicted_motion)?;
    let baseline_metrics = measure(&baseline_motion)?;
    let base_metrics = match model.config.model.base {
        model::Base::None => None,
        model::Base::Cubic {
            angle_share,
            root_share,
        } => Some(measure(&eval::cubic_baseline(
            &truth_motion,
            n_joints,
            angle_share,
            root_share,
        ))?),
    };
    let names = skeleton.names();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let elevation =
        |m: &eval::Motion| eval::arm_elevation_of(&eval_skeleton, &names, &rest_offsets_m, m);
    let arm_elevation_deg = [
        elevation(&truth_motion)?,
        elevation(&predicted_motion)?,
        elevation(&baseline_motion)?,
    ];
    let warnings = morphology_warnings(model, body, radius_body);
    Ok(InBetween {
        truth,
        predicted,
        baseline,
        radii,
        metrics,
        baseline_metrics,
        base_metrics,
        arm_elevation_deg,
        warnings,
    })
}

/// The predicted clip as BVH on the body's canonical skeleton.
pub fn bvh_of(body: &Body, clip: &Clip) -> Bvh {
    let ends: Vec<Vec3> = body
        .morphology
        .joints
        .iter()
        .map(|p| Vec3::from(p.end))
        .collect();
    Bvh::from_clip(&body.character.skeleton, clip, &ends)
}

/// Notes when the character's morphology lies outside the training characters' range.
pub fn morphology_warnings(
    model: &model::Model,
    body: &Body,
    radius_body: Option<&Body>,
) -> Vec<String> {
    let Some(range) = &model.config.morphology_range else {
        return Vec::new();
    };
    let mut notes = Vec::new();
    let check = |label: &str, values: &[f32], lo: &[f32], hi: &[f32], notes: &mut Vec<String>| {
        let outside: Vec<String> = values
            .iter()
            .enumerate()
            .filter(|(j, v)| **v < lo[*j] * 0.98 || **v > hi[*j] * 1.02)
            .map(|(j, v)| {
                format!(
                    "{} {:.3} m (training {:.3}..{:.3})",
                    body.character.skeleton.joints()[j].name,
                    v,
                    lo[j],
                    hi[j]
                )
            })
            .collect();
        if !outside.is_empty() {
            notes.push(format!(
                "{label} outside the range of the training characters: {}",
                outside.join(", ")
            ));
        }
    };
    check(
        "bone lengths",
        &body.morphology.bone_lengths(),
        &range.lengths_min_m,
        &range.lengths_max_m,
        &mut notes,
    );
    let radii = radius_body
        .map(|b| b.morphology.radii())
        .unwrap_or_else(|| body.morphology.radii());
    check(
        "radii",
        &radii,
        &range.radii_min_m,
        &range.radii_max_m,
        &mut notes,
    );
    notes
}

/// The paper's Figure 6 for this clip: every 4th frame of the gap, a row per clip.
pub fn picture_strip(
    body: &Body,
    radii: &[f32],
    rows: &[(&str, &Clip)],
    model: &model::Model,
    swapped: bool,
) -> pictures::Canvas {
    let frames: Vec<usize> = (FIRST_MASKED..END_MASKED).step_by(4).collect();
    let names = body.character.skeleton.names();
    let strip_rows: Vec<pictures::StripRow> = rows
        .iter()
        .map(|(label, clip)| pictures::StripRow {
            label: label.to_string(),
            frames: frames
                .iter()
                .map(|&f| {
                    let (r, p) = motion_data::forward_kinematics(
                        &body.character.skeleton,
                        &clip.rotations[f],
                        clip.root_positions[f],
                    );
                    pictures::posed_segments(&body.morphology, &r, &p)
                })
                .collect(),
            radii: radii.to_vec(),
        })
        .collect();
    let first = rows[0].1;
    let facing = first.rotations[0][0] * Vec3::Z;
    let title = format!(
        "{} - {}{}",
        body.character.name,
        model.config.model.tokens.name(),
        if swapped { " - RADIUS SWAP" } else { "" }
    );
    pictures::picture_strip(&strip_rows, &frames, &names, facing, &title)
}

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
    /// The joint mapping guessed for it, when its joints have other names and none was given,
    /// with a line saying what was found.
    pub guessed: Option<(JointMap, String)>,
    /// The user's file and how the canonical body was made from it, to put results back on it.
    pub source: crate::onrig::RigSource,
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

/// Whether a path names a glTF file (`.glb`, `.gltf`, or `.vrm`, which is a GLB).
pub fn is_gltf(path: &Path) -> bool {
    let name = path.to_string_lossy().to_lowercase();
    [".glb", ".gltf", ".vrm"].iter().any(|e| name.ends_with(e))
}

/// The character turned by `turn` and scaled by `scale` (its joints and its mesh).
fn turned(
    character: &makehuman::Character,
    turn: glam::Quat,
    scale: f32,
) -> Result<makehuman::Character> {
    let joints: Vec<makehuman::Joint> = character
        .skeleton
        .joints()
        .iter()
        .map(|j| makehuman::Joint {
            rest_position: turn * j.rest_position * scale,
            ..j.clone()
        })
        .collect();
    let mut mesh = character.mesh.clone();
    for p in mesh.positions.iter_mut() {
        *p = turn * *p * scale;
    }
    for n in mesh.normals.iter_mut() {
        *n = turn * *n;
    }
    Ok(makehuman::Character {
        name: character.name.clone(),
        skeleton: makehuman::Skeleton::new(joints)?,
        mesh,
    })
}

/// Whether every canonical joint name is a joint of the skeleton.
fn has_canonical_names(names: &[String]) -> bool {
    makehuman::CANONICAL_JOINTS
        .iter()
        .all(|(c, _)| names.iter().any(|n| n == c))
}

/// One line on a guessed mapping: how it was found, the up axis, the height, what the rig lacks.
fn guess_line(
    what: &str,
    path: &Path,
    guess: &motion_data::Guess,
    units_per_metre: Option<f64>,
) -> String {
    let missing = if guess.missing.is_empty() {
        String::new()
    } else {
        format!(
            "; it has no {} (placed from their neighbours)",
            guess.missing.join(", ")
        )
    };
    let height = units_per_metre
        .map(|u| format!(", {:.2} m tall", guess.height as f64 / u))
        .unwrap_or_default();
    format!(
        "{what} {}: joints mapped by {}, up axis {}{height}{missing}",
        path.display(),
        guess.found_by,
        guess.up.name(),
    )
}

/// The mapping guessed for a character's own skeleton (metres, glTF's).
pub fn guess_character_mapping(
    character: &makehuman::Character,
    path: &Path,
) -> Result<(JointMap, String)> {
    guess_skeleton_mapping(character, path, "character", "--character-mapping")
}

/// The mapping guessed for a glTF file's skeleton, used as `what` (a character, or a clip), with
/// the flag that overrides it named in the error.
fn guess_skeleton_mapping(
    character: &makehuman::Character,
    path: &Path,
    what: &str,
    flag: &str,
) -> Result<(JointMap, String)> {
    let guess =
        motion_data::guess(&motion_data::RigTree::of_character(character)).map_err(|e| {
            anyhow::anyhow!(
                "{what} {}: no joint mapping could be guessed: {e}. Its joints are: {}. Write one \
                 (see `inbetween mapping`) and pass it with {flag}",
                path.display(),
                character.skeleton.names().join(", ")
            )
        })?;
    let line = guess_line(what, path, &guess, None);
    Ok((JointMap::from_guess("guessed", &guess, 1.0), line))
}

/// Units per metre a figure may come in: metres, centimetres, inches, millimetres, and units of
/// 100 m (a bind pose under an armature scaled by 100, as Blender's exports of game assets are).
const COMMON_UNITS: [f64; 5] = [1.0, 100.0, 39.37, 1000.0, 0.01];

/// The common unit per metre that makes a figure `height` units tall (its head joint above its
/// lowest foot joint) 1.2 to 2.4 m tall, if one does.
pub fn fitting_units(height: f32) -> Option<f64> {
    let h = height as f64;
    COMMON_UNITS
        .into_iter()
        .find(|u| (1.2..=2.4).contains(&(h / u)))
}

/// The height (along +Y) of a character's mesh, in its units.
pub fn mesh_height(character: &makehuman::Character) -> f32 {
    let (low, high) = character
        .mesh
        .positions
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        });
    high - low
}

/// A character's bind units per metre: the common unit that makes its height (in those units)
/// nearest a person's (a cartoon figure of 0.038 units under an armature scaled by 100 is 3.8 m,
/// not 3.8 cm).
pub fn character_units(height: f32) -> f64 {
    fitting_units(height).unwrap_or_else(|| {
        COMMON_UNITS
            .into_iter()
            .min_by(|a: &f64, b: &f64| {
                let off = |u: f64| ((height as f64 / u) / 1.7).ln().abs();
                off(*a).total_cmp(&off(*b))
            })
            .expect("units")
    })
}

/// The mapping guessed for a BVH take's skeleton, with its units from its height.
pub fn guess_clip_mapping(bvh: &Bvh, path: &Path) -> Result<(JointMap, String)> {
    let guess = motion_data::guess(&motion_data::RigTree::of_bvh(bvh)).map_err(|e| {
        anyhow::anyhow!(
            "clip {}: no joint mapping could be guessed: {e}. Its joints are: {}. Write one (see \
             `inbetween mapping`) and pass it with --mapping",
            path.display(),
            bvh.joints
                .iter()
                .map(|j| j.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })?;
    // Only the printed height depends on the units: the root's path is scaled by the legs'
    // lengths. Where no common unit fits (the CMU conversions' units of about 5.6 cm), the figure
    // is read as 1.6 m tall, and the line says so.
    let fitting = fitting_units(guess.height);
    let units = fitting.unwrap_or(guess.height as f64 / 1.6);
    let mut line = guess_line("clip", path, &guess, fitting);
    if fitting.is_none() {
        line.push_str(&format!(
            "; {:.1} units tall, no common unit fits: read as a 1.6 m figure",
            guess.height
        ));
    }
    Ok((JointMap::from_guess("guessed", &guess, units), line))
}

/// Loads any skinned glTF character, reduces it to the canonical skeleton (through `mapping` when its
/// joints have other names; guessed when none is given) and fits its proxies; `skin` picks one of
/// a file's several skins.
pub fn load_body(path: &Path, mapping: Option<&Path>, skin: Option<usize>) -> Result<Body> {
    let config = rig_proxy::LoadConfig { skin };
    let (character, report) = rig_proxy::load_character(path, &config)?;
    let mut guessed = None;
    let map = match mapping {
        Some(m) => Some(JointMap::read(m)?),
        None if has_canonical_names(&character.skeleton.names()) => None,
        None => {
            let (map, mut line) = guess_character_mapping(&character, path)?;
            for note in &report.notes {
                line.push_str("; ");
                line.push_str(note);
            }
            guessed = Some((map.clone(), line));
            Some(map)
        }
    };
    // A skeleton whose rest pose stands along another axis (a Z-up export whose node turns it
    // upright) is turned to +Y, glTF's up and the model's.
    let mut turn = glam::Quat::IDENTITY;
    let mut scale = 1.0f32;
    let character = match &map {
        Some(m) if m.up != motion_data::Up::PosY => {
            turn = m.up.to_y_up();
            turned(&character, turn, 1.0)?
        }
        _ => character,
    };
    // A figure in centimetres, inches or millimetres (a node's scale left out) is brought to metres
    // when one of them makes it 1.2 to 2.4 m tall; any other size is kept and said.
    let character = match guessed.as_mut() {
        Some((_, line)) => {
            let height = mesh_height(&character);
            let units = character_units(height);
            let unit_name = match units {
                100.0 => Some("centimetres"),
                39.37 => Some("inches"),
                1000.0 => Some("millimetres"),
                0.01 => Some("units of 100 m (an armature scaled by 100)"),
                _ => None,
            };
            line.push_str(&format!(
                "; its bind pose read as {} ({:.2} m tall)",
                unit_name.unwrap_or("metres"),
                height as f64 / units
            ));
            if unit_name.is_some() {
                scale = (1.0 / units) as f32;
                turned(&character, glam::Quat::IDENTITY, scale)?
            } else {
                character
            }
        }
        None => character,
    };
    let source = crate::onrig::RigSource {
        path: path.to_path_buf(),
        skin,
        joints: match &map {
            Some(m) => m.joints.clone(),
            None => makehuman::CANONICAL_JOINTS
                .iter()
                .map(|(c, _)| (c.to_string(), c.to_string()))
                .collect(),
        },
        turn,
        scale,
    };
    let character = motion_data::canonicalize_character(&character, map.as_ref())
        .with_context(|| format!("character {}", path.display()))?;
    let morphology = rig_proxy::fit_proxies(&character);
    Ok(Body {
        character,
        morphology,
        guessed,
        source,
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
    Ok(load_clip_guessing(path, mapping, body, protocol)?.0)
}

/// [`load_clip`], with the mapping guessed for the clip (and a line on it) when none was given
/// and the file is not one of the shipped conventions.
pub fn load_clip_guessing(
    path: &Path,
    mapping: Option<&Path>,
    body: &Body,
    protocol: motion_data::DataProtocol,
) -> Result<(Clip, Option<(JointMap, String)>)> {
    load_clip_with(path, mapping, body, protocol, None)
}

/// A glTF file read once and parsed.
fn read_gltf_document(path: &Path) -> Result<gltf::Gltf> {
    let bytes = contract::read_regular_file(path, contract::limits::MAX_INPUT_BYTES)
        .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", path.display()))?;
    Ok(rig_proxy::read_document(path, &bytes)?)
}

/// [`load_clip_guessing`] with the animation of a glTF clip chosen by name (the first when None).
pub fn load_clip_with(
    path: &Path,
    mapping: Option<&Path>,
    body: &Body,
    protocol: motion_data::DataProtocol,
    animation: Option<&str>,
) -> Result<(Clip, Option<(JointMap, String)>)> {
    let (clip, guessed, _) = load_clip_source(path, mapping, body, protocol, animation)?;
    Ok((clip, guessed))
}

/// A clip retargeted to the character at 30 fps, the mapping guessed for it (with its line) when
/// none was given, and the clip as it was read.
pub type LoadedClip = (Clip, Option<(JointMap, String)>, crate::onclip::ClipSource);

/// [`load_clip_with`], also returning the clip as it was read and how it was mapped, to write
/// results back onto its own skeleton ([`crate::onclip`]).
pub fn load_clip_source(
    path: &Path,
    mapping: Option<&Path>,
    body: &Body,
    protocol: motion_data::DataProtocol,
    animation: Option<&str>,
) -> Result<LoadedClip> {
    let mut guessed = None;
    let mut animations = Vec::new();
    let bvh = if is_gltf(path) {
        // One read of the file for its animations' names and the chosen one.
        let document = read_gltf_document(path)?;
        animations = motion_data::gltf_animation_names(&document);
        let names = &animations;
        let chosen = match animation {
            Some(name) => Some(names.iter().position(|n| n == name).ok_or_else(|| {
                anyhow::anyhow!(
                    "{} has no animation '{name}'; it has: {}",
                    path.display(),
                    names.join(", ")
                )
            })?),
            None => None,
        };
        let (source, clip) = motion_data::read_gltf_animation_document(path, &document, chosen)?;
        let ends: Vec<Vec3> = rig_proxy::fit_proxies(&source)
            .joints
            .iter()
            .map(|p| Vec3::from(p.end))
            .collect();
        if mapping.is_none() && !has_canonical_names(&source.skeleton.names()) {
            // Bvh::from_clip writes its units times 100, whatever they are.
            let (map, line) = guess_skeleton_mapping(&source, path, "clip", "--mapping")?;
            let (low, high) = source
                .skeleton
                .joints()
                .iter()
                .map(|j| (map.up.to_y_up() * j.rest_position).y)
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), y| {
                    (lo.min(y), hi.max(y))
                });
            let units = 100.0 * character_units(high - low);
            guessed = Some((
                JointMap {
                    units_per_metre: units,
                    ..map
                },
                line,
            ));
        }
        Bvh::from_clip(&source.skeleton, &clip, &ends)
    } else {
        Bvh::read(path)?
    };
    let map = match mapping {
        Some(m) => JointMap::read(m)?,
        None if is_gltf(path) => match &guessed {
            Some((map, _)) => map.clone(),
            None => JointMap::canonical(),
        },
        None => {
            let cmu = JointMap::cmu();
            let names: Vec<String> = bvh.joints.iter().map(|j| j.name.clone()).collect();
            if cmu.joints.values().all(|n| names.contains(n)) {
                cmu
            } else if has_canonical_names(&names) {
                JointMap::canonical()
            } else {
                let (map, line) = guess_clip_mapping(&bvh, path)?;
                guessed = Some((map.clone(), line));
                map
            }
        }
    };
    let skeleton = &body.character.skeleton;
    let (clip, map) = match guessed.as_mut() {
        Some((guess, line)) => {
            let (clip, chosen, note) = guessed_convention(&bvh, path, map, skeleton, protocol)?;
            guess.position_channels = chosen.position_channels;
            line.push_str(&note);
            (clip, chosen)
        }
        None => (
            motion_data::retarget_as(&bvh, path, &map, skeleton, protocol.roll())?,
            map,
        ),
    };
    // On the character's own floor (a body proportioned otherwise than the source's floats or
    // sinks by the difference); what goes back onto the clip's skeleton fits its own offset.
    let mut clip = clip;
    motion_data::stand_on_rest_floor(&mut clip, &body.character.skeleton);
    let window_rate = protocol.resample(&clip, contract::WINDOW_FPS);
    let source = crate::onclip::ClipSource {
        path: path.to_path_buf(),
        bvh,
        map,
        canonical: clip,
        animations,
    };
    Ok((window_rate, guessed, source))
}

/// A guessed mapping does not know the position channels' convention: the take retargeted under
/// the guess's, else under the other ("absolute"), each once. A take that under neither comes
/// near the floor (one recorded with its hips at the origin, as pose estimators write) is taken
/// under the convention that leaves it nearest, for the caller to place on the character's floor;
/// the note says so. Under neither at all, the last convention's error.
fn guessed_convention(
    bvh: &Bvh,
    path: &Path,
    map: JointMap,
    skeleton: &makehuman::Skeleton,
    protocol: motion_data::DataProtocol,
) -> Result<(Clip, JointMap, String)> {
    let other = JointMap {
        position_channels: motion_data::PositionChannels::Absolute,
        ..map.clone()
    };
    let mut nearest: Option<(Clip, JointMap, f32)> = None;
    let mut refused = None;
    for map in [map, other] {
        let floor = motion_data::Floor::Anywhere;
        match motion_data::retarget_floor(bvh, path, &map, skeleton, protocol.roll(), floor) {
            Ok((clip, None)) => return Ok((clip, map, String::new())),
            Ok((clip, Some(off))) => {
                if nearest.as_ref().is_none_or(|(_, _, b)| off.abs() < b.abs()) {
                    nearest = Some((clip, map, off));
                }
            }
            Err(e) => refused = Some(e),
        }
    }
    let Some((clip, map, off)) = nearest else {
        return Err(refused
            .map(anyhow::Error::from)
            .unwrap_or_else(|| anyhow::anyhow!("no convention to try")));
    };
    let note = format!(
        "; the take never stands on a floor (its lowest joint {:.2} m {} it): placed on the \
         character's",
        off.abs(),
        if off < 0.0 { "below" } else { "above" }
    );
    Ok((clip, map, note))
}

/// The window of a transition from the end of `a` to the start of `b`: `a`'s last 10 frames,
/// 20 frames to fill, `b`'s first 10, with `b` moved (not turned) so that it starts where `a`
/// leaves off: its first root position on the floor plane is `a`'s last one carried on at `a`'s
/// last velocity over the gap. The frames to fill hold `a`'s last pose (the model never sees them).
pub fn transition(a: &Clip, b: &Clip, a_path: &Path, b_path: &Path) -> Result<Clip> {
    let keep = FIRST_MASKED;
    let tail = WINDOW - END_MASKED;
    for (clip, path, need) in [(a, a_path, keep), (b, b_path, tail)] {
        if clip.n_frames() < need.max(2) {
            bail!(
                "the clip {} has {} frames at 30 fps; a transition keeps {need} of it",
                path.display(),
                clip.n_frames()
            );
        }
    }
    let n = a.n_frames();
    let last = a.root_positions[n - 1];
    let velocity = last - a.root_positions[n - 2];
    let gap = (END_MASKED - FIRST_MASKED + 1) as f32;
    let target = last + velocity * gap;
    let shift = Vec3::new(
        target.x - b.root_positions[0].x,
        0.0,
        target.z - b.root_positions[0].z,
    );
    let mut rotations = a.rotations[n - keep..].to_vec();
    let mut root_positions = a.root_positions[n - keep..].to_vec();
    for _ in FIRST_MASKED..END_MASKED {
        rotations.push(a.rotations[n - 1].clone());
        root_positions.push(last);
    }
    rotations.extend(b.rotations[..tail].iter().cloned());
    root_positions.extend(b.root_positions[..tail].iter().map(|p| *p + shift));
    Ok(Clip {
        fps: a.fps,
        rotations,
        root_positions,
    })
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
    /// How far the body (with the radii given) lies from the training bodies, per bone.
    pub family: experiments::FamilyDistance,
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
    let family = experiments::FamilyDistance::of(
        &model.config.normalisation,
        &body.character.skeleton.names(),
        &sample,
        model.config.model.tokens.radius,
    );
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
    let meter = experiments::BodyMeter(body.hulls());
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
        model::Base::Hermite {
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
        family,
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

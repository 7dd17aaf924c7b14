//! `cargo xtask predict`: in-betweening on a user's own character and clip.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use glam::Vec3;
use motion_data::{Bvh, Clip, JointMap, WINDOW};

/// Frames kept before the gap (0..10) and the first kept frame after it (30).
use contract::{END_MASKED, FIRST_MASKED};

#[derive(clap::Args)]
pub struct Args {
    /// A checkpoint folder (`model.safetensors` + `config.json`), or a training run folder
    /// (its `best/` checkpoint is used). Default: the model shipped in `models/time-bone-radius`.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// The character: any skinned glTF the proxies command accepts.
    #[arg(long)]
    pub character: PathBuf,
    /// Joint mapping TOML from canonical joints to the character's joint names (when they are not
    /// the canonical ones).
    #[arg(long)]
    pub character_mapping: Option<PathBuf>,
    /// The motion: BVH (`.bvh`, `.bvh.gz`) or an animated glTF (`.glb`, `.gltf`).
    #[arg(long)]
    pub clip: PathBuf,
    /// Joint mapping TOML from canonical joints to the clip's joint names (default: CMU names for
    /// BVH, canonical names for glTF).
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// First frame of the 40-frame window, at 30 fps after resampling.
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// Output `.glb`: the character animated over the 40 frames with the predicted middle.
    #[arg(long)]
    pub out: PathBuf,
    /// Add the ground truth and the interpolation baseline as two more copies, side by side.
    #[arg(long)]
    pub compare: bool,
    /// Also write the predicted motion as BVH on the character's (canonical) skeleton.
    #[arg(long)]
    pub bvh: Option<PathBuf>,
    /// Also draw a picture strip (every 4th frame of the gap): truth, prediction, baseline.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Predict with another character's radii (the paper's swap test).
    #[arg(long)]
    pub radius_from: Option<PathBuf>,
}

/// A loaded character reduced to the canonical skeleton, with its morphology.
struct Body {
    character: makehuman::Character,
    morphology: rig_proxy::Morphology,
}

fn load_body(path: &Path, mapping: Option<&Path>) -> Result<Body> {
    let (character, _) = rig_proxy::load_character(path, &Default::default())?;
    let map = mapping.map(JointMap::read).transpose()?;
    let character = motion_data::canonicalize_character(&character, map.as_ref())
        .with_context(|| format!("character {}", path.display()))?;
    let morphology = rig_proxy::fit_proxies(&character);
    Ok(Body {
        character,
        morphology,
    })
}

/// Reads a clip and retargets it to the character at 30 fps.
fn load_clip(path: &Path, mapping: Option<&Path>, body: &Body) -> Result<Clip> {
    let name = path.to_string_lossy().to_lowercase();
    let (bvh, default_map) = if name.ends_with(".glb") || name.ends_with(".gltf") {
        let (source, clip) = motion_data::read_gltf_animation(path, None)?;
        let ends: Vec<Vec3> = rig_proxy::fit_proxies(&source)
            .joints
            .iter()
            .map(|p| Vec3::from(p.end))
            .collect();
        let identity: String = makehuman::CANONICAL_JOINTS
            .iter()
            .map(|(n, _)| format!("{n} = \"{n}\"\n"))
            .collect();
        let map = JointMap::parse(
            &format!("name = \"canonical\"\nunits_per_metre = 100.0\n[joints]\n{identity}"),
            Path::new("<canonical names>"),
        )?;
        (Bvh::from_clip(&source.skeleton, &clip, &ends), map)
    } else {
        (Bvh::read(path)?, JointMap::cmu())
    };
    let map = match mapping {
        Some(m) => JointMap::read(m)?,
        None => default_map,
    };
    let clip = motion_data::retarget(&bvh, path, &map, &body.character.skeleton)?;
    Ok(motion_data::resample(&clip, 30.0))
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

/// The model shipped with the project (see its README for data, license and metrics).
pub const SHIPPED_MODEL: &str = "models/time-bone-radius";

/// Resolves a run folder to its best checkpoint.
pub fn checkpoint_dir(path: &Path) -> PathBuf {
    if path.join(model::CONFIG_FILE).is_file() {
        path.to_path_buf()
    } else {
        path.join("best")
    }
}

pub fn run(args: Args) -> Result<()> {
    let given = args
        .checkpoint
        .clone()
        .unwrap_or_else(|| PathBuf::from(SHIPPED_MODEL));
    let checkpoint = checkpoint_dir(&given);
    let model = model::Model::load(&checkpoint, &candle_core::Device::Cpu).with_context(|| {
        format!(
            "loading the checkpoint {} (train one with `cargo xtask train`)",
            given.display()
        )
    })?;
    let body = load_body(&args.character, args.character_mapping.as_deref())?;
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
    let radius_body = args
        .radius_from
        .as_deref()
        .map(|p| load_body(p, args.character_mapping.as_deref()))
        .transpose()?;
    let clip = load_clip(&args.clip, args.mapping.as_deref(), &body)?;
    if clip.n_frames() < WINDOW {
        bail!(
            "the clip {} has {} frames at 30 fps; in-betweening needs a window of {WINDOW}",
            args.clip.display(),
            clip.n_frames()
        );
    }
    if args.start + WINDOW > clip.n_frames() {
        bail!(
            "--start {} is past the end: the clip {} has {} frames at 30 fps, so the last valid start is {}",
            args.start,
            args.clip.display(),
            clip.n_frames(),
            clip.n_frames() - WINDOW
        );
    }
    let truth = window(&clip, args.start);
    let truth_euler = euler_of(&truth);
    let truth_root = root_of(&truth);
    let lengths = body.morphology.bone_lengths();
    let radii = radius_body
        .as_ref()
        .map(|b| b.morphology.radii())
        .unwrap_or_else(|| body.morphology.radii());
    let sample = tokens::Sample {
        euler: &truth_euler,
        root: &truth_root,
        bone_lengths_m: &lengths,
        radii_m: &radii,
    };
    let prediction = model.predict(&[sample])?.remove(0);
    let predicted = merge(&truth, &prediction.euler, &prediction.root);
    let truth_motion = eval::Motion {
        euler: truth_euler.clone(),
        root: truth_root.clone(),
    };
    let baseline_motion = eval::slerp_baseline(&truth_motion, names.len());
    let baseline = merge(&truth, &baseline_motion.euler, &baseline_motion.root);

    // Errors against the ground truth, on the masked frames.
    let dataset = one_window_dataset(&body, &truth_euler, &truth_root);
    let stats = eval::PositionStats::from_windows(&dataset, &[0]);
    let meter = experiments::HullMeter::of(motion_data::BodyHulls::new(
        &body.character,
        &Default::default(),
    ));
    let predicted_motion = eval::Motion {
        euler: prediction.euler.clone(),
        root: prediction.root.clone(),
    };
    let metrics = eval::evaluate(&dataset, &[0], &[predicted_motion], &stats, Some(&meter))?;
    let baseline_metrics =
        eval::evaluate(&dataset, &[0], &[baseline_motion], &stats, Some(&meter))?;

    // Everything is computed: now write.
    let mut instances = vec![makehuman::Instance {
        character: &body.character,
        label: "prediction".into(),
        offset: Vec3::ZERO,
        animation: Some(&predicted),
    }];
    if args.compare {
        instances.push(makehuman::Instance {
            character: &body.character,
            label: "ground-truth".into(),
            offset: Vec3::new(-1.2, 0.0, 0.0),
            animation: Some(&truth),
        });
        instances.push(makehuman::Instance {
            character: &body.character,
            label: "baseline".into(),
            offset: Vec3::new(1.2, 0.0, 0.0),
            animation: Some(&baseline),
        });
    }
    let bvh_out = args.bvh.as_ref().map(|_| {
        let ends: Vec<Vec3> = body
            .morphology
            .joints
            .iter()
            .map(|p| Vec3::from(p.end))
            .collect();
        Bvh::from_clip(&body.character.skeleton, &predicted, &ends)
    });
    let png = args.png.as_ref().map(|_| {
        strip(
            &body,
            &radii,
            &[
                ("GROUND TRUTH", &truth),
                ("PREDICTION", &predicted),
                ("BASELINE", &baseline),
            ],
            &model,
            args.radius_from.is_some(),
        )
    });
    makehuman::write_scene_glb(&args.out, &instances, "in-betweening")?;
    if let (Some(path), Some(bvh)) = (&args.bvh, &bvh_out) {
        bvh.write(path)?;
    }
    if let (Some(path), Some(canvas)) = (&args.png, &png) {
        canvas.write_png(path)?;
    }

    println!(
        "{} on {}: frames {}..{} of {} (30 fps), predicted 10..30 with {}{}",
        args.clip.display(),
        body.character.name,
        args.start,
        args.start + WINDOW,
        clip.n_frames(),
        model.config.model.tokens.name(),
        match &radius_body {
            Some(b) => format!(", with the radii of {} (radius swap)", b.character.name),
            None => String::new(),
        }
    );
    for warning in morphology_warnings(&model, &body, radius_body.as_ref()) {
        println!("note: {warning}");
    }
    for (label, m) in [("prediction", &metrics), ("baseline", &baseline_metrics)] {
        println!(
            "{label:>10}: paper loss {:.4}, rotation {:.2} deg, position {:.2} cm, penetration {:.1} mm",
            m.paper_loss,
            m.rotation_error_deg,
            m.position_error_cm,
            m.penetration_mm.unwrap_or(0.0)
        );
    }
    // The swap test's measure: how far the upper arms are raised from hanging straight down.
    let abduction = |clip: &Clip| -> f32 { mean_arm_elevation_deg(&body.character.skeleton, clip) };
    println!(
        "upper-arm elevation over the gap (mean of both arms, 0 = hanging down): truth {:.1} deg, prediction {:.1} deg, baseline {:.1} deg",
        abduction(&truth),
        abduction(&predicted),
        abduction(&baseline)
    );
    let mut wrote = vec![args.out.display().to_string()];
    wrote.extend(args.bvh.iter().map(|p| p.display().to_string()));
    wrote.extend(args.png.iter().map(|p| p.display().to_string()));
    println!("wrote {}", wrote.join(", "));
    Ok(())
}

fn one_window_dataset(body: &Body, euler: &[f32], root: &[f32]) -> motion_data::Dataset {
    let skeleton = &body.character.skeleton;
    motion_data::Dataset {
        manifest: motion_data::Manifest {
            variant: "predict".into(),
            joints: motion_data::joint_infos(skeleton),
            characters: vec![motion_data::character_info(&body.character)],
            takes: vec![motion_data::TakeInfo {
                file: String::new(),
                id: "clip".into(),
                description: String::new(),
                split: motion_data::Split::Test,
                frames: WINDOW,
                source: String::new(),
                content: String::new(),
                style: String::new(),
            }],
            fps: 30.0,
            window: WINDOW,
            train_stride: WINDOW,
            test_stride: WINDOW,
            euler_order: motion_data::EULER_ORDER.into(),
            seed: 0,
            correction: Vec::new(),
            layout: motion_data::Layout::Windows,
        },
        euler: euler.to_vec(),
        root: root.to_vec(),
        character: vec![0],
        take: vec![0],
        start: vec![0],
        frame: Vec::new(),
    }
}

/// Notes when the character's morphology lies outside the training characters' range.
fn morphology_warnings(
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

/// Mean angle between the upper arms and the downward vertical over the masked frames, degrees.
pub fn mean_arm_elevation_deg(skeleton: &makehuman::Skeleton, clip: &Clip) -> f32 {
    let pairs: Vec<(usize, usize)> = [("upperarm_l", "forearm_l"), ("upperarm_r", "forearm_r")]
        .iter()
        .filter_map(|(a, b)| Some((skeleton.find(a)?, skeleton.find(b)?)))
        .collect();
    let mut total = 0.0;
    let mut count = 0;
    for frame in FIRST_MASKED..END_MASKED {
        let (_, positions) = motion_data::forward_kinematics(
            skeleton,
            &clip.rotations[frame],
            clip.root_positions[frame],
        );
        for &(shoulder, elbow) in &pairs {
            let direction = (positions[elbow] - positions[shoulder]).normalize_or_zero();
            total += direction.dot(-Vec3::Y).clamp(-1.0, 1.0).acos().to_degrees();
            count += 1;
        }
    }
    total / count.max(1) as f32
}

/// The paper's Figure 6 for this clip: every 4th frame of the gap.
fn strip(
    body: &Body,
    radii: &[f32],
    rows: &[(&str, &Clip)],
    model: &model::Model,
    swapped: bool,
) -> rig_proxy::draw::Canvas {
    let frames: Vec<usize> = (FIRST_MASKED..END_MASKED).step_by(4).collect();
    let names = body.character.skeleton.names();
    let strip_rows: Vec<rig_proxy::draw::StripRow> = rows
        .iter()
        .map(|(label, clip)| rig_proxy::draw::StripRow {
            label: label.to_string(),
            frames: frames
                .iter()
                .map(|&f| {
                    let (r, p) = motion_data::forward_kinematics(
                        &body.character.skeleton,
                        &clip.rotations[f],
                        clip.root_positions[f],
                    );
                    rig_proxy::draw::posed_segments(&body.morphology, &r, &p)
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
    rig_proxy::draw::picture_strip(&strip_rows, &frames, &names, facing, &title)
}

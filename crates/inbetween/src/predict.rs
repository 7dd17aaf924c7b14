//! `inbetween predict`: in-betweening on a user's own character and clip
//! (`pipeline::predict`), written as glTF, BVH and a picture strip.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use contract::WINDOW;
use glam::Vec3;
use pipeline::predict::{self, load_body, load_clip_guessing};

#[derive(clap::Args)]
pub struct Args {
    /// A checkpoint folder (`model.safetensors` + `config.json`), or a training run folder
    /// (its `best/` checkpoint is used). Default: the model shipped in `models/one-radius`.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// The character: any skinned glTF the proxies command accepts.
    #[arg(long)]
    pub character: PathBuf,
    /// Which skin of the character to use, when its file has several (0, 1, ...).
    #[arg(long)]
    pub skin: Option<usize>,
    /// Joint mapping TOML from canonical joints to the character's joint names (default: guessed
    /// from the names and the shape of its skeleton; `inbetween mapping` prints the guess).
    #[arg(long)]
    pub character_mapping: Option<PathBuf>,
    /// The motion: BVH (`.bvh`, `.bvh.gz`) or an animated glTF (`.glb`, `.gltf`).
    #[arg(long)]
    pub clip: PathBuf,
    /// The animation of a glTF clip with several, by name (default: the first; the list is
    /// printed).
    #[arg(long)]
    pub animation: Option<String>,
    /// Joint mapping TOML from canonical joints to the clip's joint names (default: the shipped
    /// CMU mapping for files with its names, else guessed from the names and the shape of the
    /// skeleton, units and up axis included; `inbetween mapping` prints the guess).
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// A transition instead of a window of one clip: from the end of `--clip` to the start of
    /// this one (BVH or glTF, mapped as `--clip` is), placed where `--clip` leaves off; the 20
    /// frames between are the model's. There is no truth to measure against.
    #[arg(long, conflicts_with = "start")]
    pub to: Option<PathBuf>,
    /// The window's middle frames are a gap to fill (missing or held keys), not motion to measure
    /// against: no errors are printed and no ground-truth copy is drawn.
    #[arg(long)]
    pub no_truth: bool,
    /// First frame of the 40-frame window, at 30 fps after resampling.
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// Output `.glb`: the character animated over the 40 frames with the predicted middle.
    #[arg(long)]
    pub out: PathBuf,
    /// Add the ground truth and the interpolation baseline as two more copies, side by side.
    #[arg(long)]
    pub compare: bool,
    /// Also write the clip back as BVH on its own skeleton (every joint, name, OFFSET and
    /// channel), at its own frame rate, with the frames inside the gap the prediction's: it
    /// imports onto the original character wherever the clip did.
    #[arg(long, conflicts_with = "to")]
    pub bvh: Option<PathBuf>,
    /// Also write the predicted 40 frames as BVH on the character's canonical skeleton (30 fps).
    #[arg(long)]
    pub canonical_bvh: Option<PathBuf>,
    /// Also write the user's own character file (GLB or VRM) as it came, with the predicted 40
    /// frames as its first animation on their own skeleton (every joint and name kept), to import
    /// into Blender, a game engine or a viewer.
    #[arg(long)]
    pub on_rig: Option<PathBuf>,
    /// Also draw a picture strip (every 4th frame of the gap): truth, prediction, baseline.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Predict with another character's radii (the paper's swap test).
    #[arg(long)]
    pub radius_from: Option<PathBuf>,
    /// Precision of the matrix products (bf16 on AMX; one window of batch 1 mostly runs on the
    /// packed fp32 kernel either way).
    #[arg(long, value_enum, default_value_t = crate::train::PrecisionArg::Fp32)]
    pub precision: crate::train::PrecisionArg,
}

/// The model shipped with the project (see its README for data, license and metrics).
pub const SHIPPED_MODEL: &str = "models/one-radius";

/// The environment variable that names the model `predict` uses without `--checkpoint`.
pub const MODEL_VARIABLE: &str = "INBETWEEN_MODEL";

/// The shipped model, found from any working directory: `$INBETWEEN_MODEL`, else
/// `models/one-radius` under the working directory, beside the binary or two folders above it
/// (`target/release/inbetween` in a checkout), else in the source tree the binary was built from.
pub fn shipped_model() -> Result<PathBuf> {
    if let Some(path) = std::env::var_os(MODEL_VARIABLE) {
        let path = PathBuf::from(path);
        if predict::checkpoint_dir(&path)
            .join(model::CONFIG_FILE)
            .is_file()
        {
            return Ok(path);
        }
        bail!(
            "${MODEL_VARIABLE} names {}, which holds no checkpoint ({} missing)",
            path.display(),
            model::CONFIG_FILE
        );
    }
    let mut places = vec![PathBuf::from(SHIPPED_MODEL)];
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        places.push(dir.join(SHIPPED_MODEL));
        places.push(dir.join("../..").join(SHIPPED_MODEL));
    }
    places.push(crate::source_tree().join(SHIPPED_MODEL));
    for place in &places {
        if place.join(model::CONFIG_FILE).is_file() {
            return Ok(place.clone());
        }
    }
    bail!(
        "the shipped model is in none of: {} (set ${MODEL_VARIABLE} to its folder, or give --checkpoint)",
        places
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// Runs `inbetween predict`: checks the paths, loads, predicts, encodes every output, writes them
/// as one set, then reports.
pub fn run(args: Args) -> Result<()> {
    args.precision.apply();
    let given = match &args.checkpoint {
        Some(path) => path.clone(),
        None => shipped_model()?,
    };
    let sidecar = check_paths(&args, &given)?;
    let loaded = load(&args, &given)?;
    let truth_known = !(args.no_truth || args.to.is_some());
    let result = predict::in_between(
        &loaded.model,
        &loaded.body,
        &loaded.clip,
        &args.clip,
        loaded.start,
        loaded.radius_body.as_ref(),
    )?;
    let encoded = encode(&args, &loaded, &result, truth_known)?;
    // One set: every file is written or none is replaced, and two runs writing the same paths at
    // once leave one run's set.
    let mut files: Vec<(&Path, &[u8])> = vec![(&args.out, &encoded.glb), (&sidecar, &encoded.view)];
    for (path, bytes) in [
        (&args.bvh, &encoded.bvh),
        (&args.canonical_bvh, &encoded.canonical_bvh),
        (&args.png, &encoded.png),
        (&args.on_rig, &encoded.on_rig),
    ] {
        if let (Some(path), Some(bytes)) = (path, bytes) {
            files.push((path, bytes));
        }
    }
    contract::write_set_atomically(&files)?;
    report(&args, &loaded, &result, truth_known, &sidecar);
    Ok(())
}

/// Refuses outputs that are shared or are one of the inputs; returns the viewer's sidecar path.
fn check_paths(args: &Args, given: &Path) -> Result<PathBuf> {
    let mut inputs = vec![args.character.as_path(), args.clip.as_path()];
    inputs.extend(args.to.as_deref());
    inputs.extend(args.radius_from.as_deref());
    inputs.extend(args.mapping.as_deref());
    inputs.extend(args.character_mapping.as_deref());
    let checkpoint_files = [
        predict::checkpoint_dir(given).join(model::WEIGHTS_FILE),
        predict::checkpoint_dir(given).join(model::CONFIG_FILE),
    ];
    inputs.extend(checkpoint_files.iter().map(PathBuf::as_path));
    let sidecar = pipeline::view::sidecar_path(&args.out);
    let mut outputs = vec![
        ("--out", args.out.as_path()),
        ("the viewer's sidecar", sidecar.as_path()),
    ];
    outputs.extend(args.bvh.as_deref().map(|p| ("--bvh", p)));
    outputs.extend(
        args.canonical_bvh
            .as_deref()
            .map(|p| ("--canonical-bvh", p)),
    );
    outputs.extend(args.png.as_deref().map(|p| ("--png", p)));
    outputs.extend(args.on_rig.as_deref().map(|p| ("--on-rig", p)));
    crate::outputs::refuse_shared_outputs(&outputs)?;
    crate::outputs::refuse_overwriting_inputs(&outputs, &inputs)?;
    Ok(sidecar)
}

/// What `predict` works on: the model, the body (and the radius swap's), the window's clip and
/// where the window starts in it, and the clip as read (for `--bvh`).
struct Loaded {
    model: model::Model,
    body: predict::Body,
    radius_body: Option<predict::Body>,
    clip: motion_data::Clip,
    start: usize,
    clip_source: pipeline::onclip::ClipSource,
}

/// Loads the checkpoint, the character (and `--radius-from`'s), the clip (and `--to`'s, for a
/// transition), printing the mappings it guessed.
fn load(args: &Args, given: &Path) -> Result<Loaded> {
    let checkpoint = predict::checkpoint_dir(given);
    let model = model::Model::load(&checkpoint, &candle_core::Device::Cpu).with_context(|| {
        format!(
            "loading the checkpoint {} (train one with `inbetween train`)",
            given.display()
        )
    })?;
    let body = load_body(
        &args.character,
        args.character_mapping.as_deref(),
        args.skin,
    )?;
    predict::check_model_fits(&model, &body, &checkpoint)?;
    let radius_body = args
        .radius_from
        .as_deref()
        .map(|p| load_body(p, args.character_mapping.as_deref(), None))
        .transpose()?;
    let protocol = predict::protocol_of(&model.config)
        .with_context(|| format!("checkpoint {}", checkpoint.display()))?;
    if let Some((_, line)) = &body.guessed {
        println!("{line}");
    }
    let (clip, clip_guess, clip_source) = predict::load_clip_source(
        &args.clip,
        args.mapping.as_deref(),
        &body,
        protocol,
        args.animation.as_deref(),
    )?;
    let names = &clip_source.animations;
    if args.animation.is_none() && names.len() > 1 {
        println!(
            "the clip has {} animations; using the first, '{}' (choose with --animation NAME): {}",
            names.len(),
            names[0],
            names.join(", ")
        );
    }
    if let Some((_, line)) = &clip_guess {
        println!("{line}");
    }
    // A transition: the window is made of the two clips' ends.
    let (clip, start) = match &args.to {
        Some(to) => {
            let (next, next_guess) =
                load_clip_guessing(to, args.mapping.as_deref(), &body, protocol)?;
            if let Some((_, line)) = &next_guess {
                println!("{line}");
            }
            (predict::transition(&clip, &next, &args.clip, to)?, 0)
        }
        None => (clip, args.start),
    };
    Ok(Loaded {
        model,
        body,
        radius_body,
        clip,
        start,
        clip_source,
    })
}

/// Every output's bytes, encoded before anything is written, so that a failure leaves no
/// partial set.
struct Encoded {
    glb: Vec<u8>,
    view: Vec<u8>,
    bvh: Option<Vec<u8>>,
    canonical_bvh: Option<Vec<u8>>,
    png: Option<Vec<u8>>,
    on_rig: Option<Vec<u8>>,
}

/// Encodes the scene (the prediction, and with `--compare` the truth and the baseline beside
/// it), the viewer's sidecar and the optional outputs.
fn encode(
    args: &Args,
    loaded: &Loaded,
    result: &predict::InBetween,
    truth_known: bool,
) -> Result<Encoded> {
    let Loaded {
        model,
        body,
        start,
        clip_source,
        ..
    } = loaded;
    let start = *start;
    // The copies of the scene, once: the GLB's instances and the viewer's sidecar both come from it.
    let mut copies = vec![pipeline::view::CopyInput {
        label: "prediction",
        role: "model",
        offset: Vec3::ZERO,
        clip: &result.predicted,
        metrics: truth_known.then_some(&result.metrics),
    }];
    // Side by side at about 0.7 of the character's height apart (1.2 m for a 1.7 m body).
    let spacing = {
        let height = predict::mesh_height(&body.character);
        if height.is_finite() && height > 0.0 {
            0.7 * height
        } else {
            1.2
        }
    };
    if args.compare {
        if truth_known {
            copies.push(pipeline::view::CopyInput {
                label: "ground-truth",
                role: "truth",
                offset: Vec3::new(-spacing, 0.0, 0.0),
                clip: &result.truth,
                metrics: None,
            });
        }
        copies.push(pipeline::view::CopyInput {
            label: "baseline",
            role: "baseline",
            offset: Vec3::new(spacing, 0.0, 0.0),
            clip: &result.baseline,
            metrics: truth_known.then_some(&result.baseline_metrics),
        });
    }
    let instances: Vec<makehuman::Instance> = copies
        .iter()
        .map(|c| makehuman::Instance {
            character: &body.character,
            label: c.label.into(),
            offset: c.offset,
            animation: Some(c.clip),
        })
        .collect();
    let canonical_bvh = args
        .canonical_bvh
        .as_ref()
        .map(|_| predict::bvh_of(body, &result.predicted));
    let bvh_out = args
        .bvh
        .as_ref()
        .map(|_| {
            pipeline::onclip::bvh_on_clip_skeleton(clip_source, body, &result.predicted, start)
        })
        .transpose()
        .context("putting the prediction back onto the clip's own skeleton")?;
    let png = args.png.as_ref().map(|_| {
        predict::picture_strip(
            body,
            &result.radii,
            &if truth_known {
                vec![
                    ("GROUND TRUTH", &result.truth),
                    ("PREDICTION", &result.predicted),
                    ("BASELINE", &result.baseline),
                ]
            } else {
                vec![
                    ("PREDICTION", &result.predicted),
                    ("BASELINE", &result.baseline),
                ]
            },
            model,
            args.radius_from.is_some(),
        )
    });
    let view = pipeline::view::view_data(
        body,
        truth_known.then_some(&result.truth),
        &copies,
        &format!(
            "{}{}",
            model.config.model.tokens.design.paper_name(),
            if model.config.model.tokens.radius {
                " + radius"
            } else {
                ""
            }
        ),
        &format!(
            "{}, frames {}..{}",
            args.clip.file_name().unwrap_or_default().to_string_lossy(),
            args.start,
            args.start + WINDOW
        ),
    )?;
    // Encode everything before writing anything, so that a failure leaves no partial set.
    let view_bytes = serde_json::to_vec_pretty(&view).context("encoding the viewer's sidecar")?;
    let png_bytes = png
        .as_ref()
        .map(|canvas| canvas.png_bytes())
        .transpose()
        .context("encoding the picture strip")?;
    let glb_bytes = makehuman::glb_bytes(&instances, "in-betweening")?;
    let bvh_text = bvh_out.as_ref().map(|bvh| bvh.to_text());
    let canonical_bvh_text = canonical_bvh.as_ref().map(|bvh| bvh.to_text());
    let rig_bytes = args
        .on_rig
        .as_ref()
        .map(|_| {
            pipeline::onrig::glb_on_user_rig(
                &body.source,
                &body.character.skeleton,
                &result.predicted,
                "prediction",
            )
        })
        .transpose()
        .context("putting the prediction back onto the character's own rig")?;
    Ok(Encoded {
        glb: glb_bytes,
        view: view_bytes,
        bvh: bvh_text.map(String::into_bytes),
        canonical_bvh: canonical_bvh_text.map(String::into_bytes),
        png: png_bytes,
        on_rig: rig_bytes,
    })
}

/// Prints what was predicted, the errors against the truth (or what needs none), the arms'
/// elevation and the files written.
fn report(
    args: &Args,
    loaded: &Loaded,
    result: &predict::InBetween,
    truth_known: bool,
    sidecar: &Path,
) {
    let Loaded {
        model,
        body,
        radius_body,
        clip,
        start,
        clip_source,
    } = loaded;
    let start = *start;
    let window_line = match &args.to {
        Some(to) => format!(
            "{} to {} on {}: the last 10 frames of one and the first 10 of the other (placed where \
             the first leaves off, 30 fps)",
            args.clip.display(),
            to.display(),
            body.character.name
        ),
        None => format!(
            "{} on {}: frames {}..{} of {} (30 fps)",
            args.clip.display(),
            body.character.name,
            start,
            start + WINDOW,
            clip.n_frames()
        ),
    };
    println!(
        "{window_line}, predicted 10..30 with {}{}",
        model.config.model.tokens.name(),
        match &radius_body {
            Some(b) => format!(", with the radii of {} (radius swap)", b.character.name),
            None => String::new(),
        }
    );
    for warning in &result.warnings {
        println!("note: {warning}");
    }
    println!("{}", result.family.line());
    if !truth_known {
        println!(
            "no truth to measure against: frames {}..{} are the model's{}",
            contract::FIRST_MASKED,
            contract::END_MASKED,
            if args.compare {
                " (the baseline beside it is SLERP across the gap)"
            } else {
                ""
            }
        );
    }
    if truth_known {
        let mut rows = vec![("prediction", &result.metrics)];
        rows.extend(result.base_metrics.as_ref().map(|m| ("its base", m)));
        rows.push(("baseline", &result.baseline_metrics));
        for (label, m) in rows {
            println!(
                "{label:>10}: paper loss {:.4}, rotation {:.2} deg, position {:.2} cm, penetration {:.1} mm",
                m.paper_loss,
                m.rotation_error_deg,
                m.position_error_cm,
                m.penetration_mm.unwrap_or(0.0)
            );
        }
        if let Some(base) = &result.base_metrics {
            // A base within a millimetre (a still take) leaves no gain worth a percentage.
            if base.position_error_cm < 0.1 {
                println!(
                    "the model's own base is within {:.2} cm of the truth here: no gain to measure",
                    base.position_error_cm
                );
            } else {
                println!(
                    "the model's own gain: {:.1}% below its base (the curve it corrects, no correction) on joint positions; the baseline is SLERP",
                    100.0 * (1.0 - result.metrics.position_error_cm / base.position_error_cm)
                );
            }
        }
    } else {
        // What needs no truth: how deep the limbs go into the body.
        for (label, m) in [
            ("prediction", &result.metrics),
            ("baseline", &result.baseline_metrics),
        ] {
            println!(
                "{label:>10}: penetration {:.1} mm",
                m.penetration_mm.unwrap_or(0.0)
            );
        }
    }
    // The swap test's measure: how far the upper arms are raised from hanging straight down.
    let [truth, predicted, baseline] = result.arm_elevation_deg;
    let truth = if truth_known {
        format!("truth {truth:.1} deg, ")
    } else {
        String::new()
    };
    println!(
        "upper-arm elevation over the gap (mean of both arms, 0 = hanging down): {truth}prediction {predicted:.1} deg, baseline {baseline:.1} deg"
    );
    let mut wrote = vec![
        args.out.display().to_string(),
        format!("{} (for `inbetween view`)", sidecar.display()),
    ];
    wrote.extend(args.bvh.iter().map(|p| {
        format!(
            "{} (the clip on its own skeleton, {:.0} fps)",
            p.display(),
            clip_source.bvh.fps()
        )
    }));
    wrote.extend(args.canonical_bvh.iter().map(|p| p.display().to_string()));
    wrote.extend(args.png.iter().map(|p| p.display().to_string()));
    wrote.extend(
        args.on_rig
            .iter()
            .map(|p| format!("{} (on the character's own rig)", p.display())),
    );
    println!("wrote {}", wrote.join(", "));
}

//! `cargo xtask dataset` and `cargo xtask export-clip`: the CMU takes on every character.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use motion_data::{BuildConfig, JointMap, Split};

/// The default motion folder: `$MOCAP_DIR`, else `../shared/mocap/cmu` beside the project.
pub fn default_mocap_dir() -> PathBuf {
    std::env::var_os("MOCAP_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared/mocap/cmu"))
}

/// An error naming where the motion is expected and where to get it.
pub fn check_mocap_dir(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        bail!(
            "motion capture not found at {}: the CMU takes (subjects 2, 3, 5, 6 as .bvh.gz, from mocap.cs.cmu.edu) \
             are expected in ../shared/mocap/cmu beside the project; set MOCAP_DIR or pass --mocap to use another folder",
            dir.display()
        );
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct Args {
    /// Folder of BVH takes (`*.bvh`, `*.bvh.gz`; `INDEX.tsv` for descriptions). Default: $MOCAP_DIR
    /// or ../shared/mocap/cmu.
    #[arg(long)]
    mocap: Option<PathBuf>,
    /// Folder of character `.glb` files.
    #[arg(long, default_value = "fixtures/characters")]
    characters: PathBuf,
    /// Output folder; `plain/` and `morph/` are written inside.
    #[arg(long, default_value = "data/cmu")]
    out: PathBuf,
    /// Joint mapping TOML (default: the shipped CMU mapping).
    #[arg(long)]
    mapping: Option<PathBuf>,
    /// Seed of the take split.
    #[arg(long, default_value_t = BuildConfig::default().seed)]
    seed: u64,
    /// Only the first N takes (for quick runs).
    #[arg(long)]
    limit_takes: Option<usize>,
    /// Also write the summary as the `dataset` section of this Markdown file.
    #[arg(long)]
    results: Option<PathBuf>,
}

/// Loads every `.glb` of a folder, sorted by name.
pub fn load_characters(dir: &Path) -> Result<Vec<makehuman::Character>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the characters folder {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "glb"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!(
            "no .glb characters in {} (make them with `cargo xtask characters`)",
            dir.display()
        );
    }
    files
        .iter()
        .map(|f| {
            rig_proxy::load_character(f, &Default::default())
                .map(|(c, _)| c)
                .map_err(Into::into)
        })
        .collect()
}

/// Builds `<out>/plain` and `<out>/morph` from the default motion folder and these characters.
pub fn build_default(out: &Path, characters: &Path) -> Result<()> {
    run(Args {
        mocap: None,
        characters: characters.to_path_buf(),
        out: out.to_path_buf(),
        mapping: None,
        seed: BuildConfig::default().seed,
        limit_takes: None,
        results: None,
    })
}

pub fn run(args: Args) -> Result<()> {
    let started = Instant::now();
    let mocap = args.mocap.clone().unwrap_or_else(default_mocap_dir);
    check_mocap_dir(&mocap)?;
    let map = match &args.mapping {
        Some(path) => JointMap::read(path)?,
        None => JointMap::cmu(),
    };
    let characters = load_characters(&args.characters)?;
    let mut takes = motion_data::list_takes(&mocap)?;
    if let Some(limit) = args.limit_takes {
        takes.truncate(limit);
    }
    let config = BuildConfig {
        seed: args.seed,
        ..BuildConfig::default()
    };
    let bar = ProgressBar::new((takes.len() * characters.len()) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} take x character  {elapsed} (eta {eta})",
        )
        .expect("valid template"),
    );
    bar.set_prefix("retarget + adapt");
    let built = motion_data::build(&takes, &characters, &map, &config, &|| bar.inc(1))?;
    bar.finish_and_clear();
    for (variant, dataset) in [("plain", &built.plain), ("morph", &built.morph)] {
        dataset.write(&args.out.join(variant))?;
    }
    let elapsed = started.elapsed().as_secs_f32();
    let summary = summary(&built, &mocap, &args, elapsed);
    println!("{summary}");
    if let Some(results) = &args.results {
        crate::results::update_section(results, "dataset", &summary)?;
        eprintln!("updated {}", results.display());
    }
    Ok(())
}

fn summary(built: &motion_data::Built, mocap: &Path, args: &Args, elapsed_s: f32) -> String {
    let dataset = &built.morph;
    let manifest = &dataset.manifest;
    let mut out = String::new();
    let n_test_takes = manifest
        .takes
        .iter()
        .filter(|t| t.split == Split::Test)
        .count();
    out.push_str(&format!(
        "## Dataset\n\nMade by `cargo xtask dataset --mocap {} --characters {} --out {}` in {:.1} s (release build, this 2-core machine).\n\n",
        mocap.display(),
        args.characters.display(),
        args.out.display(),
        elapsed_s
    ));
    out.push_str(&format!(
        "{} takes ({} train, {} test; split seed {}), {} characters, {} fps, windows of {} frames (train stride {}, test stride {}), Euler order {}.\n\n",
        manifest.takes.len(),
        manifest.takes.len() - n_test_takes,
        n_test_takes,
        manifest.seed,
        manifest.characters.len(),
        manifest.fps,
        manifest.window,
        manifest.train_stride,
        manifest.test_stride,
        manifest.euler_order
    ));
    let test_ids: Vec<&str> = manifest
        .takes
        .iter()
        .filter(|t| t.split == Split::Test)
        .map(|t| t.id.as_str())
        .collect();
    out.push_str(&format!("Test takes: {}.\n\n", test_ids.join(", ")));
    out.push_str("| character | train windows | test windows | frames corrected | mean correction | max correction | max penetration before | max penetration after | bone direction error (plain) |\n");
    out.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for (c, stats) in manifest.correction.iter().enumerate() {
        let count = |split: Split| {
            (0..dataset.n_windows())
                .filter(|&w| dataset.character[w] as usize == c && dataset.split_of(w) == split)
                .count()
        };
        let direction = built
            .report
            .direction_error_deg
            .get(c)
            .map(|d| d.1)
            .unwrap_or(f32::NAN);
        out.push_str(&format!(
            "| {} | {} | {} | {:.1}% | {:.2} deg | {:.1} deg | {:.1} mm | {:.1} mm | {:.3} deg |\n",
            stats.character,
            count(Split::Train),
            count(Split::Test),
            100.0 * stats.share_corrected,
            stats.mean_angle_deg,
            stats.max_angle_deg,
            1000.0 * stats.max_penetration_before_m,
            1000.0 * stats.max_penetration_after_m,
            direction
        ));
    }
    out
}

#[derive(clap::Args)]
pub struct ExportArgs {
    /// A dataset variant folder (its name, `plain` or `morph`, picks the variant).
    #[arg(long)]
    dataset: PathBuf,
    /// Character name (a `.glb` in --characters).
    #[arg(long)]
    character: String,
    /// Take id, e.g. `005_02`.
    #[arg(long)]
    take: String,
    /// Output `.glb`.
    #[arg(long)]
    out: PathBuf,
    /// Also show this variant (`plain` or `morph`) side by side.
    #[arg(long)]
    compare: Option<String>,
    /// Folder of BVH takes. Default: $MOCAP_DIR or ../shared/mocap/cmu.
    #[arg(long)]
    mocap: Option<PathBuf>,
    /// Folder of character `.glb` files.
    #[arg(long, default_value = "fixtures/characters")]
    characters: PathBuf,
}

pub fn export_clip(args: ExportArgs) -> Result<()> {
    let dataset = motion_data::Dataset::read(&args.dataset)?;
    let manifest = &dataset.manifest;
    let take = manifest
        .takes
        .iter()
        .find(|t| t.id == args.take)
        .with_context(|| {
            format!(
                "take '{}' is not in {} (it has {})",
                args.take,
                args.dataset.display(),
                manifest
                    .takes
                    .iter()
                    .map(|t| t.id.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?;
    if !manifest.characters.iter().any(|c| c.name == args.character) {
        bail!(
            "character '{}' is not in {}",
            args.character,
            args.dataset.display()
        );
    }
    let mocap = args.mocap.clone().unwrap_or_else(default_mocap_dir);
    check_mocap_dir(&mocap)?;
    let character_path = args.characters.join(format!("{}.glb", args.character));
    let (character, _) = rig_proxy::load_character(&character_path, &Default::default())?;
    let config = BuildConfig {
        seed: manifest.seed,
        fps: manifest.fps,
        ..BuildConfig::default()
    };
    let bvh_path = mocap.join(&take.file);
    let bvh = motion_data::Bvh::read(&bvh_path)?;
    let hulls = motion_data::BodyHulls::new(&character, &config.collision);
    let (plain, morph, _, _) = motion_data::process_take(
        &bvh,
        &bvh_path,
        &JointMap::cmu(),
        &character,
        &hulls,
        &config,
    )?;
    let pick = |variant: &str| -> Result<&motion_data::Clip> {
        match variant {
            "plain" => Ok(&plain),
            "morph" => Ok(&morph),
            other => bail!("unknown variant '{other}': expected plain or morph"),
        }
    };
    let main_variant = manifest.variant.clone();
    let mut instances = vec![makehuman::Instance {
        character: &character,
        label: format!("{}-{main_variant}", character.name),
        offset: glam::Vec3::ZERO,
        animation: Some(pick(&main_variant)?),
    }];
    if let Some(other) = &args.compare {
        instances.push(makehuman::Instance {
            character: &character,
            label: format!("{}-{other}", character.name),
            offset: glam::Vec3::new(1.2, 0.0, 0.0),
            animation: Some(pick(other)?),
        });
    }
    makehuman::write_scene_glb(&args.out, &instances, &take.id)?;
    println!(
        "wrote {} ({} frames at {} fps{})",
        args.out.display(),
        plain.n_frames(),
        manifest.fps,
        if args.compare.is_some() {
            ", two copies side by side"
        } else {
            ""
        }
    );
    Ok(())
}

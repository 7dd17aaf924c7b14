//! `inbetween dataset`: the motion capture retargeted and adapted to every character.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use motion_data::{BuildConfig, JointMap, Split};

/// The embedded default motion: 18 CMU takes committed with the project.
pub const EMBEDDED_MOCAP: &str = "fixtures/mocap/cmu";

/// The default motion folder: `$MOCAP_DIR`, else `../shared/mocap/cmu` beside the project, else
/// the embedded default (said in one line on stderr).
pub fn default_mocap_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("MOCAP_DIR") {
        return PathBuf::from(dir);
    }
    let shared = PathBuf::from("../shared/mocap/cmu");
    if shared.is_dir() || !Path::new(EMBEDDED_MOCAP).is_dir() {
        return shared;
    }
    eprintln!(
        "note: no motion at ../shared/mocap/cmu and MOCAP_DIR is unset: using the 18 embedded CMU takes of \
         {EMBEDDED_MOCAP} (the 46 CMU takes and the Bandai-Namco sets: put them in ../shared/mocap, see the README)"
    );
    PathBuf::from(EMBEDDED_MOCAP)
}

/// An error naming where the motion is expected and where to get it.
pub fn check_mocap_dir(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        bail!(
            "motion capture not found at {}: a folder of .bvh / .bvh.gz takes is expected there (the project's CMU \
             subset in ../shared/mocap/cmu beside it, or the 18 embedded takes of {EMBEDDED_MOCAP}); set MOCAP_DIR or \
             pass --mocap to use another folder",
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
    /// Retargeting protocol: 1 (each bone keeps the source rig's roll, every table made before
    /// v2) or 2 (the canonical roll: the same world pose gives the same angles from any rig). A
    /// spec names its own (`protocol = 2`).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=2), conflicts_with = "spec")]
    protocol: u32,
    /// Also write the summary as the `dataset` section of this Markdown file.
    #[arg(long)]
    results: Option<PathBuf>,
    /// A dataset spec (TOML: sources with folder and mapping, seed, strides, layout; e.g.
    /// `datasets/all.toml`) instead of one folder. Takes that do not load are skipped and listed.
    #[arg(long, conflicts_with_all = ["mocap", "mapping", "limit_takes"])]
    spec: Option<PathBuf>,
    /// With --spec: the folder that the spec's source folders are relative to. Default:
    /// $MOCAP_ROOT, else ../shared/mocap beside the project.
    #[arg(long, requires = "spec")]
    mocap_root: Option<PathBuf>,
    /// With --spec: only the first N takes of each source (for quick builds and tests).
    #[arg(long, requires = "spec")]
    max_takes_per_source: Option<usize>,
}

/// A dataset spec file (`--spec`): motion-data's, so that the fuzz targets reach the same parser.
pub use motion_data::DatasetSpec as Spec;

/// A shipped mapping by name, or a mapping file relative to `base`.
pub fn mapping_by_name(name: &str, base: &Path) -> Result<JointMap> {
    let shipped = match name {
        "cmu" => Some(("cmu.toml", motion_data::CMU_MAPPING)),
        "bandai" => Some(("bandai.toml", motion_data::BANDAI_MAPPING)),
        "mixamo" => Some(("mixamo.toml", motion_data::MIXAMO_MAPPING)),
        "lafan1" => Some(("lafan1.toml", motion_data::LAFAN1_MAPPING)),
        _ => None,
    };
    Ok(match shipped {
        Some((file, text)) => {
            JointMap::parse(text, &Path::new("crates/motion-data/mappings").join(file))?
        }
        None => JointMap::read(&base.join(name))?,
    })
}

/// The default root of the spec sources: `$MOCAP_ROOT`, else `../shared/mocap`.
pub fn default_mocap_root() -> PathBuf {
    std::env::var_os("MOCAP_ROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared/mocap"))
}

/// Writes dataset folders together, each whole or not at all: every one into `DIR.partial` first,
/// then each swapped in, so a failure while writing any of them leaves all the old folders as
/// they were.
pub fn write_dataset_dirs(datasets: &[(&motion_data::Dataset, PathBuf)]) -> Result<()> {
    let aside = |dir: &Path, suffix: &str| {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "dataset".into());
        dir.with_file_name(format!("{name}.{suffix}"))
    };
    // Each target must be a folder or absent: found to be a file only after the first swap, it
    // would leave a new variant beside an old one.
    for (_, dir) in datasets {
        if let Ok(meta) = std::fs::symlink_metadata(dir) {
            if !meta.is_dir() {
                bail!(
                    "{} exists and is not a folder; nothing written (move it away)",
                    dir.display()
                );
            }
        }
    }
    // One build id in every manifest: a reader refuses variants of two builds side by side, as
    // a kill between the swaps below would leave them.
    let build =
        motion_data::Dataset::build_id(&datasets.iter().map(|(d, _)| *d).collect::<Vec<_>>());
    let mut written = Vec::new();
    let result = (|| -> Result<()> {
        for (dataset, dir) in datasets {
            let partial = aside(dir, "partial");
            for stale in [&partial, &aside(dir, "old")] {
                if stale.exists() {
                    std::fs::remove_dir_all(stale)
                        .with_context(|| format!("removing {}", stale.display()))?;
                }
            }
            std::fs::create_dir_all(&partial)
                .with_context(|| format!("creating {}", partial.display()))?;
            written.push(partial.clone());
            dataset.write_as_build(&partial, &build)?;
        }
        Ok(())
    })();
    if let Err(err) = result {
        for partial in &written {
            let _ = std::fs::remove_dir_all(partial);
        }
        return Err(err);
    }
    for (_, dir) in datasets {
        let (partial, old) = (aside(dir, "partial"), aside(dir, "old"));
        if dir.exists() {
            std::fs::rename(dir, &old)
                .with_context(|| format!("moving {} aside", dir.display()))?;
        }
        std::fs::rename(&partial, dir).with_context(|| format!("writing {}", dir.display()))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
        }
    }
    Ok(())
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
            "no .glb characters in {} (make them with `inbetween characters`)",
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
        protocol: 1,
        results: None,
        spec: None,
        mocap_root: None,
        max_takes_per_source: None,
    })
}

pub fn run(args: Args) -> Result<()> {
    if let Some(spec) = &args.spec {
        return run_spec(&args, spec);
    }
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
        protocol: motion_data::DataProtocol::try_from(args.protocol).map_err(anyhow::Error::msg)?,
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
    write_dataset_dirs(&[
        (&built.plain, args.out.join("plain")),
        (&built.morph, args.out.join("morph")),
    ])?;
    let elapsed = started.elapsed().as_secs_f32();
    let summary = summary(&built, &mocap, &args, elapsed);
    println!("{summary}");
    if let Some(results) = &args.results {
        if crate::results::update_section(results, "dataset", &summary)? {
            eprintln!("updated {}", results.display());
        }
    }
    Ok(())
}

/// `inbetween dataset --spec FILE`: every source of the spec on every character.
fn run_spec(args: &Args, spec_path: &Path) -> Result<()> {
    let started = Instant::now();
    let spec = Spec::read(spec_path)?;
    let base = spec_path.parent().unwrap_or(Path::new("."));
    let root = args.mocap_root.clone().unwrap_or_else(default_mocap_root);
    let characters = load_characters(&args.characters)?;
    let mut sources = Vec::new();
    for source in &spec.source {
        let folder = root.join(&source.folder);
        if !folder.is_dir() {
            bail!(
                "dataset spec {}: source '{}' expects its takes in {} (the mocap root is --mocap-root, $MOCAP_ROOT or ../shared/mocap)",
                spec_path.display(),
                source.name,
                folder.display()
            );
        }
        let mut takes = motion_data::list_takes(&folder)?;
        if let Some(limit) = args.max_takes_per_source {
            takes.truncate(limit);
        }
        let map = mapping_by_name(&source.mapping, base)
            .with_context(|| format!("source '{}' of {}", source.name, spec_path.display()))?;
        sources.push(motion_data::SourceTakes {
            name: source.name.clone(),
            takes,
            map,
        });
    }
    let config = BuildConfig {
        seed: spec.seed,
        test_fraction: spec.test_fraction,
        fps: spec.fps,
        train_stride: spec.train_stride,
        layout: spec.layout,
        protocol: spec.protocol,
        bodies: spec.bodies.clone(),
        ..BuildConfig::default()
    };
    let n_jobs = motion_data::planned_jobs(&sources, &characters, &config)
        .with_context(|| format!("the [bodies] of {}", spec_path.display()))?;
    let bar = ProgressBar::new(n_jobs as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} take x character  {elapsed} (eta {eta})",
        )
        .expect("valid template"),
    );
    bar.set_prefix("retarget + adapt");
    let built = motion_data::build_sources(
        &sources,
        &characters,
        &config,
        motion_data::BadTakes::Skip,
        &|| bar.inc(1),
    )?;
    bar.finish_and_clear();
    if built.morph.n_windows() == 0 {
        bail!(
            "dataset spec {}: no take gave a window ({} skipped); nothing written",
            spec_path.display(),
            built.report.skipped.len()
        );
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    write_dataset_dirs(&[
        (&built.plain, args.out.join("plain")),
        (&built.morph, args.out.join("morph")),
    ])?;
    let elapsed = started.elapsed().as_secs_f32();
    let command = format!(
        "cargo inbetween dataset --spec {} --characters {} --out {}{}",
        spec_path.display(),
        args.characters.display(),
        args.out.display(),
        args.max_takes_per_source
            .map(|n| format!(" --max-takes-per-source {n}"))
            .unwrap_or_default()
    );
    let summary = spec_summary(&built, &command, &args.out, elapsed);
    println!("{summary}");
    for skipped in &built.report.skipped {
        eprintln!("skipped {}: {}", skipped.path.display(), skipped.reason);
    }
    if !built.report.skipped.is_empty() {
        eprintln!(
            "{} take(s) skipped (listed above); the dataset holds the rest",
            built.report.skipped.len()
        );
    }
    if let Some(results) = &args.results {
        if crate::results::update_section(results, "dataset-scale", &summary)? {
            eprintln!("updated {}", results.display());
        }
    }
    Ok(())
}

fn dir_size(dir: &Path) -> u64 {
    ["plain", "morph"]
        .iter()
        .flat_map(|v| {
            std::fs::read_dir(dir.join(v))
                .into_iter()
                .flatten()
                .flatten()
        })
        .filter_map(|e| e.metadata().ok())
        .map(|m| m.len())
        .sum()
}

/// Nothing for protocol v1 (so its summaries stay as they were), the roll convention for v2.
fn protocol_note(protocol: motion_data::DataProtocol) -> &'static str {
    match protocol {
        motion_data::DataProtocol::V1 => "",
        motion_data::DataProtocol::V2 => {
            "; data protocol 2 (canonical roll: the same world pose gives the same angles from any rig; exact rates; mixed validation hash)"
        }
    }
}

fn spec_summary(
    built: &motion_data::Built,
    command: &str,
    out_dir: &Path,
    elapsed_s: f32,
) -> String {
    let dataset = &built.morph;
    let manifest = &dataset.manifest;
    let mut out = String::new();
    out.push_str(&format!(
        "## Dataset at scale\n\nMade by `{command}` in {elapsed_s:.1} s (release build, this 2-core machine); {:.0} MB on disk (both variants), layout `{}`, {} fps, windows of {} frames (train stride {}, test stride {}), split seed {} by take within each source{}.\n\n",
        dir_size(out_dir) as f64 / 1e6,
        match manifest.layout {
            motion_data::Layout::Windows => "windows",
            motion_data::Layout::Sequences => "sequences",
        },
        manifest.fps,
        manifest.window,
        manifest.train_stride,
        manifest.test_stride,
        manifest.seed,
        protocol_note(manifest.protocol),
    ));
    out.push_str("| source | takes (train / test) | frames per character | train windows | test windows | skipped takes |\n|---|---:|---:|---:|---:|---:|\n");
    for report in &built.report.by_source {
        let take_ids: Vec<usize> = (0..manifest.takes.len())
            .filter(|&t| manifest.takes[t].source == report.source)
            .collect();
        let n_test = take_ids
            .iter()
            .filter(|&&t| manifest.takes[t].split == Split::Test)
            .count();
        let count = |split: Split| {
            (0..dataset.n_windows())
                .filter(|&w| {
                    manifest.takes[dataset.take[w] as usize].source == report.source
                        && dataset.split_of(w) == split
                })
                .count()
        };
        let folder_skipped = built
            .report
            .skipped
            .iter()
            .filter(|s| s.source == report.source)
            .count();
        out.push_str(&format!(
            "| {} | {} ({} / {}) | {} | {} | {} | {} |\n",
            report.source,
            report.takes,
            report.takes - n_test,
            n_test,
            report.frames,
            count(Split::Train),
            count(Split::Test),
            folder_skipped
        ));
    }
    out.push_str("\nBody adaptation per source (morph; frames corrected, mean and max correction, deepest penetration before and after, plain bone-direction error):\n\n");
    out.push_str("| source | character | frames corrected | mean correction | max correction | max penetration before | max penetration after | bone direction error |\n|---|---|---:|---:|---:|---:|---:|---:|\n");
    for report in &built.report.by_source {
        for (stats, (_, direction)) in report.correction.iter().zip(&report.direction_error_deg) {
            out.push_str(&format!(
                "| {} | {} | {:.1}% | {:.2} deg | {:.1} deg | {:.1} mm | {:.1} mm | {:.3} deg |\n",
                report.source,
                stats.character,
                100.0 * stats.share_corrected,
                stats.mean_angle_deg,
                stats.max_angle_deg,
                1000.0 * stats.max_penetration_before_m,
                1000.0 * stats.max_penetration_after_m,
                direction
            ));
        }
    }
    out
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
        "## Dataset\n\nMade by `cargo inbetween dataset --mocap {} --characters {} --out {}` in {:.1} s (release build, this 2-core machine).\n\n",
        mocap.display(),
        args.characters.display(),
        args.out.display(),
        elapsed_s
    ));
    out.push_str(&format!(
        "{} takes ({} train, {} test; split seed {}), {} characters, {} fps, windows of {} frames (train stride {}, test stride {}), Euler order {}{}.\n\n",
        manifest.takes.len(),
        manifest.takes.len() - n_test_takes,
        n_test_takes,
        manifest.seed,
        manifest.characters.len(),
        manifest.fps,
        manifest.window,
        manifest.train_stride,
        manifest.test_stride,
        manifest.euler_order,
        protocol_note(manifest.protocol),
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

#[cfg(test)]
mod write_tests {
    use super::*;

    #[test]
    fn dataset_folders_are_replaced_together_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let (plain, morph) = (dir.path().join("plain"), dir.path().join("morph"));
        let first = eval::synthetic_dataset(2, 1);
        let second = eval::synthetic_dataset(3, 1);
        write_dataset_dirs(&[(&first, plain.clone()), (&first, morph.clone())]).unwrap();
        let before = std::fs::read(plain.join("manifest.json")).unwrap();
        // Something in the way of the second folder: nothing is replaced, no partial is left.
        std::fs::write(dir.path().join("morph.partial"), b"in the way").unwrap();
        assert!(write_dataset_dirs(&[(&second, plain.clone()), (&second, morph.clone())]).is_err());
        assert_eq!(std::fs::read(plain.join("manifest.json")).unwrap(), before);
        assert!(!dir.path().join("plain.partial").exists());
        // Out of the way: both are replaced.
        std::fs::remove_file(dir.path().join("morph.partial")).unwrap();
        write_dataset_dirs(&[(&second, plain.clone()), (&second, morph.clone())]).unwrap();
        assert_ne!(std::fs::read(plain.join("manifest.json")).unwrap(), before);
        assert_eq!(
            std::fs::read(plain.join("manifest.json")).unwrap(),
            std::fs::read(morph.join("manifest.json")).unwrap()
        );
    }
}

//! `cargo xtask export-clip`: one take of a dataset as an animated character (glTF), optionally
//! beside another variant.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use inbetween::dataset::{check_mocap_dir, default_mocap_dir};
use motion_data::{BuildConfig, JointMap};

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
    let character_file = args.characters.join(format!("{}.glb", args.character));
    inbetween::outputs::refuse_overwriting_inputs(
        &[("--out", &args.out)],
        &[
            &character_file,
            &args.dataset.join("dataset.safetensors"),
            &args.dataset.join("manifest.json"),
        ],
    )?;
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
        protocol: manifest.protocol,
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

//! `inbetween mapping`: the joint mapping guessed for a character or a clip, as a TOML file the
//! user can edit and pass back to `predict` (`--character-mapping`, `--mapping`).

use std::path::PathBuf;

use anyhow::Result;
use pipeline::predict;

#[derive(clap::Args)]
pub struct Args {
    /// A skinned glTF character (`.glb`, `.gltf`; its skeleton's mapping) or a clip (`.bvh`,
    /// `.bvh.gz`).
    pub file: PathBuf,
    /// Write the TOML here (atomically) instead of printing it.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Which skin of a glTF file with several.
    #[arg(long)]
    pub skin: Option<usize>,
}

/// Runs `inbetween mapping`.
pub fn run(args: Args) -> Result<()> {
    let (map, line) = if predict::is_gltf(&args.file) {
        let config = rig_proxy::LoadConfig { skin: args.skin };
        let (character, _) = rig_proxy::load_character(&args.file, &config)?;
        predict::guess_character_mapping(&character, &args.file)?
    } else {
        let bvh = motion_data::Bvh::read(&args.file)?;
        predict::guess_clip_mapping(&bvh, &args.file)?
    };
    let text = map.to_toml(&args.file.display().to_string());
    // The TOML must read back as the mapping it prints.
    motion_data::JointMap::parse(&text, &args.file)?;
    eprintln!("{line}");
    match &args.out {
        Some(out) => {
            crate::outputs::refuse_overwriting_inputs(&[("--out", out.as_path())], &[&args.file])?;
            contract::write_atomically(out, text.as_bytes())?;
            eprintln!("wrote {}", out.display());
        }
        None => print!("{text}"),
    }
    Ok(())
}

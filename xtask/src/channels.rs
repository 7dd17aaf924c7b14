//! `cargo xtask channels`: the stored angles per source, and how far each source's frames sit
//! from a checkpoint's normalisation (`reports::channels`).

use std::path::PathBuf;

use anyhow::{Context, Result};

/// Options of `cargo xtask channels`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset to measure.
    #[arg(long, default_value = "data/cmu/morph")]
    dataset: PathBuf,
    /// A checkpoint (or run folder) whose frame normalisation the frames are set against.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Markdown file whose generated section (`channels-<name>`) receives the tables (`none` to
    /// skip).
    #[arg(long, default_value = "none")]
    results: PathBuf,
    /// Name of the section (`channels-<name>`).
    #[arg(long, default_value = "dataset")]
    section: String,
    /// Only the takes whose description or file name contains this (ignoring case), e.g. `walk`.
    #[arg(long)]
    takes_matching: Option<String>,
}

/// Runs `cargo xtask channels`.
pub fn run(args: Args) -> Result<()> {
    let dataset = reports::gap::read_dataset(&args.dataset)?;
    let normalisation = match &args.checkpoint {
        Some(path) => {
            let dir = pipeline::predict::checkpoint_dir(path);
            let config_path = dir.join(model::CONFIG_FILE);
            let text = std::fs::read_to_string(&config_path)
                .with_context(|| format!("reading {}", config_path.display()))?;
            let config: model::CheckpointConfig = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a checkpoint config", config_path.display()))?;
            Some(config.normalisation)
        }
        None => None,
    };
    let mut command = format!("cargo xtask channels --dataset {}", args.dataset.display());
    if let Some(c) = &args.checkpoint {
        command.push_str(&format!(" --checkpoint {}", c.display()));
    }
    if let Some(m) = &args.takes_matching {
        command.push_str(&format!(" --takes-matching {m}"));
    }
    let rows = reports::channels::measure_matching(
        &dataset,
        normalisation.as_ref(),
        args.takes_matching.as_deref(),
    )
    .with_context(|| format!("measuring {}", args.dataset.display()))?;
    let names: Vec<String> = dataset
        .manifest
        .joints
        .iter()
        .map(|j| j.name.clone())
        .collect();
    let md = reports::channels::markdown(&rows, &names, &command);
    println!("{md}");
    let section = format!("channels-{}", args.section);
    if inbetween::results::update_section(&args.results, &section, &md)? {
        println!("updated {}", args.results.display());
    }
    Ok(())
}

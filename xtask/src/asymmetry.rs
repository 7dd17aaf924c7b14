//! `cargo xtask asymmetry`: how far a dataset's motion leans to one side, which mirror
//! augmentation removes (`reports::asymmetry`).

use std::path::PathBuf;

use anyhow::{Context, Result};

/// Options of `cargo xtask asymmetry`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset to measure.
    #[arg(long, default_value = "data/cmu/morph")]
    dataset: PathBuf,
    /// Markdown file whose generated section (`asymmetry-<variant>`) receives the table (`none`
    /// to skip).
    #[arg(long, default_value = "none")]
    results: PathBuf,
}

/// Runs `cargo xtask asymmetry`.
pub fn run(args: Args) -> Result<()> {
    let dataset = reports::gap::read_dataset(&args.dataset)?;
    let command = format!("cargo xtask asymmetry --dataset {}", args.dataset.display());
    let (md, section) = reports::asymmetry::report(&dataset, &command)
        .with_context(|| format!("measuring {}", args.dataset.display()))?;
    println!("{md}");
    if inbetween::results::update_section(&args.results, &section, &md)? {
        println!("updated {}", args.results.display());
    }
    Ok(())
}

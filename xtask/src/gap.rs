//! `cargo xtask correction-gap`: how much of the body-specific adaptation inside the gap of a
//! window can be read off the observed frames around it (`reports::gap`).

use std::path::PathBuf;

use anyhow::Result;

/// Options of `cargo xtask correction-gap`.
#[derive(clap::Args)]
pub struct Args {
    /// The plain dataset.
    #[arg(long, default_value = "data/cmu/plain")]
    plain: PathBuf,
    /// The adapted dataset built from the same takes and characters.
    #[arg(long, default_value = "data/cmu/morph")]
    morph: PathBuf,
    /// Markdown file whose generated section receives the table (`none` to skip).
    #[arg(long, default_value = "none")]
    results: PathBuf,
    /// Also write the body-dependent test subset to this file: the fifth of the test windows whose
    /// in-gap adaptation the observed frames explain least (largest unexplained correction summed
    /// over the gap), one `take character start` line each, for `ablation --test-windows`.
    #[arg(long)]
    subset_out: Option<PathBuf>,
}

/// Runs `cargo xtask correction-gap`.
pub fn run(args: Args) -> Result<()> {
    let plain = reports::gap::read_dataset(&args.plain)?;
    let morph = reports::gap::read_dataset(&args.morph)?;
    let command = format!(
        "cargo xtask correction-gap --plain {} --morph {}",
        args.plain.display(),
        args.morph.display()
    );
    let (md, section) = reports::gap::report(&plain, &morph, &command)?;
    println!("{md}");
    if let Some(path) = &args.subset_out {
        let (text, keep, total) = reports::gap::body_dependent_subset(&plain, &morph);
        makehuman::write_atomically(path, text.as_bytes())?;
        println!("wrote {} ({keep} of {total} test windows)", path.display());
    }
    if inbetween::results::update_section(&args.results, section, &md)? {
        println!("updated {}", args.results.display());
    }
    Ok(())
}

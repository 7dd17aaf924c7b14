//! `cargo xtask departures`: the single-flag experiments of a spec beside their reference run,
//! as a generated section of `docs/RESULTS.md` and one figure of their validation curves
//! (`reports::departures`; nothing is trained).

use std::path::PathBuf;

use anyhow::Result;

/// Options of `cargo xtask departures`.
#[derive(clap::Args)]
pub struct Args {
    /// The spec (TOML): a section name, an optional figure path, and `[[row]]`s (label, flag,
    /// the ablation's results folder, the run folder), the reference first.
    #[arg(long)]
    spec: PathBuf,
    /// Markdown file whose generated section receives the table (`none` to skip).
    #[arg(long, default_value = "docs/RESULTS.md")]
    results: PathBuf,
}

/// Runs `cargo xtask departures`.
pub fn run(args: Args) -> Result<()> {
    let spec = reports::departures::Spec::read(&args.spec, std::path::Path::new("."))?;
    let report = reports::departures::collect(&spec)?;
    let markdown = report.markdown(&format!(
        "cargo xtask departures --spec {}",
        args.spec.display()
    ));
    println!("{markdown}");
    if let Some(figure) = &spec.figure {
        let series = report.validation_series();
        if series.len() > 1 {
            pictures::plot_curves(figure, "VALIDATION LOSS BY STEP", "STEP", &series)?;
            println!("wrote {}", figure.display());
        }
    }
    if inbetween::results::update_section(&args.results, &spec.section, &markdown)? {
        println!("updated {}", args.results.display());
    }
    Ok(())
}

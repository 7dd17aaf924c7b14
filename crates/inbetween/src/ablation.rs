//! `inbetween ablation`: three designs, radius off and on, several seeds; the paper's Table 1
//! plus the baseline and the other metrics (`experiments::ablation`), written to
//! `results/<dataset>/` and `docs/RESULTS.md`.

use std::path::PathBuf;

use anyhow::Result;
use experiments::Protocol;
use tokens::TokenDesign;

use crate::train::{ArchArgs, Bars};

/// Options of `inbetween ablation`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (from `inbetween dataset`).
    #[arg(long, default_value = "data/cmu/morph")]
    dataset: PathBuf,
    /// Folder of the dataset's character `.glb` files (for the self-penetration metric, and to
    /// build the dataset when it is missing).
    #[arg(long, default_value = "fixtures/characters")]
    characters: PathBuf,
    /// paper (one window per take and character, 150 epochs) or full (every window).
    #[arg(long, value_enum, default_value_t = Protocol::Paper)]
    protocol: Protocol,
    /// Epochs per run (default 150; 3 with --quick).
    #[arg(long)]
    epochs: Option<usize>,
    /// Seeds per configuration (default 3; 1 with --quick).
    #[arg(long)]
    seeds: Option<usize>,
    /// Seeds of one design where it differs from --seeds, as DESIGN=N (e.g. `time-bone=3`);
    /// repeat or separate by commas.
    #[arg(long, value_delimiter = ',', value_parser = parse_design_seeds)]
    design_seeds: Vec<(TokenDesign, usize)>,
    /// Designs (default all three).
    #[arg(long, value_delimiter = ',')]
    designs: Vec<TokenDesign>,
    /// Only the models with radius (`on`) or without (`off`); default both. A single-run
    /// departure row needs one model, not the pair.
    #[arg(long, value_parser = crate::train::parse_on_off, action = clap::ArgAction::Set)]
    radius: Option<bool>,
    /// Train on the other characters and test on this one.
    #[arg(long)]
    holdout_character: Option<String>,
    /// Leave one source out: train on every other source of the dataset and test on this one's
    /// test windows (the same windows as `--test-source` on an all-sources run).
    #[arg(long)]
    leave_out_source: Option<String>,
    /// Report on the test windows of this source only (a dataset spec's source name, e.g.
    /// `bandai2`); training is unchanged, so with `--reuse` this re-evaluates the same runs.
    #[arg(long)]
    test_source: Option<String>,
    /// Report on the test windows of this character only; training is unchanged, so with
    /// `--reuse` this shows how models trained on every body do on the one that
    /// `--holdout-character` tests on.
    #[arg(long)]
    test_character: Option<String>,
    /// Report on the test windows listed in this file only (`take character start` per line, as
    /// `correction-gap --subset-out` writes the body-dependent subset); training is unchanged.
    #[arg(long)]
    test_windows: Option<PathBuf>,
    /// The radius swap's bodies, `HEAVY:LIGHT`: the heavy body's test windows predicted with the
    /// light body's radii (the paper's Figure 6); `test-heavy:test-slim` on the many-body dataset.
    #[arg(long, value_name = "HEAVY:LIGHT", default_value = "heavy:slim", value_parser = parse_swap)]
    swap: (String, String),
    /// One seed, few epochs: a whole table in a few minutes.
    #[arg(long)]
    quick: bool,
    /// Reuse runs already trained to the requested epochs (their `best/` and `last/` checkpoints
    /// under the runs folder) instead of training them again; the others are trained.
    #[arg(long)]
    reuse: bool,
    /// Markdown file whose generated section receives the table (`none` to skip).
    #[arg(long, default_value = "docs/RESULTS.md")]
    results: PathBuf,
    /// Name of that generated section (default from the protocol, the splits and the dataset's
    /// variant, e.g. `ablation-scale-morph`): two datasets of one variant need names of their own.
    #[arg(long, value_parser = parse_section)]
    section: Option<String>,
    /// Folder of the tables (default `results/<dataset name>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Folder of the run checkpoints (default `runs/ablation-<dataset name>`).
    #[arg(long)]
    runs: Option<PathBuf>,
    #[command(flatten)]
    arch: ArchArgs,
}

fn parse_design_seeds(text: &str) -> Result<(TokenDesign, usize), String> {
    let (design, n) = text
        .split_once('=')
        .ok_or_else(|| format!("'{text}': expected DESIGN=N, e.g. time-bone=3"))?;
    let design: TokenDesign = design
        .trim()
        .parse()
        .map_err(|e| format!("'{text}': {e}"))?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("'{text}': the seed count is not a whole number"))?;
    Ok((design, n))
}

/// Runs `inbetween ablation`.
pub fn run(args: Args) -> Result<()> {
    let epochs = args.epochs.unwrap_or(if args.quick {
        3
    } else {
        experiments::PAPER_EPOCHS
    });
    let schedule = args.arch.schedule(args.protocol, epochs)?;
    let variant = args
        .dataset
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    if !args.dataset.join("manifest.json").exists() && (variant == "morph" || variant == "plain") {
        let root = args.dataset.parent().unwrap_or(std::path::Path::new("."));
        eprintln!(
            "no dataset at {}: building {}/plain and {}/morph first",
            args.dataset.display(),
            root.display(),
            root.display()
        );
        crate::dataset::build_default(root, &args.characters)?;
    }
    let plan = experiments::ablation::Plan {
        dataset: args.dataset.clone(),
        characters: args.characters.clone(),
        schedule,
        seeds: args.seeds.unwrap_or(if args.quick { 1 } else { 3 }),
        seeds_of: args.design_seeds.clone(),
        designs: args.designs.clone(),
        radius: args.radius,
        holdout_character: args.holdout_character.clone(),
        leave_out_source: args.leave_out_source.clone(),
        test_source: args.test_source.clone(),
        test_character: args.test_character.clone(),
        test_windows: args.test_windows.clone(),
        swap: args.swap.clone(),
        quick: args.quick,
        reuse: args.reuse,
        out: args.out.clone(),
        runs: args.runs.clone(),
        options: args.arch.options(),
    };
    let report = experiments::ablation::run(&plan, &Bars::default())?;
    println!("{}", report.markdown);
    let section = args.section.as_deref().unwrap_or(&report.section);
    if crate::results::update_section(&args.results, section, &report.markdown)? {
        println!("updated {}", args.results.display());
    }
    for path in &report.paths {
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// `--section`: letters, digits and dashes, so that it reads as a marker's name.
fn parse_section(text: &str) -> Result<String, String> {
    if !text.is_empty() && text.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') {
        Ok(text.to_string())
    } else {
        Err(format!(
            "'{text}' is not a section name (letters, digits and dashes)"
        ))
    }
}

/// `HEAVY:LIGHT` of `--swap`: two body names.
fn parse_swap(text: &str) -> Result<(String, String), String> {
    match text.split_once(':') {
        Some((heavy, light)) if !heavy.is_empty() && !light.is_empty() && heavy != light => {
            Ok((heavy.to_string(), light.to_string()))
        }
        _ => Err(format!(
            "'{text}': give two different body names as HEAVY:LIGHT, e.g. heavy:slim"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_section_name_is_letters_digits_and_dashes() {
        assert_eq!(
            parse_section("many-bodies-one").as_deref(),
            Ok("many-bodies-one")
        );
        for bad in ["", "two words", "end -->", "a/b"] {
            let err = parse_section(bad).unwrap_err();
            assert!(err.contains("not a section name"), "{bad}: {err}");
        }
    }
}

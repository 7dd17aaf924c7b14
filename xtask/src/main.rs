//! Project commands, reached with `cargo xtask <command>` (see `.cargo/config.toml`).

mod ablation;
mod asymmetry;
mod bench;
mod channels;
mod characters;
mod dataset;
mod departures;
mod fetch;
mod figures;
mod gap;
mod mapping;
mod outputs;
mod predict;
mod proxies;
mod results;
mod train;
mod view;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "cargo xtask",
    about = "Morphology-aware motion learning: project commands"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate the characters of a TOML spec file from the CC0 MakeHuman assets.
    Characters(characters::Args),
    /// Fit proxy cylinders to a skinned glTF character and print them.
    Proxies(proxies::Args),
    /// Retarget and adapt the motion capture to every character; write the plain and morph datasets.
    Dataset(dataset::Args),
    /// Download the public Bandai-Namco motion sets (checksummed, resumable) beside the embedded CMU takes.
    FetchMocap(fetch::Args),
    /// Write one take of a dataset as an animated character (glTF), optionally beside another variant.
    ExportClip(dataset::ExportArgs),
    /// Draw frames of a take on a character before and after the self-collision adaptation.
    FigureAdaptation(figures::Args),
    /// Train one encoder (a token design, radius on or off, a seed) on a dataset.
    Train(train::Args),
    /// Run the paper's ablation (three designs, radius off and on, several seeds) and write the tables.
    Ablation(Box<ablation::Args>),
    /// Single-flag experiments beside their reference run: a generated table and one figure of validation curves.
    Departures(departures::Args),
    /// Time inference and training steps of every token design.
    Bench(bench::Args),
    /// How much of the body adaptation inside the gap the observed frames already show.
    CorrectionGap(gap::Args),
    /// How far a dataset's motion leans to one side (left/right joint speeds, root travel, turns): what mirroring removes.
    Asymmetry(asymmetry::Args),
    /// The stored angles per source (mean and spread of every channel, gimbal-lock and jump
    /// shares), and how far each source's frames sit from a checkpoint's normalisation.
    Channels(channels::Args),
    /// Fill in the middle of a 40-frame window of a clip on any character with a trained model.
    Predict(predict::Args),
    /// Guess the joint mapping of a character (glTF) or a clip (BVH) and print it as an editable TOML.
    Mapping(mapping::Args),
    /// Play a predict or export-clip GLB in the browser, with the predicted frames and penetration marked.
    View(view::Args),
}

/// mimalloc instead of glibc's malloc: see `model::configure_process` and docs/DECISIONS.md.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    model::configure_process();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .without_time()
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Characters(args) => characters::run(args),
        Command::Proxies(args) => proxies::run(args),
        Command::Dataset(args) => dataset::run(args),
        Command::FetchMocap(args) => fetch::run(args),
        Command::ExportClip(args) => dataset::export_clip(args),
        Command::FigureAdaptation(args) => figures::run(args),
        Command::Train(args) => train::run(args),
        Command::Ablation(args) => ablation::run(*args),
        Command::Departures(args) => departures::run(args),
        Command::Bench(args) => bench::run(args),
        Command::CorrectionGap(args) => gap::run(args),
        Command::Asymmetry(args) => asymmetry::run(args),
        Command::Channels(args) => channels::run(args),
        Command::Predict(args) => predict::run(args),
        Command::Mapping(args) => mapping::run(args),
        Command::View(args) => view::run(args),
    };
    if let Err(err) = result {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}

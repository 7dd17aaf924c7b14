//! The developer's tasks, reached with `cargo xtask <command>` (see `.cargo/config.toml`): the
//! benchmarks, the departure tables, the measures behind docs/RESULTS.md and its figures. The
//! user's commands are the `inbetween` binary's (`crates/inbetween`).

mod asymmetry;
mod bench;
mod channels;
mod departures;
mod export;
mod figures;
mod gap;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "cargo xtask",
    about = "Morphology-aware motion learning: the developer's tasks (the user's commands are `inbetween`'s)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write one take of a dataset as an animated character (glTF), optionally beside another variant.
    ExportClip(export::ExportArgs),
    /// Draw frames of a take on a character before and after the self-collision adaptation.
    FigureAdaptation(figures::Args),
    /// Draw the user's own mesh as a `predict --on-rig` file's first animation poses it.
    FigureOnRig(figures::OnRigArgs),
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
}

/// mimalloc instead of glibc's malloc: see `kernels::configure_process` and docs/DECISIONS.md.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    inbetween::start_process();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::ExportClip(args) => export::export_clip(args),
        Command::FigureAdaptation(args) => figures::run(args),
        Command::FigureOnRig(args) => figures::run_on_rig(args),
        Command::Departures(args) => departures::run(args),
        Command::Bench(args) => bench::run(args),
        Command::CorrectionGap(args) => gap::run(args),
        Command::Asymmetry(args) => asymmetry::run(args),
        Command::Channels(args) => channels::run(args),
    };
    if let Err(err) = result {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}

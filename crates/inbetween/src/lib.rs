//! The user's commands of the `inbetween` binary (predict, view, dataset, train, ablation,
//! fetch-mocap, proxies, characters, mapping), as a library that the binary and the developer's
//! `xtask` both call. Each module holds one command's arguments and its `run`.

pub mod ablation;
pub mod characters;
pub mod dataset;
pub mod fetch;
pub mod mapping;
pub mod outputs;
pub mod predict;
pub mod proxies;
pub mod results;
pub mod train;
pub mod view;

use std::path::{Path, PathBuf};

use clap::{Parser, Subcommand};

/// The source tree this binary was built from: where its data (the shipped model, the viewer's
/// page) is found last when the binary is installed elsewhere.
pub fn source_tree() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The command line of the `inbetween` binary.
#[derive(Parser)]
#[command(
    name = "inbetween",
    version,
    about = "Morphology-aware motion in-betweening: fill the middle of a clip on any rigged character"
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Fill in the middle of a 40-frame window of a clip on any character with a trained model.
    Predict(predict::Args),
    /// Play a predict GLB in the browser, with the predicted frames and penetration marked.
    View(view::Args),
    /// Guess the joint mapping of a character (glTF) or a clip (BVH) and print it as an editable TOML.
    Mapping(mapping::Args),
    /// Fit proxy cylinders to a skinned glTF character and print them.
    Proxies(proxies::Args),
    /// Generate the characters of a TOML spec file from the CC0 MakeHuman assets.
    Characters(characters::Args),
    /// Retarget and adapt the motion capture to every character; write the plain and morph datasets.
    Dataset(dataset::Args),
    /// Download the public Bandai-Namco motion sets (checksummed, resumable) beside the embedded CMU takes.
    FetchMocap(fetch::Args),
    /// Train one encoder (a token design, radius on or off, a seed) on a dataset.
    Train(train::Args),
    /// Run the paper's ablation (three designs, radius off and on, several seeds) and write the tables.
    Ablation(Box<ablation::Args>),
}

impl Cli {
    /// Runs the command.
    pub fn run(self) -> anyhow::Result<()> {
        match self.command {
            Command::Predict(args) => predict::run(args),
            Command::View(args) => view::run(args),
            Command::Mapping(args) => mapping::run(args),
            Command::Proxies(args) => proxies::run(args),
            Command::Characters(args) => characters::run(args),
            Command::Dataset(args) => dataset::run(args),
            Command::FetchMocap(args) => fetch::run(args),
            Command::Train(args) => train::run(args),
            Command::Ablation(args) => ablation::run(*args),
        }
    }
}

/// What every binary of the project does first: the process settings
/// (`kernels::configure_process`) and log lines on stderr (`RUST_LOG`, default `info`).
pub fn start_process() {
    kernels::configure_process();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .without_time()
        .init();
}

//! `inbetween`: the user's commands (see the crate's library).

use clap::Parser;

/// mimalloc instead of glibc's malloc: see `kernels::configure_process` and docs/DECISIONS.md.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    inbetween::start_process();
    if let Err(err) = inbetween::Cli::parse().run() {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}

//! The measures that train nothing, each returning its rows as data with a separate Markdown
//! step: `gap` (how much of the body adaptation inside a window's gap the observed frames
//! explain, and the body-dependent test subset), `asymmetry` (the left-right lean of a dataset's
//! motion, which mirroring removes), `channels` (the stored angles per source and their
//! distance from a checkpoint's normalisation) and `departures` (single-flag runs read from
//! their ablation tables and logs beside their reference). `xtask` calls them and prints.
//!
//! **Invariant:** nothing here trains, parses arguments or prints to the terminal.

pub mod asymmetry;
pub mod channels;
pub mod departures;
pub mod gap;

//! The user's pipeline: a character and a clip from any rig loaded (the joint mapping guessed
//! when none is given, the rig turned upright and read in metres), one window's gap filled by a
//! trained model and measured against the truth, its base and SLERP (`predict`), the result
//! written back onto the user's own GLB (`onrig`) and onto the clip's own BVH skeleton at its own
//! frame rate (`onclip`), the viewer's sidecar (`view`) and the local server that shows it
//! (`http`). The `inbetween` binary parses arguments, shows progress and prints.
//!
//! **Invariant:** no command-line parsing and no printing to the terminal; the only network
//! work is `http`'s server on the loopback address; no subprocess work.

pub mod http;
pub mod onclip;
pub mod onrig;
pub mod predict;
pub mod view;

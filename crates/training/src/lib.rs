//! Training of the encoder: deterministic initialisation from a seed (`model::initialise`), Adam
//! written out so that its moments can be saved, epochs over shuffled windows or steps under a
//! learning-rate [`Schedule`], the paper's depth-weighted L1 loss of the masked frames with an
//! optional position term ([`fk`], forward kinematics on tensors), gradient norms per layer, and
//! resumable checkpoints (the model's files plus the optimiser's moments and the trainer's state).
//!
//! ```no_run
//! # fn main() -> Result<(), model::Error> {
//! let device = candle_core::Device::Cpu;
//! let mut trainer = training::Trainer::resume(std::path::Path::new("runs/bone/last"), &device)?;
//! println!("epoch {}", trainer.state().epoch);
//! # let _ = &mut trainer;
//! # Ok(()) }
//! ```
//!
//! Every random number (initialisation, shuffling, dropout) comes from `kernels::Rng`, whose
//! state is saved with the checkpoint: same seed and same thread count give the same losses.
#![deny(missing_docs)]

pub mod fk;
mod trainer;

pub use trainer::{
    EpochLog, GradientNorms, Schedule, TrainConfig, Trainer, TrainerState, OPTIMIZER_FILE,
    TRAINER_FILE,
};

//! This crate provides the candle encoder (filled in by the model issue).
#![deny(missing_docs)]

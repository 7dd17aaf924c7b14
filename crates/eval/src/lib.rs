//! This crate provides evaluation metrics and reports (filled in by the model issue).
#![deny(missing_docs)]

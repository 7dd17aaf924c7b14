//! This crate provides the token designs of the paper (filled in by the model issue).
#![deny(missing_docs)]

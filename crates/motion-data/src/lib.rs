//! This crate provides motion import, retargeting and the dataset build (filled in by the motion issue).
#![deny(missing_docs)]

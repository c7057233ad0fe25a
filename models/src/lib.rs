//! Reference models for fusekit.
#![deny(missing_docs)]

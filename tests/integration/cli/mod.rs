//! The `phagent` binary on bad input: configs refused by `check-config` and `run` with exit
//! code 2 and the key, and a daemon started on a corrupted state directory.

// A panicking unwrap is how a test reports failure.
#![allow(clippy::unwrap_used)]

mod config;
mod outputs;
mod start;

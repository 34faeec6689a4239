//! The `phagent` binary as a user runs it: configs refused by `check-config` and `run` with exit
//! code 2 and the key, a daemon started on a corrupted state directory, outputs that would
//! destroy inputs, and the study's protocol and cells.

// A panicking unwrap is how a test reports failure.
#![allow(clippy::unwrap_used)]

mod config;
mod outputs;
mod start;
mod study;

use std::process::Output;

/// `phagent ARGS…`, run to its end.
fn phagent(args: &[&str]) -> Output {
    std::process::Command::new(crate::hil::support::phagent())
        .args(args)
        .output()
        .unwrap()
}

/// What a run printed on stderr.
fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

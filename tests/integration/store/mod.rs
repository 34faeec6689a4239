//! The `phagent policy` and `phagent export` commands, run as the operator runs them: the
//! built binary, its output and its exit codes (0 ok, 1 error, 2 bad input).

// A panicking unwrap is how a test reports failure.
#![allow(clippy::unwrap_used)]

pub(crate) mod cli;
mod parent;

//! The learned agent: training, fine-tuning, artifacts and the inference policy, on tiny
//! networks with fixed seeds and one libtorch thread.

// A panicking unwrap is how a test reports failure.
#![allow(clippy::unwrap_used)]

mod artifact;
mod pipeline;
pub(crate) mod support;
mod training;

//! The learned actor as a control [`Policy`]: the adapter between the control step's
//! [`Observation`] (f64, fixed layout) and the plain-Rust [`InferencePolicy`] (f32).
//!
//! Invariants: a policy is built only from an artifact whose observation is the control core's
//! 13-entry layout, in the same order; a non-finite observation value (or one that overflows
//! f32) and a non-finite actor output are a [`PolicyError`], so the step falls back to the PI
//! instead of writing a NaN.

use crate::agent::inference::{InferenceError, InferencePolicy};
use crate::agent::PolicyArtifact;
use crate::control::observation::{Observation, OBSERVATION_DIM, OBSERVATION_FIELDS};
use crate::control::policy::{Policy, PolicyError};

/// Why an artifact cannot drive the control step.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LearnedPolicyError {
    /// The artifact's observation names are not the control core's layout.
    #[error(
        "policy {version}: observation names {found:?} differ from the control layout {expected:?}"
    )]
    ObservationLayout {
        /// Artifact version id.
        version: String,
        /// Names in the artifact.
        found: Vec<String>,
        /// The control core's names.
        expected: Vec<String>,
    },
    /// The actor could not be built.
    #[error(transparent)]
    Inference(#[from] InferenceError),
}

/// An [`InferencePolicy`] that the control step can call.
#[derive(Clone, Debug)]
pub struct LearnedPolicy {
    name: String,
    inference: InferencePolicy,
}

impl LearnedPolicy {
    /// The actor of `artifact`, checked against the control core's observation layout.
    pub fn from_artifact(artifact: &PolicyArtifact) -> Result<Self, LearnedPolicyError> {
        let manifest = &artifact.manifest;
        let names = &manifest.observation.names;
        if names.len() != OBSERVATION_DIM
            || names.iter().zip(OBSERVATION_FIELDS).any(|(a, b)| a != b)
        {
            return Err(LearnedPolicyError::ObservationLayout {
                version: manifest.version_id.clone(),
                found: names.clone(),
                expected: OBSERVATION_FIELDS.iter().map(|s| (*s).to_owned()).collect(),
            });
        }
        let inference = InferencePolicy::from_artifact(artifact)?;
        Ok(Self {
            name: format!("agent {}", manifest.version_id),
            inference,
        })
    }
}

/// The observation as the f32 values the networks take (a value too large for f32 becomes
/// infinite, which the inference rejects).
pub fn observation_f32(observation: &Observation) -> [f32; OBSERVATION_DIM] {
    observation.0.map(|v| v as f32)
}

impl Policy for LearnedPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn act(&self, observation: &Observation) -> Result<f64, PolicyError> {
        self.inference
            .decide(&observation_f32(observation))
            .map(f64::from)
            .map_err(|e| PolicyError::Failed {
                name: self.name.clone(),
                message: e.to_string(),
            })
    }
}

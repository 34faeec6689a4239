//! The policy the control loop calls: the artifact's actor as plain Rust arrays, with the
//! frozen normalisation, no tch types, `Send + Sync`, no allocation beyond two small scratch
//! vectors per decision.
//!
//! Invariants: built only from weights that fit the actor's shapes; [`InferencePolicy::decide`]
//! returns an action inside the bounds or an error (wrong observation size, non-finite input
//! or output), never a NaN; [`InferencePolicy::act`] turns the error into NaN for callers that
//! check `is_finite()` and fall back. The arithmetic is f32 like the tch actor (parity ≤ 1e−5
//! L/min is tested).

use crate::agent::artifact::PolicyArtifact;
use crate::agent::head::ActionHead;
use crate::agent::networks::ActionBounds;
use crate::agent::weights::WeightsError;

/// Why no decision came out.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InferenceError {
    /// The artifact's actor weights do not have the expected shapes.
    #[error("inference policy {version}: {source}")]
    Weights {
        /// The artifact's version id.
        version: String,
        /// What is wrong.
        source: WeightsErrorText,
    },
    /// The observation has the wrong number of values.
    #[error("inference policy: observation has {got} values, the policy takes {expected}")]
    ObservationSize {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
    },
    /// An observation value is NaN or infinite.
    #[error("inference policy: observation value {index} is {value}")]
    NonFiniteObservation {
        /// Position in the observation.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The actor's head does not fit the observation.
    #[error("inference policy {version}: {source}")]
    Head {
        /// The artifact's version id.
        version: String,
        /// What is wrong.
        source: crate::agent::head::HeadError,
    },
    /// The network produced a NaN or infinite output.
    #[error("inference policy: actor output is {0}")]
    NonFiniteOutput(f32),
}

/// A weights error as text (keeps [`InferenceError`] comparable).
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{0}")]
pub struct WeightsErrorText(String);

impl From<WeightsError> for WeightsErrorText {
    fn from(error: WeightsError) -> Self {
        Self(error.to_string())
    }
}

/// A dense layer, row-major `[outputs][inputs]`.
#[derive(Clone, Debug)]
struct Dense {
    inputs: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Dense {
    fn from_artifact(
        artifact: &PolicyArtifact,
        prefix: &str,
        inputs: usize,
        outputs: usize,
    ) -> Result<Self, WeightsError> {
        let weights = &artifact.weights;
        let weight = weights.get(&format!("{prefix}.weight"), &[outputs, inputs])?;
        let bias = weights.get(&format!("{prefix}.bias"), &[outputs])?;
        Ok(Self {
            inputs,
            weight: weight.values.clone(),
            bias: bias.values.clone(),
        })
    }

    /// `out[j] = bias[j] + Σ_i weight[j][i] · input[i]`, then ReLU when `relu`.
    fn forward(&self, input: &[f32], out: &mut [f32], relu: bool) {
        for ((o, row), b) in out
            .iter_mut()
            .zip(self.weight.chunks_exact(self.inputs))
            .zip(&self.bias)
        {
            let value = b + dot(row, input);
            *o = if relu { value.max(0.0) } else { value };
        }
    }
}

/// Dot product with eight partial sums over fixed-size chunks: no bounds checks in the loop,
/// independent accumulators the CPU can overlap even without vectorisation (debug builds run
/// the crate at opt-level 1), and closer to libtorch's blocked sums than one running sum.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let (chunks_a, chunks_b) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = chunks_a
        .remainder()
        .iter()
        .zip(chunks_b.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut lanes = [0.0_f32; 8];
    for (x, y) in chunks_a.zip(chunks_b) {
        // chunks_exact(8) yields slices of exactly 8: both conversions succeed.
        if let (Ok(x), Ok(y)) = (<&[f32; 8]>::try_from(x), <&[f32; 8]>::try_from(y)) {
            lanes[0] += x[0] * y[0];
            lanes[1] += x[1] * y[1];
            lanes[2] += x[2] * y[2];
            lanes[3] += x[3] * y[3];
            lanes[4] += x[4] * y[4];
            lanes[5] += x[5] * y[5];
            lanes[6] += x[6] * y[6];
            lanes[7] += x[7] * y[7];
        }
    }
    ((lanes[0] + lanes[4]) + (lanes[1] + lanes[5]))
        + ((lanes[2] + lanes[6]) + (lanes[3] + lanes[7]))
        + tail
}

/// The actor of a policy artifact as a plain forward pass.
#[derive(Clone, Debug)]
pub struct InferencePolicy {
    version_id: String,
    observation_size: usize,
    hidden_units: usize,
    mean: Vec<f32>,
    std: Vec<f32>,
    layers: [Dense; 3],
    head: ActionHead,
}

impl InferencePolicy {
    /// The policy of `artifact` (which [`PolicyArtifact::load`] or training has verified).
    pub fn from_artifact(artifact: &PolicyArtifact) -> Result<Self, InferenceError> {
        let manifest = &artifact.manifest;
        let (n, h) = (
            manifest.architecture.observation_size,
            manifest.architecture.hidden_units,
        );
        let build = || -> Result<[Dense; 3], WeightsError> {
            Ok([
                Dense::from_artifact(artifact, "actor.l1", n, h)?,
                Dense::from_artifact(artifact, "actor.l2", h, h)?,
                Dense::from_artifact(artifact, "actor.l3", h, 1)?,
            ])
        };
        let layers = build().map_err(|e| InferenceError::Weights {
            version: manifest.version_id.clone(),
            source: e.into(),
        })?;
        let normalisation = &manifest.observation.normalisation;
        if normalisation.len() != n || !normalisation.is_valid() {
            return Err(InferenceError::Weights {
                version: manifest.version_id.clone(),
                source: WeightsErrorText(format!(
                    "normalisation has {} means and {} stds for {n} observation values",
                    normalisation.mean.len(),
                    normalisation.std.len()
                )),
            });
        }
        let head = ActionHead::new(
            manifest.action_bounds,
            &manifest.hyperparameters.actor_base,
            &manifest.observation.names,
        )
        .map_err(|source| InferenceError::Head {
            version: manifest.version_id.clone(),
            source,
        })?;
        Ok(Self {
            version_id: manifest.version_id.clone(),
            observation_size: n,
            head,
            hidden_units: h,
            mean: normalisation.mean.clone(),
            std: normalisation.std.clone(),
            layers,
        })
    }

    /// The artifact version this policy came from.
    pub fn version_id(&self) -> &str {
        &self.version_id
    }

    /// Values the observation must have.
    pub fn observation_size(&self) -> usize {
        self.observation_size
    }

    /// The action range, L/min.
    pub fn action_bounds(&self) -> ActionBounds {
        self.head.bounds()
    }

    /// The CO2 flow for `observation` (raw, in the artifact's observation order), L/min, inside
    /// the bounds; or why there is none.
    pub fn decide(&self, observation: &[f32]) -> Result<f32, InferenceError> {
        if observation.len() != self.observation_size {
            return Err(InferenceError::ObservationSize {
                got: observation.len(),
                expected: self.observation_size,
            });
        }
        if let Some((index, &value)) = observation.iter().enumerate().find(|(_, v)| !v.is_finite())
        {
            return Err(InferenceError::NonFiniteObservation { index, value });
        }
        let mut input = vec![0.0_f32; self.observation_size];
        for (((o, &x), &m), &s) in input
            .iter_mut()
            .zip(observation)
            .zip(&self.mean)
            .zip(&self.std)
        {
            *o = (x - m) / s;
        }
        let mut first = vec![0.0_f32; self.hidden_units];
        let mut second = vec![0.0_f32; self.hidden_units];
        self.layers[0].forward(&input, &mut first, true);
        self.layers[1].forward(&first, &mut second, true);
        let mut output = [0.0_f32];
        self.layers[2].forward(&second, &mut output, false);
        let normalised = output[0].tanh();
        if !normalised.is_finite() {
            return Err(InferenceError::NonFiniteOutput(normalised));
        }
        Ok(self.head.action_l_min(observation, normalised))
    }

    /// [`Self::decide`] with failures as NaN: the caller checks `is_finite()` and falls back to
    /// the PI.
    pub fn act(&self, observation: &[f32]) -> f32 {
        self.decide(observation).unwrap_or(f32::NAN)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;

    #[test]
    fn dot_matches_a_plain_sum() {
        let a: Vec<f32> = (0..19).map(|i| i as f32 * 0.5).collect();
        let b: Vec<f32> = (0..19).map(|i| 1.0 - i as f32 * 0.1).collect();
        let plain: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - plain).abs() < 1e-4);
    }

    #[test]
    fn policy_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<InferencePolicy>();
    }
}

//! The validation gate of a fine-tuned candidate: pure checks that decide whether a candidate
//! may replace the current policy. It lives in `agent` because it reads artifacts and runs the
//! inference forward pass; it does no I/O and trains nothing.
//!
//! A candidate is accepted only if, in this order:
//! 1. every weight of its artifact is finite;
//! 2. its action on every recent observation is finite and inside its action bounds;
//! 3. the mean |candidate action − applied action| over the recent observations is at most
//!    [`GateConfig::max_mean_deviation_l_min`] (it stays close to what the plant saw);
//! 4. a performance estimate that the caller computes (lower is better, e.g. IAE + w·CCE of a
//!    short simulated check, or an offline score on the recent day) says it is not worse than
//!    the current policy by more than [`GateConfig::max_cost_increase_fraction`].
//!
//! The first failing check is the typed [`GateRejection`]; an accepted candidate comes with its
//! [`GateEvidence`] for the audit log.

use crate::agent::dataset::Dataset;
use crate::agent::inference::{InferenceError, InferencePolicy};
use crate::agent::PolicyArtifact;

/// Thresholds of the gate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GateConfig {
    /// Largest accepted mean |candidate − applied| action on the recent observations, L/min.
    pub max_mean_deviation_l_min: f64,
    /// Largest accepted relative increase of the estimated cost over the current policy's
    /// (0 = must not be worse at all).
    pub max_cost_increase_fraction: f64,
}

impl Default for GateConfig {
    fn default() -> Self {
        Self {
            max_mean_deviation_l_min: 1.5,
            max_cost_increase_fraction: 0.0,
        }
    }
}

/// The performance estimate of both policies on the same check (lower is better).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CostEstimate {
    /// Cost of the candidate.
    pub candidate: f64,
    /// Cost of the current policy.
    pub current: f64,
}

/// What the gate measured on an accepted candidate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GateEvidence {
    /// Recent observations checked.
    pub observations: usize,
    /// Mean |candidate − applied| action, L/min.
    pub mean_deviation_l_min: f64,
    /// The performance estimate.
    pub cost: CostEstimate,
}

/// Why a candidate was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GateRejection {
    /// The recent dataset has no transition to check on.
    #[error("gate: candidate {version}: no recent observations to check on")]
    NoObservations {
        /// Candidate version id.
        version: String,
    },
    /// A weight is NaN or infinite.
    #[error("gate: candidate {version}: weight {tensor}[{index}] is {value}")]
    NonFiniteWeight {
        /// Candidate version id.
        version: String,
        /// Tensor name.
        tensor: String,
        /// Flat index in the tensor.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The actor could not be built or evaluated.
    #[error("gate: candidate {version}: {source}")]
    Inference {
        /// Candidate version id.
        version: String,
        /// What failed.
        source: InferenceError,
    },
    /// An action outside the bounds.
    #[error("gate: candidate {version}: action {action_l_min} L/min on recent observation {index} is outside [{min_l_min}, {max_l_min}]")]
    ActionOutOfBounds {
        /// Candidate version id.
        version: String,
        /// Observation position.
        index: usize,
        /// The action, L/min.
        action_l_min: f32,
        /// Lower bound, L/min.
        min_l_min: f32,
        /// Upper bound, L/min.
        max_l_min: f32,
    },
    /// The actions are far from what was applied.
    #[error("gate: candidate {version}: mean deviation {mean_deviation_l_min:.3} L/min from the applied actions exceeds {max_l_min} L/min")]
    FarFromApplied {
        /// Candidate version id.
        version: String,
        /// Mean |candidate − applied|, L/min.
        mean_deviation_l_min: f64,
        /// The bound, L/min.
        max_l_min: f64,
    },
    /// The estimate is missing or not a number.
    #[error("gate: candidate {version}: cost estimate {candidate} (candidate) / {current} (current) is not finite")]
    NonFiniteCost {
        /// Candidate version id.
        version: String,
        /// Candidate cost.
        candidate: f64,
        /// Current cost.
        current: f64,
    },
    /// The estimate says the candidate is worse.
    #[error("gate: candidate {version}: estimated cost {candidate:.2} is worse than the current policy's {current:.2} (allowed increase {allowed_fraction})")]
    WorseThanCurrent {
        /// Candidate version id.
        version: String,
        /// Candidate cost.
        candidate: f64,
        /// Current cost.
        current: f64,
        /// The allowed relative increase.
        allowed_fraction: f64,
    },
}

/// Checks 1–3 of the module: the candidate's weights and its actions on `recent`. Returns the
/// number of observations checked and the mean deviation from the applied actions, L/min.
pub fn check_actions(
    candidate: &PolicyArtifact,
    recent: &Dataset,
    config: &GateConfig,
) -> Result<(usize, f64), GateRejection> {
    let version = candidate.manifest.version_id.clone();
    if let Some((tensor, index, value)) = candidate.weights.first_non_finite() {
        return Err(GateRejection::NonFiniteWeight {
            version,
            tensor: tensor.to_owned(),
            index,
            value,
        });
    }
    if recent.transitions.is_empty() {
        return Err(GateRejection::NoObservations { version });
    }
    let inference = |source| GateRejection::Inference {
        version: version.clone(),
        source,
    };
    let policy = InferencePolicy::from_artifact(candidate).map_err(inference)?;
    let bounds = policy.action_bounds();
    let mut total_deviation_l_min = 0.0_f64;
    for (index, transition) in recent.transitions.iter().enumerate() {
        let action_l_min = policy.decide(&transition.observation).map_err(inference)?;
        if !(bounds.min_l_min..=bounds.max_l_min).contains(&action_l_min) {
            return Err(GateRejection::ActionOutOfBounds {
                version,
                index,
                action_l_min,
                min_l_min: bounds.min_l_min,
                max_l_min: bounds.max_l_min,
            });
        }
        total_deviation_l_min += f64::from((action_l_min - transition.action_l_min).abs());
    }
    let observations = recent.transitions.len();
    let mean_deviation_l_min = total_deviation_l_min / observations as f64;
    if mean_deviation_l_min > config.max_mean_deviation_l_min {
        return Err(GateRejection::FarFromApplied {
            version,
            mean_deviation_l_min,
            max_l_min: config.max_mean_deviation_l_min,
        });
    }
    Ok((observations, mean_deviation_l_min))
}

/// Check 4 of the module: the caller's performance estimate.
pub fn check_cost(
    version: &str,
    cost: CostEstimate,
    config: &GateConfig,
) -> Result<(), GateRejection> {
    if !(cost.candidate.is_finite() && cost.current.is_finite()) {
        return Err(GateRejection::NonFiniteCost {
            version: version.to_owned(),
            candidate: cost.candidate,
            current: cost.current,
        });
    }
    let allowed = cost.current + config.max_cost_increase_fraction * cost.current.abs();
    if cost.candidate > allowed {
        return Err(GateRejection::WorseThanCurrent {
            version: version.to_owned(),
            candidate: cost.candidate,
            current: cost.current,
            allowed_fraction: config.max_cost_increase_fraction,
        });
    }
    Ok(())
}

/// The whole gate: checks 1–3 on `recent`, then check 4 on `cost`.
pub fn validate_candidate(
    candidate: &PolicyArtifact,
    recent: &Dataset,
    cost: CostEstimate,
    config: &GateConfig,
) -> Result<GateEvidence, GateRejection> {
    let (observations, mean_deviation_l_min) = check_actions(candidate, recent, config)?;
    check_cost(&candidate.manifest.version_id, cost, config)?;
    Ok(GateEvidence {
        observations,
        mean_deviation_l_min,
        cost,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cost_check_accepts_equal_and_rejects_worse_or_nan() {
        let config = GateConfig {
            max_mean_deviation_l_min: 1.0,
            max_cost_increase_fraction: 0.05,
        };
        let check = |candidate: f64, current: f64| {
            check_cost("v2", CostEstimate { candidate, current }, &config)
        };
        assert_eq!(check(100.0, 100.0), Ok(()));
        assert_eq!(check(104.9, 100.0), Ok(()));
        assert!(matches!(
            check(105.1, 100.0),
            Err(GateRejection::WorseThanCurrent { .. })
        ));
        assert!(matches!(
            check(f64::NAN, 100.0),
            Err(GateRejection::NonFiniteCost { .. })
        ));
    }
}

//! The validation gate of a fine-tuned candidate: pure checks that decide whether a candidate
//! may replace the current policy. It lives in `agent` because it reads artifacts and runs the
//! inference forward pass; it does no I/O and trains nothing.
//!
//! A candidate is accepted only if, in this order:
//! 1. every weight of its artifact is finite;
//! 2. its action on every recent observation is finite and inside its action bounds;
//! 3. the mean |candidate action − applied action| over the recent observations is at most
//!    [`GateConfig::max_mean_deviation_l_min`] (it stays close to what the plant saw);
//! 4. its actions stay in the data's support: on at most
//!    [`GateConfig::max_outside_support_fraction`] of the recent observations is its action
//!    outside the range of the applied actions widened by [`GateConfig::support_margin_l_min`]
//!    (the critic knows nothing of flows the plant never saw; a range, not a neighbourhood in
//!    the observation space: cheap, and it catches the extrapolation to a bound);
//! 5. a performance estimate that the caller computes (lower is better, e.g. IAE + w·CCE of a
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
    /// How far outside the range of the applied actions a candidate's action may go and still
    /// count as inside the data's support, L/min.
    #[serde(default = "default_support_margin")]
    pub support_margin_l_min: f64,
    /// Largest accepted fraction of recent observations on which the candidate's action is
    /// outside the data's support.
    #[serde(default = "default_outside_support")]
    pub max_outside_support_fraction: f64,
}

fn default_support_margin() -> f64 {
    GateConfig::default().support_margin_l_min
}

fn default_outside_support() -> f64 {
    GateConfig::default().max_outside_support_fraction
}

impl Default for GateConfig {
    fn default() -> Self {
        Self {
            max_mean_deviation_l_min: 1.5,
            max_cost_increase_fraction: 0.0,
            support_margin_l_min: 1.0,
            max_outside_support_fraction: 0.02,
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
    /// Fraction of the recent observations with the candidate's action outside the support.
    pub outside_support_fraction: f64,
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
    /// The actions leave the data's support.
    #[error("gate: candidate {version}: its action is outside the applied range [{low_l_min:.2}, {high_l_min:.2}] L/min (widened by the margin) on {fraction:.3} of the recent observations, more than {max_fraction}")]
    OutsideSupport {
        /// Candidate version id.
        version: String,
        /// Lower end of the support, L/min.
        low_l_min: f64,
        /// Upper end of the support, L/min.
        high_l_min: f64,
        /// Fraction of observations outside.
        fraction: f64,
        /// The bound.
        max_fraction: f64,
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

impl GateRejection {
    /// Which check refused, as a short stable name (`far-from-applied`, `worse-than-current`,
    /// …): what reports count by.
    pub fn kind(&self) -> &'static str {
        match self {
            GateRejection::NoObservations { .. } => "no-observations",
            GateRejection::NonFiniteWeight { .. } => "non-finite-weight",
            GateRejection::Inference { .. } => "inference",
            GateRejection::ActionOutOfBounds { .. } => "action-out-of-bounds",
            GateRejection::FarFromApplied { .. } => "far-from-applied",
            GateRejection::OutsideSupport { .. } => "outside-support",
            GateRejection::NonFiniteCost { .. } => "non-finite-cost",
            GateRejection::WorseThanCurrent { .. } => "worse-than-current",
        }
    }
}

/// What checks 1–4 measured on the recent observations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionEvidence {
    /// Observations checked.
    pub observations: usize,
    /// Mean |candidate − applied| action, L/min.
    pub mean_deviation_l_min: f64,
    /// Fraction of observations with the candidate's action outside the data's support.
    pub outside_support_fraction: f64,
}

/// Checks 1–4 of the module: the candidate's weights and its actions on `recent`.
pub fn check_actions(
    candidate: &PolicyArtifact,
    recent: &Dataset,
    config: &GateConfig,
) -> Result<ActionEvidence, GateRejection> {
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
    let (low, high) = recent
        .transitions
        .iter()
        .map(|t| f64::from(t.action_l_min))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), a| {
            (lo.min(a), hi.max(a))
        });
    let (low_l_min, high_l_min) = (
        low - config.support_margin_l_min,
        high + config.support_margin_l_min,
    );
    let mut total_deviation_l_min = 0.0_f64;
    let mut outside = 0_usize;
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
        if !(low_l_min..=high_l_min).contains(&f64::from(action_l_min)) {
            outside += 1;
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
    let outside_support_fraction = outside as f64 / observations as f64;
    if outside_support_fraction > config.max_outside_support_fraction {
        return Err(GateRejection::OutsideSupport {
            version,
            low_l_min,
            high_l_min,
            fraction: outside_support_fraction,
            max_fraction: config.max_outside_support_fraction,
        });
    }
    Ok(ActionEvidence {
        observations,
        mean_deviation_l_min,
        outside_support_fraction,
    })
}

/// Check 5 of the module: the caller's performance estimate.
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

/// The gate's verdict on a candidate.
#[derive(Debug)]
pub enum Verdict<E> {
    /// The candidate passed every check.
    Accepted(GateEvidence),
    /// The first check it failed.
    Rejected(GateRejection),
    /// The caller's cost estimate could not be made (no verdict).
    NoEstimate(E),
}

/// Check 5 on what checks 1–4 measured: the evidence of an accepted candidate.
pub fn judge_cost(
    version: &str,
    actions: ActionEvidence,
    cost: CostEstimate,
    config: &GateConfig,
) -> Result<GateEvidence, GateRejection> {
    check_cost(version, cost, config)?;
    Ok(GateEvidence {
        observations: actions.observations,
        mean_deviation_l_min: actions.mean_deviation_l_min,
        outside_support_fraction: actions.outside_support_fraction,
        cost,
    })
}

/// The whole gate: checks 1–4 on `recent`, then, only if they pass, `cost` (the caller's
/// estimate, which may be expensive: a simulated check day) and check 5 on it.
pub fn validate_candidate<E>(
    candidate: &PolicyArtifact,
    recent: &Dataset,
    config: &GateConfig,
    cost: impl FnOnce() -> Result<CostEstimate, E>,
) -> Verdict<E> {
    let actions = match check_actions(candidate, recent, config) {
        Ok(a) => a,
        Err(rejection) => return Verdict::Rejected(rejection),
    };
    let cost = match cost() {
        Ok(c) => c,
        Err(e) => return Verdict::NoEstimate(e),
    };
    match judge_cost(&candidate.manifest.version_id, actions, cost, config) {
        Ok(evidence) => Verdict::Accepted(evidence),
        Err(rejection) => Verdict::Rejected(rejection),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cost_check_accepts_equal_and_rejects_worse_or_nan() {
        let config = GateConfig {
            max_mean_deviation_l_min: 1.0,
            max_cost_increase_fraction: 0.05,
            ..GateConfig::default()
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

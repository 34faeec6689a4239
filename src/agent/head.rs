//! The actor's head: how the network's tanh output `t ∈ [−1, 1]` becomes an action, the same
//! arithmetic in tch (training, the reference evaluator) and in plain f32 (inference).
//!
//! - [`ActorBase::Absolute`] (the paper): `a = centre + half_range·t`, clamped to the bounds.
//! - [`ActorBase::Residual`]: `a = clamp(u_ref + range·t, bounds)`, with `u_ref` the
//!   observation's `reference_co2_l_min` (raw, not normalised): a filtered PI with irradiance
//!   feedforward (`control::observation`) to start from and come back to; the network learns
//!   only the correction, bounded by `range`.
//!
//! Invariant: the reference entry is found by name in the observation; a policy whose
//! observation lacks it is refused when its head is built.

use tch::Tensor;

use crate::agent::config::ActorBase;
use crate::agent::networks::ActionBounds;

/// The observation entry a residual actor adds its correction to.
pub const REFERENCE_ENTRY: &str = "reference_co2_l_min";

/// Why a head cannot be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum HeadError {
    /// The observation has no reference entry.
    #[error("residual actor: the observation has no entry {REFERENCE_ENTRY:?} (it has {names:?})")]
    MissingReference {
        /// The observation's names.
        names: Vec<String>,
    },
}

/// The residual's range and the position of the reference in the observation.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Reference {
    range_l_min: f32,
    index: usize,
}

/// The actor's head.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionHead {
    bounds: ActionBounds,
    reference: Option<Reference>,
}

impl ActionHead {
    /// The head of `base` for observations named `names`.
    pub fn new(
        bounds: ActionBounds,
        base: &ActorBase,
        names: &[String],
    ) -> Result<ActionHead, HeadError> {
        let reference = match base {
            ActorBase::Absolute => None,
            ActorBase::Residual(r) => Some(Reference {
                range_l_min: r.residual_range_l_min as f32,
                index: names
                    .iter()
                    .position(|n| n == REFERENCE_ENTRY)
                    .ok_or_else(|| HeadError::MissingReference {
                        names: names.to_vec(),
                    })?,
            }),
        };
        Ok(ActionHead { bounds, reference })
    }

    /// The action range, L/min.
    pub fn bounds(&self) -> ActionBounds {
        self.bounds
    }

    /// Whether the actor is a residual on the reference.
    pub fn is_residual(&self) -> bool {
        self.reference.is_some()
    }

    /// The action for a raw observation and the actor's output `t`, L/min, inside the bounds.
    pub fn action_l_min(&self, observation: &[f32], t: f32) -> f32 {
        match self.reference {
            Some(r) => (observation[r.index] + r.range_l_min * t)
                .clamp(self.bounds.min_l_min, self.bounds.max_l_min),
            None => self.bounds.to_l_min(t),
        }
    }

    /// The normalised action (`[B, 1]` in [−1, 1]) for raw observations `[B, n]` and the
    /// actor's outputs `t` (`[B, 1]`).
    pub(crate) fn normalised_tensor(&self, observations: &Tensor, t: &Tensor) -> Tensor {
        match &self.reference {
            None => t.shallow_clone(),
            Some(r) => {
                let action =
                    observations.narrow(1, r.index as i64, 1) + f64::from(r.range_l_min) * t;
                self.normalise_tensor(&action).clamp(-1.0, 1.0)
            }
        }
    }

    /// The reference's normalised action, clamped to [−1, 1] (`[B, 1]`), if there is one.
    pub(crate) fn reference_normalised_tensor(&self, observations: &Tensor) -> Option<Tensor> {
        let r = self.reference.as_ref()?;
        Some(
            self.normalise_tensor(&observations.narrow(1, r.index as i64, 1))
                .clamp(-1.0, 1.0),
        )
    }

    fn normalise_tensor(&self, action_l_min: &Tensor) -> Tensor {
        (action_l_min - f64::from(self.bounds.centre_l_min()))
            / f64::from(self.bounds.half_range_l_min())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;
    use crate::agent::config::Residual;

    fn names() -> Vec<String> {
        ["x", REFERENCE_ENTRY]
            .iter()
            .map(|s| (*s).to_owned())
            .collect()
    }

    fn residual() -> ActorBase {
        ActorBase::Residual(Residual {
            residual_range_l_min: 2.0,
        })
    }

    #[test]
    fn residual_adds_the_bounded_correction_to_the_reference() {
        let head = ActionHead::new(ActionBounds::CO2_VALVE, &residual(), &names()).unwrap();
        assert!(head.is_residual());
        let o = [7.0, 6.8];
        assert!((head.action_l_min(&o, 0.0) - 6.8).abs() < 1e-6);
        assert!((head.action_l_min(&o, -0.5) - 5.8).abs() < 1e-6);
        assert_eq!(head.action_l_min(&o, 1.0), 8.8);
        // Clamped to the valve's range.
        let high = [0.0, 9.5];
        assert_eq!(head.action_l_min(&high, 1.0), 10.0);
        // The tch head agrees, in normalised units.
        let raw = Tensor::from_slice(&[o, high].concat()).reshape([2, 2]);
        let t = Tensor::from_slice(&[-0.5_f32, 1.0]).reshape([2, 1]);
        let a = Vec::<f32>::try_from(head.normalised_tensor(&raw, &t).flatten(0, -1)).unwrap();
        assert!(
            (ActionBounds::CO2_VALVE.to_l_min(a[0]) - 5.8).abs() < 1e-5,
            "{a:?}"
        );
        assert_eq!(a[1], 1.0);
        let reference = head.reference_normalised_tensor(&raw).unwrap();
        let reference = Vec::<f32>::try_from(reference.flatten(0, -1)).unwrap();
        assert!((ActionBounds::CO2_VALVE.to_l_min(reference[0]) - 6.8).abs() < 1e-5);
    }

    #[test]
    fn absolute_head_scales_the_output_and_has_no_reference() {
        let head = ActionHead::new(ActionBounds::CO2_VALVE, &ActorBase::Absolute, &[]).unwrap();
        assert!(!head.is_residual());
        assert_eq!(head.action_l_min(&[], 0.5), 7.5);
        let raw = Tensor::from_slice(&[1.0_f32]).reshape([1, 1]);
        assert!(head.reference_normalised_tensor(&raw).is_none());
    }

    #[test]
    fn an_observation_without_the_reference_is_refused() {
        let e = ActionHead::new(
            ActionBounds::CO2_VALVE,
            &residual(),
            &["error_ph".to_owned()],
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("no entry \"reference_co2_l_min\""),
            "{e}"
        );
    }
}

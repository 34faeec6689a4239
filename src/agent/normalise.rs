//! Observation normalisation: per-component mean and standard deviation taken from the
//! training dataset and frozen into the artifact, so training and inference see the same
//! inputs.
//!
//! Invariants: `mean` and `std` have the observation's length; every `std` is finite and at
//! least [`MIN_STD`] (a component that is constant in the data, e.g. air flow never switched,
//! gets std 1 so it passes through shifted but unscaled). The normalised value is
//! `(x − mean) / std` computed in f32, the same expression in the trainer and the inference
//! policy.

use crate::agent::replay::Transition;

/// Below this standard deviation a component counts as constant and is not scaled.
pub const MIN_STD: f32 = 1e-6;

/// The standard deviation of a masked component: any plant value divided by it is 0 in f32
/// (|x| < 1e−15 for |x| < 1e15), so the networks never see the component.
pub const MASKED_STD: f32 = 1e30;

/// Per-component affine normalisation of observations.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationNormaliser {
    /// Mean of each component over the dataset's observations.
    pub mean: Vec<f32>,
    /// Standard deviation of each component (population), floored as described above.
    pub std: Vec<f32>,
}

impl ObservationNormaliser {
    /// No normalisation: mean 0, std 1.
    pub fn identity(observation_size: usize) -> Self {
        Self {
            mean: vec![0.0; observation_size],
            std: vec![1.0; observation_size],
        }
    }

    /// Statistics of the `observation` fields of `transitions` (accumulated in f64). An empty
    /// slice gives the identity.
    pub fn from_transitions(transitions: &[Transition], observation_size: usize) -> Self {
        if transitions.is_empty() {
            return Self::identity(observation_size);
        }
        let count = transitions.len() as f64;
        let mut sum = vec![0.0_f64; observation_size];
        for transition in transitions {
            for (s, &x) in sum.iter_mut().zip(&transition.observation) {
                *s += f64::from(x);
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / count).collect();
        let mut squares = vec![0.0_f64; observation_size];
        for transition in transitions {
            for ((q, &x), m) in squares.iter_mut().zip(&transition.observation).zip(&mean) {
                *q += (f64::from(x) - m).powi(2);
            }
        }
        let std = squares
            .iter()
            .map(|q| {
                let std = (q / count).sqrt() as f32;
                if std.is_finite() && std >= MIN_STD {
                    std
                } else {
                    1.0
                }
            })
            .collect();
        Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std,
        }
    }

    /// The same statistics with the components at `indices` masked (mean 0, std
    /// [`MASKED_STD`]): they normalise to 0 whatever their value. Indices past the end are
    /// ignored.
    pub fn mask(mut self, indices: &[usize]) -> Self {
        for &i in indices {
            if let (Some(m), Some(s)) = (self.mean.get_mut(i), self.std.get_mut(i)) {
                *m = 0.0;
                *s = MASKED_STD;
            }
        }
        self
    }

    /// Number of components.
    pub fn len(&self) -> usize {
        self.mean.len()
    }

    /// Whether there are no components.
    pub fn is_empty(&self) -> bool {
        self.mean.is_empty()
    }

    /// Whether the statistics are usable: equal lengths, finite means, finite stds ≥ MIN_STD.
    pub fn is_valid(&self) -> bool {
        self.mean.len() == self.std.len()
            && self.mean.iter().all(|m| m.is_finite())
            && self.std.iter().all(|s| s.is_finite() && *s >= MIN_STD)
    }

    /// Normalises `observation` into `out` (both of length [`Self::len`]).
    pub fn apply_into(&self, observation: &[f32], out: &mut [f32]) {
        for (((o, &x), &m), &s) in out
            .iter_mut()
            .zip(observation)
            .zip(&self.mean)
            .zip(&self.std)
        {
            *o = (x - m) / s;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;

    #[test]
    fn statistics_standardise_and_constant_components_pass_through() {
        let transitions: Vec<Transition> = [1.0_f32, 3.0]
            .iter()
            .map(|&x| Transition {
                observation: vec![x, 7.0],
                action_l_min: 0.0,
                reward: 0.0,
                next_observation: vec![x, 7.0],
                terminal: false,
            })
            .collect();
        let normaliser = ObservationNormaliser::from_transitions(&transitions, 2);
        assert_eq!(normaliser.mean, vec![2.0, 7.0]);
        assert_eq!(normaliser.std, vec![1.0, 1.0]);
        assert!(normaliser.is_valid());
        let mut out = [0.0; 2];
        normaliser.apply_into(&[3.0, 8.0], &mut out);
        assert_eq!(out, [1.0, 1.0]);
        let masked = normaliser.clone().mask(&[1, 5]);
        masked.apply_into(&[3.0, 1.0e6], &mut out);
        assert_eq!(out[0], 1.0);
        assert!(out[1].abs() < 1e-20, "{}", out[1]);
        assert!(masked.is_valid());
        let bad = ObservationNormaliser {
            mean: vec![0.0],
            std: vec![0.0],
        };
        assert!(!bad.is_valid());
    }
}

//! Action limits: the last guard between a decision and the CO2 valve.
//!
//! Invariant: [`ActionLimits::apply`] returns a finite value in `[min_l_min, max_l_min]` for
//! any input, NaN and infinities included, provided the limits themselves are valid
//! ([`ActionLimits::problems`] is empty: finite, `0 ≤ min ≤ max`; the top is the plant's
//! mass-flow controller, 10 L/min by default).

use serde::{Deserialize, Serialize};

/// Bounds and optional rate limit of the CO2 flow setpoint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActionLimits {
    /// Lowest setpoint, L/min.
    pub min_l_min: f64,
    /// Highest setpoint, L/min.
    pub max_l_min: f64,
    /// Largest change per second of the setpoint, L/min per s; `None` for no rate limit.
    pub max_rate_l_min_per_s: Option<f64>,
}

impl Default for ActionLimits {
    /// The plant's mass-flow controller range, 0–10 L/min, no rate limit.
    fn default() -> Self {
        ActionLimits {
            min_l_min: 0.0,
            max_l_min: 10.0,
            max_rate_l_min_per_s: None,
        }
    }
}

impl ActionLimits {
    /// Every problem of the limits, as `key: reason` lines.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !(self.min_l_min.is_finite()
            && self.max_l_min.is_finite()
            && self.min_l_min <= self.max_l_min)
        {
            out.push(format!(
                "limits: range [{:?}, {:?}] L/min must be finite and non-decreasing",
                self.min_l_min, self.max_l_min
            ));
        }
        // A flow setpoint below 0 means nothing to a mass-flow controller.
        if self.min_l_min < 0.0 {
            out.push(format!(
                "limits.min_l_min: value {:?} must be at least 0 L/min",
                self.min_l_min
            ));
        }
        if let Some(r) = self.max_rate_l_min_per_s {
            if !(r.is_finite() && r > 0.0) {
                out.push(format!(
                    "limits.max_rate_l_min_per_s: value {r:?} must be positive"
                ));
            }
        }
        out
    }

    /// `value` clamped to the range; a non-finite value gives the lower bound.
    pub fn clamp(&self, value: f64) -> f64 {
        if value.is_nan() {
            return self.min_l_min;
        }
        value.clamp(self.min_l_min, self.max_l_min)
    }

    /// The setpoint to write: `requested` clamped and rate-limited against `previous_l_min`
    /// (the setpoint written one tick of `tick_period_s` earlier, if any). A non-finite request
    /// keeps the previous setpoint (or the lower bound when there is none).
    pub fn apply(
        &self,
        requested_l_min: f64,
        previous_l_min: Option<f64>,
        tick_period_s: f64,
    ) -> f64 {
        let previous = previous_l_min
            .filter(|p| p.is_finite())
            .map(|p| self.clamp(p));
        let target = if requested_l_min.is_finite() {
            requested_l_min
        } else {
            previous.unwrap_or(self.min_l_min)
        };
        let mut out = self.clamp(target);
        if let (Some(rate), Some(prev)) = (self.max_rate_l_min_per_s, previous) {
            let step = rate * tick_period_s;
            if step.is_finite() && step >= 0.0 {
                out = out.clamp(prev - step, prev + step);
            }
        }
        self.clamp(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(limits: ActionLimits, requested: f64, previous: Option<f64>, expected: f64) {
        let got = limits.apply(requested, previous, 10.0);
        assert_eq!(got, expected, "request {requested} after {previous:?}");
    }

    #[test]
    fn clamps_and_guards_non_finite() {
        let l = ActionLimits::default();
        check(l, 4.2, None, 4.2);
        check(l, -1.0, None, 0.0);
        check(l, 12.0, Some(3.0), 10.0);
        check(l, f64::NAN, Some(3.0), 3.0);
        check(l, f64::NAN, None, 0.0);
        check(l, f64::INFINITY, Some(3.0), 3.0);
        check(l, f64::NEG_INFINITY, Some(f64::NAN), 0.0);
        check(l, 5.0, Some(f64::INFINITY), 5.0);
    }

    #[test]
    fn rate_limit_bounds_the_change_per_tick() {
        let l = ActionLimits {
            max_rate_l_min_per_s: Some(0.05),
            ..ActionLimits::default()
        };
        check(l, 10.0, Some(2.0), 2.5);
        check(l, 0.0, Some(2.0), 1.5);
        check(l, 2.2, Some(2.0), 2.2);
        check(l, 10.0, None, 10.0);
        // A previous value above the range is first brought back into it.
        check(l, 10.0, Some(30.0), 10.0);
    }

    #[test]
    fn bad_limits_are_reported() {
        let l = ActionLimits {
            min_l_min: 5.0,
            max_l_min: 1.0,
            max_rate_l_min_per_s: Some(0.0),
        };
        assert_eq!(l.problems().len(), 2);
        assert!(ActionLimits::default().problems().is_empty());
        let negative = ActionLimits {
            min_l_min: -5.0,
            ..ActionLimits::default()
        };
        assert_eq!(
            negative.problems(),
            vec!["limits.min_l_min: value -5.0 must be at least 0 L/min".to_string()]
        );
    }
}

//! When the pH controller is on: the plant's activation rule as a small state machine.
//!
//! The plant's rule (paper): on when irradiance > 100 W/m² and pH above the setpoint, off when
//! irradiance < 100 W/m². Irradiance dithers around 100 W/m² at dawn, dusk and under clouds, and
//! each off/on cycle empties the PI integrator (a prototype saw 39 resets in three November
//! days), so the rule here has, all from config:
//! - hysteresis: on above `irradiance_on_above_w_m2`, off below `irradiance_off_below_w_m2`;
//! - an off delay: irradiance must stay below the off threshold for `off_delay_s`;
//! - minimum times: at least `min_on_s` on and `min_off_s` off between switches.
//!
//! [`ActivationConfig::paper`] is the plant's rule without any of these (100/100 W/m², 0 s).
//!
//! Transitions:
//!
//! | state | condition | next |
//! |---|---|---|
//! | inactive | I > on, pH > SP, off for ≥ min_off | active |
//! | active | I < off continuously for ≥ off_delay, on for ≥ min_on | inactive |
//! | either | otherwise | unchanged |
//!
//! What being inactive means for CO2 and the controller state is the step's business
//! (`control::step`): CO2 at its idle value, integrators empty.

use chrono::{DateTime, Utc};
use serde::{Deserialize, Serialize};

use super::snapshot::seconds_between;

/// Thresholds and times of the activation rule.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActivationConfig {
    /// Switch on only above this irradiance, W/m².
    pub irradiance_on_above_w_m2: f64,
    /// Switch off below this irradiance, W/m² (≤ the on threshold).
    pub irradiance_off_below_w_m2: f64,
    /// Irradiance must stay below the off threshold this long before switching off, s.
    pub off_delay_s: f64,
    /// Least time on before switching off, s.
    pub min_on_s: f64,
    /// Least time off before switching on again, s.
    pub min_off_s: f64,
}

impl Default for ActivationConfig {
    /// The plant's thresholds with a 20 W/m² hysteresis band, a 5-minute off delay (a passing
    /// cloud does not reset the controller), 10 minutes minimum on and 1 minute minimum off.
    fn default() -> Self {
        ActivationConfig {
            irradiance_on_above_w_m2: 100.0,
            irradiance_off_below_w_m2: 80.0,
            off_delay_s: 300.0,
            min_on_s: 600.0,
            min_off_s: 60.0,
        }
    }
}

impl ActivationConfig {
    /// The paper's rule exactly: on above 100 W/m² (with pH above the setpoint), off below
    /// 100 W/m², no delays.
    pub fn paper() -> ActivationConfig {
        ActivationConfig {
            irradiance_on_above_w_m2: 100.0,
            irradiance_off_below_w_m2: 100.0,
            off_delay_s: 0.0,
            min_on_s: 0.0,
            min_off_s: 0.0,
        }
    }

    /// Every problem of the config, as `key: reason` lines.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        let on = self.irradiance_on_above_w_m2;
        let off = self.irradiance_off_below_w_m2;
        if !(on.is_finite() && off.is_finite() && off <= on) {
            out.push(format!(
                "activation.irradiance_off_below_w_m2: value {off:?} must be finite and at most irradiance_on_above_w_m2 ({on:?})"
            ));
        }
        for (key, v) in [
            ("off_delay_s", self.off_delay_s),
            ("min_on_s", self.min_on_s),
            ("min_off_s", self.min_off_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                out.push(format!(
                    "activation.{key}: value {v:?} must be non-negative"
                ));
            }
        }
        out
    }
}

/// On or off.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActivationState {
    /// The controller is off (night, or not yet activated).
    Inactive,
    /// The controller is on.
    Active,
}

/// What one update did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Switch {
    /// No change.
    None,
    /// Switched on at this tick.
    Activated,
    /// Switched off at this tick.
    Deactivated,
}

/// The activation state machine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Activation {
    config: ActivationConfig,
    state: ActivationState,
    changed_at: Option<DateTime<Utc>>,
    below_since: Option<DateTime<Utc>>,
}

impl Activation {
    /// Starts inactive, free to switch on at once.
    pub fn new(config: ActivationConfig) -> Activation {
        Activation {
            config,
            state: ActivationState::Inactive,
            changed_at: None,
            below_since: None,
        }
    }

    /// The current state.
    pub fn state(&self) -> ActivationState {
        self.state
    }

    /// Whether the controller is on.
    pub fn is_active(&self) -> bool {
        self.state == ActivationState::Active
    }

    /// Switches on at `now` regardless of pH: taking over a plant whose PLC is dosing CO2.
    pub fn force_active(&mut self, now: DateTime<Utc>) -> Switch {
        self.below_since = None;
        if self.is_active() {
            return Switch::None;
        }
        self.state = ActivationState::Active;
        self.changed_at = Some(now);
        Switch::Activated
    }

    /// One tick with the (valid) irradiance and pH; NaN inputs never switch on.
    pub fn update(
        &mut self,
        irradiance_w_m2: f64,
        ph: f64,
        setpoint_ph: f64,
        now: DateTime<Utc>,
    ) -> Switch {
        let c = &self.config;
        let held_s = self
            .changed_at
            .map_or(f64::INFINITY, |t| seconds_between(t, now));
        match self.state {
            ActivationState::Inactive => {
                if irradiance_w_m2 > c.irradiance_on_above_w_m2
                    && ph > setpoint_ph
                    && held_s >= c.min_off_s
                {
                    self.state = ActivationState::Active;
                    self.changed_at = Some(now);
                    self.below_since = None;
                    return Switch::Activated;
                }
                Switch::None
            }
            ActivationState::Active => {
                if irradiance_w_m2 < c.irradiance_off_below_w_m2 {
                    let since = *self.below_since.get_or_insert(now);
                    if seconds_between(since, now) >= c.off_delay_s && held_s >= c.min_on_s {
                        self.state = ActivationState::Inactive;
                        self.changed_at = Some(now);
                        self.below_since = None;
                        return Switch::Deactivated;
                    }
                } else {
                    self.below_since = None;
                }
                Switch::None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::{Duration, TimeZone};

    const SP: f64 = 8.0;

    fn t(s: i64) -> DateTime<Utc> {
        Utc.with_ymd_and_hms(2023, 11, 15, 7, 0, 0)
            .single()
            .unwrap_or_default()
            + Duration::seconds(s)
    }

    /// Runs `ticks` = (time s, irradiance, pH) through a machine and checks the state after each.
    fn check(config: ActivationConfig, ticks: &[(i64, f64, f64, Switch, ActivationState)]) {
        let mut a = Activation::new(config);
        for &(s, irr, ph, transition, state) in ticks {
            let got = a.update(irr, ph, SP, t(s));
            assert_eq!(
                (got, a.state()),
                (transition, state),
                "at {s} s, I {irr}, pH {ph}"
            );
        }
    }

    use ActivationState::{Active as On, Inactive as Off};
    use Switch::{Activated as Up, Deactivated as Down, None as Stay};

    #[test]
    fn paper_rule_transitions() {
        check(
            ActivationConfig::paper(),
            &[
                (0, 50.0, 8.5, Stay, Off),     // dark
                (10, 100.0, 8.5, Stay, Off),   // at the threshold is not above it
                (20, 101.0, 7.9, Stay, Off),   // light but pH below the setpoint
                (30, 101.0, 8.0, Stay, Off),   // pH at the setpoint is not above it
                (40, 101.0, 8.01, Up, On),     // both conditions
                (50, 500.0, 7.5, Stay, On),    // pH below SP does not switch off
                (60, 100.0, 7.5, Stay, On),    // at the threshold is not below it
                (70, 99.0, 8.5, Down, Off),    // below the threshold
                (80, 101.0, 8.5, Up, On),      // no minimum off time in the paper's rule
                (90, f64::NAN, 8.5, Stay, On), // NaN never switches
            ],
        );
    }

    #[test]
    fn hysteresis_off_delay_and_minimum_times() {
        let config = ActivationConfig {
            irradiance_on_above_w_m2: 100.0,
            irradiance_off_below_w_m2: 80.0,
            off_delay_s: 60.0,
            min_on_s: 300.0,
            min_off_s: 120.0,
        };
        check(
            config,
            &[
                (0, 110.0, 8.3, Up, On),
                (10, 90.0, 8.3, Stay, On),    // inside the hysteresis band
                (20, 70.0, 8.3, Stay, On),    // below: off delay starts
                (70, 70.0, 8.3, Stay, On),    // 50 s below
                (80, 85.0, 8.3, Stay, On),    // back above the off threshold: delay cleared
                (90, 70.0, 8.3, Stay, On),    // below again, delay restarts
                (150, 70.0, 8.3, Stay, On),   // 60 s below but only 150 s on (min on 300)
                (300, 70.0, 8.3, Down, Off),  // min on reached, delay long passed
                (310, 500.0, 8.3, Stay, Off), // min off 120 s not reached
                (410, 500.0, 8.3, Stay, Off), // 110 s
                (420, 500.0, 7.9, Stay, Off), // min off reached but pH below SP
                (430, 500.0, 8.3, Up, On),
            ],
        );
    }

    #[test]
    fn dithering_irradiance_causes_one_activation_with_the_default_rule_and_many_with_the_paper_rule(
    ) {
        let count = |config: ActivationConfig| {
            let mut a = Activation::new(config);
            (0..360)
                .filter(|k| {
                    // ±15 W/m² around 100 W/m², period 60 s, for an hour.
                    let irr = 100.0 + 15.0 * (f64::from(*k) * std::f64::consts::PI / 3.0).sin();
                    a.update(irr, 8.2, SP, t(i64::from(*k) * 10)) == Up
                })
                .count()
        };
        assert_eq!(count(ActivationConfig::default()), 1);
        assert!(count(ActivationConfig::paper()) > 50);
    }

    #[test]
    fn force_active_switches_on_regardless_of_ph() {
        let mut a = Activation::new(ActivationConfig::default());
        assert_eq!(a.force_active(t(0)), Up);
        assert_eq!(a.force_active(t(10)), Stay);
        assert!(a.is_active());
    }

    #[test]
    fn bad_config_is_reported() {
        let c = ActivationConfig {
            irradiance_off_below_w_m2: 120.0,
            min_on_s: -1.0,
            ..ActivationConfig::default()
        };
        assert_eq!(c.problems().len(), 2);
        assert!(ActivationConfig::paper().problems().is_empty());
    }
}

//! The control core's configuration: setpoint, sampling, PI, activation, validity, limits,
//! fallback. Serde types with defaults (the plant's nominal values) and a `validate` that
//! reports every problem at once with its key path; the daemon's config embeds it.

use serde::{Deserialize, Serialize};

use super::activation::ActivationConfig;
use super::limits::ActionLimits;
use super::pid::PiGains;
use super::validity::ValidityConfig;
use super::ControlError;

/// Who acts while the controller is active and nothing is wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Primary {
    /// The PI (mode `Pi`).
    Pi,
    /// The policy (mode `Agent`); the PI is its fallback.
    Agent,
}

/// What the controller does in `Fallback`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FallbackAction {
    /// The PI acts on the last good values; its integrator is frozen while the pH is invalid.
    PiOnLastGood,
    /// The CO2 setpoint stays where it was.
    Hold,
}

/// The PI and its optional measurement filter and feedforward (`pi-filt`, `pi-ff`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PiConfig {
    /// Gains (ideal form).
    pub gains: PiGains,
    /// Time constant of a first-order filter on the measured pH the PI sees, s (0: none).
    pub ph_filter_time_constant_s: f64,
    /// Static irradiance feedforward added to the PI output, L/min per W/m² (0: none); the
    /// irradiance passes through the pH filter's time constant first.
    pub feedforward_l_min_per_w_m2: f64,
}

impl Default for PiConfig {
    /// The nominal PI: paper gains, no filter, no feedforward.
    fn default() -> Self {
        PiConfig {
            gains: PiGains::default(),
            ph_filter_time_constant_s: 0.0,
            feedforward_l_min_per_w_m2: 0.0,
        }
    }
}

/// Configuration of [`super::Controller`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// pH setpoint at S2.
    pub setpoint_ph: f64,
    /// Sampling period of the control loop, s.
    pub tick_period_s: f64,
    /// CO2 setpoint while inactive, L/min.
    pub idle_co2_flow_l_min: f64,
    /// Measured CO2 flow at or above which the first tick takes over a dosing PLC (starts
    /// active, bumpless) when the irradiance is above the on threshold, L/min.
    pub takeover_min_co2_flow_l_min: f64,
    /// Who acts when all is well.
    pub primary: Primary,
    /// With `primary = agent`: after each activation the PI acts until the measured |error|
    /// first falls to this band, then the policy takes over, pH (0 = the policy acts from the
    /// activation on).
    pub agent_handover_band_ph: f64,
    /// What to do when something is wrong.
    pub fallback: FallbackAction,
    /// The PI.
    pub pi: PiConfig,
    /// The activation rule.
    pub activation: ActivationConfig,
    /// Validity rules of the measurements.
    pub validity: ValidityConfig,
    /// Limits of the CO2 setpoint.
    pub limits: ActionLimits,
}

impl Default for ControlConfig {
    /// pH 8, 10 s ticks, CO2 off when idle, the nominal PI acting, PI on last good values as
    /// fallback, the default activation rule (with hysteresis), default validity and limits.
    fn default() -> Self {
        ControlConfig {
            setpoint_ph: 8.0,
            tick_period_s: 10.0,
            idle_co2_flow_l_min: 0.0,
            takeover_min_co2_flow_l_min: 0.5,
            primary: Primary::Pi,
            agent_handover_band_ph: 0.0,
            fallback: FallbackAction::PiOnLastGood,
            pi: PiConfig::default(),
            activation: ActivationConfig::default(),
            validity: ValidityConfig::default(),
            limits: ActionLimits::default(),
        }
    }
}

impl ControlConfig {
    /// Checks every value; all problems in one error.
    pub fn validate(&self) -> Result<(), ControlError> {
        let mut p = Vec::new();
        if !(self.setpoint_ph.is_finite() && self.setpoint_ph > 0.0 && self.setpoint_ph < 14.0) {
            p.push(format!(
                "setpoint_ph: value {:?} must be inside (0, 14)",
                self.setpoint_ph
            ));
        }
        if !(self.tick_period_s.is_finite() && self.tick_period_s > 0.0) {
            p.push(format!(
                "tick_period_s: value {:?} must be positive",
                self.tick_period_s
            ));
        }
        let l = &self.limits;
        if !(self.idle_co2_flow_l_min >= l.min_l_min && self.idle_co2_flow_l_min <= l.max_l_min) {
            p.push(format!(
                "idle_co2_flow_l_min: value {:?} must be inside the limits [{:?}, {:?}]",
                self.idle_co2_flow_l_min, l.min_l_min, l.max_l_min
            ));
        }
        if !(self.takeover_min_co2_flow_l_min.is_finite() && self.takeover_min_co2_flow_l_min > 0.0)
        {
            p.push(format!(
                "takeover_min_co2_flow_l_min: value {:?} must be positive",
                self.takeover_min_co2_flow_l_min
            ));
        }
        let band = self.agent_handover_band_ph;
        if !(band.is_finite() && band >= 0.0) {
            p.push(format!(
                "agent_handover_band_ph: value {band:?} must be finite and at least 0"
            ));
        }
        p.extend(self.pi.gains.problems("pi.gains"));
        let tau = self.pi.ph_filter_time_constant_s;
        if !(tau.is_finite() && tau >= 0.0) {
            p.push(format!(
                "pi.ph_filter_time_constant_s: value {tau:?} must be non-negative"
            ));
        }
        if !self.pi.feedforward_l_min_per_w_m2.is_finite() {
            p.push(format!(
                "pi.feedforward_l_min_per_w_m2: value {:?} must be finite",
                self.pi.feedforward_l_min_per_w_m2
            ));
        }
        p.extend(self.activation.problems());
        p.extend(self.validity.problems());
        p.extend(self.limits.problems());
        if p.is_empty() {
            Ok(())
        } else {
            Err(ControlError::InvalidConfig(p))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_every_problem_is_reported() {
        assert_eq!(ControlConfig::default().validate(), Ok(()));
        let mut c = ControlConfig {
            setpoint_ph: f64::NAN,
            tick_period_s: 0.0,
            idle_co2_flow_l_min: 11.0,
            ..Default::default()
        };
        c.pi.ph_filter_time_constant_s = -3.0;
        c.activation.min_off_s = -1.0;
        match c.validate() {
            Err(ControlError::InvalidConfig(p)) => {
                assert_eq!(p.len(), 5, "{p:?}");
                assert!(p[0].starts_with("setpoint_ph: value NaN"), "{p:?}");
            }
            other => panic!("expected InvalidConfig, got {other:?}"),
        }
    }

    #[test]
    fn parses_from_toml_and_rejects_unknown_keys() {
        let c: ControlConfig =
            toml::from_str("setpoint_ph = 8.1\n[pi]\nph_filter_time_constant_s = 45.0\n")
                .unwrap_or_else(|e| panic!("parse: {e}"));
        assert_eq!(c.setpoint_ph, 8.1);
        assert_eq!(c.pi.ph_filter_time_constant_s, 45.0);
        assert_eq!(c.pi.gains, PiGains::default());
        assert!(toml::from_str::<ControlConfig>("setpoint = 8.1\n").is_err());
    }
}

//! Actuator models (§10): the CO2 mass-flow controller and gas line, the air on/off valve, the
//! dilution and harvest pumps, and the minimum on/off time switch the PLC uses for them.
//!
//! Invariants: every actuator is stepped once per simulation step with the same `dt_s` it was
//! built with; delivered flows are finite and within [0, max]; delays are whole steps
//! (`round(delay_s / dt_s)`), so a command reaches the plant exactly that many steps later.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// Errors of actuator configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ActuatorError {
    /// A parameter is out of range.
    #[error("parameter actuators.{field}: value {value} {reason}")]
    Invalid {
        /// The key path of the parameter.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// Why it is rejected.
        reason: &'static str,
    },
}

/// Parameters of all actuators, loadable from TOML (every field defaults to §10).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActuatorConfig {
    /// CO2 mass-flow controller range, L/min.
    pub co2_max_l_min: f64,
    /// CO2 setpoint resolution, L/min.
    pub co2_resolution_l_min: f64,
    /// Commands below this give no flow, L/min.
    pub co2_min_flow_l_min: f64,
    /// Mass-flow controller lag, s.
    pub co2_lag_s: f64,
    /// Pure delay of the gas line from the controller to the diffuser, s.
    pub co2_line_delay_s: f64,
    /// Air flow when the valve is open, L/min (5–500).
    pub air_on_flow_l_min: f64,
    /// Air valve / line lag, s.
    pub air_lag_s: f64,
    /// Air line delay, s.
    pub air_delay_s: f64,
    /// Dilution pump flow, L/min.
    pub dilution_flow_l_min: f64,
    /// Harvest pump flow, L/min.
    pub harvest_flow_l_min: f64,
}

impl Default for ActuatorConfig {
    fn default() -> Self {
        ActuatorConfig {
            co2_max_l_min: 10.0,
            co2_resolution_l_min: 0.1,
            co2_min_flow_l_min: 0.5,
            co2_lag_s: 3.0,
            co2_line_delay_s: 10.0,
            air_on_flow_l_min: 200.0,
            air_lag_s: 5.0,
            air_delay_s: 5.0,
            dilution_flow_l_min: 35.0,
            harvest_flow_l_min: 80.0,
        }
    }
}

impl ActuatorConfig {
    /// Checks every parameter; returns all problems at once.
    pub fn validate(&self) -> Result<(), Vec<ActuatorError>> {
        let checks: [(&'static str, f64, bool, &'static str); 10] = [
            (
                "co2_max_l_min",
                self.co2_max_l_min,
                self.co2_max_l_min > 0.0,
                "must be positive",
            ),
            (
                "co2_resolution_l_min",
                self.co2_resolution_l_min,
                self.co2_resolution_l_min >= 0.0,
                "must be >= 0",
            ),
            (
                "co2_min_flow_l_min",
                self.co2_min_flow_l_min,
                (0.0..self.co2_max_l_min).contains(&self.co2_min_flow_l_min),
                "must be in [0, co2_max_l_min)",
            ),
            (
                "co2_lag_s",
                self.co2_lag_s,
                self.co2_lag_s >= 0.0,
                "must be >= 0",
            ),
            (
                "co2_line_delay_s",
                self.co2_line_delay_s,
                self.co2_line_delay_s >= 0.0,
                "must be >= 0",
            ),
            (
                "air_on_flow_l_min",
                self.air_on_flow_l_min,
                (5.0..=500.0).contains(&self.air_on_flow_l_min),
                "must be in [5, 500]",
            ),
            (
                "air_lag_s",
                self.air_lag_s,
                self.air_lag_s >= 0.0,
                "must be >= 0",
            ),
            (
                "air_delay_s",
                self.air_delay_s,
                self.air_delay_s >= 0.0,
                "must be >= 0",
            ),
            (
                "dilution_flow_l_min",
                self.dilution_flow_l_min,
                self.dilution_flow_l_min >= 0.0,
                "must be >= 0",
            ),
            (
                "harvest_flow_l_min",
                self.harvest_flow_l_min,
                self.harvest_flow_l_min >= 0.0,
                "must be >= 0",
            ),
        ];
        let errors: Vec<ActuatorError> = checks
            .into_iter()
            .filter(|(_, value, ok, _)| !value.is_finite() || !ok)
            .map(|(field, value, _, reason)| ActuatorError::Invalid {
                field,
                value,
                reason,
            })
            .collect();
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors)
        }
    }
}

/// A first-order lag with exact discretisation for a fixed step.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Lag {
    alpha: f64,
    state: f64,
}

impl Lag {
    fn new(tau_s: f64, dt_s: f64) -> Lag {
        let alpha = if tau_s > 0.0 {
            1.0 - (-dt_s / tau_s).exp()
        } else {
            1.0
        };
        Lag { alpha, state: 0.0 }
    }

    fn step(&mut self, input: f64) -> f64 {
        self.state += self.alpha * (input - self.state);
        self.state
    }
}

/// A pure delay of a whole number of steps.
#[derive(Clone, Debug, PartialEq)]
struct Delay {
    buffer: VecDeque<f64>,
}

impl Delay {
    fn new(delay_s: f64, dt_s: f64) -> Delay {
        // Validated non-negative and finite; a step count beyond usize is impossible for seconds.
        let steps = (delay_s / dt_s).round() as usize;
        Delay {
            buffer: std::iter::repeat_n(0.0, steps).collect(),
        }
    }

    fn step(&mut self, input: f64) -> f64 {
        self.buffer.push_back(input);
        self.buffer.pop_front().unwrap_or(input)
    }
}

/// The flows of the CO2 line after one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Co2Flows {
    /// The setpoint the mass-flow controller applies (after range, minimum and resolution).
    pub applied_setpoint_l_min: f64,
    /// Flow through the mass-flow controller (what the flow meter sees), L/min.
    pub metered_l_min: f64,
    /// Flow reaching the sump diffuser (after the line delay), L/min.
    pub delivered_l_min: f64,
}

/// CO2 mass-flow controller (resolution, minimum flow, lag) and gas line (pure delay).
#[derive(Clone, Debug, PartialEq)]
pub struct Co2Valve {
    max_l_min: f64,
    resolution_l_min: f64,
    min_flow_l_min: f64,
    lag: Lag,
    line: Delay,
    last: Co2Flows,
    stuck_l_min: Option<f64>,
}

impl Co2Valve {
    /// A closed valve with the parameters of `config`, stepped every `dt_s`.
    pub fn new(config: &ActuatorConfig, dt_s: f64) -> Co2Valve {
        Co2Valve {
            max_l_min: config.co2_max_l_min,
            resolution_l_min: config.co2_resolution_l_min,
            min_flow_l_min: config.co2_min_flow_l_min,
            lag: Lag::new(config.co2_lag_s, dt_s),
            line: Delay::new(config.co2_line_delay_s, dt_s),
            last: Co2Flows::default(),
            stuck_l_min: None,
        }
    }

    /// The setpoint the controller actually applies for a command (NaN → 0).
    pub fn applied_setpoint(&self, command_l_min: f64) -> f64 {
        if !command_l_min.is_finite() {
            return 0.0;
        }
        let clamped = command_l_min.clamp(0.0, self.max_l_min);
        if clamped < self.min_flow_l_min {
            return 0.0;
        }
        crate::sensors::quantise(clamped, self.resolution_l_min).min(self.max_l_min)
    }

    /// One step with `command_l_min` as setpoint.
    pub fn step(&mut self, command_l_min: f64) -> Co2Flows {
        let applied = self.applied_setpoint(command_l_min);
        let metered = match self.stuck_l_min {
            // Stuck: the flow holds whatever the setpoint; the lag resumes from it when freed.
            Some(flow_l_min) => {
                self.lag.state = flow_l_min;
                flow_l_min
            }
            None => self.lag.step(applied),
        };
        let delivered = self.line.step(metered);
        self.last = Co2Flows {
            applied_setpoint_l_min: applied,
            metered_l_min: metered,
            delivered_l_min: delivered,
        };
        self.last
    }

    /// The flows of the last step.
    pub fn last(&self) -> Co2Flows {
        self.last
    }

    /// Fault hook: the mass-flow controller sticks at `flow_l_min` (its metered flow stays there
    /// whatever the setpoint) until `None` frees it.
    pub fn set_stuck_l_min(&mut self, flow_l_min: Option<f64>) {
        self.stuck_l_min = flow_l_min;
    }

    /// The flow the controller is stuck at, if it is.
    pub fn stuck_l_min(&self) -> Option<f64> {
        self.stuck_l_min
    }
}

/// The flows of an on/off gas valve after one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AirFlows {
    /// Flow at the meter (after valve lag), L/min.
    pub metered_l_min: f64,
    /// Flow reaching the diffuser (after the line delay), L/min.
    pub delivered_l_min: f64,
}

/// Air on/off valve: open gives `air_on_flow_l_min`, with a lag and a line delay.
#[derive(Clone, Debug, PartialEq)]
pub struct AirValve {
    on_flow_l_min: f64,
    lag: Lag,
    line: Delay,
    last: AirFlows,
}

impl AirValve {
    /// A closed valve with the parameters of `config`, stepped every `dt_s`.
    pub fn new(config: &ActuatorConfig, dt_s: f64) -> AirValve {
        AirValve {
            on_flow_l_min: config.air_on_flow_l_min,
            lag: Lag::new(config.air_lag_s, dt_s),
            line: Delay::new(config.air_delay_s, dt_s),
            last: AirFlows::default(),
        }
    }

    /// One step with the valve commanded open (`true`) or closed.
    pub fn step(&mut self, open: bool) -> AirFlows {
        let target = if open { self.on_flow_l_min } else { 0.0 };
        let metered = self.lag.step(target);
        let delivered = self.line.step(metered);
        self.last = AirFlows {
            metered_l_min: metered,
            delivered_l_min: delivered,
        };
        self.last
    }

    /// Opens the valve at a fixed flow for one step, bypassing the on/off command (replay of
    /// measured flows).
    pub fn step_flow(&mut self, flow_l_min: f64) -> AirFlows {
        let target = if flow_l_min.is_finite() {
            flow_l_min.max(0.0)
        } else {
            0.0
        };
        let metered = self.lag.step(target);
        let delivered = self.line.step(metered);
        self.last = AirFlows {
            metered_l_min: metered,
            delivered_l_min: delivered,
        };
        self.last
    }

    /// The flows of the last step.
    pub fn last(&self) -> AirFlows {
        self.last
    }
}

/// An on/off pump with a fixed flow and no dynamics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pump {
    flow_l_min: f64,
    on: bool,
}

impl Pump {
    /// A stopped pump of `flow_l_min`.
    pub fn new(flow_l_min: f64) -> Pump {
        Pump {
            flow_l_min,
            on: false,
        }
    }

    /// One step; returns the flow, L/min.
    pub fn step(&mut self, on: bool) -> f64 {
        self.on = on;
        self.flow()
    }

    /// Current flow, L/min.
    pub fn flow(&self) -> f64 {
        if self.on {
            self.flow_l_min
        } else {
            0.0
        }
    }

    /// Whether the pump runs.
    pub fn is_on(&self) -> bool {
        self.on
    }
}

/// An on/off output with minimum on and off times (air valve, pumps).
///
/// Rule: a request to change state is honoured only once the output has been in its current
/// state for at least the minimum time of that state; a forced request (interlock) changes at
/// once. Time starts counting at construction as if the output had been off for ever.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MinTimeSwitch {
    min_on_s: f64,
    min_off_s: f64,
    on: bool,
    time_in_state_s: f64,
}

impl MinTimeSwitch {
    /// An off switch with the given minimum times, s.
    pub fn new(min_on_s: f64, min_off_s: f64) -> MinTimeSwitch {
        MinTimeSwitch {
            min_on_s,
            min_off_s,
            on: false,
            time_in_state_s: f64::INFINITY,
        }
    }

    /// Advances `dt_s` with `request` as the wanted state; `force` bypasses the minimum times.
    /// Returns the output state.
    pub fn update(&mut self, request: bool, force: bool, dt_s: f64) -> bool {
        self.time_in_state_s += dt_s;
        if request != self.on {
            let min = if self.on {
                self.min_on_s
            } else {
                self.min_off_s
            };
            if force || self.time_in_state_s >= min {
                self.on = request;
                self.time_in_state_s = 0.0;
            }
        }
        self.on
    }

    /// The output state.
    pub fn is_on(&self) -> bool {
        self.on
    }

    /// Seconds in the current state.
    pub fn time_in_state_s(&self) -> f64 {
        self.time_in_state_s
    }
}

#[cfg(test)]
#[path = "actuators_tests.rs"]
mod tests;

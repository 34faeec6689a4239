//! The CO2 actuator check: the measured CO2 flow must follow the setpoint written before it,
//! as the mass-flow controller delivers it. A controller that sticks, fails or runs out of gas
//! shows as a lasting mismatch; the daemon raises it once in the audit log and says when it
//! clears.
//!
//! The check knows the valve (`[actuator]` of the config, the sim-plant mass-flow controller's
//! values as defaults): a setpoint below the cut-off gives no flow, one above the range gives
//! the range, a flow just above the cut-off may read 0 on a meter with the same cut-off, and a
//! step takes the response time to show. A measurement is a mismatch only when it fits none
//! of the setpoints written within the response time. Pure: the loop feeds it each tick's pair
//! and logs what it returns.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// `[actuator]`: the CO2 mass-flow controller as the check knows it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActuatorConfig {
    /// Setpoints below this give no flow, and the meter reads 0 below it, L/min.
    pub co2_cutoff_l_min: f64,
    /// Full scale: setpoints above it give this flow, L/min.
    pub co2_range_l_min: f64,
    /// Time the measured flow takes to follow a step of the setpoint, s.
    pub co2_response_s: f64,
    /// Smallest flow difference taken as a mismatch, L/min.
    pub tolerance_l_min: f64,
    /// Relative part of the tolerance (of the expected flow).
    pub relative_tolerance: f64,
    /// Consecutive mismatched ticks before the alarm.
    pub mismatch_ticks: u32,
}

impl Default for ActuatorConfig {
    fn default() -> Self {
        ActuatorConfig {
            co2_cutoff_l_min: 0.5,
            co2_range_l_min: 10.0,
            // sim-plant's controller: a 3 s lag, 96 % of a step within 10 s.
            co2_response_s: 10.0,
            tolerance_l_min: 0.5,
            relative_tolerance: 0.1,
            mismatch_ticks: 6,
        }
    }
}

impl ActuatorConfig {
    /// Every range problem, each with its key path.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        let c = self.co2_cutoff_l_min;
        let r = self.co2_range_l_min;
        if !(r.is_finite() && r > 0.0) {
            p.push(format!(
                "actuator.co2_range_l_min: value {r:?} must be positive"
            ));
        }
        if !(c.is_finite() && c >= 0.0 && (!r.is_finite() || c < r)) {
            p.push(format!(
                "actuator.co2_cutoff_l_min: value {c:?} must be in [0, actuator.co2_range_l_min = {r:?})"
            ));
        }
        for (key, v, max) in [
            ("co2_response_s", self.co2_response_s, 600.0),
            ("tolerance_l_min", self.tolerance_l_min, 10.0),
            ("relative_tolerance", self.relative_tolerance, 1.0),
        ] {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                p.push(format!(
                    "actuator.{key}: value {v:?} must be in [0, {max:?}]"
                ));
            }
        }
        if !(1..=360).contains(&self.mismatch_ticks) {
            p.push(format!(
                "actuator.mismatch_ticks: value {:?} must be in [1, 360]",
                self.mismatch_ticks
            ));
        }
        p
    }

    /// The measured flows that fit `setpoint_l_min`: the delivered flow ± the tolerance, down
    /// to 0 where that band reaches below the cut-off.
    fn band(&self, setpoint_l_min: f64) -> (f64, f64) {
        let delivered = if setpoint_l_min < self.co2_cutoff_l_min {
            0.0
        } else {
            setpoint_l_min.min(self.co2_range_l_min)
        };
        let tolerance = self
            .tolerance_l_min
            .max(self.relative_tolerance * delivered.abs());
        let low = delivered - tolerance;
        let low = if low < self.co2_cutoff_l_min {
            0.0
        } else {
            low
        };
        (low, delivered + tolerance)
    }
}

/// What changed this tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ActuatorEvent {
    /// The flow has not followed for `mismatch_ticks` ticks.
    Mismatch {
        /// The setpoint written, L/min.
        setpoint_l_min: f64,
        /// The flow measured, L/min.
        measured_l_min: f64,
        /// Consecutive mismatched ticks.
        ticks: u32,
    },
    /// The flow follows again after an alarm.
    Recovered {
        /// Mismatched ticks before it did.
        after_ticks: u32,
    },
}

/// The check's state.
#[derive(Clone, Debug)]
pub struct ActuatorWatch {
    config: ActuatorConfig,
    /// Setpoints written within the response time, newest last.
    recent: VecDeque<f64>,
    recent_len: usize,
    mismatched_ticks: u32,
    alarmed: bool,
}

impl ActuatorWatch {
    /// A check of the valve `config` fed once per tick of `tick_period_s`.
    pub fn new(config: ActuatorConfig, tick_period_s: f64) -> ActuatorWatch {
        // The setpoint of the previous tick always counts; those of earlier ticks as long as
        // the response time reaches back to them.
        let reach = (config.co2_response_s / tick_period_s.max(1e-3)).ceil();
        let recent_len = if reach.is_finite() {
            (reach as usize).clamp(1, 64)
        } else {
            1
        };
        ActuatorWatch {
            config,
            recent: VecDeque::with_capacity(recent_len),
            recent_len,
            mismatched_ticks: 0,
            alarmed: false,
        }
    }

    /// Whether the alarm is raised.
    pub fn alarmed(&self) -> bool {
        self.alarmed
    }

    /// One tick: `commanded` is the setpoint this daemon wrote at the previous tick (absent
    /// when it did not hold the valve), `measured` the flow read now (absent when invalid).
    /// Without both, nothing is concluded and the count starts again.
    pub fn observe(
        &mut self,
        commanded: Option<f64>,
        measured: Option<f64>,
    ) -> Option<ActuatorEvent> {
        let (Some(setpoint), Some(flow)) = (commanded, measured) else {
            self.mismatched_ticks = 0;
            self.recent.clear();
            return None;
        };
        if self.recent.len() == self.recent_len {
            self.recent.pop_front();
        }
        self.recent.push_back(setpoint);
        // Within the response time the flow may be anywhere between the old and the new
        // setpoints' bands.
        let (low, high) = self
            .recent
            .iter()
            .map(|&s| self.config.band(s))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), (bl, bh)| {
                (l.min(bl), h.max(bh))
            });
        let follows = (low..=high).contains(&flow);
        if follows {
            let after_ticks = std::mem::take(&mut self.mismatched_ticks);
            return std::mem::take(&mut self.alarmed)
                .then_some(ActuatorEvent::Recovered { after_ticks });
        }
        self.mismatched_ticks = self.mismatched_ticks.saturating_add(1);
        (!self.alarmed && self.mismatched_ticks >= self.config.mismatch_ticks).then(|| {
            self.alarmed = true;
            ActuatorEvent::Mismatch {
                setpoint_l_min: setpoint,
                measured_l_min: flow,
                ticks: self.mismatched_ticks,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(pairs: &[(Option<f64>, Option<f64>)]) -> Vec<(usize, ActuatorEvent)> {
        let mut watch = ActuatorWatch::new(ActuatorConfig::default(), 10.0);
        pairs
            .iter()
            .enumerate()
            .filter_map(|(i, &(c, m))| watch.observe(c, m).map(|e| (i, e)))
            .collect()
    }

    #[test]
    fn a_lasting_mismatch_alarms_once_and_clears_when_the_flow_follows() {
        let mut pairs = vec![(Some(4.0), Some(4.1)); 3];
        pairs.extend(vec![(Some(1.0), Some(4.0)); 10]);
        pairs.push((Some(1.0), Some(1.2)));
        let events = run(&pairs);
        assert_eq!(
            events,
            vec![
                (
                    8,
                    ActuatorEvent::Mismatch {
                        setpoint_l_min: 1.0,
                        measured_l_min: 4.0,
                        ticks: 6
                    }
                ),
                (13, ActuatorEvent::Recovered { after_ticks: 10 }),
            ]
        );
    }

    #[test]
    fn short_transients_missing_pairs_and_the_tolerance_raise_nothing() {
        let mut pairs = vec![(Some(10.0), Some(2.0)); 5];
        pairs.push((Some(10.0), Some(9.5)));
        // 10 % of 8 L/min is 0.8: within tolerance.
        pairs.extend(vec![(Some(8.0), Some(7.3)); 10]);
        // A gap (PLC in control, invalid flow) restarts the count.
        pairs.extend(vec![(Some(2.0), Some(5.0)); 5]);
        pairs.push((None, Some(5.0)));
        pairs.extend(vec![(Some(2.0), Some(5.0)); 5]);
        pairs.push((Some(2.0), None));
        assert_eq!(run(&pairs), vec![]);
    }

    #[test]
    fn the_cutoff_and_the_range_of_the_valve_are_no_mismatch() {
        // Just above the cut-off the flow settles below it and the meter reads 0; below the
        // cut-off there is no flow; above the range the range flows.
        let mut pairs = vec![(Some(0.55), Some(0.0)); 20];
        pairs.extend(vec![(Some(0.3), Some(0.0)); 20]);
        pairs.extend(vec![(Some(12.0), Some(10.0)); 20]);
        pairs.extend(vec![(Some(0.55), Some(0.5)); 20]);
        assert_eq!(run(&pairs), vec![]);
        // A real setpoint with no flow is still raised after six ticks.
        let mut pairs = vec![(Some(0.55), Some(0.0)); 3];
        pairs.extend(vec![(Some(2.0), Some(0.0)); 8]);
        let events = run(&pairs);
        assert_eq!(events.len(), 1, "{events:?}");
        assert_eq!(events[0].0, 8);
    }

    #[test]
    fn a_slow_valve_is_given_its_response_time() {
        let slow = ActuatorConfig {
            co2_response_s: 30.0,
            ..ActuatorConfig::default()
        };
        // A step 8 → 2 L/min whose flow takes three ticks to come down: nothing counted.
        let mut watch = ActuatorWatch::new(slow, 10.0);
        for (c, m) in [(8.0, 8.0), (2.0, 6.0), (2.0, 4.0), (2.0, 2.1)] {
            assert_eq!(watch.observe(Some(c), Some(m)), None);
            assert_eq!(watch.mismatched_ticks, 0, "setpoint {c}, flow {m}");
        }
        // Stuck at 8 L/min after the step: the response time passes, then six ticks.
        let stuck_alarm_tick = |config| {
            let mut watch = ActuatorWatch::new(config, 10.0);
            (0..12)
                .filter_map(|k| {
                    let c = if k == 0 { 8.0 } else { 2.0 };
                    watch.observe(Some(c), Some(8.0)).map(|_| k)
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(stuck_alarm_tick(ActuatorConfig::default()), vec![6]);
        assert_eq!(stuck_alarm_tick(slow), vec![8]);
    }

    #[test]
    fn impossible_valve_settings_are_named() {
        assert!(ActuatorConfig::default().problems().is_empty());
        let bad = ActuatorConfig {
            co2_cutoff_l_min: 12.0,
            co2_response_s: f64::NAN,
            mismatch_ticks: 0,
            ..ActuatorConfig::default()
        };
        let p = bad.problems();
        assert_eq!(p.len(), 3, "{p:?}");
        assert!(
            p[0].starts_with("actuator.co2_cutoff_l_min: value 12"),
            "{p:?}"
        );
        assert!(
            p[1].starts_with("actuator.co2_response_s: value NaN"),
            "{p:?}"
        );
        assert!(
            p[2].starts_with("actuator.mismatch_ticks: value 0"),
            "{p:?}"
        );
    }
}

//! The CO2 actuator check: the measured CO2 flow must follow the setpoint written one tick
//! before. A mass-flow controller that sticks, fails or runs out of gas shows as a lasting
//! mismatch; the daemon raises it once in the audit log and says when it clears.
//!
//! Pure: the loop feeds it each tick's pair and logs what it returns.

/// Consecutive mismatched ticks before the alarm (one minute at Ts = 10 s: longer than the
/// mass-flow controller's response to any step).
pub const MISMATCH_TICKS: u32 = 6;
/// Smallest flow difference taken as a mismatch, L/min.
pub const MIN_TOLERANCE_L_MIN: f64 = 0.5;
/// Relative part of the tolerance (of the setpoint).
pub const RELATIVE_TOLERANCE: f64 = 0.1;

/// What changed this tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ActuatorEvent {
    /// The flow has not followed for [`MISMATCH_TICKS`] ticks.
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
#[derive(Clone, Debug, Default)]
pub struct ActuatorWatch {
    mismatched_ticks: u32,
    alarmed: bool,
}

impl ActuatorWatch {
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
            return None;
        };
        let tolerance = MIN_TOLERANCE_L_MIN.max(RELATIVE_TOLERANCE * setpoint.abs());
        if (flow - setpoint).abs() <= tolerance {
            let after_ticks = std::mem::take(&mut self.mismatched_ticks);
            return std::mem::take(&mut self.alarmed)
                .then_some(ActuatorEvent::Recovered { after_ticks });
        }
        self.mismatched_ticks = self.mismatched_ticks.saturating_add(1);
        (!self.alarmed && self.mismatched_ticks >= MISMATCH_TICKS).then(|| {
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
        let mut watch = ActuatorWatch::default();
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
}

//! Who has the CO2 valve (pure): the daemon means to control at every tick it writes; the PLC
//! has the valve when its local-control flag stays set while the daemon writes, or when every
//! Write is refused (the PLC's heartbeat watchdog then hands the valve to its local PI). Either
//! lasting [`PLC_TICKS`] ticks raises `plc_in_control` once, with the cause and since when; it
//! clears when the daemon has the valve again. A short local-control flag at the daemon's start
//! (the PLC handing back) raises nothing.

/// Consecutive ticks before the PLC is taken to hold the valve (three sampling periods: longer
/// than a PLC's hand-back after the heartbeat moves again).
pub const PLC_TICKS: u32 = 3;

/// What one tick's Write did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WriteOutcome {
    /// The server took the setpoint and the heartbeat.
    Accepted,
    /// The server refused or failed the Write (the error).
    Failed(String),
}

/// What changed this tick.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ValveEvent {
    /// The PLC has held the valve for [`PLC_TICKS`] ticks while the daemon meant to control.
    PlcInControl {
        /// Why the daemon thinks so.
        cause: String,
        /// Plant time of the first of those ticks.
        since: String,
    },
    /// The daemon has the valve again.
    DaemonInControl {
        /// Plant time since which the PLC held it.
        since: String,
        /// Ticks the PLC held it.
        ticks: u32,
        /// Writes refused meanwhile.
        refused_writes: u64,
    },
}

/// The watch's state.
#[derive(Clone, Debug, Default)]
pub struct ValveWatch {
    /// Plant time of the first tick of the present run of PLC ticks, and its cause.
    run: Option<(String, String)>,
    ticks: u32,
    raised: bool,
    refused_writes: u64,
}

impl ValveWatch {
    /// Whether `plc_in_control` is raised, with its cause and since when.
    pub fn raised(&self) -> Option<(&str, &str)> {
        self.run
            .as_ref()
            .filter(|_| self.raised)
            .map(|(since, cause)| (since.as_str(), cause.as_str()))
    }

    /// One tick in which the daemon read the plant and wrote (or tried to): `plc_flag` is the
    /// PLC's local-control flag (absent: not configured or not good).
    pub fn observe(
        &mut self,
        plant_time: &str,
        plc_flag: Option<bool>,
        write: &WriteOutcome,
    ) -> Option<ValveEvent> {
        let cause = match (write, plc_flag) {
            (WriteOutcome::Failed(e), _) => Some(format!("every write refused ({e})")),
            (WriteOutcome::Accepted, Some(true)) => {
                Some("the PLC's local-control flag is set while the daemon writes".to_string())
            }
            (WriteOutcome::Accepted, _) => None,
        };
        if matches!(write, WriteOutcome::Failed(_)) {
            self.refused_writes += 1;
        }
        match cause {
            Some(cause) => {
                let run = self
                    .run
                    .get_or_insert_with(|| (plant_time.to_string(), cause.clone()));
                if !self.raised {
                    // The latest cause is the one reported.
                    run.1 = cause;
                }
                self.ticks = self.ticks.saturating_add(1);
                if !self.raised && self.ticks >= PLC_TICKS {
                    self.raised = true;
                    return self
                        .run
                        .as_ref()
                        .map(|(since, cause)| ValveEvent::PlcInControl {
                            cause: cause.clone(),
                            since: since.clone(),
                        });
                }
                None
            }
            None => {
                let was = std::mem::take(&mut self.raised);
                let run = self.run.take();
                let ticks = std::mem::take(&mut self.ticks);
                let refused_writes = std::mem::take(&mut self.refused_writes);
                match (was, run) {
                    (true, Some((since, _))) => Some(ValveEvent::DaemonInControl {
                        since,
                        ticks,
                        refused_writes,
                    }),
                    _ => None,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(ticks: &[(Option<bool>, bool)]) -> Vec<(usize, ValveEvent)> {
        let mut watch = ValveWatch::default();
        ticks
            .iter()
            .enumerate()
            .filter_map(|(k, &(flag, accepted))| {
                let write = if accepted {
                    WriteOutcome::Accepted
                } else {
                    WriteOutcome::Failed("BadTypeMismatch".into())
                };
                watch
                    .observe(&format!("t{k}"), flag, &write)
                    .map(|e| (k, e))
            })
            .collect()
    }

    #[test]
    fn refused_writes_raise_once_and_clear_when_a_write_goes_through() {
        let mut ticks = vec![(Some(false), true); 2];
        ticks.extend(vec![(None, false); 10]);
        ticks.push((Some(false), true));
        let events = run(&ticks);
        assert_eq!(
            events,
            vec![
                (
                    4,
                    ValveEvent::PlcInControl {
                        cause: "every write refused (BadTypeMismatch)".into(),
                        since: "t2".into()
                    }
                ),
                (
                    12,
                    ValveEvent::DaemonInControl {
                        since: "t2".into(),
                        ticks: 10,
                        refused_writes: 10
                    }
                ),
            ]
        );
    }

    #[test]
    fn a_lasting_local_control_flag_raises_a_short_hand_back_does_not() {
        // At the start the PLC hands back within two ticks: nothing.
        let mut ticks = vec![(Some(true), true); 2];
        ticks.extend(vec![(Some(false), true); 5]);
        assert_eq!(run(&ticks), vec![]);
        // The PLC keeps its local PI while the daemon writes.
        let mut ticks = vec![(Some(false), true); 2];
        ticks.extend(vec![(Some(true), true); 5]);
        let events = run(&ticks);
        assert_eq!(events.len(), 1, "{events:?}");
        assert!(matches!(
            &events[0],
            (4, ValveEvent::PlcInControl { cause, since }) if cause.contains("local-control flag") && since == "t2"
        ));
    }
}

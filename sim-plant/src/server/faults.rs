//! Faults of the served plant: the kinds, the `[[faults]]` schedule of the serve config and its
//! validation (every problem at once, each with its key path).
//!
//! Two families, with different clocks:
//! - connection faults ([`ConnectionFault`]) act on the server's TCP front; their durations are
//!   wall-clock seconds (in lockstep the plant stands still while no request gets through):
//!   `drop`, `hang`, `restart`;
//! - plant faults ([`PlantFault`]) act on what is served or on the plant's instruments and
//!   actuators; their durations are plant seconds: `freeze`, `bad_quality`, `nan`,
//!   `out_of_range` (on the served tag: the PLC still sees the instrument), `recalibration` (an
//!   offset step of the instrument itself: the PLC sees it too), `stuck_actuator` (the CO2
//!   mass-flow controller holds its flow whatever the setpoint), `clock_jump` (the PLC's clock,
//!   served as the clock tag and as every source timestamp, is set `value` seconds forward or
//!   back; at the end of `duration_s` it is set back by the same amount), `refuse_writes`
//!   (every client Write answered `BadUserAccessDenied`, as a PLC in local does: in lockstep the
//!   plant then stands still, so use scaled or real time).
//!
//! A fault's `at_s` counts plant seconds from the scenario start (the end of the warm-up); a
//! plant fault takes effect at the first whole plant second at or after it.

use std::time::Duration;

use serde::Deserialize;

use crate::sensors::SensorConfig;

use super::plant::TagFault;
use super::tags::Tag;

/// Longest fault duration accepted in a schedule, s.
const MAX_DURATION_S: f64 = 30.0 * 86_400.0;

/// The kind of a scheduled fault (`kind` in `[[faults]]`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Close every client connection.
    Drop,
    /// Accept connections, answer nothing for `duration_s` wall seconds.
    Hang,
    /// Stop serving, stay down `duration_s` wall seconds (default 0), serve again.
    Restart,
    /// Serve the tag's value and timestamp of the fault's start.
    Freeze,
    /// Serve the tag with bad quality.
    BadQuality,
    /// Serve NaN with good quality.
    Nan,
    /// Serve `value` (outside the instrument's range) with good quality.
    OutOfRange,
    /// The instrument reads `value` more (an offset step).
    Recalibration,
    /// The CO2 mass-flow controller sticks at its flow (or at `value`, L/min).
    StuckActuator,
    /// The PLC's clock is set `value` seconds forward (positive) or back (negative).
    ClockJump,
    /// Every Write is refused (`BadUserAccessDenied`), as a PLC answers while its operator
    /// panel holds the valve in local: its heartbeat watchdog then hands the valve to its PI.
    RefuseWrites,
}

impl FaultKind {
    fn name(self) -> &'static str {
        match self {
            FaultKind::Drop => "drop",
            FaultKind::Hang => "hang",
            FaultKind::Restart => "restart",
            FaultKind::Freeze => "freeze",
            FaultKind::BadQuality => "bad_quality",
            FaultKind::Nan => "nan",
            FaultKind::OutOfRange => "out_of_range",
            FaultKind::Recalibration => "recalibration",
            FaultKind::StuckActuator => "stuck_actuator",
            FaultKind::ClockJump => "clock_jump",
            FaultKind::RefuseWrites => "refuse_writes",
        }
    }
}

/// `[[faults]]`, as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSection {
    /// Plant seconds after the scenario start.
    pub at_s: f64,
    /// What happens.
    pub kind: FaultKind,
    /// How long: wall seconds for `hang` and `restart`, plant seconds for the others (absent:
    /// to the end of the run).
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// The measurement tag (`[tags]` key) of the tag and instrument faults.
    #[serde(default)]
    pub tag: Option<String>,
    /// Served value (`out_of_range`), offset (`recalibration`), stuck flow in L/min
    /// (`stuck_actuator`, optional) or the clock's jump in seconds (`clock_jump`).
    #[serde(default)]
    pub value: Option<f64>,
}

/// A fault of the connections (acted on by the server's TCP front).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ConnectionFault {
    /// Close every client connection now; the port stays open.
    DropConnections,
    /// Accept connections but relay no byte either way for `duration`.
    Hang {
        /// How long.
        duration: Duration,
    },
    /// Stop the OPC UA server (connections and port closed, sessions lost), stay down for
    /// `down`, then serve the same plant again on the same port.
    Restart {
        /// Downtime.
        down: Duration,
    },
}

/// A fault of the plant side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlantFault {
    /// A fault on what the server serves for a tag (the instrument is untouched).
    Tag {
        /// The tag.
        tag: Tag,
        /// The fault.
        fault: TagFault,
    },
    /// The instrument behind a measurement tag reads `offset` (signal units) more.
    Recalibration {
        /// The measurement tag.
        tag: Tag,
        /// The offset step.
        offset: f64,
    },
    /// The CO2 mass-flow controller sticks at `flow_l_min` (`None`: the flow it has when the
    /// fault starts).
    StuckCo2Valve {
        /// The stuck flow, L/min.
        flow_l_min: Option<f64>,
    },
    /// The PLC's clock (the clock tag and every served source timestamp) jumps `offset_s`.
    ClockJump {
        /// The jump, whole seconds (negative: back).
        offset_s: i64,
    },
    /// Every client Write is refused.
    RefuseWrites,
}

/// A fault of either family.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// On the connections.
    Connection(ConnectionFault),
    /// On the plant, for `duration_s` plant seconds (`None`: to the end of the run).
    Plant {
        /// The fault.
        fault: PlantFault,
        /// Its duration, whole plant seconds.
        duration_s: Option<u64>,
    },
}

/// One entry of the schedule (validated).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScheduledFault {
    /// Plant seconds after the scenario start (whole seconds, rounded up).
    pub at_s: u64,
    /// What happens.
    pub fault: Fault,
}

fn measurement_keys() -> String {
    Tag::MEASUREMENTS
        .iter()
        .map(|t| t.key())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Validates the `[[faults]]` tables against the instruments of `sensors`; problems name
/// `faults[i].<key>`.
pub fn validate_schedule(
    sections: &[FaultSection],
    sensors: &SensorConfig,
) -> Result<Vec<ScheduledFault>, Vec<String>> {
    let mut problems = Vec::new();
    let mut schedule = Vec::new();
    for (i, f) in sections.iter().enumerate() {
        let before = problems.len();
        let key = |k: &str| format!("faults[{i}].{k}");
        let kind = f.kind.name();
        if !(f.at_s.is_finite() && f.at_s >= 0.0) {
            problems.push(format!("{}: value {} must be >= 0", key("at_s"), f.at_s));
        }
        let uses_tag = matches!(
            f.kind,
            FaultKind::Freeze
                | FaultKind::BadQuality
                | FaultKind::Nan
                | FaultKind::OutOfRange
                | FaultKind::Recalibration
        );
        let value_use = match f.kind {
            FaultKind::OutOfRange | FaultKind::Recalibration | FaultKind::ClockJump => {
                Use::Required
            }
            FaultKind::StuckActuator => Use::Optional,
            _ => Use::Unused,
        };
        let duration_use = match f.kind {
            FaultKind::Drop => Use::Unused,
            FaultKind::Hang => Use::Required,
            _ => Use::Optional,
        };
        let tag = match (&f.tag, uses_tag) {
            (None, true) => {
                problems.push(format!("{}: required by kind \"{kind}\"", key("tag")));
                None
            }
            (Some(_), false) => {
                problems.push(format!("{}: not used by kind \"{kind}\"", key("tag")));
                None
            }
            (None, false) => None,
            (Some(name), true) => match Tag::from_key(name).filter(|t| t.channel().is_some()) {
                Some(t) => Some(t),
                None => {
                    problems.push(format!(
                        "{}: value {name:?} is not a measurement tag ({})",
                        key("tag"),
                        measurement_keys()
                    ));
                    None
                }
            },
        };
        check_use(&mut problems, &key("value"), kind, f.value, value_use);
        check_use(
            &mut problems,
            &key("duration_s"),
            kind,
            f.duration_s,
            duration_use,
        );
        if let Some(v) = f.value.filter(|v| !v.is_finite()) {
            problems.push(format!("{}: value {v} must be finite", key("value")));
        }
        if let Some(d) = f.duration_s {
            let positive = f.kind != FaultKind::Restart;
            let low_ok = if positive { d > 0.0 } else { d >= 0.0 };
            if !(d.is_finite() && low_ok && d <= MAX_DURATION_S) {
                let low = if positive { "(0" } else { "[0" };
                problems.push(format!(
                    "{}: value {d} must be in {low}, {MAX_DURATION_S}]",
                    key("duration_s")
                ));
            }
        }
        let value = f.value.unwrap_or(0.0);
        match (f.kind, tag) {
            (FaultKind::OutOfRange, Some(t)) if f.value.is_some() => {
                if let Some(channel) = t.channel() {
                    let spec = sensors.spec(channel);
                    if (spec.range_min..=spec.range_max).contains(&value) {
                        problems.push(format!(
                            "{}: value {value} is inside the range [{}, {}] of {}",
                            key("value"),
                            spec.range_min,
                            spec.range_max,
                            t.key()
                        ));
                    }
                }
            }
            (FaultKind::Recalibration, _) if f.value == Some(0.0) => {
                problems.push(format!("{}: value 0 is no offset", key("value")));
            }
            (FaultKind::ClockJump, _)
                if f.value.is_some_and(|v| v.is_finite())
                    && !(1.0..=MAX_DURATION_S).contains(&value.abs().round()) =>
            {
                problems.push(format!(
                    "{}: value {value} must be a jump of 1 s to {MAX_DURATION_S} s, forward or back",
                    key("value")
                ));
            }
            (FaultKind::StuckActuator, _) if value < 0.0 => {
                problems.push(format!(
                    "{}: value {value} must be >= 0 L/min",
                    key("value")
                ));
            }
            _ => {}
        }
        if problems.len() > before {
            continue;
        }
        let wall = |s: Option<f64>| Duration::from_secs_f64(s.unwrap_or(0.0));
        // Validated finite, >= 0 and at most 30 days: the casts are exact or round up.
        let plant_duration = f.duration_s.map(|d| d.ceil() as u64);
        let plant = |fault: PlantFault| Fault::Plant {
            fault,
            duration_s: plant_duration,
        };
        let fault = match (f.kind, tag) {
            (FaultKind::Drop, _) => Fault::Connection(ConnectionFault::DropConnections),
            (FaultKind::Hang, _) => Fault::Connection(ConnectionFault::Hang {
                duration: wall(f.duration_s),
            }),
            (FaultKind::Restart, _) => Fault::Connection(ConnectionFault::Restart {
                down: wall(f.duration_s),
            }),
            (FaultKind::StuckActuator, _) => plant(PlantFault::StuckCo2Valve {
                flow_l_min: f.value,
            }),
            (FaultKind::RefuseWrites, _) => plant(PlantFault::RefuseWrites),
            // Validated finite, 1 s to 30 days in magnitude: the cast is exact.
            (FaultKind::ClockJump, _) => plant(PlantFault::ClockJump {
                offset_s: value.round() as i64,
            }),
            (kind, Some(tag)) => plant(match kind {
                FaultKind::Freeze => PlantFault::Tag {
                    tag,
                    fault: TagFault::Freeze,
                },
                FaultKind::BadQuality => PlantFault::Tag {
                    tag,
                    fault: TagFault::BadQuality,
                },
                FaultKind::Nan => PlantFault::Tag {
                    tag,
                    fault: TagFault::Force(f64::NAN),
                },
                FaultKind::OutOfRange => PlantFault::Tag {
                    tag,
                    fault: TagFault::Force(value),
                },
                _ => PlantFault::Recalibration { tag, offset: value },
            }),
            // A tag fault without a tag was reported above.
            (_, None) => continue,
        };
        schedule.push(ScheduledFault {
            at_s: f.at_s.ceil() as u64,
            fault,
        });
    }
    if problems.is_empty() {
        Ok(schedule)
    } else {
        Err(problems)
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Use {
    Required,
    Optional,
    Unused,
}

fn check_use(problems: &mut Vec<String>, key: &str, kind: &str, value: Option<f64>, usage: Use) {
    match (usage, value) {
        (Use::Required, None) => problems.push(format!("{key}: required by kind \"{kind}\"")),
        (Use::Unused, Some(_)) => problems.push(format!("{key}: not used by kind \"{kind}\"")),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn schedule(text: &str) -> Result<Vec<ScheduledFault>, Vec<String>> {
        #[derive(Deserialize)]
        struct File {
            faults: Vec<FaultSection>,
        }
        let file: File = toml::from_str(text).unwrap_or_else(|e| panic!("{e}"));
        validate_schedule(&file.faults, &SensorConfig::default())
    }

    #[test]
    fn every_kind_validates_into_its_fault() {
        let text = "\
            [[faults]]\nat_s = 0\nkind = \"drop\"\n\
            [[faults]]\nat_s = 10.5\nkind = \"hang\"\nduration_s = 1.5\n\
            [[faults]]\nat_s = 20\nkind = \"restart\"\n\
            [[faults]]\nat_s = 30\nkind = \"freeze\"\ntag = \"ph_s2\"\nduration_s = 60\n\
            [[faults]]\nat_s = 40\nkind = \"bad_quality\"\ntag = \"irradiance_w_m2\"\n\
            [[faults]]\nat_s = 50\nkind = \"nan\"\ntag = \"dissolved_oxygen_s2_percent\"\n\
            [[faults]]\nat_s = 60\nkind = \"out_of_range\"\ntag = \"ph_s2\"\nvalue = 15.0\n\
            [[faults]]\nat_s = 3600\nkind = \"recalibration\"\ntag = \"ph_s2\"\nvalue = 0.3\n\
            [[faults]]\nat_s = 70\nkind = \"stuck_actuator\"\nduration_s = 600\n\
            [[faults]]\nat_s = 80\nkind = \"clock_jump\"\nvalue = -3600.4\nduration_s = 60\n\
            [[faults]]\nat_s = 90\nkind = \"refuse_writes\"\nduration_s = 300\n";
        let got = schedule(text).unwrap_or_else(|p| panic!("{p:?}"));
        let plant = |fault, duration_s| Fault::Plant { fault, duration_s };
        let expected = [
            (0, Fault::Connection(ConnectionFault::DropConnections)),
            (
                11,
                Fault::Connection(ConnectionFault::Hang {
                    duration: Duration::from_millis(1500),
                }),
            ),
            (
                20,
                Fault::Connection(ConnectionFault::Restart {
                    down: Duration::ZERO,
                }),
            ),
            (
                30,
                plant(
                    PlantFault::Tag {
                        tag: Tag::PhS2,
                        fault: TagFault::Freeze,
                    },
                    Some(60),
                ),
            ),
            (
                40,
                plant(
                    PlantFault::Tag {
                        tag: Tag::IrradianceWM2,
                        fault: TagFault::BadQuality,
                    },
                    None,
                ),
            ),
        ];
        for (entry, (at_s, fault)) in got.iter().zip(expected) {
            assert_eq!((entry.at_s, entry.fault), (at_s, fault));
        }
        assert!(matches!(
            got[5].fault,
            Fault::Plant { fault: PlantFault::Tag { tag: Tag::DissolvedOxygenS2Percent, fault: TagFault::Force(v) }, .. } if v.is_nan()
        ));
        assert_eq!(
            got[6].fault,
            plant(
                PlantFault::Tag {
                    tag: Tag::PhS2,
                    fault: TagFault::Force(15.0)
                },
                None
            )
        );
        assert_eq!(
            (got[7].at_s, got[7].fault),
            (
                3600,
                plant(
                    PlantFault::Recalibration {
                        tag: Tag::PhS2,
                        offset: 0.3
                    },
                    None
                )
            )
        );
        assert_eq!(
            got[8].fault,
            plant(PlantFault::StuckCo2Valve { flow_l_min: None }, Some(600))
        );
        assert_eq!(
            got[9].fault,
            plant(PlantFault::ClockJump { offset_s: -3600 }, Some(60))
        );
        assert_eq!(got[10].fault, plant(PlantFault::RefuseWrites, Some(300)));
    }

    #[test]
    fn every_problem_is_reported_with_its_key_path() {
        let cases: &[(&str, &[&str])] = &[
            (
                "at_s = -1\nkind = \"drop\"\nduration_s = 5\n",
                &[
                    "faults[0].at_s: value -1 must be >= 0",
                    "faults[0].duration_s: not used by kind \"drop\"",
                ],
            ),
            (
                "at_s = 0\nkind = \"hang\"\ntag = \"ph_s2\"\n",
                &[
                    "faults[0].tag: not used by kind \"hang\"",
                    "faults[0].duration_s: required by kind \"hang\"",
                ],
            ),
            (
                "at_s = 0\nkind = \"freeze\"\ntag = \"ph\"\nvalue = 1\n",
                &[
                    "faults[0].tag: value \"ph\" is not a measurement tag (ph_s2, ph_s1,",
                    "faults[0].value: not used by kind \"freeze\"",
                ],
            ),
            (
                "at_s = 0\nkind = \"bad_quality\"\ntag = \"heartbeat\"\n",
                &["faults[0].tag: value \"heartbeat\" is not a measurement tag"],
            ),
            (
                "at_s = 0\nkind = \"out_of_range\"\ntag = \"ph_s2\"\nvalue = 9.0\n",
                &["faults[0].value: value 9 is inside the range [0, 14] of ph_s2"],
            ),
            (
                "at_s = 0\nkind = \"out_of_range\"\n",
                &[
                    "faults[0].tag: required by kind \"out_of_range\"",
                    "faults[0].value: required by kind \"out_of_range\"",
                ],
            ),
            (
                "at_s = 0\nkind = \"recalibration\"\ntag = \"ph_s2\"\nvalue = 0\n",
                &["faults[0].value: value 0 is no offset"],
            ),
            (
                "at_s = 0\nkind = \"stuck_actuator\"\nvalue = -2\nduration_s = 0\n",
                &[
                    "faults[0].duration_s: value 0 must be in (0, 2592000]",
                    "faults[0].value: value -2 must be >= 0 L/min",
                ],
            ),
            (
                "at_s = 0\nkind = \"clock_jump\"\nvalue = 0.2\ntag = \"ph_s2\"\n",
                &[
                    "faults[0].tag: not used by kind \"clock_jump\"",
                    "faults[0].value: value 0.2 must be a jump of 1 s to 2592000 s",
                ],
            ),
            (
                "at_s = 0\nkind = \"clock_jump\"\n",
                &["faults[0].value: required by kind \"clock_jump\""],
            ),
            (
                "at_s = 0\nkind = \"restart\"\nduration_s = -1\n",
                &["faults[0].duration_s: value -1 must be in [0, 2592000]"],
            ),
        ];
        for (table, expected) in cases {
            let problems = schedule(&format!("[[faults]]\n{table}")).unwrap_err();
            assert_eq!(problems.len(), expected.len(), "{table}: {problems:?}");
            for (p, e) in problems.iter().zip(expected.iter()) {
                assert!(p.starts_with(e), "{table}: {p:?} lacks {e:?}");
            }
        }
        // All at once, across entries.
        let problems = schedule(
            "[[faults]]\nat_s = -1\nkind = \"drop\"\n[[faults]]\nat_s = 1\nkind = \"hang\"\n",
        )
        .unwrap_err();
        assert_eq!(
            problems,
            vec![
                "faults[0].at_s: value -1 must be >= 0".to_string(),
                "faults[1].duration_s: required by kind \"hang\"".to_string()
            ]
        );
    }
}

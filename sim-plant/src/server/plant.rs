//! The plant behind the server, free of OPC UA types: the [`Simulation`], its clock mode, the
//! last heartbeat, the controller's status strings, the tag faults, and the fault schedule. The
//! OPC UA layer reads tags and writes the setpoint, the heartbeat and the status through it,
//! under one mutex.
//!
//! Schedule: plant faults start (and end, after their duration) between two 1 s steps, at the
//! first plant second at or after their time; connection faults that fall due are queued for
//! the server ([`PlantCore::take_due_connection_faults`]) and signalled on
//! [`PlantCore::connection_fault_signal`]. With no schedule the plant steps exactly as before.
//!
//! Lockstep (the rule the HIL tests rely on): a write of the setpoint stores it in the
//! simulation at once; a write of a heartbeat that differs from the last one sets it and
//! advances the plant `tick_period_s` one-second steps before the write returns, so a client
//! that writes (setpoint, heartbeat) in one request and then reads sees the plant one sampling
//! period later, exactly as the in-process closed-loop runner drives it.

use std::collections::BTreeMap;
use std::sync::Arc;

use chrono::{DateTime, Utc};
use tokio::sync::Notify;

use crate::sim::{Measurement, Simulation};

use super::config::TimeMode;
use super::faults::{ConnectionFault, Fault, PlantFault, ScheduledFault};
use super::tags::Tag;

/// Longest status string a client may write, characters.
pub const MAX_STATUS_CHARS: usize = 256;

/// The values `Raceway.ControllerMode` accepts.
pub const CONTROLLER_MODES: [&str; 4] = ["idle", "agent", "pid", "fallback"];

/// A value of a tag.
#[derive(Clone, Debug, PartialEq)]
pub enum TagData {
    /// A double.
    Double(f64),
    /// A boolean.
    Boolean(bool),
    /// An unsigned integer.
    UInt64(u64),
    /// A UTC instant.
    DateTime(DateTime<Utc>),
    /// A string.
    String(String),
}

/// What the server serves for a tag: value, quality and plant-time source timestamp.
#[derive(Clone, Debug, PartialEq)]
pub struct TagValue {
    /// The value.
    pub data: TagData,
    /// False: bad quality (sensor fault, or a fault injected on the tag).
    pub good: bool,
    /// When the plant took it (plant time).
    pub source_time: DateTime<Utc>,
}

/// A fault on what the server serves for one tag (the simulation itself is untouched).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TagFault {
    /// Serve the value and source timestamp the tag had when the fault was set.
    Freeze,
    /// Serve the live value with bad quality.
    BadQuality,
    /// Serve this value (NaN, out of range…) with good quality and the live timestamp.
    Force(f64),
}

impl TagFault {
    /// Equality with NaN equal to itself (a forced NaN is the same fault as another).
    fn same(self, other: TagFault) -> bool {
        match (self, other) {
            (TagFault::Force(a), TagFault::Force(b)) => a.to_bits() == b.to_bits(),
            (a, b) => a == b,
        }
    }
}

/// Why a write is refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WriteRefusal {
    /// The value is not finite or is negative.
    #[error("tag {tag}: value {value} is out of range")]
    OutOfRange {
        /// The tag.
        tag: Tag,
        /// The value.
        value: f64,
    },
    /// A status string is not accepted.
    #[error("tag {tag}: value {value:?} {reason}")]
    Text {
        /// The tag.
        tag: Tag,
        /// The value (cut to [`MAX_STATUS_CHARS`]).
        value: String,
        /// Why.
        reason: &'static str,
    },
    /// The tag is not writable, or not with this kind of value.
    #[error("tag {tag}: not writable with this value")]
    NotWritable {
        /// The tag.
        tag: Tag,
    },
}

/// The controller's status as written by the daemon (empty until written).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
struct ControllerStatus {
    mode: String,
    policy_version: String,
    last_fallback_reason: String,
}

#[derive(Clone, Copy, Debug)]
enum Event {
    Start(PlantFault),
    End(PlantFault),
    Connection(ConnectionFault),
}

/// The plant and its server-side state.
pub struct PlantCore {
    sim: Simulation,
    time: TimeMode,
    heartbeat: u64,
    co2_setpoint_l_min: f64,
    status: ControllerStatus,
    faults: BTreeMap<Tag, (TagFault, Option<TagValue>)>,
    /// Seconds the PLC's clock is ahead of the plant's time (clock jumps).
    clock_offset_s: i64,
    /// A `refuse_writes` fault is active.
    writes_refused: bool,
    /// Pending events by plant second after the start, in schedule order within a second.
    events: BTreeMap<i64, Vec<Event>>,
    due_connection_faults: Vec<ConnectionFault>,
    signal: Arc<Notify>,
}

impl PlantCore {
    /// Wraps a built simulation.
    pub fn new(sim: Simulation, time: TimeMode) -> PlantCore {
        PlantCore {
            sim,
            time,
            heartbeat: 0,
            co2_setpoint_l_min: 0.0,
            status: ControllerStatus::default(),
            faults: BTreeMap::new(),
            clock_offset_s: 0,
            writes_refused: false,
            events: BTreeMap::new(),
            due_connection_faults: Vec::new(),
            signal: Arc::new(Notify::new()),
        }
    }

    /// Adds `schedule`; the faults already due (plant time past their start) start at once.
    pub fn with_schedule(mut self, schedule: &[ScheduledFault]) -> PlantCore {
        for entry in schedule {
            // Validated: at most a few years of seconds, far inside i64.
            let at = entry.at_s as i64;
            let event = match entry.fault {
                Fault::Connection(c) => Event::Connection(c),
                Fault::Plant { fault, duration_s } => {
                    if let Some(d) = duration_s {
                        self.events
                            .entry(at + d as i64)
                            .or_default()
                            .push(Event::End(fault));
                    }
                    Event::Start(fault)
                }
            };
            self.events.entry(at).or_default().push(event);
        }
        self.run_due_events();
        self
    }

    /// Plant seconds since the scenario start.
    pub fn elapsed_s(&self) -> i64 {
        (self.sim.time().utc - self.sim.start_time().utc).num_seconds()
    }

    fn run_due_events(&mut self) {
        let now = self.elapsed_s();
        while let Some(entry) = self.events.first_entry() {
            if *entry.key() > now {
                break;
            }
            for event in entry.remove() {
                match event {
                    Event::Start(fault) => self.apply_fault(fault),
                    Event::End(fault) => self.end_fault(fault),
                    Event::Connection(fault) => {
                        self.due_connection_faults.push(fault);
                        self.signal.notify_one();
                    }
                }
            }
        }
    }

    /// The connection faults that fell due since the last call, in order.
    pub fn take_due_connection_faults(&mut self) -> Vec<ConnectionFault> {
        std::mem::take(&mut self.due_connection_faults)
    }

    /// Notified each time a connection fault falls due.
    pub fn connection_fault_signal(&self) -> Arc<Notify> {
        self.signal.clone()
    }

    /// Starts a plant fault now: a tag fault replaces any other on its tag; a recalibration
    /// adds its offset to the instrument's; a stuck valve holds the given or the present flow.
    pub fn apply_fault(&mut self, fault: PlantFault) {
        match fault {
            PlantFault::Tag { tag, fault } => self.set_fault(tag, fault),
            PlantFault::Recalibration { tag, offset } => {
                if let Some(channel) = tag.channel() {
                    let sensor = self.sim.sensors_mut().sensor_mut(channel);
                    let now = sensor.fault().offset;
                    sensor.set_offset(now + offset);
                }
            }
            PlantFault::StuckCo2Valve { flow_l_min } => {
                let flow = flow_l_min.unwrap_or(self.sim.co2_flows().metered_l_min);
                self.sim.co2_valve_mut().set_stuck_l_min(Some(flow));
            }
            PlantFault::ClockJump { offset_s } => self.clock_offset_s += offset_s,
            PlantFault::RefuseWrites => self.writes_refused = true,
        }
    }

    /// Ends a plant fault: a tag fault only if it is still the one on its tag; a recalibration
    /// takes its offset back; a stuck valve is freed.
    pub fn end_fault(&mut self, fault: PlantFault) {
        match fault {
            PlantFault::Tag { tag, fault } => {
                if self.faults.get(&tag).is_some_and(|(f, _)| f.same(fault)) {
                    self.clear_fault(tag);
                }
            }
            PlantFault::Recalibration { tag, offset } => {
                if let Some(channel) = tag.channel() {
                    let sensor = self.sim.sensors_mut().sensor_mut(channel);
                    let now = sensor.fault().offset;
                    sensor.set_offset(now - offset);
                }
            }
            PlantFault::StuckCo2Valve { .. } => self.sim.co2_valve_mut().set_stuck_l_min(None),
            PlantFault::ClockJump { offset_s } => self.clock_offset_s -= offset_s,
            PlantFault::RefuseWrites => self.writes_refused = false,
        }
    }

    /// Whether client Writes are refused now (a `refuse_writes` fault).
    pub fn writes_refused(&self) -> bool {
        self.writes_refused
    }

    /// The simulation.
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    /// The simulation, mutably (sensor faults, PLC modes, manual steps).
    pub fn simulation_mut(&mut self) -> &mut Simulation {
        &mut self.sim
    }

    /// The clock mode.
    pub fn time_mode(&self) -> TimeMode {
        self.time
    }

    /// The time on the PLC's clock: the plant's time plus the clock jumps in force.
    pub fn plc_clock(&self) -> DateTime<Utc> {
        self.sim.time().utc + chrono::Duration::seconds(self.clock_offset_s)
    }

    /// The last heartbeat written.
    pub fn heartbeat(&self) -> u64 {
        self.heartbeat
    }

    fn live(&self, tag: Tag) -> TagValue {
        let readings = self.sim.readings();
        let at = self.plc_clock();
        let m = |m: &Measurement| TagValue {
            data: TagData::Double(m.value),
            good: m.good,
            source_time: at,
        };
        let ok = |data: TagData| TagValue {
            data,
            good: true,
            source_time: at,
        };
        match tag {
            Tag::PhS2 => m(&readings.ph_s2),
            Tag::PhS1 => m(&readings.ph_s1),
            Tag::DissolvedOxygenS2Percent => m(&readings.do_s2_percent),
            Tag::CultureTemperatureC => m(&readings.culture_temperature_c),
            Tag::IrradianceWM2 => m(&readings.irradiance_w_m2),
            Tag::AirFlowLMin => m(&readings.air_flow_l_min),
            Tag::DilutionFlowLMin => m(&readings.dilution_flow_l_min),
            Tag::Co2FlowLMin => m(&readings.co2_flow_l_min),
            Tag::LevelM => m(&readings.depth_m),
            Tag::Co2SetpointLMin => ok(TagData::Double(self.co2_setpoint_l_min)),
            Tag::Heartbeat => ok(TagData::UInt64(self.heartbeat)),
            Tag::PlcLocalControl => ok(TagData::Boolean(self.sim.plc_local_control_active())),
            Tag::PlantClock => ok(TagData::DateTime(at)),
            Tag::ControllerMode => ok(TagData::String(self.status.mode.clone())),
            Tag::PolicyVersion => ok(TagData::String(self.status.policy_version.clone())),
            Tag::LastFallbackReason => {
                ok(TagData::String(self.status.last_fallback_reason.clone()))
            }
        }
    }

    /// What the server serves for `tag` now (faults applied).
    pub fn read(&self, tag: Tag) -> TagValue {
        let live = self.live(tag);
        match self.faults.get(&tag) {
            None => live,
            Some((TagFault::Freeze, frozen)) => frozen.clone().unwrap_or(live),
            Some((TagFault::BadQuality, _)) => TagValue {
                good: false,
                ..live
            },
            Some((TagFault::Force(value), _)) => TagValue {
                data: TagData::Double(*value),
                ..live
            },
        }
    }

    /// Sets a fault on `tag` (replacing any other on it).
    pub fn set_fault(&mut self, tag: Tag, fault: TagFault) {
        let frozen = (fault == TagFault::Freeze).then(|| self.read(tag));
        self.faults.insert(tag, (fault, frozen));
    }

    /// Removes the fault on `tag`.
    pub fn clear_fault(&mut self, tag: Tag) {
        self.faults.remove(&tag);
    }

    /// Removes every tag fault.
    pub fn clear_faults(&mut self) {
        self.faults.clear();
    }

    /// A client writes the CO2 setpoint, L/min (the actuator clamps it to its range).
    pub fn write_co2_setpoint(&mut self, value_l_min: f64) -> Result<(), WriteRefusal> {
        if !value_l_min.is_finite() || value_l_min < 0.0 {
            return Err(WriteRefusal::OutOfRange {
                tag: Tag::Co2SetpointLMin,
                value: value_l_min,
            });
        }
        self.co2_setpoint_l_min = value_l_min;
        self.sim.set_co2_setpoint_l_min(value_l_min);
        Ok(())
    }

    /// A client writes the heartbeat; in lockstep a changed value advances one sampling period.
    pub fn write_heartbeat(&mut self, value: u64) {
        let changed = value != self.heartbeat;
        self.heartbeat = value;
        self.sim.set_heartbeat(value);
        if let (true, TimeMode::Lockstep { tick_period_s }) = (changed, self.time) {
            self.advance(tick_period_s);
        }
    }

    /// A client writes one of the controller's status strings: the mode must be one of
    /// [`CONTROLLER_MODES`], every string at most [`MAX_STATUS_CHARS`] characters.
    pub fn write_status(&mut self, tag: Tag, value: &str) -> Result<(), WriteRefusal> {
        let refuse = |reason| WriteRefusal::Text {
            tag,
            value: value.chars().take(MAX_STATUS_CHARS).collect(),
            reason,
        };
        if value.chars().count() > MAX_STATUS_CHARS {
            return Err(refuse("is longer than 256 characters"));
        }
        let slot = match tag {
            Tag::ControllerMode => {
                if !CONTROLLER_MODES.contains(&value) {
                    return Err(refuse("is not one of idle, agent, pid, fallback"));
                }
                &mut self.status.mode
            }
            Tag::PolicyVersion => &mut self.status.policy_version,
            Tag::LastFallbackReason => &mut self.status.last_fallback_reason,
            _ => return Err(WriteRefusal::NotWritable { tag }),
        };
        value.clone_into(slot);
        Ok(())
    }

    /// Steps the plant `seconds` (the free-running clock of realtime and scaled modes), running
    /// the scheduled faults between 1 s steps.
    pub fn advance(&mut self, seconds: u32) {
        if self.events.is_empty() {
            self.sim.advance(seconds);
            return;
        }
        for _ in 0..seconds {
            self.sim.step();
            self.run_due_events();
        }
    }
}

//! The plant behind the server, free of OPC UA types: the [`Simulation`], its clock mode, the
//! last heartbeat and the tag faults injected by tests. The OPC UA layer reads tags and writes
//! the setpoint and heartbeat through it, under one mutex.
//!
//! Lockstep (the rule the HIL tests rely on): a write of the setpoint stores it in the
//! simulation at once; a write of a heartbeat that differs from the last one sets it and
//! advances the plant `tick_period_s` one-second steps before the write returns, so a client
//! that writes (setpoint, heartbeat) in one request and then reads sees the plant one sampling
//! period later, exactly as the in-process closed-loop runner drives it.

use std::collections::BTreeMap;

use chrono::{DateTime, Utc};

use crate::sim::{Measurement, Simulation};

use super::config::TimeMode;
use super::tags::Tag;

/// A value of a tag.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TagData {
    /// A double.
    Double(f64),
    /// A boolean.
    Boolean(bool),
    /// An unsigned integer.
    UInt64(u64),
    /// A UTC instant.
    DateTime(DateTime<Utc>),
}

/// What the server serves for a tag: value, quality and plant-time source timestamp.
#[derive(Clone, Copy, Debug, PartialEq)]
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

/// Why a write is refused.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum WriteRefusal {
    /// The value is not finite or is negative.
    #[error("tag {tag}: value {value} is out of range")]
    OutOfRange {
        /// The tag.
        tag: Tag,
        /// The value.
        value: f64,
    },
}

/// The plant and its server-side state.
pub struct PlantCore {
    sim: Simulation,
    time: TimeMode,
    heartbeat: u64,
    co2_setpoint_l_min: f64,
    faults: BTreeMap<Tag, (TagFault, Option<TagValue>)>,
}

impl PlantCore {
    /// Wraps a built simulation.
    pub fn new(sim: Simulation, time: TimeMode) -> PlantCore {
        PlantCore {
            sim,
            time,
            heartbeat: 0,
            co2_setpoint_l_min: 0.0,
            faults: BTreeMap::new(),
        }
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

    /// The last heartbeat written.
    pub fn heartbeat(&self) -> u64 {
        self.heartbeat
    }

    fn live(&self, tag: Tag) -> TagValue {
        let readings = self.sim.readings();
        let at = self.sim.time().utc;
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
        }
    }

    /// What the server serves for `tag` now (faults applied).
    pub fn read(&self, tag: Tag) -> TagValue {
        let live = self.live(tag);
        match self.faults.get(&tag) {
            None => live,
            Some((TagFault::Freeze, frozen)) => frozen.unwrap_or(live),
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
            self.sim.advance(tick_period_s);
        }
    }

    /// Steps the plant `seconds` (the free-running clock of realtime and scaled modes).
    pub fn advance(&mut self, seconds: u32) {
        self.sim.advance(seconds);
    }
}

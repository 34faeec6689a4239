//! The plant PLC (§11), scanned every simulation step on the measured [`Readings`]:
//! - CO2: the remote setpoint written by the controller while its heartbeat input keeps changing;
//!   the local PI (the paper's nominal controller) while the heartbeat has not changed for
//!   `heartbeat_timeout_s` (bumpless takeover: the PI's integral is initialised from the valve's
//!   current setpoint), handing back as soon as the heartbeat moves again; or forced local / off.
//! - the activation latch of the pH loop, evaluated every PI period whoever drives the valve
//!   (it also marks the "active periods" of the summaries);
//! - DO/air on/off with hysteresis and minimum times in daylight, night option;
//! - level make-up with hysteresis; harvest sequences; interlocks (CO2 off on low pH at S1 or
//!   low level; air on at very high DO), which bypass the minimum times.
//!
//! Invariants: outputs are finite, the CO2 setpoint is within [0, pi.u_max_l_min]; the PLC draws
//! random numbers only through the harvest sequencer, at a fixed rate (three per local day).

mod config;
mod harvest;
mod pi;

pub use config::{
    ActivationConfig, AirConfig, Co2Mode, HarvestConfig, HarvestMode, InterlockConfig, LevelConfig,
    NightAir, PhInput, PiConfig, PlcConfig,
};
pub use harvest::{HarvestDemand, HarvestPlan, HarvestState, Harvester};
pub use pi::{Activation, ActivationChange, PiController};

use rand_chacha::ChaCha8Rng;

use crate::actuators::MinTimeSwitch;
use crate::sensors::Readings;

/// Errors of the PLC configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlcError {
    /// The TOML text does not parse into a `PlcConfig`.
    #[error("plc config: {0}")]
    Toml(String),
    /// One or more settings are out of range (each message names key and value).
    #[error("{}", .0.join("; "))]
    Invalid(Vec<String>),
}

/// What the PLC sees besides the readings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlcInputs {
    /// Local civil hour, 0–24.
    pub local_hour: f64,
    /// Local day of the year (1–366).
    pub day_of_year: u32,
    /// The remote CO2 setpoint (last value written by the controller), L/min.
    pub remote_co2_setpoint_l_min: f64,
    /// The heartbeat input (last value written by the controller).
    pub heartbeat: u64,
}

/// The PLC's commands for the next step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlcOutputs {
    /// CO2 mass-flow controller setpoint, L/min.
    pub co2_setpoint_l_min: f64,
    /// Air valve open.
    pub air_on: bool,
    /// Dilution pump on.
    pub dilution_on: bool,
    /// Harvest pump on.
    pub harvest_on: bool,
    /// The local PI drives the CO2 valve.
    pub local_control: bool,
    /// The pH loop's activation latch is set.
    pub loop_active: bool,
    /// A CO2 interlock forces the valve closed.
    pub co2_interlock: bool,
}

/// The PLC.
#[derive(Clone, Debug)]
pub struct Plc {
    config: PlcConfig,
    pi: PiController,
    activation: Activation,
    air_switch: MinTimeSwitch,
    air_demand: bool,
    air_override: Option<bool>,
    dilution_switch: MinTimeSwitch,
    harvest_switch: MinTimeSwitch,
    level_demand: bool,
    harvester: Harvester,
    events_rng: ChaCha8Rng,
    last_heartbeat: Option<u64>,
    heartbeat_stale_s: f64,
    local_control: bool,
    since_pi_sample_s: f64,
    ph_sum: f64,
    ph_count: u32,
    outputs: PlcOutputs,
}

fn usable(measurement: crate::sensors::Measurement) -> Option<f64> {
    measurement.usable()
}

impl Plc {
    /// A PLC with `config` (validated), drawing harvest events from `events_rng`.
    pub fn new(config: PlcConfig, events_rng: ChaCha8Rng) -> Result<Plc, PlcError> {
        config.validate()?;
        Ok(Plc {
            config,
            pi: PiController::new(config.pi),
            activation: Activation::new(config.activation),
            air_switch: MinTimeSwitch::new(config.air.min_on_s, config.air.min_off_s),
            air_demand: false,
            air_override: None,
            dilution_switch: MinTimeSwitch::new(
                config.level.pump_min_time_s,
                config.level.pump_min_time_s,
            ),
            harvest_switch: MinTimeSwitch::new(
                config.level.pump_min_time_s,
                config.level.pump_min_time_s,
            ),
            level_demand: false,
            harvester: Harvester::new(
                config.harvest,
                config.level.setpoint_m,
                config.level.high_band_m,
            ),
            events_rng,
            last_heartbeat: None,
            heartbeat_stale_s: 0.0,
            local_control: config.co2_mode == Co2Mode::Local,
            // The first scan takes a PI sample.
            since_pi_sample_s: config.pi.ts_s,
            ph_sum: 0.0,
            ph_count: 0,
            outputs: PlcOutputs::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PlcConfig {
        &self.config
    }

    /// Changes who drives the CO2 valve. Switching to local initialises the PI bumplessly.
    pub fn set_co2_mode(&mut self, mode: Co2Mode) {
        self.config.co2_mode = mode;
        if mode == Co2Mode::Off {
            self.pi.reset();
        }
    }

    /// Forces the air valve open/closed (`None`: the DO loop decides). Used by tests and targets.
    pub fn set_air_override(&mut self, state: Option<bool>) {
        self.air_override = state;
    }

    /// Changes the harvest pattern (from the next local day).
    pub fn set_harvest_mode(&mut self, mode: HarvestMode) {
        self.config.harvest.mode = mode;
        self.harvester.set_mode(mode);
    }

    /// The last outputs.
    pub fn outputs(&self) -> &PlcOutputs {
        &self.outputs
    }

    /// The local PI.
    pub fn pi(&self) -> &PiController {
        &self.pi
    }

    /// The harvest sequencer.
    pub fn harvester(&self) -> &Harvester {
        &self.harvester
    }

    /// Seconds since the heartbeat input last changed.
    pub fn heartbeat_stale_s(&self) -> f64 {
        self.heartbeat_stale_s
    }

    /// One scan, `dt_s` after the previous one.
    pub fn scan(&mut self, readings: &Readings, inputs: &PlcInputs, dt_s: f64) -> PlcOutputs {
        let co2 = self.scan_co2(readings, inputs, dt_s);
        let air_on = self.scan_air(readings, dt_s);
        let (dilution_on, harvest_on) = self.scan_level(readings, inputs, dt_s);
        self.outputs = PlcOutputs {
            co2_setpoint_l_min: co2.0,
            air_on,
            dilution_on,
            harvest_on,
            local_control: self.local_control,
            loop_active: self.activation.is_active(),
            co2_interlock: co2.1,
        };
        self.outputs
    }

    fn scan_co2(&mut self, readings: &Readings, inputs: &PlcInputs, dt_s: f64) -> (f64, bool) {
        let setpoint = self.config.ph_setpoint;
        // Heartbeat watchdog.
        if self.last_heartbeat != Some(inputs.heartbeat) {
            if self.last_heartbeat.is_some() {
                self.heartbeat_stale_s = 0.0;
            }
            self.last_heartbeat = Some(inputs.heartbeat);
        } else {
            self.heartbeat_stale_s += dt_s;
        }
        let previous_setpoint = self.outputs.co2_setpoint_l_min;
        let ph_now = usable(readings.ph_s2);
        let want_local = match self.config.co2_mode {
            Co2Mode::Local => true,
            Co2Mode::Off => false,
            Co2Mode::Remote => self.heartbeat_stale_s >= self.config.heartbeat_timeout_s,
        };
        if want_local && !self.local_control {
            // Bumpless takeover from whatever the valve was set to.
            let error = ph_now.map_or(0.0, |ph| setpoint - ph);
            self.pi.initialise_bumpless(previous_setpoint, error);
            if previous_setpoint > 0.0 {
                self.activation.force_active();
            }
        }
        self.local_control = want_local;

        // pH input of the PI: last sample or mean over the period.
        if let Some(ph) = ph_now {
            self.ph_sum += ph;
            self.ph_count += 1;
        }
        self.since_pi_sample_s += dt_s;
        if self.since_pi_sample_s + 1e-9 >= self.config.pi.ts_s {
            let period = self.since_pi_sample_s;
            self.since_pi_sample_s = 0.0;
            let ph_input = match self.config.pi.ph_input {
                PhInput::Last => ph_now,
                PhInput::Mean => {
                    (self.ph_count > 0).then(|| self.ph_sum / f64::from(self.ph_count))
                }
            };
            self.ph_sum = 0.0;
            self.ph_count = 0;
            let change = self.activation.update(
                usable(readings.irradiance_w_m2),
                ph_input,
                setpoint,
                period,
            );
            if change == ActivationChange::Reset || !self.activation.is_active() {
                self.pi.reset();
            } else if let Some(ph) = ph_input {
                self.pi.update(setpoint - ph);
            }
        }

        let commanded = match self.config.co2_mode {
            Co2Mode::Off => 0.0,
            _ if self.local_control => self.pi.output_l_min(),
            _ => {
                let remote = inputs.remote_co2_setpoint_l_min;
                if remote.is_finite() {
                    remote.clamp(0.0, self.config.pi.u_max_l_min)
                } else {
                    0.0
                }
            }
        };
        let interlocks = &self.config.interlocks;
        let low_ph = usable(readings.ph_s1).is_some_and(|ph| ph < interlocks.co2_off_ph_s1_below);
        let low_level =
            usable(readings.depth_m).is_some_and(|d| d < interlocks.co2_off_depth_below_m);
        let interlock = low_ph || low_level;
        (if interlock { 0.0 } else { commanded }, interlock)
    }

    fn scan_air(&mut self, readings: &Readings, dt_s: f64) -> bool {
        let air = &self.config.air;
        let dissolved_oxygen = usable(readings.do_s2_percent);
        let daylight = usable(readings.irradiance_w_m2).is_some_and(|g| g > air.daylight_g_w_m2);
        if daylight {
            match dissolved_oxygen {
                Some(o) if o > air.do_on_percent => self.air_demand = true,
                Some(o) if o < air.do_off_percent => self.air_demand = false,
                _ => {}
            }
        } else {
            self.air_demand = air.night == NightAir::Continuous;
        }
        let force_on =
            dissolved_oxygen.is_some_and(|o| o > self.config.interlocks.air_on_do_above_percent);
        match self.air_override {
            Some(state) => self.air_switch.update(state, true, dt_s),
            None => self
                .air_switch
                .update(self.air_demand || force_on, force_on, dt_s),
        }
    }

    fn scan_level(&mut self, readings: &Readings, inputs: &PlcInputs, dt_s: f64) -> (bool, bool) {
        let depth = usable(readings.depth_m);
        let demand = self.harvester.update(
            inputs.day_of_year,
            inputs.local_hour,
            depth,
            &mut self.events_rng,
        );
        let level = &self.config.level;
        let (dilution_request, harvest_request) = if demand.active {
            (demand.refill, demand.harvest)
        } else {
            match depth {
                Some(d) if d < level.setpoint_m - level.low_band_m => self.level_demand = true,
                Some(d) if d > level.setpoint_m + level.high_band_m => self.level_demand = false,
                Some(_) => {}
                None => self.level_demand = false,
            }
            (self.level_demand, false)
        };
        if demand.active {
            self.level_demand = false;
        }
        // Never both pumps: harvest stops first, dilution waits for it.
        let harvest_on = self.harvest_switch.update(harvest_request, false, dt_s);
        let dilution_on =
            self.dilution_switch
                .update(dilution_request && !harvest_on, harvest_on, dt_s);
        (dilution_on, harvest_on)
    }
}

#[cfg(test)]
mod tests;

//! `Simulation`: the plant as the field sees it. Ties the weather, the raceway model, the
//! actuators, the instruments, the PLC and the random streams together, one 1 s step at a time
//! (§3): weather(t) → actuators (PLC commands of the previous scan) → model step → t += 1 s →
//! sensors → PLC scan. An external controller runs at its own rate outside: it reads
//! [`Simulation::readings`] and writes [`Simulation::set_co2_setpoint_l_min`] and
//! [`Simulation::set_heartbeat`] (every 10 s), and the PLC applies the setpoint from the next step.
//!
//! Warm-up: [`Simulation::new`] starts `warm_up_days` before the scenario start (00:00 local) and
//! runs those days at once with the PLC's local PI driving the CO2 valve (normal plant
//! operation), then switches the CO2 mode to `config.plc.co2_mode` and zeroes the [`Totals`].
//! After `new`, `time()` is the scenario start and nothing of the warm-up is in any total. The
//! warmed-up plants of the last few configs are kept: a config built again (a study compares
//! every controller on the same plant, scenario and seed) gets a copy instead of a second
//! warm-up.
//!
//! Season drift: a scenario with a [`SeasonDrift`] changes the plant as its days pass, inside the
//! step, whoever drives it: at each local midnight (and at construction) the culture's activity
//! (a factor on the parameters' `bio.mu_max_s`), the make-up water and, unless
//! `harvest_from_scenario` is false, the PLC's harvest preset take the day's values before the
//! PLC's first scan of the day; every step, before the instruments sample, the S2 pH probe's
//! offset takes the drift's value for that instant (added to the instrument's fault offset, so
//! another offset, e.g. a recalibration fault of `serve`, adds to it). [`Simulation::drift_state`]
//! says what is applied.
//!
//! Invariants: every random stream is drawn at a rate fixed by time alone (weather: per
//! sample; sensors: one noise draw per noisy instrument per second, from its own stream; events:
//! three per local day), so the same seed gives every controller the same weather, sensor noise
//! and harvest events. The drift draws nothing; a scenario without drift takes none of its code.

use std::collections::VecDeque;
use std::sync::Mutex;

use crate::actuators::{ActuatorConfig, AirValve, Co2Flows, Co2Valve, Pump};
use crate::clock::PlantTime;
use crate::model::{ModelError, ModelInputs, Raceway, Site};
use crate::params::PlantParams;
use crate::plc::{Co2Mode, HarvestMode, Plc, PlcConfig, PlcError, PlcInputs, PlcOutputs};
use crate::rng::{RngStreams, Stream};
use crate::scenario::{DriftState, HarvestPreset, Scenario, SeasonDrift};
use crate::sensors::{Channel, SensorBank, SensorConfig, TrueSignals};
use crate::weather::measured::MeasuredWeather;
use crate::weather::{Weather, WeatherSource};

pub use crate::sensors::{Measurement, Readings};

/// The simulation step, s.
pub const STEP_S: f64 = 1.0;

/// Errors of building a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The plant model rejected its parameters or initial state.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The PLC configuration is invalid.
    #[error(transparent)]
    Plc(#[from] PlcError),
    /// A sensor parameter is invalid.
    #[error("{}", .0.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))]
    Sensors(Vec<crate::sensors::SensorError>),
    /// An actuator parameter is invalid.
    #[error("{}", .0.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))]
    Actuators(Vec<crate::actuators::ActuatorError>),
    /// A run length is invalid.
    #[error("parameter {name}: value {value} {reason}")]
    Length {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: u32,
        /// Why it is rejected.
        reason: &'static str,
    },
}

/// Everything a simulation run needs.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Plant model parameters.
    pub params: PlantParams,
    /// Weather scenario (start date, sky schedules, harvest preset).
    pub scenario: Scenario,
    /// Seed of every random stream.
    pub seed: u64,
    /// Evaluated days after the warm-up (`Simulation::end_time`); the scenario's days by default.
    pub days: u32,
    /// Warm-up days before the scenario start, discarded from all totals (default 1).
    pub warm_up_days: u32,
    /// PLC settings (`co2_mode` applies after the warm-up).
    pub plc: PlcConfig,
    /// When true (default), the PLC's harvest mode comes from the scenario's preset.
    pub harvest_from_scenario: bool,
    /// Instrument specs.
    pub sensors: SensorConfig,
    /// Actuator parameters.
    pub actuators: ActuatorConfig,
    /// When set, this measured day (repeated) replaces the scenario's weather.
    pub measured_weather: Option<std::sync::Arc<crate::weather::measured::MeasuredDay>>,
}

impl SimConfig {
    /// Defaults for `scenario` with `params`: seed 1, the scenario's days, one warm-up day,
    /// default PLC (remote CO2 with local fallback), sensors and actuators.
    pub fn new(scenario: Scenario, params: PlantParams) -> SimConfig {
        SimConfig {
            days: scenario.days,
            params,
            scenario,
            seed: 1,
            warm_up_days: 1,
            plc: PlcConfig::default(),
            harvest_from_scenario: true,
            sensors: SensorConfig::default(),
            actuators: ActuatorConfig::default(),
            measured_weather: None,
        }
    }
}

/// Cumulative quantities since the end of the warm-up.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Totals {
    /// CO2 delivered to the diffuser, normal m³.
    pub co2_m3: f64,
    /// Air delivered to the diffuser, normal m³.
    pub air_m3: f64,
    /// Water evaporated, m³.
    pub evaporation_m3: f64,
    /// Fresh medium pumped in (make-up and refills), m³.
    pub dilution_m3: f64,
    /// Culture harvested, m³.
    pub harvest_m3: f64,
    /// Biomass taken out with the harvested culture, g (dry weight).
    pub harvest_biomass_g: f64,
    /// Simulated seconds counted.
    pub elapsed_s: f64,
}

/// Maps the scenario's harvest preset onto the PLC's mode.
pub fn harvest_mode(preset: HarvestPreset) -> HarvestMode {
    match preset {
        HarvestPreset::DataLike => HarvestMode::DataLike,
        HarvestPreset::Random => HarvestMode::Random,
        HarvestPreset::Benchmark => HarvestMode::Benchmark,
        HarvestPreset::None => HarvestMode::None,
    }
}

/// Local hour of `local`, in [0, 24).
fn hour_of(local: &chrono::NaiveDateTime) -> f64 {
    use chrono::Timelike;
    f64::from(local.num_seconds_from_midnight()) / 3600.0
        + f64::from(local.nanosecond()) * 1e-9 / 3600.0
}

/// A scenario's drift as a run applies it: what it started from and what it last applied.
#[derive(Clone, Debug)]
struct DriftRun {
    drift: SeasonDrift,
    start_date: chrono::NaiveDate,
    /// The scenario's harvest preset (the drift's spells replace it on their days).
    normal_harvest: HarvestPreset,
    /// Whether the PLC's harvest mode follows the scenario (`SimConfig::harvest_from_scenario`).
    harvest_from_scenario: bool,
    /// The parameters' μ_max, s⁻¹, the activity factor's base.
    base_mu_max_s: f64,
    /// The parameters' make-up water: DIC, mol m⁻³, and alkalinity, eq m⁻³.
    base_medium: (f64, f64),
    /// The local date whose values are applied (`NaiveDate::MIN` before the first).
    date: chrono::NaiveDate,
    /// Its day index.
    day: i64,
    /// The probe offset last added to the S2 pH instrument, pH.
    probe_applied_ph: f64,
}

impl DriftRun {
    fn new(drift: SeasonDrift, config: &SimConfig) -> DriftRun {
        let p = &config.params;
        DriftRun {
            drift,
            start_date: config.scenario.start_date,
            normal_harvest: config.scenario.harvest,
            harvest_from_scenario: config.harvest_from_scenario,
            base_mu_max_s: p.bio.mu_max_s,
            base_medium: (p.dilution.dic_mol_m3, p.dilution.alkalinity_eq_m3),
            date: chrono::NaiveDate::MIN,
            day: 0,
            probe_applied_ph: 0.0,
        }
    }

    /// Applies the drift at local time `local`: the day's values when the date has changed,
    /// then the probe's offset.
    fn follow(
        &mut self,
        local: &chrono::NaiveDateTime,
        raceway: &mut Raceway,
        plc: &mut Plc,
        sensors: &mut SensorBank,
    ) {
        let date = local.date();
        if date != self.date {
            self.date = date;
            self.day = (date - self.start_date).num_days();
            let today = self.drift.on_day(self.day, self.normal_harvest);
            raceway.set_mu_max_s(self.base_mu_max_s * today.activity_factor);
            let (dic, alkalinity) = today
                .medium
                .map_or(self.base_medium, |m| (m.dic_mol_m3, m.alkalinity_eq_m3));
            raceway.set_dilution_medium(dic, alkalinity);
            if self.harvest_from_scenario {
                plc.set_harvest_mode(harvest_mode(today.harvest));
            }
        }
        let offset = self.drift.probe.offset_ph(self.day, hour_of(local));
        let probe = sensors.sensor_mut(Channel::PhS2);
        probe.set_offset(probe.fault().offset + (offset - self.probe_applied_ph));
        self.probe_applied_ph = offset;
    }
}

/// The simulated plant. A clone is the same plant in the same state, random streams included:
/// driven with the same commands it gives the same readings (a counterfactual from here on).
#[derive(Clone)]
pub struct Simulation {
    time: PlantTime,
    start_time: PlantTime,
    end_time: PlantTime,
    weather_source: Box<dyn WeatherSource>,
    weather: Weather,
    raceway: Raceway,
    co2_valve: Co2Valve,
    air_valve: AirValve,
    dilution_pump: Pump,
    harvest_pump: Pump,
    sensors: SensorBank,
    plc: Plc,
    plc_outputs: PlcOutputs,
    readings: Readings,
    inputs: ModelInputs,
    remote_co2_setpoint_l_min: f64,
    heartbeat: u64,
    totals: Totals,
    ph_s2_window: [f64; 10],
    ph_s2_window_len: usize,
    ph_s2_window_next: usize,
    /// Local civil time of `time` (computed once per step: the summary and the PLC need it).
    local: chrono::NaiveDateTime,
    /// Local civil time of the previous step's `time` (the sample the step just closed).
    previous_local: chrono::NaiveDateTime,
    /// The scenario's drift, when it has one.
    drift: Option<DriftRun>,
}

/// Plants at the end of their warm-up, by the full text of the config that built them: a study
/// builds the same plant (plant, scenario, seed) for every controller it compares, and each
/// build would run the same warm-up day again. At most [`WARM_STARTS_KEPT`], the oldest
/// dropped first.
static WARM_STARTS: Mutex<VecDeque<(String, Simulation)>> = Mutex::new(VecDeque::new());

/// Warmed-up plants [`Simulation::new`] keeps.
pub const WARM_STARTS_KEPT: usize = 32;

impl Simulation {
    /// Builds the plant at 00:00 local `warm_up_days` before the scenario start, runs the
    /// warm-up, and returns it at the scenario start with zeroed totals.
    ///
    /// The warm-up is a function of the config alone (its random streams come from the seed),
    /// so a config built before (the same `Debug` text: every field, floats to the last digit)
    /// gets a copy of that plant instead of a second warm-up; a copy is the same plant in the
    /// same state ([`Simulation`] is `Clone`, random streams included). Configs with measured
    /// weather or no warm-up are built every time.
    pub fn new(config: SimConfig) -> Result<Simulation, SimError> {
        if config.warm_up_days == 0 || config.measured_weather.is_some() {
            return Simulation::build(config);
        }
        let key = format!("{config:?}");
        let kept = |warm: &VecDeque<(String, Simulation)>| {
            warm.iter().find(|(k, _)| *k == key).map(|(_, s)| s.clone())
        };
        // A poisoned lock only means another thread panicked while holding it; the plants in
        // it are whole (each is inserted in one push).
        if let Some(simulation) = kept(&WARM_STARTS.lock().unwrap_or_else(|e| e.into_inner())) {
            return Ok(simulation);
        }
        let simulation = Simulation::build(config)?;
        let mut warm = WARM_STARTS.lock().unwrap_or_else(|e| e.into_inner());
        if kept(&warm).is_none() {
            if warm.len() >= WARM_STARTS_KEPT {
                warm.pop_front();
            }
            warm.push_back((key, simulation.clone()));
        }
        Ok(simulation)
    }

    /// [`Simulation::new`] without the kept warm-ups.
    fn build(config: SimConfig) -> Result<Simulation, SimError> {
        if config.days == 0 {
            return Err(SimError::Length {
                name: "days",
                value: 0,
                reason: "must be at least 1",
            });
        }
        config.actuators.validate().map_err(SimError::Actuators)?;
        let streams = RngStreams::new(config.seed);
        let start_time = config.scenario.start_time();
        let end_time = start_time.plus_seconds(f64::from(config.days) * 86_400.0);
        let time = start_time.plus_seconds(-f64::from(config.warm_up_days) * 86_400.0);
        let mut weather_source: Box<dyn WeatherSource> = match &config.measured_weather {
            Some(day) => Box::new(MeasuredWeather::new(day.clone())),
            None => config
                .scenario
                .weather_source(streams.stream(Stream::Clouds)),
        };
        let weather = weather_source.sample(&time);
        let raceway = Raceway::new(&config.params, weather.culture_temperature_c)?;
        let sensors = SensorBank::new(&config.sensors, &streams).map_err(SimError::Sensors)?;
        let mut plc_config = config.plc;
        if config.harvest_from_scenario {
            plc_config.harvest.mode = harvest_mode(config.scenario.harvest);
        }
        let final_mode = plc_config.co2_mode;
        plc_config.co2_mode = Co2Mode::Local;
        let plc = Plc::new(plc_config, streams.stream(Stream::Events))?;
        let drift = config.scenario.drift.map(|d| DriftRun::new(d, &config));
        let mut simulation = Simulation {
            time,
            start_time,
            end_time,
            weather_source,
            weather,
            co2_valve: Co2Valve::new(&config.actuators, STEP_S),
            air_valve: AirValve::new(&config.actuators, STEP_S),
            dilution_pump: Pump::new(config.actuators.dilution_flow_l_min),
            harvest_pump: Pump::new(config.actuators.harvest_flow_l_min),
            sensors,
            plc,
            plc_outputs: PlcOutputs::default(),
            readings: Readings {
                ph_s1: Measurement::good(raceway.ph(Site::S1)),
                ph_s2: Measurement::good(raceway.ph(Site::S2)),
                do_s1_percent: Measurement::good(raceway.dissolved_oxygen_percent(Site::S1)),
                do_s2_percent: Measurement::good(raceway.dissolved_oxygen_percent(Site::S2)),
                culture_temperature_c: Measurement::good(raceway.culture_temperature_c()),
                irradiance_w_m2: Measurement::good(weather.global_irradiance_w_m2),
                air_flow_l_min: Measurement::good(0.0),
                dilution_flow_l_min: Measurement::good(0.0),
                co2_flow_l_min: Measurement::good(0.0),
                depth_m: Measurement::good(raceway.depth_m()),
                air_temperature_c: Measurement::good(weather.air_temperature_c),
                relative_humidity_percent: Measurement::good(weather.relative_humidity_percent),
                wind_speed_m_s: Measurement::good(weather.wind_speed_m_s),
            },
            raceway,
            inputs: ModelInputs::default(),
            remote_co2_setpoint_l_min: 0.0,
            heartbeat: 0,
            totals: Totals::default(),
            ph_s2_window: [f64::NAN; 10],
            ph_s2_window_len: 0,
            ph_s2_window_next: 0,
            local: time.local(),
            previous_local: time.local(),
            drift,
        };
        simulation.follow_drift();
        while simulation.time < start_time {
            simulation.step();
        }
        simulation.plc.set_co2_mode(final_mode);
        simulation.totals = Totals::default();
        Ok(simulation)
    }

    /// Advances 1 s: weather, actuators, model, sensors, PLC.
    pub fn step(&mut self) {
        self.weather = self.weather_source.sample(&self.time);
        let commands = self.plc_outputs;
        let co2 = self.co2_valve.step(commands.co2_setpoint_l_min);
        let air = self.air_valve.step(commands.air_on);
        self.inputs = ModelInputs {
            co2_flow_l_min: co2.delivered_l_min,
            air_flow_l_min: air.delivered_l_min,
            dilution_flow_l_min: self.dilution_pump.step(commands.dilution_on),
            harvest_flow_l_min: self.harvest_pump.step(commands.harvest_on),
        };
        self.raceway.step(STEP_S, &self.weather, &self.inputs);
        self.time.advance(STEP_S);
        self.previous_local = self.local;
        self.local = self.time.local();
        self.accumulate_totals();
        self.follow_drift();
        let truth = TrueSignals {
            ph_s1: self.raceway.ph(Site::S1),
            ph_s2: self.raceway.ph(Site::S2),
            do_s1_percent: self.raceway.dissolved_oxygen_percent(Site::S1),
            do_s2_percent: self.raceway.dissolved_oxygen_percent(Site::S2),
            culture_temperature_c: self.raceway.culture_temperature_c(),
            irradiance_w_m2: self.weather.global_irradiance_w_m2,
            air_flow_l_min: air.metered_l_min,
            dilution_flow_l_min: self.inputs.dilution_flow_l_min,
            co2_flow_l_min: co2.metered_l_min,
            depth_m: self.raceway.depth_m(),
            air_temperature_c: self.weather.air_temperature_c,
            relative_humidity_percent: self.weather.relative_humidity_percent,
            wind_speed_m_s: self.weather.wind_speed_m_s,
        };
        self.readings = self.sensors.sample(&truth, STEP_S);
        self.push_ph_s2(self.readings.ph_s2);
        let plc_inputs = PlcInputs {
            local_hour: self.local_hour(),
            day_of_year: chrono::Datelike::ordinal(&self.local),
            remote_co2_setpoint_l_min: self.remote_co2_setpoint_l_min,
            heartbeat: self.heartbeat,
        };
        self.plc_outputs = self.plc.scan(&self.readings, &plc_inputs, STEP_S);
    }

    /// Applies the scenario's drift at the current time (nothing without one).
    fn follow_drift(&mut self) {
        if let Some(drift) = self.drift.as_mut() {
            drift.follow(
                &self.local,
                &mut self.raceway,
                &mut self.plc,
                &mut self.sensors,
            );
        }
    }

    fn accumulate_totals(&mut self) {
        let minutes = STEP_S / 60.0;
        let t = &mut self.totals;
        t.co2_m3 += self.inputs.co2_flow_l_min * minutes / 1000.0;
        t.air_m3 += self.inputs.air_flow_l_min * minutes / 1000.0;
        t.dilution_m3 += self.inputs.dilution_flow_l_min * minutes / 1000.0;
        t.harvest_m3 += self.inputs.harvest_flow_l_min * minutes / 1000.0;
        t.harvest_biomass_g += self
            .raceway
            .harvested_biomass_g(self.inputs.harvest_flow_l_min, STEP_S);
        t.evaporation_m3 += self.raceway.evaporation_m3_s() * STEP_S;
        t.elapsed_s += STEP_S;
    }

    fn push_ph_s2(&mut self, reading: Measurement) {
        self.ph_s2_window[self.ph_s2_window_next] = reading.usable().unwrap_or(f64::NAN);
        self.ph_s2_window_next = (self.ph_s2_window_next + 1) % self.ph_s2_window.len();
        self.ph_s2_window_len = (self.ph_s2_window_len + 1).min(self.ph_s2_window.len());
    }

    /// Advances `seconds` steps.
    pub fn advance(&mut self, seconds: u32) {
        for _ in 0..seconds {
            self.step();
        }
    }

    /// The current plant time.
    pub fn time(&self) -> PlantTime {
        self.time
    }

    /// Local (Europe/Madrid) civil time now: `time().local()`, kept from the step.
    pub fn local_time(&self) -> chrono::NaiveDateTime {
        self.local
    }

    /// Local hour of day now, in [0, 24): `time().local_hour()`, kept from the step.
    pub fn local_hour(&self) -> f64 {
        hour_of(&self.local)
    }

    /// Local civil time one step ago (1 s before `time()`): the instant of the sample the last
    /// step produced began at.
    pub fn previous_local_time(&self) -> chrono::NaiveDateTime {
        self.previous_local
    }

    /// The scenario start (end of the warm-up).
    pub fn start_time(&self) -> PlantTime {
        self.start_time
    }

    /// The end of the evaluated days.
    pub fn end_time(&self) -> PlantTime {
        self.end_time
    }

    /// Whether the evaluated days are over.
    pub fn is_finished(&self) -> bool {
        self.time >= self.end_time
    }

    /// What the field instruments show now (what OPC UA serves).
    pub fn readings(&self) -> &Readings {
        &self.readings
    }

    /// Mean of the good pH readings at S2 over the last 10 s (the "10-s mean" input option of
    /// §9); `None` when none of them was good.
    pub fn ph_s2_mean_10s(&self) -> Option<f64> {
        let good: Vec<f64> = self.ph_s2_window[..self.ph_s2_window_len]
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .collect();
        (!good.is_empty()).then(|| good.iter().sum::<f64>() / good.len() as f64)
    }

    /// The remote CO2 setpoint written by the controller, L/min (applied from the next step).
    pub fn set_co2_setpoint_l_min(&mut self, value: f64) {
        self.remote_co2_setpoint_l_min = value;
    }

    /// The PLC's watchdog input: the PLC follows the remote setpoint while this keeps changing.
    pub fn set_heartbeat(&mut self, value: u64) {
        self.heartbeat = value;
    }

    /// Whether the PLC's local PI drives the CO2 valve.
    pub fn plc_local_control_active(&self) -> bool {
        self.plc_outputs.local_control
    }

    /// The PLC's last commands (CO2 setpoint, air, pumps, activation latch, interlocks).
    pub fn plc_outputs(&self) -> &PlcOutputs {
        &self.plc_outputs
    }

    /// The PLC (read access: PI state, harvest state).
    pub fn plc(&self) -> &Plc {
        &self.plc
    }

    /// Changes who drives the CO2 valve.
    pub fn set_co2_mode(&mut self, mode: Co2Mode) {
        self.plc.set_co2_mode(mode);
    }

    /// Forces the air valve (`None`: the DO loop decides).
    pub fn set_air_override(&mut self, state: Option<bool>) {
        self.plc.set_air_override(state);
    }

    /// The instruments, for fault injection (offset, freeze, bad quality, forced values).
    pub fn sensors_mut(&mut self) -> &mut SensorBank {
        &mut self.sensors
    }

    /// The instruments (their specs, drift and fault state).
    pub fn sensors(&self) -> &SensorBank {
        &self.sensors
    }

    /// The scenario's drift as applied now: today's activity factor, make-up water and harvest
    /// preset, and the probe's offset at this instant (`None` for a scenario without drift).
    /// The PLC runs the harvest preset only while `SimConfig::harvest_from_scenario` is true.
    pub fn drift_state(&self) -> Option<DriftState> {
        self.drift
            .as_ref()
            .map(|d| d.drift.at(d.day, self.local_hour(), d.normal_harvest))
    }

    /// The true plant state, for indices and tests.
    pub fn truth(&self) -> &Raceway {
        &self.raceway
    }

    /// The true weather of the last step.
    pub fn weather(&self) -> &Weather {
        &self.weather
    }

    /// The physical inputs of the last step (delivered flows).
    pub fn model_inputs(&self) -> &ModelInputs {
        &self.inputs
    }

    /// The CO2 line's flows of the last step.
    pub fn co2_flows(&self) -> Co2Flows {
        self.co2_valve.last()
    }

    /// The CO2 mass-flow controller, for fault injection (a stuck valve).
    pub fn co2_valve_mut(&mut self) -> &mut Co2Valve {
        &mut self.co2_valve
    }

    /// Totals since the end of the warm-up.
    pub fn totals(&self) -> &Totals {
        &self.totals
    }
}

#[cfg(test)]
#[path = "sim_tests.rs"]
mod tests;

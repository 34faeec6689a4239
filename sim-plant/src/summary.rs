//! `simulate`: a closed-loop (the PLC's PI) or open-loop run of a scenario, with optional CSV
//! trajectories and a summary of control quality, consumption and speed.
//!
//! Statistics are over the evaluated days only (the warm-up is excluded) and use the 1 s
//! readings of the controlled sensor (pH at S2, as measured) during "active periods": the PLC's
//! activation latch (G > 100 W/m² and pH > setpoint sets it, G < 100 resets it), which the PLC
//! evaluates whoever drives the valve, so open-loop runs are scored over the same rule.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

use crate::actuators::ActuatorConfig;
use crate::model::Site;
use crate::output::OutputFile;
use crate::params::PlantParams;
use crate::plc::{Co2Mode, PlcConfig};
use crate::scenario::{Scenario, ScenarioError};
use crate::sensors::SensorConfig;
use crate::sim::{SimConfig, SimError, Simulation};

/// Errors of a `simulate` run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Unknown scenario.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The simulation could not be built.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A file could not be written.
    #[error("file {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// A bad option value.
    #[error("option {name}: value {value} {reason}")]
    Option {
        /// The option.
        name: &'static str,
        /// Its value.
        value: String,
        /// Why it is rejected.
        reason: &'static str,
    },
}

/// Who drives the CO2 valve in a `simulate` run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// Open loop: CO2 off after the warm-up.
    None,
    /// The PLC's local PI (forced on).
    Pi,
}

/// Options of a `simulate` run.
#[derive(Clone, Debug)]
pub struct SimulateOptions {
    /// Scenario name.
    pub scenario: String,
    /// Evaluated days (the scenario's own when `None`).
    pub days: Option<u32>,
    /// Controller.
    pub controller: ControllerKind,
    /// Seed of all random streams.
    pub seed: u64,
    /// Plant parameters.
    pub params: PlantParams,
    /// PLC settings (`co2_mode` is set from `controller`).
    pub plc: PlcConfig,
    /// Instruments.
    pub sensors: SensorConfig,
    /// Actuators.
    pub actuators: ActuatorConfig,
    /// Trajectory file.
    pub csv: Option<PathBuf>,
    /// Trajectory period, s (1 or 10).
    pub csv_period_s: u32,
    /// Report each finished day on stderr when the run has at least [`PROGRESS_MIN_DAYS`] days.
    pub progress: bool,
}

/// Most evaluated days of one `simulate` run (a year and a leap day).
pub const MAX_DAYS: u32 = 366;

/// Runs of at least this many days report progress (with [`SimulateOptions::progress`]).
pub const PROGRESS_MIN_DAYS: u32 = 7;

impl SimulateOptions {
    /// Defaults: scenario days, seed 1, default parameters and PLC, no CSV.
    pub fn new(scenario: &str, controller: ControllerKind) -> SimulateOptions {
        SimulateOptions {
            scenario: scenario.to_string(),
            days: None,
            controller,
            seed: 1,
            params: PlantParams::default(),
            plc: PlcConfig::default(),
            sensors: SensorConfig::default(),
            actuators: ActuatorConfig::default(),
            csv: None,
            csv_period_s: 10,
            progress: false,
        }
    }
}

/// Control-quality statistics over one span.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PhStats {
    /// Active time, s.
    pub active_s: f64,
    /// Mean measured pH at S2 over active time.
    pub ph_mean: f64,
    /// Standard deviation of it.
    pub ph_sd: f64,
    /// Largest |setpoint − pH| over active time.
    pub max_abs_error: f64,
    /// Fraction of active time with |e| < 0.1.
    pub fraction_within_0_1: f64,
}

#[derive(Clone, Copy, Debug, Default)]
struct PhAccumulator {
    n: f64,
    sum: f64,
    sum_sq: f64,
    max_abs_error: f64,
    within: f64,
}

impl PhAccumulator {
    fn add(&mut self, ph: f64, setpoint: f64) {
        let e = setpoint - ph;
        self.n += 1.0;
        self.sum += ph;
        self.sum_sq += ph * ph;
        self.max_abs_error = self.max_abs_error.max(e.abs());
        if e.abs() < 0.1 {
            self.within += 1.0;
        }
    }

    fn stats(&self) -> PhStats {
        if self.n == 0.0 {
            return PhStats::default();
        }
        let mean = self.sum / self.n;
        let var = (self.sum_sq / self.n - mean * mean).max(0.0);
        PhStats {
            active_s: self.n,
            ph_mean: mean,
            ph_sd: var.sqrt(),
            max_abs_error: self.max_abs_error,
            fraction_within_0_1: self.within / self.n,
        }
    }
}

/// One local day of a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DaySummary {
    /// Local date.
    pub date: String,
    /// pH statistics over the day's active time.
    pub ph: PhStats,
    /// CO2 used, m³.
    pub co2_m3: f64,
    /// Mean delivered CO2 between 11:00 and 15:00 local, L/min.
    pub co2_midday_mean_l_min: f64,
    /// Air used, m³.
    pub air_m3: f64,
    /// Highest measured DO at S2, %.
    pub do_max_percent: f64,
}

/// The result of a `simulate` run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimulateSummary {
    /// Scenario name.
    pub scenario: String,
    /// Evaluated days.
    pub days: u32,
    /// Controller.
    pub controller: ControllerKind,
    /// Seed.
    pub seed: u64,
    /// pH statistics over all active time.
    pub ph: PhStats,
    /// CO2 used, m³.
    pub co2_m3: f64,
    /// Air used, m³.
    pub air_m3: f64,
    /// Highest measured DO at S2, %.
    pub do_max_percent: f64,
    /// Evaporation, mm of depth.
    pub evaporation_mm: f64,
    /// Dilution (make-up and refills), m³.
    pub dilution_m3: f64,
    /// Harvest, m³.
    pub harvest_m3: f64,
    /// Change of the biomass concentration X over the run, %.
    pub biomass_change_percent: f64,
    /// Change of the biomass mass X·V over the run (harvest removes mass), %.
    pub biomass_mass_change_percent: f64,
    /// Per local day.
    pub per_day: Vec<DaySummary>,
    /// Wall time of the warm-up, s.
    pub warm_up_wall_s: f64,
    /// Wall time of the evaluated days, s.
    pub wall_s: f64,
    /// Simulated seconds / wall seconds over the evaluated days.
    pub real_time_factor: f64,
}

const CSV_HEADER: [&str; 21] = [
    "time_utc",
    "local_hour",
    "g_true_w_m2",
    "g_meas_w_m2",
    "ph_s1_meas",
    "ph_s2_meas",
    "ph_s2_true",
    "do_s1_meas_percent",
    "do_s2_meas_percent",
    "do_s2_true_percent",
    "t_culture_c",
    "co2_setpoint_l_min",
    "co2_delivered_l_min",
    "air_delivered_l_min",
    "dilution_l_min",
    "harvest_l_min",
    "depth_m",
    "biomass_g_m3",
    "loop_active",
    "local_control",
    "co2_interlock",
];

fn csv_row(sim: &Simulation) -> Vec<String> {
    let r = sim.readings();
    let w = sim.weather();
    let t = sim.truth();
    let out = sim.plc_outputs();
    let inputs = sim.model_inputs();
    let f = |v: f64| format!("{v:.6}");
    vec![
        sim.time().utc.to_rfc3339(),
        format!("{:.5}", sim.time().local_hour()),
        f(w.global_irradiance_w_m2),
        f(r.irradiance_w_m2.value),
        f(r.ph_s1.value),
        f(r.ph_s2.value),
        f(t.ph(Site::S2)),
        f(r.do_s1_percent.value),
        f(r.do_s2_percent.value),
        f(t.dissolved_oxygen_percent(Site::S2)),
        f(t.culture_temperature_c()),
        f(out.co2_setpoint_l_min),
        f(inputs.co2_flow_l_min),
        f(inputs.air_flow_l_min),
        f(inputs.dilution_flow_l_min),
        f(inputs.harvest_flow_l_min),
        f(t.depth_m()),
        f(t.biomass_g_m3()),
        u8::from(out.loop_active).to_string(),
        u8::from(out.local_control).to_string(),
        u8::from(out.co2_interlock).to_string(),
    ]
}

struct DayAccumulator {
    date: chrono::NaiveDate,
    ph: PhAccumulator,
    co2_m3: f64,
    air_m3: f64,
    midday_co2_sum: f64,
    midday_n: f64,
    do_max: f64,
}

impl DayAccumulator {
    fn new(date: chrono::NaiveDate) -> DayAccumulator {
        DayAccumulator {
            date,
            ph: PhAccumulator::default(),
            co2_m3: 0.0,
            air_m3: 0.0,
            midday_co2_sum: 0.0,
            midday_n: 0.0,
            do_max: 0.0,
        }
    }

    fn finish(&self) -> DaySummary {
        DaySummary {
            date: self.date.to_string(),
            ph: self.ph.stats(),
            co2_m3: self.co2_m3,
            co2_midday_mean_l_min: if self.midday_n > 0.0 {
                self.midday_co2_sum / self.midday_n
            } else {
                0.0
            },
            air_m3: self.air_m3,
            do_max_percent: self.do_max,
        }
    }
}

/// Runs `options`; writes the trajectory CSV when asked.
pub fn run_simulate(options: &SimulateOptions) -> Result<SimulateSummary, RunError> {
    if options.csv_period_s != 1 && options.csv_period_s != 10 {
        return Err(RunError::Option {
            name: "--csv-period",
            value: options.csv_period_s.to_string(),
            reason: "must be 1 or 10",
        });
    }
    let scenario = Scenario::by_name(&options.scenario)?;
    let mut config = SimConfig::new(scenario, options.params.clone());
    if let Some(days) = options.days {
        config.days = days;
    }
    if !(1..=MAX_DAYS).contains(&config.days) {
        return Err(RunError::Option {
            name: "--days",
            value: config.days.to_string(),
            reason: "must be in 1..=366",
        });
    }
    config.seed = options.seed;
    config.plc = options.plc;
    config.sensors = options.sensors;
    config.actuators = options.actuators;
    config.plc.co2_mode = match options.controller {
        ControllerKind::None => Co2Mode::Off,
        ControllerKind::Pi => Co2Mode::Local,
    };
    let setpoint = config.plc.ph_setpoint;
    let area_m2 = config.params.geometry.surface_area_m2;
    let days = config.days;
    let warm_up_start = Instant::now();
    let mut sim = Simulation::new(config)?;
    let warm_up_wall_s = warm_up_start.elapsed().as_secs_f64();

    let mut writer = match &options.csv {
        Some(path) => {
            let io = |e: csv::Error| RunError::Io {
                path: path.display().to_string(),
                message: e.to_string(),
            };
            let file = OutputFile::create(path).map_err(|e| RunError::Io {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
            let mut w = csv::Writer::from_writer(file);
            w.write_record(CSV_HEADER).map_err(io)?;
            Some((w, path.clone()))
        }
        None => None,
    };

    let x0 = sim.truth().biomass_g_m3();
    let mass0 = x0 * sim.truth().volume_m3();
    let mut all = PhAccumulator::default();
    let mut do_max = 0.0f64;
    let mut per_day: Vec<DaySummary> = Vec::new();
    let mut day = DayAccumulator::new(sim.local_time().date());
    let mut step_index: u64 = 0;
    let start = Instant::now();
    while !sim.is_finished() {
        sim.step();
        step_index += 1;
        // The sample at 00:00:00 closes the previous day.
        let sample_day = sim.previous_local_time().date();
        if sample_day != day.date {
            per_day.push(day.finish());
            day = DayAccumulator::new(sample_day);
            if options.progress && days >= PROGRESS_MIN_DAYS {
                eprintln!(
                    "simulate: day {}/{days} done, {:.0} s",
                    per_day.len(),
                    start.elapsed().as_secs_f64()
                );
            }
        }
        let r = sim.readings();
        let out = sim.plc_outputs();
        let inputs = sim.model_inputs();
        day.co2_m3 += inputs.co2_flow_l_min / 60_000.0;
        day.air_m3 += inputs.air_flow_l_min / 60_000.0;
        let hour = sim.local_hour();
        if (11.0..15.0).contains(&hour) {
            day.midday_co2_sum += inputs.co2_flow_l_min;
            day.midday_n += 1.0;
        }
        if let Some(o) = r.do_s2_percent.usable() {
            do_max = do_max.max(o);
            day.do_max = day.do_max.max(o);
        }
        if out.loop_active {
            if let Some(ph) = r.ph_s2.usable() {
                all.add(ph, setpoint);
                day.ph.add(ph, setpoint);
            }
        }
        if let Some((w, path)) = writer.as_mut() {
            if step_index % u64::from(options.csv_period_s) == 0 {
                w.write_record(csv_row(&sim)).map_err(|e| RunError::Io {
                    path: path.display().to_string(),
                    message: e.to_string(),
                })?;
            }
        }
    }
    let wall_s = start.elapsed().as_secs_f64();
    per_day.push(day.finish());
    if let Some((w, path)) = writer {
        let io = |message: String| RunError::Io {
            path: path.display().to_string(),
            message,
        };
        let file = w.into_inner().map_err(|e| io(e.error().to_string()))?;
        file.commit().map_err(|e| io(e.to_string()))?;
    }
    let totals = *sim.totals();
    let x1 = sim.truth().biomass_g_m3();
    let mass1 = x1 * sim.truth().volume_m3();
    Ok(SimulateSummary {
        scenario: options.scenario.clone(),
        days,
        controller: options.controller,
        seed: options.seed,
        ph: all.stats(),
        co2_m3: totals.co2_m3,
        air_m3: totals.air_m3,
        do_max_percent: do_max,
        evaporation_mm: totals.evaporation_m3 / area_m2 * 1000.0,
        dilution_m3: totals.dilution_m3,
        harvest_m3: totals.harvest_m3,
        biomass_change_percent: 100.0 * (x1 / x0 - 1.0),
        biomass_mass_change_percent: 100.0 * (mass1 / mass0 - 1.0),
        per_day,
        warm_up_wall_s,
        wall_s,
        real_time_factor: totals.elapsed_s / wall_s.max(1e-9),
    })
}

/// Writes the summary as human-readable text.
pub fn write_text(summary: &SimulateSummary, out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(
        out,
        "scenario {} ({} d, controller {:?}, seed {})",
        summary.scenario, summary.days, summary.controller, summary.seed
    )?;
    let p = &summary.ph;
    writeln!(
        out,
        "pH at S2 over {:.2} h active: mean {:.3}, sd {:.3}, max |e| {:.3}, |e| < 0.1 for {:.1} %",
        p.active_s / 3600.0,
        p.ph_mean,
        p.ph_sd,
        p.max_abs_error,
        100.0 * p.fraction_within_0_1
    )?;
    writeln!(
        out,
        "CO2 {:.3} m3, air {:.1} m3, DO max {:.1} %",
        summary.co2_m3, summary.air_m3, summary.do_max_percent
    )?;
    writeln!(
        out,
        "evaporation {:.2} mm, dilution {:.3} m3, harvest {:.3} m3, biomass {:+.1} % (mass {:+.1} %)",
        summary.evaporation_mm, summary.dilution_m3, summary.harvest_m3, summary.biomass_change_percent, summary.biomass_mass_change_percent
    )?;
    for d in &summary.per_day {
        writeln!(
            out,
            "  {}: pH mean {:.3} sd {:.3} max|e| {:.3} within {:.1} %, CO2 {:.3} m3 (11-15 h {:.2} L/min), air {:.1} m3, DO max {:.1} %",
            d.date,
            d.ph.ph_mean,
            d.ph.ph_sd,
            d.ph.max_abs_error,
            100.0 * d.ph.fraction_within_0_1,
            d.co2_m3,
            d.co2_midday_mean_l_min,
            d.air_m3,
            d.do_max_percent
        )?;
    }
    writeln!(
        out,
        "wall {:.3} s (warm-up {:.3} s), real-time factor {:.0}",
        summary.wall_s, summary.warm_up_wall_s, summary.real_time_factor
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ph_accumulator_statistics() {
        let values = [7.95, 8.0, 8.15, 8.25];
        let mut acc = PhAccumulator::default();
        for ph in values {
            acc.add(ph, 8.0);
        }
        let s = acc.stats();
        assert!((s.ph_mean - 8.0875).abs() < 1e-12);
        assert!((s.max_abs_error - 0.25).abs() < 1e-9);
        assert!((s.fraction_within_0_1 - 0.5).abs() < 1e-12);
        let expected_sd =
            (values.iter().map(|v| (v - 8.0875f64).powi(2)).sum::<f64>() / 4.0).sqrt();
        assert!((s.ph_sd - expected_sd).abs() < 1e-9);
        assert_eq!(PhAccumulator::default().stats(), PhStats::default());
    }

    #[test]
    fn bad_options_are_rejected() {
        let mut options = SimulateOptions::new("june-21", ControllerKind::Pi);
        options.csv_period_s = 5;
        assert_eq!(
            run_simulate(&options)
                .err()
                .map(|e| e.to_string())
                .as_deref(),
            Some("option --csv-period: value 5 must be 1 or 10")
        );
        let unknown = SimulateOptions::new("june-31", ControllerKind::Pi);
        let message = run_simulate(&unknown)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            message.contains("june-31") && message.contains("june-21"),
            "{message}"
        );
        for days in [0, MAX_DAYS + 1, u32::MAX] {
            let mut long = SimulateOptions::new("june-21", ControllerKind::Pi);
            long.days = Some(days);
            assert_eq!(
                run_simulate(&long).err().map(|e| e.to_string()),
                Some(format!("option --days: value {days} must be in 1..=366"))
            );
        }
    }
}

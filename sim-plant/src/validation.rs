//! `replay`: open-loop validation of the model against measured plant data (§8.7, §14).
//!
//! The model is driven at 1 s by the measured weather (G, T_air, RH, wind, and the measured
//! culture temperature as option-A forcing), the measured CO2 and air flows (through the gas-line
//! delays of the actuator config: the meters sit before the lines) and the pump states: the
//! dilution pump at the actuator config's flow; the harvest pump, while its logged flag is on,
//! at the flow that keeps the model depth on the logged depth (the flag does not give the flow:
//! logged pulses of 2–24 min remove 3–4 mm each). No PLC, no controller, no sensor noise.
//!
//! Initial conditions (documented choice): at the first instant of the file the model starts
//! from the measured pH (C_T from the charge balance with the parameter set's A₀, which stays a
//! calibration knob), the measured DO, depth, biomass X and culture temperature; no warm-up.
//! Scoring: at every logged minute, the model's true pH and DO at S2 (the controlled sensor)
//! against the logged values; bias = model − measured; per day (the file's `day`) and overall.

use std::collections::VecDeque;
use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use chrono::NaiveDate;
use serde::Serialize;

use crate::actuators::ActuatorConfig;
use crate::model::{ModelError, ModelInputs, Raceway, Site};
use crate::params::PlantParams;
use crate::weather::replay::{ReplayData, ReplayError, ReplayWeather};
use crate::weather::WeatherSource;

/// Local date given to day 0 of a replay file (the data are mid-July, §5; summer time).
pub const REPLAY_FIRST_DATE: (i32, u32, u32) = (2023, 7, 15);

/// Time constant of the depth tracking of the harvest flow, min.
const HARVEST_TRACKING_TAU_MIN: f64 = 1.0;

/// Errors of a replay run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayRunError {
    /// The data file is missing or malformed.
    #[error(transparent)]
    Data(#[from] ReplayError),
    /// The model rejected its parameters or the measured initial state.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The trajectory file could not be written.
    #[error("replay trajectory: {0}")]
    Trajectory(String),
}

/// Error statistics of one span.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct FitStats {
    /// Compared minutes.
    pub samples: usize,
    /// RMSE of pH at S2.
    pub ph_rmse: f64,
    /// Mean of model − measured pH.
    pub ph_bias: f64,
    /// RMSE of DO at S2, % sat.
    pub do_rmse_percent: f64,
    /// Mean of model − measured DO, % sat.
    pub do_bias_percent: f64,
    /// Mean measured pH.
    pub ph_measured_mean: f64,
    /// Mean measured DO, %.
    pub do_measured_mean_percent: f64,
}

#[derive(Clone, Copy, Debug, Default)]
struct FitAccumulator {
    n: usize,
    ph_sq: f64,
    ph_sum: f64,
    do_sq: f64,
    do_sum: f64,
    ph_meas: f64,
    do_meas: f64,
}

impl FitAccumulator {
    fn add(&mut self, ph_model: f64, ph_measured: f64, do_model: f64, do_measured: f64) {
        let (dp, dd) = (ph_model - ph_measured, do_model - do_measured);
        self.n += 1;
        self.ph_sq += dp * dp;
        self.ph_sum += dp;
        self.do_sq += dd * dd;
        self.do_sum += dd;
        self.ph_meas += ph_measured;
        self.do_meas += do_measured;
    }

    fn stats(&self) -> FitStats {
        if self.n == 0 {
            return FitStats::default();
        }
        let n = self.n as f64;
        FitStats {
            samples: self.n,
            ph_rmse: (self.ph_sq / n).sqrt(),
            ph_bias: self.ph_sum / n,
            do_rmse_percent: (self.do_sq / n).sqrt(),
            do_bias_percent: self.do_sum / n,
            ph_measured_mean: self.ph_meas / n,
            do_measured_mean_percent: self.do_meas / n,
        }
    }
}

/// The initial state taken from the data.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ReplayInitial {
    /// pH.
    pub ph: f64,
    /// DO, %.
    pub do_percent: f64,
    /// Depth, m.
    pub depth_m: f64,
    /// Biomass, g/m³.
    pub biomass_g_m3: f64,
    /// Culture temperature, °C.
    pub culture_temperature_c: f64,
    /// Alkalinity used (parameter set's A₀), eq/m³.
    pub alkalinity_eq_m3: f64,
}

/// The result of a replay.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReplayResult {
    /// The data file.
    pub file: String,
    /// Initial state.
    pub initial: ReplayInitial,
    /// Per day of the file.
    pub per_day: Vec<FitStats>,
    /// Over the whole file.
    pub overall: FitStats,
    /// Wall time, s.
    pub wall_s: f64,
}

struct LineDelay {
    buffer: VecDeque<f64>,
}

impl LineDelay {
    fn new(delay_s: f64) -> LineDelay {
        // Seconds of an actuator config already validated non-negative and finite.
        let steps = delay_s.round().max(0.0) as usize;
        LineDelay {
            buffer: std::iter::repeat_n(0.0, steps).collect(),
        }
    }

    fn step(&mut self, input: f64) -> f64 {
        self.buffer.push_back(input);
        self.buffer.pop_front().unwrap_or(input)
    }
}

/// Replays the file at `path` open loop with `params` and `actuators`.
/// With `trajectory`, writes one CSV row per logged minute (model and measured pH/DO at S2, the
/// gas flows, G, and model and measured depth and biomass).
pub fn run_replay(
    path: &Path,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    trajectory: Option<&mut dyn Write>,
) -> Result<ReplayResult, ReplayRunError> {
    let (y, m, d) = REPLAY_FIRST_DATE;
    let first_date = NaiveDate::from_ymd_opt(y, m, d).unwrap_or_default();
    let data = Arc::new(ReplayData::from_path(path, first_date)?);
    replay_data(
        data,
        params,
        actuators,
        path.display().to_string(),
        trajectory,
    )
}

/// Replays already loaded data.
pub fn replay_data(
    data: Arc<ReplayData>,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    file: String,
    mut trajectory: Option<&mut dyn Write>,
) -> Result<ReplayResult, ReplayRunError> {
    let io = |e: std::io::Error| ReplayRunError::Trajectory(e.to_string());
    if let Some(out) = trajectory.as_mut() {
        writeln!(out, "minute,ph_model,ph_measured,do_model_percent,do_measured_percent,co2_l_min,air_l_min,g_w_m2,depth_model_m,depth_measured_m,x_model_g_m3,x_measured_g_m3")
            .map_err(io)?;
    }
    let started = std::time::Instant::now();
    let mut weather = ReplayWeather::new(Arc::clone(&data));
    let start = data.start_time();
    let first = data.at(&start);
    let mut p = params.clone();
    p.initial.ph = first.measured.ph;
    p.initial.do_percent = first.measured.dissolved_oxygen_percent;
    p.initial.depth_m = first.measured.depth_m;
    p.initial.biomass_g_m3 = first.measured.biomass_g_m3;
    let initial = ReplayInitial {
        ph: p.initial.ph,
        do_percent: p.initial.do_percent,
        depth_m: p.initial.depth_m,
        biomass_g_m3: p.initial.biomass_g_m3,
        culture_temperature_c: first.measured.culture_temperature_c,
        alkalinity_eq_m3: p.initial.alkalinity_eq_m3,
    };
    let mut raceway = Raceway::new(&p, first.measured.culture_temperature_c)?;
    let mut co2_line = LineDelay::new(actuators.co2_line_delay_s);
    let mut air_line = LineDelay::new(actuators.air_delay_s);
    let total_s = data.end_time().seconds_since(&start).round() as u64;
    let mut per_day: Vec<FitAccumulator> = Vec::new();
    let mut overall = FitAccumulator::default();
    let mut time = start;
    let area_m2 = p.geometry.surface_area_m2;
    for second in 0..total_s {
        let sample = data.at(&time);
        let w = weather.sample(&time);
        let dilution_flow_l_min = if sample.measured.dilution_on {
            actuators.dilution_flow_l_min
        } else {
            0.0
        };
        // Harvest flow while the logged flag is on: whatever keeps the model depth on the logged
        // depth (first-order tracking, τ = 60 s, 0..150 L/min), since the logged flag does not
        // give the flow (pulses of 2–24 min remove 3–4 mm each, some with the make-up pump on).
        let harvest_flow_l_min = if sample.measured.harvest_on {
            let excess_m3 = (raceway.depth_m() - sample.measured.depth_m) * area_m2;
            (excess_m3 * 1000.0 / HARVEST_TRACKING_TAU_MIN + dilution_flow_l_min).clamp(0.0, 150.0)
        } else {
            0.0
        };
        let inputs = ModelInputs {
            co2_flow_l_min: co2_line.step(sample.measured.co2_flow_l_min),
            air_flow_l_min: air_line.step(sample.measured.air_flow_l_min),
            dilution_flow_l_min,
            harvest_flow_l_min,
        };
        raceway.step(1.0, &w, &inputs);
        time.advance(1.0);
        let elapsed = second + 1;
        if elapsed % 60 == 0 {
            let measured = data.at(&time).measured;
            let day = (elapsed / 86_400) as usize;
            let day = if elapsed % 86_400 == 0 {
                day.saturating_sub(1)
            } else {
                day
            };
            if per_day.len() <= day {
                per_day.resize(day + 1, FitAccumulator::default());
            }
            let (ph, dissolved_oxygen) = (
                raceway.ph(Site::S2),
                raceway.dissolved_oxygen_percent(Site::S2),
            );
            per_day[day].add(
                ph,
                measured.ph,
                dissolved_oxygen,
                measured.dissolved_oxygen_percent,
            );
            overall.add(
                ph,
                measured.ph,
                dissolved_oxygen,
                measured.dissolved_oxygen_percent,
            );
            if let Some(out) = trajectory.as_mut() {
                writeln!(
                    out,
                    "{},{ph:.4},{:.4},{dissolved_oxygen:.2},{:.2},{:.3},{:.1},{:.1},{:.5},{:.5},{:.1},{:.1}",
                    elapsed / 60,
                    measured.ph,
                    measured.dissolved_oxygen_percent,
                    sample.measured.co2_flow_l_min,
                    sample.measured.air_flow_l_min,
                    w.global_irradiance_w_m2,
                    raceway.depth_m(),
                    measured.depth_m,
                    raceway.biomass_g_m3(),
                    measured.biomass_g_m3
                )
                .map_err(io)?;
            }
        }
    }
    Ok(ReplayResult {
        file,
        initial,
        per_day: per_day.iter().map(FitAccumulator::stats).collect(),
        overall: overall.stats(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Writes the result as text, with the §14 targets (pH RMSE < 0.10, DO RMSE < 15 %).
pub fn write_text(result: &ReplayResult, out: &mut dyn Write) -> std::io::Result<()> {
    let i = &result.initial;
    writeln!(
        out,
        "replay {}: initial pH {:.3}, DO {:.1} %, depth {:.4} m, X {:.0} g/m3, T {:.2} C, A0 {:.2} eq/m3",
        result.file, i.ph, i.do_percent, i.depth_m, i.biomass_g_m3, i.culture_temperature_c, i.alkalinity_eq_m3
    )?;
    let line = |label: String, s: &FitStats, out: &mut dyn Write| {
        let verdict = |ok: bool| if ok { "PASS" } else { "FAIL" };
        writeln!(
            out,
            "{label:<8} n {:>5}  pH RMSE {:.3} bias {:+.3} [{}]  DO RMSE {:.1} % bias {:+.1} % [{}]  (measured means pH {:.3}, DO {:.1} %)",
            s.samples,
            s.ph_rmse,
            s.ph_bias,
            verdict(s.ph_rmse < 0.10),
            s.do_rmse_percent,
            s.do_bias_percent,
            verdict(s.do_rmse_percent < 15.0),
            s.ph_measured_mean,
            s.do_measured_mean_percent
        )
    };
    for (k, day) in result.per_day.iter().enumerate() {
        line(format!("day {k}"), day, out)?;
    }
    line("overall".to_string(), &result.overall, out)?;
    writeln!(out, "wall {:.2} s", result.wall_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "day,minute,G_global_Wm2,PAR_sensor,Q_air_Lmin,Q_CO2_Lmin,dilution_on,harvest_on,RH_pct,T_air_C,u8_const,wind_ms,X_gL,pH,DO_pct,depth_m,T_culture_C";

    fn night_file(minutes: u32, ph: f64) -> String {
        let mut text = format!("{HEADER}\n");
        for minute in 0..minutes {
            text.push_str(&format!(
                "0,{minute},0,0,0,0,0,0,50,22,-90,1,0.5,{ph},90,0.150,22\n"
            ));
        }
        text
    }

    fn run_text(text: &str) -> Result<ReplayResult, ReplayRunError> {
        let data = Arc::new(ReplayData::from_reader(
            text.as_bytes(),
            NaiveDate::from_ymd_opt(2023, 7, 15).unwrap_or_default(),
        )?);
        replay_data(
            data,
            &PlantParams::default(),
            &ActuatorConfig::default(),
            "test".to_string(),
            None,
        )
    }

    #[test]
    fn fit_statistics() {
        let mut acc = FitAccumulator::default();
        acc.add(8.1, 8.0, 100.0, 110.0);
        acc.add(7.9, 8.0, 100.0, 90.0);
        let s = acc.stats();
        assert!((s.ph_rmse - 0.1).abs() < 1e-12 && s.ph_bias.abs() < 1e-12);
        assert!((s.do_rmse_percent - 10.0).abs() < 1e-12);
        assert_eq!(s.samples, 2);
    }

    #[test]
    fn a_quiet_night_hour_replays_close_to_the_measurements() {
        // One dark hour, no gas: the model starts at the measured state and drifts slowly.
        let result = run_text(&night_file(61, 8.3)).expect("valid data");
        assert_eq!(result.overall.samples, 60);
        assert_eq!(result.initial.ph, 8.3);
        assert!(result.overall.ph_rmse < 0.05, "{:?}", result.overall);
        assert!(
            result.overall.do_rmse_percent < 15.0,
            "{:?}",
            result.overall
        );
    }

    #[test]
    fn default_parameters_pass_the_measured_replay_on_every_day() {
        // The calibration of CALIBRATION.md: the §14 replay targets with the defaults.
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/ifapa-raceway-4days-1min.csv");
        if !path.exists() {
            eprintln!("skipped: {} not found", path.display());
            return;
        }
        let result = run_replay(
            &path,
            &PlantParams::default(),
            &ActuatorConfig::default(),
            None,
        )
        .expect("replay of the shared data");
        assert_eq!(result.per_day.len(), 4);
        for (day, s) in result.per_day.iter().enumerate() {
            assert!(s.ph_rmse < 0.10, "day {day}: {s:?}");
            assert!(s.do_rmse_percent < 15.0, "day {day}: {s:?}");
        }
    }

    #[test]
    fn missing_column_and_malformed_row_are_named() {
        let missing = run_text("day,minute,pH\n0,0,8.0\n")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(missing.contains("missing required column"), "{missing}");
        let mut bad = night_file(3, 8.3);
        bad = bad.replacen("0,1,0,0,0,0,0,0,50", "0,1,0,0,abc,0,0,0,50", 1);
        let malformed = run_text(&bad)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            malformed.contains("line 3")
                && malformed.contains("Q_air_Lmin")
                && malformed.contains("abc"),
            "{malformed}"
        );
    }
}

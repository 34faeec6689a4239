//! `replay`: open-loop validation of the model against measured plant data (§8.7, §14).
//!
//! The model is driven at 1 s by the measured weather (G, T_air, RH, wind, and the measured
//! culture temperature as option-A forcing), the measured CO2 and air flows (through the gas-line
//! delays of the actuator config: the meters sit before the lines) and the pump states: the
//! dilution pump at the actuator config's flow; the harvest pump, while its logged flag is on,
//! at the flow that keeps the model depth on the logged depth (the flag does not give the flow:
//! logged pulses of 2–24 min remove 3–4 mm each). No PLC, no controller, no sensor noise.
//!
//! Initial conditions (documented choice): at the first row of each segment (the data split at
//! gaps of more than `MAX_BRIDGED_GAP_MIN` minutes, `weather::replay`) the model starts from the
//! measured pH (C_T from the charge balance with the parameter set's A₀, which stays a
//! calibration knob), the measured DO, depth, biomass X and culture temperature; no warm-up. A
//! gap is never bridged by interpolated inputs: the next segment starts afresh from its own
//! first row.
//! Scoring: at every later row with logged pH and DO, the model's true pH and DO at S2 (the
//! controlled sensor) against the logged values; bias = model − measured; per day (counted from
//! the file's first day) and overall. The minutes of the file's span that were not scored are
//! counted in [`Coverage`].

use std::collections::VecDeque;
use std::io::Write;
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

use chrono::NaiveDate;
use serde::Serialize;

use crate::actuators::ActuatorConfig;
use crate::assimilate::{assimilate, AssimilateError, Assimilation, TwinOptions, TwinStates};
use crate::estimate::{
    estimate_state, EstimateError, EstimateOptions, EstimatedState, PlantRecord,
};
use crate::model::{ModelError, ModelInputs, Raceway, Site};
use crate::params::PlantParams;
use crate::weather::replay::{MeasuredSignals, ReplayData, ReplayError, ReplayWeather};
use crate::weather::WeatherSource;

/// Local date given to day 0 of a replay file (the data are mid-July, §5; summer time).
pub const REPLAY_FIRST_DATE: (i32, u32, u32) = (2023, 7, 15);

const MINUTES_PER_DAY: f64 = 1440.0;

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
    /// The state estimation failed.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    /// The twin (`--assimilate`) failed.
    #[error(transparent)]
    Assimilate(#[from] AssimilateError),
    /// The estimation window leaves nothing to replay (or holds a single row).
    #[error("replay: the estimation window of {hours} h ({rows} rows) leaves no rows to replay after it, or is too short")]
    Window {
        /// The window, h.
        hours: f64,
        /// Rows in it.
        rows: usize,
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
    /// Initial state (of the first replayed row, after the estimation window).
    pub initial: ReplayInitial,
    /// The culture state estimated on the leading window (`None` without estimation).
    pub estimated: Option<EstimatedState>,
    /// Per day of the file with scored minutes.
    pub per_day: Vec<DayStats>,
    /// Over the whole file.
    pub overall: FitStats,
    /// What was scored and what was left out.
    pub coverage: Coverage,
    /// With `--assimilate`: the twin's forecast errors (`prediction`, keyed by horizon in
    /// minutes) and its run (`twin`); absent otherwise.
    #[serde(flatten)]
    pub assimilation: Option<Assimilation>,
    /// Wall time, s (the twin's included).
    pub wall_s: f64,
}

/// A pure transport delay of a gas line, 1 s resolution.
#[derive(Clone, Debug)]
pub(crate) struct LineDelay {
    buffer: VecDeque<f64>,
}

impl LineDelay {
    pub(crate) fn new(delay_s: f64) -> LineDelay {
        // Seconds of an actuator config already validated non-negative and finite.
        let steps = delay_s.round().max(0.0) as usize;
        LineDelay {
            buffer: std::iter::repeat_n(0.0, steps).collect(),
        }
    }

    pub(crate) fn step(&mut self, input: f64) -> f64 {
        self.buffer.push_back(input);
        self.buffer.pop_front().unwrap_or(input)
    }
}

/// Options of a replay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayOptions {
    /// Leading window, h, on which the culture's state is estimated (`estimate`) and which is
    /// then not scored; 0 = no estimation (the parameter set's A₀ is used).
    pub estimate_window_h: f64,
    /// With the optional scalars to estimate: also run the twin over the span
    /// (`assimilate::assimilate`, from the span's first row on the records as the daemon would
    /// have them) and score its forecasts.
    pub assimilate: Option<TwinStates>,
}

/// The default leading window of the state estimation, h.
pub const DEFAULT_ESTIMATE_WINDOW_H: f64 = 6.0;

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            estimate_window_h: DEFAULT_ESTIMATE_WINDOW_H,
            assimilate: None,
        }
    }
}

impl ReplayOptions {
    /// No estimation: the parameter set's A₀, every minute after the first scored.
    pub fn without_estimation() -> ReplayOptions {
        ReplayOptions {
            estimate_window_h: 0.0,
            assimilate: None,
        }
    }
}

/// The measured file at `path`, its first day dated [`REPLAY_FIRST_DATE`] (what `replay`,
/// `calibrate` and `identify` read).
pub fn read_measured(path: &Path) -> Result<Arc<ReplayData>, ReplayError> {
    let (y, m, d) = REPLAY_FIRST_DATE;
    let first_date = NaiveDate::from_ymd_opt(y, m, d).unwrap_or_default();
    Ok(Arc::new(ReplayData::from_path(path, first_date)?))
}

/// Replays the file at `path` open loop with `params` and `actuators`.
/// With `trajectory`, writes one CSV row per logged minute (model and measured pH/DO at S2, the
/// gas flows, G, and model and measured depth and biomass).
pub fn run_replay(
    path: &Path,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &ReplayOptions,
    trajectory: Option<&mut dyn Write>,
) -> Result<ReplayResult, ReplayRunError> {
    let data = read_measured(path)?;
    let rows = 0..data.len();
    replay_span(
        data,
        rows,
        params,
        actuators,
        options,
        path.display().to_string(),
        trajectory,
    )
}

/// What of the file was scored and what was left out (see the module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Coverage {
    /// Rows read and kept (of the span replayed).
    pub rows: usize,
    /// Segments replayed (the data split at gaps of more than `MAX_BRIDGED_GAP_MIN`).
    pub segments: usize,
    /// Minutes scored.
    pub scored_minutes: usize,
    /// Minutes of the span (first to last row) not scored: the estimation window, gaps, rows
    /// without pH or DO, each segment's starting row.
    pub left_out_minutes: u64,
    /// Of those: the leading window the state was estimated on.
    pub estimation_minutes: u64,
    /// Of those: minutes with no row in the file (dropped rows included).
    pub gap_minutes: u64,
    /// Rows kept for their inputs but not scored (pH or DO missing).
    pub unscored_rows: usize,
    /// Rows dropped because an input was missing (whole file).
    pub dropped_rows: usize,
}

/// Error statistics of one day of the file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DayStats {
    /// Day of the file, counted from its first day (0).
    pub day: u32,
    /// The statistics.
    #[serde(flatten)]
    pub stats: FitStats,
}

/// The rows `rows` of `data` as the daemon would record them (see `estimate::PlantRecord`):
/// the dilution flag becomes the actuator config's dilution flow; a row without pH or DO has
/// neither reading.
pub fn plant_records(
    data: &ReplayData,
    rows: Range<usize>,
    actuators: &ActuatorConfig,
) -> Vec<PlantRecord> {
    rows.map(|i| {
        let minute = data.row_minutes(i);
        let s = data.at_minutes(minute);
        let scored = data.row_scored(i);
        PlantRecord {
            time_s: minute * 60.0,
            ph: scored.then_some(s.measured.ph),
            do_percent: scored.then_some(s.measured.dissolved_oxygen_percent),
            culture_temperature_c: s.measured.culture_temperature_c,
            global_irradiance_w_m2: s.weather.global_irradiance_w_m2,
            air_flow_l_min: s.measured.air_flow_l_min,
            dilution_flow_l_min: if s.measured.dilution_on {
                actuators.dilution_flow_l_min
            } else {
                0.0
            },
            co2_flow_l_min: s.measured.co2_flow_l_min,
        }
    })
    .collect()
}

/// Replays the whole of already loaded data (see [`replay_span`]).
pub fn replay_data(
    data: Arc<ReplayData>,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &ReplayOptions,
    file: String,
    trajectory: Option<&mut dyn Write>,
) -> Result<ReplayResult, ReplayRunError> {
    let rows = 0..data.len();
    replay_span(data, rows, params, actuators, options, file, trajectory)
}

/// Replays the rows `span` of `data`: with an estimation window, the culture's state is first
/// estimated on the window's rows (`estimate::estimate_state`, depth and biomass from the
/// window's first row) and the replay starts at the window's last row; then each segment (see
/// `ReplayData::segments`) from the measured state at its first row, open loop, scored at every
/// later row with logged pH and DO.
pub fn replay_span(
    data: Arc<ReplayData>,
    span: Range<usize>,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &ReplayOptions,
    file: String,
    mut trajectory: Option<&mut dyn Write>,
) -> Result<ReplayResult, ReplayRunError> {
    let io = |e: std::io::Error| ReplayRunError::Trajectory(e.to_string());
    let window_h = options.estimate_window_h;
    if !(window_h.is_finite() && (0.0..=72.0).contains(&window_h)) {
        return Err(ReplayRunError::Option {
            name: "--estimate-window-h",
            value: window_h.to_string(),
            reason: "must be in [0, 72]",
        });
    }
    if let Some(out) = trajectory.as_mut() {
        writeln!(out, "minute,ph_model,ph_measured,do_model_percent,do_measured_percent,co2_l_min,air_l_min,g_w_m2,depth_model_m,depth_measured_m,x_model_g_m3,x_measured_g_m3")
            .map_err(io)?;
    }
    let started = std::time::Instant::now();
    let span = span.start.min(data.len())..span.end.min(data.len());
    if span.is_empty() {
        return Err(ReplayRunError::Data(ReplayError::Empty));
    }
    let mut segments: Vec<Range<usize>> = data
        .segments()
        .into_iter()
        .filter_map(|s| {
            let start = s.start.max(span.start);
            let end = s.end.min(span.end);
            let first = (start..end).find(|&k| data.row_scored(k))?;
            (end - first >= 2).then_some(first..end)
        })
        .collect();
    let mut p = params.clone();
    let mut estimated = None;
    let mut estimation_minutes = 0u64;
    if window_h > 0.0 {
        let Some(first_segment) = segments.first().cloned() else {
            return Err(ReplayRunError::Data(ReplayError::Empty));
        };
        let t0 = data.row_minutes(first_segment.start);
        let window_end = (first_segment.start..first_segment.end)
            .find(|&k| data.row_minutes(k) > t0 + window_h * 60.0)
            .unwrap_or(first_segment.end);
        // The replay starts at the window's last row with pH and DO.
        let Some(last) = (first_segment.start..window_end)
            .rev()
            .find(|&k| data.row_scored(k))
            .filter(|&k| k > first_segment.start && first_segment.end - k >= 2)
        else {
            return Err(ReplayRunError::Window {
                hours: window_h,
                rows: window_end - first_segment.start,
            });
        };
        let first = data.at_minutes(t0);
        let estimate_options = EstimateOptions {
            depth_m: first.measured.depth_m,
            biomass_g_m3: first.measured.biomass_g_m3,
            ..EstimateOptions::from_params(params)
        };
        let records = plant_records(&data, first_segment.start..last + 1, actuators);
        let state = estimate_state(&records, params, actuators, &estimate_options)?;
        p.initial.alkalinity_eq_m3 = state.alkalinity_eq_m3;
        estimated = Some(state);
        estimation_minutes = (data.row_minutes(last) - t0).round() as u64;
        segments[0] = last..first_segment.end;
    }
    let first_row = segments.first().map_or(span.start, |s| s.start);
    let first = data.at_minutes(data.row_minutes(first_row));
    let initial = ReplayInitial {
        ph: first.measured.ph,
        do_percent: first.measured.dissolved_oxygen_percent,
        depth_m: first.measured.depth_m,
        biomass_g_m3: first.measured.biomass_g_m3,
        culture_temperature_c: first.measured.culture_temperature_c,
        alkalinity_eq_m3: p.initial.alkalinity_eq_m3,
    };
    let mut per_day: Vec<FitAccumulator> = Vec::new();
    let mut overall = FitAccumulator::default();
    for segment in &segments {
        let mut score =
            |minute: f64, ph: f64, dissolved_oxygen: f64, measured: &MeasuredSignals| {
                let day = (minute / MINUTES_PER_DAY).floor().max(0.0) as usize;
                if per_day.len() <= day {
                    per_day.resize(day + 1, FitAccumulator::default());
                }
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
            };
        run_segment(
            &data,
            segment.clone(),
            &p,
            actuators,
            &mut score,
            trajectory.as_mut().map(|t| &mut **t as &mut dyn Write),
        )?;
    }
    let first_minute = data.row_minutes(span.start);
    let last_minute = data.row_minutes(span.end - 1);
    let span_minutes = (last_minute - first_minute).round() as u64 + 1;
    let gap_minutes = (span.start..span.end - 1)
        .map(|k| {
            (data.row_minutes(k + 1) - data.row_minutes(k) - 1.0)
                .max(0.0)
                .round() as u64
        })
        .sum();
    let coverage = Coverage {
        rows: span.len(),
        segments: segments.len(),
        scored_minutes: overall.n,
        left_out_minutes: span_minutes.saturating_sub(overall.n as u64),
        estimation_minutes,
        gap_minutes,
        unscored_rows: span.clone().filter(|&k| !data.row_scored(k)).count(),
        dropped_rows: data.dropped_rows(),
    };
    let assimilation = if let Some(states) = options.assimilate {
        let records = plant_records(&data, span.clone(), actuators);
        let first = data.at_minutes(data.row_minutes(span.start));
        let twin_options = TwinOptions {
            depth_m: first.measured.depth_m,
            biomass_g_m3: first.measured.biomass_g_m3,
            states,
            ..TwinOptions::from_params(params)
        };
        Some(assimilate(&records, params, actuators, &twin_options)?)
    } else {
        None
    };
    Ok(ReplayResult {
        file,
        initial,
        estimated,
        assimilation,
        per_day: per_day
            .iter()
            .enumerate()
            .filter(|(_, a)| a.n > 0)
            .map(|(day, a)| DayStats {
                day: day as u32,
                stats: a.stats(),
            })
            .collect(),
        overall: overall.stats(),
        coverage,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Replays the rows `rows` of `data` open loop from the measured state at the first row (C_T
/// from the charge balance at `params.initial.alkalinity_eq_m3`); calls `score` at every later
/// row with logged pH and DO with the row's minute, the model's pH and DO at S2 and the row's
/// measurements. Returns the model at the last row.
fn run_segment(
    data: &Arc<ReplayData>,
    rows: Range<usize>,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    score: &mut dyn FnMut(f64, f64, f64, &MeasuredSignals),
    mut trajectory: Option<&mut dyn Write>,
) -> Result<Raceway, ReplayRunError> {
    let io = |e: std::io::Error| ReplayRunError::Trajectory(e.to_string());
    let start_minute = data.row_minutes(rows.start);
    let first = data.at_minutes(start_minute);
    let mut p = params.clone();
    p.initial.ph = first.measured.ph;
    p.initial.do_percent = first.measured.dissolved_oxygen_percent;
    p.initial.depth_m = first.measured.depth_m;
    p.initial.biomass_g_m3 = first.measured.biomass_g_m3;
    let mut raceway = Raceway::new(&p, first.measured.culture_temperature_c)?;
    let mut weather = ReplayWeather::new(Arc::clone(data));
    let mut co2_line = LineDelay::new(actuators.co2_line_delay_s);
    let mut air_line = LineDelay::new(actuators.air_delay_s);
    let area_m2 = p.geometry.surface_area_m2;
    let mut time = data.start_time().plus_seconds(start_minute * 60.0);
    let mut elapsed_s = (start_minute * 60.0).round() as u64;
    for row in rows.start + 1..rows.end {
        let row_minute = data.row_minutes(row);
        let row_s = (row_minute * 60.0).round() as u64;
        while elapsed_s < row_s {
            let sample = data.at(&time);
            let w = weather.sample(&time);
            let dilution_flow_l_min = if sample.measured.dilution_on {
                actuators.dilution_flow_l_min
            } else {
                0.0
            };
            // Harvest flow while the logged flag is on: whatever keeps the model depth on the
            // logged depth (first-order tracking, τ = 60 s, 0..150 L/min), since the logged flag
            // does not give the flow (pulses of 2–24 min remove 3–4 mm each, some with the
            // make-up pump on).
            let harvest_flow_l_min = if sample.measured.harvest_on {
                let excess_m3 = (raceway.depth_m() - sample.measured.depth_m) * area_m2;
                (excess_m3 * 1000.0 / HARVEST_TRACKING_TAU_MIN + dilution_flow_l_min)
                    .clamp(0.0, 150.0)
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
            elapsed_s += 1;
        }
        if !data.row_scored(row) {
            continue;
        }
        let sample = data.at_minutes(row_minute);
        let measured = sample.measured;
        let (ph, dissolved_oxygen) = (
            raceway.ph(Site::S2),
            raceway.dissolved_oxygen_percent(Site::S2),
        );
        score(row_minute, ph, dissolved_oxygen, &measured);
        if let Some(out) = trajectory.as_mut() {
            writeln!(
                out,
                "{},{ph:.4},{:.4},{dissolved_oxygen:.2},{:.2},{:.3},{:.1},{:.1},{:.5},{:.5},{:.1},{:.1}",
                row_minute,
                measured.ph,
                measured.dissolved_oxygen_percent,
                measured.co2_flow_l_min,
                measured.air_flow_l_min,
                sample.weather.global_irradiance_w_m2,
                raceway.depth_m(),
                measured.depth_m,
                raceway.biomass_g_m3(),
                measured.biomass_g_m3
            )
            .map_err(io)?;
        }
    }
    Ok(raceway)
}

/// Writes the result as text, with the §14 targets (pH RMSE < 0.10, DO RMSE < 15 %).
pub fn write_text(result: &ReplayResult, out: &mut dyn Write) -> std::io::Result<()> {
    let i = &result.initial;
    writeln!(
        out,
        "replay {}: initial pH {:.3}, DO {:.1} %, depth {:.4} m, X {:.0} g/m3, T {:.2} C, A0 {:.2} eq/m3",
        result.file, i.ph, i.do_percent, i.depth_m, i.biomass_g_m3, i.culture_temperature_c, i.alkalinity_eq_m3
    )?;
    if let Some(e) = &result.estimated {
        writeln!(
            out,
            "estimated on the leading {:.0} min: A {:.2} eq/m3, DIC {:.2} mol/m3 at its end (window pH RMSE {:.3}, DO RMSE {:.1} %, {} model runs)",
            e.window_minutes, e.alkalinity_eq_m3, e.dic_mol_m3, e.window_ph_rmse, e.window_do_rmse_percent, e.evaluations
        )?;
    }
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
    for day in &result.per_day {
        line(format!("day {}", day.day), &day.stats, out)?;
    }
    line("overall".to_string(), &result.overall, out)?;
    let c = &result.coverage;
    writeln!(
        out,
        "scored {} min in {} segment(s); left out of scoring {} min (estimation window {} min, gaps {} min, rows without pH/DO {}, rows dropped for a missing input {})",
        c.scored_minutes, c.segments, c.left_out_minutes, c.estimation_minutes, c.gap_minutes, c.unscored_rows, c.dropped_rows
    )?;
    if let Some(a) = &result.assimilation {
        let t = &a.twin;
        let e = &t.final_estimate;
        writeln!(
            out,
            "twin ({}): {} updates, {} forecasts, {} segment(s); at the end A {:.2} +- {:.2} eq/m3, DIC {:.2} mol/m3, activity {:.2} +- {:.2}; one update ahead pH RMSE {:.4}, DO RMSE {:.2} %; twin wall {:.2} s",
            t.method, t.updates, t.forecasts, t.segments, e.alkalinity_eq_m3, e.alkalinity_sd_eq_m3, e.dic_mol_m3, e.activity, e.activity_sd, t.innovation_ph_rmse, t.innovation_do_rmse_percent, t.wall_s
        )?;
        writeln!(
            out,
            "prediction  horizon      n   pH RMSE  pH bias  DO RMSE  DO bias   persistence pH RMSE  DO RMSE"
        )?;
        for h in a.prediction.values() {
            writeln!(
                out,
                "            {:>4} min {:>6}   {:.4}  {:+.4}  {:>5.2} %  {:+.2} %   {:>19.4}  {:>5.2} %",
                h.horizon_min,
                h.samples,
                h.ph_rmse,
                h.ph_bias,
                h.do_rmse_percent,
                h.do_bias_percent,
                h.persistence_ph_rmse,
                h.persistence_do_rmse_percent
            )?;
        }
    }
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
            &ReplayOptions::without_estimation(),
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
            &ReplayOptions::without_estimation(),
            None,
        )
        .expect("replay of the shared data");
        assert_eq!(result.per_day.len(), 4);
        for (day, s) in result.per_day.iter().enumerate() {
            assert_eq!(s.day as usize, day);
            assert!(s.stats.ph_rmse < 0.10, "day {day}: {s:?}");
            assert!(s.stats.do_rmse_percent < 15.0, "day {day}: {s:?}");
        }
        assert_eq!(result.coverage.left_out_minutes, 1, "{:?}", result.coverage);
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

    /// A file of `days` days of a calm night-and-day pattern, `day` numbered from `first_day`.
    fn day_file(first_day: u32, days: u32) -> String {
        let mut text = format!("{HEADER}\n");
        for day in 0..days {
            for minute in 0..1440u32 {
                let hour = f64::from(minute) / 60.0;
                let g = if (7.0..21.0).contains(&hour) {
                    800.0 * (std::f64::consts::PI * (hour - 7.0) / 14.0).sin()
                } else {
                    0.0
                };
                let co2 = if g > 400.0 { 2.0 } else { 0.0 };
                text.push_str(&format!(
                    "{},{minute},{g:.1},0,200,{co2},0,0,50,25,-90,1,0.55,{:.3},{:.1},0.150,25\n",
                    first_day + day,
                    8.2 + 0.1 * (g / 800.0),
                    90.0 + 0.1 * g
                ));
            }
        }
        text
    }

    #[test]
    fn a_file_numbered_from_day_4_replays_exactly_as_from_day_0() {
        let from_zero = run_text(&day_file(0, 2)).expect("day 0 file");
        let from_four = run_text(&day_file(4, 2)).expect("day 4 file");
        assert_eq!(from_four.per_day.len(), 2, "{:?}", from_four.per_day);
        assert_eq!(from_zero.per_day, from_four.per_day);
        assert_eq!(from_zero.overall, from_four.overall);
        assert_eq!(from_zero.coverage, from_four.coverage);
        assert_eq!(from_four.overall.samples, 2 * 1440 - 1);
    }

    /// Removes the rows of `text` whose (day, minute) satisfy `drop`.
    fn without_rows(text: &str, drop: impl Fn(u32, u32) -> bool) -> String {
        text.lines()
            .filter(|line| {
                let mut f = line.split(',');
                let (Some(Ok(day)), Some(Ok(minute))) = (
                    f.next().map(str::parse::<u32>),
                    f.next().map(str::parse::<u32>),
                ) else {
                    return true;
                };
                !drop(day, minute)
            })
            .map(|l| format!("{l}\n"))
            .collect()
    }

    #[test]
    fn a_two_hour_gap_is_left_out_and_counted_not_interpolated() {
        let full = day_file(0, 1);
        let gap = without_rows(&full, |_, m| (600..720).contains(&m));
        let result = run_text(&gap).expect("file with a gap");
        let c = result.coverage;
        assert_eq!(c.gap_minutes, 120, "{c:?}");
        assert_eq!(c.segments, 2, "{c:?}");
        // 1440 rows − 120 missing = 1320 rows; each segment's first row is its initial state.
        assert_eq!(result.overall.samples, 1320 - 2, "{c:?}");
        assert_eq!(c.scored_minutes, result.overall.samples);
        assert_eq!(c.left_out_minutes, 122, "{c:?}");
        let mut text = Vec::new();
        write_text(&result, &mut text).expect("text");
        let text = String::from_utf8(text).unwrap_or_default();
        assert!(
            text.contains("left out of scoring 122 min (estimation window 0 min, gaps 120 min"),
            "{text}"
        );
        let json = serde_json::to_value(&result).unwrap_or_default();
        assert_eq!(json["coverage"]["left_out_minutes"], 122);
        assert_eq!(json["per_day"][0]["ph_rmse"], result.overall.ph_rmse);
        // A short hole (3 min) is bridged: one segment, its minutes not scored.
        let hole = without_rows(&full, |_, m| (600..603).contains(&m));
        let bridged = run_text(&hole).expect("file with a hole");
        assert_eq!(bridged.coverage.segments, 1);
        assert_eq!(bridged.coverage.gap_minutes, 3);
        assert_eq!(bridged.overall.samples, 1440 - 3 - 1);
    }

    #[test]
    fn a_missing_day_is_not_scored_and_the_days_keep_their_numbers() {
        let gap = without_rows(&day_file(0, 3), |d, _| d == 1);
        let result = run_text(&gap).expect("file without day 1");
        let days: Vec<u32> = result.per_day.iter().map(|d| d.day).collect();
        assert_eq!(days, vec![0, 2]);
        assert_eq!(result.coverage.gap_minutes, 1440);
        assert_eq!(result.overall.samples, 2 * 1440 - 2);
    }

    #[test]
    fn logged_missing_values_are_excluded_and_counted() {
        let full = night_file(61, 8.3);
        // pH missing on line 12 (minute 10), DO "NaN" on line 22 (minute 20): kept, not scored;
        // an empty air flow on line 32 (minute 30): the row is dropped.
        let text = full
            .replacen(
                "0,10,0,0,0,0,0,0,50,22,-90,1,0.5,8.3,",
                "0,10,0,0,0,0,0,0,50,22,-90,1,0.5,,",
                1,
            )
            .replacen(
                "0.5,8.3,90,0.150,22\n0,21,",
                "0.5,8.3,NaN,0.150,22\n0,21,",
                1,
            )
            .replacen("0,30,0,0,0,", "0,30,0,0,,", 1);
        let result = run_text(&text).expect("valid data");
        let c = result.coverage;
        assert_eq!(
            (c.unscored_rows, c.dropped_rows, c.gap_minutes),
            (2, 1, 1),
            "{c:?}"
        );
        assert_eq!(result.overall.samples, 60 - 3);
        assert_eq!(c.left_out_minutes, 4);
    }

    #[test]
    fn the_leading_window_is_estimated_on_and_left_out_of_scoring() {
        let data = Arc::new(
            ReplayData::from_reader(
                day_file(0, 1).as_bytes(),
                NaiveDate::from_ymd_opt(2023, 7, 15).unwrap_or_default(),
            )
            .expect("day file"),
        );
        let result = replay_data(
            data,
            &PlantParams::default(),
            &ActuatorConfig::default(),
            &ReplayOptions::default(),
            "test".to_string(),
            None,
        )
        .expect("replay with estimation");
        let e = result.estimated.expect("an estimate");
        assert!((3.0..=25.0).contains(&e.alkalinity_eq_m3), "{e:?}");
        assert_eq!(result.initial.alkalinity_eq_m3, e.alkalinity_eq_m3);
        assert_eq!(e.window_minutes, 360.0);
        assert_eq!(result.coverage.estimation_minutes, 360);
        assert_eq!(result.overall.samples, 1440 - 361);
        assert_eq!(result.coverage.left_out_minutes, 361);
        let json = serde_json::to_value(&result).unwrap_or_default();
        assert_eq!(json["estimated"]["alkalinity_eq_m3"], e.alkalinity_eq_m3);
        // A window that leaves nothing to replay is an error naming it.
        let short = Arc::new(
            ReplayData::from_reader(
                night_file(61, 8.3).as_bytes(),
                NaiveDate::from_ymd_opt(2023, 7, 15).unwrap_or_default(),
            )
            .expect("night file"),
        );
        let err = replay_data(
            short,
            &PlantParams::default(),
            &ActuatorConfig::default(),
            &ReplayOptions::default(),
            "test".to_string(),
            None,
        )
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
        assert!(err.contains("estimation window of 6 h (61 rows)"), "{err}");
    }
}

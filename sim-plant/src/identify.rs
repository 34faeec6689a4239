//! `identify`: the plant's CO₂ → pH dynamics from the measured data itself (issue 14, item 5),
//! next to the model's and the UAL benchmark's.
//!
//! For each day of the file, the pH over a daytime window (default 08:00–18:00, where days 1–3
//! hold the identification staircases: CO₂ stepped 0/1.2/2/4/6/8 L/min, air 0/375/500 L/min, in
//! 20–30 min blocks) is fitted by a first-order-plus-dead-time (FOPDT) response to the measured
//! CO₂ flow and, with its own gain, to the air flow and the irradiance, plus a quadratic trend:
//!
//! pH(t) ≈ c₀ + c₁t + c₂t² + K·x_CO₂(t) + K_air·x_air(t) + K_G·x_G(t),
//! x_u = u(t − θ) filtered by 1/(τs + 1) (the irradiance without the delay θ),
//!
//! with τ and θ on a grid (θ 0–15 min by 1 min, τ 1–120 min log-spaced) and the six linear
//! coefficients by least squares at each grid point; the best point is kept. K is the steady
//! gain (pH per L/min) and K/τ the initial slope (pH min⁻¹ per L/min, comparable with the
//! sustained dpH/dt of spec §13a-2). The same fit is applied to the model's open-loop replay of
//! the same window (from the measured state at its start, A₀ of the parameter set, the same
//! measured inputs: the records the daemon keeps, [`crate::estimate::PlantRecord`]), and the
//! model's own step response is taken directly: the same replay with the CO₂ flow raised by
//! [`IdentifyOptions::model_step_l_min`] from 10 min after the window's start, minus the replay,
//! fitted by K·g(t; τ, θ) alone. The benchmark row is its published pH-loop FOPDT.
//!
//! The windows are closed loop on day 0 (the PI moves the CO₂ with the pH), so the fit there is
//! biased towards the controller's own dynamics; days 1–3 are open-loop staircases.

use std::ops::Range;
use std::sync::Arc;

use serde::Serialize;

use crate::actuators::ActuatorConfig;
use crate::estimate::{DrivenModel, PlantRecord};
use crate::model::{Raceway, Site};
use crate::params::PlantParams;
use crate::validation::{plant_records, ReplayRunError};
use crate::weather::replay::ReplayData;

/// The UAL benchmark's pH-loop FOPDT (its PI example): K, τ, θ.
pub const BENCHMARK_FOPDT: (f64, f64, f64) = (-0.047, 1051.0, 400.0);

const DEAD_TIMES_MIN: Range<u32> = 0..16;
const TIME_CONSTANTS: usize = 40;
const TIME_CONSTANT_BOUNDS_MIN: (f64, f64) = (1.0, 120.0);
/// Duration of the model's step response, min.
const MODEL_STEP_MIN: usize = 90;

/// Options of the identification.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct IdentifyOptions {
    /// Window start, h of the local day.
    pub from_h: f64,
    /// Window end, h.
    pub to_h: f64,
    /// Size of the model's CO₂ step, L min⁻¹.
    pub model_step_l_min: f64,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        IdentifyOptions {
            from_h: 8.0,
            to_h: 18.0,
            model_step_l_min: 2.0,
        }
    }
}

/// A fitted FOPDT.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Fopdt {
    /// Steady gain K, pH per L min⁻¹ of CO₂.
    pub gain_ph_per_l_min: f64,
    /// Time constant τ, s.
    pub time_constant_s: f64,
    /// Dead time θ, s.
    pub dead_time_s: f64,
    /// Initial slope K/τ, pH min⁻¹ per L min⁻¹.
    pub initial_slope_ph_min_per_l_min: f64,
    /// Whether τ sits at the grid's bound (then K and τ are not separately determined).
    pub time_constant_at_bound: bool,
    /// Air gain, pH per 100 L min⁻¹ (`None` for a pure step response or an air flow held
    /// constant over the window).
    pub air_gain_ph_per_100_l_min: Option<f64>,
    /// RMSE of the fit, pH.
    pub residual_rmse: f64,
    /// Minutes fitted.
    pub samples: usize,
}

/// One switch of the air off in daylight (spec §13a-4): the DO slope over the next
/// [`DO_RISE_MIN`] minutes, and over [`DO_RISE_LONG_MIN`] where the air stays off that long,
/// measured and modelled from the same state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DoRise {
    /// Minute of the file at which the air went off.
    pub minute: f64,
    /// Irradiance then, W m⁻².
    pub irradiance_w_m2: f64,
    /// Measured DO slope, % min⁻¹.
    pub data_percent_min: f64,
    /// The model's, started from the measured pH and DO at the switch, % min⁻¹.
    pub model_percent_min: f64,
    /// Measured DO slope over [`DO_RISE_LONG_MIN`] minutes, % min⁻¹, where the air stays off
    /// that long.
    pub data_long_percent_min: Option<f64>,
    /// The model's over the same minutes, from the same state.
    pub model_long_percent_min: Option<f64>,
}

/// Minutes of air off over which the DO rise is measured.
pub const DO_RISE_MIN: usize = 10;
/// The longer window of the DO rise: the half hour of spec §5.4 ("160 → 220 % in 30 min").
pub const DO_RISE_LONG_MIN: usize = 30;

/// The 11–15 h CO₂ use of a day (spec §13a-5).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MiddayCo2 {
    /// Mean measured CO₂ flow, L min⁻¹.
    pub co2_mean_l_min: f64,
    /// Mean measured pH.
    pub ph_mean: f64,
    /// pH at 15:00 − pH at 11:00.
    pub ph_change: f64,
    /// The same in the model's open-loop replay of the window (same inputs).
    pub model_ph_change: f64,
    /// Mean air flow, L min⁻¹.
    pub air_mean_l_min: f64,
}

/// The identification of one day.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DayIdentification {
    /// Day of the file (from 0).
    pub day: u32,
    /// CO₂ changes of at least 1 L/min between consecutive minutes in the window.
    pub co2_steps: usize,
    /// Fit to the measured pH.
    pub data: Fopdt,
    /// The same fit to the model's open-loop replay of the window.
    pub model_replay: Fopdt,
    /// The model's own step response (replay with the CO₂ raised, minus the replay).
    pub model_step: Fopdt,
    /// The air switched off (after ≥ 5 min at ≥ 300 L/min, then < 5 L/min for
    /// [`DO_RISE_MIN`] min) with G > 500 W m⁻², in the window.
    pub do_rises: Vec<DoRise>,
    /// The 11–15 h CO₂ use (`None` when the window does not hold 11–15 h).
    pub midday_co2: Option<MiddayCo2>,
}

/// The result of `identify`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IdentifyResult {
    /// The data file.
    pub file: String,
    /// The options.
    pub options: IdentifyOptions,
    /// Days with a complete window.
    pub per_day: Vec<DayIdentification>,
    /// Days skipped (a row missing in the window, or no pH).
    pub skipped_days: Vec<u32>,
    /// The benchmark's FOPDT: K (pH per L/min), τ (s), θ (s).
    pub benchmark: (f64, f64, f64),
}

/// Solves the `n`×`n` system `a`·x = `b` by Gaussian elimination with partial pivoting.
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..n {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col].clone();
            for (value, p) in a[row].iter_mut().zip(&pivot_row).skip(col) {
                *value -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for row in (0..n).rev() {
        let tail: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - tail) / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Least squares of `y` on the columns `x`: coefficients and the residual RMSE.
fn least_squares(columns: &[Vec<f64>], y: &[f64]) -> Option<(Vec<f64>, f64)> {
    let n = columns.len();
    let a: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| columns[i].iter().zip(&columns[j]).map(|(p, q)| p * q).sum())
                .collect()
        })
        .collect();
    let b: Vec<f64> = columns
        .iter()
        .map(|c| c.iter().zip(y).map(|(p, q)| p * q).sum())
        .collect();
    let coefficients = solve(a, b)?;
    let sq: f64 = y
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let fit: f64 = columns
                .iter()
                .zip(&coefficients)
                .map(|(c, w)| c[k] * w)
                .sum();
            (v - fit).powi(2)
        })
        .sum();
    Some((coefficients, (sq / y.len().max(1) as f64).sqrt()))
}

/// `u` (one value a minute) delayed by `dead_time_min` and filtered by a first-order lag of
/// `time_constant_min`, as a deviation from its first value.
fn lagged(u: &[f64], dead_time_min: usize, time_constant_min: f64) -> Vec<f64> {
    let a = (-1.0 / time_constant_min).exp();
    let u0 = u.first().copied().unwrap_or(0.0);
    let mut x = 0.0;
    (0..u.len())
        .map(|k| {
            let out = x;
            let delayed = u[k.saturating_sub(dead_time_min)] - u0;
            x = a * x + (1.0 - a) * delayed;
            out
        })
        .collect()
}

/// Whether an input (air L/min, irradiance W/m²) moves by more than 50 over the window: one held
/// constant (the meter's noise aside) has no gain to fit.
fn varies(u: &[f64]) -> bool {
    let (lo, hi) = u
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    hi - lo > 50.0
}

fn time_constants_min() -> impl Iterator<Item = f64> {
    let (lo, hi) = TIME_CONSTANT_BOUNDS_MIN;
    (0..TIME_CONSTANTS).map(move |k| lo * (hi / lo).powf(k as f64 / (TIME_CONSTANTS - 1) as f64))
}

/// The FOPDT fit of the module doc; `air` and `irradiance` `None` for a pure step response
/// (`co2` then the step's input, `ph` the response, no trend terms).
fn fit(ph: &[f64], co2: &[f64], air_and_irradiance: Option<(&[f64], &[f64])>) -> Option<Fopdt> {
    let n = ph.len();
    let t: Vec<f64> = (0..n).map(|k| k as f64 / 60.0).collect();
    let mut best: Option<(f64, usize, f64, Vec<f64>)> = None;
    for dead_time_min in DEAD_TIMES_MIN {
        for tau_min in time_constants_min() {
            let mut columns = Vec::new();
            if let Some((air, irradiance)) = air_and_irradiance {
                columns.push(vec![1.0; n]);
                columns.push(t.clone());
                columns.push(t.iter().map(|v| v * v).collect());
                columns.push(lagged(co2, dead_time_min as usize, tau_min));
                if varies(air) {
                    columns.push(lagged(air, dead_time_min as usize, tau_min));
                }
                if varies(irradiance) {
                    columns.push(lagged(irradiance, 0, tau_min));
                }
            } else {
                columns.push(lagged(co2, dead_time_min as usize, tau_min));
            }
            let Some((coefficients, rmse)) = least_squares(&columns, ph) else {
                continue;
            };
            if best.as_ref().is_none_or(|b| rmse < b.0) {
                best = Some((rmse, dead_time_min as usize, tau_min, coefficients));
            }
        }
    }
    let (rmse, dead_time_min, tau_min, c) = best?;
    let (k_co2, k_air) = match air_and_irradiance {
        Some((air, _)) => (c[3], varies(air).then(|| c[4] * 100.0)),
        None => (c[0], None),
    };
    let (lo, hi) = TIME_CONSTANT_BOUNDS_MIN;
    Some(Fopdt {
        gain_ph_per_l_min: k_co2,
        time_constant_s: tau_min * 60.0,
        dead_time_s: dead_time_min as f64 * 60.0,
        initial_slope_ph_min_per_l_min: k_co2 / tau_min,
        time_constant_at_bound: tau_min <= lo * 1.001 || tau_min >= hi * 0.999,
        air_gain_ph_per_100_l_min: k_air,
        residual_rmse: rmse,
        samples: n,
    })
}

/// The model's pH at S2 at each record of `records` (replayed open loop from the first, whose
/// pH and DO it takes, at `params`' A₀), with `extra_co2(minute)` added to the CO₂ flow.
fn model_ph(
    records: &[PlantRecord],
    params: &PlantParams,
    actuators: &ActuatorConfig,
    depth_m: f64,
    biomass_g_m3: f64,
    extra_co2: impl Fn(usize) -> f64,
) -> Result<Vec<f64>, ReplayRunError> {
    let mut model = start(&records[0], params, actuators, depth_m, biomass_g_m3)?;
    let shifted: Vec<PlantRecord> = records
        .iter()
        .enumerate()
        .map(|(k, r)| PlantRecord {
            co2_flow_l_min: r.co2_flow_l_min + extra_co2(k),
            ..*r
        })
        .collect();
    let mut out = vec![model.raceway.ph(Site::S2)];
    for pair in shifted.windows(2) {
        model.advance(&pair[0], &pair[1], Some(depth_m));
        out.push(model.raceway.ph(Site::S2));
    }
    Ok(out)
}

/// The model's DO at S2 at each of `records`, started from the first's pH and DO at `params`' A₀.
fn model_do(
    records: &[PlantRecord],
    params: &PlantParams,
    actuators: &ActuatorConfig,
    depth_m: f64,
    biomass_g_m3: f64,
) -> Result<Vec<f64>, ReplayRunError> {
    let mut model = start(&records[0], params, actuators, depth_m, biomass_g_m3)?;
    let mut out = vec![model.raceway.dissolved_oxygen_percent(Site::S2)];
    for pair in records.windows(2) {
        model.advance(&pair[0], &pair[1], Some(depth_m));
        out.push(model.raceway.dissolved_oxygen_percent(Site::S2));
    }
    Ok(out)
}

/// The model at `first`'s pH, DO and temperature, `params`' A₀, the given depth and biomass.
fn start(
    first: &PlantRecord,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    depth_m: f64,
    biomass_g_m3: f64,
) -> Result<DrivenModel, ReplayRunError> {
    let mut p = params.clone();
    p.initial.ph = first.ph.unwrap_or(p.initial.ph);
    p.initial.do_percent = first.do_percent.unwrap_or(p.initial.do_percent);
    p.initial.depth_m = depth_m;
    p.initial.biomass_g_m3 = biomass_g_m3;
    let raceway = Raceway::new(&p, first.culture_temperature_c)?;
    Ok(DrivenModel::new(raceway, actuators, first.time_s))
}

/// Identifies each day of `data` (see the module doc).
pub fn identify(
    data: Arc<ReplayData>,
    file: String,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &IdentifyOptions,
) -> Result<IdentifyResult, ReplayRunError> {
    let o = options;
    if !(o.from_h.is_finite()
        && o.to_h.is_finite()
        && 0.0 <= o.from_h
        && o.from_h + 2.0 <= o.to_h
        && o.to_h <= 24.0)
    {
        return Err(ReplayRunError::Option {
            name: "--from-h/--to-h",
            value: format!("{}-{}", o.from_h, o.to_h),
            reason: "must be 0 <= from, from + 2 <= to, to <= 24",
        });
    }
    if !(o.model_step_l_min.is_finite() && (0.1..=10.0).contains(&o.model_step_l_min)) {
        return Err(ReplayRunError::Option {
            name: "--model-step-l-min",
            value: o.model_step_l_min.to_string(),
            reason: "must be in [0.1, 10]",
        });
    }
    let (mut per_day, mut skipped_days) = (Vec::new(), Vec::new());
    for day in 0..data.days() {
        let from = f64::from(day) * 1440.0 + o.from_h * 60.0;
        let to = f64::from(day) * 1440.0 + o.to_h * 60.0;
        let rows: Vec<usize> = (0..data.len())
            .filter(|&i| (from..to).contains(&data.row_minutes(i)))
            .collect();
        let expected = (to - from).round() as usize;
        let complete = rows.len() == expected && rows.iter().all(|&i| data.row_scored(i));
        let (Some(&first), Some(&last)) = (rows.first(), rows.last()) else {
            skipped_days.push(day);
            continue;
        };
        if !complete {
            skipped_days.push(day);
            continue;
        }
        let records = plant_records(&data, first..last + 1, actuators);
        let ph: Vec<f64> = records.iter().map(|r| r.ph.unwrap_or(f64::NAN)).collect();
        let co2: Vec<f64> = records.iter().map(|r| r.co2_flow_l_min).collect();
        let air: Vec<f64> = records.iter().map(|r| r.air_flow_l_min).collect();
        let irradiance: Vec<f64> = records.iter().map(|r| r.global_irradiance_w_m2).collect();
        let start = data.at_minutes(data.row_minutes(first)).measured;
        let run = |extra: &dyn Fn(usize) -> f64, records: &[PlantRecord]| {
            model_ph(
                records,
                params,
                actuators,
                start.depth_m,
                start.biomass_g_m3,
                extra,
            )
        };
        let replay = run(&|_| 0.0, &records)?;
        let step_records = &records[..records.len().min(10 + MODEL_STEP_MIN)];
        let step = o.model_step_l_min;
        let stepped = run(&|k| if k >= 10 { step } else { 0.0 }, step_records)?;
        let step_input: Vec<f64> = (0..stepped.len())
            .map(|k| if k >= 10 { step } else { 0.0 })
            .collect();
        let response: Vec<f64> = stepped.iter().zip(&replay).map(|(s, r)| s - r).collect();
        let (Some(data_fit), Some(model_replay), Some(model_step)) = (
            fit(&ph, &co2, Some((&air, &irradiance))),
            fit(&replay, &co2, Some((&air, &irradiance))),
            fit(&response, &step_input, None),
        ) else {
            skipped_days.push(day);
            continue;
        };
        let mut do_rises = Vec::new();
        for k in 5..records.len().saturating_sub(DO_RISE_MIN) {
            let before = &records[k - 5..k];
            let after = &records[k..=k + DO_RISE_MIN];
            if !(before.iter().all(|r| r.air_flow_l_min >= 300.0)
                && after.iter().all(|r| r.air_flow_l_min < 5.0)
                && records[k].global_irradiance_w_m2 > 500.0)
            {
                continue;
            }
            // The model runs over the longer window where the air stays off for its minutes
            // (the record at its end may show the air back on: the staircases switch it back
            // on after 30 min, and data and model see the same last minute); its first minutes
            // do not depend on how far it runs.
            let long = records.get(k..=k + DO_RISE_LONG_MIN).filter(|rows| {
                rows[..DO_RISE_LONG_MIN]
                    .iter()
                    .all(|r| r.air_flow_l_min < 5.0)
            });
            let run = long.unwrap_or(after);
            let data_do: Vec<f64> = run
                .iter()
                .map(|r| r.do_percent.unwrap_or(f64::NAN))
                .collect();
            let model_do = model_do(run, params, actuators, start.depth_m, start.biomass_g_m3)?;
            let slope = |v: &[f64], minutes: usize| (v[minutes] - v[0]) / minutes as f64;
            let long_slope = |v: &[f64]| long.map(|_| slope(v, DO_RISE_LONG_MIN));
            do_rises.push(DoRise {
                minute: after[0].time_s / 60.0,
                irradiance_w_m2: after[0].global_irradiance_w_m2,
                data_percent_min: slope(&data_do, DO_RISE_MIN),
                model_percent_min: slope(&model_do, DO_RISE_MIN),
                data_long_percent_min: long_slope(&data_do),
                model_long_percent_min: long_slope(&model_do),
            });
        }
        let minute_of_day = |r: &PlantRecord| r.time_s / 60.0 - f64::from(day) * 1440.0;
        let midday_rows: Vec<usize> = (0..records.len())
            .filter(|&k| (660.0..=900.0).contains(&minute_of_day(&records[k])))
            .collect();
        let midday: Vec<&PlantRecord> = midday_rows.iter().map(|&k| &records[k]).collect();
        let midday_co2 = (midday.len() == 241).then(|| {
            let n = midday.len() as f64;
            let mean =
                |f: &dyn Fn(&PlantRecord) -> f64| midday.iter().map(|r| f(r)).sum::<f64>() / n;
            MiddayCo2 {
                co2_mean_l_min: mean(&|r| r.co2_flow_l_min),
                ph_mean: mean(&|r| r.ph.unwrap_or(f64::NAN)),
                ph_change: midday[240].ph.unwrap_or(f64::NAN) - midday[0].ph.unwrap_or(f64::NAN),
                air_mean_l_min: mean(&|r| r.air_flow_l_min),
                model_ph_change: replay[midday_rows[240]] - replay[midday_rows[0]],
            }
        });
        per_day.push(DayIdentification {
            day,
            do_rises,
            midday_co2,
            co2_steps: co2
                .windows(2)
                .filter(|w| (w[1] - w[0]).abs() >= 1.0)
                .count(),
            data: data_fit,
            model_replay,
            model_step,
        });
    }
    Ok(IdentifyResult {
        file,
        options: *options,
        per_day,
        skipped_days,
        benchmark: BENCHMARK_FOPDT,
    })
}

/// Writes the result as a table.
pub fn write_text(result: &IdentifyResult, out: &mut dyn std::io::Write) -> std::io::Result<()> {
    let o = &result.options;
    writeln!(
        out,
        "identify {}: FOPDT of pH to CO2 over {:.1}-{:.1} h (model step +{} L/min)",
        result.file, o.from_h, o.to_h, o.model_step_l_min
    )?;
    writeln!(
        out,
        "day  source        K pH/(L/min)   tau s    theta s  K/tau pH/min/(L/min)  air pH/100 L/min  fit RMSE"
    )?;
    let row = |out: &mut dyn std::io::Write, label: String, f: &Fopdt| {
        writeln!(
            out,
            "{label:<18} {:>+9.4}  {:>7.0}{} {:>7.0}  {:>20.5}  {:>16}  {:>8.4}",
            f.gain_ph_per_l_min,
            f.time_constant_s,
            if f.time_constant_at_bound { "*" } else { " " },
            f.dead_time_s,
            f.initial_slope_ph_min_per_l_min,
            f.air_gain_ph_per_100_l_min
                .map_or("-".to_string(), |v| format!("{v:+.4}")),
            f.residual_rmse
        )
    };
    for d in &result.per_day {
        row(out, format!("{}    data", d.day), &d.data)?;
        row(out, format!("{}    model replay", d.day), &d.model_replay)?;
        row(out, format!("{}    model step", d.day), &d.model_step)?;
    }
    for d in &result.per_day {
        for e in &d.do_rises {
            write!(
                out,
                "day {} minute {:.0}: air off at G {:.0} W/m2, DO rise over {} min: data {:+.2} %/min, model {:+.2} %/min",
                d.day, e.minute, e.irradiance_w_m2, DO_RISE_MIN, e.data_percent_min, e.model_percent_min
            )?;
            if let (Some(data), Some(model)) = (e.data_long_percent_min, e.model_long_percent_min) {
                write!(
                    out,
                    "; over {DO_RISE_LONG_MIN} min: data {data:+.2} %/min, model {model:+.2} %/min"
                )?;
            }
            writeln!(out)?;
        }
        if let Some(m) = &d.midday_co2 {
            writeln!(
                out,
                "day {} 11-15 h: CO2 mean {:.2} L/min at pH mean {:.3} (change {:+.3}; model replay {:+.3}), air mean {:.0} L/min",
                d.day, m.co2_mean_l_min, m.ph_mean, m.ph_change, m.model_ph_change, m.air_mean_l_min
            )?;
        }
    }
    let (k, tau, theta) = result.benchmark;
    writeln!(
        out,
        "     benchmark      {k:>+9.4}  {tau:>7.0}  {theta:>7.0}  {:>20.5}",
        k / (tau / 60.0)
    )?;
    if !result.skipped_days.is_empty() {
        writeln!(
            out,
            "skipped days (incomplete window): {:?}",
            result.skipped_days
        )?;
    }
    writeln!(
        out,
        "* tau at the bound of the grid (1-120 min): K and tau not separately determined"
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;
    use chrono::NaiveDate;

    const HEADER: &str = "day,minute,G_global_Wm2,PAR_sensor,Q_air_Lmin,Q_CO2_Lmin,dilution_on,harvest_on,RH_pct,T_air_C,u8_const,wind_ms,X_gL,pH,DO_pct,depth_m,T_culture_C";

    /// CO₂ of a staircase: 0/2/6/4 L/min in 25-min blocks from 08:00 to 18:00.
    fn co2(minute: u32) -> f64 {
        if (480..1080).contains(&minute) {
            [0.0, 2.0, 6.0, 4.0][((minute - 480) / 25 % 4) as usize]
        } else {
            0.0
        }
    }

    /// pH of a plant that is exactly an FOPDT (K, τ, θ) in the CO₂ flow, plus a linear drift:
    /// the superposition of the step responses, in continuous time.
    fn fopdt_ph(minute: u32, gain: f64, tau_min: f64, dead_min: f64) -> f64 {
        let t = f64::from(minute);
        let mut ph = 8.3 + 0.0002 * (t - 480.0);
        for m in 1..=minute {
            let step = co2(m) - co2(m - 1);
            let since = t - f64::from(m) - dead_min;
            if step != 0.0 && since > 0.0 {
                ph += gain * step * (1.0 - (-since / tau_min).exp());
            }
        }
        ph
    }

    /// `identify` of the file `text` (one day of 15 July 2023) with `options`.
    fn identify_text(
        text: &str,
        options: &IdentifyOptions,
    ) -> Result<IdentifyResult, ReplayRunError> {
        let data = ReplayData::from_reader(
            text.as_bytes(),
            NaiveDate::from_ymd_opt(2023, 7, 15).unwrap(),
        )
        .unwrap();
        identify(
            Arc::new(data),
            "test".to_string(),
            &PlantParams::default(),
            &ActuatorConfig::default(),
            options,
        )
    }

    /// Air at 500 L/min from 11:00, off 12:00–12:30 and 14:00–14:15 (on again between and
    /// after), the DO rising 2 %/min while off; G 800 W/m².
    fn air_off_day() -> String {
        let air = |minute: u32| match minute {
            720..750 | 840..855 => 0.0,
            660.. => 500.0,
            _ => 200.0,
        };
        let mut text = format!("{HEADER}\n");
        let mut dissolved_oxygen = 160.0;
        for minute in 0..1440u32 {
            text.push_str(&format!(
                "0,{minute},800,0,{},{},0,0,50,25,-90,1,0.5,{:.5},{dissolved_oxygen:.2},0.150,25\n",
                air(minute),
                co2(minute),
                fopdt_ph(minute, -0.12, 25.0, 4.0)
            ));
            dissolved_oxygen = if air(minute) < 5.0 {
                dissolved_oxygen + 2.0
            } else {
                160.0
            };
        }
        text
    }

    #[test]
    fn the_do_rise_is_measured_over_30_min_where_the_air_stays_off_that_long() {
        let result = identify_text(&air_off_day(), &IdentifyOptions::default()).unwrap();
        let rises = &result.per_day[0].do_rises;
        assert_eq!(rises.len(), 2, "{rises:?}");
        let (half_hour, quarter) = (&rises[0], &rises[1]);
        assert_eq!((half_hour.minute, quarter.minute), (720.0, 840.0));
        assert!(
            (half_hour.data_percent_min - 2.0).abs() < 1e-9,
            "{half_hour:?}"
        );
        let long = half_hour.data_long_percent_min.unwrap();
        assert!((long - 2.0).abs() < 1e-9, "{half_hour:?}");
        let model_long = half_hour.model_long_percent_min.unwrap();
        assert!(model_long.is_finite() && model_long > 0.0, "{half_hour:?}");
        // 15 min off: the 10-min rise only.
        assert!((quarter.data_percent_min - 2.0).abs() < 1e-9, "{quarter:?}");
        assert_eq!(quarter.data_long_percent_min, None);
        assert_eq!(quarter.model_long_percent_min, None);
    }

    #[test]
    fn a_known_fopdt_is_recovered_from_a_staircase_day() {
        let (gain, tau_min, dead_min) = (-0.12, 25.0, 4.0);
        let mut text = format!("{HEADER}\n");
        for minute in 0..1440u32 {
            text.push_str(&format!(
                "0,{minute},300,0,200,{},0,0,50,25,-90,1,0.5,{:.5},120,0.150,25\n",
                co2(minute),
                fopdt_ph(minute, gain, tau_min, dead_min)
            ));
        }
        let result = identify_text(&text, &IdentifyOptions::default()).unwrap();
        assert_eq!(result.per_day.len(), 1);
        let d = &result.per_day[0].data;
        assert!((d.gain_ph_per_l_min - gain).abs() < 0.01, "{d:?}");
        assert!((d.time_constant_s / 60.0 - tau_min).abs() < 3.0, "{d:?}");
        assert!((d.dead_time_s / 60.0 - dead_min).abs() <= 1.0, "{d:?}");
        assert!(d.residual_rmse < 0.005, "{d:?}");
        assert_eq!(d.air_gain_ph_per_100_l_min, None);
        // The model's own step response: CO₂ lowers the pH, after a dead time of minutes.
        let m = &result.per_day[0].model_step;
        assert!(m.gain_ph_per_l_min < 0.0, "{m:?}");
        assert!(
            (60.0..=600.0).contains(&m.dead_time_s) || m.dead_time_s == 0.0,
            "{m:?}"
        );
        assert_eq!(result.per_day[0].co2_steps, 23);
        // A window that is not a window is an error naming the options.
        let err = identify_text(
            &text,
            &IdentifyOptions {
                from_h: 18.0,
                to_h: 8.0,
                model_step_l_min: 2.0,
            },
        )
        .unwrap_err()
        .to_string();
        assert_eq!(
            err,
            "option --from-h/--to-h: value 18-8 must be 0 <= from, from + 2 <= to, to <= 24"
        );
    }
}

//! `calibrate`: least-squares fit of the model's free parameters to measured days, and its
//! honest check, leave-one-day-out.
//!
//! Each day of the file is replayed as `replay` does it: the culture's alkalinity estimated on
//! the day's leading window (`estimate`, default 6 h), then open loop over the rest of the day
//! from the measured state, scored on pH and DO at S2. The cost of a parameter set is the mean
//! over the days of (pH RMSE / 0.1)² + (DO RMSE / 15 %)² (the §14 targets as scales, so that
//! neither output dominates by its unit); every day weighs the same.
//!
//! Free parameters ([`FREE_PARAMETERS`]) are the ones no measurement of this plant fixes; the
//! rest are physical constants, geometry, or the benchmark's checked values:
//! - `bio.mu_max_s` in [1.0e-5, 3.5e-5] s⁻¹: the culture's photosynthetic activity. It lumps the
//!   strain's state, the light climate of the 0.15 m channel and the pyranometer's gain (§5.12,
//!   reads ≈ 10 % low); no instrument measures it. Bounds: 0.86–3.0 d⁻¹.
//! - `gas.kla_factor` (f_s) in [0.4, 1.5]: the sump diffuser's transfer efficiency against the
//!   bubble correlation (fouled or clean diffuser, bubble size); the spec's own range 0.5–1.5,
//!   widened below for a fouled diffuser.
//! - `gas.channel_kla_co2_s` in [0.2e-4, 2.0e-4] s⁻¹: CO₂ exchange at the channel surface, set by
//!   the paddlewheel and the wind, not measured; around the benchmark's 1.35e-4.
//!
//! The minimiser is a Nelder–Mead simplex on the parameters scaled to [0, 1] and clamped to the
//! box, started from the given parameter set with steps of 0.1; it stops after
//! [`CalibrateOptions::max_evaluations`] cost evaluations or when the simplex's costs agree to
//! 1e-4. Days are replayed on parallel threads (each replay is independent).

use std::ops::Range;
use std::sync::Arc;

use serde::Serialize;

use crate::actuators::ActuatorConfig;
use crate::estimate::EstimatedState;
use crate::params::{ParamsError, PlantParams};
use crate::validation::{replay_span, FitStats, ReplayOptions, ReplayRunError};
use crate::weather::replay::ReplayData;

/// One free parameter: key path, bounds, why it is free.
#[derive(Clone, Copy, Debug)]
pub struct FreeParameter {
    /// Key path in the parameter TOML.
    pub key: &'static str,
    /// Lower bound.
    pub low: f64,
    /// Upper bound.
    pub high: f64,
    /// Why it is free rather than physical.
    pub why: &'static str,
    get: fn(&PlantParams) -> f64,
    set: fn(&mut PlantParams, f64),
}

/// The free parameters of the fit (see the module doc).
pub const FREE_PARAMETERS: [FreeParameter; 3] = [
    FreeParameter {
        key: "bio.mu_max_s",
        low: 1.0e-5,
        high: 3.5e-5,
        why: "photosynthetic activity of the culture (strain state, light climate, pyranometer gain); not measured",
        get: |p| p.bio.mu_max_s,
        set: |p, v| p.bio.mu_max_s = v,
    },
    FreeParameter {
        key: "gas.kla_factor",
        low: 0.4,
        high: 1.5,
        why: "sump diffuser efficiency against the bubble correlation; not measured",
        get: |p| p.gas.kla_factor,
        set: |p, v| p.gas.kla_factor = v,
    },
    FreeParameter {
        key: "gas.channel_kla_co2_s",
        low: 0.2e-4,
        high: 2.0e-4,
        why: "CO2 exchange at the channel surface (paddlewheel, wind); not measured",
        get: |p| p.gas.channel_kla_co2_s,
        set: |p, v| p.gas.channel_kla_co2_s = v,
    },
];

/// Errors of a calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// A day's replay failed.
    #[error("calibration, day {day}: {source}")]
    Replay {
        /// The day.
        day: u32,
        /// The cause.
        source: ReplayRunError,
    },
    /// The fitted parameters are invalid (cannot happen inside the bounds).
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// Too few days for what was asked.
    #[error("calibration: {days} day(s) with data; {needed} needed")]
    TooFewDays {
        /// Days found.
        days: usize,
        /// Days needed.
        needed: usize,
    },
    /// A thread of the day replays panicked.
    #[error("calibration: a replay thread failed")]
    Thread,
}

/// Options of a calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalibrateOptions {
    /// The replay options of each day (the estimation window).
    pub replay: ReplayOptions,
    /// Most cost evaluations of one fit.
    pub max_evaluations: usize,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions {
            replay: ReplayOptions::default(),
            max_evaluations: 60,
        }
    }
}

/// A fitted value.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FittedValue {
    /// Key path.
    pub key: String,
    /// Fitted value.
    pub value: f64,
    /// Value the fit started from.
    pub start: f64,
    /// Bounds.
    pub low: f64,
    /// Bounds.
    pub high: f64,
}

/// The replay of one day.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DayReplay {
    /// Day of the file (from 0).
    pub day: u32,
    /// The state estimated on its leading window.
    pub estimated: Option<EstimatedState>,
    /// Scores after the window.
    #[serde(flatten)]
    pub stats: FitStats,
}

/// The result of one fit.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Fit {
    /// Days fitted on.
    pub days: Vec<u32>,
    /// Fitted values.
    pub values: Vec<FittedValue>,
    /// Cost at the fit.
    pub cost: f64,
    /// Cost at the start.
    pub start_cost: f64,
    /// Cost evaluations.
    pub evaluations: usize,
    /// Each fitted day replayed with the fit.
    pub per_day: Vec<DayReplay>,
}

/// One held-out day of leave-one-day-out.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HeldOut {
    /// The day left out of the fit and replayed.
    pub day: u32,
    /// The fit on the other days.
    pub fitted: Vec<FittedValue>,
    /// The held-out day's replay with that fit.
    pub replay: DayReplay,
}

/// The result of `calibrate`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CalibrationResult {
    /// The data file.
    pub file: String,
    /// The fit on every day.
    pub fit: Fit,
    /// Leave-one-day-out, when asked.
    pub leave_one_day_out: Option<Vec<HeldOut>>,
    /// Wall time, s.
    pub wall_s: f64,
}

/// Row ranges of each day of `data` with at least two rows.
pub fn day_rows(data: &ReplayData) -> Vec<(u32, Range<usize>)> {
    let mut out: Vec<(u32, Range<usize>)> = Vec::new();
    for i in 0..data.len() {
        let day = (data.row_minutes(i) / 1440.0).floor() as u32;
        match out.last_mut() {
            Some((d, r)) if *d == day => r.end = i + 1,
            _ => out.push((day, i..i + 1)),
        }
    }
    out.retain(|(_, r)| r.len() >= 2);
    out
}

/// Replays each of `days` (day, rows) with `params`, in parallel.
pub fn replay_days(
    data: &Arc<ReplayData>,
    days: &[(u32, Range<usize>)],
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &ReplayOptions,
) -> Result<Vec<DayReplay>, CalibrateError> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = days
            .iter()
            .map(|(day, rows)| {
                let data = Arc::clone(data);
                let rows = rows.clone();
                let day = *day;
                scope.spawn(move || {
                    replay_span(data, rows, params, actuators, options, String::new(), None)
                        .map(|r| DayReplay {
                            day,
                            estimated: r.estimated,
                            stats: r.overall,
                        })
                        .map_err(|source| CalibrateError::Replay { day, source })
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().map_err(|_| CalibrateError::Thread)?)
            .collect()
    })
}

/// The cost of day replays (see the module doc).
pub fn cost(replays: &[DayReplay]) -> f64 {
    if replays.is_empty() {
        return f64::INFINITY;
    }
    replays
        .iter()
        .map(|d| {
            let s = &d.stats;
            if s.samples == 0 {
                return f64::INFINITY;
            }
            (s.ph_rmse / 0.1).powi(2) + (s.do_rmse_percent / 15.0).powi(2)
        })
        .sum::<f64>()
        / replays.len() as f64
}

fn with_values(base: &PlantParams, u: &[f64]) -> PlantParams {
    let mut p = base.clone();
    for (f, &x) in FREE_PARAMETERS.iter().zip(u) {
        (f.set)(&mut p, f.low + x.clamp(0.0, 1.0) * (f.high - f.low));
    }
    p
}

/// What [`nelder_mead`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct NelderMead {
    /// The best point, in [0, 1]ⁿ.
    pub point: Vec<f64>,
    /// Its value.
    pub value: f64,
    /// The value at the start.
    pub start_value: f64,
    /// Evaluations of the function.
    pub evaluations: usize,
}

/// Minimises `f` over the box [0, 1]ⁿ by a Nelder–Mead simplex (every trial point clamped to the
/// box) from `start` with steps of 0.1, within about `max_evaluations` evaluations (a started
/// shrink finishes) or until the simplex's values agree to 1e-4.
pub fn nelder_mead<E>(
    start: &[f64],
    max_evaluations: usize,
    f: &mut dyn FnMut(&[f64]) -> Result<f64, E>,
) -> Result<NelderMead, E> {
    let n = start.len();
    let start: Vec<f64> = start.iter().map(|x| x.clamp(0.0, 1.0)).collect();
    let evaluations = std::cell::Cell::new(0usize);
    let mut evaluate = |u: &[f64]| -> Result<f64, E> {
        evaluations.set(evaluations.get() + 1);
        f(u)
    };
    let clamp = |v: Vec<f64>| -> Vec<f64> { v.into_iter().map(|x| x.clamp(0.0, 1.0)).collect() };
    let mut simplex: Vec<(Vec<f64>, f64)> = Vec::with_capacity(n + 1);
    let start_cost = evaluate(&start)?;
    simplex.push((start.clone(), start_cost));
    for k in 0..n {
        let mut v = start.clone();
        v[k] = if v[k] + 0.1 <= 1.0 {
            v[k] + 0.1
        } else {
            v[k] - 0.1
        };
        let c = evaluate(&v)?;
        simplex.push((v, c));
    }
    while evaluations.get() < max_evaluations {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        if simplex[n].1 - simplex[0].1 < 1e-4 {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|k| simplex[..n].iter().map(|(v, _)| v[k]).sum::<f64>() / n as f64)
            .collect();
        let worst = simplex[n].clone();
        let towards = |t: f64| -> Vec<f64> {
            clamp(
                (0..n)
                    .map(|k| centroid[k] + t * (worst.0[k] - centroid[k]))
                    .collect(),
            )
        };
        let reflected = towards(-1.0);
        let fr = evaluate(&reflected)?;
        if fr < simplex[0].1 {
            let expanded = towards(-2.0);
            let fe = evaluate(&expanded)?;
            simplex[n] = if fe < fr {
                (expanded, fe)
            } else {
                (reflected, fr)
            };
        } else if fr < simplex[n - 1].1 {
            simplex[n] = (reflected, fr);
        } else {
            let contracted = if fr < worst.1 {
                towards(-0.5)
            } else {
                towards(0.5)
            };
            let fc = evaluate(&contracted)?;
            if fc < worst.1.min(fr) {
                simplex[n] = (contracted, fc);
            } else {
                // Shrink towards the best point.
                let best = simplex[0].0.clone();
                for item in simplex.iter_mut().skip(1) {
                    let v: Vec<f64> = (0..n)
                        .map(|k| best[k] + 0.5 * (item.0[k] - best[k]))
                        .collect();
                    let c = evaluate(&v)?;
                    *item = (v, c);
                }
            }
        }
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (point, value) = simplex[0].clone();
    Ok(NelderMead {
        point,
        value,
        start_value: start_cost,
        evaluations: evaluations.get(),
    })
}

/// Fits the free parameters on `days`, from `params`.
pub fn fit(
    data: &Arc<ReplayData>,
    days: &[(u32, Range<usize>)],
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &CalibrateOptions,
) -> Result<Fit, CalibrateError> {
    if days.is_empty() {
        return Err(CalibrateError::TooFewDays { days: 0, needed: 1 });
    }
    let start: Vec<f64> = FREE_PARAMETERS
        .iter()
        .map(|f| (((f.get)(params) - f.low) / (f.high - f.low)).clamp(0.0, 1.0))
        .collect();
    let mut evaluate = |u: &[f64]| -> Result<f64, CalibrateError> {
        let p = with_values(params, u);
        Ok(cost(&replay_days(
            data,
            days,
            &p,
            actuators,
            &options.replay,
        )?))
    };
    let found = nelder_mead(&start, options.max_evaluations, &mut evaluate)?;
    let (best, best_cost, start_cost) = (found.point, found.value, found.start_value);
    let fitted = with_values(params, &best);
    fitted.validate()?;
    let per_day = replay_days(data, days, &fitted, actuators, &options.replay)?;
    Ok(Fit {
        days: days.iter().map(|(d, _)| *d).collect(),
        values: FREE_PARAMETERS
            .iter()
            .map(|f| FittedValue {
                key: f.key.to_string(),
                value: (f.get)(&fitted),
                start: (f.get)(params),
                low: f.low,
                high: f.high,
            })
            .collect(),
        cost: best_cost,
        start_cost,
        evaluations: found.evaluations,
        per_day,
    })
}

/// The parameter set `params` with the fitted values of `values`.
pub fn apply(params: &PlantParams, values: &[FittedValue]) -> PlantParams {
    let mut p = params.clone();
    for v in values {
        if let Some(f) = FREE_PARAMETERS.iter().find(|f| f.key == v.key) {
            (f.set)(&mut p, v.value);
        }
    }
    p
}

/// Fits on every day of `data` and, with `leave_one_day_out`, for each day fits on the others and
/// replays it.
pub fn calibrate(
    data: Arc<ReplayData>,
    file: String,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &CalibrateOptions,
    leave_one_day_out: bool,
) -> Result<CalibrationResult, CalibrateError> {
    let started = std::time::Instant::now();
    let days = day_rows(&data);
    let fit_all = fit(&data, &days, params, actuators, options)?;
    let held_out = if leave_one_day_out {
        if days.len() < 2 {
            return Err(CalibrateError::TooFewDays {
                days: days.len(),
                needed: 2,
            });
        }
        let mut out = Vec::new();
        for (k, (day, rows)) in days.iter().enumerate() {
            let others: Vec<(u32, Range<usize>)> = days
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != k)
                .map(|(_, d)| d.clone())
                .collect();
            let f = fit(&data, &others, params, actuators, options)?;
            let p = apply(params, &f.values);
            let replay = replay_days(
                &data,
                &[(*day, rows.clone())],
                &p,
                actuators,
                &options.replay,
            )?
            .into_iter()
            .next()
            .ok_or(CalibrateError::Thread)?;
            out.push(HeldOut {
                day: *day,
                fitted: f.values,
                replay,
            });
        }
        Some(out)
    } else {
        None
    };
    Ok(CalibrationResult {
        file,
        fit: fit_all,
        leave_one_day_out: held_out,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Writes the result as text: the fit (also as a TOML fragment), per day, leave-one-day-out.
pub fn write_text(result: &CalibrationResult, out: &mut dyn std::io::Write) -> std::io::Result<()> {
    let verdict = |ok: bool| if ok { "PASS" } else { "FAIL" };
    let day_line = |label: &str, d: &DayReplay, out: &mut dyn std::io::Write| {
        let s = &d.stats;
        let a = d.estimated.map_or(f64::NAN, |e| e.alkalinity_eq_m3);
        writeln!(
            out,
            "{label} day {}: A {:.2} eq/m3  n {:>4}  pH RMSE {:.3} bias {:+.3} [{}]  DO RMSE {:.1} % bias {:+.1} % [{}]",
            d.day, a, s.samples, s.ph_rmse, s.ph_bias, verdict(s.ph_rmse < 0.10), s.do_rmse_percent,
            s.do_bias_percent, verdict(s.do_rmse_percent < 15.0)
        )
    };
    let f = &result.fit;
    writeln!(
        out,
        "calibrate {}: fit on days {:?}, cost {:.4} (start {:.4}), {} evaluations",
        result.file, f.days, f.cost, f.start_cost, f.evaluations
    )?;
    for v in &f.values {
        writeln!(
            out,
            "  {} = {:.4e}  (start {:.4e}, bounds [{:.2e}, {:.2e}])",
            v.key, v.value, v.start, v.low, v.high
        )?;
    }
    for d in &f.per_day {
        day_line("  in-sample", d, out)?;
    }
    if let Some(held) = &result.leave_one_day_out {
        writeln!(
            out,
            "leave-one-day-out (each day replayed with the fit on the others):"
        )?;
        for h in held {
            let values: Vec<String> = h
                .fitted
                .iter()
                .map(|v| format!("{} {:.3e}", v.key, v.value))
                .collect();
            day_line("  held-out", &h.replay, out)?;
            writeln!(out, "    fit: {}", values.join(", "))?;
        }
    }
    writeln!(out, "wall {:.1} s", result.wall_s)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    #[test]
    fn free_parameters_are_valid_at_their_bounds_and_set_what_they_name() {
        for f in FREE_PARAMETERS {
            for v in [f.low, f.high] {
                let mut p = PlantParams::default();
                (f.set)(&mut p, v);
                assert_eq!((f.get)(&p), v, "{}", f.key);
                p.validate()
                    .unwrap_or_else(|e| panic!("{} = {v}: {e}", f.key));
                let toml = toml::to_string(&p).unwrap();
                let back = PlantParams::from_toml_str(&toml).unwrap();
                assert_eq!((f.get)(&back), v, "{}", f.key);
            }
            assert!(f.low < f.high && !f.why.is_empty());
        }
        let defaults = PlantParams::default();
        for f in FREE_PARAMETERS {
            let v = (f.get)(&defaults);
            assert!((f.low..=f.high).contains(&v), "{} default {v}", f.key);
        }
    }

    #[test]
    fn cost_weighs_days_equally_on_the_target_scales() {
        let day = |ph: f64, dox: f64| DayReplay {
            day: 0,
            estimated: None,
            stats: FitStats {
                samples: 10,
                ph_rmse: ph,
                do_rmse_percent: dox,
                ..FitStats::default()
            },
        };
        assert!((cost(&[day(0.1, 0.0)]) - 1.0).abs() < 1e-12);
        assert!((cost(&[day(0.1, 15.0), day(0.0, 0.0)]) - 1.0).abs() < 1e-12);
        assert!(cost(&[]).is_infinite());
    }

    #[test]
    fn day_rows_split_the_file_by_day() {
        let header = "day,minute,G_global_Wm2,PAR_sensor,Q_air_Lmin,Q_CO2_Lmin,dilution_on,harvest_on,RH_pct,T_air_C,u8_const,wind_ms,X_gL,pH,DO_pct,depth_m,T_culture_C";
        let mut text = format!("{header}\n");
        for (day, minute) in [(3, 1438), (3, 1439), (4, 0), (4, 1), (4, 2), (6, 5)] {
            text.push_str(&format!(
                "{day},{minute},0,0,200,0,0,0,50,22,-90,1,0.5,8.3,90,0.150,22\n"
            ));
        }
        let data = ReplayData::from_reader(
            text.as_bytes(),
            chrono::NaiveDate::from_ymd_opt(2023, 7, 15).unwrap(),
        )
        .unwrap();
        assert_eq!(day_rows(&data), vec![(0, 0..2), (1, 2..5)]);
    }

    #[test]
    fn nelder_mead_finds_the_minimum_of_a_bowl_inside_and_on_the_box() {
        let mut bowl = |u: &[f64]| -> Result<f64, ()> {
            Ok((u[0] - 0.3).powi(2) + 4.0 * (u[1] - 0.7).powi(2) + (u[2] - 0.55).powi(2))
        };
        let found = nelder_mead(&[0.8, 0.2, 0.5], 400, &mut bowl).unwrap();
        for (x, want) in found.point.iter().zip([0.3, 0.7, 0.55]) {
            assert!((x - want).abs() < 0.03, "{found:?}");
        }
        assert!(found.value < found.start_value && found.evaluations <= 400);
        // A minimum outside the box is found on its face.
        let mut outside =
            |u: &[f64]| -> Result<f64, ()> { Ok((u[0] - 1.5).powi(2) + u[1].powi(2)) };
        let found = nelder_mead(&[0.5, 0.5], 200, &mut outside).unwrap();
        assert!(found.point[0] > 0.97 && found.point[1] < 0.03, "{found:?}");
        // The budget is kept and errors pass through.
        let mut calls = 0;
        let mut failing = |_: &[f64]| -> Result<f64, &str> {
            calls += 1;
            if calls > 5 {
                Err("stop")
            } else {
                Ok(1.0 / calls as f64)
            }
        };
        assert_eq!(nelder_mead(&[0.5, 0.5], 100, &mut failing), Err("stop"));
    }
}

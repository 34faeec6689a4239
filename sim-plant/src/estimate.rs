//! The culture's slowly varying state from measured data: the alkalinity A (and with it the DIC
//! C_T at the window's end) that makes the model, run open loop over a window of measured rows,
//! follow the measured pH and DO best.
//!
//! Why alkalinity: it is what changes from week to week in a real culture (dilutions with
//! make-up water, nitrate uptake) and it sets the buffer, i.e. how far the pH moves per mol of
//! CO₂ injected, stripped by the air or respired; with A known, the measured pH at any instant
//! gives C_T by the charge balance. Biomass and the probe offset are not estimated: a leading
//! window of the night (the default 6 h from midnight) has no light to tell activity from biomass,
//! and a constant probe offset cannot be told from a change of A on one window.
//!
//! Inputs are what the phagent daemon records ([`PlantRecord`]: pH, DO, culture temperature,
//! irradiance, air, dilution and measured CO₂ flow, at any period ≥ 1 s, e.g. 10 s or 1 min).
//! What the daemon does not record is taken from the caller ([`EstimateOptions`]: depth and
//! biomass, e.g. the last offline measurement or the parameter set's initial values) or held
//! fixed: no harvest, air temperature = culture temperature, RH 50 %, wind 1 m/s (these three only
//! move the evaporation, i.e. the depth, by well under a millimetre over a window of hours).
//!
//! Method: the cost is the mean of (ΔpH / 0.1)² over the window's records with both readings,
//! the model started from the first record's pH and DO. DO is reported but not in the cost: A
//! reaches DO only through the pH-dependence of growth, so a DO error of the model (night
//! respiration, exchange) would move A for a reason that has nothing to do with the buffer. The
//! cost is minimised over A in [`EstimateOptions::alkalinity_bounds_eq_m3`] by a coarse grid and a
//! golden-section refinement around the best grid point (one parameter, deterministic, ≈ 15 model
//! runs of the window). Records further apart than [`MAX_RECORD_GAP_S`] end the window there.

use crate::actuators::ActuatorConfig;
use crate::model::{ModelError, ModelInputs, Raceway, Site};
use crate::params::PlantParams;
use crate::validation::LineDelay;
use crate::weather::Weather;

/// Records further apart than this end the usable window, s.
pub const MAX_RECORD_GAP_S: f64 = 300.0;

/// Scale of a pH error in the cost (the §14 pH target).
pub const PH_SCALE: f64 = 0.1;

const GRID_POINTS: usize = 7;
const GOLDEN_ITERATIONS: usize = 8;

/// Errors of the estimation.
#[derive(Debug, thiserror::Error)]
pub enum EstimateError {
    /// Too few usable records.
    #[error("state estimation: {records} usable record(s) in the window, at least 2 needed")]
    TooFewRecords {
        /// Usable records found.
        records: usize,
    },
    /// A record's time does not follow the previous one.
    #[error(
        "state estimation: record {index} time {time_s} s does not follow the previous record"
    )]
    NotIncreasing {
        /// 0-based index of the record.
        index: usize,
        /// Its time.
        time_s: f64,
    },
    /// A record value is not finite or outside its range.
    #[error("state estimation: record {index} {field}: value {} is not usable", crate::params::number(*.value))]
    Value {
        /// 0-based index of the record.
        index: usize,
        /// The field.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// An option is out of range.
    #[error("state estimation: option {name}: value {value} {reason}")]
    Option {
        /// The option.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
    /// The model refused the state.
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// One measured instant, as the phagent daemon records it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantRecord {
    /// Time, s (any origin; increasing).
    pub time_s: f64,
    /// pH at S2 (`None`: not read).
    pub ph: Option<f64>,
    /// DO at S2, % of air saturation (`None`: not read).
    pub do_percent: Option<f64>,
    /// Culture temperature, °C.
    pub culture_temperature_c: f64,
    /// Global irradiance, W m⁻².
    pub global_irradiance_w_m2: f64,
    /// Measured air flow, L min⁻¹.
    pub air_flow_l_min: f64,
    /// Dilution (make-up) flow, L min⁻¹.
    pub dilution_flow_l_min: f64,
    /// Measured CO₂ flow, L min⁻¹.
    pub co2_flow_l_min: f64,
}

/// What the estimation takes from the caller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimateOptions {
    /// Culture depth over the window, m.
    pub depth_m: f64,
    /// Biomass over the window, g m⁻³.
    pub biomass_g_m3: f64,
    /// Search range of the alkalinity, eq m⁻³.
    pub alkalinity_bounds_eq_m3: (f64, f64),
}

impl EstimateOptions {
    /// Depth and biomass from the parameter set's initial values; A in [3, 25] eq m⁻³ (the
    /// low-buffer preset to well above the medium's 17).
    pub fn from_params(params: &PlantParams) -> EstimateOptions {
        EstimateOptions {
            depth_m: params.initial.depth_m,
            biomass_g_m3: params.initial.biomass_g_m3,
            alkalinity_bounds_eq_m3: (3.0, 25.0),
        }
    }
}

/// The estimated state.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct EstimatedState {
    /// Alkalinity A, eq m⁻³.
    pub alkalinity_eq_m3: f64,
    /// DIC C_T at the window's last record (its measured pH at A), mol m⁻³.
    pub dic_mol_m3: f64,
    /// Minutes of the window used (first to last usable record).
    pub window_minutes: f64,
    /// pH RMSE of the model over the window at A.
    pub window_ph_rmse: f64,
    /// DO RMSE over the window at A, %.
    pub window_do_rmse_percent: f64,
    /// Model runs of the window.
    pub evaluations: usize,
}

/// Fit of one model run over the window.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WindowFit {
    /// The cost (see the module doc).
    pub cost: f64,
    /// pH RMSE.
    pub ph_rmse: f64,
    /// DO RMSE, %.
    pub do_rmse_percent: f64,
    /// Records compared.
    pub samples: usize,
}

/// Checks the values of record `index` (finite, in a physical range).
pub(crate) fn check_record(index: usize, r: &PlantRecord) -> Result<(), EstimateError> {
    for (field, value, lo, hi) in [
        ("time_s", r.time_s, f64::MIN, f64::MAX),
        ("culture_temperature_c", r.culture_temperature_c, -5.0, 50.0),
        (
            "global_irradiance_w_m2",
            r.global_irradiance_w_m2,
            -50.0,
            1500.0,
        ),
        ("air_flow_l_min", r.air_flow_l_min, -5.0, 5000.0),
        ("dilution_flow_l_min", r.dilution_flow_l_min, 0.0, 1000.0),
        ("co2_flow_l_min", r.co2_flow_l_min, -0.1, 100.0),
        ("ph", r.ph.unwrap_or(7.0), 0.0, 14.0),
        ("do_percent", r.do_percent.unwrap_or(100.0), 0.0, 1000.0),
    ] {
        if !(value.is_finite() && (lo..=hi).contains(&value)) {
            return Err(EstimateError::Value {
                index,
                field,
                value,
            });
        }
    }
    Ok(())
}

fn check_records(records: &[PlantRecord]) -> Result<&[PlantRecord], EstimateError> {
    let start = records
        .iter()
        .position(|r| r.ph.is_some() && r.do_percent.is_some())
        .ok_or(EstimateError::TooFewRecords { records: 0 })?;
    let mut end = records.len();
    for (index, r) in records.iter().enumerate().skip(start) {
        check_record(index, r)?;
        if index > start {
            let dt = r.time_s - records[index - 1].time_s;
            if dt <= 0.0 {
                return Err(EstimateError::NotIncreasing {
                    index,
                    time_s: r.time_s,
                });
            }
            if dt > MAX_RECORD_GAP_S {
                end = index;
                break;
            }
        }
    }
    let window = &records[start..end];
    if window.len() < 2 {
        return Err(EstimateError::TooFewRecords {
            records: window.len(),
        });
    }
    Ok(window)
}

/// The model with its gas-line delays, driven by records (inputs interpolated linearly between
/// two records, 1 s steps).
#[derive(Clone, Debug)]
pub(crate) struct DrivenModel {
    pub(crate) raceway: Raceway,
    co2_line: LineDelay,
    air_line: LineDelay,
    /// Model time, s (the records' time base).
    pub(crate) time_s: f64,
    /// Extra DIC source in every cell, mol m⁻³ s⁻¹ (a state estimator's flux correction;
    /// applied at the end of each [`DrivenModel::advance`]).
    pub(crate) dic_flux_mol_m3_s: f64,
    /// Extra O₂ source in every cell, mol m⁻³ s⁻¹ (likewise).
    pub(crate) oxygen_flux_mol_m3_s: f64,
    /// Factor on the measured CO₂ flow (diffuser efficiency, meter calibration), 1 = as logged.
    pub(crate) co2_gain: f64,
}

impl DrivenModel {
    pub(crate) fn new(raceway: Raceway, actuators: &ActuatorConfig, time_s: f64) -> DrivenModel {
        DrivenModel {
            raceway,
            co2_line: LineDelay::new(actuators.co2_line_delay_s),
            air_line: LineDelay::new(actuators.air_delay_s),
            time_s,
            dic_flux_mol_m3_s: 0.0,
            oxygen_flux_mol_m3_s: 0.0,
            co2_gain: 1.0,
        }
    }

    /// Advances from the model time (at or after `a`) to `b`'s time. With `hold_depth_m`, the
    /// culture above that depth leaves at its own composition (harvest, overflow: what the
    /// level control does and the records do not show), which changes no concentration. The
    /// flux corrections, when not 0, are added at the end.
    pub(crate) fn advance(&mut self, a: &PlantRecord, b: &PlantRecord, hold_depth_m: Option<f64>) {
        let span = b.time_s - a.time_s;
        let from_s = self.time_s;
        let area_m2 = self.raceway.params().geometry.surface_area_m2;
        while self.time_s < b.time_s - 1e-9 {
            let w = ((self.time_s - a.time_s) / span).clamp(0.0, 1.0);
            let lerp = |x: f64, y: f64| x + w * (y - x);
            let culture_temperature_c = lerp(a.culture_temperature_c, b.culture_temperature_c);
            let weather = Weather {
                global_irradiance_w_m2: lerp(a.global_irradiance_w_m2, b.global_irradiance_w_m2)
                    .max(0.0),
                air_temperature_c: culture_temperature_c,
                relative_humidity_percent: 50.0,
                wind_speed_m_s: 1.0,
                culture_temperature_c,
            };
            let harvest_flow_l_min = hold_depth_m.map_or(0.0, |depth_m| {
                ((self.raceway.depth_m() - depth_m) * area_m2 * 1000.0 / HOLD_DEPTH_TAU_MIN)
                    .clamp(0.0, 150.0)
            });
            let inputs = ModelInputs {
                co2_flow_l_min: self
                    .co2_line
                    .step(lerp(a.co2_flow_l_min, b.co2_flow_l_min).max(0.0) * self.co2_gain),
                air_flow_l_min: self
                    .air_line
                    .step(lerp(a.air_flow_l_min, b.air_flow_l_min).max(0.0)),
                dilution_flow_l_min: a.dilution_flow_l_min,
                harvest_flow_l_min,
            };
            let dt = (b.time_s - self.time_s).min(1.0);
            self.raceway.step(dt, &weather, &inputs);
            self.time_s += dt;
        }
        if self.dic_flux_mol_m3_s != 0.0 || self.oxygen_flux_mol_m3_s != 0.0 {
            let advanced_s = self.time_s - from_s;
            self.raceway.shift_composition(
                self.dic_flux_mol_m3_s * advanced_s,
                0.0,
                self.oxygen_flux_mol_m3_s * advanced_s,
            );
        }
    }
}

/// Time constant of the depth hold of [`DrivenModel::advance`], min.
const HOLD_DEPTH_TAU_MIN: f64 = 1.0;

fn initial_params(
    first: &PlantRecord,
    params: &PlantParams,
    options: &EstimateOptions,
    alkalinity_eq_m3: f64,
) -> PlantParams {
    let mut p = params.clone();
    p.initial.ph = first.ph.unwrap_or(p.initial.ph);
    p.initial.do_percent = first.do_percent.unwrap_or(p.initial.do_percent);
    p.initial.depth_m = options.depth_m;
    p.initial.biomass_g_m3 = options.biomass_g_m3;
    p.initial.alkalinity_eq_m3 = alkalinity_eq_m3;
    p
}

/// Runs the model over usable `records` from the first one at `alkalinity_eq_m3`; the fit.
pub fn window_fit(
    records: &[PlantRecord],
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &EstimateOptions,
    alkalinity_eq_m3: f64,
) -> Result<WindowFit, EstimateError> {
    let records = check_records(records)?;
    run_window(records, params, actuators, options, alkalinity_eq_m3)
}

fn run_window(
    records: &[PlantRecord],
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &EstimateOptions,
    alkalinity_eq_m3: f64,
) -> Result<WindowFit, EstimateError> {
    let first = &records[0];
    let p = initial_params(first, params, options, alkalinity_eq_m3);
    let raceway = Raceway::new(&p, first.culture_temperature_c)?;
    let mut model = DrivenModel::new(raceway, actuators, first.time_s);
    let (mut ph_sq, mut do_sq, mut n) = (0.0, 0.0, 0usize);
    for pair in records.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        model.advance(a, b, None);
        let raceway = &model.raceway;
        if let (Some(ph), Some(dissolved_oxygen)) = (b.ph, b.do_percent) {
            let dp = raceway.ph(Site::S2) - ph;
            let dd = raceway.dissolved_oxygen_percent(Site::S2) - dissolved_oxygen;
            ph_sq += dp * dp;
            do_sq += dd * dd;
            n += 1;
        }
    }
    if n == 0 {
        return Err(EstimateError::TooFewRecords { records: 1 });
    }
    let nf = n as f64;
    Ok(WindowFit {
        cost: ph_sq / (PH_SCALE * PH_SCALE) / nf,
        ph_rmse: (ph_sq / nf).sqrt(),
        do_rmse_percent: (do_sq / nf).sqrt(),
        samples: n,
    })
}

/// Estimates the alkalinity (and the DIC at the window's end) from `records`.
pub fn estimate_state(
    records: &[PlantRecord],
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &EstimateOptions,
) -> Result<EstimatedState, EstimateError> {
    let (lo, hi) = options.alkalinity_bounds_eq_m3;
    if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo < hi && hi <= 200.0) {
        return Err(EstimateError::Option {
            name: "alkalinity_bounds_eq_m3",
            value: if lo.is_finite() && lo > 0.0 { hi } else { lo },
            reason: "must be 0 < low < high <= 200",
        });
    }
    let records = check_records(records)?;
    let mut evaluations = 0usize;
    let mut cost = |a: f64| -> Result<WindowFit, EstimateError> {
        evaluations += 1;
        run_window(records, params, actuators, options, a)
    };
    // Coarse grid, then golden section in the bracket around the best grid point.
    let step = (hi - lo) / (GRID_POINTS - 1) as f64;
    let mut best = (0usize, f64::INFINITY);
    for k in 0..GRID_POINTS {
        let c = cost(lo + step * k as f64)?.cost;
        if c < best.1 {
            best = (k, c);
        }
    }
    let centre = lo + step * best.0 as f64;
    let (mut a, mut b) = ((centre - step).max(lo), (centre + step).min(hi));
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let mut x1 = b - ratio * (b - a);
    let mut x2 = a + ratio * (b - a);
    let mut f1 = cost(x1)?.cost;
    let mut f2 = cost(x2)?.cost;
    for _ in 0..GOLDEN_ITERATIONS {
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - ratio * (b - a);
            f1 = cost(x1)?.cost;
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + ratio * (b - a);
            f2 = cost(x2)?.cost;
        }
    }
    let mut estimate = if f1 <= f2 { x1 } else { x2 };
    if best.1 < f1.min(f2) {
        estimate = centre;
    }
    let fit = cost(estimate)?;
    let last = records
        .iter()
        .rev()
        .find(|r| r.ph.is_some())
        .unwrap_or(&records[0]);
    let p = initial_params(last, params, options, estimate);
    let at_end = Raceway::new(&p, last.culture_temperature_c)?;
    Ok(EstimatedState {
        alkalinity_eq_m3: estimate,
        dic_mol_m3: at_end.carbon_inventory_mol() / at_end.volume_m3(),
        window_minutes: (records[records.len() - 1].time_s - records[0].time_s) / 60.0,
        window_ph_rmse: fit.ph_rmse,
        window_do_rmse_percent: fit.do_rmse_percent,
        evaluations,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    /// Records of the model itself run at `alkalinity` over `hours` of a night with air on and
    /// a CO₂ pulse, every `period_s`.
    fn synthetic(alkalinity: f64, hours: f64, period_s: f64) -> Vec<PlantRecord> {
        let mut p = PlantParams::default();
        p.initial.alkalinity_eq_m3 = alkalinity;
        p.initial.ph = 8.2;
        let actuators = ActuatorConfig::default();
        let mut model = Raceway::new(&p, 24.0).unwrap();
        let mut co2_line = LineDelay::new(actuators.co2_line_delay_s);
        let mut air_line = LineDelay::new(actuators.air_delay_s);
        let mut out = Vec::new();
        let steps = (hours * 3600.0) as usize;
        let co2 = |t: f64| {
            if (3600.0..5400.0).contains(&t) {
                3.0
            } else {
                0.0
            }
        };
        let record = |t: f64, m: &Raceway| PlantRecord {
            time_s: t,
            ph: Some(m.ph(Site::S2)),
            do_percent: Some(m.dissolved_oxygen_percent(Site::S2)),
            culture_temperature_c: 24.0,
            global_irradiance_w_m2: 0.0,
            air_flow_l_min: 200.0,
            dilution_flow_l_min: 0.0,
            co2_flow_l_min: co2(t),
        };
        out.push(record(0.0, &model));
        for s in 0..steps {
            let t = s as f64;
            let weather = Weather {
                global_irradiance_w_m2: 0.0,
                air_temperature_c: 24.0,
                relative_humidity_percent: 50.0,
                wind_speed_m_s: 1.0,
                culture_temperature_c: 24.0,
            };
            let inputs = ModelInputs {
                co2_flow_l_min: co2_line.step(co2(t)),
                air_flow_l_min: air_line.step(200.0),
                dilution_flow_l_min: 0.0,
                harvest_flow_l_min: 0.0,
            };
            model.step(1.0, &weather, &inputs);
            let t1 = t + 1.0;
            if (t1 % period_s).abs() < 1e-9 {
                out.push(record(t1, &model));
            }
        }
        out
    }

    #[test]
    fn the_alkalinity_of_a_model_plant_is_recovered_from_its_records() {
        let mut options = EstimateOptions::from_params(&PlantParams::default());
        options.depth_m = 0.15;
        for (truth, period_s) in [(7.0, 60.0), (15.0, 10.0)] {
            let records = synthetic(truth, 3.0, period_s);
            let e = estimate_state(
                &records,
                &PlantParams::default(),
                &ActuatorConfig::default(),
                &options,
            )
            .unwrap();
            assert!(
                (e.alkalinity_eq_m3 - truth).abs() < 0.3,
                "truth {truth}: {e:?}"
            );
            assert!(e.window_ph_rmse < 0.01, "{e:?}");
            assert!((e.window_minutes - 180.0).abs() < 1e-9);
            assert!(
                e.dic_mol_m3 > 0.5 * truth && e.dic_mol_m3 < 1.5 * truth,
                "{e:?}"
            );
        }
    }

    /// [`window_fit`] of `records` with the default plant, actuators and options, A = 10.
    fn fit_with_defaults(records: &[PlantRecord]) -> Result<WindowFit, EstimateError> {
        window_fit(
            records,
            &PlantParams::default(),
            &ActuatorConfig::default(),
            &EstimateOptions::from_params(&PlantParams::default()),
            10.0,
        )
    }

    #[test]
    fn bad_records_are_named() {
        let mut records = synthetic(10.0, 0.1, 60.0);
        records[2].co2_flow_l_min = 1e300;
        let err = estimate_state(
            &records,
            &PlantParams::default(),
            &ActuatorConfig::default(),
            &EstimateOptions::from_params(&PlantParams::default()),
        )
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            "state estimation: record 2 co2_flow_l_min: value 1e300 is not usable"
        );
        let mut backwards = synthetic(10.0, 0.1, 60.0);
        backwards[3].time_s = 0.0;
        assert!(matches!(
            fit_with_defaults(&backwards),
            Err(EstimateError::NotIncreasing { index: 3, .. })
        ));
        let none: Vec<PlantRecord> = synthetic(10.0, 0.1, 60.0)
            .into_iter()
            .map(|r| PlantRecord { ph: None, ..r })
            .collect();
        assert!(matches!(
            fit_with_defaults(&none),
            Err(EstimateError::TooFewRecords { records: 0 })
        ));
    }
}

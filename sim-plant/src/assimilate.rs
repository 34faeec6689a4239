//! A twin that tracks the plant: online estimation of the culture's slow state from past
//! measurements only, and k-step-ahead prediction from each estimate.
//!
//! Inputs are what the phagent daemon records ([`PlantRecord`]: pH, DO, culture temperature,
//! irradiance, air, dilution and measured CO₂ flow, at any period ≥ 1 s). Depth and biomass are
//! the caller's ([`TwinOptions`]); the twin holds both (the level control keeps the depth, and
//! what is harvested, which the records do not show, leaves at the culture's own composition; the
//! photosynthetic activity below absorbs a biomass that differs from the caller's).
//!
//! # Method: an extended Kalman filter on a reduced state, Jacobians by finite differences
//!
//! The twin is the full model ([`Raceway`], ≈ 110 states: DIC, alkalinity and O₂ in every
//! compartment) run with the measured inputs. The filter's state is a few scalars that the data
//! can inform: always the culture's mean pH L (a uniform shift of every cell's pH, the DIC
//! following by the charge balance), the alkalinity A (eq m⁻³; shifted at a fixed pH, so the
//! DIC moves with it) and a uniform correction of the dissolved O₂ (mol m⁻³); by default also
//! the photosynthetic activity φ (a factor on μ_max); optionally ([`TwinStates`]) a DIC and an O₂ source the model lacks
//! (mol m⁻³ h⁻¹, carried into the forecasts) and a CO₂ gain (a factor on the measured CO₂ flow).
//! Every [`TwinOptions::update_period_s`] (default 60 s) with a pH reading:
//!
//! 1. predict: the covariance P is carried by F, the Jacobian of the reduced state over the
//!    interval, obtained by running one perturbed copy of the twin alongside it per estimated
//!    scalar, plus the process noise Q·Δt;
//! 2. update: H, the sensitivity of pH and DO at S2 to L, A and the O₂ correction at this
//!    instant (perturbed copies, no run needed: ≈ 1, 0 and 0 for the pH; the other scalars act
//!    only through F), and a sequential scalar Kalman update (Joseph form) with the mean
//!    measured − twin pH, then DO, over the interval's records (one record at the default
//!    period and 1-min data);
//! 3. the correction is applied to the twin: every cell's pH, A (at a fixed pH) and O₂ shifted,
//!    μ_max scaled.
//!
//! Why the mean pH and not the DIC as the carbon coordinate: a pH reading is the logarithm of
//! CO₂(aq), ≈ DIC − A near pH 8 (0.01–0.2 mol m⁻³ out of ≈ 10), so in (DIC, A) coordinates it is
//! a strongly curved function of two nearly collinear scalars, and the first-order update turned
//! zero-mean noise on the readings into a drift of A (on the model's own plant, white noise of
//! 0.003 pH on 1-min readings took A from 10.4 to 12.0 in a day, 0.01 pH to 19; now 10.2 for
//! both, 10.2 without noise: `examples/twin_on_model_plant.rs`). In (L, A) the
//! reading is linear in L and independent of A at the instant; A is learnt from how the pH
//! moves (F), where the buffer acts. The DIC random walk of [`TwinNoise`] is carried into L by
//! the pH's sensitivity to the DIC at the current state. The finite-difference steps are small
//! (1e-3 pH and eq m⁻³; a DIC step of 1e-3 mol m⁻³ for that sensitivity): steps of 0.05 mol m⁻³
//! gave a biased H and an overconfident, stuck estimate of A on a model plant.
//!
//! Why this and not the alternatives: a full-state EKF or UKF would need 110-dimensional
//! Jacobians or 220 sigma-point runs per update (far over the 5 s per day budget); a
//! moving-horizon re-estimation with `estimate_state`-style 1-D searches re-runs hours of model
//! per cost evaluation (≈ 20 s per day at a window of 6 h re-estimated hourly) and estimates one
//! parameter at a time. The reduced EKF costs one model run per estimated scalar plus one per
//! simulated interval (five with the default states), is deterministic, reads each pH in a
//! coordinate it is linear in (the CO₂ steps, the light and the air then tell A over time), and
//! gives an uncertainty with each estimate. A pH probe offset is not estimated: a constant
//! offset and a correction of the mean pH look the same to a reading at any instant, and the
//! dynamics separate them only weakly.
//!
//! Prediction: every [`TwinOptions::forecast_period_s`] (default 600 s) after an update with pH
//! and DO, a copy of the twin runs ahead with the measured inputs and no measurements, and its pH
//! and DO at S2 are scored against the records at each horizon. A target is scored only when a
//! record with both readings lies exactly at the horizon and no gap of more than
//! [`MAX_RECORD_GAP_S`] lies between; the persistence forecast (the reading at the origin) is
//! scored on the same points as a baseline. Records further apart than [`MAX_RECORD_GAP_S`]
//! split the run: after a gap the twin restarts from the measured pH and DO at the estimated A
//! and φ, whose variance grows by the process noise over the gap.

use std::collections::BTreeMap;
use std::ops::Range;

use serde::Serialize;

use crate::actuators::ActuatorConfig;
use crate::estimate::{check_record, DrivenModel, EstimateError, PlantRecord, MAX_RECORD_GAP_S};
use crate::model::{ModelError, Raceway, Site};
use crate::params::PlantParams;

/// The default forecast horizons, min.
pub const DEFAULT_HORIZONS_MIN: [u32; 2] = [30, 60];

/// Reduced state: the culture's mean pH, alkalinity (at a fixed pH), O₂ correction, activity,
/// DIC and O₂ flux corrections, CO₂ gain.
const DIM: usize = 7;
const C: usize = 0;
const A: usize = 1;
const O: usize = 2;
const F: usize = 3;
const BC: usize = 4;
const BO: usize = 5;
const G: usize = 6;

/// Finite-difference steps of the scalars (pH, eq m⁻³, mol m⁻³, –, mol m⁻³ h⁻¹, mol m⁻³ h⁻¹,
/// –).
const PERTURBATION: [f64; DIM] = [1e-3, 1e-3, 1e-4, 1e-3, 1e-3, 1e-4, 1e-3];

/// The DIC step by which the pH's sensitivity to carbon is taken, mol m⁻³: small against
/// CO₂(aq) (0.01–0.2 mol m⁻³ at pH 7.5–8.7), to which pH responds logarithmically.
const DIC_STEP_MOL_M3: f64 = 1e-3;

/// Bounds kept on the alkalinity, eq m⁻³, and the activity.
const ALKALINITY_BOUNDS_EQ_M3: (f64, f64) = (1.0, 100.0);
const ACTIVITY_BOUNDS: (f64, f64) = (0.2, 3.0);
const CO2_GAIN_BOUNDS: (f64, f64) = (0.3, 3.0);

type Matrix = [[f64; DIM]; DIM];

/// Errors of the twin.
#[derive(Debug, thiserror::Error)]
pub enum AssimilateError {
    /// A record is unusable (value, order) or too few records.
    #[error(transparent)]
    Record(#[from] EstimateError),
    /// An option is out of range.
    #[error("twin: option {name}: value {value} {reason}")]
    Option {
        /// The option.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
    /// The model refused a state.
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// Noise of the filter: measurement and process standard deviations, and the prior.
///
/// The defaults are set from the plant and the model, not fitted: pH 0.01 (10× the logged noise,
/// for the mismatch of one model compartment and a probe), DO 3 %; the DIC random walk
/// 0.1 mol m⁻³ per √h (≈ 10 % of the carbon that 4 L/min of CO₂ brings in an hour: the model's
/// uncertainty on transfer and uptake), A 0.5 eq m⁻³ per √day (a tenth of the volume replaced
/// a day by a make-up water 5 eq m⁻³ off), O₂ 0.02 mol m⁻³ per √h (≈ 8 % of saturation),
/// φ 0.1 per √h; the flux corrections of DIC and O₂ a random walk of 0.05 mol m⁻³ h⁻¹ per √h
/// from a prior of 0 ± 0.15 mol m⁻³ h⁻¹ (≈ 20 % of the noon photosynthetic flux of
/// ≈ 0.7 mol m⁻³ h⁻¹: the model's flux errors that persist over hours); the prior A = the
/// parameter set's A₀ ± 3 eq m⁻³, φ = 1 ± 0.2, the culture's mean pH = the first reading
/// ± 0.02 (a reading's noise and the pH's spread along the channel). The filter's carbon
/// coordinate is the mean pH (module doc); the DIC random walk is carried into it by the pH's
/// sensitivity to the DIC at the current state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TwinNoise {
    /// pH measurement, pH.
    pub ph_sd: f64,
    /// DO measurement, % of saturation.
    pub do_sd_percent: f64,
    /// DIC random walk, mol m⁻³ per √h.
    pub dic_sd_per_sqrt_h: f64,
    /// Alkalinity random walk, eq m⁻³ per √day.
    pub alkalinity_sd_per_sqrt_day: f64,
    /// O₂ random walk, mol m⁻³ per √h.
    pub oxygen_sd_per_sqrt_h: f64,
    /// Activity random walk, per √h.
    pub activity_sd_per_sqrt_h: f64,
    /// Prior of the culture's mean pH around the first reading, pH.
    pub ph_prior_sd: f64,
    /// Prior of A, eq m⁻³.
    pub alkalinity_prior_sd: f64,
    /// Prior of the O₂ (after the first DO), mol m⁻³.
    pub oxygen_prior_sd: f64,
    /// Prior of the activity.
    pub activity_prior_sd: f64,
    /// Flux corrections (DIC and O₂) random walk, mol m⁻³ h⁻¹ per √h.
    pub flux_sd_per_sqrt_h: f64,
    /// Prior of the flux corrections, mol m⁻³ h⁻¹.
    pub flux_prior_sd: f64,
    /// CO₂ gain random walk, per √h.
    pub co2_gain_sd_per_sqrt_h: f64,
    /// Prior of the CO₂ gain (around 1).
    pub co2_gain_prior_sd: f64,
}

impl Default for TwinNoise {
    fn default() -> Self {
        TwinNoise {
            ph_sd: 0.01,
            do_sd_percent: 3.0,
            dic_sd_per_sqrt_h: 0.1,
            alkalinity_sd_per_sqrt_day: 0.5,
            oxygen_sd_per_sqrt_h: 0.02,
            activity_sd_per_sqrt_h: 0.1,
            ph_prior_sd: 0.02,
            alkalinity_prior_sd: 3.0,
            oxygen_prior_sd: 0.05,
            activity_prior_sd: 0.2,
            flux_sd_per_sqrt_h: 0.05,
            flux_prior_sd: 0.15,
            co2_gain_sd_per_sqrt_h: 0.05,
            co2_gain_prior_sd: 0.3,
        }
    }
}

/// The optional scalars of the filter's state, each estimated or held (activity 1, flux
/// corrections 0, CO₂ gain 1). DIC, A and O₂ are always estimated. The default is the activity
/// alone: on the shared data the others did not lower the 60-min pH error (CALIBRATION.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct TwinStates {
    /// Photosynthetic activity φ (factor on μ_max).
    pub activity: bool,
    /// A DIC source the model lacks, mol m⁻³ h⁻¹ (carried into the forecasts).
    pub dic_flux: bool,
    /// An O₂ source the model lacks, mol m⁻³ h⁻¹ (carried into the forecasts).
    pub oxygen_flux: bool,
    /// CO₂ gain: a factor on the measured CO₂ flow (diffuser efficiency, meter calibration).
    pub co2_gain: bool,
}

impl Default for TwinStates {
    fn default() -> Self {
        TwinStates {
            activity: true,
            dic_flux: false,
            oxygen_flux: false,
            co2_gain: false,
        }
    }
}

impl TwinStates {
    /// Which of the seven scalars are estimated, in the filter's order.
    fn active(&self) -> [bool; DIM] {
        [
            true,
            true,
            true,
            self.activity,
            self.dic_flux,
            self.oxygen_flux,
            self.co2_gain,
        ]
    }
}

/// What the twin takes from the caller.
#[derive(Clone, Debug, PartialEq)]
pub struct TwinOptions {
    /// Culture depth held, m.
    pub depth_m: f64,
    /// Biomass held, g m⁻³.
    pub biomass_g_m3: f64,
    /// Least time between two filter updates, s.
    pub update_period_s: f64,
    /// Least time between two forecast origins, s.
    pub forecast_period_s: f64,
    /// Forecast horizons, min.
    pub horizons_min: Vec<u32>,
    /// Which of the optional scalars are estimated (DIC, A and O₂ always are).
    pub states: TwinStates,
    /// Time between two entries of [`TwinSummary::estimates`], s.
    pub estimate_log_period_s: f64,
    /// The filter's noise.
    pub noise: TwinNoise,
}

impl TwinOptions {
    /// Depth and biomass from the parameter set's initial values; updates every minute,
    /// forecasts every 10 min at 30 and 60 min, activity estimated, an estimate logged hourly.
    pub fn from_params(params: &PlantParams) -> TwinOptions {
        TwinOptions {
            depth_m: params.initial.depth_m,
            biomass_g_m3: params.initial.biomass_g_m3,
            update_period_s: 60.0,
            forecast_period_s: 600.0,
            horizons_min: DEFAULT_HORIZONS_MIN.to_vec(),
            states: TwinStates::default(),
            estimate_log_period_s: 3600.0,
            noise: TwinNoise::default(),
        }
    }

    fn validate(&self) -> Result<(), AssimilateError> {
        let bad = |name, value, reason| {
            Err(AssimilateError::Option {
                name,
                value,
                reason,
            })
        };
        let n = &self.noise;
        for (name, value, lo, hi) in [
            ("depth_m", self.depth_m, 0.05, 0.3),
            ("biomass_g_m3", self.biomass_g_m3, 0.0, 5000.0),
            ("update_period_s", self.update_period_s, 1.0, 3600.0),
            ("forecast_period_s", self.forecast_period_s, 1.0, 86400.0),
            (
                "estimate_log_period_s",
                self.estimate_log_period_s,
                1.0,
                1e7,
            ),
            ("noise.ph_sd", n.ph_sd, 1e-5, 1.0),
            ("noise.do_sd_percent", n.do_sd_percent, 1e-3, 100.0),
            ("noise.dic_sd_per_sqrt_h", n.dic_sd_per_sqrt_h, 0.0, 100.0),
            (
                "noise.alkalinity_sd_per_sqrt_day",
                n.alkalinity_sd_per_sqrt_day,
                0.0,
                100.0,
            ),
            (
                "noise.oxygen_sd_per_sqrt_h",
                n.oxygen_sd_per_sqrt_h,
                0.0,
                10.0,
            ),
            (
                "noise.activity_sd_per_sqrt_h",
                n.activity_sd_per_sqrt_h,
                0.0,
                10.0,
            ),
            ("noise.ph_prior_sd", n.ph_prior_sd, 0.0, 2.0),
            (
                "noise.alkalinity_prior_sd",
                n.alkalinity_prior_sd,
                0.0,
                100.0,
            ),
            ("noise.oxygen_prior_sd", n.oxygen_prior_sd, 0.0, 10.0),
            ("noise.activity_prior_sd", n.activity_prior_sd, 0.0, 10.0),
            ("noise.flux_sd_per_sqrt_h", n.flux_sd_per_sqrt_h, 0.0, 10.0),
            ("noise.flux_prior_sd", n.flux_prior_sd, 0.0, 10.0),
            (
                "noise.co2_gain_sd_per_sqrt_h",
                n.co2_gain_sd_per_sqrt_h,
                0.0,
                10.0,
            ),
            ("noise.co2_gain_prior_sd", n.co2_gain_prior_sd, 0.0, 10.0),
        ] {
            if !(value.is_finite() && (lo..=hi).contains(&value)) {
                return bad(name, value, "is out of range");
            }
        }
        if self.horizons_min.is_empty() {
            return bad("horizons_min", 0.0, "must name at least one horizon");
        }
        for &h in &self.horizons_min {
            if !(1..=1440).contains(&h) {
                return bad("horizons_min", f64::from(h), "must be in 1..=1440 min");
            }
        }
        Ok(())
    }
}

/// The twin's estimate at one instant.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TwinEstimate {
    /// Time, s (the records' time base).
    pub time_s: f64,
    /// Alkalinity A (culture mean), eq m⁻³.
    pub alkalinity_eq_m3: f64,
    /// Its standard deviation.
    pub alkalinity_sd_eq_m3: f64,
    /// DIC (culture mean), mol m⁻³.
    pub dic_mol_m3: f64,
    /// Its standard deviation.
    pub dic_sd_mol_m3: f64,
    /// Photosynthetic activity φ (factor on the parameter set's μ_max).
    pub activity: f64,
    /// Its standard deviation.
    pub activity_sd: f64,
    /// DIC flux correction (a source the model lacks; negative: a sink), mol m⁻³ h⁻¹.
    pub dic_flux_mol_m3_h: f64,
    /// O₂ flux correction, mol m⁻³ h⁻¹.
    pub oxygen_flux_mol_m3_h: f64,
    /// CO₂ gain (factor on the measured CO₂ flow).
    pub co2_gain: f64,
    /// Its standard deviation.
    pub co2_gain_sd: f64,
    /// The twin's pH at S2.
    pub ph: f64,
    /// The twin's DO at S2, %.
    pub do_percent: f64,
}

/// Forecast errors at one horizon.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct HorizonStats {
    /// The horizon, min.
    pub horizon_min: u32,
    /// Forecasts scored.
    pub samples: usize,
    /// Forecast origins whose target was not scored (no record with pH and DO exactly at the
    /// horizon, a gap in between, or past the end).
    pub unscored_origins: usize,
    /// pH RMSE at S2.
    pub ph_rmse: f64,
    /// Mean forecast − measured pH.
    pub ph_bias: f64,
    /// DO RMSE at S2, %.
    pub do_rmse_percent: f64,
    /// Mean forecast − measured DO, %.
    pub do_bias_percent: f64,
    /// pH RMSE of persistence (the pH at the origin) on the same points.
    pub persistence_ph_rmse: f64,
    /// DO RMSE of persistence on the same points, %.
    pub persistence_do_rmse_percent: f64,
}

#[derive(Clone, Copy, Debug, Default)]
struct HorizonAccumulator {
    n: usize,
    unscored: usize,
    ph_sq: f64,
    ph_sum: f64,
    do_sq: f64,
    do_sum: f64,
    ph_persist_sq: f64,
    do_persist_sq: f64,
}

impl HorizonAccumulator {
    fn stats(&self, horizon_min: u32) -> HorizonStats {
        let n = self.n.max(1) as f64;
        let rms = |sq: f64| {
            if self.n == 0 {
                f64::NAN
            } else {
                (sq / n).sqrt()
            }
        };
        HorizonStats {
            horizon_min,
            samples: self.n,
            unscored_origins: self.unscored,
            ph_rmse: rms(self.ph_sq),
            ph_bias: self.ph_sum / n,
            do_rmse_percent: rms(self.do_sq),
            do_bias_percent: self.do_sum / n,
            persistence_ph_rmse: rms(self.ph_persist_sq),
            persistence_do_rmse_percent: rms(self.do_persist_sq),
        }
    }
}

/// What a run of the twin over records gives.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Assimilation {
    /// Forecast errors keyed by horizon in minutes (`"30"`, `"60"`).
    pub prediction: BTreeMap<String, HorizonStats>,
    /// The twin's run.
    pub twin: TwinSummary,
}

/// The twin's run: method, estimates, counts.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TwinSummary {
    /// The estimation method, in words.
    pub method: &'static str,
    /// The estimate after the last record.
    pub final_estimate: TwinEstimate,
    /// Estimates every [`TwinOptions::estimate_log_period_s`].
    pub estimates: Vec<TwinEstimate>,
    /// Filter updates.
    pub updates: usize,
    /// Forecasts run.
    pub forecasts: usize,
    /// Runs between gaps.
    pub segments: usize,
    /// RMSE of the twin's pH at S2 just before each update (one update period ahead).
    pub innovation_ph_rmse: f64,
    /// The same for DO, %.
    pub innovation_do_rmse_percent: f64,
    /// The optional scalars estimated.
    pub states: TwinStates,
    /// The noise used.
    pub noise: TwinNoise,
    /// Wall time, s.
    pub wall_s: f64,
}

/// Method string of [`TwinSummary::method`].
pub const METHOD: &str = "extended Kalman filter on the culture's mean pH, alkalinity (at a fixed pH), O2 and the optional scalars of 'states' over the full model, Jacobians by finite differences";

/// The running twin: the model at the current estimate and the filter's covariance.
#[derive(Clone, Debug)]
struct Twin {
    model: DrivenModel,
    params: PlantParams,
    actuators: ActuatorConfig,
    options: TwinOptions,
    /// Activity φ.
    activity: f64,
    covariance: Matrix,
    /// Perturbed copies since the last update (for F), with the scalar each is perturbed in.
    perturbed: Vec<(usize, DrivenModel)>,
    /// Sums of measured − twin pH and DO at S2 since the last update, and their counts.
    pending_ph: (f64, usize),
    pending_do: (f64, usize),
    last_update_s: f64,
    updates: usize,
    innovation_ph_sq: f64,
    innovation_do_sq: f64,
    innovations_ph: usize,
    innovations_do: usize,
}

impl Twin {
    /// A twin started at `first` (which must have pH and DO) from the prior: A₀ of `params`,
    /// φ = 1, DIC from the measured pH at A₀, O₂ from the measured DO.
    fn new(
        first: &PlantRecord,
        params: &PlantParams,
        actuators: &ActuatorConfig,
        options: &TwinOptions,
    ) -> Result<Twin, AssimilateError> {
        options.validate()?;
        check_record(0, first)?;
        let n = &options.noise;
        let mut covariance = [[0.0; DIM]; DIM];
        covariance[A][A] = n.alkalinity_prior_sd.powi(2);
        let active = options.states.active();
        for (i, sd) in [
            (F, n.activity_prior_sd),
            (BC, n.flux_prior_sd),
            (BO, n.flux_prior_sd),
            (G, n.co2_gain_prior_sd),
        ] {
            if active[i] {
                covariance[i][i] = sd.powi(2);
            }
        }
        let mut twin = Twin {
            model: start_model(
                first,
                params,
                actuators,
                options,
                params.initial.alkalinity_eq_m3,
                1.0,
            )?,
            params: params.clone(),
            actuators: *actuators,
            options: options.clone(),
            activity: 1.0,
            covariance,
            perturbed: Vec::new(),
            pending_ph: (0.0, 0),
            pending_do: (0.0, 0),
            last_update_s: first.time_s,
            updates: 0,
            innovation_ph_sq: 0.0,
            innovation_do_sq: 0.0,
            innovations_ph: 0,
            innovations_do: 0,
        };
        twin.reset_fast_states();
        twin.perturb();
        Ok(twin)
    }

    /// Restarts the twin at `record` (after a gap) from its measured pH and DO at the current
    /// A and φ; the variances of A and φ grow by the process noise over the gap.
    fn restart(&mut self, record: &PlantRecord) -> Result<(), AssimilateError> {
        let gap_s = (record.time_s - self.model.time_s).max(0.0);
        let alkalinity = self.coordinates(&self.model)[A];
        let carried = (
            self.model.dic_flux_mol_m3_s,
            self.model.oxygen_flux_mol_m3_s,
            self.model.co2_gain,
        );
        self.model = start_model(
            record,
            &self.params,
            &self.actuators,
            &self.options,
            alkalinity,
            self.activity,
        )?;
        (
            self.model.dic_flux_mol_m3_s,
            self.model.oxygen_flux_mol_m3_s,
            self.model.co2_gain,
        ) = carried;
        let q = self.process_noise(gap_s);
        for (i, row) in self.covariance.iter_mut().enumerate() {
            for (j, value) in row.iter_mut().enumerate() {
                if i == C || i == O || j == C || j == O {
                    *value = 0.0;
                }
            }
            row[i] += q[i];
        }
        self.reset_fast_states();
        self.last_update_s = record.time_s;
        self.pending_ph = (0.0, 0);
        self.pending_do = (0.0, 0);
        self.perturb();
        Ok(())
    }

    /// Prior variances of the mean pH and the O₂ correction.
    fn reset_fast_states(&mut self) {
        let n = &self.options.noise;
        self.covariance[C][C] = n.ph_prior_sd.powi(2);
        self.covariance[O][O] = n.oxygen_prior_sd.powi(2);
    }

    /// The process noise over `dt_s`; the DIC random walk carried into the mean pH by the pH's
    /// sensitivity to the DIC now.
    fn process_noise(&self, dt_s: f64) -> [f64; DIM] {
        let n = &self.options.noise;
        let (h, d) = (dt_s / 3600.0, dt_s / 86400.0);
        let mut shifted = self.model.raceway.clone();
        shifted.shift_composition(DIC_STEP_MOL_M3, 0.0, 0.0);
        let ph_per_dic = (shifted.mean_ph() - self.model.raceway.mean_ph()) / DIC_STEP_MOL_M3;
        let ph_per_dic = if ph_per_dic.is_finite() {
            ph_per_dic
        } else {
            0.0
        };
        let q = [
            (ph_per_dic * n.dic_sd_per_sqrt_h).powi(2) * h,
            n.alkalinity_sd_per_sqrt_day.powi(2) * d,
            n.oxygen_sd_per_sqrt_h.powi(2) * h,
            n.activity_sd_per_sqrt_h.powi(2) * h,
            n.flux_sd_per_sqrt_h.powi(2) * h,
            n.flux_sd_per_sqrt_h.powi(2) * h,
            n.co2_gain_sd_per_sqrt_h.powi(2) * h,
        ];
        let active = self.options.states.active();
        std::array::from_fn(|i| if active[i] { q[i] } else { 0.0 })
    }

    /// Mean pH, mean A, mean O₂ of `model`, φ, the flux corrections in mol m⁻³ h⁻¹, the CO₂
    /// gain.
    fn coordinates(&self, model: &DrivenModel) -> [f64; DIM] {
        let r = &model.raceway;
        let v = r.volume_m3();
        [
            r.mean_ph(),
            r.charge_inventory_eq() / v,
            r.oxygen_inventory_mol() / v,
            r.params().bio.mu_max_s / self.params.bio.mu_max_s.max(f64::MIN_POSITIVE),
            model.dic_flux_mol_m3_s * 3600.0,
            model.oxygen_flux_mol_m3_s * 3600.0,
            model.co2_gain,
        ]
    }

    /// Starts the perturbed copies from the current twin.
    fn perturb(&mut self) {
        let active = self.options.states.active();
        self.perturbed = (0..DIM)
            .filter(|&i| active[i])
            .map(|i| {
                let mut copy = self.model.clone();
                apply(&mut copy, i, PERTURBATION[i], &self.params);
                (i, copy)
            })
            .collect();
    }

    /// Advances the twin (and its perturbed copies) from record `a` to record `b`.
    fn advance(&mut self, a: &PlantRecord, b: &PlantRecord) {
        let hold = Some(self.options.depth_m);
        self.model.advance(a, b, hold);
        for (_, copy) in &mut self.perturbed {
            copy.advance(a, b, hold);
        }
        let r = &self.model.raceway;
        if let Some(ph) = b.ph {
            self.pending_ph.0 += ph - r.ph(Site::S2);
            self.pending_ph.1 += 1;
        }
        if let Some(dissolved_oxygen) = b.do_percent {
            self.pending_do.0 += dissolved_oxygen - r.dissolved_oxygen_percent(Site::S2);
            self.pending_do.1 += 1;
        }
    }

    /// The filter update at the twin's current time with the readings of `record`; returns
    /// whether an update was made.
    fn update(&mut self, record: &PlantRecord) -> bool {
        let dt_s = record.time_s - self.last_update_s;
        if record.ph.is_none()
            || self.pending_ph.1 == 0
            || dt_s < self.options.update_period_s - 0.5
        {
            return false;
        }
        // Predict: F from the perturbed copies, P = F P Fᵀ + Q.
        let now = self.coordinates(&self.model);
        // A scalar held (not estimated) has no copy: its column stays the unit one.
        let mut jacobian: Matrix =
            std::array::from_fn(|i| std::array::from_fn(|j| f64::from(u8::from(i == j))));
        for &(j, ref copy) in &self.perturbed {
            let c = self.coordinates(copy);
            for i in 0..DIM {
                jacobian[i][j] = (c[i] - now[i]) / PERTURBATION[j];
            }
        }
        let mut p = mul_transpose(&mul(&jacobian, &self.covariance), &jacobian);
        let q = self.process_noise(dt_s);
        for (i, row) in p.iter_mut().enumerate() {
            row[i] += q[i];
        }
        // H at this instant: pH and DO at S2 of copies shifted in the mean pH, A at a fixed pH
        // and O (≈ 1, 0 and 0 for the pH; φ acts only through F).
        let ph0 = self.model.raceway.ph(Site::S2);
        let do0 = self.model.raceway.dissolved_oxygen_percent(Site::S2);
        let mut h_ph = [0.0; DIM];
        let mut h_do = [0.0; DIM];
        for i in [C, A, O] {
            let mut copy = self.model.clone();
            apply(&mut copy, i, PERTURBATION[i], &self.params);
            h_ph[i] = (copy.raceway.ph(Site::S2) - ph0) / PERTURBATION[i];
            h_do[i] = (copy.raceway.dissolved_oxygen_percent(Site::S2) - do0) / PERTURBATION[i];
        }
        let n = self.options.noise;
        let mut correction = [0.0; DIM];
        // The innovations: the mean measured − twin difference over the interval's records.
        let innovation_ph = self.pending_ph.0 / self.pending_ph.1 as f64;
        self.innovation_ph_sq += innovation_ph * innovation_ph;
        self.innovations_ph += 1;
        scalar_update(
            &mut p,
            &mut correction,
            &h_ph,
            innovation_ph,
            n.ph_sd.powi(2),
        );
        if self.pending_do.1 > 0 {
            let innovation_do = self.pending_do.0 / self.pending_do.1 as f64;
            self.innovation_do_sq += innovation_do * innovation_do;
            self.innovations_do += 1;
            // Linearised: the DO predicted after the pH correction.
            let shifted = innovation_do - dot(&h_do, &correction);
            scalar_update(
                &mut p,
                &mut correction,
                &h_do,
                shifted,
                n.do_sd_percent.powi(2),
            );
        }
        if correction
            .iter()
            .chain(p.iter().flatten())
            .all(|v| v.is_finite())
        {
            self.covariance = p;
            self.apply_correction(&correction);
        }
        self.model
            .raceway
            .set_biomass_g_m3(self.options.biomass_g_m3);
        self.last_update_s = record.time_s;
        self.pending_ph = (0.0, 0);
        self.pending_do = (0.0, 0);
        self.updates += 1;
        self.perturb();
        true
    }

    fn apply_correction(&mut self, correction: &[f64; DIM]) {
        let now = self.coordinates(&self.model);
        let (lo, hi) = ALKALINITY_BOUNDS_EQ_M3;
        let alkalinity_shift = (now[A] + correction[A]).clamp(lo, hi) - now[A];
        self.model
            .raceway
            .shift_at_ph(correction[C], alkalinity_shift, correction[O]);
        let (lo, hi) = ACTIVITY_BOUNDS;
        self.activity = (self.activity + correction[F]).clamp(lo, hi);
        self.model
            .raceway
            .set_mu_max_s(self.params.bio.mu_max_s * self.activity);
        self.model.dic_flux_mol_m3_s += correction[BC] / 3600.0;
        self.model.oxygen_flux_mol_m3_s += correction[BO] / 3600.0;
        let (lo, hi) = CO2_GAIN_BOUNDS;
        self.model.co2_gain = (self.model.co2_gain + correction[G]).clamp(lo, hi);
    }

    /// The current estimate.
    fn estimate(&self) -> TwinEstimate {
        let c = self.coordinates(&self.model);
        let sd = |i: usize| self.covariance[i][i].max(0.0).sqrt();
        // The DIC is a function of the mean pH and A: its variance through their covariance.
        let r = &self.model.raceway;
        let dic = r.carbon_inventory_mol() / r.volume_m3();
        let dic_per = |i: usize| {
            let mut copy = self.model.clone();
            apply(&mut copy, i, PERTURBATION[i], &self.params);
            let r = &copy.raceway;
            (r.carbon_inventory_mol() / r.volume_m3() - dic) / PERTURBATION[i]
        };
        let g = [dic_per(C), dic_per(A)];
        let p = &self.covariance;
        let dic_variance =
            g[0] * g[0] * p[C][C] + 2.0 * g[0] * g[1] * p[C][A] + g[1] * g[1] * p[A][A];
        TwinEstimate {
            time_s: self.model.time_s,
            alkalinity_eq_m3: c[A],
            alkalinity_sd_eq_m3: sd(A),
            dic_mol_m3: dic,
            dic_sd_mol_m3: dic_variance.max(0.0).sqrt(),
            activity: self.activity,
            activity_sd: sd(F),
            dic_flux_mol_m3_h: c[BC],
            oxygen_flux_mol_m3_h: c[BO],
            co2_gain: c[G],
            co2_gain_sd: sd(G),
            ph: self.model.raceway.ph(Site::S2),
            do_percent: self.model.raceway.dissolved_oxygen_percent(Site::S2),
        }
    }
}

/// The model at `record`'s measured pH and DO, alkalinity `alkalinity_eq_m3`, activity
/// `activity`.
fn start_model(
    record: &PlantRecord,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &TwinOptions,
    alkalinity_eq_m3: f64,
    activity: f64,
) -> Result<DrivenModel, AssimilateError> {
    let mut p = params.clone();
    p.initial.ph = record.ph.unwrap_or(p.initial.ph);
    p.initial.do_percent = record.do_percent.unwrap_or(p.initial.do_percent);
    p.initial.depth_m = options.depth_m;
    p.initial.biomass_g_m3 = options.biomass_g_m3;
    p.initial.alkalinity_eq_m3 = alkalinity_eq_m3;
    p.bio.mu_max_s = params.bio.mu_max_s * activity;
    let raceway = Raceway::new(&p, record.culture_temperature_c)?;
    Ok(DrivenModel::new(raceway, actuators, record.time_s))
}

/// Shifts scalar `i` of `model` by `delta`.
fn apply(model: &mut DrivenModel, i: usize, delta: f64, params: &PlantParams) {
    let raceway = &mut model.raceway;
    match i {
        C => raceway.shift_at_ph(delta, 0.0, 0.0),
        A => raceway.shift_at_ph(0.0, delta, 0.0),
        O => raceway.shift_composition(0.0, 0.0, delta),
        F => {
            let activity =
                raceway.params().bio.mu_max_s / params.bio.mu_max_s.max(f64::MIN_POSITIVE);
            raceway.set_mu_max_s(params.bio.mu_max_s * (activity + delta));
        }
        BC => model.dic_flux_mol_m3_s += delta / 3600.0,
        BO => model.oxygen_flux_mol_m3_s += delta / 3600.0,
        _ => model.co2_gain += delta,
    }
}

fn dot(a: &[f64; DIM], b: &[f64; DIM]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn mul(a: &Matrix, b: &Matrix) -> Matrix {
    let mut out = [[0.0; DIM]; DIM];
    for i in 0..DIM {
        for j in 0..DIM {
            out[i][j] = (0..DIM).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

fn mul_transpose(a: &Matrix, b: &Matrix) -> Matrix {
    let mut out = [[0.0; DIM]; DIM];
    for i in 0..DIM {
        for j in 0..DIM {
            out[i][j] = (0..DIM).map(|k| a[i][k] * b[j][k]).sum();
        }
    }
    out
}

/// One scalar Kalman update of (`p`, `x`) with measurement row `h`, innovation `innovation`
/// and variance `r`, Joseph form.
fn scalar_update(p: &mut Matrix, x: &mut [f64; DIM], h: &[f64; DIM], innovation: f64, r: f64) {
    let ph: [f64; DIM] = std::array::from_fn(|i| dot(&p[i], h));
    let s = dot(h, &ph) + r;
    if !(s.is_finite() && s > 0.0) {
        return;
    }
    let k: [f64; DIM] = std::array::from_fn(|i| ph[i] / s);
    for i in 0..DIM {
        x[i] += k[i] * innovation;
    }
    // P = (I − K H) P (I − K H)ᵀ + K r Kᵀ.
    let mut a = [[0.0; DIM]; DIM];
    for i in 0..DIM {
        for j in 0..DIM {
            a[i][j] = f64::from(u8::from(i == j)) - k[i] * h[j];
        }
    }
    let joseph = mul_transpose(&mul(&a, p), &a);
    // Plus K r Kᵀ, symmetrised against round-off.
    *p = std::array::from_fn(|i| {
        std::array::from_fn(|j| 0.5 * (joseph[i][j] + joseph[j][i]) + k[i] * r * k[j])
    });
}

/// Splits checked records into runs between gaps of more than [`MAX_RECORD_GAP_S`].
fn segments(records: &[PlantRecord]) -> Result<Vec<Range<usize>>, AssimilateError> {
    let mut out = Vec::new();
    let mut start = 0;
    for (index, r) in records.iter().enumerate() {
        check_record(index, r)?;
        if index > 0 {
            let dt = r.time_s - records[index - 1].time_s;
            if dt <= 0.0 {
                return Err(EstimateError::NotIncreasing {
                    index,
                    time_s: r.time_s,
                }
                .into());
            }
            if dt > MAX_RECORD_GAP_S {
                out.push(start..index);
                start = index;
            }
        }
    }
    if start < records.len() {
        out.push(start..records.len());
    }
    Ok(out)
}

/// Runs the twin over `records` (the estimates use past records only) and scores its forecasts.
pub fn assimilate(
    records: &[PlantRecord],
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &TwinOptions,
) -> Result<Assimilation, AssimilateError> {
    let started = std::time::Instant::now();
    options.validate()?;
    let runs = segments(records)?;
    let mut horizons: Vec<u32> = options.horizons_min.clone();
    horizons.sort_unstable();
    horizons.dedup();
    let mut scores = vec![HorizonAccumulator::default(); horizons.len()];
    let mut twin: Option<Twin> = None;
    let mut estimates = Vec::new();
    let mut next_log_s = f64::NEG_INFINITY;
    let (mut forecasts, mut segments_run) = (0usize, 0usize);
    for run in runs {
        let Some(first) = run
            .clone()
            .find(|&i| records[i].ph.is_some() && records[i].do_percent.is_some())
        else {
            continue;
        };
        if run.end - first < 2 {
            continue;
        }
        match twin.as_mut() {
            Some(t) => t.restart(&records[first])?,
            None => twin = Some(Twin::new(&records[first], params, actuators, options)?),
        }
        let Some(t) = twin.as_mut() else {
            continue;
        };
        segments_run += 1;
        let mut next_forecast_s = records[first].time_s + options.forecast_period_s;
        for i in first + 1..run.end {
            t.advance(&records[i - 1], &records[i]);
            if !t.update(&records[i]) {
                continue;
            }
            let now_s = records[i].time_s;
            if now_s >= next_log_s - 0.5 {
                estimates.push(t.estimate());
                next_log_s = now_s + options.estimate_log_period_s;
            }
            if now_s < next_forecast_s - 0.5 || records[i].do_percent.is_none() {
                continue;
            }
            next_forecast_s = now_s + options.forecast_period_s;
            forecasts += 1;
            forecast(t, records, i, run.end, &horizons, &mut scores);
        }
    }
    let Some(t) = twin else {
        return Err(EstimateError::TooFewRecords { records: 0 }.into());
    };
    let final_estimate = t.estimate();
    let rms = |sq: f64, n: usize| {
        if n == 0 {
            f64::NAN
        } else {
            (sq / n as f64).sqrt()
        }
    };
    Ok(Assimilation {
        prediction: horizons
            .iter()
            .zip(&scores)
            .map(|(&h, s)| (h.to_string(), s.stats(h)))
            .collect(),
        twin: TwinSummary {
            method: METHOD,
            final_estimate,
            estimates,
            updates: t.updates,
            forecasts,
            segments: segments_run,
            innovation_ph_rmse: rms(t.innovation_ph_sq, t.innovations_ph),
            innovation_do_rmse_percent: rms(t.innovation_do_sq, t.innovations_do),
            states: options.states,
            noise: options.noise,
            wall_s: started.elapsed().as_secs_f64(),
        },
    })
}

/// Runs a copy of `twin` from record `origin` over the records up to `end` with no readings
/// and scores it at each horizon.
fn forecast(
    twin: &Twin,
    records: &[PlantRecord],
    origin: usize,
    end: usize,
    horizons_min: &[u32],
    scores: &mut [HorizonAccumulator],
) {
    let o = &records[origin];
    let (Some(ph0), Some(do0)) = (o.ph, o.do_percent) else {
        return;
    };
    let mut copy = twin.model.clone();
    let last_s = o.time_s + 60.0 * f64::from(horizons_min.iter().copied().max().unwrap_or(0));
    let mut scored = vec![false; horizons_min.len()];
    for j in origin + 1..end {
        let r = &records[j];
        if r.time_s > last_s + 0.5 {
            break;
        }
        copy.advance(&records[j - 1], r, Some(twin.options.depth_m));
        let (Some(ph), Some(dissolved_oxygen)) = (r.ph, r.do_percent) else {
            continue;
        };
        for (k, &h) in horizons_min.iter().enumerate() {
            if (r.time_s - o.time_s - 60.0 * f64::from(h)).abs() < 0.5 {
                let model_ph = copy.raceway.ph(Site::S2);
                let model_do = copy.raceway.dissolved_oxygen_percent(Site::S2);
                let s = &mut scores[k];
                s.n += 1;
                s.ph_sq += (model_ph - ph).powi(2);
                s.ph_sum += model_ph - ph;
                s.do_sq += (model_do - dissolved_oxygen).powi(2);
                s.do_sum += model_do - dissolved_oxygen;
                s.ph_persist_sq += (ph0 - ph).powi(2);
                s.do_persist_sq += (do0 - dissolved_oxygen).powi(2);
                scored[k] = true;
            }
        }
    }
    for (s, done) in scores.iter_mut().zip(scored) {
        if !done {
            s.unscored += 1;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    /// The inputs of `hours` from midnight, one record a minute: a sunny day from 07:00 to
    /// 21:00, CO₂ in steps of 0–6 L/min while the sun is up, air switched 0/200/400 L/min, a
    /// make-up pulse every 3 h; no readings.
    fn inputs(hours: u32) -> Vec<PlantRecord> {
        (0..=hours * 60)
            .map(|minute| {
                let hour = f64::from(minute % 1440) / 60.0;
                let g = if (7.0..21.0).contains(&hour) {
                    850.0 * (std::f64::consts::PI * (hour - 7.0) / 14.0).sin()
                } else {
                    0.0
                };
                let co2 = if g > 200.0 {
                    [0.0, 2.0, 6.0, 4.0][(minute / 37 % 4) as usize]
                } else {
                    0.0
                };
                PlantRecord {
                    time_s: f64::from(minute) * 60.0,
                    ph: None,
                    do_percent: None,
                    culture_temperature_c: 24.0
                        + 4.0 * (std::f64::consts::PI * (hour - 10.0) / 12.0).sin(),
                    global_irradiance_w_m2: g,
                    air_flow_l_min: [0.0, 200.0, 400.0][(minute / 53 % 3) as usize],
                    dilution_flow_l_min: if minute % 180 < 4 { 35.0 } else { 0.0 },
                    co2_flow_l_min: co2,
                }
            })
            .collect()
    }

    /// `records` with the readings of the model itself run with `truth` from pH 8.3, DO 100 %
    /// (depth and biomass held as the twin holds them).
    fn simulated(truth: &PlantParams, records: &[PlantRecord]) -> Vec<PlantRecord> {
        simulated_with(truth, records, |_| {})
    }

    /// [`simulated`] with the driven model changed by `setup` first (CO₂ gain, fluxes).
    fn simulated_with(
        truth: &PlantParams,
        records: &[PlantRecord],
        setup: impl Fn(&mut DrivenModel),
    ) -> Vec<PlantRecord> {
        let options = TwinOptions::from_params(truth);
        let first = PlantRecord {
            ph: Some(8.3),
            do_percent: Some(100.0),
            ..records[0]
        };
        let mut model = start_model(
            &first,
            truth,
            &ActuatorConfig::default(),
            &options,
            truth.initial.alkalinity_eq_m3,
            1.0,
        )
        .unwrap();
        setup(&mut model);
        let mut out = vec![first];
        for pair in records.windows(2) {
            model.advance(&pair[0], &pair[1], Some(options.depth_m));
            model.raceway.set_biomass_g_m3(options.biomass_g_m3);
            out.push(PlantRecord {
                ph: Some(model.raceway.ph(Site::S2)),
                do_percent: Some(model.raceway.dissolved_oxygen_percent(Site::S2)),
                ..pair[1]
            });
        }
        out
    }

    #[test]
    fn the_twin_recovers_the_alkalinity_and_activity_of_a_model_plant() {
        let defaults = PlantParams::default();
        // The twin starts from the defaults' A₀ (11) and activity 1. Two days of a model plant:
        // a low buffer is recovered closely; a high one (pH less sensitive to the CO₂ steps)
        // only part of the way in two days (CALIBRATION.md gives the figures).
        for (alkalinity, activity, tolerance) in [(7.0, 1.0, 0.5), (16.0, 0.7, 2.5)] {
            let mut truth = defaults.clone();
            truth.initial.alkalinity_eq_m3 = alkalinity;
            truth.bio.mu_max_s = defaults.bio.mu_max_s * activity;
            let records = simulated(&truth, &inputs(48));
            let options = TwinOptions::from_params(&defaults);
            let result =
                assimilate(&records, &defaults, &ActuatorConfig::default(), &options).unwrap();
            let e = result.twin.final_estimate;
            assert!(
                (e.alkalinity_eq_m3 - alkalinity).abs() < tolerance,
                "A {alkalinity}: {e:?}"
            );
            assert!(
                (e.activity - activity).abs() < 0.1,
                "activity {activity}: {e:?}"
            );
            let h60 = result.prediction["60"];
            assert!(h60.samples > 250, "{h60:?}");
            assert!(h60.ph_rmse < 0.2 * h60.persistence_ph_rmse, "{h60:?}");
        }
    }

    #[test]
    fn white_noise_on_the_ph_readings_does_not_move_the_alkalinity() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        // The model's own plant at the twin's prior (A 11, activity 1): only the readings'
        // noise differs between the runs. Zero-mean noise must not push the estimate one way
        // (the filter with the DIC as its carbon coordinate fails this: 14.7 against 10.7 at
        // 0.01 pH).
        let defaults = PlantParams::default();
        let clean = simulated(&defaults, &inputs(24));
        let options = TwinOptions::from_params(&defaults);
        let run = |records: &[PlantRecord]| {
            assimilate(records, &defaults, &ActuatorConfig::default(), &options)
                .unwrap()
                .twin
                .final_estimate
        };
        let reference = run(&clean);
        assert!(
            (reference.alkalinity_eq_m3 - 11.0).abs() < 0.3,
            "{reference:?}"
        );
        for sd in [0.003, 0.01] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
            let noisy: Vec<PlantRecord> = clean
                .iter()
                .map(|r| {
                    let e: f64 = StandardNormal.sample(&mut rng);
                    PlantRecord {
                        ph: r.ph.map(|ph| ph + sd * e),
                        ..*r
                    }
                })
                .collect();
            let e = run(&noisy);
            assert!(
                (e.alkalinity_eq_m3 - reference.alkalinity_eq_m3).abs() < 0.5,
                "pH noise {sd}: A {} against {} without noise",
                e.alkalinity_eq_m3,
                reference.alkalinity_eq_m3
            );
        }
    }

    #[test]
    fn the_optional_co2_gain_and_dic_source_of_a_model_plant_are_recovered() {
        let defaults = PlantParams::default();
        let records = simulated_with(&defaults, &inputs(24), |m| {
            m.co2_gain = 0.7;
            m.dic_flux_mol_m3_s = 0.1 / 3600.0;
        });
        let mut options = TwinOptions::from_params(&defaults);
        options.states = TwinStates {
            activity: false,
            dic_flux: true,
            oxygen_flux: false,
            co2_gain: true,
        };
        let result = assimilate(&records, &defaults, &ActuatorConfig::default(), &options).unwrap();
        let e = result.twin.final_estimate;
        assert!((e.co2_gain - 0.7).abs() < 0.1, "{e:?}");
        assert!((e.dic_flux_mol_m3_h - 0.1).abs() < 0.05, "{e:?}");
        assert_eq!(result.twin.states, options.states);
    }

    #[test]
    fn forecasts_across_a_gap_are_not_scored() {
        let defaults = PlantParams::default();
        let full = simulated(&defaults, &inputs(12));
        // A 20-min gap: minutes 300..320 have no record.
        let gapped: Vec<PlantRecord> = full
            .iter()
            .filter(|r| !(300.0 * 60.0..320.0 * 60.0).contains(&r.time_s))
            .copied()
            .collect();
        let options = TwinOptions::from_params(&defaults);
        let run = |records: &[PlantRecord]| {
            assimilate(records, &defaults, &ActuatorConfig::default(), &options).unwrap()
        };
        let (whole, split) = (run(&full), run(&gapped));
        assert_eq!((whole.twin.segments, split.twin.segments), (1, 2));
        // Without the gap: origins at 10, 20, …, 710 min; 60 min ahead scored up to 720.
        assert_eq!(whole.prediction["60"].samples, 66);
        // With it: 10…290 (scored up to 230), restart at 320, origins 330…710 (up to 660).
        assert_eq!(split.prediction["60"].samples, 23 + 34);
        assert_eq!(split.prediction["30"].samples, 26 + 37);
        assert_eq!(split.prediction["60"].unscored_origins, 6 + 6);
    }

    #[test]
    fn bad_options_and_records_are_named() {
        let defaults = PlantParams::default();
        let records = simulated(&defaults, &inputs(1));
        let mut options = TwinOptions::from_params(&defaults);
        options.horizons_min = vec![0];
        let err = assimilate(&records, &defaults, &ActuatorConfig::default(), &options)
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "twin: option horizons_min: value 0 must be in 1..=1440 min"
        );
        let mut bad = records.clone();
        bad[5].co2_flow_l_min = f64::NAN;
        let err = assimilate(
            &bad,
            &defaults,
            &ActuatorConfig::default(),
            &TwinOptions::from_params(&defaults),
        )
        .unwrap_err()
        .to_string();
        assert_eq!(
            err,
            "state estimation: record 5 co2_flow_l_min: value NaN is not usable"
        );
    }
}

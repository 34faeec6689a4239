//! The simulation study: the classic baselines and the learned rows, on a plant ensemble,
//! under the evaluation protocol of [`protocol`] (`docs/evaluation.md`).
//!
//! Controllers (all through the one [`Controller::step`], same activation rule and limits):
//! - `pid`: the paper's nominal PI on the raw measured pH;
//! - `pi-filt`: the same PI on the pH through a first-order filter of time constant τ;
//! - `pi-ff`: `pi-filt` plus a static irradiance feedforward `u_ff = k_ff · I`;
//! - `pi-tuned`: `pi-ff` with the PI's own gains (integral time, then proportional gain) tuned
//!   too: the PI a process engineer would leave after retuning it on the site's training days;
//! - the learned rows `rl`, `rl-ft`, `rl-paper`, `rl-td3bc` of [`learned`].
//!
//! Tuning ([`tune_baselines`]) uses the development split's training scenario
//! (`april-training`) of the plant being studied: first a grid over τ with `k_ff = 0`,
//! minimising `J = IAE + w·CCE`; then, at the best τ, a grid over `k_ff`; for `pi-tuned`,
//! then, at the best τ and `k_ff`, a grid of factors on the plant PI's integral time `Ti`, and
//! at the best `Ti` a grid of factors on its gain `Kp`. `pi-ff` keeps the plant's gains (the
//! learned rows' PI is `pi-ff`'s). The `--quick` grids are coarser. With common random numbers
//! (one seed for all candidates) the comparison between candidates is paired.
//!
//! Evaluation ([`evaluate`]) runs each controller on the split's evaluation scenario for every
//! weather seed. A study is a [`cells::StudyDesign`]: one cell per plant, each independent
//! ([`cells`]), merged into the report of [`report`] (per plant and pooled, paired differences
//! with 95 % intervals from [`stats`]). Same design → same numbers.

pub mod cells;
pub mod learned;
pub mod plan;
pub mod plants;
pub mod plots;
pub mod protocol;
pub mod report;
pub mod season;
pub mod stats;

use serde::{Deserialize, Serialize};

use crate::closed_loop::{self, ClosedLoopError, Indices, PhInput};
use crate::control::{ActivationConfig, ControlConfig, ControlError, Controller, PiGains};
use crate::dataset::{DatasetError, DatasetTick, TransitionWriter};
use crate::study::plants::Plant;
use crate::study::protocol::{ProtocolError, Split};

/// Errors of the study.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A scenario is unknown or invalid.
    #[error("scenario {name}: {message}")]
    Scenario {
        /// The scenario.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// A plant (variant or settings file) is unknown or invalid.
    #[error("plant {name}: {message}")]
    Plant {
        /// The plant's name or file.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// A run the evaluation protocol refuses.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// An unknown controller name.
    #[error(
        "controller {0}: unknown (known: pid, pi-filt, pi-ff, pi-tuned, rl, rl-ft, rl-paper, rl-td3bc)"
    )]
    UnknownController(String),
    /// Cell results that do not make one study.
    #[error("study cells: {0}")]
    Cells(String),
    /// A controller config is invalid.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// A closed-loop run failed.
    #[error(transparent)]
    ClosedLoop(#[from] ClosedLoopError),
    /// Writing a dataset failed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Writing the plots failed.
    #[error(transparent)]
    Plot(#[from] plots::PlotError),
    /// Training or fine-tuning a learned controller failed.
    #[error(transparent)]
    Train(#[from] crate::agent::TrainError),
    /// A trained artifact cannot drive the control step.
    #[error(transparent)]
    Policy(#[from] crate::agent::LearnedPolicyError),
    /// A night of `rl-ft` that cannot run (a broken invariant of the study's host).
    #[error("rl-ft night: {0}")]
    Night(String),
}

impl StudyError {
    /// Whether the error is the user's input (a name, a file, a split) rather than a failure.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            StudyError::Scenario { .. }
                | StudyError::Plant { .. }
                | StudyError::Protocol(_)
                | StudyError::UnknownController(_)
                | StudyError::Cells(_)
                | StudyError::Control(_)
        )
    }
}

/// A classic baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Baseline {
    /// The nominal PI.
    Pid,
    /// The PI on a filtered pH.
    PiFilt,
    /// The filtered PI with irradiance feedforward.
    PiFf,
    /// `PiFf` with the PI's gains tuned too.
    PiTuned,
}

impl Baseline {
    /// Parses `pid`, `pi-filt`, `pi-ff` or `pi-tuned`.
    pub fn parse(name: &str) -> Result<Baseline, StudyError> {
        match name {
            "pid" => Ok(Baseline::Pid),
            "pi-filt" => Ok(Baseline::PiFilt),
            "pi-ff" => Ok(Baseline::PiFf),
            "pi-tuned" => Ok(Baseline::PiTuned),
            other => Err(StudyError::UnknownController(other.to_owned())),
        }
    }

    /// The name used on the command line and in tables.
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Pid => "pid",
            Baseline::PiFilt => "pi-filt",
            Baseline::PiFf => "pi-ff",
            Baseline::PiTuned => "pi-tuned",
        }
    }

    /// Its controller config on top of `base`, with `tuning`.
    pub fn config(self, base: &ControlConfig, tuning: &Tuning) -> ControlConfig {
        let mut c = *base;
        match self {
            Baseline::Pid => {}
            Baseline::PiFilt => c.pi.ph_filter_time_constant_s = tuning.ph_filter_time_constant_s,
            Baseline::PiFf | Baseline::PiTuned => {
                c.pi.ph_filter_time_constant_s = tuning.ph_filter_time_constant_s;
                c.pi.feedforward_l_min_per_w_m2 = tuning.feedforward_l_min_per_w_m2;
            }
        }
        if let (Baseline::PiTuned, Some(gains)) = (self, tuning.pi_gains) {
            c.pi.gains = gains;
        }
        c
    }
}

/// The tuned constants of `pi-filt`, `pi-ff` and `pi-tuned`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tuning {
    /// Filter time constant, s.
    pub ph_filter_time_constant_s: f64,
    /// Feedforward gain, L/min per W/m².
    pub feedforward_l_min_per_w_m2: f64,
    /// `pi-tuned`'s PI gains, when they were tuned (absent: the plant's own, as in results
    /// written before `pi-tuned` existed).
    #[serde(default)]
    pub pi_gains: Option<PiGains>,
}

impl Tuning {
    /// A filter and a feedforward, the gains not tuned.
    pub fn new(ph_filter_time_constant_s: f64, feedforward_l_min_per_w_m2: f64) -> Tuning {
        Tuning {
            ph_filter_time_constant_s,
            feedforward_l_min_per_w_m2,
            pi_gains: None,
        }
    }
}

/// How a study is run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyOptions {
    /// Coarse grids, one weather seed, two training seeds.
    pub quick: bool,
    /// The split reported.
    pub split: Split,
    /// Weather/noise seeds of the evaluation runs.
    pub weather_seeds: Vec<u64>,
    /// Seed of the tuning runs (a development seed).
    pub tuning_seed: u64,
    /// Weight of CCE in the tuning objective `IAE + w·CCE`.
    pub cce_weight: f64,
    /// Use the paper's activation rule (100/100 W/m², no delays) instead of the default one.
    pub paper_activation: bool,
    /// Training scenario (tuning, the learned rows' data): development.
    pub training_scenario: String,
    /// Evaluation scenario: the split's.
    pub evaluation_scenario: String,
}

impl StudyOptions {
    /// The defaults of `split`: tuning on `april-training` with development seed 7, the
    /// split's evaluation scenario and seeds (one when `quick`), `w = 1`, the paper's
    /// activation rule.
    pub fn new(quick: bool, split: Split) -> StudyOptions {
        StudyOptions {
            quick,
            split,
            weather_seeds: split.default_seeds(quick),
            tuning_seed: 7,
            cce_weight: 1.0,
            paper_activation: true,
            training_scenario: "april-training".into(),
            evaluation_scenario: split.evaluation_scenario().into(),
        }
    }

    /// Refuses options that break the protocol: the tuning off the development split, an
    /// evaluation that mixes the splits.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        protocol::require_development("tuning", &self.training_scenario, self.tuning_seed)?;
        protocol::require_evaluation(self.split, &self.evaluation_scenario, &self.weather_seeds)
    }

    /// The controller config all baselines start from.
    pub fn base_config(&self) -> ControlConfig {
        let activation = if self.paper_activation {
            ActivationConfig::paper()
        } else {
            ActivationConfig::default()
        };
        ControlConfig {
            activation,
            ..ControlConfig::default()
        }
    }
}

/// One controller on one scenario and seed of `plant`.
pub fn run_one(
    plant: &Plant,
    scenario: &str,
    seed: u64,
    config: ControlConfig,
) -> Result<Indices, StudyError> {
    let mut controller = Controller::new(config)?;
    Ok(closed_loop::run(
        plant.sim_config(scenario, seed)?,
        &mut controller,
        PhInput::LastSample,
    )?
    .indices)
}

/// Step 1 of the paper: runs the controller of `config` (normally the nominal PI) on the
/// simulated days of `scenario` and writes every transition to `out` (format of
/// `crate::dataset`); returns the number of rows and the indices of the run.
pub fn generate_dataset<W: std::io::Write>(
    plant: &Plant,
    scenario: &str,
    seed: u64,
    config: ControlConfig,
    out: W,
) -> Result<(usize, Indices), StudyError> {
    let mut controller = Controller::new(config)?;
    let run = closed_loop::run(
        plant.sim_config(scenario, seed)?,
        &mut controller,
        PhInput::LastSample,
    )?;
    let mut writer = TransitionWriter::new(out)?;
    for t in &run.ticks {
        writer.push(DatasetTick::from_decision(&t.decision, t.time))?;
    }
    Ok((writer.finish()?, run.indices))
}

/// One evaluated point of a tuning grid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridPoint {
    /// Filter time constant, s.
    pub ph_filter_time_constant_s: f64,
    /// Feedforward gain, L/min per W/m².
    pub feedforward_l_min_per_w_m2: f64,
    /// The PI's gains (the plant's, except on `pi-tuned`'s grids).
    #[serde(default)]
    pub pi_gains: PiGains,
    /// Indices on the training days.
    pub indices: Indices,
    /// `IAE + w·CCE`.
    pub objective: f64,
}

/// The result of tuning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TuningReport {
    /// The chosen constants.
    pub tuning: Tuning,
    /// Every evaluated point, τ grid first, then the feedforward grid, then (when the gains
    /// were tuned) the integral-time and the gain grids.
    pub grid: Vec<GridPoint>,
    /// Whether a chosen value is at the end of its grid (the largest τ or `k_ff`, either end of
    /// a gain grid): the grid may be too narrow.
    pub at_grid_edge: bool,
}

/// The τ grid, s.
pub fn filter_grid_s(quick: bool) -> Vec<f64> {
    if quick {
        vec![0.0, 30.0, 60.0, 90.0]
    } else {
        vec![0.0, 15.0, 30.0, 45.0, 60.0, 90.0, 120.0, 180.0]
    }
}

/// The grid of factors on the plant PI's integral time `Ti` (`pi-tuned`).
pub fn integral_time_factors(quick: bool) -> Vec<f64> {
    if quick {
        vec![0.35, 0.5, 0.7, 1.0]
    } else {
        vec![0.25, 0.35, 0.5, 0.7, 1.0, 1.4]
    }
}

/// The grid of factors on the plant PI's gain `Kp` (`pi-tuned`).
pub fn gain_factors(quick: bool) -> Vec<f64> {
    if quick {
        vec![0.75, 1.0, 1.5]
    } else {
        vec![0.5, 0.75, 1.0, 1.25, 1.5, 2.0]
    }
}

/// The feedforward grid, L/min per W/m².
pub fn feedforward_grid(quick: bool) -> Vec<f64> {
    if quick {
        vec![0.0, 0.002, 0.004, 0.006, 0.008, 0.012]
    } else {
        vec![0.0, 0.002, 0.004, 0.006, 0.008, 0.010, 0.012, 0.014, 0.016]
    }
}

fn best(points: &[GridPoint]) -> Option<GridPoint> {
    points
        .iter()
        .copied()
        .min_by(|a, b| a.objective.total_cmp(&b.objective))
}

/// Tunes `pi-filt`, `pi-ff` and `pi-tuned` on the training scenario of `plant` (procedure in
/// the module docs); `progress` is told of each evaluated point.
pub fn tune_baselines(
    options: &StudyOptions,
    plant: &Plant,
    progress: impl FnMut(&GridPoint),
) -> Result<TuningReport, StudyError> {
    protocol::require_development("tuning", &options.training_scenario, options.tuning_seed)?;
    tune_on(
        options.quick,
        options.cce_weight,
        TuneGains::Yes,
        &options.base_config(),
        |config| {
            run_one(
                plant,
                &options.training_scenario,
                options.tuning_seed,
                config,
            )
        },
        progress,
    )
}

/// Whether [`tune_on`] tunes `pi-tuned`'s gains after `pi-ff`'s filter and feedforward.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TuneGains {
    /// The filter and the feedforward only (the gains stay the plant's).
    No,
    /// Then the integral time, then the gain.
    Yes,
}

/// The tuning procedure of [`tune_baselines`] on any run: `run` gives the indices of a
/// controller config on the tuning days (the study's April days, a season's first week).
pub fn tune_on(
    quick: bool,
    cce_weight: f64,
    gains: TuneGains,
    base: &ControlConfig,
    mut run: impl FnMut(ControlConfig) -> Result<Indices, StudyError>,
    mut progress: impl FnMut(&GridPoint),
) -> Result<TuningReport, StudyError> {
    let plant_gains = base.pi.gains;
    let mut evaluate = |tau: f64, k: f64, pi_gains: PiGains| -> Result<GridPoint, StudyError> {
        let tuning = Tuning {
            pi_gains: Some(pi_gains),
            ..Tuning::new(tau, k)
        };
        let indices = run(Baseline::PiTuned.config(base, &tuning))?;
        let point = GridPoint {
            ph_filter_time_constant_s: tau,
            feedforward_l_min_per_w_m2: k,
            pi_gains,
            indices,
            objective: indices.iae_ph_s + cce_weight * indices.cce_l_min,
        };
        progress(&point);
        Ok(point)
    };
    let mut grid: Vec<GridPoint> = Vec::new();
    // A point already evaluated is not run again (each stage's grid holds the previous stage's
    // best point).
    let mut point = |grid: &[GridPoint], tau: f64, k: f64, g: PiGains| match grid.iter().find(|p| {
        p.ph_filter_time_constant_s == tau && p.feedforward_l_min_per_w_m2 == k && p.pi_gains == g
    }) {
        Some(p) => Ok((*p, false)),
        None => evaluate(tau, k, g).map(|p| (p, true)),
    };
    let mut stage = |grid: &mut Vec<GridPoint>,
                     candidates: Vec<(f64, f64, PiGains)>|
     -> Result<GridPoint, StudyError> {
        let mut points = Vec::new();
        for (tau, k, g) in candidates {
            let (p, new) = point(grid, tau, k, g)?;
            if new {
                grid.push(p);
            }
            points.push(p);
        }
        best(&points).ok_or_else(|| StudyError::Cells("a tuning grid is empty".into()))
    };
    let chosen = stage(
        &mut grid,
        filter_grid_s(quick)
            .into_iter()
            .map(|tau| (tau, 0.0, plant_gains))
            .collect(),
    )?;
    let tau = chosen.ph_filter_time_constant_s;
    let chosen = stage(
        &mut grid,
        feedforward_grid(quick)
            .into_iter()
            .map(|k| (tau, k, plant_gains))
            .collect(),
    )?;
    let k = chosen.feedforward_l_min_per_w_m2;
    let last = |g: Vec<f64>| g.last().copied().unwrap_or(0.0);
    let mut at_grid_edge = tau == last(filter_grid_s(quick)) || k == last(feedforward_grid(quick));
    let pi_gains = match gains {
        TuneGains::No => None,
        TuneGains::Yes => {
            let ti_factors = integral_time_factors(quick);
            let chosen = stage(
                &mut grid,
                ti_factors
                    .iter()
                    .map(|f| {
                        let g = PiGains {
                            ti_s: plant_gains.ti_s * f,
                            ..plant_gains
                        };
                        (tau, k, g)
                    })
                    .collect(),
            )?;
            let ti_s = chosen.pi_gains.ti_s;
            let kp_factors = gain_factors(quick);
            let chosen = stage(
                &mut grid,
                kp_factors
                    .iter()
                    .map(|f| {
                        let g = PiGains {
                            kp_l_min_per_ph: plant_gains.kp_l_min_per_ph * f,
                            ti_s,
                        };
                        (tau, k, g)
                    })
                    .collect(),
            )?;
            let at_end = |factors: &[f64], value: f64, plant: f64| {
                [factors.first(), factors.last()]
                    .into_iter()
                    .flatten()
                    .any(|f| value == plant * f)
            };
            at_grid_edge |= at_end(&ti_factors, ti_s, plant_gains.ti_s)
                || at_end(
                    &kp_factors,
                    chosen.pi_gains.kp_l_min_per_ph,
                    plant_gains.kp_l_min_per_ph,
                );
            Some(chosen.pi_gains)
        }
    };
    Ok(TuningReport {
        tuning: Tuning {
            pi_gains,
            ..Tuning::new(tau, k)
        },
        grid,
        at_grid_edge,
    })
}

/// One controller's results on the evaluation scenario of one plant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerResult {
    /// Its name.
    pub controller: String,
    /// Its filter time constant, s.
    pub ph_filter_time_constant_s: f64,
    /// Its feedforward gain, L/min per W/m².
    pub feedforward_l_min_per_w_m2: f64,
    /// Its PI gains.
    #[serde(default)]
    pub pi_gains: PiGains,
    /// Indices per weather seed, in the order of the options' seeds.
    pub per_seed: Vec<Indices>,
    /// Mean over the seeds.
    pub mean: Indices,
}

/// Mean of the indices (counts rounded down).
pub fn mean_indices(all: &[Indices]) -> Indices {
    let n = all.len().max(1) as f64;
    let sum = |f: fn(&Indices) -> f64| all.iter().map(f).sum::<f64>() / n;
    Indices {
        iae_ph_s: sum(|i| i.iae_ph_s),
        iae_measured_ph_s: sum(|i| i.iae_measured_ph_s),
        iae_transient_ph_s: sum(|i| i.iae_transient_ph_s),
        cce_l_min: sum(|i| i.cce_l_min),
        max_abs_error_ph: sum(|i| i.max_abs_error_ph),
        iae_common_ph_s: sum(|i| i.iae_common_ph_s),
        evaluated_days: sum(|i| i.evaluated_days),
        co2_m3_per_day: sum(|i| i.co2_m3_per_day),
        productivity_g_m2_day: sum(|i| i.productivity_g_m2_day),
        within_0_1_fraction: sum(|i| i.within_0_1_fraction),
        co2_used_m3: sum(|i| i.co2_used_m3),
        activations: (all.iter().map(|i| f64::from(i.activations)).sum::<f64>() / n) as u32,
        active_time_s: sum(|i| i.active_time_s),
        fallback_ticks: (all.iter().map(|i| f64::from(i.fallback_ticks)).sum::<f64>() / n) as u32,
    }
}

/// Runs every baseline on the evaluation scenario of `plant` for every weather seed.
pub fn evaluate(
    options: &StudyOptions,
    plant: &Plant,
    baselines: &[Baseline],
    tuning: &Tuning,
) -> Result<Vec<ControllerResult>, StudyError> {
    let base = options.base_config();
    baselines
        .iter()
        .map(|b| {
            let config = b.config(&base, tuning);
            let per_seed = options
                .weather_seeds
                .iter()
                .map(|seed| run_one(plant, &options.evaluation_scenario, *seed, config))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(ControllerResult {
                controller: b.name().to_owned(),
                ph_filter_time_constant_s: config.pi.ph_filter_time_constant_s,
                feedforward_l_min_per_w_m2: config.pi.feedforward_l_min_per_w_m2,
                pi_gains: config.pi.gains,
                mean: mean_indices(&per_seed),
                per_seed,
            })
        })
        .collect()
}

/// The first evaluated day of each baseline in `results` on `plant` and the first weather
/// seed, for plots.
pub fn baseline_first_day_traces(
    options: &StudyOptions,
    plant: &Plant,
    results: &[ControllerResult],
) -> Result<Vec<plots::ControllerTrace>, StudyError> {
    let Some(seed) = options.weather_seeds.first() else {
        return Ok(Vec::new());
    };
    let base = options.base_config();
    let mut traces = Vec::new();
    for r in results {
        let tuning = Tuning {
            pi_gains: Some(r.pi_gains),
            ..Tuning::new(r.ph_filter_time_constant_s, r.feedforward_l_min_per_w_m2)
        };
        let config = Baseline::parse(&r.controller)?.config(&base, &tuning);
        let mut controller = Controller::new(config)?;
        let run = closed_loop::run(
            plant.sim_config(&options.evaluation_scenario, *seed)?,
            &mut controller,
            PhInput::LastSample,
        )?;
        traces.push(plots::trace_of_first_day(
            &r.controller,
            &run.ticks,
            config.setpoint_ph,
        ));
    }
    Ok(traces)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baselines_parse_and_configure() {
        let gains = PiGains {
            kp_l_min_per_ph: -40.0,
            ti_s: 600.0,
        };
        let tuning = Tuning {
            pi_gains: Some(gains),
            ..Tuning::new(45.0, 0.003)
        };
        let base = StudyOptions::new(true, Split::Test).base_config();
        let configs: Vec<(f64, f64)> = ["pid", "pi-filt", "pi-ff", "pi-tuned"]
            .iter()
            .map(|n| Baseline::parse(n).map(|b| b.config(&base, &tuning)))
            .map(|c| {
                c.map(|c| {
                    (
                        c.pi.ph_filter_time_constant_s,
                        c.pi.feedforward_l_min_per_w_m2,
                    )
                })
            })
            .collect::<Result<_, _>>()
            .unwrap_or_default();
        assert_eq!(
            configs,
            vec![(0.0, 0.0), (45.0, 0.0), (45.0, 0.003), (45.0, 0.003)]
        );
        // Only pi-tuned takes the tuned gains; pi-ff (the learned rows' PI) keeps the plant's.
        let gains_of = |b: Baseline| b.config(&base, &tuning).pi.gains;
        assert_eq!(gains_of(Baseline::PiFf), base.pi.gains);
        assert_eq!(gains_of(Baseline::PiTuned), gains);
        let untuned = Tuning::new(45.0, 0.003);
        assert_eq!(
            Baseline::PiTuned.config(&base, &untuned).pi.gains,
            base.pi.gains
        );
        assert!(
            matches!(Baseline::parse("mpc"), Err(StudyError::UnknownController(n)) if n == "mpc")
        );
    }

    /// A synthetic objective with its minimum at τ 30 s, k_ff 0.004, Ti × 0.5, Kp × 1.25 (each
    /// coordinate separable, so the staged grids find it), CCE 0.
    fn bowl(c: ControlConfig) -> Indices {
        let plant = PiGains::default();
        let iae = (c.pi.ph_filter_time_constant_s - 30.0).powi(2)
            + 1e6 * (c.pi.feedforward_l_min_per_w_m2 - 0.004).powi(2)
            + 100.0 * (c.pi.gains.ti_s / plant.ti_s - 0.5).powi(2)
            + 100.0 * (c.pi.gains.kp_l_min_per_ph / plant.kp_l_min_per_ph - 1.25).powi(2);
        Indices {
            iae_ph_s: iae,
            ..Indices::default()
        }
    }

    #[test]
    fn the_gains_are_tuned_after_the_filter_and_the_feedforward_each_point_run_once() {
        let base = StudyOptions::new(false, Split::Development).base_config();
        let mut runs = Vec::new();
        let report = tune_on(
            false,
            1.0,
            TuneGains::Yes,
            &base,
            |c| {
                runs.push(c);
                Ok(bowl(c))
            },
            |_| {},
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let t = report.tuning;
        assert_eq!(
            (t.ph_filter_time_constant_s, t.feedforward_l_min_per_w_m2),
            (30.0, 0.004)
        );
        let g = t.pi_gains.unwrap_or_default();
        assert_eq!((g.ti_s, g.kp_l_min_per_ph), (600.0, -40.0));
        assert!(!report.at_grid_edge);
        // The grids less the points each stage shares with the one before.
        let expected = filter_grid_s(false).len() + feedforward_grid(false).len() - 1
            + integral_time_factors(false).len()
            - 1
            + gain_factors(false).len()
            - 1;
        assert_eq!((runs.len(), report.grid.len()), (expected, expected));
        // Without the gains: the same filter and feedforward, the plant's gains, fewer runs.
        let mut n = 0;
        let filter_only = tune_on(
            false,
            1.0,
            TuneGains::No,
            &base,
            |c| {
                n += 1;
                Ok(bowl(c))
            },
            |_| {},
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(filter_only.tuning, Tuning::new(30.0, 0.004));
        assert_eq!(
            n,
            filter_grid_s(false).len() + feedforward_grid(false).len() - 1
        );
    }

    #[test]
    fn a_gain_at_the_end_of_its_grid_is_flagged() {
        let base = StudyOptions::new(true, Split::Development).base_config();
        // The objective falls with Kp: the largest factor wins and is flagged.
        let report = tune_on(
            true,
            1.0,
            TuneGains::Yes,
            &base,
            |c| {
                Ok(Indices {
                    iae_ph_s: 1000.0 + c.pi.gains.kp_l_min_per_ph,
                    ..Indices::default()
                })
            },
            |_| {},
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let g = report.tuning.pi_gains.unwrap_or_default();
        assert_eq!(g.kp_l_min_per_ph, -32.0 * 1.5);
        assert!(report.at_grid_edge);
    }

    #[test]
    fn generated_dataset_reads_back_with_active_and_idle_rows() {
        let mut out = Vec::new();
        let (rows, indices) = generate_dataset(
            &Plant::nominal(),
            "april-15",
            3,
            ControlConfig::default(),
            &mut out,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(rows, 8639);
        let t = crate::dataset::read_transitions(out.as_slice()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(t.len(), rows);
        let usable = t.iter().filter(|r| r.usable).count();
        let active_ticks = (indices.active_time_s / 10.0) as usize;
        assert!(
            usable > 0 && usable <= active_ticks,
            "{usable} usable, {active_ticks} active"
        );
        assert!(t.iter().any(|r| !r.active));
        // Usable rows have a finite reward of the next tick, in the reward's range.
        assert!(t
            .iter()
            .filter(|r| r.usable)
            .all(|r| r.reward.is_finite() && r.reward <= 13.82));
    }

    #[test]
    fn mean_of_indices() {
        let a = Indices {
            iae_ph_s: 100.0,
            cce_l_min: 10.0,
            productivity_g_m2_day: 8.0,
            activations: 3,
            ..Indices::default()
        };
        let b = Indices {
            iae_ph_s: 300.0,
            cce_l_min: 30.0,
            productivity_g_m2_day: 10.0,
            activations: 4,
            ..Indices::default()
        };
        let m = mean_indices(&[a, b]);
        assert_eq!(
            (
                m.iae_ph_s,
                m.cce_l_min,
                m.productivity_g_m2_day,
                m.activations
            ),
            (200.0, 20.0, 9.0, 3)
        );
    }

    #[test]
    fn the_tuning_is_refused_off_the_development_split() {
        let mut options = StudyOptions::new(true, Split::Test);
        assert_eq!(options.validate(), Ok(()));
        options.training_scenario = "november-15".into();
        let e = tune_baselines(&options, &Plant::nominal(), |_| {}).unwrap_err();
        assert!(
            e.is_bad_input()
                && e.to_string()
                    .contains("tuning: scenario november-15 has the day"),
            "{e}"
        );
        let mut options = StudyOptions::new(true, Split::Test);
        options.tuning_seed = 101;
        assert!(options.validate().is_err());
        let mut options = StudyOptions::new(true, Split::Test);
        options.weather_seeds = vec![2];
        let e = options.validate().unwrap_err().to_string();
        assert!(e.contains("seed 2 is a development seed"), "{e}");
    }
}

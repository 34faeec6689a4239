//! The simulation study: the classic baselines and the learned rows, on a plant ensemble,
//! under the evaluation protocol of [`protocol`] (`docs/evaluation.md`).
//!
//! Controllers (all through the one [`Controller::step`], same activation rule and limits):
//! - `pid`: the paper's nominal PI on the raw measured pH;
//! - `pi-filt`: the same PI on the pH through a first-order filter of time constant τ;
//! - `pi-ff`: `pi-filt` plus a static irradiance feedforward `u_ff = k_ff · I`;
//! - the learned rows `rl`, `rl-ft`, `rl-paper`, `rl-td3bc` of [`learned`].
//!
//! Tuning ([`tune_baselines`]) uses the development split's training scenario
//! (`april-training`) of the plant being studied: first a grid over τ with `k_ff = 0`,
//! minimising `J = IAE + w·CCE`; then, at the best τ, a grid over `k_ff`. The `--quick` grids
//! are coarser. With common random numbers (one seed for all candidates) the comparison between
//! candidates is paired.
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
use crate::control::{ActivationConfig, ControlConfig, ControlError, Controller};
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
    #[error("controller {0}: unknown (known: pid, pi-filt, pi-ff, rl, rl-ft, rl-paper, rl-td3bc)")]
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
}

impl Baseline {
    /// Parses `pid`, `pi-filt` or `pi-ff`.
    pub fn parse(name: &str) -> Result<Baseline, StudyError> {
        match name {
            "pid" => Ok(Baseline::Pid),
            "pi-filt" => Ok(Baseline::PiFilt),
            "pi-ff" => Ok(Baseline::PiFf),
            other => Err(StudyError::UnknownController(other.to_owned())),
        }
    }

    /// The name used on the command line and in tables.
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Pid => "pid",
            Baseline::PiFilt => "pi-filt",
            Baseline::PiFf => "pi-ff",
        }
    }

    /// Its controller config on top of `base`, with `tuning`.
    pub fn config(self, base: &ControlConfig, tuning: &Tuning) -> ControlConfig {
        let mut c = *base;
        match self {
            Baseline::Pid => {}
            Baseline::PiFilt => c.pi.ph_filter_time_constant_s = tuning.ph_filter_time_constant_s,
            Baseline::PiFf => {
                c.pi.ph_filter_time_constant_s = tuning.ph_filter_time_constant_s;
                c.pi.feedforward_l_min_per_w_m2 = tuning.feedforward_l_min_per_w_m2;
            }
        }
        c
    }
}

/// The tuned constants of `pi-filt` and `pi-ff`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tuning {
    /// Filter time constant, s.
    pub ph_filter_time_constant_s: f64,
    /// Feedforward gain, L/min per W/m².
    pub feedforward_l_min_per_w_m2: f64,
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
    /// Every evaluated point, τ grid first, then the feedforward grid.
    pub grid: Vec<GridPoint>,
    /// Whether a chosen value is the largest of its grid (the grid may be too narrow).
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

/// Tunes `pi-filt` and `pi-ff` on the training scenario of `plant` (procedure in the module
/// docs); `progress` is told of each evaluated point.
pub fn tune_baselines(
    options: &StudyOptions,
    plant: &Plant,
    progress: impl FnMut(&GridPoint),
) -> Result<TuningReport, StudyError> {
    protocol::require_development("tuning", &options.training_scenario, options.tuning_seed)?;
    tune_on(
        options.quick,
        options.cce_weight,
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

/// The tuning procedure of [`tune_baselines`] on any run: `run` gives the indices of a
/// `pi-ff` config on the tuning days (the study's April days, a season's first week).
pub fn tune_on(
    quick: bool,
    cce_weight: f64,
    base: &ControlConfig,
    mut run: impl FnMut(ControlConfig) -> Result<Indices, StudyError>,
    mut progress: impl FnMut(&GridPoint),
) -> Result<TuningReport, StudyError> {
    let mut evaluate = |tau: f64, k: f64| -> Result<GridPoint, StudyError> {
        let tuning = Tuning {
            ph_filter_time_constant_s: tau,
            feedforward_l_min_per_w_m2: k,
        };
        let indices = run(Baseline::PiFf.config(base, &tuning))?;
        let point = GridPoint {
            ph_filter_time_constant_s: tau,
            feedforward_l_min_per_w_m2: k,
            indices,
            objective: indices.iae_ph_s + cce_weight * indices.cce_l_min,
        };
        progress(&point);
        Ok(point)
    };
    let mut grid = Vec::new();
    for tau in filter_grid_s(quick) {
        grid.push(evaluate(tau, 0.0)?);
    }
    let tau = best(&grid).map_or(0.0, |p| p.ph_filter_time_constant_s);
    let mut ff_points = Vec::new();
    for k in feedforward_grid(quick) {
        // k = 0 at the best τ is already in the τ grid.
        match grid
            .iter()
            .find(|p| p.ph_filter_time_constant_s == tau && p.feedforward_l_min_per_w_m2 == k)
        {
            Some(p) => ff_points.push(*p),
            None => ff_points.push(evaluate(tau, k)?),
        }
    }
    let k = best(&ff_points).map_or(0.0, |p| p.feedforward_l_min_per_w_m2);
    grid.extend(
        ff_points
            .into_iter()
            .filter(|p| p.feedforward_l_min_per_w_m2 != 0.0),
    );
    let last = |g: Vec<f64>| g.last().copied().unwrap_or(0.0);
    let at_grid_edge = tau == last(filter_grid_s(quick)) || k == last(feedforward_grid(quick));
    Ok(TuningReport {
        tuning: Tuning {
            ph_filter_time_constant_s: tau,
            feedforward_l_min_per_w_m2: k,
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
            ph_filter_time_constant_s: r.ph_filter_time_constant_s,
            feedforward_l_min_per_w_m2: r.feedforward_l_min_per_w_m2,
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
        let tuning = Tuning {
            ph_filter_time_constant_s: 45.0,
            feedforward_l_min_per_w_m2: 0.003,
        };
        let base = StudyOptions::new(true, Split::Test).base_config();
        let configs: Vec<(f64, f64)> = ["pid", "pi-filt", "pi-ff"]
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
        assert_eq!(configs, vec![(0.0, 0.0), (45.0, 0.0), (45.0, 0.003)]);
        assert!(
            matches!(Baseline::parse("mpc"), Err(StudyError::UnknownController(n)) if n == "mpc")
        );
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

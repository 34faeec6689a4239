//! The learned rows of the study: `rl` (trained offline, frozen) and `rl-ft` (the same policy,
//! fine-tuned every simulated night through the validation gate).
//!
//! Pipeline, per training seed: the nominal PI runs the training scenario (`april-training`)
//! for each data seed → transition rows (`crate::dataset`, the one file format) → the one
//! conversion [`training_dataset`] (usable rows only) → [`train`] → artifact. Evaluation runs
//! the test scenario (`november-test`) for every weather seed with the policy as the primary
//! of the same [`Controller`], same activation rule and limits as the baselines.
//!
//! `rl-ft`: at local 23:59 of each test day the closed-loop runner calls a hook with the day's
//! ticks; they become transition rows and a recent dataset the same way, [`fine_tune`] makes a
//! candidate from the current policy (historical data: the training rows), and the gate
//! ([`crate::agent::gate`]) accepts it only if its weights are finite, its actions on the day's
//! observations are in bounds and close to what was applied, and a short simulated check — one
//! day of the validation scenario (`april-15`, a training-season day, never a test day), cost
//! `IAE + w·CCE` — is not worse than the current policy's. An accepted candidate is swapped in
//! with `Controller::set_policy`; a rejected one is logged in the night record. Errors use the
//! study's [`StudyError`].

use std::sync::Arc;

use serde::Serialize;

use crate::agent::gate::{check_actions, check_cost, CostEstimate, GateConfig};
use crate::agent::{
    fine_tune, train, Dataset, FineTuneConfig, LearnedPolicy, PolicyArtifact, Preset, TrainConfig,
    Transition,
};
use crate::closed_loop::{self, Indices, PhInput, SimTick};
use crate::control::observation::{ERROR_FILTERED_INDEX, OBSERVATION_FIELDS};
use crate::control::{ControlConfig, Controller, Primary};
use crate::dataset::{read_transitions, training_dataset, DatasetTick, TransitionWriter};
use crate::study::plots::{trace_of_first_day, ControllerTrace};
use crate::study::{
    generate_dataset, mean_indices, sim_config, Baseline, StudyError, StudyOptions, Tuning,
};

/// A learned controller of the study.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Learned {
    /// Trained offline, frozen.
    Rl,
    /// Fine-tuned every night through the gate.
    RlFt,
}

impl Learned {
    /// Parses `rl` or `rl-ft`.
    pub fn parse(name: &str) -> Option<Learned> {
        match name {
            "rl" => Some(Learned::Rl),
            "rl-ft" => Some(Learned::RlFt),
            _ => None,
        }
    }

    /// The name used on the command line and in tables.
    pub fn name(self) -> &'static str {
        match self {
            Learned::Rl => "rl",
            Learned::RlFt => "rl-ft",
        }
    }
}

/// How the learned rows are trained and fine-tuned.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LearnedOptions {
    /// Training seeds (one policy each).
    pub train_seeds: Vec<u64>,
    /// Weather seeds of the PI runs on the training scenario that make the dataset.
    pub data_seeds: Vec<u64>,
    /// Factors on the PI's Kp of the runs that make the dataset, one run per data seed and
    /// factor (`[1.0]`: the nominal PI only; other factors widen the actions the data covers).
    pub data_pi_gain_factors: Vec<f64>,
    /// The training config (its seed is replaced by each training seed).
    pub train: TrainConfig,
    /// Fine-tuning epochs per night.
    pub fine_tune_epochs: usize,
    /// Gradient steps per fine-tuning epoch.
    pub fine_tune_steps_per_epoch: usize,
    /// The gate's thresholds.
    pub gate: GateConfig,
    /// Scenario of the gate's simulated check.
    pub validation_scenario: String,
    /// Weather seed of the gate's simulated check.
    pub validation_seed: u64,
    /// The controller's `agent_handover_band_ph` for the learned rows (0: the policy acts from
    /// each activation; > 0: the PI owns the activation transient until |e| first enters it).
    pub handover_band_ph: f64,
    /// The tuned constants of `pi-ff`, when the study tuned them: the learned rows' PI (which
    /// owns the activation transient and is the fallback) runs with them.
    pub pi_tuning: Option<Tuning>,
}

impl LearnedOptions {
    /// Defaults: the `residual` preset and a handover band of 0.05 pH (the PI owns the
    /// activation transient); quick: 2 training seeds, 1 000 steps, 1 data seed; full: 5
    /// training seeds, 6 000 steps, 2 data seeds. Fine-tuning: 50 epochs × 20 steps a night.
    /// Gate: mean deviation ≤ 1.5 L/min, cost not worse than the current policy's on one
    /// `april-15` day. How these were reached is in `docs/experiments.md`.
    pub fn new(quick: bool) -> LearnedOptions {
        let (train_seeds, epochs, data_seeds) = if quick {
            (vec![0, 1], 2, vec![11])
        } else {
            (vec![0, 1, 2, 3, 4], 12, vec![11, 12])
        };
        LearnedOptions {
            train_seeds,
            data_seeds,
            data_pi_gain_factors: vec![1.0],
            train: TrainConfig {
                epochs,
                progress_bar: false,
                ..TrainConfig::preset(Preset::Residual)
            },
            fine_tune_epochs: 50,
            fine_tune_steps_per_epoch: 20,
            gate: GateConfig::default(),
            validation_scenario: "april-15".into(),
            validation_seed: 201,
            handover_band_ph: 0.05,
            pi_tuning: None,
        }
    }

    /// The controller config of the learned rows: the study's base, with the tuned `pi-ff`
    /// constants when there are some, the agent primary.
    pub fn controller_config(&self, options: &StudyOptions) -> ControlConfig {
        let base = options.base_config();
        let pi = self
            .pi_tuning
            .map_or(base, |t| Baseline::PiFf.config(&base, &t));
        ControlConfig {
            primary: Primary::Agent,
            agent_handover_band_ph: self.handover_band_ph,
            ..pi
        }
    }
}

impl LearnedOptions {
    /// These options with the settings of `preset`. `paper`: every setting the paper states
    /// (plain DDPG, one critic, 256 units, Adam 1e−5 / 1e−4, γ 0.9, τ 0.01, batch 64, no
    /// normalisation, the paper's inputs: the filtered entries and the reference masked, the
    /// actor's output the action, the agent acting from each activation); only the step budget
    /// and the seeds stay. The others: their algorithm settings (algorithm, critics, target
    /// noise, policy delay, normalisation, α, BC weight, critic-only steps, the actor's base);
    /// width, rates, discount, budget and mask stay.
    pub fn with_preset(mut self, preset: Preset) -> LearnedOptions {
        let p = TrainConfig::preset(preset);
        if preset == Preset::Paper {
            self.train = TrainConfig {
                epochs: self.train.epochs,
                gradient_steps_per_epoch: self.train.gradient_steps_per_epoch,
                seed: self.train.seed,
                progress_bar: self.train.progress_bar,
                fine_tune: FineTuneConfig::default(),
                masked_observations: OBSERVATION_FIELDS[ERROR_FILTERED_INDEX..]
                    .iter()
                    .map(|s| (*s).to_owned())
                    .collect(),
                ..p
            };
            self.handover_band_ph = 0.0;
            self.data_pi_gain_factors = vec![1.0];
            return self;
        }
        let t = &mut self.train;
        t.algorithm = p.algorithm;
        t.twin_critics = p.twin_critics;
        t.target_noise_sigma = p.target_noise_sigma;
        t.target_noise_clip = p.target_noise_clip;
        t.policy_delay = p.policy_delay;
        t.normalise_observations = p.normalise_observations;
        t.td3_bc_alpha = p.td3_bc_alpha;
        t.bc_weight = p.bc_weight;
        t.critic_pretraining_steps = p.critic_pretraining_steps;
        t.actor_base = p.actor_base;
        self
    }
}

/// What happened on one night of `rl-ft`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NightRecord {
    /// Training seed of the policy.
    pub train_seed: u64,
    /// Weather seed of the test run.
    pub weather_seed: u64,
    /// Night number (0 = after the first test day).
    pub night: usize,
    /// Usable transitions of the day.
    pub recent_transitions: usize,
    /// Whether the candidate replaced the current policy.
    pub accepted: bool,
    /// The gate's rejection or the failure, if any.
    pub reason: Option<String>,
    /// The simulated check's costs, when it ran.
    pub cost: Option<CostEstimate>,
}

/// One run of a learned controller.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LearnedRun {
    /// Training seed.
    pub train_seed: u64,
    /// Weather seed.
    pub weather_seed: u64,
    /// Indices on the test scenario.
    pub indices: Indices,
}

/// A learned controller's results.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LearnedResult {
    /// Its name.
    pub controller: &'static str,
    /// Every (training seed, weather seed) run.
    pub runs: Vec<LearnedRun>,
    /// Mean over the runs.
    pub mean: Indices,
    /// Sample standard deviation of IAE over the runs, pH·s.
    pub iae_sd_ph_s: f64,
    /// Sample standard deviation of CCE over the runs, L/min.
    pub cce_sd_l_min: f64,
    /// Nights of `rl-ft` (empty for `rl`).
    pub nights: Vec<NightRecord>,
    /// The first test day of the first run, for plots (not serialised).
    #[serde(skip)]
    pub first_day: Option<ControllerTrace>,
}

/// Sample standard deviation (0 for fewer than two values).
pub fn sample_sd(values: &[f64]) -> f64 {
    if values.len() < 2 {
        return 0.0;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

/// Ticks of a run as transition rows (the format training reads).
fn rows_of_ticks(ticks: &[SimTick]) -> Result<Vec<crate::dataset::TransitionRow>, StudyError> {
    let mut buffer = Vec::new();
    let mut writer = TransitionWriter::new(&mut buffer)?;
    for t in ticks {
        writer.push(DatasetTick::from_decision(&t.decision, t.time))?;
    }
    writer.finish()?;
    Ok(read_transitions(buffer.as_slice())?)
}

/// The training dataset: the nominal PI on the training scenario for every data seed.
pub fn training_data(
    options: &StudyOptions,
    learned: &LearnedOptions,
) -> Result<Dataset, StudyError> {
    let mut rows = Vec::new();
    for seed in &learned.data_seeds {
        for factor in &learned.data_pi_gain_factors {
            let mut config = options.base_config();
            config.pi.gains.kp_l_min_per_ph *= factor;
            let mut buffer = Vec::new();
            generate_dataset(
                &options.training_scenario,
                &options.params_preset,
                *seed,
                config,
                &mut buffer,
            )?;
            rows.extend(read_transitions(buffer.as_slice())?);
        }
    }
    Ok(training_dataset(&rows)?)
}

fn agent_controller(
    options: &StudyOptions,
    learned: &LearnedOptions,
    artifact: &PolicyArtifact,
) -> Result<Controller, StudyError> {
    let mut controller = Controller::new(learned.controller_config(options))?;
    controller.set_policy(Some(Arc::new(LearnedPolicy::from_artifact(artifact)?)));
    Ok(controller)
}

/// The cost `IAE + w·CCE` of `artifact` on the gate's validation day.
fn validation_cost(
    options: &StudyOptions,
    learned: &LearnedOptions,
    artifact: &PolicyArtifact,
) -> Result<f64, StudyError> {
    let mut controller = agent_controller(options, learned, artifact)?;
    let indices = closed_loop::run(
        sim_config(
            &learned.validation_scenario,
            &options.params_preset,
            learned.validation_seed,
        )?,
        &mut controller,
        PhInput::LastSample,
    )?
    .indices;
    Ok(indices.iae_ph_s + options.cce_weight * indices.cce_l_min)
}

/// The state the nightly hook of `rl-ft` keeps.
struct Nightly<'a> {
    options: &'a StudyOptions,
    learned: &'a LearnedOptions,
    historical: &'a [Transition],
    current: PolicyArtifact,
    current_cost: Option<f64>,
    train_seed: u64,
    weather_seed: u64,
    nights: Vec<NightRecord>,
    error: Option<StudyError>,
}

impl Nightly<'_> {
    /// One night: candidate, gate, swap. Returns the record's outcome or the failure.
    fn night(
        &mut self,
        controller: &mut Controller,
        ticks: &[SimTick],
        record: &mut NightRecord,
    ) -> Result<(), StudyError> {
        let rows = rows_of_ticks(ticks)?;
        let recent = match training_dataset(&rows) {
            Ok(d) => d,
            Err(e) => {
                record.reason = Some(e.to_string());
                return Ok(());
            }
        };
        record.recent_transitions = recent.transitions.len();
        let mut config = self.current.manifest.hyperparameters.clone();
        config.fine_tune.epochs = self.learned.fine_tune_epochs;
        config.gradient_steps_per_epoch = self.learned.fine_tune_steps_per_epoch;
        config.seed = self.train_seed.wrapping_mul(1000) + record.night as u64;
        config.progress_bar = false;
        let candidate = fine_tune(&self.current, &recent, self.historical, &config)?.artifact;
        if let Err(rejection) = check_actions(&candidate, &recent, &self.learned.gate) {
            record.reason = Some(rejection.to_string());
            return Ok(());
        }
        let current_cost = match self.current_cost {
            Some(c) => c,
            None => validation_cost(self.options, self.learned, &self.current)?,
        };
        self.current_cost = Some(current_cost);
        let cost = CostEstimate {
            candidate: validation_cost(self.options, self.learned, &candidate)?,
            current: current_cost,
        };
        record.cost = Some(cost);
        match check_cost(&candidate.manifest.version_id, cost, &self.learned.gate) {
            Ok(()) => {
                controller.set_policy(Some(Arc::new(LearnedPolicy::from_artifact(&candidate)?)));
                self.current = candidate;
                self.current_cost = Some(cost.candidate);
                record.accepted = true;
            }
            Err(rejection) => record.reason = Some(rejection.to_string()),
        }
        Ok(())
    }

    fn hook(&mut self, controller: &mut Controller, ticks: &[SimTick]) {
        if self.error.is_some() {
            return;
        }
        let mut record = NightRecord {
            train_seed: self.train_seed,
            weather_seed: self.weather_seed,
            night: self.nights.len(),
            recent_transitions: 0,
            accepted: false,
            reason: None,
            cost: None,
        };
        if let Err(e) = self.night(controller, ticks, &mut record) {
            self.error = Some(e);
        }
        self.nights.push(record);
    }
}

/// Trains one policy per training seed and evaluates `which` on the test scenario for every
/// weather seed; `progress` gets a line per finished step.
pub fn evaluate_learned(
    options: &StudyOptions,
    learned: &LearnedOptions,
    which: &[Learned],
    mut progress: impl FnMut(&str),
) -> Result<Vec<LearnedResult>, StudyError> {
    if which.is_empty() {
        return Ok(Vec::new());
    }
    let dataset = training_data(options, learned)?;
    progress(&format!(
        "training data: {} usable transitions",
        dataset.transitions.len()
    ));
    let mut policies = Vec::new();
    for seed in &learned.train_seeds {
        let config = TrainConfig {
            seed: *seed,
            ..learned.train.clone()
        };
        let outcome = train(&dataset, &config)?;
        progress(&format!(
            "trained seed {seed}: {} steps in {:.1} s",
            outcome.artifact.manifest.training.gradient_steps,
            outcome.artifact.manifest.training.wall_time_s
        ));
        policies.push((*seed, outcome.artifact));
    }
    let mut results = Vec::new();
    for kind in which {
        let mut runs = Vec::new();
        let mut nights = Vec::new();
        let mut first_day = None;
        let setpoint_ph = options.base_config().setpoint_ph;
        for (train_seed, artifact) in &policies {
            for weather_seed in &options.weather_seeds {
                let sim = sim_config(
                    &options.test_scenario,
                    &options.params_preset,
                    *weather_seed,
                )?;
                let mut controller = agent_controller(options, learned, artifact)?;
                let output = match kind {
                    Learned::Rl => closed_loop::run(sim, &mut controller, PhInput::LastSample)?,
                    Learned::RlFt => {
                        let mut nightly = Nightly {
                            options,
                            learned,
                            historical: &dataset.transitions,
                            current: artifact.clone(),
                            current_cost: None,
                            train_seed: *train_seed,
                            weather_seed: *weather_seed,
                            nights: Vec::new(),
                            error: None,
                        };
                        let output = closed_loop::run_with_nightly(
                            sim,
                            &mut controller,
                            PhInput::LastSample,
                            |c, t| nightly.hook(c, t),
                        )?;
                        if let Some(e) = nightly.error {
                            return Err(e);
                        }
                        nights.extend(nightly.nights);
                        output
                    }
                };
                if first_day.is_none() {
                    first_day = Some(trace_of_first_day(kind.name(), &output.ticks, setpoint_ph));
                }
                let indices = output.indices;
                progress(&format!(
                    "{} train seed {train_seed} weather seed {weather_seed}: IAE {:.1}, CCE {:.1}",
                    kind.name(),
                    indices.iae_ph_s,
                    indices.cce_l_min
                ));
                runs.push(LearnedRun {
                    train_seed: *train_seed,
                    weather_seed: *weather_seed,
                    indices,
                });
            }
        }
        let all: Vec<Indices> = runs.iter().map(|r| r.indices).collect();
        let iae: Vec<f64> = all.iter().map(|i| i.iae_ph_s).collect();
        let cce: Vec<f64> = all.iter().map(|i| i.cce_l_min).collect();
        results.push(LearnedResult {
            controller: kind.name(),
            mean: mean_indices(&all),
            iae_sd_ph_s: sample_sd(&iae),
            cce_sd_l_min: sample_sd(&cce),
            runs,
            nights,
            first_day,
        });
    }
    Ok(results)
}

/// The comparison table: every controller's mean ± sd over its runs (baselines: over weather
/// seeds; learned: over training × weather seeds) and its ratios to `pid` when `pid` ran.
pub fn comparison_table(
    baselines: &[crate::study::ControllerResult],
    learned: &[LearnedResult],
) -> String {
    let pid = baselines
        .iter()
        .find(|r| r.controller == "pid")
        .map(|r| r.mean);
    let mut s = String::from(
        "| controller | runs | IAE (pH·s) | CCE (L/min) | IAE / pid | CCE / pid | IAE first 30 min (pH·s) | within ±0.1 | fallback ticks |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let ratio = |x: f64, of: Option<f64>| {
        of.filter(|p| *p > 0.0)
            .map_or("–".to_owned(), |p| format!("{:.3}", x / p))
    };
    let mut row = |name: &str, runs: usize, m: &Indices, iae_sd: f64, cce_sd: f64| {
        s.push_str(&format!(
            "| {name} | {runs} | {:.1} ± {:.1} | {:.1} ± {:.1} | {} | {} | {:.1} | {:.1} % | {} |\n",
            m.iae_ph_s,
            iae_sd,
            m.cce_l_min,
            cce_sd,
            ratio(m.iae_ph_s, pid.map(|p| p.iae_ph_s)),
            ratio(m.cce_l_min, pid.map(|p| p.cce_l_min)),
            m.iae_transient_ph_s,
            100.0 * m.within_0_1_fraction,
            m.fallback_ticks
        ));
    };
    for b in baselines {
        let iae: Vec<f64> = b.per_seed.iter().map(|i| i.iae_ph_s).collect();
        let cce: Vec<f64> = b.per_seed.iter().map(|i| i.cce_l_min).collect();
        row(
            b.controller,
            b.per_seed.len(),
            &b.mean,
            sample_sd(&iae),
            sample_sd(&cce),
        );
    }
    for l in learned {
        row(
            l.controller,
            l.runs.len(),
            &l.mean,
            l.iae_sd_ph_s,
            l.cce_sd_l_min,
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_options() -> (StudyOptions, LearnedOptions) {
        let mut options = StudyOptions::new(true);
        options.training_scenario = "april-15".into();
        options.test_scenario = "november-15".into();
        let mut learned = LearnedOptions::new(true);
        learned.train_seeds = vec![3];
        learned.train.hidden_units = 8;
        learned.train.epochs = 1;
        learned.train.gradient_steps_per_epoch = 50;
        learned.fine_tune_epochs = 1;
        learned.fine_tune_steps_per_epoch = 20;
        (options, learned)
    }

    #[test]
    fn learned_rows_train_run_and_pass_each_night_through_the_gate() {
        tch::set_num_threads(1);
        let (options, mut learned) = tiny_options();
        // A gate that nothing passes: the night must be recorded as a rejection.
        learned.gate.max_mean_deviation_l_min = 0.0;
        let mut lines = Vec::new();
        let results = evaluate_learned(&options, &learned, &[Learned::Rl, Learned::RlFt], |l| {
            lines.push(l.to_owned())
        })
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(results.len(), 2);
        let (rl, ft) = (&results[0], &results[1]);
        assert_eq!((rl.controller, ft.controller), ("rl", "rl-ft"));
        assert_eq!((rl.runs.len(), ft.runs.len()), (1, 1));
        assert!(rl.nights.is_empty());
        assert_eq!(ft.nights.len(), 1, "one night in a one-day test");
        let night = &ft.nights[0];
        assert!(!night.accepted && night.recent_transitions > 0, "{night:?}");
        let reason = night.reason.clone().unwrap_or_default();
        assert!(reason.contains("mean deviation"), "{reason}");
        for r in [rl, ft] {
            let m = r.mean;
            assert!(m.iae_ph_s.is_finite() && m.cce_l_min.is_finite(), "{m:?}");
            assert!(m.active_time_s > 3600.0, "{m:?}");
            assert_eq!(m.fallback_ticks, 0, "the policy acted on every active tick");
        }
        assert!(
            lines.iter().any(|l| l.starts_with("trained seed 3")),
            "{lines:?}"
        );
    }

    #[test]
    fn a_preset_changes_the_algorithm_but_keeps_the_study_budget() {
        let base = LearnedOptions::new(true);
        let bc = base.clone().with_preset(Preset::BehaviourCloning);
        assert_eq!(bc.train.td3_bc_alpha, 0.0);
        assert_ne!(base.train.td3_bc_alpha, 0.0);
        let paper = base.clone().with_preset(Preset::Paper);
        assert!(!paper.train.twin_critics && paper.train.bc_weight == 0.0);
        assert_eq!(paper.train.hidden_units, 256);
        assert_eq!(
            (paper.train.actor_learning_rate, paper.train.discount_gamma),
            (1e-5, 0.9)
        );
        assert_eq!(paper.train.epochs, base.train.epochs);
        assert_eq!(paper.train.validate(), Ok(()));
        assert_eq!(bc.train.hidden_units, base.train.hidden_units);
        assert_eq!(bc.train.actor_learning_rate, base.train.actor_learning_rate);
        assert_eq!(bc.train.epochs, base.train.epochs);
        assert_eq!(bc.train.validate(), Ok(()));
    }

    #[test]
    fn sd_and_table_ratios() {
        assert_eq!(sample_sd(&[1.0]), 0.0);
        assert!((sample_sd(&[1.0, 3.0]) - std::f64::consts::SQRT_2).abs() < 1e-12);
        let pid = Indices {
            iae_ph_s: 200.0,
            cce_l_min: 100.0,
            ..Indices::default()
        };
        let baseline = crate::study::ControllerResult {
            controller: "pid",
            ph_filter_time_constant_s: 0.0,
            feedforward_l_min_per_w_m2: 0.0,
            per_seed: vec![pid],
            mean: pid,
        };
        let rl = LearnedResult {
            controller: "rl",
            runs: Vec::new(),
            mean: Indices {
                iae_ph_s: 220.0,
                cce_l_min: 50.0,
                ..Indices::default()
            },
            iae_sd_ph_s: 10.0,
            cce_sd_l_min: 5.0,
            nights: Vec::new(),
            first_day: None,
        };
        let t = comparison_table(&[baseline], std::slice::from_ref(&rl));
        assert!(
            t.contains("| rl | 0 | 220.0 ± 10.0 | 50.0 ± 5.0 | 1.100 | 0.500 |"),
            "{t}"
        );
        let without_pid = comparison_table(&[], &[rl]);
        assert!(
            without_pid.contains("| 50.0 ± 5.0 | – | – |"),
            "{without_pid}"
        );
    }
}

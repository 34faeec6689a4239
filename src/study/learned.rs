//! The learned rows of the study: `rl` (trained offline, frozen), `rl-ft` (the same policy,
//! fine-tuned every simulated night through the validation gate), `rl-paper` (the paper's DDPG:
//! absolute actor, its observation, rates and width) and `rl-td3bc` (TD3+BC with an absolute
//! actor), each trained on the PI's data *of the plant it is evaluated on*.
//!
//! Pipeline, per plant and training seed: the nominal PI runs the training scenario
//! (`april-training`, development) for each data seed → transition rows (`crate::dataset`, the
//! one file format) → the one conversion [`training_dataset`] (usable rows only) → [`train`] →
//! artifact, one per policy family (`rl` and `rl-ft` share theirs). Evaluation runs the split's
//! evaluation scenario for every weather seed with the policy as the primary of the same
//! [`Controller`], same activation rule and limits as the baselines.
//!
//! `rl-ft`: at local 23:59 of each evaluated day the closed-loop runner calls a hook with the
//! day's ticks; they become transition rows in the run's buffer of the last `buffer_days` days,
//! and the nightly cycle ([`crate::nightly::Night`], the daemon's too) runs: [`nightly::fine_tune_candidate`]
//! makes a candidate from the current policy (historical data: the training rows), and the gate
//! ([`crate::agent::gate`]) accepts it only if its weights are finite, its actions on the
//! buffer's observations are in bounds, close to what was applied and inside the data's support,
//! and a short simulated check — one
//! day of the validation scenario on the same plant (`april-15` with a development seed, never
//! a test day), cost `IAE + w·CCE` — is not worse than the current policy's. An accepted
//! candidate is swapped in with `Controller::set_policy`; a rejected one is logged in the night
//! record. Errors use the study's [`StudyError`].

use std::future::Future;
use std::sync::Arc;

use futures_util::FutureExt;
use serde::{Deserialize, Serialize};

use crate::agent::gate::{CostEstimate, GateConfig, GateEvidence};
use crate::agent::{
    train, Dataset, FineTuneConfig, LearnedPolicy, PolicyArtifact, Preset, TrainConfig, Transition,
};
use crate::closed_loop::{self, Indices, PhInput, SimTick};
use crate::control::observation::{ERROR_FILTERED_INDEX, OBSERVATION_FIELDS};
use crate::control::{ControlConfig, Controller, Primary};
use crate::dataset::{read_transitions, training_dataset, DatasetTick, TransitionWriter};
use crate::nightly::{
    self, Candidate, CheckPlant, DayBuffer, Night, NightHost, NightlySettings, Promotion,
};
use crate::study::plants::Plant;
use crate::study::plots::{trace_of_first_day, ControllerTrace};
use crate::study::protocol::{self, ProtocolError};
use crate::study::{generate_dataset, mean_indices, Baseline, StudyError, StudyOptions, Tuning};
use crate::training::TrainOverrides;
use crate::twin::{self, TwinSettings, TwinTick};

/// A learned controller of the study.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Learned {
    /// The residual preset, trained offline, frozen.
    Rl,
    /// The same policy, fine-tuned every night through the gate.
    RlFt,
    /// The paper's method: plain DDPG, absolute actor, the paper's inputs, rates and width.
    RlPaper,
    /// TD3+BC with an absolute actor (the residual preset's width, rates and budget).
    RlTd3bc,
}

/// The training a learned row's policies come from (`rl` and `rl-ft` share one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    /// The study's `residual` preset.
    Residual,
    /// The `paper` preset.
    Paper,
    /// The `td3-bc` preset.
    Td3Bc,
}

impl Learned {
    /// Every learned row, in table order.
    pub const ALL: [Learned; 4] = [
        Learned::Rl,
        Learned::RlFt,
        Learned::RlPaper,
        Learned::RlTd3bc,
    ];

    /// Parses `rl`, `rl-ft`, `rl-paper` or `rl-td3bc`.
    pub fn parse(name: &str) -> Option<Learned> {
        Learned::ALL.into_iter().find(|l| l.name() == name)
    }

    /// The name used on the command line and in tables.
    pub fn name(self) -> &'static str {
        match self {
            Learned::Rl => "rl",
            Learned::RlFt => "rl-ft",
            Learned::RlPaper => "rl-paper",
            Learned::RlTd3bc => "rl-td3bc",
        }
    }

    /// The training its policies come from.
    pub fn family(self) -> Family {
        match self {
            Learned::Rl | Learned::RlFt => Family::Residual,
            Learned::RlPaper => Family::Paper,
            Learned::RlTd3bc => Family::Td3Bc,
        }
    }
}

fn model_check() -> CheckPlant {
    CheckPlant::Model
}

fn default_twin_days() -> u32 {
    twin::DEFAULT_TWIN_DAYS
}

/// How the learned rows are trained and fine-tuned.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
    /// Days of the run's own transitions in a night's buffer.
    #[serde(default = "default_buffer_days")]
    pub buffer_days: u32,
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
    /// `rl-paper` trains with the paper's own budget (4 000 epochs × 500 steps) instead of the
    /// study's.
    pub paper_budget: bool,
    /// Where the gate's check day runs (plans written before the twin check read `model`).
    #[serde(default = "model_check")]
    pub check: CheckPlant,
    /// Days of the run's newest ticks the twin check is estimated from.
    #[serde(default = "default_twin_days")]
    pub twin_days: u32,
    /// `rl-ft` also measures the gate's accuracy: each night the path not taken (the candidate
    /// if refused, the policy kept if accepted) runs the next day on a copy of the plant
    /// ([`NightRecord::next_day`]; one more simulated day a night).
    #[serde(default)]
    pub gate_accuracy: bool,
}

impl LearnedOptions {
    /// Defaults: the `residual` preset and a handover band of 0.05 pH (the PI owns the
    /// activation transient); quick: 2 training seeds, 1 000 steps, 1 data seed; full: 5
    /// training seeds, 6 000 steps, 2 data seeds. Fine-tuning: 50 epochs × 20 steps a night.
    /// Gate: mean deviation ≤ 1.5 L/min, cost not worse than the current policy's on one
    /// `april-15` day (development seed 19). How these were reached is in
    /// `docs/experiments.md`.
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
            fine_tune_epochs: nightly::DEFAULT_EPOCHS,
            fine_tune_steps_per_epoch: nightly::DEFAULT_STEPS_PER_EPOCH,
            buffer_days: nightly::DEFAULT_BUFFER_DAYS,
            gate: GateConfig::default(),
            validation_scenario: "april-15".into(),
            validation_seed: 19,
            handover_band_ph: 0.05,
            pi_tuning: None,
            paper_budget: false,
            check: CheckPlant::Twin,
            twin_days: twin::DEFAULT_TWIN_DAYS,
            gate_accuracy: false,
        }
    }

    /// The nightly cycle's settings of `rl-ft` with the policy of `train_seed` (the base of
    /// the nights' seeds is `train_seed × 100 000`: the UTC day numbers stay below it, so two
    /// training seeds never draw alike).
    pub fn nightly_settings(&self, train_seed: u64) -> NightlySettings {
        NightlySettings {
            epochs: self.fine_tune_epochs,
            steps_per_epoch: self.fine_tune_steps_per_epoch,
            learning_rate: None,
            buffer_days: self.buffer_days,
            seed: train_seed.wrapping_mul(100_000),
            gate: self.gate,
        }
    }

    /// Refuses data or a gate check off the development split (`training_scenario`: where the
    /// PI's data come from).
    pub fn validate(&self, training_scenario: &str) -> Result<(), ProtocolError> {
        for seed in &self.data_seeds {
            protocol::require_development("learned rows' data", training_scenario, *seed)?;
        }
        protocol::require_development(
            "gate check day (--ft-check-scenario)",
            &self.validation_scenario,
            self.validation_seed,
        )
    }

    /// The options of `family`: these for the residual preset, `with_preset` of the paper's or
    /// TD3+BC's (and the paper's own budget for `rl-paper` with `paper_budget`).
    pub fn for_family(&self, family: Family) -> LearnedOptions {
        match family {
            Family::Residual => self.clone(),
            Family::Td3Bc => self.clone().with_preset(Preset::Td3Bc),
            Family::Paper => {
                let mut o = self.clone().with_preset(Preset::Paper);
                if self.paper_budget {
                    let paper = TrainConfig::preset(Preset::Paper);
                    o.train.epochs = paper.epochs;
                    o.train.gradient_steps_per_epoch = paper.gradient_steps_per_epoch;
                }
                o
            }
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NightRecord {
    /// Training seed of the policy.
    pub train_seed: u64,
    /// Weather seed of the test run.
    pub weather_seed: u64,
    /// Night number (0 = after the first test day).
    pub night: usize,
    /// Local date of the day before the night.
    #[serde(default)]
    pub date: Option<chrono::NaiveDate>,
    /// The night's seed ([`NightlySettings::seed_of`]).
    #[serde(default)]
    pub seed: u64,
    /// Days in the night's buffer.
    #[serde(default)]
    pub buffer_days: usize,
    /// Usable transitions of the night's buffer.
    pub recent_transitions: usize,
    /// Whether the candidate replaced the current policy.
    pub accepted: bool,
    /// The gate's rejection or the failure, if any.
    pub reason: Option<String>,
    /// The refusing check's kind (`worse-than-current`, …, `not-promoted`; `no-data` when the
    /// buffer held nothing usable), absent when accepted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refusal: Option<String>,
    /// The simulated check's costs, when it ran.
    pub cost: Option<CostEstimate>,
    /// What the simulator knows of the next day (with [`LearnedOptions::gate_accuracy`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_day: Option<NextDayCosts>,
}

/// The next day's cost `IAE + w·CCE` (true pH, the gate's weight) with the night's candidate
/// and with the policy it would replace, from the same plant state at the night: one of them is
/// what the run did, the other ran on a copy of the plant.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NextDayCosts {
    /// With the candidate installed.
    pub candidate: f64,
    /// With the policy kept.
    pub current: f64,
}

impl NextDayCosts {
    /// Whether the candidate did better on the next day than the policy it would replace.
    pub fn candidate_better(&self) -> bool {
        self.candidate < self.current
    }
}

/// How often the gate was right, judged by the next day ([`NightRecord::next_day`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GateAccuracy {
    /// Accepted candidates with a next day.
    pub accepted: usize,
    /// Of those, the ones that did worse (or no better) than the policy they replaced.
    pub accepted_worse: usize,
    /// Refused candidates with a next day.
    pub refused: usize,
    /// Of those, the ones that would have done better.
    pub refused_better: usize,
    /// Mean next-day cost change (candidate − kept) of the accepted candidates.
    pub accepted_mean_change: Option<f64>,
    /// The same for the refused candidates.
    pub refused_mean_change: Option<f64>,
}

impl GateAccuracy {
    /// Over `nights` (those without a next day are left out).
    pub fn of<'a>(nights: impl IntoIterator<Item = &'a NightRecord>) -> GateAccuracy {
        let mut out = GateAccuracy::default();
        let (mut accepted_sum, mut refused_sum) = (0.0, 0.0);
        for night in nights {
            let Some(next) = night.next_day else {
                continue;
            };
            let change = next.candidate - next.current;
            if night.accepted {
                out.accepted += 1;
                out.accepted_worse += usize::from(!next.candidate_better());
                accepted_sum += change;
            } else {
                out.refused += 1;
                out.refused_better += usize::from(next.candidate_better());
                refused_sum += change;
            }
        }
        let mean = |sum: f64, n: usize| (n > 0).then(|| sum / n as f64);
        out.accepted_mean_change = mean(accepted_sum, out.accepted);
        out.refused_mean_change = mean(refused_sum, out.refused);
        out
    }

    /// One paragraph of Markdown.
    pub fn text(&self) -> String {
        let change = |c: Option<f64>| c.map_or("–".to_string(), |c| format!("{c:+.1}"));
        format!(
            "Judged by the next day on the same plant state (the path not taken run on a copy of the plant): of {} accepted candidates {} did worse than the policy they replaced (mean next-day cost change {}); of {} refused candidates {} would have done better (mean change {}).",
            self.accepted,
            self.accepted_worse,
            change(self.accepted_mean_change),
            self.refused,
            self.refused_better,
            change(self.refused_mean_change)
        )
    }
}

/// One run of a learned controller.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnedRun {
    /// Training seed.
    pub train_seed: u64,
    /// Weather seed.
    pub weather_seed: u64,
    /// Indices on the test scenario.
    pub indices: Indices,
}

/// A learned controller's results on one plant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnedResult {
    /// Its name.
    pub controller: String,
    /// Gradient steps of each policy's offline training.
    pub gradient_steps_per_policy: usize,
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
    /// The first evaluated day of the first run, for plots (not serialised).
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
pub(crate) fn rows_of_ticks(
    ticks: &[SimTick],
) -> Result<Vec<crate::dataset::TransitionRow>, StudyError> {
    let mut buffer = Vec::new();
    let mut writer = TransitionWriter::new(&mut buffer)?;
    for t in ticks {
        writer.push(DatasetTick::from_decision(&t.decision, t.time))?;
    }
    writer.finish()?;
    Ok(read_transitions(buffer.as_slice())?)
}

fn default_buffer_days() -> u32 {
    nightly::DEFAULT_BUFFER_DAYS
}

/// The training dataset: the nominal PI on the training scenario of `plant` for every data
/// seed.
pub fn training_data(
    options: &StudyOptions,
    plant: &Plant,
    learned: &LearnedOptions,
) -> Result<Dataset, StudyError> {
    let mut rows = Vec::new();
    for seed in &learned.data_seeds {
        for factor in &learned.data_pi_gain_factors {
            let mut config = options.base_config();
            config.pi.gains.kp_l_min_per_ph *= factor;
            let mut buffer = Vec::new();
            generate_dataset(
                plant,
                &options.training_scenario,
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

/// The cost `IAE + w·CCE` of `artifact` on the check day `sim`.
fn check_cost(
    options: &StudyOptions,
    learned: &LearnedOptions,
    artifact: &PolicyArtifact,
    sim: sim_plant::sim::SimConfig,
) -> Result<f64, StudyError> {
    let mut controller = agent_controller(options, learned, artifact)?;
    let indices = closed_loop::run(sim, &mut controller, PhInput::LastSample)?.indices;
    Ok(indices.iae_ph_s + options.cce_weight * indices.cce_l_min)
}

/// The study's side of a night of the nightly cycle ([`crate::nightly`]): it fine-tunes in
/// process, its check day is the validation day of the plant it runs on, and the versions are
/// the run's own.
struct StudyHost<'a> {
    options: &'a StudyOptions,
    plant: &'a Plant,
    learned: &'a LearnedOptions,
    historical: &'a [Transition],
    /// The name of this night's candidate in records.
    label: String,
    /// The current policy's check cost, once computed (the model check: it changes with the
    /// policy only).
    current_cost: &'a mut Option<f64>,
    /// The run's newest ticks (the twin check's records).
    twin_ticks: &'a [TwinTick],
}

impl NightHost for StudyHost<'_> {
    type Error = StudyError;

    fn fine_tune(
        &mut self,
        parent: Option<&PolicyArtifact>,
        recent: &Dataset,
        overrides: TrainOverrides,
    ) -> impl Future<Output = Result<Candidate, StudyError>> + Send {
        let trained = match parent {
            Some(parent) => nightly::fine_tune_candidate(
                parent,
                parent.manifest.hyperparameters.clone(),
                recent,
                self.historical,
                overrides,
            )
            .map(|outcome| Candidate {
                artifact: outcome.artifact,
                name: self.label.clone(),
            })
            .map_err(StudyError::from),
            None => Err(StudyError::Night("no policy to fine-tune".into())),
        };
        std::future::ready(trained)
    }

    fn costs(
        &mut self,
        candidate: &PolicyArtifact,
        current: Option<&PolicyArtifact>,
    ) -> impl Future<Output = Result<CostEstimate, StudyError>> + Send {
        let cost = (|| {
            let Some(current) = current else {
                return Err(StudyError::Night("no current policy".into()));
            };
            let (options, learned) = (self.options, self.learned);
            match learned.check {
                CheckPlant::Model => {
                    let day = || {
                        self.plant
                            .sim_config(&learned.validation_scenario, learned.validation_seed)
                    };
                    // The same day every night: the current policy's cost changes with it only.
                    let current_cost = match *self.current_cost {
                        Some(c) => c,
                        None => check_cost(options, learned, current, day()?)?,
                    };
                    *self.current_cost = Some(current_cost);
                    Ok(CostEstimate {
                        candidate: check_cost(options, learned, candidate, day()?)?,
                        current: current_cost,
                    })
                }
                CheckPlant::Twin => {
                    let settings = TwinSettings {
                        params: sim_plant::params::PlantParams::default(),
                        days: learned.twin_days,
                        seed: learned.validation_seed,
                    };
                    let day = twin::check_day(self.twin_ticks, &settings)
                        .map_err(|e| StudyError::Night(e.to_string()))?;
                    Ok(CostEstimate {
                        candidate: check_cost(options, learned, candidate, day.config.clone())?,
                        current: check_cost(options, learned, current, day.config)?,
                    })
                }
            }
        })();
        std::future::ready(cost)
    }

    fn promote(
        &mut self,
        _candidate: &Candidate,
        evidence: &GateEvidence,
    ) -> impl Future<Output = Result<Promotion, StudyError>> + Send {
        *self.current_cost = Some(evidence.cost.candidate);
        std::future::ready(Ok(Promotion::Promoted))
    }

    fn reject(
        &mut self,
        _candidate: &Candidate,
        _reason: &str,
    ) -> impl Future<Output = Result<(), StudyError>> + Send {
        std::future::ready(Ok(()))
    }
}

/// The state the nightly hook of `rl-ft` keeps across the nights of one run.
struct Nightly<'a> {
    options: &'a StudyOptions,
    plant: &'a Plant,
    learned: &'a LearnedOptions,
    settings: NightlySettings,
    historical: &'a [Transition],
    buffer: DayBuffer,
    /// The newest ticks of the run, the twin check's records ([`LearnedOptions::twin_days`]).
    twin_ticks: Vec<TwinTick>,
    current: PolicyArtifact,
    current_cost: Option<f64>,
    train_seed: u64,
    weather_seed: u64,
    nights: Vec<NightRecord>,
    /// The last night whose next day is under way (gate accuracy): its index in `nights` and
    /// the ticks of the path not taken.
    pending: Option<(usize, Vec<closed_loop::IndexTick>)>,
    /// Ticks of the run handed to the nights so far (the run's ticks after the last night are
    /// the next day of the last one).
    ticks_seen: usize,
    error: Option<StudyError>,
}

impl Nightly<'_> {
    /// One night of the cycle: the day into the buffer, candidate, gate, swap.
    /// Returns the night's candidate, when one was made.
    fn night(
        &mut self,
        controller: &mut Controller,
        ticks: &[SimTick],
        record: &mut NightRecord,
    ) -> Result<Option<PolicyArtifact>, StudyError> {
        self.buffer.push(rows_of_ticks(ticks)?);
        if self.learned.check == CheckPlant::Twin {
            self.keep_twin_ticks(ticks);
        }
        if let Err(e) = self.buffer.dataset() {
            record.reason = Some(e.to_string());
            record.refusal = Some("no-data".into());
            return Ok(None);
        }
        let Some(last) = ticks.last() else {
            return Ok(None);
        };
        let night = Night {
            settings: &self.settings,
            started_at: last.time.utc,
            historical_transitions: self.historical.len(),
        };
        // The candidate's version id carries the wall-clock time of its making: the record
        // names it by night instead, so that the same study gives the same report.
        let label = format!(
            "train seed {} weather seed {} night {}",
            self.train_seed, self.weather_seed, record.night
        );
        let mut host = StudyHost {
            options: self.options,
            plant: self.plant,
            learned: self.learned,
            historical: self.historical,
            label: label.clone(),
            current_cost: &mut self.current_cost,
            twin_ticks: &self.twin_ticks,
        };
        let current = self.current.clone();
        let report = night
            .run(&mut host, &self.buffer, Some(&current), Some(&current))
            .now_or_never()
            .ok_or_else(|| StudyError::Night("it did not finish at once".into()))??;
        let version = &report.candidate.artifact.manifest.version_id;
        record.recent_transitions = report.buffer.usable_transitions;
        record.buffer_days = report.buffer.days.len();
        record.seed = report.seed;
        record.cost = report.outcome.cost();
        record.accepted = report.outcome.accepted();
        record.reason = report.outcome.reason().map(|r| r.replace(version, &label));
        record.refusal = report.outcome.refusal_kind().map(str::to_owned);
        if record.accepted {
            controller.set_policy(Some(Arc::new(LearnedPolicy::from_artifact(
                &report.candidate.artifact,
            )?)));
            self.current = report.candidate.artifact.clone();
        }
        Ok(Some(report.candidate.artifact))
    }

    /// Adds the day's ticks to the twin's records, keeping the newest `twin_days`.
    fn keep_twin_ticks(&mut self, ticks: &[SimTick]) {
        self.twin_ticks
            .extend(ticks.iter().map(TwinTick::of_sim_tick));
        if let Some(last) = self.twin_ticks.last().map(|t| t.time.utc) {
            let since = last - chrono::Duration::days(i64::from(self.learned.twin_days.max(1)));
            self.twin_ticks.retain(|t| t.time.utc > since);
        }
    }

    /// The gate's cost IAE + w·CCE (true pH) of `ticks`.
    fn cost_of(&self, ticks: &[closed_loop::IndexTick], tick_period_s: f64) -> f64 {
        let i = closed_loop::compute_indices(ticks, tick_period_s, &Default::default());
        i.iae_ph_s + self.options.cce_weight * i.cce_l_min
    }

    /// Gate accuracy: the day just ended was the taken path of the pending night. Both paths
    /// are scored over the same ticks from the night on (the shorter of the two: a night of a
    /// clock change makes a day of 23 or 25 h).
    fn close_next_day(&mut self, ticks: &[SimTick], setpoint_ph: f64, tick_period_s: f64) {
        let Some((index, untaken)) = self.pending.take() else {
            return;
        };
        let n = ticks.len().min(untaken.len());
        let taken: Vec<_> = ticks[..n]
            .iter()
            .map(|t| closed_loop::IndexTick::of(t, f64::NAN, setpoint_ph))
            .collect();
        let (taken, untaken) = (
            self.cost_of(&taken, tick_period_s),
            self.cost_of(&untaken[..n], tick_period_s),
        );
        if let Some(record) = self.nights.get_mut(index) {
            let (candidate, current) = if record.accepted {
                (taken, untaken)
            } else {
                (untaken, taken)
            };
            record.next_day = Some(NextDayCosts { candidate, current });
        }
    }

    /// Gate accuracy: the path not taken tonight runs the next day on a copy of the plant;
    /// `before` is the controller as it was before the night.
    fn open_next_day(
        &mut self,
        before: Controller,
        candidate: &PolicyArtifact,
        accepted: bool,
        state: &closed_loop::LoopState,
    ) -> Result<(), StudyError> {
        let mut untaken = before;
        if !accepted {
            untaken.set_policy(Some(Arc::new(LearnedPolicy::from_artifact(candidate)?)));
        }
        let (ticks, _) = state.counterfactual(&mut untaken, 86_400.0);
        // A night whose next day the run does not finish has none to judge by.
        if ticks.len() as f64 * state.tick_period_s() > 0.99 * 86_400.0 {
            self.pending = Some((self.nights.len(), ticks));
        }
        Ok(())
    }

    fn hook(
        &mut self,
        controller: &mut Controller,
        ticks: &[SimTick],
        state: &closed_loop::LoopState,
    ) {
        if self.error.is_some() {
            return;
        }
        let (setpoint_ph, tick_period_s) = {
            let c = controller.config();
            (c.setpoint_ph, c.tick_period_s)
        };
        self.close_next_day(ticks, setpoint_ph, tick_period_s);
        self.ticks_seen += ticks.len();
        let before = self.learned.gate_accuracy.then(|| controller.clone());
        let mut record = NightRecord {
            train_seed: self.train_seed,
            weather_seed: self.weather_seed,
            night: self.nights.len(),
            date: ticks.last().map(|t| t.time.local_date()),
            seed: 0,
            buffer_days: 0,
            recent_transitions: 0,
            accepted: false,
            reason: None,
            refusal: None,
            cost: None,
            next_day: None,
        };
        let candidate = match self.night(controller, ticks, &mut record) {
            Ok(candidate) => candidate,
            Err(e) => {
                self.error = Some(e);
                None
            }
        };
        if let (Some(before), Some(candidate)) = (before, candidate) {
            if let Err(e) = self.open_next_day(before, &candidate, record.accepted, state) {
                self.error = Some(e);
            }
        }
        self.nights.push(record);
    }
}

/// One run of a learned policy: frozen (`rl`) or through the nightly cycle every night
/// (`rl-ft`).
pub struct LearnedRunInput<'a> {
    /// The study's options (the controller's base).
    pub options: &'a StudyOptions,
    /// The plant (its check day is the gate's).
    pub plant: &'a Plant,
    /// The learned options (the nightly settings, the controller).
    pub learned: &'a LearnedOptions,
    /// The protected historical share of the nights' buffers (the training data).
    pub historical: &'a [Transition],
    /// The offline policy.
    pub artifact: &'a PolicyArtifact,
    /// Its training seed.
    pub train_seed: u64,
    /// The run's weather seed.
    pub weather_seed: u64,
}

impl LearnedRunInput<'_> {
    /// Runs the simulation of `sim` with the policy, through the nightly cycle every night when
    /// `fine_tune`; returns the run and its night records.
    pub fn run(
        &self,
        sim: sim_plant::sim::SimConfig,
        fine_tune: bool,
    ) -> Result<(closed_loop::RunOutput, Vec<NightRecord>), StudyError> {
        let mut controller = agent_controller(self.options, self.learned, self.artifact)?;
        if !fine_tune {
            let output = closed_loop::run(sim, &mut controller, PhInput::LastSample)?;
            return Ok((output, Vec::new()));
        }
        let mut nightly = Nightly {
            options: self.options,
            plant: self.plant,
            learned: self.learned,
            settings: self.learned.nightly_settings(self.train_seed),
            historical: self.historical,
            buffer: DayBuffer::new(self.learned.buffer_days),
            twin_ticks: Vec::new(),
            current: self.artifact.clone(),
            current_cost: None,
            train_seed: self.train_seed,
            weather_seed: self.weather_seed,
            nights: Vec::new(),
            pending: None,
            ticks_seen: 0,
            error: None,
        };
        let output =
            closed_loop::run_with_nightly(sim, &mut controller, PhInput::LastSample, |c, t, s| {
                nightly.hook(c, t, s)
            })?;
        // The run's last day follows the last night held (the run holds none after it).
        let config = controller.config();
        let last_day = output.ticks.get(nightly.ticks_seen..).unwrap_or_default();
        nightly.close_next_day(last_day, config.setpoint_ph, config.tick_period_s);
        match nightly.error {
            Some(e) => Err(e),
            None => Ok((output, nightly.nights)),
        }
    }
}

/// Trains one policy per training seed and family on `plant`'s data and evaluates `which` on
/// the evaluation scenario of `plant` for every weather seed; `progress` gets a line per
/// finished step.
pub fn evaluate_learned(
    options: &StudyOptions,
    plant: &Plant,
    learned: &LearnedOptions,
    which: &[Learned],
    mut progress: impl FnMut(&str),
) -> Result<Vec<LearnedResult>, StudyError> {
    if which.is_empty() {
        return Ok(Vec::new());
    }
    learned.validate(&options.training_scenario)?;
    let dataset = training_data(options, plant, learned)?;
    progress(&format!(
        "plant {}: training data: {} usable transitions",
        plant.name,
        dataset.transitions.len()
    ));
    let mut results = Vec::new();
    let mut trained: Vec<(Family, Vec<(u64, PolicyArtifact)>)> = Vec::new();
    for kind in which {
        let family = kind.family();
        let family_options = learned.for_family(family);
        if !trained.iter().any(|(f, _)| *f == family) {
            let mut policies = Vec::new();
            for seed in &learned.train_seeds {
                let config = TrainConfig {
                    seed: *seed,
                    ..family_options.train.clone()
                };
                let outcome = train(&dataset, &config)?;
                progress(&format!(
                    "plant {}: trained {family:?} seed {seed}: {} steps in {:.1} s",
                    plant.name,
                    outcome.artifact.manifest.training.gradient_steps,
                    outcome.artifact.manifest.training.wall_time_s
                ));
                policies.push((*seed, outcome.artifact));
            }
            trained.push((family, policies));
        }
        let policies = trained
            .iter()
            .find(|(f, _)| *f == family)
            .map(|(_, p)| p.as_slice())
            .unwrap_or_default();
        results.push(evaluate_kind(
            options,
            plant,
            &family_options,
            &dataset,
            *kind,
            policies,
            &mut progress,
        )?);
    }
    Ok(results)
}

/// Runs `kind` with each of `policies` on every weather seed of `plant`.
fn evaluate_kind(
    options: &StudyOptions,
    plant: &Plant,
    learned: &LearnedOptions,
    dataset: &Dataset,
    kind: Learned,
    policies: &[(u64, PolicyArtifact)],
    progress: &mut impl FnMut(&str),
) -> Result<LearnedResult, StudyError> {
    let mut runs = Vec::new();
    let mut nights = Vec::new();
    let mut first_day = None;
    let setpoint_ph = options.base_config().setpoint_ph;
    for (train_seed, artifact) in policies {
        for weather_seed in &options.weather_seeds {
            let sim = plant.sim_config(&options.evaluation_scenario, *weather_seed)?;
            let run = LearnedRunInput {
                options,
                plant,
                learned,
                historical: &dataset.transitions,
                artifact,
                train_seed: *train_seed,
                weather_seed: *weather_seed,
            };
            let (output, run_nights) = run.run(sim, kind == Learned::RlFt)?;
            nights.extend(run_nights);
            if first_day.is_none() {
                first_day = Some(trace_of_first_day(kind.name(), &output.ticks, setpoint_ph));
            }
            let indices = output.indices;
            progress(&format!(
                "plant {}: {} train seed {train_seed} weather seed {weather_seed}: IAE {:.1}, CCE {:.1}",
                plant.name,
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
    Ok(LearnedResult {
        controller: kind.name().to_owned(),
        gradient_steps_per_policy: policies
            .first()
            .map_or(0, |(_, a)| a.manifest.training.gradient_steps),
        mean: mean_indices(&all),
        iae_sd_ph_s: sample_sd(&iae),
        cce_sd_l_min: sample_sd(&cce),
        runs,
        nights,
        first_day,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_options() -> (StudyOptions, LearnedOptions) {
        let mut options = StudyOptions::new(true, protocol::Split::Development);
        options.training_scenario = "april-15".into();
        options.evaluation_scenario = "april-15".into();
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
        let (mut options, mut learned) = tiny_options();
        // Two days: a night between them (the run holds none after its last day).
        options.evaluation_scenario = "april-training".into();
        // A gate that nothing passes: the night must be recorded as a rejection.
        learned.gate.max_mean_deviation_l_min = 0.0;
        let mut lines = Vec::new();
        let results = evaluate_learned(
            &options,
            &Plant::nominal(),
            &learned,
            &[Learned::Rl, Learned::RlFt],
            |l| lines.push(l.to_owned()),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(results.len(), 2);
        let (rl, ft) = (&results[0], &results[1]);
        assert_eq!(
            (rl.controller.as_str(), ft.controller.as_str()),
            ("rl", "rl-ft")
        );
        assert_eq!(
            rl.gradient_steps_per_policy,
            1000 + 50,
            "critic-only steps counted"
        );
        assert_eq!((rl.runs.len(), ft.runs.len()), (1, 1));
        assert!(rl.nights.is_empty());
        assert_eq!(
            ft.nights.len(),
            1,
            "one night in a two-day test (none after the last day)"
        );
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
        assert_eq!(
            lines
                .iter()
                .filter(|l| l.contains("trained Residual seed 3"))
                .count(),
            1,
            "rl and rl-ft share their policy: {lines:?}"
        );
        // The gate's check day must be a development day.
        learned.validation_scenario = "november-15".into();
        let e = evaluate_learned(
            &options,
            &Plant::nominal(),
            &learned,
            &[Learned::RlFt],
            |_| {},
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("gate check day (--ft-check-scenario): scenario november-15"),
            "{e}"
        );
    }

    #[test]
    fn with_gate_accuracy_every_night_knows_both_paths_next_day() {
        tch::set_num_threads(1);
        let (options, mut learned) = tiny_options();
        learned.gate_accuracy = true;
        let plant = Plant::nominal();
        let dataset = training_data(&options, &plant, &learned).unwrap_or_else(|e| panic!("{e}"));
        let config = TrainConfig {
            seed: 3,
            ..learned.train.clone()
        };
        let artifact = train(&dataset, &config)
            .unwrap_or_else(|e| panic!("{e}"))
            .artifact;
        let input = LearnedRunInput {
            options: &options,
            plant: &plant,
            learned: &learned,
            historical: &dataset.transitions,
            artifact: &artifact,
            train_seed: 3,
            weather_seed: 5,
        };
        let mut sim = plant
            .sim_config("april-training", 5)
            .unwrap_or_else(|e| panic!("{e}"));
        sim.days = 3;
        let (frozen, _) = input
            .run(sim.clone(), false)
            .unwrap_or_else(|e| panic!("{e}"));
        let (_, nights) = input.run(sim, true).unwrap_or_else(|e| panic!("{e}"));
        // Three days, two nights (none after the last day); the second night's next day is
        // the run's last.
        assert_eq!(nights.len(), 2);
        for night in &nights {
            let next = night.next_day.unwrap_or_else(|| panic!("{night:?}"));
            assert!(next.candidate > 0.0 && next.current > 0.0, "{next:?}");
        }
        // The policy kept on the first night is the frozen one, whichever path the run took:
        // its next-day cost is the frozen run's ticks from the first 23:59 on.
        let next = nights[0].next_day.map(|n| n.current).unwrap_or_default();
        let setpoint_ph = options.base_config().setpoint_ph;
        let day: Vec<_> = frozen.ticks[8634..8634 + 8640]
            .iter()
            .map(|t| closed_loop::IndexTick::of(t, f64::NAN, setpoint_ph))
            .collect();
        let i = closed_loop::compute_indices(&day, 10.0, &Default::default());
        let cost = i.iae_ph_s + options.cce_weight * i.cce_l_min;
        assert!((next - cost).abs() < 1e-9, "{next} vs {cost}");
        let accuracy = GateAccuracy::of(&nights);
        assert_eq!(accuracy.accepted + accuracy.refused, 2, "{accuracy:?}");
        assert!(accuracy.accepted_worse <= accuracy.accepted);
        assert!(accuracy.refused_better <= accuracy.refused);
    }

    #[test]
    fn gate_accuracy_counts_wrong_verdicts_by_the_next_day() {
        let night = |accepted, candidate, current| NightRecord {
            train_seed: 0,
            weather_seed: 1,
            night: 0,
            date: None,
            seed: 0,
            buffer_days: 1,
            recent_transitions: 1,
            accepted,
            reason: None,
            refusal: None,
            cost: None,
            next_day: Some(NextDayCosts { candidate, current }),
        };
        let mut unjudged = night(true, 0.0, 0.0);
        unjudged.next_day = None;
        let nights = [
            night(true, 90.0, 100.0),
            night(true, 120.0, 100.0),
            night(false, 80.0, 100.0),
            night(false, 130.0, 100.0),
            night(false, 110.0, 100.0),
            unjudged,
        ];
        let a = GateAccuracy::of(&nights);
        assert_eq!((a.accepted, a.accepted_worse), (2, 1));
        assert_eq!((a.refused, a.refused_better), (3, 1));
        assert_eq!(a.accepted_mean_change, Some(5.0));
        assert_eq!(a.refused_mean_change, Some(20.0 / 3.0));
        assert!(
            a.text().contains("of 2 accepted candidates 1 did worse"),
            "{}",
            a.text()
        );
        assert_eq!(GateAccuracy::of(&[]).accepted_mean_change, None);
    }

    #[test]
    fn each_row_names_its_family_and_the_paper_budget_is_the_papers() {
        for l in Learned::ALL {
            assert_eq!(Learned::parse(l.name()), Some(l));
        }
        assert_eq!(Learned::parse("rl-mpc"), None);
        let mut base = LearnedOptions::new(false);
        let paper = base.for_family(Family::Paper);
        assert_eq!(paper.train.epochs, base.train.epochs);
        assert_eq!(paper.handover_band_ph, 0.0);
        assert_eq!(paper.train.actor_base, crate::agent::ActorBase::Absolute);
        let td3 = base.for_family(Family::Td3Bc);
        assert_eq!(td3.train.actor_base, crate::agent::ActorBase::Absolute);
        assert_eq!(td3.train.hidden_units, base.train.hidden_units);
        base.paper_budget = true;
        let paper = base.for_family(Family::Paper);
        assert_eq!(
            paper.train.epochs * paper.train.gradient_steps_per_epoch,
            4000 * 500
        );
        assert_eq!(base.for_family(Family::Residual), base);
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
    fn sample_sd_of_one_and_two_values() {
        assert_eq!(sample_sd(&[1.0]), 0.0);
        assert!((sample_sd(&[1.0, 3.0]) - std::f64::consts::SQRT_2).abs() < 1e-12);
    }
}

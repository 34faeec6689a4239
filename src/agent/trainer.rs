//! Offline training ([`train`]) and nightly fine-tuning ([`fine_tune`]): a replay buffer, a
//! learner, epochs of a fixed number of gradient steps, a per-epoch log, and a new
//! [`PolicyArtifact`] at the end.
//!
//! Invariants: the config and the data are validated before any step; libtorch runs on one
//! thread; every random draw comes from the config seed; a fine-tuning run starts from the
//! parent's online weights with fresh optimisers and targets equal to the parent's networks,
//! keeps the parent's observation names, normalisation, architecture and action bounds, and
//! returns a candidate naming its parent — the parent itself is only read.

use std::io::IsTerminal;
use std::time::Instant;

use chrono::Utc;

use crate::agent::artifact::{
    ArtifactError, DatasetRecord, Manifest, ObservationRecord, PolicyArtifact, TrainingMetrics,
};
use crate::agent::config::{ConfigError, TrainConfig};
use crate::agent::dataset::{check_transitions, fingerprint, Dataset, DatasetError};
use crate::agent::head::{ActionHead, HeadError};
use crate::agent::learner::Learner;
use crate::agent::networks::{ActionBounds, Architecture, NetworkError};
use crate::agent::normalise::ObservationNormaliser;
use crate::agent::replay::{ReplayBuffer, ReplayError};

/// Runs with at least this many gradient steps show a progress bar (when enabled and stderr is
/// a terminal).
pub const PROGRESS_BAR_MIN_STEPS: usize = 10_000;

/// Which part of a run an epoch belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Critic-only steps before the first actor update.
    CriticPretraining,
    /// Regular actor–critic steps.
    Training,
}

/// Means over the gradient steps of one epoch.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpochLog {
    /// The phase.
    pub phase: Phase,
    /// Epoch number, from 1 (0 for critic pre-training).
    pub epoch: usize,
    /// Gradient steps in the epoch.
    pub gradient_steps: usize,
    /// Critic MSE (mean over critics and steps).
    pub critic_loss: f64,
    /// Actor loss over the actor updates (none during critic pre-training).
    pub actor_loss: Option<f64>,
    /// Mean Q of the dataset actions.
    pub mean_q: f64,
    /// BC MSE between actor and dataset actions in [−1, 1] units (none without actor updates).
    pub bc_mse: Option<f64>,
    /// BC weight used in the epoch.
    pub bc_weight: f64,
}

/// Every epoch of a run, in order.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainingLog {
    /// One entry per epoch (critic pre-training first, when configured).
    pub epochs: Vec<EpochLog>,
}

/// What a run returns.
#[derive(Debug)]
pub struct TrainOutcome {
    /// The new policy version (not yet saved).
    pub artifact: PolicyArtifact,
    /// The per-epoch log.
    pub log: TrainingLog,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The config is out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The data is unusable.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The replay buffer refused something.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// Building or stepping the networks failed.
    #[error(transparent)]
    Network(#[from] NetworkError),
    /// The artifact could not be assembled.
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
    /// The actor's head does not fit the observation.
    #[error("train config actor_base: {0}")]
    Head(#[from] HeadError),
    /// A loss became NaN or infinite.
    #[error("training diverged at epoch {epoch}: {what} is {value}")]
    Diverged {
        /// Epoch number.
        epoch: usize,
        /// Which quantity.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// `masked_observations` names an entry the dataset does not have.
    #[error("train config masked_observations: {name:?} is not an observation (known: {known:?})")]
    UnknownObservation {
        /// The name asked for.
        name: String,
        /// The dataset's observation names.
        known: Vec<String>,
    },
    /// The fine-tuning data does not fit the parent policy.
    #[error("fine-tuning parent {parent}: {what}")]
    ParentMismatch {
        /// Parent version id.
        parent: String,
        /// What differs.
        what: String,
    },
}

/// Trains a new policy offline on `dataset` with `config` (epochs: `config.epochs`).
pub fn train(dataset: &Dataset, config: &TrainConfig) -> Result<TrainOutcome, TrainError> {
    config.validate()?;
    let bounds = ActionBounds::CO2_VALVE;
    dataset.validate(bounds)?;
    tch::set_num_threads(1);
    tch::manual_seed(config.seed as i64);
    let n = dataset.observation_size();
    let architecture = Architecture {
        observation_size: n,
        hidden_units: config.hidden_units,
        critic_count: config.critic_count(),
    };
    let normaliser = if config.normalise_observations {
        ObservationNormaliser::from_transitions(&dataset.transitions, n)
    } else {
        ObservationNormaliser::identity(n)
    };
    let mut masked = Vec::new();
    for name in &config.masked_observations {
        match dataset.observation_names.iter().position(|n| n == name) {
            Some(i) => masked.push(i),
            None => {
                return Err(TrainError::UnknownObservation {
                    name: name.clone(),
                    known: dataset.observation_names.clone(),
                })
            }
        }
    }
    let normaliser = normaliser.mask(&masked);
    let mut buffer = ReplayBuffer::new(dataset.transitions.len(), n, config.seed)?;
    buffer.extend(&dataset.transitions)?;
    let initial = architecture.initial_weights(config.seed);
    let head = ActionHead::new(bounds, &config.actor_base, &dataset.observation_names)?;
    let mut learner = Learner::new(config, architecture, head, &normaliser, &initial)?;
    learner.scale_bc_by_actions(dataset.transitions.iter().map(|t| t.action_l_min));
    let started = Instant::now();
    let log = run(&mut learner, &mut buffer, config, config.epochs, None)?;
    let record = DatasetRecord {
        window: dataset.window,
        transitions: dataset.transitions.len(),
        historical_transitions: 0,
        sha256: fingerprint(&dataset.observation_names, &[&dataset.transitions]),
    };
    finish(
        &learner,
        config,
        architecture,
        bounds,
        ObservationRecord {
            names: dataset.observation_names.clone(),
            normalisation: normaliser,
        },
        record,
        None,
        log,
        started,
    )
}

/// Fine-tunes `parent` (Step 3 of the paper): a replay buffer of
/// `config.fine_tune.replay_capacity` filled with `historical` then `recent` (FIFO: the recent
/// data replaces the oldest), optionally a protected share of `historical` in every batch,
/// `config.fine_tune.epochs` epochs with the BC weight decaying per epoch to its floor, fresh
/// optimisers. The architecture, normalisation and bounds are the parent's (the config's
/// `hidden_units` and `normalise_observations` are not used; `twin_critics` must match).
pub fn fine_tune(
    parent: &PolicyArtifact,
    recent: &Dataset,
    historical: &[crate::agent::Transition],
    config: &TrainConfig,
) -> Result<TrainOutcome, TrainError> {
    config.validate()?;
    let manifest = &parent.manifest;
    let mismatch = |what: String| TrainError::ParentMismatch {
        parent: manifest.version_id.clone(),
        what,
    };
    let bounds = manifest.action_bounds;
    recent.validate(bounds)?;
    if recent.observation_names != manifest.observation.names {
        return Err(mismatch(format!(
            "observation names {:?} differ from the parent's {:?}",
            recent.observation_names, manifest.observation.names
        )));
    }
    let architecture = manifest.architecture;
    if architecture.critic_count != config.critic_count() {
        return Err(mismatch(format!(
            "the parent has {} critics, the config asks for {}",
            architecture.critic_count,
            config.critic_count()
        )));
    }
    let n = architecture.observation_size;
    check_transitions("historical", historical, n, bounds)?;
    tch::set_num_threads(1);
    tch::manual_seed(config.seed as i64);
    let tune = &config.fine_tune;
    let mut buffer = ReplayBuffer::new(tune.replay_capacity, n, config.seed)?;
    buffer.extend(historical)?;
    buffer.extend(&recent.transitions)?;
    if tune.protected_historical_fraction > 0.0 && !historical.is_empty() {
        buffer.set_protected(historical, tune.protected_historical_fraction)?;
    }
    if config.actor_base != manifest.hyperparameters.actor_base {
        return Err(mismatch(format!(
            "the parent's actor base is {:?}, the config asks for {:?}",
            manifest.hyperparameters.actor_base, config.actor_base
        )));
    }
    let head = ActionHead::new(bounds, &config.actor_base, &manifest.observation.names)?;
    let normaliser = manifest.observation.normalisation.clone();
    let mut learner = Learner::new(config, architecture, head, &normaliser, &parent.weights)?;
    learner.scale_bc_by_actions(
        historical
            .iter()
            .chain(&recent.transitions)
            .map(|t| t.action_l_min),
    );
    let started = Instant::now();
    let schedule = BcSchedule {
        decay_per_epoch: tune.bc_weight_decay_per_epoch,
        floor: tune.bc_weight_floor,
    };
    let log = run(
        &mut learner,
        &mut buffer,
        config,
        tune.epochs,
        Some(schedule),
    )?;
    let record = DatasetRecord {
        window: recent.window,
        transitions: recent.transitions.len(),
        historical_transitions: historical.len(),
        sha256: fingerprint(
            &recent.observation_names,
            &[historical, &recent.transitions],
        ),
    };
    let recorded_config = TrainConfig {
        hidden_units: architecture.hidden_units,
        normalise_observations: manifest.hyperparameters.normalise_observations,
        ..config.clone()
    };
    finish(
        &learner,
        &recorded_config,
        architecture,
        bounds,
        manifest.observation.clone(),
        record,
        Some(manifest.version_id.clone()),
        log,
        started,
    )
}

/// Per-epoch BC weight decay of fine-tuning.
#[derive(Clone, Copy)]
struct BcSchedule {
    decay_per_epoch: f64,
    floor: f64,
}

/// Critic pre-training and `epochs` epochs.
fn run(
    learner: &mut Learner,
    buffer: &mut ReplayBuffer,
    config: &TrainConfig,
    epochs: usize,
    schedule: Option<BcSchedule>,
) -> Result<TrainingLog, TrainError> {
    let steps_per_epoch = config.gradient_steps_per_epoch;
    let total_steps = config.critic_pretraining_steps + epochs * steps_per_epoch;
    let bar = (config.progress_bar
        && total_steps >= PROGRESS_BAR_MIN_STEPS
        && std::io::stderr().is_terminal())
    .then(|| indicatif::ProgressBar::new(total_steps as u64));
    let mut log = TrainingLog::default();
    let mut bc_weight = config.bc_weight;
    if config.critic_pretraining_steps > 0 {
        let entry = epoch(
            learner,
            buffer,
            config,
            0,
            config.critic_pretraining_steps,
            false,
            bc_weight,
            bar.as_ref(),
        )?;
        report(config, bar.as_ref(), &entry);
        log.epochs.push(entry);
    }
    for number in 1..=epochs {
        learner.set_bc_weight(bc_weight);
        let entry = epoch(
            learner,
            buffer,
            config,
            number,
            steps_per_epoch,
            true,
            bc_weight,
            bar.as_ref(),
        )?;
        report(config, bar.as_ref(), &entry);
        log.epochs.push(entry);
        if let Some(schedule) = schedule {
            bc_weight = (bc_weight * schedule.decay_per_epoch).max(schedule.floor);
        }
    }
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    Ok(log)
}

#[allow(clippy::too_many_arguments)]
fn epoch(
    learner: &mut Learner,
    buffer: &mut ReplayBuffer,
    config: &TrainConfig,
    number: usize,
    steps: usize,
    actor_allowed: bool,
    bc_weight: f64,
    bar: Option<&indicatif::ProgressBar>,
) -> Result<EpochLog, TrainError> {
    let (mut critic_loss, mut mean_q, mut actor_loss, mut bc_mse, mut actor_updates) =
        (0.0, 0.0, 0.0, 0.0, 0_usize);
    for _ in 0..steps {
        let batch = buffer.sample(config.batch_size)?;
        let stats = learner.step(&batch, actor_allowed)?;
        critic_loss += stats.critic_loss;
        mean_q += stats.mean_q;
        if let Some((loss, bc)) = stats.actor {
            actor_loss += loss;
            bc_mse += bc;
            actor_updates += 1;
        }
        if let Some(bar) = bar {
            bar.inc(1);
        }
    }
    let per_step = |sum: f64| sum / steps as f64;
    let per_update = |sum: f64| (actor_updates > 0).then(|| sum / actor_updates as f64);
    let entry = EpochLog {
        phase: if actor_allowed {
            Phase::Training
        } else {
            Phase::CriticPretraining
        },
        epoch: number,
        gradient_steps: steps,
        critic_loss: per_step(critic_loss),
        actor_loss: per_update(actor_loss),
        mean_q: per_step(mean_q),
        bc_mse: per_update(bc_mse),
        bc_weight,
    };
    for (what, value) in [
        ("critic loss", Some(entry.critic_loss)),
        ("mean q", Some(entry.mean_q)),
        ("actor loss", entry.actor_loss),
        ("bc mse", entry.bc_mse),
    ] {
        if let Some(value) = value.filter(|v| !v.is_finite()) {
            return Err(TrainError::Diverged {
                epoch: number,
                what,
                value,
            });
        }
    }
    Ok(entry)
}

fn report(config: &TrainConfig, bar: Option<&indicatif::ProgressBar>, entry: &EpochLog) {
    tracing::debug!(
        epoch = entry.epoch,
        critic_loss = entry.critic_loss,
        actor_loss = entry.actor_loss,
        mean_q = entry.mean_q,
        bc_mse = entry.bc_mse,
        "training epoch"
    );
    if !config.print_epochs {
        return;
    }
    let optional = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.5}"));
    let line = format!(
        "epoch {:>5}  critic loss {:.5}  actor loss {}  mean q {:.3}  bc mse {}  bc weight {:.3}",
        entry.epoch,
        entry.critic_loss,
        optional(entry.actor_loss),
        entry.mean_q,
        optional(entry.bc_mse),
        entry.bc_weight
    );
    match bar {
        Some(bar) => bar.println(line),
        None => eprintln!("{line}"),
    }
}

#[allow(clippy::too_many_arguments)]
fn finish(
    learner: &Learner,
    config: &TrainConfig,
    architecture: Architecture,
    action_bounds: ActionBounds,
    observation: ObservationRecord,
    dataset: DatasetRecord,
    parent: Option<String>,
    log: TrainingLog,
    started: Instant,
) -> Result<TrainOutcome, TrainError> {
    let weights = learner.export()?;
    let metrics = TrainingMetrics {
        epochs: log
            .epochs
            .iter()
            .filter(|e| e.phase == Phase::Training)
            .count(),
        gradient_steps: log.epochs.iter().map(|e| e.gradient_steps).sum(),
        wall_time_s: started.elapsed().as_secs_f64(),
        last_epoch: log.epochs.last().copied(),
    };
    let artifact = PolicyArtifact::new(
        Manifest::draft(
            parent,
            Utc::now(),
            config.clone(),
            architecture,
            observation,
            action_bounds,
            dataset,
            metrics,
        ),
        weights,
    )?;
    Ok(TrainOutcome { artifact, log })
}

//! The training commands the daemon runs as child processes (`phagent train`, `phagent
//! finetune`): transition files in, a policy artifact directory out.
//!
//! Training reads only the `phagent-transitions v2` format, through the one conversion
//! [`crate::dataset::training_dataset`] (usable rows only). Fine-tuning writes a new candidate
//! directory and never writes into its parent's: the output must be a different directory and
//! the artifact store refuses to overwrite an existing artifact.

use std::fs::File;
use std::path::{Path, PathBuf};

use crate::agent::{
    train, ArtifactError, ConfigError, Dataset, PolicyArtifact, Preset, TrainConfig, TrainError,
    TrainOutcome,
};
use crate::dataset::{training_dataset, DatasetError};

/// Why a training command failed; each names the file or value concerned.
#[derive(Debug, thiserror::Error)]
pub enum TrainingError {
    /// A transition file could not be opened.
    #[error("transition file {path}: {error}")]
    Open {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// A transition file could not be read or holds nothing usable.
    #[error("{path}: {error}")]
    Dataset {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        error: DatasetError,
    },
    /// A value given on the command line is out of range.
    #[error("{what} {value}: must be at least 1")]
    Zero {
        /// The option.
        what: &'static str,
        /// Its value.
        value: usize,
    },
    /// A learning rate given on the command line is not positive and finite.
    #[error("--learning-rate {value}: must be positive and finite")]
    LearningRate {
        /// Its value.
        value: f64,
    },
    /// The training config file cannot be used.
    #[error(transparent)]
    Config(#[from] crate::agent::ConfigError),
    /// Training or fine-tuning failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The artifact could not be loaded or saved.
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
    /// The output directory names an input file, or an existing file.
    #[error("output directory {out}: {why}; refused before reading anything")]
    OutputNotADirectory {
        /// The output given.
        out: PathBuf,
        /// What it is.
        why: String,
    },
    /// The candidate would be written into its parent's directory.
    #[error("fine-tuning output {out}: is the parent's directory {parent}, a candidate is always a new directory")]
    OutputIsParent {
        /// The output directory.
        out: PathBuf,
        /// The parent directory.
        parent: PathBuf,
    },
}

/// Overrides of a preset given on the command line.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrainOverrides {
    /// Epochs (offline training) or fine-tuning epochs.
    pub epochs: Option<usize>,
    /// Gradient steps per epoch.
    pub steps_per_epoch: Option<usize>,
    /// Seed of every random draw.
    pub seed: Option<u64>,
    /// Adam learning rate of actor and critics.
    pub learning_rate: Option<f64>,
}

/// Environment variable naming the process that started a training command (the daemon):
/// when set, the command stops as soon as that process is gone, so that a daemon killed in
/// the middle of a night leaves no training behind.
pub const PARENT_PID_ENV: &str = "PHAGENT_PARENT_PID";

/// Exit status of a training command whose parent went away.
pub const PARENT_GONE_EXIT: i32 = 3;

/// Nice value of a training command started by the daemon (and of the daemon's gate thread):
/// on a plant PC with few cores the control loop keeps the CPU it needs while training runs.
pub const TRAINING_NICE: i32 = 10;

/// Lowers the calling thread's CPU priority to [`TRAINING_NICE`] (Linux: per thread), best
/// effort: a failure leaves the priority as it was.
pub fn lower_thread_priority() {
    let _ = rustix::process::setpriority_process(Some(rustix::thread::gettid()), TRAINING_NICE);
}

/// With [`PARENT_PID_ENV`] set to this process's parent (the daemon started this command):
/// lowers this process's CPU priority to [`TRAINING_NICE`], watches the parent from a thread
/// and exits with [`PARENT_GONE_EXIT`] once it is gone (re-parented: the parent pid changes).
pub fn as_daemon_child() {
    let Some(parent) = std::env::var(PARENT_PID_ENV)
        .ok()
        .and_then(|p| p.parse::<u32>().ok())
    else {
        return;
    };
    let exit_if_gone = move || {
        if std::os::unix::process::parent_id() != parent {
            eprintln!("parent process {parent} is gone: stopping");
            std::process::exit(PARENT_GONE_EXIT);
        }
    };
    exit_if_gone();
    // The main thread, before libtorch starts its own: threads inherit the value.
    lower_thread_priority();
    std::thread::spawn(move || loop {
        std::thread::sleep(std::time::Duration::from_millis(200));
        exit_if_gone();
    });
}

impl TrainOverrides {
    fn check(&self) -> Result<(), TrainingError> {
        for (what, value) in [
            ("--epochs", self.epochs),
            ("--steps-per-epoch", self.steps_per_epoch),
        ] {
            if value == Some(0) {
                return Err(TrainingError::Zero { what, value: 0 });
            }
        }
        if let Some(lr) = self
            .learning_rate
            .filter(|lr| !(lr.is_finite() && *lr > 0.0))
        {
            return Err(TrainingError::LearningRate { value: lr });
        }
        Ok(())
    }

    /// `config` with the offline-training overrides applied.
    pub fn apply_train(&self, mut config: TrainConfig) -> TrainConfig {
        if let Some(e) = self.epochs {
            config.epochs = e;
        }
        if let Some(s) = self.steps_per_epoch {
            config.gradient_steps_per_epoch = s;
        }
        if let Some(s) = self.seed {
            config.seed = s;
        }
        if let Some(lr) = self.learning_rate {
            config.actor_learning_rate = lr;
            config.critic_learning_rate = lr;
        }
        config
    }

    /// `config` with the fine-tuning overrides applied (`epochs` are fine-tuning epochs).
    pub fn apply_fine_tune(&self, mut config: TrainConfig) -> TrainConfig {
        if let Some(e) = self.epochs {
            config.fine_tune.epochs = e;
        }
        if let Some(s) = self.steps_per_epoch {
            config.gradient_steps_per_epoch = s;
        }
        if let Some(s) = self.seed {
            config.seed = s;
        }
        if let Some(lr) = self.learning_rate {
            config.actor_learning_rate = lr;
            config.critic_learning_rate = lr;
        }
        config
    }
}

/// A preset by its command-line name: `paper`, `td3-bc` / `td3_bc`, `behaviour-cloning` /
/// `behaviour_cloning`.
pub fn parse_preset(name: &str) -> Result<Preset, ConfigError> {
    name.replace('-', "_").parse::<Preset>()
}

/// Reads a transition file into a training dataset (usable rows only).
pub fn read_training_file(path: &Path) -> Result<Dataset, TrainingError> {
    let rows = read_transition_rows(path)?;
    training_dataset(&rows).map_err(|error| TrainingError::Dataset {
        path: path.to_owned(),
        error,
    })
}

/// The number of transitions [`read_training_file`] would train on in the file at `path`, with
/// the same checks and errors, reading one row at a time (the nightly job's historical share is
/// counted, not loaded).
pub fn count_training_transitions(path: &Path) -> Result<usize, TrainingError> {
    let (mut rows, mut usable) = (0usize, 0usize);
    visit_transition_file(path, |row| {
        rows += 1;
        usable += usize::from(row.usable);
    })?;
    if usable == 0 {
        return Err(TrainingError::Dataset {
            path: path.to_owned(),
            error: crate::dataset::DatasetError::NoUsableRows { rows },
        });
    }
    Ok(usable)
}

/// Every row of a transition file, usable or not (the nightly buffer's days).
pub fn read_transition_rows(
    path: &Path,
) -> Result<Vec<crate::dataset::TransitionRow>, TrainingError> {
    let mut rows = Vec::new();
    visit_transition_file(path, |row| rows.push(row))?;
    Ok(rows)
}

/// Every row of the transition file at `path`, one at a time, to `visit`.
fn visit_transition_file(
    path: &Path,
    visit: impl FnMut(crate::dataset::TransitionRow),
) -> Result<(), TrainingError> {
    let file = File::open(path).map_err(|error| TrainingError::Open {
        path: path.to_owned(),
        error,
    })?;
    crate::dataset::visit_transitions(file, visit).map_err(|error| TrainingError::Dataset {
        path: path.to_owned(),
        error,
    })
}

/// Refuses an artifact output `out` that is an existing file: one of `inputs` (the same file,
/// links followed) or any other, which the artifact's directory would never replace.
fn check_artifact_output(out: &Path, inputs: &[&Path]) -> Result<(), TrainingError> {
    if out.exists() && !out.is_dir() {
        let why = match crate::output::check_not_an_input(out, inputs) {
            Err(crate::output::OutputError::IsAnInput { input, .. }) => {
                format!("it is the input file {}", input.display())
            }
            _ => "it is an existing file, not a directory".to_string(),
        };
        return Err(TrainingError::OutputNotADirectory {
            out: out.to_owned(),
            why,
        });
    }
    Ok(())
}

/// `phagent train`: trains on `dataset_path` with `preset` and the overrides, saves the
/// artifact into `out` (which must not hold one).
pub fn train_command(
    dataset_path: &Path,
    out: &Path,
    preset: Preset,
    config_file: Option<&Path>,
    overrides: TrainOverrides,
) -> Result<TrainOutcome, TrainingError> {
    overrides.check()?;
    check_artifact_output(out, &[dataset_path])?;
    let base = match config_file {
        Some(file) => TrainConfig::from_file(file, &TrainConfig::preset(preset), false)?,
        None => TrainConfig::preset(preset),
    };
    let dataset = read_training_file(dataset_path)?;
    let config = TrainConfig {
        progress_bar: false,
        ..overrides.apply_train(base)
    };
    let outcome = train(&dataset, &config)?;
    outcome.artifact.save(out)?;
    Ok(outcome)
}

/// `phagent finetune`: fine-tunes the artifact in `policy_dir` on `recent_path` (and
/// `historical_path`, if given) with the parent's hyperparameters and the overrides; saves the
/// candidate into `out`, a directory other than the parent's.
pub fn finetune_command(
    policy_dir: &Path,
    recent_path: &Path,
    historical_path: Option<&Path>,
    out: &Path,
    config_file: Option<&Path>,
    overrides: TrainOverrides,
) -> Result<TrainOutcome, TrainingError> {
    overrides.check()?;
    let mut inputs = vec![recent_path];
    inputs.extend(historical_path);
    check_artifact_output(out, &inputs)?;
    let same = match (policy_dir.canonicalize(), out.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => policy_dir == out,
    };
    if same {
        return Err(TrainingError::OutputIsParent {
            out: out.to_owned(),
            parent: policy_dir.to_owned(),
        });
    }
    let parent = PolicyArtifact::load(policy_dir)?;
    let recent = read_training_file(recent_path)?;
    let historical = match historical_path {
        Some(p) => read_training_file(p)?.transitions,
        None => Vec::new(),
    };
    let base = match config_file {
        Some(file) => TrainConfig::from_file(file, &parent.manifest.hyperparameters, true)?,
        None => parent.manifest.hyperparameters.clone(),
    };
    let outcome =
        crate::nightly::fine_tune_candidate(&parent, base, &recent, &historical, overrides)?;
    outcome.artifact.save(out)?;
    Ok(outcome)
}

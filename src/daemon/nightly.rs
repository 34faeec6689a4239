//! The nightly job: export the recent experience from the historian, train a candidate in a
//! child process (`phagent finetune`, or `phagent train` when there is no policy yet) under a
//! wall-time and a resident-memory limit, put it in the policy store, and validate it through
//! the gate: finite weights, in-bound actions close to the applied ones on the recent data, and
//! an offline cost check on one simulated day of the plant model (a digital twin of the plant)
//! that must not be worse than the current policy's (or the PI's, with no policy yet).
//!
//! Nothing here runs on the control loop: the loop spawns [`run_job`] and gets a
//! [`NightlyOutcome`] back through a channel; a crash, hang or out-of-memory of the child is a
//! `Failed` outcome and the current policy stays.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::Arc;
use std::time::{Duration, Instant};

use chrono::{DateTime, Utc};

use super::config::NightlyConfig;
use super::recorder::{ExportRequest, Exporter, RecorderError};
use crate::agent::gate::{check_actions, check_cost, CostEstimate};
use crate::agent::{ArtifactError, LearnedPolicy, PolicyArtifact};
use crate::closed_loop::{self, PhInput};
use crate::control::{ControlConfig, Controller, Primary};
use crate::policy_store::{PolicyStore, StoreError};
use crate::training::TrainingError;

/// Why a night (or the initial import) ended without a candidate to judge.
#[derive(Debug, thiserror::Error)]
pub enum NightlyError {
    /// The night's work directory cannot be created.
    #[error("work directory {}: {error}", path.display())]
    WorkDir {
        /// The directory.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The policy store refused an operation.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The recorder did not take the export request.
    #[error("recent experience: {0}")]
    ExportRefused(#[from] RecorderError),
    /// The recorder stopped before it answered.
    #[error("recent experience: the recorder stopped")]
    RecorderStopped,
    /// The export failed (the recorder's own message).
    #[error("recent experience: {0}")]
    Export(String),
    /// The exported experience cannot be read back as training data.
    #[error("recent experience: {0}")]
    Recent(TrainingError),
    /// The initial import's historical dataset cannot be read.
    #[error("historical dataset: {0}")]
    Historical(TrainingError),
    /// A file of the night's work cannot be read or written.
    #[error("{what} {}: {error}", path.display())]
    File {
        /// What the file is (`historical dataset`, `child log`, …; empty: the path says it).
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// There is no policy and the config forbids a first training.
    #[error("no policy to fine-tune and nightly.train_when_no_policy is false")]
    NoPolicyToFineTune,
    /// A version the job needs is not in the store.
    #[error("policy store: no version {0:?}")]
    NoSuchVersion(String),
    /// A stored artifact does not load.
    #[error("{role} {version}: {error}")]
    Artifact {
        /// `candidate`, `current policy`, `initial policy`.
        role: &'static str,
        /// Its version id.
        version: String,
        /// Why (boxed: it is large).
        error: Box<ArtifactError>,
    },
    /// The training child cannot be started.
    #[error("cannot start {}: {error}", exe.display())]
    ChildStart {
        /// The executable.
        exe: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// Waiting for the child failed.
    #[error("child {command}: {error}")]
    ChildWait {
        /// `train` or `finetune`.
        command: String,
        /// Why.
        error: std::io::Error,
    },
    /// The child exited with an error; the last line of its log says why.
    #[error("child `phagent {command}` failed ({status}): {last_line}")]
    ChildFailed {
        /// `train` or `finetune`.
        command: String,
        /// Its exit status.
        status: std::process::ExitStatus,
        /// The last non-empty line of its log.
        last_line: String,
    },
    /// The child was killed over the memory limit.
    #[error("child `phagent {command}` killed: resident memory {mib} MiB over nightly.memory_limit_mib = {limit_mib}")]
    ChildMemory {
        /// `train` or `finetune`.
        command: String,
        /// Its resident memory, MiB.
        mib: u64,
        /// The limit, MiB.
        limit_mib: u64,
    },
    /// The child was killed over the time limit.
    #[error("child `phagent {command}` killed: still running after nightly.time_limit_s = {limit_s} s (peak {peak_mib} MiB)")]
    ChildTime {
        /// `train` or `finetune`.
        command: String,
        /// The limit, s.
        limit_s: f64,
        /// Its peak resident memory, MiB.
        peak_mib: u64,
    },
    /// The gate's thread could not be started.
    #[error("gate: thread not started: {0}")]
    GateThread(std::io::Error),
    /// The gate stopped without a verdict (it panicked).
    #[error("gate: the check stopped without a verdict")]
    GateStopped,
    /// A blocking step of the job did not finish (it panicked).
    #[error("{step}: {error}")]
    Task {
        /// The step.
        step: &'static str,
        /// Why.
        error: tokio::task::JoinError,
    },
}

/// Everything one night's job needs (owned: it runs on its own task).
pub struct NightlyJob {
    /// The job's settings.
    pub config: NightlyConfig,
    /// The daemon's control settings (the cost check runs them).
    pub control: ControlConfig,
    /// The policy store.
    pub store: Arc<PolicyStore>,
    /// Version id of the installed policy (absent: the PI acts); the gate compares with it.
    pub installed: Option<String>,
    /// Version id the night fine-tunes: the installed one, or with none installed the newest
    /// stored version that loads (a candidate the gate refused keeps learning from the PI's
    /// operation); absent: the night trains a first policy from scratch.
    pub parent: Option<String>,
    /// Historical transitions for the replay buffer.
    pub historical: Option<PathBuf>,
    /// Asks the recorder for the recent transitions.
    pub exporter: Exporter,
    /// Work directory of this night (recent data, child logs).
    pub work_dir: PathBuf,
    /// Time of the tick that started the job.
    pub started_at: DateTime<Utc>,
    /// The `phagent` executable that trains.
    pub trainer_exe: PathBuf,
}

/// How a night ended.
pub enum NightlyOutcome {
    /// The candidate passed the gate and was promoted in the store; the loop installs it.
    Accepted {
        /// Its version id.
        version: String,
        /// The policy to install.
        policy: Arc<LearnedPolicy>,
        /// What the gate measured.
        evidence: String,
    },
    /// The candidate failed the gate (recorded in the store).
    Rejected {
        /// Its version id.
        version: String,
        /// The gate's reason.
        reason: String,
    },
    /// No candidate: the job failed before (data, child crash, limits).
    Failed(NightlyError),
}

impl NightlyOutcome {
    /// One line for logs and the status file.
    pub fn summary(&self) -> String {
        match self {
            NightlyOutcome::Accepted {
                version, evidence, ..
            } => format!("accepted {version} ({evidence})"),
            NightlyOutcome::Rejected { version, reason } => format!("rejected {version}: {reason}"),
            NightlyOutcome::Failed(error) => format!("failed: {error}"),
        }
    }
}

/// Runs one night's job to its outcome.
pub async fn run_job(job: NightlyJob) -> NightlyOutcome {
    match job_steps(&job).await {
        Ok(outcome) => outcome,
        Err(error) => NightlyOutcome::Failed(error),
    }
}

async fn job_steps(job: &NightlyJob) -> Result<NightlyOutcome, NightlyError> {
    std::fs::create_dir_all(&job.work_dir).map_err(|error| NightlyError::WorkDir {
        path: job.work_dir.clone(),
        error,
    })?;
    let current_at_start = job.store.current_version()?;
    let recent = job.work_dir.join("recent.csv");
    let from = job.started_at - chrono::Duration::days(i64::from(job.config.recent_days));
    let (reply, rows) = tokio::sync::oneshot::channel();
    job.exporter.export(ExportRequest {
        from,
        to: job.started_at + chrono::Duration::seconds(1),
        tick_period_s: job.control.tick_period_s,
        path: recent.clone(),
        reply,
    })?;
    let rows = rows
        .await
        .map_err(|_| NightlyError::RecorderStopped)?
        .map_err(NightlyError::Export)?;
    let parent_dir = match &job.parent {
        Some(version) => Some(version_dir(&job.store, version)?),
        None => None,
    };
    super::audit::nightly_started(
        &job.started_at.to_rfc3339(),
        if parent_dir.is_some() {
            "finetune"
        } else {
            "train"
        },
        job.parent.as_deref(),
        rows,
    );
    let usable = crate::training::read_training_file(&recent).map_err(NightlyError::Recent)?;
    if parent_dir.is_none() && !job.config.train_when_no_policy {
        return Err(NightlyError::NoPolicyToFineTune);
    }
    let staging = job
        .store
        .staging_dir(&job.started_at.format("%Y%m%dT%H%M%SZ").to_string())?;
    let candidate_dir = staging.join("candidate");
    let started = Instant::now();
    let trained = async {
        let args = match &parent_dir {
            Some(parent) => finetune_args(job, parent, &recent, &candidate_dir),
            None => {
                let dataset = training_dataset_file(job, &recent)?;
                train_args(job, &dataset, &candidate_dir)
            }
        };
        run_child(job, &args).await?;
        Ok::<_, NightlyError>(job.store.add(&candidate_dir)?)
    }
    .await;
    // The candidate is a stored version now, or there is none: the staging copy goes.
    let _ = std::fs::remove_dir_all(&staging);
    let version = trained?;
    let candidate = load(&job.store, &version, "candidate")?;
    super::audit::nightly_trained(
        &version,
        started.elapsed().as_secs_f64(),
        &serde_json::to_string(&candidate.manifest.training).unwrap_or_default(),
    );
    let current = match &job.installed {
        Some(version) => Some(load(&job.store, version, "current policy")?),
        None => None,
    };
    let gate = {
        let config = job.config.clone();
        let control = job.control;
        let version = version.clone();
        // Two simulated days of the plant model: on a thread of its own at the training
        // children's lower priority, so the control loop keeps its CPU.
        let (reply, verdict) = tokio::sync::oneshot::channel();
        std::thread::Builder::new()
            .name("phagent-gate".into())
            .spawn(move || {
                crate::training::lower_thread_priority();
                let _ = reply.send(gate(
                    &config,
                    control,
                    &version,
                    &candidate,
                    current.as_ref(),
                    Some(&usable),
                ));
            })
            .map_err(NightlyError::GateThread)?;
        verdict.await.map_err(|_| NightlyError::GateStopped)?
    };
    match gate {
        Ok((policy, evidence)) => {
            // Under the store's lock, and only if no one (an operator) made another version
            // current since the job started: that choice wins over the night's.
            let store = job.store.clone();
            let (v, reason) = (version.clone(), format!("nightly gate: {evidence}"));
            let expected = current_at_start.clone();
            let promoted = tokio::task::spawn_blocking(move || {
                store.promote_if_current(expected.as_deref(), &v, &reason)
            })
            .await
            .map_err(|error| NightlyError::Task {
                step: "promote",
                error,
            })??;
            if let Err(found) = promoted {
                let reason = format!(
                    "superseded: version {} was made current while the job ran (it was {})",
                    found.as_deref().unwrap_or("none"),
                    current_at_start.as_deref().unwrap_or("none")
                );
                if let Err(e) = job.store.reject(&version, &reason) {
                    tracing::warn!(error = %e, "rejection not recorded in the store");
                }
                return Ok(NightlyOutcome::Rejected { version, reason });
            }
            Ok(NightlyOutcome::Accepted {
                version,
                policy: Arc::new(policy),
                evidence,
            })
        }
        Err(reason) => {
            if let Err(e) = job.store.reject(&version, &reason) {
                tracing::warn!(error = %e, "rejection not recorded in the store");
            }
            Ok(NightlyOutcome::Rejected { version, reason })
        }
    }
}

/// The directory of `version` in the store.
pub fn version_dir(store: &PolicyStore, version: &str) -> Result<PathBuf, NightlyError> {
    let dir = store.version_dir(version)?;
    if dir.is_dir() {
        Ok(dir)
    } else {
        Err(NightlyError::NoSuchVersion(version.to_owned()))
    }
}

/// The artifact of `version` (its `role` in the job names it in the error).
fn load(
    store: &PolicyStore,
    version: &str,
    role: &'static str,
) -> Result<PolicyArtifact, NightlyError> {
    PolicyArtifact::load(&version_dir(store, version)?).map_err(|error| NightlyError::Artifact {
        role,
        version: version.to_owned(),
        error: Box::new(error),
    })
}

/// The newest stored version that loads and can drive the control step, whatever its status
/// (the parent of a night's fine-tune when no policy is installed). A version trained on
/// another observation layout (before the observation grew) is passed over: fine-tuning it on
/// today's data would fail every night; with none left, the night trains a new policy.
pub fn newest_loadable(store: &PolicyStore) -> Option<String> {
    let mut versions: Vec<_> = store
        .list()
        .ok()?
        .into_iter()
        .filter(|v| v.problem.is_none())
        .collect();
    versions.sort_by_key(|v| std::cmp::Reverse(v.created));
    versions
        .into_iter()
        .find(|v| {
            PolicyArtifact::load(&v.dir)
                .is_ok_and(|a| crate::agent::LearnedPolicy::from_artifact(&a).is_ok())
        })
        .map(|v| v.version_id)
}

fn seed(job: &NightlyJob) -> u64 {
    job.config
        .seed
        .wrapping_add(job.started_at.timestamp().div_euclid(86_400) as u64)
}

fn finetune_args(job: &NightlyJob, parent: &Path, recent: &Path, out: &Path) -> Vec<String> {
    let mut args = vec![
        "finetune".to_string(),
        "--policy".into(),
        parent.display().to_string(),
        "--recent".into(),
        recent.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--epochs".into(),
        job.config.epochs.to_string(),
        "--seed".into(),
        seed(job).to_string(),
    ];
    if let Some(h) = &job.historical {
        args.extend(["--historical".into(), h.display().to_string()]);
    }
    if let Some(s) = job.config.steps_per_epoch {
        args.extend(["--steps-per-epoch".into(), s.to_string()]);
    }
    if let Some(lr) = job.config.learning_rate {
        args.extend(["--learning-rate".into(), lr.to_string()]);
    }
    if let Some(file) = &job.config.train_config {
        args.extend(["--train-config".into(), file.display().to_string()]);
    }
    args
}

fn train_args(job: &NightlyJob, dataset: &Path, out: &Path) -> Vec<String> {
    let mut args = vec![
        "train".to_string(),
        "--dataset".into(),
        dataset.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--preset".into(),
        job.config.train_preset.clone(),
        "--seed".into(),
        seed(job).to_string(),
    ];
    if let Some(e) = job.config.train_epochs {
        args.extend(["--epochs".into(), e.to_string()]);
    }
    if let Some(s) = job.config.steps_per_epoch {
        args.extend(["--steps-per-epoch".into(), s.to_string()]);
    }
    if let Some(file) = &job.config.train_config {
        args.extend(["--train-config".into(), file.display().to_string()]);
    }
    args
}

/// The first training's data: the historical transitions (when configured) followed by the
/// recent ones, in one v2 file (same header; the recent file's two header lines dropped).
fn training_dataset_file(job: &NightlyJob, recent: &Path) -> Result<PathBuf, NightlyError> {
    let Some(historical) = &job.historical else {
        return Ok(recent.to_owned());
    };
    let file = |what: &'static str, path: &Path| {
        let path = path.to_owned();
        move |error| NightlyError::File { what, path, error }
    };
    let out = job.work_dir.join("training.csv");
    let mut text =
        std::fs::read_to_string(historical).map_err(file("historical dataset", historical))?;
    if !text.ends_with('\n') {
        text.push('\n');
    }
    let recent_text = std::fs::read_to_string(recent).map_err(file("recent experience", recent))?;
    for line in recent_text.lines().skip(2) {
        text.push_str(line);
        text.push('\n');
    }
    std::fs::write(&out, text).map_err(file("training dataset", &out))?;
    Ok(out)
}

/// Resident memory of `pid`, MiB (Linux `/proc`), if readable.
fn resident_mib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024)
}

async fn run_child(job: &NightlyJob, args: &[String]) -> Result<(), NightlyError> {
    let command = args[0].clone();
    let log_path = job.work_dir.join(format!("{command}.log"));
    let log_error = |error| NightlyError::File {
        what: "child log",
        path: log_path.clone(),
        error,
    };
    let log = std::fs::File::create(&log_path).map_err(log_error)?;
    let log_err = log.try_clone().map_err(log_error)?;
    let mut child = tokio::process::Command::new(&job.trainer_exe)
        .args(args)
        .env("OMP_NUM_THREADS", "1")
        .env(
            crate::training::PARENT_PID_ENV,
            std::process::id().to_string(),
        )
        .stdin(Stdio::null())
        .stdout(Stdio::from(log))
        .stderr(Stdio::from(log_err))
        .kill_on_drop(true)
        .spawn()
        .map_err(|error| NightlyError::ChildStart {
            exe: job.trainer_exe.clone(),
            error,
        })?;
    let pid = child.id().unwrap_or(0);
    let limit = Duration::from_secs_f64(job.config.time_limit_s);
    let started = Instant::now();
    let mut peak_mib = 0;
    loop {
        tokio::select! {
            status = child.wait() => {
                let status = status.map_err(|error| NightlyError::ChildWait {
                    command: command.clone(),
                    error,
                })?;
                if status.success() {
                    return Ok(());
                }
                let tail = std::fs::read_to_string(&log_path).unwrap_or_default();
                let last = tail.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("");
                return Err(NightlyError::ChildFailed {
                    command,
                    status,
                    last_line: last.to_owned(),
                });
            }
            _ = tokio::time::sleep(Duration::from_millis(250)) => {
                if let Some(mib) = resident_mib(pid) {
                    peak_mib = peak_mib.max(mib);
                    if mib > job.config.memory_limit_mib {
                        let _ = child.kill().await;
                        return Err(NightlyError::ChildMemory {
                            command,
                            mib,
                            limit_mib: job.config.memory_limit_mib,
                        });
                    }
                }
                if started.elapsed() > limit {
                    let _ = child.kill().await;
                    return Err(NightlyError::ChildTime {
                        command,
                        limit_s: job.config.time_limit_s,
                        peak_mib,
                    });
                }
            }
        }
    }
}

/// The cost IAE + w·CCE of one simulated check day with `policy` (absent: the PI).
pub fn check_cost_of(
    config: &NightlyConfig,
    control: ControlConfig,
    policy: Option<Arc<LearnedPolicy>>,
) -> Result<f64, String> {
    let primary = if policy.is_some() {
        Primary::Agent
    } else {
        Primary::Pi
    };
    let mut controller =
        Controller::new(ControlConfig { primary, ..control }).map_err(|e| e.to_string())?;
    controller.set_policy(policy.map(|p| p as Arc<dyn crate::control::policy::Policy>));
    let sim = crate::study::plants::Plant::nominal()
        .sim_config(&config.check_scenario, config.check_seed)
        .map_err(|e| e.to_string())?;
    let out =
        closed_loop::run(sim, &mut controller, PhInput::LastSample).map_err(|e| e.to_string())?;
    Ok(out.indices.iae_ph_s + config.check_cce_weight * out.indices.cce_l_min)
}

fn gate(
    config: &NightlyConfig,
    control: ControlConfig,
    version: &str,
    candidate: &PolicyArtifact,
    current: Option<&PolicyArtifact>,
    recent: Option<&crate::agent::Dataset>,
) -> Result<(LearnedPolicy, String), String> {
    let actions = match recent {
        Some(recent) => {
            let (n, deviation) =
                check_actions(candidate, recent, &config.gate).map_err(|e| e.to_string())?;
            format!("{n} recent observations, mean deviation {deviation:.3} L/min")
        }
        None => match candidate.weights.first_non_finite() {
            Some((tensor, index, value)) => {
                return Err(format!(
                    "gate: candidate {version}: weight {tensor}[{index}] is {value}"
                ))
            }
            None => "no recent observations to compare actions on".to_string(),
        },
    };
    let policy = LearnedPolicy::from_artifact(candidate).map_err(|e| e.to_string())?;
    let current_policy = match current {
        Some(a) => Some(Arc::new(
            LearnedPolicy::from_artifact(a).map_err(|e| e.to_string())?,
        )),
        None => None,
    };
    let cost = CostEstimate {
        candidate: check_cost_of(config, control, Some(Arc::new(policy.clone())))?,
        current: check_cost_of(config, control, current_policy)?,
    };
    check_cost(version, cost, &config.gate).map_err(|e| e.to_string())?;
    Ok((
        policy,
        format!(
            "{actions}, check cost {:.1} vs {:.1} ({})",
            cost.candidate,
            cost.current,
            current.map(|_| "current policy").unwrap_or("the PI")
        ),
    ))
}

/// The import of `agent.initial_policy` into an empty store, through the same gate (its
/// actions are compared on the historical dataset when there is one).
pub struct InitialImport {
    /// The gate's settings.
    pub config: NightlyConfig,
    /// The daemon's control settings.
    pub control: ControlConfig,
    /// The policy store.
    pub store: Arc<PolicyStore>,
    /// The artifact to import.
    pub artifact_dir: PathBuf,
    /// Historical transitions.
    pub historical: Option<PathBuf>,
}

/// Imports, gates against the PI and promotes (or rejects) the initial policy.
pub async fn import_initial(job: InitialImport) -> NightlyOutcome {
    let steps = async {
        let version = job.store.add(&job.artifact_dir)?;
        let artifact = load(&job.store, &version, "initial policy")?;
        let recent = match &job.historical {
            Some(p) => {
                Some(crate::training::read_training_file(p).map_err(NightlyError::Historical)?)
            }
            None => None,
        };
        let config = job.config.clone();
        let control = job.control;
        let v = version.clone();
        let gated = tokio::task::spawn_blocking(move || {
            gate(&config, control, &v, &artifact, None, recent.as_ref())
        })
        .await
        .map_err(|error| NightlyError::Task {
            step: "gate",
            error,
        })?;
        Ok::<_, NightlyError>(match gated {
            Ok((policy, evidence)) => {
                job.store
                    .promote(&version, &format!("initial policy: {evidence}"))?;
                NightlyOutcome::Accepted {
                    version,
                    policy: Arc::new(policy),
                    evidence,
                }
            }
            Err(reason) => {
                let _ = job.store.reject(&version, &reason);
                NightlyOutcome::Rejected { version, reason }
            }
        })
    };
    steps.await.unwrap_or_else(NightlyOutcome::Failed)
}

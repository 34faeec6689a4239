//! The nightly job: export the recent experience from the historian, train a candidate in a
//! child process (`phagent finetune`, or `phagent train` when there is no policy yet) under a
//! wall-time and a resident-memory limit, put it in the policy store, and validate it through
//! the gate: finite weights, in-bound actions close to the applied ones on the recent data and
//! inside their support, and an offline cost check on one simulated day that must not be worse
//! than the current policy's (or the PI's, with no policy yet). The check day is the plant's
//! twin (`nightly.check = "twin"`, [`crate::twin`]: re-estimated every night from the
//! historian's newest `nightly.twin_days`, under their last measured day) or one day of
//! `nightly.check_scenario` on the nominal model (`"model"`; the initial import, which has no
//! plant history yet, always uses it).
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
use crate::agent::gate::{check_cost, validate_candidate, CostEstimate, GateEvidence, Verdict};
use crate::agent::{ArtifactError, LearnedPolicy, PolicyArtifact};
use crate::closed_loop::{self, PhInput};
use crate::control::{ControlConfig, Controller, Primary};
use crate::historian::Historian;
use crate::nightly::{Candidate, CheckPlant, DayBuffer, Night, NightHost, NightOutcome, Promotion};
use crate::policy_store::{PolicyStore, StoreError};
use crate::training::TrainOverrides;
use crate::training::TrainingError;
use crate::twin::{self, TwinSettings, TwinTick};
use sim_plant::sim::SimConfig;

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
    /// The night's buffer holds no usable transition.
    #[error("nightly buffer: {0}")]
    Buffer(#[from] crate::dataset::DatasetError),
    /// The gate's check day could not be run.
    #[error("gate: check day: {0}")]
    Check(String),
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
    /// Local plant time minus UTC at that tick, s (the buffer's days are local days).
    pub utc_offset_s: i32,
    /// The `phagent` executable that trains.
    pub trainer_exe: PathBuf,
    /// The historian (the twin check reads its newest days, read-only).
    pub historian: PathBuf,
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

/// The local midnight that starts the buffer's first day: `buffer_days − 1` local days before
/// the night's own, at the night's UTC offset (across a change of the offset the first day
/// starts an hour early or late; [`DayBuffer::from_rows`] drops whatever falls on an older date).
fn buffer_start(job: &NightlyJob) -> DateTime<Utc> {
    let offset = chrono::Duration::seconds(i64::from(job.utc_offset_s));
    let local_date = (job.started_at + offset).date_naive();
    let first = local_date - chrono::Duration::days(i64::from(job.config.buffer_days) - 1);
    first.and_time(chrono::NaiveTime::MIN).and_utc() - offset
}

async fn job_steps(job: &NightlyJob) -> Result<NightlyOutcome, NightlyError> {
    std::fs::create_dir_all(&job.work_dir).map_err(|error| NightlyError::WorkDir {
        path: job.work_dir.clone(),
        error,
    })?;
    let current_at_start = job.store.current_version()?;
    let recent = job.work_dir.join("recent.csv");
    let (reply, rows) = tokio::sync::oneshot::channel();
    job.exporter.export(ExportRequest {
        from: buffer_start(job),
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
    if parent_dir.is_none() && !job.config.train_when_no_policy {
        return Err(NightlyError::NoPolicyToFineTune);
    }
    let buffer = DayBuffer::from_rows(
        crate::training::read_transition_rows(&recent).map_err(NightlyError::Recent)?,
        job.config.buffer_days,
    );
    let historical_transitions = match &job.historical {
        Some(path) => {
            crate::training::count_training_transitions(path).map_err(NightlyError::Historical)?
        }
        None => 0,
    };
    let parent = match &job.parent {
        Some(version) => Some(load(&job.store, version, "parent policy")?),
        None => None,
    };
    let current = match &job.installed {
        Some(version) => Some(load(&job.store, version, "current policy")?),
        None => None,
    };
    let settings = job.config.settings();
    let night = Night {
        settings: &settings,
        started_at: job.started_at,
        historical_transitions,
    };
    let mut host = DaemonHost {
        job,
        recent: &recent,
        parent_dir: parent_dir.as_deref(),
        current_at_start,
        policy: None,
    };
    let report = night
        .run(&mut host, &buffer, parent.as_ref(), current.as_ref())
        .await?;
    super::audit::nightly_buffer(
        &report.candidate.name,
        report.seed,
        report.gradient_steps,
        &report.buffer.text(),
        &serde_json::to_string(&report.buffer).unwrap_or_default(),
    );
    let version = report.candidate.name.clone();
    Ok(match (report.outcome, host.policy) {
        (NightOutcome::Accepted(evidence), Some(policy)) => NightlyOutcome::Accepted {
            version,
            policy,
            evidence: evidence_text(&evidence, current.is_some(), job.config.check),
        },
        (other, _) => NightlyOutcome::Rejected {
            version,
            reason: other.reason().unwrap_or_default(),
        },
    })
}

/// The gate's evidence as the audit log and the store's history say it.
fn evidence_text(evidence: &GateEvidence, against_policy: bool, check: CheckPlant) -> String {
    format!(
        "{} recent observations, mean deviation {:.3} L/min, outside the data's support {:.3}, check cost {:.1} vs {:.1} ({}, {} check day)",
        evidence.observations,
        evidence.mean_deviation_l_min,
        evidence.outside_support_fraction,
        evidence.cost.candidate,
        evidence.cost.current,
        if against_policy { "current policy" } else { "the PI" },
        check.name()
    )
}

/// The daemon's side of a night: the child process trains, the store keeps the versions, the
/// check day runs on a thread of its own.
struct DaemonHost<'a> {
    job: &'a NightlyJob,
    /// The exported buffer, the file the child reads.
    recent: &'a Path,
    parent_dir: Option<&'a Path>,
    current_at_start: Option<String>,
    /// The promoted candidate, ready to install.
    policy: Option<Arc<LearnedPolicy>>,
}

impl NightHost for DaemonHost<'_> {
    type Error = NightlyError;

    async fn fine_tune(
        &mut self,
        _parent: Option<&PolicyArtifact>,
        _recent: &crate::agent::Dataset,
        overrides: TrainOverrides,
    ) -> Result<Candidate, NightlyError> {
        let job = self.job;
        let staging = job
            .store
            .staging_dir(&job.started_at.format("%Y%m%dT%H%M%SZ").to_string())?;
        let candidate_dir = staging.join("candidate");
        let started = Instant::now();
        let trained = async {
            let args = match self.parent_dir {
                Some(parent) => finetune_args(job, parent, self.recent, &candidate_dir, overrides),
                None => {
                    let dataset = training_dataset_file(job, self.recent)?;
                    train_args(job, &dataset, &candidate_dir, overrides)
                }
            };
            run_child(job, &args).await?;
            Ok::<_, NightlyError>(job.store.add(&candidate_dir)?)
        }
        .await;
        // The candidate is a stored version now, or there is none: the staging copy goes.
        let _ = std::fs::remove_dir_all(&staging);
        let version = trained?;
        let artifact = load(&job.store, &version, "candidate")?;
        super::audit::nightly_trained(
            &version,
            started.elapsed().as_secs_f64(),
            &serde_json::to_string(&artifact.manifest.training).unwrap_or_default(),
        );
        Ok(Candidate {
            artifact,
            name: version,
        })
    }

    async fn costs(
        &mut self,
        candidate: &PolicyArtifact,
        current: Option<&PolicyArtifact>,
    ) -> Result<CostEstimate, NightlyError> {
        let config = self.job.config.clone();
        let control = self.job.control;
        let (candidate, current) = (candidate.clone(), current.cloned());
        let (historian, at) = (self.job.historian.clone(), self.job.started_at);
        // The twin's estimate and two simulated days: on a thread of its own at the training
        // children's lower priority, so the control loop keeps its CPU.
        let (reply, verdict) = tokio::sync::oneshot::channel();
        std::thread::Builder::new()
            .name("phagent-gate".into())
            .spawn(move || {
                crate::training::lower_thread_priority();
                let day = match config.check {
                    CheckPlant::Twin => twin_check_day(&config, &historian, at),
                    CheckPlant::Model => model_check_day(&config),
                };
                let costs = day.and_then(|sim| {
                    check_costs(&sim, &config, control, &candidate, current.as_ref())
                });
                let _ = reply.send(costs);
            })
            .map_err(NightlyError::GateThread)?;
        verdict
            .await
            .map_err(|_| NightlyError::GateStopped)?
            .map_err(NightlyError::Check)
    }

    async fn promote(
        &mut self,
        candidate: &Candidate,
        evidence: &GateEvidence,
    ) -> Result<Promotion, NightlyError> {
        // What the loop will install: a candidate that cannot drive the step is not promoted.
        match LearnedPolicy::from_artifact(&candidate.artifact) {
            Ok(policy) => self.policy = Some(Arc::new(policy)),
            Err(e) => {
                let reason = format!("gate: candidate {}: {e}", candidate.name);
                self.reject(candidate, &reason).await?;
                return Ok(Promotion::NotPromoted(reason));
            }
        }
        // Under the store's lock, and only if no one (an operator) made another version
        // current since the job started: that choice wins over the night's.
        let store = self.job.store.clone();
        let reason = format!(
            "nightly gate: {}",
            evidence_text(
                evidence,
                self.job.installed.is_some(),
                self.job.config.check
            )
        );
        let version = candidate.name.clone();
        let expected = self.current_at_start.clone();
        let promoted = tokio::task::spawn_blocking(move || {
            store.promote_if_current(expected.as_deref(), &version, &reason)
        })
        .await
        .map_err(|error| NightlyError::Task {
            step: "promote",
            error,
        })??;
        Ok(match promoted {
            Ok(()) => Promotion::Promoted,
            Err(found) => {
                let reason = format!(
                    "superseded: version {} was made current while the job ran (it was {})",
                    found.as_deref().unwrap_or("none"),
                    self.current_at_start.as_deref().unwrap_or("none")
                );
                self.reject(candidate, &reason).await?;
                Promotion::NotPromoted(reason)
            }
        })
    }

    async fn reject(&mut self, candidate: &Candidate, reason: &str) -> Result<(), NightlyError> {
        if let Err(e) = self.job.store.reject(&candidate.name, reason) {
            tracing::warn!(error = %e, "rejection not recorded in the store");
        }
        Ok(())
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

/// `phagent finetune`'s arguments for the night.
pub fn finetune_args(
    job: &NightlyJob,
    parent: &Path,
    recent: &Path,
    out: &Path,
    overrides: TrainOverrides,
) -> Vec<String> {
    let mut args = vec![
        "finetune".to_string(),
        "--policy".into(),
        parent.display().to_string(),
        "--recent".into(),
        recent.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    args.extend(crate::nightly::child_options(overrides));
    if let Some(h) = &job.historical {
        args.extend(["--historical".into(), h.display().to_string()]);
    }
    if let Some(file) = &job.config.train_config {
        args.extend(["--train-config".into(), file.display().to_string()]);
    }
    args
}

/// `phagent train`'s arguments for a first policy: the preset's own budget (or
/// `nightly.train_epochs` × `nightly.train_steps_per_epoch`) and the night's seed.
fn train_args(
    job: &NightlyJob,
    dataset: &Path,
    out: &Path,
    overrides: TrainOverrides,
) -> Vec<String> {
    let mut args = vec![
        "train".to_string(),
        "--dataset".into(),
        dataset.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--preset".into(),
        job.config.train_preset.clone(),
    ];
    args.extend(crate::nightly::child_options(TrainOverrides {
        epochs: job.config.train_epochs,
        steps_per_epoch: job.config.train_steps_per_epoch,
        seed: overrides.seed,
        learning_rate: None,
    }));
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

/// The cost IAE + w·CCE of the check day `sim` with `policy` (absent: the PI).
pub fn check_cost_of(
    sim: SimConfig,
    cce_weight: f64,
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
    let out =
        closed_loop::run(sim, &mut controller, PhInput::LastSample).map_err(|e| e.to_string())?;
    Ok(out.indices.iae_ph_s + cce_weight * out.indices.cce_l_min)
}

/// The model check day: `nightly.check_scenario` on the nominal model.
fn model_check_day(config: &NightlyConfig) -> Result<SimConfig, String> {
    crate::study::plants::Plant::nominal()
        .sim_config(&config.check_scenario, config.check_seed)
        .map_err(|e| e.to_string())
}

/// The twin check day: the twin over the historian's last `nightly.twin_days` before `at`
/// (opened read-only), audited with its estimate.
fn twin_check_day(
    config: &NightlyConfig,
    historian: &Path,
    at: DateTime<Utc>,
) -> Result<SimConfig, String> {
    let from = at - chrono::Duration::days(i64::from(config.twin_days));
    let rows = Historian::open_read_only(historian)
        .and_then(|h| h.ticks(from, at + chrono::Duration::seconds(1)))
        .map_err(|e| format!("twin: historian {}: {e}", historian.display()))?;
    let ticks: Vec<TwinTick> = rows.iter().map(TwinTick::of_record).collect();
    let settings = TwinSettings {
        params: sim_plant::params::PlantParams::default(),
        days: config.twin_days,
        seed: config.check_seed,
    };
    let day = twin::check_day(&ticks, &settings).map_err(|e| e.to_string())?;
    super::audit::nightly_twin(&day, ticks.len());
    Ok(day.config)
}

/// The gate's cost estimate: the check day `sim` with `candidate` and with `current` (absent:
/// the PI).
fn check_costs(
    sim: &SimConfig,
    config: &NightlyConfig,
    control: ControlConfig,
    candidate: &PolicyArtifact,
    current: Option<&PolicyArtifact>,
) -> Result<CostEstimate, String> {
    let policy = |a: &PolicyArtifact| {
        LearnedPolicy::from_artifact(a)
            .map(Arc::new)
            .map_err(|e| e.to_string())
    };
    let cost = |p| check_cost_of(sim.clone(), config.check_cce_weight, control, p);
    Ok(CostEstimate {
        candidate: cost(Some(policy(candidate)?))?,
        current: cost(current.map(policy).transpose()?)?,
    })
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
        let gated = tokio::task::spawn_blocking(move || {
            initial_gate(&config, control, &artifact, recent.as_ref())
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

/// The initial policy's gate against the PI: the night's gate on the historical dataset (with
/// none, the weights and the check day only).
fn initial_gate(
    config: &NightlyConfig,
    control: ControlConfig,
    artifact: &PolicyArtifact,
    historical: Option<&crate::agent::Dataset>,
) -> Result<(LearnedPolicy, String), String> {
    let version = &artifact.manifest.version_id;
    let costs = || check_costs(&model_check_day(config)?, config, control, artifact, None);
    let evidence = match historical {
        Some(recent) => match validate_candidate(artifact, recent, &config.gate, costs) {
            Verdict::Accepted(evidence) => evidence_text(&evidence, false, CheckPlant::Model),
            Verdict::Rejected(rejection) => return Err(rejection.to_string()),
            Verdict::NoEstimate(e) => return Err(format!("gate: check day: {e}")),
        },
        None => {
            if let Some((tensor, index, value)) = artifact.weights.first_non_finite() {
                return Err(format!(
                    "gate: candidate {version}: weight {tensor}[{index}] is {value}"
                ));
            }
            let cost = costs().map_err(|e| format!("gate: check day: {e}"))?;
            check_cost(version, cost, &config.gate).map_err(|e| e.to_string())?;
            format!(
                "no recent observations to compare actions on, check cost {:.1} vs {:.1} (the PI)",
                cost.candidate, cost.current
            )
        }
    };
    let policy = LearnedPolicy::from_artifact(artifact).map_err(|e| e.to_string())?;
    Ok((policy, evidence))
}

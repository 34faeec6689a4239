//! The daemon, `phagent run`: wires the control loop, the recorder thread, the nightly job,
//! signals and systemd notifications around the pure control step.
//!
//! Tasks and who owns what:
//! - the control loop (this task) owns the [`Controller`](crate::control::Controller), the
//!   field client and the installed policy; it reacts to a closed set of [`Event`]s (tick,
//!   nightly outcome, reload, shutdown) and never awaits anything unbounded: field calls have
//!   timeouts, the historian is behind a bounded channel (`try_send`), training runs in a
//!   child process on another task;
//! - the recorder thread ([`recorder`]) owns the historian connection and `status.json`;
//! - the nightly job ([`nightly`]) owns the training child and the gate; its outcome reaches the
//!   loop as a message and a new policy is installed between two ticks (a tick boundary).
//!
//! The PI path needs none of the others: without a historian, a policy store or a trainer the
//! loop still reads, decides with the PI and writes.

pub mod actuator;
pub mod audit;
pub mod clock;
pub mod commission;
pub mod config;
mod control_loop;
pub mod edges;
pub mod latency;
pub mod memory;
pub mod nightly;
pub mod recorder;
pub mod status;
pub mod storage;
pub mod trigger;
pub mod valve;

#[cfg(test)]
mod loop_tests;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use tokio_util::sync::CancellationToken;

use crate::field::{FieldIo, OpcUaField};

pub use clock::{Clock, SystemClock, TokioClock};
pub use config::{ConfigError, DaemonConfig};
pub use control_loop::{TickSummary, POLICIES_DIR, REPORTS_DIR};

/// Errors that stop the daemon from starting (running, it only logs).
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The field client cannot be built from the config.
    #[error("field: {0}")]
    Field(#[from] crate::field::FieldError),
    /// The control config is invalid.
    #[error("control: {0}")]
    Control(#[from] crate::control::ControlError),
    /// The state directory cannot be created.
    #[error("state directory {path}: {error}")]
    StateDir {
        /// The directory.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// A signal handler cannot be installed.
    #[error("signal handler: {0}")]
    Signal(std::io::Error),
}

/// How a run is driven (the CLI uses the defaults; tests and the demo set them).
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// The wall clock records and status are stamped with (and the tick time, when
    /// `loop.clock = "system"`).
    pub clock: Arc<dyn Clock>,
    /// Stop after this many ticks.
    pub max_ticks: Option<u64>,
    /// The `phagent` executable the nightly job runs (default: this executable).
    pub trainer_exe: Option<PathBuf>,
    /// Stop when this is cancelled (SIGTERM / SIGINT cancel it too when `signals` is set).
    pub shutdown: CancellationToken,
    /// Install SIGTERM, SIGINT and SIGHUP handlers.
    pub signals: bool,
    /// Receives a summary after every tick (the demo's live progress).
    pub progress: Option<tokio::sync::watch::Sender<TickSummary>>,
}

impl Default for RunOptions {
    fn default() -> RunOptions {
        RunOptions {
            clock: Arc::new(SystemClock),
            max_ticks: None,
            trainer_exe: None,
            shutdown: CancellationToken::new(),
            signals: false,
            progress: None,
        }
    }
}

/// What a run did, for tests and the demo.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunReport {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that started more than one wall period after their scheduled instant (the loop
    /// was held up).
    pub late_ticks: u64,
    /// Longest lateness of a tick start after its scheduled instant, s.
    pub max_lateness_s: f64,
    /// Tick work time and tick start lateness (split by whether a nightly job ran), bounded.
    pub latency: latency::TickLatencies,
    /// Ticks the recorder could not take (queue full).
    pub dropped_records: u64,
    /// Outcomes of the nightly jobs, in order.
    pub nightly: Vec<String>,
    /// Policy versions installed, in order.
    pub swaps: Vec<String>,
}

/// Events the loop reacts to.
enum Event {
    /// A tick, with the instant it was scheduled for.
    Tick(tokio::time::Instant),
    Nightly(nightly::NightlyOutcome),
    Reload,
    Shutdown(&'static str),
}

/// Runs the daemon against the configured OPC UA server until `options.shutdown` is cancelled
/// (or `max_ticks`).
pub async fn run(config: DaemonConfig, options: RunOptions) -> Result<RunReport, DaemonError> {
    let field = OpcUaField::new(&config.field)?;
    run_with_field(config, field, options).await
}

/// Runs the daemon against `field` (the OPC UA client, or a scripted field in tests) until
/// `options.shutdown` is cancelled (or `max_ticks`). Every timer of the loop is tokio's, so
/// under `tokio::time::pause` the loop runs as fast as its work allows.
pub async fn run_with_field<F: FieldIo>(
    config: DaemonConfig,
    field: F,
    options: RunOptions,
) -> Result<RunReport, DaemonError> {
    std::fs::create_dir_all(&config.paths.state_dir).map_err(|error| DaemonError::StateDir {
        path: config.paths.state_dir.clone(),
        error,
    })?;
    let (mut daemon, mut inbox) = control_loop::Daemon::start(config, field, &options)?;
    let shutdown = options.shutdown.clone();
    if options.signals {
        spawn_signal_tasks(shutdown.clone(), inbox.reload_sender())?;
    }
    let period = Duration::from_secs_f64(daemon.wall_period_s());
    let mut interval = tokio::time::interval(period.max(Duration::from_micros(100)));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let reason = loop {
        let event = tokio::select! {
            biased;
            _ = shutdown.cancelled() => Event::Shutdown("shutdown requested"),
            Some(outcome) = inbox.nightly.recv() => Event::Nightly(outcome),
            Some(()) = inbox.reload.recv() => Event::Reload,
            scheduled = interval.tick() => Event::Tick(scheduled),
        };
        match event {
            Event::Tick(scheduled) => {
                daemon.tick(period, scheduled).await;
                if options.max_ticks.is_some_and(|m| daemon.ticks() >= m) {
                    break "tick limit reached";
                }
            }
            Event::Nightly(outcome) => daemon.on_nightly_outcome(outcome),
            Event::Reload => daemon.reload(),
            Event::Shutdown(reason) => break reason,
        }
    };
    Ok(daemon.stop(reason).await)
}

fn spawn_signal_tasks(
    shutdown: CancellationToken,
    reload: tokio::sync::mpsc::Sender<()>,
) -> Result<(), DaemonError> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).map_err(DaemonError::Signal)?;
    let mut int = signal(SignalKind::interrupt()).map_err(DaemonError::Signal)?;
    let mut hup = signal(SignalKind::hangup()).map_err(DaemonError::Signal)?;
    let stop = shutdown.clone();
    tokio::spawn(async move {
        tokio::select! {
            _ = term.recv() => tracing::info!("SIGTERM"),
            _ = int.recv() => tracing::info!("SIGINT"),
        }
        stop.cancel();
    });
    tokio::spawn(async move {
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                Some(()) = hup.recv() => {
                    if reload.try_send(()).is_err() {
                        tracing::debug!("reload already pending");
                    }
                }
            }
        }
    });
    Ok(())
}

/// `phagent run`: the daemon on a runtime of its own, with signals and systemd notifications.
pub fn run_blocking(
    config: DaemonConfig,
    max_ticks: Option<u64>,
) -> Result<RunReport, DaemonError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(DaemonError::Signal)?;
    runtime.block_on(run(
        config,
        RunOptions {
            max_ticks,
            signals: true,
            ..RunOptions::default()
        },
    ))
}

//! The recorder thread: the only owner of the historian's writing connection. The loop hands
//! it one message per tick through a bounded channel (`try_send`: the loop never waits on the
//! disk); it commits each tick row and rewrites `status.json`. The nightly job's exports run on
//! a thread and a read-only connection of their own, so that rows keep being committed while
//! a day is exported (a row waiting in the channel is a row a SIGKILL would lose). A historian that cannot be opened or written costs the records, never the
//! control: the failure is in the audit log and the loop goes on.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;

use chrono::{DateTime, Utc};

use super::audit;
use super::edges::{Burst, BurstEvent};
use super::status::Status;
use crate::historian::{Historian, TickRecord};

/// File name of the historian in the state directory.
pub const HISTORIAN_FILE: &str = "historian.sqlite";

/// Rows the channel holds before the loop starts dropping them (a day of 10 s ticks).
const CAPACITY: usize = 8640;

/// A transitions export for the nightly job.
pub struct ExportRequest {
    /// First tick time, inclusive.
    pub from: DateTime<Utc>,
    /// Last tick time, exclusive.
    pub to: DateTime<Utc>,
    /// Tick period, s (pairs consecutive ticks only).
    pub tick_period_s: f64,
    /// Output file.
    pub path: PathBuf,
    /// Rows written, or why not.
    pub reply: tokio::sync::oneshot::Sender<Result<usize, String>>,
}

enum Message {
    Tick(Box<TickRecord>, Box<Status>),
    Export(ExportRequest),
}

/// The loop's handle on the recorder thread.
pub struct Recorder {
    sender: Option<SyncSender<Message>>,
    thread: Option<JoinHandle<()>>,
    /// Rows dropped because the channel was full.
    pub dropped: u64,
}

/// Why a message could not be handed over.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// The channel is full (the disk is slower than the loop).
    #[error("recorder queue full ({CAPACITY} rows): tick dropped")]
    Full,
    /// The thread is gone.
    #[error("recorder thread has stopped")]
    Gone,
}

impl Recorder {
    /// Opens the historian in `state_dir` on a new thread and starts serving.
    pub fn start(state_dir: &Path) -> Recorder {
        let (sender, receiver) = sync_channel(CAPACITY);
        let dir = state_dir.to_owned();
        let thread = std::thread::Builder::new()
            .name("phagent-recorder".into())
            .spawn(move || serve(&dir, receiver))
            .ok();
        if thread.is_none() {
            audit::historian_write_failed("-", "recorder thread could not be started");
        }
        Recorder {
            sender: thread.as_ref().map(|_| sender),
            thread,
            dropped: 0,
        }
    }

    /// Hands one tick over without waiting.
    pub fn record(&mut self, tick: TickRecord, status: Status) -> Result<(), RecorderError> {
        let Some(sender) = &self.sender else {
            return Err(RecorderError::Gone);
        };
        match sender.try_send(Message::Tick(Box::new(tick), Box::new(status))) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => {
                self.dropped += 1;
                Err(RecorderError::Full)
            }
            Err(TrySendError::Disconnected(_)) => Err(RecorderError::Gone),
        }
    }

    /// A sender for export requests (the nightly job holds it).
    pub fn exporter(&self) -> Option<Exporter> {
        self.sender.clone().map(Exporter)
    }

    /// Lets the thread commit what is queued and joins it.
    pub fn finish(mut self) {
        self.sender = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Asks the recorder for transitions exports.
#[derive(Clone)]
pub struct Exporter(SyncSender<Message>);

impl Exporter {
    /// Queues `request` (behind the ticks already queued).
    pub fn export(&self, request: ExportRequest) -> Result<(), RecorderError> {
        self.0
            .send(Message::Export(request))
            .map_err(|_| RecorderError::Gone)
    }
}

fn open(dir: &Path) -> Option<Historian> {
    let path = dir.join(HISTORIAN_FILE);
    match Historian::open(&path) {
        Ok((historian, report)) => {
            if let (Some(kept), Some(reason)) = (&report.quarantined, &report.quarantine_reason) {
                audit::historian_quarantined(&path, kept, reason);
            }
            let note = if report.created {
                "created".to_string()
            } else if let Some(v) = report.migrated_from {
                format!("migrated from schema {v}")
            } else {
                "opened".to_string()
            };
            let rows = historian.count().unwrap_or(0);
            audit::historian_opened(&path, rows, &note);
            Some(historian)
        }
        Err(e) => {
            audit::historian_write_failed("-", &format!("cannot open {}: {e}", path.display()));
            None
        }
    }
}

/// The recorder's own account of what it could not write, for the audit log and the status.
#[derive(Debug, Default)]
struct Failures {
    /// Tick rows not recorded in a row (the burst's count: 0 while it records).
    historian: Burst,
    /// Tick rows not recorded since the start.
    rows_lost: u64,
    /// The historian's last error, while it fails.
    historian_error: Option<String>,
    /// Status writes failed in a row.
    status: Burst,
}

impl Failures {
    /// What an operator should know, if anything.
    fn problem(&self) -> Option<String> {
        self.historian_error.as_ref().map(|e| {
            format!(
                "historian: {} tick rows not recorded ({e})",
                self.historian.failing()
            )
        })
    }
}

fn serve(dir: &Path, receiver: Receiver<Message>) {
    let mut historian = open(dir);
    let mut failures = Failures::default();
    while let Ok(message) = receiver.recv() {
        match message {
            Message::Tick(tick, mut status) => {
                if let Some(h) = historian.as_mut() {
                    let plant_time = tick.time.utc.to_rfc3339();
                    // One event per burst of failures, not one per tick.
                    let result = h.record(&tick);
                    match (failures.historian.observe(result.is_ok()), result) {
                        (Some(BurstEvent::Ended(lost_rows)), Ok(())) => {
                            failures.historian_error = None;
                            audit::historian_write_recovered(&plant_time, lost_rows);
                        }
                        (began, Err(e)) => {
                            if began == Some(BurstEvent::Began) {
                                audit::historian_write_failed(&plant_time, &e.to_string());
                            }
                            failures.historian_error = Some(e.to_string());
                            failures.rows_lost += 1;
                        }
                        _ => {}
                    }
                }
                status.historian_rows_lost = failures.rows_lost;
                status.storage_problem = failures.problem();
                let result = status.write(dir);
                match (failures.status.observe(result.is_ok()), result) {
                    (Some(BurstEvent::Ended(failed)), _) => audit::status_write_recovered(failed),
                    (Some(BurstEvent::Began), Err(e)) => audit::status_write_failed(&e.to_string()),
                    _ => {}
                }
            }
            Message::Export(request) => {
                if historian.is_none() {
                    let _ = request.reply.send(Err("no historian".to_string()));
                    continue;
                }
                // On a connection and a thread of its own: the ticks' rows go on being
                // committed meanwhile (a WAL reader does not hold the writer up).
                let path = dir.join(HISTORIAN_FILE);
                let spawned = std::thread::Builder::new()
                    .name("phagent-export".into())
                    .spawn(move || {
                        let result = Historian::open_read_only(&path)
                            .map_err(|e| e.to_string())
                            .and_then(|h| export(&h, &request));
                        let _ = request.reply.send(result);
                    });
                if let Err(e) = spawned {
                    // The request (and its reply) went with the closure: the job is told the
                    // recorder could not serve it.
                    tracing::warn!(error = %e, "export thread not started");
                }
            }
        }
    }
}

fn export(historian: &Historian, request: &ExportRequest) -> Result<usize, String> {
    let file = std::fs::File::create(&request.path)
        .map_err(|e| format!("{}: {e}", request.path.display()))?;
    historian
        .write_transitions(
            request.from,
            request.to,
            request.tick_period_s,
            std::io::BufWriter::new(file),
        )
        .map_err(|e| e.to_string())
}

//! The control loop's state and one tick: read → decide → write → record, with the audit events
//! of what changed, the systemd notifications, and the start of the nightly job.
//!
//! The loop is generic over its field ([`FieldIo`]: the OPC UA client in a run, a
//! [`FakeField`](crate::field::FakeField) in tests) and takes its wall clock from
//! [`Clock`]; its monotonic time is tokio's. Its rules are pure types of their own
//! ([`ClockJumpDetector`], [`NightlyTrigger`], the edge detectors of [`super::edges`],
//! [`ValveWatch`], [`ActuatorWatch`]); this file wires them to the audit log.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use chrono::{DateTime, Utc};
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::actuator::{ActuatorEvent, ActuatorWatch};
use super::clock::{Clock, ClockJumpDetector};
use super::config::{ClockSource, DaemonConfig};
use super::edges::{Burst, BurstEvent, ConnectionEvent, ConnectionWatch, ModeEvent, ModeWatch};
use super::nightly::{self, NightlyJob, NightlyOutcome};
use super::recorder::Recorder;
use super::status::Status;
use super::trigger::{NightlyDue, NightlyTrigger};
use super::valve::{ValveEvent, ValveWatch, WriteOutcome};
use super::{audit, DaemonError, RunOptions, RunReport};
use crate::agent::LearnedPolicy;
use crate::control::policy::Policy;
use crate::control::{
    Channel, ControlConfig, Controller, Decision, Mode, Primary, Snapshot, TickTime,
};
use crate::field::{ControllerStatus, FieldCommand, FieldError, FieldIo, FieldReading};
use crate::historian::TickRecord;
use crate::policy_store::PolicyStore;

/// Directory of the policy store in the state directory.
pub const POLICIES_DIR: &str = "policies";

/// Directory of the daily reports under the state directory (`YYYY-MM-DD.md` and its plots).
pub const REPORTS_DIR: &str = "reports";

/// What the loop reports after each tick (the demo's live progress).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TickSummary {
    /// Ticks so far.
    pub ticks: u64,
    /// Time of the tick.
    pub time: Option<DateTime<Utc>>,
    /// Local time − UTC, s.
    pub utc_offset_s: i32,
    /// Mode.
    pub mode: Option<Mode>,
    /// Measured pH (when valid).
    pub ph: Option<f64>,
    /// CO2 setpoint written, L/min.
    pub co2_setpoint_l_min: f64,
    /// Installed policy.
    pub policy_version: Option<String>,
    /// Whether a nightly job is running.
    pub nightly_running: bool,
    /// Whether the tick's read succeeded.
    pub field_connected: bool,
}

/// The receiving ends the loop selects on.
pub(super) struct Inbox {
    pub nightly: mpsc::Receiver<NightlyOutcome>,
    pub reload: mpsc::Receiver<()>,
    reload_tx: mpsc::Sender<()>,
}

impl Inbox {
    pub fn reload_sender(&self) -> mpsc::Sender<()> {
        self.reload_tx.clone()
    }
}

/// The loop's state.
pub(super) struct Daemon<F: FieldIo> {
    config: DaemonConfig,
    controller: Controller,
    field: F,
    clock: Arc<dyn Clock>,
    recorder: Recorder,
    store: Option<Arc<PolicyStore>>,
    installed: Option<(String, Arc<LearnedPolicy>)>,
    nightly_tx: mpsc::Sender<NightlyOutcome>,
    nightly_task: Option<tokio::task::JoinHandle<()>>,
    /// The local date of the day the running night's job closes (its report follows the job).
    night_date: Option<chrono::NaiveDate>,
    /// Day reports being written (joined at stop, so a stopping daemon finishes them).
    report_threads: Vec<std::thread::JoinHandle<()>>,
    trainer_exe: PathBuf,
    progress: Option<tokio::sync::watch::Sender<TickSummary>>,
    started: DateTime<Utc>,
    heartbeat: u64,
    ticks: u64,
    report: RunReport,
    modes: ModeWatch,
    last_active: bool,
    connection: ConnectionWatch,
    failed_writes: Burst,
    valve: ValveWatch,
    queue_full: bool,
    watchdog: bool,
    plant_clock: ClockJumpDetector,
    nightly: NightlyTrigger,
    /// The setpoint written at the previous tick, if this daemon holds the valve.
    last_written_l_min: Option<f64>,
    actuator: ActuatorWatch,
    plc_local_control: Option<bool>,
    /// The status tag the server refuses, while it does.
    status_refused: Option<&'static str>,
    last_nightly: Option<String>,
    pending_control: Option<ControlConfig>,
}

/// A plant time as the audit events give it: RFC 3339 UTC, whole seconds.
fn audit_time_text(t: DateTime<Utc>) -> String {
    t.to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}

impl<F: FieldIo> Daemon<F> {
    /// Builds the loop state: the controller with the stored policy (or the PI), the field
    /// client (it connects on the first read), the recorder, the policy store.
    pub fn start(
        config: DaemonConfig,
        field: F,
        options: &RunOptions,
    ) -> Result<(Daemon<F>, Inbox), DaemonError> {
        audit::started(env!("CARGO_PKG_VERSION"), &config.paths.state_dir);
        audit::config_loaded(&config.source, false);
        let controller = Controller::new(ControlConfig {
            primary: Primary::Pi,
            ..config.control
        })?;
        let recorder = Recorder::start(&config.paths.state_dir);
        let store_root = config.paths.state_dir.join(POLICIES_DIR);
        let store = match PolicyStore::open(&store_root) {
            Ok(s) => {
                for path in s.remove_abandoned() {
                    audit::abandoned_removed(&path);
                }
                Some(Arc::new(s))
            }
            Err(e) => {
                audit::policy_load_failed(
                    "-",
                    &format!("policy store {}: {e}", store_root.display()),
                );
                None
            }
        };
        let (nightly_tx, nightly_rx) = mpsc::channel(4);
        let (reload_tx, reload_rx) = mpsc::channel(1);
        let trainer_exe = options
            .trainer_exe
            .clone()
            .or_else(|| std::env::current_exe().ok())
            .unwrap_or_else(|| PathBuf::from("phagent"));
        let actuator = ActuatorWatch::new(config.actuator, config.control.tick_period_s);
        let clock = options.clock.clone();
        let mut daemon = Daemon {
            config,
            controller,
            field,
            started: clock.now(),
            clock,
            recorder,
            store,
            installed: None,
            nightly_tx,
            nightly_task: None,
            night_date: None,
            report_threads: Vec::new(),
            trainer_exe,
            progress: options.progress.clone(),
            heartbeat: 0,
            ticks: 0,
            report: RunReport::default(),
            modes: ModeWatch::default(),
            last_active: false,
            connection: ConnectionWatch::default(),
            failed_writes: Burst::default(),
            valve: ValveWatch::default(),
            queue_full: false,
            watchdog: sd_notify::watchdog_enabled().is_some(),
            plant_clock: ClockJumpDetector::default(),
            nightly: NightlyTrigger::default(),
            last_written_l_min: None,
            actuator,
            plc_local_control: None,
            status_refused: None,
            last_nightly: None,
            pending_control: None,
        };
        daemon.load_stored_policy();
        let inbox = Inbox {
            nightly: nightly_rx,
            reload: reload_rx,
            reload_tx,
        };
        Ok((daemon, inbox))
    }

    /// Installs the store's current policy, or starts importing `agent.initial_policy`.
    fn load_stored_policy(&mut self) {
        let Some(store) = self.store.clone() else {
            return;
        };
        match store.load_current() {
            Ok(Some(current)) => {
                for (version, why) in &current.skipped {
                    audit::policy_load_failed(version, why);
                }
                match LearnedPolicy::from_artifact(&current.artifact) {
                    Ok(p) => self.install(current.version_id, Arc::new(p), "stored current policy"),
                    Err(e) => audit::policy_load_failed(&current.version_id, &e.to_string()),
                }
            }
            Ok(None) => {
                if let (Some(dir), true) = (
                    self.config.agent.initial_policy.clone(),
                    self.config.agent_wanted(),
                ) {
                    let job = nightly::InitialImport {
                        config: self.config.nightly.clone(),
                        control: self.config.control,
                        store,
                        artifact_dir: dir,
                        historical: self.config.agent.historical_dataset.clone(),
                    };
                    let tx = self.nightly_tx.clone();
                    self.nightly_task = Some(tokio::spawn(async move {
                        let _ = tx.send(nightly::import_initial(job).await).await;
                    }));
                }
            }
            Err(e) => audit::policy_load_failed("current", &e.to_string()),
        }
    }

    fn install(&mut self, version: String, policy: Arc<LearnedPolicy>, cause: &str) {
        let from = self.installed.as_ref().map(|(v, _)| v.clone());
        if self.config.agent_wanted() {
            self.controller
                .set_policy(Some(policy.clone() as Arc<dyn Policy>));
            self.controller.set_primary(Primary::Agent);
        }
        audit::policy_installed(from.as_deref(), Some(&version), cause);
        self.report.swaps.push(version.clone());
        self.installed = Some((version, policy));
    }

    /// Wall seconds between ticks.
    pub fn wall_period_s(&self) -> f64 {
        self.config.wall_period_s()
    }

    /// Ticks run.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    fn policy_version(&self) -> Option<String> {
        self.installed.as_ref().map(|(v, _)| v.clone())
    }

    /// The tick time: the plant clock when configured and good, else an estimate from the
    /// last plant time (plant clock) or the system clock.
    fn tick_time(&mut self, reading: Option<&FieldReading>, system_now: DateTime<Utc>) -> TickTime {
        let utc = match self.config.loop_.clock {
            ClockSource::System => system_now,
            ClockSource::PlantTag => match reading.and_then(|r| r.plant_time) {
                Some(t) => {
                    self.note_plant_clock(t);
                    t
                }
                None => self
                    .plant_clock
                    .estimate(Instant::now())
                    .unwrap_or(system_now),
            },
        };
        TickTime::new(utc, self.config.loop_.time_zone.utc_offset_s(utc))
    }

    /// A plant time `t` read now: a jump ([`ClockJumpDetector`]) is audited, and the nightly
    /// trigger starts again from the new time, so that a jump over (or back across)
    /// `nightly.at_local` starts no job.
    fn note_plant_clock(&mut self, t: DateTime<Utc>) {
        let jump = self.plant_clock.observe(
            t,
            Instant::now(),
            self.ticks,
            self.config.control.tick_period_s,
            self.wall_period_s(),
        );
        if let Some(jump) = jump {
            audit::plant_clock_jumped(
                &audit_time_text(jump.from),
                &audit_time_text(jump.to),
                jump.excess_s,
            );
            self.nightly.restart();
        }
    }

    /// The CO2 flow read now (when it passed the validity check) against the setpoint written
    /// at the previous tick.
    fn check_actuator(
        &mut self,
        reading: Option<&FieldReading>,
        decision: &Decision,
        plant_time: &str,
    ) {
        let commanded = self.last_written_l_min.take();
        let valid = decision
            .faults
            .iter()
            .all(|f| f.channel != Channel::Co2Flow);
        let measured = reading
            .map(|r| r.snapshot.co2_flow_l_min.value)
            .filter(|_| valid);
        let ours = reading.is_some_and(|r| r.plc_local_control != Some(true));
        match self.actuator.observe(commanded.filter(|_| ours), measured) {
            Some(ActuatorEvent::Mismatch {
                setpoint_l_min,
                measured_l_min,
                ticks,
            }) => audit::actuator_mismatch(plant_time, setpoint_l_min, measured_l_min, ticks),
            Some(ActuatorEvent::Recovered { after_ticks }) => {
                audit::actuator_recovered(plant_time, after_ticks)
            }
            None => {}
        }
    }

    /// One tick, scheduled for `scheduled` (its lateness and its work time are measured).
    pub async fn tick(&mut self, period: Duration, scheduled: Instant) {
        let tick_start = Instant::now();
        let lateness = tick_start.saturating_duration_since(scheduled);
        self.report.max_lateness_s = self.report.max_lateness_s.max(lateness.as_secs_f64());
        if lateness > period {
            self.report.late_ticks += 1;
        }
        let nightly_running = self.nightly_running();
        self.report
            .latency
            .record_lateness(lateness, nightly_running);
        let read = self.field.read().await;
        let system_now = self.clock.now();
        // The error stays typed until it is recorded and audited as text.
        let (reading, read_error) = match read {
            Ok(r) => (Some(r), None),
            Err(e) => (None, Some(e)),
        };
        let time = self.tick_time(reading.as_ref(), system_now);
        let plant_time = audit_time_text(time.utc);
        let snapshot = reading
            .as_ref()
            .map(|r| r.snapshot)
            .unwrap_or_else(|| Snapshot::all_missing(time.utc));
        self.note_connection(reading.as_ref(), read_error.as_ref(), &plant_time);
        if let Some(r) = &reading {
            self.plc_local_control = r.plc_local_control;
            if r.plc_local_control == Some(true) {
                self.controller.note_plc_local_control();
            }
        }
        self.apply_pending_control();

        let decision = self.controller.step(&snapshot, time);
        self.last_active = decision.active;
        self.note_mode(&decision, &plant_time, time.utc);
        self.check_actuator(reading.as_ref(), &decision, &plant_time);

        let write_error = if read_error.is_some() {
            // Blind: no heartbeat, so that the PLC's local PI takes over.
            Some("not written: the read failed".to_string())
        } else {
            let error = self.write(&decision, &plant_time).await;
            let outcome = match &error {
                None => WriteOutcome::Accepted,
                Some(e) => WriteOutcome::Failed(e.clone()),
            };
            let flag = reading.as_ref().and_then(|r| r.plc_local_control);
            match self.valve.observe(&plant_time, flag, &outcome) {
                Some(ValveEvent::PlcInControl { cause, since }) => {
                    audit::plc_in_control(&plant_time, &since, &cause)
                }
                Some(ValveEvent::DaemonInControl {
                    since,
                    ticks,
                    refused_writes,
                }) => audit::plc_in_control_cleared(&plant_time, &since, ticks, refused_writes),
                None => {}
            }
            error
        };

        let mut record = TickRecord::new(
            &snapshot,
            &decision,
            time,
            system_now,
            self.policy_version().as_deref(),
        );
        record.read_error = read_error.as_ref().map(ToString::to_string);
        record.write_error = write_error;
        let status = self.status(&decision, &snapshot, time.utc, read_error.is_none());
        match self.recorder.record(record, status) {
            Ok(()) => self.queue_full = false,
            Err(e) => {
                if !self.queue_full {
                    audit::historian_write_failed(&plant_time, &e.to_string());
                }
                self.queue_full = true;
            }
        }
        self.ticks += 1;
        if let Some(p) = &self.progress {
            p.send_replace(TickSummary {
                ticks: self.ticks,
                time: Some(time.utc),
                utc_offset_s: time.utc_offset_s,
                mode: Some(decision.mode),
                ph: measured_ph(&snapshot, &decision),
                co2_setpoint_l_min: decision.co2_setpoint_l_min,
                policy_version: self.policy_version(),
                nightly_running: self.nightly_running(),
                field_connected: read_error.is_none(),
            });
        }
        if self.watchdog {
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
        }
        self.maybe_start_nightly(time);
        self.report.latency.work.record(tick_start.elapsed());
    }

    fn note_connection(
        &mut self,
        reading: Option<&FieldReading>,
        error: Option<&FieldError>,
        plant_time: &str,
    ) {
        for event in self.connection.observe(reading.is_some(), Instant::now()) {
            match event {
                ConnectionEvent::Lost => audit::connection_lost(
                    plant_time,
                    &error.map_or_else(|| "read failed".to_owned(), ToString::to_string),
                ),
                ConnectionEvent::Restored {
                    outage_s,
                    failed_reads,
                } => audit::connection_restored(
                    plant_time,
                    outage_s,
                    failed_reads,
                    reading.is_some_and(|r| r.plc_local_control == Some(true)),
                ),
                ConnectionEvent::FirstGoodRead => {
                    audit::first_good_read(plant_time);
                    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
                }
            }
        }
    }

    fn note_mode(&mut self, decision: &Decision, plant_time: &str, utc: DateTime<Utc>) {
        let reason = decision.reason.as_ref().map(|r| r.to_string());
        match self.modes.observe(decision.mode, reason, utc) {
            Some(ModeEvent::Changed { from, to, reason }) => {
                audit::mode_changed(plant_time, from, to, reason.as_deref())
            }
            Some(ModeEvent::FallbackReason(r)) => audit::fallback_reason(plant_time, &r),
            None => {}
        }
    }

    async fn write(&mut self, decision: &Decision, plant_time: &str) -> Option<String> {
        self.heartbeat = self.heartbeat.wrapping_add(1);
        let command = FieldCommand {
            co2_setpoint_l_min: decision.co2_setpoint_l_min,
            heartbeat: self.heartbeat,
            status: Some(ControllerStatus {
                mode: decision.mode.name().to_string(),
                policy_version: self.policy_version().unwrap_or_else(|| "pi".to_string()),
                // While the PLC holds the valve, the plant's SCADA is told so first.
                last_fallback_reason: match self.valve.raised() {
                    Some((since, cause)) => format!("plc_in_control since {since}: {cause}"),
                    None => self
                        .modes
                        .last_fallback()
                        .map(|(r, _)| r.clone())
                        .unwrap_or_default(),
                },
            }),
        };
        let result = self.field.write(command).await;
        let error = result.err().map(|e| e.to_string());
        // One event per burst; the count comes with `write_restored`.
        match (self.failed_writes.observe(error.is_none()), &error) {
            (Some(BurstEvent::Began), Some(text)) => audit::write_failed(plant_time, text),
            (Some(BurstEvent::Ended(failed)), _) => audit::write_restored(plant_time, failed),
            _ => {}
        }
        if error.is_none() {
            self.last_written_l_min = Some(decision.co2_setpoint_l_min);
            self.note_status_refusal();
        }
        error
    }

    /// A refused status string is audited when it starts (or another tag is refused) and when
    /// every one is written again; never once per tick.
    fn note_status_refusal(&mut self) {
        let refusal = self.field.status_refusal();
        let now = refusal.as_ref().map(|r| r.key);
        if now == self.status_refused {
            return;
        }
        match (&refusal, self.status_refused) {
            (Some(r), _) => audit::status_tag_refused(r.key, &r.value, &r.status),
            (None, Some(key)) => audit::status_tag_written(key),
            (None, None) => {}
        }
        self.status_refused = now;
    }

    fn status(
        &self,
        decision: &Decision,
        snapshot: &Snapshot,
        utc: DateTime<Utc>,
        connected: bool,
    ) -> Status {
        Status {
            pid: std::process::id(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            started: self.started,
            updated: self.clock.now(),
            ticks: self.ticks + 1,
            last_tick: Some(utc),
            mode: decision.mode.name().to_string(),
            active: decision.active,
            ph: measured_ph(snapshot, decision),
            co2_setpoint_l_min: decision.co2_setpoint_l_min,
            policy_version: self.policy_version(),
            last_fallback_reason: self.modes.last_fallback().map(|(r, _)| r.clone()),
            last_fallback_time: self.modes.last_fallback().map(|(_, t)| *t),
            field_connected: connected,
            plc_local_control: self.plc_local_control,
            plc_in_control: self
                .valve
                .raised()
                .map(|(since, cause)| format!("since {since}: {cause}")),
            last_nightly: self.last_nightly.clone(),
            stopped: false,
            // The recorder fills these in: it knows what it could not write.
            historian_rows_lost: 0,
            storage_problem: None,
        }
    }

    fn nightly_running(&self) -> bool {
        self.nightly_task.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Starts the nightly job at the first tick at or after `nightly.at_local` (local plant
    /// time) of each day, when none is running.
    fn maybe_start_nightly(&mut self, time: TickTime) {
        let n = &self.config.nightly;
        let at = n.at_local_seconds().ok().filter(|_| n.enabled);
        let plant_time = audit_time_text(time.utc);
        let local_date = match self.nightly.observe(&time, at) {
            None => return,
            Some(NightlyDue::AlreadyRan(date)) => {
                audit::nightly_skipped(
                    &plant_time,
                    &format!("the job of {date} already ran (the plant clock went back)"),
                );
                return;
            }
            Some(NightlyDue::Due(date)) => date,
        };
        // The day this night closes: its report's date (the night's own for one from noon on).
        let closed_day = crate::day_report::day_closed_by(local_date, n.night_at_s());
        if self.nightly_running() {
            audit::nightly_failed(&plant_time, "the previous night's job is still running");
            // The day still gets its report (without a night of its own).
            self.write_day_report(closed_day);
            return;
        }
        let (Some(store), Some(exporter)) = (self.store.clone(), self.recorder.exporter()) else {
            audit::nightly_failed(&plant_time, "no policy store or no historian");
            return;
        };
        // A night's job writes an export, a candidate and its copy in the store: it does not
        // start on a disk that cannot take them (the tick rows come first).
        let state_dir = &self.config.paths.state_dir;
        match super::storage::free_mib(state_dir) {
            Ok(free) if free < n.min_free_mib as f64 => {
                audit::nightly_skipped(
                    &plant_time,
                    &format!(
                        "{free:.0} MiB free under {} is below nightly.min_free_mib = {}",
                        state_dir.display(),
                        n.min_free_mib
                    ),
                );
                self.nightly.mark_ran(local_date);
                return;
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "free space of the state directory unknown"),
        }
        let job = NightlyJob {
            config: n.clone(),
            control: self.config.control,
            store: store.clone(),
            installed: self.policy_version(),
            parent: self
                .policy_version()
                .or_else(|| nightly::newest_loadable(&store)),
            historical: self.config.agent.historical_dataset.clone(),
            exporter,
            work_dir: self
                .config
                .paths
                .state_dir
                .join("nightly")
                .join(time.utc.format("%Y%m%dT%H%M%SZ").to_string()),
            started_at: time.utc,
            utc_offset_s: time.utc_offset_s,
            trainer_exe: self.trainer_exe.clone(),
            historian: state_dir.join(super::recorder::HISTORIAN_FILE),
        };
        self.nightly.mark_ran(local_date);
        self.night_date = Some(closed_day);
        let tx = self.nightly_tx.clone();
        self.nightly_task = Some(tokio::spawn(async move {
            let _ = tx.send(nightly::run_job(job).await).await;
        }));
    }

    /// A nightly (or initial-import) outcome, between two ticks.
    pub fn on_nightly_outcome(&mut self, outcome: NightlyOutcome) {
        let summary = outcome.summary();
        match outcome {
            NightlyOutcome::Accepted {
                version,
                policy,
                evidence,
            } => {
                audit::candidate_accepted(&version, &evidence);
                self.install(version, policy, "nightly job");
            }
            NightlyOutcome::Rejected { version, reason } => {
                audit::candidate_rejected(&version, &reason)
            }
            NightlyOutcome::Failed(error) => audit::nightly_failed("-", &error.to_string()),
        }
        self.report.nightly.push(summary.clone());
        self.last_nightly = Some(summary);
        if let Some(date) = self.night_date.take() {
            self.write_day_report(date);
        }
    }

    /// The report of the day before the night that just ended (`state_dir/reports`), on a
    /// thread of its own at the training's lower priority: it reads the historian read-only
    /// and never holds the loop; then it gives the night's freed memory back
    /// ([`super::memory::release_free`]).
    fn write_day_report(&mut self, date: chrono::NaiveDate) {
        let state_dir = self.config.paths.state_dir.clone();
        let (setpoint_ph, tick_period_s, night_at_s) = (
            self.config.control.setpoint_ph,
            self.config.control.tick_period_s,
            self.config.nightly.night_at_s(),
        );
        let spawned = std::thread::Builder::new()
            .name("phagent-report".into())
            .spawn(move || {
                crate::training::lower_thread_priority();
                let out = state_dir.join(REPORTS_DIR);
                match crate::day_report::write_day_report(
                    &state_dir,
                    date,
                    setpoint_ph,
                    tick_period_s,
                    night_at_s,
                    &out,
                ) {
                    Ok(_) => audit::day_report_written(
                        &date.to_string(),
                        &out.join(format!("{date}.md")),
                    ),
                    Err(e) => audit::day_report_failed(&date.to_string(), &e.to_string()),
                }
                // The report is the night's last work: what its buffers, the gate's and the
                // export's took goes back to the system.
                super::memory::release_free();
            });
        match spawned {
            Ok(handle) => self.report_threads.push(handle),
            Err(e) => {
                audit::day_report_failed(&date.to_string(), &format!("thread not started: {e}"))
            }
        }
        self.report_threads.retain(|h| !h.is_finished());
    }

    /// SIGHUP: re-reads the config file; a bad one is refused and the running one stays.
    pub fn reload(&mut self) {
        let path = self.config.source.clone();
        match DaemonConfig::from_path(&path) {
            Err(e) => audit::config_rejected(&path, &e.to_string()),
            Ok(new) => {
                let restart = self.config.restart_needed_for(&new);
                if !restart.is_empty() {
                    audit::config_needs_restart(&restart.join(", "));
                }
                self.config.nightly = new.nightly;
                if new.control != self.config.control {
                    self.pending_control = Some(new.control);
                }
                audit::config_loaded(&path, true);
            }
        }
    }

    /// A reloaded control config takes effect at an inactive tick (no bump mid-transient).
    fn apply_pending_control(&mut self) {
        if self.last_active {
            return;
        }
        let Some(control) = self.pending_control.take() else {
            return;
        };
        let primary = if self.installed.is_some() && control.primary == Primary::Agent {
            Primary::Agent
        } else {
            Primary::Pi
        };
        match Controller::new(ControlConfig { primary, ..control }) {
            Ok(mut c) => {
                if primary == Primary::Agent {
                    c.set_policy(
                        self.installed
                            .as_ref()
                            .map(|(_, p)| p.clone() as Arc<dyn Policy>),
                    );
                }
                self.controller = c;
                self.config.control = control;
                audit::control_reconfigured();
            }
            Err(e) => audit::config_rejected(&self.config.source, &e.to_string()),
        }
    }

    /// Stops: kills a running job, records the final state, lets the PLC take over (no more
    /// heartbeats), flushes the recorder.
    pub async fn stop(mut self, reason: &str) -> RunReport {
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
        if let Some(task) = self.nightly_task.take() {
            task.abort();
            let _ = task.await;
        }
        let reports = std::mem::take(&mut self.report_threads);
        let _ = tokio::task::spawn_blocking(move || {
            for handle in reports {
                let _ = handle.join();
            }
        })
        .await;
        audit::stopping(
            reason,
            self.ticks,
            self.report.late_ticks,
            self.report.max_lateness_s,
            self.recorder.dropped,
            &self.report.latency,
        );
        let report = RunReport {
            ticks: self.ticks,
            dropped_records: self.recorder.dropped,
            ..self.report.clone()
        };
        let recorder = self.recorder;
        tokio::task::spawn_blocking(move || recorder.finish())
            .await
            .ok();
        if let Ok(mut status) = Status::read(&self.config.paths.state_dir) {
            status.stopped = true;
            status.updated = self.clock.now();
            let _ = status.write(&self.config.paths.state_dir);
        }
        report
    }
}

fn measured_ph(snapshot: &Snapshot, decision: &Decision) -> Option<f64> {
    let valid = decision.faults.iter().all(|f| f.channel != Channel::Ph);
    valid.then_some(snapshot.ph.value)
}

//! The loop's behaviours against a [`FakeField`] under paused tokio time: fallback, loss and
//! restoration of the connection, the PLC's hand-over, the nightly trigger, plant-clock jumps,
//! reload (SIGHUP) and shutdown. Virtual time: every duration asserted is exact, and a test
//! takes milliseconds whatever the periods.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use chrono::{DateTime, Utc};
use tokio::time::Instant;
use tracing_subscriber::layer::{Context, SubscriberExt};
use tracing_subscriber::Layer;

use super::control_loop::{Daemon, Inbox};
use super::status::Status;
use super::{audit, run_with_field, DaemonConfig, RunOptions, TickSummary, TokioClock};
use crate::control::{Sample, Snapshot};
use crate::field::{FakeField, FakeFieldHandle, FieldError, FieldReading};

/// One audit event: its name and its fields as text.
#[derive(Clone, Debug)]
struct Event {
    name: String,
    fields: BTreeMap<String, String>,
}

impl Event {
    fn field(&self, key: &str) -> &str {
        self.fields.get(key).map_or("", String::as_str)
    }
}

/// The audit events emitted on this thread (the loop, and the tasks of a current-thread
/// runtime).
#[derive(Clone, Default)]
struct AuditLog(Arc<Mutex<Vec<Event>>>);

struct Fields(BTreeMap<String, String>);

impl tracing::field::Visit for Fields {
    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        self.0.insert(field.name().to_owned(), value.to_owned());
    }
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        self.0.insert(field.name().to_owned(), format!("{value:?}"));
    }
}

impl<S: tracing::Subscriber> Layer<S> for AuditLog {
    fn on_event(&self, event: &tracing::Event<'_>, _: Context<'_, S>) {
        if event.metadata().target() != audit::TARGET {
            return;
        }
        let mut fields = Fields(BTreeMap::new());
        event.record(&mut fields);
        let name = fields.0.remove("event").unwrap_or_default();
        self.0.lock().unwrap().push(Event {
            name,
            fields: fields.0,
        });
    }
}

impl AuditLog {
    fn named(&self, name: &str) -> Vec<Event> {
        let events = self.0.lock().unwrap();
        events.iter().filter(|e| e.name == name).cloned().collect()
    }
}

/// The daemon's config in `dir` with the plant clock in UTC, `tables` added (e.g. `[nightly]`).
fn config_text(tables: &str) -> String {
    format!(
        "[paths]\nstate_dir = \"state\"\nlog_dir = \"log\"\n\
         [loop]\nclock = \"plant-tag\"\ntime_zone = \"utc\"\n{tables}\n{FIELD}\
         plc_local_control = \"ns=2;s=Raceway.PlcLocalControl\"\n",
        FIELD = super::config::tests::FIELD
    )
}

fn config(dir: &Path, tables: &str) -> DaemonConfig {
    let source = dir.join("phagent.toml");
    std::fs::write(&source, config_text(tables)).unwrap();
    DaemonConfig::from_path(&source).unwrap_or_else(|e| panic!("{e}"))
}

/// What the scripted plant shows; the test changes it between ticks.
#[derive(Clone, Copy, Debug)]
struct Plant {
    ph: f64,
    irradiance: f64,
    plc_local_control: bool,
    /// Added to the plant clock (a jump).
    clock_offset_s: i64,
}

const DAY: Plant = Plant {
    ph: 8.3,
    irradiance: 600.0,
    plc_local_control: false,
    clock_offset_s: 0,
};

/// A field whose plant clock starts at `start` and advances 10 s per read; the measured CO2
/// flow follows the last setpoint written, as a mass-flow controller with a 0.5 L/min cut-off.
fn fake_field(start: DateTime<Utc>, plant: Arc<Mutex<Plant>>) -> (FakeField, FakeFieldHandle) {
    FakeField::new(move |tick| {
        let p = *plant.lock().unwrap();
        let t = start + chrono::Duration::seconds(tick.reads as i64 * 10 + p.clock_offset_s);
        let setpoint = tick
            .last_write
            .as_ref()
            .map_or(0.0, |w| w.co2_setpoint_l_min);
        let flow = if setpoint < 0.5 { 0.0 } else { setpoint };
        FieldReading {
            snapshot: Snapshot {
                ph: Sample::good(p.ph, t),
                irradiance_w_m2: Sample::good(p.irradiance, t),
                culture_temperature_c: Sample::good(25.0, t),
                dissolved_oxygen_percent: Sample::good(150.0, t),
                air_flow_l_min: Sample::good(300.0, t),
                dilution_flow_l_min: Sample::good(0.0, t),
                co2_flow_l_min: Sample::good(flow, t),
            },
            plant_time: Some(t),
            plc_local_control: Some(p.plc_local_control),
        }
    })
}

fn utc(text: &str) -> DateTime<Utc> {
    DateTime::parse_from_rfc3339(text)
        .unwrap()
        .with_timezone(&Utc)
}

/// The loop's state machine driven tick by tick, with virtual time advancing one period per
/// tick.
struct Rig {
    daemon: Option<Daemon<FakeField>>,
    inbox: Inbox,
    field: FakeFieldHandle,
    plant: Arc<Mutex<Plant>>,
    audit: AuditLog,
    dir: tempfile::TempDir,
    period: Duration,
    _guard: tracing::subscriber::DefaultGuard,
}

impl Rig {
    fn new(tables: &str, start: &str) -> Rig {
        let audit = AuditLog::default();
        let guard =
            tracing::subscriber::set_default(tracing_subscriber::registry().with(audit.clone()));
        let dir = tempfile::tempdir().unwrap();
        let config = config(dir.path(), tables);
        std::fs::create_dir_all(&config.paths.state_dir).unwrap();
        let plant = Arc::new(Mutex::new(DAY));
        let (field, handle) = fake_field(utc(start), plant.clone());
        let options = RunOptions {
            clock: Arc::new(TokioClock::starting_at(utc(start))),
            ..RunOptions::default()
        };
        let period = Duration::from_secs_f64(config.wall_period_s());
        let (daemon, inbox) = Daemon::start(config, field, &options).unwrap();
        Rig {
            daemon: Some(daemon),
            inbox,
            field: handle,
            plant,
            audit,
            dir,
            period,
            _guard: guard,
        }
    }

    fn daemon(&mut self) -> &mut Daemon<FakeField> {
        self.daemon.as_mut().expect("running")
    }

    fn set(&self, change: impl FnOnce(&mut Plant)) {
        change(&mut self.plant.lock().unwrap());
    }

    async fn ticks(&mut self, n: u64) {
        let period = self.period;
        for _ in 0..n {
            self.daemon().tick(period, Instant::now()).await;
            tokio::time::advance(period).await;
        }
    }

    /// The nightly job's outcome. Its export runs on the recorder's thread, which paused time
    /// does not wait for (a tokio timeout would fire at once): polled, within 30 s of real time.
    async fn nightly_outcome(&mut self) -> super::nightly::NightlyOutcome {
        let real = std::time::Instant::now();
        loop {
            match self.inbox.nightly.try_recv() {
                Ok(outcome) => return outcome,
                Err(tokio::sync::mpsc::error::TryRecvError::Empty) => {
                    assert!(
                        real.elapsed() < Duration::from_secs(30),
                        "no nightly outcome"
                    );
                    std::thread::sleep(Duration::from_millis(1));
                    tokio::task::yield_now().await;
                }
                Err(e) => panic!("nightly channel: {e}"),
            }
        }
    }

    fn writes(&self) -> usize {
        self.field.writes().len()
    }
}

#[tokio::test(start_paused = true)]
async fn a_bad_ph_is_a_fallback_with_its_reason_and_a_good_one_ends_it() {
    let mut rig = Rig::new("", "2025-06-21T10:00:00Z");
    rig.ticks(6).await;
    assert_eq!(rig.audit.named("first_good_read").len(), 1);
    rig.set(|p| p.ph = f64::NAN);
    rig.ticks(3).await;
    rig.set(|p| p.ph = 8.3);
    rig.ticks(3).await;
    let changes = rig.audit.named("mode_changed");
    let into: Vec<_> = changes
        .iter()
        .filter(|e| e.field("to") == "fallback")
        .collect();
    assert_eq!(into.len(), 1, "{changes:?}");
    assert!(into[0].field("reason").contains("ph"), "{:?}", into[0]);
    assert_eq!(into[0].field("plant_time"), "2025-06-21T10:01:00Z");
    let out: Vec<_> = changes
        .iter()
        .filter(|e| e.field("from") == "fallback")
        .collect();
    assert_eq!(out.len(), 1, "{changes:?}");
    assert_eq!(out[0].field("plant_time"), "2025-06-21T10:01:30Z");
    // The daemon held the valve throughout: a write every tick.
    assert_eq!(rig.writes(), 12);
    let status = Status::read(&rig.dir.path().join("state"));
    // The recorder writes the status on its own thread: it may lag a tick, never more.
    if let Ok(status) = status {
        assert!(status
            .last_fallback_reason
            .is_some_and(|r| r.contains("ph")));
    }
}

#[tokio::test(start_paused = true)]
async fn a_lost_connection_stops_the_heartbeat_and_its_restoration_counts_the_outage() {
    let mut rig = Rig::new("", "2025-06-21T10:00:00Z");
    rig.ticks(3).await;
    rig.field.fail_reads(Some(FieldError::Connect {
        endpoint: "opc.tcp://plant:4840/".into(),
        message: "connection refused".into(),
    }));
    rig.ticks(30).await;
    // Blind: nothing written, so the PLC's watchdog hands the valve to its local PI.
    assert_eq!(rig.writes(), 3);
    rig.field.fail_reads(None);
    rig.ticks(2).await;
    assert_eq!(rig.writes(), 5);
    let lost = rig.audit.named("connection_lost");
    assert_eq!(lost.len(), 1);
    assert!(lost[0].field("error").contains("connection refused"));
    let restored = rig.audit.named("connection_restored");
    assert_eq!(restored.len(), 1);
    assert_eq!(restored[0].field("failed_ticks"), "30");
    // 30 periods of 10 s of virtual time, exactly.
    assert_eq!(restored[0].field("outage_s"), "300.0");
    // The heartbeat goes on from where it stopped: the PLC sees it change again.
    let beats: Vec<u64> = rig
        .field
        .writes()
        .iter()
        .map(|(c, _)| c.heartbeat)
        .collect();
    assert_eq!(beats, vec![1, 2, 3, 4, 5]);
}

#[tokio::test(start_paused = true)]
async fn a_read_that_hangs_delays_the_tick_but_not_the_next_one() {
    let mut rig = Rig::new("", "2025-06-21T10:00:00Z");
    rig.ticks(2).await;
    rig.field.delay_reads(Duration::from_secs(25));
    let period = rig.period;
    let scheduled = Instant::now();
    rig.daemon().tick(period, scheduled).await;
    assert_eq!(scheduled.elapsed(), Duration::from_secs(25));
    rig.field.delay_reads(Duration::ZERO);
    rig.daemon().tick(period, scheduled + 2 * period).await;
    let report = rig.daemon.take().unwrap().stop("test").await;
    assert_eq!(report.ticks, 4);
    assert_eq!(report.late_ticks, 0);
    assert!((report.max_lateness_s - 5.0).abs() < 1e-9, "{report:?}");
    assert_eq!(report.latency.work.summary().max_s, Some(25.0));
}

#[tokio::test(start_paused = true)]
async fn the_plcs_local_control_for_three_ticks_raises_plc_in_control_and_its_end_clears_it() {
    let mut rig = Rig::new("", "2025-06-21T10:00:00Z");
    rig.ticks(3).await;
    rig.set(|p| p.plc_local_control = true);
    rig.ticks(2).await;
    assert!(rig.audit.named("plc_in_control").is_empty());
    rig.ticks(3).await;
    let raised = rig.audit.named("plc_in_control");
    assert_eq!(raised.len(), 1);
    assert_eq!(raised[0].field("since"), "2025-06-21T10:00:30Z");
    rig.set(|p| p.plc_local_control = false);
    rig.ticks(2).await;
    let cleared = rig.audit.named("plc_in_control_cleared");
    assert_eq!(cleared.len(), 1);
    assert_eq!(cleared[0].field("since"), "2025-06-21T10:00:30Z");
    // The SCADA's fallback tag said so while it lasted.
    let told = rig.field.writes().iter().any(|(c, _)| {
        c.status
            .as_ref()
            .is_some_and(|s| s.last_fallback_reason.starts_with("plc_in_control"))
    });
    assert!(told);
}

#[tokio::test(start_paused = true)]
async fn refused_writes_are_one_event_per_burst_and_hand_the_valve_to_the_plc() {
    let mut rig = Rig::new("", "2025-06-21T10:00:00Z");
    rig.ticks(2).await;
    rig.field.fail_writes(Some(FieldError::WriteRefused {
        tag: "co2_setpoint_l_min",
        node_id: "ns=2;s=Raceway.CO2Setpoint_L_min".into(),
        status: "BadUserAccessDenied".into(),
    }));
    rig.ticks(5).await;
    rig.field.fail_writes(None);
    rig.ticks(2).await;
    assert_eq!(rig.audit.named("write_failed").len(), 1);
    let restored = rig.audit.named("write_restored");
    assert_eq!(restored.len(), 1);
    assert_eq!(restored[0].field("failed_writes"), "5");
    let raised = rig.audit.named("plc_in_control");
    assert_eq!(raised.len(), 1);
    assert!(raised[0].field("cause").contains("refused"), "{raised:?}");
    assert_eq!(rig.audit.named("plc_in_control_cleared").len(), 1);
}

const NIGHTLY: &str = "[nightly]\nenabled = true\ntrain_when_no_policy = false\n";

#[tokio::test(start_paused = true)]
async fn the_nightly_job_starts_once_at_the_first_tick_at_or_after_its_time() {
    let mut rig = Rig::new(NIGHTLY, "2025-06-21T23:50:00Z");
    // 23:50 → 00:10 of the next day.
    rig.ticks(120).await;
    let outcome = rig.nightly_outcome().await;
    rig.daemon().on_nightly_outcome(outcome);
    let started = rig.audit.named("nightly_started");
    assert_eq!(started.len(), 1, "{started:?}");
    assert_eq!(started[0].field("plant_time"), "2025-06-21T23:59:00+00:00");
    let failed = rig.audit.named("nightly_failed");
    assert_eq!(failed.len(), 1);
    assert!(failed[0].field("reason").contains("train_when_no_policy"));
    // The loop ticked on while the job ran: no tick waited for it.
    assert_eq!(rig.writes(), 120);
}

#[tokio::test(start_paused = true)]
async fn a_plant_clock_jump_over_the_nightly_time_is_audited_and_starts_no_job() {
    let mut rig = Rig::new(NIGHTLY, "2025-06-21T23:00:00Z");
    rig.ticks(10).await;
    rig.set(|p| p.clock_offset_s = 2 * 3600);
    rig.ticks(10).await;
    let jumps = rig.audit.named("plant_clock_jumped");
    assert_eq!(jumps.len(), 1, "{jumps:?}");
    assert_eq!(jumps[0].field("from"), "2025-06-21T23:01:30Z");
    assert_eq!(jumps[0].field("to"), "2025-06-22T01:01:40Z");
    assert_eq!(jumps[0].field("jump_s"), "7200.0");
    assert!(rig.audit.named("nightly_started").is_empty());
    assert!(rig.audit.named("nightly_failed").is_empty());
    // Back across the job's time: neither a job nor an alarm.
    rig.set(|p| p.clock_offset_s = 0);
    rig.ticks(3).await;
    assert_eq!(rig.audit.named("plant_clock_jumped").len(), 2);
    assert!(rig.audit.named("nightly_started").is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_reload_applies_new_control_settings_at_an_idle_tick_and_refuses_a_bad_file() {
    let mut rig = Rig::new("", "2025-06-21T10:00:00Z");
    // Active past the activation rule's minimum on time (600 s).
    rig.ticks(70).await;
    let source = rig.dir.path().join("phagent.toml");
    std::fs::write(&source, config_text("[control]\nsetpoint_ph = 8.2\n")).unwrap();
    rig.daemon().reload();
    assert_eq!(rig.audit.named("config_loaded").len(), 2);
    // Active: the change waits for an idle tick (no bump mid-transient).
    rig.ticks(2).await;
    assert!(rig.audit.named("control_reconfigured").is_empty());
    // Dark: the activation rule's off delay (300 s) passes before the controller is idle.
    rig.set(|p| p.irradiance = 0.0);
    rig.ticks(25).await;
    assert!(rig.audit.named("control_reconfigured").is_empty());
    rig.ticks(10).await;
    assert_eq!(rig.audit.named("control_reconfigured").len(), 1);
    std::fs::write(&source, config_text("[control]\nsetpoint_ph = 80.0\n")).unwrap();
    rig.daemon().reload();
    let rejected = rig.audit.named("config_rejected");
    assert_eq!(rejected.len(), 1);
    assert!(
        rejected[0].field("error").contains("setpoint_ph"),
        "{rejected:?}"
    );
    // The running settings stay.
    rig.ticks(2).await;
    assert_eq!(rig.audit.named("control_reconfigured").len(), 1);
}

#[tokio::test(start_paused = true)]
async fn shutdown_stops_the_loop_marks_the_status_stopped_and_writes_nothing_after() {
    let audit = AuditLog::default();
    let _guard =
        tracing::subscriber::set_default(tracing_subscriber::registry().with(audit.clone()));
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), "");
    let state = config.paths.state_dir.clone();
    let start = utc("2025-06-21T10:00:00Z");
    let (field, handle) = fake_field(start, Arc::new(Mutex::new(DAY)));
    let (progress, mut watch) = tokio::sync::watch::channel(TickSummary::default());
    let shutdown = tokio_util::sync::CancellationToken::new();
    let options = RunOptions {
        clock: Arc::new(TokioClock::starting_at(start)),
        shutdown: shutdown.clone(),
        progress: Some(progress),
        ..RunOptions::default()
    };
    let run = tokio::spawn(run_with_field(config, field, options));
    while watch.borrow().ticks < 50 {
        watch.changed().await.unwrap();
    }
    shutdown.cancel();
    let report = run.await.unwrap().unwrap();
    let written = handle.writes().len();
    assert!(report.ticks >= 50, "{report:?}");
    assert_eq!(written as u64, report.ticks);
    tokio::time::sleep(Duration::from_secs(600)).await;
    assert_eq!(handle.writes().len(), written, "a write after the stop");
    let stopping = audit.named("stopping");
    assert_eq!(stopping.len(), 1);
    assert_eq!(stopping[0].field("reason"), "shutdown requested");
    let status = Status::read(&state).unwrap();
    assert!(status.stopped);
    assert_eq!(status.ticks, report.ticks);
}

#[tokio::test(start_paused = true)]
async fn a_refused_status_tag_is_one_event_and_its_return_another_and_control_goes_on() {
    let mut rig = Rig::new("", "2025-06-21T10:00:00Z");
    rig.ticks(2).await;
    rig.field
        .refuse_status(Some(crate::field::StatusWriteRefusal {
            key: "fallback_reason",
            value: String::new(),
            status: "BadTypeMismatch".into(),
        }));
    rig.ticks(5).await;
    rig.field.refuse_status(None);
    rig.ticks(2).await;
    let refused = rig.audit.named("status_tag_refused");
    assert_eq!(refused.len(), 1, "{refused:?}");
    assert_eq!(refused[0].field("key"), "fallback_reason");
    assert_eq!(refused[0].field("status"), "BadTypeMismatch");
    let back = rig.audit.named("status_tag_written");
    assert_eq!(back.len(), 1);
    assert_eq!(back[0].field("key"), "fallback_reason");
    assert!(rig.field.writes().iter().all(|(_, accepted)| *accepted));
    assert!(rig.audit.named("write_failed").is_empty());
}

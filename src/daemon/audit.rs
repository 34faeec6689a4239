//! The audit log: every event an auditor or operator needs, as typed `tracing` events with a
//! stable schema (target `phagent::audit`, field `event` names the kind), written as JSON lines
//! into a daily-rolled file in the log directory and as readable lines on stderr (journald).
//!
//! The loop, the recorder and the nightly job call these functions only; nothing else emits an
//! event with the audit target, so the schema lives here. Per-tick detail is at DEBUG under the daemon's own target.

use std::path::Path;

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

use crate::control::Mode;

/// Target of every audit event.
pub const TARGET: &str = "phagent::audit";

/// Prefix of the daily files (`audit.jsonl.YYYY-MM-DD`).
pub const FILE_PREFIX: &str = "audit.jsonl";

/// Errors setting the logs up.
#[derive(Debug, thiserror::Error)]
pub enum AuditError {
    /// The log directory cannot be created or written.
    #[error("log directory {path}: {error}")]
    Directory {
        /// The directory.
        path: String,
        /// Why.
        error: String,
    },
    /// The filter does not parse.
    #[error("log filter {filter:?}: {error}")]
    Filter {
        /// The filter.
        filter: String,
        /// Why.
        error: String,
    },
}

/// The OPC UA library's own targets. Their lines (a note at every start, an error per
/// reconnection attempt, the first contact with a certificate) are nothing an operator can act
/// on: phagent's own events say what happened to the connection (`connection_lost` once per
/// outage, `connection_restored` with the failed ticks, `write_failed`).
const LIBRARY_TARGETS: [&str; 6] = [
    "opcua_client",
    "opcua_core",
    "opcua_crypto",
    "opcua_types",
    "opcua_nodes",
    "opcua_server",
];

/// `filter` with the OPC UA library's targets off, unless it names them itself (an engineer
/// debugging the connection: `log.level = "info,opcua_client=debug"`).
fn with_library_quiet(filter: &str) -> String {
    if filter.contains("opcua") {
        return filter.to_owned();
    }
    let mut out = filter.to_owned();
    for target in LIBRARY_TARGETS {
        out.push_str(&format!(",{target}=off"));
    }
    out
}

/// Keeps the file writer flushing; drop it last.
pub struct LogGuard {
    _file: Option<tracing_appender::non_blocking::WorkerGuard>,
}

/// Installs the global subscriber: `filter` for stderr; the JSON file (when `log_dir` is given)
/// gets every audit event and every warning or error. Fails if a subscriber is installed
/// already only in the sense that the second call is a no-op (tests and the demo call it again).
pub fn init(filter: &str, log_dir: Option<&Path>, stderr: bool) -> Result<LogGuard, AuditError> {
    let stderr_filter =
        EnvFilter::try_new(with_library_quiet(filter)).map_err(|e| AuditError::Filter {
            filter: filter.to_owned(),
            error: e.to_string(),
        })?;
    let stderr_layer = stderr.then(|| {
        tracing_subscriber::fmt::layer()
            .with_writer(std::io::stderr)
            .with_ansi(false)
            .with_target(false)
            .with_filter(stderr_filter)
    });
    let (file_layer, guard) = match log_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir).map_err(|e| AuditError::Directory {
                path: dir.display().to_string(),
                error: e.to_string(),
            })?;
            let appender = tracing_appender::rolling::Builder::new()
                .rotation(tracing_appender::rolling::Rotation::DAILY)
                .filename_prefix(FILE_PREFIX)
                .build(dir)
                .map_err(|e| AuditError::Directory {
                    path: dir.display().to_string(),
                    error: e.to_string(),
                })?;
            let (writer, guard) = tracing_appender::non_blocking::NonBlockingBuilder::default()
                .lossy(false)
                .finish(AccountedFile::new(appender));
            let file_filter = EnvFilter::new(with_library_quiet(&format!("warn,{TARGET}=info")));
            let layer = tracing_subscriber::fmt::layer()
                .json()
                .flatten_event(true)
                .with_current_span(false)
                .with_writer(writer)
                .with_filter(file_filter);
            (Some(layer), Some(guard))
        }
        None => (None, None),
    };
    // A second installation (tests, the demo after a run) keeps the first subscriber.
    let _ = tracing_subscriber::registry()
        .with(stderr_layer)
        .with(file_layer)
        .try_init();
    Ok(LogGuard { _file: guard })
}

/// The audit file's writer, accounting for what it could not write (a full disk): the first
/// failure of a burst is said once on stderr (journald), the lines lost are counted, and when a
/// line goes through again an `audit_write_recovered` line with the count precedes it in the
/// file (starting a new line if the failure left a torn one).
struct AccountedFile<W> {
    inner: W,
    lost_lines: u64,
    torn: bool,
}

impl<W: std::io::Write> AccountedFile<W> {
    fn new(inner: W) -> Self {
        AccountedFile {
            inner,
            lost_lines: 0,
            torn: false,
        }
    }

    /// Writes `buf` whole, or says how much of it went out before the error.
    fn write_counted(&mut self, buf: &[u8]) -> (usize, std::io::Result<()>) {
        let mut written = 0;
        while written < buf.len() {
            match self.inner.write(&buf[written..]) {
                Ok(0) => return (written, Err(std::io::ErrorKind::WriteZero.into())),
                Ok(n) => written += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return (written, Err(e)),
            }
        }
        (written, Ok(()))
    }
}

impl<W: std::io::Write> std::io::Write for AccountedFile<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.lost_lines > 0 {
            let note = format!(
                "{}{{\"timestamp\":\"{}\",\"level\":\"WARN\",\"event\":\"audit_write_recovered\",\"lost_lines\":{},\"message\":\"audit lines written again\",\"target\":\"{TARGET}\"}}\n",
                if self.torn { "\n" } else { "" },
                chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Micros, true),
                self.lost_lines
            );
            let (written, result) = self.write_counted(note.as_bytes());
            if result.is_err() {
                self.torn |= written > 0;
                self.lost_lines += 1;
                return Ok(buf.len());
            }
            self.lost_lines = 0;
            self.torn = false;
        }
        let (written, result) = self.write_counted(buf);
        if let Err(e) = result {
            if self.lost_lines == 0 {
                eprintln!(
                    "phagent: audit file not written ({e}): lines are lost and counted until it is"
                );
            }
            self.torn |= written > 0;
            self.lost_lines += 1;
        }
        // The line is accounted for either way: the non-blocking worker would drop it silently.
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// The configuration was loaded (at start or on SIGHUP).
pub fn config_loaded(path: &Path, reload: bool) {
    tracing::info!(target: TARGET, event = "config_loaded", path = %path.display(), reload, "config loaded");
}

/// A reloaded configuration was refused; the running one stays.
pub fn config_rejected(path: &Path, error: &str) {
    tracing::error!(target: TARGET, event = "config_rejected", path = %path.display(), error, "new config refused, the running one stays");
}

/// A reload changed keys that need a restart; they are ignored until then.
pub fn config_needs_restart(keys: &str) {
    tracing::warn!(target: TARGET, event = "config_needs_restart", keys, "changed keys take effect after a restart");
}

/// The daemon started.
pub fn started(version: &str, instance: &Path) {
    tracing::info!(target: TARGET, event = "started", version, state_dir = %instance.display(), "daemon started");
}

/// The historian was opened (with what happened to the file).
pub fn historian_opened(path: &Path, rows: u64, note: &str) {
    tracing::info!(target: TARGET, event = "historian_opened", path = %path.display(), rows, note, "historian opened");
}

/// The historian was found corrupt and a new one started beside it.
pub fn historian_quarantined(path: &Path, kept_as: &Path, reason: &str) {
    tracing::error!(target: TARGET, event = "historian_quarantined", path = %path.display(), kept_as = %kept_as.display(), reason, "historian corrupt: a new one was started, the old file is kept for recovery");
}

/// A tick could not be recorded.
pub fn historian_write_failed(plant_time: &str, error: &str) {
    tracing::error!(target: TARGET, event = "historian_write_failed", plant_time, error, "tick not recorded");
}

/// The historian records again after failures; `lost_rows` tick rows were not recorded.
pub fn historian_write_recovered(plant_time: &str, lost_rows: u64) {
    tracing::warn!(target: TARGET, event = "historian_write_recovered", plant_time, lost_rows, "ticks recorded again");
}

/// `status.json` could not be written (once per burst of failures).
pub fn status_write_failed(error: &str) {
    tracing::warn!(target: TARGET, event = "status_write_failed", error, "status file not written");
}

/// `status.json` is written again after `failed_writes` failures.
pub fn status_write_recovered(failed_writes: u64) {
    tracing::info!(target: TARGET, event = "status_write_recovered", failed_writes, "status file written again");
}

/// The control settings of a reloaded config took effect (at an inactive tick).
pub fn control_reconfigured() {
    tracing::info!(target: TARGET, event = "control_reconfigured", "control settings of the reloaded config applied");
}

/// The mode changed (`from` is absent at the first tick).
pub fn mode_changed(plant_time: &str, from: Option<Mode>, to: Mode, reason: Option<&str>) {
    let from = from.map_or("start", Mode::name);
    let reason = reason.unwrap_or("");
    match to {
        Mode::Fallback => {
            tracing::warn!(target: TARGET, event = "mode_changed", plant_time, from, to = %to, reason, "mode changed")
        }
        _ => {
            tracing::info!(target: TARGET, event = "mode_changed", plant_time, from, to = %to, reason, "mode changed")
        }
    }
}

/// The fallback reason changed while in fallback.
pub fn fallback_reason(plant_time: &str, reason: &str) {
    tracing::warn!(target: TARGET, event = "fallback_reason", plant_time, reason, "fallback cause changed");
}

/// The first good read after the start (systemd READY).
pub fn first_good_read(plant_time: &str) {
    tracing::info!(target: TARGET, event = "first_good_read", plant_time, "first good read: ready");
}

/// The field connection was lost (reads fail).
pub fn connection_lost(plant_time: &str, error: &str) {
    tracing::warn!(target: TARGET, event = "connection_lost", plant_time, error, "field read failed: the PLC's local PI takes over after its heartbeat timeout");
}

/// The field answers again.
pub fn connection_restored(plant_time: &str, outage_s: f64, failed_ticks: u64, plc_local: bool) {
    tracing::info!(target: TARGET, event = "connection_restored", plant_time, outage_s, failed_ticks, plc_local, "field read succeeded again");
}

/// A write failed (the setpoint may not have reached the plant).
pub fn write_failed(plant_time: &str, error: &str) {
    tracing::warn!(target: TARGET, event = "write_failed", plant_time, error, "field write failed");
}

/// Writes go through again after `failed_writes` in a row failed.
pub fn write_restored(plant_time: &str, failed_writes: u64) {
    tracing::info!(target: TARGET, event = "write_restored", plant_time, failed_writes, "field writes go through again");
}

/// The server refused a status string (`controller_mode`, `policy_version`,
/// `fallback_reason`): the plant's SCADA does not show it; control goes on.
pub fn status_tag_refused(key: &str, value: &str, status: &str) {
    tracing::warn!(target: TARGET, event = "status_tag_refused", key, value, status, "status tag not written: the SCADA does not show it");
}

/// Every status string is written again.
pub fn status_tag_written(key: &str) {
    tracing::info!(target: TARGET, event = "status_tag_written", key, "status tags written again");
}

/// The PLC has held the CO2 valve while the daemon meant to control (its local-control flag,
/// or every Write refused), since `since`.
pub fn plc_in_control(plant_time: &str, since: &str, cause: &str) {
    tracing::error!(target: TARGET, event = "plc_in_control", plant_time, since, cause, "the PLC, not the daemon, has the CO2 valve");
}

/// The daemon has the valve again after `ticks` ticks of the PLC's, with `refused_writes`.
pub fn plc_in_control_cleared(plant_time: &str, since: &str, ticks: u32, refused_writes: u64) {
    tracing::info!(target: TARGET, event = "plc_in_control_cleared", plant_time, since, ticks, refused_writes, "the daemon has the CO2 valve again");
}

/// The policy that acts changed (start, swap, rollback).
pub fn policy_installed(from: Option<&str>, to: Option<&str>, cause: &str) {
    tracing::info!(target: TARGET, event = "policy_installed", from = from.unwrap_or("pi"), to = to.unwrap_or("pi"), cause, "policy installed");
}

/// A stored policy did not load.
pub fn policy_load_failed(version: &str, error: &str) {
    tracing::error!(target: TARGET, event = "policy_load_failed", version, error, "policy did not load");
}

/// The nightly job started.
pub fn nightly_started(plant_time: &str, kind: &str, parent: Option<&str>, recent_rows: usize) {
    tracing::info!(target: TARGET, event = "nightly_started", plant_time, kind, parent = parent.unwrap_or(""), recent_rows, "nightly job started");
}

/// The training child finished and wrote a candidate.
pub fn nightly_trained(version: &str, wall_s: f64, metrics: &str) {
    tracing::info!(target: TARGET, event = "nightly_trained", version, wall_s, metrics, "candidate trained");
}

/// What the night's candidate was trained on: the buffer's days (one line and as JSON), the
/// night's seed and its gradient steps.
pub fn nightly_buffer(
    version: &str,
    seed: u64,
    gradient_steps: usize,
    buffer: &str,
    days_json: &str,
) {
    tracing::info!(target: TARGET, event = "nightly_buffer", version, seed, gradient_steps, buffer, days = days_json, "nightly replay buffer");
}

/// The twin the night's check day starts from: its estimate of the culture and what it rests on.
pub fn nightly_twin(day: &sim_plant::twin_day::TwinDay, ticks: usize) {
    let e = &day.estimate;
    tracing::info!(
        target: TARGET,
        event = "nightly_twin",
        ticks,
        updates = day.updates,
        weather_samples = day.weather_samples,
        alkalinity_eq_m3 = e.alkalinity_eq_m3,
        alkalinity_sd_eq_m3 = e.alkalinity_sd_eq_m3,
        dic_mol_m3 = e.dic_mol_m3,
        activity = e.activity,
        ph = e.ph,
        do_percent = e.do_percent,
        check_date = %day.config.scenario.start_date,
        "nightly check day on the plant's twin"
    );
}

/// The report of a plant day was written after its night.
pub fn day_report_written(date: &str, path: &Path) {
    tracing::info!(target: TARGET, event = "day_report_written", date, path = %path.display(), "day report written");
}

/// The report of a plant day could not be written (control is not affected).
pub fn day_report_failed(date: &str, reason: &str) {
    tracing::warn!(target: TARGET, event = "day_report_failed", date, reason, "day report not written");
}

/// The nightly job failed before a candidate existed (the child crashed, hung, ran out of
/// memory, or the data were missing).
pub fn nightly_failed(plant_time: &str, reason: &str) {
    tracing::error!(target: TARGET, event = "nightly_failed", plant_time, reason, "nightly job failed; the current policy stays");
}

/// A directory a killed process left in the policy store (a half-written candidate or copy)
/// was removed at start.
pub fn abandoned_removed(path: &Path) {
    tracing::warn!(target: TARGET, event = "abandoned_removed", path = %path.display(), "removed what a killed process left in the policy store");
}

/// The night's job was not started (it already ran for this local date: the plant clock went
/// back over the job's time).
pub fn nightly_skipped(plant_time: &str, reason: &str) {
    tracing::warn!(target: TARGET, event = "nightly_skipped", plant_time, reason, "nightly job not started");
}

/// The plant clock stepped by more than the ticks (or the wall time) since the last plant time
/// explain; `jump_s` is the step less one tick period per tick.
pub fn plant_clock_jumped(from: &str, to: &str, jump_s: f64) {
    tracing::warn!(target: TARGET, event = "plant_clock_jumped", from, to, jump_s, "plant clock jumped; the nightly trigger restarts from the new time");
}

/// The measured CO2 flow has not followed the setpoint for a while (a stuck or failed
/// mass-flow controller, an empty CO2 supply).
pub fn actuator_mismatch(plant_time: &str, setpoint_l_min: f64, measured_l_min: f64, ticks: u32) {
    tracing::error!(target: TARGET, event = "actuator_mismatch", plant_time, setpoint_l_min, measured_l_min, ticks, "the CO2 flow does not follow the setpoint");
}

/// The measured CO2 flow follows the setpoint again.
pub fn actuator_recovered(plant_time: &str, after_ticks: u32) {
    tracing::info!(target: TARGET, event = "actuator_recovered", plant_time, after_ticks, "the CO2 flow follows the setpoint again");
}

/// A candidate passed the gate.
pub fn candidate_accepted(version: &str, evidence: &str) {
    tracing::info!(target: TARGET, event = "candidate_accepted", version, evidence, "candidate accepted");
}

/// A candidate was rejected by the gate.
pub fn candidate_rejected(version: &str, reason: &str) {
    // The gate doing its work: nothing for an operator to act on.
    tracing::info!(target: TARGET, event = "candidate_rejected", version, reason, "candidate rejected; the current policy stays");
}

/// The daemon stops, with what the loop measured of itself: tick work time (read → decide →
/// write) and tick start lateness, p50 / p99 in s (a figure is absent when no tick counted).
pub fn stopping(
    reason: &str,
    ticks: u64,
    late_ticks: u64,
    max_lateness_s: f64,
    dropped_records: u64,
    latency: &super::latency::TickLatencies,
) {
    let work = latency.work.summary();
    let lateness = latency.lateness().summary();
    let nightly = latency.lateness_nightly.summary();
    tracing::info!(
        target: TARGET,
        event = "stopping",
        reason,
        ticks,
        late_ticks,
        max_lateness_s,
        dropped_records,
        tick_work_p50_s = work.p50_s,
        tick_work_p99_s = work.p99_s,
        tick_work_max_s = work.max_s,
        lateness_p50_s = lateness.p50_s,
        lateness_p99_s = lateness.p99_s,
        nightly_ticks = nightly.count,
        lateness_nightly_p50_s = nightly.p50_s,
        lateness_nightly_p99_s = nightly.p99_s,
        "daemon stopping: the PLC takes control back"
    );
}

#[cfg(test)]
mod tests {
    use std::io::Write;

    use super::*;

    /// A file that takes `room` more bytes, then fails as a full disk does.
    struct SmallDisk {
        bytes: Vec<u8>,
        room: usize,
    }

    impl Write for SmallDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.room == 0 {
                return Err(std::io::Error::other("no space left on device"));
            }
            let n = buf.len().min(self.room);
            self.room -= n;
            self.bytes.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn lines_lost_to_a_full_disk_are_counted_in_the_file_when_it_has_room_again() {
        let mut file = AccountedFile::new(SmallDisk {
            bytes: Vec::new(),
            room: 30,
        });
        file.write_all(b"{\"event\":\"first\"}\n").unwrap();
        // The second line is torn at byte 30, the next two are lost whole.
        for _ in 0..3 {
            file.write_all(b"{\"event\":\"lost\"}\n").unwrap();
        }
        file.inner.room = 10_000;
        file.write_all(b"{\"event\":\"after\"}\n").unwrap();
        let text = String::from_utf8(file.inner.bytes.clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "{\"event\":\"first\"}");
        assert_eq!(lines[1], "{\"event\":\"lo", "the torn line is ended");
        let note: serde_json::Value = serde_json::from_str(lines[2]).unwrap();
        assert_eq!(note["event"], "audit_write_recovered");
        assert_eq!(note["lost_lines"], 3);
        assert_eq!(lines[3], "{\"event\":\"after\"}");
        assert_eq!(lines.len(), 4);
    }
}

//! `status.json` in the state directory: what `phagent status` shows an operator at the plant
//! PC. Written by the recorder thread after each tick (write to a temporary file, then rename,
//! so a reader never sees half a file); read by `phagent status`.

use std::path::{Path, PathBuf};

use chrono::{DateTime, Utc};
use serde::{Deserialize, Serialize};

/// File name in the state directory.
pub const FILE: &str = "status.json";

/// Errors reading or writing the status file.
#[derive(Debug, thiserror::Error)]
pub enum StatusError {
    /// I/O on the file.
    #[error("status file {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The content does not parse.
    #[error("status file {path}: {error}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Why.
        error: serde_json::Error,
    },
}

/// The daemon's state as of its last tick.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Process id of the daemon.
    pub pid: u32,
    /// phagent version.
    pub version: String,
    /// When the daemon started (system clock).
    pub started: DateTime<Utc>,
    /// When this file was written (system clock).
    pub updated: DateTime<Utc>,
    /// Ticks since the start.
    pub ticks: u64,
    /// Time of the last tick (plant clock when configured).
    pub last_tick: Option<DateTime<Utc>>,
    /// Mode of the last tick.
    pub mode: String,
    /// Whether the controller is active.
    pub active: bool,
    /// Measured pH of the last tick (absent when invalid).
    pub ph: Option<f64>,
    /// CO2 setpoint written at the last tick, L/min.
    pub co2_setpoint_l_min: f64,
    /// The policy installed (absent: the PI).
    pub policy_version: Option<String>,
    /// The last fallback reason and when it happened.
    pub last_fallback_reason: Option<String>,
    /// Time of the last fallback tick.
    pub last_fallback_time: Option<DateTime<Utc>>,
    /// Whether the last read succeeded.
    pub field_connected: bool,
    /// Whether the PLC reported its local PI in control at the last good read.
    pub plc_local_control: Option<bool>,
    /// While the PLC, not the daemon, holds the valve (`plc_in_control`): since when and why.
    #[serde(default)]
    pub plc_in_control: Option<String>,
    /// Outcome of the last nightly job.
    pub last_nightly: Option<String>,
    /// Whether the daemon has stopped (written on a clean stop).
    pub stopped: bool,
    /// Tick rows the historian could not record since the start (a full disk, an I/O error).
    #[serde(default)]
    pub historian_rows_lost: u64,
    /// What the recorder cannot write now, if anything.
    #[serde(default)]
    pub storage_problem: Option<String>,
}

impl Status {
    /// Writes `self` to `dir/status.json` atomically.
    pub fn write(&self, dir: &Path) -> Result<(), StatusError> {
        let path = dir.join(FILE);
        let tmp = dir.join(format!(".{FILE}.tmp"));
        let io = |error| StatusError::Io {
            path: path.clone(),
            error,
        };
        let text = serde_json::to_vec_pretty(self).map_err(|error| StatusError::Parse {
            path: path.clone(),
            error,
        })?;
        std::fs::write(&tmp, text).map_err(io)?;
        std::fs::rename(&tmp, &path).map_err(io)
    }

    /// Reads `dir/status.json`.
    pub fn read(dir: &Path) -> Result<Status, StatusError> {
        let path = dir.join(FILE);
        let text = std::fs::read(&path).map_err(|error| StatusError::Io {
            path: path.clone(),
            error,
        })?;
        serde_json::from_slice(&text).map_err(|error| StatusError::Parse { path, error })
    }

    /// Whether the process that wrote the file is still running (Linux: `/proc/<pid>`).
    pub fn process_alive(&self) -> bool {
        !self.stopped && Path::new(&format!("/proc/{}", self.pid)).exists()
    }

    /// Lines for an operator; `free_mib` is the state directory's free space now, when known.
    pub fn render(&self, now: DateTime<Utc>, free_mib: Option<f64>) -> String {
        let age_s = (now - self.updated).num_milliseconds() as f64 / 1000.0;
        let state = if self.stopped {
            "stopped".to_string()
        } else if self.process_alive() {
            format!("running (pid {})", self.pid)
        } else {
            format!(
                "not running (pid {} is gone; last update {age_s:.0} s ago)",
                self.pid
            )
        };
        let opt_time = |t: Option<DateTime<Utc>>| {
            t.map(|t| t.to_rfc3339_opts(chrono::SecondsFormat::Secs, true))
                .unwrap_or_else(|| "-".to_string())
        };
        let ph = self
            .ph
            .map(|p| format!("{p:.3}"))
            .unwrap_or_else(|| "invalid".to_string());
        let plc = match self.plc_local_control {
            Some(true) => "local PI in control",
            Some(false) => "remote setpoint",
            None => "unknown",
        };
        [
            format!("daemon:         {state}, phagent {}", self.version),
            format!(
                "updated:        {} ({age_s:.1} s ago)",
                opt_time(Some(self.updated))
            ),
            format!(
                "last tick:      {} (tick {})",
                opt_time(self.last_tick),
                self.ticks
            ),
            format!(
                "mode:           {}{}",
                self.mode,
                if self.active { " (active)" } else { "" }
            ),
            format!("pH:             {ph}"),
            format!("CO2 setpoint:   {:.2} L/min", self.co2_setpoint_l_min),
            format!(
                "policy:         {}",
                self.policy_version
                    .as_deref()
                    .unwrap_or("none (the PI acts)")
            ),
            format!(
                "last fallback:  {} at {}",
                self.last_fallback_reason.as_deref().unwrap_or("none"),
                opt_time(self.last_fallback_time)
            ),
            format!(
                "field:          {}; PLC: {plc}{}",
                if self.field_connected {
                    "connected"
                } else {
                    "read failing"
                },
                self.plc_in_control
                    .as_deref()
                    .map(|p| format!("; PLC IN CONTROL {p}"))
                    .unwrap_or_default()
            ),
            format!(
                "last nightly:   {}",
                self.last_nightly.as_deref().unwrap_or("none yet")
            ),
            format!(
                "storage:        {}{}{}",
                self.storage_problem.as_deref().unwrap_or("ok"),
                if self.historian_rows_lost > 0 {
                    format!(
                        "; {} tick rows lost since the start",
                        self.historian_rows_lost
                    )
                } else {
                    String::new()
                },
                match free_mib {
                    Some(f) if f < 1.0 => format!("; state directory FULL ({f:.1} MiB free)"),
                    Some(f) => format!("; {f:.0} MiB free"),
                    None => String::new(),
                }
            ),
        ]
        .join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Status {
        let t = DateTime::parse_from_rfc3339("2026-11-15T12:00:00Z")
            .unwrap()
            .with_timezone(&Utc);
        Status {
            pid: std::process::id(),
            version: "0.1.0".into(),
            started: t,
            updated: t,
            ticks: 42,
            last_tick: Some(t),
            mode: "fallback".into(),
            active: true,
            ph: None,
            co2_setpoint_l_min: 3.5,
            policy_version: Some("v1".into()),
            last_fallback_reason: Some("ph: value NaN is not finite".into()),
            last_fallback_time: Some(t),
            field_connected: true,
            plc_local_control: Some(false),
            plc_in_control: None,
            last_nightly: None,
            stopped: false,
            historian_rows_lost: 0,
            storage_problem: None,
        }
    }

    #[test]
    fn a_written_status_reads_back_and_renders_what_an_operator_needs() {
        let dir = tempfile::tempdir().unwrap();
        let status = sample();
        status.write(dir.path()).unwrap();
        let back = Status::read(dir.path()).unwrap();
        assert_eq!(back, status);
        let text = back.render(status.updated, Some(100.0));
        for needle in [
            "running (pid",
            "fallback (active)",
            "pH:             invalid",
            "v1",
            "ph: value NaN",
        ] {
            assert!(text.contains(needle), "{needle:?} missing in\n{text}");
        }
    }

    #[test]
    fn a_storage_problem_and_a_full_state_directory_are_shown() {
        let mut status = sample();
        assert!(status
            .render(status.updated, Some(900.0))
            .contains("storage:        ok; 900 MiB free"));
        status.storage_problem = Some("historian: 7 tick rows not recorded (disk full)".into());
        status.historian_rows_lost = 9;
        let text = status.render(status.updated, Some(0.2));
        assert!(
            text.contains("storage:        historian: 7 tick rows not recorded (disk full); 9 tick rows lost since the start; state directory FULL (0.2 MiB free)"),
            "{text}"
        );
    }

    #[test]
    fn a_stopped_or_missing_daemon_is_said_so() {
        let mut status = sample();
        status.stopped = true;
        assert!(status
            .render(status.updated, None)
            .contains("daemon:         stopped"));
        status.stopped = false;
        status.pid = u32::MAX;
        assert!(status.render(status.updated, None).contains("not running"));
        let dir = tempfile::tempdir().unwrap();
        let err = Status::read(dir.path()).unwrap_err().to_string();
        assert!(err.contains("status.json"), "{err}");
    }
}

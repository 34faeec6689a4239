//! `phagent field check`: the commissioning check an engineer runs before starting the daemon
//! at a new plant. It connects with the configured security and user and says, for every
//! configured tag, what the server has there (node id with its namespace index, DataType,
//! access, current value, status, source-timestamp age) and whether the daemon could use it:
//! a measurement inside its validity range and fresh, a written tag writable in a type that can
//! carry its value. The setpoint is never written; the heartbeat only when asked.

use chrono::{DateTime, Utc};
use serde::Serialize;

use super::DaemonConfig;
use crate::control::Channel;
use crate::field::{OpcUaField, TagInspection};

/// One tag's line of the check.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CheckedTag {
    /// The config key.
    pub key: String,
    /// Whether the daemon writes it.
    pub written: bool,
    /// The node id as configured.
    pub configured: String,
    /// The node id with the server's namespace index.
    pub resolved: Option<String>,
    /// The server's namespace index of it.
    pub namespace_index: Option<u16>,
    /// DataType.
    pub data_type: Option<String>,
    /// Access for the configured user.
    pub access: Option<String>,
    /// Current value as the server gives it.
    pub value: Option<String>,
    /// In the control core's units (after the tag's scaling), when a number.
    pub value_core: Option<f64>,
    /// The value's status code.
    pub status: Option<String>,
    /// Age of the source timestamp, s.
    pub source_age_s: Option<f64>,
    /// For a measurement: inside the validity range of `[control.validity]`.
    pub in_range: Option<bool>,
    /// Why the daemon could not run with it (`None`: it could).
    pub failing: Option<String>,
}

/// The whole check.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FieldCheck {
    /// The endpoint.
    pub endpoint: String,
    /// Why no session could be had (then no tag was looked at).
    pub connect_error: Option<String>,
    /// Every configured tag.
    pub tags: Vec<CheckedTag>,
    /// With `--write-heartbeat`: whether the server took one heartbeat Write.
    pub heartbeat_write: Option<Result<(), String>>,
}

impl FieldCheck {
    /// Whether the daemon could run against this server.
    pub fn passed(&self) -> bool {
        self.connect_error.is_none()
            && self.tags.iter().all(|t| t.failing.is_none())
            && !matches!(self.heartbeat_write, Some(Err(_)))
    }

    /// The tags that fail, by key.
    pub fn failing_keys(&self) -> Vec<&str> {
        self.tags
            .iter()
            .filter(|t| t.failing.is_some())
            .map(|t| t.key.as_str())
            .collect()
    }

    /// A table for an engineer, then one line per problem.
    pub fn render(&self) -> String {
        let mut out = format!("endpoint {}\n", self.endpoint);
        if let Some(e) = &self.connect_error {
            out.push_str(&format!("FAIL: no session: {e}\n"));
            return out;
        }
        let dash = || "-".to_string();
        out.push_str(&format!(
            "{:<26} {:<36} {:>3} {:<10} {:<11} {:>14} {:>10} {:<14} {:>7} {:<6} {}\n",
            "tag",
            "node id",
            "ns",
            "type",
            "access",
            "value",
            "core",
            "status",
            "age s",
            "range",
            "verdict"
        ));
        for t in &self.tags {
            out.push_str(&format!(
                "{:<26} {:<36} {:>3} {:<10} {:<11} {:>14} {:>10} {:<14} {:>7} {:<6} {}\n",
                t.key,
                t.resolved.clone().unwrap_or_else(|| t.configured.clone()),
                t.namespace_index.map_or_else(dash, |n| n.to_string()),
                t.data_type.clone().unwrap_or_else(dash),
                t.access.clone().unwrap_or_else(dash),
                t.value
                    .as_deref()
                    .map_or_else(dash, |v| v.chars().take(14).collect()),
                t.value_core.map_or_else(dash, |v| format!("{v:.3}")),
                t.status.clone().unwrap_or_else(dash),
                t.source_age_s.map_or_else(dash, |a| format!("{a:.1}")),
                match t.in_range {
                    Some(true) => "ok".to_string(),
                    Some(false) => "OUT".to_string(),
                    None => dash(),
                },
                if t.failing.is_some() { "FAIL" } else { "ok" }
            ));
        }
        match &self.heartbeat_write {
            Some(Ok(())) => out.push_str("heartbeat write: accepted\n"),
            Some(Err(e)) => out.push_str(&format!("heartbeat write: FAIL: {e}\n")),
            None => out.push_str(
                "heartbeat write: not tried (--write-heartbeat writes it once; the setpoint is never written)\n",
            ),
        }
        for t in &self.tags {
            if let Some(why) = &t.failing {
                out.push_str(&format!("FAIL field.nodes.{}: {why}\n", t.key));
            }
        }
        out.push_str(if self.passed() {
            "the daemon could run against this server\n"
        } else {
            "the daemon could not run against this server: fix the tags above\n"
        });
        out
    }
}

/// The measurement channel a `[field.nodes]` key reads.
fn channel_of(key: &str) -> Option<Channel> {
    Channel::ALL.into_iter().find(|c| c.name() == key)
}

fn checked(config: &DaemonConfig, t: TagInspection, now: DateTime<Utc>) -> CheckedTag {
    let age = t
        .source_time
        .map(|s| (now - s).num_milliseconds() as f64 / 1000.0);
    let channel = channel_of(t.key);
    let limits = channel.map(|c| *config.control.validity.limits(c));
    let in_range = limits.zip(t.number).map(|(l, v)| l.min <= v && v <= l.max);
    let bad_status = t.status.as_deref().filter(|s| !s.starts_with("Good"));
    let failing = t.problem.clone().or_else(|| {
        let l = limits?;
        if let Some(s) = bad_status {
            return Some(format!("status {s}"));
        }
        let Some(v) = t.number else {
            return Some("no numeric value".to_string());
        };
        if !(l.min <= v && v <= l.max) {
            return Some(format!(
                "value {v:.4} (control units) is outside the validity range [{}, {}] of control.validity",
                l.min, l.max
            ));
        }
        match age {
            Some(a) if a > l.max_age_s => Some(format!(
                "source timestamp {a:.1} s old, more than the {} s control.validity allows",
                l.max_age_s
            )),
            None => Some("no source timestamp".to_string()),
            _ => None,
        }
    });
    let namespace_index = t
        .resolved
        .as_deref()
        .and_then(|r| r.strip_prefix("ns="))
        .and_then(|r| r.split(';').next())
        .and_then(|n| n.parse().ok())
        .or_else(|| t.resolved.as_ref().map(|_| 0));
    CheckedTag {
        key: t.key.to_string(),
        written: t.written,
        configured: t.configured,
        resolved: t.resolved,
        namespace_index,
        data_type: t.data_type,
        access: t.access,
        value: t.value,
        value_core: t.number,
        status: t.status,
        source_age_s: age,
        in_range,
        failing,
    }
}

/// Runs the check against the server of `config.field`.
pub async fn field_check(config: &DaemonConfig, write_heartbeat: bool) -> FieldCheck {
    let endpoint = config.field.endpoint_url.clone();
    let result = match OpcUaField::new(&config.field) {
        Ok(mut field) => field.inspect(write_heartbeat).await,
        Err(e) => Err(e),
    };
    match result {
        Ok((tags, heartbeat_write)) => {
            // Ages as the daemon's ticks see them: against the plant clock when it stamps them.
            let plant_clock = tags
                .iter()
                .find(|t| t.key == "plant_clock")
                .and_then(|t| t.source_time);
            let now = match config.loop_.clock {
                super::config::ClockSource::PlantTag => plant_clock.unwrap_or_else(Utc::now),
                super::config::ClockSource::System => Utc::now(),
            };
            FieldCheck {
                endpoint,
                connect_error: None,
                tags: tags.into_iter().map(|t| checked(config, t, now)).collect(),
                heartbeat_write,
            }
        }
        Err(e) => FieldCheck {
            endpoint,
            connect_error: Some(e.to_string()),
            tags: Vec::new(),
            heartbeat_write: None,
        },
    }
}

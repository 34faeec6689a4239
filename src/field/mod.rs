//! Field I/O: how the daemon reads the plant and writes to it, behind the [`FieldIo`] trait.
//!
//! One tick is one [`FieldIo::read`] (every configured tag in one request, into a control
//! [`Snapshot`] with values, qualities and source timestamps) and one [`FieldIo::write`] (CO2
//! setpoint and heartbeat in one request). Both are bounded by timeouts; neither panics on field
//! data. A failed read is an `Err`: the caller turns it into [`Snapshot::all_missing`], which
//! the control step treats as a fallback cause. The Write also carries the controller's status
//! strings (mode, policy version, last fallback reason) when the command has them and their
//! node ids are configured, after the setpoint and the heartbeat.
//!
//! - [`config`]: endpoint, security, credentials file, node ids, timeouts, backoff;
//! - [`node`]: node ids by namespace index or URI, the node's own type and access, what each
//!   tag needs of them, the value to write in the node's type, per-tag scaling (pure);
//! - [`opcua`]: the OPC UA client (the only file naming OPC UA types): reconnection with
//!   backoff by itself, authentication and certificate refusals reported as such;
//! - [`fake`]: a scripted field for tests of the loop (readings from a closure, writes
//!   recorded, failures and delays injected).

pub mod config;
pub mod fake;
pub mod node;
pub mod opcua;

use std::future::Future;
use std::path::PathBuf;

use chrono::{DateTime, Utc};

use crate::control::Snapshot;

pub use config::{Credentials, FieldConfig, NodeIds, Security};
pub use fake::{FakeField, FakeFieldHandle, FakeTick};
pub use node::{NodeSpec, Scaling};
pub use opcua::OpcUaField;
pub use opcua::StatusWriteRefusal;

/// Errors of field I/O.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FieldError {
    /// The configuration has problems (every one, with its key).
    #[error("invalid field config: {}", .0.join("; "))]
    Config(Vec<String>),
    /// The credentials file cannot be used.
    #[error("credentials file {}: {message}", .path.display())]
    Credentials {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The server cannot be reached (down, refused, timed out); retried with backoff.
    #[error("endpoint {endpoint}: cannot connect: {message}")]
    Connect {
        /// The endpoint URL.
        endpoint: String,
        /// Why.
        message: String,
    },
    /// The server refused the user (wrong credentials, anonymous not allowed).
    #[error("endpoint {endpoint}: authentication refused: {status}")]
    Authentication {
        /// The endpoint URL.
        endpoint: String,
        /// The status code's name.
        status: String,
    },
    /// A certificate was refused (the server's by us, or ours by the server) or security
    /// negotiation failed.
    #[error("endpoint {endpoint}: certificate or security refused: {status}")]
    Certificate {
        /// The endpoint URL.
        endpoint: String,
        /// The status code's name.
        status: String,
    },
    /// Not connected; the next attempt is due later (the last failure is given).
    #[error(
        "endpoint {endpoint}: not connected, next attempt in {retry_in_s:.1} s (last: {last})"
    )]
    NotConnected {
        /// The endpoint URL.
        endpoint: String,
        /// Seconds until the next attempt.
        retry_in_s: f64,
        /// The last failure.
        last: String,
    },
    /// A request did not complete in time.
    #[error("{operation}: no response within {timeout_s} s")]
    Timeout {
        /// `read` or `write`.
        operation: &'static str,
        /// The bound, s.
        timeout_s: f64,
    },
    /// The server answered a request with an error.
    #[error("{operation}: {status}")]
    Request {
        /// `read` or `write`.
        operation: &'static str,
        /// The status code's name.
        status: String,
    },
    /// The server refused to write one tag.
    #[error("write of {tag} (node {node_id}): refused: {status}")]
    WriteRefused {
        /// The config key of the tag.
        tag: &'static str,
        /// Its node id.
        node_id: String,
        /// The status code's name.
        status: String,
    },
    /// The setpoint to write is not a finite number.
    #[error("write of co2_setpoint_l_min: value {0} is not finite")]
    NonFiniteSetpoint(f64),
    /// Connected, but configured tags cannot serve on this server (no such node, a namespace
    /// URI it does not have, a type that cannot carry the value, not writable where written).
    #[error("endpoint {endpoint}: {} tag(s) refused at connect: {}", problems.len(), problems.join("; "))]
    TagsRefused {
        /// The endpoint URL.
        endpoint: String,
        /// One per tag: `field.nodes.<key> (<node id>): <why>`.
        problems: Vec<String>,
    },
}

impl FieldError {
    /// Whether retrying the same configuration cannot help (credentials, certificates, config).
    pub fn is_refusal(&self) -> bool {
        matches!(
            self,
            FieldError::Config(_)
                | FieldError::Credentials { .. }
                | FieldError::Authentication { .. }
                | FieldError::Certificate { .. }
                | FieldError::TagsRefused { .. }
        )
    }
}

/// One read of the field: the control snapshot and the status tags when configured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldReading {
    /// The measurements, with quality and source timestamps.
    pub snapshot: Snapshot,
    /// The plant clock tag, when configured and good.
    pub plant_time: Option<DateTime<Utc>>,
    /// The PLC's local-control flag, when configured and good.
    pub plc_local_control: Option<bool>,
}

/// One configured tag as the server has it (`phagent field check`).
#[derive(Clone, Debug, PartialEq)]
pub struct TagInspection {
    /// The config key (`ph`, `heartbeat`, …).
    pub key: &'static str,
    /// Whether the daemon writes it.
    pub written: bool,
    /// The node id as configured.
    pub configured: String,
    /// The node id with the server's namespace index, when it resolved.
    pub resolved: Option<String>,
    /// The node's DataType, when read.
    pub data_type: Option<String>,
    /// The node's access for this user, when read.
    pub access: Option<String>,
    /// The current value as text, when read.
    pub value: Option<String>,
    /// The current value in the control core's units (scaled), when a number.
    pub number: Option<f64>,
    /// The value's status code.
    pub status: Option<String>,
    /// The value's source timestamp.
    pub source_time: Option<DateTime<Utc>>,
    /// Why the daemon could not use it, if it could not.
    pub problem: Option<String>,
}

/// What the controller writes each tick.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldCommand {
    /// CO2 flow setpoint, L/min.
    pub co2_setpoint_l_min: f64,
    /// Heartbeat: changes every tick so the PLC keeps remote control.
    pub heartbeat: u64,
    /// The controller's status for the plant's SCADA (`None`: not written this tick).
    pub status: Option<ControllerStatus>,
}

/// The controller's status as the plant's SCADA shows it.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerStatus {
    /// `idle`, `agent`, `pid` or `fallback`.
    pub mode: String,
    /// Version of the policy in use.
    pub policy_version: String,
    /// The last reason for a fallback (empty: none yet).
    pub last_fallback_reason: String,
}

/// The plant as the control loop sees it.
pub trait FieldIo: Send {
    /// Reads every configured tag in one request (bounded by the read timeout).
    fn read(&mut self) -> impl Future<Output = Result<FieldReading, FieldError>> + Send;

    /// Writes the setpoint and the heartbeat in one request, in that order, followed in the same
    /// request by the status strings of `command.status` whose node ids are configured
    /// (bounded by the write timeout). A refusal of the setpoint or the heartbeat is an error;
    /// a refusal of a status string is not (the setpoint was applied): the client keeps it
    /// ([`FieldIo::status_refusal`]).
    fn write(
        &mut self,
        command: FieldCommand,
    ) -> impl Future<Output = Result<(), FieldError>> + Send;

    /// The status string the server refused in the last Write that carried status strings,
    /// if it refused one.
    fn status_refusal(&self) -> Option<StatusWriteRefusal>;
}

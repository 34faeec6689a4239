//! [`OpcUaField`]: the [`FieldIo`] of a plant behind an OPC UA server (async-opcua client).
//! The only file of the daemon that names OPC UA types.
//!
//! Per tick: one Read of every configured node (measurements, then the optional plant clock
//! and PLC flag) and one Write of (setpoint, heartbeat, then the configured status strings of
//! the command), each under its own timeout. The server applies a Write in request order
//! (sim-plant does: its lockstep advances on the heartbeat, so the setpoint goes first); the
//! status strings ride in the same request, so they cost no extra round trip and are never
//! lost behind a tick. Status
//! codes map to [`Quality`] (good / uncertain / bad); a value that is missing, not numeric or
//! has no timestamp is `Bad`. Source timestamps go into the samples unchanged.
//!
//! Connection: the client owns its link. The library's own reconnection is limited to one
//! immediate try (`session_retry_limit(0)`); anything longer is this file's backoff, so a
//! server that is down never blocks a tick: while a retry is not due, calls fail at once with
//! [`FieldError::NotConnected`]. Each attempt is bounded by `connect_timeout_s`. A refusal of
//! the user or of a certificate is returned as [`FieldError::Authentication`] or
//! [`FieldError::Certificate`] on every call (never retried faster than `backoff_max_s`), so it
//! is never hidden behind silent retries.

use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use chrono::{DateTime, Utc};
use futures_util::StreamExt;
use opcua::client::{Client, ClientBuilder, IdentityToken, Session, SessionPollResult};
use opcua::crypto::SecurityPolicy;
use opcua::types::{
    AttributeId, DataValue, MessageSecurityMode, NodeId, NumericRange, QualifiedName, ReadValueId,
    StatusCode, TimestampsToReturn, UserTokenType, Variant, WriteValue,
};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use super::config::{Credentials, FieldConfig, NodeIds, Security};
use super::node::{
    check_role, encode_heartbeat, encode_setpoint, Access, NodeAddress, Role, Scaling, WireType,
    WireValue,
};
use super::{FieldCommand, FieldError, FieldIo, FieldReading, TagInspection};
use crate::control::{Channel, Quality, Sample, Snapshot};

#[derive(Clone, Copy, Debug, PartialEq)]
enum LinkState {
    Connecting,
    Connected,
    Lost(StatusCode),
    Ended(StatusCode),
}

struct Link {
    session: Arc<Session>,
    state: watch::Receiver<LinkState>,
    task: JoinHandle<()>,
    /// The tags as this server has them (`None` only while connecting).
    tags: Option<Resolved>,
}

/// A configured tag: its key, what it is for, where it is, its scaling.
#[derive(Clone, Debug)]
struct Tag {
    key: &'static str,
    role: Role,
    text: String,
    address: NodeAddress,
    scaling: Scaling,
}

/// A tag as one server has it: its node id with the server's namespace index, its type and
/// access, or why it cannot serve.
struct Described {
    node_id: Option<NodeId>,
    wire_type: Option<WireType>,
    access: Option<Access>,
    problem: Option<String>,
}

/// The tags of one connection, resolved and checked.
struct Resolved {
    /// Measurements (in channel order), then the plant clock and the PLC flag when configured.
    read_ids: Vec<ReadValueId>,
    /// The scaling of each measurement.
    scaling: Vec<Scaling>,
    setpoint: (NodeId, WireType, Scaling),
    heartbeat: (NodeId, WireType),
    status: Vec<(&'static str, NodeId)>,
}

impl Drop for Link {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// A status string the server refused in the last Write that carried one.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StatusWriteRefusal {
    /// The node id key (`controller_mode`, `policy_version`, `fallback_reason`).
    pub key: &'static str,
    /// The value written.
    pub value: String,
    /// The status code's name.
    pub status: String,
}

/// The OPC UA field client.
pub struct OpcUaField {
    client: Client,
    endpoint_url: String,
    policy: SecurityPolicy,
    mode: MessageSecurityMode,
    identity: IdentityToken,
    /// Every configured tag: the read and written ones in `NodeIds::entries` order, then the
    /// status strings.
    tags: Vec<Tag>,
    has_clock: bool,
    has_plc_flag: bool,
    status_refusal: Option<StatusWriteRefusal>,
    read_timeout: Duration,
    write_timeout: Duration,
    connect_timeout: Duration,
    backoff_initial: Duration,
    backoff_max: Duration,
    backoff: Duration,
    next_attempt: Option<Instant>,
    last_error: Option<FieldError>,
    link: Option<Link>,
}

/// The server's NamespaceArray (Server_NamespaceArray, ns=0;i=2255).
const NAMESPACE_ARRAY: u32 = 2255;

/// Attributes read per tag at connect, in this order.
const DESCRIBED: [AttributeId; 4] = [
    AttributeId::DataType,
    AttributeId::ValueRank,
    AttributeId::AccessLevel,
    AttributeId::UserAccessLevel,
];

fn read_value_id(node_id: &NodeId, attribute: AttributeId) -> ReadValueId {
    ReadValueId {
        node_id: node_id.clone(),
        attribute_id: attribute as u32,
        index_range: NumericRange::None,
        data_encoding: QualifiedName::null(),
    }
}

/// The node's DataType as a [`WireType`].
fn wire_type(value: &DataValue) -> Option<WireType> {
    match value.value.as_ref()? {
        Variant::NodeId(id) => {
            let ns0 = match (&id.identifier, id.namespace) {
                (opcua::types::Identifier::Numeric(n), 0) => Some(*n),
                _ => None,
            };
            Some(WireType::from_data_type(ns0, &id.to_string()))
        }
        _ => None,
    }
}

/// A read status that is not good, as text, or `None`.
fn bad_status(value: &DataValue) -> Option<String> {
    value.status.filter(|s| !s.is_good()).map(|s| s.to_string())
}

fn status_name(status: StatusCode) -> String {
    status.to_string()
}

fn seconds(s: f64) -> Duration {
    Duration::from_secs_f64(s)
}

impl OpcUaField {
    /// A client for `config` (validated here; node ids parsed; credentials read from their
    /// file). Connects on the first call.
    pub fn new(config: &FieldConfig) -> Result<OpcUaField, FieldError> {
        config.validate()?;
        let mut problems = Vec::new();
        let mut tags = Vec::new();
        for (key, spec) in config
            .nodes
            .entries()
            .into_iter()
            .chain(config.nodes.status_entries())
        {
            match NodeAddress::parse(&spec.id) {
                Ok(address) => tags.push(Tag {
                    key,
                    role: NodeIds::role(key),
                    text: spec.id.clone(),
                    address,
                    scaling: spec.scaling,
                }),
                Err(e) => problems.push(format!("field.nodes.{key}: {e}")),
            }
        }
        if !problems.is_empty() {
            return Err(FieldError::Config(problems));
        }
        let identity = match &config.credentials_file {
            Some(path) => {
                let c = Credentials::from_path(path)?;
                IdentityToken::new_user_name(c.username, c.password)
            }
            None => IdentityToken::new_anonymous(),
        };
        let (policy, mode) = match config.security {
            Security::None => (SecurityPolicy::None, MessageSecurityMode::None),
            Security::Basic256Sha256SignAndEncrypt => (
                SecurityPolicy::Basic256Sha256,
                MessageSecurityMode::SignAndEncrypt,
            ),
        };
        let client = ClientBuilder::new()
            .application_name("phagent")
            .application_uri(config.application_uri.clone())
            .product_uri("urn:phagent")
            .pki_dir(config.pki_dir.clone())
            .create_sample_keypair(true)
            .trust_server_certs(config.trust_server_certs)
            .session_retry_limit(0)
            .max_failed_keep_alive_count(3)
            .keep_alive_interval(Duration::from_secs(5))
            .request_timeout(seconds(config.read_timeout_s.max(config.write_timeout_s)))
            .session_timeout(60_000)
            .client()
            .map_err(FieldError::Config)?;
        Ok(OpcUaField {
            client,
            endpoint_url: config.endpoint_url.clone(),
            policy,
            mode,
            identity,
            tags,
            has_clock: config.nodes.plant_clock.is_some(),
            has_plc_flag: config.nodes.plc_local_control.is_some(),
            status_refusal: None,
            read_timeout: seconds(config.read_timeout_s),
            write_timeout: seconds(config.write_timeout_s),
            connect_timeout: seconds(config.connect_timeout_s),
            backoff_initial: seconds(config.backoff_initial_s),
            backoff_max: seconds(config.backoff_max_s),
            backoff: seconds(config.backoff_initial_s),
            next_attempt: None,
            last_error: None,
            link: None,
        })
    }

    /// Whether a session is up now.
    pub fn is_connected(&self) -> bool {
        self.link
            .as_ref()
            .is_some_and(|l| *l.state.borrow() == LinkState::Connected)
    }

    /// The status string refused by the last Write that carried status strings (`None`: all
    /// accepted, or none written yet).
    pub fn status_refusal(&self) -> Option<&StatusWriteRefusal> {
        self.status_refusal.as_ref()
    }

    fn classify(&self, status: StatusCode, message: &str) -> FieldError {
        let name = status_name(status);
        let endpoint = self.endpoint_url.clone();
        let auth = [
            StatusCode::BadUserAccessDenied,
            StatusCode::BadIdentityTokenInvalid,
            StatusCode::BadIdentityTokenRejected,
            StatusCode::BadUserSignatureInvalid,
        ];
        let security = [
            StatusCode::BadSecurityChecksFailed,
            StatusCode::BadSecurityPolicyRejected,
            StatusCode::BadSecurityModeRejected,
            StatusCode::BadNoValidCertificates,
            StatusCode::BadApplicationSignatureInvalid,
        ];
        if auth.contains(&status) {
            FieldError::Authentication {
                endpoint,
                status: name,
            }
        } else if name.starts_with("BadCertificate") || security.contains(&status) {
            FieldError::Certificate {
                endpoint,
                status: name,
            }
        } else {
            FieldError::Connect {
                endpoint,
                message: format!("{name}: {message}"),
            }
        }
    }

    fn fail_connect(&mut self, error: FieldError) -> FieldError {
        let now = Instant::now();
        if error.is_refusal() {
            self.next_attempt = Some(now + self.backoff_max);
            self.backoff = self.backoff_max;
        } else {
            self.next_attempt = Some(now + self.backoff);
            self.backoff = (self.backoff * 2).min(self.backoff_max);
        }
        self.last_error = Some(error.clone());
        error
    }

    /// A session with its tags resolved and checked against this server.
    async fn connect(&mut self) -> Result<Link, FieldError> {
        let deadline = Instant::now() + self.connect_timeout;
        let mut link = self.connect_session(deadline).await?;
        let described = self.describe(&link.session, deadline).await?;
        link.tags = Some(self.resolve(described)?);
        Ok(link)
    }

    fn timeout_error(&self, what: &str) -> FieldError {
        FieldError::Connect {
            endpoint: self.endpoint_url.clone(),
            message: format!(
                "{what}: no answer within {} s",
                self.connect_timeout.as_secs_f64()
            ),
        }
    }

    /// Resolves every configured tag through the server's NamespaceArray and reads its
    /// DataType, ValueRank and access: what each tag is on this server, or why it cannot serve.
    async fn describe(
        &self,
        session: &Session,
        deadline: Instant,
    ) -> Result<Vec<Described>, FieldError> {
        let request_error = |what: &str, status: StatusCode| FieldError::Connect {
            endpoint: self.endpoint_url.clone(),
            message: format!("{what}: {status}"),
        };
        let array = [read_value_id(
            &NodeId::new(0, NAMESPACE_ARRAY),
            AttributeId::Value,
        )];
        let read = session.read(&array, TimestampsToReturn::Neither, 0.0);
        let values = match tokio::time::timeout_at(deadline, read).await {
            Err(_) => return Err(self.timeout_error("namespace array")),
            Ok(Err(e)) => return Err(request_error("namespace array", e.status())),
            Ok(Ok(values)) => values,
        };
        let namespaces: Vec<String> = match values.first().and_then(|v| v.value.as_ref()) {
            Some(Variant::Array(a)) => a
                .values
                .iter()
                .map(|v| match v {
                    Variant::String(s) => s.to_string(),
                    _ => String::new(),
                })
                .collect(),
            _ => Vec::new(),
        };
        let mut described: Vec<Described> = self
            .tags
            .iter()
            .map(|tag| {
                let resolved = tag.address.resolve(&namespaces).and_then(|(_, text)| {
                    NodeId::from_str(&text).map_err(|_| format!("{text:?} is not a node id"))
                });
                match resolved {
                    Ok(id) => Described {
                        node_id: Some(id),
                        wire_type: None,
                        access: None,
                        problem: None,
                    },
                    Err(e) => Described {
                        node_id: None,
                        wire_type: None,
                        access: None,
                        problem: Some(e),
                    },
                }
            })
            .collect();
        let ids: Vec<ReadValueId> = described
            .iter()
            .filter_map(|d| d.node_id.as_ref())
            .flat_map(|id| DESCRIBED.iter().map(|a| read_value_id(id, *a)))
            .collect();
        if ids.is_empty() {
            return Ok(described);
        }
        let read = session.read(&ids, TimestampsToReturn::Neither, 0.0);
        let values = match tokio::time::timeout_at(deadline, read).await {
            Err(_) => return Err(self.timeout_error("node attributes")),
            Ok(Err(e)) => return Err(request_error("node attributes", e.status())),
            Ok(Ok(values)) => values,
        };
        let mut attributes = values.chunks(DESCRIBED.len());
        for (d, tag) in described.iter_mut().zip(&self.tags) {
            if d.node_id.is_none() {
                continue;
            }
            let Some([data_type, rank, level, user_level]) = attributes
                .next()
                .and_then(|c| <&[DataValue; 4]>::try_from(c).ok())
            else {
                d.problem = Some("the server answered no attributes".to_string());
                continue;
            };
            if let Some(status) = bad_status(data_type) {
                d.problem = Some(format!("the server has no such node ({status})"));
                continue;
            }
            let Some(ty) = wire_type(data_type) else {
                d.problem = Some("the server reports no DataType".to_string());
                continue;
            };
            let rank = match rank.value {
                Some(Variant::Int32(r)) => r,
                _ => -1,
            };
            let byte = |v: &DataValue| match v.value {
                Some(Variant::Byte(b)) if bad_status(v).is_none() => Some(b),
                _ => None,
            };
            // The user's access where the server says it; a server that says nothing is left to
            // answer the Write.
            let access = byte(user_level).or_else(|| byte(level)).map_or(
                Access {
                    read: true,
                    write: true,
                },
                Access::from_level,
            );
            d.problem = check_role(tag.role, &ty, access, rank).err();
            d.wire_type = Some(ty);
            d.access = Some(access);
        }
        Ok(described)
    }

    /// The tags of a connection, or every tag the daemon needs that cannot serve. A status
    /// string that cannot be written is left out (with a warning), never a reason to refuse.
    fn resolve(&self, described: Vec<Described>) -> Result<Resolved, FieldError> {
        let mut problems = Vec::new();
        let mut read_ids = Vec::new();
        let mut scaling = Vec::new();
        let mut setpoint = None;
        let mut heartbeat = None;
        let mut status = Vec::new();
        for (d, tag) in described.into_iter().zip(&self.tags) {
            let (Some(id), Some(ty), None) = (d.node_id, d.wire_type, &d.problem) else {
                let why = d.problem.unwrap_or_else(|| "not resolved".to_string());
                let line = format!("field.nodes.{} ({}): {why}", tag.key, tag.text);
                if tag.role == Role::StatusString {
                    tracing::warn!(tag = tag.key, problem = %line, "status tag left out");
                } else {
                    problems.push(line);
                }
                continue;
            };
            match tag.role {
                Role::Measurement => {
                    read_ids.push(read_value_id(&id, AttributeId::Value));
                    scaling.push(tag.scaling);
                }
                Role::PlantClock | Role::PlcFlag => {
                    read_ids.push(read_value_id(&id, AttributeId::Value))
                }
                Role::Setpoint => setpoint = Some((id, ty, tag.scaling)),
                Role::Heartbeat => heartbeat = Some((id, ty)),
                Role::StatusString => status.push((tag.key, id)),
            }
        }
        match (setpoint, heartbeat, problems.is_empty()) {
            (Some(setpoint), Some(heartbeat), true) => Ok(Resolved {
                read_ids,
                scaling,
                setpoint,
                heartbeat,
                status,
            }),
            _ => Err(FieldError::TagsRefused {
                endpoint: self.endpoint_url.clone(),
                problems,
            }),
        }
    }

    /// A session with the server (endpoints, channel, session), its tags not yet looked at.
    async fn connect_session(&mut self, deadline: Instant) -> Result<Link, FieldError> {
        let timeout_error = |what: &str| FieldError::Connect {
            endpoint: self.endpoint_url.clone(),
            message: format!(
                "{what}: no answer within {} s",
                self.connect_timeout.as_secs_f64()
            ),
        };
        let discovery = self
            .client
            .get_server_endpoints_from_url(self.endpoint_url.as_str());
        let endpoints = match tokio::time::timeout_at(deadline, discovery).await {
            Err(_) => return Err(timeout_error("endpoints")),
            Ok(Err(e)) => return Err(self.classify(e.status(), &e.to_string())),
            Ok(Ok(endpoints)) => endpoints,
        };
        let Some(endpoint) =
            Client::find_matching_endpoint(&endpoints, &self.endpoint_url, self.policy, self.mode)
        else {
            return Err(FieldError::Certificate {
                endpoint: self.endpoint_url.clone(),
                status: format!(
                    "BadSecurityPolicyRejected (the server offers no {} / {} endpoint)",
                    self.policy, self.mode
                ),
            });
        };
        let (token_type, token_name) = match self.identity {
            IdentityToken::Anonymous => (UserTokenType::Anonymous, "anonymous"),
            _ => (UserTokenType::UserName, "user name"),
        };
        let offered = endpoint
            .user_identity_tokens
            .iter()
            .flatten()
            .any(|t| t.token_type == token_type);
        if !offered {
            return Err(FieldError::Authentication {
                endpoint: self.endpoint_url.clone(),
                status: format!(
                    "BadIdentityTokenRejected (the endpoint offers no {token_name} login)"
                ),
            });
        }
        let (session, event_loop) = self
            .client
            .connect_to_endpoint_directly(endpoint, self.identity.clone())
            .map_err(|e| self.classify(e.status(), &e.to_string()))?;
        let (tx, mut rx) = watch::channel(LinkState::Connecting);
        let task = tokio::spawn(async move {
            let events = event_loop.enter();
            futures_util::pin_mut!(events);
            while let Some(event) = events.next().await {
                let state = match event {
                    Ok(SessionPollResult::Reconnected(_)) => LinkState::Connected,
                    Ok(SessionPollResult::ConnectionLost(code)) => LinkState::Lost(code),
                    Ok(SessionPollResult::ReconnectFailed(code)) => LinkState::Lost(code),
                    Err(code) => {
                        let _ = tx.send(LinkState::Ended(code));
                        return;
                    }
                    Ok(_) => continue,
                };
                let _ = tx.send(state);
            }
            let _ = tx.send(LinkState::Ended(StatusCode::BadConnectionClosed));
        });
        let link = Link {
            session,
            state: rx.clone(),
            task,
            tags: None,
        };
        loop {
            let state = *rx.borrow_and_update();
            match state {
                LinkState::Connected => return Ok(link),
                LinkState::Lost(code) | LinkState::Ended(code) => {
                    return Err(self.classify(code, "session refused or closed"))
                }
                LinkState::Connecting => {}
            }
            match tokio::time::timeout_at(deadline, rx.changed()).await {
                Err(_) => return Err(timeout_error("session")),
                Ok(Err(_)) => {
                    return Err(self.classify(StatusCode::BadConnectionClosed, "event loop ended"))
                }
                Ok(Ok(())) => {}
            }
        }
    }

    /// The session, connecting first if none is up and an attempt is due.
    async fn session(&mut self) -> Result<Arc<Session>, FieldError> {
        if let Some(link) = &self.link {
            if *link.state.borrow() == LinkState::Connected {
                return Ok(link.session.clone());
            }
            self.link = None;
        }
        let now = Instant::now();
        if let Some(due) = self.next_attempt.filter(|due| *due > now) {
            let last = self.last_error.clone();
            return Err(match last {
                Some(e) if e.is_refusal() => e,
                other => FieldError::NotConnected {
                    endpoint: self.endpoint_url.clone(),
                    retry_in_s: (due - now).as_secs_f64(),
                    last: other.map_or_else(|| "none".to_string(), |e| e.to_string()),
                },
            });
        }
        match self.connect().await {
            Ok(link) => {
                let session = link.session.clone();
                self.link = Some(link);
                self.backoff = self.backoff_initial;
                self.next_attempt = None;
                self.last_error = None;
                Ok(session)
            }
            Err(e) => Err(self.fail_connect(e)),
        }
    }

    /// Drops the link after a failed request: the next call reconnects at once, later failures
    /// back off.
    fn drop_link(&mut self, error: &FieldError) {
        if self.link.take().is_some() {
            self.last_error = Some(error.clone());
            self.next_attempt = None;
        }
    }

    /// The tags of the connection up now (after [`OpcUaField::session`] succeeded).
    fn resolved(&self) -> Result<&Resolved, FieldError> {
        self.link
            .as_ref()
            .and_then(|l| l.tags.as_ref())
            .ok_or_else(|| FieldError::NotConnected {
                endpoint: self.endpoint_url.clone(),
                retry_in_s: 0.0,
                last: "no session".to_string(),
            })
    }

    fn reading(&self, tags: &Resolved, values: &[DataValue], now: DateTime<Utc>) -> FieldReading {
        // The measurements are the first tags, in `Channel::ALL` order (`NodeIds::entries`).
        let sample = |i: usize| {
            let mut s = values
                .get(i)
                .map_or(Sample::missing(now), |v| sample(v, now));
            if let Some(scaling) = tags.scaling.get(i) {
                s.value = scaling.to_core(s.value);
            }
            s
        };
        let snapshot = Snapshot::from_fn(|c| sample(c.index()));
        let mut next = Channel::COUNT;
        let mut status = |present: bool| {
            present.then(|| {
                next += 1;
                values
                    .get(next - 1)
                    .filter(|v| v.status.is_none_or(|s| s.is_good()))
                    .and_then(|v| v.value.as_ref())
            })
        };
        let plant_time = status(self.has_clock).flatten().and_then(|v| match v {
            Variant::DateTime(t) => Some(t.as_chrono()),
            _ => None,
        });
        // A Boolean, or an integer (non-zero: the PLC's local PI has the valve).
        let plc_local_control = status(self.has_plc_flag).flatten().and_then(|v| match v {
            Variant::Boolean(b) => Some(*b),
            other => other.as_f64().map(|n| n != 0.0),
        });
        FieldReading {
            snapshot,
            plant_time,
            plc_local_control,
        }
    }

    /// Every configured tag as this server has it, with its current value: what
    /// `phagent field check` prints. Connects now (whatever the backoff); with
    /// `write_heartbeat`, also writes the heartbeat once (its current value moved on) and
    /// says whether the server took it. Never writes the setpoint.
    pub async fn inspect(
        &mut self,
        write_heartbeat: bool,
    ) -> Result<(Vec<TagInspection>, Option<Result<(), String>>), FieldError> {
        self.link = None;
        let deadline = Instant::now() + self.connect_timeout;
        let link = self.connect_session(deadline).await?;
        let described = self.describe(&link.session, deadline).await?;
        let ids: Vec<ReadValueId> = described
            .iter()
            .filter_map(|d| d.node_id.as_ref())
            .map(|id| read_value_id(id, AttributeId::Value))
            .collect();
        let read = link.session.read(&ids, TimestampsToReturn::Both, 0.0);
        let values = match tokio::time::timeout(self.read_timeout, read).await {
            Err(_) => {
                return Err(FieldError::Timeout {
                    operation: "read",
                    timeout_s: self.read_timeout.as_secs_f64(),
                })
            }
            Ok(Err(e)) => {
                return Err(FieldError::Request {
                    operation: "read",
                    status: status_name(e.status()),
                })
            }
            Ok(Ok(values)) => values,
        };
        let mut values = values.into_iter();
        let mut report = Vec::new();
        let mut heartbeat = None;
        for (d, tag) in described.iter().zip(&self.tags) {
            let value = d.node_id.as_ref().and_then(|_| values.next());
            let number = value
                .as_ref()
                .and_then(|v| v.value.as_ref())
                .and_then(Variant::as_f64);
            if tag.role == Role::Heartbeat {
                heartbeat = d.node_id.clone().zip(d.wire_type.clone()).map(|(id, ty)| {
                    let current = value.as_ref().and_then(|v| match v.value {
                        Some(Variant::Boolean(b)) => Some(u64::from(b)),
                        _ => number.map(|n| n.max(0.0) as u64),
                    });
                    (id, ty, current.unwrap_or(0).wrapping_add(1))
                });
            }
            report.push(TagInspection {
                key: tag.key,
                written: tag.role.is_written(),
                configured: tag.text.clone(),
                resolved: d.node_id.as_ref().map(ToString::to_string),
                data_type: d.wire_type.as_ref().map(ToString::to_string),
                access: d.access.map(|a| a.to_string()),
                // A number in its shortest exact form; anything else as the server gives it.
                value: number.map(|n| n.to_string()).or_else(|| {
                    value
                        .as_ref()
                        .and_then(|v| v.value.as_ref())
                        .map(|v| v.to_string())
                }),
                number: number.map(|n| tag.scaling.to_core(n)),
                status: value
                    .as_ref()
                    .map(|v| status_name(v.status.unwrap_or(StatusCode::Good))),
                source_time: value
                    .as_ref()
                    .and_then(|v| v.source_timestamp.or(v.server_timestamp))
                    .map(|t| t.as_chrono()),
                problem: d.problem.clone(),
            });
        }
        let written = match (write_heartbeat, heartbeat) {
            (false, _) => None,
            (true, None) => Some(Err("the heartbeat tag did not resolve".to_string())),
            (true, Some((id, ty, counter))) => Some(match encode_heartbeat(&ty, counter) {
                Err(e) => Err(e),
                Ok(v) => {
                    let values = [write_value(&id, variant(v))];
                    let write = link.session.write(&values);
                    match tokio::time::timeout(self.write_timeout, write).await {
                        Err(_) => Err(format!(
                            "no response within {} s",
                            self.write_timeout.as_secs_f64()
                        )),
                        Ok(Err(e)) => Err(status_name(e.status())),
                        Ok(Ok(results)) => match results.first() {
                            Some(s) if s.is_good() => Ok(()),
                            Some(s) => Err(status_name(*s)),
                            None => Err("no result".to_string()),
                        },
                    }
                }
            }),
        };
        Ok((report, written))
    }
}

/// A value in a node's own type as the Variant that carries it.
fn variant(value: WireValue) -> Variant {
    match value {
        WireValue::Boolean(b) => Variant::Boolean(b),
        WireValue::Float(f) => Variant::Float(f),
        WireValue::Double(d) => Variant::Double(d),
        // encode_* produced these within the type's range: the casts are exact.
        WireValue::Signed(WireType::SByte, v) => Variant::SByte(v as i8),
        WireValue::Signed(WireType::Int16, v) => Variant::Int16(v as i16),
        WireValue::Signed(WireType::Int32, v) => Variant::Int32(v as i32),
        WireValue::Signed(_, v) => Variant::Int64(v),
        WireValue::Unsigned(WireType::Byte, v) => Variant::Byte(v as u8),
        WireValue::Unsigned(WireType::UInt16, v) => Variant::UInt16(v as u16),
        WireValue::Unsigned(WireType::UInt32, v) => Variant::UInt32(v as u32),
        WireValue::Unsigned(_, v) => Variant::UInt64(v),
    }
}

/// One data value as a control sample: status → quality; a value that is missing or not a
/// number, or a value without any timestamp, is `Bad` (NaN when there is no number).
fn sample(value: &DataValue, now: DateTime<Utc>) -> Sample {
    let status = value.status.unwrap_or(StatusCode::Good);
    let number = value.value.as_ref().and_then(Variant::as_f64);
    let time = value.source_timestamp.or(value.server_timestamp);
    let quality = if status.is_good() {
        Quality::Good
    } else if status.is_uncertain() {
        Quality::Uncertain
    } else {
        Quality::Bad
    };
    match (number, time) {
        (Some(v), Some(t)) => Sample {
            value: v,
            quality,
            source_time: t.as_chrono(),
        },
        (number, time) => Sample {
            value: number.unwrap_or(f64::NAN),
            quality: Quality::Bad,
            source_time: time.map_or(now, |t| t.as_chrono()),
        },
    }
}

fn write_value(node_id: &NodeId, value: Variant) -> WriteValue {
    WriteValue {
        node_id: node_id.clone(),
        attribute_id: AttributeId::Value as u32,
        index_range: NumericRange::None,
        value: DataValue {
            value: Some(value),
            ..DataValue::default()
        },
    }
}

impl FieldIo for OpcUaField {
    fn status_refusal(&self) -> Option<StatusWriteRefusal> {
        OpcUaField::status_refusal(self).cloned()
    }

    async fn read(&mut self) -> Result<FieldReading, FieldError> {
        let session = self.session().await?;
        let tags = self.resolved()?;
        let request = session.read(&tags.read_ids, TimestampsToReturn::Both, 0.0);
        let result = tokio::time::timeout(self.read_timeout, request).await;
        match result {
            Err(_) => {
                let e = FieldError::Timeout {
                    operation: "read",
                    timeout_s: self.read_timeout.as_secs_f64(),
                };
                self.drop_link(&e);
                Err(e)
            }
            Ok(Err(error)) => {
                let e = FieldError::Request {
                    operation: "read",
                    status: status_name(error.status()),
                };
                self.drop_link(&e);
                Err(e)
            }
            Ok(Ok(values)) => {
                let tags = self.resolved()?;
                Ok(self.reading(tags, &values, Utc::now()))
            }
        }
    }

    async fn write(&mut self, command: FieldCommand) -> Result<(), FieldError> {
        if !command.co2_setpoint_l_min.is_finite() {
            return Err(FieldError::NonFiniteSetpoint(command.co2_setpoint_l_min));
        }
        let session = self.session().await?;
        let tags = self.resolved()?;
        let (setpoint_id, setpoint_type, scaling) = &tags.setpoint;
        let (heartbeat_id, heartbeat_type) = &tags.heartbeat;
        let refused = |tag: &'static str, node_id: &NodeId, why: String| FieldError::WriteRefused {
            tag,
            node_id: node_id.to_string(),
            status: why,
        };
        let setpoint = encode_setpoint(setpoint_type, scaling.to_raw(command.co2_setpoint_l_min))
            .map_err(|e| refused("co2_setpoint_l_min", setpoint_id, e))?;
        let beat = encode_heartbeat(heartbeat_type, command.heartbeat)
            .map_err(|e| refused("heartbeat", heartbeat_id, e))?;
        let mut values = vec![
            write_value(setpoint_id, variant(setpoint)),
            write_value(heartbeat_id, variant(beat)),
        ];
        let ids = [setpoint_id.clone(), heartbeat_id.clone()];
        let mut status_written = Vec::new();
        if let Some(status) = &command.status {
            for (key, node_id) in &tags.status {
                let text = match *key {
                    "controller_mode" => &status.mode,
                    "policy_version" => &status.policy_version,
                    _ => &status.last_fallback_reason,
                };
                values.push(write_value(node_id, Variant::String(text.as_str().into())));
                status_written.push((*key, text.clone()));
            }
        }
        let results = match tokio::time::timeout(self.write_timeout, session.write(&values)).await {
            Err(_) => {
                let e = FieldError::Timeout {
                    operation: "write",
                    timeout_s: self.write_timeout.as_secs_f64(),
                };
                self.drop_link(&e);
                return Err(e);
            }
            Ok(Err(error)) => {
                let e = FieldError::Request {
                    operation: "write",
                    status: status_name(error.status()),
                };
                self.drop_link(&e);
                return Err(e);
            }
            Ok(Ok(results)) => results,
        };
        for (i, (tag, node_id)) in [("co2_setpoint_l_min", &ids[0]), ("heartbeat", &ids[1])]
            .into_iter()
            .enumerate()
        {
            let status = results.get(i).copied().unwrap_or(StatusCode::BadNoData);
            if !status.is_good() {
                return Err(FieldError::WriteRefused {
                    tag,
                    node_id: node_id.to_string(),
                    status: status_name(status),
                });
            }
        }
        if !status_written.is_empty() {
            self.status_refusal =
                status_written
                    .into_iter()
                    .enumerate()
                    .find_map(|(i, (key, value))| {
                        let status = results.get(2 + i).copied().unwrap_or(StatusCode::BadNoData);
                        (!status.is_good()).then(|| StatusWriteRefusal {
                            key,
                            value,
                            status: status_name(status),
                        })
                    });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::TimeZone;

    #[test]
    fn data_values_map_to_samples_by_status_value_and_timestamp() {
        let t = Utc.with_ymd_and_hms(2023, 11, 15, 12, 0, 0).unwrap();
        let now = Utc.with_ymd_and_hms(2023, 11, 15, 12, 0, 5).unwrap();
        let dv = |value: Option<Variant>, status: Option<StatusCode>, ts: bool| DataValue {
            value,
            status,
            source_timestamp: ts.then(|| opcua::types::DateTime::from(t)),
            ..DataValue::default()
        };
        let check = |v: DataValue, value: f64, quality: Quality, time| {
            let s = sample(&v, now);
            assert_eq!(
                (s.quality, s.source_time),
                (quality, time),
                "{v:?} -> {s:?}"
            );
            assert!(
                s.value == value || (s.value.is_nan() && value.is_nan()),
                "{s:?}"
            );
        };
        check(
            dv(Some(Variant::Double(8.1)), None, true),
            8.1,
            Quality::Good,
            t,
        );
        check(
            dv(
                Some(Variant::Double(8.1)),
                Some(StatusCode::BadSensorFailure),
                true,
            ),
            8.1,
            Quality::Bad,
            t,
        );
        check(
            dv(
                Some(Variant::Double(8.1)),
                Some(StatusCode::UncertainLastUsableValue),
                true,
            ),
            8.1,
            Quality::Uncertain,
            t,
        );
        check(
            dv(Some(Variant::Double(f64::NAN)), None, true),
            f64::NAN,
            Quality::Good,
            t,
        );
        check(
            dv(None, Some(StatusCode::BadNodeIdUnknown), false),
            f64::NAN,
            Quality::Bad,
            now,
        );
        check(
            dv(Some(Variant::String("x".into())), None, true),
            f64::NAN,
            Quality::Bad,
            t,
        );
        check(
            dv(Some(Variant::Double(8.1)), None, false),
            8.1,
            Quality::Bad,
            now,
        );
    }

    #[test]
    fn bad_node_ids_are_reported_with_their_keys() {
        let mut nodes = crate::field::NodeIds::sim_plant_defaults(2);
        nodes.heartbeat = crate::field::NodeSpec::new("heartbeat please");
        let config = FieldConfig {
            endpoint_url: "opc.tcp://localhost:1/".to_string(),
            security: Security::None,
            credentials_file: None,
            pki_dir: std::env::temp_dir().join("phagent-field-unit-pki"),
            trust_server_certs: true,
            application_uri: "urn:phagent:test".to_string(),
            read_timeout_s: 1.0,
            write_timeout_s: 1.0,
            connect_timeout_s: 1.0,
            backoff_initial_s: 0.5,
            backoff_max_s: 2.0,
            nodes,
        };
        let e = OpcUaField::new(&config).err().map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("invalid field config: field.nodes.heartbeat: value \"heartbeat please\" is not a node id (the identifier must start with i=, s=, g= or b=; e.g. nsu=urn:plant;s=Raceway.pH or ns=2;s=Raceway.pH)")
        );
    }
}

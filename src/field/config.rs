//! The field I/O configuration: the OPC UA endpoint, its security, where the credentials are
//! (a separate file, owner-only permissions), the node id of every tag, and the timeouts and
//! backoff of the client. Raw TOML (`deny_unknown_fields`) validated with every problem at
//! once, each naming its key (`field.<key>`).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::node::{NodeAddress, NodeSpec, Role, Scaling};
use super::FieldError;
use crate::control::Channel;

/// Message security of the connection.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Security {
    /// No signing, no encryption.
    None,
    /// Basic256Sha256, signed and encrypted.
    Basic256Sha256SignAndEncrypt,
}

/// Node ids of the tags the client reads and writes: each a node id (`nsu=<uri>;s=...`, or
/// `ns=<index>;s=...`), or a table `{ id, scale, offset }` whose scaling converts the node's
/// units to the control core's (`core = raw × scale + offset`; see [`Scaling`]).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeIds {
    /// pH at the controlled point.
    pub ph: NodeSpec,
    /// Global irradiance, W/m².
    pub irradiance_w_m2: NodeSpec,
    /// Culture temperature, °C.
    pub culture_temperature_c: NodeSpec,
    /// Dissolved oxygen, % sat.
    pub dissolved_oxygen_percent: NodeSpec,
    /// Air flow, L/min.
    pub air_flow_l_min: NodeSpec,
    /// Dilution flow, L/min.
    pub dilution_flow_l_min: NodeSpec,
    /// Measured CO2 flow, L/min.
    pub co2_flow_l_min: NodeSpec,
    /// CO2 flow setpoint (written), L/min.
    pub co2_setpoint_l_min: NodeSpec,
    /// Heartbeat (written each tick: a counter in the node's integer type, wrapping within
    /// its range, a number, or a Boolean that toggles).
    pub heartbeat: NodeSpec,
    /// Optional: the plant clock (DateTime), read with the measurements.
    #[serde(default)]
    pub plant_clock: Option<NodeSpec>,
    /// Optional: the PLC's local-control flag (Boolean), read with the measurements.
    #[serde(default)]
    pub plc_local_control: Option<NodeSpec>,
    /// Optional: the controller mode (String), written after the heartbeat.
    #[serde(default)]
    pub controller_mode: Option<NodeSpec>,
    /// Optional: the policy version (String), written after the heartbeat.
    #[serde(default)]
    pub policy_version: Option<NodeSpec>,
    /// Optional: the last fallback reason (String), written after the heartbeat.
    #[serde(default)]
    pub fallback_reason: Option<NodeSpec>,
}

impl NodeIds {
    /// The node ids of the sim-plant server's default tags in namespace `ns`.
    pub fn sim_plant_defaults(ns: u16) -> NodeIds {
        let id = |s: &str| NodeSpec::new(format!("ns={ns};s=Raceway.{s}"));
        NodeIds {
            ph: id("pH_S2"),
            irradiance_w_m2: id("Irradiance_W_m2"),
            culture_temperature_c: id("CultureTemperature_C"),
            dissolved_oxygen_percent: id("DO_S2_percent"),
            air_flow_l_min: id("AirFlow_L_min"),
            dilution_flow_l_min: id("DilutionFlow_L_min"),
            co2_flow_l_min: id("CO2Flow_L_min"),
            co2_setpoint_l_min: id("CO2Setpoint_L_min"),
            heartbeat: id("Heartbeat"),
            plant_clock: Some(id("PlantClock")),
            plc_local_control: Some(id("PlcLocalControl")),
            controller_mode: Some(id("ControllerMode")),
            policy_version: Some(id("PolicyVersion")),
            fallback_reason: Some(id("LastFallbackReason")),
        }
    }

    /// The `[field.nodes]` table of a daemon config naming these node ids.
    pub fn to_toml_table(&self) -> String {
        let mut out = String::from("[field.nodes]\n");
        for (key, spec) in self.entries().into_iter().chain(self.status_entries()) {
            out.push_str(&format!("{key} = {}\n", spec.to_toml_value()));
        }
        out
    }

    /// These node ids without the optional status nodes (a server that does not offer them).
    pub fn without_status(self) -> NodeIds {
        NodeIds {
            controller_mode: None,
            policy_version: None,
            fallback_reason: None,
            ..self
        }
    }

    /// (key, entry) of the configured status nodes the client writes, in write order.
    pub fn status_entries(&self) -> Vec<(&'static str, &NodeSpec)> {
        [
            ("controller_mode", &self.controller_mode),
            ("policy_version", &self.policy_version),
            ("fallback_reason", &self.fallback_reason),
        ]
        .into_iter()
        .filter_map(|(key, id)| id.as_ref().map(|id| (key, id)))
        .collect()
    }

    /// The node of a measurement channel.
    pub fn measurement(&self, channel: Channel) -> &NodeSpec {
        match channel {
            Channel::Ph => &self.ph,
            Channel::Irradiance => &self.irradiance_w_m2,
            Channel::CultureTemperature => &self.culture_temperature_c,
            Channel::DissolvedOxygen => &self.dissolved_oxygen_percent,
            Channel::AirFlow => &self.air_flow_l_min,
            Channel::DilutionFlow => &self.dilution_flow_l_min,
            Channel::Co2Flow => &self.co2_flow_l_min,
        }
    }

    /// (key, entry) of every configured node the client reads or writes each tick,
    /// measurements first in [`crate::control::Channel::ALL`] order, then setpoint, heartbeat
    /// and the optional plant clock and PLC flag.
    pub fn entries(&self) -> Vec<(&'static str, &NodeSpec)> {
        // The measurements first, in `Channel::ALL` order: the reading is built from them.
        let mut out: Vec<_> = Channel::ALL
            .into_iter()
            .map(|c| (c.name(), self.measurement(c)))
            .collect();
        out.push(("co2_setpoint_l_min", &self.co2_setpoint_l_min));
        out.push(("heartbeat", &self.heartbeat));
        if let Some(c) = &self.plant_clock {
            out.push(("plant_clock", c));
        }
        if let Some(c) = &self.plc_local_control {
            out.push(("plc_local_control", c));
        }
        out
    }

    /// What each configured tag is for, by key.
    pub fn role(key: &str) -> Role {
        match key {
            "co2_setpoint_l_min" => Role::Setpoint,
            "heartbeat" => Role::Heartbeat,
            "plant_clock" => Role::PlantClock,
            "plc_local_control" => Role::PlcFlag,
            "controller_mode" | "policy_version" | "fallback_reason" => Role::StatusString,
            _ => Role::Measurement,
        }
    }
}

/// The `[field]` table as written.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldConfig {
    /// `opc.tcp://host:port/path`; the host must be one the server certificate lists.
    pub endpoint_url: String,
    /// `none` or `basic256-sha256-sign-and-encrypt`.
    pub security: Security,
    /// TOML file with `username` and `password` (owner-only permissions); absent: anonymous.
    #[serde(default)]
    pub credentials_file: Option<PathBuf>,
    /// The client's PKI directory (own certificate, generated if missing; trusted servers).
    pub pki_dir: PathBuf,
    /// Trust the server certificate on first contact (otherwise it must be in `trusted/`).
    #[serde(default)]
    pub trust_server_certs: bool,
    /// Application URI of the client (also in its certificate).
    #[serde(default = "default_application_uri")]
    pub application_uri: String,
    /// Bound on one Read, s.
    #[serde(default = "default_request_timeout_s")]
    pub read_timeout_s: f64,
    /// Bound on one Write, s.
    #[serde(default = "default_request_timeout_s")]
    pub write_timeout_s: f64,
    /// Bound on one connection attempt (endpoints, channel, session), s.
    #[serde(default = "default_connect_timeout_s")]
    pub connect_timeout_s: f64,
    /// First wait after a failed connection, s (doubles up to `backoff_max_s`).
    #[serde(default = "default_backoff_initial_s")]
    pub backoff_initial_s: f64,
    /// Longest wait between connection attempts, s; also the wait after an authentication or
    /// certificate refusal.
    #[serde(default = "default_backoff_max_s")]
    pub backoff_max_s: f64,
    /// Node ids.
    pub nodes: NodeIds,
}

fn default_application_uri() -> String {
    "urn:phagent:daemon".to_string()
}
fn default_request_timeout_s() -> f64 {
    2.0
}
fn default_connect_timeout_s() -> f64 {
    5.0
}
fn default_backoff_initial_s() -> f64 {
    0.5
}
fn default_backoff_max_s() -> f64 {
    30.0
}

/// User name and password, from the credentials file.
#[derive(Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Credentials {
    /// User name.
    pub username: String,
    /// Password.
    pub password: String,
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Credentials")
            .field("username", &self.username)
            .field("password", &"<redacted>")
            .finish()
    }
}

impl Credentials {
    /// Reads `path`; refuses a file that group or others may read (unix).
    pub fn from_path(path: &Path) -> Result<Credentials, FieldError> {
        let err = |message: String| FieldError::Credentials {
            path: path.to_path_buf(),
            message,
        };
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(path)
                .map_err(|e| err(e.to_string()))?
                .permissions()
                .mode();
            if mode & 0o077 != 0 {
                return Err(err(format!(
                    "permissions {:o} let group or others read it (chmod 600)",
                    mode & 0o777
                )));
            }
        }
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let c: Credentials = toml::from_str(&text).map_err(|e| err(e.message().to_string()))?;
        if c.username.is_empty() {
            return Err(err("username: must not be empty".to_string()));
        }
        Ok(c)
    }
}

impl FieldConfig {
    /// Every problem of the values (node id syntax too; the client parses GUID and opaque
    /// identifiers fully).
    pub fn validate(&self) -> Result<(), FieldError> {
        let mut problems = Vec::new();
        if !self.endpoint_url.starts_with("opc.tcp://") {
            problems.push(format!(
                "field.endpoint_url: value {:?} must start with opc.tcp://",
                self.endpoint_url
            ));
        }
        for (key, value) in [
            ("read_timeout_s", self.read_timeout_s),
            ("write_timeout_s", self.write_timeout_s),
            ("connect_timeout_s", self.connect_timeout_s),
            ("backoff_initial_s", self.backoff_initial_s),
            ("backoff_max_s", self.backoff_max_s),
        ] {
            if !(value.is_finite() && value > 0.0 && value <= 3600.0) {
                problems.push(format!("field.{key}: value {value} must be in (0, 3600]"));
            }
        }
        if self.backoff_max_s < self.backoff_initial_s {
            problems.push(format!(
                "field.backoff_max_s: value {} is below backoff_initial_s {}",
                self.backoff_max_s, self.backoff_initial_s
            ));
        }
        for (key, spec) in self
            .nodes
            .entries()
            .into_iter()
            .chain(self.nodes.status_entries())
        {
            if spec.id.trim().is_empty() {
                problems.push(format!("field.nodes.{key}: must not be empty"));
            } else if let Err(e) = NodeAddress::parse(&spec.id) {
                problems.push(format!("field.nodes.{key}: {e}"));
            }
            if let Some(e) = spec.scaling.problem() {
                problems.push(format!("field.nodes.{key}: {e}"));
            }
            let scaled = spec.scaling != Scaling::IDENTITY;
            let role = NodeIds::role(key);
            if scaled && !matches!(role, Role::Measurement | Role::Setpoint) {
                problems.push(format!(
                    "field.nodes.{key}: scale and offset apply to measurements and the setpoint only"
                ));
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(FieldError::Config(problems))
        }
    }

    /// Parses and validates a `[field]` table given as TOML text.
    pub fn from_toml_str(text: &str) -> Result<FieldConfig, FieldError> {
        let c: FieldConfig = toml::from_str(text)
            .map_err(|e| FieldError::Config(vec![format!("field: {}", e.message())]))?;
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> String {
        "endpoint_url = \"opc.tcp://localhost:4840/\"\nsecurity = \"none\"\npki_dir = \"pki\"\n[nodes]\nph = \"ns=2;s=a\"\nirradiance_w_m2 = \"ns=2;s=b\"\nculture_temperature_c = \"ns=2;s=c\"\ndissolved_oxygen_percent = \"ns=2;s=d\"\nair_flow_l_min = \"ns=2;s=e\"\ndilution_flow_l_min = \"ns=2;s=f\"\nco2_flow_l_min = \"ns=2;s=g\"\nco2_setpoint_l_min = \"ns=2;s=h\"\nheartbeat = \"ns=2;s=i\"\n".to_string()
    }

    fn check(text: &str, expected: &[&str]) {
        match FieldConfig::from_toml_str(text) {
            Ok(_) => assert!(expected.is_empty(), "accepted; expected {expected:?}"),
            Err(FieldError::Config(problems)) => {
                assert_eq!(problems.len(), expected.len(), "{problems:?}");
                for (p, e) in problems.iter().zip(expected) {
                    assert!(p.contains(e), "{p:?} lacks {e:?}");
                }
            }
            Err(e) => panic!("unexpected error {e}"),
        }
    }

    #[test]
    fn field_configs_are_validated_with_keys() {
        check(&base(), &[]);
        check(
            &base().replace("opc.tcp://localhost", "http://localhost"),
            &["field.endpoint_url"],
        );
        check(
            &format!("read_timeout_s = 0.0\nbackoff_max_s = 0.1\n{}", base()),
            &[
                "field.read_timeout_s: value 0",
                "field.backoff_max_s: value 0.1",
            ],
        );
        check(
            &format!("colour = 1\n{}", base()),
            &["unknown field `colour`"],
        );
        check(
            &base().replace("ns=2;s=a", ""),
            &["field.nodes.ph: must not be empty"],
        );
        check(
            &format!(
                "{}controller_mode = \" \"\npolicy_version = \"ns=2;s=v\"\n",
                base()
            ),
            &["field.nodes.controller_mode: must not be empty"],
        );
        check(
            &base()
                .replace("ns=2;s=a", "Raceway.pH_S2")
                .replace("ns=2;s=b", "ns=70000;s=b")
                .replace("ns=2;s=c", "ns=2;i=x")
                .replace("ns=2;s=d", "i=2258")
                .replace("\"ns=2;s=e\"", "{ id = \"nsu=urn:plc;s=e\", scale = 0.0 }")
                .replace("\"ns=2;s=f\"", "{ id = \"nsu=urn:plc;s=f\", scale = 0.06, offset = 1.0 }")
                .replace("\"ns=2;s=i\"", "{ id = \"ns=2;s=i\", scale = 2.0 }"),
            &[
                "field.nodes.ph: value \"Raceway.pH_S2\" is not a node id",
                "field.nodes.irradiance_w_m2: value \"ns=70000;s=b\"",
                "field.nodes.culture_temperature_c: value \"ns=2;i=x\"",
                "field.nodes.air_flow_l_min: scale 0.0 must be finite and non-zero",
                "field.nodes.heartbeat: scale and offset apply to measurements and the setpoint only",
            ],
        );
        check(
            &base().replace("\"none\"", "\"rot13\""),
            &["unknown variant"],
        );
    }

    #[test]
    fn the_documented_example_is_valid_and_matches_the_sim_plant_tags() {
        #[derive(Deserialize)]
        struct File {
            field: FieldConfig,
        }
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/phagent-field.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let file: File = toml::from_str(&text).unwrap();
        file.field.validate().unwrap();
        // By namespace URI, the sim-plant tags (its namespace is index 2).
        let by_index: String = file
            .field
            .nodes
            .to_toml_table()
            .replace("nsu=urn:phagent:sim-plant:raceway;", "ns=2;");
        assert_eq!(by_index, NodeIds::sim_plant_defaults(2).to_toml_table());
        assert_eq!(file.field.security, Security::Basic256Sha256SignAndEncrypt);
    }

    #[cfg(unix)]
    #[test]
    fn credentials_must_be_owner_only_and_complete() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("opcua.toml");
        std::fs::write(&path, "username = \"operator\"\npassword = \"x\"\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = Credentials::from_path(&path).unwrap_err().to_string();
        assert!(e.contains("permissions 644"), "{e}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        let c = Credentials::from_path(&path).unwrap();
        assert_eq!(c.username, "operator");
        assert!(!format!("{c:?}").contains("\"x\""), "password redacted");
        std::fs::write(&path, "username = \"operator\"\n").unwrap();
        let e = Credentials::from_path(&path).unwrap_err().to_string();
        assert!(e.contains("password"), "{e}");
    }
}

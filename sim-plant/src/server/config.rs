//! The `sim-plant serve --config FILE` file: which plant to run, how its clock runs, where the
//! OPC UA server listens, its endpoints, users, PKI directory, the node id of every tag and
//! the fault schedule (`[[faults]]`, see [`super::faults`]).
//!
//! The raw TOML ([`ServeConfigFile`], `deny_unknown_fields`) is validated into a [`ServeConfig`]
//! with every problem reported at once, each naming its key. `config/sim-plant.toml` documents
//! every key.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config_file::Settings;
use crate::scenario::Scenario;
use crate::sim::SimConfig;

use super::faults::{validate_schedule, FaultSection, ScheduledFault};
use super::tags::TagIds;

/// Errors of reading a serve config.
#[derive(Debug, thiserror::Error)]
pub enum ServeConfigError {
    /// The file cannot be read.
    #[error("config file {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        message: String,
    },
    /// The file is not valid TOML for this schema.
    #[error("config file {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message (with the key).
        message: String,
    },
    /// Values are invalid (every problem, with its key path).
    #[error("config file {path}: {}", .problems.join("; "))]
    Invalid {
        /// The file.
        path: String,
        /// Every problem, `key: value ... reason`.
        problems: Vec<String>,
    },
}

/// The raw file, as written.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfigFile {
    /// `[plant]`: the simulated plant.
    pub plant: PlantSection,
    /// `[time]`: how plant time advances.
    pub time: TimeSection,
    /// `[server]`: network, application identity, PKI.
    pub server: ServerSection,
    /// `[[endpoints]]`: security policy and the users each endpoint accepts.
    pub endpoints: Vec<EndpointSection>,
    /// `[[users]]`: user name / password accounts.
    pub users: Vec<UserSection>,
    /// `[tags]`: string identifiers of the tags in the plant namespace.
    pub tags: TagIds,
    /// `[[faults]]`: the fault schedule.
    pub faults: Vec<FaultSection>,
}

/// `[plant]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantSection {
    /// Scenario name (`sim-plant scenarios`).
    pub scenario: String,
    /// Seed of every random stream.
    pub seed: u64,
    /// Evaluated days (default: the scenario's).
    pub days: Option<u32>,
    /// Warm-up days before the scenario start.
    pub warm_up_days: u32,
    /// Optional settings TOML (plant parameters, `[plc]`, `[sensors]`, `[actuators]`), relative
    /// to the config file's directory.
    pub settings: Option<PathBuf>,
}

impl Default for PlantSection {
    fn default() -> Self {
        PlantSection {
            scenario: "november-15".to_string(),
            seed: 1,
            days: None,
            warm_up_days: 1,
            settings: None,
        }
    }
}

/// How plant time advances.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TimeModeName {
    /// One plant second per wall second.
    Realtime,
    /// `scale` plant seconds per wall second.
    Scaled,
    /// One sampling period each time the heartbeat changes.
    Lockstep,
}

/// `[time]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimeSection {
    /// `realtime`, `scaled` or `lockstep`.
    pub mode: TimeModeName,
    /// Plant seconds per wall second in `scaled` mode.
    pub scale: f64,
    /// Plant seconds advanced per heartbeat change in `lockstep` mode.
    pub tick_period_s: u32,
}

impl Default for TimeSection {
    fn default() -> Self {
        TimeSection {
            mode: TimeModeName::Realtime,
            scale: 1.0,
            tick_period_s: 10,
        }
    }
}

/// `[server]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerSection {
    /// IP address the listener binds.
    pub bind_address: String,
    /// Host name in the endpoint URLs (must be one the server certificate lists).
    pub host_name: String,
    /// TCP port; 0 picks a free one.
    pub port: u16,
    /// OPC UA application name.
    pub application_name: String,
    /// OPC UA application URI (also in the generated certificate).
    pub application_uri: String,
    /// Namespace URI of the plant tags.
    pub namespace_uri: String,
    /// PKI directory (own certificate and key, trusted/rejected client certificates); created
    /// with a generated self-signed certificate when empty. Relative to the config file.
    pub pki_dir: PathBuf,
    /// Trust every client certificate (test rigs only).
    pub trust_client_certs: bool,
    /// Serve the tags in the types a PLC has: measurements and the setpoint as Float (REAL),
    /// the heartbeat as Int16 (INT); a Write must come in that type (`BadTypeMismatch`
    /// otherwise), as a PLC's server answers.
    pub plc_types: bool,
}

impl Default for ServerSection {
    fn default() -> Self {
        ServerSection {
            bind_address: "127.0.0.1".to_string(),
            host_name: "localhost".to_string(),
            port: 4840,
            application_name: "sim-plant".to_string(),
            application_uri: "urn:phagent:sim-plant".to_string(),
            namespace_uri: super::tags::DEFAULT_NAMESPACE_URI.to_string(),
            pki_dir: PathBuf::from("pki/sim-plant"),
            trust_client_certs: false,
            plc_types: false,
        }
    }
}

/// Security of one endpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EndpointSecurity {
    /// No signing, no encryption.
    None,
    /// Basic256Sha256, messages signed and encrypted.
    Basic256Sha256SignAndEncrypt,
}

/// `[[endpoints]]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EndpointSection {
    /// `none` or `basic256-sha256-sign-and-encrypt`.
    pub security: EndpointSecurity,
    /// Whether anonymous sessions are accepted on it.
    #[serde(default)]
    pub anonymous: bool,
    /// Names of the `[[users]]` accepted on it.
    #[serde(default)]
    pub users: Vec<String>,
}

/// `[[users]]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UserSection {
    /// User name.
    pub name: String,
    /// Password.
    pub password: String,
}

/// How plant time advances (validated).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TimeMode {
    /// One plant second per wall second.
    Realtime,
    /// `factor` plant seconds per wall second.
    Scaled {
        /// Plant seconds per wall second.
        factor: f64,
    },
    /// The plant advances `tick_period_s` each time the heartbeat changes.
    Lockstep {
        /// Plant seconds per heartbeat change.
        tick_period_s: u32,
    },
}

/// One endpoint (validated).
#[derive(Clone, Debug, PartialEq)]
pub struct EndpointConfig {
    /// Its security.
    pub security: EndpointSecurity,
    /// Anonymous accepted.
    pub anonymous: bool,
    /// Accepted user names.
    pub users: Vec<String>,
}

/// A validated serve config.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    /// The simulation to build.
    pub sim: SimConfig,
    /// The clock.
    pub time: TimeMode,
    /// Listener address.
    pub bind_address: std::net::IpAddr,
    /// Host name of the endpoint URLs.
    pub host_name: String,
    /// TCP port (0: any free one).
    pub port: u16,
    /// Application name.
    pub application_name: String,
    /// Application URI.
    pub application_uri: String,
    /// Namespace URI of the tags.
    pub namespace_uri: String,
    /// PKI directory (absolute or relative to the working directory).
    pub pki_dir: PathBuf,
    /// Trust every client certificate.
    pub trust_client_certs: bool,
    /// Serve PLC types (Float, Int16) instead of Double and UInt64.
    pub plc_types: bool,
    /// The endpoints.
    pub endpoints: Vec<EndpointConfig>,
    /// User name → password.
    pub users: Vec<(String, String)>,
    /// Identifier of every tag.
    pub tags: TagIds,
    /// The fault schedule, in file order.
    pub faults: Vec<ScheduledFault>,
}

impl ServeConfig {
    /// Reads and validates `path`; relative paths inside are resolved against its directory.
    pub fn from_path(path: &Path) -> Result<ServeConfig, ServeConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ServeConfigError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        ServeConfig::from_toml_str(&text, &path.display().to_string(), base)
    }

    /// Parses and validates TOML `text` (`origin` names it in errors; `base` resolves relative
    /// paths).
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        base: &Path,
    ) -> Result<ServeConfig, ServeConfigError> {
        let raw: ServeConfigFile = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .and_then(|span| text.get(..span.start))
                .map_or(0, |before| before.matches('\n').count() + 1);
            let source = text
                .lines()
                .nth(line.saturating_sub(1))
                .unwrap_or("")
                .trim();
            ServeConfigError::Parse {
                path: origin.to_string(),
                message: format!("line {line} ({source}): {}", e.message()),
            }
        })?;
        raw.validate(base)
            .map_err(|problems| ServeConfigError::Invalid {
                path: origin.to_string(),
                problems,
            })
    }
}

impl ServeConfigFile {
    /// Validates into a [`ServeConfig`], every problem at once.
    pub fn validate(self, base: &Path) -> Result<ServeConfig, Vec<String>> {
        let mut problems = Vec::new();
        let scenario = match Scenario::by_name(&self.plant.scenario) {
            Ok(s) => Some(s),
            Err(e) => {
                problems.push(format!("plant.scenario: {e}"));
                None
            }
        };
        let settings = match &self.plant.settings {
            Some(p) => match Settings::from_path(&base.join(p)) {
                Ok(s) => Some(s),
                Err(e) => {
                    problems.push(format!("plant.settings: {e}"));
                    None
                }
            },
            None => Some(Settings::default()),
        };
        if self.plant.days == Some(0) {
            problems.push("plant.days: value 0 must be at least 1".to_string());
        }
        let time = match self.time.mode {
            TimeModeName::Realtime => TimeMode::Realtime,
            TimeModeName::Scaled => {
                if !(self.time.scale.is_finite() && self.time.scale > 0.0 && self.time.scale <= 1e4)
                {
                    problems.push(format!(
                        "time.scale: value {} must be in (0, 10000]",
                        self.time.scale
                    ));
                }
                TimeMode::Scaled {
                    factor: self.time.scale,
                }
            }
            TimeModeName::Lockstep => {
                if self.time.tick_period_s == 0 || self.time.tick_period_s > 3600 {
                    problems.push(format!(
                        "time.tick_period_s: value {} must be in [1, 3600]",
                        self.time.tick_period_s
                    ));
                }
                TimeMode::Lockstep {
                    tick_period_s: self.time.tick_period_s,
                }
            }
        };
        let bind_address = match self.server.bind_address.parse() {
            Ok(a) => Some(a),
            Err(_) => {
                problems.push(format!(
                    "server.bind_address: value {:?} is not an IP address",
                    self.server.bind_address
                ));
                None
            }
        };
        for (key, value) in [
            ("server.host_name", &self.server.host_name),
            ("server.application_name", &self.server.application_name),
            ("server.application_uri", &self.server.application_uri),
            ("server.namespace_uri", &self.server.namespace_uri),
        ] {
            if value.trim().is_empty() {
                problems.push(format!("{key}: must not be empty"));
            }
        }
        let mut user_names = BTreeSet::new();
        for (i, u) in self.users.iter().enumerate() {
            if u.name.is_empty() {
                problems.push(format!("users[{i}].name: must not be empty"));
            }
            if u.name == "anonymous" {
                problems.push(format!("users[{i}].name: value \"anonymous\" is reserved"));
            }
            if u.password.is_empty() {
                problems.push(format!("users[{i}].password: must not be empty"));
            }
            if !user_names.insert(u.name.clone()) {
                problems.push(format!("users[{i}].name: value {:?} is duplicated", u.name));
            }
        }
        if self.endpoints.is_empty() {
            problems.push("endpoints: at least one endpoint is needed".to_string());
        }
        let mut securities = BTreeSet::new();
        for (i, e) in self.endpoints.iter().enumerate() {
            if !securities.insert(e.security) {
                problems.push(format!(
                    "endpoints[{i}].security: value {:?} is duplicated",
                    e.security
                ));
            }
            if !e.anonymous && e.users.is_empty() {
                problems.push(format!(
                    "endpoints[{i}]: accepts nobody (anonymous = false and no users)"
                ));
            }
            for u in &e.users {
                if !user_names.contains(u) {
                    problems.push(format!(
                        "endpoints[{i}].users: user {u:?} is not in [[users]]"
                    ));
                }
            }
        }
        problems.extend(self.tags.validate());
        let sensors = settings
            .as_ref()
            .map_or_else(Default::default, |s| s.sensors);
        let faults = validate_schedule(&self.faults, &sensors).unwrap_or_else(|p| {
            problems.extend(p);
            Vec::new()
        });
        let pki_dir = base.join(&self.server.pki_dir);
        match (problems.is_empty(), scenario, settings, bind_address) {
            (true, Some(scenario), Some(settings), Some(bind_address)) => {
                let mut sim = SimConfig::new(scenario, settings.params);
                sim.seed = self.plant.seed;
                if let Some(days) = self.plant.days {
                    sim.days = days;
                }
                sim.warm_up_days = self.plant.warm_up_days;
                sim.plc = settings.plc;
                sim.sensors = settings.sensors;
                sim.actuators = settings.actuators;
                Ok(ServeConfig {
                    sim,
                    time,
                    bind_address,
                    host_name: self.server.host_name,
                    port: self.server.port,
                    application_name: self.server.application_name,
                    application_uri: self.server.application_uri,
                    namespace_uri: self.server.namespace_uri,
                    pki_dir,
                    trust_client_certs: self.server.trust_client_certs,
                    plc_types: self.server.plc_types,
                    endpoints: self
                        .endpoints
                        .into_iter()
                        .map(|e| EndpointConfig {
                            security: e.security,
                            anonymous: e.anonymous,
                            users: e.users,
                        })
                        .collect(),
                    users: self
                        .users
                        .into_iter()
                        .map(|u| (u.name, u.password))
                        .collect(),
                    tags: self.tags,
                    faults,
                })
            }
            _ => Err(problems),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(text: &str, expected: &[&str]) {
        let got = ServeConfig::from_toml_str(text, "t.toml", Path::new("."));
        match got {
            Ok(_) => assert!(expected.is_empty(), "accepted, expected {expected:?}"),
            Err(ServeConfigError::Invalid { problems, .. }) => {
                assert_eq!(problems.len(), expected.len(), "{problems:?}");
                for (p, e) in problems.iter().zip(expected) {
                    assert!(p.contains(e), "{p:?} lacks {e:?}");
                }
            }
            Err(e) => assert!(
                expected.len() == 1 && e.to_string().contains(expected[0]),
                "{e}"
            ),
        }
    }

    const MINIMAL: &str = "[[endpoints]]\nsecurity = \"none\"\nanonymous = true\n";

    #[test]
    fn configs_are_validated_with_every_problem_and_its_key() {
        check(MINIMAL, &[]);
        check("", &["endpoints: at least one endpoint"]);
        check(
            "[plant]\nscenario = \"mars\"\n",
            &[
                "plant.scenario: scenario \"mars\"",
                "endpoints: at least one",
            ],
        );
        check(
            &format!("{MINIMAL}[time]\nmode = \"warp\"\n"),
            &["unknown variant `warp`"],
        );
        check(
            &format!("{MINIMAL}[plant]\nscenario = \"mars\"\ndays = 0\n[time]\nmode = \"scaled\"\nscale = -1.0\n"),
            &["plant.scenario", "plant.days: value 0", "time.scale: value -1"],
        );
        check(
            "[[endpoints]]\nsecurity = \"basic256-sha256-sign-and-encrypt\"\nusers = [\"bob\"]\n",
            &["endpoints[0].users: user \"bob\""],
        );
        check(
            "[[endpoints]]\nsecurity = \"none\"\n",
            &["endpoints[0]: accepts nobody"],
        );
        check(&format!("{MINIMAL}[server]\nport = 70000\n"), &["port"]);
        check(
            &format!("{MINIMAL}[server]\nbind_address = \"here\"\n"),
            &["server.bind_address: value \"here\""],
        );
        check(
            &format!("{MINIMAL}[tags]\nph_s2 = \"\"\n"),
            &["tags.ph_s2: must not be empty"],
        );
        check(
            &format!("{MINIMAL}[tags]\nph_s1 = \"Raceway.pH_S2\"\n"),
            &["duplicated"],
        );
        check(
            &format!("{MINIMAL}colour = 1\n"),
            &["unknown field `colour`"],
        );
        check(
            &format!("{MINIMAL}[time]\nscale = 0.0\nmode = \"scaled\"\n[[faults]]\nat_s = 1\nkind = \"hang\"\n"),
            &["time.scale: value 0", "faults[0].duration_s: required by kind \"hang\""],
        );
        check(
            &format!("{MINIMAL}[[faults]]\nat_s = 1\nkind = \"flood\"\n"),
            &["unknown variant `flood`"],
        );
    }

    #[test]
    fn the_shipped_config_is_valid_and_lockstep() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sim-plant.toml");
        let config = ServeConfig::from_path(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(config.endpoints.len(), 2);
        assert!(matches!(
            config.time,
            TimeMode::Lockstep { tick_period_s: 10 }
        ));
        assert!(config.faults.is_empty(), "the shipped rig injects no fault");
    }
}

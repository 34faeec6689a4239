//! The daemon's configuration file (`config/phagent.toml` documents every key).
//!
//! Each top-level table is deserialised on its own through `serde_path_to_error`, so one run
//! reports an unknown table, the first bad key of every table (with its full key path) and then
//! every range problem of the tables that parsed: all errors at once, each naming its key.
//! Relative paths are resolved against the directory of the config file.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::actuator::ActuatorConfig;
use crate::agent::gate::GateConfig;
use crate::control::{Channel, ControlConfig, ControlError, Primary};
use crate::field::FieldConfig;

/// Every problem found in a config file, one per line, each naming its key.
#[derive(Debug, thiserror::Error)]
#[error("config {}: {} problem(s):\n  {}", path.display(), problems.len(), problems.join("\n  "))]
pub struct ConfigError {
    /// The file.
    pub path: PathBuf,
    /// The problems, each starting with the key path.
    pub problems: Vec<String>,
}

/// `[paths]`: where the daemon keeps what it owns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathsConfig {
    /// State directory: `historian.sqlite`, `policies/`, `status.json`, nightly work files.
    pub state_dir: PathBuf,
    /// Log directory: the daily-rolled JSON audit log `audit.jsonl.YYYY-MM-DD`.
    pub log_dir: PathBuf,
}

/// Which clock stamps a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockSource {
    /// The plant clock tag (`field.nodes.plant_clock`); the system clock when it is bad.
    PlantTag,
    /// The system clock.
    System,
}

/// The plant's civil time zone (for the time of day of the observation and the nightly job).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantTimeZone {
    /// Central European time with the EU summer-time rule (the plant in Almería).
    EuropeMadrid,
    /// UTC.
    Utc,
}

impl PlantTimeZone {
    /// Local time − UTC at `utc`, s.
    pub fn utc_offset_s(self, utc: chrono::DateTime<chrono::Utc>) -> i32 {
        match self {
            PlantTimeZone::EuropeMadrid => sim_plant::clock::madrid_offset_hours(&utc) * 3600,
            PlantTimeZone::Utc => 0,
        }
    }
}

/// `[loop]`: pacing and clocks of the control loop (the period itself is
/// `control.tick_period_s`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopConfig {
    /// Wall seconds between ticks; absent: `control.tick_period_s`. Shorter only against a
    /// simulator in lockstep time, where the plant advances one period per heartbeat.
    pub wall_period_s: Option<f64>,
    /// Clock of the tick time.
    pub clock: ClockSource,
    /// The plant's time zone.
    pub time_zone: PlantTimeZone,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            wall_period_s: None,
            clock: ClockSource::PlantTag,
            time_zone: PlantTimeZone::EuropeMadrid,
        }
    }
}

/// `[agent]`: the learned controller.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// A trained artifact directory imported into the policy store when the store has no
    /// current policy (it goes through the validation gate like any candidate).
    pub initial_policy: Option<PathBuf>,
    /// Historical transitions (`phagent-transitions v2`): the first filling of the nightly
    /// replay buffer and its protected share.
    pub historical_dataset: Option<PathBuf>,
}

/// `[nightly]`: the nightly fine-tuning job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NightlyConfig {
    /// Whether the job runs.
    pub enabled: bool,
    /// Local plant time of the job, `HH:MM`.
    pub at_local: String,
    /// Fine-tuning epochs.
    pub epochs: usize,
    /// Gradient steps of one fine-tuning epoch (a night's budget is `epochs` × this; a first
    /// training keeps its preset's own).
    pub steps_per_epoch: usize,
    /// Adam learning rate of actor and critics for fine-tuning; absent: the policy's own.
    pub learning_rate: Option<f64>,
    /// Gradient steps per epoch of the first offline training; absent: the preset's.
    pub train_steps_per_epoch: Option<usize>,
    /// Epochs of the first offline training, when there is no policy yet; absent: the preset's.
    pub train_epochs: Option<usize>,
    /// Hyperparameter preset of the first offline training.
    pub train_preset: String,
    /// A training config file (`--train-config` of the children): its keys override the
    /// parent's hyperparameters at every fine-tune, and `train_preset` at the first training
    /// (its own `preset` key, if any, then wins there).
    pub train_config: Option<PathBuf>,
    /// With no policy yet, train the first one from the logged operation.
    pub train_when_no_policy: bool,
    /// Days of the plant's own transitions in the night's buffer, rebuilt from the historian
    /// every night (`recent_days`, its earlier name, is read too).
    #[serde(alias = "recent_days")]
    pub buffer_days: u32,
    /// Seed of the job's random draws (the night's date is added to it).
    pub seed: u64,
    /// Wall-time limit of the training child, s; past it the child is killed.
    pub time_limit_s: f64,
    /// Resident-memory limit of the training child, MiB; past it the child is killed.
    pub memory_limit_mib: u64,
    /// Free space the state directory's filesystem must have for a job to start, MiB.
    pub min_free_mib: u64,
    /// The gate's thresholds.
    pub gate: GateConfig,
    /// The gate's offline cost check: one simulated day of the plant model (a digital twin) per
    /// policy, cost IAE + `cce_weight`·CCE. Scenario name (`sim-plant scenarios`).
    pub check_scenario: String,
    /// Seed of the check day.
    pub check_seed: u64,
    /// Weight of CCE in the check's cost.
    pub check_cce_weight: f64,
    /// Where the check day runs: `twin` (the plant's twin from the historian's newest days) or
    /// `model` (`check_scenario` on the nominal model).
    pub check: crate::nightly::CheckPlant,
    /// Days of the historian the twin is estimated from.
    pub twin_days: u32,
}

impl Default for NightlyConfig {
    fn default() -> Self {
        NightlyConfig {
            enabled: true,
            at_local: "23:59".to_string(),
            epochs: crate::nightly::DEFAULT_EPOCHS,
            steps_per_epoch: crate::nightly::DEFAULT_STEPS_PER_EPOCH,
            learning_rate: None,
            train_steps_per_epoch: None,
            train_epochs: None,
            train_preset: "residual".to_string(),
            train_config: None,
            train_when_no_policy: true,
            buffer_days: crate::nightly::DEFAULT_BUFFER_DAYS,
            seed: 1,
            time_limit_s: 1800.0,
            memory_limit_mib: 4096,
            min_free_mib: 256,
            gate: GateConfig::default(),
            check_scenario: "april-15".to_string(),
            check_seed: 19,
            check_cce_weight: 1.0,
            check: crate::nightly::CheckPlant::Twin,
            twin_days: crate::twin::DEFAULT_TWIN_DAYS,
        }
    }
}

impl NightlyConfig {
    /// The job's local time as seconds of the day.
    pub fn at_local_seconds(&self) -> Result<u32, String> {
        parse_hh_mm(&self.at_local)
    }

    /// The job's local time as seconds of the day, of a config that passed its validation
    /// ([`DaemonConfig::from_path`] refuses a bad `at_local`, so the default's 23:59 never
    /// stands in for one in a running daemon or a command).
    pub fn night_at_s(&self) -> u32 {
        self.at_local_seconds()
            .unwrap_or(crate::closed_loop::NIGHTLY_LOCAL_SECONDS_OF_DAY as u32)
    }

    /// What the nightly cycle runs with.
    pub fn settings(&self) -> crate::nightly::NightlySettings {
        crate::nightly::NightlySettings {
            epochs: self.epochs,
            steps_per_epoch: self.steps_per_epoch,
            learning_rate: self.learning_rate,
            buffer_days: self.buffer_days,
            seed: self.seed,
            gate: self.gate,
        }
    }
}

fn parse_hh_mm(text: &str) -> Result<u32, String> {
    let bad = || format!("value {text:?} is not a time HH:MM");
    let (h, m) = text.split_once(':').ok_or_else(bad)?;
    let h: u32 = h.parse().map_err(|_| bad())?;
    let m: u32 = m.parse().map_err(|_| bad())?;
    if h > 23 || m > 59 {
        return Err(bad());
    }
    Ok(h * 3600 + m * 60)
}

/// `[log]`: logging.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    /// Filter of the stderr and audit logs (`tracing_subscriber::EnvFilter` syntax).
    pub level: String,
    /// Write the JSON audit log into `paths.log_dir`.
    pub audit_file: bool,
}

impl Default for LogConfig {
    fn default() -> Self {
        LogConfig {
            level: "info".to_string(),
            audit_file: true,
        }
    }
}

/// The validated configuration of `phagent run`.
#[derive(Clone, Debug, PartialEq)]
pub struct DaemonConfig {
    /// Where it came from.
    pub source: PathBuf,
    /// `[paths]`.
    pub paths: PathsConfig,
    /// `[loop]`.
    pub loop_: LoopConfig,
    /// `[control]`.
    pub control: ControlConfig,
    /// `[agent]`.
    pub agent: AgentConfig,
    /// `[nightly]`.
    pub nightly: NightlyConfig,
    /// `[field]`.
    pub field: FieldConfig,
    /// `[log]`.
    pub log: LogConfig,
    /// `[actuator]`.
    pub actuator: ActuatorConfig,
}

const TABLES: [&str; 8] = [
    "paths", "loop", "control", "agent", "nightly", "field", "log", "actuator",
];

/// Deserialises the table `name` of `table` (empty when absent). When it does not, every key
/// that stands in the way is reported on its own line with its full path: the first problem
/// is taken out and the table tried again, so one type error does not hide the table's others.
fn section<T: DeserializeOwned>(
    table: &toml::Table,
    name: &str,
    problems: &mut Vec<String>,
) -> Option<T> {
    let mut value = table
        .get(name)
        .cloned()
        .unwrap_or_else(|| toml::Value::Table(toml::Table::new()));
    // Each pass removes one key; a table has far fewer keys than this.
    for _ in 0..256 {
        match serde_path_to_error::deserialize::<_, T>(value.clone()) {
            Ok(v) => {
                // The table is refused as a whole once any of its keys was.
                return (!problems.iter().any(|p| in_table(p, name))).then_some(v);
            }
            Err(e) => {
                let inner = e.path().to_string();
                let key = if inner == "." || inner.is_empty() {
                    name.to_string()
                } else {
                    format!("{name}.{inner}")
                };
                problems.push(format!("{key}: {}", e.inner()));
                let segments: Vec<String> = e
                    .path()
                    .iter()
                    .map(|s| s.to_string())
                    .filter(|s| !s.is_empty())
                    .collect();
                if !remove_key(&mut value, &segments) {
                    return None;
                }
            }
        }
    }
    None
}

/// Whether `problem` is about a key of the table `name`.
fn in_table(problem: &str, name: &str) -> bool {
    problem
        .strip_prefix(name)
        .is_some_and(|rest| rest.starts_with(':') || rest.starts_with('.'))
}

/// Removes the key at `path` (table keys; array indices as numbers) from `value`; false when
/// there is nothing there to remove (a missing key, a problem of the table as a whole).
fn remove_key(value: &mut toml::Value, path: &[String]) -> bool {
    let Some((last, parents)) = path.split_last() else {
        return false;
    };
    let mut current = value;
    for segment in parents {
        current = match current {
            toml::Value::Table(t) => match t.get_mut(segment) {
                Some(v) => v,
                None => return false,
            },
            toml::Value::Array(a) => match segment.parse::<usize>().ok().and_then(|i| a.get_mut(i))
            {
                Some(v) => v,
                None => return false,
            },
            _ => return false,
        };
    }
    match current {
        toml::Value::Table(t) => t.remove(last).is_some(),
        toml::Value::Array(a) => match last.parse::<usize>() {
            Ok(i) if i < a.len() => {
                a.remove(i);
                true
            }
            _ => false,
        },
        _ => false,
    }
}

/// Reads `path` as UTF-8; a byte sequence that is not is named by line and byte.
fn read_text(path: &Path) -> Result<String, String> {
    let bytes = std::fs::read(path).map_err(|e| {
        if path.is_dir() {
            "cannot be read: is a directory".to_string()
        } else {
            format!("cannot be read: {e}")
        }
    })?;
    String::from_utf8(bytes).map_err(|e| {
        let valid = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line = 1 + valid.iter().filter(|&&b| b == b'\n').count();
        let line_start = valid.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        format!(
            "not UTF-8: line {line}, byte {} of the line (byte {} of the file)",
            valid.len() - line_start + 1,
            valid.len() + 1
        )
    })
}

impl DaemonConfig {
    /// Reads and validates `path`.
    pub fn from_path(path: &Path) -> Result<DaemonConfig, ConfigError> {
        let text = read_text(path).map_err(|problem| ConfigError {
            path: path.to_owned(),
            problems: vec![problem],
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        DaemonConfig::from_toml_str(&text, path, base)
    }

    /// Parses and validates `text` (named `source` in errors; relative paths against `base`).
    pub fn from_toml_str(
        text: &str,
        source: &Path,
        base: &Path,
    ) -> Result<DaemonConfig, ConfigError> {
        let fail = |problems| ConfigError {
            path: source.to_owned(),
            problems,
        };
        let table: toml::Table = toml::from_str(text).map_err(|e| {
            fail(vec![format!(
                "not valid TOML: {}",
                e.to_string().replace('\n', " ")
            )])
        })?;
        let mut problems: Vec<String> = table
            .keys()
            .filter(|k| !TABLES.contains(&k.as_str()))
            .map(|k| format!("{k}: unknown table (known: {})", TABLES.join(", ")))
            .collect();
        let paths: Option<PathsConfig> = match table.get("paths") {
            Some(_) => section(&table, "paths", &mut problems),
            None => {
                problems.push("paths: missing table (state_dir, log_dir)".to_string());
                None
            }
        };
        let loop_: Option<LoopConfig> = section(&table, "loop", &mut problems);
        let control: Option<ControlConfig> = section(&table, "control", &mut problems);
        let agent: Option<AgentConfig> = section(&table, "agent", &mut problems);
        let nightly: Option<NightlyConfig> = section(&table, "nightly", &mut problems);
        let log: Option<LogConfig> = section(&table, "log", &mut problems);
        let actuator: Option<ActuatorConfig> = section(&table, "actuator", &mut problems);
        let field: Option<FieldConfig> = match table.get("field") {
            Some(_) => section(&table, "field", &mut problems),
            None => {
                problems.push("field: missing table (endpoint_url, security, nodes, ...)".into());
                None
            }
        };
        // Range and consistency checks of every table that parsed, even if another did not.
        if let Some(c) = &control {
            problems.extend(control_problems(c));
        }
        if let Some(a) = &actuator {
            problems.extend(a.problems());
        }
        if let Some(f) = &field {
            match f.validate() {
                Ok(()) => {}
                // One problem per key, each starting with its key path.
                Err(crate::field::FieldError::Config(each)) => problems.extend(each),
                Err(e) => problems.push(format!("field: {e}")),
            }
        }
        if let Some(l) = &loop_ {
            let tick_period_s =
                control.map_or(ControlConfig::default().tick_period_s, |c| c.tick_period_s);
            problems.extend(loop_problems(l, tick_period_s, field.as_ref()));
        }
        if let Some(n) = &nightly {
            problems.extend(nightly_problems(n));
        }
        if let Some(l) = &log {
            if let Err(e) = l.level.parse::<tracing_subscriber::EnvFilter>() {
                problems.push(format!("log.level: value {:?}: {e}", l.level));
            }
        }
        let (
            Some(paths),
            Some(loop_),
            Some(control),
            Some(agent),
            Some(nightly),
            Some(log),
            Some(field),
            Some(actuator),
        ) = (paths, loop_, control, agent, nightly, log, field, actuator)
        else {
            return Err(fail(problems));
        };
        let mut config = DaemonConfig {
            source: source.to_owned(),
            paths,
            loop_,
            control,
            agent,
            nightly,
            field,
            log,
            actuator,
        };
        config.resolve_paths(base);
        problems.extend(agent_problems(&config.agent));
        problems.extend(train_config_problems(&config.nightly));
        problems.extend(credentials_problems(&config.field));
        if problems.is_empty() {
            Ok(config)
        } else {
            Err(fail(problems))
        }
    }

    fn resolve_paths(&mut self, base: &Path) {
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        fix(&mut self.paths.state_dir);
        fix(&mut self.paths.log_dir);
        fix(&mut self.field.pki_dir);
        if let Some(p) = self.field.credentials_file.as_mut() {
            fix(p);
        }
        if let Some(p) = self.agent.initial_policy.as_mut() {
            fix(p);
        }
        if let Some(p) = self.agent.historical_dataset.as_mut() {
            fix(p);
        }
        if let Some(p) = self.nightly.train_config.as_mut() {
            fix(p);
        }
    }

    /// Whether the learned controller is wanted (`control.primary = "agent"`).
    pub fn agent_wanted(&self) -> bool {
        self.control.primary == Primary::Agent
    }

    /// Wall time between ticks, s.
    pub fn wall_period_s(&self) -> f64 {
        self.loop_
            .wall_period_s
            .unwrap_or(self.control.tick_period_s)
    }

    /// What a reload may change while running: the control settings (applied at the next idle
    /// tick), the nightly settings and the log filter. Anything else needs a restart; this
    /// names what differs.
    pub fn restart_needed_for(&self, new: &DaemonConfig) -> Vec<&'static str> {
        let mut keys = Vec::new();
        if self.paths != new.paths {
            keys.push("paths");
        }
        if self.field != new.field {
            keys.push("field");
        }
        if self.loop_ != new.loop_ {
            keys.push("loop");
        }
        if self.agent != new.agent {
            keys.push("agent");
        }
        if self.log != new.log {
            keys.push("log");
        }
        if self.actuator != new.actuator {
            keys.push("actuator");
        }
        if self.control.tick_period_s != new.control.tick_period_s {
            keys.push("control.tick_period_s");
        }
        keys
    }
}

/// The control table's own range problems under their full key paths, then what only the
/// daemon's loop needs: a tick period it can keep, a setpoint a valid reading can reach.
fn control_problems(c: &ControlConfig) -> Vec<String> {
    let mut p: Vec<String> = match c.validate() {
        Ok(()) => Vec::new(),
        Err(ControlError::InvalidConfig(each)) => {
            each.into_iter().map(|e| format!("control.{e}")).collect()
        }
    };
    let tick = c.tick_period_s;
    if tick.is_finite() && tick > 0.0 && !(1.0..=600.0).contains(&tick) {
        p.push(format!(
            "control.tick_period_s: value {tick:?} must be in [1, 600] s for the daemon's loop"
        ));
    }
    let ph = c.validity.limits(Channel::Ph);
    let sp = c.setpoint_ph;
    if sp.is_finite() && ph.min < ph.max && !(ph.min < sp && sp < ph.max) {
        p.push(format!(
            "control.setpoint_ph: value {sp:?} must be inside the pH validity range (control.validity.ph: [{:?}, {:?}]): no valid reading could reach it",
            ph.min, ph.max
        ));
    }
    p
}

fn loop_problems(l: &LoopConfig, tick_period_s: f64, field: Option<&FieldConfig>) -> Vec<String> {
    let mut p = Vec::new();
    if let Some(w) = l.wall_period_s {
        if !(w.is_finite() && w >= 0.0 && w <= tick_period_s) {
            p.push(format!(
                "loop.wall_period_s: value {w:?} must be in [0, control.tick_period_s = {tick_period_s:?}]"
            ));
        }
    }
    if l.clock == ClockSource::PlantTag && field.is_some_and(|f| f.nodes.plant_clock.is_none()) {
        p.push(
            "loop.clock: value \"plant-tag\" needs field.nodes.plant_clock (or use \"system\")"
                .to_string(),
        );
    }
    p
}

fn nightly_problems(n: &NightlyConfig) -> Vec<String> {
    let mut p = Vec::new();
    if let Err(e) = n.at_local_seconds() {
        p.push(format!("nightly.at_local: {e}"));
    }
    for (key, value) in [
        ("epochs", Some(n.epochs)),
        ("steps_per_epoch", Some(n.steps_per_epoch)),
        ("train_epochs", n.train_epochs),
        ("train_steps_per_epoch", n.train_steps_per_epoch),
    ] {
        if value == Some(0) {
            p.push(format!("nightly.{key}: value 0 must be at least 1"));
        }
    }
    if let Some(lr) = n
        .learning_rate
        .filter(|lr| !(lr.is_finite() && *lr > 0.0 && *lr <= 10.0))
    {
        p.push(format!(
            "nightly.learning_rate: value {lr:?} must be in (0, 10]"
        ));
    }
    if let Err(e) = crate::training::parse_preset(&n.train_preset) {
        p.push(format!(
            "nightly.train_preset: value {:?}: {e}",
            n.train_preset
        ));
    }
    if n.buffer_days == 0 || n.buffer_days > 60 {
        p.push(format!(
            "nightly.buffer_days: value {:?} must be in [1, 60]",
            n.buffer_days
        ));
    }
    if !(n.time_limit_s.is_finite() && n.time_limit_s >= 1.0) {
        p.push(format!(
            "nightly.time_limit_s: value {:?} must be at least 1",
            n.time_limit_s
        ));
    }
    if n.memory_limit_mib < 64 {
        p.push(format!(
            "nightly.memory_limit_mib: value {:?} must be at least 64",
            n.memory_limit_mib
        ));
    }
    let g = n.gate;
    if !(g.max_mean_deviation_l_min.is_finite() && g.max_mean_deviation_l_min > 0.0) {
        p.push(format!(
            "nightly.gate.max_mean_deviation_l_min: value {:?} must be positive",
            g.max_mean_deviation_l_min
        ));
    }
    if !(g.max_cost_increase_fraction.is_finite() && g.max_cost_increase_fraction >= 0.0) {
        p.push(format!(
            "nightly.gate.max_cost_increase_fraction: value {:?} must be at least 0",
            g.max_cost_increase_fraction
        ));
    }
    if let Err(e) = sim_plant::scenario::Scenario::by_name(&n.check_scenario) {
        p.push(format!("nightly.check_scenario: {e}"));
    } else if let Err(e) =
        crate::study::protocol::require_development("gate", &n.check_scenario, n.check_seed)
    {
        p.push(format!(
            "nightly.check_scenario / nightly.check_seed: {}",
            e.message
        ));
    }
    if n.twin_days == 0 || n.twin_days > 14 {
        p.push(format!(
            "nightly.twin_days: value {:?} must be in [1, 14]",
            n.twin_days
        ));
    }
    if !(n.check_cce_weight.is_finite() && n.check_cce_weight >= 0.0) {
        p.push(format!(
            "nightly.check_cce_weight: value {:?} must be at least 0",
            n.check_cce_weight
        ));
    }
    p
}

/// The credentials file is read now, so that `check-config` and the start of `run` refuse a
/// missing, unreadable, group- or world-readable or incomplete file (exit code 2) instead of the
/// first connection attempt.
fn credentials_problems(f: &FieldConfig) -> Vec<String> {
    match &f.credentials_file {
        Some(path) => match crate::field::Credentials::from_path(path) {
            Ok(_) => Vec::new(),
            Err(e) => vec![format!("field.credentials_file: {e}")],
        },
        None => Vec::new(),
    }
}

/// The nightly training config file, read and checked as the children will read it.
fn train_config_problems(n: &NightlyConfig) -> Vec<String> {
    let Some(path) = &n.train_config else {
        return Vec::new();
    };
    let base = crate::training::parse_preset(&n.train_preset)
        .map(crate::agent::TrainConfig::preset)
        .unwrap_or_default();
    match crate::agent::TrainConfig::from_file(path, &base, false) {
        Ok(_) => Vec::new(),
        Err(e) => vec![format!("nightly.train_config: {e}")],
    }
}

fn agent_problems(a: &AgentConfig) -> Vec<String> {
    let mut p = Vec::new();
    if let Some(path) = &a.initial_policy {
        if !path.is_dir() {
            p.push(format!(
                "agent.initial_policy: {} is not a directory",
                path.display()
            ));
        }
    }
    if let Some(path) = &a.historical_dataset {
        if !path.is_file() {
            p.push(format!(
                "agent.historical_dataset: {} is not a file",
                path.display()
            ));
        }
    }
    p
}

#[cfg(test)]
#[path = "config_tests.rs"]
pub(super) mod tests;

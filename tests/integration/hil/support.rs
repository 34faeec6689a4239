//! Shared set-up: server configs, a client config, a test PKI reused across runs (key
//! generation is the slow part), a lock so that two tests never generate keys at once, and the
//! helpers of tests that run `phagent run` as a process (its config, its audit events).

use std::path::{Path, PathBuf};

use phagent::field::{FieldConfig, NodeIds, OpcUaField, Security};
use sim_plant::server::{PlantServer, ServeConfig};

/// Serialises key generation and server start-up (both PKI directories are shared).
static PKI: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

pub const USER: &str = "operator";
pub const PASSWORD: &str = "raceway-operator";

pub fn pki_root() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("hil-pki")
}

/// A lockstep server config: `scenario`, `seed`, one None endpoint (anonymous + operator) and,
/// when `secure`, a Basic256Sha256/SignAndEncrypt endpoint for the operator only.
pub fn server_config(scenario: &str, seed: u64, secure: bool, none_anonymous: bool) -> ServeConfig {
    server_config_with(scenario, seed, secure, none_anonymous, "")
}

/// As [`server_config`], with `extra` TOML appended (a `[[faults]]` schedule, …).
pub fn server_config_with(
    scenario: &str,
    seed: u64,
    secure: bool,
    none_anonymous: bool,
    extra: &str,
) -> ServeConfig {
    let mut text = format!(
        "[plant]\nscenario = \"{scenario}\"\nseed = {seed}\n\
         [time]\nmode = \"lockstep\"\ntick_period_s = 10\n\
         [server]\nport = 0\npki_dir = {:?}\ntrust_client_certs = true\n\
         [[users]]\nname = \"{USER}\"\npassword = \"{PASSWORD}\"\n\
         [[endpoints]]\nsecurity = \"none\"\nanonymous = {none_anonymous}\nusers = [\"{USER}\"]\n",
        pki_root().join("server")
    );
    if secure {
        text.push_str(&format!(
            "[[endpoints]]\nsecurity = \"basic256-sha256-sign-and-encrypt\"\nusers = [\"{USER}\"]\n"
        ));
    }
    text.push_str(extra);
    ServeConfig::from_toml_str(&text, "hil", Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

pub async fn start(config: ServeConfig) -> PlantServer {
    let _guard = PKI.lock().await;
    PlantServer::start(config)
        .await
        .unwrap_or_else(|e| panic!("server start: {e}"))
}

/// A credentials file with owner-only permissions.
pub fn credentials(dir: &Path, user: &str, password: &str) -> PathBuf {
    let path = dir.join(format!("credentials-{user}-{}.toml", password.len()));
    std::fs::write(
        &path,
        format!("username = \"{user}\"\npassword = \"{password}\"\n"),
    )
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
    path
}

pub fn field_config(
    server: &PlantServer,
    security: Security,
    credentials_file: Option<PathBuf>,
) -> FieldConfig {
    FieldConfig {
        endpoint_url: server.endpoint_url(),
        security,
        credentials_file,
        pki_dir: pki_root().join("client"),
        trust_server_certs: true,
        application_uri: "urn:phagent:daemon".to_string(),
        read_timeout_s: 5.0,
        write_timeout_s: 5.0,
        connect_timeout_s: 10.0,
        backoff_initial_s: 0.2,
        backoff_max_s: 1.0,
        nodes: NodeIds::sim_plant_defaults(server.namespace_index()),
    }
}

pub async fn client(config: &FieldConfig) -> OpcUaField {
    let _guard = PKI.lock().await;
    OpcUaField::new(config).unwrap_or_else(|e| panic!("client: {e}"))
}

/// A `phagent run` config against `endpoint_url` (security None, lockstep pacing, the shared
/// client PKI, nightly jobs of one epoch), state and log directories under `dir`.
pub fn daemon_config(dir: &Path, endpoint_url: &str, ns: u16) -> String {
    format!(
        r#"[paths]
state_dir = "state"
log_dir = "log"
[loop]
wall_period_s = 0.003
clock = "plant-tag"
[control]
primary = "agent"
[nightly]
epochs = 1
steps_per_epoch = 20
train_epochs = 1
train_steps_per_epoch = 20
train_preset = "residual"
time_limit_s = 300.0
[log]
level = "info"
[field]
endpoint_url = "{endpoint_url}"
security = "none"
pki_dir = {pki:?}
trust_server_certs = true
read_timeout_s = 5.0
write_timeout_s = 5.0
{nodes}"#,
        pki = pki_root().join("client").display().to_string(),
        nodes = NodeIds::sim_plant_defaults(ns)
            .without_status()
            .to_toml_table(),
    )
    .replace(
        "\"state\"",
        &format!("{:?}", dir.join("state").display().to_string()),
    )
    .replace(
        "\"log\"",
        &format!("{:?}", dir.join("log").display().to_string()),
    )
}

/// Every JSON line of the audit files in `log_dir`.
pub fn audit_events(log_dir: &Path) -> Vec<serde_json::Value> {
    let mut events = Vec::new();
    for entry in std::fs::read_dir(log_dir).expect("log directory") {
        let path = entry.expect("log directory entry").path();
        if path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with("audit.jsonl"))
        {
            for line in std::fs::read_to_string(&path).expect("audit file").lines() {
                events.push(serde_json::from_str(line).unwrap_or_else(|e| panic!("{line}: {e}")));
            }
        }
    }
    events
}

/// The events of `kind`.
pub fn of_kind<'a>(events: &'a [serde_json::Value], kind: &str) -> Vec<&'a serde_json::Value> {
    events.iter().filter(|e| e["event"] == kind).collect()
}

/// The built `phagent` binary.
pub fn phagent() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_phagent"))
}

/// A daemon config for `phagent run` against `server` in lockstep (security none, anonymous,
/// state and logs under `dir`, ticks `wall_period_s` apart, the plant clock), with `tables`
/// (TOML of `[control]`, `[nightly]`, … tables) added; written to `dir/phagent.toml`, whose
/// path is returned.
pub fn write_daemon_config(
    dir: &Path,
    server: &PlantServer,
    wall_period_s: f64,
    tables: &str,
) -> PathBuf {
    let text = format!(
        "[paths]\nstate_dir = {state:?}\nlog_dir = {log:?}\n\
         [loop]\nwall_period_s = {wall_period_s:?}\nclock = \"plant-tag\"\n\
         [log]\nlevel = \"info\"\n\
         {tables}\n\
         [field]\nendpoint_url = \"{url}\"\nsecurity = \"none\"\npki_dir = {pki:?}\n\
         trust_server_certs = true\nread_timeout_s = 5.0\nwrite_timeout_s = 5.0\n\
         {nodes}",
        state = dir.join("state").display().to_string(),
        log = dir.join("log").display().to_string(),
        url = server.endpoint_url(),
        pki = pki_root().join("client").display().to_string(),
        nodes = NodeIds::sim_plant_defaults(server.namespace_index())
            .without_status()
            .to_toml_table(),
    );
    let path = dir.join("phagent.toml");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    path
}

/// `HH:MM` of local plant time `minutes` from now.
pub fn local_in(server: &PlantServer, minutes: i64) -> String {
    server.with_plant(|p| {
        let t = p.simulation().time().local() + chrono::Duration::minutes(minutes);
        t.format("%H:%M").to_string()
    })
}

/// Processes whose parent is `pid` (Linux `/proc`).
pub fn children_of(pid: u32) -> Vec<u32> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(child) = entry
            .file_name()
            .to_str()
            .and_then(|n| n.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else {
            continue;
        };
        // "pid (comm) state ppid ...": comm may hold spaces, the last ')' ends it.
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid == Some(pid) {
            found.push(child);
        }
    }
    found
}

/// Whether process `pid` runs (exists and is no zombie).
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        !s.rsplit_once(')')
            .is_some_and(|(_, r)| r.trim_start().starts_with('Z'))
    })
}

/// Sends signal `name` (`TERM`, `HUP`, `STOP`, `SEGV`, …) to `pid` with kill(1).
pub fn signal(pid: u32, name: &str) {
    let status = std::process::Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .status()
        .unwrap();
    assert!(status.success(), "kill -{name} {pid}");
}

/// `phagent run --config config` as a child process (output discarded, killed when dropped),
/// and its pid.
pub fn spawn_daemon(config: &Path) -> (tokio::process::Child, u32) {
    let child = tokio::process::Command::new(phagent())
        .args(["run", "--config"])
        .arg(config)
        .env("OMP_NUM_THREADS", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .unwrap_or_else(|e| panic!("phagent run: {e}"));
    let pid = child.id().unwrap_or_else(|| panic!("phagent run: no pid"));
    (child, pid)
}

/// Sends SIGTERM to the daemon and asserts it exits 0 within 10 s.
pub async fn terminate(daemon: &mut tokio::process::Child, pid: u32) {
    signal(pid, "TERM");
    let status = tokio::time::timeout(std::time::Duration::from_secs(10), daemon.wait())
        .await
        .unwrap_or_else(|_| panic!("the daemon did not stop within 10 s of SIGTERM"))
        .unwrap_or_else(|e| panic!("wait: {e}"));
    assert!(status.success(), "clean exit on SIGTERM: {status}");
}

/// Polls `done` every 20 ms until it holds; panics naming `what` after `limit`.
pub async fn eventually(what: &str, limit: std::time::Duration, mut done: impl FnMut() -> bool) {
    let deadline = std::time::Instant::now() + limit;
    while !done() {
        assert!(
            std::time::Instant::now() < deadline,
            "{what}: not within {limit:?}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

/// Runs `server`'s plant (no controller: its PLC's local PI acts) to `elapsed_s` plant seconds
/// after the scenario start.
pub fn advance_to(server: &PlantServer, elapsed_s: i64) {
    server.with_plant(|p| {
        while p.elapsed_s() < elapsed_s {
            p.advance(60);
        }
    });
}

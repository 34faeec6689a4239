//! A plant nobody here wrote: `foreign_plant.py` serves a small raceway over Python asyncua with
//! its own namespace URI (index 3), node names, PLC types (Float, Int16), a CO2 flow in m³/h, a
//! setpoint in % of the mass-flow controller, and no plant-clock or status tags. The daemon
//! controls it for a working day through its config alone (`nsu=` ids, `scale`): it, not the
//! PLC, has the valve, and its active-period IAE is within 1.25 × the plant's own local PI
//! alone on the same day (the daemon's PI configured with the PLC's gains, as at
//! commissioning). `phagent field check` passes on it first.
//!
//! The venv is `target/pyenv`, made once by python.rs with `pip install asyncua==2.1.0` from
//! PyPI. Without network: `pip download asyncua==2.1.0 -d WHEELS` on a machine that has it, then
//! `PIP_NO_INDEX=1 PIP_FIND_LINKS=WHEELS` in the environment of the test run makes the same
//! set-up install from those files; a venv that cannot be made fails the test with pip's
//! message.

use std::path::Path;
use std::time::Duration;

use tokio::io::AsyncBufReadExt;

use super::python::python;
use super::support;

const TICKS: u64 = 12 * 360;

fn script() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/integration/hil/foreign_plant.py")
}

fn daemon_config(dir: &Path, port: u16) -> std::path::PathBuf {
    let ns = "nsu=urn:example:raceway-plc;s=";
    let text = format!(
        r#"[paths]
state_dir = {state:?}
log_dir = {log:?}
[loop]
wall_period_s = 0.001
clock = "system"
[nightly]
enabled = false
# The plant's own PI gains, as an engineer commissioning the daemon copies them from the PLC.
[control.pi.gains]
kp_l_min_per_ph = -20.0
ti_s = 1200.0
[field]
endpoint_url = "opc.tcp://127.0.0.1:{port}/plc/"
security = "none"
pki_dir = {pki:?}
trust_server_certs = true
read_timeout_s = 5.0
write_timeout_s = 5.0
[field.nodes]
ph = "{ns}AI_pH"
irradiance_w_m2 = "{ns}AI_Irradiance"
culture_temperature_c = "{ns}AI_CultureTemp"
dissolved_oxygen_percent = "{ns}AI_DO"
air_flow_l_min = "{ns}AI_AirFlow"
dilution_flow_l_min = "{ns}AI_Dilution"
co2_flow_l_min = {{ id = "{ns}AI_CO2Flow_m3h", scale = 16.666666666666668 }}
co2_setpoint_l_min = {{ id = "{ns}AO_CO2_SP_pct", scale = 0.1 }}
heartbeat = "{ns}HB_Counter"
plc_local_control = "{ns}LocalControl"
"#,
        state = dir.join("state").display().to_string(),
        log = dir.join("log").display().to_string(),
        pki = support::pki_root().join("client").display().to_string(),
    );
    let path = dir.join("phagent.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_daemon_controls_a_foreign_asyncua_plant_through_its_config_alone() {
    let python = python();
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let summary = dir.path().join("summary.json");
    let mut plant = tokio::process::Command::new(&python)
        .arg(script())
        .args(["serve", &port.to_string(), &TICKS.to_string()])
        .arg(&summary)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(plant.stdout.take().unwrap()).lines();
    let ready = tokio::time::timeout(Duration::from_secs(60), lines.next_line())
        .await
        .expect("the asyncua plant did not start within 60 s")
        .unwrap();
    assert_eq!(ready.as_deref(), Some("ready"));
    let config = daemon_config(dir.path(), port);

    let check = tokio::process::Command::new(support::phagent())
        .args(["field", "check", "--config"])
        .arg(&config)
        .output()
        .await
        .unwrap();
    let shown = String::from_utf8_lossy(&check.stdout);
    assert_eq!(
        check.status.code(),
        Some(0),
        "{shown}{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let ph = shown.lines().find(|l| l.starts_with("ph ")).unwrap();
    assert!(ph.contains("ns=3;s=AI_pH") && ph.contains("Float"), "{ph}");

    let run = tokio::process::Command::new(support::phagent())
        .args(["run", "--max-ticks", &TICKS.to_string(), "--config"])
        .arg(&config)
        .output()
        .await
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    let exit = tokio::time::timeout(Duration::from_secs(30), plant.wait())
        .await
        .expect("the plant did not finish its day")
        .unwrap();
    assert!(exit.success());
    let day: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let alone = std::process::Command::new(&python)
        .arg(script())
        .args(["alone", &TICKS.to_string()])
        .output()
        .unwrap();
    let alone: serde_json::Value = serde_json::from_slice(&alone.stdout).unwrap();

    let events = support::audit_events(&dir.path().join("log"));
    for kind in ["write_failed", "plc_in_control", "connection_lost"] {
        assert!(
            support::of_kind(&events, kind).is_empty(),
            "{kind}:\n{stderr}"
        );
    }
    let number = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap();
    assert_eq!(number(&day, "ticks"), TICKS as f64, "{day}");
    let held = 1.0 - number(&day, "local_ticks") / number(&day, "ticks");
    assert!(
        held >= 0.95,
        "the daemon held the valve {:.1} % of the day",
        100.0 * held
    );
    let (iae, iae_alone) = (number(&day, "iae"), number(&alone, "iae"));
    eprintln!(
        "foreign plant, 06:00-18:00: daemon IAE {iae:.0} pH·s, CO2 {:.0} L; the PLC's PI alone {iae_alone:.0} pH·s, {:.0} L; valve held {:.1} %",
        number(&day, "co2_l"),
        number(&alone, "co2_l"),
        100.0 * held
    );
    assert!(
        iae <= 1.25 * iae_alone,
        "IAE {iae:.0} against the local PI's {iae_alone:.0}"
    );
}

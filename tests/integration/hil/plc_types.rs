//! A plant server that looks like a PLC's: sim-plant with `plc_types = true` serves the
//! measurements and the setpoint as Float (REAL) and the heartbeat as Int16 (INT), and refuses
//! a Write in any other type. The daemon, configured by namespace URI (`nsu=`) alone, writes
//! each node in its own type and keeps the valve; `phagent field check` passes on it and names
//! the tag of each misconfiguration (exit 2).

use std::path::Path;
use std::process::Output;

use phagent::control::Channel;
use phagent::field::NodeIds;
use phagent::historian::Historian;
use sim_plant::server::{PlantServer, ServeConfig, Tag, DEFAULT_NAMESPACE_URI};

use super::support;

fn plc_server_config(scenario: &str, seed: u64) -> ServeConfig {
    let text = format!(
        "[plant]\nscenario = \"{scenario}\"\nseed = {seed}\n\
         [time]\nmode = \"lockstep\"\ntick_period_s = 10\n\
         [server]\nport = 0\npki_dir = {:?}\ntrust_client_certs = true\nplc_types = true\n\
         [[endpoints]]\nsecurity = \"none\"\nanonymous = true\n",
        support::pki_root().join("server")
    );
    ServeConfig::from_toml_str(&text, "plc-types", Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

/// The sim-plant tags by namespace URI, without the status strings.
fn nodes_by_uri(ns: u16) -> NodeIds {
    let mut nodes = NodeIds::sim_plant_defaults(ns).without_status();
    let prefix = format!("ns={ns};");
    let by_uri = format!("nsu={DEFAULT_NAMESPACE_URI};");
    for (_, spec) in nodes.entries() {
        assert!(spec.id.starts_with(&prefix), "{}", spec.id);
    }
    let swap = |s: &mut phagent::field::NodeSpec| s.id = s.id.replacen(&prefix, &by_uri, 1);
    for spec in [
        &mut nodes.ph,
        &mut nodes.irradiance_w_m2,
        &mut nodes.culture_temperature_c,
        &mut nodes.dissolved_oxygen_percent,
        &mut nodes.air_flow_l_min,
        &mut nodes.dilution_flow_l_min,
        &mut nodes.co2_flow_l_min,
        &mut nodes.co2_setpoint_l_min,
        &mut nodes.heartbeat,
    ] {
        swap(spec);
    }
    for spec in [&mut nodes.plant_clock, &mut nodes.plc_local_control]
        .into_iter()
        .flatten()
    {
        swap(spec);
    }
    nodes
}

/// A daemon config for `server` with `nodes`, written to `dir/name.toml`.
fn config(dir: &Path, name: &str, server: &PlantServer, nodes: &NodeIds) -> std::path::PathBuf {
    let text = format!(
        "[paths]\nstate_dir = {state:?}\nlog_dir = {log:?}\n\
         [loop]\nwall_period_s = 0.003\nclock = \"plant-tag\"\n\
         [nightly]\nenabled = false\n\
         [field]\nendpoint_url = \"{url}\"\nsecurity = \"none\"\npki_dir = {pki:?}\n\
         trust_server_certs = true\n{nodes}",
        state = dir.join("state").display().to_string(),
        log = dir.join("log").display().to_string(),
        url = server.endpoint_url(),
        pki = support::pki_root().join("client").display().to_string(),
        nodes = nodes.to_toml_table(),
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

async fn field_check(config: &Path, extra: &[&str]) -> Output {
    tokio::process::Command::new(support::phagent())
        .args(["field", "check", "--config"])
        .arg(config)
        .args(extra)
        .output()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn field_check_passes_on_plc_types_and_names_each_misconfigured_tag() {
    let server = support::start(plc_server_config("june-21", 2)).await;
    let dir = tempfile::tempdir().unwrap();
    let good = nodes_by_uri(server.namespace_index());
    let path = config(dir.path(), "good", &server, &good);
    let out = field_check(&path, &["--write-heartbeat"]).await;
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("heartbeat write: accepted"), "{stdout}");
    let ph_line = stdout.lines().find(|l| l.starts_with("ph ")).unwrap();
    assert!(
        ph_line.contains("Float") && ph_line.contains("read-only"),
        "{ph_line}"
    );
    let beat_line = stdout
        .lines()
        .find(|l| l.starts_with("heartbeat "))
        .unwrap();
    assert!(
        beat_line.contains("Int16") && beat_line.contains("read/write"),
        "{beat_line}"
    );
    let json = field_check(&path, &["--json"]).await;
    let report: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(report["tags"].as_array().map(Vec::len), Some(11));
    assert_eq!(
        report["tags"][0]["namespace_index"],
        server.namespace_index()
    );

    let prefix = format!("nsu={DEFAULT_NAMESPACE_URI};s=Raceway.");
    let cases: Vec<(&str, NodeIds, &str, &str)> = vec![
        (
            "wrong-node-id",
            NodeIds {
                dilution_flow_l_min: phagent::field::NodeSpec::new(format!("{prefix}NoSuchTag")),
                ..good.clone()
            },
            "dilution_flow_l_min",
            "the server has no such node",
        ),
        (
            "wrong-type",
            NodeIds {
                ph: good.plc_local_control.clone().unwrap(),
                ..good.clone()
            },
            "ph",
            "its value is a Boolean",
        ),
        (
            "read-only-setpoint",
            NodeIds {
                co2_setpoint_l_min: good.co2_flow_l_min.clone(),
                ..good.clone()
            },
            "co2_setpoint_l_min",
            "read-only: this tag is written",
        ),
        (
            "missing-namespace-uri",
            NodeIds {
                heartbeat: phagent::field::NodeSpec::new(
                    "nsu=urn:another:plant;s=Raceway.Heartbeat",
                ),
                ..good.clone()
            },
            "heartbeat",
            "\"urn:another:plant\" is not in the server's NamespaceArray",
        ),
    ];
    for (name, nodes, key, why) in cases {
        let path = config(dir.path(), name, &server, &nodes);
        let out = field_check(&path, &[]).await;
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {stdout}{stderr}");
        assert!(
            stdout.contains(&format!("FAIL field.nodes.{key}: ")) && stdout.contains(why),
            "{name}: {stdout}"
        );
        assert!(
            stderr.contains(&format!("failed: {key}")),
            "{name}: {stderr}"
        );
    }
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_daemon_keeps_the_valve_of_a_plc_typed_server_configured_by_namespace_uri() {
    let server = support::start(plc_server_config("june-21", 4)).await;
    support::advance_to(&server, 6 * 3600);
    let dir = tempfile::tempdir().unwrap();
    let path = config(
        dir.path(),
        "plc",
        &server,
        &nodes_by_uri(server.namespace_index()),
    );
    let check = tokio::process::Command::new(support::phagent())
        .args(["check-config", "--config"])
        .arg(&path)
        .output()
        .await
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    // A working day: 06:00 to 18:00 local.
    let ticks = 12 * 360;
    let out = tokio::process::Command::new(support::phagent())
        .args(["run", "--config"])
        .arg(&path)
        .args(["--max-ticks", &ticks.to_string()])
        .output()
        .await
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let events = support::audit_events(&dir.path().join("log"));
    for kind in ["write_failed", "plc_in_control", "connection_lost"] {
        assert!(
            support::of_kind(&events, kind).is_empty(),
            "{kind}: {events:#?}"
        );
    }
    let rows = Historian::open_read_only(&dir.path().join("state/historian.sqlite"))
        .unwrap()
        .ticks(
            chrono::DateTime::<chrono::Utc>::MIN_UTC,
            chrono::DateTime::<chrono::Utc>::MAX_UTC,
        )
        .unwrap();
    assert_eq!(rows.len(), ticks);
    // Every Write went through in the PLC's types: the daemon held the valve all day.
    assert!(
        rows.iter().all(|r| r.write_error.is_none()),
        "a write failed"
    );
    let active = rows.iter().filter(|r| r.active).count();
    assert!(active > ticks / 2, "active {active} of {ticks} ticks");
    // IAE over the daylight ticks (irradiance above 100 W/m²), against the same plant day under
    // its PLC's local PI alone (no client: the heartbeat is silent all day).
    let daylight_iae = |pairs: &mut dyn Iterator<Item = (f64, f64)>| -> f64 {
        pairs
            .filter(|(_, irradiance)| *irradiance > 100.0)
            .map(|(ph, _)| (ph - 8.0).abs() * 10.0)
            .sum()
    };
    let iae = daylight_iae(&mut rows.iter().map(|r| {
        (
            r.samples[Channel::Ph].value,
            r.samples[Channel::Irradiance].value,
        )
    }));
    let alone = support::start(plc_server_config("june-21", 4)).await;
    support::advance_to(&alone, 6 * 3600);
    let iae_alone = alone.with_plant(|p| {
        let mut pairs = Vec::new();
        for _ in 0..ticks {
            p.advance(10);
            let value = |tag| match p.read(tag).data {
                sim_plant::server::TagData::Double(v) => v,
                _ => f64::NAN,
            };
            pairs.push((value(Tag::PhS2), value(Tag::IrradianceWM2)));
        }
        daylight_iae(&mut pairs.into_iter())
    });
    eprintln!(
        "plc-typed sim-plant, 06:00-18:00: daemon IAE {iae:.0} pH·s, the PLC's PI alone {iae_alone:.0} pH·s"
    );
    assert!(
        iae <= 1.25 * iae_alone,
        "IAE {iae:.0} against the local PI's {iae_alone:.0}"
    );
    assert!(!server.with_plant(|p| p.simulation().plc_local_control_active()));
    alone.shutdown().await.unwrap();
    server.shutdown().await.unwrap();
}

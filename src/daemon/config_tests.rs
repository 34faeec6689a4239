use std::path::Path;

use super::*;

const FIELD: &str = r#"
[field]
endpoint_url = "opc.tcp://localhost:4840/"
security = "none"
pki_dir = "pki"
[field.nodes]
ph = "ns=2;s=Raceway.pH_S2"
irradiance_w_m2 = "ns=2;s=Raceway.Irradiance_W_m2"
culture_temperature_c = "ns=2;s=Raceway.CultureTemperature_C"
dissolved_oxygen_percent = "ns=2;s=Raceway.DO_S2_percent"
air_flow_l_min = "ns=2;s=Raceway.AirFlow_L_min"
dilution_flow_l_min = "ns=2;s=Raceway.DilutionFlow_L_min"
co2_flow_l_min = "ns=2;s=Raceway.CO2Flow_L_min"
co2_setpoint_l_min = "ns=2;s=Raceway.CO2Setpoint_L_min"
heartbeat = "ns=2;s=Raceway.Heartbeat"
plant_clock = "ns=2;s=Raceway.PlantClock"
"#;

fn minimal() -> String {
    format!("[paths]\nstate_dir = \"state\"\nlog_dir = \"log\"\n{FIELD}")
}

fn parse(text: &str) -> Result<DaemonConfig, ConfigError> {
    DaemonConfig::from_toml_str(text, Path::new("test.toml"), Path::new("/etc/phagent"))
}

#[test]
fn a_minimal_config_takes_the_documented_defaults_and_resolves_paths() {
    let c = parse(&minimal()).unwrap();
    assert_eq!(c.paths.state_dir, Path::new("/etc/phagent/state"));
    assert_eq!(c.field.pki_dir, Path::new("/etc/phagent/pki"));
    assert_eq!(c.control, ControlConfig::default());
    assert_eq!(c.nightly.at_local_seconds(), Ok(23 * 3600 + 59 * 60));
    assert_eq!(c.nightly.epochs, 50);
    assert_eq!(c.wall_period_s(), 10.0);
    assert!(!c.agent_wanted());
}

#[test]
fn the_shipped_config_is_valid() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/phagent.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    // Its absolute paths (credentials, initial policy) exist only on a plant PC: check the
    // rest by pointing them elsewhere.
    let text = text.replace("/etc/phagent/opcua-credentials.toml", "CRED");
    let dir = tempfile::tempdir().unwrap();
    let cred = dir.path().join("cred.toml");
    std::fs::write(&cred, "username = \"u\"\npassword = \"p\"\n").unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&cred, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let text = text.replace("CRED", &cred.display().to_string());
    let c = DaemonConfig::from_toml_str(&text, &path, dir.path()).unwrap_or_else(|e| panic!("{e}"));
    assert!(c.agent_wanted());
    assert_eq!(
        c.field.security,
        crate::field::Security::Basic256Sha256SignAndEncrypt
    );
}

/// Each bad config and a fragment every resulting error must contain.
#[test]
fn bad_configs_name_the_key_and_the_value_all_at_once() {
    let cases: Vec<(String, Vec<&str>)> = vec![
        (
            "".to_string(),
            vec!["paths: missing table", "field: missing table"],
        ),
        (
            format!("{}\n[nightly]\nepochs = \"many\"\n", minimal()),
            vec!["nightly.epochs"],
        ),
        (
            format!("{}\n[nightly]\nepochz = 3\n", minimal()),
            vec!["nightly", "epochz"],
        ),
        (
            format!("{}\n[nightly]\nat_local = \"25:00\"\n", minimal()),
            vec!["nightly.at_local", "25:00"],
        ),
        (
            format!(
                "{}\n[nightly]\nrecent_days = 0\nmemory_limit_mib = 1\n",
                minimal()
            ),
            vec!["nightly.recent_days", "nightly.memory_limit_mib"],
        ),
        (
            format!("{}\n[nightly]\ncheck_scenario = \"mars\"\n", minimal()),
            vec!["nightly.check_scenario", "mars"],
        ),
        (
            format!("{}\n[control]\nsetpoint_ph = 20.0\n", minimal()),
            vec!["control", "setpoint"],
        ),
        (
            format!("{}\n[loop]\nwall_period_s = 60.0\n", minimal()),
            vec!["loop.wall_period_s", "60"],
        ),
        (
            format!("{}\n[extra]\nx = 1\n", minimal()),
            vec!["extra: unknown table"],
        ),
        (
            format!("{}\n[log]\nlevel = \"[[[\"\n", minimal()),
            vec!["log.level"],
        ),
        (
            minimal().replace("plant_clock = \"ns=2;s=Raceway.PlantClock\"\n", ""),
            vec!["loop.clock", "plant_clock"],
        ),
        (
            format!(
                "{}\n[agent]\ninitial_policy = \"/nonexistent/policy\"\n",
                minimal()
            ),
            vec!["agent.initial_policy", "/nonexistent/policy"],
        ),
        ("not toml = = 3".to_string(), vec!["not valid TOML"]),
    ];
    for (text, needles) in cases {
        let err = parse(&text).expect_err(&text).to_string();
        for needle in needles {
            assert!(
                err.contains(needle),
                "{needle:?} missing in {err:?} for\n{text}"
            );
        }
    }
}

#[test]
fn errors_of_several_tables_come_together() {
    let text = format!(
        "{}\n[nightly]\nepochs = 0\n[loop]\nclock = \"sundial\"\n[control]\ntick_period_s = -1.0\n",
        minimal()
    );
    let err = parse(&text).unwrap_err();
    assert!(err.problems.len() >= 2, "{err}");
    let text = err.to_string();
    assert!(text.contains("loop.clock"), "{text}");
}

#[test]
fn a_reload_names_what_needs_a_restart() {
    let a = parse(&minimal()).unwrap();
    let mut b = a.clone();
    b.nightly.epochs = 7;
    b.control.setpoint_ph = 7.9;
    assert!(a.restart_needed_for(&b).is_empty());
    b.field.endpoint_url = "opc.tcp://elsewhere:4840/".into();
    b.paths.log_dir = "/tmp".into();
    assert_eq!(a.restart_needed_for(&b), vec!["paths", "field"]);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]
    #[test]
    fn random_text_never_panics(text in "\\PC{0,200}") {
        let _ = parse(&text);
    }

    #[test]
    fn random_values_in_known_tables_never_panic(
        key in "[a-z_]{1,12}",
        value in proptest::prop_oneof!["-?[0-9]{1,4}", "\"[a-z0-9:]{0,6}\"", "(true|false)", "-?[0-9]\\.[0-9]e[0-9]{1,3}"],
        table in proptest::prop_oneof!["paths", "loop", "control", "agent", "nightly", "log", "nightly.gate", "control.pi"],
    ) {
        let text = format!("{}\n[{table}]\n{key} = {value}\n", minimal());
        let _ = parse(&text);
    }
}

use std::path::Path;

use super::*;

/// A `[field]` table of sim-plant's default node ids (the loop tests add the PLC flag).
pub(in crate::daemon) const FIELD: &str = r#"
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

fn shipped_text() -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/phagent.toml");
    std::fs::read_to_string(&path).unwrap()
}

/// The shipped config parsed, its credentials file (an absolute path that exists only on a
/// plant PC) pointed at an owner-only file in `dir`.
fn shipped_config(dir: &Path) -> DaemonConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/phagent.toml");
    let cred = dir.join("cred.toml");
    std::fs::write(&cred, "username = \"u\"\npassword = \"p\"\n").unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&cred, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let text = shipped_text().replace(
        "\"/etc/phagent/opcua-credentials.toml\"",
        &format!("{:?}", cred.display().to_string()),
    );
    DaemonConfig::from_toml_str(&text, &path, dir).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn the_shipped_config_is_valid() {
    let dir = tempfile::tempdir().unwrap();
    let c = shipped_config(dir.path());
    assert!(c.agent_wanted());
    assert_eq!(c.field.endpoint_url, "opc.tcp://localhost:4840/");
}

#[test]
fn the_shipped_config_signs_and_encrypts_with_a_password_file_and_trusts_no_server() {
    let raw: toml::Table = toml::from_str(&shipped_text()).unwrap();
    assert_eq!(
        raw["field"]["credentials_file"].as_str(),
        Some("/etc/phagent/opcua-credentials.toml")
    );
    let dir = tempfile::tempdir().unwrap();
    let c = shipped_config(dir.path());
    assert_eq!(
        c.field.security,
        crate::field::Security::Basic256Sha256SignAndEncrypt
    );
    assert!(
        !c.field.trust_server_certs,
        "server certificates are trusted by the operator"
    );
    let cred = c
        .field
        .credentials_file
        .as_deref()
        .expect("a credentials file");
    let credentials = crate::field::Credentials::from_path(cred).unwrap();
    assert_eq!(
        (credentials.username.as_str(), credentials.password.as_str()),
        ("u", "p")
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
                "{}\n[nightly]\nbuffer_days = 0\nmemory_limit_mib = 1\n",
                minimal()
            ),
            vec!["nightly.buffer_days", "nightly.memory_limit_mib"],
        ),
        (
            format!("{}\n[nightly]\ncheck_scenario = \"mars\"\n", minimal()),
            vec!["nightly.check_scenario", "mars"],
        ),
        (
            format!(
                "{}\n[nightly]\ntwin_days = 0\ncheck = \"oracle\"\n",
                minimal()
            ),
            vec!["nightly", "oracle"],
        ),
        (
            format!("{}\n[nightly]\ntwin_days = 15\n", minimal()),
            vec!["nightly.twin_days", "15"],
        ),
        (
            format!(
                "{}\n[nightly]\ncheck_scenario = \"november-15\"\n",
                minimal()
            ),
            vec![
                "nightly.check_scenario / nightly.check_seed",
                "november-15",
                "test day",
            ],
        ),
        (
            format!("{}\n[nightly]\ncheck_seed = 101\n", minimal()),
            vec![
                "nightly.check_scenario / nightly.check_seed",
                "seed 101 is not a development seed",
            ],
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
            minimal().replace("pki_dir = \"pki\"", "pki_dir = 3"),
            vec!["field.pki_dir", "invalid type"],
        ),
        (
            minimal().replace("heartbeat = \"ns=2;s=Raceway.Heartbeat\"\n", ""),
            vec!["field.nodes", "missing field `heartbeat`"],
        ),
        (
            format!("{}colour = \"blue\"\n", minimal()),
            vec!["field.nodes.colour", "unknown field `colour`"],
        ),
        (
            format!("{}\n[field.credentials_file]\n", minimal()),
            vec!["field", "credentials_file"],
        ),
        (
            minimal().replace(
                "security = \"none\"",
                "credentials_file = \"/nonexistent/cred.toml\"\nsecurity = \"none\"",
            ),
            vec!["field.credentials_file: credentials file /nonexistent/cred.toml"],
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
fn a_type_error_in_a_table_hides_none_of_its_other_problems() {
    let text = format!(
        "{}\n[control]\nsetpoint_ph = \"eight\"\ntick_period_s = \"ten\"\nprimary = \"robot\"\n[control.pi.gains]\nkd_s = 3.0\n[control.limits]\nmax_l_min = \"lots\"\n",
        minimal()
    );
    let err = parse(&text).unwrap_err();
    let keys: Vec<&str> = err
        .problems
        .iter()
        .map(|p| p.split(':').next().unwrap_or(""))
        .collect();
    for key in [
        "control.setpoint_ph",
        "control.tick_period_s",
        "control.primary",
        "control.pi.gains.kd_s",
        "control.limits.max_l_min",
    ] {
        assert!(keys.contains(&key), "{key} missing in {err}");
    }
}

#[test]
fn configs_that_cannot_work_are_refused_each_problem_under_its_key() {
    let text = format!(
        "{}\n[control]\nsetpoint_ph = 12.5\ntick_period_s = 1e-300\n[control.activation]\nirradiance_on_above_w_m2 = 50.0\nirradiance_off_below_w_m2 = 80.0\n[nightly]\nat_local = \"24:30\"\n[actuator]\nco2_cutoff_l_min = 11.0\n",
        minimal()
    );
    let err = parse(&text).unwrap_err();
    let expected = [
        "control.setpoint_ph: value 12.5 must be inside the pH validity range",
        "control.tick_period_s: value 1e-300 must be in [1, 600]",
        "control.activation.irradiance_off_below_w_m2: value 80.0",
        "nightly.at_local: value \"24:30\" is not a time HH:MM",
        "actuator.co2_cutoff_l_min: value 11.0",
    ];
    for needle in expected {
        assert!(
            err.problems.iter().any(|p| p.starts_with(needle)),
            "{needle:?} missing in {err}"
        );
    }
    assert!(
        err.problems.iter().all(|p| !p.starts_with("control: ")),
        "each control problem under its own key: {err}"
    );
    assert!(
        !err.to_string().contains("0000000000"),
        "numbers printed short: {err}"
    );
}

#[test]
fn a_file_that_is_not_utf8_is_named_by_line_and_byte() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("latin1.toml");
    let mut bytes = minimal().into_bytes();
    bytes.extend(b"[log]\nlevel = \"caf");
    bytes.push(0xe9);
    bytes.extend(b"\"\n");
    std::fs::write(&path, &bytes).unwrap();
    let line = minimal().lines().count() + 2;
    let err = DaemonConfig::from_path(&path).unwrap_err().to_string();
    assert!(
        err.contains(&format!("not UTF-8: line {line}, byte 13 of the line")),
        "{err}"
    );
    let err = DaemonConfig::from_path(dir.path()).unwrap_err().to_string();
    assert!(err.contains("is a directory"), "{err}");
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

/// Random TOML values, nested up to three levels, keys drawn from the daemon's own names and
/// from noise, so that the documents reach every table and many of their keys.
fn toml_value() -> impl proptest::strategy::Strategy<Value = toml::Value> {
    use proptest::prelude::*;
    let leaf = prop_oneof![
        any::<i64>().prop_map(toml::Value::Integer),
        prop_oneof![
            any::<f64>(),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(-0.0),
            Just(1e308)
        ]
        .prop_map(toml::Value::Float),
        any::<bool>().prop_map(toml::Value::Boolean),
        "[ -~]{0,12}".prop_map(toml::Value::String),
        Just(toml::Value::String("ns=2;s=Raceway.pH_S2".into())),
        Just(toml::Value::String("23:59".into())),
        Just(toml::Value::Datetime(
            "1979-05-27T07:32:00Z".parse().unwrap()
        )),
    ];
    leaf.prop_recursive(3, 24, 6, |inner| {
        prop_oneof![
            proptest::collection::vec(inner.clone(), 0..4).prop_map(toml::Value::Array),
            proptest::collection::btree_map(toml_key(), inner, 0..6)
                .prop_map(|m| toml::Value::Table(m.into_iter().collect())),
        ]
    })
}

fn toml_key() -> impl proptest::strategy::Strategy<Value = String> {
    use proptest::prelude::*;
    prop_oneof![
        proptest::sample::select(vec![
            "paths",
            "loop",
            "control",
            "agent",
            "nightly",
            "field",
            "log",
            "nodes",
            "gate",
            "pi",
            "gains",
            "validity",
            "limits",
            "activation",
            "state_dir",
            "log_dir",
            "endpoint_url",
            "security",
            "credentials_file",
            "pki_dir",
            "ph",
            "heartbeat",
            "epochs",
            "at_local",
            "wall_period_s",
            "clock",
            "level",
            "min",
            "max",
        ])
        .prop_map(String::from),
        "[a-z_]{1,8}",
    ]
}

/// Every key path of `table` (tables and their leaves).
fn key_paths(table: &toml::Table, prefix: &[String], out: &mut Vec<Vec<String>>) {
    for (key, value) in table {
        let mut path = prefix.to_vec();
        path.push(key.clone());
        out.push(path.clone());
        if let toml::Value::Table(t) = value {
            key_paths(t, &path, out);
        }
    }
}

/// The shipped config with the value at `path` replaced (or, with `None`, the key removed).
fn mutated_shipped(path: &[String], value: Option<toml::Value>) -> Option<String> {
    let mut table: toml::Table = toml::from_str(&shipped_text()).unwrap();
    let (last, parents) = path.split_last().unwrap();
    let mut at = &mut table;
    for key in parents {
        at = at.get_mut(key).and_then(toml::Value::as_table_mut).unwrap();
    }
    match value {
        Some(v) => {
            at.insert(last.clone(), v);
        }
        None => {
            at.remove(last);
        }
    }
    toml::to_string(&table).ok()
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
    #[test]
    fn random_documents_never_panic(
        document in proptest::collection::btree_map(toml_key(), toml_value(), 0..8),
    ) {
        let table: toml::Table = document.into_iter().collect();
        let dir = tempfile::tempdir().unwrap();
        if let Ok(text) = toml::to_string(&table) {
            let _ = DaemonConfig::from_toml_str(&text, Path::new("random.toml"), dir.path());
        }
    }

    #[test]
    fn random_mutations_of_the_shipped_config_never_panic_and_name_the_key(
        pick in proptest::prelude::any::<proptest::sample::Index>(),
        value in proptest::option::of(toml_value()),
    ) {
        let mut paths = Vec::new();
        key_paths(&toml::from_str(&shipped_text()).unwrap(), &[], &mut paths);
        let path = pick.get(&paths);
        let Some(text) = mutated_shipped(path, value) else {
            return Ok(());
        };
        let dir = tempfile::tempdir().unwrap();
        // A refusal names a key (or says the text is not TOML) in every problem.
        if let Err(err) = DaemonConfig::from_toml_str(&text, Path::new("mutated.toml"), dir.path()) {
            proptest::prop_assert!(!err.problems.is_empty());
            for problem in &err.problems {
                let key = problem.split(':').next().unwrap_or_default();
                proptest::prop_assert!(
                    TABLES.iter().any(|t| key.starts_with(t)) || problem.starts_with("not valid TOML"),
                    "{problem}"
                );
            }
        }
    }
}

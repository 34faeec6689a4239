//! Malformed and inconsistent configs through the built binary: `phagent check-config FILE`
//! and `phagent run --config FILE` both exit 2 and name the key and the value (or the path);
//! a good config passes.

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::Output;

use crate::hil::support::{credentials, daemon_config, phagent};

const ENDPOINT: &str = "opc.tcp://localhost:4840/";

fn check_config(path: &Path) -> Output {
    std::process::Command::new(phagent())
        .arg("check-config")
        .arg(path)
        .output()
        .unwrap()
}

fn run(path: &Path) -> Output {
    std::process::Command::new(phagent())
        .args(["run", "--max-ticks", "1", "--config"])
        .arg(path)
        .output()
        .unwrap()
}

/// Both commands refuse `text` with exit code 2 and every needle in stderr; `run` refuses it
/// before it connects or writes anything.
fn assert_refused(dir: &Path, name: &str, text: &str, needles: &[&str]) {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    for (command, out) in [("check-config", check_config(&path)), ("run", run(&path))] {
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{name}: {command} exit code; stderr:\n{stderr}"
        );
        for needle in needles {
            assert!(
                stderr.contains(needle),
                "{name}: {command}: {needle:?} missing in:\n{stderr}"
            );
        }
    }
    assert!(
        !dir.join("state").exists(),
        "{name}: run created its state before the config was valid"
    );
}

fn with_credentials(text: &str, path: &Path) -> String {
    text.replace(
        "security = \"none\"",
        &format!(
            "security = \"none\"\ncredentials_file = {:?}",
            path.display().to_string()
        ),
    )
}

#[test]
fn bad_configs_exit_2_and_name_the_key_and_the_value() {
    let dir = tempfile::tempdir().unwrap();
    let good = daemon_config(dir.path(), ENDPOINT, 2);
    let missing = dir.path().join("no-such-credentials.toml");
    let open_to_all = credentials(dir.path(), "reader", "p");
    std::fs::set_permissions(&open_to_all, std::fs::Permissions::from_mode(0o644)).unwrap();
    let incomplete = dir.path().join("incomplete.toml");
    std::fs::write(&incomplete, "username = \"operator\"\n").unwrap();
    std::fs::set_permissions(&incomplete, std::fs::Permissions::from_mode(0o600)).unwrap();
    let p = |path: &Path| path.display().to_string();
    let cases: Vec<(&str, String, Vec<String>)> = vec![
        (
            "wrong-type",
            good.replace("epochs = 1\n", "epochs = \"one\"\n"),
            vec!["nightly.epochs".into(), "invalid type".into()],
        ),
        (
            "wrong-type-nested",
            good.replace("read_timeout_s = 5.0", "read_timeout_s = true"),
            vec!["field.read_timeout_s".into(), "invalid type".into()],
        ),
        (
            "unknown-table",
            format!("{good}[extras]\nx = 1\n"),
            vec!["extras: unknown table".into()],
        ),
        (
            "unknown-nested-key",
            format!("{good}[control.pi.gains]\nkd_s = 3.0\n"),
            vec!["control.pi.gains".into(), "unknown field `kd_s`".into()],
        ),
        (
            "unknown-node-key",
            format!("{good}colour = \"ns=2;s=Raceway.Colour\"\n"),
            vec!["field.nodes".into(), "unknown field `colour`".into()],
        ),
        (
            "out-of-range",
            good.replace("wall_period_s = 0.003", "wall_period_s = 99.0")
                .replace("read_timeout_s = 5.0", "read_timeout_s = -1.0")
                .replace("epochs = 1\n", "epochs = 0\n")
                .replace("clock = \"plant-tag\"", "clock = \"sundial\""),
            vec![
                "field.read_timeout_s: value -1".into(),
                "nightly.epochs: value 0".into(),
                "loop.clock".into(),
                "sundial".into(),
            ],
        ),
        (
            "wall-period-out-of-range",
            good.replace("wall_period_s = 0.003", "wall_period_s = 99.0"),
            vec!["loop.wall_period_s: value 99".into()],
        ),
        (
            "missing-node-id",
            good.replace("ph = \"ns=2;s=Raceway.pH_S2\"\n", ""),
            vec!["field.nodes".into(), "missing field `ph`".into()],
        ),
        (
            "malformed-node-id",
            good.replace("\"ns=2;s=Raceway.pH_S2\"", "\"Raceway.pH_S2\""),
            vec!["field.nodes.ph".into(), "\"Raceway.pH_S2\"".into()],
        ),
        (
            "credentials-missing",
            with_credentials(&good, &missing),
            vec!["field.credentials_file".into(), p(&missing)],
        ),
        (
            "credentials-readable-by-others",
            with_credentials(&good, &open_to_all),
            vec![
                "field.credentials_file".into(),
                p(&open_to_all),
                "permissions 644".into(),
            ],
        ),
        (
            "credentials-incomplete",
            with_credentials(&good, &incomplete),
            vec![
                "field.credentials_file".into(),
                p(&incomplete),
                "password".into(),
            ],
        ),
    ];
    for (name, text, needles) in &cases {
        let needles: Vec<&str> = needles.iter().map(String::as_str).collect();
        assert_refused(dir.path(), name, text, &needles);
    }

    let good_path = dir.path().join("good.toml");
    let owner_only = credentials(dir.path(), "operator", "p");
    std::fs::write(&good_path, with_credentials(&good, &owner_only)).unwrap();
    let out = check_config(&good_path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("valid"));
}

/// Mode 000: refused for an ordinary user; root reads it anyway, and then it is a usable
/// owner-only file (the daemon never runs as root: systemd/phagent.service).
#[test]
fn an_unreadable_credentials_file_is_refused_unless_it_can_be_read() {
    let dir = tempfile::tempdir().unwrap();
    let locked = credentials(dir.path(), "operator", "p");
    std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o000)).unwrap();
    let text = with_credentials(&daemon_config(dir.path(), ENDPOINT, 2), &locked);
    let readable_anyway = std::fs::File::open(&locked).is_ok();
    if readable_anyway {
        let path = dir.path().join("locked.toml");
        std::fs::write(&path, &text).unwrap();
        let out = check_config(&path);
        assert!(
            out.status.success(),
            "mode 000 as a privileged user: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    } else {
        assert_refused(
            dir.path(),
            "locked",
            &text,
            &[
                "field.credentials_file",
                &locked.display().to_string(),
                "ermission denied",
            ],
        );
    }
}

#[test]
fn a_training_config_file_with_an_unknown_key_or_a_bad_value_exits_2_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data.csv");
    std::fs::write(&data, "not read: the config is checked first\n").unwrap();
    for (text, needle) in [
        ("[fine_tune]\nepoch = 5\n", "fine_tune"),
        (
            "discount_gamma = 1.5\n",
            "discount_gamma: 1.5 is outside [0, 1)",
        ),
        ("preset = \"ppo\"\n", "unknown preset \"ppo\""),
    ] {
        let file = dir.path().join("train.toml");
        std::fs::write(&file, text).unwrap();
        let out = std::process::Command::new(phagent())
            .args(["train", "--dataset"])
            .arg(&data)
            .arg("--out")
            .arg(dir.path().join("policy"))
            .arg("--train-config")
            .arg(&file)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {stderr}");
        assert!(stderr.contains(needle), "{text}: {stderr}");
        assert!(stderr.contains("train.toml"), "{stderr}");
        assert!(!dir.path().join("policy").exists());
    }
}

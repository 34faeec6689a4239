//! `phagent policy …` and `phagent export …` through the binary.

use std::path::Path;
use std::process::{Command, Output};

use chrono::{DateTime, Duration, TimeZone, Utc};
use phagent::agent::artifact::Manifest;
use phagent::control::observation::{Observation, OBSERVATION_DIM};
use phagent::control::{Mode, PerChannel, Sample, TickTime};
use phagent::historian::{Historian, TickRecord};

use crate::agent::support::tiny_artifact;

fn phagent(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_phagent"))
        .args(args)
        .output()
        .unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Runs `args`, checks the exit code, returns stdout and stderr.
fn expect(args: &[&str], code: i32) -> (String, String) {
    let out = phagent(args);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(
        out.status.code(),
        Some(code),
        "{args:?}\nstdout: {stdout}\nstderr: {stderr}"
    );
    (stdout, stderr)
}

#[test]
fn policy_commands_add_list_show_promote_rollback() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let store_arg = store.to_str().unwrap();
    let (first, first_id) = tiny_artifact(dir.path(), 0);
    let (second, second_id) = tiny_artifact(dir.path(), 1);
    let (missing_store, _) = expect(&["policy", "--store", store_arg, "list"], 1);
    assert!(missing_store.is_empty());
    for (path, id) in [(&first, &first_id), (&second, &second_id)] {
        let (out, _) = expect(
            &[
                "policy",
                "--store",
                store_arg,
                "add",
                path.to_str().unwrap(),
            ],
            0,
        );
        assert!(out.contains(id.as_str()), "{out}");
    }
    expect(&["policy", "--store", store_arg, "promote", &first_id], 0);
    expect(
        &[
            "policy", "--store", store_arg, "promote", &second_id, "--reason", "night 1",
        ],
        0,
    );
    let (table, _) = expect(&["policy", "--store", store_arg, "list"], 0);
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 3, "{table}");
    assert!(lines[0].starts_with("version"), "{table}");
    assert!(
        lines[1].starts_with(first_id.as_str()) && lines[1].contains("previous"),
        "{table}"
    );
    assert!(
        lines[2].starts_with(second_id.as_str()) && lines[2].contains("current"),
        "{table}"
    );
    let (json, _) = expect(&["policy", "--store", store_arg, "show", &second_id], 0);
    let manifest: Manifest = serde_json::from_str(&json).unwrap();
    assert_eq!(manifest.version_id, second_id);
    let (out, _) = expect(&["policy", "--store", store_arg, "rollback"], 0);
    assert!(out.contains(first_id.as_str()), "{out}");
    let (_, err) = expect(&["policy", "--store", store_arg, "rollback"], 1);
    assert!(err.contains("none to roll back to"), "{err}");
    let (_, err) = expect(
        &["policy", "--store", store_arg, "promote", "no-such-version"],
        1,
    );
    assert!(err.contains("no version no-such-version"), "{err}");
    let (_, err) = expect(&["policy", "--store", "/nonexistent/store", "list"], 1);
    assert!(err.contains("/nonexistent/store"), "{err}");
    assert!(!Path::new("/nonexistent/store").exists());
    let (_, err) = expect(&["policy", "--store", store_arg, "add", store_arg], 2);
    assert!(err.contains("manifest.json"), "{err}");
    expect(&["policy", "--store", store_arg, "frobnicate"], 2);
}

/// A historian at `db` with `count` nominal PI ticks `step` apart from `start`.
pub(crate) fn write_historian(db: &Path, start: DateTime<Utc>, step: Duration, count: i32) {
    let (mut h, _) = Historian::open(db).unwrap();
    for k in 0..count {
        let t = start + step * k;
        h.record(&TickRecord {
            time: TickTime::new(t, 3600),
            wall_time: t,
            samples: PerChannel::from_fn(|_| Sample::good(8.0, t)),
            read_error: None,
            mode: Mode::Pi,
            active: true,
            usable: true,
            observation: Observation([0.5; OBSERVATION_DIM]),
            co2_setpoint_l_min: 3.0,
            reward: Some(4.0),
            policy_version: None,
            reason: None,
            faults: Vec::new(),
            write_error: None,
        })
        .unwrap();
    }
}

#[test]
fn export_writes_the_ticks_of_the_range_as_csv() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("historian.sqlite");
    let start = Utc
        .with_ymd_and_hms(2023, 11, 14, 23, 0, 0)
        .single()
        .unwrap();
    // Ticks every 10 min from 23:00 on the 14th to 00:50 on the 15th: 6 on each day.
    write_historian(&db, start, Duration::minutes(10), 12);
    let db_arg = db.to_str().unwrap();
    let out_file = dir.path().join("day.csv");
    let check = |from: &str, to: &str, rows: usize| {
        let (stdout, _) = expect(
            &[
                "export", "--db", db_arg, "--from", from, "--to", to, "--csv", "-",
            ],
            0,
        );
        assert_eq!(stdout.lines().count(), rows + 1, "{from} {to}:\n{stdout}");
        assert!(stdout.starts_with("time_utc,utc_offset_s,wall_time_utc,ph,"));
    };
    check("2023-11-15", "2023-11-15", 6);
    check("2023-11-14", "2023-11-15", 12);
    check("2023-11-14T23:30:00Z", "2023-11-15T00:30:00+00:00", 6);
    let (_, err) = expect(
        &[
            "export",
            "--db",
            db_arg,
            "--from",
            "2023-11-14",
            "--to",
            "2023-11-14",
            "--csv",
            out_file.to_str().unwrap(),
        ],
        0,
    );
    assert!(err.contains("6 ticks"), "{err}");
    assert_eq!(
        std::fs::read_to_string(&out_file).unwrap().lines().count(),
        7
    );
    let (_, err) = expect(
        &[
            "export",
            "--db",
            db_arg,
            "--from",
            "yesterday",
            "--to",
            "2023-11-15",
            "--csv",
            "-",
        ],
        2,
    );
    assert!(err.contains("yesterday"), "{err}");
    let (_, err) = expect(
        &[
            "export",
            "--db",
            db_arg,
            "--from",
            "2023-11-16",
            "--to",
            "2023-11-15",
            "--csv",
            "-",
        ],
        2,
    );
    assert!(err.contains("not before"), "{err}");
    let missing = dir.path().join("absent.sqlite");
    let (_, err) = expect(
        &[
            "export",
            "--db",
            missing.to_str().unwrap(),
            "--from",
            "2023-11-14",
            "--to",
            "2023-11-15",
            "--csv",
            "-",
        ],
        1,
    );
    assert!(err.contains("absent.sqlite"), "{err}");
    assert!(!missing.exists(), "export never creates a database");
}

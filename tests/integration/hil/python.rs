//! Interop with Python asyncua (the version toolchain.md names, 2.1.0, from PyPI into a venv
//! under target/): it reads every tag and writes the setpoint and the heartbeat, with security
//! None (anonymous) and Basic256Sha256/SignAndEncrypt (user/password). A venv that cannot be
//! made fails the test with the reason; nothing is skipped.

use std::path::{Path, PathBuf};
use std::process::Command;

use sim_plant::server::{Tag, TagData};

use super::support;

const ASYNCUA: &str = "asyncua==2.1.0";

/// `target/pyenv` with asyncua installed (made once, reused).
pub(super) fn python() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/pyenv");
    let python = venv.join("bin/python");
    let ready = || {
        Command::new(&python)
            .args(["-c", "import asyncua, cryptography"])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if ready() {
        return python;
    }
    let run = |program: &Path, args: &[&str]| {
        let out = Command::new(program)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("cannot run {}: {e}", program.display()));
        assert!(
            out.status.success(),
            "python venv set-up failed: {} {}: {}{}",
            program.display(),
            args.join(" "),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let venv_text = venv.to_string_lossy().into_owned();
    run(Path::new("python3"), &["-m", "venv", &venv_text]);
    run(&venv.join("bin/pip"), &["install", "--quiet", ASYNCUA]);
    assert!(ready(), "asyncua not importable after installing {ASYNCUA}");
    python
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_asyncua_reads_every_tag_and_writes_the_setpoint() {
    let python = python();
    let server = support::start(support::server_config("november-15", 11, true, true)).await;
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/integration/hil/asyncua_check.py");
    let cert_dir = tempfile::tempdir().unwrap();
    for (k, (mode, setpoint)) in [("none", 2.5), ("sign-and-encrypt", 4.25)]
        .into_iter()
        .enumerate()
    {
        let (clock_before, ph_before) = server.with_plant(|p| {
            let TagData::Double(ph) = p.read(Tag::PhS2).data else {
                panic!("pH is a double")
            };
            (p.simulation().time().utc, ph)
        });
        let heartbeat = (k + 1).to_string();
        let args = [
            script.to_string_lossy().into_owned(),
            server.endpoint_url(),
            server.namespace_index().to_string(),
            mode.to_string(),
            support::USER.to_string(),
            support::PASSWORD.to_string(),
            cert_dir.path().to_string_lossy().into_owned(),
            setpoint.to_string(),
            heartbeat,
        ];
        let out = tokio::process::Command::new(&python)
            .args(&args)
            .output()
            .await
            .unwrap();
        assert!(
            out.status.success(),
            "{mode}: asyncua failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let report: serde_json::Value = serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| panic!("{mode}: {e}: {}", String::from_utf8_lossy(&out.stdout)));
        let tags = &report["tags"];
        assert_eq!(tags.as_object().map(|m| m.len()), Some(16), "{report}");
        for (name, tag) in tags.as_object().unwrap() {
            assert_eq!(tag["status"], "Good", "{mode} {name}: {tag}");
        }
        assert_eq!(tags["pH_S2"]["value"].as_f64(), Some(ph_before), "{mode}");
        assert_eq!(tags["pH_S2"]["type"], "Double");
        assert_eq!(tags["Heartbeat"]["type"], "UInt64");
        assert_eq!(tags["PlcLocalControl"]["type"], "Boolean");
        assert_eq!(tags["PlantClock"]["type"], "DateTime");
        assert_eq!(tags["ControllerMode"]["type"], "String");
        assert_eq!(tags["LastFallbackReason"]["type"], "String");
        let clock = |v: &serde_json::Value| {
            chrono::DateTime::parse_from_rfc3339(v.as_str().unwrap_or_default())
                .unwrap_or_else(|e| panic!("{mode}: clock {v}: {e}"))
                .with_timezone(&chrono::Utc)
        };
        assert_eq!(clock(&tags["PlantClock"]["value"]), clock_before, "{mode}");
        assert_eq!(clock(&tags["pH_S2"]["source_time"]), clock_before, "{mode}");
        // The write arrived: the setpoint is the plant's, and the heartbeat stepped 10 s.
        assert_eq!(report["setpoint_after"].as_f64(), Some(setpoint), "{mode}");
        assert_eq!(
            (clock(&report["clock_after"]) - clock_before).num_seconds(),
            10
        );
        assert_eq!(report["read_only_write"], "BadUserAccessDenied", "{mode}");
        let served = server.with_plant(|p| p.read(Tag::Co2SetpointLMin).data);
        assert_eq!(served, TagData::Double(setpoint));
    }
    server.shutdown().await.unwrap();
}

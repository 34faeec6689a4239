//! `phagent run` as a process, started on a damaged state directory, against the real
//! sim-plant server in lockstep: a corrupted historian is kept aside and a new one started, a
//! corrupted current policy is skipped for the one before it; the audit log says so and control
//! runs.

use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};

use chrono::Utc;
use phagent::agent::artifact::WEIGHTS_FILE;
use phagent::historian::Historian;
use phagent::policy_store::PolicyStore;

use crate::agent::support::tiny_artifact;
use crate::hil::support::{self, audit_events, daemon_config, of_kind, phagent};

const TICKS: u64 = 6;

/// Runs `phagent run` on `dir`'s config for [`TICKS`] ticks, nightly job off.
async fn run_daemon(dir: &Path, server: &sim_plant::server::PlantServer) -> Output {
    let config_path = dir.join("phagent.toml");
    let text = daemon_config(dir, &server.endpoint_url(), server.namespace_index())
        .replace("[nightly]\n", "[nightly]\nenabled = false\n");
    std::fs::write(&config_path, text).unwrap();
    tokio::process::Command::new(phagent())
        .args(["run", "--max-ticks", &TICKS.to_string(), "--config"])
        .arg(&config_path)
        .env("OMP_NUM_THREADS", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .await
        .unwrap()
}

/// Every tick of the run has its row and read the plant.
fn assert_control_ran(dir: &Path, stderr: &str) {
    let historian = Historian::open_read_only(&dir.join("state/historian.sqlite")).unwrap();
    assert_eq!(historian.count().unwrap(), TICKS, "{stderr}");
    let rows = historian
        .ticks(
            chrono::DateTime::<Utc>::MIN_UTC,
            chrono::DateTime::<Utc>::MAX_UTC,
        )
        .unwrap();
    assert!(
        rows.iter()
            .all(|r| r.read_error.is_none() && r.write_error.is_none()),
        "{stderr}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupted_historian_is_kept_aside_and_a_new_one_started() {
    let server = support::start(support::server_config("november-15", 3, false, true)).await;
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    std::fs::create_dir_all(&state).unwrap();
    let garbage = b"SQLite format 3\0 but then nothing of a database".repeat(100);
    std::fs::write(state.join("historian.sqlite"), &garbage).unwrap();

    let out = run_daemon(dir.path(), &server).await;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let events = audit_events(&dir.path().join("log"));
    let quarantined = of_kind(&events, "historian_quarantined");
    assert_eq!(quarantined.len(), 1, "{stderr}");
    let kept = PathBuf::from(quarantined[0]["kept_as"].as_str().unwrap());
    assert_eq!(kept.parent(), Some(state.as_path()), "kept beside it");
    assert!(
        kept.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("historian.sqlite.corrupt-"),
        "{}",
        kept.display()
    );
    assert_eq!(std::fs::read(&kept).unwrap(), garbage, "kept as it was");
    assert!(
        !quarantined[0]["reason"].as_str().unwrap().is_empty(),
        "{}",
        quarantined[0]
    );
    // Said on stderr too (journald), with the file it was kept as.
    assert!(
        stderr.contains("historian corrupt") && stderr.contains(&kept.display().to_string()),
        "{stderr}"
    );
    assert_control_ran(dir.path(), &stderr);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupted_current_policy_is_skipped_for_the_one_before_it() {
    let server = support::start(support::server_config("november-15", 3, false, true)).await;
    let dir = tempfile::tempdir().unwrap();
    let store = PolicyStore::open(&dir.path().join("state/policies")).unwrap();
    let older = store.add(&tiny_artifact(dir.path(), 0).0).unwrap();
    let newer = store.add(&tiny_artifact(dir.path(), 1).0).unwrap();
    store.promote(&older, "first").unwrap();
    store.promote(&newer, "second").unwrap();
    // The current version's weights cut in half on disk.
    let weights = store.version_dir(&newer).unwrap().join(WEIGHTS_FILE);
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();

    let out = run_daemon(dir.path(), &server).await;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let events = audit_events(&dir.path().join("log"));
    let failed = of_kind(&events, "policy_load_failed");
    assert_eq!(failed.len(), 1, "{stderr}");
    assert_eq!(failed[0]["version"], newer.as_str());
    let error = failed[0]["error"].as_str().unwrap();
    assert!(
        error.contains("weights checksum") && error.contains(&weights.display().to_string()),
        "{error}"
    );
    let installed = of_kind(&events, "policy_installed");
    assert_eq!(installed.len(), 1, "{stderr}");
    assert_eq!(installed[0]["to"], older.as_str(), "{}", installed[0]);
    assert_control_ran(dir.path(), &stderr);
    server.shutdown().await.unwrap();
}

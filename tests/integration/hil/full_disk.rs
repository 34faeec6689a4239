//! The state directory's filesystem runs full under a running daemon: a 4 MiB tmpfs mounted at
//! the state directory (the test needs the right to mount, as root has; CI runs as root), then
//! filled to the last byte. The loop keeps controlling over OPC UA; the historian and status
//! failures are audited once each and counted; the nightly job does not start below
//! `nightly.min_free_mib`; when space returns the rows are recorded again and the historian
//! passes its integrity check, the policy store still loads and `phagent status` reads.

use std::path::{Path, PathBuf};
use std::time::Duration;

use phagent::control::Mode;
use phagent::daemon::status::Status;
use phagent::historian::Historian;

use super::support;

/// A tmpfs mounted at a directory, unmounted when dropped.
struct Tmpfs {
    at: PathBuf,
}

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Tmpfs {
        std::fs::create_dir_all(at).unwrap();
        let out = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "this test mounts a small tmpfs to fill it (run it as root): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Tmpfs { at: at.to_owned() }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.at)
            .status();
    }
}

/// Writes `path` until the filesystem refuses another byte.
fn fill(path: &Path) {
    use std::io::Write;
    let mut file = std::fs::File::create(path).unwrap();
    let block = vec![0xa5u8; 64 * 1024];
    loop {
        match file.write(&block) {
            Ok(n) if n > 0 => {}
            _ => break,
        }
    }
    // The last partial block.
    while file.write(&[0xa5]).is_ok_and(|n| n == 1) {}
}

/// Polls `done` until it holds; panics after 60 s or when the daemon `pid` is gone.
async fn wait(what: &str, pid: u32, done: impl Fn() -> bool) {
    support::eventually(what, Duration::from_secs(60), || {
        assert!(support::alive(pid), "{what}: the daemon exited");
        done()
    })
    .await;
}

/// Ticks counted by the plant (its heartbeat moves once per daemon Write in lockstep).
fn plant_ticks(server: &sim_plant::server::PlantServer) -> i64 {
    server.with_plant(|p| p.elapsed_s())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_state_disk_costs_rows_never_control_and_everything_resumes() {
    let server = support::start(support::server_config("june-21", 5, false, true)).await;
    // Noon: the controller is active from the first ticks.
    support::advance_to(&server, 12 * 3600);
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let _tmpfs = Tmpfs::mount(&state, "4m");
    // The night's job falls due while the disk is full.
    let config = support::write_daemon_config(
        dir.path(),
        &server,
        0.02,
        &format!(
            "[control]\nprimary = \"pi\"\n[nightly]\nmin_free_mib = 1\nat_local = \"{}\"\n",
            support::local_in(&server, 12)
        ),
    );
    let (mut daemon, pid) = support::spawn_daemon(&config);
    let status_ticks = || Status::read(&state).map(|s| s.ticks).unwrap_or(0);
    wait("30 ticks recorded", pid, || status_ticks() >= 30).await;

    // The disk runs full.
    let filler = state.join("filler");
    fill(&filler);
    let full_at = plant_ticks(&server);
    wait("100 ticks on a full disk", pid, || {
        plant_ticks(&server) >= full_at + 100 * 10
    })
    .await;
    assert!(
        !server.with_plant(|p| p.simulation().plc_local_control_active()),
        "the daemon, not the PLC, has the valve on a full disk"
    );
    let free = phagent::daemon::storage::free_mib(&state).unwrap();
    assert!(free < 0.1, "the state disk is full: {free} MiB free");
    let status = std::process::Command::new(support::phagent())
        .args(["status", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    let shown = String::from_utf8_lossy(&status.stdout);
    assert!(status.status.success(), "{shown}");
    assert!(shown.contains("state directory FULL"), "{shown}");

    // Space returns.
    std::fs::remove_file(&filler).unwrap();
    let back_at = status_ticks();
    wait("ticks recorded again", pid, || {
        status_ticks() >= back_at + 30
    })
    .await;
    support::terminate(&mut daemon, pid).await;

    let events = support::audit_events(&dir.path().join("log"));
    let count = |kind: &str| support::of_kind(&events, kind).len();
    assert_eq!(count("historian_write_failed"), 1, "{events:#?}");
    assert_eq!(count("historian_write_recovered"), 1, "{events:#?}");
    assert_eq!(count("status_write_failed"), 1, "{events:#?}");
    assert_eq!(count("status_write_recovered"), 1, "{events:#?}");
    assert_eq!(
        count("connection_lost"),
        0,
        "control never stopped: {events:#?}"
    );
    assert_eq!(count("nightly_started"), 0, "{events:#?}");
    let skipped = support::of_kind(&events, "nightly_skipped");
    assert_eq!(skipped.len(), 1, "{events:#?}");
    assert!(
        skipped[0]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("below nightly.min_free_mib = 1")),
        "{skipped:?}"
    );
    let recovered = &support::of_kind(&events, "historian_write_recovered")[0];
    let lost = recovered["lost_rows"].as_u64().unwrap();
    assert!(lost >= 50, "rows lost while full: {lost}");

    let historian = Historian::open_read_only(&state.join("historian.sqlite")).unwrap();
    historian.integrity_check().unwrap();
    let rows = historian.count().unwrap();
    let final_status = Status::read(&state).unwrap();
    assert_eq!(
        rows + final_status.historian_rows_lost,
        final_status.ticks,
        "every tick is a row or counted as lost"
    );
    assert_eq!(final_status.historian_rows_lost, lost);
    assert_eq!(final_status.storage_problem, None);
    assert_eq!(final_status.mode, Mode::Pi.name());
    let store = phagent::policy_store::PolicyStore::open_existing(&state.join("policies")).unwrap();
    store.load_current().unwrap();
}

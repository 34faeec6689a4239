//! Sabotaged nightly jobs of `phagent run` (a process, against the real sim-plant server in
//! lockstep) with an installed policy: NaN rewards in the historical data, an exploding
//! learning rate, a training child that hangs (stopped with SIGSTOP) and one that crashes
//! (SIGABRT, as a libtorch abort; a SIGSEGV sent by kill(2) is caught by Rust's stack-overflow
//! handler once, so it is no reliable crash). Each time the candidate is rejected or the job is failed and killed, the current
//! policy stays installed and in the store, the reason is in the audit log, and control never
//! stops; the daemon then stops cleanly on SIGTERM. SIGHUP with a broken file is refused and the
//! running config stays; with a good one it is taken.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use phagent::agent::Preset;
use phagent::policy_store::PolicyStore;
use phagent::training::{train_command, TrainOverrides};
use sim_plant::server::PlantServer;

use super::support::{self, audit_events, children_of, local_in, of_kind, phagent, signal};

/// A generated day of the PI's transitions and a policy trained on it, installed as current.
fn install_policy(dir: &Path) -> (PathBuf, String) {
    let data = dir.join("historical.csv");
    let out = std::process::Command::new(phagent())
        .args(["dataset", "generate", "--scenario", "april-15", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let artifact = dir.join("initial");
    let overrides = TrainOverrides {
        epochs: Some(2),
        steps_per_epoch: Some(100),
        seed: Some(5),
        learning_rate: None,
    };
    train_command(&data, &artifact, Preset::Td3Bc, None, overrides).unwrap();
    let store = PolicyStore::open(&dir.join("state/policies")).unwrap();
    let id = store.add(&artifact).unwrap();
    store.promote(&id, "test set-up").unwrap();
    (data, id)
}

/// `data` with every reward NaN (the phagent-transitions v2 column `reward`).
fn with_nan_rewards(data: &Path, out: &Path) {
    let text = std::fs::read_to_string(data).unwrap();
    let mut lines = text.lines();
    let mut result = String::new();
    let version = lines.next().unwrap();
    let header = lines.next().unwrap();
    result.push_str(&format!("{version}\n{header}\n"));
    let column = header
        .split(',')
        .position(|c| c == "reward")
        .expect("a reward column");
    for line in lines {
        let fields: Vec<&str> = line
            .split(',')
            .enumerate()
            .map(|(i, f)| if i == column { "NaN" } else { f })
            .collect();
        result.push_str(&fields.join(","));
        result.push('\n');
    }
    std::fs::write(out, result).unwrap();
}

enum Sabotage {
    NanRewards,
    ExplodingLearningRate,
    HangingChild,
    CrashingChild,
}

struct Night<'a> {
    server: &'a PlantServer,
    dir: &'a Path,
    historical: &'a Path,
}

impl Night<'_> {
    fn tables(
        nightly_at: &str,
        epochs: usize,
        time_limit_s: f64,
        extra: &str,
        historical: &Path,
    ) -> String {
        format!(
            "[control]\nprimary = \"agent\"\n\
             [agent]\nhistorical_dataset = {historical:?}\n\
             [nightly]\nat_local = \"{nightly_at}\"\nepochs = {epochs}\nsteps_per_epoch = 100\n\
             time_limit_s = {time_limit_s:?}\n{extra}\n",
            historical = historical.display().to_string()
        )
    }

    /// One daemon run with the night's job sabotaged; returns the job's verdict event.
    async fn run(&self, sabotage: Sabotage) -> serde_json::Value {
        let nan_data = self.dir.join("nan-rewards.csv");
        // The hanging and crashing children are given work for far longer than the signal
        // takes to reach them (50 epochs).
        let (historical, epochs, time_limit_s, extra) = match sabotage {
            Sabotage::NanRewards => {
                with_nan_rewards(self.historical, &nan_data);
                (nan_data.as_path(), 2, 120.0, "")
            }
            Sabotage::ExplodingLearningRate => (self.historical, 2, 120.0, "learning_rate = 10.0"),
            Sabotage::HangingChild => (self.historical, 50, 4.0, ""),
            Sabotage::CrashingChild => (self.historical, 50, 120.0, ""),
        };
        let config = support::write_daemon_config(
            self.dir,
            self.server,
            0.003,
            &Self::tables(
                &local_in(self.server, 2),
                epochs,
                time_limit_s,
                extra,
                historical,
            ),
        );
        let log_dir = self.dir.join("log");
        let events_now = |dir: &Path| {
            if dir.exists() {
                audit_events(dir)
            } else {
                Vec::new()
            }
        };
        let events_before = events_now(&log_dir).len();
        let (mut daemon, pid) = support::spawn_daemon(&config);
        if matches!(sabotage, Sabotage::HangingChild | Sabotage::CrashingChild) {
            let deadline = Instant::now() + Duration::from_secs(120);
            let child = loop {
                if let Some(c) = children_of(pid).first().copied() {
                    break c;
                }
                assert!(Instant::now() < deadline, "no training child");
                tokio::time::sleep(Duration::from_millis(5)).await;
            };
            tokio::time::sleep(Duration::from_millis(300)).await;
            match sabotage {
                Sabotage::HangingChild => signal(child, "STOP"),
                _ => signal(child, "ABRT"),
            }
        }
        let deadline = Instant::now() + Duration::from_secs(180);
        let verdict = loop {
            let events = events_now(&log_dir);
            let verdict = events[events_before.min(events.len())..]
                .iter()
                .find(|e| {
                    ["nightly_failed", "candidate_rejected", "candidate_accepted"]
                        .contains(&e["event"].as_str().unwrap_or_default())
                })
                .cloned();
            if let Some(v) = verdict {
                break v;
            }
            assert!(Instant::now() < deadline, "no verdict of the night");
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        eprintln!(
            "verdict: {} {}",
            verdict["event"],
            verdict["reason"].as_str().unwrap_or_default()
        );
        support::terminate(&mut daemon, pid).await;
        let events = audit_events(&log_dir);
        let stops = of_kind(&events[events_before..], "stopping");
        assert_eq!(stops.len(), 1);
        assert_eq!(stops[0]["reason"], "shutdown requested");
        verdict
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sabotaged_nights_leave_the_current_policy_installed_with_the_reason_logged() {
    let server = support::start(support::server_config("june-21", 13, false, true)).await;
    support::advance_to(&server, 10 * 3600);
    let dir = tempfile::tempdir().unwrap();
    let (historical, current) = install_policy(dir.path());
    let night = Night {
        server: &server,
        dir: dir.path(),
        historical: &historical,
    };
    let current_of = || {
        PolicyStore::open_existing(&dir.path().join("state/policies"))
            .unwrap()
            .load_current()
            .unwrap()
            .map(|c| c.version_id)
    };

    let verdict = night.run(Sabotage::NanRewards).await;
    let text = verdict.to_string();
    assert!(
        verdict["event"] == "nightly_failed" || verdict["event"] == "candidate_rejected",
        "NaN rewards: {text}"
    );
    assert!(
        text.contains("NaN") || text.contains("not finite"),
        "{text}"
    );
    assert_eq!(current_of().as_deref(), Some(current.as_str()));

    let verdict = night.run(Sabotage::ExplodingLearningRate).await;
    assert_ne!(verdict["event"], "candidate_accepted", "{verdict}");
    assert_eq!(current_of().as_deref(), Some(current.as_str()));

    let verdict = night.run(Sabotage::HangingChild).await;
    assert_eq!(verdict["event"], "nightly_failed", "{verdict}");
    assert!(
        verdict["reason"]
            .as_str()
            .unwrap_or_default()
            .contains("still running after nightly.time_limit_s"),
        "{verdict}"
    );
    assert_eq!(current_of().as_deref(), Some(current.as_str()));

    let verdict = night.run(Sabotage::CrashingChild).await;
    assert_eq!(verdict["event"], "nightly_failed", "{verdict}");
    assert!(
        verdict["reason"]
            .as_str()
            .unwrap_or_default()
            .contains("signal"),
        "{verdict}"
    );
    assert_eq!(current_of().as_deref(), Some(current.as_str()));

    // Every run installed the stored policy at start and kept it.
    let events = audit_events(&dir.path().join("log"));
    let installs = of_kind(&events, "policy_installed");
    assert_eq!(installs.len(), 4, "{installs:?}");
    assert!(installs.iter().all(|e| e["to"] == current.as_str()));
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_refuses_a_broken_file_keeps_control_and_takes_a_good_one() {
    let server = support::start(support::server_config("june-21", 17, false, true)).await;
    support::advance_to(&server, 10 * 3600);
    let dir = tempfile::tempdir().unwrap();
    let tables = "[nightly]\nenabled = false\n";
    let config = support::write_daemon_config(dir.path(), &server, 0.01, tables);
    let good = std::fs::read_to_string(&config).unwrap();
    let (mut daemon, pid) = support::spawn_daemon(&config);
    let log_dir = dir.path().join("log");
    let wait_event = |kind: &'static str, count: usize| {
        let log_dir = log_dir.clone();
        async move {
            let deadline = Instant::now() + Duration::from_secs(30);
            loop {
                if log_dir.exists() && of_kind(&audit_events(&log_dir), kind).len() >= count {
                    return;
                }
                assert!(Instant::now() < deadline, "no {kind} event #{count}");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    };
    wait_event("first_good_read", 1).await;
    let plant_s = || server.with_plant(|p| p.elapsed_s());

    // A broken file: refused, with the key; control goes on.
    std::fs::write(
        &config,
        good.replace("enabled = false", "enabled = \"sometimes\""),
    )
    .unwrap();
    signal(pid, "HUP");
    wait_event("config_rejected", 1).await;
    let before = plant_s();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(
        plant_s() > before,
        "the daemon still ticks after a refused reload"
    );
    let events = audit_events(&log_dir);
    let rejected = of_kind(&events, "config_rejected");
    assert!(
        rejected[0].to_string().contains("nightly.enabled"),
        "{}",
        rejected[0]
    );

    // A good one with a new setpoint and a new field timeout: taken, the field settings named
    // as needing a restart.
    std::fs::write(
        &config,
        good.replace("[nightly]", "[control]\nsetpoint_ph = 7.9\n[nightly]")
            .replace("read_timeout_s = 5.0", "read_timeout_s = 4.0"),
    )
    .unwrap();
    signal(pid, "HUP");
    // The reload names the keys needing a restart first, then says the file is loaded: wait
    // for the second `config_loaded` (the first is the start's), or the log may be read between.
    wait_event("config_loaded", 2).await;
    wait_event("config_needs_restart", 1).await;
    let events = audit_events(&log_dir);
    let reloads: Vec<_> = of_kind(&events, "config_loaded")
        .into_iter()
        .filter(|e| e["reload"] == true)
        .collect();
    assert_eq!(reloads.len(), 1, "{events:?}");
    let restart = of_kind(&events, "config_needs_restart");
    assert!(restart[0].to_string().contains("field"), "{}", restart[0]);

    support::terminate(&mut daemon, pid).await;
    server.shutdown().await.unwrap();
}

//! `phagent run` as a process against the real sim-plant server in lockstep: from noon of one
//! simulated day to the evening of the third, two nightly jobs (train, then fine-tune or train
//! again), the gate's verdicts in the audit log, one historian row per tick, ten plant seconds
//! apart (no tick lost while the training child runs), and `phagent status` on the result.

use std::process::Stdio;

use phagent::historian::Historian;

use super::support::{self, audit_events, of_kind, phagent};

/// Ticks of one plant hour.
const TICKS_PER_HOUR: u64 = 360;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_nights_of_the_daemon_with_their_jobs_and_a_row_per_tick() {
    let server = support::start(support::server_config("november-test", 7, false, true)).await;
    // From noon of the first day (half a day of operation before the first night) to 23:00 of
    // the third: both nights, and the second one's 23 plant hours to finish its job in.
    support::advance_to(&server, 12 * 3600);
    let dir = tempfile::tempdir().unwrap();
    // Nights that cost little CPU: the training child runs at nice 10, so on a loaded machine
    // its wall time grows while the lockstep plant's days (2 ms a tick) do not; the preset's
    // 1 000 critic-only steps would be most of it.
    let train_config = dir.path().join("train.toml");
    std::fs::write(
        &train_config,
        "preset = \"residual\"\ncritic_pretraining_steps = 20\n",
    )
    .unwrap();
    let config_path = support::write_daemon_config(
        dir.path(),
        &server,
        0.002,
        &format!(
            "[control]\nprimary = \"agent\"\n\
             [nightly]\nepochs = 1\nsteps_per_epoch = 20\ntrain_epochs = 1\n\
             train_steps_per_epoch = 20\ntrain_config = {:?}\ntime_limit_s = 300.0\n",
            train_config.display().to_string()
        ),
    );
    let ticks = (12 + 24 + 23) * TICKS_PER_HOUR;
    let output = tokio::process::Command::new(phagent())
        .args(["run", "--config"])
        .arg(&config_path)
        .args(["--max-ticks", &ticks.to_string()])
        .env("OMP_NUM_THREADS", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .await
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "phagent run failed:\n{stderr}");

    let events = audit_events(&dir.path().join("log"));
    let started = of_kind(&events, "nightly_started");
    assert_eq!(started.len(), 2, "two nights, two jobs:\n{stderr}");
    assert_eq!(
        started[0]["kind"], "train",
        "no policy yet: the first night trains"
    );
    assert!(of_kind(&events, "nightly_failed").is_empty(), "{stderr}");
    let verdicts: Vec<_> = events
        .iter()
        .filter(|e| e["event"] == "candidate_accepted" || e["event"] == "candidate_rejected")
        .collect();
    assert_eq!(verdicts.len(), 2, "{stderr}");
    for v in &verdicts {
        let version = v["version"].as_str().unwrap_or_default();
        assert!(!version.is_empty(), "{v}");
        // An acceptance says what the gate measured, a rejection which check failed.
        if v["event"] == "candidate_accepted" {
            assert!(
                v["evidence"]
                    .as_str()
                    .is_some_and(|s| s.contains("check cost")),
                "{v}"
            );
        } else {
            let reason = v["reason"].as_str().unwrap_or_default();
            assert!(
                reason.starts_with(&format!("gate: candidate {version}: ")),
                "{v}"
            );
        }
    }
    let accepted = of_kind(&events, "candidate_accepted").len();
    assert_eq!(
        of_kind(&events, "policy_installed").len(),
        accepted,
        "every accepted candidate is installed"
    );
    let stopping = of_kind(&events, "stopping");
    assert_eq!(stopping.len(), 1);
    assert_eq!(stopping[0]["ticks"], ticks);
    // The loop is never held up by the nightly job (a training run takes minutes): no tick
    // started 5 s late, however loaded the machine. The bounds of a quiet machine are the
    // daemon benchmark's (`cargo bench --bench daemon -- latency`).
    let lateness = stopping[0]["max_lateness_s"].as_f64().unwrap();
    assert!(lateness < 5.0, "a tick started {lateness} s late");

    let (historian, report) = Historian::open(&dir.path().join("state/historian.sqlite")).unwrap();
    assert!(report.quarantined.is_none());
    assert_eq!(historian.count().unwrap(), ticks, "one row per tick");
    let rows = historian
        .ticks(
            chrono::DateTime::<chrono::Utc>::MIN_UTC,
            chrono::DateTime::<chrono::Utc>::MAX_UTC,
        )
        .unwrap();
    for pair in rows.windows(2) {
        let gap = (pair[1].time.utc - pair[0].time.utc).num_seconds();
        assert_eq!(
            gap, 10,
            "consecutive rows at {} and {}",
            pair[0].time.utc, pair[1].time.utc
        );
    }
    assert!(
        rows.iter().any(|r| r.active),
        "the controller was active by day"
    );
    assert!(rows
        .iter()
        .all(|r| r.read_error.is_none() && r.write_error.is_none()));

    // A report per night: the day's indices, modes and the night's verdict, with its plots.
    assert_eq!(of_kind(&events, "day_report_written").len(), 2, "{stderr}");
    for day in ["2023-11-14", "2023-11-15"] {
        let path = dir.path().join(format!("state/reports/{day}.md"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
        assert!(text.contains(&format!("# Plant day {day}")), "{text}");
        assert!(
            text.contains("ACCEPTED") || text.contains("REJECTED"),
            "the night's verdict is in the report:\n{text}"
        );
        assert!(dir
            .path()
            .join(format!("state/reports/{day}/ph.png"))
            .is_file());
    }
    // On demand, for a day of the historian (the third, unfinished), and refused for a day it
    // has no tick of.
    let on_demand = std::process::Command::new(phagent())
        .args(["report", "--config"])
        .arg(&config_path)
        .args(["--day", "2023-11-16", "--out"])
        .arg(dir.path().join("reports"))
        .output()
        .unwrap();
    assert!(on_demand.status.success(), "{on_demand:?}");
    assert!(dir.path().join("reports/2023-11-16.md").is_file());
    let none = std::process::Command::new(phagent())
        .args(["report", "--config"])
        .arg(&config_path)
        .args(["--day", "2023-01-01"])
        .output()
        .unwrap();
    assert_eq!(none.status.code(), Some(2), "{none:?}");
    assert!(String::from_utf8_lossy(&none.stderr).contains("no tick on local date 2023-01-01"));

    // Both candidates are kept in the store, whatever the verdict.
    let store =
        phagent::policy_store::PolicyStore::open(&dir.path().join("state/policies")).unwrap();
    assert_eq!(store.list().unwrap().len(), 2);

    let status = std::process::Command::new(phagent())
        .args(["status", "--config"])
        .arg(&config_path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    assert!(text.contains("daemon:         stopped"), "{text}");
    assert!(text.contains(&format!("(tick {ticks})")), "{text}");
}

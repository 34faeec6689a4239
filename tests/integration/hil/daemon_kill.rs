//! `phagent run` killed with SIGKILL again and again on one state directory, against one
//! plant (the real sim-plant server in lockstep): at random ticks, while the nightly training
//! child runs, and between the end of training and the candidate's verdict (store, gate,
//! promotion, install). After every kill: the historian passes SQLite's integrity check and
//! keeps every row of the ticks the plant saw but the last ones in flight to the recorder, the policy store's
//! current version loads, no training child is left running, and the next start controls
//! again.
//!
//! 20 trials by default; `PHAGENT_KILL_TRIALS` sets another number, `PHAGENT_KILL_SEED` the
//! seed of the kill points (printed, so that a failing sequence can be replayed).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use phagent::historian::Historian;
use phagent::policy_store::PolicyStore;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_plant::server::PlantServer;

use super::support::{self, alive, audit_events, children_of, local_in, of_kind, phagent};

#[derive(Clone, Copy, Debug, PartialEq)]
enum KillPoint {
    /// After a random number of ticks.
    Tick(u64),
    /// While the training child runs, a random time after it started.
    Training(Duration),
    /// After the child finished, a random time into the store / gate / promotion.
    Verdict(Duration),
}

fn env_number(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn plant_s(server: &PlantServer) -> i64 {
    server.with_plant(|p| p.elapsed_s())
}

async fn wait_until(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !done() {
        assert!(Instant::now() < deadline, "{what}: not within {limit:?}");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

struct Trial<'a> {
    server: &'a PlantServer,
    dir: &'a Path,
}

impl Trial<'_> {
    fn config(&self, nightly_at: &str) -> PathBuf {
        support::write_daemon_config(
            self.dir,
            self.server,
            0.02,
            &format!(
                "[control]\nprimary = \"agent\"\n\
                 [nightly]\nat_local = \"{nightly_at}\"\nepochs = 2\nsteps_per_epoch = 200\n\
                 train_epochs = 2\ntrain_steps_per_epoch = 200\ntime_limit_s = 300.0\n"
            ),
        )
    }

    fn historian(&self) -> PathBuf {
        self.dir.join("state/historian.sqlite")
    }

    /// Rows in the historian (0 before the first run).
    fn rows(&self) -> u64 {
        if !self.historian().exists() {
            return 0;
        }
        let h = Historian::open_read_only(&self.historian())
            .unwrap_or_else(|e| panic!("historian after a kill: {e}"));
        h.integrity_check()
            .unwrap_or_else(|e| panic!("historian integrity after a kill: {e}"));
        h.count().unwrap()
    }

    fn store(&self) -> PolicyStore {
        PolicyStore::open(&self.dir.join("state/policies")).unwrap()
    }

    /// Starts the daemon, kills it at `point`, returns the plant ticks it ran.
    async fn run_and_kill(&self, point: KillPoint) -> i64 {
        let nightly_at = match point {
            KillPoint::Tick(_) => local_in(self.server, 12 * 60),
            _ => local_in(self.server, 2),
        };
        let config = self.config(&nightly_at);
        let before = plant_s(self.server);
        let (mut daemon, pid) = support::spawn_daemon(&config);
        let server = self.server;
        let mut trainer = None;
        match point {
            KillPoint::Tick(n) => {
                wait_until("ticks", Duration::from_secs(60), || {
                    plant_s(server) >= before + 10 * n as i64
                })
                .await;
            }
            KillPoint::Training(after) => {
                wait_until("training child", Duration::from_secs(120), || {
                    trainer = children_of(pid).first().copied();
                    trainer.is_some()
                })
                .await;
                tokio::time::sleep(after).await;
            }
            KillPoint::Verdict(after) => {
                wait_until("training child", Duration::from_secs(120), || {
                    trainer = children_of(pid).first().copied();
                    trainer.is_some()
                })
                .await;
                let child = trainer.take();
                wait_until("training done", Duration::from_secs(120), || {
                    child.is_none_or(|c| !alive(c))
                })
                .await;
                tokio::time::sleep(after).await;
            }
        }
        daemon.start_kill().unwrap();
        daemon.wait().await.unwrap();
        if let Some(child) = trainer {
            wait_until(
                "the training child gone with its daemon",
                Duration::from_secs(5),
                || !alive(child),
            )
            .await;
        }
        (plant_s(self.server) - before) / 10
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_at_random_points_loses_nothing_committed_and_control_resumes() {
    let trials = env_number("PHAGENT_KILL_TRIALS", 20);
    let seed = env_number("PHAGENT_KILL_SEED", 8);
    eprintln!("{trials} kill trials, seed {seed}");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let server = support::start(support::server_config("june-21", 9, false, true)).await;
    // Mid-morning: the culture is active, every tick is a controlled one.
    support::advance_to(&server, 10 * 3600);
    let dir = tempfile::tempdir().unwrap();
    let trial = Trial {
        server: &server,
        dir: dir.path(),
    };
    let mut lost_worst = 0;
    let mut points = Vec::new();
    for k in 0..trials {
        let point = match k % 5 {
            0..=2 => KillPoint::Tick(rng.random_range(3..80)),
            3 => KillPoint::Training(Duration::from_millis(rng.random_range(0..1500))),
            _ => KillPoint::Verdict(Duration::from_millis(rng.random_range(0..3000))),
        };
        points.push(point);
        let rows_before = trial.rows();
        let ticks = trial.run_and_kill(point).await;
        let rows = trial.rows();
        let added = rows - rows_before;
        // Every tick the plant saw was read first; the last ones may still have been on their
        // way to the recorder (the channel between the loop and the recorder thread), nothing
        // committed is lost.
        let lost = ticks - added as i64;
        assert!(
            (0..=2).contains(&lost),
            "trial {k} ({point:?}): the plant ran {ticks} ticks, the historian got {added} rows"
        );
        lost_worst = lost_worst.max(lost);
        let store = trial.store();
        if let Some(current) = store
            .load_current()
            .unwrap_or_else(|e| panic!("trial {k} ({point:?}): current policy: {e}"))
        {
            assert!(
                current.skipped.is_empty(),
                "trial {k}: {:?}",
                current.skipped
            );
        }
        for v in store.list().unwrap() {
            assert!(v.problem.is_none(), "trial {k}: version {v:?}");
        }
    }
    eprintln!("kill points {points:?}; worst rows lost at a kill: {lost_worst}");

    // A last start: it controls, cleans up what the kills left, and stops cleanly.
    let config = trial.config(&local_in(&server, 12 * 60));
    let rows_before = trial.rows();
    let output = tokio::process::Command::new(phagent())
        .args(["run", "--config"])
        .arg(&config)
        .args(["--max-ticks", "30"])
        .env("OMP_NUM_THREADS", "1")
        .output()
        .await
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(trial.rows(), rows_before + 30);
    let events = audit_events(&dir.path().join("log"));
    let stops = of_kind(&events, "stopping");
    assert_eq!(stops.len(), 1, "only the last run stopped by itself");
    assert_eq!(stops[0]["reason"], "tick limit reached");
    let staging: Vec<_> = std::fs::read_dir(dir.path().join("state/policies/staging"))
        .unwrap()
        .collect();
    assert!(staging.is_empty(), "staging left: {staging:?}");
    server.shutdown().await.unwrap();
}

//! The daemon (in process, `daemon::run`) against the real server in scaled time (×20: one
//! 10 s tick every 0.5 s of wall time) while the server goes away: the PLC's local PI takes the
//! valve within three sampling periods and holds the pH, the daemon reconnects within 5 s of
//! the server's return and takes the valve back from the flow the PLC applied, and every tick
//! has its historian row; the same through five restarts of the server and a two-minute hang.

use std::time::{Duration, Instant};

use chrono::Timelike;
use phagent::control::{Channel, Mode};
use phagent::daemon::{self, DaemonConfig, RunOptions, TickSummary};
use phagent::field::NodeIds;
use phagent::historian::Historian;
use sim_plant::model::Site;
use sim_plant::server::ServeConfig;

use super::support;

const SCALE: f64 = 20.0;

fn scaled_server_config() -> ServeConfig {
    let text = format!(
        "[plant]\nscenario = \"november-15\"\nseed = 3\n\
         [time]\nmode = \"scaled\"\nscale = {SCALE}\n\
         [server]\nport = 0\npki_dir = {:?}\ntrust_client_certs = true\n\
         [[endpoints]]\nsecurity = \"none\"\nanonymous = true\n",
        support::pki_root().join("server")
    );
    ServeConfig::from_toml_str(&text, "faults", std::path::Path::new("."))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn config(dir: &std::path::Path, endpoint_url: &str, ns: u16) -> DaemonConfig {
    let text = format!(
        "[paths]\nstate_dir = \"state\"\nlog_dir = \"log\"\n\
         [loop]\nwall_period_s = {wall}\nclock = \"plant-tag\"\n\
         [nightly]\nenabled = false\n\
         [field]\nendpoint_url = \"{endpoint_url}\"\nsecurity = \"none\"\npki_dir = {pki:?}\n\
         trust_server_certs = true\nread_timeout_s = 0.3\nwrite_timeout_s = 0.3\n\
         connect_timeout_s = 1.0\nbackoff_initial_s = 0.1\nbackoff_max_s = 0.5\n\
         {nodes}",
        nodes = NodeIds::sim_plant_defaults(ns)
            .without_status()
            .to_toml_table(),
        wall = 10.0 / SCALE,
        pki = support::pki_root().join("client").display().to_string(),
    );
    DaemonConfig::from_toml_str(&text, &dir.join("phagent.toml"), dir)
        .unwrap_or_else(|e| panic!("{e}"))
}

async fn wait_for(
    progress: &mut tokio::sync::watch::Receiver<TickSummary>,
    what: &str,
    limit: Duration,
    done: impl Fn(&TickSummary) -> bool,
) -> TickSummary {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(s) = Some(progress.borrow().clone()).filter(|s| done(s)) {
            return s;
        }
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "{what}: not within {limit:?}");
        let _ = tokio::time::timeout(left, progress.changed()).await;
    }
}

/// The scaled server fast-forwarded to late morning (its PLC's local PI in control) and the
/// daemon in process against it, with its progress and shutdown.
struct Rig {
    server: sim_plant::server::PlantServer,
    dir: tempfile::TempDir,
    progress: tokio::sync::watch::Receiver<TickSummary>,
    shutdown: tokio_util::sync::CancellationToken,
    run: tokio::task::JoinHandle<Result<daemon::RunReport, daemon::DaemonError>>,
    /// The progress once the daemon had controlled for 20 ticks.
    in_control: TickSummary,
}

/// Whether the PLC's local PI has the valve.
fn plc_local(server: &sim_plant::server::PlantServer) -> bool {
    server.with_plant(|p| p.simulation().plc_local_control_active())
}

async fn late_morning_daemon() -> Rig {
    let server = support::start(scaled_server_config()).await;
    server.with_plant(|p| {
        while p.simulation().time().local().hour() < 11 {
            p.advance(600);
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), &server.endpoint_url(), server.namespace_index());
    let (progress_tx, progress) = tokio::sync::watch::channel(TickSummary::default());
    let shutdown = tokio_util::sync::CancellationToken::new();
    let run = tokio::spawn(daemon::run(
        config,
        RunOptions {
            progress: Some(progress_tx),
            shutdown: shutdown.clone(),
            trainer_exe: Some(env!("CARGO_BIN_EXE_phagent").into()),
            ..RunOptions::default()
        },
    ));
    let mut progress = progress;
    // The daemon takes over and controls for a while.
    let in_control = wait_for(
        &mut progress,
        "daemon in control",
        Duration::from_secs(30),
        |s| s.ticks >= 20 && s.mode == Some(Mode::Pi),
    )
    .await;
    Rig {
        server,
        dir,
        progress,
        shutdown,
        run,
        in_control,
    }
}

/// Stops the daemon and returns the historian's rows, after checking there is one per tick.
async fn stop_and_read(
    dir: &tempfile::TempDir,
    shutdown: tokio_util::sync::CancellationToken,
    run: tokio::task::JoinHandle<Result<daemon::RunReport, daemon::DaemonError>>,
) -> Vec<phagent::historian::TickRecord> {
    shutdown.cancel();
    let report = run.await.unwrap().unwrap();
    let historian = Historian::open_read_only(&dir.path().join("state/historian.sqlite")).unwrap();
    assert_eq!(
        historian.count().unwrap(),
        report.ticks,
        "a row for every tick"
    );
    historian
        .ticks(
            chrono::DateTime::<chrono::Utc>::MIN_UTC,
            chrono::DateTime::<chrono::Utc>::MAX_UTC,
        )
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_five_minute_outage_goes_to_the_plc_and_back_without_a_bump() {
    let Rig {
        server,
        dir,
        mut progress,
        shutdown,
        run,
        in_control,
    } = late_morning_daemon().await;
    assert!(in_control.field_connected);
    assert!(!plc_local(&server), "the daemon holds the valve");

    // Five plant minutes without a server.
    server.stop().await.unwrap();
    let lost_at = server.with_plant(|p| p.simulation().time().utc);
    let outage = Duration::from_secs_f64(300.0 / SCALE);
    let (takeover_after_s, worst_error_ph) =
        watch_plant(&server, lost_at, outage, Duration::from_millis(50)).await;
    let takeover_after_s = takeover_after_s.expect("the PLC's local PI took over");
    // The heartbeat's last change is at most one period before the loss: 3 periods = 30 s.
    assert!(
        takeover_after_s <= 30,
        "PLC took over {takeover_after_s} s after the loss"
    );
    assert!(
        worst_error_ph <= 0.3,
        "pH left the ±0.3 band by {worst_error_ph}"
    );

    server.restart().await.unwrap();
    let back = Instant::now();
    let after = wait_for(&mut progress, "reconnected", Duration::from_secs(10), |s| {
        s.field_connected && s.mode == Some(Mode::Pi)
    })
    .await;
    let reconnect = back.elapsed();
    assert!(
        reconnect <= Duration::from_secs(5),
        "reconnected after {reconnect:?}"
    );
    wait_for(&mut progress, "valve back", Duration::from_secs(10), |s| {
        s.ticks >= after.ticks + 5
    })
    .await;
    assert!(!plc_local(&server), "the daemon took the valve back");
    let rows = stop_and_read(&dir, shutdown, run).await;
    let failed = rows.iter().filter(|r| r.read_error.is_some()).count();
    assert!(
        failed >= 10,
        "reads failed during the outage ({failed} ticks)"
    );
    // The first good tick after the outage starts from the flow the PLC was applying.
    let first_back = rows
        .iter()
        .skip_while(|r| r.read_error.is_none())
        .find(|r| r.read_error.is_none() && r.active)
        .expect("a good active tick after the outage");
    let measured = first_back.samples[Channel::Co2Flow].value;
    assert!(
        (first_back.co2_setpoint_l_min - measured).abs() <= 0.5,
        "bump at reconnection: setpoint {} vs applied {measured}",
        first_back.co2_setpoint_l_min
    );
    server.shutdown().await.unwrap();
}

/// The plant's view: PLC local control, plant time, true pH at S2.
/// Watches the plant for `duration` of wall time, polling every `poll`: the plant seconds from
/// `since` to the first sample with the PLC's local PI in control, if any, and the largest
/// |pH − 8| seen.
async fn watch_plant(
    server: &sim_plant::server::PlantServer,
    since: chrono::DateTime<chrono::Utc>,
    duration: Duration,
    poll: Duration,
) -> (Option<i64>, f64) {
    let end = Instant::now() + duration;
    let mut takeover_after_s = None;
    let mut worst_error_ph: f64 = 0.0;
    while Instant::now() < end {
        let (local, t, ph) = plant_view(server);
        if local && takeover_after_s.is_none() {
            takeover_after_s = Some((t - since).num_seconds());
        }
        worst_error_ph = worst_error_ph.max((ph - 8.0).abs());
        tokio::time::sleep(poll).await;
    }
    (takeover_after_s, worst_error_ph)
}

fn plant_view(
    server: &sim_plant::server::PlantServer,
) -> (bool, chrono::DateTime<chrono::Utc>, f64) {
    server.with_plant(|p| {
        let sim = p.simulation();
        (
            sim.plc_local_control_active(),
            sim.time().utc,
            sim.truth().ph(Site::S2),
        )
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn five_server_restarts_and_a_two_minute_hang_are_ridden_through() {
    let Rig {
        server,
        dir,
        mut progress,
        shutdown,
        run,
        ..
    } = late_morning_daemon().await;
    let mut worst_error_ph: f64 = 0.0;
    let mut reconnects = Vec::new();
    // Five restarts, each 20 plant seconds down (under the PLC's 25 s heartbeat timeout).
    for k in 0..5 {
        server.stop().await.unwrap();
        let down_until = Instant::now() + Duration::from_secs_f64(20.0 / SCALE);
        while Instant::now() < down_until {
            worst_error_ph = worst_error_ph.max((plant_view(&server).2 - 8.0).abs());
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        server.restart().await.unwrap();
        let back = Instant::now();
        let s = wait_for(
            &mut progress,
            "reconnected after a restart",
            Duration::from_secs(10),
            |s| s.field_connected,
        )
        .await;
        reconnects.push(back.elapsed());
        wait_for(
            &mut progress,
            "control again",
            Duration::from_secs(10),
            |t| t.ticks >= s.ticks + 10,
        )
        .await;
        assert!(
            !plant_view(&server).0,
            "restart {k}: the daemon holds the valve"
        );
    }
    // A two-minute hang: the port answers nothing, the reads time out, the PLC takes over.
    let hang_from = plant_view(&server).1;
    let hang = Duration::from_secs_f64(120.0 / SCALE);
    server.hang(hang);
    let (takeover_after_s, worst_in_hang) =
        watch_plant(&server, hang_from, hang, Duration::from_millis(20)).await;
    worst_error_ph = worst_error_ph.max(worst_in_hang);
    let takeover_after_s = takeover_after_s.expect("the PLC took over during the hang");
    assert!(
        takeover_after_s <= 30,
        "PLC took over {takeover_after_s} s into the hang"
    );
    let after_hang = Instant::now();
    let s = wait_for(
        &mut progress,
        "reconnected after the hang",
        Duration::from_secs(10),
        |s| s.field_connected && s.mode == Some(Mode::Pi),
    )
    .await;
    reconnects.push(after_hang.elapsed());
    wait_for(&mut progress, "valve back", Duration::from_secs(10), |t| {
        t.ticks >= s.ticks + 5
    })
    .await;
    assert!(!plant_view(&server).0, "the daemon took the valve back");
    eprintln!("reconnections after 5 restarts and a hang: {reconnects:?}; worst |pH - 8| {worst_error_ph:.3}");
    for (k, r) in reconnects.iter().enumerate() {
        assert!(*r <= Duration::from_secs(5), "reconnection {k} took {r:?}");
    }
    assert!(
        worst_error_ph <= 0.3,
        "pH left the ±0.3 band by {worst_error_ph}"
    );
    let rows = stop_and_read(&dir, shutdown, run).await;
    // Every return to control starts from the flow the plant applied (no bump).
    let mut failing = false;
    let mut returns = 0;
    for r in &rows {
        if r.read_error.is_some() {
            failing = true;
        } else if failing && r.active {
            failing = false;
            returns += 1;
            let measured = r.samples[Channel::Co2Flow].value;
            assert!(
                (r.co2_setpoint_l_min - measured).abs() <= 0.5,
                "bump at reconnection {returns}: setpoint {} vs applied {measured}",
                r.co2_setpoint_l_min
            );
        }
    }
    assert!(returns >= 2, "reads failed and came back ({returns} times)");
    server.shutdown().await.unwrap();
}

/// Whether the daemon's status file (under `dir`) reads and `done` holds of it.
fn status_is(
    dir: &std::path::Path,
    done: impl Fn(&phagent::daemon::status::Status) -> bool,
) -> bool {
    phagent::daemon::status::Status::read(&dir.join("state")).is_ok_and(|s| done(&s))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn writes_refused_hand_the_valve_to_the_plc_and_plc_in_control_is_raised_then_cleared() {
    let Rig {
        server,
        dir,
        shutdown,
        run,
        ..
    } = late_morning_daemon().await;
    assert!(!plc_local(&server));
    // The PLC refuses every Write (its panel in local): its watchdog takes the valve.
    server.apply_fault(sim_plant::server::PlantFault::RefuseWrites);
    let limit = Duration::from_secs(30);
    support::eventually("plc_in_control raised", limit, || {
        status_is(dir.path(), |s| {
            s.plc_in_control.as_deref().is_some_and(|p| {
                p.contains("every write refused") && p.contains("BadUserAccessDenied")
            })
        })
    })
    .await;
    support::eventually("the PLC takes the valve", limit, || plc_local(&server)).await;
    // Writes accepted again: the daemon has the valve back and the alarm clears.
    server.end_fault(sim_plant::server::PlantFault::RefuseWrites);
    support::eventually("plc_in_control cleared", limit, || {
        status_is(dir.path(), |s| {
            s.plc_in_control.is_none() && s.mode == "pid"
        })
    })
    .await;
    support::eventually("the PLC hands the valve back", limit, || {
        !plc_local(&server)
    })
    .await;
    let rows = stop_and_read(&dir, shutdown, run).await;
    assert!(
        rows.iter().any(|r| r
            .write_error
            .as_deref()
            .is_some_and(|e| e.contains("BadUserAccessDenied"))),
        "the refused writes are in the historian"
    );
}

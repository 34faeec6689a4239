//! Faults on demand and on a schedule, end to end through the daemon's client: frozen,
//! bad-quality, NaN and out-of-range tags reach the control snapshot as such; a hang makes the
//! client's read time out while the plant runs on; the client reconnects by itself after a drop
//! of every connection and after a restart with downtime; a recalibration step and a stuck CO2
//! valve show in the readings; the controller's status reaches the plant's tags.

use std::time::{Duration, Instant};

use phagent::control::Quality;
use phagent::field::{ControllerStatus, FieldCommand, FieldError, FieldIo, OpcUaField, Security};
use sim_plant::server::{PlantServer, Tag, TagData, TagFault};

use super::support;

async fn tick(field: &mut impl FieldIo, heartbeat: u64) {
    field
        .write(FieldCommand {
            co2_setpoint_l_min: 1.0,
            heartbeat,
            status: None,
        })
        .await
        .unwrap_or_else(|e| panic!("tick {heartbeat}: {e}"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frozen_bad_and_nan_tags_reach_the_snapshot() {
    let server = support::start(support::server_config("november-15", 5, false, true)).await;
    let mut field = support::client(&support::field_config(&server, Security::None, None)).await;
    let before = field.read().await.unwrap();
    assert_eq!(before.snapshot.ph.quality, Quality::Good);
    server.set_fault(Tag::PhS2, TagFault::Freeze);
    server.set_fault(Tag::IrradianceWM2, TagFault::BadQuality);
    server.set_fault(Tag::DissolvedOxygenS2Percent, TagFault::Force(f64::NAN));
    server.set_fault(Tag::CultureTemperatureC, TagFault::Force(250.0));
    tick(&mut field, 1).await;
    tick(&mut field, 2).await;
    let r = field.read().await.unwrap();
    let plant = r.plant_time.unwrap();
    assert_eq!((plant - before.plant_time.unwrap()).num_seconds(), 20);
    assert_eq!(
        r.snapshot.ph, before.snapshot.ph,
        "frozen: value and source time held"
    );
    assert_eq!(r.snapshot.irradiance_w_m2.quality, Quality::Bad);
    assert_eq!(r.snapshot.irradiance_w_m2.source_time, plant);
    assert!(r.snapshot.dissolved_oxygen_percent.value.is_nan());
    assert_eq!(r.snapshot.culture_temperature_c.value, 250.0);
    assert_eq!(r.snapshot.air_flow_l_min.quality, Quality::Good);
    server.clear_faults();
    let r = field.read().await.unwrap();
    assert_eq!(r.snapshot.ph.source_time, plant);
    assert_eq!(r.snapshot.irradiance_w_m2.quality, Quality::Good);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_client_reconnects_by_itself_after_a_restart_and_an_outage() {
    let server = support::start(support::server_config("november-15", 5, false, true)).await;
    let mut field = support::client(&support::field_config(&server, Security::None, None)).await;
    tick(&mut field, 1).await;
    let t1 = field.read().await.unwrap().plant_time.unwrap();

    // Drop every connection and come back at once: the next ticks recover without help.
    server.restart().await.unwrap();
    let mut recovered = None;
    for attempt in 0..50 {
        match field.read().await {
            Ok(r) => {
                recovered = Some((attempt, r));
                break;
            }
            Err(e) => {
                assert!(!e.is_refusal(), "{e}");
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
        }
    }
    let (_, r) = recovered.expect("reconnected within 5 s");
    assert_eq!(
        r.plant_time,
        Some(t1),
        "the plant kept its state across the restart"
    );
    tick(&mut field, 2).await;

    // Down for a while: calls fail fast (no hang), typed as connection problems.
    server.stop().await.unwrap();
    let started = std::time::Instant::now();
    for _ in 0..5 {
        let e = field.read().await.unwrap_err();
        assert!(
            matches!(
                e,
                FieldError::Connect { .. }
                    | FieldError::NotConnected { .. }
                    | FieldError::Request { .. }
                    | FieldError::Timeout { .. }
            ),
            "{e}"
        );
    }
    assert!(started.elapsed().as_secs_f64() < 15.0);
    server.restart().await.unwrap();
    let mut back = false;
    for _ in 0..60 {
        if let Ok(r) = field.read().await {
            assert_eq!(
                (r.plant_time.unwrap() - t1).num_seconds(),
                10,
                "one heartbeat change since t1"
            );
            back = true;
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    assert!(back, "reconnected after the outage");
    assert!(field.is_connected());
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_plc_takes_over_while_the_heartbeat_is_silent_and_hands_back() {
    let server = support::start(support::server_config("november-15", 5, false, true)).await;
    let mut field = support::client(&support::field_config(&server, Security::None, None)).await;
    tick(&mut field, 1).await;
    tick(&mut field, 2).await;
    assert_eq!(field.read().await.unwrap().plc_local_control, Some(false));
    // The daemon is silent for a minute of plant time (PLC heartbeat timeout: 30 s).
    server.with_plant(|p| p.advance(60));
    assert_eq!(field.read().await.unwrap().plc_local_control, Some(true));
    tick(&mut field, 3).await;
    assert_eq!(field.read().await.unwrap().plc_local_control, Some(false));
    server.shutdown().await.unwrap();
}

/// Reads until a read succeeds (at most `within`); returns the reading and the errors seen.
async fn read_until_ok(
    field: &mut OpcUaField,
    within: Duration,
) -> (phagent::field::FieldReading, Vec<FieldError>) {
    let started = Instant::now();
    let mut errors = Vec::new();
    loop {
        match field.read().await {
            Ok(r) => return (r, errors),
            Err(e) => {
                assert!(!e.is_refusal(), "{e}");
                errors.push(e);
                assert!(
                    started.elapsed() < within,
                    "no read within {within:?}: {errors:?}"
                );
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
}

fn plant_s(server: &PlantServer) -> i64 {
    server.with_plant(|p| p.elapsed_s())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hang_times_the_read_out_while_the_scaled_plant_runs_on() {
    let mut config = support::server_config("november-15", 5, false, true);
    config.time = sim_plant::server::TimeMode::Scaled { factor: 50.0 };
    let server = support::start(config).await;
    let mut field_config = support::field_config(&server, Security::None, None);
    field_config.read_timeout_s = 0.5;
    field_config.connect_timeout_s = 0.5;
    let mut field = support::client(&field_config).await;
    field.read().await.unwrap();
    let before_s = plant_s(&server);
    server.hang(Duration::from_secs(3));
    let started = Instant::now();
    let e = field.read().await.unwrap_err();
    let waited = started.elapsed().as_secs_f64();
    assert_eq!(
        e,
        FieldError::Timeout {
            operation: "read",
            timeout_s: 0.5
        }
    );
    // Not before the timeout; the upper bound only says the read did not wait for the hang.
    assert!((0.45..5.0).contains(&waited), "timed out after {waited} s");
    // A reconnection is accepted by the front but not answered: bounded by the connect timeout.
    let started = Instant::now();
    let e = field.read().await.unwrap_err();
    assert!(
        matches!(&e, FieldError::Connect { message, .. } if message.contains("no answer within 0.5 s")),
        "{e}"
    );
    assert!(started.elapsed() < Duration::from_secs(5));
    assert!(server.is_hung());
    let during_s = plant_s(&server);
    assert!(
        during_s - before_s >= 25,
        "the plant ran on during the hang: {before_s} -> {during_s}"
    );
    let (reading, _) = read_until_ok(&mut field, Duration::from_secs(10)).await;
    assert!(!server.is_hung());
    assert_eq!(reading.snapshot.ph.quality, Quality::Good);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scheduled_connection_faults_act_at_the_first_request_after_their_time() {
    let schedule = "[[faults]]\nat_s = 20\nkind = \"hang\"\nduration_s = 1.5\n\
                    [[faults]]\nat_s = 40\nkind = \"drop\"\n\
                    [[faults]]\nat_s = 60\nkind = \"restart\"\nduration_s = 1.0\n";
    let config = support::server_config_with("november-15", 5, false, true, schedule);
    let server = support::start(config).await;
    let mut field_config = support::field_config(&server, Security::None, None);
    field_config.read_timeout_s = 0.5;
    field_config.connect_timeout_s = 0.5;
    let mut field = support::client(&field_config).await;
    tick(&mut field, 1).await;
    // The write that reaches 20 s is answered; the read after it hangs.
    tick(&mut field, 2).await;
    assert_eq!(plant_s(&server), 20);
    let e = field.read().await.unwrap_err();
    assert!(
        matches!(
            e,
            FieldError::Timeout {
                operation: "read",
                ..
            }
        ),
        "{e}"
    );
    let (r, _) = read_until_ok(&mut field, Duration::from_secs(10)).await;
    assert_eq!(r.snapshot.ph.quality, Quality::Good);
    assert_eq!(
        plant_s(&server),
        20,
        "lockstep: nothing moved during the hang"
    );
    // Drop at 40 s: the next request loses its connection, the client reconnects at once.
    // That request is usually this read, but it may be the client library's own keep-alive
    // (then the session is back before the read is sent and the read succeeds): whether the
    // read saw an error first depends on that race, so it is not asserted.
    tick(&mut field, 3).await;
    tick(&mut field, 4).await;
    let (r, _) = read_until_ok(&mut field, Duration::from_secs(5)).await;
    assert_eq!(
        (r.plant_time.unwrap() - server.with_plant(|p| p.simulation().start_time().utc))
            .num_seconds(),
        40
    );
    // Restart at 60 s with 1 s down: calls fail fast meanwhile, then the same plant is back.
    tick(&mut field, 5).await;
    tick(&mut field, 6).await;
    let started = Instant::now();
    let (_, errors) = read_until_ok(&mut field, Duration::from_secs(15)).await;
    assert!(
        started.elapsed() >= Duration::from_millis(900),
        "down for a second: {:?} {errors:?}",
        started.elapsed()
    );
    assert!(server.is_serving().await);
    assert_eq!(
        plant_s(&server),
        60,
        "the plant kept its state across the restart"
    );
    tick(&mut field, 7).await;
    assert_eq!(plant_s(&server), 70);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recalibration_step_and_a_stuck_co2_valve_show_in_the_readings() {
    let schedule =
        "[[faults]]\nat_s = 30\nkind = \"recalibration\"\ntag = \"ph_s2\"\nvalue = 0.3\n\
                    [[faults]]\nat_s = 30\nkind = \"stuck_actuator\"\nvalue = 5.0\n";
    let faulty = support::start(support::server_config_with(
        "november-15",
        5,
        false,
        true,
        schedule,
    ))
    .await;
    let clean = support::start(support::server_config("november-15", 5, false, true)).await;
    let mut on_faulty =
        support::client(&support::field_config(&faulty, Security::None, None)).await;
    let mut on_clean = support::client(&support::field_config(&clean, Security::None, None)).await;
    let mut ph_offsets = Vec::new();
    let mut co2_flows = Vec::new();
    for heartbeat in 1..=5 {
        tick(&mut on_faulty, heartbeat).await;
        tick(&mut on_clean, heartbeat).await;
        let a = on_faulty.read().await.unwrap().snapshot;
        let b = on_clean.read().await.unwrap().snapshot;
        assert_eq!(
            a.ph.quality,
            Quality::Good,
            "a recalibration error looks good"
        );
        ph_offsets.push(((a.ph.value - b.ph.value) * 100.0).round() / 100.0);
        co2_flows.push((a.co2_flow_l_min.value, b.co2_flow_l_min.value));
    }
    // 10, 20, 30 s: none yet (at 30 s the sample was taken before the step); 40, 50 s: +0.3.
    assert_eq!(ph_offsets, vec![0.0, 0.0, 0.0, 0.3, 0.3]);
    // The setpoint is 1 L/min throughout: the stuck valve meters 5 L/min from 31 s on.
    for (k, (stuck, free)) in co2_flows.iter().enumerate() {
        if k < 3 {
            assert_eq!(stuck, free, "tick {k}: the same plant before the fault");
        } else {
            assert_eq!(*stuck, 5.0, "tick {k}: {co2_flows:?}");
            assert!((free - 1.0).abs() < 0.15, "tick {k}: {co2_flows:?}");
        }
    }
    faulty.shutdown().await.unwrap();
    clean.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_controller_status_reaches_the_plant_tags_after_the_setpoint_and_heartbeat() {
    let server = support::start(support::server_config("november-15", 5, false, true)).await;
    let mut field = support::client(&support::field_config(&server, Security::None, None)).await;
    let served = |tag| {
        server.with_plant(|p| match p.read(tag).data {
            TagData::String(s) => s,
            other => panic!("{tag}: {other:?}"),
        })
    };
    let command = |heartbeat, mode: &str| FieldCommand {
        co2_setpoint_l_min: 2.5,
        heartbeat,
        status: Some(ControllerStatus {
            mode: mode.to_string(),
            policy_version: "rl-ft 2026-12-12".to_string(),
            last_fallback_reason: "ph: stale".to_string(),
        }),
    };
    field.write(command(1, "fallback")).await.unwrap();
    assert_eq!(field.status_refusal(), None);
    assert_eq!(served(Tag::ControllerMode), "fallback");
    assert_eq!(served(Tag::PolicyVersion), "rl-ft 2026-12-12");
    assert_eq!(served(Tag::LastFallbackReason), "ph: stale");
    assert_eq!(plant_s(&server), 10, "the heartbeat advanced the plant");
    // A mode the plant does not know: the setpoint and heartbeat still apply, the write is Ok,
    // the refusal is kept.
    field.write(command(2, "PID")).await.unwrap();
    let refusal = field.status_refusal().cloned().expect("refused");
    assert_eq!(
        (refusal.key, refusal.value.as_str(), refusal.status.as_str()),
        ("controller_mode", "PID", "BadOutOfRange")
    );
    assert_eq!(served(Tag::ControllerMode), "fallback", "unchanged");
    assert_eq!(plant_s(&server), 20);
    // No status this tick: the tags keep the last one.
    tick(&mut field, 3).await;
    assert_eq!(served(Tag::PolicyVersion), "rl-ft 2026-12-12");
    server.shutdown().await.unwrap();
}

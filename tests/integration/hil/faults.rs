//! Faults on demand, end to end: frozen, bad-quality and NaN tags reach the control snapshot
//! as such, and the client reconnects by itself after the server drops every connection and
//! after it is down for a while.

use phagent::control::Quality;
use phagent::field::{FieldCommand, FieldError, FieldIo, Security};
use sim_plant::server::{Tag, TagFault};

use super::support;

async fn tick(field: &mut impl FieldIo, heartbeat: u64) {
    field
        .write(FieldCommand {
            co2_setpoint_l_min: 1.0,
            heartbeat,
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
    let mut server = support::start(support::server_config("november-15", 5, false, true)).await;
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

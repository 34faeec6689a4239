//! One simulated day with the nominal PI through OPC UA gives the in-process runner's indices,
//! with the controller's status strings written in every tick's Write (after the setpoint and
//! the heartbeat): they neither delay nor disturb the lockstep.
//!
//! Tolerance: none (exact equality). Every value crosses OPC UA as an IEEE double, the plant
//! clock and source timestamps are whole seconds (exact in OPC UA's 100 ns DateTime), and in
//! lockstep the server applies (setpoint, heartbeat) and advances 10 one-second steps exactly
//! where `closed_loop::run` does, so the same seed gives the same sequence bit for bit. Any
//! difference is a defect of the field path (a dropped tick, a wrong quality, a lost digit).

use phagent::closed_loop::{self, compute_indices, IndexTick, PhInput, RunTotals};
use phagent::control::{ControlConfig, Controller, Mode, Quality, Switch, TickTime};
use phagent::field::{ControllerStatus, FieldCommand, FieldIo, Security};
use sim_plant::clock::PlantTime;
use sim_plant::model::Site;
use sim_plant::server::{Tag, TagData};

use super::support;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_day_over_opc_ua_in_lockstep_gives_the_closed_loop_indices() {
    let config = support::server_config("november-15", 7, false, true);
    let reference = {
        let mut controller = Controller::new(ControlConfig::default()).unwrap();
        closed_loop::run(config.sim.clone(), &mut controller, PhInput::LastSample).unwrap()
    };
    let server = support::start(config).await;
    let field_config = support::field_config(&server, Security::None, None);
    let mut field = support::client(&field_config).await;
    let mut controller = Controller::new(ControlConfig::default()).unwrap();
    let setpoint_ph = controller.config().setpoint_ph;
    let mut heartbeat: u64 = 0;
    let mut last_mode = Mode::Idle;
    let mut ticks = Vec::new();
    let mut setpoints = Vec::new();
    let mut local_control_ticks = 0usize;
    let mut last_fallback_reason = String::new();
    let mut fallback_reasons_written = 0usize;
    let biomass_at_start_g = server.with_plant(|p| p.simulation().truth().biomass_g());
    loop {
        let (finished, true_ph, irradiance_w_m2) = server.with_plant(|p| {
            let sim = p.simulation();
            (
                sim.is_finished(),
                sim.truth().ph(Site::S2),
                sim.weather().global_irradiance_w_m2,
            )
        });
        if finished {
            break;
        }
        let reading = field.read().await.unwrap();
        let plant_utc = reading.plant_time.expect("plant clock tag");
        if reading.plc_local_control == Some(true) {
            local_control_ticks += 1;
        }
        let now = TickTime::new(
            plant_utc,
            PlantTime { utc: plant_utc }.utc_offset_hours() * 3600,
        );
        let decision = controller.step(&reading.snapshot, now);
        heartbeat += 1;
        if let Some(reason) = &decision.reason {
            last_fallback_reason = reason.to_string();
            fallback_reasons_written += 1;
        }
        field
            .write(FieldCommand {
                co2_setpoint_l_min: decision.co2_setpoint_l_min,
                heartbeat,
                status: Some(ControllerStatus {
                    mode: decision.mode.name().to_string(),
                    policy_version: format!("pi-nominal tick {heartbeat}"),
                    last_fallback_reason: last_fallback_reason.clone(),
                }),
            })
            .await
            .unwrap();
        assert_eq!(field.status_refusal(), None, "tick {heartbeat}");
        last_mode = decision.mode;
        setpoints.push(decision.co2_setpoint_l_min);
        // As `Measurement::usable`: the value only when good and finite.
        let measured = reading.snapshot.ph;
        let measured_ph = if measured.quality == Quality::Good && measured.value.is_finite() {
            measured.value
        } else {
            f64::NAN
        };
        ticks.push(IndexTick {
            active: decision.active,
            activated: decision.switch == Switch::Activated,
            true_error_ph: setpoint_ph - true_ph,
            measured_error_ph: setpoint_ph - measured_ph,
            co2_setpoint_l_min: decision.co2_setpoint_l_min,
            fallback: decision.mode == Mode::Fallback,
            irradiance_w_m2,
        });
    }
    let totals = server.with_plant(|p| RunTotals::of(p.simulation(), biomass_at_start_g));
    let indices = compute_indices(&ticks, controller.config().tick_period_s, &totals);
    assert_eq!(ticks.len(), reference.ticks.len(), "one tick per 10 s");
    let reference_setpoints: Vec<f64> = reference
        .ticks
        .iter()
        .map(|t| t.decision.co2_setpoint_l_min)
        .collect();
    assert!(
        setpoints == reference_setpoints,
        "first differing tick: {:?}",
        setpoints
            .iter()
            .zip(&reference_setpoints)
            .position(|(a, b)| a != b)
    );
    assert_eq!(indices, reference.indices);
    // The run controls something: active for hours, the PLC stays remote after the handover.
    assert!(indices.active_time_s > 4.0 * 3600.0, "{indices:?}");
    assert!(
        local_control_ticks <= 1,
        "{local_control_ticks} ticks in local control"
    );
    // The last tick's status is what the plant's SCADA sees.
    let served = |tag| {
        server.with_plant(|p| match p.read(tag).data {
            TagData::String(s) => s,
            other => panic!("{tag}: {other:?}"),
        })
    };
    assert_eq!(served(Tag::ControllerMode), last_mode.name());
    assert_eq!(
        served(Tag::PolicyVersion),
        format!("pi-nominal tick {heartbeat}")
    );
    assert_eq!(served(Tag::LastFallbackReason), last_fallback_reason);
    eprintln!("{fallback_reasons_written} ticks with a fallback or idle reason");
    server.shutdown().await.unwrap();
}

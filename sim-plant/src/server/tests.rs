//! Tests of the plant core (lockstep, faults, writes) and of the start-up errors.

use std::path::Path;

use super::*;
use crate::params::PlantParams;
use crate::scenario::Scenario;
use crate::sim::SimConfig;

fn core(time: TimeMode) -> PlantCore {
    let scenario = Scenario::by_name("november-15").unwrap();
    let mut config = SimConfig::new(scenario, PlantParams::default());
    config.warm_up_days = 0;
    PlantCore::new(Simulation::new(config).unwrap(), time)
}

fn double(v: TagValue) -> f64 {
    match v.data {
        TagData::Double(x) => x,
        other => panic!("not a double: {other:?}"),
    }
}

#[test]
fn lockstep_advances_one_period_per_heartbeat_change_only() {
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 });
    let t0 = plant.simulation().time().utc;
    plant.write_heartbeat(1);
    assert_eq!((plant.simulation().time().utc - t0).num_seconds(), 10);
    plant.write_heartbeat(1);
    assert_eq!(
        (plant.simulation().time().utc - t0).num_seconds(),
        10,
        "same value: no step"
    );
    plant.write_heartbeat(2);
    assert_eq!((plant.simulation().time().utc - t0).num_seconds(), 20);
    let clock = plant.read(Tag::PlantClock);
    assert_eq!(
        clock.data,
        TagData::DateTime(t0 + chrono::Duration::seconds(20))
    );
    assert_eq!(plant.read(Tag::Heartbeat).data, TagData::UInt64(2));
    // Realtime mode: a heartbeat never steps the plant (its clock task does).
    let mut free = core(TimeMode::Realtime);
    let t1 = free.simulation().time().utc;
    free.write_heartbeat(5);
    assert_eq!(free.simulation().time().utc, t1);
}

#[test]
fn setpoint_writes_are_checked_and_served_back() {
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 });
    assert_eq!(plant.write_co2_setpoint(4.5), Ok(()));
    assert_eq!(double(plant.read(Tag::Co2SetpointLMin)), 4.5);
    for bad in [f64::NAN, f64::INFINITY, -0.5] {
        let e = plant.write_co2_setpoint(bad).unwrap_err().to_string();
        assert!(e.starts_with("tag co2_setpoint_l_min: value"), "{e}");
    }
    assert_eq!(
        double(plant.read(Tag::Co2SetpointLMin)),
        4.5,
        "refused writes change nothing"
    );
}

#[test]
fn tag_faults_freeze_degrade_or_force_what_is_served() {
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 });
    plant.write_heartbeat(1);
    let before = plant.read(Tag::PhS2);
    assert!(before.good);
    plant.set_fault(Tag::PhS2, TagFault::Freeze);
    plant.set_fault(Tag::IrradianceWM2, TagFault::BadQuality);
    plant.set_fault(Tag::DissolvedOxygenS2Percent, TagFault::Force(f64::NAN));
    plant.write_heartbeat(2);
    plant.write_heartbeat(3);
    let now = plant.simulation().time().utc;
    assert_eq!(
        plant.read(Tag::PhS2),
        before,
        "frozen: old value and old timestamp"
    );
    let irradiance = plant.read(Tag::IrradianceWM2);
    assert!(!irradiance.good);
    assert_eq!(irradiance.source_time, now);
    let dissolved = plant.read(Tag::DissolvedOxygenS2Percent);
    assert!(double(dissolved.clone()).is_nan() && dissolved.good);
    plant.clear_faults();
    let live = plant.read(Tag::PhS2);
    assert_eq!(live.source_time, now);
    assert!(plant.read(Tag::IrradianceWM2).good);
}

#[test]
fn a_bad_sensor_is_served_with_bad_quality() {
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 });
    plant
        .simulation_mut()
        .sensors_mut()
        .sensor_mut(crate::sensors::Channel::PhS2)
        .set_bad_quality(true);
    plant.write_heartbeat(1);
    assert!(!plant.read(Tag::PhS2).good);
    assert!(plant.read(Tag::PhS1).good);
}

fn config_text(port: u16, pki: &Path) -> String {
    format!(
        "[server]\nport = {port}\npki_dir = {pki:?}\n[[endpoints]]\nsecurity = \"none\"\nanonymous = true\n"
    )
}

fn start_error(text: &str) -> ServerError {
    let config = ServeConfig::from_toml_str(text, "t.toml", Path::new("/")).unwrap();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    match runtime.block_on(PlantServer::start(config)) {
        Ok(_) => panic!("server started"),
        Err(e) => e,
    }
}

#[test]
fn a_port_in_use_is_reported_with_exit_code_3() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let dir = tempfile_dir("port");
    let e = start_error(&config_text(port, &dir));
    assert_eq!(
        e.to_string(),
        format!("listen address 127.0.0.1:{port}: port already in use")
    );
    assert_eq!(e.exit_code(), 3);
}

#[test]
fn an_unusable_pki_directory_is_reported_with_exit_code_4() {
    let dir = tempfile_dir("pki");
    let file = dir.join("not-a-directory");
    std::fs::write(&file, b"x").unwrap();
    let e = start_error(&config_text(0, &file));
    assert!(
        e.to_string().starts_with(&format!(
            "pki directory {}: cannot be created",
            file.display()
        )),
        "{e}"
    );
    assert_eq!(e.exit_code(), 4);
}

#[test]
fn a_bad_config_has_exit_code_2() {
    let e = ServerError::from(
        ServeConfig::from_toml_str("[time]\nmode = \"warp\"\n", "t.toml", Path::new("."))
            .unwrap_err(),
    );
    assert!(e.to_string().starts_with("config file t.toml:"), "{e}");
    assert_eq!(e.exit_code(), 2);
}

fn tempfile_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "sim-plant-server-test-{name}-{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn the_scaled_clock_runs_the_plant_by_itself_and_stops_with_the_server() {
    let dir = tempfile_dir("scaled");
    let text = format!(
        "[plant]\nwarm_up_days = 0\n[time]\nmode = \"scaled\"\nscale = 600.0\n{}",
        config_text(0, &dir)
    );
    let config = ServeConfig::from_toml_str(&text, "t.toml", Path::new("/")).unwrap();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let server = PlantServer::start(config).await.unwrap();
        assert!(server.is_serving().await);
        assert_ne!(server.port(), 0);
        let t0 = server.with_plant(|p| p.simulation().time().utc);
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
        let t1 = server.with_plant(|p| p.simulation().time().utc);
        let advanced_s = (t1 - t0).num_seconds();
        // 0.5 s at 600x is 300 plant seconds; allow for a slow, shared machine.
        assert!((60..=400).contains(&advanced_s), "advanced {advanced_s} s");
        // A heartbeat does not step a free-running plant.
        let before = server.with_plant(|p| {
            p.write_heartbeat(7);
            p.simulation().time().utc
        });
        let after = server.with_plant(|p| p.simulation().time().utc);
        assert_eq!(before, after);
        server.shutdown().await.unwrap();
    });
}

fn schedule(text: &str) -> Vec<ScheduledFault> {
    let text = format!("[[endpoints]]\nsecurity = \"none\"\nanonymous = true\n{text}");
    ServeConfig::from_toml_str(&text, "t.toml", Path::new("."))
        .unwrap_or_else(|e| panic!("{e}"))
        .faults
}

#[test]
fn scheduled_tag_faults_start_and_end_on_plant_time() {
    let faults = schedule(
        "[[faults]]\nat_s = 25\nkind = \"freeze\"\ntag = \"ph_s2\"\nduration_s = 20\n\
         [[faults]]\nat_s = 30\nkind = \"bad_quality\"\ntag = \"irradiance_w_m2\"\n\
         [[faults]]\nat_s = 30\nkind = \"nan\"\ntag = \"dissolved_oxygen_s2_percent\"\nduration_s = 10\n\
         [[faults]]\nat_s = 30\nkind = \"out_of_range\"\ntag = \"culture_temperature_c\"\nvalue = 250.0\n",
    );
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 }).with_schedule(&faults);
    plant.write_heartbeat(1);
    plant.write_heartbeat(2);
    assert_eq!(plant.elapsed_s(), 20);
    assert!(plant.read(Tag::IrradianceWM2).good, "not yet");
    plant.write_heartbeat(3);
    // The freeze started at 25 s (between two 1 s steps of the tick): held since then.
    let frozen = plant.read(Tag::PhS2);
    let t0 = plant.simulation().start_time().utc;
    assert_eq!(frozen.source_time, t0 + chrono::Duration::seconds(25));
    assert!(!plant.read(Tag::IrradianceWM2).good);
    assert!(double(plant.read(Tag::DissolvedOxygenS2Percent)).is_nan());
    let temperature = plant.read(Tag::CultureTemperatureC);
    assert_eq!(
        (double(temperature.clone()), temperature.good),
        (250.0, true)
    );
    plant.write_heartbeat(4);
    assert_eq!(plant.read(Tag::PhS2), frozen, "still frozen at 40 s");
    assert!(
        double(plant.read(Tag::DissolvedOxygenS2Percent)).is_finite(),
        "the NaN lasted 10 s"
    );
    plant.write_heartbeat(5);
    let live = plant.read(Tag::PhS2);
    assert_eq!(
        live.source_time,
        t0 + chrono::Duration::seconds(50),
        "freeze over at 45 s"
    );
    assert!(
        !plant.read(Tag::IrradianceWM2).good,
        "no duration: for good"
    );
}

#[test]
fn a_recalibration_step_shifts_the_instrument_reading_not_the_plant() {
    let faults = schedule(
        "[[faults]]\nat_s = 30\nkind = \"recalibration\"\ntag = \"ph_s2\"\nvalue = 0.3\nduration_s = 60\n",
    );
    let mut with = core(TimeMode::Lockstep { tick_period_s: 10 }).with_schedule(&faults);
    let mut without = core(TimeMode::Lockstep { tick_period_s: 10 });
    let mut offsets = Vec::new();
    for heartbeat in 1..=10 {
        with.write_heartbeat(heartbeat);
        without.write_heartbeat(heartbeat);
        let shown = |p: &PlantCore| p.simulation().readings().ph_s2.value;
        offsets.push(((shown(&with) - shown(&without)) * 100.0).round() / 100.0);
        assert_eq!(
            with.simulation().truth().ph(crate::model::Site::S2),
            without.simulation().truth().ph(crate::model::Site::S2),
            "the plant is untouched while the PLC drives nothing"
        );
    }
    // Readings at 10..100 s: offset from the first sample after 30 s to the one at 90 s.
    assert_eq!(
        offsets,
        vec![0.0, 0.0, 0.0, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.0],
        "the served value comes from the instrument"
    );
    assert!(
        with.read(Tag::PhS2).good,
        "a recalibration error looks good"
    );
}

#[test]
fn a_stuck_co2_valve_holds_its_flow_whatever_the_setpoint() {
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 });
    plant.write_co2_setpoint(4.0).unwrap();
    for heartbeat in 1..=30 {
        plant.write_heartbeat(heartbeat);
    }
    let flow = plant.simulation().co2_flows().metered_l_min;
    assert!((flow - 4.0).abs() < 0.05, "flow {flow}");
    let stuck = PlantFault::StuckCo2Valve { flow_l_min: None };
    plant.apply_fault(stuck);
    plant.write_co2_setpoint(0.0).unwrap();
    for heartbeat in 31..=40 {
        plant.write_heartbeat(heartbeat);
    }
    let flows = plant.simulation().co2_flows();
    assert_eq!(flows.metered_l_min, flow, "stuck");
    assert_eq!(flows.applied_setpoint_l_min, 0.0, "the setpoint did arrive");
    assert!((double(plant.read(Tag::Co2FlowLMin)) - flow).abs() <= 0.05);
    plant.end_fault(stuck);
    for heartbeat in 41..=60 {
        plant.write_heartbeat(heartbeat);
    }
    assert!(plant.simulation().co2_flows().metered_l_min < 0.1, "freed");
    // Scheduled, at a given flow.
    let faults = schedule("[[faults]]\nat_s = 0\nkind = \"stuck_actuator\"\nvalue = 6.0\n");
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 }).with_schedule(&faults);
    plant.write_heartbeat(1);
    assert_eq!(plant.simulation().co2_flows().metered_l_min, 6.0);
}

#[test]
fn connection_faults_fall_due_on_plant_time_and_are_signalled() {
    let faults = schedule(
        "[[faults]]\nat_s = 15\nkind = \"hang\"\nduration_s = 2.5\n\
         [[faults]]\nat_s = 15\nkind = \"drop\"\n\
         [[faults]]\nat_s = 35\nkind = \"restart\"\nduration_s = 1\n",
    );
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 }).with_schedule(&faults);
    let signal = plant.connection_fault_signal();
    plant.write_heartbeat(1);
    assert!(plant.take_due_connection_faults().is_empty());
    plant.write_heartbeat(2);
    assert_eq!(
        plant.take_due_connection_faults(),
        vec![
            ConnectionFault::Hang {
                duration: std::time::Duration::from_millis(2500)
            },
            ConnectionFault::DropConnections
        ]
    );
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let notified = runtime.block_on(async {
        tokio::time::timeout(std::time::Duration::from_secs(1), signal.notified())
            .await
            .is_ok()
    });
    assert!(notified, "a permit waits for the driver");
    plant.write_heartbeat(3);
    plant.write_heartbeat(4);
    assert_eq!(
        plant.take_due_connection_faults(),
        vec![ConnectionFault::Restart {
            down: std::time::Duration::from_secs(1)
        }]
    );
}

#[test]
fn the_controller_status_is_written_checked_and_served() {
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 });
    let text = |p: &PlantCore, tag| match p.read(tag).data {
        TagData::String(s) => s,
        other => panic!("{other:?}"),
    };
    assert_eq!(text(&plant, Tag::ControllerMode), "", "empty until written");
    for mode in plant::CONTROLLER_MODES {
        plant.write_status(Tag::ControllerMode, mode).unwrap();
        assert_eq!(text(&plant, Tag::ControllerMode), mode);
    }
    plant
        .write_status(Tag::PolicyVersion, "rl-ft 2026-12-12")
        .unwrap();
    plant
        .write_status(Tag::LastFallbackReason, "ph: stale (31 s)")
        .unwrap();
    assert_eq!(text(&plant, Tag::PolicyVersion), "rl-ft 2026-12-12");
    assert_eq!(text(&plant, Tag::LastFallbackReason), "ph: stale (31 s)");
    let refusals = [
        (
            Tag::ControllerMode,
            "PID".to_string(),
            "tag controller_mode: value \"PID\" is not one of idle, agent, pid, fallback",
        ),
        (
            Tag::PolicyVersion,
            "v".repeat(300),
            "is longer than 256 characters",
        ),
        (
            Tag::PhS2,
            "8".to_string(),
            "tag ph_s2: not writable with this value",
        ),
    ];
    for (tag, value, message) in refusals {
        let e = plant.write_status(tag, &value).unwrap_err().to_string();
        assert!(e.contains(message), "{e}");
    }
    assert_eq!(
        text(&plant, Tag::ControllerMode),
        "fallback",
        "refused: unchanged"
    );
}

#[test]
fn a_clock_jump_moves_the_clock_tag_and_every_source_time_and_goes_back() {
    let faults =
        schedule("[[faults]]\nat_s = 20\nkind = \"clock_jump\"\nvalue = -3600\nduration_s = 30\n");
    let mut plant = core(TimeMode::Lockstep { tick_period_s: 10 }).with_schedule(&faults);
    let clock = |plant: &PlantCore| match plant.read(Tag::PlantClock).data {
        TagData::DateTime(t) => t,
        other => panic!("clock tag {other:?}"),
    };
    let start = clock(&plant);
    let mut seen = Vec::new();
    for heartbeat in 1..=6 {
        plant.write_heartbeat(heartbeat);
        let at = clock(&plant);
        assert_eq!(
            plant.read(Tag::PhS2).source_time,
            at,
            "source time on the PLC clock"
        );
        assert_eq!(plant.plc_clock(), at);
        seen.push((at - start).num_seconds());
    }
    assert_eq!(seen, vec![10, 20 - 3600, 30 - 3600, 40 - 3600, 50, 60]);
    let plant_time = plant.simulation().time().utc;
    assert_eq!(
        (plant_time - start).num_seconds(),
        60,
        "the plant's own time runs on"
    );
}

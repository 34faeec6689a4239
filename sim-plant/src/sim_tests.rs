//! Unit tests of the simulation orchestrator (included from `sim.rs`).

use super::*;

fn config(co2_mode: Co2Mode, seed: u64) -> SimConfig {
    let scenario = Scenario::by_name("june-21").expect("built-in scenario");
    let mut config = SimConfig::new(scenario, PlantParams::default());
    config.seed = seed;
    config.warm_up_days = 0;
    config.plc.co2_mode = co2_mode;
    config
}

/// Starts at 10:00 local on the scenario day (warm-up of 0 days, then 10 h run).
fn sim_at_ten(co2_mode: Co2Mode, seed: u64) -> Simulation {
    let mut sim = Simulation::new(config(co2_mode, seed)).expect("valid config");
    sim.advance(10 * 3600);
    sim
}

#[test]
fn new_starts_at_the_scenario_start_with_zero_totals() {
    let mut c = config(Co2Mode::Local, 1);
    c.warm_up_days = 1;
    let sim = Simulation::new(c).expect("valid config");
    assert_eq!(sim.time(), sim.start_time());
    assert_eq!(*sim.totals(), Totals::default());
    assert_eq!(sim.end_time().seconds_since(&sim.start_time()), 86_400.0);
    assert!(!sim.is_finished());
}

#[test]
fn zero_days_is_rejected() {
    let mut c = config(Co2Mode::Local, 1);
    c.days = 0;
    let err = Simulation::new(c).err().map(|e| e.to_string());
    assert_eq!(
        err.as_deref(),
        Some("parameter days: value 0 must be at least 1")
    );
}

#[test]
fn same_seed_same_readings() {
    let mut a = sim_at_ten(Co2Mode::Local, 7);
    let mut b = sim_at_ten(Co2Mode::Local, 7);
    for _ in 0..600 {
        a.step();
        b.step();
        assert_eq!(a.readings(), b.readings());
        assert_eq!(a.plc_outputs(), b.plc_outputs());
    }
    assert_eq!(a.totals(), b.totals());
    let mut c = sim_at_ten(Co2Mode::Local, 8);
    let mut d = sim_at_ten(Co2Mode::Local, 7);
    let differing = (0..100)
        .filter(|_| {
            c.step();
            d.step();
            c.readings().do_s2_percent != d.readings().do_s2_percent
        })
        .count();
    assert!(
        differing > 50,
        "another seed, other noise: {differing} of 100 differ"
    );
}

#[test]
fn controllers_see_the_same_weather_and_noise() {
    // Open loop against the PLC's PI: the plants diverge, the disturbances must not.
    let mut open = sim_at_ten(Co2Mode::Off, 3);
    let mut closed = sim_at_ten(Co2Mode::Local, 3);
    assert!(closed.totals().co2_m3 > 0.0 && open.totals().co2_m3 == 0.0);
    let mut ph_differs = false;
    for _ in 0..1800 {
        open.step();
        closed.step();
        assert_eq!(open.weather(), closed.weather());
        let (o, c) = (open.readings(), closed.readings());
        assert_eq!(o.irradiance_w_m2, c.irradiance_w_m2);
        assert_eq!(o.air_temperature_c, c.air_temperature_c);
        assert_eq!(o.relative_humidity_percent, c.relative_humidity_percent);
        assert_eq!(o.wind_speed_m_s, c.wind_speed_m_s);
        // Sensor noise: reading − truth is quantisation + the same noise draw; with the same
        // true temperature (option A forcing) the readings are equal.
        assert_eq!(o.culture_temperature_c, c.culture_temperature_c);
        ph_differs |= o.ph_s2 != c.ph_s2;
    }
    assert!(ph_differs, "the controllers did act differently");
}

#[test]
fn external_controller_with_heartbeat_and_watchdog_fallback() {
    let mut sim = sim_at_ten(Co2Mode::Remote, 2);
    // No heartbeat was ever written: after the 10 h the local PI drives the valve.
    assert!(sim.plc_local_control_active());
    let mut heartbeat = 0;
    for tick in 0..60 {
        heartbeat += 1;
        sim.set_co2_setpoint_l_min(3.0);
        sim.set_heartbeat(heartbeat);
        sim.advance(10);
        assert!(
            !sim.plc_local_control_active(),
            "tick {tick}: remote while the heartbeat moves"
        );
        assert_eq!(sim.plc_outputs().co2_setpoint_l_min, 3.0);
    }
    assert!((sim.co2_flows().metered_l_min - 3.0).abs() < 1e-6);
    // The controller stops (its last heartbeat change was seen 9 s ago): the PLC takes over
    // 25 s (the default timeout) after that change, bumplessly from 3 L/min.
    sim.advance(15);
    assert!(!sim.plc_local_control_active());
    sim.advance(1);
    assert!(sim.plc_local_control_active());
    let after = sim.plc_outputs().co2_setpoint_l_min;
    let error = 8.0 - sim.readings().ph_s2.value;
    assert!(
        (after - 3.0).abs() < 1.0,
        "bumpless takeover: {after}, e {error}, {:?}",
        sim.plc().pi()
    );
    sim.set_heartbeat(heartbeat + 1);
    sim.step();
    assert!(
        !sim.plc_local_control_active(),
        "hand-back at the first heartbeat change"
    );
}

#[test]
fn totals_integrate_delivered_flows() {
    let mut sim = sim_at_ten(Co2Mode::Local, 4);
    let before = *sim.totals();
    let mut co2_l = 0.0;
    let mut air_l = 0.0;
    let mut evaporation = 0.0;
    for _ in 0..1200 {
        sim.step();
        co2_l += sim.model_inputs().co2_flow_l_min / 60.0;
        air_l += sim.model_inputs().air_flow_l_min / 60.0;
        evaporation += sim.truth().evaporation_m3_s();
    }
    let t = sim.totals();
    assert!(co2_l > 10.0, "the PI injected CO2 at 10:00: {co2_l} L");
    assert!((t.co2_m3 - before.co2_m3 - co2_l / 1000.0).abs() < 1e-9);
    assert!((t.air_m3 - before.air_m3 - air_l / 1000.0).abs() < 1e-9);
    assert!((t.evaporation_m3 - before.evaporation_m3 - evaporation).abs() < 1e-12);
    assert_eq!(t.elapsed_s - before.elapsed_s, 1200.0);
}

#[test]
fn ph_mean_window_and_sensor_faults() {
    let mut sim = sim_at_ten(Co2Mode::Local, 5);
    let mean = sim.ph_s2_mean_10s().expect("good readings");
    assert!((mean - sim.truth().ph(Site::S2)).abs() < 0.05);
    sim.sensors_mut()
        .sensor_mut(crate::sensors::Channel::PhS2)
        .set_bad_quality(true);
    sim.advance(10);
    assert!(!sim.readings().ph_s2.good);
    assert_eq!(sim.ph_s2_mean_10s(), None);
}

/// FNV-1a over the run's shown readings (every channel is quantised, so a last-bit difference of
/// a libm function does not reach them) and the PLC's commands (the CO2 setpoint to 1e-6 L/min).
fn fingerprint(sim: &mut Simulation, seconds: u32) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let mut mix = |word: u64| {
        for byte in word.to_le_bytes() {
            hash = (hash ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for _ in 0..seconds {
        sim.step();
        let r = sim.readings();
        for m in [
            r.ph_s1,
            r.ph_s2,
            r.do_s1_percent,
            r.do_s2_percent,
            r.culture_temperature_c,
            r.irradiance_w_m2,
            r.air_flow_l_min,
            r.dilution_flow_l_min,
            r.co2_flow_l_min,
            r.depth_m,
            r.air_temperature_c,
            r.relative_humidity_percent,
            r.wind_speed_m_s,
        ] {
            mix(m.value.to_bits());
        }
        let out = sim.plc_outputs();
        mix((out.co2_setpoint_l_min * 1e6).round() as u64);
        mix(u64::from(out.air_on)
            | u64::from(out.dilution_on) << 1
            | u64::from(out.harvest_on) << 2
            | u64::from(out.local_control) << 3
            | u64::from(out.loop_active) << 4
            | u64::from(out.co2_interlock) << 5);
    }
    hash
}

#[test]
fn a_config_built_again_is_a_copy_of_its_warmed_up_plant_not_a_second_warm_up() {
    let mut c = config(Co2Mode::Local, 9_871);
    c.warm_up_days = 1;
    let key = format!("{c:?}");
    let mut fresh = Simulation::build(c.clone()).expect("valid config");
    let expected = fingerprint(&mut fresh, 1800);
    let mut first = Simulation::new(c.clone()).expect("valid config");
    assert!(
        WARM_STARTS
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .any(|(k, _)| *k == key),
        "the warmed-up plant is kept"
    );
    assert_eq!(fingerprint(&mut first, 1800), expected);
    // Built again after the first copy ran on: the kept plant is untouched by it.
    let mut second = Simulation::new(c.clone()).expect("valid config");
    assert_eq!(second.time(), second.start_time());
    assert_eq!(*second.totals(), Totals::default());
    assert_eq!(fingerprint(&mut second, 1800), expected);
    // Any other field is another plant.
    let mut other_seed = c.clone();
    other_seed.seed += 1;
    let mut other = Simulation::new(other_seed).expect("valid config");
    assert_ne!(fingerprint(&mut other, 1800), expected);
    let mut other_days = c;
    other_days.days = 2;
    let longer = Simulation::new(other_days).expect("valid config");
    assert_eq!(
        longer.end_time().seconds_since(&longer.start_time()),
        2.0 * 86_400.0
    );
}

#[test]
fn scenarios_without_drift_run_as_before() {
    // Recorded before the season drift existed: a scenario without drift must give these
    // readings and commands exactly (mornings of june-week and november-test, each with its
    // 11:00 harvest).
    // (scenario, seed, hash of 09:00-12:00 local of the first day)
    let table = [
        ("june-week", 11, 0x48f8_a5fb_91ba_3c6d),
        ("november-test", 12, 0x0f30_b20c_a18d_5a8c),
    ];
    for (name, seed, expected) in table {
        let scenario = Scenario::by_name(name).expect("built-in scenario");
        let mut config = SimConfig::new(scenario, PlantParams::default());
        config.seed = seed;
        config.warm_up_days = 0;
        let mut sim = Simulation::new(config).expect("valid config");
        sim.advance(9 * 3600);
        let hash = fingerprint(&mut sim, 3 * 3600);
        assert_eq!(hash, expected, "{name}: {hash:#018x}");
    }
}

/// `spring-season` with every event on day 1: activity 1 → 0.5, the new water, a recalibration
/// at 10:00 and a benchmark harvest.
fn quick_season() -> Scenario {
    use crate::scenario::{
        ActivityRamp, HarvestSpell, Medium, MediumSwitch, ProbeDrift, ProbeRecalibration,
    };
    let mut scenario = Scenario::by_name("spring-season").expect("built-in scenario");
    scenario.drift = Some(SeasonDrift {
        activity: ActivityRamp {
            first_factor: 1.0,
            last_factor: 0.5,
            last_day: 1,
        },
        medium_switch: Some(MediumSwitch {
            from_day: 1,
            medium: Medium {
                alkalinity_eq_m3: 3.5,
                dic_mol_m3: 3.57,
            },
        }),
        probe: ProbeDrift {
            rate_ph_per_day: 0.003,
            recalibrations: &[ProbeRecalibration {
                day: 1,
                local_hour: 10.0,
            }],
        },
        harvest_spells: &[HarvestSpell {
            first_day: 1,
            last_day: 1,
            preset: HarvestPreset::Benchmark,
        }],
    });
    scenario
}

fn probe_offset(sim: &Simulation) -> f64 {
    sim.sensors().sensor(Channel::PhS2).fault().offset
}

#[test]
fn the_drift_changes_the_plant_at_midnight_and_the_probe_every_step() {
    let params = PlantParams::default();
    let mut sim = Simulation::new(SimConfig::new(quick_season(), params.clone())).expect("valid");
    // After the warm-up (day −1, day 0's values and no offset yet): day 0 starts.
    assert_eq!(probe_offset(&sim), 0.0);
    sim.advance(86_400 - 1);
    let day0 = sim.drift_state().expect("drifts");
    assert_eq!(day0.day, 0);
    assert!((probe_offset(&sim) - 0.003 * (86_399.0 / 86_400.0)).abs() < 1e-12);
    assert!((probe_offset(&sim) - day0.probe_offset_ph).abs() < 1e-12);
    assert_eq!(sim.truth().params().bio.mu_max_s, params.bio.mu_max_s);
    assert_eq!(sim.truth().params().dilution, params.dilution);
    assert_eq!(sim.plc().config().harvest.mode, HarvestMode::DataLike);
    // 00:00 of day 1: the day's values before the PLC's first scan of it.
    sim.step();
    assert_eq!(sim.drift_state().map(|d| d.day), Some(1));
    assert_eq!(sim.truth().params().bio.mu_max_s, 0.5 * params.bio.mu_max_s);
    assert_eq!(sim.truth().params().dilution.alkalinity_eq_m3, 3.5);
    assert_eq!(sim.truth().params().dilution.dic_mol_m3, 3.57);
    assert_eq!(sim.plc().config().harvest.mode, HarvestMode::Benchmark);
    // 21 April is an odd day of the year: the benchmark pulse, 20 % of the depth, at 09:00.
    sim.advance(9 * 3600 + 60);
    assert!(sim.plc_outputs().harvest_on);
    let plan = sim.plc().harvester().plan().expect("a harvest today");
    assert!((plan.start_hour - 9.0).abs() < 1e-12 && (plan.total_drop_m - 0.03).abs() < 1e-12);
    // The recalibration at 10:00 (the offset grew to 0.003 · (1 + 10/24) by then).
    sim.advance(3600 - 60 - 2);
    let before = probe_offset(&sim);
    sim.advance(2);
    let after = probe_offset(&sim);
    assert!(
        (before - 0.003 * (1.0 + 10.0 / 24.0)).abs() < 1e-6,
        "{before}"
    );
    assert!(after.abs() < 1e-7, "{after}");
    // Another offset (a recalibration fault) adds to the drift's and stays.
    let probe = sim.sensors_mut().sensor_mut(Channel::PhS2);
    probe.set_offset(probe.fault().offset + 0.2);
    sim.advance(3600);
    let expected = 0.2 + 0.003 / 24.0;
    assert!((probe_offset(&sim) - expected).abs() < 1e-9);
}

#[test]
fn spring_season_drifts_for_any_caller_and_is_deterministic() {
    let run = |seed: u64| {
        let scenario = Scenario::by_name("spring-season").expect("built-in scenario");
        let mut config = SimConfig::new(scenario, PlantParams::default());
        config.seed = seed;
        let mut sim = Simulation::new(config).expect("valid config");
        let hash = fingerprint(&mut sim, 12 * 3600);
        (hash, probe_offset(&sim), sim.drift_state())
    };
    let (a, b, c) = (run(101), run(101), run(102));
    assert_eq!(a, b);
    assert_ne!(a.0, c.0, "another seed, other clouds and noise");
    // Noon of day 0: half a day of probe drift, full activity, the plant's water.
    assert!((a.1 - 0.0015).abs() < 1e-12, "{}", a.1);
    assert_eq!(a.2, c.2);
    let state = a.2.expect("spring-season drifts");
    assert_eq!(
        (state.day, state.activity_factor, state.medium),
        (0, 1.0, None)
    );
    assert_eq!(state.harvest, HarvestPreset::DataLike);
}

#[test]
fn a_clone_is_the_same_plant_from_here_on_and_independent_of_the_original() {
    let mut original = sim_at_ten(Co2Mode::Remote, 7);
    let mut copy = original.clone();
    let drive = |sim: &mut Simulation, setpoint: f64| {
        let mut trace = Vec::new();
        for second in 0..1800 {
            sim.set_heartbeat(second);
            sim.set_co2_setpoint_l_min(setpoint);
            sim.step();
            let r = sim.readings();
            trace.push((r.ph_s2.value, r.do_s2_percent.value, r.co2_flow_l_min.value));
        }
        trace
    };
    let before = original.clone();
    assert_eq!(drive(&mut original, 3.0), drive(&mut copy, 3.0));
    assert_eq!(original.totals(), copy.totals());
    // Driven differently, the copy of the earlier state goes its own way; the original is
    // untouched by what was done to a copy.
    let mut other = before.clone();
    let mut again = before;
    assert_ne!(drive(&mut other, 0.0), drive(&mut again, 3.0));
    assert_eq!(again.totals(), original.totals());
}

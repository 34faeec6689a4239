//! Unit tests of the PLC scan (included from `plc.rs`).

use super::*;
use crate::rng::{RngStreams, Stream};
use crate::sensors::Measurement;

fn readings(ph: f64, g: f64, dissolved_oxygen: f64, depth: f64) -> Readings {
    let m = Measurement::good;
    Readings {
        ph_s1: m(ph - 0.02),
        ph_s2: m(ph),
        do_s1_percent: m(dissolved_oxygen),
        do_s2_percent: m(dissolved_oxygen),
        culture_temperature_c: m(25.0),
        irradiance_w_m2: m(g),
        air_flow_l_min: m(0.0),
        dilution_flow_l_min: m(0.0),
        co2_flow_l_min: m(0.0),
        depth_m: m(depth),
        air_temperature_c: m(25.0),
        relative_humidity_percent: m(50.0),
        wind_speed_m_s: m(1.0),
    }
}

fn plc(config: PlcConfig) -> Plc {
    Plc::new(config, RngStreams::new(1).stream(Stream::Events)).expect("valid config")
}

fn inputs(hour: f64, setpoint: f64, heartbeat: u64) -> PlcInputs {
    PlcInputs {
        local_hour: hour,
        day_of_year: 172,
        remote_co2_setpoint_l_min: setpoint,
        heartbeat,
    }
}

#[test]
fn local_pi_activates_and_drives_co2() {
    let mut p = plc(PlcConfig {
        co2_mode: Co2Mode::Local,
        ..PlcConfig::default()
    });
    let r = readings(8.05, 500.0, 150.0, 0.15);
    let out = p.scan(&r, &inputs(12.0, 0.0, 0), 1.0);
    assert!(out.local_control && out.loop_active);
    assert!(
        (out.co2_setpoint_l_min - 1.6 * (1.0 + 10.0 / 1200.0)).abs() < 1e-9,
        "{out:?}"
    );
    // Held between PI samples (Ts = 10 s), updated on the 10th scan.
    for _ in 0..9 {
        assert_eq!(
            p.scan(&r, &inputs(12.0, 0.0, 0), 1.0).co2_setpoint_l_min,
            out.co2_setpoint_l_min
        );
    }
    assert!(p.scan(&r, &inputs(12.0, 0.0, 0), 1.0).co2_setpoint_l_min > out.co2_setpoint_l_min);
    // Dark: reset to 0.
    let dark = readings(8.05, 20.0, 150.0, 0.15);
    let mut last = PlcOutputs::default();
    for _ in 0..10 {
        last = p.scan(&dark, &inputs(21.0, 0.0, 0), 1.0);
    }
    assert_eq!(last.co2_setpoint_l_min, 0.0);
    assert!(!last.loop_active);
    assert_eq!(p.pi().integral_l_min(), 0.0);
}

#[test]
fn off_mode_keeps_co2_closed_but_tracks_activation() {
    let mut p = plc(PlcConfig {
        co2_mode: Co2Mode::Off,
        ..PlcConfig::default()
    });
    let out = p.scan(
        &readings(8.3, 500.0, 150.0, 0.15),
        &inputs(12.0, 7.0, 0),
        1.0,
    );
    assert_eq!(out.co2_setpoint_l_min, 0.0);
    assert!(
        out.loop_active,
        "active periods are marked in open loop too"
    );
}

#[test]
fn heartbeat_timeout_takeover_and_hand_back() {
    // Remote controller writes 4.0 L/min with a heartbeat every 10 s, then stops for 60 s.
    let mut p = plc(PlcConfig::default());
    let r = readings(8.0, 600.0, 150.0, 0.15);
    let mut heartbeat = 0;
    let mut history = Vec::new();
    for t in 0..200u64 {
        let alive = !(60..120).contains(&t);
        if alive && t % 10 == 0 {
            heartbeat += 1;
        }
        let out = p.scan(&r, &inputs(12.0, 4.0, heartbeat), 1.0);
        history.push(out);
    }
    // Remote until the heartbeat has been still for the default 25 s: last change at t = 50.
    assert_eq!(PlcConfig::default().heartbeat_timeout_s, 25.0);
    assert!(history[..75]
        .iter()
        .all(|o| !o.local_control && o.co2_setpoint_l_min == 4.0));
    assert!(
        history[75].local_control,
        "takes over 25 s after the last change"
    );
    // Bumpless: e = 0, so the local PI holds exactly the valve's setpoint.
    assert!(history[75..120]
        .iter()
        .all(|o| o.local_control && (o.co2_setpoint_l_min - 4.0).abs() < 1e-9));
    // Hands back at the first heartbeat change (t = 120).
    assert!(!history[120].local_control);
    assert!(history[120..].iter().all(|o| !o.local_control));
}

#[test]
fn heartbeat_never_written_means_local_after_timeout() {
    let mut p = plc(PlcConfig {
        heartbeat_timeout_s: 20.0,
        ..PlcConfig::default()
    });
    let r = readings(8.1, 600.0, 150.0, 0.15);
    let outs: Vec<PlcOutputs> = (0..40)
        .map(|_| p.scan(&r, &inputs(12.0, 0.0, 0), 1.0))
        .collect();
    assert!(!outs[19].local_control);
    assert!(outs[20].local_control);
    assert!(
        outs[39].co2_setpoint_l_min > 0.0,
        "the local PI acts on pH 8.1"
    );
}

#[test]
fn co2_interlocks() {
    let mut cases = vec![];
    let mut low_ph = readings(8.2, 600.0, 150.0, 0.15);
    low_ph.ph_s1 = Measurement::good(6.4);
    cases.push(("low pH at S1", low_ph, true));
    cases.push(("low level", readings(8.2, 600.0, 150.0, 0.09), true));
    let mut bad_s1 = readings(8.2, 600.0, 150.0, 0.15);
    bad_s1.ph_s1 = Measurement {
        value: 3.0,
        good: false,
    };
    cases.push(("bad-quality S1 does not trip", bad_s1, false));
    cases.push(("normal", readings(8.2, 600.0, 150.0, 0.15), false));
    for (name, r, tripped) in cases {
        let mut p = plc(PlcConfig::default());
        let out = p.scan(&r, &inputs(12.0, 6.0, 1), 1.0);
        assert_eq!(out.co2_interlock, tripped, "{name}");
        assert_eq!(
            out.co2_setpoint_l_min,
            if tripped { 0.0 } else { 6.0 },
            "{name}"
        );
    }
}

/// Runs the air loop over a DO profile (1 s per sample) and returns the air states.
fn air_states(config: PlcConfig, g: f64, profile: &[f64]) -> Vec<bool> {
    let mut p = plc(config);
    profile
        .iter()
        .map(|dissolved_oxygen| {
            p.scan(
                &readings(8.0, g, *dissolved_oxygen, 0.15),
                &inputs(12.0, 0.0, 0),
                1.0,
            )
            .air_on
        })
        .collect()
}

#[test]
fn air_hysteresis_and_minimum_times() {
    // DO 190 for 10 s (no air), 201 for 5 s (on), 185 for 100 s (held: inside the band),
    // 175 for 20 s (off at once: 105 s on already), then 205 (on, but only after 60 s off).
    let mut profile = vec![190.0; 10];
    profile.extend([201.0; 5]);
    profile.extend([185.0; 100]);
    profile.extend([175.0; 20]);
    profile.extend([205.0; 100]);
    let air = air_states(PlcConfig::default(), 600.0, &profile);
    assert!(air[..10].iter().all(|a| !a));
    assert!(
        air[10..115].iter().all(|a| *a),
        "on at DO > 200, held inside the band"
    );
    assert!(
        air[115..175].iter().all(|a| !a),
        "off below 180, kept off for 60 s"
    );
    assert!(
        air[175..].iter().all(|a| *a),
        "on again after the minimum off time"
    );
}

#[test]
fn air_minimum_on_time_delays_the_off() {
    let mut profile = vec![210.0; 5];
    profile.extend([100.0; 100]);
    let air = air_states(PlcConfig::default(), 600.0, &profile);
    assert_eq!(air.iter().filter(|a| **a).count(), 60);
}

#[test]
fn night_air_option_and_do_interlock() {
    let night = [150.0; 5];
    assert!(air_states(PlcConfig::default(), 10.0, &night)
        .iter()
        .all(|a| !a));
    let continuous = PlcConfig {
        air: AirConfig {
            night: NightAir::Continuous,
            ..AirConfig::default()
        },
        ..PlcConfig::default()
    };
    assert!(air_states(continuous, 10.0, &night).iter().all(|a| *a));
    // Interlock at night and within the minimum off time: on at once at DO > 300.
    let mut profile = vec![210.0; 3];
    profile.extend([150.0; 70]);
    profile.extend([310.0; 2]);
    let air = air_states(PlcConfig::default(), 600.0, &profile);
    assert!(!air[71]);
    assert!(air[73], "forced on despite the minimum off time");
    assert!(air_states(PlcConfig::default(), 10.0, &[310.0])
        .iter()
        .all(|a| *a));
}

/// A level-only plant: 80 m², the PLC's pumps, a constant evaporation.
struct LevelBench {
    plc: Plc,
    depth_m: f64,
    evaporation_m_s: f64,
}

impl LevelBench {
    fn new(config: PlcConfig, depth_m: f64) -> LevelBench {
        LevelBench {
            plc: plc(config),
            depth_m,
            evaporation_m_s: 0.0,
        }
    }

    /// Runs `seconds` from `start_hour` on `day_of_year`; returns (dilution, harvest) per second.
    fn run(&mut self, day_of_year: u32, start_hour: f64, seconds: u32) -> Vec<(bool, bool)> {
        (0..seconds)
            .map(|t| {
                let hour = (start_hour + f64::from(t) / 3600.0) % 24.0;
                let r = readings(8.0, 600.0, 150.0, self.depth_m);
                let input = PlcInputs {
                    local_hour: hour,
                    day_of_year,
                    remote_co2_setpoint_l_min: 0.0,
                    heartbeat: 0,
                };
                let out = self.plc.scan(&r, &input, 1.0);
                let dilution = if out.dilution_on { 35.0 } else { 0.0 };
                let harvest = if out.harvest_on { 80.0 } else { 0.0 };
                self.depth_m += (dilution - harvest) / 60_000.0 / 80.0 - self.evaporation_m_s;
                (out.dilution_on, out.harvest_on)
            })
            .collect()
    }
}

#[test]
fn level_make_up_hysteresis() {
    // 6 mm/d evaporation: the pump starts below 148.8 mm and stops above 150.5 mm.
    let mut bench = LevelBench::new(PlcConfig::default(), 0.1495);
    bench.evaporation_m_s = 0.006 / 86_400.0;
    let mut min_depth = f64::MAX;
    let mut max_depth = 0.0f64;
    let mut starts = 0;
    let mut previous = false;
    for _ in 0..(6 * 3600) {
        let (dilution, harvest) = bench.run(172, 3.0, 1)[0];
        assert!(!harvest);
        if dilution && !previous {
            starts += 1;
        }
        previous = dilution;
        min_depth = min_depth.min(bench.depth_m);
        max_depth = max_depth.max(bench.depth_m);
    }
    assert!(starts >= 1, "the make-up pump ran");
    assert!(min_depth > 0.1488 - 0.0001, "{min_depth}");
    assert!(max_depth < 0.1505 + 0.0005, "{max_depth}");
}

#[test]
fn data_like_harvest_removes_ten_percent_in_refilled_pulses() {
    let config = PlcConfig {
        harvest: HarvestConfig {
            mode: HarvestMode::DataLike,
            ..HarvestConfig::default()
        },
        ..PlcConfig::default()
    };
    let mut bench = LevelBench::new(config, 0.150);
    let before = bench.run(172, 10.0, 3600);
    assert!(before.iter().all(|(_, h)| !h), "nothing before 11:00");
    let states = bench.run(172, 11.0, 4 * 3600);
    assert!(states.iter().all(|(d, h)| !(*d && *h)), "never both pumps");
    let harvest_s = states.iter().filter(|(_, h)| *h).count() as f64;
    // 80 L/min over 80 m² is 1 mm/min: 15 mm (10 % of 150 mm) takes about 15 min of pumping.
    let removed_mm = harvest_s / 60.0;
    assert!(
        (15.0..17.0).contains(&removed_mm),
        "removed {removed_mm} mm"
    );
    let pulses = states.windows(2).filter(|w| w[1].1 && !w[0].1).count() + usize::from(states[0].1);
    assert_eq!(pulses, 4, "4 mm pulses");
    assert_eq!(bench.plc.harvester().state(), HarvestState::Done);
    assert!(
        (bench.depth_m - 0.1505).abs() < 0.0005,
        "refilled: {}",
        bench.depth_m
    );
    // The next day repeats.
    let next = bench.run(173, 11.0, 600);
    assert!(next.iter().any(|(_, h)| *h));
}

#[test]
fn benchmark_harvest_times_and_drop() {
    for (day, hour) in [(171u32, 9.0), (172, 12.0)] {
        let config = PlcConfig {
            harvest: HarvestConfig {
                mode: HarvestMode::Benchmark,
                ..HarvestConfig::default()
            },
            ..PlcConfig::default()
        };
        let mut bench = LevelBench::new(config, 0.150);
        let early = bench.run(day, hour - 1.0, 3600);
        assert!(
            early.iter().all(|(_, h)| !h),
            "day {day}: nothing before {hour}"
        );
        let states = bench.run(day, hour, 3 * 3600);
        let harvest_s = states.iter().filter(|(_, h)| *h).count() as f64;
        assert!(
            (harvest_s / 60.0 - 30.0).abs() < 1.0,
            "day {day}: 30 mm drop, got {} mm",
            harvest_s / 60.0
        );
        assert_eq!(bench.plc.harvester().state(), HarvestState::Done);
    }
}

#[test]
fn random_harvest_plans_are_reproducible_and_skip_about_thirty_percent() {
    let config = HarvestConfig {
        mode: HarvestMode::Random,
        ..HarvestConfig::default()
    };
    let plans = |seed: u64| {
        let mut rng = RngStreams::new(seed).stream(Stream::Events);
        let mut harvester = Harvester::new(config, 0.15, 0.0005);
        (1..=1000u32)
            .map(|day| {
                harvester.update(day, 0.5, Some(0.15), &mut rng);
                harvester.plan()
            })
            .collect::<Vec<_>>()
    };
    let a = plans(5);
    assert_eq!(a, plans(5));
    assert_ne!(a, plans(6));
    let skipped = a.iter().filter(|p| p.is_none()).count();
    assert!((240..360).contains(&skipped), "skipped {skipped} of 1000");
    for plan in a.iter().flatten() {
        assert!((9.0..=13.0).contains(&plan.start_hour));
        assert!((0.05 * 0.15..=0.25 * 0.15).contains(&plan.total_drop_m));
    }
}

#[test]
fn harvest_draws_do_not_depend_on_the_preset() {
    // The events stream advances by three draws per day whatever the mode.
    let mut after_none = RngStreams::new(9).stream(Stream::Events);
    let mut after_random = RngStreams::new(9).stream(Stream::Events);
    let mut none = Harvester::new(HarvestConfig::default(), 0.15, 0.0005);
    let mut random = Harvester::new(
        HarvestConfig {
            mode: HarvestMode::Random,
            ..HarvestConfig::default()
        },
        0.15,
        0.0005,
    );
    for day in 1..=10 {
        none.update(day, 0.0, Some(0.15), &mut after_none);
        random.update(day, 0.0, Some(0.15), &mut after_random);
    }
    use rand::RngExt;
    assert_eq!(after_none.random::<u64>(), after_random.random::<u64>());
}

#[test]
fn config_from_toml_and_validation() {
    let config = PlcConfig::from_toml_str(
        "co2_mode = \"local\"\nheartbeat_timeout_s = 45.0\n[activation]\noff_delay_s = 60.0\n[harvest]\nmode = \"data-like\"\n",
    )
    .expect("valid");
    assert_eq!(config.co2_mode, Co2Mode::Local);
    assert_eq!(config.heartbeat_timeout_s, 45.0);
    assert_eq!(config.activation.off_delay_s, 60.0);
    assert_eq!(config.activation.g_on_w_m2, 100.0);
    assert_eq!(config.harvest.mode, HarvestMode::DataLike);
    assert_eq!(config.pi, PiConfig::default());

    let unknown = PlcConfig::from_toml_str("heartbeat_timeout = 3.0\n").expect_err("unknown key");
    assert!(
        unknown.to_string().contains("heartbeat_timeout"),
        "{unknown}"
    );

    let invalid =
        PlcConfig::from_toml_str("heartbeat_timeout_s = -1.0\n[air]\ndo_off_percent = 250.0\n")
            .expect_err("invalid");
    assert_eq!(
        invalid.to_string(),
        "parameter plc.heartbeat_timeout_s: value -1 must be positive; \
         parameter plc.air.do_off_percent: value 250 must be below air.do_on_percent"
    );
}

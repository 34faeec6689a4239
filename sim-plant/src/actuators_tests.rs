//! Unit tests of the actuator models (included from `actuators.rs`).

use super::*;

fn valve() -> Co2Valve {
    Co2Valve::new(&ActuatorConfig::default(), 1.0)
}

#[test]
fn co2_setpoint_range_minimum_and_resolution() {
    let v = valve();
    let cases = [
        (-1.0, 0.0),
        (0.0, 0.0),
        (0.49, 0.0),
        (0.5, 0.5),
        (3.13, 3.1),
        (3.16, 3.2),
        (9.99, 10.0),
        (12.0, 10.0),
        (f64::NAN, 0.0),
        (f64::INFINITY, 0.0),
    ];
    for (command, expected) in cases {
        let got = v.applied_setpoint(command);
        assert!(
            (got - expected).abs() < 1e-9,
            "command {command}: {got}, want {expected}"
        );
    }
}

#[test]
fn co2_line_delay_is_exactly_ten_steps() {
    let mut v = valve();
    let mut delivered = Vec::new();
    let mut metered = Vec::new();
    for _ in 0..30 {
        let flows = v.step(5.0);
        delivered.push(flows.delivered_l_min);
        metered.push(flows.metered_l_min);
    }
    assert!(metered[0] > 0.0, "the meter sees the flow at once");
    assert!(delivered[..10].iter().all(|d| *d == 0.0), "{delivered:?}");
    assert!(delivered[10] > 0.0);
    for k in 10..30 {
        assert!((delivered[k] - metered[k - 10]).abs() < 1e-12);
    }
}

#[test]
fn co2_lag_has_three_second_time_constant() {
    let mut v = valve();
    let mut metered = 0.0;
    for _ in 0..3 {
        metered = v.step(10.0).metered_l_min;
    }
    let expected = 10.0 * (1.0 - (-1.0f64).exp());
    assert!((metered - expected).abs() < 1e-9, "{metered} vs {expected}");
    for _ in 0..60 {
        metered = v.step(10.0).metered_l_min;
    }
    assert!((metered - 10.0).abs() < 1e-6);
    for _ in 0..60 {
        metered = v.step(0.3).metered_l_min;
    }
    assert!(
        metered < 1e-6,
        "a command under 0.5 closes the valve: {metered}"
    );
}

#[test]
fn air_valve_delay_and_lag() {
    let mut air = AirValve::new(&ActuatorConfig::default(), 1.0);
    let flows: Vec<AirFlows> = (0..60).map(|_| air.step(true)).collect();
    assert!(flows[..5].iter().all(|f| f.delivered_l_min == 0.0));
    assert!(flows[5].delivered_l_min > 0.0);
    let expected_meter_at_tau = 200.0 * (1.0 - (-1.0f64).exp());
    assert!((flows[4].metered_l_min - expected_meter_at_tau).abs() < 1e-9);
    assert!((flows[59].delivered_l_min - 200.0).abs() < 0.01);
    let closed: Vec<AirFlows> = (0..60).map(|_| air.step(false)).collect();
    assert!(closed[59].delivered_l_min < 0.01);
}

#[test]
fn air_replay_flow_passes_measured_values() {
    let mut air = AirValve::new(
        &ActuatorConfig {
            air_lag_s: 0.0,
            air_delay_s: 0.0,
            ..ActuatorConfig::default()
        },
        1.0,
    );
    assert_eq!(air.step_flow(375.0).delivered_l_min, 375.0);
    assert_eq!(air.step_flow(-3.0).delivered_l_min, 0.0);
    assert_eq!(air.step_flow(f64::NAN).delivered_l_min, 0.0);
}

#[test]
fn pumps_give_their_flow_when_on() {
    let mut dilution = Pump::new(35.0);
    assert_eq!(dilution.step(true), 35.0);
    assert!(dilution.is_on());
    assert_eq!(dilution.step(false), 0.0);
}

#[test]
fn min_time_switch_holds_each_state_for_its_minimum() {
    // Table: (min on, min off); the request always asks for the other state, so the output
    // toggles exactly when the minimum time of its current state has elapsed.
    for (min_on, min_off) in [(60usize, 30usize), (60, 60), (1, 1), (10, 45)] {
        let mut switch = MinTimeSwitch::new(min_on as f64, min_off as f64);
        assert!(
            switch.update(true, false, 1.0),
            "a new switch may turn on at once"
        );
        let mut changes = vec![0usize];
        for t in 1..400 {
            let before = switch.is_on();
            if switch.update(!before, false, 1.0) != before {
                changes.push(t);
            }
        }
        for (k, pair) in changes.windows(2).enumerate() {
            let min = if k % 2 == 0 { min_on } else { min_off };
            assert_eq!(pair[1] - pair[0], min, "({min_on}, {min_off}): {changes:?}");
        }
        assert!(changes.len() >= 4);
    }
}

#[test]
fn min_time_switch_force_bypasses() {
    let mut switch = MinTimeSwitch::new(60.0, 60.0);
    switch.update(true, false, 1.0);
    assert!(
        switch.update(false, false, 1.0),
        "min on time holds the output on"
    );
    assert!(
        !switch.update(false, true, 1.0),
        "an interlock forces it off at once"
    );
}

#[test]
fn validation_reports_all_errors() {
    let config = ActuatorConfig {
        co2_lag_s: -1.0,
        air_on_flow_l_min: 800.0,
        ..ActuatorConfig::default()
    };
    let errors = config.validate().expect_err("two errors");
    let messages: Vec<String> = errors.iter().map(|e| e.to_string()).collect();
    assert_eq!(
        messages,
        vec![
            "parameter actuators.co2_lag_s: value -1 must be >= 0".to_string(),
            "parameter actuators.air_on_flow_l_min: value 800 must be in [5, 500]".to_string(),
        ]
    );
    assert!(ActuatorConfig::default().validate().is_ok());
}

//! Integration test of `simulate` through the library: a short closed-loop and open-loop run of
//! the clear June day with the same seed, CSV output, and the control/consumption summary.

use sim_plant::summary::{run_simulate, ControllerKind, SimulateOptions};

#[test]
fn june_day_closed_loop_beats_open_loop_and_writes_csv() {
    let dir = std::env::temp_dir().join(format!("sim-plant-it-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let csv = dir.join("june.csv");
    let mut pi = SimulateOptions::new("june-21", ControllerKind::Pi);
    pi.csv = Some(csv.clone());
    pi.csv_period_s = 10;
    let closed = run_simulate(&pi).expect("closed loop run");
    let open = run_simulate(&SimulateOptions::new("june-21", ControllerKind::None))
        .expect("open loop run");

    // Closed loop: the PLC's PI holds pH 8 on the clear day (done-when targets of the issue).
    assert!(closed.ph.active_s > 10.0 * 3600.0, "{:?}", closed.ph);
    assert!((closed.ph.ph_mean - 8.0).abs() < 0.03, "{:?}", closed.ph);
    assert!(closed.ph.fraction_within_0_1 >= 0.95, "{:?}", closed.ph);
    assert!(
        (2.0..=4.0).contains(&closed.co2_m3),
        "daily CO2 {}",
        closed.co2_m3
    );
    // Open loop: no CO2, pH runs away over the same active periods.
    assert_eq!(open.co2_m3, 0.0);
    assert!(open.ph.ph_mean > 8.3, "{:?}", open.ph);
    assert!(open.ph.fraction_within_0_1 < 0.5);
    // Same seed, same weather: the evaporation differs only through the temperature forcing,
    // which is the same (option A), so it is equal within the depth effect.
    assert!((open.evaporation_mm - closed.evaporation_mm).abs() < 0.5);
    assert_eq!(closed.per_day.len(), 1);
    assert!(closed.real_time_factor > 0.0 && closed.wall_s > 0.0);

    let text = std::fs::read_to_string(&csv).expect("csv written");
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].starts_with("time_utc,local_hour,g_true_w_m2"));
    assert_eq!(lines.len(), 1 + 8640, "one row every 10 s over one day");
    std::fs::remove_dir_all(&dir).ok();
}

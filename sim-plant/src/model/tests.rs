use super::*;
use crate::chem::charge_residual;

/// Constant noon-ish June weather (14:00 CEST): G, T_air, RH, wind, T_w.
fn june_noon() -> Weather {
    Weather {
        global_irradiance_w_m2: 850.0,
        air_temperature_c: 29.0,
        relative_humidity_percent: 40.0,
        wind_speed_m_s: 3.0,
        culture_temperature_c: 28.0,
    }
}

fn night() -> Weather {
    Weather {
        global_irradiance_w_m2: 0.0,
        air_temperature_c: 21.0,
        relative_humidity_percent: 65.0,
        wind_speed_m_s: 1.2,
        culture_temperature_c: 22.0,
    }
}

/// A clear June day, `t_s` seconds after 00:00 UTC (sun 04:56–19:27 UTC, local = UTC+2).
fn june_day(t_s: f64) -> Weather {
    let hour = t_s / 3600.0 % 24.0;
    let (rise, set) = (4.93, 19.45);
    let g = if hour > rise && hour < set {
        950.0 * (std::f64::consts::PI * (hour - rise) / (set - rise)).sin()
    } else {
        0.0
    };
    let local = hour + 2.0;
    let phase = 2.0 * std::f64::consts::PI * (local - 10.0) / 24.0;
    Weather {
        global_irradiance_w_m2: g,
        air_temperature_c: 23.0 + 5.0 * phase.sin(),
        relative_humidity_percent: 55.0 - 10.0 * phase.sin(),
        wind_speed_m_s: 2.0 + phase.sin(),
        culture_temperature_c: 25.5 + 6.5 * phase.sin(),
    }
}

fn model(p: &PlantParams, t: f64) -> Raceway {
    Raceway::new(p, t).expect("valid parameters")
}

fn run(m: &mut Raceway, seconds: usize, weather: &Weather, inputs: &ModelInputs) {
    for _ in 0..seconds {
        m.step(1.0, weather, inputs);
    }
}

#[test]
fn initial_state_matches_section_12() {
    // §12 with the spec's A₀ = 17 (the calibrated default is 11).
    let mut p = PlantParams::default();
    p.initial.alkalinity_eq_m3 = 17.0;
    let m = model(&p, 21.5);
    assert!((m.ph(Site::S1) - 8.3).abs() < 1e-10 && (m.ph(Site::S2) - 8.3).abs() < 1e-10);
    assert!((m.dissolved_oxygen_percent(Site::S2) - 90.0).abs() < 1e-10);
    assert!((m.depth_m() - 0.15).abs() < 1e-12 && (m.volume_m3() - 12.65).abs() < 1e-12);
    assert!((m.biomass_g_m3() - 500.0).abs() < 1e-9);
    let cell = m.cell(0).expect("cell 0");
    assert!(
        (cell.dic_mol_m3 - 17.2).abs() < 0.15,
        "C_T,0 {}",
        cell.dic_mol_m3
    );
    // S2: 180/280·34 = 21.9 → compartment 22.
    assert_eq!(m.s2_compartment(), 22);
    let geo = model(&PlantParams::preset("geometric").expect("preset"), 21.5);
    assert_eq!(geo.s2_compartment(), geo.compartments());
}

#[test]
fn bad_initial_conditions_are_rejected() {
    assert!(matches!(
        Raceway::new(&PlantParams::default(), f64::NAN),
        Err(ModelError::Temperature(_))
    ));
    let mut p = PlantParams::default();
    p.initial.alkalinity_eq_m3 = -1.0;
    p.initial.ph = 9.0;
    assert!(matches!(
        Raceway::new(&p, 25.0),
        Err(ModelError::InitialDic { .. })
    ));
    p.transport.compartments = 0;
    assert!(matches!(Raceway::new(&p, 25.0), Err(ModelError::Params(_))));
}

/// Inputs of a busy day: CO₂ by a crude on/off rule, air in the afternoon, make-up and harvest
/// pulses.
fn busy_inputs(t_s: f64, m: &Raceway) -> ModelInputs {
    let minute = (t_s / 60.0) as u64;
    ModelInputs {
        co2_flow_l_min: if m.ph(Site::S2) > 8.0 && (t_s / 3600.0) % 24.0 > 6.0 {
            6.0
        } else {
            0.0
        },
        air_flow_l_min: if (t_s / 3600.0) % 24.0 > 12.0 && minute % 20 < 10 {
            200.0
        } else {
            0.0
        },
        dilution_flow_l_min: if m.depth_m() < 0.1488 || (minute % 240 < 4 && t_s > 40_000.0) {
            35.0
        } else {
            0.0
        },
        harvest_flow_l_min: if (39_600.0..39_900.0).contains(&t_s) {
            80.0
        } else {
            0.0
        },
    }
}

#[test]
fn carbon_and_charge_inventories_close_over_a_day() {
    // α_N ≠ 0 (the spec's nitrate medium) so that the uptake moves charge too.
    let mut p = PlantParams::default();
    p.bio.alpha_n_eq_mol = 0.14;
    let mut m = model(&p, 20.0);
    let (c0, a0) = (m.carbon_inventory_mol(), m.charge_inventory_eq());
    for s in 0..86_400 {
        let t = s as f64;
        let inputs = busy_inputs(t, &m);
        m.step(1.0, &june_day(t), &inputs);
    }
    let f = *m.fluxes();
    // The day must exercise every source term, else the check proves little.
    assert!(f.carbon_sump_transfer_mol > 10.0 && f.carbon_uptake_mol > 10.0);
    assert!(f.carbon_dilution_mol > 1.0 && f.carbon_harvest_mol > 1.0 && f.charge_uptake_eq > 1.0);
    let carbon_err = (m.carbon_inventory_mol() - c0 - f.net_carbon_mol()) / c0;
    let charge_err = (m.charge_inventory_eq() - a0 - f.net_charge_eq()) / a0;
    eprintln!("inventory closure over 1 day: carbon {carbon_err:.2e}, charge {charge_err:.2e}");
    assert!(carbon_err.abs() < 1e-9, "carbon {carbon_err}");
    assert!(charge_err.abs() < 1e-9, "charge {charge_err}");
    assert!((f.elapsed_s - 86_400.0).abs() < 1e-6);
}

#[test]
fn a_new_dilution_water_enters_with_the_pumps_and_keeps_the_inventories_closed() {
    let mut m = model(&PlantParams::default(), 20.0);
    let make_up = ModelInputs {
        dilution_flow_l_min: 35.0,
        ..ModelInputs::default()
    };
    // Evaporation is the only outflow: the make-up's alkalinity goes into the culture whole.
    run(&mut m, 600, &night(), &make_up);
    let (a0, f0) = (m.charge_inventory_eq(), *m.fluxes());
    m.set_dilution_medium(3.57, 3.5);
    // Out of range or not finite: ignored.
    m.set_dilution_medium(f64::NAN, 1.0);
    m.set_dilution_medium(3.0, -60.0);
    assert_eq!(m.params().dilution.alkalinity_eq_m3, 3.5);
    assert_eq!(m.params().dilution.dic_mol_m3, 3.57);
    run(&mut m, 600, &night(), &make_up);
    let f = *m.fluxes();
    let pumped_m3 = 600.0 * 35.0 / 60_000.0;
    let gained_eq = f.charge_dilution_eq - f0.charge_dilution_eq;
    assert!((gained_eq - 3.5 * pumped_m3).abs() < 1e-9, "{gained_eq}");
    assert!(
        (f0.charge_dilution_eq - 5.0 * pumped_m3).abs() < 1e-9,
        "the default medium before"
    );
    let charge_err = (m.charge_inventory_eq() - a0 - (f.net_charge_eq() - f0.net_charge_eq())) / a0;
    assert!(charge_err.abs() < 1e-12, "charge {charge_err}");
}

#[test]
fn solver_residual_is_below_1e12_in_every_cell() {
    let mut m = model(&PlantParams::default(), 25.0);
    let inputs = ModelInputs {
        co2_flow_l_min: 10.0,
        air_flow_l_min: 200.0,
        ..ModelInputs::default()
    };
    run(&mut m, 1200, &june_noon(), &inputs);
    // Stage solves: `ln_h` belongs to the predictor state of the last step.
    let check = |m: &Raceway, y: &[f64]| {
        let n = m.setup.n;
        let v_i = (y[m.setup.volume_index()] - 0.65) / n as f64;
        for k in 0..=n {
            let v = if k < n { v_i } else { 0.65 };
            let (res, scale) = charge_residual(
                y[m.setup.ix(DIC, k)] / v,
                y[m.setup.ix(ALK, k)] / v,
                m.h[k],
                &m.consts,
            );
            assert!(
                res.abs() < 1e-12 * scale,
                "cell {k}: residual {res} scale {scale}"
            );
        }
    };
    check(&m, &m.y_stage);
    m.solve_state();
    check(&m, &m.y);
    // The injection makes the sump and S1 more acidic than S2.
    assert!(m.sump_ph() < m.ph(Site::S1) && m.ph(Site::S1) < m.ph(Site::S2));
}

#[test]
fn dic_pulse_is_conserved_and_reaches_s2_after_t_sensor() {
    let mut p = PlantParams::preset("stationary").expect("preset");
    p.bio.mu_max_s = 0.0;
    p.bio.maintenance_20_s = 0.0;
    p.bio.maintenance_dark_s = 0.0;
    p.gas.channel_kla_co2_s = 0.0;
    p.gas.channel_kla_o2_s = 0.0;
    p.evaporation.base_m_s = 0.0;
    p.evaporation.wind_coefficient = 0.0;
    let mut m = model(&p, 25.0);
    let base = m.cell(m.s2_compartment() - 1).expect("s2").dic_mol_m3;
    let sump = m.setup.ix(DIC, m.compartments());
    m.y[sump] += 0.65 * 5.0; // +5 mol m⁻³ in the sump
    m.h_current = false;
    let c0 = m.carbon_inventory_mol();
    let weather = june_noon();
    let s2 = m.s2_compartment() - 1;
    let mut series = Vec::new();
    for _ in 0..400 {
        m.step(1.0, &weather, &ModelInputs::default());
        series.push(m.cell(s2).expect("s2").dic_mol_m3 - base);
    }
    let (peak_i, peak) = series
        .iter()
        .enumerate()
        .fold((0, 0.0), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
    let peak_t = (peak_i + 1) as f64;
    let first_t = (series.iter().position(|&v| v > 0.1 * peak).unwrap_or(400) + 1) as f64;
    let t_sensor = p.transport.sensor_travel_time_s;
    eprintln!(
        "DIC pulse: first rise at S2 {first_t} s, first peak {peak_t} s (t_sensor {t_sensor} s)"
    );
    assert!(
        peak_t > 0.85 * t_sensor && peak_t < 1.2 * t_sensor,
        "peak at {peak_t}"
    );
    assert!(
        first_t > 0.6 * t_sensor && first_t < peak_t,
        "first rise at {first_t}"
    );
    run(&mut m, 20 * 280, &weather, &ModelInputs::default());
    let rel = (m.carbon_inventory_mol() - c0) / c0;
    assert!(rel.abs() < 1e-13, "DIC not conserved: {rel}");
    // After 20 loops the pulse is spread over the whole loop.
    let mean = c0 / m.volume_m3();
    for k in 0..=m.compartments() {
        let dic = m.cell(k).expect("cell").dic_mol_m3;
        assert!(
            (dic - mean).abs() < 1e-3 * mean,
            "cell {k}: {dic} vs {mean}"
        );
    }
}

/// pH at S2 after each of `marks_min` minutes, from pH 8.0, under constant noon weather.
fn open_loop(inputs: ModelInputs, marks_min: &[usize]) -> Vec<f64> {
    let mut p = PlantParams::default();
    p.initial.ph = 8.0;
    p.initial.do_percent = 150.0;
    let mut m = model(&p, june_noon().culture_temperature_c);
    let mut out = Vec::new();
    let mut done = 0;
    for &mark in marks_min {
        run(&mut m, (mark - done) * 60, &june_noon(), &inputs);
        done = mark;
        out.push(m.ph(Site::S2));
    }
    out
}

#[test]
fn open_loop_directions_and_magnitudes_follow_13b() {
    let marks = [10, 30, 60, 120, 240];
    let off = open_loop(ModelInputs::default(), &marks);
    let air = open_loop(
        ModelInputs {
            air_flow_l_min: 200.0,
            ..ModelInputs::default()
        },
        &marks,
    );
    let co2 = open_loop(
        ModelInputs {
            co2_flow_l_min: 10.0,
            ..ModelInputs::default()
        },
        &marks[..3],
    );
    eprintln!("open loop from pH 8.0 at {marks:?} min: no air {off:.3?}; air 200 L/min {air:.3?}; CO2 10 L/min {co2:.3?}");
    // §13b without air: +0.22 after 30 min, 8.42 at 1 h, 9.0 at 4 h (prototype; generous bands).
    assert!(
        off[1] - 8.0 > 0.08 && off[1] - 8.0 < 0.5,
        "30 min {}",
        off[1]
    );
    assert!(off[2] > 8.2 && off[2] < 8.8, "1 h {}", off[2]);
    assert!(off[4] > 8.6 && off[4] < 9.5, "4 h {}", off[4]);
    assert!(
        off.windows(2).all(|w| w[1] > w[0]),
        "pH must keep rising: {off:?}"
    );
    // Air stripping makes it rise faster (§13b: +0.45 after 30 min).
    assert!(
        air[1] > off[1] && air[1] - 8.0 < 0.9,
        "air 30 min {}",
        air[1]
    );
    // 10 L/min CO₂ beats the uptake: pH falls.
    assert!(
        co2[0] < 8.0 && co2[1] < co2[0] && co2[1] > 6.5,
        "co2 {co2:?}"
    );
}

#[test]
fn night_drift_is_slow_and_do_falls() {
    let mut m = model(&PlantParams::default(), night().culture_temperature_c);
    let (ph0, do0) = (m.ph(Site::S2), m.dissolved_oxygen_percent(Site::S2));
    run(&mut m, 3600, &night(), &ModelInputs::default());
    let (dph, ddo) = (
        m.ph(Site::S2) - ph0,
        m.dissolved_oxygen_percent(Site::S2) - do0,
    );
    eprintln!("night, no air: dpH {dph:.4} per h, dDO {ddo:.2} % per h");
    assert!(dph.abs() < 0.1, "night pH drift {dph}");
    assert!(ddo < 5.0, "DO must not rise much at night: {ddo}");
}

#[test]
fn energy_balance_warms_at_noon_and_cools_at_night() {
    let mut p = PlantParams::default();
    p.thermal.model = TemperatureModel::EnergyBalance;
    let mut m = model(&p, 25.0);
    let noon = Weather {
        global_irradiance_w_m2: 950.0,
        ..june_noon()
    };
    run(&mut m, 3600, &noon, &ModelInputs::default());
    let warm = m.culture_temperature_c() - 25.0;
    let mut m = model(&p, 25.0);
    run(&mut m, 3600, &night(), &ModelInputs::default());
    let cool = m.culture_temperature_c() - 25.0;
    eprintln!("option B: noon {warm:+.2} K/h, night {cool:+.2} K/h");
    assert!(warm > 1.0 && warm < 5.0, "noon {warm}");
    assert!(cool < -0.2 && cool > -2.5, "night {cool}");
}

#[test]
fn benchmark_preset_runs() {
    let p = PlantParams::preset("benchmark").expect("preset");
    let mut m = model(&p, 25.0);
    let inputs = ModelInputs {
        co2_flow_l_min: 5.0,
        air_flow_l_min: 200.0,
        ..ModelInputs::default()
    };
    run(&mut m, 1800, &june_noon(), &inputs);
    let ph = m.ph(Site::S2);
    assert!(ph.is_finite() && ph > 6.0 && ph < 9.0, "{ph}");
    assert!(m.fluxes().carbon_sump_transfer_mol > 0.0);
}

#[test]
fn guards_keep_the_state_physical() {
    let mut m = model(&PlantParams::default(), 25.0);
    let bad = ModelInputs {
        co2_flow_l_min: f64::NAN,
        air_flow_l_min: -5.0,
        dilution_flow_l_min: f64::INFINITY,
        harvest_flow_l_min: 500.0,
    };
    // 500 L/min harvest drains 0.13 m of depth in ~21 min; the guard stops at min depth.
    run(&mut m, 3600, &june_noon(), &bad);
    assert!(
        m.depth_m() > 0.015 && m.depth_m() < 0.03,
        "depth {}",
        m.depth_m()
    );
    assert!(m.ph(Site::S2).is_finite() && m.biomass_g_m3().is_finite());
    let before = m.volume_m3();
    m.step(-1.0, &june_noon(), &ModelInputs::default());
    m.step(f64::NAN, &june_noon(), &ModelInputs::default());
    assert_eq!(m.volume_m3(), before);
    // A long step is split into stable sub-steps.
    let mut a = model(&PlantParams::default(), 25.0);
    a.step(60.0, &june_noon(), &ModelInputs::default());
    assert!((a.fluxes().elapsed_s - 60.0).abs() < 1e-9 && a.ph(Site::S2).is_finite());
}

/// A test-local PI on S2 (the project's PLC and controller live elsewhere), for §13a/§13b checks.
struct TestPi {
    integral: f64,
}

impl TestPi {
    fn flow(&mut self, ph: f64, light: bool) -> f64 {
        if !light {
            self.integral = 0.0;
            return 0.0;
        }
        let e = 8.0 - ph;
        let kp = -32.0;
        let u = kp * (e + self.integral / 1200.0);
        if (0.0..10.0).contains(&u) || (u >= 10.0 && e > 0.0) || (u < 0.0 && e < 0.0) {
            self.integral += e * 10.0;
        }
        self.integral = self.integral.clamp(-10.0 * 1200.0 / 32.0, 0.0);
        u.clamp(0.0, 10.0)
    }
}

/// One clear June day under the test PI, optionally with DO on/off air (ON > 200 %, OFF < 180 %,
/// 200 L/min). Returns (biomass growth, daily CO₂ m³, midday CO₂ L/min, midday mean |e|,
/// peak DO %, air m³).
fn pi_day(with_air: bool) -> (f64, f64, f64, f64, f64, f64) {
    let mut m = model(&PlantParams::default(), june_day(0.0).culture_temperature_c);
    let mut pi = TestPi { integral: 0.0 };
    let x0 = m.biomass_g_m3();
    let (mut q, mut air) = (0.0, false);
    let (mut co2_l, mut air_l, mut midday_sum, mut n, mut err_sum, mut do_peak) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0f64);
    for s in 0..86_400 {
        let t = s as f64;
        let w = june_day(t);
        if s % 10 == 0 {
            q = pi.flow(m.ph(Site::S2), w.global_irradiance_w_m2 > 100.0);
        }
        let dissolved_oxygen = m.dissolved_oxygen_percent(Site::S2);
        air = with_air && (dissolved_oxygen > 200.0 || (air && dissolved_oxygen > 180.0));
        let air_flow = if air { 200.0 } else { 0.0 };
        let inputs = ModelInputs {
            co2_flow_l_min: q,
            air_flow_l_min: air_flow,
            ..ModelInputs::default()
        };
        m.step(1.0, &w, &inputs);
        co2_l += q / 60.0;
        air_l += air_flow / 60.0;
        do_peak = do_peak.max(m.dissolved_oxygen_percent(Site::S2));
        let hour_local = t / 3600.0 + 2.0;
        if (13.0..17.0).contains(&hour_local) {
            midday_sum += q;
            err_sum += (m.ph(Site::S2) - 8.0).abs();
            n += 1.0;
        }
    }
    (
        m.biomass_g_m3() / x0 - 1.0,
        co2_l / 1000.0,
        midday_sum / n,
        err_sum / n,
        do_peak,
        air_l / 1000.0,
    )
}

#[test]
fn clear_summer_day_under_pi_holds_ph_and_grows() {
    for with_air in [false, true] {
        let (growth, co2_m3, midday, mean_err, do_peak, air_m3) = pi_day(with_air);
        eprintln!(
            "clear June day, PI, air {with_air}: biomass {:+.1} %, CO2 {co2_m3:.2} m3/d, midday CO2 {midday:.2} L/min, midday mean |e| {mean_err:.4}, DO peak {do_peak:.0} %, air {air_m3:.0} m3",
            100.0 * growth
        );
        assert!(growth > 0.05 && growth < 0.4, "growth {growth}");
        assert!(mean_err < 0.1, "midday |e| {mean_err}");
        if with_air {
            // §13b: DO held ≤ 200 %, more CO₂ (air stripping roughly doubles the demand).
            assert!(
                do_peak < 215.0 && midday > 2.5 && midday < 9.0,
                "{do_peak} {midday}"
            );
        } else {
            // §13b: DO peak ≈ 240 %, midday CO₂ ≈ 2.6 L/min.
            assert!(
                do_peak > 180.0 && do_peak < 300.0 && midday > 1.0 && midday < 6.0,
                "{do_peak} {midday}"
            );
        }
    }
}

#[test]
fn speed_approximations_have_a_bounded_effect() {
    // `chem.constants_refresh_c` (keep the constants while T_w moves less than it) and
    // `transport.forward_euler` against Heun with the exact refresh on every change, over a June day with T_w swinging 19–32 °C and open-loop
    // CO₂ pulses (no pH feedback, so that the trajectories can be compared point by point).
    let run_day = |tolerance: f64, euler: bool| {
        let mut p = PlantParams::default();
        p.bio.alpha_n_eq_mol = 0.14;
        p.chem.constants_refresh_c = tolerance;
        p.transport.forward_euler = euler;
        let mut m = model(&p, 20.0);
        let (c0, a0) = (m.carbon_inventory_mol(), m.charge_inventory_eq());
        let mut ph = Vec::with_capacity(86_400);
        for s in 0..86_400 {
            let t = s as f64;
            let hour = t / 3600.0;
            let pulse = (8.0..17.0).contains(&hour) && (t / 60.0) as u64 % 30 < 10;
            let inputs = ModelInputs {
                co2_flow_l_min: if pulse { 6.0 } else { 0.0 },
                ..ModelInputs::default()
            };
            m.step(1.0, &june_day(t), &inputs);
            ph.push(m.ph(Site::S2));
        }
        let f = *m.fluxes();
        let carbon_err = (m.carbon_inventory_mol() - c0 - f.net_carbon_mol()) / c0;
        let charge_err = (m.charge_inventory_eq() - a0 - f.net_charge_eq()) / a0;
        assert!(
            carbon_err.abs() < 1e-9 && charge_err.abs() < 1e-9,
            "tolerance {tolerance}"
        );
        (ph, m.carbon_inventory_mol())
    };
    let (exact, c_exact) = run_day(0.0, false);
    for (tolerance, euler) in [(0.01, false), (0.05, false), (0.01, true), (0.0, true)] {
        let (approx, c_approx) = run_day(tolerance, euler);
        let max = exact
            .iter()
            .zip(&approx)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let mean = exact.iter().zip(&approx).map(|(a, b)| a - b).sum::<f64>() / exact.len() as f64;
        let carbon = (c_approx / c_exact - 1.0).abs();
        eprintln!("refresh {tolerance} °C, Euler {euler}: max |ΔpH| {max:.2e}, mean ΔpH {mean:.2e}, carbon {carbon:.2e}");
        assert!(max < 5e-3, "max {max}");
        assert!(mean.abs() < 2e-4, "mean {mean}");
        assert!(carbon < 1e-3, "carbon {carbon}");
    }
}

#[test]
fn a_shift_at_a_fixed_ph_moves_the_ph_and_the_alkalinity_it_names_and_nothing_else() {
    let mut m = model(&PlantParams::default(), 25.0);
    let inputs = ModelInputs {
        co2_flow_l_min: 6.0,
        air_flow_l_min: 200.0,
        ..ModelInputs::default()
    };
    // A pH profile along the channel (the CO₂ slug), so the shift is not of a uniform culture.
    run(&mut m, 300, &june_noon(), &inputs);
    let cells = |m: &Raceway| {
        (0..=m.compartments())
            .map(|k| m.cell(k).expect("cell"))
            .collect::<Vec<_>>()
    };
    let before = cells(&m);
    let spread = before
        .iter()
        .map(|c| c.ph)
        .fold(f64::NEG_INFINITY, f64::max)
        - before.iter().map(|c| c.ph).fold(f64::INFINITY, f64::min);
    assert!(spread > 0.01, "no pH profile to shift: spread {spread}");
    let mean = m.mean_ph();

    let mut ph_up = m.clone();
    ph_up.shift_at_ph(0.05, 0.0, 0.0);
    for (k, (b, a)) in before.iter().zip(cells(&ph_up)).enumerate() {
        assert!(
            (a.ph - b.ph - 0.05).abs() < 1e-9,
            "cell {k}: {} → {}",
            b.ph,
            a.ph
        );
        assert!(
            (a.alkalinity_eq_m3 - b.alkalinity_eq_m3).abs() < 1e-12,
            "cell {k}"
        );
        assert!(
            a.dic_mol_m3 < b.dic_mol_m3,
            "cell {k}: less carbon for a higher pH"
        );
    }
    assert!((ph_up.mean_ph() - mean - 0.05).abs() < 1e-9);
    assert!((ph_up.ph(Site::S2) - m.ph(Site::S2) - 0.05).abs() < 1e-9);

    let mut buffered = m.clone();
    buffered.shift_at_ph(0.0, 1.0, 0.01);
    for (k, (b, a)) in before.iter().zip(cells(&buffered)).enumerate() {
        assert!((a.ph - b.ph).abs() < 1e-9, "cell {k}: {} → {}", b.ph, a.ph);
        assert!(
            (a.alkalinity_eq_m3 - b.alkalinity_eq_m3 - 1.0).abs() < 1e-9,
            "cell {k}"
        );
        // Near pH 8 the added charge is nearly all bicarbonate: the DIC rises by about as much.
        let d_dic = a.dic_mol_m3 - b.dic_mol_m3;
        assert!((0.8..1.05).contains(&d_dic), "cell {k}: DIC +{d_dic}");
        assert!(
            (a.oxygen_mol_m3 - b.oxygen_mol_m3 - 0.01).abs() < 1e-12,
            "cell {k}"
        );
    }

    // Non-finite shifts change nothing.
    let mut same = m.clone();
    same.shift_at_ph(f64::NAN, f64::INFINITY, f64::NAN);
    for (k, (b, a)) in before.iter().zip(cells(&same)).enumerate() {
        assert!((a.dic_mol_m3 - b.dic_mol_m3).abs() < 1e-12, "cell {k}");
        assert!((a.ph - b.ph).abs() < 1e-12, "cell {k}");
    }
}

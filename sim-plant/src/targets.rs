//! `targets`: the sanity targets of spec §13a that the model can compute, each with its range and
//! PASS/FAIL. Every experiment runs the `june-21` scenario (clear summer day) with the given
//! settings, after the usual warm-up day:
//! - CO2 step (items 1, 2): from the PI-held state at 12:00 local, two identical twins (same seed)
//!   hold the CO2 valve at the PI's setpoint with the air valve closed; one gets +2 L/min.
//!   Δ(t) = pH_S2(step twin) − pH_S2(reference) on the true pH. Delay = first |Δ| > 0.001 after
//!   the command; peak = most negative 1-min slope of Δ in the first 8 min; echo = time between
//!   the first two peaks of −dΔ/dt; sustained = slope of Δ between 13 and 33 min. Per L/min.
//! - Air (item 3): the same twins, the step twin opens the air valve (200 L/min default);
//!   sustained slope of Δ between 13 and 33 min, per 100 L/min.
//! - DO (item 4): the data's experiment (spec §5.4): PI + DO PLC, the air valve held open at
//!   500 L/min (which holds the DO near 160 %) for the hour before true G first reaches
//!   700 W/m², then forced off; mean slope of the true DO at S2 over the next 30 min.
//! - CO2 demand (item 5): the PI run: mean delivered CO2 11–15 h local, CO2 over the day.
//! - Night (item 6): PI with 200 L/min air at night over two days; true pH drift at S2 and mean
//!   DO between 23:00 and 05:00 local.
//! - Evaporation (item 7): the PI run's evaporation over the day.

use std::io::Write;

use serde::Serialize;

use crate::config_file::Settings;
use crate::model::Site;
use crate::plc::{Co2Mode, NightAir};
use crate::scenario::Scenario;
use crate::sim::{SimConfig, Simulation};
use crate::summary::{self, ControllerKind, RunError, SimulateOptions};

/// One computed target.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Target {
    /// What is measured.
    pub name: String,
    /// The model's value.
    pub value: f64,
    /// Unit.
    pub unit: &'static str,
    /// Lower end of the target range.
    pub min: f64,
    /// Upper end of the target range.
    pub max: f64,
    /// Whether the value lies in the range.
    pub pass: bool,
}

fn target(name: &str, value: f64, unit: &'static str, min: f64, max: f64) -> Target {
    Target {
        name: name.to_string(),
        value,
        unit,
        min,
        max,
        pass: value.is_finite() && (min..=max).contains(&value),
    }
}

/// All targets.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TargetReport {
    /// The targets in §13a order.
    pub targets: Vec<Target>,
    /// How many pass.
    pub passed: usize,
    /// Wall time, s.
    pub wall_s: f64,
}

const SCENARIO: &str = "june-21";

fn simulation(
    settings: &Settings,
    days: u32,
    night_air: Option<NightAir>,
) -> Result<Simulation, RunError> {
    let scenario = Scenario::by_name(SCENARIO)?;
    let mut config = SimConfig::new(scenario, settings.params.clone());
    config.days = days;
    config.plc = settings.plc;
    config.plc.co2_mode = Co2Mode::Local;
    if let Some(night) = night_air {
        config.plc.air.night = night;
    }
    config.sensors = settings.sensors;
    config.actuators = settings.actuators;
    Ok(Simulation::new(config)?)
}

fn advance_to_local_hour(sim: &mut Simulation, hour: f64) {
    while sim.local_hour() < hour && !sim.is_finished() {
        sim.step();
    }
}

/// Twin runs from the PI-held noon state: returns Δ pH per second over `seconds`.
fn twin_response(
    settings: &Settings,
    co2_step_l_min: f64,
    air_on_in_step: bool,
    seconds: usize,
) -> Result<Vec<f64>, RunError> {
    let mut reference = simulation(settings, 1, None)?;
    let mut stepped = simulation(settings, 1, None)?;
    advance_to_local_hour(&mut reference, 12.0);
    advance_to_local_hour(&mut stepped, 12.0);
    let hold = reference.plc_outputs().co2_setpoint_l_min;
    for (sim, co2, air) in [
        (&mut reference, hold, false),
        (&mut stepped, hold + co2_step_l_min, air_on_in_step),
    ] {
        sim.set_co2_mode(Co2Mode::Remote);
        sim.set_co2_setpoint_l_min(co2);
        sim.set_air_override(Some(air));
    }
    let mut delta = Vec::with_capacity(seconds);
    for t in 0..seconds {
        if t % 10 == 0 {
            let beat = (t / 10 + 1) as u64;
            reference.set_heartbeat(beat);
            stepped.set_heartbeat(beat);
        }
        reference.step();
        stepped.step();
        delta.push(stepped.truth().ph(Site::S2) - reference.truth().ph(Site::S2));
    }
    Ok(delta)
}

/// Slope of `delta` per minute between seconds `from` and `to`.
fn slope_per_min(delta: &[f64], from: usize, to: usize) -> f64 {
    (delta[to] - delta[from]) / ((to - from) as f64 / 60.0)
}

fn co2_step_targets(settings: &Settings) -> Result<Vec<Target>, RunError> {
    const STEP: f64 = 2.0;
    let delta = twin_response(settings, STEP, false, 40 * 60)?;
    let delay_min = delta
        .iter()
        .position(|d| d.abs() > 0.001)
        .map_or(f64::NAN, |t| (t + 1) as f64 / 60.0);
    // 1-min slopes every 10 s over the first 15 min.
    let slopes: Vec<(usize, f64)> = (0..(15 * 60 - 60))
        .step_by(10)
        .map(|t| (t, slope_per_min(&delta, t, t + 60) / STEP))
        .collect();
    let peak = slopes
        .iter()
        .filter(|(t, _)| *t < 8 * 60)
        .map(|(_, s)| *s)
        .fold(f64::INFINITY, f64::min);
    // Local minima of the slope (peaks of −dΔ/dt) deeper than a quarter of the first one.
    let minima: Vec<usize> = slopes
        .windows(3)
        .filter(|w| w[1].1 < w[0].1 && w[1].1 <= w[2].1 && w[1].1 < 0.25 * peak)
        .map(|w| w[1].0)
        .collect();
    let echo_min = if minima.len() >= 2 {
        (minima[1] - minima[0]) as f64 / 60.0
    } else {
        f64::NAN
    };
    let sustained = slope_per_min(&delta, 13 * 60, 33 * 60) / STEP;
    Ok(vec![
        target(
            "1. first response at S2 after a CO2 step",
            delay_min,
            "min",
            2.0,
            4.0,
        ),
        target(
            "1. circulation echo after the first pass",
            echo_min,
            "min",
            4.0,
            5.5,
        ),
        target(
            "2. dpH/dt at the first slug per L/min CO2",
            peak,
            "pH/min per L/min",
            -0.012,
            -0.005,
        ),
        target(
            "2. sustained dpH/dt per L/min CO2",
            sustained,
            "pH/min per L/min",
            -0.005,
            -0.002,
        ),
    ])
}

fn air_target(settings: &Settings) -> Result<Target, RunError> {
    let delta = twin_response(settings, 0.0, true, 40 * 60)?;
    let per_100 =
        slope_per_min(&delta, 13 * 60, 33 * 60) / (settings.actuators.air_on_flow_l_min / 100.0);
    Ok(target(
        "3. air stripping dpH/dt per 100 L/min air",
        per_100,
        "pH/min per 100 L/min",
        0.001,
        0.003,
    ))
}

/// Air flow that holds the DO near 160 % at midday before the switch (spec §5.4: "500 L/min
/// holds ≈ 160 %"), L/min.
const DO_HOLD_AIR_L_MIN: f64 = 500.0;
/// How long that flow runs before the air goes off, s.
const DO_HOLD_S: u32 = 3600;

/// The data's air-off experiment (spec §5.4: "160 → 220 % in 30 min" after 375–500 L/min):
/// the air valve held open at [`DO_HOLD_AIR_L_MIN`] for the hour before true G first reaches
/// 700 W/m², then closed. Returns the true DO at S2 when the air goes off and its mean slope
/// over the next 30 min, %/min.
fn air_off_experiment(settings: &Settings) -> Result<(f64, f64), RunError> {
    let mut probe = simulation(settings, 1, None)?;
    let mut to_700_s: u32 = 0;
    while probe.weather().global_irradiance_w_m2 < 700.0 && !probe.is_finished() {
        probe.step();
        to_700_s += 1;
    }
    let mut held = settings.clone();
    held.actuators.air_on_flow_l_min = DO_HOLD_AIR_L_MIN;
    let mut sim = simulation(&held, 1, None)?;
    sim.advance(to_700_s.saturating_sub(DO_HOLD_S));
    sim.set_air_override(Some(true));
    sim.advance(to_700_s.min(DO_HOLD_S));
    sim.set_air_override(Some(false));
    let start = sim.truth().dissolved_oxygen_percent(Site::S2);
    sim.advance(30 * 60);
    let slope = (sim.truth().dissolved_oxygen_percent(Site::S2) - start) / 30.0;
    Ok((start, slope))
}

fn do_target(settings: &Settings) -> Result<Target, RunError> {
    let (_, slope) = air_off_experiment(settings)?;
    Ok(target(
        "4. DO rise, air off at G = 700 after 500 L/min",
        slope,
        "%/min",
        1.5,
        2.5,
    ))
}

fn night_targets(settings: &Settings) -> Result<Vec<Target>, RunError> {
    let mut sim = simulation(settings, 2, Some(NightAir::Continuous))?;
    advance_to_local_hour(&mut sim, 23.0);
    let ph_start = sim.truth().ph(Site::S2);
    let mut do_sum = 0.0;
    let seconds = 6 * 3600;
    for _ in 0..seconds {
        sim.step();
        do_sum += sim.truth().dissolved_oxygen_percent(Site::S2);
    }
    let drift = (sim.truth().ph(Site::S2) - ph_start) / 6.0;
    Ok(vec![
        target(
            "6. night pH drift at S2 (23-05 h, air 200 L/min)",
            drift,
            "pH/h",
            -0.05,
            0.05,
        ),
        target(
            "6. night DO at S2 (23-05 h, air 200 L/min)",
            do_sum / f64::from(seconds),
            "%",
            75.0,
            95.0,
        ),
    ])
}

fn pi_day_targets(settings: &Settings) -> Result<Vec<Target>, RunError> {
    let options = SimulateOptions {
        params: settings.params.clone(),
        plc: settings.plc,
        sensors: settings.sensors,
        actuators: settings.actuators,
        ..SimulateOptions::new(SCENARIO, ControllerKind::Pi)
    };
    let day = summary::run_simulate(&options)?;
    let midday = day
        .per_day
        .first()
        .map_or(f64::NAN, |d| d.co2_midday_mean_l_min);
    Ok(vec![
        target(
            "5. midday CO2 demand (11-15 h, PI, air PLC)",
            midday,
            "L/min",
            4.0,
            6.0,
        ),
        target("5. daily CO2 (PI, june-21)", day.co2_m3, "m3/d", 2.0, 4.0),
        target(
            "7. evaporation (june-21)",
            day.evaporation_mm,
            "mm/d",
            4.0,
            8.0,
        ),
    ])
}

/// Computes every target with `settings`.
pub fn run_targets(settings: &Settings) -> Result<TargetReport, RunError> {
    let started = std::time::Instant::now();
    let mut targets = co2_step_targets(settings)?;
    targets.push(air_target(settings)?);
    targets.push(do_target(settings)?);
    let mut pi = pi_day_targets(settings)?;
    let evaporation = pi.pop();
    targets.extend(pi);
    targets.extend(night_targets(settings)?);
    targets.extend(evaporation);
    let passed = targets.iter().filter(|t| t.pass).count();
    Ok(TargetReport {
        targets,
        passed,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Writes the table.
pub fn write_text(report: &TargetReport, out: &mut dyn Write) -> std::io::Result<()> {
    for t in &report.targets {
        writeln!(
            out,
            "{:<52} {:>10.4} {:<20} [{} .. {}] {}",
            t.name,
            t.value,
            t.unit,
            t.min,
            t.max,
            if t.pass { "PASS" } else { "FAIL" }
        )?;
    }
    writeln!(
        out,
        "{} of {} pass (wall {:.1} s)",
        report.passed,
        report.targets.len(),
        report.wall_s
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_range_check() {
        assert!(target("x", 3.0, "min", 2.0, 4.0).pass);
        assert!(!target("x", 4.5, "min", 2.0, 4.0).pass);
        assert!(!target("x", f64::NAN, "min", 2.0, 4.0).pass);
        assert!(target("x", -0.003, "", -0.005, -0.002).pass);
    }

    #[test]
    fn slope_per_minute() {
        let delta: Vec<f64> = (0..200).map(|t| -0.001 * t as f64 / 60.0).collect();
        assert!((slope_per_min(&delta, 10, 130) + 0.001).abs() < 1e-12);
    }

    /// The air-off target starts where the data's experiments did: 500 L/min has pulled the DO
    /// down from the DO PLC's 180–200 % to near 160 %, and with the air off it rises.
    #[test]
    fn the_air_off_experiment_starts_from_the_do_that_500_l_min_holds() {
        let (start, slope) = air_off_experiment(&Settings::default()).unwrap();
        assert!(
            (150.0..180.0).contains(&start),
            "DO at the switch {start} %"
        );
        assert!(slope > 0.5, "DO slope {slope} %/min");
    }
}

//! The closed-loop runner: drives the `sim-plant` [`Simulation`] in process with a
//! [`Controller`] and computes the performance indices.
//!
//! Timing: the simulation steps 1 s; every `tick_period_s` (10 s) the runner builds a
//! [`Snapshot`] from [`Simulation::readings`] (what OPC UA would serve: quality from the
//! instrument's flag, source time = plant time), calls [`Controller::step`], writes the CO2
//! setpoint and a heartbeat that changes every tick (so the PLC stays in remote mode), and
//! records the tick. The simulation draws its random numbers at rates fixed by time alone, so
//! with one seed every controller meets identical weather, sensor noise and harvests.
//!
//! Indices ([`compute_indices`]), over the active ticks (the activation rule's on periods):
//! - `IAE = Σ |pH_SP − pH_true,S2| · Ts`, pH·s. The **true** pH at S2 of the model, as in the
//!   paper's simulation study: the measured pH adds sensor noise and 0.01 quantisation, which
//!   no controller can remove and which would inflate every IAE alike. The IAE of the measured
//!   pH is reported beside it (`iae_measured_ph_s`).
//! - `CCE = Σ |u_k − u_{k−1}|`, L/min, over pairs of consecutive ticks that are both active,
//!   `u` the setpoint written. The first active tick of each period is **not** counted (its
//!   step from the idle flow is the activation rule's, the same for every controller, not the
//!   controller's effort), nor is the step back to idle at switch-off. Not multiplied by Ts:
//!   the paper's "∫|Δu| dt" on a sampled signal is the sum of the changes, and the paper's
//!   magnitudes (CCE ≈ 300 against IAE ≈ 2300) fit a sum in L/min.
//! - `iae_transient_ph_s`: the part of the IAE in the first 30 minutes of each active period
//!   (the activation transient, where CO2 is at its limit and the dead time rules);
//! - `max_abs_error_ph` (true pH), `within_0_1_fraction` (share of active ticks with
//!   |e| ≤ 0.1 pH, true pH), `co2_used_m3` (CO2 delivered over the whole evaluated days,
//!   normal m³, from the simulation's totals), the number of activations and of active ticks.
//! - `iae_common_ph_s`: the IAE over one mask for every controller, the daylight ticks with
//!   irradiance above [`COMMON_MASK_IRRADIANCE_W_M2`] whether the controller is active or not
//!   (the per-controller IAE above rewards a controller that is active less);
//! - `co2_m3_per_day` and `productivity_g_m2_day`: CO2 delivered and net biomass produced
//!   (harvested plus the change of the standing biomass, dry weight) per m² of raceway and per
//!   evaluated day, the UAL benchmark's main KPI: pH away from the culture's optimum costs growth.

use chrono::{DateTime, Utc};
use serde::Serialize;
use sim_plant::model::Site;
use sim_plant::sim::{Measurement, Readings, SimConfig, SimError, Simulation};

use crate::control::{Controller, Decision, Mode, Quality, Sample, Snapshot, Switch, TickTime};

/// Errors of a closed-loop run.
#[derive(Debug, thiserror::Error)]
pub enum ClosedLoopError {
    /// The simulation could not be built.
    #[error("simulation: {0}")]
    Simulation(#[from] SimError),
    /// The controller's tick period is not a whole number of simulation steps.
    #[error("tick_period_s: value {0} must be a whole number of seconds of at least 1")]
    TickPeriod(f64),
}

/// Which pH reading the controller gets (§9 of the model spec).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PhInput {
    /// The last 1-s sample of the S2 pH instrument.
    LastSample,
    /// The mean of the good S2 samples of the last 10 s.
    Mean10s,
}

/// One recorded tick.
#[derive(Clone, Debug, PartialEq)]
pub struct SimTick {
    /// The tick's time.
    pub time: TickTime,
    /// The controller's decision.
    pub decision: Decision,
    /// The model's true pH at S2 at the tick.
    pub true_ph_s2: f64,
    /// The measured pH the controller got (NaN when bad).
    pub measured_ph: f64,
    /// Whether the PLC's local PI drove the CO2 valve at the tick.
    pub plc_local_control: bool,
}

/// Performance indices of one run (definitions in the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Indices {
    /// Σ|e|·Ts over active ticks, true pH, pH·s.
    pub iae_ph_s: f64,
    /// The same with the measured pH, pH·s.
    pub iae_measured_ph_s: f64,
    /// The part of `iae_ph_s` in the first 30 min of each active period, pH·s.
    pub iae_transient_ph_s: f64,
    /// Σ|Δu| over consecutive active ticks, L/min.
    pub cce_l_min: f64,
    /// Largest |e| over active ticks, true pH.
    pub max_abs_error_ph: f64,
    /// Share of active ticks with |e| ≤ 0.1 pH (true pH).
    pub within_0_1_fraction: f64,
    /// CO2 delivered over the evaluated days, normal m³.
    pub co2_used_m3: f64,
    /// Number of switch-ons.
    pub activations: u32,
    /// Active time, s.
    pub active_time_s: f64,
    /// Ticks in `Fallback` (a healthy simulated plant should have none).
    pub fallback_ticks: u32,
    /// Σ|e|·Ts over every tick with irradiance above 100 W/m², active or not, true pH, pH·s.
    pub iae_common_ph_s: f64,
    /// Evaluated days (ticks × tick period).
    pub evaluated_days: f64,
    /// CO2 delivered per evaluated day, normal m³/day.
    pub co2_m3_per_day: f64,
    /// Net biomass produced per m² and evaluated day, g/m²/day (0 when the plant is unknown).
    pub productivity_g_m2_day: f64,
}

impl IndexTick {
    /// The index content of `tick` at `irradiance_w_m2`, errors against `setpoint_ph`.
    pub fn of(tick: &SimTick, irradiance_w_m2: f64, setpoint_ph: f64) -> IndexTick {
        IndexTick {
            active: tick.decision.active,
            activated: tick.decision.switch == Switch::Activated,
            true_error_ph: setpoint_ph - tick.true_ph_s2,
            measured_error_ph: setpoint_ph - tick.measured_ph,
            co2_setpoint_l_min: tick.decision.co2_setpoint_l_min,
            fallback: tick.decision.mode == Mode::Fallback,
            irradiance_w_m2,
        }
    }
}

/// Irradiance above which a tick is in the common IAE mask, W/m² (the paper's activation level).
pub const COMMON_MASK_IRRADIANCE_W_M2: f64 = 100.0;

/// What the plant says about a run beyond its ticks.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunTotals {
    /// CO2 delivered, normal m³.
    pub co2_used_m3: f64,
    /// Biomass harvested plus the change of the standing biomass, g dry weight.
    pub biomass_produced_g: f64,
    /// The raceway's surface, m² (0: unknown, productivity reported as 0).
    pub surface_area_m2: f64,
}

/// Length of the activation transient counted in `iae_transient_ph_s`, s.
pub const TRANSIENT_S: f64 = 1800.0;

/// The index-relevant content of one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IndexTick {
    /// Controller active.
    pub active: bool,
    /// Switched on at this tick.
    pub activated: bool,
    /// pH_SP − true pH.
    pub true_error_ph: f64,
    /// pH_SP − measured pH (NaN when invalid).
    pub measured_error_ph: f64,
    /// Setpoint written, L/min.
    pub co2_setpoint_l_min: f64,
    /// The tick was in `Fallback`.
    pub fallback: bool,
    /// Global irradiance at the tick, W/m² (NaN when unknown: never in the common mask).
    pub irradiance_w_m2: f64,
}

impl RunTotals {
    /// The totals of `sim` since the end of its warm-up, its standing biomass having been
    /// `biomass_at_start_g` then (`sim.truth().biomass_g()` at the first tick).
    pub fn of(sim: &Simulation, biomass_at_start_g: f64) -> RunTotals {
        RunTotals {
            co2_used_m3: sim.totals().co2_m3,
            biomass_produced_g: sim.totals().harvest_biomass_g + sim.truth().biomass_g()
                - biomass_at_start_g,
            surface_area_m2: sim.truth().params().geometry.surface_area_m2,
        }
    }
}

/// Indices over `ticks` (in time order, `tick_period_s` apart) and the plant's `totals`.
pub fn compute_indices(ticks: &[IndexTick], tick_period_s: f64, totals: &RunTotals) -> Indices {
    let evaluated_days = ticks.len() as f64 * tick_period_s / 86_400.0;
    let per_day = |x: f64| {
        if evaluated_days > 0.0 {
            x / evaluated_days
        } else {
            0.0
        }
    };
    let mut out = Indices {
        co2_used_m3: totals.co2_used_m3,
        evaluated_days,
        co2_m3_per_day: per_day(totals.co2_used_m3),
        productivity_g_m2_day: if totals.surface_area_m2 > 0.0 {
            per_day(totals.biomass_produced_g / totals.surface_area_m2)
        } else {
            0.0
        },
        ..Indices::default()
    };
    let mut active_ticks = 0u32;
    let mut within = 0u32;
    let mut previous: Option<&IndexTick> = None;
    let mut period_s = 0.0;
    for t in ticks {
        if t.activated {
            out.activations += 1;
        }
        if t.fallback {
            out.fallback_ticks += 1;
        }
        if t.irradiance_w_m2 > COMMON_MASK_IRRADIANCE_W_M2 {
            out.iae_common_ph_s += t.true_error_ph.abs() * tick_period_s;
        }
        if t.active {
            active_ticks += 1;
            let e = t.true_error_ph.abs();
            out.iae_ph_s += e * tick_period_s;
            if !previous.is_some_and(|p| p.active) {
                period_s = 0.0;
            }
            if period_s < TRANSIENT_S {
                out.iae_transient_ph_s += e * tick_period_s;
            }
            period_s += tick_period_s;
            if t.measured_error_ph.is_finite() {
                out.iae_measured_ph_s += t.measured_error_ph.abs() * tick_period_s;
            }
            out.max_abs_error_ph = out.max_abs_error_ph.max(e);
            if e <= 0.1 {
                within += 1;
            }
            if let Some(p) = previous.filter(|p| p.active) {
                out.cce_l_min += (t.co2_setpoint_l_min - p.co2_setpoint_l_min).abs();
            }
        }
        previous = Some(t);
    }
    out.active_time_s = f64::from(active_ticks) * tick_period_s;
    out.within_0_1_fraction = if active_ticks > 0 {
        f64::from(within) / f64::from(active_ticks)
    } else {
        0.0
    };
    out
}

/// The result of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct RunOutput {
    /// Every tick.
    pub ticks: Vec<SimTick>,
    /// The indices.
    pub indices: Indices,
    /// The indices of each local day of the run, in order.
    pub days: Vec<DayIndices>,
}

/// The indices of one local day of a run (its CO2 and biomass from the plant's totals at the
/// day's first and last tick).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct DayIndices {
    /// Local date.
    pub date: chrono::NaiveDate,
    /// The day's indices.
    pub indices: Indices,
}

/// The indices of each day: `starts` are the first tick of each day and the run's totals at
/// it, `end` the totals at the end of the run.
fn daily_indices(
    ticks: &[IndexTick],
    tick_period_s: f64,
    starts: &[(chrono::NaiveDate, usize, RunTotals)],
    end: RunTotals,
) -> Vec<DayIndices> {
    starts
        .iter()
        .enumerate()
        .map(|(k, (date, first, at_start))| {
            let (last, at_end) = match starts.get(k + 1) {
                Some((_, next, totals)) => (*next, *totals),
                None => (ticks.len(), end),
            };
            let totals = RunTotals {
                co2_used_m3: at_end.co2_used_m3 - at_start.co2_used_m3,
                biomass_produced_g: at_end.biomass_produced_g - at_start.biomass_produced_g,
                surface_area_m2: end.surface_area_m2,
            };
            DayIndices {
                date: *date,
                indices: compute_indices(&ticks[*first..last], tick_period_s, &totals),
            }
        })
        .collect()
}

fn sample(m: &Measurement, at: DateTime<Utc>) -> Sample {
    Sample {
        value: m.value,
        quality: if m.good { Quality::Good } else { Quality::Bad },
        source_time: at,
    }
}

/// The snapshot the daemon would read from the plant's OPC UA server now.
pub fn snapshot_from_readings(readings: &Readings, ph: Measurement, at: DateTime<Utc>) -> Snapshot {
    Snapshot {
        ph: sample(&ph, at),
        irradiance_w_m2: sample(&readings.irradiance_w_m2, at),
        culture_temperature_c: sample(&readings.culture_temperature_c, at),
        dissolved_oxygen_percent: sample(&readings.do_s2_percent, at),
        air_flow_l_min: sample(&readings.air_flow_l_min, at),
        dilution_flow_l_min: sample(&readings.dilution_flow_l_min, at),
        co2_flow_l_min: sample(&readings.co2_flow_l_min, at),
    }
}

/// Runs `controller` on the simulation of `sim_config` over its evaluated days (after its
/// warm-up) and returns every tick and the indices.
pub fn run(
    sim_config: SimConfig,
    controller: &mut Controller,
    ph_input: PhInput,
) -> Result<RunOutput, ClosedLoopError> {
    run_with_nightly(sim_config, controller, ph_input, |_, _, _| {})
}

/// Local time of day of the nightly hook, s (23:59).
pub const NIGHTLY_LOCAL_SECONDS_OF_DAY: f64 = 86_340.0;

/// The closed loop between two ticks: the plant and the loop's own state (the heartbeat). A
/// clone is the same plant from here on: [`LoopState::counterfactual`] runs another controller
/// on a copy, the run itself untouched.
#[derive(Clone)]
pub struct LoopState {
    sim: Simulation,
    heartbeat: u64,
    steps_per_tick: u32,
    ph_input: PhInput,
}

impl LoopState {
    fn new(
        sim: Simulation,
        tick_period_s: f64,
        ph_input: PhInput,
    ) -> Result<Self, ClosedLoopError> {
        if !(tick_period_s >= 1.0 && tick_period_s.fract() == 0.0 && tick_period_s <= 3600.0) {
            return Err(ClosedLoopError::TickPeriod(tick_period_s));
        }
        Ok(LoopState {
            sim,
            heartbeat: 0,
            steps_per_tick: tick_period_s as u32,
            ph_input,
        })
    }

    /// The plant now.
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    /// One tick: read, decide, write the setpoint and the heartbeat, advance one tick period.
    /// Returns the tick and the true irradiance at it.
    fn tick(&mut self, controller: &mut Controller) -> (SimTick, f64) {
        let sim = &mut self.sim;
        let plant_time = sim.time();
        let now = TickTime::new(plant_time.utc, plant_time.utc_offset_hours() * 3600);
        let ph = match self.ph_input {
            PhInput::LastSample => sim.readings().ph_s2,
            PhInput::Mean10s => sim.ph_s2_mean_10s().map_or(
                Measurement {
                    value: f64::NAN,
                    good: false,
                },
                Measurement::good,
            ),
        };
        let snapshot = snapshot_from_readings(sim.readings(), ph, plant_time.utc);
        let irradiance_w_m2 = sim.weather().global_irradiance_w_m2;
        let decision = controller.step(&snapshot, now);
        self.heartbeat = self.heartbeat.wrapping_add(1);
        sim.set_co2_setpoint_l_min(decision.co2_setpoint_l_min);
        sim.set_heartbeat(self.heartbeat);
        let tick = SimTick {
            time: now,
            measured_ph: ph.usable().unwrap_or(f64::NAN),
            true_ph_s2: sim.truth().ph(Site::S2),
            plc_local_control: sim.plc_local_control_active(),
            decision,
        };
        sim.advance(self.steps_per_tick);
        (tick, irradiance_w_m2)
    }

    /// What would happen from here with `controller`: a copy of the plant run for `seconds`
    /// (to the simulation's end at most). Returns the copy's ticks and its totals over that
    /// window; the run is untouched.
    pub fn counterfactual(
        &self,
        controller: &mut Controller,
        seconds: f64,
    ) -> (Vec<IndexTick>, RunTotals) {
        let mut copy = self.clone();
        let setpoint_ph = controller.config().setpoint_ph;
        let biomass_at_start_g = copy.sim.truth().biomass_g();
        let at_start = RunTotals::of(&copy.sim, biomass_at_start_g);
        let end = copy.sim.time().plus_seconds(seconds);
        let mut ticks = Vec::new();
        while !copy.sim.is_finished() && copy.sim.time() < end {
            let (tick, irradiance) = copy.tick(controller);
            ticks.push(IndexTick::of(&tick, irradiance, setpoint_ph));
        }
        let at_end = RunTotals::of(&copy.sim, biomass_at_start_g);
        let totals = RunTotals {
            co2_used_m3: at_end.co2_used_m3 - at_start.co2_used_m3,
            biomass_produced_g: at_end.biomass_produced_g - at_start.biomass_produced_g,
            surface_area_m2: at_end.surface_area_m2,
        };
        (ticks, totals)
    }

    /// The tick period, s.
    pub fn tick_period_s(&self) -> f64 {
        f64::from(self.steps_per_tick)
    }
}

/// [`run`] with a nightly hook: at the first tick at or after local 23:59 of each day, before
/// that tick's decision, `nightly` gets the controller (e.g. to swap its policy), the ticks
/// since the previous call (the day's experience) and the loop's state (for a counterfactual).
/// A night after which the run does not reach the next local day is not held: nothing it
/// decided would act on a day the run scores (the run's last night, at the end of its last day).
pub fn run_with_nightly(
    sim_config: SimConfig,
    controller: &mut Controller,
    ph_input: PhInput,
    mut nightly: impl FnMut(&mut Controller, &[SimTick], &LoopState),
) -> Result<RunOutput, ClosedLoopError> {
    let tick_period_s = controller.config().tick_period_s;
    let setpoint_ph = controller.config().setpoint_ph;
    let mut state = LoopState::new(Simulation::new(sim_config)?, tick_period_s, ph_input)?;
    let mut ticks = Vec::new();
    let mut day_start = 0;
    let mut before_hook = true;
    let biomass_at_start_g = state.sim.truth().biomass_g();
    let mut irradiance = Vec::new();
    let mut day_starts: Vec<(chrono::NaiveDate, usize, RunTotals)> = Vec::new();
    while !state.sim.is_finished() {
        let plant_time = state.sim.time();
        let now = TickTime::new(plant_time.utc, plant_time.utc_offset_hours() * 3600);
        let date = now.local_date();
        if day_starts.last().is_none_or(|(d, _, _)| *d != date) {
            day_starts.push((
                date,
                ticks.len(),
                RunTotals::of(&state.sim, biomass_at_start_g),
            ));
        }
        let late = now.local_seconds_of_day() >= NIGHTLY_LOCAL_SECONDS_OF_DAY;
        if late && before_hook && reaches_next_day(&state.sim, now) {
            nightly(controller, &ticks[day_start..], &state);
            day_start = ticks.len();
        }
        before_hook = !late;
        let (tick, irradiance_w_m2) = state.tick(controller);
        ticks.push(tick);
        irradiance.push(irradiance_w_m2);
    }
    let index_ticks: Vec<IndexTick> = ticks
        .iter()
        .zip(irradiance)
        .map(|(t, irradiance_w_m2)| IndexTick::of(t, irradiance_w_m2, setpoint_ph))
        .collect();
    let totals = RunTotals::of(&state.sim, biomass_at_start_g);
    let indices = compute_indices(&index_ticks, tick_period_s, &totals);
    let days = daily_indices(&index_ticks, tick_period_s, &day_starts, totals);
    Ok(RunOutput {
        ticks,
        indices,
        days,
    })
}

/// Whether the run of `sim` goes on past the local midnight after `now`.
fn reaches_next_day(sim: &Simulation, now: TickTime) -> bool {
    let to_midnight_s = 86_400.0 - now.local_seconds_of_day();
    let left_s = (sim.end_time().utc - now.utc).num_milliseconds() as f64 / 1000.0;
    left_s > to_midnight_s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(active: bool, activated: bool, e: f64, u: f64) -> IndexTick {
        IndexTick {
            active,
            activated,
            true_error_ph: e,
            measured_error_ph: e + 0.01,
            co2_setpoint_l_min: u,
            fallback: active && u > 9.0,
            irradiance_w_m2: if active { 500.0 } else { 50.0 },
        }
    }

    fn co2(co2_used_m3: f64) -> RunTotals {
        RunTotals {
            co2_used_m3,
            ..RunTotals::default()
        }
    }

    #[test]
    fn daily_indices_split_the_run_at_each_day_and_take_the_days_totals() {
        let date = |d| chrono::NaiveDate::from_ymd_opt(2023, 4, d).unwrap_or_default();
        let ticks = [
            tick(true, true, -0.3, 1.0),
            tick(true, false, -0.1, 2.0),
            tick(true, true, 0.2, 4.0), // the second day starts here
            tick(true, false, 0.1, 3.0),
        ];
        let at = |co2_used_m3, biomass_produced_g| RunTotals {
            co2_used_m3,
            biomass_produced_g,
            surface_area_m2: 80.0,
        };
        let starts = [(date(1), 0, at(0.0, 0.0)), (date(2), 2, at(1.5, 40.0))];
        let days = daily_indices(&ticks, 10.0, &starts, at(2.0, 100.0));
        assert_eq!(days.len(), 2);
        assert_eq!((days[0].date, days[1].date), (date(1), date(2)));
        assert!((days[0].indices.iae_ph_s - 4.0).abs() < 1e-12);
        assert!((days[1].indices.iae_ph_s - 3.0).abs() < 1e-12);
        // Each day's first tick opens its period: |Δu| only inside a day.
        assert!((days[0].indices.cce_l_min - 1.0).abs() < 1e-12);
        assert!((days[1].indices.cce_l_min - 1.0).abs() < 1e-12);
        assert!((days[0].indices.co2_used_m3 - 1.5).abs() < 1e-12);
        assert!((days[1].indices.co2_used_m3 - 0.5).abs() < 1e-12);
        let per_m2_day = |g: f64| g / 80.0 / (2.0 * 10.0 / 86_400.0);
        assert!((days[1].indices.productivity_g_m2_day - per_m2_day(60.0)).abs() < 1e-6);
    }

    #[test]
    fn indices_count_only_active_ticks_and_changes_inside_periods() {
        let ticks = [
            tick(false, false, -0.5, 0.0), // idle: nothing counted
            tick(true, true, -0.3, 10.0),  // first active tick: its step from 0 not counted
            tick(true, false, -0.05, 6.0), // |Δu| 4
            tick(true, false, 0.02, 5.0),  // |Δu| 1
            tick(false, false, 0.2, 0.0),  // switch-off step not counted
            tick(true, true, -0.15, 3.0),  // new period: not counted
            tick(true, false, -0.1, 3.5),  // |Δu| 0.5
        ];
        let i = compute_indices(&ticks, 10.0, &co2(1.25));
        assert!(
            (i.iae_ph_s - 10.0 * (0.3 + 0.05 + 0.02 + 0.15 + 0.1)).abs() < 1e-9,
            "{}",
            i.iae_ph_s
        );
        // Every active tick here is within 30 min of its period's start.
        assert!((i.iae_transient_ph_s - i.iae_ph_s).abs() < 1e-12);
        assert!((i.cce_l_min - 5.5).abs() < 1e-12, "{}", i.cce_l_min);
        assert!((i.max_abs_error_ph - 0.3).abs() < 1e-12);
        assert!((i.within_0_1_fraction - 3.0 / 5.0).abs() < 1e-12);
        assert_eq!(
            (
                i.activations,
                i.active_time_s,
                i.co2_used_m3,
                i.fallback_ticks
            ),
            (2, 50.0, 1.25, 1)
        );
        // The common mask is the ticks above 100 W/m² (here the active ones), whoever acts.
        assert!((i.iae_common_ph_s - i.iae_ph_s).abs() < 1e-12);
        let days = 7.0 * 10.0 / 86_400.0;
        assert!((i.evaluated_days - days).abs() < 1e-15);
        assert!((i.co2_m3_per_day - 1.25 / days).abs() < 1e-9);
        assert_eq!(i.productivity_g_m2_day, 0.0, "no surface: unknown");
        let measured = 10.0 * (0.29 + 0.04 + 0.03 + 0.14 + 0.09);
        assert!(
            (i.iae_measured_ph_s - measured).abs() < 1e-9,
            "{}",
            i.iae_measured_ph_s
        );
    }

    fn sim_run(config: crate::control::ControlConfig, seed: u64) -> RunOutput {
        let scenario =
            sim_plant::scenario::Scenario::by_name("november-15").unwrap_or_else(|e| panic!("{e}"));
        let params =
            sim_plant::params::PlantParams::preset("default").unwrap_or_else(|e| panic!("{e}"));
        let mut sim_config = SimConfig::new(scenario, params);
        sim_config.seed = seed;
        let mut controller = Controller::new(config).unwrap_or_else(|e| panic!("{e}"));
        run(sim_config, &mut controller, PhInput::LastSample).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn closed_loop_is_reproducible_remote_and_gives_every_controller_the_same_disturbances() {
        let nominal = crate::control::ControlConfig::default();
        let a = sim_run(nominal, 7);
        let b = sim_run(nominal, 7);
        assert_eq!(a.indices, b.indices, "same seed, same numbers");
        assert_eq!(a.ticks.len(), 8640, "one day of 10 s ticks");
        assert_eq!(a.days.len(), 1, "one local day");
        assert_eq!(a.days[0].indices, a.indices, "the one day is the run");
        // The heartbeat keeps the PLC in remote mode: its local PI (in charge during the
        // warm-up) hands over at the first heartbeat and never takes over again.
        let local: Vec<usize> = a
            .ticks
            .iter()
            .enumerate()
            .filter(|(_, t)| t.plc_local_control)
            .map(|(k, _)| k)
            .collect();
        assert!(
            local.is_empty() || local == [0],
            "local control at ticks {local:?}"
        );
        // The controller controls: active for hours, pH held near the setpoint.
        assert!(
            a.indices.activations >= 1 && a.indices.active_time_s > 4.0 * 3600.0,
            "{:?}",
            a.indices
        );
        assert!(a.indices.within_0_1_fraction > 0.6, "{:?}", a.indices);
        // A healthy simulated plant never trips the watchdog.
        assert_eq!(a.indices.fallback_ticks, 0, "{:?}", a.indices);
        // A November day of the 80 m² raceway: grows a few g/m² (the UAL raceways give
        // 10-30 g/m²/day in summer), uses CO2, and the common mask covers the daylight.
        let i = a.indices;
        assert!(
            (1.0..30.0).contains(&i.productivity_g_m2_day),
            "productivity {}",
            i.productivity_g_m2_day
        );
        assert!(
            i.co2_m3_per_day > 0.1 && (i.evaluated_days - 1.0).abs() < 1e-9,
            "{i:?}"
        );
        assert!(i.iae_common_ph_s > 0.0, "{i:?}");
        // Another controller on the same seed meets the same irradiance readings (weather and
        // pyranometer noise do not depend on the control action) but acts differently.
        let mut filtered = nominal;
        filtered.pi.ph_filter_time_constant_s = 60.0;
        let c = sim_run(filtered, 7);
        let irradiance = |r: &RunOutput| -> Vec<f64> {
            r.ticks
                .iter()
                .map(|t| t.decision.observation.irradiance_w_m2())
                .collect()
        };
        assert_eq!(irradiance(&a), irradiance(&c));
        assert!(
            c.indices.cce_l_min < 0.5 * a.indices.cce_l_min,
            "{:?} vs {:?}",
            c.indices,
            a.indices
        );
        // A different seed gives different weather.
        let d = sim_run(nominal, 8);
        assert_ne!(irradiance(&a), irradiance(&d));
    }

    #[test]
    fn the_nightly_hook_runs_at_23_59_with_that_days_ticks_but_not_after_the_last_day() {
        let scenario =
            sim_plant::scenario::Scenario::by_name("november-15").unwrap_or_else(|e| panic!("{e}"));
        let params =
            sim_plant::params::PlantParams::preset("default").unwrap_or_else(|e| panic!("{e}"));
        let mut sim_config = SimConfig::new(scenario, params);
        sim_config.seed = 7;
        sim_config.days = 2;
        let mut controller = Controller::new(crate::control::ControlConfig::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let mut calls = Vec::new();
        let output = run_with_nightly(
            sim_config,
            &mut controller,
            PhInput::LastSample,
            |_, t, _| {
                calls.push((
                    t.len(),
                    t.first().map(|r| r.time.utc),
                    t.last().map(|r| r.time.local_seconds_of_day()),
                ));
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        // Two days, one night: the second day's 23:59 has no day after it in the run.
        assert_eq!(output.ticks.len(), 2 * 8640);
        assert_eq!(calls.len(), 1, "{calls:?}");
        let (day_ticks, first_utc, last_s) = calls[0];
        assert_eq!(day_ticks, 8640 - 6, "every tick before 23:59:00");
        assert_eq!(first_utc, output.ticks.first().map(|t| t.time.utc));
        assert!(
            last_s.is_some_and(|s| s < NIGHTLY_LOCAL_SECONDS_OF_DAY),
            "{last_s:?}"
        );
        assert_eq!(
            output.ticks[day_ticks].time.local_seconds_of_day(),
            NIGHTLY_LOCAL_SECONDS_OF_DAY
        );
    }

    #[test]
    fn a_counterfactual_day_from_the_night_is_what_the_run_then_does_and_leaves_it_untouched() {
        let scenario = sim_plant::scenario::Scenario::by_name("november-test")
            .unwrap_or_else(|e| panic!("{e}"));
        let params =
            sim_plant::params::PlantParams::preset("default").unwrap_or_else(|e| panic!("{e}"));
        let mut sim_config = SimConfig::new(scenario, params);
        sim_config.seed = 3;
        sim_config.days = 2;
        let config = crate::control::ControlConfig::default();
        let mut slow = config;
        slow.pi.ph_filter_time_constant_s = 120.0;
        let mut controller = Controller::new(config).unwrap_or_else(|e| panic!("{e}"));
        let mut nights = Vec::new();
        let output = run_with_nightly(
            sim_config.clone(),
            &mut controller,
            PhInput::LastSample,
            |c, t, state| {
                let indices = |(ticks, totals): (Vec<IndexTick>, RunTotals)| {
                    compute_indices(&ticks, state.tick_period_s(), &totals)
                };
                let same = indices(state.counterfactual(&mut c.clone(), 86_400.0));
                let mut other = Controller::new(slow).unwrap_or_else(|e| panic!("{e}"));
                let other = indices(state.counterfactual(&mut other, 86_400.0));
                nights.push((t.len(), same, other));
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let mut plain = Controller::new(config).unwrap_or_else(|e| panic!("{e}"));
        let without =
            run(sim_config, &mut plain, PhInput::LastSample).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            output.ticks, without.ticks,
            "the counterfactuals changed the run"
        );
        assert_eq!(
            nights.len(),
            1,
            "one night: the second day is the run's last"
        );
        // From the first night, a copy with the run's own controller does what the run did on
        // the next day (the day after the hook's tick: 8 640 ticks).
        let (first_day, same, other) = nights[0];
        let next: Vec<IndexTick> = output.ticks[first_day..first_day + 8640]
            .iter()
            .map(|t| IndexTick::of(t, 0.0, config.setpoint_ph))
            .collect();
        let expected = compute_indices(&next, 10.0, &co2(0.0));
        assert!(same.iae_ph_s > 100.0, "{same:?}");
        assert_eq!(same.iae_ph_s, expected.iae_ph_s);
        assert_eq!(same.cce_l_min, expected.cce_l_min);
        assert_eq!(same.activations, expected.activations);
        assert!((same.evaluated_days - 1.0).abs() < 1e-9, "{same:?}");
        assert!(same.co2_used_m3 > 0.0 && same.co2_used_m3 < without.indices.co2_used_m3);
        // Another controller from the same state does otherwise.
        assert_ne!(other.cce_l_min, same.cce_l_min);
    }

    #[test]
    fn a_tick_period_that_is_not_whole_seconds_is_rejected() {
        let config = crate::control::ControlConfig {
            tick_period_s: 2.5,
            ..crate::control::ControlConfig::default()
        };
        let scenario =
            sim_plant::scenario::Scenario::by_name("november-15").unwrap_or_else(|e| panic!("{e}"));
        let sim_config = SimConfig::new(scenario, sim_plant::params::PlantParams::default());
        let mut controller = Controller::new(config).unwrap_or_else(|e| panic!("{e}"));
        let e = run(sim_config, &mut controller, PhInput::LastSample)
            .map(|_| ())
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("tick_period_s: value 2.5 must be a whole number of seconds of at least 1")
        );
    }

    #[test]
    fn transient_iae_counts_the_first_30_minutes_of_each_period() {
        // 200 active ticks of |e| 0.1 (the first 180 are the first 30 min), idle, then 10 more.
        let mut ticks = vec![tick(true, true, -0.1, 1.0)];
        ticks.extend((1..200).map(|_| tick(true, false, -0.1, 1.0)));
        ticks.push(tick(false, false, -0.1, 0.0));
        ticks.extend((0..10).map(|k| tick(true, k == 0, 0.1, 1.0)));
        let i = compute_indices(&ticks, 10.0, &co2(0.0));
        assert!((i.iae_ph_s - 210.0).abs() < 1e-9, "{}", i.iae_ph_s);
        assert!(
            (i.iae_transient_ph_s - 190.0).abs() < 1e-9,
            "{}",
            i.iae_transient_ph_s
        );
    }

    #[test]
    fn no_active_tick_gives_zero_indices() {
        let i = compute_indices(&[tick(false, false, 1.0, 5.0)], 10.0, &co2(0.0));
        assert_eq!(
            i,
            Indices {
                evaluated_days: 10.0 / 86_400.0,
                ..Indices::default()
            }
        );
    }
}

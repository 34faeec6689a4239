//! The plant's twin as a check day: the culture as the twin ([`crate::assimilate`]) estimates
//! it at the end of a controller's records, under the weather those records measured on their
//! last day. A nightly gate runs a candidate policy and the policy in force on this day and
//! compares them on the plant being controlled, not on a default plant.
//!
//! What carries over from the records: alkalinity, pH (hence DIC) and DO at the end, the
//! photosynthetic activity (a factor on μ_max), and the measured irradiance and culture
//! temperature of the last day (repeated on the check day, [`MeasuredWeather`]). What does not:
//! depth and biomass are the caller's (the twin holds them), harvests are off on the check day
//! (the level control's harvests are not in the records), air temperature, humidity and wind
//! are unknown (the model's "none"). The sensor noise and the PLC are the simulator's own, from
//! `seed`.
//!
//! [`MeasuredWeather`]: crate::weather::measured::MeasuredWeather

use std::sync::Arc;

use chrono::NaiveDate;

use crate::actuators::ActuatorConfig;
use crate::assimilate::{assimilate, AssimilateError, TwinEstimate, TwinOptions};
use crate::estimate::PlantRecord;
use crate::params::PlantParams;
use crate::scenario::{HarvestPreset, Scenario};
use crate::sim::SimConfig;
use crate::weather::measured::MeasuredDay;
use crate::weather::sky::{DaySchedule, SkyClass};

/// Name of the check day's scenario.
pub const SCENARIO_NAME: &str = "twin-check";

/// The check day and what it was made from.
#[derive(Clone, Debug)]
pub struct TwinDay {
    /// The simulation of the check day: one day from local midnight of the date, no warm-up.
    pub config: SimConfig,
    /// The twin's estimate after the last record.
    pub estimate: TwinEstimate,
    /// Filter updates the estimate rests on.
    pub updates: usize,
    /// Samples of the measured day.
    pub weather_samples: usize,
}

/// The plant of `params` at the twin's estimate: initial pH, DO and alkalinity from it, μ_max
/// scaled by its activity, depth and biomass from `options`.
pub fn params_at(
    params: &PlantParams,
    estimate: &TwinEstimate,
    options: &TwinOptions,
) -> PlantParams {
    let mut p = params.clone();
    p.initial.ph = estimate.ph;
    p.initial.do_percent = estimate.do_percent;
    p.initial.alkalinity_eq_m3 = estimate.alkalinity_eq_m3;
    p.initial.depth_m = options.depth_m;
    p.initial.biomass_g_m3 = options.biomass_g_m3;
    p.bio.mu_max_s = params.bio.mu_max_s * estimate.activity;
    p
}

/// Runs the twin over `records` (no forecasts: only the final estimate is used) and builds the
/// check day on local date `date` under `weather`.
pub fn twin_day(
    records: &[PlantRecord],
    weather: MeasuredDay,
    date: NaiveDate,
    params: &PlantParams,
    actuators: &ActuatorConfig,
    options: &TwinOptions,
    seed: u64,
) -> Result<TwinDay, AssimilateError> {
    let quiet = TwinOptions {
        forecast_period_s: 86_400.0,
        horizons_min: vec![1],
        estimate_log_period_s: 1e7,
        ..options.clone()
    };
    let run = assimilate(records, params, actuators, &quiet)?;
    let estimate = run.twin.final_estimate;
    let scenario = Scenario {
        name: SCENARIO_NAME,
        description: "one day of the plant's twin under its last measured day",
        start_date: date,
        days: 1,
        schedules: vec![DaySchedule::constant(SkyClass::Clear)],
        harvest: HarvestPreset::None,
        drift: None,
    };
    let weather_samples = weather.len();
    let mut config = SimConfig::new(scenario, params_at(params, &estimate, options));
    config.seed = seed;
    config.warm_up_days = 0;
    config.actuators = *actuators;
    config.measured_weather = Some(Arc::new(weather));
    Ok(TwinDay {
        config,
        estimate,
        updates: run.twin.updates,
        weather_samples,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use crate::sim::Simulation;
    use crate::weather::measured::MeasuredSample;

    /// A day of a plant whose alkalinity is not the default's, recorded every 60 s.
    fn recorded_day(alkalinity_eq_m3: f64) -> (Vec<PlantRecord>, Vec<MeasuredSample>, f64) {
        let mut params = PlantParams::default();
        params.initial.alkalinity_eq_m3 = alkalinity_eq_m3;
        let scenario = Scenario::by_name("april-15").unwrap_or_else(|e| panic!("{e}"));
        let mut config = SimConfig::new(scenario, params);
        config.seed = 4;
        let mut sim = Simulation::new(config).unwrap_or_else(|e| panic!("{e}"));
        let (mut records, mut weather) = (Vec::new(), Vec::new());
        let start = sim.time();
        while !sim.is_finished() {
            let r = *sim.readings();
            let t = sim.time().seconds_since(&start);
            records.push(PlantRecord {
                time_s: t,
                ph: Some(r.ph_s2.value),
                do_percent: Some(r.do_s2_percent.value),
                culture_temperature_c: r.culture_temperature_c.value,
                global_irradiance_w_m2: r.irradiance_w_m2.value,
                air_flow_l_min: r.air_flow_l_min.value,
                dilution_flow_l_min: r.dilution_flow_l_min.value,
                co2_flow_l_min: r.co2_flow_l_min.value,
            });
            weather.push(MeasuredSample {
                local_seconds_of_day: t,
                irradiance_w_m2: r.irradiance_w_m2.value.max(0.0),
                culture_temperature_c: r.culture_temperature_c.value,
            });
            sim.advance(60);
        }
        let final_alkalinity = sim.truth().charge_inventory_eq() / sim.truth().volume_m3();
        (records, weather, final_alkalinity)
    }

    #[test]
    fn the_check_day_starts_from_the_twins_estimate_of_the_plant_recorded() {
        let (records, weather, truth) = recorded_day(16.0);
        let params = PlantParams::default();
        let options = TwinOptions::from_params(&params);
        let date = NaiveDate::from_ymd_opt(2023, 4, 16).unwrap_or_default();
        let day = twin_day(
            &records,
            MeasuredDay::new(weather).unwrap_or_else(|e| panic!("{e}")),
            date,
            &params,
            &ActuatorConfig::default(),
            &options,
            9,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        // The default plant has 11 eq/m³; the twin finds the recorded plant's.
        let a = day.config.params.initial.alkalinity_eq_m3;
        assert!((a - truth).abs() < 1.5, "estimated {a} vs true {truth}");
        assert!(day.updates > 1000 && day.weather_samples == 1440, "{day:?}");
        // One day from local midnight of the date, under the measured day.
        let mut sim = Simulation::new(day.config.clone()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sim.time().local_date(), date);
        assert_eq!(sim.time().local_hour(), 0.0);
        sim.advance(13 * 3600);
        // The weather of the last step, sampled at its start (12:59:59).
        let noon = MeasuredDay::new(recorded_day(16.0).1)
            .unwrap_or_else(|e| panic!("{e}"))
            .at(13.0 * 3600.0 - 1.0)
            .0;
        assert!((sim.weather().global_irradiance_w_m2 - noon).abs() < 1e-9);
        assert!(noon > 100.0, "{noon}");
    }
}

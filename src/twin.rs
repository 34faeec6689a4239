//! The gate's check day on the plant's twin: what the controller recorded (the seven channels
//! of every tick) → sim-plant's twin ([`sim_plant::twin_day`]: an extended Kalman filter on the
//! culture's slow states) → one simulated day of the plant as the records show it now, under
//! the weather of their last day. The daemon feeds it the historian's ticks, the study the
//! ticks of its run: neither needs anything a plant does not record.
//!
//! A tick without a good reading of every input (irradiance, culture temperature, the three
//! flows) is left out (the twin bridges short gaps and restarts after long ones); pH and DO
//! may be missing (the tick then carries the inputs only).

use chrono::{Duration, NaiveDate};
use sim_plant::actuators::ActuatorConfig;
use sim_plant::assimilate::{AssimilateError, TwinOptions};
use sim_plant::estimate::PlantRecord;
use sim_plant::params::PlantParams;
use sim_plant::twin_day::{twin_day, TwinDay};
use sim_plant::weather::measured::{MeasuredDay, MeasuredDayError, MeasuredSample};

use crate::closed_loop::SimTick;
use crate::control::{Channel, PerChannel, Quality, TickTime};
use crate::historian::TickRecord;

/// Days of records the twin is run over by default (the newest).
pub const DEFAULT_TWIN_DAYS: u32 = 2;

/// Why no twin check day could be made.
#[derive(Debug, thiserror::Error)]
pub enum TwinError {
    /// No recorded tick has every input.
    #[error("twin: none of the {0} ticks recorded has a good reading of every input")]
    NoTicks(usize),
    /// The last day's weather is not usable.
    #[error("twin: the last day's weather: {0}")]
    Weather(#[from] MeasuredDayError),
    /// The twin could not be run.
    #[error("twin: {0}")]
    Twin(#[from] AssimilateError),
}

/// One recorded tick as the twin reads it: the time and every channel's good value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TwinTick {
    /// The tick's time.
    pub time: TickTime,
    /// Every channel's value when good.
    pub values: PerChannel<Option<f64>>,
}

impl TwinTick {
    /// A historian row (a failed read gives no values).
    pub fn of_record(record: &TickRecord) -> TwinTick {
        TwinTick {
            time: record.time,
            values: record
                .samples
                .map(|s| (s.quality == Quality::Good && s.value.is_finite()).then_some(s.value)),
        }
    }

    /// A tick of an in-process run: the measured pH, the other channels as the controller's
    /// observation holds them (the last good values).
    pub fn of_sim_tick(tick: &SimTick) -> TwinTick {
        let observation = &tick.decision.observation;
        TwinTick {
            time: tick.time,
            values: PerChannel::from_fn(|c| {
                let value = match c {
                    Channel::Ph => tick.measured_ph,
                    c => observation.channel(c).unwrap_or(f64::NAN),
                };
                value.is_finite().then_some(value)
            }),
        }
    }

    /// The twin's record, when every input is there.
    fn record(&self) -> Option<PlantRecord> {
        let v = &self.values;
        Some(PlantRecord {
            time_s: self.time.utc.timestamp_millis() as f64 / 1000.0,
            ph: v[Channel::Ph],
            do_percent: v[Channel::DissolvedOxygen],
            culture_temperature_c: v[Channel::CultureTemperature]?,
            global_irradiance_w_m2: v[Channel::Irradiance]?,
            air_flow_l_min: v[Channel::AirFlow]?,
            dilution_flow_l_min: v[Channel::DilutionFlow]?,
            co2_flow_l_min: v[Channel::Co2Flow]?,
        })
    }
}

/// What the check day is made of beyond the records.
#[derive(Clone, Debug, PartialEq)]
pub struct TwinSettings {
    /// The model's parameter set the twin corrects (its slow states are estimated; the rest,
    /// geometry, kinetics and gas exchange, is the model's).
    pub params: PlantParams,
    /// Days of the newest records the twin runs over.
    pub days: u32,
    /// Seed of the check day's sensor noise and PLC events.
    pub seed: u64,
}

/// The check day after `ticks` (time order): the twin over the last [`TwinSettings::days`] of
/// them, the weather of their last 24 h, on the local date after the last tick.
pub fn check_day(ticks: &[TwinTick], settings: &TwinSettings) -> Result<TwinDay, TwinError> {
    let Some(last) = ticks.iter().rev().find(|t| t.record().is_some()) else {
        return Err(TwinError::NoTicks(ticks.len()));
    };
    let since = |days: i64| last.time.utc - Duration::days(days);
    let window: Vec<&TwinTick> = ticks
        .iter()
        .filter(|t| {
            t.time.utc > since(i64::from(settings.days.max(1))) && t.time.utc <= last.time.utc
        })
        .collect();
    let records: Vec<PlantRecord> = window.iter().filter_map(|t| t.record()).collect();
    let weather = MeasuredDay::new(window.iter().filter(|t| t.time.utc > since(1)).filter_map(
        |t| {
            Some(MeasuredSample {
                local_seconds_of_day: t.time.local_seconds_of_day(),
                irradiance_w_m2: t.values[Channel::Irradiance]?.max(0.0),
                culture_temperature_c: t.values[Channel::CultureTemperature]?,
            })
        },
    ))?;
    let date: NaiveDate = last.time.local_date() + Duration::days(1);
    let options = TwinOptions::from_params(&settings.params);
    Ok(twin_day(
        &records,
        weather,
        date,
        &settings.params,
        &ActuatorConfig::default(),
        &options,
        settings.seed,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closed_loop::{self, PhInput};
    use crate::control::{ControlConfig, Controller};
    use crate::study::plants::Plant;

    /// A day of the PI on `plant`, as the twin reads it.
    fn pi_day(plant: &Plant) -> Vec<TwinTick> {
        let sim = plant
            .sim_config("april-15", 3)
            .unwrap_or_else(|e| panic!("{e}"));
        let mut controller =
            Controller::new(ControlConfig::default()).unwrap_or_else(|e| panic!("{e}"));
        closed_loop::run(sim, &mut controller, PhInput::LastSample)
            .unwrap_or_else(|e| panic!("{e}"))
            .ticks
            .iter()
            .map(TwinTick::of_sim_tick)
            .collect()
    }

    #[test]
    fn the_check_day_is_the_plant_controlled_not_the_nominal_model() {
        let settings = TwinSettings {
            params: PlantParams::default(),
            days: 2,
            seed: 19,
        };
        let nominal =
            check_day(&pi_day(&Plant::nominal()), &settings).unwrap_or_else(|e| panic!("{e}"));
        let low = Plant::variant("alkalinity-5").unwrap_or_else(|e| panic!("{e}"));
        let ticks = pi_day(&low);
        let day = check_day(&ticks, &settings).unwrap_or_else(|e| panic!("{e}"));
        let (a_nominal, a_low) = (
            nominal.config.params.initial.alkalinity_eq_m3,
            day.config.params.initial.alkalinity_eq_m3,
        );
        // The nominal model has 11 eq/m³, the variant 5: one day of the PI's records tells
        // them apart. The low buffer is read high from one day (7.1 ± 1.8 eq/m³: the twin
        // starts from the parameter set's 11 and learns A only from how the pH moves; the
        // filter on the DIC read 6.7, helped by the drift that the pH noise gave it).
        assert!((a_nominal - 11.0).abs() < 1.5, "nominal plant: {a_nominal}");
        assert!((a_low - 5.0).abs() < 2.5, "alkalinity-5 plant: {a_low}");
        assert!(
            a_nominal - a_low > 2.5,
            "nominal {a_nominal}, alkalinity-5 {a_low}"
        );
        assert_eq!(day.weather_samples, 8640);
        // The day after the records, on their measured weather.
        let last = ticks.last().map(|t| t.time.local_date());
        assert_eq!(
            Some(day.config.scenario.start_date),
            last.map(|d| d + Duration::days(1))
        );
        assert!(day.config.measured_weather.is_some());
        assert_eq!(day.config.seed, 19);
    }

    #[test]
    fn ticks_without_inputs_give_no_check_day_and_say_so() {
        let mut ticks = pi_day(&Plant::nominal());
        for t in &mut ticks {
            t.values[Channel::AirFlow] = None;
        }
        let e = check_day(
            &ticks,
            &TwinSettings {
                params: PlantParams::default(),
                days: 1,
                seed: 1,
            },
        )
        .map(|_| ())
        .unwrap_err()
        .to_string();
        assert_eq!(
            e,
            "twin: none of the 8640 ticks recorded has a good reading of every input"
        );
    }
}

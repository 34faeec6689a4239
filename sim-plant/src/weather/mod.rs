//! Weather and disturbance generator (spec §8).
//!
//! A [`WeatherSource`] gives the true weather the plant experiences at each instant: global
//! irradiance, air temperature, relative humidity, wind and the option‑A culture temperature.
//! Two kinds exist:
//! - [`synthetic::SyntheticWeather`]: solar geometry ([`solar`]), Ineichen clear sky
//!   ([`clearsky`]), a clear‑sky index process ([`clouds`]) following per‑day sky schedules
//!   ([`sky`]), and the daily shapes of air temperature, humidity, wind and culture temperature
//!   ([`climate`]);
//! - [`replay::ReplayWeather`]: measured one‑minute data interpolated to 1 s ([`replay`]);
//! - [`measured::MeasuredWeather`]: one day of what a controller records (irradiance, culture
//!   temperature), repeated ([`measured`]): a twin's check day.
//!
//! Invariants: sources are sampled with non‑decreasing times; random numbers are drawn from a
//! stream handed over at construction, at a rate that depends only on time (never on the
//! controller), so the same seed gives the same weather whatever the plant does.

pub mod clearsky;
pub mod climate;
pub mod clouds;
pub mod measured;
pub mod replay;
pub mod sky;
pub mod solar;
pub mod synthetic;

/// Weather and forcing at one instant, as the plant experiences it (true values, before sensors).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weather {
    /// G, true global horizontal irradiance (the pyranometer gain is a sensor matter).
    pub global_irradiance_w_m2: f64,
    /// Air temperature.
    pub air_temperature_c: f64,
    /// Relative humidity of the air.
    pub relative_humidity_percent: f64,
    /// Wind speed.
    pub wind_speed_m_s: f64,
    /// Option A forcing T_w(t) (§8.6); ignored when option B is used.
    pub culture_temperature_c: f64,
}

/// A source of weather samples.
pub trait WeatherSource: Send {
    /// Weather at `time`; called with non-decreasing times, normally every 1 s.
    fn sample(&mut self, time: &crate::clock::PlantTime) -> Weather;

    /// A copy in the same state: the copy gives the same samples from here on.
    fn boxed_clone(&self) -> Box<dyn WeatherSource>;
}

impl Clone for Box<dyn WeatherSource> {
    fn clone(&self) -> Self {
        self.boxed_clone()
    }
}

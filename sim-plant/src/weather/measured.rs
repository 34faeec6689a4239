//! One measured day of the weather a plant controller records (global irradiance and culture
//! temperature), repeated: the weather of a check day on the plant's twin
//! ([`crate::twin_day`]).
//!
//! Samples are keyed by local time of day (s since local midnight) and interpolated linearly,
//! wrapping around midnight, so the day can be replayed on any date. Air temperature, humidity
//! and wind are not recorded by the daemon: they are NaN, which the model reads as "none"
//! (air at the culture temperature, saturated, still: no evaporation or sensible exchange
//! beyond what the prescribed culture temperature already carries).

use std::sync::Arc;

use super::{Weather, WeatherSource};
use crate::clock::PlantTime;

/// The fewest samples of a measured day.
pub const MIN_SAMPLES: usize = 2;

/// One sample of a measured day.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredSample {
    /// Local time of day, s (0 ≤ t < 86 400).
    pub local_seconds_of_day: f64,
    /// Global irradiance, W m⁻².
    pub irradiance_w_m2: f64,
    /// Culture temperature, °C.
    pub culture_temperature_c: f64,
}

/// Why samples do not make a measured day.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MeasuredDayError {
    /// Too few samples.
    #[error("measured day: {0} usable samples, at least {MIN_SAMPLES} needed")]
    TooFew(usize),
}

/// A measured day: samples sorted by time of day, impossible ones dropped.
#[derive(Clone, Debug, PartialEq)]
pub struct MeasuredDay {
    samples: Vec<MeasuredSample>,
    dropped: usize,
}

impl MeasuredDay {
    /// The day of `samples` (any order); a sample outside the day or with a value outside the
    /// physical range (irradiance 0–1 500 W m⁻², culture temperature −5–60 °C, not finite) is
    /// dropped and counted.
    pub fn new(
        samples: impl IntoIterator<Item = MeasuredSample>,
    ) -> Result<Self, MeasuredDayError> {
        let mut kept = Vec::new();
        let mut dropped = 0;
        for s in samples {
            let ok = (0.0..86_400.0).contains(&s.local_seconds_of_day)
                && (0.0..=1500.0).contains(&s.irradiance_w_m2)
                && (-5.0..=60.0).contains(&s.culture_temperature_c);
            if ok {
                kept.push(s);
            } else {
                dropped += 1;
            }
        }
        if kept.len() < MIN_SAMPLES {
            return Err(MeasuredDayError::TooFew(kept.len()));
        }
        kept.sort_by(|a, b| a.local_seconds_of_day.total_cmp(&b.local_seconds_of_day));
        Ok(MeasuredDay {
            samples: kept,
            dropped,
        })
    }

    /// Samples kept.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Never true: a day has at least [`MIN_SAMPLES`].
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Samples dropped as impossible.
    pub fn dropped(&self) -> usize {
        self.dropped
    }

    /// Irradiance and culture temperature at `local_seconds_of_day`, interpolated between the
    /// neighbouring samples (across midnight between the last and the first).
    pub fn at(&self, local_seconds_of_day: f64) -> (f64, f64) {
        let t = local_seconds_of_day.rem_euclid(86_400.0);
        let s = &self.samples;
        let k = s.partition_point(|x| x.local_seconds_of_day <= t);
        let (a, b) = if k == 0 || k == s.len() {
            (s[s.len() - 1], s[0])
        } else {
            (s[k - 1], s[k])
        };
        let span = (b.local_seconds_of_day - a.local_seconds_of_day).rem_euclid(86_400.0);
        let into = (t - a.local_seconds_of_day).rem_euclid(86_400.0);
        let w = if span > 0.0 {
            (into / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (
            a.irradiance_w_m2 + w * (b.irradiance_w_m2 - a.irradiance_w_m2),
            a.culture_temperature_c + w * (b.culture_temperature_c - a.culture_temperature_c),
        )
    }
}

/// A [`WeatherSource`] that repeats a measured day.
#[derive(Clone, Debug)]
pub struct MeasuredWeather {
    day: Arc<MeasuredDay>,
}

impl MeasuredWeather {
    /// The weather of `day`, every day.
    pub fn new(day: Arc<MeasuredDay>) -> MeasuredWeather {
        MeasuredWeather { day }
    }
}

impl WeatherSource for MeasuredWeather {
    fn sample(&mut self, time: &PlantTime) -> Weather {
        let local = time.local();
        let seconds = f64::from(chrono::Timelike::num_seconds_from_midnight(&local))
            + f64::from(chrono::Timelike::nanosecond(&local)) * 1e-9;
        let (irradiance, culture) = self.day.at(seconds);
        Weather {
            global_irradiance_w_m2: irradiance,
            air_temperature_c: f64::NAN,
            relative_humidity_percent: f64::NAN,
            wind_speed_m_s: f64::NAN,
            culture_temperature_c: culture,
        }
    }

    fn boxed_clone(&self) -> Box<dyn WeatherSource> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, g: f64, c: f64) -> MeasuredSample {
        MeasuredSample {
            local_seconds_of_day: t,
            irradiance_w_m2: g,
            culture_temperature_c: c,
        }
    }

    #[test]
    fn samples_interpolate_by_time_of_day_and_wrap_at_midnight() {
        let day = MeasuredDay::new([
            sample(43_200.0, 800.0, 24.0),
            sample(21_600.0, 0.0, 18.0),
            sample(82_800.0, 0.0, 20.0),
            sample(1e300, 5.0, 20.0),
            sample(50_000.0, f64::NAN, 20.0),
        ])
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((day.len(), day.dropped()), (3, 2));
        assert_eq!(day.at(21_600.0), (0.0, 18.0));
        assert_eq!(day.at(32_400.0), (400.0, 21.0));
        assert_eq!(day.at(43_200.0 + 86_400.0), (800.0, 24.0));
        // From 23:00 (20 °C) to 06:00 the next morning (18 °C): 7 h, at 02:30 half-way.
        let (g, c) = day.at(9_000.0);
        assert_eq!(g, 0.0);
        assert!((c - 19.0).abs() < 1e-12, "{c}");
        assert!((day.at(84_600.0).1 - (20.0 - 2.0 * 1800.0 / 25_200.0)).abs() < 1e-12);
    }

    #[test]
    fn too_few_usable_samples_are_refused() {
        assert_eq!(
            MeasuredDay::new([sample(0.0, 10.0, 20.0), sample(10.0, -3.0, 20.0)]),
            Err(MeasuredDayError::TooFew(1))
        );
    }

    #[test]
    fn the_source_gives_the_day_at_the_local_time_and_no_air_weather() {
        let day = MeasuredDay::new([sample(0.0, 0.0, 20.0), sample(43_200.0, 1000.0, 26.0)])
            .unwrap_or_else(|e| panic!("{e}"));
        let mut w = MeasuredWeather::new(Arc::new(day));
        let date = chrono::NaiveDate::from_ymd_opt(2023, 5, 2).unwrap_or_default();
        let noon = PlantTime::local_midnight(date).plus_seconds(43_200.0);
        let at = w.sample(&noon);
        assert_eq!(at.global_irradiance_w_m2, 1000.0);
        assert_eq!(at.culture_temperature_c, 26.0);
        assert!(at.air_temperature_c.is_nan() && at.wind_speed_m_s.is_nan());
    }
}

//! The synthetic weather source: clear sky × cloud index, plus climate (spec §8.2–§8.6).
//!
//! Randomness: the caller hands over one `ChaCha8Rng` at construction; a 32‑byte key is taken
//! from it, and each local day draws from its own ChaCha stream derived from (key, date). Within
//! a day every sample draws a fixed number of normals (three for the clouds, two for the climate)
//! plus the cloud renewal events, which depend only on time. The weather on a date is therefore
//! a function of the seed and of time only; a state (OU values, current cloud spell) carries
//! over midnight so the series stays continuous.
//!
//! Days outside the plan use the nearest planned day's schedule (so the warm‑up day before the
//! start reuses the first day's schedule, and days after the end reuse the last one).
//!
//! Cost: solar geometry and clear sky are computed at every sample (a few trigonometric calls);
//! calendar work (DST offset, day of year, day plans) is cached and redone only at day changes.

use chrono::{Datelike, Duration, NaiveDate};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::clearsky::ClearSkyModel;
use super::climate::{ClimateParams, ClimateProcess, DayClimate};
use super::clouds::{CloudParams, CloudProcess};
use super::sky::{DaySchedule, SkyClass};
use super::{Weather, WeatherSource};
use crate::clock::{madrid_offset_hours, PlantTime};

const SECONDS_PER_DAY: f64 = 86_400.0;

/// Sky schedules for consecutive local days starting at `first_date`.
#[derive(Clone, Debug, PartialEq)]
pub struct SkyPlan {
    /// Local date of the first schedule.
    pub first_date: NaiveDate,
    /// One schedule per day (at least one).
    pub days: Vec<DaySchedule>,
}

impl SkyPlan {
    /// The schedule for `date`: the nearest planned day's one outside the plan; clear all day
    /// for an empty plan.
    pub fn schedule_for(&self, date: NaiveDate) -> DaySchedule {
        let offset = (date - self.first_date).num_days().max(0);
        let Some(last) = self.days.len().checked_sub(1) else {
            return DaySchedule::constant(SkyClass::Clear);
        };
        let index = usize::try_from(offset).unwrap_or(usize::MAX).min(last);
        self.days
            .get(index)
            .cloned()
            .unwrap_or_else(|| DaySchedule::constant(SkyClass::Clear))
    }
}

/// Everything the synthetic source needs besides the plan and the random stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SyntheticConfig {
    /// Site and Linke turbidity.
    pub clear_sky: ClearSkyModel,
    /// Cloud process parameters.
    pub clouds: CloudParams,
    /// Air temperature, humidity, wind and culture temperature.
    pub climate: ClimateParams,
}

impl Default for SyntheticConfig {
    fn default() -> SyntheticConfig {
        SyntheticConfig {
            clear_sky: ClearSkyModel::almeria(),
            clouds: CloudParams::default(),
            climate: ClimateParams::default(),
        }
    }
}

/// Diagnostics of the last sample (for tests and logs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkyState {
    /// Clear‑sky global irradiance G_cs.
    pub clear_sky_w_m2: f64,
    /// Clear‑sky index k (G = k·G_cs).
    pub clear_sky_index: f64,
    /// Sky class in force.
    pub class: SkyClass,
}

/// Calendar context of one local day, cached.
#[derive(Clone, Debug)]
struct DayContext {
    local_day_number: i64,
    schedule: DaySchedule,
    climate: [DayClimate; 3],
    rng: ChaCha8Rng,
}

/// Calendar context of one UTC day, cached.
#[derive(Clone, Copy, Debug)]
struct UtcDay {
    number: i64,
    day_of_year: f64,
    year_day_start: f64,
}

/// The synthetic weather generator.
#[derive(Clone)]
pub struct SyntheticWeather {
    config: SyntheticConfig,
    plan: SkyPlan,
    key: [u8; 32],
    clouds: CloudProcess,
    climate: ClimateProcess,
    last_time_s: Option<f64>,
    offset_valid: (f64, f64, f64),
    day: DayContext,
    utc_day: Option<UtcDay>,
    clear_sky_cache: ClearSkyCache,
    last: SkyState,
}

/// Clear‑sky irradiance at two consecutive grid instants, for linear interpolation.
#[derive(Clone, Copy, Debug)]
struct ClearSkyCache {
    step: i64,
    g0_w_m2: f64,
    g1_w_m2: f64,
}

/// Grid of the clear‑sky cache: G_cs is computed every 10 s and interpolated linearly in
/// between (error below 0.03 W m⁻², at sunrise; 1e‑4 W m⁻² elsewhere).
const CLEAR_SKY_STEP_S: f64 = 10.0;

fn epoch_date() -> NaiveDate {
    NaiveDate::default()
}

impl SyntheticWeather {
    /// A generator for `plan`, drawing its key from `rng`.
    pub fn new(config: SyntheticConfig, plan: SkyPlan, mut rng: ChaCha8Rng) -> SyntheticWeather {
        let mut key = [0u8; 32];
        rng.fill_bytes(&mut key);
        let mut init = ChaCha8Rng::from_seed(key);
        init.set_stream(u64::MAX);
        let clouds = CloudProcess::new(config.clouds, &mut init);
        let mut weather = SyntheticWeather {
            config,
            plan,
            key,
            clouds,
            climate: ClimateProcess::new(config.climate),
            last_time_s: None,
            offset_valid: (f64::INFINITY, f64::NEG_INFINITY, 0.0),
            day: DayContext {
                local_day_number: i64::MIN,
                schedule: DaySchedule::constant(SkyClass::Clear),
                climate: [DayClimate::new(&config.climate, epoch_date(), 0.0, 6.0, 1.0, 0.0); 3],
                rng: init,
            },
            utc_day: None,
            clear_sky_cache: ClearSkyCache {
                step: i64::MIN,
                g0_w_m2: 0.0,
                g1_w_m2: 0.0,
            },
            last: SkyState {
                clear_sky_w_m2: 0.0,
                clear_sky_index: 1.0,
                class: SkyClass::Clear,
            },
        };
        // A real day context replaces the placeholder at the first sample (its day number
        // never matches); build one now so the placeholder is never sampled.
        weather.day = weather.build_day(0, None);
        weather
    }

    /// The sky plan.
    pub fn plan(&self) -> &SkyPlan {
        &self.plan
    }

    /// Clear sky, cloud index and class at the last sample.
    pub fn sky_state(&self) -> SkyState {
        self.last
    }

    /// The random stream of a date and a purpose (0 = processes, 1 = day plan).
    fn stream(&self, date: NaiveDate, purpose: u64) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::from_seed(self.key);
        // Days since 1970 shifted to be positive for any representable date, times 2 purposes.
        let day = (date - epoch_date()).num_days() + (1 << 40);
        rng.set_stream((day as u64) * 2 + purpose);
        rng
    }

    /// Day plan (sunrise, air temperature extremes) of a local date: a pure function of the key.
    fn day_climate(&self, date: NaiveDate) -> DayClimate {
        let model = &self.config.clear_sky;
        let doy = date.ordinal();
        let offset_h = f64::from(PlantTime::local_midnight(date).utc_offset_hours());
        let (sunrise_utc, sunset_utc) = model
            .geometry()
            .sunrise_sunset_utc_hours(doy)
            .unwrap_or((6.0, 18.0));
        let schedule = self.plan.schedule_for(date);
        // Daylight mean of the nominal k of the scheduled classes, weighted by G_cs.
        let (mut weighted, mut total) = (0.0, 0.0);
        let steps = 96;
        for i in 0..steps {
            let utc_h =
                sunrise_utc + (sunset_utc - sunrise_utc) * (f64::from(i) + 0.5) / f64::from(steps);
            let g = model.global_w_m2(f64::from(doy), utc_h);
            let class = schedule.class_at((utc_h + offset_h).rem_euclid(24.0));
            weighted += g * self.config.clouds.nominal_mean_k(class);
            total += g;
        }
        let mean_k = if total > 0.0 { weighted / total } else { 1.0 };
        let offset_c = DayClimate::draw_offset_c(&self.config.climate, &mut self.stream(date, 1));
        let year_day = f64::from(doy) - 1.0 + 0.5;
        DayClimate::new(
            &self.config.climate,
            date,
            year_day,
            sunrise_utc + offset_h,
            mean_k,
            offset_c,
        )
    }

    /// Context of a local day, reusing the previous day's plans when moving on by one day.
    fn build_day(&self, local_day_number: i64, previous: Option<&DayContext>) -> DayContext {
        let date = epoch_date() + Duration::days(local_day_number);
        let climate = match previous {
            Some(d) if d.local_day_number + 1 == local_day_number => [
                d.climate[1],
                d.climate[2],
                self.day_climate(date + Duration::days(1)),
            ],
            _ => [
                self.day_climate(date - Duration::days(1)),
                self.day_climate(date),
                self.day_climate(date + Duration::days(1)),
            ],
        };
        DayContext {
            local_day_number,
            schedule: self.plan.schedule_for(date),
            climate,
            rng: self.stream(date, 0),
        }
    }

    fn utc_offset_h(&mut self, time: &PlantTime, t_s: f64) -> f64 {
        let (from, to, offset) = self.offset_valid;
        if t_s >= from && t_s < to {
            return offset;
        }
        // Valid until the next whole UTC hour boundary that could be a transition: cache for the
        // rest of the UTC day (transitions happen at 01:00 UTC, so split the day there).
        let day_start = (t_s / SECONDS_PER_DAY).floor() * SECONDS_PER_DAY;
        let transition = day_start + 3600.0;
        let (from, to) = if t_s < transition {
            (day_start, transition)
        } else {
            (transition, day_start + SECONDS_PER_DAY)
        };
        let offset = f64::from(madrid_offset_hours(&time.utc));
        self.offset_valid = (from, to, offset);
        offset
    }

    /// G_cs at `t_s`, interpolated on the [`CLEAR_SKY_STEP_S`] grid.
    fn clear_sky_w_m2(&mut self, utc: &UtcDay, t_s: f64) -> f64 {
        let step = (t_s / CLEAR_SKY_STEP_S).floor() as i64;
        let cache = self.clear_sky_cache;
        let g_at = |s: i64| {
            // Hours since 00:00 UTC of `utc` (may reach 24: γ is continuous).
            let h = (s as f64 * CLEAR_SKY_STEP_S - utc.number as f64 * SECONDS_PER_DAY) / 3600.0;
            self.config.clear_sky.global_w_m2(utc.day_of_year, h)
        };
        if step != cache.step {
            let g0_w_m2 = if cache.step.checked_add(1) == Some(step) {
                cache.g1_w_m2
            } else {
                g_at(step)
            };
            self.clear_sky_cache = ClearSkyCache {
                step,
                g0_w_m2,
                g1_w_m2: g_at(step + 1),
            };
        }
        let c = &self.clear_sky_cache;
        let w = (t_s - step as f64 * CLEAR_SKY_STEP_S) / CLEAR_SKY_STEP_S;
        c.g0_w_m2 + w * (c.g1_w_m2 - c.g0_w_m2)
    }

    fn utc_day(&mut self, time: &PlantTime, t_s: f64) -> UtcDay {
        let number = (t_s / SECONDS_PER_DAY).floor() as i64;
        match self.utc_day {
            Some(d) if d.number == number => d,
            _ => {
                let day_of_year = f64::from(time.day_of_year());
                let d = UtcDay {
                    number,
                    day_of_year,
                    year_day_start: day_of_year - 1.0,
                };
                self.utc_day = Some(d);
                d
            }
        }
    }
}

impl WeatherSource for SyntheticWeather {
    fn sample(&mut self, time: &PlantTime) -> Weather {
        let t_s = time.unix_seconds();
        let dt_s = self.last_time_s.map_or(1.0, |last| (t_s - last).max(0.0));
        self.last_time_s = Some(t_s);
        let offset_h = self.utc_offset_h(time, t_s);
        let local_s = t_s + offset_h * 3600.0;
        let local_day_number = (local_s / SECONDS_PER_DAY).floor() as i64;
        let local_hour = (local_s - local_day_number as f64 * SECONDS_PER_DAY) / 3600.0;
        if self.day.local_day_number != local_day_number {
            self.day = self.build_day(local_day_number, Some(&self.day));
        }
        let utc = self.utc_day(time, t_s);
        let utc_hour = (t_s - utc.number as f64 * SECONDS_PER_DAY) / 3600.0;
        let clear_sky_w_m2 = self.clear_sky_w_m2(&utc, t_s);
        let year_day = utc.year_day_start + utc_hour / 24.0;
        let day = &mut self.day;
        let class = day.schedule.class_at(local_hour);
        let k = self.clouds.advance(dt_s, class, &mut day.rng);
        let climate = self
            .climate
            .advance(dt_s, &day.climate, local_hour, year_day, &mut day.rng);
        self.last = SkyState {
            clear_sky_w_m2,
            clear_sky_index: k,
            class,
        };
        Weather {
            global_irradiance_w_m2: k * clear_sky_w_m2,
            air_temperature_c: climate.air_temperature_c,
            relative_humidity_percent: climate.relative_humidity_percent,
            wind_speed_m_s: climate.wind_speed_m_s,
            culture_temperature_c: climate.culture_temperature_c,
        }
    }

    fn boxed_clone(&self) -> Box<dyn WeatherSource> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::weather::sky::SkyClass::{Broken, Clear, Overcast};

    fn source(days: Vec<DaySchedule>, seed: u64) -> SyntheticWeather {
        let plan = SkyPlan {
            first_date: NaiveDate::from_ymd_opt(2023, 11, 15).unwrap(),
            days,
        };
        SyntheticWeather::new(
            SyntheticConfig::default(),
            plan,
            ChaCha8Rng::seed_from_u64(seed),
        )
    }

    /// Samples every second for `days` days from local midnight of 15 Nov 2023 − `before` days.
    fn run(src: &mut SyntheticWeather, before: i64, days: u32) -> Vec<(Weather, SkyState, f64)> {
        let date = NaiveDate::from_ymd_opt(2023, 11, 15).unwrap() - Duration::days(before);
        let mut t = PlantTime::local_midnight(date);
        (0..days * 86_400)
            .map(|_| {
                let w = src.sample(&t);
                let h = t.local_hour();
                t.advance(1.0);
                (w, src.sky_state(), h)
            })
            .collect()
    }

    #[test]
    fn same_seed_same_series_different_seed_different() {
        let days = vec![DaySchedule::constant(Broken)];
        let a = run(&mut source(days.clone(), 1), 0, 1);
        let b = run(&mut source(days.clone(), 1), 0, 1);
        let c = run(&mut source(days, 2), 0, 1);
        assert!(a == b);
        let differing = a.iter().zip(&c).filter(|(x, y)| x.0 != y.0).count();
        assert!(differing > 80_000, "only {differing} samples differ");
    }

    #[test]
    fn schedule_drives_the_sky_and_physical_bounds_hold() {
        let november = DaySchedule::new(Overcast, &[(11.0, Broken), (14.0, Clear)]).unwrap();
        let series = run(&mut source(vec![november], 9), 0, 1);
        let mean_k = |from: f64, to: f64| {
            let v: Vec<f64> = series
                .iter()
                .filter(|(_, s, h)| *h >= from && *h < to && s.clear_sky_w_m2 > 100.0)
                .map(|(_, s, _)| s.clear_sky_index)
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        assert!(
            (mean_k(9.0, 11.0) - 0.3).abs() < 0.1,
            "overcast {}",
            mean_k(9.0, 11.0)
        );
        assert!(
            (mean_k(14.5, 16.0) - 1.0).abs() < 0.02,
            "clear {}",
            mean_k(14.5, 16.0)
        );
        for (w, s, h) in &series {
            assert!(w.global_irradiance_w_m2 >= 0.0);
            assert!(w.global_irradiance_w_m2 <= 1.4 * s.clear_sky_w_m2 + 1e-9);
            assert!((10.0..=95.0).contains(&w.relative_humidity_percent));
            assert!(w.wind_speed_m_s >= 0.0);
            assert!((0.0..50.0).contains(&w.air_temperature_c));
            assert!((5.0..30.0).contains(&w.culture_temperature_c), "T_w at {h}");
            if s.clear_sky_w_m2 == 0.0 {
                assert_eq!(w.global_irradiance_w_m2, 0.0);
            }
        }
    }

    #[test]
    fn clear_day_energy_and_continuity_across_midnight() {
        let series = run(&mut source(vec![DaySchedule::constant(Clear)], 3), 1, 2);
        // Second day (15 Nov, clear): close to the §8.3 daily G_cs of 3.47 kWh/m².
        let energy: f64 = series[86_400..]
            .iter()
            .map(|(w, _, _)| w.global_irradiance_w_m2)
            .sum::<f64>()
            / 3.6e6;
        assert!((energy - 3.47).abs() < 0.05, "daily {energy}");
        // No jumps at local midnight between the two days.
        let (a, b) = (series[86_399].0, series[86_400].0);
        assert!((a.air_temperature_c - b.air_temperature_c).abs() < 0.01);
        assert!((a.relative_humidity_percent - b.relative_humidity_percent).abs() < 1.0);
        assert!((a.culture_temperature_c - b.culture_temperature_c).abs() < 0.01);
    }

    #[test]
    fn day_before_the_plan_reuses_the_first_schedule() {
        let plan = SkyPlan {
            first_date: NaiveDate::from_ymd_opt(2023, 4, 14).unwrap(),
            days: vec![
                DaySchedule::constant(Overcast),
                DaySchedule::constant(Clear),
            ],
        };
        let d = |m, day| NaiveDate::from_ymd_opt(2023, m, day).unwrap();
        assert_eq!(plan.schedule_for(d(4, 13)).class_at(12.0), Overcast);
        assert_eq!(plan.schedule_for(d(4, 14)).class_at(12.0), Overcast);
        assert_eq!(plan.schedule_for(d(4, 15)).class_at(12.0), Clear);
        assert_eq!(plan.schedule_for(d(4, 20)).class_at(12.0), Clear);
    }

    /// CPU time of this thread in seconds (Linux), wall time elsewhere: the cores are shared.
    fn thread_seconds(wall: &std::time::Instant) -> f64 {
        std::fs::read_to_string("/proc/thread-self/schedstat")
            .ok()
            .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
            .map_or_else(|| wall.elapsed().as_secs_f64(), |ns| ns * 1e-9)
    }

    #[test]
    fn sampling_cost_per_second() {
        let mut src = source(vec![DaySchedule::new(Clear, &[(12.0, Broken)]).unwrap()], 5);
        let mut t = PlantTime::local_midnight(NaiveDate::from_ymd_opt(2023, 4, 15).unwrap());
        let wall = std::time::Instant::now();
        let started = thread_seconds(&wall);
        let mut energy = 0.0;
        for _ in 0..3 * 86_400 {
            energy += src.sample(&t).global_irradiance_w_m2;
            t.advance(1.0);
        }
        let per_sample_us = (thread_seconds(&wall) - started) / (3.0 * 86_400.0) * 1e6;
        eprintln!("synthetic weather: {per_sample_us:.3} µs per sample (thread CPU time)");
        assert!(energy.is_finite() && energy > 0.0);
        // The budget is 0.3 µs in release builds; allow twice that for noisy shared machines.
        #[cfg(not(debug_assertions))]
        assert!(per_sample_us < 0.6, "{per_sample_us} µs per sample");
    }
}

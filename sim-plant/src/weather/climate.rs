//! Air temperature, humidity, wind (spec §8.5) and the option‑A culture temperature (§8.6).
//!
//! - T_air: minimum at sunrise, maximum at 15:00 local time; a quarter sine from T_min to T_max,
//!   then an exponential decay (τ 4 h) that reaches the next day's T_min at the next sunrise
//!   (normalised so the curve is continuous). Daily extremes come from monthly normals
//!   (interpolated between mid‑months), a random day‑to‑day offset, and a cloudy‑day drop of the
//!   maximum of `cloudy_max_drop_c`·(1 − k̄).
//! - RH = clamp(RH̄ − 1.5·(T_air − T̄_air) + OU(3 %, 1800 s), 10, 95) %, T̄_air the normal mean.
//! - Wind: 1.2 m/s at night, 3.2 m/s from 12 to 19 h, raised‑cosine transitions of 2 h, plus
//!   OU gusts (σ 0.8 m/s, τ 60 s), clamped at ≥ 0.
//! - Culture temperature, option A: T̄_w + ΔT_w·sin(2π·(t_local − 10 h)/24), monthly normals.
//!
//! Invariant: [`ClimateProcess::advance`] draws exactly two standard normals per call.

use chrono::NaiveDate;
use rand::Rng;
use rand_distr::StandardNormal;

use super::clearsky::interpolate_monthly;
use super::clouds::OrnsteinUhlenbeck;
use rand::RngExt;

/// Monthly climatology of the site (January first) [A: approximate Almería normals; April, June
/// and November as in §8.5; culture temperatures as in §8.6, July from the data].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MonthlyNormals {
    /// Mean daily minimum air temperature.
    pub air_min_c: [f64; 12],
    /// Mean daily maximum air temperature.
    pub air_max_c: [f64; 12],
    /// Mean culture temperature T̄_w.
    pub culture_mean_c: [f64; 12],
    /// Amplitude ΔT_w of the daily culture temperature sine.
    pub culture_amplitude_c: [f64; 12],
}

impl MonthlyNormals {
    /// Almería.
    pub const ALMERIA: MonthlyNormals = MonthlyNormals {
        air_min_c: [
            8.3, 9.1, 10.8, 12.5, 15.3, 18.5, 21.9, 22.6, 20.3, 16.6, 11.5, 9.9,
        ],
        air_max_c: [
            16.9, 17.5, 19.5, 21.5, 23.8, 27.5, 30.5, 31.1, 28.7, 24.9, 19.5, 18.0,
        ],
        culture_mean_c: [
            12.0, 13.0, 16.5, 21.0, 23.0, 25.0, 25.5, 25.5, 23.5, 19.0, 15.0, 12.5,
        ],
        culture_amplitude_c: [3.0, 3.5, 4.5, 5.0, 5.5, 6.0, 6.5, 6.5, 5.5, 5.0, 4.0, 3.0],
    };
}

/// Parameters of the air temperature, humidity, wind and culture temperature shapes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClimateParams {
    /// Monthly normals.
    pub normals: MonthlyNormals,
    /// Standard deviation of the random day‑to‑day offset of T_min and T_max.
    pub day_to_day_sigma_c: f64,
    /// Drop of T_max on a fully overcast day (scaled by 1 − k̄).
    pub cloudy_max_drop_c: f64,
    /// Local hour of the air temperature maximum.
    pub max_local_hour: f64,
    /// Decay time after the maximum.
    pub decay_tau_h: f64,
    /// Mean relative humidity RH̄.
    pub humidity_mean_percent: f64,
    /// RH change per °C of T_air above its mean.
    pub humidity_per_c: f64,
    /// RH OU σ.
    pub humidity_sigma_percent: f64,
    /// RH OU τ.
    pub humidity_tau_s: f64,
    /// RH clamp, low end.
    pub humidity_min_percent: f64,
    /// RH clamp, high end.
    pub humidity_max_percent: f64,
    /// Mean night wind.
    pub wind_night_m_s: f64,
    /// Mean afternoon wind.
    pub wind_day_m_s: f64,
    /// Local hours over which the wind rises (start, end).
    pub wind_rise_local_h: (f64, f64),
    /// Local hours over which the wind falls (start, end).
    pub wind_fall_local_h: (f64, f64),
    /// Gust OU σ.
    pub gust_sigma_m_s: f64,
    /// Gust OU τ.
    pub gust_tau_s: f64,
}

impl Default for ClimateParams {
    fn default() -> ClimateParams {
        ClimateParams {
            normals: MonthlyNormals::ALMERIA,
            day_to_day_sigma_c: 1.0,
            cloudy_max_drop_c: 2.0,
            max_local_hour: 15.0,
            decay_tau_h: 4.0,
            humidity_mean_percent: 60.0,
            humidity_per_c: 1.5,
            humidity_sigma_percent: 3.0,
            humidity_tau_s: 1800.0,
            humidity_min_percent: 10.0,
            humidity_max_percent: 95.0,
            wind_night_m_s: 1.2,
            wind_day_m_s: 3.2,
            wind_rise_local_h: (10.0, 12.0),
            wind_fall_local_h: (19.0, 21.0),
            gust_sigma_m_s: 0.8,
            gust_tau_s: 60.0,
        }
    }
}

/// What the air temperature curve needs to know about one local day.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DayClimate {
    /// The local date.
    pub date: NaiveDate,
    /// Local hour of sunrise.
    pub sunrise_local_h: f64,
    /// Daily minimum air temperature (at sunrise).
    pub air_min_c: f64,
    /// Daily maximum air temperature (at `max_local_hour`).
    pub air_max_c: f64,
}

impl DayClimate {
    /// Extremes for a day: normals at `year_day` (days since 1 January, at local noon), plus the
    /// random offset `offset_c` (added to both), minus the cloudy‑day drop for mean index `mean_k`.
    pub fn new(
        params: &ClimateParams,
        date: NaiveDate,
        year_day: f64,
        sunrise_local_h: f64,
        mean_k: f64,
        offset_c: f64,
    ) -> DayClimate {
        let n = &params.normals;
        let air_min_c = interpolate_monthly(&n.air_min_c, year_day) + offset_c;
        let drop = params.cloudy_max_drop_c * (1.0 - mean_k).clamp(0.0, 1.0);
        let air_max_c =
            (interpolate_monthly(&n.air_max_c, year_day) + offset_c - drop).max(air_min_c + 1.0);
        DayClimate {
            date,
            sunrise_local_h,
            air_min_c,
            air_max_c,
        }
    }

    /// Draw the day‑to‑day offset (one standard normal from the day's own stream).
    pub fn draw_offset_c(params: &ClimateParams, rng: &mut impl Rng) -> f64 {
        let xi: f64 = rng.sample(StandardNormal);
        params.day_to_day_sigma_c * xi
    }
}

/// Normalised exponential decay from `from` (Δ = 0) to `to` (Δ = span), time constant `tau`.
fn decay(from: f64, to: f64, elapsed_h: f64, span_h: f64, tau_h: f64) -> f64 {
    let tail = (-span_h / tau_h).exp();
    let w = ((-elapsed_h / tau_h).exp() - tail) / (1.0 - tail);
    to + (from - to) * w
}

/// Air temperature at `local_hour` of `today`, between the neighbouring days.
pub fn air_temperature_c(
    params: &ClimateParams,
    yesterday: &DayClimate,
    today: &DayClimate,
    tomorrow: &DayClimate,
    local_hour: f64,
) -> f64 {
    let peak = params.max_local_hour;
    let sunrise = today.sunrise_local_h.min(peak - 1.0);
    if local_hour < sunrise {
        let span = 24.0 - peak + sunrise;
        decay(
            yesterday.air_max_c,
            today.air_min_c,
            local_hour + 24.0 - peak,
            span,
            params.decay_tau_h,
        )
    } else if local_hour < peak {
        let phase = std::f64::consts::FRAC_PI_2 * (local_hour - sunrise) / (peak - sunrise);
        today.air_min_c + (today.air_max_c - today.air_min_c) * phase.sin()
    } else {
        let span = 24.0 - peak + tomorrow.sunrise_local_h.min(peak - 1.0);
        decay(
            today.air_max_c,
            tomorrow.air_min_c,
            local_hour - peak,
            span,
            params.decay_tau_h,
        )
    }
}

/// Mean wind (without gusts) at `local_hour`.
pub fn mean_wind_m_s(params: &ClimateParams, local_hour: f64) -> f64 {
    let ramp = |h: f64, (a, b): (f64, f64)| {
        if h <= a {
            0.0
        } else if h >= b {
            1.0
        } else {
            0.5 - 0.5 * (std::f64::consts::PI * (h - a) / (b - a)).cos()
        }
    };
    let up = ramp(local_hour, params.wind_rise_local_h);
    let down = ramp(local_hour, params.wind_fall_local_h);
    params.wind_night_m_s + (params.wind_day_m_s - params.wind_night_m_s) * (up - down).max(0.0)
}

/// Option‑A culture temperature at `year_day` (continuous days since 1 January) and local hour.
pub fn culture_temperature_c(params: &ClimateParams, year_day: f64, local_hour: f64) -> f64 {
    let n = &params.normals;
    let mean = interpolate_monthly(&n.culture_mean_c, year_day);
    let amplitude = interpolate_monthly(&n.culture_amplitude_c, year_day);
    culture_sine_c(mean, amplitude, local_hour)
}

fn culture_sine_c(mean_c: f64, amplitude_c: f64, local_hour: f64) -> f64 {
    mean_c + amplitude_c * (2.0 * std::f64::consts::PI * (local_hour - 10.0) / 24.0).sin()
}

/// The slowly varying normals (mean air temperature, culture mean and amplitude) at both ends of
/// one whole year day, so that samples within it interpolate linearly. The monthly interpolation
/// is itself linear between mid‑months, so this is exact except on the day holding a mid‑month
/// kink, where the error is below 1e‑3 °C.
#[derive(Clone, Copy, Debug, PartialEq)]
struct NormalsCache {
    day: f64,
    start: [f64; 3],
    end: [f64; 3],
}

impl NormalsCache {
    fn values(n: &MonthlyNormals, year_day: f64) -> [f64; 3] {
        [
            0.5 * (interpolate_monthly(&n.air_min_c, year_day)
                + interpolate_monthly(&n.air_max_c, year_day)),
            interpolate_monthly(&n.culture_mean_c, year_day),
            interpolate_monthly(&n.culture_amplitude_c, year_day),
        ]
    }

    fn at(&mut self, n: &MonthlyNormals, year_day: f64) -> [f64; 3] {
        let day = year_day.floor();
        if day != self.day {
            *self = NormalsCache {
                day,
                start: NormalsCache::values(n, day),
                end: NormalsCache::values(n, day + 1.0),
            };
        }
        let w = year_day - day;
        let mut out = [0.0; 3];
        for ((o, a), b) in out.iter_mut().zip(self.start).zip(self.end) {
            *o = a + w * (b - a);
        }
        out
    }
}

/// Stochastic part of the climate: humidity and gust OU processes.
#[derive(Clone, Debug, PartialEq)]
pub struct ClimateProcess {
    params: ClimateParams,
    humidity_noise: OrnsteinUhlenbeck,
    gust: OrnsteinUhlenbeck,
    normals: NormalsCache,
}

/// Climate variables at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClimateSample {
    /// Air temperature.
    pub air_temperature_c: f64,
    /// Relative humidity.
    pub relative_humidity_percent: f64,
    /// Wind speed.
    pub wind_speed_m_s: f64,
    /// Option‑A culture temperature.
    pub culture_temperature_c: f64,
}

impl ClimateProcess {
    /// Processes at their means.
    pub fn new(params: ClimateParams) -> ClimateProcess {
        ClimateProcess {
            params,
            humidity_noise: OrnsteinUhlenbeck::new(
                params.humidity_sigma_percent,
                params.humidity_tau_s,
            ),
            gust: OrnsteinUhlenbeck::new(params.gust_sigma_m_s, params.gust_tau_s),
            normals: NormalsCache {
                day: f64::NAN,
                start: [0.0; 3],
                end: [0.0; 3],
            },
        }
    }

    /// The parameters.
    pub fn params(&self) -> &ClimateParams {
        &self.params
    }

    /// Advance by `dt_s` and give the climate at `local_hour` of `days[1]` (days = yesterday,
    /// today, tomorrow); `year_day` is the continuous time in days since 1 January.
    pub fn advance(
        &mut self,
        dt_s: f64,
        days: &[DayClimate; 3],
        local_hour: f64,
        year_day: f64,
        rng: &mut impl Rng,
    ) -> ClimateSample {
        let [mean_air, culture_mean, culture_amplitude] =
            self.normals.at(&self.params.normals, year_day);
        let p = &self.params;
        let xi_humidity: f64 = rng.sample(StandardNormal);
        let xi_gust: f64 = rng.sample(StandardNormal);
        let humidity_noise = self.humidity_noise.step(dt_s, xi_humidity);
        let gust = self.gust.step(dt_s, xi_gust);
        let air = air_temperature_c(p, &days[0], &days[1], &days[2], local_hour);
        let humidity = (p.humidity_mean_percent - p.humidity_per_c * (air - mean_air)
            + humidity_noise)
            .clamp(p.humidity_min_percent, p.humidity_max_percent);
        ClimateSample {
            air_temperature_c: air,
            relative_humidity_percent: humidity,
            wind_speed_m_s: (mean_wind_m_s(p, local_hour) + gust).max(0.0),
            culture_temperature_c: culture_sine_c(culture_mean, culture_amplitude, local_hour),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    fn day(d: u32, sunrise: f64, min: f64, max: f64) -> DayClimate {
        DayClimate {
            date: NaiveDate::from_ymd_opt(2023, 4, d).unwrap(),
            sunrise_local_h: sunrise,
            air_min_c: min,
            air_max_c: max,
        }
    }

    #[test]
    fn air_temperature_extremes_and_continuity() {
        let p = ClimateParams::default();
        let (y, t, n) = (
            day(14, 7.7, 11.0, 22.0),
            day(15, 7.7, 12.5, 21.5),
            day(16, 7.6, 13.0, 20.0),
        );
        let at = |h: f64| air_temperature_c(&p, &y, &t, &n, h);
        assert!((at(7.7) - 12.5).abs() < 1e-9);
        assert!((at(15.0) - 21.5).abs() < 1e-9);
        // Continuity at sunrise, at the peak and at midnight (from the previous day's curve).
        for h in [7.7, 15.0] {
            assert!((at(h - 1e-6) - at(h + 1e-6)).abs() < 1e-4, "hour {h}");
        }
        let evening_yesterday =
            air_temperature_c(&p, &day(13, 7.7, 10.0, 20.0), &y, &t, 24.0 - 1e-9);
        assert!((evening_yesterday - at(0.0)).abs() < 1e-6);
        // Minimum of the day at sunrise, maximum at 15:00.
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for i in 0..1440 {
            let v = at(f64::from(i) / 60.0);
            lo = lo.min(v);
            hi = hi.max(v);
        }
        assert!(
            (lo - 12.5).abs() < 0.01 && (hi - 21.5).abs() < 1e-9,
            "{lo} {hi}"
        );
    }

    #[test]
    fn wind_mean_shape() {
        let p = ClimateParams::default();
        let table = [
            (3.0, 1.2),
            (11.0, 2.2),
            (12.0, 3.2),
            (16.0, 3.2),
            (19.0, 3.2),
            (20.0, 2.2),
            (23.0, 1.2),
        ];
        for (h, expected) in table {
            assert!((mean_wind_m_s(&p, h) - expected).abs() < 1e-9, "hour {h}");
        }
    }

    #[test]
    fn cached_normals_match_the_direct_interpolation() {
        let p = ClimateParams::default();
        let d = day(15, 7.7, 12.5, 21.5);
        let mut process = ClimateProcess::new(p);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        for i in 0..2000 {
            let year_day = 100.0 + f64::from(i) * 0.0123;
            let h = (year_day.fract()) * 24.0;
            let s = process.advance(1.0, &[d, d, d], h, year_day, &mut rng);
            let direct = culture_temperature_c(&p, year_day, h);
            assert!(
                (s.culture_temperature_c - direct).abs() < 1e-3,
                "day {year_day}"
            );
        }
    }

    #[test]
    fn culture_temperature_follows_monthly_normals() {
        let p = ClimateParams::default();
        // Mid‑April (year day 105): 21 ± 5 °C, max at 16 h, min at 04 h.
        assert!((culture_temperature_c(&p, 105.0, 16.0) - 26.0).abs() < 1e-9);
        assert!((culture_temperature_c(&p, 105.0, 4.0) - 16.0).abs() < 1e-9);
        // Mid‑November (year day 304 + 15 = 319): 15 ± 4 °C.
        assert!((culture_temperature_c(&p, 319.0, 16.0) - 19.0).abs() < 1e-9);
    }
}

//! Field instrument models (§9): first-order lag, gain, random-walk drift, white noise, paddle
//! ripple, dead band (flow meters read 0 below their minimum), range clamp and quantisation, plus
//! fault hooks (offset step, frozen value, bad quality, forced NaN/out-of-range value).
//!
//! Invariants: every sensor owns two random streams, noise ([`Stream::Sensor`]) and drift
//! ([`Stream::SensorDrift`]); per sample it draws exactly one standard-normal number from each
//! stream whose effect is enabled (σ > 0), whatever the value, the plant or the fault state, so
//! the noise sequence of an instrument is identical across controllers, plant parameters and
//! faults, and enabling drift does not change the noise. Faults act after the instrument model
//! and never change the lag, drift or noise state.

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::rng::{RngStreams, Stream};

/// Errors of sensor configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SensorError {
    /// A sensor parameter is out of its valid range.
    #[error("parameter sensors.{channel}.{field}: value {value} {reason}")]
    InvalidSpec {
        /// The instrument (TOML key).
        channel: &'static str,
        /// The parameter.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// Why it is rejected.
        reason: &'static str,
    },
}

/// One reading of one instrument.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// The value the instrument shows (engineering units of the signal).
    pub value: f64,
    /// `false`: bad quality (sensor fault flag).
    pub good: bool,
}

impl Measurement {
    /// A good-quality reading of `value`.
    pub fn good(value: f64) -> Measurement {
        Measurement { value, good: true }
    }

    /// The value if the reading is good and finite.
    pub fn usable(&self) -> Option<f64> {
        (self.good && self.value.is_finite()).then_some(self.value)
    }
}

/// One reading of every field instrument (1 s samples): what OPC UA serves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Readings {
    /// pH just after the sump (S1).
    pub ph_s1: Measurement,
    /// pH at the controlled point (S2).
    pub ph_s2: Measurement,
    /// Dissolved oxygen at S1, % of air saturation.
    pub do_s1_percent: Measurement,
    /// Dissolved oxygen at S2, % of air saturation.
    pub do_s2_percent: Measurement,
    /// Culture temperature, °C.
    pub culture_temperature_c: Measurement,
    /// Global irradiance (pyranometer), W/m².
    pub irradiance_w_m2: Measurement,
    /// Air flow meter, L/min.
    pub air_flow_l_min: Measurement,
    /// Dilution (make-up) flow, L/min.
    pub dilution_flow_l_min: Measurement,
    /// CO2 mass-flow meter, L/min.
    pub co2_flow_l_min: Measurement,
    /// Culture depth (level sensor), m.
    pub depth_m: Measurement,
    /// Air temperature, °C.
    pub air_temperature_c: Measurement,
    /// Relative humidity, %.
    pub relative_humidity_percent: Measurement,
    /// Wind speed, m/s.
    pub wind_speed_m_s: Measurement,
}

/// The true values the instruments look at, one per [`Channel`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrueSignals {
    /// True pH at S1.
    pub ph_s1: f64,
    /// True pH at S2.
    pub ph_s2: f64,
    /// True DO at S1, % sat.
    pub do_s1_percent: f64,
    /// True DO at S2, % sat.
    pub do_s2_percent: f64,
    /// True culture temperature, °C.
    pub culture_temperature_c: f64,
    /// True global irradiance, W/m².
    pub irradiance_w_m2: f64,
    /// Air flow at the meter, L/min.
    pub air_flow_l_min: f64,
    /// Dilution flow, L/min.
    pub dilution_flow_l_min: f64,
    /// CO2 flow at the meter (after the mass-flow controller, before the line), L/min.
    pub co2_flow_l_min: f64,
    /// True depth, m.
    pub depth_m: f64,
    /// Air temperature, °C.
    pub air_temperature_c: f64,
    /// Relative humidity, %.
    pub relative_humidity_percent: f64,
    /// Wind speed, m/s.
    pub wind_speed_m_s: f64,
}

/// The field instruments, in a fixed order (their index selects their random stream).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Channel {
    /// pH at S1.
    PhS1,
    /// pH at S2.
    PhS2,
    /// DO at S1.
    DoS1,
    /// DO at S2.
    DoS2,
    /// Culture temperature.
    CultureTemperature,
    /// Pyranometer.
    Irradiance,
    /// Air flow meter.
    AirFlow,
    /// Dilution flow.
    DilutionFlow,
    /// CO2 flow meter.
    Co2Flow,
    /// Level sensor.
    Depth,
    /// Air temperature.
    AirTemperature,
    /// Relative humidity.
    RelativeHumidity,
    /// Anemometer.
    WindSpeed,
}

impl Channel {
    /// All channels in index order.
    pub const ALL: [Channel; 13] = [
        Channel::PhS1,
        Channel::PhS2,
        Channel::DoS1,
        Channel::DoS2,
        Channel::CultureTemperature,
        Channel::Irradiance,
        Channel::AirFlow,
        Channel::DilutionFlow,
        Channel::Co2Flow,
        Channel::Depth,
        Channel::AirTemperature,
        Channel::RelativeHumidity,
        Channel::WindSpeed,
    ];

    /// Stable index (0..13) of the channel; also its sensor stream number.
    pub fn index(self) -> usize {
        // Declaration order is the order of `ALL` (tested).
        self as usize
    }

    /// The TOML key of the channel in [`SensorConfig`].
    pub fn key(self) -> &'static str {
        match self {
            Channel::PhS1 => "ph_s1",
            Channel::PhS2 => "ph_s2",
            Channel::DoS1 => "do_s1",
            Channel::DoS2 => "do_s2",
            Channel::CultureTemperature => "culture_temperature",
            Channel::Irradiance => "irradiance",
            Channel::AirFlow => "air_flow",
            Channel::DilutionFlow => "dilution_flow",
            Channel::Co2Flow => "co2_flow",
            Channel::Depth => "depth",
            Channel::AirTemperature => "air_temperature",
            Channel::RelativeHumidity => "relative_humidity",
            Channel::WindSpeed => "wind_speed",
        }
    }
}

/// Model parameters of one instrument.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// First-order lag time constant, s (0 = none).
    pub lag_s: f64,
    /// White-noise standard deviation, signal units.
    pub noise_sd: f64,
    /// Quantisation step, signal units (0 = none).
    pub quantum: f64,
    /// Lowest value the instrument can show.
    pub range_min: f64,
    /// Highest value the instrument can show.
    pub range_max: f64,
    /// The instrument reads 0 below this value (flow-meter minimum; 0 = none).
    pub dead_band: f64,
    /// Multiplicative gain on the lagged true value.
    pub gain: f64,
    /// Random-walk offset drift, signal units per sqrt(day) (0 = none).
    pub drift_sd_per_sqrt_day: f64,
    /// Amplitude of a sinusoidal ripple (paddlewheel on the level sensor; 0 = none).
    pub ripple_amplitude: f64,
    /// Period of the ripple, s.
    pub ripple_period_s: f64,
}

impl SensorSpec {
    /// A spec with the given lag, noise, quantum and range; no dead band, gain 1, no drift.
    pub const fn new(
        lag_s: f64,
        noise_sd: f64,
        quantum: f64,
        range_min: f64,
        range_max: f64,
    ) -> Self {
        SensorSpec {
            lag_s,
            noise_sd,
            quantum,
            range_min,
            range_max,
            dead_band: 0.0,
            gain: 1.0,
            drift_sd_per_sqrt_day: 0.0,
            ripple_amplitude: 0.0,
            ripple_period_s: 1.6,
        }
    }

    const fn with_dead_band(mut self, dead_band: f64) -> Self {
        self.dead_band = dead_band;
        self
    }

    fn validate(&self, channel: &'static str, errors: &mut Vec<SensorError>) {
        let checks: [(&'static str, f64, bool, &'static str); 8] = [
            ("lag_s", self.lag_s, self.lag_s >= 0.0, "must be >= 0"),
            (
                "noise_sd",
                self.noise_sd,
                self.noise_sd >= 0.0,
                "must be >= 0",
            ),
            ("quantum", self.quantum, self.quantum >= 0.0, "must be >= 0"),
            (
                "dead_band",
                self.dead_band,
                self.dead_band >= 0.0,
                "must be >= 0",
            ),
            ("gain", self.gain, self.gain > 0.0, "must be positive"),
            (
                "drift_sd_per_sqrt_day",
                self.drift_sd_per_sqrt_day,
                self.drift_sd_per_sqrt_day >= 0.0,
                "must be >= 0",
            ),
            (
                "range_max",
                self.range_max,
                self.range_max > self.range_min,
                "must exceed range_min",
            ),
            (
                "ripple_period_s",
                self.ripple_period_s,
                self.ripple_period_s > 0.0,
                "must be positive",
            ),
        ];
        for (field, value, ok, reason) in checks {
            if !value.is_finite() || !ok {
                errors.push(SensorError::InvalidSpec {
                    channel,
                    field,
                    value,
                    reason: if value.is_finite() {
                        reason
                    } else {
                        "must be finite"
                    },
                });
            }
        }
    }
}

/// Specs of every instrument (§9 defaults), loadable from TOML: an absent channel keeps its
/// default, and so does an absent field of a channel table given in a settings file
/// ([`crate::config_file::Settings`] reads the table over the defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// pH at S1: lag 15 s, σ 0.003, step 0.01, 0–14.
    pub ph_s1: SensorSpec,
    /// pH at S2: as S1.
    pub ph_s2: SensorSpec,
    /// DO at S1: lag 30 s, σ 0.3 %, step 0.1 %.
    pub do_s1: SensorSpec,
    /// DO at S2: as S1.
    pub do_s2: SensorSpec,
    /// Culture temperature: lag 30 s, σ 0.03 °C, step 0.1 °C.
    pub culture_temperature: SensorSpec,
    /// Pyranometer: σ 3 W/m², step 10 W/m², 0–1280, gain 1 (0.9 mimics the plant's sensor).
    pub irradiance: SensorSpec,
    /// Air flow meter: step 1 L/min, reads 0 below 5, 0–500.
    pub air_flow: SensorSpec,
    /// Dilution flow: step 0.1 L/min.
    pub dilution_flow: SensorSpec,
    /// CO2 flow meter: step 0.1 L/min, reads 0 below 0.5, 0–25.
    pub co2_flow: SensorSpec,
    /// Level: σ 0.2 mm, step 0.1 mm, 0–0.30 m.
    pub depth: SensorSpec,
    /// Air temperature: σ 0.1 °C.
    pub air_temperature: SensorSpec,
    /// Relative humidity: σ 0.5 %, step 0.1 %.
    pub relative_humidity: SensorSpec,
    /// Wind: as generated, step 0.01 m/s.
    pub wind_speed: SensorSpec,
}

impl Default for SensorConfig {
    fn default() -> Self {
        let ph = SensorSpec::new(15.0, 0.003, 0.01, 0.0, 14.0);
        let dissolved_oxygen = SensorSpec::new(30.0, 0.3, 0.1, 0.0, 600.0);
        SensorConfig {
            ph_s1: ph,
            ph_s2: ph,
            do_s1: dissolved_oxygen,
            do_s2: dissolved_oxygen,
            culture_temperature: SensorSpec::new(30.0, 0.03, 0.1, 0.0, 80.0),
            irradiance: SensorSpec::new(0.0, 3.0, 10.0, 0.0, 1280.0),
            air_flow: SensorSpec::new(0.0, 0.0, 1.0, 0.0, 500.0).with_dead_band(5.0),
            dilution_flow: SensorSpec::new(0.0, 0.0, 0.1, 0.0, 200.0),
            co2_flow: SensorSpec::new(0.0, 0.0, 0.1, 0.0, 25.0).with_dead_band(0.5),
            depth: SensorSpec::new(0.0, 0.0002, 0.0001, 0.0, 0.30),
            air_temperature: SensorSpec::new(0.0, 0.1, 0.01, -40.0, 60.0),
            relative_humidity: SensorSpec::new(0.0, 0.5, 0.1, 0.0, 100.0),
            wind_speed: SensorSpec::new(0.0, 0.0, 0.01, 0.0, 60.0),
        }
    }
}

impl SensorConfig {
    /// The spec of `channel`.
    pub fn spec(&self, channel: Channel) -> &SensorSpec {
        match channel {
            Channel::PhS1 => &self.ph_s1,
            Channel::PhS2 => &self.ph_s2,
            Channel::DoS1 => &self.do_s1,
            Channel::DoS2 => &self.do_s2,
            Channel::CultureTemperature => &self.culture_temperature,
            Channel::Irradiance => &self.irradiance,
            Channel::AirFlow => &self.air_flow,
            Channel::DilutionFlow => &self.dilution_flow,
            Channel::Co2Flow => &self.co2_flow,
            Channel::Depth => &self.depth,
            Channel::AirTemperature => &self.air_temperature,
            Channel::RelativeHumidity => &self.relative_humidity,
            Channel::WindSpeed => &self.wind_speed,
        }
    }

    /// Checks every spec; returns all problems at once.
    pub fn validate(&self) -> Result<(), Vec<SensorError>> {
        let mut errors = Vec::new();
        for channel in Channel::ALL {
            self.spec(channel).validate(channel.key(), &mut errors);
        }
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors)
        }
    }
}

/// Fault state of one instrument (hooks for the OPC UA server and fault scenarios).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorFault {
    /// Offset step added to the reading (before range clamp and quantisation).
    pub offset: f64,
    /// When set, the instrument keeps showing this value.
    pub frozen: Option<f64>,
    /// When set, the reading is flagged bad quality.
    pub bad_quality: bool,
    /// When set, the instrument shows this raw value (NaN, out of range, ...) unclamped.
    pub forced_value: Option<f64>,
}

/// One instrument: its spec, its filter/drift state, its random stream and its faults.
#[derive(Clone, Debug)]
pub struct Sensor {
    spec: SensorSpec,
    noise_rng: ChaCha8Rng,
    drift_rng: ChaCha8Rng,
    lag_state: Option<f64>,
    /// (dt, 1 − e^{−dt/τ}) of the last sample: the step is normally constant.
    lag_alpha: (f64, f64),
    drift: f64,
    elapsed_s: f64,
    last: Measurement,
    fault: SensorFault,
}

impl Sensor {
    /// An instrument with `spec`, drawing its noise from `noise_rng` and its drift from
    /// `drift_rng` (its own streams).
    pub fn new(spec: SensorSpec, noise_rng: ChaCha8Rng, drift_rng: ChaCha8Rng) -> Sensor {
        Sensor {
            spec,
            noise_rng,
            drift_rng,
            lag_state: None,
            lag_alpha: (f64::NAN, 0.0),
            drift: 0.0,
            elapsed_s: 0.0,
            last: Measurement::good(f64::NAN),
            fault: SensorFault::default(),
        }
    }

    /// Takes one sample of `true_value` after `dt_s` seconds; returns what the instrument shows.
    pub fn sample(&mut self, true_value: f64, dt_s: f64) -> Measurement {
        let spec = self.spec;
        let noise: f64 = if spec.noise_sd > 0.0 {
            StandardNormal.sample(&mut self.noise_rng)
        } else {
            0.0
        };
        if spec.drift_sd_per_sqrt_day > 0.0 {
            let drift_step: f64 = StandardNormal.sample(&mut self.drift_rng);
            self.drift += spec.drift_sd_per_sqrt_day * (dt_s / 86_400.0).sqrt() * drift_step;
        }
        self.elapsed_s += dt_s;
        let lagged = match self.lag_state {
            Some(state) if spec.lag_s > 0.0 => {
                if self.lag_alpha.0 != dt_s {
                    self.lag_alpha = (dt_s, 1.0 - (-dt_s / spec.lag_s).exp());
                }
                state + self.lag_alpha.1 * (true_value - state)
            }
            _ => true_value,
        };
        // A non-finite true value must not poison the filter for good.
        if lagged.is_finite() {
            self.lag_state = Some(lagged);
        }
        let ripple = if spec.ripple_amplitude > 0.0 {
            spec.ripple_amplitude
                * (std::f64::consts::TAU * self.elapsed_s / spec.ripple_period_s).sin()
        } else {
            0.0
        };
        let raw =
            spec.gain * lagged + self.drift + self.fault.offset + ripple + spec.noise_sd * noise;
        let value = self.shown_value(raw);
        self.last = Measurement {
            value,
            good: !self.fault.bad_quality,
        };
        self.last
    }

    fn shown_value(&self, raw: f64) -> f64 {
        if let Some(forced) = self.fault.forced_value {
            return forced;
        }
        if let Some(frozen) = self.fault.frozen {
            return frozen;
        }
        let spec = &self.spec;
        let above_dead_band = if spec.dead_band > 0.0 && raw < spec.dead_band {
            0.0
        } else {
            raw
        };
        let clamped = above_dead_band.clamp(spec.range_min, spec.range_max);
        quantise(clamped, spec.quantum)
    }

    /// The last reading (NaN before the first sample).
    pub fn last(&self) -> Measurement {
        self.last
    }

    /// The instrument's spec.
    pub fn spec(&self) -> &SensorSpec {
        &self.spec
    }

    /// Current drift offset, signal units.
    pub fn drift(&self) -> f64 {
        self.drift
    }

    /// Current fault state.
    pub fn fault(&self) -> &SensorFault {
        &self.fault
    }

    /// Sets an offset step (recalibration error); 0 removes it.
    pub fn set_offset(&mut self, offset: f64) {
        self.fault.offset = offset;
    }

    /// Freezes the reading at its last value (stuck transmitter).
    pub fn freeze(&mut self) {
        self.fault.frozen = Some(self.last.value);
    }

    /// Ends a freeze.
    pub fn unfreeze(&mut self) {
        self.fault.frozen = None;
    }

    /// Flags the reading bad quality (or good again).
    pub fn set_bad_quality(&mut self, bad: bool) {
        self.fault.bad_quality = bad;
    }

    /// Forces the shown value (NaN, out of range, ...); `None` ends it.
    pub fn force_value(&mut self, value: Option<f64>) {
        self.fault.forced_value = value;
    }

    /// Removes every fault.
    pub fn clear_faults(&mut self) {
        self.fault = SensorFault::default();
    }
}

/// Rounds `value` to the nearest multiple of `quantum` (no rounding when `quantum` is 0).
pub fn quantise(value: f64, quantum: f64) -> f64 {
    if quantum > 0.0 && value.is_finite() {
        round_half_away(value / quantum) * quantum
    } else {
        value
    }
}

/// `v.round()` (nearest integer, halves away from zero) without the library call that
/// `f64::round` compiles to on baseline x86-64: adding and subtracting 2⁵² rounds |v| < 2⁵² to
/// the nearest integer with ties to even, and a tie rounded down is moved up. Exact: the
/// same result as `f64::round` for every finite value (tested).
#[inline]
fn round_half_away(v: f64) -> f64 {
    const TWO52: f64 = 4_503_599_627_370_496.0;
    let a = v.abs();
    // NaN, infinities and magnitudes from 2⁵² up (already integers) come back unchanged.
    if a.is_nan() || a >= TWO52 {
        return v;
    }
    let r = (a + TWO52) - TWO52;
    let r = if a - r == 0.5 { r + 1.0 } else { r };
    r.copysign(v)
}

/// All field instruments of the plant.
#[derive(Clone, Debug)]
pub struct SensorBank {
    sensors: Vec<Sensor>,
}

impl SensorBank {
    /// Instruments with the specs of `config`, each on its own stream of `streams`.
    pub fn new(
        config: &SensorConfig,
        streams: &RngStreams,
    ) -> Result<SensorBank, Vec<SensorError>> {
        config.validate()?;
        let sensors = Channel::ALL
            .iter()
            .enumerate()
            .map(|(index, channel)| {
                // 13 channels: the index always fits in u16.
                let index = index as u16;
                Sensor::new(
                    *config.spec(*channel),
                    streams.stream(Stream::Sensor(index)),
                    streams.stream(Stream::SensorDrift(index)),
                )
            })
            .collect();
        Ok(SensorBank { sensors })
    }

    /// Samples every instrument once.
    pub fn sample(&mut self, truth: &TrueSignals, dt_s: f64) -> Readings {
        let mut take =
            |channel: Channel, value: f64| self.sensors[channel.index()].sample(value, dt_s);
        Readings {
            ph_s1: take(Channel::PhS1, truth.ph_s1),
            ph_s2: take(Channel::PhS2, truth.ph_s2),
            do_s1_percent: take(Channel::DoS1, truth.do_s1_percent),
            do_s2_percent: take(Channel::DoS2, truth.do_s2_percent),
            culture_temperature_c: take(Channel::CultureTemperature, truth.culture_temperature_c),
            irradiance_w_m2: take(Channel::Irradiance, truth.irradiance_w_m2),
            air_flow_l_min: take(Channel::AirFlow, truth.air_flow_l_min),
            dilution_flow_l_min: take(Channel::DilutionFlow, truth.dilution_flow_l_min),
            co2_flow_l_min: take(Channel::Co2Flow, truth.co2_flow_l_min),
            depth_m: take(Channel::Depth, truth.depth_m),
            air_temperature_c: take(Channel::AirTemperature, truth.air_temperature_c),
            relative_humidity_percent: take(
                Channel::RelativeHumidity,
                truth.relative_humidity_percent,
            ),
            wind_speed_m_s: take(Channel::WindSpeed, truth.wind_speed_m_s),
        }
    }

    /// The instrument of `channel` (for fault injection).
    pub fn sensor_mut(&mut self, channel: Channel) -> &mut Sensor {
        &mut self.sensors[channel.index()]
    }

    /// The instrument of `channel`.
    pub fn sensor(&self, channel: Channel) -> &Sensor {
        &self.sensors[channel.index()]
    }
}

#[cfg(test)]
#[path = "sensors_tests.rs"]
mod tests;

//! One tick's field readings, as the control step sees them.
//!
//! A [`Snapshot`] holds one [`Sample`] per [`Channel`]: the value, its quality and the source
//! timestamp the field device gave it. The daemon builds it from one OPC UA read, the closed-loop
//! runner from the simulator's readings, the plant-data import from a CSV row. A read that failed
//! or timed out is a snapshot whose samples have [`Quality::Missing`]
//! ([`Snapshot::all_missing`]), so the step has one input type for every case.
//!
//! Time is never read from a clock here: [`TickTime`] comes in as an argument.

use chrono::{DateTime, Duration, Utc};
use serde::{Deserialize, Serialize};

/// Quality of a sample, as the field device reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Quality {
    /// The device vouches for the value.
    Good,
    /// The device is unsure (OPC UA "uncertain"); accepted only if the config says so.
    Uncertain,
    /// The device reports a fault (OPC UA "bad").
    Bad,
    /// No value arrived: the read failed or timed out.
    Missing,
}

/// One measured value with its quality and source timestamp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// The value in the channel's unit (see [`Channel::unit`]).
    pub value: f64,
    /// What the device says about it.
    pub quality: Quality,
    /// When the device took it (OPC UA source timestamp).
    pub source_time: DateTime<Utc>,
}

impl Sample {
    /// A good sample taken at `source_time`.
    pub fn good(value: f64, source_time: DateTime<Utc>) -> Sample {
        Sample {
            value,
            quality: Quality::Good,
            source_time,
        }
    }

    /// A sample that did not arrive (value NaN, quality [`Quality::Missing`]).
    pub fn missing(time: DateTime<Utc>) -> Sample {
        Sample {
            value: f64::NAN,
            quality: Quality::Missing,
            source_time: time,
        }
    }
}

/// The measured signals the controller uses, in a fixed order (the order of fault reports).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Channel {
    /// pH at the controlled point (end of the channel, S2).
    Ph,
    /// Global solar irradiance, W/m².
    Irradiance,
    /// Culture temperature, °C.
    CultureTemperature,
    /// Dissolved oxygen at S2, % of air saturation.
    DissolvedOxygen,
    /// Air flow into the sump, L/min.
    AirFlow,
    /// Dilution (fresh medium) flow, L/min.
    DilutionFlow,
    /// Measured CO2 flow into the sump, L/min.
    Co2Flow,
}

impl Channel {
    /// Number of channels.
    pub const COUNT: usize = 7;

    /// Every channel, in report order (pH first: it matters most).
    pub const ALL: [Channel; Channel::COUNT] = [
        Channel::Ph,
        Channel::Irradiance,
        Channel::CultureTemperature,
        Channel::DissolvedOxygen,
        Channel::AirFlow,
        Channel::DilutionFlow,
        Channel::Co2Flow,
    ];

    /// Position of the channel in [`Channel::ALL`] (the layout of [`PerChannel`] and of the
    /// historian's columns).
    pub fn index(self) -> usize {
        match self {
            Channel::Ph => 0,
            Channel::Irradiance => 1,
            Channel::CultureTemperature => 2,
            Channel::DissolvedOxygen => 3,
            Channel::AirFlow => 4,
            Channel::DilutionFlow => 5,
            Channel::Co2Flow => 6,
        }
    }

    /// The name used in logs, configs and error messages.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Ph => "ph",
            Channel::Irradiance => "irradiance_w_m2",
            Channel::CultureTemperature => "culture_temperature_c",
            Channel::DissolvedOxygen => "dissolved_oxygen_percent",
            Channel::AirFlow => "air_flow_l_min",
            Channel::DilutionFlow => "dilution_flow_l_min",
            Channel::Co2Flow => "co2_flow_l_min",
        }
    }

    /// The unit of the channel's values.
    pub fn unit(self) -> &'static str {
        match self {
            Channel::Ph => "pH",
            Channel::Irradiance => "W/m²",
            Channel::CultureTemperature => "°C",
            Channel::DissolvedOxygen => "% sat",
            Channel::AirFlow | Channel::DilutionFlow | Channel::Co2Flow => "L/min",
        }
    }
}

impl std::fmt::Display for Channel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One value per channel, indexed by [`Channel`]: the one place the channels' order lives
/// ([`Channel::ALL`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PerChannel<T>([T; Channel::COUNT]);

impl<T> PerChannel<T> {
    /// The value of every channel from `f`, called in [`Channel::ALL`] order.
    pub fn from_fn(mut f: impl FnMut(Channel) -> T) -> PerChannel<T> {
        PerChannel(std::array::from_fn(|i| f(Channel::ALL[i])))
    }

    /// The values in [`Channel::ALL`] order.
    pub fn iter(&self) -> std::slice::Iter<'_, T> {
        self.0.iter()
    }

    /// The values in [`Channel::ALL`] order, mutably.
    pub fn iter_mut(&mut self) -> std::slice::IterMut<'_, T> {
        self.0.iter_mut()
    }

    /// Each channel with its value.
    pub fn channels(&self) -> impl Iterator<Item = (Channel, &T)> {
        Channel::ALL.into_iter().zip(self.0.iter())
    }

    /// Every value through `f`.
    pub fn map<U>(&self, mut f: impl FnMut(&T) -> U) -> PerChannel<U> {
        PerChannel::from_fn(|c| f(&self[c]))
    }
}

/// Values given in [`Channel::ALL`] order (tests and fixtures).
impl<T> From<[T; Channel::COUNT]> for PerChannel<T> {
    fn from(values: [T; Channel::COUNT]) -> PerChannel<T> {
        PerChannel(values)
    }
}

impl<T> std::ops::Index<Channel> for PerChannel<T> {
    type Output = T;
    fn index(&self, channel: Channel) -> &T {
        &self.0[channel.index()]
    }
}

impl<T> std::ops::IndexMut<Channel> for PerChannel<T> {
    fn index_mut(&mut self, channel: Channel) -> &mut T {
        &mut self.0[channel.index()]
    }
}

impl<'a, T> IntoIterator for &'a PerChannel<T> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}

impl<'a, T> IntoIterator for &'a mut PerChannel<T> {
    type Item = &'a mut T;
    type IntoIter = std::slice::IterMut<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter_mut()
    }
}

/// One sample of every channel, taken in one read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Snapshot {
    /// pH at S2 (the controlled point).
    pub ph: Sample,
    /// Global irradiance, W/m².
    pub irradiance_w_m2: Sample,
    /// Culture temperature, °C.
    pub culture_temperature_c: Sample,
    /// Dissolved oxygen at S2, % of air saturation.
    pub dissolved_oxygen_percent: Sample,
    /// Air flow, L/min.
    pub air_flow_l_min: Sample,
    /// Dilution flow, L/min.
    pub dilution_flow_l_min: Sample,
    /// Measured CO2 flow, L/min.
    pub co2_flow_l_min: Sample,
}

impl Snapshot {
    /// The snapshot of a read that failed or timed out: every sample missing.
    pub fn all_missing(time: DateTime<Utc>) -> Snapshot {
        Snapshot::from_fn(|_| Sample::missing(time))
    }

    /// A snapshot of good samples of `values`, all taken at `time`.
    pub fn all_good(values: impl Into<PerChannel<f64>>, time: DateTime<Utc>) -> Snapshot {
        let values = values.into();
        Snapshot::from_fn(|c| Sample::good(values[c], time))
    }

    /// A snapshot of the sample `f` gives each channel.
    pub fn from_fn(mut f: impl FnMut(Channel) -> Sample) -> Snapshot {
        Snapshot {
            ph: f(Channel::Ph),
            irradiance_w_m2: f(Channel::Irradiance),
            culture_temperature_c: f(Channel::CultureTemperature),
            dissolved_oxygen_percent: f(Channel::DissolvedOxygen),
            air_flow_l_min: f(Channel::AirFlow),
            dilution_flow_l_min: f(Channel::DilutionFlow),
            co2_flow_l_min: f(Channel::Co2Flow),
        }
    }

    /// The samples, indexed by channel.
    pub fn samples(&self) -> PerChannel<Sample> {
        PerChannel::from_fn(|c| *self.get(c))
    }

    /// The sample of one channel.
    pub fn get(&self, channel: Channel) -> &Sample {
        match channel {
            Channel::Ph => &self.ph,
            Channel::Irradiance => &self.irradiance_w_m2,
            Channel::CultureTemperature => &self.culture_temperature_c,
            Channel::DissolvedOxygen => &self.dissolved_oxygen_percent,
            Channel::AirFlow => &self.air_flow_l_min,
            Channel::DilutionFlow => &self.dilution_flow_l_min,
            Channel::Co2Flow => &self.co2_flow_l_min,
        }
    }

    /// The sample of one channel, mutably (fault injection in tests and the runner).
    pub fn get_mut(&mut self, channel: Channel) -> &mut Sample {
        match channel {
            Channel::Ph => &mut self.ph,
            Channel::Irradiance => &mut self.irradiance_w_m2,
            Channel::CultureTemperature => &mut self.culture_temperature_c,
            Channel::DissolvedOxygen => &mut self.dissolved_oxygen_percent,
            Channel::AirFlow => &mut self.air_flow_l_min,
            Channel::DilutionFlow => &mut self.dilution_flow_l_min,
            Channel::Co2Flow => &mut self.co2_flow_l_min,
        }
    }
}

/// The instant of a tick on the plant's time base, with the plant's UTC offset at that instant
/// (local time drives the time-of-day observation; DST is the caller's business).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickTime {
    /// The instant.
    pub utc: DateTime<Utc>,
    /// Local plant time minus UTC, seconds (e.g. 7200 in CEST).
    pub utc_offset_s: i32,
}

impl TickTime {
    /// A tick time at `utc` with local offset `utc_offset_s`.
    pub fn new(utc: DateTime<Utc>, utc_offset_s: i32) -> TickTime {
        TickTime { utc, utc_offset_s }
    }

    /// The local wall-clock reading, carried in a `DateTime<Utc>` (UTC shifted by the offset).
    fn local(&self) -> DateTime<Utc> {
        self.utc + Duration::seconds(i64::from(self.utc_offset_s))
    }

    /// Seconds since local midnight, in [0, 86400).
    pub fn local_seconds_of_day(&self) -> f64 {
        let local = self.local();
        let secs = local.timestamp().rem_euclid(86_400) as f64;
        secs + f64::from(local.timestamp_subsec_nanos()) * 1e-9
    }

    /// The local calendar date of the tick.
    pub fn local_date(&self) -> chrono::NaiveDate {
        self.local().date_naive()
    }

    /// Seconds elapsed from `earlier` to this tick (negative if `earlier` is later).
    pub fn seconds_since(&self, earlier: DateTime<Utc>) -> f64 {
        seconds_between(earlier, self.utc)
    }
}

/// Seconds from `from` to `to` (negative when `to` is earlier), with sub-second precision.
pub fn seconds_between(from: DateTime<Utc>, to: DateTime<Utc>) -> f64 {
    let d = to - from;
    d.num_milliseconds() as f64 * 1e-3
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::TimeZone;

    #[test]
    fn local_seconds_of_day_applies_the_offset_and_wraps() {
        let check = |utc_h: u32, utc_m: u32, offset_s: i32, expected_s: f64| {
            let utc = Utc.with_ymd_and_hms(2023, 11, 15, utc_h, utc_m, 0).single();
            let utc = utc.unwrap_or_else(|| panic!("valid date {utc_h}:{utc_m}"));
            let got = TickTime::new(utc, offset_s).local_seconds_of_day();
            assert!(
                (got - expected_s).abs() < 1e-9,
                "{utc_h}:{utc_m}+{offset_s}: {got}"
            );
        };
        check(0, 0, 0, 0.0);
        check(10, 30, 3600, 11.5 * 3600.0);
        check(23, 30, 3600, 0.5 * 3600.0);
        check(0, 30, -7200, 22.5 * 3600.0);
    }

    #[test]
    fn the_local_date_applies_the_offset() {
        let utc = Utc.with_ymd_and_hms(2023, 6, 21, 22, 30, 0).single();
        let utc = utc.unwrap_or_else(|| panic!("valid date"));
        let date = |offset_s| TickTime::new(utc, offset_s).local_date().to_string();
        assert_eq!(date(0), "2023-06-21");
        assert_eq!(date(7200), "2023-06-22");
        assert_eq!(date(-23 * 3600), "2023-06-20");
    }

    #[test]
    fn channel_index_matches_the_order_of_all() {
        for (i, c) in Channel::ALL.iter().enumerate() {
            assert_eq!(c.index(), i, "{c}");
        }
    }

    #[test]
    fn all_good_puts_values_on_their_channels() {
        let t = Utc.timestamp_opt(0, 0).single().unwrap_or_default();
        let s = Snapshot::all_good([8.1, 500.0, 20.0, 150.0, 200.0, 35.0, 4.0], t);
        let got: Vec<f64> = Channel::ALL.iter().map(|c| s.get(*c).value).collect();
        assert_eq!(got, vec![8.1, 500.0, 20.0, 150.0, 200.0, 35.0, 4.0]);
    }
}

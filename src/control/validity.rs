//! Validity checks of a snapshot: the daemon's watchdog inputs.
//!
//! Each channel has a physical range, a maximum age of its source timestamp and a quality rule.
//! [`check_snapshot`] returns every failing channel with a typed [`Fault`], in
//! [`Channel::ALL`] order, so the first one is the most important. A valid value is finite,
//! inside its range, of good quality (or uncertain where allowed), neither older than its
//! maximum age nor stamped in the future by more than the allowed skew.

use serde::{Deserialize, Serialize};

use super::snapshot::{Channel, Quality, Sample, Snapshot, TickTime};

/// Acceptance limits of one channel.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelLimits {
    /// Lowest physically plausible value.
    pub min: f64,
    /// Highest physically plausible value.
    pub max: f64,
    /// Oldest acceptable source timestamp, seconds before the tick.
    pub max_age_s: f64,
}

/// Validity rules of every channel.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValidityConfig {
    /// pH at S2.
    pub ph: ChannelLimits,
    /// Irradiance, W/m².
    pub irradiance_w_m2: ChannelLimits,
    /// Culture temperature, °C.
    pub culture_temperature_c: ChannelLimits,
    /// Dissolved oxygen, % sat.
    pub dissolved_oxygen_percent: ChannelLimits,
    /// Air flow, L/min.
    pub air_flow_l_min: ChannelLimits,
    /// Dilution flow, L/min.
    pub dilution_flow_l_min: ChannelLimits,
    /// Measured CO2 flow, L/min.
    pub co2_flow_l_min: ChannelLimits,
    /// Accept samples of [`Quality::Uncertain`].
    pub accept_uncertain: bool,
    /// How far a source timestamp may lie after the tick (clock skew), seconds.
    pub max_future_skew_s: f64,
}

impl Default for ValidityConfig {
    /// Ranges a healthy culture and its instruments never leave; ages of three ticks.
    fn default() -> Self {
        let l = |min, max| ChannelLimits {
            min,
            max,
            max_age_s: 30.0,
        };
        ValidityConfig {
            ph: l(5.0, 11.0),
            irradiance_w_m2: l(0.0, 1400.0),
            culture_temperature_c: l(0.0, 50.0),
            dissolved_oxygen_percent: l(0.0, 400.0),
            air_flow_l_min: l(0.0, 600.0),
            dilution_flow_l_min: l(0.0, 200.0),
            co2_flow_l_min: l(0.0, 25.0),
            accept_uncertain: false,
            max_future_skew_s: 5.0,
        }
    }
}

impl ValidityConfig {
    /// The limits of one channel.
    pub fn limits(&self, channel: Channel) -> &ChannelLimits {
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

    /// Every problem of the rules themselves, as `key: reason` lines.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for c in Channel::ALL {
            let l = self.limits(c);
            if !(l.min.is_finite() && l.max.is_finite() && l.min < l.max) {
                out.push(format!(
                    "validity.{c}: range [{:?}, {:?}] must be finite and increasing",
                    l.min, l.max
                ));
            }
            if !(l.max_age_s.is_finite() && l.max_age_s > 0.0) {
                out.push(format!(
                    "validity.{c}.max_age_s: value {:?} must be positive",
                    l.max_age_s
                ));
            }
        }
        if !(self.max_future_skew_s.is_finite() && self.max_future_skew_s >= 0.0) {
            out.push(format!(
                "validity.max_future_skew_s: value {:?} must be non-negative",
                self.max_future_skew_s
            ));
        }
        out
    }
}

/// Why a sample is not usable.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Fault {
    /// The read failed or timed out.
    #[error("no value (read failed or timed out)")]
    Missing,
    /// The device reported bad (or, where not accepted, uncertain) quality.
    #[error("quality {0:?}")]
    BadQuality(Quality),
    /// NaN or infinite.
    #[error("value {0} is not finite")]
    NotFinite(f64),
    /// Outside the physical range.
    #[error("value {value:?} outside [{min}, {max}]")]
    OutOfRange {
        /// The value read.
        value: f64,
        /// Lower limit.
        min: f64,
        /// Upper limit.
        max: f64,
    },
    /// Source timestamp too old.
    #[error("value {age_s:?} s old, more than {max_age_s} s")]
    Stale {
        /// Age of the source timestamp at the tick.
        age_s: f64,
        /// The limit.
        max_age_s: f64,
    },
    /// Source timestamp after the tick by more than the allowed skew (a clock jump).
    #[error("source timestamp {ahead_s} s after the tick")]
    FromTheFuture {
        /// How far ahead.
        ahead_s: f64,
    },
}

/// A fault on a named channel.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error("tag {channel}: {fault}")]
pub struct ChannelFault {
    /// Which channel.
    pub channel: Channel,
    /// What is wrong with it.
    pub fault: Fault,
}

/// Checks one sample against its limits at tick time `now`; the value if valid.
pub fn check_sample(
    sample: &Sample,
    limits: &ChannelLimits,
    config: &ValidityConfig,
    now: TickTime,
) -> Result<f64, Fault> {
    match sample.quality {
        Quality::Missing => return Err(Fault::Missing),
        Quality::Bad => return Err(Fault::BadQuality(Quality::Bad)),
        Quality::Uncertain if !config.accept_uncertain => {
            return Err(Fault::BadQuality(Quality::Uncertain))
        }
        Quality::Good | Quality::Uncertain => {}
    }
    let value = sample.value;
    if !value.is_finite() {
        return Err(Fault::NotFinite(value));
    }
    if value < limits.min || value > limits.max {
        return Err(Fault::OutOfRange {
            value,
            min: limits.min,
            max: limits.max,
        });
    }
    let age_s = now.seconds_since(sample.source_time);
    if age_s > limits.max_age_s {
        return Err(Fault::Stale {
            age_s,
            max_age_s: limits.max_age_s,
        });
    }
    if -age_s > config.max_future_skew_s {
        return Err(Fault::FromTheFuture { ahead_s: -age_s });
    }
    Ok(value)
}

/// Every invalid channel of `snapshot`, in [`Channel::ALL`] order; empty when all are valid.
pub fn check_snapshot(
    snapshot: &Snapshot,
    config: &ValidityConfig,
    now: TickTime,
) -> Vec<ChannelFault> {
    Channel::ALL
        .iter()
        .filter_map(|&channel| {
            check_sample(snapshot.get(channel), config.limits(channel), config, now)
                .err()
                .map(|fault| ChannelFault { channel, fault })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::{Duration, TimeZone, Utc};

    fn now() -> TickTime {
        let t = Utc
            .with_ymd_and_hms(2023, 11, 15, 10, 0, 0)
            .single()
            .unwrap_or_default();
        TickTime::new(t, 3600)
    }

    fn check(
        value: f64,
        quality: Quality,
        age_s: i64,
        accept_uncertain: bool,
        expected: Result<f64, Fault>,
    ) {
        let config = ValidityConfig {
            accept_uncertain,
            ..ValidityConfig::default()
        };
        let sample = Sample {
            value,
            quality,
            source_time: now().utc - Duration::seconds(age_s),
        };
        let got = check_sample(&sample, &config.ph, &config, now());
        // Compare through Debug so that NaN inside a fault compares equal to itself.
        assert_eq!(
            format!("{got:?}"),
            format!("{expected:?}"),
            "value {value:?} {quality:?} age {age_s}"
        );
    }

    #[test]
    fn each_rule_gives_its_reason() {
        check(8.0, Quality::Good, 0, false, Ok(8.0));
        check(8.0, Quality::Good, 30, false, Ok(8.0));
        check(
            8.0,
            Quality::Good,
            31,
            false,
            Err(Fault::Stale {
                age_s: 31.0,
                max_age_s: 30.0,
            }),
        );
        check(8.0, Quality::Good, -5, false, Ok(8.0));
        check(
            8.0,
            Quality::Good,
            -6,
            false,
            Err(Fault::FromTheFuture { ahead_s: 6.0 }),
        );
        check(
            8.0,
            Quality::Bad,
            0,
            false,
            Err(Fault::BadQuality(Quality::Bad)),
        );
        check(
            8.0,
            Quality::Uncertain,
            0,
            false,
            Err(Fault::BadQuality(Quality::Uncertain)),
        );
        check(8.0, Quality::Uncertain, 0, true, Ok(8.0));
        check(8.0, Quality::Missing, 0, true, Err(Fault::Missing));
        check(
            f64::NAN,
            Quality::Good,
            0,
            false,
            Err(Fault::NotFinite(f64::NAN)),
        );
        check(
            f64::INFINITY,
            Quality::Good,
            0,
            false,
            Err(Fault::NotFinite(f64::INFINITY)),
        );
        check(
            4.9,
            Quality::Good,
            0,
            false,
            Err(Fault::OutOfRange {
                value: 4.9,
                min: 5.0,
                max: 11.0,
            }),
        );
        check(
            11.5,
            Quality::Good,
            0,
            false,
            Err(Fault::OutOfRange {
                value: 11.5,
                min: 5.0,
                max: 11.0,
            }),
        );
    }

    #[test]
    fn snapshot_faults_come_in_channel_order() {
        let mut s = Snapshot::all_good([8.1, 500.0, 20.0, 150.0, 200.0, 0.0, 4.0], now().utc);
        assert!(check_snapshot(&s, &ValidityConfig::default(), now()).is_empty());
        s.co2_flow_l_min.value = f64::NAN;
        s.ph.quality = Quality::Bad;
        let faults = check_snapshot(&s, &ValidityConfig::default(), now());
        let channels: Vec<Channel> = faults.iter().map(|f| f.channel).collect();
        assert_eq!(channels, vec![Channel::Ph, Channel::Co2Flow]);
        assert_eq!(faults[0].to_string(), "tag ph: quality Bad");
    }

    #[test]
    fn a_failed_read_faults_every_channel() {
        let faults = check_snapshot(
            &Snapshot::all_missing(now().utc),
            &ValidityConfig::default(),
            now(),
        );
        assert_eq!(faults.len(), Channel::ALL.len());
        assert!(faults.iter().all(|f| f.fault == Fault::Missing));
    }

    #[test]
    fn bad_rules_are_all_reported() {
        let mut c = ValidityConfig::default();
        c.ph.min = 12.0;
        c.co2_flow_l_min.max_age_s = 0.0;
        c.max_future_skew_s = f64::NAN;
        let p = c.problems();
        assert_eq!(p.len(), 3, "{p:?}");
        assert!(p[0].starts_with("validity.ph:"), "{p:?}");
    }
}

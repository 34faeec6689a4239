//! Plant time (spec §8.1): an instant in UTC, with the Europe/Madrid civil time derived from it by
//! the EU daylight‑saving rule, hand‑coded.
//!
//! Rule: summer time (UTC+2) runs from the last Sunday of March 01:00 UTC to the last Sunday of
//! October 01:00 UTC; UTC+1 otherwise. Solar computations use UTC; schedules (PLC, harvest,
//! weather shapes) use local civil time.
//!
//! Invariants: `PlantTime` is always a valid UTC instant; local time is a pure function of it.
//! Converting a local wall time back to UTC fails for the skipped spring hour and for the
//! repeated autumn hour ([`ClockError`]); midnight is always valid.

use chrono::{DateTime, Datelike, Duration, NaiveDate, NaiveDateTime, NaiveTime, TimeZone, Utc};

/// Standard (winter) offset of Europe/Madrid from UTC, in hours.
pub const STANDARD_OFFSET_HOURS: i32 = 1;
/// Summer (DST) offset of Europe/Madrid from UTC, in hours.
pub const SUMMER_OFFSET_HOURS: i32 = 2;

/// Errors converting a local wall time to plant time.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ClockError {
    /// The wall time falls in the hour skipped at the spring transition.
    #[error("local time {0}: does not exist in Europe/Madrid (skipped by the spring DST change)")]
    NonExistent(NaiveDateTime),
    /// The wall time falls in the hour repeated at the autumn transition.
    #[error("local time {0}: is ambiguous in Europe/Madrid (repeated by the autumn DST change)")]
    Ambiguous(NaiveDateTime),
    /// The date is outside chrono's representable range.
    #[error("date {0}: out of the supported range")]
    OutOfRange(String),
}

/// An instant of plant time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct PlantTime {
    /// The instant, in UTC.
    pub utc: DateTime<Utc>,
}

/// The last Sunday of `month` in `year`, at 01:00 UTC (the EU DST transition instant).
fn last_sunday_0100_utc(year: i32, month: u32) -> Option<DateTime<Utc>> {
    // Last day of the month: the day before the first of the next month.
    let first_next = if month == 12 {
        NaiveDate::from_ymd_opt(year + 1, 1, 1)?
    } else {
        NaiveDate::from_ymd_opt(year, month + 1, 1)?
    };
    let last = first_next.pred_opt()?;
    let back = i64::from(last.weekday().num_days_from_sunday());
    let sunday = last - Duration::days(back);
    let at = sunday.and_hms_opt(1, 0, 0)?;
    Some(Utc.from_utc_datetime(&at))
}

/// Start and end (UTC) of summer time in `year`: `[start, end)`.
pub fn dst_interval_utc(year: i32) -> Option<(DateTime<Utc>, DateTime<Utc>)> {
    Some((
        last_sunday_0100_utc(year, 3)?,
        last_sunday_0100_utc(year, 10)?,
    ))
}

/// Interval of summer time in `year`.
type DstInterval = Option<(DateTime<Utc>, DateTime<Utc>)>;

thread_local! {
    /// The last year asked of [`dst_interval_cached`] and its interval: the simulator asks for
    /// the local time several times a simulated second, always in the same year.
    static DST_CACHE: std::cell::Cell<Option<(i32, DstInterval)>> =
        const { std::cell::Cell::new(None) };
}

/// [`dst_interval_utc`], remembering the last year (a pure function, so exact).
fn dst_interval_cached(year: i32) -> DstInterval {
    DST_CACHE.with(|cache| match cache.get() {
        Some((y, interval)) if y == year => interval,
        _ => {
            let interval = dst_interval_utc(year);
            cache.set(Some((year, interval)));
            interval
        }
    })
}

/// Offset of Europe/Madrid civil time from UTC at the instant `utc`, in hours.
pub fn madrid_offset_hours(utc: &DateTime<Utc>) -> i32 {
    match dst_interval_cached(utc.year()) {
        Some((start, end)) if *utc >= start && *utc < end => SUMMER_OFFSET_HOURS,
        _ => STANDARD_OFFSET_HOURS,
    }
}

impl PlantTime {
    /// Plant time at a UTC instant.
    pub fn from_utc(utc: DateTime<Utc>) -> PlantTime {
        PlantTime { utc }
    }

    /// Plant time at a Europe/Madrid wall time; fails for the skipped and the repeated hour.
    pub fn from_local(local: NaiveDateTime) -> Result<PlantTime, ClockError> {
        let candidates: Vec<PlantTime> = [SUMMER_OFFSET_HOURS, STANDARD_OFFSET_HOURS]
            .iter()
            .filter_map(|&offset| {
                let utc = Utc.from_utc_datetime(&(local - Duration::hours(i64::from(offset))));
                (madrid_offset_hours(&utc) == offset).then_some(PlantTime { utc })
            })
            .collect();
        match candidates.as_slice() {
            [one] => Ok(*one),
            [] => Err(ClockError::NonExistent(local)),
            _ => Err(ClockError::Ambiguous(local)),
        }
    }

    /// Plant time at 00:00 local time of `date`. Midnight is never inside a DST change (they
    /// happen at 02:00/03:00 local time), so it is always valid and unique.
    pub fn local_midnight(date: NaiveDate) -> PlantTime {
        let local = date.and_time(NaiveTime::MIN);
        for offset in [SUMMER_OFFSET_HOURS, STANDARD_OFFSET_HOURS] {
            if let Some(u) = local.checked_sub_signed(Duration::hours(i64::from(offset))) {
                let utc = Utc.from_utc_datetime(&u);
                if madrid_offset_hours(&utc) == offset {
                    return PlantTime { utc };
                }
            }
        }
        // Only reachable at chrono's lower date limit, where no offset can be subtracted.
        PlantTime {
            utc: Utc.from_utc_datetime(&local),
        }
    }

    /// Plant time `seconds` after the Unix epoch (fractional seconds kept to the nanosecond).
    pub fn from_unix_seconds(seconds: f64) -> Result<PlantTime, ClockError> {
        let whole = seconds.floor();
        let nanos = ((seconds - whole) * 1e9).round().min(999_999_999.0);
        // `whole` is integral and `nanos` in [0, 1e9): the casts are exact within chrono's range,
        // which `from_timestamp` checks.
        DateTime::from_timestamp(whole as i64, nanos as u32)
            .map(PlantTime::from_utc)
            .ok_or_else(|| ClockError::OutOfRange(format!("{seconds} s since 1970")))
    }

    /// Seconds since the Unix epoch, as `f64` (sub‑microsecond precision for the present era).
    pub fn unix_seconds(&self) -> f64 {
        self.utc.timestamp() as f64 + f64::from(self.utc.timestamp_subsec_nanos()) * 1e-9
    }

    /// Offset of local civil time from UTC at this instant, in hours (1 or 2).
    pub fn utc_offset_hours(&self) -> i32 {
        madrid_offset_hours(&self.utc)
    }

    /// Local (Europe/Madrid) wall time.
    pub fn local(&self) -> NaiveDateTime {
        self.utc.naive_utc() + Duration::hours(i64::from(self.utc_offset_hours()))
    }

    /// Local date (Europe/Madrid).
    pub fn local_date(&self) -> NaiveDate {
        self.local().date()
    }

    /// Local hour of day as a fraction, in [0, 24).
    pub fn local_hour(&self) -> f64 {
        hour_of(&self.local())
    }

    /// UTC hour of day as a fraction, in [0, 24).
    pub fn utc_hour(&self) -> f64 {
        hour_of(&self.utc.naive_utc())
    }

    /// Day of the year of the UTC date, 1 = 1 January (the day used by the solar formulas).
    pub fn day_of_year(&self) -> u32 {
        self.utc.ordinal()
    }

    /// Move forward by `seconds` (may be fractional or negative; rounded to the nanosecond).
    pub fn advance(&mut self, seconds: f64) {
        let nanos = (seconds * 1e9).round();
        // Clamp to what `Duration::nanoseconds` accepts (±292 years): never reached in practice.
        let nanos = nanos.clamp(i64::MIN as f64, i64::MAX as f64) as i64;
        self.utc += Duration::nanoseconds(nanos);
    }

    /// This time moved by `seconds`.
    pub fn plus_seconds(&self, seconds: f64) -> PlantTime {
        let mut t = *self;
        t.advance(seconds);
        t
    }

    /// Seconds from `earlier` to `self` (negative if `earlier` is later).
    pub fn seconds_since(&self, earlier: &PlantTime) -> f64 {
        let d = self.utc - earlier.utc;
        d.num_seconds() as f64 + f64::from(d.subsec_nanos()) * 1e-9
    }
}

fn hour_of(t: &NaiveDateTime) -> f64 {
    use chrono::Timelike;
    f64::from(t.num_seconds_from_midnight()) / 3600.0 + f64::from(t.nanosecond()) * 1e-9 / 3600.0
}

impl std::fmt::Display for PlantTime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} (UTC{:+})",
            self.local().format("%Y-%m-%d %H:%M:%S"),
            self.utc_offset_hours()
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    fn utc(s: &str) -> PlantTime {
        let t = NaiveDateTime::parse_from_str(s, "%Y-%m-%d %H:%M:%S").unwrap();
        PlantTime::from_utc(Utc.from_utc_datetime(&t))
    }

    fn local(s: &str) -> NaiveDateTime {
        NaiveDateTime::parse_from_str(s, "%Y-%m-%d %H:%M:%S").unwrap()
    }

    #[test]
    fn dst_transition_instants_match_the_eu_rule() {
        // (year, start UTC, end UTC): last Sundays of March and October.
        let cases = [
            (2023, "2023-03-26 01:00:00", "2023-10-29 01:00:00"),
            (2024, "2024-03-31 01:00:00", "2024-10-27 01:00:00"),
            (2025, "2025-03-30 01:00:00", "2025-10-26 01:00:00"),
            (2026, "2026-03-29 01:00:00", "2026-10-25 01:00:00"),
        ];
        for (year, start, end) in cases {
            let (s, e) = dst_interval_utc(year).unwrap();
            assert_eq!(s, utc(start).utc, "start {year}");
            assert_eq!(e, utc(end).utc, "end {year}");
        }
    }

    #[test]
    fn spring_transition_offsets_and_local_times() {
        let table = [
            ("2023-03-26 00:59:59", 1, "2023-03-26 01:59:59"),
            ("2023-03-26 01:00:00", 2, "2023-03-26 03:00:00"),
            ("2023-03-25 12:00:00", 1, "2023-03-25 13:00:00"),
            ("2023-03-27 12:00:00", 2, "2023-03-27 14:00:00"),
        ];
        for (u, offset, l) in table {
            let t = utc(u);
            assert_eq!(t.utc_offset_hours(), offset, "{u}");
            assert_eq!(t.local(), local(l), "{u}");
        }
        assert_eq!(
            PlantTime::from_local(local("2023-03-26 02:30:00")),
            Err(ClockError::NonExistent(local("2023-03-26 02:30:00")))
        );
    }

    #[test]
    fn autumn_transition_offsets_and_local_times() {
        let table = [
            ("2023-10-29 00:59:59", 2, "2023-10-29 02:59:59"),
            ("2023-10-29 01:00:00", 1, "2023-10-29 02:00:00"),
            ("2023-11-15 12:00:00", 1, "2023-11-15 13:00:00"),
        ];
        for (u, offset, l) in table {
            let t = utc(u);
            assert_eq!(t.utc_offset_hours(), offset, "{u}");
            assert_eq!(t.local(), local(l), "{u}");
        }
        assert_eq!(
            PlantTime::from_local(local("2023-10-29 02:30:00")),
            Err(ClockError::Ambiguous(local("2023-10-29 02:30:00")))
        );
    }

    #[test]
    fn local_round_trip_and_midnights() {
        let cases = [
            ("2023-06-21 00:00:00", "2023-06-20 22:00:00"),
            ("2023-11-15 00:00:00", "2023-11-14 23:00:00"),
            ("2023-03-26 00:00:00", "2023-03-25 23:00:00"),
            ("2023-10-29 00:00:00", "2023-10-28 22:00:00"),
        ];
        for (l, u) in cases {
            let t = PlantTime::from_local(local(l)).unwrap();
            assert_eq!(t, utc(u), "{l}");
            assert_eq!(PlantTime::local_midnight(t.local_date()), t, "{l}");
            assert_eq!(t.local(), local(l));
            assert_eq!(t.local_hour(), 0.0);
        }
    }

    #[test]
    fn hours_day_of_year_and_advance() {
        let mut t = utc("2023-04-15 12:10:30");
        assert_eq!(t.day_of_year(), 105);
        assert!((t.utc_hour() - (12.0 + 10.5 / 60.0)).abs() < 1e-12);
        assert!((t.local_hour() - (14.0 + 10.5 / 60.0)).abs() < 1e-12);
        let t0 = t;
        t.advance(0.25);
        t.advance(86_400.0);
        assert!((t.seconds_since(&t0) - 86_400.25).abs() < 1e-9);
        assert_eq!(t.day_of_year(), 106);
        let back = PlantTime::from_unix_seconds(t.unix_seconds()).unwrap();
        assert!(back.seconds_since(&t).abs() < 1e-6);
    }
}

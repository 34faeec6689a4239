//! Sky classes and per‑day sky schedules (spec §8.4): which cloud regime holds at each local
//! hour, e.g. "overcast until 11:00, then broken, then clear".
//!
//! Invariant: a [`DaySchedule`] has at least one period, the first starting at 00:00 local time,
//! and strictly increasing start hours below 24.

/// Errors building a sky schedule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    /// A change hour is outside (0, 24) or not after the previous one.
    #[error(
        "sky schedule change at hour {hour}: must lie in (0, 24) and after the previous change"
    )]
    BadChangeHour {
        /// The offending hour.
        hour: f64,
    },
    /// A sky class name is not known.
    #[error("sky class {0:?}: unknown (known: clear, broken, overcast)")]
    UnknownClass(String),
}

/// Sky class of a period of the day.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SkyClass {
    /// Cloudless sky.
    Clear,
    /// Broken clouds: alternating clear and cloudy spells.
    Broken,
    /// Overcast sky.
    Overcast,
}

impl SkyClass {
    /// Lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            SkyClass::Clear => "clear",
            SkyClass::Broken => "broken",
            SkyClass::Overcast => "overcast",
        }
    }

    /// Class from its lowercase name.
    pub fn from_name(name: &str) -> Result<SkyClass, ScheduleError> {
        match name {
            "clear" => Ok(SkyClass::Clear),
            "broken" => Ok(SkyClass::Broken),
            "overcast" => Ok(SkyClass::Overcast),
            other => Err(ScheduleError::UnknownClass(other.to_string())),
        }
    }
}

/// One period of a day schedule: `class` holds from `from_local_hour` to the next period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkyPeriod {
    /// Local hour at which the period starts (the first period starts at 0).
    pub from_local_hour: f64,
    /// Sky class during the period.
    pub class: SkyClass,
}

/// Sky classes over one local day; the first period starts at 00:00.
#[derive(Clone, Debug, PartialEq)]
pub struct DaySchedule {
    periods: Vec<SkyPeriod>,
}

impl DaySchedule {
    /// The same class all day.
    pub fn constant(class: SkyClass) -> DaySchedule {
        DaySchedule {
            periods: vec![SkyPeriod {
                from_local_hour: 0.0,
                class,
            }],
        }
    }

    /// `first` from 00:00, then each `(local_hour, class)` change in increasing order.
    pub fn new(first: SkyClass, changes: &[(f64, SkyClass)]) -> Result<DaySchedule, ScheduleError> {
        let mut periods = vec![SkyPeriod {
            from_local_hour: 0.0,
            class: first,
        }];
        for &(hour, class) in changes {
            let previous = periods.last().map_or(0.0, |p| p.from_local_hour);
            if !(hour > previous && hour < 24.0) {
                return Err(ScheduleError::BadChangeHour { hour });
            }
            periods.push(SkyPeriod {
                from_local_hour: hour,
                class,
            });
        }
        Ok(DaySchedule { periods })
    }

    /// The periods, in order.
    pub fn periods(&self) -> &[SkyPeriod] {
        &self.periods
    }

    /// The class at local hour `local_hour` (0 ≤ h < 24).
    pub fn class_at(&self, local_hour: f64) -> SkyClass {
        self.periods
            .iter()
            .rev()
            .find(|p| p.from_local_hour <= local_hour)
            .or(self.periods.first())
            .map_or(SkyClass::Clear, |p| p.class)
    }
}

impl std::fmt::Display for DaySchedule {
    /// E.g. "overcast until 11:00, then broken until 14:00, then clear".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let hm = |h: f64| {
            let minutes = (h * 60.0).round() as i64;
            format!("{:02}:{:02}", minutes / 60, minutes % 60)
        };
        for (i, p) in self.periods.iter().enumerate() {
            if i > 0 {
                write!(f, ", then ")?;
            }
            write!(f, "{}", p.class.name())?;
            if let Some(next) = self.periods.get(i + 1) {
                write!(f, " until {}", hm(next.from_local_hour))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;
    use SkyClass::{Broken, Clear, Overcast};

    #[test]
    fn class_at_follows_the_periods() {
        let s = DaySchedule::new(Overcast, &[(11.0, Broken), (14.0, Clear)]).unwrap();
        // (local hour, class)
        let table = [
            (0.0, Overcast),
            (10.99, Overcast),
            (11.0, Broken),
            (13.5, Broken),
            (14.0, Clear),
            (23.99, Clear),
        ];
        for (h, class) in table {
            assert_eq!(s.class_at(h), class, "hour {h}");
        }
        assert_eq!(DaySchedule::constant(Broken).to_string(), "broken");
        assert_eq!(
            DaySchedule::new(Clear, &[(12.5, Broken)])
                .unwrap()
                .to_string(),
            "clear until 12:30, then broken"
        );
    }

    #[test]
    fn bad_schedules_and_names_are_rejected() {
        for changes in [
            &[(0.0, Broken)][..],
            &[(24.0, Broken)],
            &[(12.0, Broken), (11.0, Clear)],
            &[(f64::NAN, Clear)],
        ] {
            assert!(matches!(
                DaySchedule::new(Clear, changes),
                Err(ScheduleError::BadChangeHour { .. })
            ));
        }
        for class in [Clear, Broken, Overcast] {
            assert_eq!(SkyClass::from_name(class.name()), Ok(class));
        }
        assert_eq!(
            SkyClass::from_name("foggy").unwrap_err().to_string(),
            "sky class \"foggy\": unknown (known: clear, broken, overcast)"
        );
    }
}

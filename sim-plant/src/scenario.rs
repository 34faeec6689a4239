//! Named simulation scenarios (spec §8.4 presets and multi‑day sequences): a start date, a number
//! of days, a sky schedule per day, a harvest preset name and, for a season, its drift
//! ([`SeasonDrift`]: the culture's activity, the make-up water, the pH probe's offset and spells
//! of another harvest preset, day by day; applied by `Simulation` itself). A preset lists its
//! days or generates them from the day index (`spring-season`'s 65 days, in `scenario/season.rs`).
//!
//! Invariants: every scenario has `days ≥ 1` and exactly `days` schedules; it starts at 00:00
//! local time of `start_date`. The weather source it builds can be sampled from any time: days
//! before the start (the simulation's warm‑up day) reuse the first day's schedule, days after the
//! end reuse the last one's. A scenario's days, skies and drift are its data: the same whatever
//! the run's seed (which draws the clouds inside each sky class).

mod season;

use chrono::{Duration, NaiveDate};
use rand_chacha::ChaCha8Rng;

use crate::clock::PlantTime;
use crate::weather::sky::{DaySchedule, ScheduleError, SkyClass};
use crate::weather::synthetic::{SkyPlan, SyntheticConfig, SyntheticWeather};
use crate::weather::WeatherSource;

pub use season::{
    ActivityRamp, DriftState, HarvestSpell, Medium, MediumSwitch, ProbeDrift, ProbeRecalibration,
    SeasonDrift,
};

/// Errors finding or building a scenario.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// No scenario has this name.
    #[error("scenario {name:?}: unknown (known: {known})")]
    Unknown {
        /// The name asked for.
        name: String,
        /// The known names, comma separated.
        known: String,
    },
    /// A harvest preset name is not known.
    #[error("harvest preset {0:?}: unknown (known: data-like, random, benchmark, none)")]
    UnknownHarvest(String),
    /// A built‑in schedule is invalid (a defect of this module).
    #[error("scenario {name}: {source}")]
    Schedule {
        /// The scenario.
        name: &'static str,
        /// The cause.
        source: ScheduleError,
    },
}

/// Which harvest pattern the PLC runs (§11.4); implemented by the PLC.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum HarvestPreset {
    /// At 11:00 local, harvest 4 mm then refill, until the daily fraction is removed.
    DataLike,
    /// Random start time, fraction and skipped days.
    Random,
    /// 20 % depth drop at 09:00 on odd days and 12:00 on even days.
    Benchmark,
    /// No harvest.
    None,
}

impl HarvestPreset {
    /// Name as used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            HarvestPreset::DataLike => "data-like",
            HarvestPreset::Random => "random",
            HarvestPreset::Benchmark => "benchmark",
            HarvestPreset::None => "none",
        }
    }

    /// Preset from its name.
    pub fn from_name(name: &str) -> Result<HarvestPreset, ScenarioError> {
        match name {
            "data-like" => Ok(HarvestPreset::DataLike),
            "random" => Ok(HarvestPreset::Random),
            "benchmark" => Ok(HarvestPreset::Benchmark),
            "none" => Ok(HarvestPreset::None),
            other => Err(ScenarioError::UnknownHarvest(other.to_string())),
        }
    }
}

/// A named scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Short name (`april-15`, `november-test`, …).
    pub name: &'static str,
    /// One‑line description.
    pub description: &'static str,
    /// Local date of the first evaluated day.
    pub start_date: NaiveDate,
    /// Number of evaluated days (≥ 1).
    pub days: u32,
    /// Sky schedule of each day, `days` of them.
    pub schedules: Vec<DaySchedule>,
    /// Harvest preset name for the PLC (a season's normal regime; its drift may replace it on
    /// some days).
    pub harvest: HarvestPreset,
    /// How the culture, the make-up water, the pH probe and the harvests change over the days
    /// (`None`: nothing drifts).
    pub drift: Option<SeasonDrift>,
}

/// One day's sky as a preset gives it: the class from 00:00, then `(local hour, class)` changes.
type DayPlan = (SkyClass, &'static [(f64, SkyClass)]);

/// The days of a built‑in scenario.
enum PresetDays {
    /// Listed one by one.
    Listed(&'static [DayPlan]),
    /// `count` days, day `index` being `plan(index, count)`.
    Generated {
        count: u32,
        plan: fn(u32, u32) -> DayPlan,
    },
}

/// A built‑in scenario before its schedules are checked.
struct Preset {
    name: &'static str,
    description: &'static str,
    start: (i32, u32, u32),
    days: PresetDays,
    harvest: HarvestPreset,
    drift: Option<SeasonDrift>,
}

use SkyClass::{Broken, Clear, Overcast};

/// The clear‑morning, broken‑afternoon April day of §8.4.
const APRIL_DAY: DayPlan = (Clear, &[(12.0, Broken)]);
/// The broken summer day, like the variable days of the data (≈ 30 % of daytime below k 0.7).
const BROKEN_SUMMER_DAY: DayPlan = (Clear, &[(10.0, Broken), (19.0, Clear)]);
/// The November day of §8.4: overcast until 11:00, then broken, then clear.
const NOVEMBER_DAY: DayPlan = (Overcast, &[(11.0, Broken), (14.0, Clear)]);
/// Overcast until noon, then broken (june-week's sixth day).
const OVERCAST_THEN_BROKEN_DAY: DayPlan = (Overcast, &[(12.0, Broken)]);
const CLEAR_DAY: DayPlan = (Clear, &[]);
const BROKEN_DAY: DayPlan = (Broken, &[]);

const PRESETS: [Preset; 9] = [
    Preset {
        name: "april-15",
        description: "15 April: clear morning, broken clouds from 12:00 CEST (T_L 3.25)",
        start: (2023, 4, 15),
        days: PresetDays::Listed(&[APRIL_DAY]),
        harvest: HarvestPreset::DataLike,
        drift: None,
    },
    Preset {
        name: "june-21",
        description: "21 June: clear summer solstice day (T_L 3.65)",
        start: (2023, 6, 21),
        days: PresetDays::Listed(&[CLEAR_DAY]),
        harvest: HarvestPreset::DataLike,
        drift: None,
    },
    Preset {
        name: "june-21-broken",
        description: "21 June, broken summer variant: broken clouds 10:00-19:00 CEST, like the variable days of the data",
        start: (2023, 6, 21),
        days: PresetDays::Listed(&[BROKEN_SUMMER_DAY]),
        harvest: HarvestPreset::DataLike,
        drift: None,
    },
    Preset {
        name: "november-15",
        description: "15 November: overcast until 11:00 CET, broken until 14:00, then clear (T_L 2.65)",
        start: (2023, 11, 15),
        days: PresetDays::Listed(&[NOVEMBER_DAY]),
        harvest: HarvestPreset::DataLike,
        drift: None,
    },
    Preset {
        name: "april-training",
        description: "14-15 April: a clear-morning/broken-afternoon day, then broken until 13:00 and clear; random harvests",
        start: (2023, 4, 14),
        days: PresetDays::Listed(&[APRIL_DAY, (Broken, &[(13.0, Clear)])]),
        harvest: HarvestPreset::Random,
        drift: None,
    },
    Preset {
        name: "november-test",
        description: "14-16 November: overcast/broken/clear, then a clear day, then overcast morning and broken afternoon",
        start: (2023, 11, 14),
        days: PresetDays::Listed(&[NOVEMBER_DAY, CLEAR_DAY, (Overcast, &[(12.5, Broken)])]),
        harvest: HarvestPreset::DataLike,
        drift: None,
    },
    Preset {
        name: "october-development",
        description: "9-11 October, the study's development days: broken until 12:00 then clear, then overcast until 13:00 and broken, then clear",
        start: (2023, 10, 9),
        days: PresetDays::Listed(&[
            (Broken, &[(12.0, Clear)]),
            (Overcast, &[(13.0, Broken)]),
            CLEAR_DAY,
        ]),
        harvest: HarvestPreset::DataLike,
        drift: None,
    },
    Preset {
        name: "june-week",
        description: "19-25 June: clear, clear, broken summer, clear, broken all day, overcast then broken, clear; random harvests",
        start: (2023, 6, 19),
        days: PresetDays::Listed(&[
            CLEAR_DAY,
            CLEAR_DAY,
            BROKEN_SUMMER_DAY,
            CLEAR_DAY,
            BROKEN_DAY,
            OVERCAST_THEN_BROKEN_DAY,
            CLEAR_DAY,
        ]),
        harvest: HarvestPreset::Random,
        drift: None,
    },
    Preset {
        name: "spring-season",
        description: "20 April-23 June, 65 days: a spring mix of clear, clear-morning/broken-afternoon, broken and overcast-then-broken days, clearer towards June; an ageing culture, a new make-up water, a drifting pH probe and a week of benchmark harvests (drift below)",
        start: (2023, 4, 20),
        days: PresetDays::Generated {
            count: season::SPRING_DAYS,
            plan: season::spring_day_plan,
        },
        harvest: HarvestPreset::DataLike,
        drift: Some(season::SPRING_DRIFT),
    },
];

impl Preset {
    fn build(&self) -> Result<Scenario, ScenarioError> {
        let (y, m, d) = self.start;
        let start_date = NaiveDate::from_ymd_opt(y, m, d).unwrap_or_default();
        let plans: Vec<DayPlan> = match self.days {
            PresetDays::Listed(days) => days.to_vec(),
            PresetDays::Generated { count, plan } => (0..count).map(|i| plan(i, count)).collect(),
        };
        let schedules = plans
            .iter()
            .map(|(first, changes)| DaySchedule::new(*first, changes))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|source| ScenarioError::Schedule {
                name: self.name,
                source,
            })?;
        Ok(Scenario {
            name: self.name,
            description: self.description,
            start_date,
            days: u32::try_from(schedules.len()).unwrap_or(u32::MAX),
            schedules,
            harvest: self.harvest,
            drift: self.drift,
        })
    }
}

impl Scenario {
    /// Names of all built‑in scenarios, in listing order.
    pub fn names() -> Vec<&'static str> {
        PRESETS.iter().map(|p| p.name).collect()
    }

    /// All built‑in scenarios.
    pub fn all() -> Result<Vec<Scenario>, ScenarioError> {
        PRESETS.iter().map(Preset::build).collect()
    }

    /// The built‑in scenario called `name`.
    pub fn by_name(name: &str) -> Result<Scenario, ScenarioError> {
        PRESETS
            .iter()
            .find(|p| p.name == name)
            .ok_or_else(|| ScenarioError::Unknown {
                name: name.to_string(),
                known: Scenario::names().join(", "),
            })?
            .build()
    }

    /// 00:00 local time of the first day.
    pub fn start_time(&self) -> PlantTime {
        PlantTime::local_midnight(self.start_date)
    }

    /// 00:00 local time of the day after the last one.
    pub fn end_time(&self) -> PlantTime {
        PlantTime::local_midnight(self.start_date + Duration::days(i64::from(self.days)))
    }

    /// The local date of day `index` (0 = first day; negative for warm‑up days).
    pub fn date_of_day(&self, index: i64) -> NaiveDate {
        self.start_date + Duration::days(index)
    }

    /// The day index of the local date `date` (0 = the first day; negative for warm‑up days).
    pub fn day_index(&self, date: NaiveDate) -> i64 {
        (date - self.start_date).num_days()
    }

    /// The drift at `local_hour` of day `index` (`None` for a scenario without drift).
    pub fn drift_at(&self, index: i64, local_hour: f64) -> Option<DriftState> {
        self.drift
            .as_ref()
            .map(|d| d.at(index, local_hour, self.harvest))
    }

    /// The drift at 00:00 local of day `index` (`None` for a scenario without drift): what a
    /// report prints for that day.
    pub fn drift_on_day(&self, index: i64) -> Option<DriftState> {
        self.drift_at(index, 0.0)
    }

    /// The sky schedule of day `index` (nearest planned day outside `0..days`; `None` only for
    /// a scenario without schedules).
    pub fn schedule_for_day(&self, index: i64) -> Option<&DaySchedule> {
        let last = self.schedules.len().checked_sub(1)?;
        let index = usize::try_from(index.max(0))
            .unwrap_or(usize::MAX)
            .min(last);
        self.schedules.get(index)
    }

    /// The sky plan handed to the weather generator.
    pub fn sky_plan(&self) -> SkyPlan {
        SkyPlan {
            first_date: self.start_date,
            days: self.schedules.clone(),
        }
    }

    /// The synthetic weather generator of this scenario, with default settings.
    pub fn synthetic_weather(&self, rng: ChaCha8Rng) -> SyntheticWeather {
        self.synthetic_weather_with(SyntheticConfig::default(), rng)
    }

    /// The synthetic weather generator with explicit settings (site, Linke table, cloud and
    /// climate parameters).
    pub fn synthetic_weather_with(
        &self,
        config: SyntheticConfig,
        rng: ChaCha8Rng,
    ) -> SyntheticWeather {
        SyntheticWeather::new(config, self.sky_plan(), rng)
    }

    /// The weather source of this scenario; `rng` is the weather stream (e.g. the clouds stream
    /// of `RngStreams`). It can be sampled from any time, e.g. from `start_time()` − 1 day.
    pub fn weather_source(&self, rng: ChaCha8Rng) -> Box<dyn WeatherSource> {
        Box::new(self.synthetic_weather(rng))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn every_preset_is_well_formed_and_unique() {
        let all = Scenario::all().unwrap();
        assert_eq!(all.len(), PRESETS.len());
        let mut names: Vec<_> = all.iter().map(|s| s.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), all.len());
        for s in &all {
            assert!(
                s.days >= 1 && s.schedules.len() == s.days as usize,
                "{}",
                s.name
            );
            assert!(!s.description.is_empty() && !s.description.contains('\n'));
            let start = s.start_time();
            assert_eq!(start.local_date(), s.start_date, "{}", s.name);
            assert_eq!(start.local_hour(), 0.0, "{}", s.name);
            assert!(
                (s.end_time().seconds_since(&start) - 86_400.0 * f64::from(s.days)).abs() < 1.0
            );
            assert_eq!(Scenario::by_name(s.name).unwrap(), *s);
        }
    }

    #[test]
    fn required_scenarios_and_their_skies() {
        // (name, days, day index, local hour, expected class)
        let table = [
            ("april-15", 1, 0, 10.0, Clear),
            ("april-15", 1, 0, 13.0, Broken),
            ("june-21", 1, 0, 14.0, Clear),
            ("june-21-broken", 1, 0, 14.0, Broken),
            ("november-15", 1, 0, 10.0, Overcast),
            ("november-15", 1, 0, 12.0, Broken),
            ("november-15", 1, 0, 15.0, Clear),
            ("april-training", 2, 1, 10.0, Broken),
            ("november-test", 3, 2, 10.0, Overcast),
            ("june-week", 7, 4, 10.0, Broken),
            ("spring-season", 65, 0, 13.0, Broken),
            ("spring-season", 65, 4, 10.0, Overcast),
            ("spring-season", 65, 64, 13.0, Clear),
        ];
        for (name, days, day, hour, class) in table {
            let s = Scenario::by_name(name).unwrap();
            assert_eq!(s.days, days, "{name}");
            assert_eq!(
                s.schedule_for_day(day).unwrap().class_at(hour),
                class,
                "{name}"
            );
        }
        let test = Scenario::by_name("november-test").unwrap();
        assert_ne!(test.schedules[0], test.schedules[1]);
        assert_ne!(test.schedules[1], test.schedules[2]);
        assert_eq!(
            test.schedules[0].to_string(),
            "overcast until 11:00, then broken until 14:00, then clear"
        );
        // The warm‑up day reuses the first day's schedule.
        assert_eq!(test.schedule_for_day(-1), test.schedule_for_day(0));
    }

    #[test]
    fn unknown_names_list_the_known_ones() {
        let err = Scenario::by_name("mars").unwrap_err();
        let text = err.to_string();
        assert!(
            text.starts_with("scenario \"mars\": unknown (known: april-15, "),
            "{text}"
        );
        assert!(text.contains("june-week"));
        assert_eq!(
            HarvestPreset::from_name("data-like"),
            Ok(HarvestPreset::DataLike)
        );
        assert!(HarvestPreset::from_name("weekly").is_err());
        for h in [
            HarvestPreset::DataLike,
            HarvestPreset::Random,
            HarvestPreset::Benchmark,
            HarvestPreset::None,
        ] {
            assert_eq!(HarvestPreset::from_name(h.name()), Ok(h));
        }
    }

    #[test]
    fn weather_source_is_deterministic_and_covers_the_warm_up_day() {
        let s = Scenario::by_name("april-15").unwrap();
        let series = |seed: u64| {
            let mut w = s.weather_source(ChaCha8Rng::seed_from_u64(seed));
            let mut t = s.start_time().plus_seconds(-86_400.0);
            (0..2 * 86_400)
                .map(|_| {
                    let x = w.sample(&t);
                    t.advance(1.0);
                    x
                })
                .collect::<Vec<_>>()
        };
        let (a, b, c) = (series(42), series(42), series(43));
        assert!(a == b);
        assert!(a != c);
        // Warm‑up day (14 April) is daylit like the first day.
        let warm_up_energy: f64 = a[..86_400].iter().map(|w| w.global_irradiance_w_m2).sum();
        assert!(warm_up_energy / 3.6e6 > 4.0, "{}", warm_up_energy / 3.6e6);
    }
}

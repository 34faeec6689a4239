//! The evaluation protocol: which scenarios, seeds and plants each split holds, and the rule
//! that nothing is chosen on the test split (`docs/evaluation.md` states it for readers).
//!
//! - **Development**: every design choice, sweep and baseline tuning. Scenarios
//!   `april-training` (the PI's logged data, the baselines' tuning), `april-15` (the gate's
//!   check day) and `october-development` (the development evaluation); weather seeds
//!   [`DEVELOPMENT_SEEDS`]; the nominal plant.
//! - **Test**: reported, never tuned to. The November days (`november-test`), weather seeds
//!   outside the development range (default [`DEFAULT_TEST_SEEDS`]), the nominal plant and the
//!   plant variants.
//!
//! The guard ([`require_development`]) refuses a tuning, data or gate run on a test scenario,
//! on any scenario with a day in the test season (within [`TEST_SEASON_MARGIN_DAYS`] of a test
//! day, so `november-15` is refused although its name is not a test scenario's), or on a seed
//! outside the development range; [`require_evaluation`] keeps the two splits' seeds and
//! scenarios apart when a study reports one of them.

use std::ops::RangeInclusive;

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};
use sim_plant::scenario::Scenario;

/// The weather seeds of the development split.
pub const DEVELOPMENT_SEEDS: RangeInclusive<u64> = 1..=20;
/// The test split's default weather seeds (any seed outside the development range is a test
/// seed: a study on seeds the project never used is a test run).
pub const DEFAULT_TEST_SEEDS: [u64; 5] = [101, 102, 103, 104, 105];
/// The development split's default weather seeds of the evaluation.
pub const DEFAULT_DEVELOPMENT_SEEDS: [u64; 5] = [1, 2, 3, 4, 5];
/// The scenarios of the test split.
pub const TEST_SCENARIOS: [&str; 1] = ["november-test"];
/// The development split's evaluation scenario.
pub const DEVELOPMENT_EVALUATION_SCENARIO: &str = "october-development";
/// How close to a test day a scenario's day may be, days (beyond it: another season).
pub const TEST_SEASON_MARGIN_DAYS: i64 = 21;

/// A split of the evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// Where every choice is made.
    Development,
    /// What is reported, once.
    #[default]
    Test,
}

impl Split {
    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Split::Development => "development",
            Split::Test => "test",
        }
    }

    /// The scenario the split's evaluation runs.
    pub fn evaluation_scenario(self) -> &'static str {
        match self {
            Split::Development => DEVELOPMENT_EVALUATION_SCENARIO,
            Split::Test => TEST_SCENARIOS[0],
        }
    }

    /// The split's default weather seeds (the first one only when `quick`).
    pub fn default_seeds(self, quick: bool) -> Vec<u64> {
        let all: &[u64] = match self {
            Split::Development => &DEFAULT_DEVELOPMENT_SEEDS,
            Split::Test => &DEFAULT_TEST_SEEDS,
        };
        if quick {
            all[..1].to_vec()
        } else {
            all.to_vec()
        }
    }
}

/// A run the protocol refuses.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{role}: {message}")]
pub struct ProtocolError {
    /// What the scenario or seed was for (e.g. `tuning scenario`, `--ft-check-scenario`).
    pub role: String,
    /// Why it is refused.
    pub message: String,
}

/// The day of `scenario` that lies in the test season, and the test day it is close to.
pub fn test_season_day(scenario: &Scenario) -> Option<(NaiveDate, NaiveDate, &'static str)> {
    let test_days: Vec<(NaiveDate, &'static str)> = TEST_SCENARIOS
        .iter()
        .filter_map(|name| Scenario::by_name(name).ok())
        .flat_map(|t| (0..i64::from(t.days)).map(move |k| (t.date_of_day(k), t.name)))
        .collect();
    (0..i64::from(scenario.days)).find_map(|k| {
        let day = scenario.date_of_day(k);
        test_days.iter().find_map(|(test, name)| {
            // Dates compared by day of the year's cycle: a scenario of another year in the same
            // season is the same season.
            let distance = season_distance_days(day, *test);
            (distance <= TEST_SEASON_MARGIN_DAYS).then_some((day, *test, *name))
        })
    })
}

/// Days between `a` and `b` on the yearly cycle (0–183).
fn season_distance_days(a: NaiveDate, b: NaiveDate) -> i64 {
    use chrono::Datelike;
    let d = (i64::from(a.ordinal()) - i64::from(b.ordinal())).rem_euclid(365);
    d.min(365 - d)
}

/// Refuses `scenario` and `seed` for a run that chooses something (`role`: a tuning, the
/// learned rows' data, a gate's check day) unless both are of the development split.
pub fn require_development(role: &str, scenario: &str, seed: u64) -> Result<(), ProtocolError> {
    let refuse = |message: String| ProtocolError {
        role: role.to_owned(),
        message,
    };
    if TEST_SCENARIOS.contains(&scenario) {
        return Err(refuse(format!(
            "scenario {scenario} is a test scenario: choices are made on the development split only"
        )));
    }
    let value = Scenario::by_name(scenario).map_err(|e| refuse(e.to_string()))?;
    if let Some((day, test, name)) = test_season_day(&value) {
        return Err(refuse(format!(
            "scenario {scenario} has the day {day}, within {TEST_SEASON_MARGIN_DAYS} days of the test day {test} of {name}: a test-season day, and choices are made on the development split only"
        )));
    }
    if !DEVELOPMENT_SEEDS.contains(&seed) {
        return Err(refuse(format!(
            "seed {seed} is not a development seed ({}–{}): choices are made on the development split only",
            DEVELOPMENT_SEEDS.start(),
            DEVELOPMENT_SEEDS.end()
        )));
    }
    Ok(())
}

/// Checks an evaluation of `split` on `scenario` with `seeds`: the development split evaluates
/// development scenarios and seeds only; the test split evaluates on seeds outside the
/// development range (a development seed would mix the splits).
pub fn require_evaluation(
    split: Split,
    scenario: &str,
    seeds: &[u64],
) -> Result<(), ProtocolError> {
    match split {
        Split::Development => seeds
            .iter()
            .try_for_each(|s| require_development("development evaluation", scenario, *s)),
        Split::Test => match seeds.iter().find(|s| DEVELOPMENT_SEEDS.contains(s)) {
            Some(s) => Err(ProtocolError {
                role: "test evaluation".into(),
                message: format!(
                    "seed {s} is a development seed ({}–{}): the test split's weather seeds are never used in development",
                    DEVELOPMENT_SEEDS.start(),
                    DEVELOPMENT_SEEDS.end()
                ),
            }),
            None => Ok(()),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn development_runs_are_refused_on_test_scenarios_seasons_and_seeds() {
        assert_eq!(require_development("tuning", "april-training", 7), Ok(()));
        assert_eq!(require_development("gate", "april-15", 19), Ok(()));
        assert_eq!(
            require_development("eval", "october-development", 20),
            Ok(())
        );
        let e = require_development("tuning scenario", "november-test", 7).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("tuning scenario: scenario november-test is a test scenario"),
            "{e}"
        );
        // Not a test scenario by name, but a day of the test season.
        let e = require_development("--ft-check-scenario", "november-15", 3).unwrap_err();
        assert!(
            e.to_string().contains(
                "the day 2023-11-15, within 21 days of the test day 2023-11-14 of november-test"
            ),
            "{e}"
        );
        let e = require_development("gate check seed", "april-15", 101).unwrap_err();
        assert!(
            e.to_string()
                .contains("seed 101 is not a development seed (1–20)"),
            "{e}"
        );
        let e = require_development("tuning", "mars", 1).unwrap_err();
        assert!(e.to_string().contains("mars"), "{e}");
    }

    #[test]
    fn the_season_wraps_the_year_and_the_development_days_are_outside_it() {
        let d = |m, day| NaiveDate::from_ymd_opt(2023, m, day).unwrap_or_default();
        assert_eq!(season_distance_days(d(1, 2), d(12, 30)), 3);
        assert_eq!(season_distance_days(d(11, 14), d(10, 24)), 21);
        for name in [
            "april-15",
            "april-training",
            "october-development",
            "june-21",
        ] {
            let s = Scenario::by_name(name).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(test_season_day(&s), None, "{name}");
        }
    }

    #[test]
    fn evaluations_keep_the_splits_apart() {
        assert_eq!(
            require_evaluation(Split::Test, "november-test", &[101, 201]),
            Ok(())
        );
        let e = require_evaluation(Split::Test, "november-test", &[101, 3]).unwrap_err();
        assert!(
            e.to_string().contains("seed 3 is a development seed"),
            "{e}"
        );
        assert_eq!(
            require_evaluation(Split::Development, "october-development", &[1, 2]),
            Ok(())
        );
        assert!(require_evaluation(Split::Development, "october-development", &[101]).is_err());
        assert!(require_evaluation(Split::Development, "november-test", &[1]).is_err());
        assert_eq!(Split::Test.default_seeds(true), vec![101]);
        assert_eq!(Split::Development.default_seeds(false), vec![1, 2, 3, 4, 5]);
    }
}

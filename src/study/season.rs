//! `phagent study --season NAME`: does the nightly cycle earn its place over a season in
//! which the culture drifts (sim-plant's `spring-season`: an ageing culture, a new dilution
//! water, a pH-probe offset and its recalibration, a week of another harvest regime)?
//!
//! Protocol, per weather seed (a unit; units run in threads of their own):
//! 1. the first `training_days` days of the season under the nominal PI (`pid`): its
//!    transitions are the learned rows' training data, as at a new site;
//! 2. `pi-ff`'s constants, and `pi-tuned`'s gains after them, are tuned on those days (the
//!    study's procedure, [`tune_on`]);
//! 3. rows over the whole season: `pid`, `pi-ff`, `pi-tuned`, `pi-ff-weekly` (`pi-ff` re-tuned at the night that
//!    closes each later week, on that week), `rl` (one policy per training seed, trained
//!    on step 1's data, frozen), `rl-ft` (the same policies through the nightly cycle every
//!    night, [`crate::nightly`], with the study's nightly settings and gate);
//! 4. the score is the mean daily index over the last `scored_days` days, paired per
//!    (weather seed, training seed) with the study's bootstrap ([`paired`]).
//!
//! Nothing of the learned rows or of the cycle is chosen on a season: the settings are the
//! study's, frozen on the development split (`docs/experiments.md`). The learned rows act from
//! the first day (days in their own training data); only the scored days count.

use serde::Serialize;

use crate::agent::{train, PolicyArtifact, TrainConfig};
use crate::closed_loop::{self, DayIndices, Indices, PhInput};
use crate::control::{ControlConfig, Controller};
use crate::dataset::training_dataset;
use crate::study::learned::{
    rows_of_ticks, GateAccuracy, LearnedOptions, LearnedRunInput, NightRecord,
};
use crate::study::plants::Plant;
use crate::study::stats::{paired, PairedDifference};
use crate::study::{tune_on, Baseline, StudyError, StudyOptions, TuneGains, Tuning};

/// How a season is run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeasonOptions {
    /// The sim-plant scenario of the season.
    pub scenario: String,
    /// Weather seeds (the units).
    pub weather_seeds: Vec<u64>,
    /// Training seeds of the learned rows.
    pub train_seeds: Vec<u64>,
    /// Days of the PI's operation the learned rows train on and `pi-ff` is tuned on.
    pub training_days: u32,
    /// The last days of the season that are scored.
    pub scored_days: usize,
    /// Weather seeds run at once (threads).
    pub jobs: usize,
}

/// One row's run over the season.
#[derive(Clone, Debug, Serialize)]
pub struct SeasonRun {
    /// The row.
    pub controller: String,
    /// Weather seed.
    pub weather_seed: u64,
    /// Training seed (learned rows).
    pub train_seed: Option<u64>,
    /// The indices of every day.
    pub days: Vec<DayIndices>,
    /// The nights of `rl-ft`.
    pub nights: Vec<NightRecord>,
}

impl SeasonRun {
    /// Mean of `metric` over the last `n` days.
    pub fn mean_last(&self, n: usize, metric: fn(&Indices) -> f64) -> f64 {
        let scored = &self.days[self.days.len().saturating_sub(n)..];
        scored.iter().map(|d| metric(&d.indices)).sum::<f64>() / scored.len().max(1) as f64
    }
}

/// One paired comparison of the season's table.
#[derive(Clone, Debug, Serialize)]
pub struct SeasonComparison {
    /// The row.
    pub row: String,
    /// Its baseline.
    pub baseline: String,
    /// The index (`iae`, `cce`, `co2`).
    pub metric: String,
    /// The difference (row − baseline) of the mean daily index over the scored days.
    pub difference: Option<PairedDifference>,
}

/// The season's report.
#[derive(Clone, Debug, Serialize)]
pub struct SeasonReport {
    /// How it was run.
    pub options: SeasonOptions,
    /// The plant.
    pub plant: String,
    /// `pi-ff`'s constants per weather seed (tuned on its first days).
    pub tunings: Vec<(u64, Tuning)>,
    /// `pi-ff-weekly`'s constants per weather seed: each re-tuning's date (the night after
    /// which it applied) and constants.
    pub weekly_tunings: Vec<(u64, Vec<(chrono::NaiveDate, Tuning)>)>,
    /// Every run.
    pub runs: Vec<SeasonRun>,
    /// The paired comparisons.
    pub comparisons: Vec<SeasonComparison>,
    /// Per `rl-ft` run: days after the training days on which its IAE was above 1.10 × the
    /// same day's `pi-ff` IAE, and the days compared.
    pub days_above_pi_ff: Vec<(u64, u64, usize, usize)>,
    /// The gate judged by the next day, over every night of every `rl-ft` run.
    pub gate_accuracy: GateAccuracy,
}

/// One index of a day.
pub type Metric = fn(&Indices) -> f64;

/// The metrics of the table: name and index.
pub const METRICS: [(&str, Metric); 3] = [
    ("iae", |i| i.iae_ph_s),
    ("cce", |i| i.cce_l_min),
    ("co2", |i| i.co2_m3_per_day),
];

/// The rows, in table order.
pub const ROWS: [&str; 6] = ["pid", "pi-ff", "pi-tuned", "pi-ff-weekly", "rl", "rl-ft"];

/// Runs the season on `plant`; `progress` gets a line per finished run.
pub fn run_season(
    study: &StudyOptions,
    learned: &LearnedOptions,
    plant: &Plant,
    season: &SeasonOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<SeasonReport, StudyError> {
    let mut units: Vec<Result<Unit, StudyError>> = Vec::new();
    for chunk in season.weather_seeds.chunks(season.jobs.max(1)) {
        let done: Vec<_> = std::thread::scope(|scope| {
            let handles: Vec<_> = chunk
                .iter()
                .map(|w| {
                    scope.spawn(move || season_unit(study, learned, plant, season, *w, progress))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(StudyError::Night("a season unit panicked".into())))
                })
                .collect()
        });
        units.extend(done);
    }
    let (mut tunings, mut weekly_tunings) = (Vec::new(), Vec::new());
    let mut runs = Vec::new();
    for (w, unit) in season.weather_seeds.iter().zip(units) {
        let unit = unit?;
        tunings.push((*w, unit.tuning));
        weekly_tunings.push((*w, unit.weekly_tunings));
        runs.extend(unit.runs);
    }
    Ok(SeasonReport::new(
        season,
        &plant.name,
        tunings,
        weekly_tunings,
        runs,
    ))
}

fn run_classic(
    plant: &Plant,
    season: &SeasonOptions,
    weather_seed: u64,
    config: ControlConfig,
    days: Option<u32>,
) -> Result<closed_loop::RunOutput, StudyError> {
    let mut sim = plant.sim_config(&season.scenario, weather_seed)?;
    if let Some(d) = days {
        sim.days = d.min(sim.days);
    }
    let mut controller = Controller::new(config)?;
    Ok(closed_loop::run(sim, &mut controller, PhInput::LastSample)?)
}

/// `pi-ff-weekly`: `pi-ff` from the week-1 constants, re-tuned at the night that closes each
/// later week by the same procedure on that week (each grid point run from a copy of the plant
/// as it was a week before, [`closed_loop::LoopState::counterfactual`]); the new constants
/// drive the next week. Returns the run and the constants of each week (from the night after
/// which they applied).
fn run_pi_ff_weekly(
    study: &StudyOptions,
    plant: &Plant,
    season: &SeasonOptions,
    weather_seed: u64,
    base: ControlConfig,
    first: Tuning,
    days: Option<u32>,
) -> Result<(closed_loop::RunOutput, Vec<(chrono::NaiveDate, Tuning)>), StudyError> {
    const WEEK_S: f64 = 7.0 * 86_400.0;
    let mut sim = plant.sim_config(&season.scenario, weather_seed)?;
    if let Some(d) = days {
        sim.days = d.min(sim.days);
    }
    let mut controller = Controller::new(Baseline::PiFf.config(&base, &first))?;
    let mut week_start: Option<closed_loop::LoopState> = None;
    let mut night = 0u32;
    let mut tunings = Vec::new();
    let mut error: Option<StudyError> = None;
    let output = closed_loop::run_with_nightly(
        sim,
        &mut controller,
        PhInput::LastSample,
        |controller, ticks, state| {
            night += 1;
            if error.is_some() || night % 7 != 0 {
                return;
            }
            if let Some(start) = week_start.replace(state.clone()) {
                let tuned = tune_on(
                    study.quick,
                    study.cce_weight,
                    TuneGains::No,
                    &base,
                    |config| {
                        let (ticks, totals) =
                            start.counterfactual(&mut Controller::new(config)?, WEEK_S);
                        Ok(closed_loop::compute_indices(
                            &ticks,
                            start.tick_period_s(),
                            &totals,
                        ))
                    },
                    |_| {},
                );
                let swapped = tuned.and_then(|t| {
                    // At 23:59 the controller is idle: a fresh one loses no state that acts.
                    *controller = Controller::new(Baseline::PiFf.config(&base, &t.tuning))?;
                    Ok(t.tuning)
                });
                match swapped {
                    Ok(t) => {
                        let date = ticks.last().map(|t| t.time.local_date());
                        tunings.push((date.unwrap_or_default(), t));
                    }
                    Err(e) => error = Some(e),
                }
            }
        },
    )?;
    match error {
        Some(e) => Err(e),
        None => Ok((output, tunings)),
    }
}

/// What one weather seed gives.
struct Unit {
    tuning: Tuning,
    weekly_tunings: Vec<(chrono::NaiveDate, Tuning)>,
    runs: Vec<SeasonRun>,
}

/// Steps 1–3 of the module for one weather seed.
fn season_unit(
    study: &StudyOptions,
    learned: &LearnedOptions,
    plant: &Plant,
    season: &SeasonOptions,
    weather_seed: u64,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Unit, StudyError> {
    let base = study.base_config();
    let first_days = Some(season.training_days);
    let pi_week = run_classic(plant, season, weather_seed, base, first_days)?;
    let dataset = training_dataset(&rows_of_ticks(&pi_week.ticks)?)?;
    let tuning = tune_on(
        study.quick,
        study.cce_weight,
        TuneGains::Yes,
        &base,
        |config| Ok(run_classic(plant, season, weather_seed, config, first_days)?.indices),
        |_| {},
    )?
    .tuning;
    let gains = tuning.pi_gains.unwrap_or(base.pi.gains);
    progress(&format!(
        "season {} weather seed {weather_seed}: {} training transitions, pi-ff tuned (τ {:.0} s, k_ff {:.4}), pi-tuned Kp {:.1}, Ti {:.0} s",
        season.scenario,
        dataset.transitions.len(),
        tuning.ph_filter_time_constant_s,
        tuning.feedforward_l_min_per_w_m2,
        gains.kp_l_min_per_ph,
        gains.ti_s
    ));
    let classic = |name: &str, config| -> Result<SeasonRun, StudyError> {
        let output = run_classic(plant, season, weather_seed, config, None)?;
        progress(&format!("season weather seed {weather_seed}: {name} done"));
        Ok(SeasonRun {
            controller: name.to_owned(),
            weather_seed,
            train_seed: None,
            days: output.days,
            nights: Vec::new(),
        })
    };
    let mut runs = vec![
        classic("pid", base)?,
        classic("pi-ff", Baseline::PiFf.config(&base, &tuning))?,
        classic("pi-tuned", Baseline::PiTuned.config(&base, &tuning))?,
    ];
    let (weekly, weekly_tunings) =
        run_pi_ff_weekly(study, plant, season, weather_seed, base, tuning, None)?;
    progress(&format!(
        "season weather seed {weather_seed}: pi-ff-weekly done (re-tuned {} times)",
        weekly_tunings.len()
    ));
    runs.push(SeasonRun {
        controller: "pi-ff-weekly".to_owned(),
        weather_seed,
        train_seed: None,
        days: weekly.days,
        nights: Vec::new(),
    });
    let learned = LearnedOptions {
        pi_tuning: Some(tuning),
        gate_accuracy: true,
        ..learned.clone()
    };
    for train_seed in &season.train_seeds {
        let config = TrainConfig {
            seed: *train_seed,
            ..learned.train.clone()
        };
        let artifact: PolicyArtifact = train(&dataset, &config)?.artifact;
        let input = LearnedRunInput {
            options: study,
            plant,
            learned: &learned,
            historical: &dataset.transitions,
            artifact: &artifact,
            train_seed: *train_seed,
            weather_seed,
        };
        for (name, fine_tune) in [("rl", false), ("rl-ft", true)] {
            let sim = plant.sim_config(&season.scenario, weather_seed)?;
            let (output, nights) = input.run(sim, fine_tune)?;
            progress(&format!(
                "season weather seed {weather_seed}: {name} train seed {train_seed} done ({} of {} nights accepted)",
                nights.iter().filter(|n| n.accepted).count(),
                nights.len()
            ));
            runs.push(SeasonRun {
                controller: name.to_owned(),
                weather_seed,
                train_seed: Some(*train_seed),
                days: output.days,
                nights,
            });
        }
    }
    Ok(Unit {
        tuning,
        weekly_tunings,
        runs,
    })
}

/// `row[unit][training seed]` of `metric` over the scored days.
fn table(
    runs: &[SeasonRun],
    season: &SeasonOptions,
    row: &str,
    metric: fn(&Indices) -> f64,
) -> Vec<Vec<f64>> {
    season
        .weather_seeds
        .iter()
        .map(|w| {
            runs.iter()
                .filter(|r| r.controller == row && r.weather_seed == *w)
                .map(|r| r.mean_last(season.scored_days, metric))
                .collect()
        })
        .collect()
}

fn compare(runs: &[SeasonRun], season: &SeasonOptions) -> Vec<SeasonComparison> {
    let pairs = [
        ("rl-ft", "rl"),
        ("rl-ft", "pi-ff"),
        ("rl-ft", "pi-ff-weekly"),
        ("rl-ft", "pi-tuned"),
        ("rl-ft", "pid"),
        ("rl", "pi-ff"),
        ("pi-ff-weekly", "pi-ff"),
        ("pi-tuned", "pi-ff"),
        ("pi-ff", "pid"),
    ];
    let mut out = Vec::new();
    for (row, baseline) in pairs {
        for (metric, f) in METRICS {
            out.push(SeasonComparison {
                row: row.into(),
                baseline: baseline.into(),
                metric: metric.into(),
                difference: paired(
                    &table(runs, season, row, f),
                    &table(runs, season, baseline, f),
                ),
            });
        }
    }
    out
}

fn days_above(runs: &[SeasonRun], season: &SeasonOptions) -> Vec<(u64, u64, usize, usize)> {
    let skip = season.training_days as usize;
    runs.iter()
        .filter(|r| r.controller == "rl-ft")
        .filter_map(|r| {
            let pi_ff = runs
                .iter()
                .find(|p| p.controller == "pi-ff" && p.weather_seed == r.weather_seed)?;
            let compared: Vec<_> = r.days.iter().zip(&pi_ff.days).skip(skip).collect();
            let above = compared
                .iter()
                .filter(|(a, b)| a.indices.iae_ph_s > 1.10 * b.indices.iae_ph_s)
                .count();
            Some((
                r.weather_seed,
                r.train_seed.unwrap_or(0),
                above,
                compared.len(),
            ))
        })
        .collect()
}

impl SeasonReport {
    /// The report of `runs`: their paired comparisons, the days above pi-ff, the gate's
    /// accuracy; `tunings` and `weekly_tunings` per weather seed.
    pub fn new(
        season: &SeasonOptions,
        plant: &str,
        tunings: Vec<(u64, Tuning)>,
        weekly_tunings: Vec<(u64, Vec<(chrono::NaiveDate, Tuning)>)>,
        runs: Vec<SeasonRun>,
    ) -> SeasonReport {
        SeasonReport {
            options: season.clone(),
            plant: plant.to_owned(),
            tunings,
            weekly_tunings,
            comparisons: compare(&runs, season),
            days_above_pi_ff: days_above(&runs, season),
            gate_accuracy: GateAccuracy::of(runs.iter().flat_map(|r| &r.nights)),
            runs,
        }
    }

    /// The rows of [`ROWS`] that ran (a report written before `pi-tuned` existed has none of it).
    pub fn rows(&self) -> impl Iterator<Item = &'static str> + '_ {
        ROWS.into_iter()
            .filter(|row| self.runs.iter().any(|r| r.controller == *row))
    }

    /// The mean of `metric` over the scored days of every run of `row`.
    pub fn row_mean(&self, row: &str, metric: fn(&Indices) -> f64) -> f64 {
        let values: Vec<f64> = self
            .runs
            .iter()
            .filter(|r| r.controller == row)
            .map(|r| r.mean_last(self.options.scored_days, metric))
            .collect();
        values.iter().sum::<f64>() / values.len().max(1) as f64
    }

    /// The report as Markdown: the table, the comparisons, the gate.
    pub fn markdown(&self) -> String {
        let o = &self.options;
        let mut s = format!(
            "# Season `{}` on plant {}\n\nWeather seeds {:?}, training seeds {:?}; learned rows trained (and `pi-ff` tuned) on the first {} days under the PI; scored: the mean daily index over the last {} days.\n\n",
            o.scenario, self.plant, o.weather_seeds, o.train_seeds, o.training_days, o.scored_days
        );
        s.push_str(
            "| row | IAE (pH·s/day) | CCE (L/min/day) | CO2 (m³/day) |\n|---|---|---|---|\n",
        );
        for row in self.rows() {
            s.push_str(&format!(
                "| {row} | {:.1} | {:.1} | {:.3} |\n",
                self.row_mean(row, METRICS[0].1),
                self.row_mean(row, METRICS[1].1),
                self.row_mean(row, METRICS[2].1)
            ));
        }
        s.push_str("\nPaired differences (row − baseline), 95 % bootstrap interval over weather × training seeds:\n\n| row | vs | IAE | CCE | CO2 |\n|---|---|---|---|---|\n");
        let mut seen = Vec::new();
        let ran: Vec<&str> = self.rows().collect();
        for c in &self.comparisons {
            let both_ran = ran.contains(&c.row.as_str()) && ran.contains(&c.baseline.as_str());
            if !both_ran || seen.contains(&(c.row.clone(), c.baseline.clone())) {
                continue;
            }
            seen.push((c.row.clone(), c.baseline.clone()));
            let cell = |metric: &str| {
                self.comparisons
                    .iter()
                    .find(|x| x.row == c.row && x.baseline == c.baseline && x.metric == metric)
                    .and_then(|x| x.difference.as_ref())
                    .map_or("–".to_string(), |d| d.text())
            };
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                c.row,
                c.baseline,
                cell("iae"),
                cell("cce"),
                cell("co2")
            ));
        }
        s.push_str("\n`pi-ff` constants (τ s, k_ff L/min per W/m²): week 1 (with `pi-tuned`'s gains, Kp L/min per pH / Ti s, when tuned), then each weekly re-tuning of `pi-ff-weekly`:\n\n");
        for ((w, first), (_, weekly)) in self.tunings.iter().zip(&self.weekly_tunings) {
            let text = |t: &Tuning| {
                let gains = t.pi_gains.map_or_else(String::new, |g| {
                    format!(" (pi-tuned {:.1} / {:.0})", g.kp_l_min_per_ph, g.ti_s)
                });
                format!(
                    "{:.0} / {:.4}{gains}",
                    t.ph_filter_time_constant_s, t.feedforward_l_min_per_w_m2
                )
            };
            let later: Vec<String> = weekly
                .iter()
                .map(|(d, t)| format!("{d}: {}", text(t)))
                .collect();
            s.push_str(&format!(
                "- weather seed {w}: {}; {}\n",
                text(first),
                later.join(", ")
            ));
        }
        let nights: Vec<&NightRecord> = self.runs.iter().flat_map(|r| &r.nights).collect();
        let accepted = nights.iter().filter(|n| n.accepted).count();
        s.push_str(&format!(
            "\nThe gate: {accepted} of {} candidates accepted.\n",
            nights.len()
        ));
        let mut kinds: std::collections::BTreeMap<&str, usize> = Default::default();
        for n in nights.iter().filter(|n| !n.accepted) {
            *kinds
                .entry(n.refusal.as_deref().unwrap_or("unknown"))
                .or_default() += 1;
        }
        for (kind, count) in kinds {
            s.push_str(&format!("- refused by `{kind}`: {count}\n"));
        }
        s.push_str(&format!("\n{}\n", self.gate_accuracy.text()));
        s.push_str("\nDays (after the training days) with rl-ft's IAE above 1.10 × pi-ff's on the same day:\n\n");
        for (w, t, above, of) in &self.days_above_pi_ff {
            s.push_str(&format!(
                "- weather seed {w}, training seed {t}: {above} of {of}\n"
            ));
        }
        s
    }
}

impl SeasonReport {
    /// The season's plots in `dir`: `season-iae.png`, `season-cce.png`, `season-co2.png` (each
    /// row's daily index, the mean over its runs) and `season-gate.png` (per night, the share
    /// of `rl-ft` runs whose candidate was accepted: when the installed policy changed).
    pub fn write_plots(
        &self,
        dir: &std::path::Path,
    ) -> Result<Vec<std::path::PathBuf>, crate::study::plots::PlotError> {
        use crate::study::plots::{write_daily_chart, DailySeries};
        let mean_daily = |row: &str, metric: fn(&Indices) -> f64| -> Vec<(f64, f64)> {
            let runs: Vec<&SeasonRun> = self.runs.iter().filter(|r| r.controller == row).collect();
            let days = runs.iter().map(|r| r.days.len()).min().unwrap_or(0);
            (0..days)
                .map(|d| {
                    let sum: f64 = runs.iter().map(|r| metric(&r.days[d].indices)).sum();
                    (d as f64, sum / runs.len().max(1) as f64)
                })
                .collect()
        };
        let mut written = Vec::new();
        for ((metric, f), (title, unit)) in METRICS.iter().zip([
            ("daily IAE", "IAE (pH·s)"),
            ("daily CCE", "CCE (L/min)"),
            ("daily CO2", "CO2 (m³/day)"),
        ]) {
            let lines: Vec<DailySeries> = self
                .rows()
                .map(|row| DailySeries {
                    label: (*row).to_string(),
                    values: mean_daily(row, *f),
                })
                .collect();
            let path = dir.join(format!("season-{metric}.png"));
            written.push(write_daily_chart(
                &path,
                &format!("{} — {title}", self.options.scenario),
                unit,
                &lines,
            )?);
        }
        let ft: Vec<&SeasonRun> = self
            .runs
            .iter()
            .filter(|r| r.controller == "rl-ft")
            .collect();
        let nights = ft.iter().map(|r| r.nights.len()).min().unwrap_or(0);
        let accepted: Vec<(f64, f64)> = (0..nights)
            .map(|n| {
                let count = ft.iter().filter(|r| r.nights[n].accepted).count();
                (n as f64, count as f64 / ft.len().max(1) as f64)
            })
            .collect();
        let path = dir.join("season-gate.png");
        written.push(write_daily_chart(
            &path,
            &format!(
                "{} — rl-ft: share of runs whose night's candidate was installed",
                self.options.scenario
            ),
            "accepted share",
            &[DailySeries {
                label: "accepted".into(),
                values: accepted,
            }],
        )?);
        Ok(written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Weather seed 1, training seed 0, one training day, the last two days scored.
    fn one_seed_season() -> SeasonOptions {
        SeasonOptions {
            scenario: "spring-season".into(),
            weather_seeds: vec![1],
            train_seeds: vec![0],
            training_days: 1,
            scored_days: 2,
            jobs: 1,
        }
    }

    fn run(controller: &str, w: u64, t: Option<u64>, daily_iae: &[f64]) -> SeasonRun {
        let date = chrono::NaiveDate::from_ymd_opt(2023, 4, 20).unwrap_or_default();
        SeasonRun {
            controller: controller.into(),
            weather_seed: w,
            train_seed: t,
            days: daily_iae
                .iter()
                .enumerate()
                .map(|(k, iae)| DayIndices {
                    date: date + chrono::Duration::days(k as i64),
                    indices: Indices {
                        iae_ph_s: *iae,
                        cce_l_min: 10.0,
                        ..Indices::default()
                    },
                })
                .collect(),
            nights: Vec::new(),
        }
    }

    #[test]
    fn the_weekly_pi_ff_is_re_tuned_on_each_closed_week_and_is_pi_ff_until_then() {
        let study = StudyOptions::new(true, crate::study::protocol::Split::Development);
        let season = SeasonOptions {
            scenario: "spring-season".into(),
            weather_seeds: vec![7],
            train_seeds: vec![0],
            training_days: 7,
            scored_days: 5,
            jobs: 1,
        };
        let plant = Plant::nominal();
        let base = study.base_config();
        let first = Tuning::new(300.0, 0.0);
        let (weekly, tunings) = run_pi_ff_weekly(&study, &plant, &season, 7, base, first, Some(15))
            .unwrap_or_else(|e| panic!("{e}"));
        let fixed = run_classic(
            &plant,
            &season,
            7,
            Baseline::PiFf.config(&base, &first),
            Some(15),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        // One re-tuning: at the night closing the second week (the first week's night only
        // keeps the plant's state), on 3 May, the season's 14th day.
        assert_eq!(tunings.len(), 1, "{tunings:?}");
        let date = chrono::NaiveDate::from_ymd_opt(2023, 5, 3).unwrap_or_default();
        assert_eq!(tunings[0].0, date);
        assert_eq!(weekly.days.len(), 15);
        // Until then it is pi-ff with the week-1 constants, tick for tick.
        for (a, b) in weekly.days.iter().zip(&fixed.days).take(14) {
            assert_eq!(a.indices, b.indices, "{}", a.date);
        }
        // 300 s is not on the procedure's grid: the constants change, and with them the 15th day.
        assert_ne!(tunings[0].1, first);
        assert_ne!(weekly.days[14].indices, fixed.days[14].indices);
    }

    #[test]
    fn only_the_scored_days_count_and_worse_days_are_counted_after_the_training_days() {
        let season = SeasonOptions {
            scenario: "spring-season".into(),
            weather_seeds: vec![1, 2],
            train_seeds: vec![0, 1],
            training_days: 1,
            scored_days: 2,
            jobs: 1,
        };
        let mut runs = Vec::new();
        for w in [1, 2] {
            runs.push(run("pid", w, None, &[100.0, 100.0, 100.0, 100.0]));
            runs.push(run("pi-ff", w, None, &[50.0, 100.0, 50.0, 50.0]));
            for t in [0, 1] {
                // Worse than pi-ff on the unscored first days, 10 % better on the scored ones.
                runs.push(run("rl", w, Some(t), &[500.0, 500.0, 50.0, 50.0]));
                runs.push(run("rl-ft", w, Some(t), &[500.0, 500.0, 45.0, 45.0]));
            }
        }
        let comparisons = compare(&runs, &season);
        let find = |row: &str, base: &str, metric: &str| {
            comparisons
                .iter()
                .find(|c| c.row == row && c.baseline == base && c.metric == metric)
                .and_then(|c| c.difference)
                .unwrap_or_else(|| panic!("{row} vs {base} {metric} missing"))
        };
        let d = find("rl-ft", "pi-ff", "iae");
        assert!((d.mean - -5.0).abs() < 1e-9, "{d:?}");
        assert!((d.ci_low - -5.0).abs() < 1e-9 && (d.ci_high - -5.0).abs() < 1e-9);
        assert!(find("rl-ft", "rl", "cce").mean.abs() < 1e-12);
        // After the training day: day 1 is above 1.10 × pi-ff's, days 2 and 3 are not.
        let above = days_above(&runs, &season);
        assert_eq!(above.len(), 4);
        assert!(
            above.iter().all(|(_, _, n, of)| (*n, *of) == (1, 3)),
            "{above:?}"
        );
    }

    #[test]
    fn the_report_counts_refusals_by_kind_and_judges_the_gate_by_the_next_day() {
        let season = one_seed_season();
        let night = |n, accepted, refusal: Option<&str>, candidate, current| NightRecord {
            train_seed: 0,
            weather_seed: 1,
            night: n,
            date: None,
            seed: 0,
            buffer_days: 1,
            recent_transitions: 1,
            accepted,
            reason: refusal.map(|r| format!("gate: candidate x: {r} text")),
            refusal: refusal.map(str::to_owned),
            cost: None,
            next_day: Some(crate::study::learned::NextDayCosts { candidate, current }),
        };
        let mut ft = run("rl-ft", 1, Some(0), &[50.0, 50.0, 50.0]);
        ft.nights = vec![
            night(0, true, None, 40.0, 50.0),
            night(1, false, Some("worse-than-current"), 45.0, 50.0),
            night(2, false, Some("worse-than-current"), 55.0, 50.0),
            night(3, false, Some("outside-support"), 60.0, 50.0),
        ];
        let runs = vec![
            run("pid", 1, None, &[100.0, 100.0, 100.0]),
            run("pi-ff", 1, None, &[50.0, 50.0, 50.0]),
            run("pi-ff-weekly", 1, None, &[50.0, 48.0, 48.0]),
            run("rl", 1, Some(0), &[50.0, 50.0, 50.0]),
            ft,
        ];
        let tuning = Tuning::new(60.0, 0.002);
        let date = chrono::NaiveDate::from_ymd_opt(2023, 5, 3).unwrap_or_default();
        let report = SeasonReport::new(
            &season,
            "nominal",
            vec![(1, tuning)],
            vec![(1, vec![(date, tuning)])],
            runs,
        );
        let md = report.markdown();
        // A row that did not run (pi-tuned here) has no line in the table.
        assert!(!md.contains("| pi-tuned |"), "{md}");
        assert!(md.contains("| pi-ff-weekly | 48.0 |"), "{md}");
        assert!(md.contains("| pi-ff-weekly | pi-ff |"), "{md}");
        assert!(
            md.contains("- weather seed 1: 60 / 0.0020; 2023-05-03: 60 / 0.0020"),
            "{md}"
        );
        assert!(md.contains("1 of 4 candidates accepted"), "{md}");
        assert!(
            md.contains("- refused by `worse-than-current`: 2\n"),
            "{md}"
        );
        assert!(md.contains("- refused by `outside-support`: 1\n"), "{md}");
        assert!(
            md.contains("of 1 accepted candidates 0 did worse")
                && md.contains("of 3 refused candidates 1 would have done better"),
            "{md}"
        );
    }

    #[test]
    fn a_pi_tuned_run_gets_its_row_its_comparisons_and_its_gains() {
        let season = one_seed_season();
        let runs = vec![
            run("pid", 1, None, &[100.0, 100.0, 100.0]),
            run("pi-ff", 1, None, &[50.0, 50.0, 50.0]),
            run("pi-tuned", 1, None, &[50.0, 40.0, 40.0]),
            run("rl-ft", 1, Some(0), &[50.0, 45.0, 45.0]),
        ];
        let tuning = Tuning {
            pi_gains: Some(crate::control::PiGains {
                kp_l_min_per_ph: -40.0,
                ti_s: 420.0,
            }),
            ..Tuning::new(60.0, 0.004)
        };
        let report = SeasonReport::new(
            &season,
            "nominal",
            vec![(1, tuning)],
            vec![(1, Vec::new())],
            runs,
        );
        let md = report.markdown();
        assert!(md.contains("| pi-tuned | 40.0 |"), "{md}");
        assert!(md.contains("| pi-tuned | pi-ff |"), "{md}");
        assert!(md.contains("| rl-ft | pi-tuned |"), "{md}");
        assert!(
            md.contains("- weather seed 1: 60 / 0.0040 (pi-tuned -40.0 / 420);"),
            "{md}"
        );
        assert!(!md.contains("| pi-ff-weekly | "), "{md}");
    }
}

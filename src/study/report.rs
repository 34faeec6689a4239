//! The study's report: per plant and pooled over the plants, every row's means (active hours,
//! the per-controller and the common-mask IAE, CCE, CO2 per day, productivity) and its paired
//! differences against `pid`, `pi-ff` and (when it ran) `pi-tuned` with 95 % intervals
//! ([`stats`]).
//!
//! Pairing: a row's run on (plant, weather seed, training seed) against the baseline's run on
//! the same (plant, weather seed): the same weather, noise and harvests (common random
//! numbers). Pooled: the units of every plant together, the training seeds matched by position.

use serde::{Deserialize, Serialize};

use crate::closed_loop::Indices;
use crate::study::cells::{CellResult, StudyDesign};
use crate::study::mean_indices;
use crate::study::stats::{self, PairedDifference};

/// The metrics compared in pairs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// IAE over the row's own active ticks (the paper's), pH·s.
    pub iae_ph_s: PairedDifference,
    /// IAE over the common daylight mask, pH·s.
    pub iae_common_ph_s: PairedDifference,
    /// CCE, L/min.
    pub cce_l_min: PairedDifference,
    /// CO2 delivered, m³/day.
    pub co2_m3_per_day: PairedDifference,
    /// Net biomass productivity, g/m²/day.
    pub productivity_g_m2_day: PairedDifference,
}

/// One row of a table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RowSummary {
    /// The controller.
    pub controller: String,
    /// Runs averaged (units × training seeds).
    pub runs: usize,
    /// Offline gradient steps per policy (learned rows).
    pub gradient_steps_per_policy: Option<usize>,
    /// Mean over the runs.
    pub mean: Indices,
    /// Active hours per evaluated day.
    pub active_hours_per_day: f64,
    /// Paired against `pid` (absent when `pid` did not run).
    pub vs_pid: Option<Comparison>,
    /// Paired against `pi-ff` (absent when `pi-ff` did not run).
    pub vs_pi_ff: Option<Comparison>,
    /// Paired against `pi-tuned` (absent when `pi-tuned` did not run).
    #[serde(default)]
    pub vs_pi_tuned: Option<Comparison>,
    /// Paired against `rl` (the other learned rows, e.g. what fine-tuning adds to `rl-ft`).
    pub vs_rl: Option<Comparison>,
    /// Nights whose candidate the gate accepted, and nights (`rl-ft`).
    pub nights_accepted: Option<(usize, usize)>,
}

/// A table: one plant's, or the pooled one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// The plant, or `pooled`.
    pub plant: String,
    /// Rows in the design's controller order.
    pub rows: Vec<RowSummary>,
}

/// The document of a study (`--json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyReport {
    /// What was run.
    pub design: StudyDesign,
    /// Per plant.
    pub per_plant: Vec<Table>,
    /// Over every plant.
    pub pooled: Table,
    /// Every cell's raw results (tuning, per-run indices, nights).
    pub cells: Vec<CellResult>,
}

/// A row's values per unit (weather seed) and training seed on one plant.
fn matrix(cell: &CellResult, controller: &str, f: fn(&Indices) -> f64) -> Option<Vec<Vec<f64>>> {
    if let Some(b) = cell.baselines.iter().find(|b| b.controller == controller) {
        return Some(b.per_seed.iter().map(|i| vec![f(i)]).collect());
    }
    let l = cell.learned.iter().find(|l| l.controller == controller)?;
    let mut seeds: Vec<u64> = Vec::new();
    for r in &l.runs {
        if !seeds.contains(&r.train_seed) {
            seeds.push(r.train_seed);
        }
    }
    let mut units: Vec<u64> = Vec::new();
    for r in &l.runs {
        if !units.contains(&r.weather_seed) {
            units.push(r.weather_seed);
        }
    }
    Some(
        units
            .iter()
            .map(|w| {
                seeds
                    .iter()
                    .filter_map(|t| {
                        l.runs
                            .iter()
                            .find(|r| r.weather_seed == *w && r.train_seed == *t)
                            .map(|r| f(&r.indices))
                    })
                    .collect()
            })
            .collect(),
    )
}

fn all_runs(cell: &CellResult, controller: &str) -> Vec<Indices> {
    if let Some(b) = cell.baselines.iter().find(|b| b.controller == controller) {
        return b.per_seed.clone();
    }
    cell.learned
        .iter()
        .filter(|l| l.controller == controller)
        .flat_map(|l| l.runs.iter().map(|r| r.indices))
        .collect()
}

const METRICS: [fn(&Indices) -> f64; 5] = [
    |i| i.iae_ph_s,
    |i| i.iae_common_ph_s,
    |i| i.cce_l_min,
    |i| i.co2_m3_per_day,
    |i| i.productivity_g_m2_day,
];

fn compare(cells: &[&CellResult], controller: &str, baseline: &str) -> Option<Comparison> {
    let mut out = Vec::new();
    for f in METRICS {
        let mut row = Vec::new();
        let mut base = Vec::new();
        for cell in cells {
            row.extend(matrix(cell, controller, f)?);
            base.extend(matrix(cell, baseline, f)?);
        }
        out.push(stats::paired(&row, &base)?);
    }
    Some(Comparison {
        iae_ph_s: out[0],
        iae_common_ph_s: out[1],
        cce_l_min: out[2],
        co2_m3_per_day: out[3],
        productivity_g_m2_day: out[4],
    })
}

fn table(name: &str, design: &StudyDesign, cells: &[&CellResult]) -> Table {
    let rows = design
        .controllers
        .iter()
        .map(|c| {
            let runs: Vec<Indices> = cells.iter().flat_map(|cell| all_runs(cell, c)).collect();
            let mean = mean_indices(&runs);
            let against = |b: &str| {
                if c == b {
                    None
                } else {
                    compare(cells, c, b)
                }
            };
            let learned_rows = || cells.iter().flat_map(|cell| cell.learned.iter());
            let nights: Vec<bool> = learned_rows()
                .filter(|l| l.controller == *c)
                .flat_map(|l| l.nights.iter().map(|n| n.accepted))
                .collect();
            RowSummary {
                controller: c.clone(),
                runs: runs.len(),
                gradient_steps_per_policy: cells
                    .iter()
                    .flat_map(|cell| cell.learned.iter())
                    .find(|l| l.controller == *c)
                    .map(|l| l.gradient_steps_per_policy),
                active_hours_per_day: if mean.evaluated_days > 0.0 {
                    mean.active_time_s / 3600.0 / mean.evaluated_days
                } else {
                    0.0
                },
                mean,
                vs_pid: against("pid"),
                vs_pi_ff: against("pi-ff"),
                vs_pi_tuned: against("pi-tuned"),
                vs_rl: if learned_rows().any(|l| l.controller == *c) {
                    against("rl")
                } else {
                    None
                },
                nights_accepted: (!nights.is_empty())
                    .then(|| (nights.iter().filter(|a| **a).count(), nights.len())),
            }
        })
        .collect();
    Table {
        plant: name.to_owned(),
        rows,
    }
}

/// The report of `design` from its cells (in cell order).
pub fn build(design: &StudyDesign, mut cells: Vec<CellResult>) -> StudyReport {
    for c in &mut cells {
        c.traces.clear();
        for l in &mut c.learned {
            l.first_day = None;
        }
    }
    let per_plant = cells
        .iter()
        .map(|c| table(&c.plant, design, &[c]))
        .collect();
    let all: Vec<&CellResult> = cells.iter().collect();
    let pooled = table("pooled", design, &all);
    StudyReport {
        design: design.clone(),
        per_plant,
        pooled,
        cells,
    }
}

fn ci_cell(c: Option<&PairedDifference>) -> String {
    c.map_or("–".to_owned(), PairedDifference::text)
}

/// One table in Markdown (the `pi-tuned` columns only when `pi-tuned` ran).
pub fn markdown(table: &Table) -> String {
    let tuned = table.rows.iter().any(|r| r.vs_pi_tuned.is_some());
    let (tuned_head, tuned_rule) = if tuned {
        (" IAE vs pi-tuned | CCE vs pi-tuned |", "---|---|")
    } else {
        ("", "")
    };
    let mut s = format!(
        "**{}**\n\n| controller | runs | active (h/day) | IAE (pH·s) | IAE common mask (pH·s) | CCE (L/min) | CO2 (m³/day) | productivity (g/m²/day) | IAE vs pid | CCE vs pid | IAE vs pi-ff | IAE common vs pi-ff | CCE vs pi-ff | productivity vs pi-ff |{tuned_head}\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|{tuned_rule}\n",
        table.plant
    );
    for r in &table.rows {
        let m = &r.mean;
        let pid = r.vs_pid.as_ref();
        let ff = r.vs_pi_ff.as_ref();
        let tuned_cells = if tuned {
            let t = r.vs_pi_tuned.as_ref();
            format!(
                " {} | {} |",
                ci_cell(t.map(|c| &c.iae_ph_s)),
                ci_cell(t.map(|c| &c.cce_l_min))
            )
        } else {
            String::new()
        };
        s.push_str(&format!(
            "| {} | {} | {:.2} | {:.1} | {:.1} | {:.1} | {:.3} | {:.2} | {} | {} | {} | {} | {} | {} |{tuned_cells}\n",
            r.controller,
            r.runs,
            r.active_hours_per_day,
            m.iae_ph_s,
            m.iae_common_ph_s,
            m.cce_l_min,
            m.co2_m3_per_day,
            m.productivity_g_m2_day,
            ci_cell(pid.map(|c| &c.iae_ph_s)),
            ci_cell(pid.map(|c| &c.cce_l_min)),
            ci_cell(ff.map(|c| &c.iae_ph_s)),
            ci_cell(ff.map(|c| &c.iae_common_ph_s)),
            ci_cell(ff.map(|c| &c.cce_l_min)),
            ci_cell(ff.map(|c| &c.productivity_g_m2_day)),
        ));
    }
    s
}

/// The whole report in Markdown: the pooled table first, then each plant's (when there are
/// several), then the budgets and how to read the intervals.
pub fn render(report: &StudyReport) -> String {
    let d = &report.design;
    let mut s = format!(
        "Split {} · scenario {} · weather seeds {:?} · plants {} · training seeds {:?}\n\n",
        d.options.split.name(),
        d.options.evaluation_scenario,
        d.options.weather_seeds,
        d.plants
            .iter()
            .map(|p| p.name.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        d.learned.train_seeds,
    );
    s.push_str(&markdown(&report.pooled));
    // With one plant its table is the pooled one.
    if report.per_plant.len() > 1 {
        for t in &report.per_plant {
            s.push('\n');
            s.push_str(&markdown(t));
        }
    }
    let budgets: Vec<String> = report
        .pooled
        .rows
        .iter()
        .filter_map(|r| {
            r.gradient_steps_per_policy
                .map(|g| format!("{} {g}", r.controller))
        })
        .collect();
    if !budgets.is_empty() {
        s.push_str(&format!(
            "\nGradient steps per policy (offline): {}.\n",
            budgets.join(", ")
        ));
    }
    for r in &report.pooled.rows {
        if let Some(v) = &r.vs_rl {
            s.push_str(&format!(
                "{} vs rl (pooled): IAE {}, CCE {}",
                r.controller,
                v.iae_ph_s.text(),
                v.cce_l_min.text()
            ));
            if let Some((accepted, nights)) = r.nights_accepted {
                s.push_str(&format!(
                    "; the gate accepted {accepted} of {nights} nights"
                ));
            }
            s.push_str(".\n");
        }
    }
    s.push_str(
        "Differences: row − baseline, % of the baseline's mean, paired on (plant, weather seed, training seed), [95 % interval: two-way bootstrap over units and training seeds]. IAE: the controller's own active ticks; IAE common mask: every tick above 100 W/m².\n",
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::learned::{LearnedResult, LearnedRun};
    use crate::study::ControllerResult;

    fn indices(iae: f64, cce: f64) -> Indices {
        Indices {
            iae_ph_s: iae,
            iae_common_ph_s: iae + 10.0,
            cce_l_min: cce,
            co2_m3_per_day: 1.0,
            productivity_g_m2_day: 10.0,
            active_time_s: 8.0 * 3600.0,
            evaluated_days: 1.0,
            ..Indices::default()
        }
    }

    fn baseline(name: &str, iae: &[f64]) -> ControllerResult {
        let per_seed: Vec<Indices> = iae.iter().map(|x| indices(*x, 100.0)).collect();
        ControllerResult {
            controller: name.into(),
            ph_filter_time_constant_s: 0.0,
            feedforward_l_min_per_w_m2: 0.0,
            pi_gains: Default::default(),
            mean: mean_indices(&per_seed),
            per_seed,
        }
    }

    fn cell(plant: &str, pid: &[f64], ff: &[f64], rl: &[[f64; 2]]) -> CellResult {
        let runs: Vec<LearnedRun> = (0..2)
            .flat_map(|t| {
                rl.iter().enumerate().map(move |(w, v)| LearnedRun {
                    train_seed: t,
                    weather_seed: 101 + w as u64,
                    indices: indices(v[t as usize], 50.0),
                })
            })
            .collect();
        let rl = LearnedResult {
            controller: "rl".into(),
            gradient_steps_per_policy: 7000,
            mean: mean_indices(&runs.iter().map(|r| r.indices).collect::<Vec<_>>()),
            iae_sd_ph_s: 0.0,
            cce_sd_l_min: 0.0,
            runs,
            nights: Vec::new(),
            first_day: None,
        };
        // rl-ft: 2 pH·s below rl on every run, one of its two nights accepted.
        let night = |accepted| crate::study::learned::NightRecord {
            train_seed: 0,
            weather_seed: 101,
            night: 0,
            date: None,
            seed: 0,
            buffer_days: 1,
            recent_transitions: 10,
            accepted,
            reason: None,
            refusal: None,
            cost: None,
            next_day: None,
        };
        let ft = LearnedResult {
            controller: "rl-ft".into(),
            runs: rl
                .runs
                .iter()
                .map(|r| LearnedRun {
                    indices: indices(r.indices.iae_ph_s - 2.0, 50.0),
                    ..*r
                })
                .collect(),
            nights: vec![night(true), night(false)],
            ..rl.clone()
        };
        CellResult {
            cell: 0,
            plant: plant.into(),
            tuning: None,
            baselines: vec![baseline("pid", pid), baseline("pi-ff", ff)],
            learned: vec![rl, ft],
            traces: Vec::new(),
        }
    }

    #[test]
    fn rows_are_paired_per_plant_and_pooled() {
        let mut design = StudyDesign::example();
        design.controllers = vec!["pid".into(), "pi-ff".into(), "rl".into(), "rl-ft".into()];
        let a = cell(
            "a",
            &[200.0, 210.0],
            &[150.0, 160.0],
            &[[140.0, 141.0], [150.0, 151.0]],
        );
        let b = cell(
            "b",
            &[300.0, 310.0],
            &[250.0, 260.0],
            &[[245.0, 246.0], [255.0, 256.0]],
        );
        let report = build(&design, vec![a, b]);
        assert_eq!(report.per_plant.len(), 2);
        let rl = &report.pooled.rows[2];
        assert_eq!((rl.controller.as_str(), rl.runs), ("rl", 8));
        assert_eq!(rl.gradient_steps_per_policy, Some(7000));
        assert!((rl.active_hours_per_day - 8.0).abs() < 1e-12);
        let ff = rl.vs_pi_ff.unwrap_or_else(|| panic!("no pi-ff comparison"));
        // Plant a: −9.5 on average, plant b: −4.5; pooled −7.
        assert!((ff.iae_ph_s.mean + 7.0).abs() < 1e-9, "{:?}", ff.iae_ph_s);
        assert_eq!((ff.iae_ph_s.units, ff.iae_ph_s.train_seeds), (4, 2));
        assert!(ff.iae_ph_s.ci_high < 0.0, "{:?}", ff.iae_ph_s);
        assert!((ff.cce_l_min.mean + 50.0).abs() < 1e-12);
        let a_rl = &report.per_plant[0].rows[2];
        let a_ff = a_rl.vs_pi_ff.unwrap_or_else(|| panic!("no comparison"));
        assert!((a_ff.iae_ph_s.mean + 9.5).abs() < 1e-9);
        assert!(report.pooled.rows[0].vs_pid.is_none(), "pid against itself");
        assert!(rl.vs_rl.is_none() && report.pooled.rows[1].vs_rl.is_none());
        let ft = &report.pooled.rows[3];
        let vs_rl = ft.vs_rl.unwrap_or_else(|| panic!("no rl comparison"));
        assert!((vs_rl.iae_ph_s.mean + 2.0).abs() < 1e-9, "{vs_rl:?}");
        assert_eq!(
            ft.nights_accepted,
            Some((2, 4)),
            "two plants, one of two nights each"
        );
        let text = render(&report);
        assert!(
            text.contains("rl-ft vs rl (pooled): IAE -1.0 % ["),
            "{text}"
        );
        assert!(text.contains("the gate accepted 2 of 4 nights."), "{text}");
        assert!(text.contains("| rl | 8 | 8.00 |"), "{text}");
        assert!(
            text.contains("Gradient steps per policy (offline): rl 7000, rl-ft 7000."),
            "{text}"
        );
        assert!(
            text.contains("**pooled**") && text.contains("**b**"),
            "{text}"
        );
    }
}

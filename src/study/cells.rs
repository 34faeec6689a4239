//! A study as independent cells: the [`StudyDesign`] (everything the study runs, plants'
//! settings included, so it is self-contained) splits into one cell per plant; each cell tunes
//! that plant's baselines, trains its learned rows on its own PI data and evaluates every row
//! on every weather seed. Cells share nothing, so they run in any order, in parallel processes
//! or on other machines (`phagent study --plan FILE`, `--cell K`, `--merge DIR`), and the
//! merged report is the one a single process gives (a test checks it).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::study::learned::{self, Learned, LearnedOptions, LearnedResult};
use crate::study::plants::{self, Plant};
use crate::study::plots::ControllerTrace;
use crate::study::{self, Baseline, ControllerResult, StudyError, StudyOptions, TuningReport};

/// The version of the design and cell files.
pub const FORMAT: u32 = 1;

/// Everything a study runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyDesign {
    /// [`FORMAT`].
    pub format: u32,
    /// Rows, in table order.
    pub controllers: Vec<String>,
    /// Split, seeds, scenarios, tuning.
    pub options: StudyOptions,
    /// The learned rows' training, fine-tuning and gate.
    pub learned: LearnedOptions,
    /// The plants, one cell each.
    pub plants: Vec<Plant>,
}

/// What one cell produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// Its index in the design.
    pub cell: usize,
    /// Its plant.
    pub plant: String,
    /// The plant's tuning of `pi-filt` / `pi-ff` (when a tuned or learned row ran).
    pub tuning: Option<TuningReport>,
    /// The baseline rows.
    pub baselines: Vec<ControllerResult>,
    /// The learned rows.
    pub learned: Vec<LearnedResult>,
    /// The first evaluated day of each row, when the run asked for them (for plots; kept in
    /// the process that ran the cell, not in its file).
    #[serde(skip)]
    pub traces: Vec<ControllerTrace>,
}

/// A cell's file: the design it belongs to and its result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellFile {
    /// The design.
    pub design: StudyDesign,
    /// The result.
    pub result: CellResult,
}

impl StudyDesign {
    /// A small design for tests and documentation: the development split, quick, the nominal
    /// plant, `pid` only.
    pub fn example() -> StudyDesign {
        StudyDesign {
            format: FORMAT,
            controllers: vec!["pid".into()],
            options: StudyOptions::new(true, study::protocol::Split::Development),
            learned: LearnedOptions::new(true),
            plants: vec![Plant::nominal()],
        }
    }

    /// The rows split into baselines and learned rows, or the first unknown name.
    pub fn rows(&self) -> Result<(Vec<Baseline>, Vec<Learned>), StudyError> {
        let mut baselines = Vec::new();
        let mut learned_rows = Vec::new();
        for c in &self.controllers {
            match Learned::parse(c) {
                Some(l) => learned_rows.push(l),
                None => baselines.push(Baseline::parse(c)?),
            }
        }
        Ok((baselines, learned_rows))
    }

    /// Refuses a design the protocol or the tables cannot take: an unknown row or format, no
    /// plant, two plants of one name, tuning, data or a gate off the development split, an
    /// evaluation mixing the splits.
    pub fn validate(&self) -> Result<(), StudyError> {
        if self.format != FORMAT {
            return Err(StudyError::Cells(format!(
                "format {}: this build reads format {FORMAT}",
                self.format
            )));
        }
        let (_, learned_rows) = self.rows()?;
        if self.plants.is_empty() {
            return Err(StudyError::Cells("the design has no plant".into()));
        }
        plants::require_distinct(&self.plants)?;
        self.options.validate()?;
        if !learned_rows.is_empty() {
            self.learned.validate(&self.options.training_scenario)?;
        }
        Ok(())
    }

    /// The number of cells.
    pub fn cells(&self) -> usize {
        self.plants.len()
    }

    /// Runs cell `k`, keeping the first evaluated day of each row when `traces`; `progress`
    /// gets a line per finished step.
    pub fn run_cell(
        &self,
        k: usize,
        traces: bool,
        mut progress: impl FnMut(&str),
    ) -> Result<CellResult, StudyError> {
        self.validate()?;
        let plant = self.plants.get(k).ok_or_else(|| {
            StudyError::Cells(format!("cell {k}: the design has {} cells", self.cells()))
        })?;
        let (baselines, learned_rows) = self.rows()?;
        let needs_tuning =
            !learned_rows.is_empty() || baselines.iter().any(|b| *b != Baseline::Pid);
        let tuning = if needs_tuning {
            let report = study::tune_baselines(&self.options, plant, |p| {
                progress(&format!(
                    "plant {}: tuning τ {:.0} s, k_ff {:.4}, Kp {:.1}, Ti {:.0} s: IAE {:.1}, CCE {:.1}, J {:.1}",
                    plant.name,
                    p.ph_filter_time_constant_s,
                    p.feedforward_l_min_per_w_m2,
                    p.pi_gains.kp_l_min_per_ph,
                    p.pi_gains.ti_s,
                    p.indices.iae_ph_s,
                    p.indices.cce_l_min,
                    p.objective
                ));
            })?;
            if report.at_grid_edge {
                progress(&format!(
                    "plant {}: warning: a tuned constant is at the edge of its grid",
                    plant.name
                ));
            }
            Some(report)
        } else {
            None
        };
        let constants = tuning
            .as_ref()
            .map_or(study::Tuning::new(0.0, 0.0), |t| t.tuning);
        let baseline_results = study::evaluate(&self.options, plant, &baselines, &constants)?;
        let learned_options = LearnedOptions {
            pi_tuning: tuning.as_ref().map(|t| t.tuning),
            ..self.learned.clone()
        };
        let learned_results = learned::evaluate_learned(
            &self.options,
            plant,
            &learned_options,
            &learned_rows,
            &mut progress,
        )?;
        let mut first_days = Vec::new();
        if traces {
            first_days = study::baseline_first_day_traces(&self.options, plant, &baseline_results)?;
            first_days.extend(learned_results.iter().filter_map(|l| l.first_day.clone()));
        }
        Ok(CellResult {
            cell: k,
            plant: plant.name.clone(),
            tuning,
            baselines: baseline_results,
            learned: learned_results,
            traces: first_days,
        })
    }
}

/// The path of cell `k`'s file in `dir`.
pub fn cell_path(dir: &Path, k: usize) -> PathBuf {
    dir.join(format!("cell-{k}.json"))
}

/// Reads every `cell-*.json` of `dir`: one design, each cell exactly once, in cell order.
pub fn read_cells(dir: &Path) -> Result<(StudyDesign, Vec<CellResult>), StudyError> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| StudyError::Cells(format!("directory {}: {e}", dir.display())))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("cell-") && n.ends_with(".json"))
        })
        .collect();
    files.sort();
    let mut design: Option<StudyDesign> = None;
    let mut cells: Vec<CellResult> = Vec::new();
    for path in &files {
        let text = std::fs::read_to_string(path)
            .map_err(|e| StudyError::Cells(format!("file {}: {e}", path.display())))?;
        let file: CellFile = serde_json::from_str(&text)
            .map_err(|e| StudyError::Cells(format!("file {}: {e}", path.display())))?;
        match &design {
            None => design = Some(file.design),
            Some(d) if *d != file.design => {
                return Err(StudyError::Cells(format!(
                    "file {}: a cell of another design than {}",
                    path.display(),
                    files[0].display()
                )))
            }
            Some(_) => {}
        }
        if cells.iter().any(|c| c.cell == file.result.cell) {
            return Err(StudyError::Cells(format!(
                "file {}: cell {} is there twice",
                path.display(),
                file.result.cell
            )));
        }
        cells.push(file.result);
    }
    let design = design.ok_or_else(|| {
        StudyError::Cells(format!("directory {}: no cell-*.json file", dir.display()))
    })?;
    cells.sort_by_key(|c| c.cell);
    let missing: Vec<usize> = (0..design.cells())
        .filter(|k| !cells.iter().any(|c| c.cell == *k))
        .collect();
    if !missing.is_empty() || cells.len() != design.cells() {
        return Err(StudyError::Cells(format!(
            "directory {}: cells {missing:?} of {} are missing",
            dir.display(),
            design.cells()
        )));
    }
    Ok((design, cells))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::report;

    /// A design with two plants, tuned and learned rows, the tiniest budgets.
    fn tiny_design() -> StudyDesign {
        let mut d = StudyDesign::example();
        d.controllers = vec!["pid".into(), "pi-ff".into(), "rl".into(), "rl-ft".into()];
        d.options.evaluation_scenario = "october-development".into();
        d.options.training_scenario = "april-15".into();
        d.plants = vec![
            Plant::nominal(),
            Plant::variant("alkalinity-5").unwrap_or_else(|e| panic!("{e}")),
        ];
        d.learned.train_seeds = vec![3];
        d.learned.train.hidden_units = 8;
        d.learned.train.epochs = 1;
        d.learned.train.gradient_steps_per_epoch = 30;
        d.learned.train.critic_pretraining_steps = 10;
        d.learned.fine_tune_epochs = 1;
        d.learned.fine_tune_steps_per_epoch = 5;
        // The nominal check day: the twin's estimate would cost most of the test's time and is
        // the subject of other tests; the merge is the same either way.
        d.learned.check = crate::nightly::CheckPlant::Model;
        d
    }

    #[test]
    fn cells_in_any_order_through_their_files_merge_into_the_single_process_report() {
        tch::set_num_threads(1);
        let design = tiny_design();
        let serial: Vec<CellResult> = (0..design.cells())
            .map(|k| design.run_cell(k, k == 0, |_| {}))
            .collect::<Result<_, _>>()
            .unwrap_or_else(|e| panic!("{e}"));
        let single = report::build(&design, serial);

        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        for k in (0..design.cells()).rev() {
            let result = design
                .run_cell(k, false, |_| {})
                .unwrap_or_else(|e| panic!("{e}"));
            let file = CellFile {
                design: design.clone(),
                result,
            };
            let text = serde_json::to_string(&file).unwrap_or_default();
            std::fs::write(cell_path(dir.path(), k), text).unwrap_or_default();
        }
        let (read_design, cells) = read_cells(dir.path()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read_design, design);
        let merged = report::build(&read_design, cells);
        let (a, b) = (
            serde_json::to_string(&merged).unwrap_or_default(),
            serde_json::to_string(&single).unwrap_or_default(),
        );
        let at = a
            .bytes()
            .zip(b.bytes())
            .position(|(x, y)| x != y)
            .unwrap_or(0);
        assert!(
            merged == single,
            "the merged report differs from the single-process one at {at}: {} / {}",
            &a[at.saturating_sub(200)..(at + 100).min(a.len())],
            &b[at.saturating_sub(200)..(at + 100).min(b.len())]
        );
        assert_eq!(
            serde_json::to_string(&merged).unwrap_or_default(),
            serde_json::to_string(&single).unwrap_or_default()
        );
        assert_eq!(merged.per_plant[1].plant, "alkalinity-5");
        assert_ne!(
            merged.per_plant[0].rows[0].mean, merged.per_plant[1].rows[0].mean,
            "another plant, other numbers"
        );

        std::fs::remove_file(cell_path(dir.path(), 1)).unwrap_or_default();
        let e = read_cells(dir.path()).unwrap_err().to_string();
        assert!(e.contains("cells [1] of 2 are missing"), "{e}");
    }

    #[test]
    fn designs_off_the_protocol_are_refused() {
        let mut d = StudyDesign::example();
        assert!(d.validate().is_ok());
        d.controllers.push("mpc".into());
        assert!(matches!(d.validate(), Err(StudyError::UnknownController(n)) if n == "mpc"));
        let mut d = StudyDesign::example();
        d.controllers.push("rl-ft".into());
        d.learned.validation_scenario = "november-test".into();
        let e = d.validate().unwrap_err().to_string();
        assert!(e.contains("november-test is a test scenario"), "{e}");
        let mut d = StudyDesign::example();
        d.plants.push(Plant::nominal());
        assert!(d
            .validate()
            .unwrap_err()
            .to_string()
            .contains("given twice"));
        let mut d = StudyDesign::example();
        d.format = 9;
        assert!(d.validate().unwrap_err().to_string().contains("format 9"));
    }
}

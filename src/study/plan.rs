//! `phagent study` and `phagent tune` as a plan: every option of the command line (the
//! binary flattens this type), what each maps to, and the run itself — the design, its cells
//! (in this process, in child processes, or one cell of a plan file), the merged report, the
//! tables, the plots and the JSON document.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use crate::agent::{ActorBase, Residual};
use crate::error::Error;
use crate::nightly::CheckPlant;
use crate::output;
use crate::study::cells::{self, CellFile, CellResult, StudyDesign};
use crate::study::learned::LearnedOptions;
use crate::study::plants::{self, Plant};
use crate::study::protocol::Split;
use crate::study::report::{self, StudyReport};
use crate::study::season::SeasonOptions;
use crate::study::{self, GridPoint, StudyOptions, TuningReport};
use crate::training;

/// The options of `study` and `tune`.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct StudyPlan {
    /// Coarse tuning grids, one weather seed, two training seeds, the nominal plant only
    /// (unless `--plant` / `--plant-variant` name plants).
    #[arg(long)]
    pub quick: bool,
    /// The split the study reports: `test` (the November days, seeds 101–105, the nominal
    /// plant and four variants) or `development` (`october-development`, seeds 1–5, the
    /// nominal plant), where every sweep runs (`docs/evaluation.md`).
    #[arg(long, value_enum, default_value_t = Split::Test)]
    pub split: Split,
    /// Weather seeds of the evaluation runs (comma-separated); default the split's.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Option<Vec<u64>>,
    /// A plant settings file (sim-plant `--params` format; repeatable): the study runs these
    /// plants (with `--plant-variant`'s) instead of the split's ensemble.
    #[arg(long = "plant")]
    pub plant_files: Vec<PathBuf>,
    /// A documented plant variant of sim-plant by name (`sim-plant/params/variants/`;
    /// repeatable; `nominal` for the calibrated defaults, `all` for the nominal plant and
    /// every variant).
    #[arg(long = "plant-variant")]
    pub plant_variants: Vec<String>,
    /// `rl-paper` trains with the paper's own budget (4 000 epochs × 500 steps = 2 000 000
    /// steps, at 4.5–7.5 ms per step about 2.5–4 h per policy on one core) instead of the
    /// study's.
    #[arg(long)]
    pub paper_budget: bool,
    /// Cells (plants) run at once, each in its own process; default the machine's cores.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// With `--cell`: the design file to run a cell of. Alone: write the design here (one
    /// cell per plant) and run nothing.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Run cell K of `--plan` and write `cell-K.json` into `--out`.
    #[arg(long, requires_all = ["plan", "out"])]
    pub cell: Option<usize>,
    /// The directory of `--cell`'s result.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Build the report from the `cell-*.json` files of this directory.
    #[arg(long, conflicts_with_all = ["plan", "cell"])]
    pub merge: Option<PathBuf>,
    /// Use the daemon's default activation rule (hysteresis, delays) instead of the paper's.
    #[arg(long)]
    pub hysteresis: bool,
    /// Weight w of CCE in the tuning objective IAE + w·CCE.
    #[arg(long, default_value_t = 1.0)]
    pub cce_weight: f64,
    /// Write the full results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Training seeds of every learned row (comma-separated); default 0,1 (quick) or 0,1,2,3,4.
    #[arg(long, value_delimiter = ',')]
    pub train_seeds: Option<Vec<u64>>,
    /// Hyperparameter preset of `rl` / `rl-ft` (paper, td3-bc, behaviour-cloning, residual;
    /// default residual). `paper`
    /// takes every setting the paper states (DDPG, 256 units, Adam 1e−5 / 1e−4, γ 0.9, τ 0.01,
    /// batch 64, the raw observation); the others keep the study's width, rates and budget.
    #[arg(long = "preset", alias = "rl-preset")]
    pub rl_preset: Option<String>,
    /// A training config file for `rl` / `rl-ft` (TOML: `preset` and any training key; unknown
    /// keys refused): a preset it names starts from that preset's own values, else from the
    /// study's defaults (or `--preset`'s); the `--rl-*` and `--ft-*` options apply on top.
    #[arg(long)]
    pub train_config: Option<PathBuf>,
    /// Discount factor γ of `rl` / `rl-ft`.
    #[arg(long)]
    pub rl_gamma: Option<f64>,
    /// Offline training epochs of every learned row (`rl-paper` and `rl-td3bc` keep the study's
    /// budget, and their presets' other settings).
    #[arg(long)]
    pub rl_epochs: Option<usize>,
    /// Gradient steps per epoch of the offline training.
    #[arg(long)]
    pub rl_steps_per_epoch: Option<usize>,
    /// TD3+BC's α of `rl` / `rl-ft` (0: pure behaviour cloning).
    #[arg(long)]
    pub rl_alpha: Option<f64>,
    /// Weight of the BC term.
    #[arg(long)]
    pub rl_bc_weight: Option<f64>,
    /// Adam learning rate of actor and critics.
    #[arg(long)]
    pub rl_learning_rate: Option<f64>,
    /// Units per hidden layer.
    #[arg(long)]
    pub rl_hidden_units: Option<usize>,
    /// Divide the BC MSE by the data's action variance (true/false).
    #[arg(long)]
    pub rl_bc_relative: Option<bool>,
    /// Critic-only gradient steps before the actor's first update.
    #[arg(long)]
    pub rl_critic_pretraining: Option<usize>,
    /// Observation entries the networks never see (comma-separated names), `none` for none.
    #[arg(long, value_delimiter = ',')]
    pub rl_mask: Option<Vec<String>>,
    /// Weather seeds of the PI runs that make the training data (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub rl_data_seeds: Option<Vec<u64>>,
    /// Factors on the PI's Kp of the data runs (comma-separated; one run per seed and factor).
    #[arg(long, value_delimiter = ',')]
    pub rl_data_gains: Option<Vec<f64>>,
    /// `rl` / `rl-ft`: the PI owns each activation transient until |e| first falls inside
    /// this band, pH (0 = the agent acts from the activation on); default the study's.
    #[arg(long)]
    pub rl_handover_band: Option<f64>,
    /// `rl` / `rl-ft`: the actor is a residual of at most this many L/min on the observation's
    /// reference PI (filtered error, irradiance feedforward); 0: the actor's output is the action
    #[arg(long)]
    pub rl_residual: Option<f64>,
    /// Fine-tuning epochs per night of `rl-ft`.
    #[arg(long)]
    pub ft_epochs: Option<usize>,
    /// Gradient steps per fine-tuning epoch.
    #[arg(long)]
    pub ft_steps_per_epoch: Option<usize>,
    /// Share of each fine-tuning batch drawn from the historical data.
    #[arg(long)]
    pub ft_protected: Option<f64>,
    /// BC weight factor per fine-tuning epoch.
    #[arg(long)]
    pub ft_bc_decay: Option<f64>,
    /// Floor of the decaying BC weight.
    #[arg(long)]
    pub ft_bc_floor: Option<f64>,
    /// Scenario of the gate's simulated check day in `rl-ft` (default april-15; a test
    /// scenario or a test-season day is refused)
    #[arg(long)]
    pub ft_check_scenario: Option<String>,
    /// Where the gate's check day runs in `rl-ft`: `twin` (default: the plant's twin,
    /// re-estimated every night from the run's newest ticks) or `model` (one day of
    /// `--ft-check-scenario` on the nominal model)
    #[arg(long, value_parser = parse_check)]
    pub ft_check: Option<CheckPlant>,
    /// Days of the run's newest ticks the twin check is estimated from (1–14, default 2)
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=14))]
    pub ft_twin_days: Option<u32>,
    /// Write PNG plots of the first plant's first evaluated day (pH, CO2 flows, irradiance and
    /// dilution, reward) into this directory (with `--cell K`: cell K's plant; a `--merge` has
    /// no plots).
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// Run the drifting season NAME (a sim-plant scenario, e.g. `spring-season`) instead of
    /// the split: rows pid, pi-ff (tuned on its first days), pi-tuned (its gains tuned too on
    /// those days), pi-ff-weekly (pi-ff re-tuned on
    /// each later week), rl and rl-ft (trained on the PI's first days; rl-ft through the nightly
    /// cycle every night); weather seeds default
    /// 101,102,103, training seeds 0,1,2; one thread per weather seed up to `--jobs`.
    #[arg(long)]
    pub season: Option<String>,
    /// Days at the start of the season under the PI that the learned rows train on and pi-ff
    /// is tuned on.
    #[arg(long, default_value_t = 7, requires = "season")]
    pub season_training_days: u32,
    /// The last days of the season that are scored.
    #[arg(long, default_value_t = 30, requires = "season")]
    pub season_scored_days: usize,
}

fn parse_check(name: &str) -> Result<CheckPlant, String> {
    CheckPlant::parse(name).ok_or_else(|| format!("`{name}` is not one of twin, model"))
}

impl StudyPlan {
    /// The learned rows' options: the quick or full defaults, the preset, then each override.
    /// `--rl-bc-weight` also lowers the fine-tuning floor to at most that weight (a floor above
    /// the weight would raise it at night).
    pub fn learned_options(&self) -> Result<LearnedOptions, Error> {
        let mut options = LearnedOptions::new(self.quick);
        if let Some(s) = &self.train_seeds {
            options.train_seeds.clone_from(s);
        }
        if let Some(name) = &self.rl_preset {
            options = options.with_preset(training::parse_preset(name)?);
        }
        if let Some(file) = &self.train_config {
            options.train = crate::agent::TrainConfig::from_file(file, &options.train, false)?;
        }
        let t = &mut options.train;
        if let Some(g) = self.rl_gamma {
            t.discount_gamma = g;
        }
        if let Some(e) = self.rl_epochs {
            t.epochs = e;
        }
        if let Some(s) = self.rl_steps_per_epoch {
            t.gradient_steps_per_epoch = s;
        }
        if let Some(a) = self.rl_alpha {
            t.td3_bc_alpha = a;
        }
        if let Some(w) = self.rl_bc_weight {
            t.bc_weight = w;
            t.fine_tune.bc_weight_floor = t.fine_tune.bc_weight_floor.min(w);
        }
        if let Some(lr) = self.rl_learning_rate {
            t.actor_learning_rate = lr;
            t.critic_learning_rate = lr;
        }
        if let Some(h) = self.rl_hidden_units {
            t.hidden_units = h;
        }
        if let Some(r) = self.rl_bc_relative {
            t.bc_relative_to_action_variance = r;
        }
        if let Some(c) = self.rl_critic_pretraining {
            t.critic_pretraining_steps = c;
        }
        if let Some(m) = &self.rl_mask {
            t.masked_observations = m.iter().filter(|n| *n != "none").cloned().collect();
        }
        if let Some(p) = self.ft_protected {
            t.fine_tune.protected_historical_fraction = p;
        }
        if let Some(d) = self.ft_bc_decay {
            t.fine_tune.bc_weight_decay_per_epoch = d;
        }
        if let Some(f) = self.ft_bc_floor {
            t.fine_tune.bc_weight_floor = f;
        }
        if let Some(s) = &self.rl_data_seeds {
            options.data_seeds.clone_from(s);
        }
        if let Some(g) = &self.rl_data_gains {
            options.data_pi_gain_factors.clone_from(g);
        }
        if let Some(b) = self.rl_handover_band {
            options.handover_band_ph = b;
        }
        if let Some(r) = self.rl_residual {
            if !(r >= 0.0 && r.is_finite()) {
                return Err(Error::Usage(format!(
                    "--rl-residual: value {r} must be finite and at least 0"
                )));
            }
            options.train.actor_base = if r > 0.0 {
                ActorBase::Residual(Residual {
                    residual_range_l_min: r,
                })
            } else {
                ActorBase::Absolute
            };
        }
        if let Some(e) = self.ft_epochs {
            options.fine_tune_epochs = e;
        }
        if let Some(s) = self.ft_steps_per_epoch {
            options.fine_tune_steps_per_epoch = s;
        }
        if let Some(s) = &self.ft_check_scenario {
            options.validation_scenario.clone_from(s);
        }
        if let Some(c) = self.ft_check {
            options.check = c;
        }
        if let Some(d) = self.ft_twin_days {
            options.twin_days = d;
        }
        options.paper_budget = self.paper_budget;
        options.train.validate()?;
        Ok(options)
    }
}

impl StudyPlan {
    /// The baselines' options: the split's defaults, the weather seeds, the activation rule,
    /// the objective's CCE weight.
    pub fn options(&self) -> StudyOptions {
        let mut options = StudyOptions::new(self.quick, self.split);
        if let Some(s) = &self.seeds {
            options.weather_seeds.clone_from(s);
        }
        options.paper_activation = !self.hysteresis;
        options.cce_weight = self.cce_weight;
        options
    }

    /// The plants: `--plant` files and `--plant-variant` names when given, else the split's
    /// ensemble (the nominal plant only when `--quick`).
    pub fn plants(&self) -> Result<Vec<Plant>, Error> {
        let mut out = Vec::new();
        for name in &self.plant_variants {
            match name.as_str() {
                "nominal" => out.push(Plant::nominal()),
                "all" => {
                    out.push(Plant::nominal());
                    for v in sim_plant::variants::names() {
                        out.push(Plant::variant(v)?);
                    }
                }
                v => out.push(Plant::variant(v)?),
            }
        }
        for file in &self.plant_files {
            out.push(Plant::from_file(file)?);
        }
        if out.is_empty() {
            out = if self.quick {
                vec![Plant::nominal()]
            } else {
                plants::default_ensemble(self.split)?
            };
        }
        plants::require_distinct(&out)?;
        Ok(out)
    }

    /// The design of `controllers`, validated against the protocol.
    pub fn design(&self, controllers: &[String]) -> Result<StudyDesign, Error> {
        let design = StudyDesign {
            format: cells::FORMAT,
            controllers: controllers.to_vec(),
            options: self.options(),
            learned: self.learned_options()?,
            plants: self.plants()?,
        };
        design.validate()?;
        Ok(design)
    }
}

/// What a study run produced.
#[derive(Debug)]
pub struct StudyRun {
    /// The report in Markdown (or what a `--plan` / `--cell` run wrote).
    pub tables: String,
    /// The plots written.
    pub plots: Vec<PathBuf>,
}

impl StudyPlan {
    /// Runs the study of `controllers` (`pid`, `pi-filt`, `pi-ff`, `pi-tuned`, `rl`, `rl-ft`, `rl-paper`,
    /// `rl-td3bc`), or the part of it the options name: `--plan` alone writes the design,
    /// `--cell K` runs one cell of it, `--merge DIR` builds the report from cell files; else
    /// every cell runs (`--jobs` at once, this process running the first) and the report is
    /// printed, plotted (`--plots`, or `plots` beside `--json`) and written (`--json`).
    /// `progress` sees every line of every cell.
    pub fn run(
        &self,
        controllers: &[String],
        mut progress: impl FnMut(&str),
    ) -> Result<StudyRun, Error> {
        if let Some(dir) = &self.merge {
            let (design, cells) = cells::read_cells(dir)?;
            return self.finish(&design, cells);
        }
        if let Some(scenario) = &self.season {
            return self.run_season(scenario, &mut progress);
        }
        if let (Some(k), Some(plan), Some(out)) = (self.cell, &self.plan, &self.out) {
            let design = read_design(plan)?;
            // `--plots` (not `--json`: the cell's file is its output) plots this cell's plant.
            let result = design.run_cell(k, self.plots.is_some(), progress)?;
            let mut plots = Vec::new();
            if let Some(dir) = &self.plots {
                plots = study::plots::write_day_plots(dir, &result.traces)?;
            }
            let path = cells::cell_path(out, k);
            let plant = result.plant.clone();
            std::fs::create_dir_all(out).map_err(|source| Error::Io {
                what: format!("create directory {}", out.display()),
                source,
            })?;
            write_json(&path, &CellFile { design, result })?;
            return Ok(StudyRun {
                tables: format!("cell {k} (plant {plant}) written to {}\n", path.display()),
                plots,
            });
        }
        let design = self.design(controllers)?;
        if let Some(plan) = &self.plan {
            write_json(plan, &design)?;
            return Ok(StudyRun {
                tables: format!(
                    "{} cells written to {} (run each: phagent study --plan {} --cell K --out DIR; then phagent study --merge DIR)\n",
                    design.cells(),
                    plan.display(),
                    plan.display()
                ),
                plots: Vec::new(),
            });
        }
        let jobs = self
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
            .clamp(1, design.cells().max(1));
        let traces = self.plots_dir().is_some();
        let cells = if jobs == 1 {
            (0..design.cells())
                .map(|k| design.run_cell(k, traces && k == 0, &mut progress))
                .collect::<Result<Vec<_>, _>>()?
        } else {
            run_in_processes(&design, jobs, traces, &mut progress)?
        };
        self.finish(&design, cells)
    }

    fn finish(&self, design: &StudyDesign, cells: Vec<CellResult>) -> Result<StudyRun, Error> {
        let traces = cells.first().map(|c| c.traces.clone()).unwrap_or_default();
        let report: StudyReport = report::build(design, cells);
        let mut plots = Vec::new();
        if let Some(dir) = self.plots_dir() {
            // A merge has no traces (cell files do not carry them): `--cell 0 --plots DIR`
            // plots the first plant where that cell runs.
            if !traces.is_empty() {
                plots = study::plots::write_day_plots(&dir, &traces)?;
            }
        }
        if let Some(path) = &self.json {
            write_json(path, &report)?;
        }
        Ok(StudyRun {
            tables: report::render(&report),
            plots,
        })
    }

    /// `--season`: the season's runs, report, JSON and plots.
    fn run_season(
        &self,
        scenario: &str,
        progress: &mut impl FnMut(&str),
    ) -> Result<StudyRun, Error> {
        let plant = if self.plant_files.is_empty() && self.plant_variants.is_empty() {
            Plant::nominal()
        } else {
            self.plants()?
                .into_iter()
                .next()
                .unwrap_or_else(Plant::nominal)
        };
        let season = SeasonOptions {
            scenario: scenario.to_owned(),
            weather_seeds: self.seeds.clone().unwrap_or_else(|| vec![101, 102, 103]),
            train_seeds: self.train_seeds.clone().unwrap_or_else(|| vec![0, 1, 2]),
            training_days: self.season_training_days,
            scored_days: self.season_scored_days,
            jobs: self
                .jobs
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from)),
        };
        let lines = std::sync::Mutex::new(Vec::new());
        let report = study::season::run_season(
            &self.options(),
            &self.learned_options()?,
            &plant,
            &season,
            &|line: &str| {
                if let Ok(mut l) = lines.lock() {
                    l.push(line.to_owned());
                }
                eprintln!("{line}");
            },
        )?;
        for line in lines.into_inner().unwrap_or_default() {
            progress(&line);
        }
        let mut plots = Vec::new();
        if let Some(dir) = self.plots_dir() {
            plots = report.write_plots(&dir)?;
        }
        if let Some(path) = &self.json {
            write_json(path, &report)?;
        }
        Ok(StudyRun {
            tables: report.markdown(),
            plots,
        })
    }

    /// Only the tuning of `pi-filt` and `pi-ff` on the training days of the first plant; the
    /// JSON when asked.
    pub fn tune(&self, tuning: impl FnMut(&GridPoint)) -> Result<TuningReport, Error> {
        let plant = self
            .plants()?
            .into_iter()
            .next()
            .unwrap_or_else(Plant::nominal);
        let report = study::tune_baselines(&self.options(), &plant, tuning)?;
        if let Some(path) = &self.json {
            write_json(path, &report)?;
        }
        Ok(report)
    }

    /// Where the plots go: `--plots`, else a `plots` directory beside `--json`, else none.
    pub fn plots_dir(&self) -> Option<PathBuf> {
        self.plots.clone().or_else(|| {
            self.json
                .as_ref()
                .map(|j| j.parent().unwrap_or(Path::new(".")).join("plots"))
        })
    }
}

fn read_design(path: &Path) -> Result<StudyDesign, Error> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        what: format!("read study plan {}", path.display()),
        source,
    })?;
    let design: StudyDesign = serde_json::from_str(&text)
        .map_err(|e| Error::Usage(format!("study plan {}: {e}", path.display())))?;
    design.validate()?;
    Ok(design)
}

/// Runs cell 0 here and the others as child processes of this binary (`study --plan --cell
/// --out` in a scratch directory), at most `jobs` at once (this process counting as one while
/// it runs its cell), and reads their files back.
fn run_in_processes(
    design: &StudyDesign,
    jobs: usize,
    traces: bool,
    progress: &mut impl FnMut(&str),
) -> Result<Vec<CellResult>, Error> {
    let exe = std::env::current_exe().map_err(|source| Error::Io {
        what: "find this program to run the study's cells".into(),
        source,
    })?;
    let dir = std::env::temp_dir().join(format!("phagent-study-{}", std::process::id()));
    let io = |what: String| move |source| Error::Io { what, source };
    std::fs::create_dir_all(&dir).map_err(io(format!("create directory {}", dir.display())))?;
    let plan = dir.join("plan.json");
    write_json(&plan, design)?;
    let spawn = |k: usize| -> Result<Child, Error> {
        Command::new(&exe)
            .arg("study")
            .arg("--plan")
            .arg(&plan)
            .arg("--cell")
            .arg(k.to_string())
            .arg("--out")
            .arg(&dir)
            .stdout(Stdio::null())
            .spawn()
            .map_err(io(format!("start cell {k}: {}", exe.display())))
    };
    // While this process runs cell 0 it holds one of the `jobs` slots; once it is done, the
    // children may take them all.
    let parent_done = std::sync::atomic::AtomicBool::new(false);
    let result = std::thread::scope(|scope| -> Result<Vec<CellResult>, Error> {
        let children = scope.spawn(|| -> Result<(), Error> {
            let mut next = 1;
            let mut running: Vec<(usize, Child)> = Vec::new();
            while next < design.cells() || !running.is_empty() {
                let slots = if parent_done.load(std::sync::atomic::Ordering::Acquire) {
                    jobs
                } else {
                    jobs - 1
                };
                while next < design.cells() && running.len() < slots {
                    running.push((next, spawn(next)?));
                    next += 1;
                }
                let mut k = 0;
                while k < running.len() {
                    let (cell, child) = &mut running[k];
                    if let Some(status) = child.try_wait().map_err(io(format!("wait for cell {cell}")))? {
                        if !status.success() {
                            return Err(Error::CheckFailed(format!(
                                "study cell {cell} failed ({status}); rerun it alone: phagent study --plan {} --cell {cell} --out {}",
                                plan.display(),
                                dir.display()
                            )));
                        }
                        running.swap_remove(k);
                    } else {
                        k += 1;
                    }
                }
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            Ok(())
        });
        let first = design.run_cell(0, traces, &mut *progress);
        parent_done.store(true, std::sync::atomic::Ordering::Release);
        let mut first = first?;
        children
            .join()
            .map_err(|_| Error::CheckFailed("the study's cell scheduler panicked".into()))??;
        // Cell 0's file beside the children's, then the one reading every merge uses (one
        // design, every cell once); the traces stay in memory.
        let first_traces = std::mem::take(&mut first.traces);
        write_json(
            &cells::cell_path(&dir, 0),
            &CellFile {
                design: design.clone(),
                result: first,
            },
        )?;
        let (_, mut cells) = cells::read_cells(&dir)?;
        if let Some(c) = cells.first_mut() {
            c.traces = first_traces;
        }
        Ok(cells)
    });
    // The scratch directory goes when the study succeeded; after a failure it keeps the plan
    // and the finished cells, and the error names the cell to rerun.
    if result.is_ok() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    result
}

/// `value` as pretty JSON, written whole at `path` (never over an input).
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), Error> {
    let text = serde_json::to_string_pretty(value)?;
    Ok(output::write_whole(path, &[], text.as_bytes())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bc_weight_lowers_the_fine_tuning_floor_and_a_negative_residual_is_refused() {
        let plan = StudyPlan {
            quick: true,
            rl_bc_weight: Some(0.1),
            ..StudyPlan::default()
        };
        let options = plan.learned_options().unwrap();
        assert_eq!(options.train.bc_weight, 0.1);
        assert!(options.train.fine_tune.bc_weight_floor <= 0.1);
        let bad = StudyPlan {
            rl_residual: Some(-1.0),
            ..StudyPlan::default()
        };
        let e = bad.learned_options().unwrap_err();
        assert!(e.to_string().contains("--rl-residual: value -1"), "{e}");
        assert_eq!(e.exit_code(), crate::error::EXIT_BAD_INPUT);
    }

    #[test]
    fn the_gate_may_not_check_on_a_test_day_and_plots_go_beside_the_json() {
        for day in ["november-test", "november-15"] {
            let plan = StudyPlan {
                quick: true,
                ft_check_scenario: Some(day.into()),
                ..StudyPlan::default()
            };
            let e = plan.run(&["rl-ft".to_string()], |_| {}).unwrap_err();
            assert!(
                e.to_string()
                    .starts_with("gate check day (--ft-check-scenario): scenario"),
                "{e}"
            );
            assert_eq!(e.exit_code(), crate::error::EXIT_BAD_INPUT);
        }
        let plan = StudyPlan {
            json: Some(PathBuf::from("out/study.json")),
            ..StudyPlan::default()
        };
        assert_eq!(plan.plots_dir(), Some(PathBuf::from("out/plots")));
    }

    #[test]
    fn plants_default_to_the_splits_ensemble_and_development_seeds_stay_out_of_the_test() {
        let names = |p: &StudyPlan| -> Vec<String> {
            p.plants()
                .unwrap_or_default()
                .into_iter()
                .map(|p| p.name)
                .collect()
        };
        let full = StudyPlan::default();
        assert_eq!(names(&full).len(), 5);
        let quick = StudyPlan {
            quick: true,
            ..StudyPlan::default()
        };
        assert_eq!(names(&quick), vec!["nominal"]);
        let chosen = StudyPlan {
            plant_variants: vec!["nominal".into(), "probe-noise".into()],
            ..StudyPlan::default()
        };
        assert_eq!(names(&chosen), vec!["nominal", "probe-noise"]);
        let all = StudyPlan {
            plant_variants: vec!["all".into()],
            ..StudyPlan::default()
        };
        assert_eq!(names(&all).len(), 10);
        let e = StudyPlan {
            seeds: Some(vec![3]),
            ..StudyPlan::default()
        }
        .design(&["pid".to_string()])
        .unwrap_err();
        assert!(
            e.to_string().contains("seed 3 is a development seed"),
            "{e}"
        );
        let dev = StudyPlan {
            split: Split::Development,
            ..StudyPlan::default()
        }
        .design(&["pid".to_string()])
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(dev.options.evaluation_scenario, "october-development");
        assert_eq!(dev.options.weather_seeds, vec![1, 2, 3, 4, 5]);
    }
}

//! `phagent study` and `phagent tune` as a plan: every option of the command line (the
//! binary flattens this type), what each maps to, and the run itself — tuning, the baselines,
//! the learned rows, the tables, the plots and the JSON document.

use std::path::{Path, PathBuf};

use crate::agent::{ActorBase, Residual};
use crate::error::Error;
use crate::output;
use crate::study::learned::{self, Learned, LearnedOptions};
use crate::study::{self, Baseline, GridPoint, StudyOptions, TuningReport};
use crate::training;

/// The options of `study` and `tune`.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct StudyPlan {
    /// Coarse tuning grids and one weather seed (about a minute).
    #[arg(long)]
    pub quick: bool,
    /// Weather seeds of the test runs (comma-separated); default 1 (quick) or 1,2,3.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Option<Vec<u64>>,
    /// Use the daemon's default activation rule (hysteresis, delays) instead of the paper's.
    #[arg(long)]
    pub hysteresis: bool,
    /// Weight w of CCE in the tuning objective IAE + w·CCE.
    #[arg(long, default_value_t = 1.0)]
    pub cce_weight: f64,
    /// Write the full results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Training seeds of `rl` / `rl-ft` (comma-separated); default 0,1 (quick) or 0,1,2,3,4.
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
    /// Offline training epochs of `rl` / `rl-ft`.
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
    /// Scenario of the gate's simulated check day in `rl-ft` (default april-15, a training-season
    /// day; never use a test scenario)
    #[arg(long)]
    pub ft_check_scenario: Option<String>,
    /// Write PNG plots of the first test day (pH, CO2 flows, irradiance and dilution, reward)
    /// into this directory.
    #[arg(long)]
    pub plots: Option<PathBuf>,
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
        options.train.validate()?;
        Ok(options)
    }
}

impl StudyPlan {
    /// The baselines' options: the quick or full defaults, the weather seeds, the activation
    /// rule, the objective's CCE weight.
    pub fn options(&self) -> StudyOptions {
        let mut options = StudyOptions::new(self.quick);
        if let Some(s) = &self.seeds {
            options.weather_seeds.clone_from(s);
        }
        options.paper_activation = !self.hysteresis;
        options.cce_weight = self.cce_weight;
        options
    }
}

/// What a study run produced.
#[derive(Debug)]
pub struct StudyRun {
    /// The baselines' table, then the comparison with the learned rows (Markdown).
    pub tables: String,
    /// The plots written.
    pub plots: Vec<PathBuf>,
    /// Whether a tuned constant is at the edge of its grid.
    pub at_grid_edge: bool,
}

impl StudyPlan {
    /// Runs the study of `controllers` (`pid`, `pi-filt`, `pi-ff`, `rl`, `rl-ft`): the tuning
    /// whenever a tuned baseline or a learned row runs (the learned rows run with the tuned
    /// `pi-ff` constants), the baselines, the learned rows; writes the plots (into `--plots`,
    /// or a `plots` directory beside `--json`) and the JSON document. `tuning` sees every grid
    /// point, `progress` every line of the learned rows.
    pub fn run(
        &self,
        controllers: &[String],
        tuning: impl FnMut(&GridPoint),
        progress: impl FnMut(&str),
    ) -> Result<StudyRun, Error> {
        let mut baselines = Vec::new();
        let mut which = Vec::new();
        for c in controllers {
            match Learned::parse(c) {
                Some(l) => which.push(l),
                None => baselines.push(Baseline::parse(c)?),
            }
        }
        let options = self.options();
        let mut learned_options = self.learned_options()?;
        if learned_options.validation_scenario == options.test_scenario {
            return Err(Error::Usage(format!(
                "--ft-check-scenario: value {:?} is the test scenario: the gate must not see the test days",
                learned_options.validation_scenario
            )));
        }
        let report = study::run_study(&options, &baselines, !which.is_empty(), tuning)?;
        learned_options.pi_tuning = report.tuning.as_ref().map(|t| t.tuning);
        let at_grid_edge = report.tuning.as_ref().is_some_and(|t| t.at_grid_edge);
        let learned_results =
            learned::evaluate_learned(&options, &learned_options, &which, progress)?;
        let tables = format!(
            "{}\n{}",
            study::markdown_table(&report.results),
            learned::comparison_table(&report.results, &learned_results)
        );
        let mut plots = Vec::new();
        if let Some(dir) = self.plots_dir() {
            let mut traces = study::baseline_first_day_traces(&options, &report.results)?;
            traces.extend(learned_results.iter().filter_map(|l| l.first_day.clone()));
            plots = study::plots::write_day_plots(&dir, &traces)?;
        }
        if let Some(path) = &self.json {
            let document = serde_json::json!({
                "baselines": report,
                "learned_options": learned_options,
                "learned": learned_results,
            });
            write_json(path, &document)?;
        }
        Ok(StudyRun {
            tables,
            plots,
            at_grid_edge,
        })
    }

    /// Only the tuning of `pi-filt` and `pi-ff` on the training days; the JSON when asked.
    pub fn tune(&self, tuning: impl FnMut(&GridPoint)) -> Result<TuningReport, Error> {
        let report = study::tune_baselines(&self.options(), tuning)?;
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
    fn the_gate_may_not_check_on_the_test_scenario_and_plots_go_beside_the_json() {
        let plan = StudyPlan {
            quick: true,
            ft_check_scenario: Some(StudyOptions::new(true).test_scenario),
            ..StudyPlan::default()
        };
        let e = plan
            .run(&["rl-ft".to_string()], |_| {}, |_| {})
            .unwrap_err();
        assert!(e.to_string().contains("is the test scenario"), "{e}");
        let plan = StudyPlan {
            json: Some(PathBuf::from("out/study.json")),
            ..StudyPlan::default()
        };
        assert_eq!(plan.plots_dir(), Some(PathBuf::from("out/plots")));
    }
}

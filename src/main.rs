//! The `phagent` command line: parse, call the library, map errors to exit codes.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use chrono::{DateTime, NaiveDate, NaiveTime, Utc};
use clap::{Parser, Subcommand};
use phagent::agent::{ActorBase, Residual, TrainOutcome};
use phagent::control::ControlConfig;
use phagent::daemon::{self, DaemonConfig};
use phagent::dataset::plant_import::{import_plant_csv, PlantImportError, PlantImportOptions};
use phagent::demo;
use phagent::historian::Historian;
use phagent::output::{self, OutputError, OutputFile};
use phagent::policy_store::{self, PolicyStore};
use phagent::study::learned::{self, Learned, LearnedOptions};
use phagent::study::{self, Baseline, GridPoint, StudyOptions};
use phagent::training::{self, TrainOverrides};

#[derive(Parser)]
#[command(
    name = "phagent",
    version,
    about = "pH control of an open raceway photobioreactor"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct StudyArgs {
    /// Coarse tuning grids and one weather seed (about a minute).
    #[arg(long)]
    quick: bool,
    /// Weather seeds of the test runs (comma-separated); default 1 (quick) or 1,2,3.
    #[arg(long, value_delimiter = ',')]
    seeds: Option<Vec<u64>>,
    /// Use the daemon's default activation rule (hysteresis, delays) instead of the paper's.
    #[arg(long)]
    hysteresis: bool,
    /// Weight w of CCE in the tuning objective IAE + w·CCE.
    #[arg(long, default_value_t = 1.0)]
    cce_weight: f64,
    /// Write the full results as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Training seeds of `rl` / `rl-ft` (comma-separated); default 0,1 (quick) or 0,1,2,3,4.
    #[arg(long, value_delimiter = ',')]
    train_seeds: Option<Vec<u64>>,
    /// Hyperparameter preset of `rl` / `rl-ft` (paper, td3-bc, behaviour-cloning, residual;
    /// default residual). `paper`
    /// takes every setting the paper states (DDPG, 256 units, Adam 1e−5 / 1e−4, γ 0.9, τ 0.01,
    /// batch 64, the raw observation); the others keep the study's width, rates and budget.
    #[arg(long = "preset", alias = "rl-preset")]
    rl_preset: Option<String>,
    /// Discount factor γ of `rl` / `rl-ft`.
    #[arg(long)]
    rl_gamma: Option<f64>,
    /// Offline training epochs of `rl` / `rl-ft`.
    #[arg(long)]
    rl_epochs: Option<usize>,
    /// Gradient steps per epoch of the offline training.
    #[arg(long)]
    rl_steps_per_epoch: Option<usize>,
    /// TD3+BC's α of `rl` / `rl-ft` (0: pure behaviour cloning).
    #[arg(long)]
    rl_alpha: Option<f64>,
    /// Weight of the BC term.
    #[arg(long)]
    rl_bc_weight: Option<f64>,
    /// Adam learning rate of actor and critics.
    #[arg(long)]
    rl_learning_rate: Option<f64>,
    /// Units per hidden layer.
    #[arg(long)]
    rl_hidden_units: Option<usize>,
    /// Divide the BC MSE by the data's action variance (true/false).
    #[arg(long)]
    rl_bc_relative: Option<bool>,
    /// Critic-only gradient steps before the actor's first update.
    #[arg(long)]
    rl_critic_pretraining: Option<usize>,
    /// Observation entries the networks never see (comma-separated names), `none` for none.
    #[arg(long, value_delimiter = ',')]
    rl_mask: Option<Vec<String>>,
    /// Weather seeds of the PI runs that make the training data (comma-separated).
    #[arg(long, value_delimiter = ',')]
    rl_data_seeds: Option<Vec<u64>>,
    /// Factors on the PI's Kp of the data runs (comma-separated; one run per seed and factor).
    #[arg(long, value_delimiter = ',')]
    rl_data_gains: Option<Vec<f64>>,
    /// `rl` / `rl-ft`: the PI owns each activation transient until |e| first falls inside
    /// this band, pH (0 = the agent acts from the activation on); default the study's.
    #[arg(long)]
    rl_handover_band: Option<f64>,
    /// `rl` / `rl-ft`: the actor is a residual of at most this many L/min on the observation's
    /// reference PI (filtered error, irradiance feedforward); 0: the actor's output is the action
    #[arg(long)]
    rl_residual: Option<f64>,
    /// Fine-tuning epochs per night of `rl-ft`.
    #[arg(long)]
    ft_epochs: Option<usize>,
    /// Gradient steps per fine-tuning epoch.
    #[arg(long)]
    ft_steps_per_epoch: Option<usize>,
    /// Share of each fine-tuning batch drawn from the historical data.
    #[arg(long)]
    ft_protected: Option<f64>,
    /// BC weight factor per fine-tuning epoch.
    #[arg(long)]
    ft_bc_decay: Option<f64>,
    /// Floor of the decaying BC weight.
    #[arg(long)]
    ft_bc_floor: Option<f64>,
    /// Scenario of the gate's simulated check day in `rl-ft` (default april-15, a training-season
    /// day; never use a test scenario)
    #[arg(long)]
    ft_check_scenario: Option<String>,
    /// Write PNG plots of the first test day (pH, CO2 flows, irradiance and dilution, reward)
    /// into this directory.
    #[arg(long)]
    plots: Option<PathBuf>,
}

impl StudyArgs {
    fn learned_options(&self) -> anyhow::Result<LearnedOptions> {
        let mut options = LearnedOptions::new(self.quick);
        if let Some(s) = &self.train_seeds {
            options.train_seeds.clone_from(s);
        }
        if let Some(name) = &self.rl_preset {
            options = options.with_preset(training::parse_preset(name)?);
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
            anyhow::ensure!(
                r >= 0.0 && r.is_finite(),
                "--rl-residual: value {r} must be finite and at least 0"
            );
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

impl StudyArgs {
    fn options(&self) -> StudyOptions {
        let mut options = StudyOptions::new(self.quick);
        if let Some(s) = &self.seeds {
            options.weather_seeds.clone_from(s);
        }
        options.paper_activation = !self.hysteresis;
        options.cce_weight = self.cce_weight;
        options
    }
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Run the nominal PI on simulated days and write its transitions (Step 1 of the paper).
    Generate {
        /// Scenario of sim-plant.
        #[arg(long, default_value = "april-training")]
        scenario: String,
        /// Weather and noise seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output file (phagent-transitions v2 CSV).
        #[arg(long)]
        out: PathBuf,
    },
    /// Convert a one-minute plant CSV (the IFAPA raceway export) into transitions.
    ImportPlant {
        /// Input CSV.
        #[arg(long)]
        csv: PathBuf,
        /// Local date of day 0 (YYYY-MM-DD).
        #[arg(long, default_value = "2025-06-01")]
        start_date: NaiveDate,
        /// Local time minus UTC, hours.
        #[arg(long, default_value_t = 2)]
        utc_offset_h: i32,
        /// Dilution pump flow when on, L/min.
        #[arg(long, default_value_t = 35.0)]
        dilution_pump_l_min: f64,
        /// Output file (phagent-transitions v2 CSV).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Run the control daemon (the plant service; systemd runs this).
    Run {
        /// The daemon's config file (config/phagent.toml documents every key).
        #[arg(long)]
        config: PathBuf,
        /// Stop after this many ticks (tests; default: run until SIGTERM).
        #[arg(long)]
        max_ticks: Option<u64>,
    },
    /// Validate a daemon config file: every problem with its key path; exit code 2 if any.
    CheckConfig {
        /// The config file.
        #[arg(required_unless_present = "config", conflicts_with = "config")]
        file: Option<PathBuf>,
        /// The config file (as `run` and `status` take it).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// The daemon's mode, policy version, last tick and last fallback (from its state directory).
    Status {
        /// The daemon's config file (its state directory is read).
        #[arg(long)]
        config: PathBuf,
        /// Print the raw status JSON.
        #[arg(long)]
        json: bool,
    },
    /// The main job: sim-plant in process on loopback and the daemon against it over OPC UA
    /// for N accelerated days (nightly fine-tunes, gate, hot-swaps); indices per day at the end.
    Demo {
        /// Simulated days the daemon controls.
        #[arg(long, default_value_t = 3)]
        days: u32,
        /// Results folder (state, logs, summary).
        #[arg(long, default_value = "results/demo")]
        out: PathBuf,
        /// sim-plant scenario of the controlled days.
        #[arg(long, default_value = "november-test")]
        scenario: String,
        /// Plant seed (weather, noise, events).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Wall seconds per 10 s tick (the plant runs in lockstep).
        #[arg(long, default_value_t = 0.01)]
        wall_period_s: f64,
    },
    /// Tune pi-filt and pi-ff on the April training days, then compare the baselines on the
    /// November test days; prints a Markdown table.
    Study {
        /// Comma-separated controllers: pid, pi-filt, pi-ff, rl, rl-ft.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "pid,pi-filt,pi-ff,rl,rl-ft"
        )]
        controllers: Vec<String>,
        #[command(flatten)]
        args: StudyArgs,
    },
    /// Only the tuning of pi-filt and pi-ff on the training days (grid and choice).
    Tune {
        #[command(flatten)]
        args: StudyArgs,
    },
    /// Training datasets.
    Dataset {
        #[command(subcommand)]
        command: DatasetCommand,
    },
    /// Train a policy offline on a transition file (Step 2 of the paper); writes an artifact.
    Train {
        /// Transition file (phagent-transitions v2); only usable rows train.
        #[arg(long)]
        dataset: PathBuf,
        /// Output artifact directory (must not hold an artifact).
        #[arg(long)]
        out: PathBuf,
        /// Hyperparameter preset: paper, td3-bc, behaviour-cloning, residual.
        #[arg(long, default_value = "td3-bc")]
        preset: String,
        #[command(flatten)]
        overrides: OverrideArgs,
    },
    /// Fine-tune a policy on recent transitions (Step 3); writes a candidate artifact and never
    /// touches the parent.
    Finetune {
        /// Parent artifact directory.
        #[arg(long)]
        policy: PathBuf,
        /// Recent transitions (phagent-transitions v2).
        #[arg(long)]
        recent: PathBuf,
        /// Historical transitions filling the replay buffer first.
        #[arg(long)]
        historical: Option<PathBuf>,
        /// Output candidate directory (not the parent's).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        overrides: OverrideArgs,
    },
    /// The plant's OPC UA server as the daemon would use it.
    Field {
        #[command(subcommand)]
        command: FieldSubcommand,
    },
    /// The policy store: every version, the current one, promotion and rollback.
    Policy {
        /// The store's root directory.
        #[arg(long, required_unless_present = "config", conflicts_with = "config")]
        store: Option<PathBuf>,
        /// Or the daemon's config file: its `state_dir/policies`.
        #[arg(long)]
        config: Option<PathBuf>,
        #[command(subcommand)]
        command: PolicyCommand,
    },
    /// Write the historian's ticks of [--from, --to) as CSV (every column, RFC 3339 times).
    Export {
        /// The historian database (opened read-only).
        #[arg(long, required_unless_present = "config", conflicts_with = "config")]
        db: Option<PathBuf>,
        /// Or the daemon's config file: its `state_dir/historian.sqlite`.
        #[arg(long)]
        config: Option<PathBuf>,
        /// First tick: RFC 3339 time, or a date (its 00:00 UTC).
        #[arg(long, value_parser = parse_time_bound)]
        from: TimeBound,
        /// End, excluded: RFC 3339 time, or a date (the end of that day, UTC).
        #[arg(long, value_parser = parse_time_bound)]
        to: TimeBound,
        /// Output CSV file, `-` for stdout.
        #[arg(long)]
        csv: PathBuf,
    },
}

#[derive(Subcommand)]
enum FieldSubcommand {
    /// The commissioning check at a new plant: every tag's node, type, access, value, quality
    /// and age, and whether the daemon could run; exit 2 naming the failing tags.
    Check {
        /// The daemon's config file.
        #[arg(long)]
        config: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Also write the heartbeat once (its current value moved on) to see the server take
        /// it. The setpoint is never written.
        #[arg(long)]
        write_heartbeat: bool,
    },
}

#[derive(Subcommand)]
enum PolicyCommand {
    /// Every stored version: version, parent, created, status, problem.
    List,
    /// A version's manifest, as pretty JSON.
    Show {
        /// The version id.
        version: String,
    },
    /// Make a stored version current (it must load).
    Promote {
        /// The version id.
        version: String,
        /// Why, for the history.
        #[arg(long, default_value = "operator")]
        reason: String,
    },
    /// Go back to the version current before the present one.
    Rollback {
        /// Why, for the history.
        #[arg(long, default_value = "operator")]
        reason: String,
    },
    /// Declare a version unfit (it stays stored and is never fallen back to).
    Reject {
        /// The version id.
        version: String,
        /// Why, for the history.
        #[arg(long, default_value = "operator")]
        reason: String,
    },
    /// Import a trained artifact directory (verified, then copied into the store).
    Add {
        /// The artifact directory (manifest.json and weights).
        artifact_dir: PathBuf,
    },
}

/// A bound of `export`: an instant, or a date whose meaning depends on the side.
#[derive(Clone, Copy, Debug)]
enum TimeBound {
    Instant(DateTime<Utc>),
    Date(NaiveDate),
}

fn parse_time_bound(text: &str) -> Result<TimeBound, String> {
    if let Ok(t) = DateTime::parse_from_rfc3339(text) {
        return Ok(TimeBound::Instant(t.with_timezone(&Utc)));
    }
    NaiveDate::parse_from_str(text, "%Y-%m-%d")
        .map(TimeBound::Date)
        .map_err(|_| format!("{text:?} is neither an RFC 3339 time nor a date YYYY-MM-DD"))
}

impl TimeBound {
    /// The instant this bound stands for: a date is its start (`end_of_day` false) or its end.
    fn instant(self, end_of_day: bool) -> DateTime<Utc> {
        match self {
            TimeBound::Instant(t) => t,
            TimeBound::Date(d) => {
                let day = if end_of_day {
                    d.succ_opt().unwrap_or(d)
                } else {
                    d
                };
                day.and_time(NaiveTime::MIN).and_utc()
            }
        }
    }
}

/// Bad input found after parsing (exit code 2, as clap's own).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct UsageError(String);

#[derive(clap::Args)]
struct OverrideArgs {
    /// Epochs (fine-tuning epochs for `finetune`).
    #[arg(long)]
    epochs: Option<usize>,
    /// Gradient steps per epoch.
    #[arg(long)]
    steps_per_epoch: Option<usize>,
    /// Seed of every random draw of training.
    #[arg(long)]
    seed: Option<u64>,
    /// Adam learning rate of actor and critics.
    #[arg(long)]
    learning_rate: Option<f64>,
}

impl OverrideArgs {
    fn overrides(&self) -> TrainOverrides {
        TrainOverrides {
            epochs: self.epochs,
            steps_per_epoch: self.steps_per_epoch,
            seed: self.seed,
            learning_rate: self.learning_rate,
        }
    }
}

fn print_outcome(outcome: &TrainOutcome, out: &Path) {
    let m = &outcome.artifact.manifest;
    println!(
        "policy {} written to {} ({} transitions, {} gradient steps, {:.1} s)",
        m.version_id,
        out.display(),
        m.dataset.transitions,
        m.training.gradient_steps,
        m.training.wall_time_s
    );
}

fn print_point(p: &GridPoint) {
    eprintln!(
        "tuning: tau {:>5.1} s, k_ff {:.4}: IAE {:.1}, CCE {:.1}, J {:.1}",
        p.ph_filter_time_constant_s,
        p.feedforward_l_min_per_w_m2,
        p.indices.iae_ph_s,
        p.indices.cce_l_min,
        p.objective
    );
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value).context("serialise the report")?;
    Ok(output::write_whole(path, &[], text.as_bytes())?)
}

/// `phagent policy …` on the store at `root` (resolved from `--store`).
fn policy_command(root: &Path, command: PolicyCommand) -> anyhow::Result<()> {
    if let PolicyCommand::Add { artifact_dir } = &command {
        let id = PolicyStore::open(root)?.add(artifact_dir)?;
        println!("version {id} stored from {}", artifact_dir.display());
        return Ok(());
    }
    let store = PolicyStore::open_existing(root)?;
    match command {
        PolicyCommand::List => print!("{}", policy_store::format_table(&store.list()?)),
        PolicyCommand::Show { version } => {
            let manifest = store.show(&version)?;
            println!("{}", serde_json::to_string_pretty(&manifest)?);
        }
        PolicyCommand::Promote { version, reason } => {
            store.promote(&version, &reason)?;
            println!("version {version} is current");
        }
        PolicyCommand::Rollback { reason } => {
            println!("rolled back to version {}", store.rollback(&reason)?);
        }
        PolicyCommand::Reject { version, reason } => {
            store.reject(&version, &reason)?;
            println!("version {version} rejected");
        }
        PolicyCommand::Add { .. } => {}
    }
    Ok(())
}

/// `phagent export`: the ticks of [from, to) of the historian `db` as CSV to `csv` (`-`:
/// stdout).
fn export_command(db: &Path, from: TimeBound, to: TimeBound, csv: &Path) -> anyhow::Result<()> {
    let (from, to) = (from.instant(false), to.instant(true));
    if from >= to {
        return Err(UsageError(format!("--from {from} is not before --to {to}")).into());
    }
    let rows = if csv == Path::new("-") {
        Historian::open_read_only(db)?.export_csv(from, to, std::io::stdout().lock())?
    } else {
        // The database and its WAL files are inputs: checked before anything is opened.
        let inputs = output::with_sqlite_sidecars(db);
        let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
        output::check_not_an_input(csv, &inputs)?;
        let sidecars_before: Vec<bool> = inputs[1..].iter().map(|p| p.exists()).collect();
        let historian = Historian::open_read_only(db)?;
        let mut file = OutputFile::create(csv, &inputs)?;
        let rows = historian.export_csv(from, to, &mut file)?;
        file.commit()?;
        drop(historian);
        if inputs[1..]
            .iter()
            .zip(sidecars_before)
            .any(|(p, before)| !before && p.exists())
        {
            eprintln!(
                "note: SQLite created {0}-wal and {0}-shm beside the database: the write-ahead log and its index, which every reader of a WAL database needs; they hold no data and the daemon uses them when it starts",
                db.display()
            );
        }
        rows
    };
    eprintln!(
        "{rows} ticks of [{from}, {to}) from {} written to {}",
        db.display(),
        csv.display()
    );
    Ok(())
}

fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Run { config, max_ticks } => {
            let config = DaemonConfig::from_path(&config)?;
            let log_dir = config
                .log
                .audit_file
                .then_some(config.paths.log_dir.as_path());
            let _guard = daemon::audit::init(&config.log.level, log_dir, true)?;
            let report = daemon::run_blocking(config, max_ticks)?;
            eprintln!(
                "phagent: stopped after {} ticks ({} late, {} records dropped)",
                report.ticks, report.late_ticks, report.dropped_records
            );
        }
        Command::CheckConfig { file, config } => {
            let Some(file) = file.or(config) else {
                anyhow::bail!(UsageError("give FILE or --config FILE".into()));
            };
            let config = DaemonConfig::from_path(&file)?;
            println!(
                "{}: valid (primary {:?}, tick {} s, nightly at {}, endpoint {})",
                file.display(),
                config.control.primary,
                config.control.tick_period_s,
                config.nightly.at_local,
                config.field.endpoint_url
            );
        }
        Command::Status { config, json } => {
            let config = DaemonConfig::from_path(&config)?;
            let status = daemon::status::Status::read(&config.paths.state_dir)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&status)?);
            } else {
                let free_mib = daemon::storage::free_mib(&config.paths.state_dir).ok();
                println!("{}", status.render(chrono::Utc::now(), free_mib));
            }
        }
        Command::Demo {
            days,
            out,
            scenario,
            seed,
            wall_period_s,
        } => {
            anyhow::ensure!(days >= 1, "--days: value {days} must be at least 1");
            let options = demo::DemoOptions {
                days,
                out: out.clone(),
                scenario,
                seed,
                wall_period_s,
                trainer_exe: std::env::current_exe().context("the phagent executable")?,
                progress_every_s: 2.0,
            };
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            let report = runtime.block_on(demo::run_demo(options))?;
            print!("{}", demo::render(&report));
            println!(
                "\nresults: {} (summary.md, summary.json, state/, log/)",
                out.display()
            );
        }
        Command::Study { controllers, args } => {
            let mut baselines = Vec::new();
            let mut learned = Vec::new();
            for c in &controllers {
                match Learned::parse(c) {
                    Some(l) => learned.push(l),
                    None => baselines.push(Baseline::parse(c)?),
                }
            }
            let options = args.options();
            let mut learned_options = args.learned_options()?;
            anyhow::ensure!(
                learned_options.validation_scenario != options.test_scenario,
                "--ft-check-scenario: value {:?} is the test scenario: the gate must not see the test days",
                learned_options.validation_scenario
            );
            // The learned rows run with the tuned pi-ff constants: tune whenever they run.
            let report = study::run_study(&options, &baselines, !learned.is_empty(), print_point)?;
            learned_options.pi_tuning = report.tuning.as_ref().map(|t| t.tuning);
            if report.tuning.as_ref().is_some_and(|t| t.at_grid_edge) {
                eprintln!("warning: a tuned constant is at the edge of its grid");
            }
            let learned_results =
                learned::evaluate_learned(&options, &learned_options, &learned, |line| {
                    eprintln!("{line}")
                })?;
            print!("{}", study::markdown_table(&report.results));
            println!();
            print!(
                "{}",
                learned::comparison_table(&report.results, &learned_results)
            );
            let plots_dir = args.plots.clone().or_else(|| {
                args.json
                    .as_ref()
                    .map(|j| j.parent().unwrap_or(Path::new(".")).join("plots"))
            });
            if let Some(dir) = plots_dir {
                let mut traces = study::baseline_first_day_traces(&options, &report.results)?;
                traces.extend(learned_results.iter().filter_map(|l| l.first_day.clone()));
                for path in study::plots::write_day_plots(&dir, &traces)? {
                    eprintln!("plot written: {}", path.display());
                }
            }
            if let Some(path) = &args.json {
                let document = serde_json::json!({
                    "baselines": report,
                    "learned_options": learned_options,
                    "learned": learned_results,
                });
                write_json(path, &document)?;
            }
        }
        Command::Tune { args } => {
            let report = study::tune_baselines(&args.options(), print_point)?;
            println!(
                "chosen: ph_filter_time_constant_s = {}, feedforward_l_min_per_w_m2 = {}{}",
                report.tuning.ph_filter_time_constant_s,
                report.tuning.feedforward_l_min_per_w_m2,
                if report.at_grid_edge {
                    " (at the edge of the grid)"
                } else {
                    ""
                }
            );
            if let Some(path) = &args.json {
                write_json(path, &report)?;
            }
        }
        Command::Dataset {
            command:
                DatasetCommand::Generate {
                    scenario,
                    seed,
                    out,
                },
        } => {
            let mut file = OutputFile::create(&out, &[])?;
            let (rows, indices) = study::generate_dataset(
                &scenario,
                "default",
                seed,
                ControlConfig::default(),
                &mut file,
            )?;
            file.commit()?;
            println!(
                "{rows} transitions written to {} (IAE {:.1} pH·s, CCE {:.1} L/min)",
                out.display(),
                indices.iae_ph_s,
                indices.cce_l_min
            );
        }
        Command::Dataset {
            command:
                DatasetCommand::ImportPlant {
                    csv,
                    start_date,
                    utc_offset_h,
                    dilution_pump_l_min,
                    out,
                },
        } => {
            output::check_not_an_input(&out, &[&csv])?;
            let input = File::open(&csv).with_context(|| format!("open {}", csv.display()))?;
            let options = PlantImportOptions {
                start_date,
                utc_offset_s: utc_offset_h * 3600,
                dilution_pump_l_min,
                control: ControlConfig::default(),
            };
            let mut file = OutputFile::create(&out, &[&csv])?;
            let imported = import_plant_csv(input, &options, &mut file)
                .with_context(|| format!("plant csv {}", csv.display()))?;
            file.commit()?;
            println!(
                "{} transitions ({} usable) written to {}",
                imported.rows,
                imported.usable,
                out.display()
            );
        }
        Command::Train {
            dataset,
            out,
            preset,
            overrides,
        } => {
            training::as_daemon_child();
            let preset = training::parse_preset(&preset)?;
            let outcome = training::train_command(&dataset, &out, preset, overrides.overrides())?;
            print_outcome(&outcome, &out);
        }
        Command::Finetune {
            policy,
            recent,
            historical,
            out,
            overrides,
        } => {
            training::as_daemon_child();
            let outcome = training::finetune_command(
                &policy,
                &recent,
                historical.as_deref(),
                &out,
                overrides.overrides(),
            )?;
            print_outcome(&outcome, &out);
        }
        Command::Field {
            command:
                FieldSubcommand::Check {
                    config,
                    json,
                    write_heartbeat,
                },
        } => {
            let config = DaemonConfig::from_path(&config)?;
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            let check = runtime.block_on(daemon::commission::field_check(&config, write_heartbeat));
            if json {
                println!("{}", serde_json::to_string_pretty(&check)?);
            } else {
                print!("{}", check.render());
            }
            if !check.passed() {
                let failing = check.failing_keys();
                anyhow::bail!(UsageError(if failing.is_empty() {
                    format!(
                        "field check of {} failed: {}",
                        check.endpoint,
                        check
                            .connect_error
                            .as_deref()
                            .unwrap_or("the heartbeat write was refused")
                    )
                } else {
                    format!(
                        "field check of {} failed: {}",
                        check.endpoint,
                        failing.join(", ")
                    )
                }));
            }
        }
        Command::Policy {
            store,
            config,
            command,
        } => {
            let root = match (store, config) {
                (Some(store), _) => store,
                (None, Some(config)) => DaemonConfig::from_path(&config)?
                    .paths
                    .state_dir
                    .join(daemon::POLICIES_DIR),
                (None, None) => anyhow::bail!("give --store DIR or --config FILE"),
            };
            policy_command(&root, command)?
        }
        Command::Export {
            db,
            config,
            from,
            to,
            csv,
        } => {
            let db = match (db, config) {
                (Some(db), _) => db,
                (None, Some(config)) => DaemonConfig::from_path(&config)?
                    .paths
                    .state_dir
                    .join(daemon::recorder::HISTORIAN_FILE),
                (None, None) => anyhow::bail!("give --db FILE or --config FILE"),
            };
            export_command(&db, from, to, &csv)?
        }
    }
    Ok(())
}

/// Exit code of a bad configuration (as clap's usage errors).
const EXIT_BAD_CONFIG: u8 = 2;

fn main() -> ExitCode {
    match run(Cli::parse().command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            let bad_config = e.downcast_ref::<phagent::daemon::ConfigError>().is_some()
                || matches!(
                    e.downcast_ref::<phagent::daemon::DaemonError>(),
                    Some(phagent::daemon::DaemonError::Config(_))
                );
            // A policy artifact that does not verify is bad input too.
            let bad_artifact = matches!(
                e.downcast_ref::<phagent::policy_store::StoreError>(),
                Some(phagent::policy_store::StoreError::Artifact { .. })
            );
            // An output naming an input (or a directory) is refused before anything is written.
            let bad_output = matches!(
                e.downcast_ref::<OutputError>(),
                Some(OutputError::IsAnInput { .. } | OutputError::IsADirectory(_))
            );
            // Input the command cannot use: a training output naming a file, a plant file it
            // cannot import.
            let bad_input = matches!(
                e.downcast_ref::<phagent::training::TrainingError>(),
                Some(
                    phagent::training::TrainingError::OutputNotADirectory { .. }
                        | phagent::training::TrainingError::OutputIsParent { .. }
                )
            ) || matches!(
                e.downcast_ref::<PlantImportError>(),
                Some(e) if !matches!(e, PlantImportError::Dataset(_))
            );
            if bad_config
                || bad_artifact
                || bad_output
                || bad_input
                || e.downcast_ref::<UsageError>().is_some()
            {
                ExitCode::from(EXIT_BAD_CONFIG)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

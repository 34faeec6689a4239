//! The `phagent` command line as a library: the clap tree ([`Cli`]) and [`run`], which calls
//! each command's library function and prints what it returns. The binary (`src/main.rs`)
//! parses, calls [`run`] and exits with [`Error::exit_code`].

use std::fs::File;
use std::path::{Path, PathBuf};

use chrono::{DateTime, NaiveDate, NaiveTime, Utc};
use clap::{Parser, Subcommand};

use crate::agent::TrainOutcome;
use crate::control::ControlConfig;
use crate::daemon::{self, DaemonConfig};
use crate::dataset::plant_import::{import_plant_csv, PlantImportOptions};
use crate::demo;
use crate::error::Error;
use crate::historian::Historian;
use crate::output::{self, OutputFile};
use crate::policy_store::{self, PolicyStore};
use crate::study::plan::StudyPlan;
use crate::study::{self, GridPoint};
use crate::training::{self, TrainOverrides};

/// The `phagent` command line.
#[derive(Parser)]
#[command(
    name = "phagent",
    version,
    about = "pH control of an open raceway photobioreactor"
)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// `phagent dataset …`.
#[derive(Subcommand)]
pub enum DatasetCommand {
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

/// The commands.
#[derive(Subcommand)]
pub enum Command {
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
        /// A documented sim-plant variant (`sim-plant/params/variants/`) as the served plant:
        /// the initial policy is still trained on the nominal plant.
        #[arg(long)]
        plant_variant: Option<String>,
        /// Wall seconds per 10 s tick (the plant runs in lockstep).
        #[arg(long, default_value_t = 0.01)]
        wall_period_s: f64,
    },
    /// The evaluation study: per plant, tune pi-filt, pi-ff and pi-tuned and train the learned rows on
    /// the April development days, then run every row on the split's days (the November test
    /// days by default); prints per-plant and pooled tables with paired 95 % intervals.
    Study {
        /// Comma-separated controllers: pid, pi-filt, pi-ff, pi-tuned, rl, rl-ft, rl-paper,
        /// rl-td3bc.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "pid,pi-filt,pi-ff,pi-tuned,rl,rl-ft,rl-paper,rl-td3bc"
        )]
        controllers: Vec<String>,
        #[command(flatten)]
        args: StudyPlan,
    },
    /// Only the tuning of pi-filt, pi-ff and pi-tuned on the training days (grid and choice).
    Tune {
        #[command(flatten)]
        args: StudyPlan,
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
        /// A training config file (TOML: `preset` and any training key; unknown keys refused);
        /// its keys override the preset (its own `preset` wins over `--preset`).
        #[arg(long)]
        train_config: Option<PathBuf>,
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
        /// A training config file (as `train` takes it): its keys override the parent's
        /// hyperparameters (its `preset` does not apply: a fine-tune starts from its parent).
        #[arg(long)]
        train_config: Option<PathBuf>,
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
    /// The report of one plant day from the daemon's records (`state_dir/reports/DAY.md` and
    /// its plots): indices, modes, fallbacks, failed reads and writes, the policies that acted,
    /// the night's candidate and the gate's verdict. The daemon writes the same after each night.
    Report {
        /// The daemon's config file (its state directory; the historian is opened read-only).
        #[arg(long)]
        config: PathBuf,
        /// The local plant date, YYYY-MM-DD.
        #[arg(long)]
        day: chrono::NaiveDate,
        /// The directory of the report (default: the state directory's `reports`).
        #[arg(long)]
        out: Option<PathBuf>,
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

/// `phagent field …`.
#[derive(Subcommand)]
pub enum FieldSubcommand {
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

/// `phagent policy …`.
#[derive(Subcommand)]
pub enum PolicyCommand {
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
pub enum TimeBound {
    /// An instant.
    Instant(DateTime<Utc>),
    /// A date (UTC).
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

/// The overrides of `train` and `finetune`.
#[derive(clap::Args)]
pub struct OverrideArgs {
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
        "tuning: tau {:>5.1} s, k_ff {:.4}, Kp {:.1}, Ti {:.0} s: IAE {:.1}, CCE {:.1}, J {:.1}",
        p.ph_filter_time_constant_s,
        p.feedforward_l_min_per_w_m2,
        p.pi_gains.kp_l_min_per_ph,
        p.pi_gains.ti_s,
        p.indices.iae_ph_s,
        p.indices.cce_l_min,
        p.objective
    );
}

/// `phagent policy …` on the store at `root` (resolved from `--store`).
fn policy_command(root: &Path, command: PolicyCommand) -> Result<(), Error> {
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
fn export_command(db: &Path, from: TimeBound, to: TimeBound, csv: &Path) -> Result<(), Error> {
    let (from, to) = (from.instant(false), to.instant(true));
    if from >= to {
        return Err(Error::Usage(format!(
            "--from {from} is not before --to {to}"
        )));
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

/// Runs `cli`'s command.
pub fn run(cli: Cli) -> Result<(), Error> {
    match cli.command {
        Command::Run { config, max_ticks } => {
            let bounded = daemon::memory::limit_retention();
            let config = DaemonConfig::from_path(&config)?;
            let log_dir = config
                .log
                .audit_file
                .then_some(config.paths.log_dir.as_path());
            let _guard = daemon::audit::init(&config.log.level, log_dir, true)?;
            if !bounded {
                tracing::info!("glibc allocator settings not applied (another C library)");
            }
            let report = daemon::run_blocking(config, max_ticks)?;
            eprintln!(
                "phagent: stopped after {} ticks ({} late, {} records dropped)",
                report.ticks, report.late_ticks, report.dropped_records
            );
        }
        Command::CheckConfig { file, config } => {
            let Some(file) = file.or(config) else {
                return Err(Error::Usage("give FILE or --config FILE".into()));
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
            plant_variant,
            wall_period_s,
        } => {
            if days < 1 {
                return Err(Error::Usage(format!(
                    "--days: value {days} must be at least 1"
                )));
            }
            daemon::memory::limit_retention();
            let options = demo::DemoOptions {
                days,
                out: out.clone(),
                scenario,
                seed,
                plant_variant,
                wall_period_s,
                trainer_exe: std::env::current_exe().map_err(|source| Error::Io {
                    what: "the phagent executable".into(),
                    source,
                })?,
                progress_every_s: 2.0,
            };
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .map_err(runtime_error)?;
            let report = runtime.block_on(demo::run_demo(options))?;
            print!("{}", demo::render(&report));
            println!(
                "\nresults: {} (summary.md, summary.json, state/, log/)",
                out.display()
            );
        }
        Command::Study { controllers, args } => {
            daemon::memory::favour_reuse();
            let run = args.run(&controllers, |line| eprintln!("{line}"))?;
            print!("{}", run.tables);
            for path in run.plots {
                eprintln!("plot written: {}", path.display());
            }
        }
        Command::Tune { args } => {
            let report = args.tune(print_point)?;
            let gains = report.tuning.pi_gains.map_or_else(String::new, |g| {
                format!(
                    "; pi-tuned: kp_l_min_per_ph = {}, ti_s = {}",
                    g.kp_l_min_per_ph, g.ti_s
                )
            });
            println!(
                "chosen: ph_filter_time_constant_s = {}, feedforward_l_min_per_w_m2 = {}{gains}{}",
                report.tuning.ph_filter_time_constant_s,
                report.tuning.feedforward_l_min_per_w_m2,
                if report.at_grid_edge {
                    " (at the edge of the grid)"
                } else {
                    ""
                }
            );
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
                &study::plants::Plant::nominal(),
                &scenario,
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
            let input = File::open(&csv).map_err(|source| Error::Io {
                what: format!("open {}", csv.display()),
                source,
            })?;
            let options = PlantImportOptions {
                start_date,
                utc_offset_s: utc_offset_h * 3600,
                dilution_pump_l_min,
                control: ControlConfig::default(),
            };
            let mut file = OutputFile::create(&out, &[&csv])?;
            let imported = import_plant_csv(input, &options, &mut file).map_err(|source| {
                Error::PlantImport {
                    file: csv.clone(),
                    source,
                }
            })?;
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
            train_config,
            overrides,
        } => {
            daemon::memory::favour_reuse();
            training::as_daemon_child();
            let preset = training::parse_preset(&preset)?;
            let outcome = training::train_command(
                &dataset,
                &out,
                preset,
                train_config.as_deref(),
                overrides.overrides(),
            )?;
            print_outcome(&outcome, &out);
        }
        Command::Finetune {
            policy,
            recent,
            historical,
            out,
            train_config,
            overrides,
        } => {
            daemon::memory::favour_reuse();
            training::as_daemon_child();
            let outcome = training::finetune_command(
                &policy,
                &recent,
                historical.as_deref(),
                &out,
                train_config.as_deref(),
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
                .build()
                .map_err(runtime_error)?;
            let check = runtime.block_on(daemon::commission::field_check(&config, write_heartbeat));
            if json {
                println!("{}", serde_json::to_string_pretty(&check)?);
            } else {
                print!("{}", check.render());
            }
            if !check.passed() {
                let failing = check.failing_keys();
                return Err(Error::CheckFailed(if failing.is_empty() {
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
                (None, None) => {
                    return Err(Error::Usage("give --store DIR or --config FILE".into()))
                }
            };
            policy_command(&root, command)?
        }
        Command::Report { config, day, out } => {
            let config = DaemonConfig::from_path(&config)?;
            let state_dir = &config.paths.state_dir;
            let out = out.unwrap_or_else(|| state_dir.join(crate::daemon::REPORTS_DIR));
            let report = crate::day_report::write_day_report(
                state_dir,
                day,
                config.control.setpoint_ph,
                config.control.tick_period_s,
                config.nightly.night_at_s(),
                &out,
            )?;
            println!("{}", report.markdown());
            println!(
                "report written: {}",
                out.join(format!("{day}.md")).display()
            );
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
                (None, None) => return Err(Error::Usage("give --db FILE or --config FILE".into())),
            };
            export_command(&db, from, to, &csv)?
        }
    }
    Ok(())
}

fn runtime_error(source: std::io::Error) -> Error {
    Error::Io {
        what: "the async runtime".into(),
        source,
    }
}

//! `phagent demo`, the main job from a fresh clone: the paper's pipeline end to end on the
//! real parts. sim-plant's OPC UA server runs in process on loopback (lockstep time, Basic256Sha256
//! SignAndEncrypt with a user), PI-controlled April days make the historical dataset (Step 1),
//! an initial policy is trained offline on them (Step 2), and the daemon — the same
//! [`crate::daemon::run`] as `phagent run` — controls the plant over OPC UA for N days, with
//! the nightly fine-tune in a child process, the gate and the hot-swap (Step 3). It ends with
//! the indices per day next to the PI's on the same days (same seed, in process), written to
//! the results folder with the daemon's whole state (historian, policy store, audit log).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use chrono::{DateTime, NaiveDate, Utc};
use serde::Serialize;

use crate::agent::train;
use crate::closed_loop::{self, PhInput};
use crate::control::{ControlConfig, Controller};
use crate::daemon::{self, DaemonConfig, RunOptions, TickSummary};
use crate::day_report::{per_day, trace_of_records, DayIndices, IndexInput};
use crate::field::NodeIds;
use crate::historian::Historian;
use crate::study::learned::LearnedOptions;
use crate::study::plots::{write_day_plots, ControllerTrace, TracePoint};
use sim_plant::server::{PlantServer, ServeConfig};

/// Errors of the demo (each names the step).
#[derive(Debug, thiserror::Error)]
#[error("demo: {step}: {message}")]
pub struct DemoError {
    /// The step that failed.
    pub step: &'static str,
    /// Why.
    pub message: String,
}

fn err<E: std::fmt::Display>(step: &'static str) -> impl Fn(E) -> DemoError {
    move |e| DemoError {
        step,
        message: e.to_string(),
    }
}

/// Settings of one demo run.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// Simulated days the daemon controls.
    pub days: u32,
    /// Results folder (its `state/` and `log/` are replaced on each run).
    pub out: PathBuf,
    /// sim-plant scenario of the controlled days.
    pub scenario: String,
    /// Seed of the plant (weather, noise, events).
    pub seed: u64,
    /// A documented plant variant of sim-plant the server runs instead of the nominal plant
    /// (the initial policy is trained on the nominal plant's April days all the same).
    pub plant_variant: Option<String>,
    /// Wall seconds per 10 s tick (lockstep).
    pub wall_period_s: f64,
    /// The `phagent` executable of the nightly child.
    pub trainer_exe: PathBuf,
    /// Print a progress line every this many wall seconds (0: never).
    pub progress_every_s: f64,
}

/// What the demo did.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    /// Days the daemon controlled.
    pub days: u32,
    /// Ticks the daemon ran.
    pub ticks: u64,
    /// Rows in the historian.
    pub historian_rows: u64,
    /// Wall time of the daemon run, s.
    pub wall_s: f64,
    /// The daemon's indices per day.
    pub daemon: Vec<DayIndices>,
    /// The nominal PI's on the same plant days (in process).
    pub pi: Vec<DayIndices>,
    /// Nightly outcomes in order (and the initial policy's import).
    pub nightly: Vec<String>,
    /// Policy versions installed, in order.
    pub swaps: Vec<String>,
    /// CO2 used by the plant under the daemon, m³.
    pub co2_used_m3: f64,
    /// The PNG plots written, per day.
    pub plots: Vec<PathBuf>,
}

const USER: &str = "operator";
const PASSWORD: &str = "raceway-operator";

fn serve_config(options: &DemoOptions) -> Result<ServeConfig, DemoError> {
    let settings = match &options.plant_variant {
        Some(name) => {
            let text = sim_plant::variants::text(name).ok_or_else(|| DemoError {
                step: "plant variant",
                message: format!(
                    "{name:?} is not a variant (known: {})",
                    sim_plant::variants::names().join(", ")
                ),
            })?;
            std::fs::write(options.out.join("plant.toml"), text).map_err(err("plant variant"))?;
            "settings = \"plant.toml\"\n"
        }
        None => "",
    };
    let text = format!(
        "[plant]\n{settings}scenario = {:?}\nseed = {}\ndays = {}\nwarm_up_days = 1\n\
         [time]\nmode = \"lockstep\"\ntick_period_s = 10\n\
         [server]\nport = 0\npki_dir = \"pki/server\"\ntrust_client_certs = true\n\
         [[users]]\nname = \"{USER}\"\npassword = \"{PASSWORD}\"\n\
         [[endpoints]]\nsecurity = \"basic256-sha256-sign-and-encrypt\"\nusers = [\"{USER}\"]\n",
        options.scenario, options.seed, options.days
    );
    ServeConfig::from_toml_str(&text, "demo", &options.out).map_err(err("plant server config"))
}

fn daemon_config_text(
    options: &DemoOptions,
    server: &PlantServer,
    nightly: &LearnedOptions,
) -> String {
    let ns = server.namespace_index();
    format!(
        r#"# Written by `phagent demo`: the daemon's config for the in-process simulated plant.
[paths]
state_dir = "state"
log_dir = "log"
[loop]
wall_period_s = {wall}
clock = "plant-tag"
time_zone = "europe-madrid"
[control]
primary = "agent"
agent_handover_band_ph = {band}
[agent]
initial_policy = "initial-policy"
historical_dataset = "historical.csv"
[nightly]
epochs = {epochs}
steps_per_epoch = {steps}
train_epochs = {train_epochs}
buffer_days = 14
time_limit_s = 600.0
memory_limit_mib = 4096
check_scenario = {check:?}
check_seed = {check_seed}
[nightly.gate]
max_mean_deviation_l_min = {dev}
max_cost_increase_fraction = {frac}
[log]
level = "info"
[field]
endpoint_url = "{url}"
security = "basic256-sha256-sign-and-encrypt"
credentials_file = "credentials.toml"
pki_dir = "pki/client"
trust_server_certs = true
{nodes}"#,
        wall = options.wall_period_s,
        band = nightly.handover_band_ph,
        epochs = nightly.fine_tune_epochs,
        train_epochs = nightly.train.epochs,
        steps = nightly.fine_tune_steps_per_epoch,
        check = nightly.validation_scenario,
        check_seed = nightly.validation_seed,
        dev = nightly.gate.max_mean_deviation_l_min,
        frac = nightly.gate.max_cost_increase_fraction,
        url = server.endpoint_url(),
        nodes = NodeIds::sim_plant_defaults(ns)
            .without_status()
            .to_toml_table(),
    )
}

fn write_credentials(path: &Path) -> Result<(), DemoError> {
    std::fs::write(
        path,
        format!("username = \"{USER}\"\npassword = \"{PASSWORD}\"\n"),
    )
    .map_err(err("credentials file"))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))
            .map_err(err("credentials file"))?;
    }
    Ok(())
}

/// Steps 1 and 2: the PI's April days and the offline-trained initial policy (the study's
/// quick settings).
fn prepare_agent(out: &Path, learned: &LearnedOptions) -> Result<(), DemoError> {
    let historical = out.join("historical.csv");
    let file = std::fs::File::create(&historical).map_err(err("historical dataset"))?;
    let (rows, _) = crate::study::generate_dataset(
        &crate::study::plants::Plant::nominal(),
        "april-training",
        learned.data_seeds.first().copied().unwrap_or(11),
        ControlConfig::default(),
        std::io::BufWriter::new(file),
    )
    .map_err(err("historical dataset"))?;
    eprintln!(
        "demo: step 1: {rows} transitions of the PI on two April days -> {}",
        historical.display()
    );
    let dataset =
        crate::training::read_training_file(&historical).map_err(err("historical dataset"))?;
    let started = Instant::now();
    let outcome = train(&dataset, &learned.train).map_err(err("initial training"))?;
    let dir = out.join("initial-policy");
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(err("initial policy"))?;
    }
    outcome.artifact.save(&dir).map_err(err("initial policy"))?;
    eprintln!(
        "demo: step 2: initial policy {} trained offline in {:.1} s ({} gradient steps)",
        outcome.artifact.manifest.version_id,
        started.elapsed().as_secs_f64(),
        outcome.artifact.manifest.training.gradient_steps
    );
    Ok(())
}

fn progress_line(s: &TickSummary) -> String {
    let local = s
        .time
        .map(|t| {
            (t + chrono::Duration::seconds(i64::from(s.utc_offset_s)))
                .format("%Y-%m-%d %H:%M")
                .to_string()
        })
        .unwrap_or_else(|| "-".into());
    format!(
        "demo: plant {local} | {:<8} | pH {} | CO2 {:>5.2} L/min | policy {}{}",
        s.mode.map(|m| m.name()).unwrap_or("-"),
        s.ph.map(|p| format!("{p:.3}"))
            .unwrap_or_else(|| "  -  ".into()),
        s.co2_setpoint_l_min,
        s.policy_version.as_deref().unwrap_or("none (PI)"),
        if s.nightly_running {
            " | nightly job running"
        } else {
            ""
        }
    )
}

/// Runs the demo.
pub async fn run_demo(options: DemoOptions) -> Result<DemoReport, DemoError> {
    let out = &options.out;
    std::fs::create_dir_all(out).map_err(err("results folder"))?;
    for sub in ["state", "log", "plots"] {
        let p = out.join(sub);
        if p.exists() {
            std::fs::remove_dir_all(&p).map_err(err("results folder"))?;
        }
    }
    let learned = LearnedOptions::new(true);
    let setup = {
        let out = out.clone();
        let learned = learned.clone();
        tokio::task::spawn_blocking(move || prepare_agent(&out, &learned))
    };
    setup.await.map_err(err("set-up"))??;

    let serve = serve_config(&options)?;
    let sim_config = serve.sim.clone();
    let server = PlantServer::start(serve)
        .await
        .map_err(err("plant server"))?;
    eprintln!(
        "demo: sim-plant serves {} (lockstep, SignAndEncrypt)",
        server.endpoint_url()
    );
    write_credentials(&out.join("credentials.toml"))?;
    let config_path = out.join("phagent-demo.toml");
    std::fs::write(
        &config_path,
        daemon_config_text(&options, &server, &learned),
    )
    .map_err(err("daemon config"))?;
    let config = DaemonConfig::from_path(&config_path).map_err(err("daemon config"))?;
    let tick_period_s = config.control.tick_period_s;
    let state_dir = config.paths.state_dir.clone();
    let _log = daemon::audit::init(
        "warn,phagent::audit=info",
        Some(&config.paths.log_dir),
        true,
    )
    .map_err(err("logs"))?;

    let (progress_tx, progress_rx) = tokio::sync::watch::channel(TickSummary::default());
    let shutdown = tokio_util::sync::CancellationToken::new();
    let printer = (options.progress_every_s > 0.0).then(|| {
        let every = Duration::from_secs_f64(options.progress_every_s);
        let stop = shutdown.clone();
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = stop.cancelled() => break,
                    _ = tokio::time::sleep(every) => eprintln!("{}", progress_line(&progress_rx.borrow())),
                }
            }
        })
    });
    let ctrl_c = {
        let stop = shutdown.clone();
        tokio::spawn(async move {
            if tokio::signal::ctrl_c().await.is_ok() {
                stop.cancel();
            }
        })
    };
    // N days from the scenario start, ending at 23:58 of the last one (before its nightly job).
    let ticks = u64::from(options.days) * (86_400 / tick_period_s as u64) - 12;
    let started = Instant::now();
    let run = daemon::run(
        config,
        RunOptions {
            max_ticks: Some(ticks),
            trainer_exe: Some(options.trainer_exe.clone()),
            shutdown: shutdown.clone(),
            progress: Some(progress_tx),
            ..RunOptions::default()
        },
    )
    .await
    .map_err(err("daemon"));
    let wall_s = started.elapsed().as_secs_f64();
    shutdown.cancel();
    ctrl_c.abort();
    if let Some(p) = printer {
        let _ = p.await;
    }
    let report = run?;
    let co2_used_m3 = server.with_plant(|p| p.simulation().totals().co2_m3);
    server.stop().await.map_err(err("plant server"))?;

    let (historian, _) = Historian::open(&state_dir.join(daemon::recorder::HISTORIAN_FILE))
        .map_err(err("historian"))?;
    let historian_rows = historian.count().map_err(err("historian"))?;
    let far = DateTime::<Utc>::MAX_UTC;
    let rows = historian
        .ticks(DateTime::<Utc>::MIN_UTC, far)
        .map_err(err("historian"))?;
    let setpoint = ControlConfig::default().setpoint_ph;
    let daemon_inputs: Vec<IndexInput> = rows
        .iter()
        .map(|r| IndexInput::of_record(r, setpoint))
        .collect();
    let pi_ticks = {
        let sim_config = sim_config.clone();
        tokio::task::spawn_blocking(move || -> Result<Vec<closed_loop::SimTick>, DemoError> {
            let mut controller =
                Controller::new(ControlConfig::default()).map_err(err("PI reference"))?;
            Ok(
                closed_loop::run(sim_config, &mut controller, PhInput::LastSample)
                    .map_err(err("PI reference"))?
                    .ticks,
            )
        })
        .await
        .map_err(err("PI reference"))??
    };
    let pi: Vec<IndexInput> = pi_ticks
        .iter()
        .map(|t| IndexInput {
            date: t.time.local_date(),
            active: t.decision.active,
            error_ph: setpoint - t.measured_ph,
            setpoint_l_min: t.decision.co2_setpoint_l_min,
            mode: t.decision.mode,
        })
        .collect();
    let report = DemoReport {
        days: options.days,
        ticks: report.ticks,
        historian_rows,
        wall_s,
        daemon: per_day(&daemon_inputs, tick_period_s),
        pi: per_day(&pi, tick_period_s),
        nightly: report.nightly,
        swaps: report.swaps,
        co2_used_m3,
        plots: Vec::new(),
    };
    let plots = write_plots(out, &rows, &pi_ticks, setpoint)?;
    let report = DemoReport { plots, ..report };
    let json = serde_json::to_string_pretty(&report).map_err(err("summary"))?;
    std::fs::write(out.join("summary.json"), json).map_err(err("summary"))?;
    std::fs::write(out.join("summary.md"), render(&report)).map_err(err("summary"))?;
    Ok(report)
}

/// One `plots/<date>/` folder per day: the daemon's day next to the PI's on the same plant day.
fn write_plots(
    out: &Path,
    rows: &[crate::historian::TickRecord],
    pi: &[closed_loop::SimTick],
    setpoint_ph: f64,
) -> Result<Vec<PathBuf>, DemoError> {
    let mut dates: Vec<NaiveDate> = rows.iter().map(|r| r.time.local_date()).collect();
    dates.dedup();
    let mut written = Vec::new();
    for date in dates {
        let day: Vec<&crate::historian::TickRecord> = rows
            .iter()
            .filter(|r| r.time.local_date() == date)
            .collect();
        let daemon = trace_of_records("daemon", &day, setpoint_ph);
        let pi_trace = ControllerTrace {
            controller: "PI alone".into(),
            points: pi
                .iter()
                .filter(|t| t.time.local_date() == date)
                .map(|t| TracePoint {
                    local_time_h: t.time.local_seconds_of_day() / 3600.0,
                    measured_ph: t.measured_ph,
                    true_ph: t.true_ph_s2,
                    setpoint_ph,
                    co2_setpoint_l_min: t.decision.co2_setpoint_l_min,
                    irradiance_w_m2: t.decision.observation.irradiance_w_m2(),
                    dilution_flow_l_min: t.decision.observation.0[3],
                    reward: t.decision.reward.unwrap_or(f64::NAN),
                    active: t.decision.active,
                })
                .collect(),
        };
        let dir = out.join("plots").join(date.to_string());
        written.extend(write_day_plots(&dir, &[daemon, pi_trace]).map_err(err("plots"))?);
    }
    Ok(written)
}

/// The report as Markdown: per day, the daemon's indices next to the PI's.
pub fn render(report: &DemoReport) -> String {
    let mut s = format!(
        "# phagent demo: {} simulated days over OPC UA\n\n{} ticks, {} historian rows, {:.0} s wall, CO2 {:.2} m³.\n\n",
        report.days, report.ticks, report.historian_rows, report.wall_s, report.co2_used_m3
    );
    s.push_str("| day | controller | IAE (pH·s) | CCE (L/min) | max \\|e\\| | within ±0.1 | ticks agent / pid / fallback |\n|---|---|---:|---:|---:|---:|---|\n");
    for d in &report.daemon {
        let row = |name: &str, x: &DayIndices| {
            format!(
                "| {} | {name} | {:.0} | {:.0} | {:.3} | {:.1} % | {} / {} / {} |\n",
                x.date,
                x.iae_ph_s,
                x.cce_l_min,
                x.max_abs_error_ph,
                100.0 * x.within_0_1_fraction,
                x.mode_ticks[1],
                x.mode_ticks[2],
                x.mode_ticks[3]
            )
        };
        s.push_str(&row("daemon", d));
        if let Some(p) = report.pi.iter().find(|p| p.date == d.date) {
            s.push_str(&row("PI alone", p));
        }
    }
    s.push_str("\nIndices of the measured pH at S2 over the active periods; the PI row runs the nominal PI in process on the same plant days (same seed).\n\nNightly jobs and imports:\n\n");
    for n in &report.nightly {
        s.push_str(&format!("- {n}\n"));
    }
    s.push_str(&format!(
        "\nPolicies installed, in order: {}\n",
        if report.swaps.is_empty() {
            "none (the PI acted throughout)".to_string()
        } else {
            report.swaps.join(", ")
        }
    ));
    s.push_str(&format!(
        "\nPlots: {} PNG files under plots/<date>/ (pH, CO2, disturbances, reward; the daemon and the PI alone).\n",
        report.plots.len()
    ));
    s
}

//! The daemon's performance figures (issue 8), on the real parts: sim-plant's `PlantServer` in
//! process on 127.0.0.1, the daemon's `run` (or `phagent run` as a child for the soak) and the
//! real `phagent` binary for training children. A command, not a timed test:
//!
//! ```text
//! cargo bench --bench daemon -- <latency|jitter|soak|finetune|all> [options]
//! ```
//!
//! - `latency`: tick work read → decide → write over OPC UA, p50 / p99, security None and
//!   Basic256Sha256 SignAndEncrypt with a user (lockstep plant: the write includes its 10 s
//!   plant advance, ≈ 25 µs of model);
//! - `jitter`: tick start lateness p99 while a nightly `phagent finetune` child runs (scaled
//!   plant clock, one 10 s tick per wall second at ×10, the nightly time a few plant minutes
//!   after the start), and otherwise;
//! - `soak`: `phagent run` as a child for N simulated days in lockstep with a nightly job every
//!   night (fewer gradient steps per epoch so the nights fit), VmRSS sampled at 22:00 of each
//!   day (no nightly work in flight) and the historian's WAL size then;
//! - `finetune`: wall time of `phagent finetune` (default settings, 50 epochs, one thread) on
//!   one simulated April day of PI transitions, with two April days as the historical data.
//!
//! Options (defaults in brackets): `--ticks` [5000] and `--period-s` [0.01] of each latency
//! run; `--jitter-steps-per-epoch` [100], `--jitter-limit-s` [900]; `--days` [30],
//! `--soak-steps-per-epoch` [10], `--soak-period-s` [0.003]; `--epochs` [50],
//! `--steps-per-epoch` [the policy's own]; `--work DIR` [target/tmp/bench-daemon] (the PKI,
//! datasets and the parent policy are kept there between runs); `--json FILE`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use chrono::Timelike;
use phagent::agent::artifact::PolicyArtifact;
use phagent::daemon::config::NightlyConfig;
use phagent::daemon::latency::LatencySummary;
use phagent::daemon::{self, DaemonConfig, RunOptions, RunReport, TickSummary};
use phagent::field::NodeIds;
use serde_json::{json, Value};
use sim_plant::server::{PlantServer, ServeConfig};

const USER: &str = "operator";
const PASSWORD: &str = "raceway-operator";
const TICKS_PER_DAY: u64 = 8640;

type BenchResult<T> = Result<T, String>;

#[derive(Clone, Debug)]
struct Args {
    parts: Vec<String>,
    ticks: u64,
    period_s: f64,
    jitter_steps_per_epoch: usize,
    jitter_limit_s: f64,
    days: u32,
    soak_steps_per_epoch: usize,
    soak_period_s: f64,
    epochs: usize,
    steps_per_epoch: Option<usize>,
    work: PathBuf,
    json: Option<PathBuf>,
}

fn parse_args() -> BenchResult<Args> {
    let mut args = Args {
        parts: Vec::new(),
        ticks: 5000,
        period_s: 0.01,
        jitter_steps_per_epoch: 100,
        jitter_limit_s: 900.0,
        days: 30,
        soak_steps_per_epoch: 10,
        soak_period_s: 0.003,
        epochs: 50,
        steps_per_epoch: None,
        work: Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-daemon"),
        json: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name}: missing value"));
        fn number<T: std::str::FromStr>(name: &str, text: String) -> BenchResult<T> {
            text.parse()
                .map_err(|_| format!("{name}: value {text:?} is not a number"))
        }
        match arg.as_str() {
            // cargo bench passes --bench to a harness-less target.
            "--bench" => {}
            "--ticks" => args.ticks = number(&arg, value(&arg)?)?,
            "--period-s" => args.period_s = number(&arg, value(&arg)?)?,
            "--jitter-steps-per-epoch" => args.jitter_steps_per_epoch = number(&arg, value(&arg)?)?,
            "--jitter-limit-s" => args.jitter_limit_s = number(&arg, value(&arg)?)?,
            "--days" => args.days = number(&arg, value(&arg)?)?,
            "--soak-steps-per-epoch" => args.soak_steps_per_epoch = number(&arg, value(&arg)?)?,
            "--soak-period-s" => args.soak_period_s = number(&arg, value(&arg)?)?,
            "--epochs" => args.epochs = number(&arg, value(&arg)?)?,
            "--steps-per-epoch" => args.steps_per_epoch = Some(number(&arg, value(&arg)?)?),
            "--work" => args.work = PathBuf::from(value(&arg)?),
            "--json" => args.json = Some(PathBuf::from(value(&arg)?)),
            "latency" | "jitter" | "soak" | "finetune" => args.parts.push(arg.clone()),
            "all" => args.parts.extend(
                ["latency", "jitter", "soak", "finetune"]
                    .iter()
                    .map(|s| s.to_string()),
            ),
            other => {
                return Err(format!(
                    "unknown argument {other:?} (parts: latency, jitter, soak, finetune, all)"
                ))
            }
        }
    }
    if args.parts.is_empty() {
        return Err("name a part: latency, jitter, soak, finetune or all".into());
    }
    if args.days < 2 {
        return Err(format!(
            "--days: value {} must be at least 2 (steady state is after day 1)",
            args.days
        ));
    }
    Ok(args)
}

/// One line of the result table.
struct Row {
    part: &'static str,
    size: String,
    figure: &'static str,
    value: String,
    goal: &'static str,
    met: Option<bool>,
}

fn ms(seconds: Option<f64>) -> String {
    seconds.map_or_else(|| "-".into(), |s| format!("{:.3} ms", s * 1e3))
}

fn summary_json(s: &LatencySummary) -> Value {
    json!({"count": s.count, "p50_s": s.p50_s, "p99_s": s.p99_s, "max_s": s.max_s})
}

fn phagent_exe() -> BenchResult<PathBuf> {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_phagent"));
    if exe.is_file() {
        Ok(exe)
    } else {
        Err(format!(
            "{} does not exist: build it with `cargo build --release --bin phagent`",
            exe.display()
        ))
    }
}

/// Runs `phagent args…` (one OpenMP thread), its stdout on success.
fn phagent(args: &[&str]) -> BenchResult<String> {
    let exe = phagent_exe()?;
    let output = Command::new(&exe)
        .args(args)
        .env("OMP_NUM_THREADS", "1")
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("{}: {e}", exe.display()))?;
    if !output.status.success() {
        return Err(format!(
            "phagent {}: {}\n{}",
            args.join(" "),
            output.status,
            String::from_utf8_lossy(&output.stderr)
        ));
    }
    Ok(String::from_utf8_lossy(&output.stdout).into_owned())
}

fn path_str(p: &Path) -> BenchResult<&str> {
    p.to_str()
        .ok_or_else(|| format!("path {}: not UTF-8", p.display()))
}

fn runtime() -> BenchResult<tokio::runtime::Runtime> {
    // As `phagent run`: two workers.
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))
}

/// The shared inputs: two April days of the PI (historical), one April day (the recent day of
/// the fine-tune run) and a small trained parent policy; kept in the work folder.
struct Prepared {
    historical: PathBuf,
    recent_day: PathBuf,
    parent: PathBuf,
}

fn prepare(work: &Path) -> BenchResult<Prepared> {
    std::fs::create_dir_all(work).map_err(|e| format!("{}: {e}", work.display()))?;
    let historical = work.join("historical.csv");
    if !current_dataset(&historical) {
        let out = phagent(&[
            "dataset",
            "generate",
            "--scenario",
            "april-training",
            "--seed",
            "11",
            "--out",
            path_str(&historical)?,
        ])?;
        eprint!("bench: {out}");
    }
    let recent_day = work.join("recent-day.csv");
    if !current_dataset(&recent_day) {
        let out = phagent(&[
            "dataset",
            "generate",
            "--scenario",
            "april-15",
            "--seed",
            "2",
            "--out",
            path_str(&recent_day)?,
        ])?;
        eprint!("bench: {out}");
    }
    let parent = work.join("parent-policy");
    let parent_fits = PolicyArtifact::load(&parent)
        .is_ok_and(|a| phagent::agent::LearnedPolicy::from_artifact(&a).is_ok());
    if !parent_fits || daemon_preset_changed(&parent) {
        if parent.exists() {
            std::fs::remove_dir_all(&parent).map_err(|e| format!("{}: {e}", parent.display()))?;
        }
        // One epoch of the daemon's first-training preset: the parent's quality does not
        // change the timings, and its steps per epoch (500) are what a fine-tune of it uses by
        // default.
        let out = phagent(&[
            "train",
            "--dataset",
            path_str(&historical)?,
            "--out",
            path_str(&parent)?,
            "--preset",
            &NightlyConfig::default().train_preset,
            "--epochs",
            "1",
            "--seed",
            "1",
        ])?;
        eprint!("bench: parent: {out}");
    }
    Ok(Prepared {
        historical,
        recent_day,
        parent,
    })
}

/// Whether `path` holds a transition file this build reads (a file of an older format is
/// generated again).
fn current_dataset(path: &Path) -> bool {
    std::fs::File::open(path)
        .ok()
        .is_some_and(|f| phagent::dataset::read_transitions(std::io::BufReader::new(f)).is_ok())
}

/// Whether the kept parent was trained with another preset than the daemon's first training
/// uses now (its manifest records the settings, not the preset's name: compared through them).
fn daemon_preset_changed(parent: &Path) -> bool {
    let Ok(artifact) = PolicyArtifact::load(parent) else {
        return true;
    };
    let Ok(preset) = phagent::training::parse_preset(&NightlyConfig::default().train_preset) else {
        return true;
    };
    let wanted = phagent::agent::TrainConfig::preset(preset);
    let got = &artifact.manifest.hyperparameters;
    (
        got.actor_base,
        got.hidden_units,
        got.critic_pretraining_steps,
    ) != (
        wanted.actor_base,
        wanted.hidden_units,
        wanted.critic_pretraining_steps,
    )
}

/// A policy store in `state_dir/policies` whose current version is the parent.
fn seed_store(state_dir: &Path, parent: &Path) -> BenchResult<()> {
    let store = state_dir.join(daemon::POLICIES_DIR);
    let out = phagent(&[
        "policy",
        "--store",
        path_str(&store)?,
        "add",
        path_str(parent)?,
    ])?;
    let version = out
        .split_whitespace()
        .nth(1)
        .ok_or_else(|| format!("policy add: unexpected output {out:?}"))?;
    phagent(&[
        "policy",
        "--store",
        path_str(&store)?,
        "promote",
        version,
        "--reason",
        "bench",
    ])?;
    Ok(())
}

fn write_credentials(dir: &Path) -> BenchResult<PathBuf> {
    let path = dir.join("credentials.toml");
    std::fs::write(
        &path,
        format!("username = \"{USER}\"\npassword = \"{PASSWORD}\"\n"),
    )
    .map_err(|e| format!("{}: {e}", path.display()))?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}

/// A serve config: `time` is the `[time]` table's body; a None endpoint (anonymous and the
/// operator) and a Basic256Sha256 SignAndEncrypt endpoint for the operator.
fn serve_config(
    work: &Path,
    scenario: &str,
    days: Option<u32>,
    time: &str,
) -> BenchResult<ServeConfig> {
    let days = days.map(|d| format!("days = {d}\n")).unwrap_or_default();
    let text = format!(
        "[plant]\nscenario = \"{scenario}\"\nseed = 3\n{days}\
         [time]\n{time}\n\
         [server]\nport = 0\npki_dir = {:?}\ntrust_client_certs = true\n\
         [[users]]\nname = \"{USER}\"\npassword = \"{PASSWORD}\"\n\
         [[endpoints]]\nsecurity = \"none\"\nanonymous = true\nusers = [\"{USER}\"]\n\
         [[endpoints]]\nsecurity = \"basic256-sha256-sign-and-encrypt\"\nusers = [\"{USER}\"]\n",
        path_str(&work.join("pki/server"))?
    );
    ServeConfig::from_toml_str(&text, "bench", work).map_err(|e| e.to_string())
}

/// The daemon's config file text against `server`; `extra` holds the `[nightly]` and `[agent]`
/// tables.
fn daemon_config_text(
    work: &Path,
    server: &PlantServer,
    wall_period_s: f64,
    secure: bool,
    extra: &str,
) -> BenchResult<String> {
    let security = if secure {
        "security = \"basic256-sha256-sign-and-encrypt\"\ncredentials_file = \"credentials.toml\""
    } else {
        "security = \"none\""
    };
    Ok(format!(
        "[paths]\nstate_dir = \"state\"\nlog_dir = \"log\"\n\
         [loop]\nwall_period_s = {wall_period_s}\nclock = \"plant-tag\"\n\
         [control]\nprimary = \"agent\"\n\
         {extra}\n\
         [log]\nlevel = \"warn\"\n\
         [field]\nendpoint_url = \"{}\"\n{security}\npki_dir = {:?}\ntrust_server_certs = true\n\
         read_timeout_s = 2.0\nwrite_timeout_s = 2.0\nconnect_timeout_s = 10.0\n{}",
        server.endpoint_url(),
        path_str(&work.join("pki/client"))?,
        NodeIds::sim_plant_defaults(server.namespace_index()).to_toml_table(),
    ))
}

fn run_dir(work: &Path, name: &str) -> BenchResult<PathBuf> {
    let dir = work.join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    write_credentials(&dir)?;
    Ok(dir)
}

fn config_in(dir: &Path, text: &str) -> BenchResult<(PathBuf, DaemonConfig)> {
    let path = dir.join("phagent.toml");
    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    let config = DaemonConfig::from_path(&path).map_err(|e| e.to_string())?;
    Ok((path, config))
}

fn latency(args: &Args, json_out: &mut Value) -> BenchResult<Vec<Row>> {
    let server_rt = runtime()?;
    let daemon_rt = runtime()?;
    let server = server_rt
        .block_on(PlantServer::start(serve_config(
            &args.work,
            "november-15",
            None,
            "mode = \"lockstep\"\ntick_period_s = 10",
        )?))
        .map_err(|e| format!("server start: {e}"))?;
    let mut rows = Vec::new();
    for (secure, name) in [
        (false, "None"),
        (true, "Basic256Sha256 SignAndEncrypt, user"),
    ] {
        let dir = run_dir(
            &args.work,
            if secure {
                "latency-secure"
            } else {
                "latency-none"
            },
        )?;
        let text = daemon_config_text(
            &args.work,
            &server,
            args.period_s,
            secure,
            "[nightly]\nenabled = false",
        )?;
        let (_, config) = config_in(&dir, &text)?;
        eprintln!(
            "bench: latency, {name}: {} ticks every {} s",
            args.ticks, args.period_s
        );
        let started = Instant::now();
        let report = daemon_rt
            .block_on(daemon::run(
                config,
                RunOptions {
                    max_ticks: Some(args.ticks),
                    ..RunOptions::default()
                },
            ))
            .map_err(|e| format!("daemon: {e}"))?;
        let wall_s = started.elapsed().as_secs_f64();
        let work = report.latency.work.summary();
        let size = format!("{} ticks, {} s apart, {name}", report.ticks, args.period_s);
        rows.push(Row {
            part: "latency",
            size: size.clone(),
            figure: "tick read→decide→write p50",
            value: ms(work.p50_s),
            goal: "",
            met: None,
        });
        rows.push(Row {
            part: "latency",
            size: size.clone(),
            figure: "tick read→decide→write p99",
            value: ms(work.p99_s),
            goal: "≤ 5 ms",
            met: work.p99_s.map(|p| p <= 0.005),
        });
        rows.push(Row {
            part: "latency",
            size,
            figure: "tick max (first: connect)",
            value: ms(work.max_s),
            goal: "",
            met: None,
        });
        json_out[if secure {
            "latency_secure"
        } else {
            "latency_none"
        }] = json!({
            "ticks": report.ticks, "period_s": args.period_s, "wall_s": wall_s,
            "work": summary_json(&work),
            "lateness": summary_json(&report.latency.lateness().summary()),
            "dropped_records": report.dropped_records,
        });
    }
    server_rt
        .block_on(server.shutdown())
        .map_err(|e| format!("server: {e}"))?;
    Ok(rows)
}

/// Local plant time as HH:MM, `ahead_s` plant seconds after `server`'s present time, rounded
/// up to the minute.
fn local_time_ahead(server: &PlantServer, ahead_s: u32) -> String {
    let local = server.with_plant(|p| p.simulation().time().local());
    let s = (local.num_seconds_from_midnight() + ahead_s).div_ceil(60) * 60 % 86_400;
    format!("{:02}:{:02}", s / 3600, s / 60 % 60)
}

fn jitter(args: &Args, prepared: &Prepared, json_out: &mut Value) -> BenchResult<Vec<Row>> {
    const SCALE: f64 = 10.0;
    let server_rt = runtime()?;
    let daemon_rt = runtime()?;
    let server = server_rt
        .block_on(PlantServer::start(serve_config(
            &args.work,
            "april-15",
            None,
            &format!("mode = \"scaled\"\nscale = {SCALE}"),
        )?))
        .map_err(|e| format!("server start: {e}"))?;
    // Late morning, the controller active: the job's recent data has usable rows.
    server.with_plant(|p| {
        while p.simulation().time().local().hour() < 11 {
            p.advance(600);
        }
    });
    let dir = run_dir(&args.work, "jitter")?;
    seed_store(&dir.join("state"), &prepared.parent)?;
    // Five plant minutes (30 wall seconds) of ticks before the job.
    let at_local = local_time_ahead(&server, 300);
    let extra = format!(
        "[agent]\nhistorical_dataset = {:?}\n\
         [nightly]\nat_local = \"{at_local}\"\nepochs = 50\nsteps_per_epoch = {}\n",
        path_str(&prepared.historical)?,
        args.jitter_steps_per_epoch
    );
    let text = daemon_config_text(&args.work, &server, 10.0 / SCALE, false, &extra)?;
    let (_, config) = config_in(&dir, &text)?;
    eprintln!(
        "bench: jitter: ticks every {} s (plant ×{SCALE}), nightly fine-tune at {at_local} plant time",
        10.0 / SCALE
    );
    let (progress_tx, mut progress) = tokio::sync::watch::channel(TickSummary::default());
    let shutdown = tokio_util::sync::CancellationToken::new();
    let limit = Duration::from_secs_f64(args.jitter_limit_s);
    let report: RunReport = daemon_rt.block_on(async {
        let run = tokio::spawn(daemon::run(
            config,
            RunOptions {
                shutdown: shutdown.clone(),
                progress: Some(progress_tx),
                trainer_exe: Some(phagent_exe()?),
                ..RunOptions::default()
            },
        ));
        // Until the job has run and ended, and 20 ticks more. A job that ends within the tick
        // it started in is never seen running: its work folder says it started, and five
        // ticks without it running say it ended.
        let deadline = Instant::now() + limit;
        let mut seen_running = false;
        let mut folder_at = None;
        let mut ended_at = None;
        let jobs = dir.join("state/nightly");
        while Instant::now() < deadline {
            let s = progress.borrow().clone();
            seen_running |= s.nightly_running;
            if folder_at.is_none() && std::fs::read_dir(&jobs).is_ok_and(|mut d| d.next().is_some())
            {
                folder_at = Some(s.ticks);
            }
            let ended = (seen_running && !s.nightly_running)
                || (!seen_running && folder_at.is_some_and(|t| s.ticks >= t + 5));
            if ended && ended_at.is_none() {
                ended_at = Some(s.ticks);
            }
            if ended_at.is_some_and(|t| s.ticks >= t + 20) {
                break;
            }
            let _ = tokio::time::timeout(Duration::from_secs(5), progress.changed()).await;
        }
        shutdown.cancel();
        run.await
            .map_err(|e| format!("daemon task: {e}"))?
            .map_err(|e| format!("daemon: {e}"))
    })?;
    server_rt
        .block_on(server.shutdown())
        .map_err(|e| format!("server: {e}"))?;
    let nightly = report.latency.lateness_nightly.summary();
    let otherwise = report.latency.lateness_otherwise.summary();
    if nightly.count == 0 {
        return Err(format!(
            "jitter: no tick ran during a nightly job within {} s (outcomes {:?})",
            args.jitter_limit_s, report.nightly
        ));
    }
    let size = format!(
        "{} ticks ({} during the job, 50 epochs × {} steps)",
        report.ticks, nightly.count, args.jitter_steps_per_epoch
    );
    json_out["jitter"] = json!({
        "ticks": report.ticks, "wall_period_s": 10.0 / SCALE,
        "steps_per_epoch": args.jitter_steps_per_epoch, "epochs": 50,
        "lateness_nightly": summary_json(&nightly),
        "lateness_otherwise": summary_json(&otherwise),
        "work": summary_json(&report.latency.work.summary()),
        "nightly": report.nightly,
    });
    Ok(vec![
        Row {
            part: "jitter",
            size: size.clone(),
            figure: "lateness p99, fine-tune running",
            value: ms(nightly.p99_s),
            goal: "≤ 50 ms",
            met: nightly.p99_s.map(|p| p <= 0.05),
        },
        Row {
            part: "jitter",
            size: size.clone(),
            figure: "lateness max, fine-tune running",
            value: ms(nightly.max_s),
            goal: "",
            met: None,
        },
        Row {
            part: "jitter",
            size,
            figure: "lateness p99, otherwise",
            value: ms(otherwise.p99_s),
            goal: "",
            met: None,
        },
    ])
}

/// A `kB` line of `/proc/<pid>/status` (`VmRSS`, `RssAnon`, `RssFile`), KiB.
fn status_kib(pid: u32, key: &str) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.split(':').next() == Some(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Seconds from midnight to 22:00, when the soak samples the daemon's memory: an hour before
/// the night's job, the last one long finished (a night takes a few plant hours at the soak's
/// wall period).
const SAMPLE_AT_S: i64 = 79_200;

fn soak(args: &Args, prepared: &Prepared, json_out: &mut Value) -> BenchResult<Vec<Row>> {
    let server_rt = runtime()?;
    let server = server_rt
        .block_on(PlantServer::start(serve_config(
            &args.work,
            "november-test",
            Some(args.days + 1),
            "mode = \"lockstep\"\ntick_period_s = 10",
        )?))
        .map_err(|e| format!("server start: {e}"))?;
    let dir = run_dir(&args.work, "soak")?;
    seed_store(&dir.join("state"), &prepared.parent)?;
    let extra = format!(
        "[agent]\nhistorical_dataset = {:?}\n\
         [nightly]\nepochs = 50\nsteps_per_epoch = {}\ntime_limit_s = 600.0\n",
        path_str(&prepared.historical)?,
        args.soak_steps_per_epoch
    );
    let text = daemon_config_text(&args.work, &server, args.soak_period_s, false, &extra)?;
    let (config_path, _) = config_in(&dir, &text)?;
    // Days from the scenario start (00:00 local), ending at 23:58 of the last.
    let ticks = u64::from(args.days) * TICKS_PER_DAY - 12;
    let start_utc = server.with_plant(|p| p.simulation().time().utc);
    let stderr = std::fs::File::create(dir.join("phagent-run.log"))
        .map_err(|e| format!("{}: {e}", dir.display()))?;
    let exe = phagent_exe()?;
    let mut child = Command::new(&exe)
        .args(["run", "--config", path_str(&config_path)?, "--max-ticks"])
        .arg(ticks.to_string())
        .env("OMP_NUM_THREADS", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .map_err(|e| format!("{}: {e}", exe.display()))?;
    eprintln!(
        "bench: soak: phagent run (pid {}) for {} days ({ticks} ticks), nightly 50 epochs × {} steps",
        child.id(),
        args.days,
        args.soak_steps_per_epoch
    );
    let started = Instant::now();
    let mut samples_kib: Vec<u64> = Vec::new();
    // The private part (heap, stacks) apart from the mapped files (libtorch's code pages are
    // counted in VmRSS once touched, and are shared and reclaimable).
    let mut anon_kib: Vec<u64> = Vec::new();
    let mut last_day = 0;
    // The historian's WAL at the daily samples: bounded however fast the lockstep run records.
    let mut wal_max_bytes = 0u64;
    let status = loop {
        if let Some(status) = child.try_wait().map_err(|e| format!("phagent run: {e}"))? {
            break status;
        }
        let elapsed_s =
            server.with_plant(|p| (p.simulation().time().utc - start_utc).num_seconds());
        // 22:00 of each day (day 1's before the first night): no nightly work is in flight
        // then, so a sample is the daemon's standing memory, not a job's transient.
        let day = (elapsed_s - SAMPLE_AT_S).div_euclid(86_400) + 1;
        if day > last_day {
            last_day = day;
            let wal = dir.join("state").join("historian.sqlite-wal");
            wal_max_bytes = wal_max_bytes.max(std::fs::metadata(&wal).map_or(0, |m| m.len()));
            if let Some(kib) = status_kib(child.id(), "VmRSS") {
                samples_kib.push(kib);
                let anon = status_kib(child.id(), "RssAnon").unwrap_or(0);
                anon_kib.push(anon);
                eprintln!(
                    "bench: soak: day {day}: VmRSS {:.1} MiB, RssAnon {:.1} MiB ({:.0} s)",
                    kib as f64 / 1024.0,
                    anon as f64 / 1024.0,
                    started.elapsed().as_secs_f64()
                );
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    // The last sample: just before the end (23:58 of the last day).
    let wall_s = started.elapsed().as_secs_f64();
    server_rt
        .block_on(server.shutdown())
        .map_err(|e| format!("server: {e}"))?;
    if !status.success() {
        return Err(format!(
            "phagent run: {status} (log {})",
            dir.join("phagent-run.log").display()
        ));
    }
    let events = audit_events(&dir.join("log"));
    let nights = events
        .iter()
        .filter(|e| e["event"] == "nightly_started")
        .count();
    let accepted = events
        .iter()
        .filter(|e| e["event"] == "candidate_accepted")
        .count();
    let failed = events
        .iter()
        .filter(|e| e["event"] == "nightly_failed")
        .count();
    let (Some(&day1), Some(&last)) = (samples_kib.first(), samples_kib.last()) else {
        return Err("soak: no VmRSS sample".into());
    };
    let growth = (last as f64 - day1 as f64) / day1 as f64;
    let peak = samples_kib.iter().copied().max().unwrap_or(last);
    let size = format!(
        "{} days, {ticks} ticks, {nights} nights (50 × {} steps)",
        args.days, args.soak_steps_per_epoch
    );
    json_out["soak"] = json!({
        "days": args.days, "ticks": ticks, "wall_s": wall_s, "wall_period_s": args.soak_period_s,
        "steps_per_epoch": args.soak_steps_per_epoch, "epochs": 50,
        "nights": nights, "accepted": accepted, "failed": failed,
        "vm_rss_kib_per_day": samples_kib,
        "rss_anon_kib_per_day": anon_kib,
        "historian_wal_max_bytes": wal_max_bytes,
    });
    let anon_growth = match (anon_kib.first(), anon_kib.last()) {
        (Some(&first), Some(&last)) if first > 0 => (last as f64 - first as f64) / first as f64,
        _ => f64::NAN,
    };
    let growth_after_first_night = match samples_kib.get(1) {
        Some(&day2) if samples_kib.len() > 2 => Some((last as f64 - day2 as f64) / day2 as f64),
        _ => None,
    };
    let mib = |kib: u64| format!("{:.1} MiB", kib as f64 / 1024.0);
    Ok(vec![
        Row {
            part: "soak",
            size: size.clone(),
            figure: "VmRSS at 22:00 of day 1 (before the first night)",
            value: mib(day1),
            goal: "≤ 300 MB",
            met: Some(day1 as f64 * 1024.0 <= 300e6),
        },
        Row {
            part: "soak",
            size: size.clone(),
            figure: "VmRSS peak of the daily samples",
            value: mib(peak),
            goal: "",
            met: None,
        },
        Row {
            part: "soak",
            size: size.clone(),
            figure: "VmRSS growth, last day vs day 1",
            value: format!("{:+.2} %", growth * 100.0),
            goal: "< 10 %",
            met: Some(growth < 0.10),
        },
        Row {
            part: "soak",
            size: size.clone(),
            figure: "VmRSS growth, last day vs day 2 (after the first night)",
            value: growth_after_first_night
                .map_or("–".to_string(), |g| format!("{:+.2} %", g * 100.0)),
            goal: "< 5 %",
            met: growth_after_first_night.map(|g| g < 0.05),
        },
        Row {
            part: "soak",
            size: size.clone(),
            figure: "RssAnon (heap) growth, last day vs day 1",
            value: format!(
                "{:+.2} % ({:.1} → {:.1} MiB)",
                anon_growth * 100.0,
                anon_kib.first().copied().unwrap_or(0) as f64 / 1024.0,
                anon_kib.last().copied().unwrap_or(0) as f64 / 1024.0
            ),
            goal: "",
            met: None,
        },
        Row {
            part: "soak",
            size,
            figure: "historian WAL, largest at the daily samples",
            value: format!("{:.1} MiB", wal_max_bytes as f64 / (1024.0 * 1024.0)),
            goal: "≤ 32 MiB",
            met: Some(wal_max_bytes <= 32 * 1024 * 1024),
        },
    ])
}

fn audit_events(log_dir: &Path) -> Vec<Value> {
    let mut events = Vec::new();
    let Ok(entries) = std::fs::read_dir(log_dir) else {
        return events;
    };
    for entry in entries.flatten() {
        if entry
            .file_name()
            .to_string_lossy()
            .starts_with("audit.jsonl")
        {
            let text = std::fs::read_to_string(entry.path()).unwrap_or_default();
            events.extend(text.lines().filter_map(|l| serde_json::from_str(l).ok()));
        }
    }
    events
}

fn finetune(args: &Args, prepared: &Prepared, json_out: &mut Value) -> BenchResult<Vec<Row>> {
    let out = args.work.join("finetune-candidate");
    if out.exists() {
        std::fs::remove_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    }
    let epochs = args.epochs.to_string();
    let steps = args.steps_per_epoch.map(|s| s.to_string());
    let mut command = vec![
        "finetune",
        "--policy",
        path_str(&prepared.parent)?,
        "--recent",
        path_str(&prepared.recent_day)?,
        "--historical",
        path_str(&prepared.historical)?,
        "--out",
        path_str(&out)?,
        "--epochs",
        &epochs,
        "--seed",
        "1",
    ];
    if let Some(s) = &steps {
        command.extend(["--steps-per-epoch", s]);
    }
    eprintln!("bench: finetune: phagent {}", command.join(" "));
    let started = Instant::now();
    phagent(&command)?;
    let wall_s = started.elapsed().as_secs_f64();
    let artifact = PolicyArtifact::load(&out).map_err(|e| format!("candidate: {e}"))?;
    let steps_total = artifact.manifest.training.gradient_steps;
    let recent_rows = std::fs::read_to_string(&prepared.recent_day)
        .map_err(|e| format!("{}: {e}", prepared.recent_day.display()))?
        .lines()
        .count()
        .saturating_sub(2);
    let size = format!(
        "{} epochs, {steps_total} gradient steps (critic-only ones included), {recent_rows} recent rows, 1 thread",
        args.epochs
    );
    json_out["finetune"] = json!({
        "epochs": args.epochs, "gradient_steps": steps_total, "recent_rows": recent_rows,
        "wall_s": wall_s,
    });
    Ok(vec![Row {
        part: "finetune",
        size,
        figure: "phagent finetune wall time",
        value: format!("{wall_s:.1} s"),
        goal: "≤ 180 s",
        met: Some(wall_s <= 180.0),
    }])
}

fn print_header() {
    println!("| part | size | figure | value | goal | met |");
    println!("|---|---|---|---|---|---|");
}

fn print_rows(rows: &[Row]) {
    for r in rows {
        let met = match r.met {
            Some(true) => "yes",
            Some(false) => "NO",
            None => "",
        };
        println!(
            "| {} | {} | {} | {} | {} | {met} |",
            r.part, r.size, r.figure, r.value, r.goal
        );
    }
}

fn machine() -> Value {
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    json!({
        "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "loadavg": load.trim(),
    })
}

fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("bench: {e}");
            std::process::exit(2);
        }
    };
    let mut json_out = json!({"machine_before": machine()});
    let mut rows = Vec::new();
    let mut failed = false;
    let needs_inputs = args.parts.iter().any(|p| p != "latency");
    let prepared = if needs_inputs {
        match prepare(&args.work) {
            Ok(p) => Some(p),
            Err(e) => {
                eprintln!("bench: inputs: {e}");
                std::process::exit(1);
            }
        }
    } else {
        None
    };
    print_header();
    for part in &args.parts {
        let result = match (part.as_str(), &prepared) {
            ("latency", _) => latency(&args, &mut json_out),
            ("jitter", Some(p)) => jitter(&args, p, &mut json_out),
            ("soak", Some(p)) => soak(&args, p, &mut json_out),
            ("finetune", Some(p)) => finetune(&args, p, &mut json_out),
            _ => Err(format!("{part}: no inputs")),
        };
        match result {
            Ok(r) => {
                print_rows(&r);
                rows.extend(r);
            }
            Err(e) => {
                eprintln!("bench: {part}: {e}");
                failed = true;
            }
        }
    }
    json_out["machine_after"] = machine();
    println!(
        "\nmachine: {} CPUs, load average before {}, after {}\n",
        json_out["machine_before"]["cpus"],
        json_out["machine_before"]["loadavg"]
            .as_str()
            .unwrap_or("-"),
        json_out["machine_after"]["loadavg"].as_str().unwrap_or("-"),
    );
    if let Some(path) = &args.json {
        json_out["rows"] = rows
            .iter()
            .map(|r| json!({"part": r.part, "size": r.size, "figure": r.figure, "value": r.value, "goal": r.goal, "met": r.met}))
            .collect();
        let text = serde_json::to_string_pretty(&json_out).unwrap_or_default();
        if let Err(e) = std::fs::write(path, text) {
            eprintln!("bench: {}: {e}", path.display());
            failed = true;
        }
    }
    if failed {
        std::process::exit(1);
    }
}

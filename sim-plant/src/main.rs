//! `sim-plant`: command line of the raceway simulator. Thin: parses the command line (clap),
//! calls the library and maps errors to a one-line message and a non-zero exit code.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

use sim_plant::config_file::Settings;
use sim_plant::scenario::Scenario;
use sim_plant::summary::{self, ControllerKind, SimulateOptions};
use sim_plant::{calibrate, identify, output, targets, validation};

#[derive(Parser)]
#[command(
    name = "sim-plant",
    version,
    about = "Simulator of the IFAPA/UAL 80 m2 open raceway (pH, DO, CO2, weather, PLC)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum Controller {
    /// Open loop: CO2 off after the warm-up.
    None,
    /// The PLC's local PI (nominal controller), forced on.
    Pi,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum TwinState {
    /// None of the optional scalars.
    None,
    /// Photosynthetic activity (factor on mu_max).
    Activity,
    /// A DIC source the model lacks.
    DicFlux,
    /// An O2 source the model lacks.
    OxygenFlux,
    /// A factor on the measured CO2 flow.
    Co2Gain,
}

#[derive(Subcommand)]
enum Command {
    /// List the scenarios with a one-line description each (and a season's drift below it).
    Scenarios,
    /// Run a scenario closed loop (the PLC's PI) or open loop; print a summary.
    Simulate {
        /// Scenario name (see `scenarios`).
        #[arg(long)]
        scenario: String,
        /// Evaluated days, 1..=366 (default: the scenario's); runs of 7 days or more report
        /// each finished day on stderr.
        #[arg(long)]
        days: Option<u32>,
        /// Who drives the CO2 valve.
        #[arg(long, value_enum)]
        controller: Controller,
        /// Seed of every random stream.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Settings TOML: plant parameters, optional [plc], [sensors], [actuators] tables.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Write trajectories to this CSV file.
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Trajectory period, s (1 or 10).
        #[arg(long, default_value_t = 10)]
        csv_period: u32,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Replay measured data open loop and compare pH and DO at S2 with the measurements.
    Replay {
        /// Measured 1-min data (format of ifapa-raceway-4days-1min.csv).
        #[arg(long)]
        csv: PathBuf,
        /// Settings TOML (plant parameters, [actuators]).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
        /// Write model and measured pH/DO per logged minute to this CSV file.
        #[arg(long)]
        trajectory: Option<PathBuf>,
        /// Leading window, h, on which the culture's alkalinity is estimated before the open-loop
        /// replay of the rest (not scored); 0 = the parameter set's A0 from the first row.
        #[arg(long, default_value_t = validation::DEFAULT_ESTIMATE_WINDOW_H)]
        estimate_window_h: f64,
        /// Also run the twin (an EKF on DIC, alkalinity, O2 and photosynthetic activity, from
        /// past rows only) over the file and score its 30- and 60-min-ahead forecasts.
        #[arg(long)]
        assimilate: bool,
        /// With --assimilate: the optional scalars the twin estimates besides DIC, alkalinity
        /// and O2 (comma-separated; `none` for none).
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "activity",
            requires = "assimilate"
        )]
        twin_states: Vec<TwinState>,
    },
    /// Fit the free parameters (bio.mu_max_s, gas.kla_factor, gas.channel_kla_co2_s) by least
    /// squares on pH and DO, each day replayed from the state estimated on its leading window.
    Calibrate {
        /// Measured 1-min data (format of ifapa-raceway-4days-1min.csv).
        #[arg(long)]
        csv: PathBuf,
        /// Settings TOML the fit starts from (plant parameters, [actuators]).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Also fit on all days but one and replay that one, for each day.
        #[arg(long)]
        leave_one_day_out: bool,
        /// Leading window of each day for the state estimation, h.
        #[arg(long, default_value_t = validation::DEFAULT_ESTIMATE_WINDOW_H)]
        estimate_window_h: f64,
        /// Most cost evaluations of one fit.
        #[arg(long, default_value_t = 60)]
        max_evaluations: usize,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Identify the CO2 -> pH FOPDT (gain, time constant, dead time) of each day's daytime
    /// window from the data, next to the model's (same window replayed; own step response) and
    /// the UAL benchmark's.
    Identify {
        /// Measured 1-min data (format of ifapa-raceway-4days-1min.csv).
        #[arg(long)]
        csv: PathBuf,
        /// Settings TOML (plant parameters, [actuators]).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Window start, h of the local day.
        #[arg(long, default_value_t = 8.0)]
        from_h: f64,
        /// Window end, h.
        #[arg(long, default_value_t = 18.0)]
        to_h: f64,
        /// Size of the model's CO2 step, L/min.
        #[arg(long, default_value_t = 2.0)]
        model_step_l_min: f64,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Compute the sanity targets of spec §13a from the model, with PASS/FAIL.
    Targets {
        /// Settings TOML (plant parameters, [plc], [sensors], [actuators]).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Serve the plant over OPC UA (exit codes: 2 bad config, 3 port in use, 4 PKI directory).
    Serve {
        /// Serve config TOML (documented in config/sim-plant.toml).
        #[arg(long)]
        config: PathBuf,
    },
}

fn settings(path: Option<&PathBuf>) -> anyhow::Result<Settings> {
    Ok(match path {
        Some(path) => Settings::from_path(path)?,
        None => Settings::default(),
    })
}

fn print_json<T: serde::Serialize>(value: &T) -> anyhow::Result<()> {
    println!(
        "{}",
        serde_json::to_string_pretty(value).context("serialising the result")?
    );
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Scenarios => {
            for scenario in Scenario::all()? {
                println!(
                    "{:<16} {} d  {}",
                    scenario.name, scenario.days, scenario.description
                );
                if let Some(drift) = &scenario.drift {
                    println!("{:<16} drift: {drift}", "");
                }
            }
        }
        Command::Simulate {
            scenario,
            days,
            controller,
            seed,
            params,
            csv,
            csv_period,
            json,
        } => {
            if let Some(out) = &csv {
                let inputs: Vec<&std::path::Path> = params.iter().map(PathBuf::as_path).collect();
                output::check_outputs(&[out.as_path()], &inputs)?;
            }
            let settings = settings(params.as_ref())?;
            let kind = match controller {
                Controller::None => ControllerKind::None,
                Controller::Pi => ControllerKind::Pi,
            };
            let options = SimulateOptions {
                days,
                seed,
                params: settings.params,
                plc: settings.plc,
                sensors: settings.sensors,
                actuators: settings.actuators,
                csv,
                csv_period_s: csv_period,
                progress: true,
                ..SimulateOptions::new(&scenario, kind)
            };
            let result = summary::run_simulate(&options)?;
            if json {
                print_json(&result)?;
            } else {
                summary::write_text(&result, &mut std::io::stdout())
                    .context("writing the summary")?;
            }
        }
        Command::Replay {
            csv,
            params,
            json,
            trajectory,
            estimate_window_h,
            assimilate,
            twin_states,
        } => {
            let has = |s: TwinState| twin_states.contains(&s);
            let states = sim_plant::assimilate::TwinStates {
                activity: has(TwinState::Activity),
                dic_flux: has(TwinState::DicFlux),
                oxygen_flux: has(TwinState::OxygenFlux),
                co2_gain: has(TwinState::Co2Gain),
            };
            if let Some(out) = &trajectory {
                let mut inputs = vec![csv.as_path()];
                inputs.extend(params.iter().map(PathBuf::as_path));
                output::check_outputs(&[out.as_path()], &inputs)?;
            }
            let settings = settings(params.as_ref())?;
            let mut file = match &trajectory {
                Some(path) => Some(output::OutputFile::create(path)?),
                None => None,
            };
            let out = file.as_mut().map(|f| f as &mut dyn std::io::Write);
            let result = validation::run_replay(
                &csv,
                &settings.params,
                &settings.actuators,
                &validation::ReplayOptions {
                    estimate_window_h,
                    assimilate: assimilate.then_some(states),
                },
                out,
            )?;
            if let Some(file) = file {
                file.commit()?;
            }
            if json {
                print_json(&result)?;
            } else {
                validation::write_text(&result, &mut std::io::stdout())
                    .context("writing the result")?;
            }
        }
        Command::Calibrate {
            csv,
            params,
            leave_one_day_out,
            estimate_window_h,
            max_evaluations,
            json,
        } => {
            let settings = settings(params.as_ref())?;
            let data = validation::read_measured(&csv)?;
            let options = calibrate::CalibrateOptions {
                replay: validation::ReplayOptions {
                    estimate_window_h,
                    assimilate: None,
                },
                max_evaluations,
            };
            let result = calibrate::calibrate(
                data,
                csv.display().to_string(),
                &settings.params,
                &settings.actuators,
                &options,
                leave_one_day_out,
            )?;
            if json {
                print_json(&result)?;
            } else {
                calibrate::write_text(&result, &mut std::io::stdout())
                    .context("writing the result")?;
            }
        }
        Command::Identify {
            csv,
            params,
            from_h,
            to_h,
            model_step_l_min,
            json,
        } => {
            let settings = settings(params.as_ref())?;
            let data = validation::read_measured(&csv)?;
            let result = identify::identify(
                data,
                csv.display().to_string(),
                &settings.params,
                &settings.actuators,
                &identify::IdentifyOptions {
                    from_h,
                    to_h,
                    model_step_l_min,
                },
            )?;
            if json {
                print_json(&result)?;
            } else {
                identify::write_text(&result, &mut std::io::stdout())
                    .context("writing the result")?;
            }
        }
        Command::Targets { params, json } => {
            let settings = settings(params.as_ref())?;
            let result = targets::run_targets(&settings)?;
            if json {
                print_json(&result)?;
            } else {
                targets::write_text(&result, &mut std::io::stdout())
                    .context("writing the result")?;
            }
        }
        Command::Serve { config } => sim_plant::server::run_serve(&config)?,
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            // One line: the error and those of its causes that it does not already quote.
            let mut message = String::new();
            for cause in error.chain() {
                let text = cause.to_string();
                if !message.contains(&text) {
                    if !message.is_empty() {
                        message.push_str(": ");
                    }
                    message.push_str(&text);
                }
            }
            eprintln!("sim-plant: {message}");
            ExitCode::from(sim_plant::exit::exit_code(&error))
        }
    }
}

//! How well the newest days of records tell the gate's twin the plant's alkalinity: the closed
//! loop on study plants (development scenarios only), then `twin::check_day` on the run's ticks
//! as the study's `rl-ft` gives them at its last night, the twin's A against the simulated
//! plant's then.
//!
//! `cargo run --release --example twin_on_study_plants [DAYS]` (DAYS: the twin's window, default
//! 2, the gate's). Plants `alkalinity-5`, nominal, `alkalinity-17`, `biomass-1.0`; scenarios
//! `april-training` (2 days) and `october-development` (3 days); weather seeds 3 and 4; under
//! the study's PI and under pi-ff (τ 90 s, 0.004 L/min per W/m²). The twin's model is the
//! nominal parameter set, as in the daemon. One line per run, then one per plant.

use phagent::closed_loop::{self, PhInput};
use phagent::control::{ControlConfig, Controller};
use phagent::study::plants::Plant;
use phagent::study::{Baseline, Tuning};
use phagent::twin::{check_day, TwinSettings, TwinTick};
use sim_plant::params::PlantParams;

fn main() -> anyhow::Result<()> {
    let days: u32 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(phagent::twin::DEFAULT_TWIN_DAYS);
    let pi = ControlConfig::default();
    let pi_ff = Baseline::PiFf.config(&pi, &Tuning::new(90.0, 0.004));
    let settings = TwinSettings {
        params: PlantParams::default(),
        days,
        seed: 19,
    };
    println!("twin over the newest {days} day(s) of each run");
    for name in ["alkalinity-5", "nominal", "alkalinity-17", "biomass-1.0"] {
        let plant = if name == "nominal" {
            Plant::nominal()
        } else {
            Plant::variant(name)?
        };
        let mut errors = Vec::new();
        for scenario in ["april-training", "october-development"] {
            for seed in [3, 4] {
                for (controller_name, config) in [("pi", pi), ("pi-ff", pi_ff)] {
                    let mut controller = Controller::new(config)?;
                    // The last night of the run (the one before its last day), as the study's
                    // rl-ft gate sees it: the run's ticks so far, the plant's A then.
                    let mut ticks: Vec<TwinTick> = Vec::new();
                    let mut last_night = None;
                    closed_loop::run_with_nightly(
                        plant.sim_config(scenario, seed)?,
                        &mut controller,
                        PhInput::LastSample,
                        |_, day, state| {
                            ticks.extend(day.iter().map(TwinTick::of_sim_tick));
                            let truth = state.simulation().truth();
                            let plant_a = truth.charge_inventory_eq() / truth.volume_m3();
                            last_night = Some((plant_a, check_day(&ticks, &settings)));
                        },
                    )?;
                    let Some((plant_a, day)) = last_night else {
                        anyhow::bail!("{name} {scenario}: the run has no night");
                    };
                    let e = day?.estimate;
                    errors.push(e.alkalinity_eq_m3 - plant_a);
                    println!(
                        "{name} {scenario} seed {seed} {controller_name}: plant A {plant_a:.2}, twin A {:.2} ± {:.2}, activity {:.2}",
                        e.alkalinity_eq_m3, e.alkalinity_sd_eq_m3, e.activity
                    );
                }
            }
        }
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let mean_abs = errors.iter().map(|e| e.abs()).sum::<f64>() / n;
        println!(
            "{name}: twin − plant mean {mean:+.2}, mean |error| {mean_abs:.2} eq/m3 over {n} runs"
        );
    }
    Ok(())
}

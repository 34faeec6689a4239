//! How much room the development split leaves around `pi-ff`, the baseline the learned rows'
//! target is set against (rl-ft IAE ≤ 0.90 × pi-ff's): pi-ff as the study tunes it on the
//! nominal plant, then the same controller with other PI gains, and with an ideal pH probe (no
//! noise, no quantum, no lag: what better filtering could win at most). Each against pi-ff,
//! paired over the split's weather seeds with the study's bootstrap (`study::stats::paired`).
//!
//! `cargo run --release --example pi_room [SEEDS]` (development split only: `october-development`,
//! seeds 1–5 or the comma-separated SEEDS, which the protocol checks are development seeds; the
//! tuning on `april-training`, seed 7, as the study does it).

use phagent::closed_loop::{self, Indices, PhInput};
use phagent::control::{ControlConfig, Controller};
use phagent::study::plants::Plant;
use phagent::study::protocol::{self, Split};
use phagent::study::stats::paired;
use phagent::study::{tune_baselines, Baseline, StudyOptions};

/// One value per weather seed, each a one-column row (the shape `paired` takes for a baseline).
type PerSeed = Vec<Vec<f64>>;

/// One run of `config` on `seed`; with `ideal_probe`, the S2 pH probe reads the true pH.
fn run(
    options: &StudyOptions,
    plant: &Plant,
    config: ControlConfig,
    seed: u64,
    ideal_probe: bool,
) -> anyhow::Result<Indices> {
    let mut sim = plant.sim_config(&options.evaluation_scenario, seed)?;
    if ideal_probe {
        let probe = &mut sim.sensors.ph_s2;
        (probe.noise_sd, probe.quantum, probe.lag_s) = (0.0, 0.0, 0.0);
    }
    let mut controller = Controller::new(config)?;
    Ok(closed_loop::run(sim, &mut controller, PhInput::LastSample)?.indices)
}

fn main() -> anyhow::Result<()> {
    let mut options = StudyOptions::new(false, Split::Development);
    if let Some(seeds) = std::env::args().nth(1) {
        options.weather_seeds = seeds
            .split(',')
            .map(|s| s.trim().parse())
            .collect::<Result<_, _>>()?;
    }
    for &seed in &options.weather_seeds {
        protocol::require_development("pi_room", &options.evaluation_scenario, seed)?;
    }
    let plant = Plant::nominal();
    let tuning = tune_baselines(&options, &plant, |_| {})?.tuning;
    let pi_ff = Baseline::PiFf.config(&options.base_config(), &tuning);
    println!(
        "pi-ff tuned: filter {} s, feedforward {} L/min per W/m2; {} on seeds {:?}",
        tuning.ph_filter_time_constant_s,
        tuning.feedforward_l_min_per_w_m2,
        options.evaluation_scenario,
        options.weather_seeds
    );
    let with_gains = |kp_factor: f64, ti_factor: f64| {
        let mut c = pi_ff;
        c.pi.gains.kp_l_min_per_ph *= kp_factor;
        c.pi.gains.ti_s *= ti_factor;
        c
    };
    let variants = [
        ("pi-ff", pi_ff, false),
        ("Kp x 0.5", with_gains(0.5, 1.0), false),
        ("Kp x 1.5", with_gains(1.5, 1.0), false),
        ("Kp x 2", with_gains(2.0, 1.0), false),
        ("Ti x 0.5", with_gains(1.0, 0.5), false),
        ("Ti x 2", with_gains(1.0, 2.0), false),
        ("ideal pH probe", pi_ff, true),
        ("ideal probe, Kp x 2", with_gains(2.0, 1.0), true),
    ];
    let mut baseline: Option<(PerSeed, PerSeed)> = None;
    for (name, config, ideal_probe) in variants {
        let mut iae = PerSeed::new();
        let mut cce = PerSeed::new();
        for &seed in &options.weather_seeds {
            let indices = run(&options, &plant, config, seed, ideal_probe)?;
            iae.push(vec![indices.iae_ph_s]);
            cce.push(vec![indices.cce_l_min]);
        }
        let mean = |v: &[Vec<f64>]| v.iter().map(|u| u[0]).sum::<f64>() / v.len() as f64;
        let against = match &baseline {
            None => String::new(),
            Some((base_iae, base_cce)) => {
                let text = |row: &[Vec<f64>], base: &[Vec<f64>]| {
                    paired(row, base).map_or_else(|| "–".to_string(), |d| d.text())
                };
                format!(
                    "; against pi-ff IAE {}, CCE {}",
                    text(&iae, base_iae),
                    text(&cce, base_cce)
                )
            }
        };
        println!(
            "{name}: IAE {:.1} pH·s, CCE {:.1} L/min{against}",
            mean(&iae),
            mean(&cce)
        );
        baseline.get_or_insert((iae, cce));
    }
    Ok(())
}

//! The twin on the model's own plant: what it estimates when nothing differs between the twin's
//! model and the plant but what the records hold. Runs `<scenario>` (default `april-15`,
//! weather seed 4, the plant's own PLC PI) with the default parameters, records every
//! `<period>` s (default 60) what the daemon records, runs the twin over the records and prints
//! the plant's alkalinity at the end next to the twin's, and its activity (1 on this plant).
//!
//! `cargo run --release -p sim-plant --example twin_on_model_plant [-- <scenario> [<period> [<what>]]]`
//!
//! `<what>` replaces recorded channels by the plant's true values, to find which one the
//! estimate depends on: any of `ph` (the S2 pH and DO without the probes: no lag, noise or
//! quantum), `noise=SD` (with `ph`: white noise of SD pH added to the true pH, from a fixed
//! seed), `no-lag` (the pH and DO probes without their lag, noise and quantum kept) and
//! `biomass` (the twin holds the plant's mean biomass instead of the parameter set's),
//! comma-separated.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use sim_plant::actuators::ActuatorConfig;
use sim_plant::assimilate::{assimilate, TwinOptions};
use sim_plant::estimate::PlantRecord;
use sim_plant::model::Site;
use sim_plant::params::PlantParams;
use sim_plant::scenario::Scenario;
use sim_plant::sim::{SimConfig, Simulation};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scenario = args.first().map_or("april-15", String::as_str);
    let period_s: u32 = args.get(1).map_or(Ok(60), |s| s.parse())?;
    let what = args.get(2).map_or("", String::as_str);
    let true_ph = what.split(',').any(|w| w == "ph");
    let true_biomass = what.split(',').any(|w| w == "biomass");
    let no_lag = what.split(',').any(|w| w == "no-lag");
    let noise_sd: f64 = match what.split(',').find_map(|w| w.strip_prefix("noise=")) {
        Some(sd) => sd.parse()?,
        None => 0.0,
    };
    let mut noise = rand_chacha::ChaCha8Rng::seed_from_u64(17);
    let params = PlantParams::default();
    let mut config = SimConfig::new(Scenario::by_name(scenario)?, params.clone());
    config.seed = 4;
    if no_lag {
        config.sensors.ph_s2.lag_s = 0.0;
        config.sensors.do_s2.lag_s = 0.0;
    }
    let mut sim = Simulation::new(config)?;
    let start = sim.time();
    let (mut records, mut biomass) = (Vec::new(), Vec::new());
    while !sim.is_finished() {
        let r = *sim.readings();
        let truth = sim.truth();
        let (ph, do_percent) = if true_ph {
            let e: f64 = StandardNormal.sample(&mut noise);
            (
                truth.ph(Site::S2) + noise_sd * e,
                truth.dissolved_oxygen_percent(Site::S2),
            )
        } else {
            (r.ph_s2.value, r.do_s2_percent.value)
        };
        records.push(PlantRecord {
            time_s: sim.time().seconds_since(&start),
            ph: Some(ph),
            do_percent: Some(do_percent),
            culture_temperature_c: r.culture_temperature_c.value,
            global_irradiance_w_m2: r.irradiance_w_m2.value,
            air_flow_l_min: r.air_flow_l_min.value,
            dilution_flow_l_min: r.dilution_flow_l_min.value,
            co2_flow_l_min: r.co2_flow_l_min.value,
        });
        biomass.push(truth.biomass_g_m3());
        sim.advance(period_s);
    }
    let mean_biomass = biomass.iter().sum::<f64>() / biomass.len().max(1) as f64;
    let mut options = TwinOptions {
        forecast_period_s: 86_400.0,
        horizons_min: vec![1],
        estimate_log_period_s: 1e7,
        ..TwinOptions::from_params(&params)
    };
    if true_biomass {
        options.biomass_g_m3 = mean_biomass;
    }
    let twin = assimilate(&records, &params, &ActuatorConfig::default(), &options)?;
    let e = twin.twin.final_estimate;
    let plant = sim.truth();
    println!(
        "{scenario}, records every {period_s} s{}: plant A {:.2} eq/m3, twin A {:.2} ± {:.2}; activity {:.2} ± {:.2}; biomass plant mean {mean_biomass:.0} g/m3, twin holds {:.0}",
        if what.is_empty() { String::new() } else { format!(", true {what}") },
        plant.charge_inventory_eq() / plant.volume_m3(),
        e.alkalinity_eq_m3,
        e.alkalinity_sd_eq_m3,
        e.activity,
        e.activity_sd,
        options.biomass_g_m3,
    );
    Ok(())
}

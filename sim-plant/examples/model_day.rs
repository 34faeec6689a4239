//! Times the plant model alone: simulated clear June days at 1 s steps, with a simple PI on the
//! S2 pH and DO-driven air, as the whole simulation would drive it.
//!
//! `cargo run --release -p sim-plant --example model_day [-- <days> [<compartments>]]`: the
//! optional first argument is the number of days (3 by default), the optional second the number
//! of compartments N (by default `PlantParams::default()`'s, 34).

use std::time::Instant;

use sim_plant::model::{ModelInputs, Raceway, Site};
use sim_plant::params::PlantParams;
use sim_plant::weather::Weather;

/// A clear June day, `t_s` seconds after 00:00 UTC.
fn june_day(t_s: f64) -> Weather {
    let hour = t_s / 3600.0 % 24.0;
    let (rise, set) = (4.93, 19.45);
    let g = if hour > rise && hour < set {
        950.0 * (std::f64::consts::PI * (hour - rise) / (set - rise)).sin()
    } else {
        0.0
    };
    let phase = 2.0 * std::f64::consts::PI * (hour + 2.0 - 10.0) / 24.0;
    Weather {
        global_irradiance_w_m2: g,
        air_temperature_c: 23.0 + 5.0 * phase.sin(),
        relative_humidity_percent: 55.0 - 10.0 * phase.sin(),
        wind_speed_m_s: 2.0 + phase.sin(),
        culture_temperature_c: 25.5 + 6.5 * phase.sin(),
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let days: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let mut params = PlantParams::default();
    if let Some(n) = args.get(2) {
        params.transport.compartments = n.parse()?;
    }
    let mut model = Raceway::new(&params, june_day(0.0).culture_temperature_c)?;
    let (mut integral, mut co2, mut air) = (0.0f64, 0.0f64, false);
    let start = Instant::now();
    for s in 0..days * 86_400 {
        let t = s as f64;
        let w = june_day(t);
        if s % 10 == 0 {
            if w.global_irradiance_w_m2 > 100.0 {
                let e = 8.0 - model.ph(Site::S2);
                integral = (integral + e * 10.0).clamp(-375.0, 0.0);
                co2 = (-32.0 * (e + integral / 1200.0)).clamp(0.0, 10.0);
            } else {
                integral = 0.0;
                co2 = 0.0;
            }
            let dissolved_oxygen = model.dissolved_oxygen_percent(Site::S2);
            air = if dissolved_oxygen > 200.0 {
                true
            } else {
                air && dissolved_oxygen > 180.0
            };
        }
        let inputs = ModelInputs {
            co2_flow_l_min: co2,
            air_flow_l_min: if air { 200.0 } else { 0.0 },
            dilution_flow_l_min: if model.depth_m() < 0.1488 { 35.0 } else { 0.0 },
            harvest_flow_l_min: 0.0,
        };
        model.step(1.0, &w, &inputs);
    }
    let elapsed = start.elapsed().as_secs_f64();
    println!(
        "{days} simulated day(s), N = {}: {:.4} s wall, {:.4} s per simulated day; final pH_S2 {:.3}, X {:.0} g/m3",
        params.transport.compartments,
        elapsed,
        elapsed / days as f64,
        model.ph(Site::S2),
        model.biomass_g_m3()
    );
    Ok(())
}

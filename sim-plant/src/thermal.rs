//! Culture temperature (spec §4.9) and evaporation (§4.7).
//!
//! Option A (default) prescribes T_w(t) from the weather (`Weather::culture_temperature_c`);
//! option B integrates the lumped energy balance below. Pure functions; heat flows in W
//! (positive = into the culture), evaporation in kg s⁻¹ (never negative: condensation is
//! neglected, as in [BM]).

use serde::{Deserialize, Serialize};

use crate::chem::KELVIN_OFFSET;
use crate::params::{EvaporationParams, ThermalParams};

/// Stefan–Boltzmann constant, W m⁻² K⁻⁴.
const STEFAN_BOLTZMANN: f64 = 5.670_374_419e-8;
/// Gas constant of water vapour R_v, J kg⁻¹ K⁻¹ (spec §4.7).
const VAPOUR_GAS_CONSTANT: f64 = 461.5;

/// How the culture temperature is obtained (spec §4.9).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TemperatureModel {
    /// Option A: T_w(t) prescribed by the weather generator (§8.6).
    #[default]
    Prescribed,
    /// Option B: lumped energy balance [BM structure].
    EnergyBalance,
}

/// Saturation vapour pressure e_s(T), Pa (Magnus form of spec §4.7).
pub fn saturation_vapour_pressure_pa(t_c: f64) -> f64 {
    611.2 * (17.67 * t_c / (t_c + 243.5)).exp()
}

/// Saturation vapour density ρ_v,sat(T), kg m⁻³.
pub fn saturation_vapour_density_kg_m3(t_c: f64) -> f64 {
    saturation_vapour_pressure_pa(t_c) / (VAPOUR_GAS_CONSTANT * (t_c + KELVIN_OFFSET))
}

/// Evaporation ṁ_e = k_m·A·max(0, ρ_v,sat(T_w) − RH·ρ_v,sat(T_air)), kg s⁻¹, with
/// k_m = base + wind_coefficient·u (spec §4.7).
pub fn evaporation_kg_s(
    p: &EvaporationParams,
    area_m2: f64,
    culture_c: f64,
    air_c: f64,
    relative_humidity_percent: f64,
    wind_m_s: f64,
) -> f64 {
    let k_m = p.base_m_s + p.wind_coefficient * wind_m_s.max(0.0);
    let rh = (relative_humidity_percent / 100.0).clamp(0.0, 1.0);
    let deficit =
        saturation_vapour_density_kg_m3(culture_c) - rh * saturation_vapour_density_kg_m3(air_c);
    k_m * area_m2 * deficit.max(0.0)
}

/// The terms of the energy balance, W.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HeatFlows {
    /// Absorbed solar radiation α_sw·A·G.
    pub solar_w: f64,
    /// Net long-wave exchange with the sky (Brutsaert clear-sky emissivity).
    pub longwave_w: f64,
    /// Conduction through liner and ground.
    pub conduction_w: f64,
    /// Latent heat of evaporation (negative).
    pub evaporation_w: f64,
    /// Convection with the air.
    pub convection_w: f64,
    /// Paddlewheel heat input.
    pub mixing_w: f64,
    /// Sensible heat of the dilution medium ρ_w·c_p·Q_d·(T_in − T_w).
    pub dilution_w: f64,
}

impl HeatFlows {
    /// Sum of all terms, W.
    pub fn total_w(&self) -> f64 {
        self.solar_w
            + self.longwave_w
            + self.conduction_w
            + self.evaporation_w
            + self.convection_w
            + self.mixing_w
            + self.dilution_w
    }
}

/// Weather and culture state the energy balance needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThermalConditions {
    /// Culture surface, m².
    pub area_m2: f64,
    /// Global irradiance, W m⁻².
    pub global_irradiance_w_m2: f64,
    /// Culture temperature, °C.
    pub culture_c: f64,
    /// Air temperature, °C.
    pub air_c: f64,
    /// Relative humidity, %.
    pub relative_humidity_percent: f64,
    /// Evaporation, kg s⁻¹.
    pub evaporation_kg_s: f64,
    /// Dilution inflow, m³ s⁻¹.
    pub dilution_m3_s: f64,
    /// Medium temperature, °C.
    pub medium_c: f64,
}

/// Heat flows of option B (spec §4.9).
pub fn heat_flows(p: &ThermalParams, s: &ThermalConditions) -> HeatFlows {
    let t_w_k = s.culture_c + KELVIN_OFFSET;
    let t_a_k = s.air_c + KELVIN_OFFSET;
    let rh = (s.relative_humidity_percent / 100.0).clamp(0.0, 1.0);
    let e_a_hpa = rh * saturation_vapour_pressure_pa(s.air_c) / 100.0;
    let eps_sky = 1.24 * (e_a_hpa / t_a_k).powf(1.0 / 7.0);
    let resistance = p.liner_thickness_m / p.liner_conductivity_w_m_k
        + p.ground_depth_m / p.ground_conductivity_w_m_k;
    let latent_j_kg = 2.501e6 - 2370.0 * s.culture_c;
    HeatFlows {
        solar_w: p.solar_absorptivity * s.area_m2 * s.global_irradiance_w_m2.max(0.0),
        longwave_w: STEFAN_BOLTZMANN
            * p.water_emissivity
            * s.area_m2
            * (eps_sky * t_a_k.powi(4) - t_w_k.powi(4)),
        conduction_w: s.area_m2 * (p.ground_temperature_c - s.culture_c) / resistance,
        evaporation_w: -latent_j_kg * s.evaporation_kg_s,
        convection_w: p.convection_w_m2_k * s.area_m2 * (s.air_c - s.culture_c),
        mixing_w: p.paddle_heat_w,
        dilution_w: p.water_density_kg_m3
            * p.water_heat_capacity_j_kg_k
            * s.dilution_m3_s
            * (s.medium_c - s.culture_c),
    }
}

/// dT_w/dt, K s⁻¹, for the culture volume `volume_m3`.
pub fn temperature_rate_k_s(p: &ThermalParams, flows: &HeatFlows, volume_m3: f64) -> f64 {
    flows.total_w() / (p.water_density_kg_m3 * p.water_heat_capacity_j_kg_k * volume_m3)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn conditions(g: f64, t_w: f64, t_air: f64, rh: f64, wind: f64) -> ThermalConditions {
        ThermalConditions {
            area_m2: 80.0,
            global_irradiance_w_m2: g,
            culture_c: t_w,
            air_c: t_air,
            relative_humidity_percent: rh,
            evaporation_kg_s: evaporation_kg_s(
                &EvaporationParams::default(),
                80.0,
                t_w,
                t_air,
                rh,
                wind,
            ),
            dilution_m3_s: 0.0,
            medium_c: 20.0,
        }
    }

    #[test]
    fn vapour_density_at_20_c() {
        // e_s(20 °C) ≈ 2338 Pa, ρ_v ≈ 0.0173 kg m⁻³.
        assert!((saturation_vapour_pressure_pa(20.0) - 2338.0).abs() < 5.0);
        assert!((saturation_vapour_density_kg_m3(20.0) - 0.01728).abs() < 2e-4);
    }

    #[test]
    fn evaporation_is_a_few_mm_per_day_and_never_negative() {
        let p = EvaporationParams::default();
        let e = evaporation_kg_s(&p, 80.0, 26.0, 27.0, 55.0, 2.0);
        let mm_day = e / 997.0 / 80.0 * 86_400.0 * 1000.0;
        assert!(mm_day > 3.0 && mm_day < 10.0, "{mm_day} mm/d");
        assert_eq!(evaporation_kg_s(&p, 80.0, 10.0, 30.0, 100.0, 2.0), 0.0);
    }

    #[test]
    fn summer_noon_heats_and_night_cools_as_the_spec_estimates() {
        let p = ThermalParams::default();
        let volume = 12.65;
        let noon = heat_flows(&p, &conditions(950.0, 28.0, 30.0, 45.0, 3.2));
        assert!((noon.solar_w - 0.97 * 80.0 * 950.0).abs() < 1e-9);
        assert!(
            noon.evaporation_w < -10e3 && noon.evaporation_w > -40e3,
            "{noon:?}"
        );
        assert!(noon.longwave_w < 0.0 && noon.longwave_w > -15e3, "{noon:?}");
        let noon_k_h = temperature_rate_k_s(&p, &noon, volume) * 3600.0;
        assert!(noon_k_h > 1.5 && noon_k_h < 5.0, "noon {noon_k_h} K/h");
        let night = heat_flows(&p, &conditions(0.0, 24.0, 20.0, 65.0, 1.2));
        let night_k_h = temperature_rate_k_s(&p, &night, volume) * 3600.0;
        assert!(
            night_k_h < -0.3 && night_k_h > -2.5,
            "night {night_k_h} K/h"
        );
    }
}

//! Gas–liquid transfer (spec §4.4, §4.5): the mass-limited bubble-plume model of the sump
//! (default), the benchmark's sump term (option), and the channel exchange coefficients.
//!
//! Pure functions. Transfer rates are into the liquid, mol s⁻¹ (negative = stripping).
//!
//! Invariant of the bubble model: a stream never transfers more of a gas than it carries, nor
//! strips more than it can take up at equilibrium, because each stream's transfer is
//! Q_g·H_cc·(C* − C)·(1 − e^(−St)) with 0 ≤ 1 − e^(−St) < 1.

use serde::{Deserialize, Serialize};

use crate::chem::{Constants, AIR_O2_MOLE_FRACTION, KELVIN_OFFSET};
use crate::params::GasParams;

/// Which sump transfer model to use (spec §4.5).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SumpModel {
    /// Mass-limited bubble plumes, one per gas line [A, LIT k_L a].
    #[default]
    Bubble,
    /// The benchmark's k_L a·A_sump term with cross-stripping [BM] (not mass-limited).
    Benchmark,
}

/// What reaches the sump diffusers, and the sump conditions the transfer depends on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SumpConditions {
    /// Pure CO₂ flow, normal L min⁻¹.
    pub co2_flow_l_min: f64,
    /// Air flow, normal L min⁻¹.
    pub air_flow_l_min: f64,
    /// Atmospheric (and air-line) CO₂ mole fraction, –.
    pub y_co2_air: f64,
    /// Site pressure, atm.
    pub pressure_atm: f64,
    /// Sump liquid volume, m³.
    pub sump_volume_m3: f64,
    /// Sump cross-section, m².
    pub sump_area_m2: f64,
    /// CO₂(aq) in the sump, mol m⁻³.
    pub co2_aq_mol_m3: f64,
    /// Dissolved O₂ in the sump, mol m⁻³.
    pub o2_mol_m3: f64,
}

/// Transfer into the sump liquid, mol s⁻¹.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SumpTransfer {
    /// CO₂ (negative: stripped).
    pub co2_mol_s: f64,
    /// O₂ (negative: stripped).
    pub o2_mol_s: f64,
}

/// Sump transfer with the model chosen in `p.sump_model`, at the constants `c`.
pub fn sump_transfer(p: &GasParams, c: &Constants, s: &SumpConditions) -> SumpTransfer {
    match p.sump_model {
        SumpModel::Bubble => bubble_transfer(p, c, s),
        SumpModel::Benchmark => benchmark_transfer(p, c, s),
    }
}

/// One bubble plume: transfer of CO₂ and O₂ from a stream of normal flow `flow_l_min` with mole
/// fractions `y_co2`, `y_o2`.
fn plume(
    p: &GasParams,
    c: &Constants,
    s: &SumpConditions,
    flow_l_min: f64,
    y_co2: f64,
    y_o2: f64,
) -> SumpTransfer {
    if flow_l_min.is_nan() || flow_l_min < p.min_gas_flow_l_min {
        return SumpTransfer::default();
    }
    let t_k = c.temperature_c + KELVIN_OFFSET;
    // Volumetric flow at culture temperature and site pressure, m³ s⁻¹.
    let q_g =
        flow_l_min / 60_000.0 * t_k / (p.normal_temperature_c + KELVIN_OFFSET) / s.pressure_atm;
    let u_g = q_g / s.sump_area_m2;
    let kla_o2 = p.kla_factor * p.kla_coefficient * u_g.powf(p.kla_exponent);
    let kla_co2 = p.kla_ratio_co2_o2 * kla_o2;
    let transfer = |kla: f64, hcc: f64, c_star: f64, c_liq: f64| {
        let capacity = q_g * hcc;
        let stanton = kla * s.sump_volume_m3 / capacity;
        capacity * (c_star - c_liq) * (-(-stanton).exp_m1())
    };
    let co2_star = p.pressure_factor * c.kh_co2 * s.pressure_atm * y_co2;
    let o2_star = p.pressure_factor * c.o2_sat(y_o2);
    SumpTransfer {
        co2_mol_s: transfer(kla_co2, c.hcc_co2, co2_star, s.co2_aq_mol_m3),
        o2_mol_s: transfer(kla_o2, c.hcc_o2, o2_star, s.o2_mol_m3),
    }
}

/// Mass-limited bubble model (spec §4.5), separate or shared diffusers.
fn bubble_transfer(p: &GasParams, c: &Constants, s: &SumpConditions) -> SumpTransfer {
    let q_co2 = s.co2_flow_l_min.max(0.0);
    let q_air = s.air_flow_l_min.max(0.0);
    if p.shared_diffuser {
        let q = q_co2 + q_air;
        if q <= 0.0 {
            return SumpTransfer::default();
        }
        let y_co2 = (q_co2 + q_air * s.y_co2_air) / q;
        let y_o2 = q_air * AIR_O2_MOLE_FRACTION / q;
        return plume(p, c, s, q, y_co2, y_o2);
    }
    let a = plume(p, c, s, q_co2, 1.0, 0.0);
    let b = plume(p, c, s, q_air, s.y_co2_air, AIR_O2_MOLE_FRACTION);
    SumpTransfer {
        co2_mol_s: a.co2_mol_s + b.co2_mol_s,
        o2_mol_s: a.o2_mol_s + b.o2_mol_s,
    }
}

/// The benchmark's sump term [BM]: k_L a = coef·U_g^exp over the [BM] sump area, applied as
/// k_L a·A_sump·(C* − C), with cross-stripping of CO₂ by air and of O₂ by CO₂ bubbles.
fn benchmark_transfer(p: &GasParams, c: &Constants, s: &SumpConditions) -> SumpTransfer {
    let area = p.bm_sump_area_m2;
    let u_co2 = s.co2_flow_l_min.max(0.0) / 60_000.0 / area;
    let u_air = s.air_flow_l_min.max(0.0) / 60_000.0 / area;
    let kla = |coef: f64, exp: f64, u: f64| if u > 0.0 { coef * u.powf(exp) } else { 0.0 };
    let kla_co2 = kla(p.bm_kla_co2_coefficient, p.bm_kla_co2_exponent, u_co2);
    let kla_o2 = kla(p.bm_kla_o2_coefficient, p.bm_kla_o2_exponent, u_air);
    let co2_inj = c.kh_co2 * s.pressure_atm;
    let co2_atm = c.kh_co2 * s.pressure_atm * s.y_co2_air;
    let o2_air = c.o2_sat_air;
    SumpTransfer {
        co2_mol_s: area
            * (kla_co2 * (co2_inj - s.co2_aq_mol_m3)
                + p.bm_strip_co2_by_air * kla_o2 * (co2_atm - s.co2_aq_mol_m3)),
        o2_mol_s: area
            * (kla_o2 * (o2_air - s.o2_mol_m3) - p.bm_strip_o2_by_co2 * kla_co2 * s.o2_mol_m3),
    }
}

/// Channel exchange coefficients (k_L a_CO2,ch, k_L a_O2,ch), s⁻¹, at depth `depth_m`, scaled by
/// reference depth / depth (constant exchange per unit area, spec §4.4).
pub fn channel_kla(p: &GasParams, depth_m: f64) -> (f64, f64) {
    let scale = p.reference_depth_m / depth_m;
    (p.channel_kla_co2_s * scale, p.channel_kla_o2_s * scale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chem::{ConstantSet, VantHoffConstants};

    fn consts(t: f64) -> Constants {
        Constants::at(
            t,
            ConstantSet::Literature,
            &VantHoffConstants::default(),
            1.0,
            0.0,
        )
    }

    fn conditions(co2: f64, air: f64, co2_aq: f64, o2: f64) -> SumpConditions {
        SumpConditions {
            co2_flow_l_min: co2,
            air_flow_l_min: air,
            y_co2_air: 4.2e-4,
            pressure_atm: 1.0,
            sump_volume_m3: 0.65,
            sump_area_m2: 0.65,
            co2_aq_mol_m3: co2_aq,
            o2_mol_m3: o2,
        }
    }

    /// Molar flow of a normal L min⁻¹ stream, mol s⁻¹ (n = PQ/(R·293.15)).
    fn supplied_mol_s(l_min: f64) -> f64 {
        101_325.0 * l_min / 60_000.0 / (8.314 * 293.15)
    }

    #[test]
    fn pure_co2_at_10_l_min_is_about_94_percent_absorbed() {
        let c = consts(25.0);
        // The spec's uncalibrated sump (f_s = 1; the calibrated default is 0.8).
        let p = GasParams {
            kla_factor: 1.0,
            ..GasParams::default()
        };
        let t = sump_transfer(&p, &c, &conditions(10.0, 0.0, 0.1, 0.0));
        let eff = t.co2_mol_s / supplied_mol_s(10.0);
        assert!(eff > 0.92 && eff < 0.96, "efficiency {eff}");
        assert!(t.co2_mol_s < supplied_mol_s(10.0));
    }

    #[test]
    fn bubble_model_is_mass_limited_at_any_kla() {
        let c = consts(25.0);
        let p = GasParams {
            kla_factor: 10.0,
            ..GasParams::default()
        };
        for q in [0.5, 2.0, 10.0, 50.0] {
            let t = sump_transfer(&p, &c, &conditions(q, 0.0, 0.0, 0.2));
            assert!(
                t.co2_mol_s <= supplied_mol_s(q) * (1.0 + 1e-12),
                "q {q}: {t:?}"
            );
            // Pure CO₂ bubbles strip O₂.
            assert!(t.o2_mol_s < 0.0);
        }
    }

    #[test]
    fn air_strips_co2_and_removes_excess_o2() {
        let c = consts(25.0);
        let p = GasParams::default();
        // pH 8.3, C_T 17 mM at 25 °C: CO₂(aq) ≈ 0.19 mM. DO 200 %.
        let o2 = 2.0 * c.o2_sat_air;
        let t = sump_transfer(&p, &c, &conditions(0.0, 200.0, 0.19, o2));
        let stripped_l_min = -t.co2_mol_s / supplied_mol_s(1.0);
        assert!(
            stripped_l_min > 0.55 && stripped_l_min < 0.8,
            "stripped {stripped_l_min} L/min"
        );
        // O₂ removal ≈ 1.5 h⁻¹ whole-volume equivalent, judged on the 12.65 m³ culture.
        let rate_h = -t.o2_mol_s / ((o2 - c.o2_sat_air) * 12.65) * 3600.0;
        assert!(rate_h > 0.8 && rate_h < 2.5, "o2 removal {rate_h} 1/h");
    }

    #[test]
    fn no_flow_no_transfer_and_shared_diffuser_mixes() {
        let c = consts(25.0);
        let p = GasParams::default();
        assert_eq!(
            sump_transfer(&p, &c, &conditions(0.0, 0.0, 0.1, 0.3)),
            SumpTransfer::default()
        );
        let shared = GasParams {
            shared_diffuser: true,
            ..GasParams::default()
        };
        let t = sump_transfer(&shared, &c, &conditions(5.0, 200.0, 0.09, 0.25));
        let sep = sump_transfer(&p, &c, &conditions(5.0, 200.0, 0.09, 0.25));
        assert!(t.co2_mol_s > 0.0 && (t.co2_mol_s - sep.co2_mol_s).abs() > 1e-6);
    }

    #[test]
    fn benchmark_term_is_not_mass_limited_at_8_l_min() {
        let c = consts(25.0);
        let p = GasParams {
            sump_model: SumpModel::Benchmark,
            ..GasParams::default()
        };
        let t = sump_transfer(&p, &c, &conditions(8.0, 0.0, 0.1, 0.25));
        assert!(t.co2_mol_s > supplied_mol_s(8.0), "{t:?}");
        assert!(t.o2_mol_s < 0.0);
    }

    #[test]
    fn channel_kla_scales_with_depth() {
        let p = GasParams::default();
        let (co2, o2) = channel_kla(&p, 0.15);
        assert_eq!((co2, o2), (p.channel_kla_co2_s, p.channel_kla_o2_s));
        let (co2_deep, _) = channel_kla(&p, 0.30);
        assert!((co2_deep - 0.5 * p.channel_kla_co2_s).abs() < 1e-15);
    }
}

//! Photosynthesis, growth, respiration and stoichiometry (spec §4.3), biomass rate (§4.8).
//!
//! Pure functions. Rates are specific (s⁻¹) or volumetric (mol m⁻³ s⁻¹). The limitation
//! factors all lie in [0, 1]; respiration is non-negative.
//!
//! The light factor, temperature factor and respiration are uniform over the culture
//! ([`UniformKinetics`], computed once per derivative evaluation); the pH and DO factors are
//! local to each compartment ([`local_photosynthesis`]).

use serde::{Deserialize, Serialize};

use crate::params::BioParams;

/// Shape of the cardinal temperature/pH windows (spec §4.3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CardinalForm {
    /// Smooth window with cubic Hermite flanks W = 3r² − 2r³ [BM].
    #[default]
    Hermite,
    /// Rosso cardinal model with inflection (CTMI), ABACO-style alternative.
    Ctmi,
}

/// Cardinal window value of `v` for (a, b, c) = (min, opt, max), in [0, 1].
#[inline]
pub fn cardinal(form: CardinalForm, v: f64, a: f64, b: f64, c: f64) -> f64 {
    if !(v > a && v < c) {
        return 0.0;
    }
    match form {
        CardinalForm::Hermite => {
            let r = if v <= b {
                (v - a) / (b - a)
            } else {
                (c - v) / (c - b)
            };
            r * r * (3.0 - 2.0 * r)
        }
        CardinalForm::Ctmi => {
            let num = (v - c) * (v - a) * (v - a);
            let den = (b - a) * ((b - a) * (v - b) - (b - c) * (b + a - 2.0 * v));
            (num / den).clamp(0.0, 1.0)
        }
    }
}

/// Depth-averaged irradiance (Beer–Lambert), µmol m⁻² s⁻¹, for surface PAR `i0`, biomass
/// `x_g_m3` and depth `depth_m`.
pub fn average_irradiance(i0: f64, extinction_m2_g: f64, x_g_m3: f64, depth_m: f64) -> f64 {
    let tau = extinction_m2_g * x_g_m3 * depth_m;
    if tau < 1e-9 {
        i0 * (1.0 - 0.5 * tau)
    } else {
        i0 * (1.0 - (-tau).exp()) / tau
    }
}

/// Kinetic terms that are the same in every compartment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UniformKinetics {
    /// μ_max·f_I·f_T, s⁻¹ (multiply by the local f_pH·f_DO for P).
    pub p_uniform_s: f64,
    /// Light factor f_I, –.
    pub light_factor: f64,
    /// Maintenance/respiration m, s⁻¹.
    pub respiration_s: f64,
}

/// Uniform kinetics for global irradiance `g_w_m2`, biomass, depth and culture temperature.
pub fn uniform_kinetics(
    p: &BioParams,
    g_w_m2: f64,
    x_g_m3: f64,
    depth_m: f64,
    t_c: f64,
) -> UniformKinetics {
    let i0 = p.par_per_global_umol_j * g_w_m2.max(0.0);
    let i_av = average_irradiance(i0, p.extinction_m2_g, x_g_m3.max(0.0), depth_m);
    let f_i = if i_av > 0.0 {
        let q = pow_fast(i_av / p.light_half_saturation_umol_m2_s, p.hill_exponent);
        q / (1.0 + q)
    } else {
        0.0
    };
    let f_t = cardinal(
        p.cardinal_form,
        t_c,
        p.temperature_min_c,
        p.temperature_opt_c,
        p.temperature_max_c,
    );
    let respiration_s = (p.maintenance_20_s + p.maintenance_dark_s * (1.0 - f_i))
        * pow_fast(p.q10, (t_c - 20.0) / 10.0);
    UniformKinetics {
        p_uniform_s: p.mu_max_s * f_i * f_t,
        light_factor: f_i,
        respiration_s,
    }
}

/// Gross specific photosynthesis P in one compartment, s⁻¹, from the uniform part, the local pH
/// and the local DO (% of air saturation).
#[inline]
pub fn local_photosynthesis(p: &BioParams, u: &UniformKinetics, ph: f64, do_percent: f64) -> f64 {
    if u.p_uniform_s <= 0.0 {
        return 0.0;
    }
    let f_ph = cardinal(p.cardinal_form, ph, p.ph_min, p.ph_opt, p.ph_max);
    let f_do = if do_percent > 0.0 {
        (1.0 - (do_percent / p.do_max_percent).powf(p.do_exponent)).max(0.0)
    } else {
        1.0
    };
    u.p_uniform_s * f_ph * f_do
}

/// Volumetric rates in one compartment (positive = uptake of carbon).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalRates {
    /// Carbon uptake r_C, mol C m⁻³ s⁻¹ (negative at night).
    pub carbon: f64,
    /// O₂ production r_O = PQ·r_C, mol m⁻³ s⁻¹.
    pub oxygen: f64,
    /// Alkalinity production r_A = α_N·max(r_C, 0), eq m⁻³ s⁻¹.
    pub alkalinity: f64,
}

/// Volumetric rates from P (s⁻¹), respiration m (s⁻¹) and biomass X (g m⁻³).
#[inline]
pub fn local_rates(
    p: &BioParams,
    photosynthesis_s: f64,
    respiration_s: f64,
    x_g_m3: f64,
) -> LocalRates {
    let carbon = (photosynthesis_s - respiration_s) * x_g_m3 / p.biomass_per_carbon_g_mol;
    LocalRates {
        carbon,
        oxygen: p.photosynthetic_quotient * carbon,
        alkalinity: p.alpha_n_eq_mol * carbon.max(0.0),
    }
}

/// Per-compartment kinetics with everything uniform folded in (reciprocals precomputed), for
/// the inner loop of the model: the same values as [`local_photosynthesis`] and [`local_rates`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalKinetics {
    p_uniform_s: f64,
    respiration_s: f64,
    carbon_per_rate: f64,
    quotient: f64,
    alpha_n: f64,
    form: CardinalForm,
    ph: (f64, f64, f64),
    inv_left: f64,
    inv_right: f64,
    do_ratio_per_o2: f64,
    do_exponent: f64,
}

impl LocalKinetics {
    /// From the parameters, the uniform kinetics, biomass X (g m⁻³) and the O₂ air saturation
    /// (mol m⁻³) that DO % is relative to.
    pub fn new(
        p: &BioParams,
        u: &UniformKinetics,
        x_g_m3: f64,
        o2_sat_air_mol_m3: f64,
    ) -> LocalKinetics {
        LocalKinetics {
            p_uniform_s: u.p_uniform_s,
            respiration_s: u.respiration_s,
            carbon_per_rate: x_g_m3 / p.biomass_per_carbon_g_mol,
            quotient: p.photosynthetic_quotient,
            alpha_n: p.alpha_n_eq_mol,
            form: p.cardinal_form,
            ph: (p.ph_min, p.ph_opt, p.ph_max),
            inv_left: 1.0 / (p.ph_opt - p.ph_min),
            inv_right: 1.0 / (p.ph_max - p.ph_opt),
            do_ratio_per_o2: 100.0 / (o2_sat_air_mol_m3 * p.do_max_percent),
            do_exponent: p.do_exponent,
        }
    }

    /// Whether there is any photosynthesis (else the DO factors are not needed).
    pub fn photosynthesis_on(&self) -> bool {
        self.p_uniform_s > 0.0
    }

    /// DO inhibition factors for cells with O₂ `o2_mol_m3` (mol m⁻³), into `out`.
    pub fn do_factors(&self, o2_mol_m3: &[f64], out: &mut [f64]) {
        do_inhibition_cells(o2_mol_m3, self.do_ratio_per_o2, self.do_exponent, out);
    }

    /// pH cardinal factor f_pH at `ph` (branch-free for the Hermite window, so that the cell
    /// loop vectorises); the one copy used by [`LocalKinetics::cells`] and the scalar rates.
    #[inline(always)]
    fn ph_factor(&self, ph: f64) -> f64 {
        let (a, b, c) = self.ph;
        match self.form {
            CardinalForm::Hermite => {
                let r = if ph <= b {
                    (ph - a) * self.inv_left
                } else {
                    (c - ph) * self.inv_right
                };
                let w = r * r * (3.0 - 2.0 * r);
                if ph > a && ph < c {
                    w
                } else {
                    0.0
                }
            }
            CardinalForm::Ctmi => cardinal(CardinalForm::Ctmi, ph, a, b, c),
        }
    }

    /// Photosynthesis P (s⁻¹) and carbon uptake r_C (mol m⁻³ s⁻¹) of many cells from their
    /// ln [H⁺] (mol m⁻³) and DO factors (stale factors are harmless in the dark: P = 0 then).
    /// The same values as [`LocalKinetics::rates_with_do_factor`], branch-free for vectorising.
    pub fn cells(
        &self,
        ln_h: &[f64],
        f_do: &[f64],
        photosynthesis: &mut [f64],
        carbon_rate: &mut [f64],
    ) {
        let to_ph = 1.0 / std::f64::consts::LN_10;
        let iter = photosynthesis
            .iter_mut()
            .zip(carbon_rate.iter_mut())
            .zip(ln_h)
            .zip(f_do);
        for (((p, rc), &x), &f) in iter {
            let f_ph = self.ph_factor(3.0 - x * to_ph);
            let on = if self.p_uniform_s > 0.0 { 1.0 } else { 0.0 };
            *p = on * self.p_uniform_s * f_ph * f;
            *rc = (*p - self.respiration_s) * self.carbon_per_rate;
        }
    }

    /// Rates and gross photosynthesis P (s⁻¹) at local pH and DO inhibition factor `f_do`
    /// (from [`LocalKinetics::do_factors`]).
    #[inline]
    pub fn rates_with_do_factor(&self, ph: f64, f_do: f64) -> (LocalRates, f64) {
        let photosynthesis = if self.p_uniform_s > 0.0 {
            self.p_uniform_s * self.ph_factor(ph) * f_do
        } else {
            0.0
        };
        let carbon = (photosynthesis - self.respiration_s) * self.carbon_per_rate;
        let rates = LocalRates {
            carbon,
            oxygen: self.quotient * carbon,
            alkalinity: self.alpha_n * carbon.max(0.0),
        };
        (rates, photosynthesis)
    }

    /// Rates and gross photosynthesis P (s⁻¹) at local pH and dissolved O₂ (mol m⁻³):
    /// [`LocalKinetics::rates_with_do_factor`] with the DO factor of `o2_mol_m3`.
    #[inline]
    pub fn rates(&self, ph: f64, o2_mol_m3: f64) -> (LocalRates, f64) {
        let ratio = o2_mol_m3 * self.do_ratio_per_o2;
        let f_do = if ratio > 0.0 {
            (1.0 - pow_fast(ratio, self.do_exponent)).max(0.0)
        } else {
            1.0
        };
        self.rates_with_do_factor(ph, f_do)
    }
}

/// x^m for x > 0 via exp(m·ln x) with inline series (relative error ≈ 1e-15; cheaper than
/// `powf` in the per-compartment loop). Falls back to `powf` outside [1e-300, ∞).
#[inline]
pub fn pow_fast(x: f64, m: f64) -> f64 {
    if !(x >= 1e-300 && x.is_finite()) {
        return x.powf(m);
    }
    pow_core(x, m)
}

/// Branch-free core of [`pow_fast`] for x in [1e-300, 1e300] (so that loops over it vectorise);
/// results below about 1e-304 come out as tiny numbers rather than exactly 0.
#[inline(always)]
fn pow_core(x: f64, m: f64) -> f64 {
    const LN_2: f64 = std::f64::consts::LN_2;
    // 2^52 and 1.5·2^52: integer ↔ float conversions by bit tricks (no i64 → f64 instruction).
    const TWO52: f64 = 4_503_599_627_370_496.0;
    const ROUND: f64 = 6_755_399_441_055_744.0;
    // ln x = e·ln 2 + 2·atanh(s), s = (f − 1)/(f + 1), f ∈ [√½, √2).
    let bits = x.to_bits();
    let e_biased = f64::from_bits(0x4330_0000_0000_0000 | (bits >> 52)) - TWO52;
    let f = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    let big = f > std::f64::consts::SQRT_2;
    let f = if big { 0.5 * f } else { f };
    let e = e_biased - 1023.0 + if big { 1.0 } else { 0.0 };
    let s = (f - 1.0) / (f + 1.0);
    let s2 = s * s;
    let s4 = s2 * s2;
    // Estrin-style grouping of 1/3 + s²/5 + … + s¹⁶/19 (short dependency chains).
    let a = 1.0 / 3.0 + s2 * (1.0 / 5.0);
    let b = 1.0 / 7.0 + s2 * (1.0 / 9.0);
    let c = 1.0 / 11.0 + s2 * (1.0 / 13.0);
    let d = 1.0 / 15.0 + s2 * (1.0 / 17.0);
    let s8 = s4 * s4;
    let series = (a + s4 * b) + s8 * ((c + s4 * d) + s8 * (1.0 / 19.0));
    let ln_x = 2.0 * s * (1.0 + s2 * series) + e * LN_2;
    let y = (m * ln_x).clamp(-700.0, 700.0);
    // exp y = 2^k·exp r, |r| ≤ ln2/2, Taylor to r^13.
    let t = y * std::f64::consts::LOG2_E + ROUND;
    let k = t - ROUND;
    let k_int = t.to_bits().wrapping_sub(ROUND.to_bits());
    let r = (y - k * 0.693_147_180_369_123_8) - k * 1.908_214_929_270_587_7e-10;
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let inv = |n: f64| 1.0 / n;
    let p01 = 1.0 + r;
    let p23 = inv(2.0) + r * inv(6.0);
    let p45 = inv(24.0) + r * inv(120.0);
    let p67 = inv(720.0) + r * inv(5040.0);
    let p89 = inv(40_320.0) + r * inv(362_880.0);
    let p1011 = inv(3_628_800.0) + r * inv(39_916_800.0);
    let p1213 = inv(479_001_600.0) + r * inv(6_227_020_800.0);
    let low = (p01 + r2 * p23) + r4 * (p45 + r2 * p67);
    let high = (p89 + r2 * p1011) + r4 * p1213;
    let p = low + r8 * high;
    p * f64::from_bits(k_int.wrapping_add(1023) << 52)
}

/// DO inhibition f_DO = max(0, 1 − (DO%/DO_max)^m_DO) for every cell, from O₂ in mol m⁻³
/// (`ratio_per_o2` = 100/(O*_air·DO_max)). Written branch-free so that it vectorises.
pub fn do_inhibition_cells(o2_mol_m3: &[f64], ratio_per_o2: f64, exponent: f64, out: &mut [f64]) {
    for (f, &o2) in out.iter_mut().zip(o2_mol_m3) {
        let ratio = o2 * ratio_per_o2;
        let power = pow_core(ratio.clamp(1e-300, 1e300), exponent);
        let inhibited = (1.0 - power).max(0.0);
        *f = if ratio > 0.0 { inhibited } else { 1.0 };
    }
}

/// Specific biomass rate (η_X·P̄ − m), s⁻¹, for the volume-averaged photosynthesis P̄ (§4.8).
pub fn biomass_specific_rate(p: &BioParams, mean_photosynthesis_s: f64, respiration_s: f64) -> f64 {
    p.growth_yield * mean_photosynthesis_s - respiration_s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pow_fast_matches_powf() {
        for i in 0..2000 {
            let x = 1e-6 + i as f64 * 0.00075;
            for m in [1.54, 2.86, 0.5] {
                let (got, want) = (pow_fast(x, m), x.powf(m));
                assert!((got / want - 1.0).abs() < 2e-14, "{x}^{m}: {got} vs {want}");
            }
        }
        assert_eq!(pow_fast(0.0, 1.54), 0.0);
        let o2 = [0.0, 0.1, 0.25, 0.5, 0.9, 2.0];
        let mut f = [0.0; 6];
        do_inhibition_cells(&o2, 100.0 / (0.25 * 304.15), 1.54, &mut f);
        for (k, &o) in o2.iter().enumerate() {
            let want = if o > 0.0 {
                (1.0 - (o * 100.0 / (0.25 * 304.15)).powf(1.54)).max(0.0)
            } else {
                1.0
            };
            assert!((f[k] - want).abs() < 1e-14, "cell {k}: {} vs {want}", f[k]);
        }
    }

    #[test]
    fn local_kinetics_match_the_plain_functions() {
        let p = BioParams::default();
        let u = uniform_kinetics(&p, 700.0, 500.0, 0.15, 27.0);
        let o2_sat = 0.25;
        let lk = LocalKinetics::new(&p, &u, 500.0, o2_sat);
        for (ph, o2) in [(8.0, 0.5), (6.0, 0.1), (9.9, 0.7), (11.0, 0.3), (8.0, 0.0)] {
            let (r, pk) = lk.rates(ph, o2);
            let mut f_do = [0.0];
            lk.do_factors(&[o2], &mut f_do);
            let (r2, pk2) = lk.rates_with_do_factor(ph, f_do[0]);
            let (mut p3, mut rc3) = ([0.0], [0.0]);
            lk.cells(&[crate::chem::h_from_ph(ph).ln()], &f_do, &mut p3, &mut rc3);
            assert!(
                (p3[0] - pk).abs() <= 1e-12 * pk.abs().max(1e-12),
                "cells P at {ph}"
            );
            assert!(
                (rc3[0] - r.carbon).abs() <= 1e-12 * r.carbon.abs(),
                "cells r_C at {ph}"
            );
            assert!(
                (pk2 - pk).abs() <= 1e-14 * pk.abs().max(1e-12)
                    && (r2.carbon - r.carbon).abs() <= 1e-13 * r.carbon.abs()
            );
            let want_p = local_photosynthesis(&p, &u, ph, 100.0 * o2 / o2_sat);
            let want = local_rates(&p, want_p, u.respiration_s, 500.0);
            assert!(
                (pk - want_p).abs() <= 1e-13 * want_p.abs().max(1e-12),
                "P at {ph}, {o2}"
            );
            assert!(
                (r.carbon - want.carbon).abs() <= 1e-12 * want.carbon.abs(),
                "r_C at {ph}, {o2}"
            );
        }
    }

    #[test]
    fn hermite_window_shape() {
        let f = |v| cardinal(CardinalForm::Hermite, v, 5.33, 7.8, 10.39);
        for (v, want) in [
            (5.0, 0.0),
            (5.33, 0.0),
            (7.8, 1.0),
            (10.39, 0.0),
            (11.0, 0.0),
        ] {
            assert!((f(v) - want).abs() < 1e-12, "f({v}) = {}", f(v));
        }
        let mid = 0.5 * (5.33 + 7.8);
        assert!((f(mid) - 0.5).abs() < 1e-12);
        assert!(f(7.0) < f(7.5) && f(8.5) > f(9.5));
    }

    #[test]
    fn ctmi_window_peaks_at_optimum() {
        let f = |v| cardinal(CardinalForm::Ctmi, v, -0.9, 30.72, 40.81);
        assert!((f(30.72) - 1.0).abs() < 1e-12);
        assert!(f(20.0) > 0.0 && f(20.0) < 1.0 && f(45.0) == 0.0 && f(-2.0) == 0.0);
    }

    #[test]
    fn average_irradiance_limits() {
        assert!((average_irradiance(1000.0, 0.0824, 0.0, 0.15) - 1000.0).abs() < 1e-9);
        let dense = average_irradiance(1000.0, 0.0824, 500.0, 0.15);
        // τ = 6.18: I_av ≈ I₀/τ.
        assert!((dense - 1000.0 * (1.0 - (-6.18f64).exp()) / 6.18).abs() < 1e-9);
    }

    #[test]
    fn kinetics_noon_and_night() {
        // The nitrate medium of the spec ([A] α_N = 0.14; the calibrated default is 0).
        let p = BioParams {
            alpha_n_eq_mol: 0.14,
            ..BioParams::default()
        };
        let noon = uniform_kinetics(&p, 900.0, 500.0, 0.15, 28.0);
        assert!(
            noon.light_factor > 0.9 && noon.light_factor < 1.0,
            "{noon:?}"
        );
        let pp = local_photosynthesis(&p, &noon, 8.0, 150.0);
        assert!(pp > 0.5 * p.mu_max_s && pp < p.mu_max_s);
        let r = local_rates(&p, pp, noon.respiration_s, 500.0);
        assert!(r.carbon > 0.0 && (r.alkalinity - 0.14 * r.carbon).abs() < 1e-18);
        let night = uniform_kinetics(&p, 0.0, 500.0, 0.15, 20.0);
        assert_eq!(night.p_uniform_s, 0.0);
        assert!((night.respiration_s - (6.6e-7 + 2.6e-7)).abs() < 1e-18);
        let rn = local_rates(&p, 0.0, night.respiration_s, 500.0);
        assert!(rn.carbon < 0.0 && rn.alkalinity == 0.0 && rn.oxygen < 0.0);
        // DO at DO_max stops photosynthesis.
        assert_eq!(local_photosynthesis(&p, &noon, 8.0, 310.0), 0.0);
    }
}

//! Carbonate chemistry (spec §4.1, §4.2): temperature-dependent equilibrium constants, speciation
//! and the charge-balance solver for [H⁺].
//!
//! Pure functions, model units throughout: concentrations in mol m⁻³ (= mM), alkalinity in eq m⁻³,
//! [H⁺] in mol m⁻³ (pH = −log₁₀([H⁺]/1000)).
//!
//! Invariants:
//! - the charge-balance function F(h) rises strictly with h, so its root is unique;
//! - [`solve_hydrogen`] returns a root with |F| below 1e-12 of the sum of the magnitudes of F's
//!   terms (tested, and proptested over physical ranges), by Newton in ln h with a bisection
//!   fallback on pH ∈ [2, 13].

use serde::{Deserialize, Serialize};

/// Gas constant, J mol⁻¹ K⁻¹ (spec §4.1).
pub const GAS_CONSTANT_J_MOL_K: f64 = 8.314;
/// 0 °C in kelvin.
pub const KELVIN_OFFSET: f64 = 273.15;
/// One standard atmosphere in Pa.
pub const PASCAL_PER_ATM: f64 = 101_325.0;
/// Mole fraction of O₂ in dry air (spec §4.1).
pub const AIR_O2_MOLE_FRACTION: f64 = 0.2095;
/// Reference temperature of the van't Hoff forms, K (25 °C).
const T_REF_K: f64 = 298.15;
/// Molar mass of O₂, g mol⁻¹.
const O2_MOLAR_MASS_G_MOL: f64 = 32.0;

/// Which set of equilibrium constants to use (spec §4.1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConstantSet {
    /// [LIT] Plummer & Busenberg 1982 (K₁, K₂, K_H), Harned & Owen (K_w), Benson & Krause (O₂).
    #[default]
    Literature,
    /// [BM] van't Hoff forms around 25 °C, with the positive ΔH of K₁ and K₂ asked for by the spec.
    Benchmark,
}

/// [BM] van't Hoff reference values (spec §4.1, alternative set).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VantHoffConstants {
    /// pK₁ at 25 °C, – [BM] (no "verified" mark in the reconstruction).
    pub pk1: f64,
    /// Reaction enthalpy of K₁, kJ mol⁻¹. [BM] writes −7.7; the spec asks for the positive sign,
    /// so that K₁ rises with temperature as it physically does.
    pub dh1_kj_mol: f64,
    /// pK₂ at 25 °C, – [BM].
    pub pk2: f64,
    /// Reaction enthalpy of K₂, kJ mol⁻¹ ([BM] −14.9, sign corrected as for K₁).
    pub dh2_kj_mol: f64,
    /// K_w at 25 °C, mol² L⁻² [BM].
    pub kw: f64,
    /// Reaction enthalpy of K_w, kJ mol⁻¹ [BM].
    pub dhw_kj_mol: f64,
    /// CO₂ Henry solubility at 25 °C, mol L⁻¹ atm⁻¹ [BM].
    pub kh_co2_mol_l_atm: f64,
    /// Temperature coefficient of K_H,CO2, K [BM].
    pub kh_co2_c_k: f64,
    /// O₂ Henry solubility at 25 °C, mol L⁻¹ atm⁻¹ [BM].
    pub kh_o2_mol_l_atm: f64,
    /// Temperature coefficient of K_H,O2, K [BM].
    pub kh_o2_c_k: f64,
}

impl Default for VantHoffConstants {
    fn default() -> Self {
        VantHoffConstants {
            pk1: 6.30,
            dh1_kj_mol: 7.7,
            pk2: 10.33,
            dh2_kj_mol: 14.9,
            kw: 1e-14,
            dhw_kj_mol: 55.8,
            kh_co2_mol_l_atm: 0.034,
            kh_co2_c_k: 2400.0,
            kh_o2_mol_l_atm: 1.3e-3,
            kh_o2_c_k: 1700.0,
        }
    }
}

/// Equilibrium constants at one temperature, in model units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Constants {
    /// Temperature these constants are for, °C.
    pub temperature_c: f64,
    /// First dissociation constant of CO₂, mol m⁻³.
    pub k1: f64,
    /// Second dissociation constant, mol m⁻³.
    pub k2: f64,
    /// Ion product of water, mol² m⁻⁶.
    pub kw: f64,
    /// CO₂ Henry solubility, mol m⁻³ atm⁻¹.
    pub kh_co2: f64,
    /// O₂ saturation with air at the site pressure, mol m⁻³.
    pub o2_sat_air: f64,
    /// Dimensionless gas/liquid partition coefficient of CO₂ (≈ 1.20 at 25 °C).
    pub hcc_co2: f64,
    /// Dimensionless gas/liquid partition coefficient of O₂ (≈ 33 at 25 °C).
    pub hcc_o2: f64,
}

/// 10^x.
fn exp10(x: f64) -> f64 {
    (x * std::f64::consts::LN_10).exp()
}

/// Davies activity correction (spec §4.1 optional [A]): log₁₀γ for a unit charge at ionic
/// strength `i_mol_l`; 0 when the ionic strength is 0.
fn davies_log_gamma1(i_mol_l: f64) -> f64 {
    if i_mol_l <= 0.0 {
        return 0.0;
    }
    let s = i_mol_l.sqrt();
    -0.5085 * (s / (1.0 + s) - 0.3 * i_mol_l)
}

impl Constants {
    /// Constants at culture temperature `temperature_c` (°C) and site pressure `pressure_atm`.
    /// `ionic_strength_mol_l` > 0 applies the Davies correction to K₁, K₂ and K_w (0 = off).
    pub fn at(
        temperature_c: f64,
        set: ConstantSet,
        vant_hoff: &VantHoffConstants,
        pressure_atm: f64,
        ionic_strength_mol_l: f64,
    ) -> Constants {
        let t = temperature_c + KELVIN_OFFSET;
        // mol L⁻¹ based values first.
        let (k1, k2, kw, kh_co2, o2_sat_mg_l) = match set {
            ConstantSet::Literature => {
                let log_t = t.ln() * std::f64::consts::LOG10_E;
                let log_k1 = -356.3094 - 0.06091964 * t + 21834.37 / t + 126.8339 * log_t
                    - 1_684_915.0 / (t * t);
                let log_k2 = -107.8871 - 0.03252849 * t + 5151.79 / t + 38.92561 * log_t
                    - 563_713.9 / (t * t);
                let log_kh = 108.3865 + 0.01985076 * t - 6919.53 / t - 40.45154 * log_t
                    + 669_365.0 / (t * t);
                let log_kw = -4470.99 / t + 6.0875 - 0.01706 * t;
                let ln_do = -139.34411 + 1.575701e5 / t - 6.642308e7 / t.powi(2)
                    + 1.243800e10 / t.powi(3)
                    - 8.621949e11 / t.powi(4);
                (
                    exp10(log_k1),
                    exp10(log_k2),
                    exp10(log_kw),
                    exp10(log_kh),
                    ln_do.exp(),
                )
            }
            ConstantSet::Benchmark => {
                let inv = 1.0 / t - 1.0 / T_REF_K;
                let vh = |k_ref: f64, dh_kj_mol: f64| {
                    k_ref * (-(dh_kj_mol * 1e3) / GAS_CONSTANT_J_MOL_K * inv).exp()
                };
                let k1 = vh(10f64.powf(-vant_hoff.pk1), vant_hoff.dh1_kj_mol);
                let k2 = vh(10f64.powf(-vant_hoff.pk2), vant_hoff.dh2_kj_mol);
                let kw = vh(vant_hoff.kw, vant_hoff.dhw_kj_mol);
                let kh = vant_hoff.kh_co2_mol_l_atm * (vant_hoff.kh_co2_c_k * inv).exp();
                let kh_o2 = vant_hoff.kh_o2_mol_l_atm * (vant_hoff.kh_o2_c_k * inv).exp();
                // O₂ saturation from air at 1 atm, mg L⁻¹.
                let o2_mg_l = kh_o2 * AIR_O2_MOLE_FRACTION * O2_MOLAR_MASS_G_MOL * 1e3;
                (k1, k2, kw, kh, o2_mg_l)
            }
        };
        // Mixed constants: K₁' = K₁/γ₁, K₂' = K₂·γ₁/γ₂, K_w' = K_w/γ₁ (pH as activity).
        let (k1, k2, kw) = if ionic_strength_mol_l > 0.0 {
            let lg1 = davies_log_gamma1(ionic_strength_mol_l);
            let lg2 = 4.0 * lg1;
            (k1 * exp10(-lg1), k2 * exp10(lg1 - lg2), kw * exp10(-lg1))
        } else {
            (k1, k2, kw)
        };
        let kh_co2 = kh_co2 * 1e3;
        let o2_sat_air = o2_sat_mg_l * pressure_atm / O2_MOLAR_MASS_G_MOL;
        let rt = GAS_CONSTANT_J_MOL_K * t;
        Constants {
            temperature_c,
            k1: k1 * 1e3,
            k2: k2 * 1e3,
            kw: kw * 1e6,
            kh_co2,
            o2_sat_air,
            hcc_co2: 1.0 / (kh_co2 / PASCAL_PER_ATM * rt),
            hcc_o2: AIR_O2_MOLE_FRACTION * PASCAL_PER_ATM / (o2_sat_air * rt),
        }
    }

    /// O₂ saturation, mol m⁻³, for a gas of O₂ mole fraction `y_o2` at the site pressure.
    pub fn o2_sat(&self, y_o2: f64) -> f64 {
        self.o2_sat_air * y_o2 / AIR_O2_MOLE_FRACTION
    }
}

/// Carbonate speciation at a given [H⁺].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Speciation {
    /// CO₂(aq), mol m⁻³.
    pub co2: f64,
    /// HCO₃⁻, mol m⁻³.
    pub hco3: f64,
    /// CO₃²⁻, mol m⁻³.
    pub co3: f64,
    /// OH⁻, mol m⁻³.
    pub oh: f64,
}

/// Speciation of `dic_mol_m3` at `h_mol_m3` (spec §4.2).
pub fn speciate(dic_mol_m3: f64, h_mol_m3: f64, c: &Constants) -> Speciation {
    let h = h_mol_m3;
    let d = h * h + c.k1 * h + c.k1 * c.k2;
    Speciation {
        co2: dic_mol_m3 * h * h / d,
        hco3: dic_mol_m3 * c.k1 * h / d,
        co3: dic_mol_m3 * c.k1 * c.k2 / d,
        oh: c.kw / h,
    }
}

/// Charge balance F(h) = A + h − C_T·(K₁h + 2K₁K₂)/D − K_w/h, eq m⁻³, and the sum of the
/// magnitudes of its terms (the scale a residual is judged against).
pub fn charge_residual(
    dic_mol_m3: f64,
    alk_eq_m3: f64,
    h_mol_m3: f64,
    c: &Constants,
) -> (f64, f64) {
    let h = h_mol_m3;
    let d = h * h + c.k1 * h + c.k1 * c.k2;
    let carb = dic_mol_m3 * (c.k1 * h + 2.0 * c.k1 * c.k2) / d;
    let oh = c.kw / h;
    (
        alk_eq_m3 + h - carb - oh,
        alk_eq_m3.abs() + h + carb.abs() + oh,
    )
}

/// pH from [H⁺] in mol m⁻³.
pub fn ph_from_h(h_mol_m3: f64) -> f64 {
    3.0 - h_mol_m3.log10()
}

/// pH from ln [H⁺] (mol m⁻³), the variable the charge-balance solve works in.
pub fn ph_from_ln_h(ln_h: f64) -> f64 {
    3.0 - ln_h / std::f64::consts::LN_10
}

/// [H⁺] in mol m⁻³ from pH.
pub fn h_from_ph(ph: f64) -> f64 {
    10f64.powf(3.0 - ph)
}

/// DIC (mol m⁻³) that gives pH `ph` at alkalinity `alk_eq_m3` (inverse of the charge balance).
/// It is negative when no DIC can give that pH (alkalinity too low for it).
pub fn dic_from_ph(ph: f64, alk_eq_m3: f64, c: &Constants) -> f64 {
    let h = h_from_ph(ph);
    let d = h * h + c.k1 * h + c.k1 * c.k2;
    (alk_eq_m3 + h - c.kw / h) * d / (c.k1 * h + 2.0 * c.k1 * c.k2)
}

/// Result of a charge-balance solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HydrogenSolution {
    /// [H⁺], mol m⁻³.
    pub h_mol_m3: f64,
    /// ln of [H⁺] in mol m⁻³ (the variable Newton works in; gives pH without a logarithm).
    pub ln_h: f64,
    /// Newton iterations used (the maximum when bisection took over).
    pub iterations: u32,
    /// Whether the bisection fallback was used.
    pub bisected: bool,
}

/// Maximum Newton iterations before the bisection fallback (spec §4.2).
pub const MAX_NEWTON_ITERATIONS: u32 = 30;
/// Newton stops when the step in ln h is below this (spec §4.2).
const NEWTON_TOLERANCE: f64 = 1e-10;
/// The batch solve stops after a sweep whose largest step in ln h is below this: Newton converges
/// quadratically here (|next step| ≈ c·|step|² with c of order 1 for the carbonate charge
/// balance in ln h), so the solution is then within ≈ 1e-14 of the root, inside the 1e-10 step
/// tolerance, and the confirming sweep that the step test would need is saved.
const BATCH_QUADRATIC_STOP: f64 = 1e-7;
/// Whether a batch Newton step in ln h is below [`BATCH_QUADRATIC_STOP`] (false for NaN).
#[inline(always)]
fn step_converged(d: f64) -> bool {
    d.abs() < BATCH_QUADRATIC_STOP
}

/// The batch solve finishes the cells one by one once at most 1/this of them are unconverged.
const FINISH_SINGLY_FRACTION_INV: usize = 4;
/// ln h bounds of the bisection: pH 13 and pH 2, in mol m⁻³.
const LN_H_MIN: f64 = -10.0 * std::f64::consts::LN_10; // ln(1e-10)
const LN_H_MAX: f64 = std::f64::consts::LN_10; // ln(10)

/// e^d for the Newton update; a 4th-order series when |d| is small (cheaper than `exp`, and the
/// iteration corrects its error of d⁵/120 on the next step).
#[inline]
fn exp_step(d: f64) -> f64 {
    if d.abs() < 1e-3 {
        exp_series(d)
    } else {
        d.exp()
    }
}

/// 4th-order series of e^d, for |d| < 1e-3 (error below 1e-17).
#[inline(always)]
fn exp_series(d: f64) -> f64 {
    1.0 + d * (1.0 + d * (0.5 + d * (1.0 / 6.0 + d * (1.0 / 24.0))))
}

/// Newton step Δx = −F/(dF/dx) in x = ln h at `h`, with a single division: F·D·h and
/// (dF/dx)·D²·h are polynomials in h (spec §4.2's dF/dx multiplied out).
#[inline(always)]
fn newton_step(dic: f64, alk: f64, h: f64, k1: f64, k1k2: f64, kw: f64) -> f64 {
    let kh = k1 * h;
    let d = h * h + kh + k1k2;
    let carb = kh + 2.0 * k1k2;
    let f_dh = (alk + h) * d * h - dic * carb * h - kw * d;
    let df_d2h = h * h * (d * d - dic * (k1 * d - carb * (2.0 * h + k1))) + kw * d * d;
    -f_dh * d / df_d2h
}

/// Start value of x = ln h: the guess clamped to pH [2, 13], or pH 8 when not finite.
fn start_ln_h(ln_h_guess: f64) -> f64 {
    if ln_h_guess.is_finite() {
        ln_h_guess.clamp(LN_H_MIN, LN_H_MAX)
    } else {
        (1e-5f64).ln()
    }
}

/// Solves the charge balance for [H⁺] by Newton in x = ln h, warm-started at `ln_h_guess`, steps
/// clamped to |Δx| ≤ 1, stopping when |Δx| < 1e-10; falls back to bisection on pH ∈ [2, 13] when
/// Newton has not converged in `MAX_NEWTON_ITERATIONS` (spec §4.2). A non-finite guess starts at
/// pH 8. Newton may find a root outside pH [2, 13]; the bisection returns the nearer bound of
/// that bracket when the root lies outside it.
#[inline]
pub fn solve_hydrogen(
    dic_mol_m3: f64,
    alk_eq_m3: f64,
    ln_h_guess: f64,
    c: &Constants,
) -> HydrogenSolution {
    solve_hydrogen_with(dic_mol_m3, alk_eq_m3, ln_h_guess, c, MAX_NEWTON_ITERATIONS)
}

/// [`solve_hydrogen`] with an explicit Newton iteration limit (0 forces the bisection).
pub fn solve_hydrogen_with(
    dic_mol_m3: f64,
    alk_eq_m3: f64,
    ln_h_guess: f64,
    c: &Constants,
    max_iterations: u32,
) -> HydrogenSolution {
    let k1k2 = c.k1 * c.k2;
    let mut x = start_ln_h(ln_h_guess);
    let mut h = x.exp();
    for iteration in 1..=max_iterations {
        let dx = newton_step(dic_mol_m3, alk_eq_m3, h, c.k1, k1k2, c.kw);
        if !dx.is_finite() {
            break;
        }
        let dx = dx.clamp(-1.0, 1.0);
        x += dx;
        h *= exp_step(dx);
        if dx.abs() < NEWTON_TOLERANCE {
            return HydrogenSolution {
                h_mol_m3: h,
                ln_h: x,
                iterations: iteration,
                bisected: false,
            };
        }
    }
    bisect(dic_mol_m3, alk_eq_m3, c, max_iterations)
}

/// Statistics of a batch solve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BatchSolve {
    /// Newton sweeps done, or, when the last cells were finished one by one, the most Newton
    /// iterations any cell took.
    pub iterations: u32,
    /// Cells that needed the bisection fallback.
    pub bisected: usize,
}

/// Solves many cells at once: the same Newton as [`solve_hydrogen`], done in lock-step sweeps
/// over all cells (independent, so the sweeps pipeline and vectorise) until every cell's last
/// step is below 1e-7, after which the quadratic convergence leaves it within ≈ 1e-14 of the
/// root (so within the 1e-10 tolerance of [`solve_hydrogen`]). Once at most a quarter of the
/// cells are unconverged, those are finished one by one (`iterations` is then the most any cell
/// took); cells not converged after `MAX_NEWTON_ITERATIONS` sweeps are bisected.
/// `ln_h` holds the warm starts on entry and the solutions on exit; `h` must hold exp(ln_h) on
/// entry (it is kept equal to it, to rounding, without calling `exp` for small steps). `dx` is
/// scratch. All slices must have the length of `dic`; extra elements are left alone.
// max/min instead of clamp in the sweep: clamp's NaN pass-through keeps it from vectorising.
#[allow(clippy::manual_clamp)]
pub fn solve_hydrogen_cells(
    dic: &[f64],
    alk: &[f64],
    ln_h: &mut [f64],
    h: &mut [f64],
    dx: &mut [f64],
    c: &Constants,
) -> BatchSolve {
    let n = dic
        .len()
        .min(alk.len())
        .min(ln_h.len())
        .min(h.len())
        .min(dx.len());
    let (dic, alk) = (&dic[..n], &alk[..n]);
    let (ln_h, h, dx) = (&mut ln_h[..n], &mut h[..n], &mut dx[..n]);
    let (k1, k1k2, kw) = (c.k1, c.k1 * c.k2, c.kw);
    for (x, hh) in ln_h.iter_mut().zip(h.iter_mut()) {
        let start = start_ln_h(*x);
        if start != *x || hh.is_nan() || *hh <= 0.0 {
            *x = start;
            *hh = start.exp();
        }
    }
    let mut stats = BatchSolve::default();
    while stats.iterations < MAX_NEWTON_ITERATIONS {
        stats.iterations += 1;
        for (((d, &ct), &a), &hh) in dx.iter_mut().zip(dic).zip(alk).zip(h.iter()) {
            // A NaN step becomes −1: such a cell never converges and is bisected below.
            *d = newton_step(ct, a, hh, k1, k1k2, kw).max(-1.0).min(1.0);
        }
        let largest = dx
            .iter()
            .fold(0.0f64, |m, d| if d.abs() > m { d.abs() } else { m });
        if largest < 1e-3 {
            for ((x, hh), &d) in ln_h.iter_mut().zip(h.iter_mut()).zip(dx.iter()) {
                *x += d;
                *hh *= exp_series(d);
            }
        } else {
            for ((x, hh), &d) in ln_h.iter_mut().zip(h.iter_mut()).zip(dx.iter()) {
                *x += d;
                *hh = x.exp();
            }
        }
        if largest < BATCH_QUADRATIC_STOP {
            break;
        }
        // Few cells left (typically those just past the sump): finish them one by one instead
        // of sweeping every cell again.
        let unconverged = dx.iter().filter(|&&d| !step_converged(d)).count();
        if unconverged * FINISH_SINGLY_FRACTION_INV <= n {
            let mut most = stats.iterations;
            for (((x, hh), d), (&ct, &a)) in ln_h
                .iter_mut()
                .zip(h.iter_mut())
                .zip(dx.iter_mut())
                .zip(dic.iter().zip(alk))
            {
                let mut iterations = stats.iterations;
                while !step_converged(*d) && iterations < MAX_NEWTON_ITERATIONS {
                    iterations += 1;
                    *d = newton_step(ct, a, *hh, k1, k1k2, kw).max(-1.0).min(1.0);
                    *x += *d;
                    *hh = if d.abs() < 1e-3 {
                        *hh * exp_series(*d)
                    } else {
                        x.exp()
                    };
                }
                most = most.max(iterations);
            }
            stats.iterations = most;
            break;
        }
    }
    for k in 0..n {
        // NaN steps (non-finite inputs) also end up here: `largest` ignores them.
        if !(dx[k].abs() < BATCH_QUADRATIC_STOP && ln_h[k].is_finite()) {
            let sol = bisect(dic[k], alk[k], c, stats.iterations);
            ln_h[k] = sol.ln_h;
            h[k] = sol.h_mol_m3;
            stats.bisected += 1;
        }
    }
    stats
}

/// Bisection in ln h on pH ∈ [2, 13] (F rises with h).
fn bisect(dic: f64, alk: f64, c: &Constants, iterations: u32) -> HydrogenSolution {
    let f = |x: f64| charge_residual(dic, alk, x.exp(), c).0;
    let (mut lo, mut hi) = (LN_H_MIN, LN_H_MAX);
    let x = if f(lo) >= 0.0 {
        lo
    } else if f(hi) <= 0.0 {
        hi
    } else {
        while hi - lo > 1e-14 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if f(mid) > 0.0 {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        0.5 * (lo + hi)
    };
    HydrogenSolution {
        h_mol_m3: x.exp(),
        ln_h: x,
        iterations,
        bisected: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn lit(t: f64) -> Constants {
        Constants::at(
            t,
            ConstantSet::Literature,
            &VantHoffConstants::default(),
            1.0,
            0.0,
        )
    }

    fn bm(t: f64) -> Constants {
        Constants::at(
            t,
            ConstantSet::Benchmark,
            &VantHoffConstants::default(),
            1.0,
            0.0,
        )
    }

    /// The §4.1 table: T, pK₁, pK₂, K_H (mol L⁻¹ atm⁻¹), pK_w, DO_sat (mg L⁻¹).
    #[test]
    fn literature_constants_match_spec_table() {
        let table = [
            (10.0, 6.463, 10.488, 0.0538, 14.533, 11.29),
            (20.0, 6.382, 10.376, 0.0392, 14.165, 9.09),
            (25.0, 6.352, 10.329, 0.0340, 13.995, 8.26),
            (30.0, 6.328, 10.288, 0.0299, 13.833, 7.56),
        ];
        for (t, pk1, pk2, kh, pkw, do_sat) in table {
            let c = lit(t);
            let check = |name: &str, got: f64, want: f64, tol: f64| {
                assert!(
                    (got - want).abs() <= tol,
                    "{name} at {t} °C: got {got}, want {want}"
                );
            };
            check("pK1", -(c.k1 / 1e3).log10(), pk1, 0.0015);
            check("pK2", -(c.k2 / 1e3).log10(), pk2, 0.0015);
            check("K_H", c.kh_co2 / 1e3, kh, 0.00015);
            check("pKw", -(c.kw / 1e6).log10(), pkw, 0.0015);
            check("DO_sat", c.o2_sat_air * 32.0, do_sat, 0.015);
        }
    }

    #[test]
    fn partition_coefficients_at_25_c() {
        let c = lit(25.0);
        assert!((c.hcc_co2 - 1.20).abs() < 0.02, "hcc_co2 {}", c.hcc_co2);
        assert!((c.hcc_o2 - 33.0).abs() < 1.0, "hcc_o2 {}", c.hcc_o2);
    }

    #[test]
    fn benchmark_constants_rise_with_temperature_and_match_references() {
        let c25 = bm(25.0);
        assert!((-(c25.k1 / 1e3).log10() - 6.30).abs() < 1e-12);
        assert!((-(c25.k2 / 1e3).log10() - 10.33).abs() < 1e-12);
        assert!((c25.kw / 1e6 - 1e-14).abs() < 1e-26);
        assert!((c25.kh_co2 / 1e3 - 0.034).abs() < 1e-12);
        let (c10, c30) = (bm(10.0), bm(30.0));
        assert!(c30.k1 > c25.k1 && c25.k1 > c10.k1, "K1 must rise with T");
        assert!(c30.k2 > c25.k2 && c25.k2 > c10.k2, "K2 must rise with T");
        assert!(c30.kw > c25.kw, "Kw must rise with T");
        assert!(c30.kh_co2 < c25.kh_co2 && c30.o2_sat_air < c25.o2_sat_air);
        // DO saturation of the BM set near the literature value at 25 °C (8.7 vs 8.26 mg/L).
        assert!((c25.o2_sat_air * 32.0 - 8.7).abs() < 0.1);
    }

    #[test]
    fn davies_correction_shifts_pk_as_spec_says() {
        let v = VantHoffConstants::default();
        let c0 = Constants::at(25.0, ConstantSet::Literature, &v, 1.0, 0.0);
        let ci = Constants::at(25.0, ConstantSet::Literature, &v, 1.0, 0.02);
        let dpk1 = -(ci.k1.log10() - c0.k1.log10());
        let dpk2 = -(ci.k2.log10() - c0.k2.log10());
        assert!((dpk1 + 0.06).abs() < 0.005, "ΔpK1 {dpk1}");
        assert!((dpk2 + 0.18).abs() < 0.01, "ΔpK2 {dpk2}");
    }

    fn assert_root(dic: f64, alk: f64, c: &Constants, sol: &HydrogenSolution) {
        let (f, scale) = charge_residual(dic, alk, sol.h_mol_m3, c);
        assert!(
            f.abs() <= 1e-12 * scale,
            "residual {f} scale {scale} for dic {dic} alk {alk}"
        );
        assert!((sol.ln_h.exp() / sol.h_mol_m3 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn newton_converges_from_cold_and_warm_starts() {
        let c = lit(21.5);
        for (dic, alk) in [
            (17.2, 17.0),
            (1.0, 0.5),
            (50.0, 40.0),
            (0.05, 3.0),
            (20.0, 3.0),
        ] {
            let cold = solve_hydrogen(dic, alk, f64::NAN, &c);
            assert_root(dic, alk, &c, &cold);
            let warm = solve_hydrogen(dic * 1.0001, alk, cold.ln_h, &c);
            assert_root(dic * 1.0001, alk, &c, &warm);
            assert!(
                !warm.bisected && warm.iterations <= 4,
                "warm start took {:?}",
                warm
            );
        }
    }

    #[test]
    fn bisection_fallback_agrees_with_newton() {
        let c = lit(25.0);
        let newton = solve_hydrogen(17.0, 17.0, f64::NAN, &c);
        let bis = solve_hydrogen_with(17.0, 17.0, f64::NAN, &c, 0);
        assert!(bis.bisected && !newton.bisected);
        assert!((bis.ln_h - newton.ln_h).abs() < 1e-12);
        assert_root(17.0, 17.0, &c, &bis);
    }

    #[test]
    fn batch_solve_finishes_a_few_far_cells_singly_to_the_root() {
        // Eight converged cells; one is pushed far (a CO2 slug): after the first sweep it is the
        // only unconverged cell and is finished on its own, to the same root as a cold solve.
        let c = lit(25.0);
        let mut dic = [17.2; 8];
        let alk = [17.0; 8];
        let start = solve_hydrogen(17.2, 17.0, f64::NAN, &c).ln_h;
        let mut ln_h = [start; 8];
        let mut h = [start.exp(); 8];
        let mut dx = [0.0; 8];
        dic[3] = 19.0;
        let stats = solve_hydrogen_cells(&dic, &alk, &mut ln_h, &mut h, &mut dx, &c);
        assert_eq!(stats.bisected, 0);
        assert!(stats.iterations >= 2, "{stats:?}");
        for k in 0..8 {
            let single = solve_hydrogen(dic[k], alk[k], f64::NAN, &c);
            assert!((ln_h[k] - single.ln_h).abs() < 1e-12, "cell {k}");
            let sol = HydrogenSolution {
                h_mol_m3: h[k],
                ln_h: ln_h[k],
                iterations: 0,
                bisected: false,
            };
            assert_root(dic[k], alk[k], &c, &sol);
        }
    }

    #[test]
    fn batch_solve_matches_single_cell_solves() {
        let c = lit(28.0);
        let dic = [17.2, 0.5, 40.0, 3.0, 17.0];
        let alk = [17.0, 3.0, 35.0, 3.0, 11.0];
        let mut ln_h = [f64::NAN, (1e-5f64).ln(), (1e-7f64).ln(), 0.0, -20.0];
        let mut h: Vec<f64> = ln_h.iter().map(|x| x.exp()).collect();
        let mut dx = [0.0; 5];
        let stats = solve_hydrogen_cells(&dic, &alk, &mut ln_h, &mut h, &mut dx, &c);
        assert_eq!(stats.bisected, 0);
        for k in 0..5 {
            let single = solve_hydrogen(dic[k], alk[k], f64::NAN, &c);
            assert!((ln_h[k] - single.ln_h).abs() < 1e-11, "cell {k}");
            assert!((h[k] / ln_h[k].exp() - 1.0).abs() < 1e-13, "cell {k}");
            let sol = HydrogenSolution {
                h_mol_m3: h[k],
                ln_h: ln_h[k],
                iterations: 0,
                bisected: false,
            };
            assert_root(dic[k], alk[k], &c, &sol);
        }
        // Warm restart after a small change converges in two or three sweeps.
        let dic2: Vec<f64> = dic.iter().map(|d| d * 1.0001).collect();
        let stats = solve_hydrogen_cells(&dic2, &alk, &mut ln_h, &mut h, &mut dx, &c);
        assert!(stats.iterations <= 3 && stats.bisected == 0, "{stats:?}");
        // A non-finite input cannot converge: the fallback gives a finite bound instead.
        let mut ln_h1 = [0.0, -11.5];
        let mut h1 = [1.0, (-11.5f64).exp()];
        let stats = solve_hydrogen_cells(
            &[f64::NAN, 17.0],
            &[1.0, 17.0],
            &mut ln_h1,
            &mut h1,
            &mut [0.0; 2],
            &c,
        );
        assert!(
            stats.bisected == 1 && ln_h1[0].is_finite(),
            "{stats:?} {ln_h1:?}"
        );
        let sol = HydrogenSolution {
            h_mol_m3: h1[1],
            ln_h: ln_h1[1],
            iterations: 0,
            bisected: false,
        };
        assert_root(17.0, 17.0, &c, &sol);
    }

    #[test]
    fn ph_dic_ph_round_trip() {
        for t in [10.0, 21.5, 35.0] {
            let c = lit(t);
            for alk in [3.0, 11.0, 17.0] {
                for ph in [6.5, 7.0, 8.0, 8.3, 9.0, 10.0] {
                    let dic = dic_from_ph(ph, alk, &c);
                    assert!(dic > 0.0);
                    let sol = solve_hydrogen(dic, alk, (h_from_ph(7.0)).ln(), &c);
                    let back = ph_from_h(sol.h_mol_m3);
                    assert!((back - ph).abs() < 1e-10, "pH {ph} → DIC {dic} → pH {back}");
                }
            }
        }
        // §12: pH 8.3, A = 17 at 21.5 °C gives C_T ≈ 17.2 mol m⁻³.
        let dic0 = dic_from_ph(8.3, 17.0, &lit(21.5));
        assert!((dic0 - 17.2).abs() < 0.15, "C_T,0 {dic0}");
    }

    #[test]
    fn speciation_sums_to_dic() {
        let c = lit(25.0);
        let s = speciate(17.0, h_from_ph(8.0), &c);
        assert!(((s.co2 + s.hco3 + s.co3) / 17.0 - 1.0).abs() < 1e-14);
        assert!(s.hco3 > s.co2 && s.co2 > s.co3);
    }

    proptest! {
        #[test]
        fn solver_converges_over_physical_ranges(
            dic in 0.01f64..100.0,
            alk_per_dic in 0.0f64..1.9,
            t in 0.0f64..45.0,
            guess_ph in 2.0f64..13.0,
            benchmark in any::<bool>(),
        ) {
            let set = if benchmark { ConstantSet::Benchmark } else { ConstantSet::Literature };
            // Physical media: 0 ≤ A < 2·C_T (pH below ≈ 11.5, inside the bisection bracket).
            let alk = alk_per_dic * dic;
            let c = Constants::at(t, set, &VantHoffConstants::default(), 1.0, 0.0);
            let sol = solve_hydrogen(dic, alk, h_from_ph(guess_ph).ln(), &c);
            let (f, scale) = charge_residual(dic, alk, sol.h_mol_m3, &c);
            prop_assert!(f.abs() <= 1e-12 * scale, "residual {} scale {}", f, scale);
            let ph = ph_from_h(sol.h_mol_m3);
            prop_assert!((2.0..=13.0).contains(&ph));
        }
    }
}

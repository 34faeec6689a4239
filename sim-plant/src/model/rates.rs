//! Right-hand side of the raceway ODEs (spec §4.3–§4.9) in amount form, and the per-cell
//! [H⁺] solve. No allocation: everything works on slices of the preallocated state.

use super::{Setup, ALK, DIC, OXY};
use crate::bio;
use crate::chem::{self, Constants};
use crate::gas::{self, SumpConditions};
use crate::thermal::{self, TemperatureModel, ThermalConditions};
use crate::weather::Weather;

use super::ModelInputs;

/// Rates of the source terms during one derivative evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct StageFluxes {
    pub(crate) carbon_sump_mol_s: f64,
    pub(crate) carbon_channel_mol_s: f64,
    pub(crate) carbon_uptake_mol_s: f64,
    pub(crate) carbon_dilution_mol_s: f64,
    pub(crate) carbon_harvest_mol_s: f64,
    pub(crate) charge_uptake_eq_s: f64,
    pub(crate) charge_dilution_eq_s: f64,
    pub(crate) charge_harvest_eq_s: f64,
    pub(crate) oxygen_sump_mol_s: f64,
    pub(crate) evaporation_m3_s: f64,
}

/// Everything held constant over one step: forcing, inputs after guards, constants.
#[derive(Clone, Copy, Debug)]
pub(crate) struct StepContext {
    consts: Constants,
    weather: Weather,
    /// Culture temperature for the temperature-dependent terms of this step, °C.
    t_w: f64,
    co2_l_min: f64,
    air_l_min: f64,
    dilution_m3_s: f64,
    harvest_m3_s: f64,
    /// CO2*_atm = K_H·P·y_CO2,atm, mol m⁻³.
    co2_atm: f64,
}

/// A flow in L min⁻¹ as m³ s⁻¹, with negative and non-finite values as 0.
fn flow_m3_s(l_min: f64) -> f64 {
    if l_min.is_finite() {
        l_min.max(0.0) / 60_000.0
    } else {
        0.0
    }
}

impl StepContext {
    pub(crate) fn new(
        setup: &Setup,
        consts: &Constants,
        weather: &Weather,
        inputs: &ModelInputs,
        t_w: f64,
        y: &[f64],
    ) -> StepContext {
        let g = &setup.params.geometry;
        let depth = (y[setup.volume_index()] - g.sump_volume_m3) / g.surface_area_m2;
        let harvest_m3_s = if depth > g.min_depth_m {
            flow_m3_s(inputs.harvest_flow_l_min)
        } else {
            0.0
        };
        let dilution_m3_s = if depth < g.wall_height_m {
            flow_m3_s(inputs.dilution_flow_l_min)
        } else {
            0.0
        };
        let finite_or = |v: f64, d: f64| if v.is_finite() { v } else { d };
        StepContext {
            consts: *consts,
            weather: Weather {
                global_irradiance_w_m2: finite_or(weather.global_irradiance_w_m2, 0.0).max(0.0),
                air_temperature_c: finite_or(weather.air_temperature_c, t_w),
                relative_humidity_percent: finite_or(weather.relative_humidity_percent, 100.0),
                wind_speed_m_s: finite_or(weather.wind_speed_m_s, 0.0).max(0.0),
                culture_temperature_c: t_w,
            },
            t_w,
            co2_l_min: flow_m3_s(inputs.co2_flow_l_min) * 60_000.0,
            air_l_min: flow_m3_s(inputs.air_flow_l_min) * 60_000.0,
            dilution_m3_s,
            harvest_m3_s,
            co2_atm: consts.kh_co2 * setup.params.chem.pressure_atm * setup.params.chem.y_co2_atm,
        }
    }
}

/// Scratch arrays of the batch [H⁺] solve, one element per cell (allocated once).
#[derive(Clone, Debug)]
pub(crate) struct SolveScratch {
    dic: Vec<f64>,
    alk: Vec<f64>,
    dx: Vec<f64>,
    /// Dissolved O₂ per cell (derivative pass), mol m⁻³.
    o2: Vec<f64>,
    /// DO inhibition factor per cell (derivative pass).
    f_do: Vec<f64>,
    /// Gross photosynthesis P per cell, s⁻¹.
    photosynthesis: Vec<f64>,
    /// Carbon uptake r_C per cell, mol m⁻³ s⁻¹.
    carbon_rate: Vec<f64>,
    /// CO₂(aq) per cell, mol m⁻³.
    co2: Vec<f64>,
}

impl SolveScratch {
    pub(crate) fn new(cells: usize) -> SolveScratch {
        SolveScratch {
            dic: vec![0.0; cells],
            alk: vec![0.0; cells],
            dx: vec![0.0; cells],
            o2: vec![0.0; cells],
            f_do: vec![1.0; cells],
            photosynthesis: vec![0.0; cells],
            carbon_rate: vec![0.0; cells],
            co2: vec![0.0; cells],
        }
    }
}

/// Solves [H⁺] in every cell of state `y`, warm-started from `ln_h` (and `h` = exp(ln_h)),
/// writing both.
pub(crate) fn solve_cells(
    setup: &Setup,
    consts: &Constants,
    y: &[f64],
    scratch: &mut SolveScratch,
    ln_h: &mut [f64],
    h: &mut [f64],
) -> chem::BatchSolve {
    let g = &setup.params.geometry;
    let n = setup.n;
    let inv_vi = n as f64 / (y[setup.volume_index()] - g.sump_volume_m3);
    let inv_vs = 1.0 / g.sump_volume_m3;
    concentrations(y, setup.ix(DIC, 0), n, inv_vi, inv_vs, &mut scratch.dic);
    concentrations(y, setup.ix(ALK, 0), n, inv_vi, inv_vs, &mut scratch.alk);
    chem::solve_hydrogen_cells(&scratch.dic, &scratch.alk, ln_h, h, &mut scratch.dx, consts)
}

/// Concentrations of one quantity's block (starting at `start`) into `out`: channel cells
/// times 1/V_i, the sump times 1/V_s.
fn concentrations(y: &[f64], start: usize, n: usize, inv_vi: f64, inv_vs: f64, out: &mut [f64]) {
    let block = &y[start..start + n + 1];
    for (c, &amount) in out[..n].iter_mut().zip(&block[..n]) {
        *c = amount * inv_vi;
    }
    out[n] = block[n] * inv_vs;
}

/// Derivatives of the state `y` (with its solved `ln_h`, `h`) into `out`; returns the source
/// rates for the inventories.
pub(crate) fn derivatives(
    setup: &Setup,
    ctx: &StepContext,
    y: &[f64],
    ln_h: &[f64],
    h: &[f64],
    scratch: &mut SolveScratch,
    out: &mut [f64],
) -> StageFluxes {
    let p = &setup.params;
    let g = &p.geometry;
    let c = &ctx.consts;
    let n = setup.n;
    let nf = n as f64;
    let b_amount = y[setup.biomass_index()];
    let volume = y[setup.volume_index()];
    let x = b_amount / volume;
    let v_s = g.sump_volume_m3;
    let v_ch = volume - v_s;
    let v_i = v_ch / nf;
    let depth = v_ch / g.surface_area_m2;
    let q_l = v_ch / p.transport.circulation_time_s;
    let inv_vi = 1.0 / v_i;
    let inv_vs = 1.0 / v_s;
    let w = &ctx.weather;
    let ti = setup.temperature_index();
    // Energy balance (option B) uses its own stage temperature; everything else the step's.
    let t_state = match p.thermal.model {
        TemperatureModel::Prescribed => ctx.t_w,
        TemperatureModel::EnergyBalance => y[ti],
    };
    let kin = bio::uniform_kinetics(&p.bio, w.global_irradiance_w_m2, x, depth, ctx.t_w);
    let resp = kin.respiration_s;
    let local_kin = bio::LocalKinetics::new(&p.bio, &kin, x, c.o2_sat_air);
    let (kla_co2, kla_o2) = gas::channel_kla(&p.gas, depth);
    let evap_kg_s = thermal::evaporation_kg_s(
        &p.evaporation,
        g.surface_area_m2,
        t_state,
        w.air_temperature_c,
        w.relative_humidity_percent,
        w.wind_speed_m_s,
    );
    let evaporation_m3_s = evap_kg_s / p.thermal.water_density_kg_m3;
    let o2_sat = c.o2_sat_air;
    let d = &p.dilution;
    let qd_cell = ctx.dilution_m3_s / nf;
    let qh_cell = ctx.harvest_m3_s / nf;
    let k1 = c.k1;
    let k1k2 = c.k1 * c.k2;

    let mut f = StageFluxes {
        carbon_dilution_mol_s: ctx.dilution_m3_s * d.dic_mol_m3,
        charge_dilution_eq_s: ctx.dilution_m3_s * d.alkalinity_eq_m3,
        evaporation_m3_s,
        ..StageFluxes::default()
    };
    // Pass 1: concentrations of every cell (contiguous, for the vectorised passes).
    concentrations(y, setup.ix(DIC, 0), n, inv_vi, inv_vs, &mut scratch.dic);
    concentrations(y, setup.ix(ALK, 0), n, inv_vi, inv_vs, &mut scratch.alk);
    concentrations(y, setup.ix(OXY, 0), n, inv_vi, inv_vs, &mut scratch.o2);
    // Pass 2: DO inhibition (the only power law per cell), only when there is light.
    if local_kin.photosynthesis_on() {
        local_kin.do_factors(&scratch.o2, &mut scratch.f_do);
    }
    // Pass 3: local photosynthesis, carbon uptake and CO₂(aq) of every cell.
    local_kin.cells(
        ln_h,
        &scratch.f_do,
        &mut scratch.photosynthesis,
        &mut scratch.carbon_rate,
    );
    for ((co2, &dic), &hk) in scratch.co2.iter_mut().zip(&scratch.dic).zip(h) {
        *co2 = dic * hk * hk / (hk * hk + k1 * hk + k1k2);
    }
    let sc = &*scratch;
    let (alpha_n, pq) = (p.bio.alpha_n_eq_mol, p.bio.photosynthetic_quotient);
    // Pass 4: balances of the channel compartments (upstream of compartment 1 is the sump).
    let (out_c, rest) = out.split_at_mut(n + 1);
    let (out_a, rest) = rest.split_at_mut(n + 1);
    let out_o = &mut rest[..n + 1];
    let (c_in, a_in, o_in) = (d.dic_mol_m3, d.alkalinity_eq_m3, setup.o2_in_mol_m3);
    // Channel cell i with upstream cell `up` (the same arithmetic for every cell); slices cut
    // to their lengths first so that the loop below runs without bounds checks.
    let (dic, alk, o2) = (&sc.dic[..n + 1], &sc.alk[..n + 1], &sc.o2[..n + 1]);
    let (rates_c, co2) = (&sc.carbon_rate[..n], &sc.co2[..n]);
    let (out_c, out_a, out_o) = (&mut out_c[..n], &mut out_a[..n], &mut out_o[..n]);
    let cell = |up: (f64, f64, f64), here: (f64, f64, f64), rc: f64, co2_k: f64| {
        let (c_up, a_up, o_up) = up;
        let (c_k, a_k, o_k) = here;
        let ex_c = v_i * kla_co2 * (ctx.co2_atm - co2_k);
        let dc = q_l * (c_up - c_k) - v_i * rc + ex_c + qd_cell * c_in - qh_cell * c_k;
        let da = q_l * (a_up - a_k) + v_i * alpha_n * rc.max(0.0) + qd_cell * a_in - qh_cell * a_k;
        let do_ = q_l * (o_up - o_k) + v_i * (pq * rc + kla_o2 * (o2_sat - o_k)) + qd_cell * o_in
            - qh_cell * o_k;
        (dc, da, do_, ex_c)
    };
    let mut exch_c = 0.0;
    {
        let (dc, da, do_, ex_c) = cell(
            (dic[n], alk[n], o2[n]),
            (dic[0], alk[0], o2[0]),
            rates_c[0],
            co2[0],
        );
        exch_c += ex_c;
        (out_c[0], out_a[0], out_o[0]) = (dc, da, do_);
    }
    for i in 1..n {
        let (dc, da, do_, ex_c) = cell(
            (dic[i - 1], alk[i - 1], o2[i - 1]),
            (dic[i], alk[i], o2[i]),
            rates_c[i],
            co2[i],
        );
        exch_c += ex_c;
        (out_c[i], out_a[i], out_o[i]) = (dc, da, do_);
    }
    let (out_c, rest) = out.split_at_mut(n + 1);
    let (out_a, rest) = rest.split_at_mut(n + 1);
    let out_o = &mut rest[..n + 1];
    let sum = |v: &[f64]| v[..n].iter().sum::<f64>();
    let uptake_c = sum(&sc.carbon_rate);
    let uptake_a = alpha_n * sc.carbon_rate[..n].iter().map(|r| r.max(0.0)).sum::<f64>();
    let (harv_c, harv_a, p_sum) = (sum(&sc.dic), sum(&sc.alk), sum(&sc.photosynthesis));
    let (cs, as_, os, co2_s) = (sc.dic[n], sc.alk[n], sc.o2[n], sc.co2[n]);
    let (rc_s, p_s) = (sc.carbon_rate[n], sc.photosynthesis[n]);
    let r_s = bio::LocalRates {
        carbon: rc_s,
        oxygen: pq * rc_s,
        alkalinity: alpha_n * rc_s.max(0.0),
    };
    let (up_c, up_a, up_o) = (sc.dic[n - 1], sc.alk[n - 1], sc.o2[n - 1]);
    let tr = gas::sump_transfer(
        &p.gas,
        c,
        &SumpConditions {
            co2_flow_l_min: ctx.co2_l_min,
            air_flow_l_min: ctx.air_l_min,
            y_co2_air: p.chem.y_co2_atm,
            pressure_atm: p.chem.pressure_atm,
            sump_volume_m3: v_s,
            sump_area_m2: g.sump_area_m2,
            co2_aq_mol_m3: co2_s,
            o2_mol_m3: os,
        },
    );
    out_c[n] = q_l * (up_c - cs) - v_s * r_s.carbon + tr.co2_mol_s;
    out_a[n] = q_l * (up_a - as_) + v_s * r_s.alkalinity;
    out_o[n] = q_l * (up_o - os) + v_s * r_s.oxygen + tr.o2_mol_s;

    f.carbon_sump_mol_s = tr.co2_mol_s;
    f.oxygen_sump_mol_s = tr.o2_mol_s;
    f.carbon_channel_mol_s = exch_c;
    f.carbon_uptake_mol_s = v_i * uptake_c + v_s * r_s.carbon;
    f.charge_uptake_eq_s = v_i * uptake_a + v_s * r_s.alkalinity;
    f.carbon_harvest_mol_s = qh_cell * harv_c;
    f.charge_harvest_eq_s = qh_cell * harv_a;

    // Biomass (§4.8): dB/dt = (η_X·P̄ − m)·B + Q_d·X_in − Q_h·X.
    let p_mean = (v_i * p_sum + v_s * p_s) / volume;
    out[setup.biomass_index()] = bio::biomass_specific_rate(&p.bio, p_mean, resp) * b_amount
        + ctx.dilution_m3_s * d.biomass_g_m3
        - ctx.harvest_m3_s * x;
    // Volume (§4.7).
    out[setup.volume_index()] = ctx.dilution_m3_s - ctx.harvest_m3_s - evaporation_m3_s;
    // Temperature (§4.9).
    out[ti] = match p.thermal.model {
        TemperatureModel::Prescribed => 0.0,
        TemperatureModel::EnergyBalance => {
            let flows = thermal::heat_flows(
                &p.thermal,
                &ThermalConditions {
                    area_m2: g.surface_area_m2,
                    global_irradiance_w_m2: w.global_irradiance_w_m2,
                    culture_c: t_state,
                    air_c: w.air_temperature_c,
                    relative_humidity_percent: w.relative_humidity_percent,
                    evaporation_kg_s: evap_kg_s,
                    dilution_m3_s: ctx.dilution_m3_s,
                    medium_c: d.temperature_c,
                },
            );
            thermal::temperature_rate_k_s(&p.thermal, &flows, volume)
        }
    };
    f
}

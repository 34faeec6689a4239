//! The raceway plant model (spec §2–§4, §7, §12): N channel compartments plus the sump, lumped
//! biomass, volume and (option B) culture temperature, integrated by fixed-step forward Euler
//! (`transport.forward_euler`, the default) or Heun, with [H⁺] re-solved after each stage.
//!
//! State layout (flat, allocated once): three blocks of N+1 cells, k = 0…N−1 the channel
//! compartments in flow order from the sump outlet and k = N the sump, holding the *amounts*
//! n_C,k (mol DIC), n_A,k (eq) and n_O,k (mol O₂); then the biomass amount B = X·V (g), the volume V (m³) and T_w (°C). The
//! concentrations of the spec are n/V_k with V_k = (V − V_s)/N in the channel and V_s in the sump.
//! Integrating amounts rather than concentrations is the same ODE system, but makes Heun conserve
//! the inventories exactly (the update is linear in the fluxes): the carbon and charge
//! inventories change only by the integrated transfer, uptake, dilution and harvest terms,
//! which [`CumulativeFluxes`] records with the same Heun weights.
//!
//! Invariants (tested): inventories closed to round-off; [H⁺] solved to a relative charge-balance
//! residual below 1e-12 in every derivative evaluation; with flows and biology off, DIC is
//! conserved and a sump pulse first reaches S2 after ≈ t_sensor.
//!
//! Temperature-dependent constants are computed once per step at T_w(t_n) and frozen over the
//! step (spec §7 "cache the temperature constants per step").

mod rates;
#[cfg(test)]
mod tests;

use crate::chem::{self, Constants, HydrogenSolution};
use crate::params::{ParamsError, PlantParams};
use crate::thermal::TemperatureModel;
use crate::weather::Weather;

use rates::{SolveScratch, StageFluxes, StepContext};

/// Physical inputs to the plant during one step (after actuator dynamics).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ModelInputs {
    /// Pure CO₂ delivered to the sump diffuser, normal L min⁻¹.
    pub co2_flow_l_min: f64,
    /// Air delivered to the sump diffuser, normal L min⁻¹.
    pub air_flow_l_min: f64,
    /// Fresh medium in, L min⁻¹.
    pub dilution_flow_l_min: f64,
    /// Culture out, L min⁻¹.
    pub harvest_flow_l_min: f64,
}

/// A sensor site.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Site {
    /// Compartment 1, just after the sump.
    S1,
    /// The controlled point: the compartment reached t_sensor after the sump outlet.
    S2,
}

/// Errors of building the model.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    /// The parameters are invalid.
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// The initial culture temperature is not usable.
    #[error("initial culture temperature {0} °C must be finite and in [-5, 60]")]
    Temperature(f64),
    /// No positive DIC gives the initial pH at the initial alkalinity.
    #[error("initial state: pH {ph} at alkalinity {alkalinity_eq_m3} eq/m3 needs DIC {dic_mol_m3} mol/m3, which is not positive")]
    InitialDic {
        /// initial.ph
        ph: f64,
        /// initial.alkalinity_eq_m3
        alkalinity_eq_m3: f64,
        /// The DIC the charge balance asks for.
        dic_mol_m3: f64,
    },
}

/// Source terms integrated since the start (Heun-weighted like the state), for inventories and
/// totals. Carbon in mol, charge in eq, volume in m³.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CumulativeFluxes {
    /// DIC gained from gas transfer: sump bubbles plus channel exchange (negative = lost).
    pub carbon_transfer_mol: f64,
    /// Of which through the sump diffusers.
    pub carbon_sump_transfer_mol: f64,
    /// DIC taken up by the algae (negative when respiration dominates).
    pub carbon_uptake_mol: f64,
    /// DIC brought in by the dilution medium.
    pub carbon_dilution_mol: f64,
    /// DIC removed by harvest.
    pub carbon_harvest_mol: f64,
    /// Alkalinity produced by the algae (nitrate assimilation).
    pub charge_uptake_eq: f64,
    /// Alkalinity brought in by the dilution medium.
    pub charge_dilution_eq: f64,
    /// Alkalinity removed by harvest.
    pub charge_harvest_eq: f64,
    /// O₂ gained through the sump diffusers (negative = stripped).
    pub oxygen_sump_transfer_mol: f64,
    /// Water evaporated.
    pub evaporated_m3: f64,
    /// Simulated time, s.
    pub elapsed_s: f64,
}

impl CumulativeFluxes {
    fn add(&mut self, w: f64, f: &StageFluxes) {
        self.carbon_transfer_mol += w * (f.carbon_sump_mol_s + f.carbon_channel_mol_s);
        self.carbon_sump_transfer_mol += w * f.carbon_sump_mol_s;
        self.carbon_uptake_mol += w * f.carbon_uptake_mol_s;
        self.carbon_dilution_mol += w * f.carbon_dilution_mol_s;
        self.carbon_harvest_mol += w * f.carbon_harvest_mol_s;
        self.charge_uptake_eq += w * f.charge_uptake_eq_s;
        self.charge_dilution_eq += w * f.charge_dilution_eq_s;
        self.charge_harvest_eq += w * f.charge_harvest_eq_s;
        self.oxygen_sump_transfer_mol += w * f.oxygen_sump_mol_s;
        self.evaporated_m3 += w * f.evaporation_m3_s;
    }

    /// Net carbon gained: transfer − uptake + dilution − harvest, mol.
    pub fn net_carbon_mol(&self) -> f64 {
        self.carbon_transfer_mol - self.carbon_uptake_mol + self.carbon_dilution_mol
            - self.carbon_harvest_mol
    }

    /// Net charge gained: uptake + dilution − harvest, eq.
    pub fn net_charge_eq(&self) -> f64 {
        self.charge_uptake_eq + self.charge_dilution_eq - self.charge_harvest_eq
    }
}

/// Composition of one cell, from the state (concentrations) and a fresh [H⁺] solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellState {
    /// DIC, mol m⁻³.
    pub dic_mol_m3: f64,
    /// Alkalinity, eq m⁻³.
    pub alkalinity_eq_m3: f64,
    /// Dissolved O₂, mol m⁻³.
    pub oxygen_mol_m3: f64,
    /// pH.
    pub ph: f64,
    /// CO₂(aq), mol m⁻³.
    pub co2_aq_mol_m3: f64,
}

/// Block of each quantity in the state vector (see [`Setup::ix`]).
pub(crate) const DIC: usize = 0;
pub(crate) const ALK: usize = 1;
pub(crate) const OXY: usize = 2;

/// What does not change after construction.
#[derive(Clone, Debug)]
pub(crate) struct Setup {
    pub(crate) params: PlantParams,
    /// Channel compartments N.
    pub(crate) n: usize,
    /// 0-based channel index of S2.
    pub(crate) s2: usize,
    /// O₂ of the dilution medium, mol m⁻³ (air-saturated at T_in).
    pub(crate) o2_in_mol_m3: f64,
}

impl Setup {
    /// Index of quantity `q` (DIC, ALK, OXY) of cell `k` in the state: one block per quantity.
    pub(crate) fn ix(&self, q: usize, k: usize) -> usize {
        q * (self.n + 1) + k
    }
    /// Index of B (biomass amount, g) in the state.
    pub(crate) fn biomass_index(&self) -> usize {
        3 * (self.n + 1)
    }
    /// Index of V (m³).
    pub(crate) fn volume_index(&self) -> usize {
        3 * (self.n + 1) + 1
    }
    /// Index of T_w (°C).
    pub(crate) fn temperature_index(&self) -> usize {
        3 * (self.n + 1) + 2
    }
}

/// The raceway: state, parameters, cached constants and integrator workspace.
#[derive(Clone, Debug)]
pub struct Raceway {
    setup: Setup,
    /// State: 3·(N+1) cell amounts, then B, V, T_w.
    y: Vec<f64>,
    /// Heun workspace: predictor state and the two stage derivatives.
    y_stage: Vec<f64>,
    k1: Vec<f64>,
    k2: Vec<f64>,
    /// ln [H⁺] per cell: warm starts, and the solution for `y` when `h_current`.
    ln_h: Vec<f64>,
    /// [H⁺] per cell, mol m⁻³ (= exp(ln_h)).
    h: Vec<f64>,
    /// Whether `ln_h`/`h` belong to `y` at the cached constants.
    h_current: bool,
    /// Scratch of the batch solve.
    scratch: SolveScratch,
    /// ln [H⁺] at S1, S2 and the sump for the current state.
    site_ln_h: [f64; 3],
    /// Constants at the temperature of the current step.
    consts: Constants,
    /// Evaporation at the last step's first stage, m³ s⁻¹.
    evaporation_m3_s: f64,
    fluxes: CumulativeFluxes,
}

/// `v`, or 0 when it is not finite (a state estimator's shift that must change nothing).
fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

/// Equilibrium constants of the parameter set at `t_c`.
fn constants_at(p: &PlantParams, t_c: f64) -> Constants {
    Constants::at(
        t_c,
        p.chem.constants,
        &p.chem.benchmark,
        p.chem.pressure_atm,
        p.chem.ionic_strength_mol_l,
    )
}

impl Raceway {
    /// A raceway in the §12 initial state at culture temperature `culture_temperature_c`
    /// (also option B's initial T_w): X₀, h₀, A₀ everywhere, C_T from pH₀ by the charge balance,
    /// DO₀.
    pub fn new(params: &PlantParams, culture_temperature_c: f64) -> Result<Raceway, ModelError> {
        params.validate()?;
        if !(culture_temperature_c.is_finite() && (-5.0..=60.0).contains(&culture_temperature_c)) {
            return Err(ModelError::Temperature(culture_temperature_c));
        }
        let p = params.clone();
        let n = p.transport.compartments;
        let consts = constants_at(&p, culture_temperature_c);
        let init = &p.initial;
        let dic0 = chem::dic_from_ph(init.ph, init.alkalinity_eq_m3, &consts);
        if !(dic0.is_finite() && dic0 > 0.0) {
            return Err(ModelError::InitialDic {
                ph: init.ph,
                alkalinity_eq_m3: init.alkalinity_eq_m3,
                dic_mol_m3: dic0,
            });
        }
        let v_s = p.geometry.sump_volume_m3;
        let v0 = p.geometry.surface_area_m2 * init.depth_m + v_s;
        let v_i = (v0 - v_s) / n as f64;
        let o2_0 = init.do_percent / 100.0 * consts.o2_sat_air;
        let ratio = p.transport.sensor_travel_time_s / p.transport.circulation_time_s * n as f64;
        let s2 = (ratio.ceil() as usize).clamp(1, n) - 1;
        let o2_in_mol_m3 = constants_at(&p, p.dilution.temperature_c).o2_sat_air;
        let setup = Setup {
            params: p,
            n,
            s2,
            o2_in_mol_m3,
        };
        let mut y = vec![0.0; 3 * (n + 1) + 3];
        for k in 0..=n {
            let vk = if k < n { v_i } else { v_s };
            y[setup.ix(DIC, k)] = vk * dic0;
            y[setup.ix(ALK, k)] = vk * setup.params.initial.alkalinity_eq_m3;
            y[setup.ix(OXY, k)] = vk * o2_0;
        }
        y[setup.biomass_index()] = setup.params.initial.biomass_g_m3 * v0;
        y[setup.volume_index()] = v0;
        y[setup.temperature_index()] = culture_temperature_c;
        let ln_h0 = chem::h_from_ph(setup.params.initial.ph).ln();
        let len = y.len();
        let mut model = Raceway {
            setup,
            y_stage: y.clone(),
            k1: vec![0.0; len],
            k2: vec![0.0; len],
            y,
            ln_h: vec![ln_h0; n + 1],
            h: vec![ln_h0.exp(); n + 1],
            h_current: false,
            scratch: SolveScratch::new(n + 1),
            site_ln_h: [ln_h0; 3],
            consts,
            evaporation_m3_s: 0.0,
            fluxes: CumulativeFluxes::default(),
        };
        model.solve_state();
        model.update_sites();
        Ok(model)
    }

    /// Advances by `dt_s` seconds with `weather` and `inputs` held over the step: one Heun step,
    /// or several equal sub-steps when `dt_s` exceeds half the shortest residence time (t_c/N or
    /// the sump's). A non-positive or non-finite `dt_s` does nothing. Negative or non-finite
    /// flows count as 0; harvest stops below `geometry.min_depth_m` and dilution at the wall
    /// height.
    pub fn step(&mut self, dt_s: f64, weather: &Weather, inputs: &ModelInputs) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let p = &self.setup.params;
        let v_ch = self.volume_m3() - p.geometry.sump_volume_m3;
        let tau_cell = p.transport.circulation_time_s / self.setup.n as f64;
        let tau_sump = p.geometry.sump_volume_m3 * p.transport.circulation_time_s / v_ch;
        let max_dt = 0.5 * tau_cell.min(tau_sump);
        let substeps = (dt_s / max_dt).ceil().max(1.0) as usize;
        let dt = dt_s / substeps as f64;
        for _ in 0..substeps {
            self.heun(dt, weather, inputs);
        }
    }

    /// One Heun step: k₁ at (y, h(y)); predictor; [H⁺] re-solved; k₂; corrector. With
    /// `transport.forward_euler`, y += dt·k₁ instead.
    fn heun(&mut self, dt: f64, weather: &Weather, inputs: &ModelInputs) {
        let ti = self.setup.temperature_index();
        let t_w = match self.setup.params.thermal.model {
            TemperatureModel::Prescribed => {
                let t = weather.culture_temperature_c;
                if t.is_finite() {
                    self.y[ti] = t;
                }
                self.y[ti]
            }
            TemperatureModel::EnergyBalance => self.y[ti],
        };
        self.ensure_constants(t_w);
        if !self.h_current {
            self.solve_state();
        }
        let ctx = StepContext::new(&self.setup, &self.consts, weather, inputs, t_w, &self.y);
        let f1 = rates::derivatives(
            &self.setup,
            &ctx,
            &self.y,
            &self.ln_h,
            &self.h,
            &mut self.scratch,
            &mut self.k1,
        );
        if self.setup.params.transport.forward_euler {
            for (y, k) in self.y.iter_mut().zip(&self.k1) {
                *y += dt * k;
            }
            // The only stage state of Euler is the state itself (its [H⁺] is solved below).
            self.y_stage.copy_from_slice(&self.y);
            self.fluxes.add(dt, &f1);
            self.fluxes.elapsed_s += dt;
            self.evaporation_m3_s = f1.evaporation_m3_s;
            self.finish_step();
            return;
        }
        for ((s, y), k) in self.y_stage.iter_mut().zip(&self.y).zip(&self.k1) {
            *s = y + dt * k;
        }
        rates::solve_cells(
            &self.setup,
            &self.consts,
            &self.y_stage,
            &mut self.scratch,
            &mut self.ln_h,
            &mut self.h,
        );
        let f2 = rates::derivatives(
            &self.setup,
            &ctx,
            &self.y_stage,
            &self.ln_h,
            &self.h,
            &mut self.scratch,
            &mut self.k2,
        );
        let half = 0.5 * dt;
        for ((y, a), b) in self.y.iter_mut().zip(&self.k1).zip(&self.k2) {
            *y += half * (a + b);
        }
        self.fluxes.add(half, &f1);
        self.fluxes.add(half, &f2);
        self.fluxes.elapsed_s += dt;
        self.evaporation_m3_s = f1.evaporation_m3_s;
        self.finish_step();
    }

    /// After the state update: constants at the new T_w and [H⁺] at the sensor sites.
    fn finish_step(&mut self) {
        self.h_current = false;
        let t_new = self.y[self.setup.temperature_index()];
        self.ensure_constants(t_new);
        if self.setup.params.chem.constants_refresh_c > 0.0 {
            // One batch solve of the new state serves the sites and, while the constants are
            // kept, the next step's first stage.
            self.solve_state();
            let cells = [0, self.setup.s2, self.setup.n];
            for (site, &k) in self.site_ln_h.iter_mut().zip(&cells) {
                *site = self.ln_h[k];
            }
        } else {
            self.update_sites();
        }
    }

    /// Recomputes the cached constants when the temperature changed (by more than
    /// `chem.constants_refresh_c` when that is positive).
    fn ensure_constants(&mut self, t_c: f64) {
        let tolerance = self.setup.params.chem.constants_refresh_c;
        let moved = if tolerance > 0.0 {
            let moved_by = (t_c - self.consts.temperature_c).abs();
            moved_by > tolerance || moved_by.is_nan()
        } else {
            t_c != self.consts.temperature_c
        };
        if moved {
            self.consts = constants_at(&self.setup.params, t_c);
            self.h_current = false;
        }
    }

    /// Solves [H⁺] in every cell for the current state.
    fn solve_state(&mut self) {
        rates::solve_cells(
            &self.setup,
            &self.consts,
            &self.y,
            &mut self.scratch,
            &mut self.ln_h,
            &mut self.h,
        );
        self.h_current = true;
    }

    /// Solves [H⁺] at S1, S2 and the sump for the current state (warm from the last solve).
    fn update_sites(&mut self) {
        let cells = [0, self.setup.s2, self.setup.n];
        for (i, &k) in cells.iter().enumerate() {
            self.site_ln_h[i] = self.solve_cell(k).ln_h;
        }
    }

    fn solve_cell(&self, k: usize) -> HydrogenSolution {
        let inv_v = 1.0 / self.cell_volume_m3(k);
        chem::solve_hydrogen(
            self.y[self.setup.ix(DIC, k)] * inv_v,
            self.y[self.setup.ix(ALK, k)] * inv_v,
            self.ln_h[k],
            &self.consts,
        )
    }

    fn cell_volume_m3(&self, k: usize) -> f64 {
        let v_s = self.setup.params.geometry.sump_volume_m3;
        if k < self.setup.n {
            (self.volume_m3() - v_s) / self.setup.n as f64
        } else {
            v_s
        }
    }

    fn site_cell(&self, site: Site) -> (usize, usize) {
        match site {
            Site::S1 => (0, 0),
            Site::S2 => (1, self.setup.s2),
        }
    }

    /// True pH at a sensor site.
    pub fn ph(&self, site: Site) -> f64 {
        chem::ph_from_ln_h(self.site_ln_h[self.site_cell(site).0])
    }

    /// True pH in the sump.
    pub fn sump_ph(&self) -> f64 {
        chem::ph_from_ln_h(self.site_ln_h[2])
    }

    /// True dissolved O₂ at a sensor site, % of air saturation at T_w (spec §4.6).
    pub fn dissolved_oxygen_percent(&self, site: Site) -> f64 {
        let k = self.site_cell(site).1;
        100.0 * self.y[self.setup.ix(OXY, k)] / self.cell_volume_m3(k) / self.consts.o2_sat_air
    }

    /// Culture temperature T_w, °C (option A: the last forcing; option B: the state).
    pub fn culture_temperature_c(&self) -> f64 {
        self.y[self.setup.temperature_index()]
    }

    /// Culture depth h = (V − V_s)/A, m.
    pub fn depth_m(&self) -> f64 {
        let g = &self.setup.params.geometry;
        (self.volume_m3() - g.sump_volume_m3) / g.surface_area_m2
    }

    /// Culture volume V (channel + sump), m³.
    pub fn volume_m3(&self) -> f64 {
        self.y[self.setup.volume_index()]
    }

    /// Biomass in the culture X·V, g (dry weight).
    pub fn biomass_g(&self) -> f64 {
        self.y[self.setup.biomass_index()]
    }

    /// Biomass a harvest pump running at `harvest_flow_l_min` takes out over `seconds`, g: the
    /// culture's concentration times the volume, none below `geometry.min_depth_m` (where the
    /// model stops the harvest).
    pub fn harvested_biomass_g(&self, harvest_flow_l_min: f64, seconds: f64) -> f64 {
        if self.depth_m() > self.setup.params.geometry.min_depth_m {
            harvest_flow_l_min.max(0.0) / 60_000.0 * seconds * self.biomass_g_m3()
        } else {
            0.0
        }
    }

    /// Biomass concentration X, g m⁻³.
    pub fn biomass_g_m3(&self) -> f64 {
        self.y[self.setup.biomass_index()] / self.volume_m3()
    }

    /// Evaporation rate at the last step, m³ s⁻¹.
    pub fn evaporation_m3_s(&self) -> f64 {
        self.evaporation_m3_s
    }

    /// Carbon inventory Σ V_k·C_T,k, mol.
    pub fn carbon_inventory_mol(&self) -> f64 {
        self.y[..=self.setup.n].iter().sum()
    }

    /// Charge (alkalinity) inventory Σ V_k·A_k, eq.
    pub fn charge_inventory_eq(&self) -> f64 {
        self.y[self.setup.ix(ALK, 0)..=self.setup.ix(ALK, self.setup.n)]
            .iter()
            .sum()
    }

    /// Dissolved-O₂ inventory Σ V_k·O_k, mol.
    pub fn oxygen_inventory_mol(&self) -> f64 {
        self.y[self.setup.ix(OXY, 0)..=self.setup.ix(OXY, self.setup.n)]
            .iter()
            .sum()
    }

    /// Source terms integrated since construction.
    pub fn fluxes(&self) -> &CumulativeFluxes {
        &self.fluxes
    }

    /// Number N of channel compartments.
    pub fn compartments(&self) -> usize {
        self.setup.n
    }

    /// 1-based channel compartment of S2 (S1 is compartment 1).
    pub fn s2_compartment(&self) -> usize {
        self.setup.s2 + 1
    }

    /// Composition of cell `k` (0-based channel compartment, or N for the sump), with [H⁺]
    /// solved afresh at the current constants; `None` when `k` > N.
    pub fn cell(&self, k: usize) -> Option<CellState> {
        if k > self.setup.n {
            return None;
        }
        let inv_v = 1.0 / self.cell_volume_m3(k);
        let dic = self.y[self.setup.ix(DIC, k)] * inv_v;
        let sol = self.solve_cell(k);
        Some(CellState {
            dic_mol_m3: dic,
            alkalinity_eq_m3: self.y[self.setup.ix(ALK, k)] * inv_v,
            oxygen_mol_m3: self.y[self.setup.ix(OXY, k)] * inv_v,
            ph: chem::ph_from_h(sol.h_mol_m3),
            co2_aq_mol_m3: chem::speciate(dic, sol.h_mol_m3, &self.consts).co2,
        })
    }

    /// Adds `dic_mol_m3`, `alkalinity_eq_m3` and `oxygen_mol_m3` to the concentrations of every
    /// cell (a uniform correction of the composition, as a state estimator applies it), keeping
    /// each DIC above 1e-6 mol m⁻³ and each O₂ at or above 0; [H⁺] is solved afresh. Non-finite
    /// shifts count as 0.
    pub fn shift_composition(
        &mut self,
        dic_mol_m3: f64,
        alkalinity_eq_m3: f64,
        oxygen_mol_m3: f64,
    ) {
        let shifts = [
            (DIC, finite_or_zero(dic_mol_m3), 1e-6),
            (ALK, finite_or_zero(alkalinity_eq_m3), f64::NEG_INFINITY),
            (OXY, finite_or_zero(oxygen_mol_m3), 0.0),
        ];
        for k in 0..=self.setup.n {
            let v = self.cell_volume_m3(k);
            for &(q, shift, floor) in &shifts {
                let i = self.setup.ix(q, k);
                self.y[i] = (self.y[i] / v + shift).max(floor) * v;
            }
        }
        self.refresh_sites();
    }

    /// Shifts every cell's pH by `ph_shift` and its alkalinity by `alkalinity_eq_m3` (the DIC
    /// follows by the charge balance: at a fixed pH, a change of A moves the DIC with it), and
    /// its O₂ by `oxygen_mol_m3`; each DIC kept above 1e-6 mol m⁻³, each O₂ at or above 0;
    /// [H⁺] is solved afresh. The correction a state estimator applies in the coordinates in
    /// which a pH reading is linear. Non-finite shifts count as 0.
    pub fn shift_at_ph(&mut self, ph_shift: f64, alkalinity_eq_m3: f64, oxygen_mol_m3: f64) {
        let (d_ph, d_alk, d_oxy) = (
            finite_or_zero(ph_shift),
            finite_or_zero(alkalinity_eq_m3),
            finite_or_zero(oxygen_mol_m3),
        );
        if !self.h_current {
            self.solve_state();
        }
        for k in 0..=self.setup.n {
            let v = self.cell_volume_m3(k);
            let ph = chem::ph_from_ln_h(self.ln_h[k]);
            let (dic, alk, oxy) = (
                self.setup.ix(DIC, k),
                self.setup.ix(ALK, k),
                self.setup.ix(OXY, k),
            );
            let a = self.y[alk] / v;
            // The difference of two inverses: the solver's tolerance on [H⁺] cancels.
            let dic_shift = finite_or_zero(
                chem::dic_from_ph(ph + d_ph, a + d_alk, &self.consts)
                    - chem::dic_from_ph(ph, a, &self.consts),
            );
            self.y[dic] = (self.y[dic] / v + dic_shift).max(1e-6) * v;
            self.y[alk] = (a + d_alk) * v;
            self.y[oxy] = (self.y[oxy] / v + d_oxy).max(0.0) * v;
        }
        self.refresh_sites();
    }

    /// Volume-weighted mean pH of the culture (channel cells and sump).
    pub fn mean_ph(&self) -> f64 {
        let sum: f64 = (0..=self.setup.n)
            .map(|k| {
                let ln_h = if self.h_current {
                    self.ln_h[k]
                } else {
                    self.solve_cell(k).ln_h
                };
                self.cell_volume_m3(k) * chem::ph_from_ln_h(ln_h)
            })
            .sum();
        sum / self.volume_m3()
    }

    /// Sets the biomass concentration X to `biomass_g_m3` (ignored unless finite and ≥ 0).
    pub fn set_biomass_g_m3(&mut self, biomass_g_m3: f64) {
        if biomass_g_m3.is_finite() && biomass_g_m3 >= 0.0 {
            let v = self.volume_m3();
            self.y[self.setup.biomass_index()] = biomass_g_m3 * v;
        }
    }

    /// Sets the maximum specific photosynthesis rate μ_max, s⁻¹ (ignored unless finite and in
    /// the parameter's range [0, 1e-4]): the photosynthetic activity a state estimator tracks.
    pub fn set_mu_max_s(&mut self, mu_max_s: f64) {
        if mu_max_s.is_finite() && (0.0..=1e-4).contains(&mu_max_s) {
            self.setup.params.bio.mu_max_s = mu_max_s;
        }
    }

    /// Sets the make-up/dilution medium's DIC C_T,in, mol m⁻³, and alkalinity A_in, eq m⁻³
    /// (a change of water source; ignored unless both are finite and in the parameters' ranges,
    /// [0, 500] and [−50, 500]). The culture changes only through what the pumps bring in from
    /// the next step on; the inventories' dilution terms follow the medium in use.
    pub fn set_dilution_medium(&mut self, dic_mol_m3: f64, alkalinity_eq_m3: f64) {
        if dic_mol_m3.is_finite()
            && (0.0..=500.0).contains(&dic_mol_m3)
            && alkalinity_eq_m3.is_finite()
            && (-50.0..=500.0).contains(&alkalinity_eq_m3)
        {
            let medium = &mut self.setup.params.dilution;
            medium.dic_mol_m3 = dic_mol_m3;
            medium.alkalinity_eq_m3 = alkalinity_eq_m3;
        }
    }

    /// Solves [H⁺] in every cell for the current state and takes the sites from it.
    fn refresh_sites(&mut self) {
        self.solve_state();
        let cells = [0, self.setup.s2, self.setup.n];
        for (site, &k) in self.site_ln_h.iter_mut().zip(&cells) {
            *site = self.ln_h[k];
        }
    }

    /// The constants of the current step.
    pub fn constants(&self) -> &Constants {
        &self.consts
    }

    /// The parameters the model was built with.
    pub fn params(&self) -> &PlantParams {
        &self.setup.params
    }
}

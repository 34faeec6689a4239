//! Every parameter of the plant model (spec §1, §4, §6, §12) in one typed struct with the spec's
//! defaults, grouped by sub-model; named presets; loading from TOML.
//!
//! Invariants: a `PlantParams` that passed [`PlantParams::validate`] gives a well-posed model
//! (positive volumes, times, rates; ordered cardinal windows; Δt-independent stability is the
//! integrator's matter). Every number has a physical range, closed at both ends (e.g.
//! `bio.mu_max_s` in [0, 1e-4] s⁻¹, 8.6 d⁻¹, beyond the fastest microalgae); the ranges are wide
//! on purpose: they reject what no raceway can be, not unusual plants. TOML loading rejects unknown keys and mistyped values, and reports every
//! problem at once with its key path (e.g. `chem.pressure_atm`).
//!
//! Source tags as in the spec: [BM] benchmark (v = checked against the paper's table), [D] plant
//! data, [LIT] literature, [A] assumption, [PBR] facility page; [A/D-fit] fitted to the measured
//! IFAPA replay (sim-plant/CALIBRATION.md), the spec's value given next to it.

use serde::{Deserialize, Serialize};

use crate::bio::CardinalForm;
use crate::chem::{ConstantSet, VantHoffConstants};
use crate::gas::SumpModel;
use crate::thermal::TemperatureModel;

/// Names accepted by [`PlantParams::preset`].
pub const PRESET_NAMES: [&str; 5] = [
    "default",
    "geometric",
    "benchmark",
    "low-buffer",
    "stationary",
];

/// One problem found in a parameter set.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamIssue {
    /// Key path, e.g. `transport.compartments`.
    pub key: String,
    /// What is wrong, lowercase.
    pub message: String,
}

impl std::fmt::Display for ParamIssue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "parameter {}: {}", self.key, self.message)
    }
}

/// Errors of parameter loading and validation.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ParamsError {
    /// The TOML text could not be parsed or deserialised.
    #[error("invalid plant parameter toml: {0}")]
    Toml(String),
    /// One or more keys or values are invalid (all of them are listed).
    #[error("invalid plant parameters: {}", join_issues(.0))]
    Invalid(Vec<ParamIssue>),
    /// No preset of that name.
    #[error("unknown plant parameter preset {name:?}: known presets are {}", PRESET_NAMES.join(", "))]
    UnknownPreset {
        /// The name asked for.
        name: String,
    },
}

fn join_issues(issues: &[ParamIssue]) -> String {
    issues
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

/// Geometry of the raceway and sump (spec §1, §6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeometryParams {
    /// Culture surface A, m² (paper, [BM]).
    pub surface_area_m2: f64,
    /// Loop length along the flow, m ([BM] L = 80; used by the "geometric" preset).
    pub loop_length_m: f64,
    /// Wall height, m (paper); dilution is ignored when the depth reaches it (overflow guard [A]).
    pub wall_height_m: f64,
    /// Sump volume V_s, m³ (0.65 × 1 × 1 m, paper, [PBR]).
    pub sump_volume_m3: f64,
    /// Sump cross-section A_s for the superficial gas velocity, m² (paper, [PBR]).
    pub sump_area_m2: f64,
    /// Harvest is ignored below this depth, m (guard against draining the channel [A]).
    pub min_depth_m: f64,
}

impl Default for GeometryParams {
    fn default() -> Self {
        GeometryParams {
            surface_area_m2: 80.0,
            loop_length_m: 80.0,
            wall_height_m: 0.3,
            sump_volume_m3: 0.65,
            sump_area_m2: 0.65,
            min_depth_m: 0.02,
        }
    }
}

/// Circulation and discretisation (spec §1, §4.4, §6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransportParams {
    /// Circulation time t_c of the channel loop, s ([D] 280 s).
    pub circulation_time_s: f64,
    /// Travel time from the sump outlet to the controlled sensor S2, s ([D] 180 s).
    pub sensor_travel_time_s: f64,
    /// Number N of channel compartments, – ([A] 40; calibrate in 20–100). [A/D-fit] 34: the
    /// dispersion of the first CO₂ slug at S2 (§13a-2 peak −0.0115 instead of −0.0122 pH/min
    /// per L/min at 40; CALIBRATION.md), the replay and the June PI run unchanged.
    pub compartments: usize,
    /// Mean channel velocity, m s⁻¹ ([D]-derived 0.29; used by the "geometric" preset).
    pub mean_velocity_m_s: f64,
    /// Speed approximation (spec §7 allows either): integrate by forward Euler (one derivative
    /// and one [H⁺] solve per step) instead of Heun (two); inventories stay closed. Default true:
    /// it moves the pH means of june-21, november-test and the IFAPA replay by < 1e-4 and
    /// CO₂ use by < 0.02 % (measured against Heun; bounded by a model test). false = Heun.
    pub forward_euler: bool,
}

impl Default for TransportParams {
    fn default() -> Self {
        TransportParams {
            circulation_time_s: 280.0,
            sensor_travel_time_s: 180.0,
            compartments: 34,
            mean_velocity_m_s: 0.29,
            forward_euler: true,
        }
    }
}

/// Chemistry (spec §4.1, §4.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChemParams {
    /// Constant set: `literature` ([LIT], default) or `benchmark` ([BM] van't Hoff).
    pub constants: ConstantSet,
    /// [BM] van't Hoff reference values, used when `constants = "benchmark"`.
    pub benchmark: VantHoffConstants,
    /// Site pressure P, atm ([BM] 1.0; Almería ≈ 20 m a.s.l.).
    pub pressure_atm: f64,
    /// Atmospheric CO₂ mole fraction y_CO2,atm, – ([A] 4.2e-4; [BM] 3.9e-4). Also the air line's.
    pub y_co2_atm: f64,
    /// Ionic strength for the Davies correction, mol L⁻¹ ([A]; 0 = off, the default).
    pub ionic_strength_mol_l: f64,
    /// Speed approximation (spec §7's per-step constant cache, widened): the temperature-dependent
    /// constants are recomputed only when T_w has moved more than this from the temperature they
    /// were computed at, °C. 0 = every change (exact, the default). With a positive value the
    /// [H⁺] of the state is solved once per step, at its end, for all cells (the sensor sites
    /// read from it), and the start-of-step solve is skipped while the constants are kept.
    /// In [0, 0.5]. Default 0.01 °C (pH error ≲ 1e-4; bounded by a model test).
    pub constants_refresh_c: f64,
}

impl Default for ChemParams {
    fn default() -> Self {
        ChemParams {
            constants: ConstantSet::Literature,
            benchmark: VantHoffConstants::default(),
            pressure_atm: 1.0,
            y_co2_atm: 4.2e-4,
            ionic_strength_mol_l: 0.0,
            constants_refresh_c: 0.01,
        }
    }
}

/// Growth, respiration and stoichiometry (spec §4.3, §6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BioParams {
    /// Maximum specific photosynthesis μ_max, s⁻¹ ([A/D-fit] 2.0e-5; [BM v] 2.23e-5 = 1.93 d⁻¹).
    pub mu_max_s: f64,
    /// Light extinction K_a, m² g⁻¹ ([BM v]).
    pub extinction_m2_g: f64,
    /// Light half-saturation I_k, µmol m⁻² s⁻¹ ([BM v]).
    pub light_half_saturation_umol_m2_s: f64,
    /// Hill exponent n, – ([BM v]).
    pub hill_exponent: f64,
    /// PAR per global irradiance f_PAR, µmol J⁻¹ ([BM] 0.46 × 4.56).
    pub par_per_global_umol_j: f64,
    /// Cardinal window form: `hermite` ([BM], default) or `ctmi` (ABACO-style Rosso).
    pub cardinal_form: CardinalForm,
    /// Cardinal temperatures T_min, T_opt, T_max, °C ([BM v]).
    pub temperature_min_c: f64,
    /// See `temperature_min_c`.
    pub temperature_opt_c: f64,
    /// See `temperature_min_c`.
    pub temperature_max_c: f64,
    /// Cardinal pH values pH_min, pH_opt, pH_max, – ([BM v]).
    pub ph_min: f64,
    /// See `ph_min`.
    pub ph_opt: f64,
    /// See `ph_min`.
    pub ph_max: f64,
    /// DO inhibition limit DO_max, % saturation ([BM v]).
    pub do_max_percent: f64,
    /// DO inhibition exponent m_DO, – ([BM v]).
    pub do_exponent: f64,
    /// Growth yield η_X (μ = η_X·P), – ([BM v]).
    pub growth_yield: f64,
    /// Biomass per mol carbon M_X, g mol⁻¹ ([BM] Y_CO2 = 44/30).
    pub biomass_per_carbon_g_mol: f64,
    /// Photosynthetic quotient PQ, mol O₂ per mol C ([BM] Y_O2 = 32/30).
    pub photosynthetic_quotient: f64,
    /// Maintenance at 20 °C m₂₀, s⁻¹ ([BM v]; data suggest up to 2e-6).
    pub maintenance_20_s: f64,
    /// Dark-respiration increment k_I (additive form), s⁻¹ ([BM v], [A] interpretation).
    pub maintenance_dark_s: f64,
    /// Q₁₀ of respiration, – ([BM v]).
    pub q10: f64,
    /// Alkalinity gained per mol C assimilated α_N, eq mol⁻¹ ([A/D-fit] 0; [A] +0.14 nitrate,
    /// −0.14 ammonium).
    pub alpha_n_eq_mol: f64,
}

impl Default for BioParams {
    fn default() -> Self {
        BioParams {
            // [A/D-fit] 2.23e-5 [BM v] → 2.0e-5: afternoon pH and DO excess of the replay (fitted to the open-loop replay of the four IFAPA days, see CALIBRATION.md).
            mu_max_s: 2.0e-5,
            extinction_m2_g: 0.0824,
            light_half_saturation_umol_m2_s: 122.27,
            hill_exponent: 2.86,
            par_per_global_umol_j: 0.46 * 4.56,
            cardinal_form: CardinalForm::Hermite,
            temperature_min_c: -0.9,
            temperature_opt_c: 30.72,
            temperature_max_c: 40.81,
            ph_min: 5.33,
            ph_opt: 7.8,
            ph_max: 10.39,
            do_max_percent: 304.15,
            do_exponent: 1.54,
            growth_yield: 1.0,
            biomass_per_carbon_g_mol: 30.0,
            photosynthetic_quotient: 1.0,
            maintenance_20_s: 6.6e-7,
            maintenance_dark_s: 2.6e-7,
            q10: 2.17,
            // [A/D-fit] 0.14 [A] → 0: the nitrate alkalinity gain drifts A and pH up over the
            // replay days (fitted to the open-loop replay of the four IFAPA days, see CALIBRATION.md).
            alpha_n_eq_mol: 0.0,
        }
    }
}

/// Gas transfer in the channel and the sump (spec §4.4, §4.5, §6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GasParams {
    /// Channel O₂ exchange k_L a_O2,ch at the reference depth, s⁻¹ ([BM v] 0.81 h⁻¹).
    pub channel_kla_o2_s: f64,
    /// Channel CO₂ exchange k_L a_CO2,ch at the reference depth, s⁻¹ ([A/D-fit] 0.6e-4;
    /// [BM v] 1.35e-4 = 0.49 h⁻¹).
    pub channel_kla_co2_s: f64,
    /// Depth at which the channel k_L a hold; scaled by reference/h otherwise, m ([A] 0.15).
    pub reference_depth_m: f64,
    /// Sump transfer model: `bubble` (mass-limited plumes, default) or `benchmark` ([BM] term).
    pub sump_model: SumpModel,
    /// Bubble k_L a coefficient a_s, s⁻¹ (m s⁻¹)^−b ([LIT] 0.32).
    pub kla_coefficient: f64,
    /// Bubble k_L a exponent b_s, – ([LIT] 0.70).
    pub kla_exponent: f64,
    /// Sump calibration factor f_s, – ([A/D-fit] 0.8; [A] 1, range 0.5–1.5).
    pub kla_factor: f64,
    /// k_L a_CO2 / k_L a_O2, – ([LIT] 0.9).
    pub kla_ratio_co2_o2: f64,
    /// Factor on C* in the sump for hydrostatic pressure, – ([A] 1.0; 1.05 optional).
    pub pressure_factor: f64,
    /// Merge the CO₂ and air lines into one stream of flow-weighted composition ([A] false).
    pub shared_diffuser: bool,
    /// A gas stream below this flow is skipped, L min⁻¹ ([A] 1e-3, avoids 0/0).
    pub min_gas_flow_l_min: f64,
    /// Temperature of the flow meters' normal conditions, °C ([A] 20).
    pub normal_temperature_c: f64,
    /// [BM] sump: k_L a_CO2 = coef·U_g^exp (s⁻¹… as reconstructed), coefficient.
    pub bm_kla_co2_coefficient: f64,
    /// [BM] sump k_L a_CO2 exponent.
    pub bm_kla_co2_exponent: f64,
    /// [BM] sump k_L a_O2 coefficient.
    pub bm_kla_o2_coefficient: f64,
    /// [BM] sump k_L a_O2 exponent.
    pub bm_kla_o2_exponent: f64,
    /// [BM] sump area for U_g and the effective coefficient, m² (0.50).
    pub bm_sump_area_m2: f64,
    /// [BM] cross-stripping of CO₂ by air bubbles, fraction of k_L a_O2 (0.25).
    pub bm_strip_co2_by_air: f64,
    /// [BM] cross-stripping of O₂ by CO₂ bubbles, fraction of k_L a_CO2 (0.14).
    pub bm_strip_o2_by_co2: f64,
}

impl Default for GasParams {
    fn default() -> Self {
        GasParams {
            channel_kla_o2_s: 2.24e-4,
            // [A/D-fit] 1.35e-4 [BM v] → 0.6e-4: CO2 loss to the atmosphere, night and evening pH
            // (fitted to the open-loop replay of the four IFAPA days, see CALIBRATION.md).
            channel_kla_co2_s: 0.6e-4,
            reference_depth_m: 0.15,
            sump_model: SumpModel::Bubble,
            kla_coefficient: 0.32,
            kla_exponent: 0.70,
            // [A/D-fit] 1.0 [A] → 0.8: sump CO2 efficiency and air stripping, balance of the pH and
            // DO errors (fitted to the open-loop replay of the four IFAPA days, see CALIBRATION.md).
            kla_factor: 0.8,
            kla_ratio_co2_o2: 0.9,
            pressure_factor: 1.0,
            shared_diffuser: false,
            min_gas_flow_l_min: 1e-3,
            normal_temperature_c: 20.0,
            bm_kla_co2_coefficient: 3.75,
            bm_kla_co2_exponent: 1.12,
            bm_kla_o2_coefficient: 1.36,
            bm_kla_o2_exponent: 0.95,
            bm_sump_area_m2: 0.50,
            bm_strip_co2_by_air: 0.25,
            bm_strip_o2_by_co2: 0.14,
        }
    }
}

/// Dilution medium (spec §4.7).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DilutionParams {
    /// DIC of the medium C_T,in, mol m⁻³ ([A/D-fit] 5.3; [BM] 17).
    pub dic_mol_m3: f64,
    /// Alkalinity of the medium A_in, eq m⁻³ ([A/D-fit] 5.0, pH ≈ 8.3; [BM] 11, pH ≈ 6.6).
    pub alkalinity_eq_m3: f64,
    /// Medium temperature T_in, °C ([BM] 20); its O₂ is saturated with air at T_in.
    pub temperature_c: f64,
    /// Biomass in the medium X_in, g m⁻³ ([BM] 0).
    pub biomass_g_m3: f64,
}

impl Default for DilutionParams {
    fn default() -> Self {
        DilutionParams {
            // [A/D-fit] 17 / 11 [BM] → 5.3 / 5.0: a low-alkalinity make-up water (pH ≈ 8.3); with
            // A_in > A every make-up raised A and the replay pH drifted up ≈ 0.045/day (fitted to the open-loop replay of the four IFAPA days, see CALIBRATION.md).
            dic_mol_m3: 5.3,
            alkalinity_eq_m3: 5.0,
            temperature_c: 20.0,
            biomass_g_m3: 0.0,
        }
    }
}

/// Evaporation mass-transfer coefficient k_m = base + wind·u (spec §4.7).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvaporationParams {
    /// Constant part of k_m, m s⁻¹ ([A/D] 0.0025; [BM] 0.01).
    pub base_m_s: f64,
    /// Wind part of k_m, (m s⁻¹) per (m s⁻¹) ([A/D] 0.0012; [BM] 0).
    pub wind_coefficient: f64,
}

impl Default for EvaporationParams {
    fn default() -> Self {
        EvaporationParams {
            base_m_s: 0.0025,
            wind_coefficient: 0.0012,
        }
    }
}

/// Culture temperature (spec §4.9).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThermalParams {
    /// `prescribed` (option A, from the weather, default) or `energy-balance` (option B).
    pub model: TemperatureModel,
    /// Water density ρ_w, kg m⁻³ ([BM v]).
    pub water_density_kg_m3: f64,
    /// Water heat capacity c_p, J kg⁻¹ K⁻¹ ([BM v]).
    pub water_heat_capacity_j_kg_k: f64,
    /// Short-wave absorptivity α_sw, – ([BM v]).
    pub solar_absorptivity: f64,
    /// Water emissivity ε_w, – ([BM v]).
    pub water_emissivity: f64,
    /// Liner thickness x_l, m ([BM v]).
    pub liner_thickness_m: f64,
    /// Liner conductivity K_l, W m⁻¹ K⁻¹ ([BM v]).
    pub liner_conductivity_w_m_k: f64,
    /// Ground depth x_g, m ([BM v]).
    pub ground_depth_m: f64,
    /// Ground conductivity K_g, W m⁻¹ K⁻¹ ([BM v]).
    pub ground_conductivity_w_m_k: f64,
    /// Deep ground temperature T_g, °C ([BM v]).
    pub ground_temperature_c: f64,
    /// Convection coefficient h_c, W m⁻² K⁻¹ ([A] 10).
    pub convection_w_m2_k: f64,
    /// Paddlewheel heat input P_mix, W ([BM]).
    pub paddle_heat_w: f64,
}

impl Default for ThermalParams {
    fn default() -> Self {
        ThermalParams {
            model: TemperatureModel::Prescribed,
            water_density_kg_m3: 997.0,
            water_heat_capacity_j_kg_k: 4182.0,
            solar_absorptivity: 0.97,
            water_emissivity: 0.9875,
            liner_thickness_m: 0.002,
            liner_conductivity_w_m_k: 0.33,
            ground_depth_m: 2.3,
            ground_conductivity_w_m_k: 4.45,
            ground_temperature_c: 17.4,
            convection_w_m2_k: 10.0,
            paddle_heat_w: 3389.0,
        }
    }
}

/// Initial conditions (spec §12).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitialParams {
    /// Biomass X₀, g m⁻³ ([BM], [D] 500).
    pub biomass_g_m3: f64,
    /// Depth h₀, m ([BM], [D] 0.15).
    pub depth_m: f64,
    /// Alkalinity A₀ everywhere, eq m⁻³ ([A/D-fit] 11; [BM] 17; data gain allows 10–17).
    pub alkalinity_eq_m3: f64,
    /// pH₀ everywhere; C_T,0 follows from the charge balance, – ([D] 8.3).
    pub ph: f64,
    /// Dissolved O₂ DO₀, % of air saturation ([A] 90).
    pub do_percent: f64,
}

impl Default for InitialParams {
    fn default() -> Self {
        InitialParams {
            biomass_g_m3: 500.0,
            depth_m: 0.15,
            // [A/D-fit] 17 [BM] → 11: buffer capacity; 17 gave a +0.26…+0.41 replay pH bias (fitted to the open-loop replay of the four IFAPA days, see CALIBRATION.md;
            // §13a-2 allows 10–17).
            alkalinity_eq_m3: 11.0,
            ph: 8.3,
            do_percent: 90.0,
        }
    }
}

/// All plant-model parameters. `Default` is the spec's default set (§6) with the [A/D-fit]
/// calibration of CALIBRATION.md (A₀, A_in, C_T,in, α_N, μ_max, f_s, k_L a_CO2,ch).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantParams {
    /// Geometry (§1).
    pub geometry: GeometryParams,
    /// Circulation and compartments (§1, §4.4).
    pub transport: TransportParams,
    /// Chemistry (§4.1, §4.2).
    pub chem: ChemParams,
    /// Biology (§4.3).
    pub bio: BioParams,
    /// Gas transfer (§4.4, §4.5).
    pub gas: GasParams,
    /// Dilution medium (§4.7).
    pub dilution: DilutionParams,
    /// Evaporation (§4.7).
    pub evaporation: EvaporationParams,
    /// Culture temperature (§4.9).
    pub thermal: ThermalParams,
    /// Initial conditions (§12).
    pub initial: InitialParams,
}

impl PlantParams {
    /// A named preset (see [`PRESET_NAMES`]):
    /// - `default`: the spec's defaults (§6) with the [A/D-fit] calibration;
    /// - `geometric`: t_c = L_loop / v, sensor S2 in the last compartment (§1);
    /// - `benchmark`: [BM] van't Hoff constants, [BM] sump term, k_m = 0.01, y_CO2 = 3.9e-4;
    /// - `low-buffer`: A₀ = A_in = 3 eq m⁻³ (synthetic, limit-cycles the nominal PI, §13b);
    /// - `stationary`: α_N = 0 and A_in = A₀, so alkalinity does not drift (§4.7).
    pub fn preset(name: &str) -> Result<PlantParams, ParamsError> {
        let mut p = PlantParams::default();
        match name {
            "default" => {}
            "geometric" => {
                p.transport.circulation_time_s =
                    p.geometry.loop_length_m / p.transport.mean_velocity_m_s;
                p.transport.sensor_travel_time_s = p.transport.circulation_time_s;
            }
            "benchmark" => {
                p.chem.constants = ConstantSet::Benchmark;
                p.chem.y_co2_atm = 3.9e-4;
                p.gas.sump_model = SumpModel::Benchmark;
                p.evaporation.base_m_s = 0.01;
                p.evaporation.wind_coefficient = 0.0;
            }
            "low-buffer" => {
                p.initial.alkalinity_eq_m3 = 3.0;
                p.dilution.alkalinity_eq_m3 = 3.0;
            }
            "stationary" => {
                p.bio.alpha_n_eq_mol = 0.0;
                p.dilution.alkalinity_eq_m3 = p.initial.alkalinity_eq_m3;
            }
            _ => {
                return Err(ParamsError::UnknownPreset {
                    name: name.to_string(),
                })
            }
        }
        Ok(p)
    }

    /// Parses TOML over the defaults and validates. Missing keys keep their default.
    pub fn from_toml_str(text: &str) -> Result<PlantParams, ParamsError> {
        PlantParams::from_toml_str_over(text, &PlantParams::default())
    }

    /// Parses TOML over `base` (e.g. a preset) and validates. Unknown keys and values of the
    /// wrong type are all reported at once with their key paths, then range problems.
    pub fn from_toml_str_over(text: &str, base: &PlantParams) -> Result<PlantParams, ParamsError> {
        let user: toml::Table =
            toml::from_str(text).map_err(|e| ParamsError::Toml(e.to_string()))?;
        let mut merged =
            toml::Table::try_from(base).map_err(|e| ParamsError::Toml(e.to_string()))?;
        let mut issues = Vec::new();
        overlay(&mut merged, user, "", &mut issues);
        if !issues.is_empty() {
            return Err(ParamsError::Invalid(issues));
        }
        let params: PlantParams = merged
            .try_into()
            .map_err(|e: toml::de::Error| ParamsError::Toml(e.to_string()))?;
        params.validate()?;
        Ok(params)
    }

    /// Checks every value; returns all problems at once with their key paths.
    pub fn validate(&self) -> Result<(), ParamsError> {
        let mut c = Checker::default();
        let g = &self.geometry;
        c.positive_max("geometry.surface_area_m2", g.surface_area_m2, 1e5);
        c.positive_max("geometry.loop_length_m", g.loop_length_m, 1e4);
        c.positive_max("geometry.wall_height_m", g.wall_height_m, 5.0);
        c.positive_max("geometry.sump_volume_m3", g.sump_volume_m3, 100.0);
        c.positive_max("geometry.sump_area_m2", g.sump_area_m2, 100.0);
        c.range("geometry.min_depth_m", g.min_depth_m, 0.0, g.wall_height_m);
        let t = &self.transport;
        c.positive_max(
            "transport.circulation_time_s",
            t.circulation_time_s,
            86_400.0,
        );
        c.range(
            "transport.sensor_travel_time_s",
            t.sensor_travel_time_s,
            0.0,
            t.circulation_time_s,
        );
        if !(1..=10_000).contains(&t.compartments) {
            c.issue(
                "transport.compartments",
                format!("value {} must be in 1..=10000", t.compartments),
            );
        }
        c.positive_max("transport.mean_velocity_m_s", t.mean_velocity_m_s, 10.0);
        let ch = &self.chem;
        c.range("chem.pressure_atm", ch.pressure_atm, 0.5, 1.5);
        c.range("chem.y_co2_atm", ch.y_co2_atm, 0.0, 0.01);
        c.range("chem.constants_refresh_c", ch.constants_refresh_c, 0.0, 0.5);
        c.range(
            "chem.ionic_strength_mol_l",
            ch.ionic_strength_mol_l,
            0.0,
            0.5,
        );
        let v = &ch.benchmark;
        c.range("chem.benchmark.pk1", v.pk1, 5.0, 7.5);
        c.range("chem.benchmark.pk2", v.pk2, 9.0, 11.5);
        c.range("chem.benchmark.kw", v.kw, 1e-15, 1e-13);
        c.positive_max("chem.benchmark.kh_co2_mol_l_atm", v.kh_co2_mol_l_atm, 1.0);
        c.positive_max("chem.benchmark.kh_o2_mol_l_atm", v.kh_o2_mol_l_atm, 1.0);
        for (key, value) in [
            ("chem.benchmark.dh1_kj_mol", v.dh1_kj_mol),
            ("chem.benchmark.dh2_kj_mol", v.dh2_kj_mol),
            ("chem.benchmark.dhw_kj_mol", v.dhw_kj_mol),
            ("chem.benchmark.kh_co2_c_k", v.kh_co2_c_k),
            ("chem.benchmark.kh_o2_c_k", v.kh_o2_c_k),
        ] {
            c.range(key, value, -1e5, 1e5);
        }
        self.validate_bio(&mut c);
        self.validate_gas(&mut c);
        let d = &self.dilution;
        c.range("dilution.dic_mol_m3", d.dic_mol_m3, 0.0, 500.0);
        c.range(
            "dilution.alkalinity_eq_m3",
            d.alkalinity_eq_m3,
            -50.0,
            500.0,
        );
        c.range("dilution.temperature_c", d.temperature_c, 0.0, 50.0);
        c.range("dilution.biomass_g_m3", d.biomass_g_m3, 0.0, 1e4);
        c.range("evaporation.base_m_s", self.evaporation.base_m_s, 0.0, 0.1);
        c.range(
            "evaporation.wind_coefficient",
            self.evaporation.wind_coefficient,
            0.0,
            0.1,
        );
        let th = &self.thermal;
        for (key, value, hi) in [
            (
                "thermal.water_density_kg_m3",
                th.water_density_kg_m3,
                2000.0,
            ),
            (
                "thermal.water_heat_capacity_j_kg_k",
                th.water_heat_capacity_j_kg_k,
                10_000.0,
            ),
            ("thermal.liner_thickness_m", th.liner_thickness_m, 1.0),
            (
                "thermal.liner_conductivity_w_m_k",
                th.liner_conductivity_w_m_k,
                500.0,
            ),
            ("thermal.ground_depth_m", th.ground_depth_m, 100.0),
            (
                "thermal.ground_conductivity_w_m_k",
                th.ground_conductivity_w_m_k,
                100.0,
            ),
        ] {
            c.positive_max(key, value, hi);
        }
        c.range(
            "thermal.solar_absorptivity",
            th.solar_absorptivity,
            0.0,
            1.0,
        );
        c.range("thermal.water_emissivity", th.water_emissivity, 0.0, 1.0);
        c.range(
            "thermal.ground_temperature_c",
            th.ground_temperature_c,
            -20.0,
            50.0,
        );
        c.range(
            "thermal.convection_w_m2_k",
            th.convection_w_m2_k,
            0.0,
            1000.0,
        );
        c.range("thermal.paddle_heat_w", th.paddle_heat_w, 0.0, 1e6);
        let i = &self.initial;
        c.range("initial.biomass_g_m3", i.biomass_g_m3, 0.0, 1e4);
        if i.depth_m <= g.min_depth_m || i.depth_m > g.wall_height_m || !i.depth_m.is_finite() {
            c.issue(
                "initial.depth_m",
                format!("value {} must be above geometry.min_depth_m and at most geometry.wall_height_m", number(i.depth_m)),
            );
        }
        c.range("initial.alkalinity_eq_m3", i.alkalinity_eq_m3, -50.0, 500.0);
        c.range("initial.ph", i.ph, 4.0, 12.0);
        c.range("initial.do_percent", i.do_percent, 0.0, 500.0);
        c.finish()
    }

    fn validate_bio(&self, c: &mut Checker) {
        let b = &self.bio;
        c.range("bio.mu_max_s", b.mu_max_s, 0.0, 1e-4);
        c.positive_max("bio.extinction_m2_g", b.extinction_m2_g, 10.0);
        c.positive_max(
            "bio.light_half_saturation_umol_m2_s",
            b.light_half_saturation_umol_m2_s,
            5000.0,
        );
        c.range("bio.hill_exponent", b.hill_exponent, 0.1, 10.0);
        c.positive_max("bio.par_per_global_umol_j", b.par_per_global_umol_j, 10.0);
        c.ordered(
            "bio.temperature_opt_c",
            [
                b.temperature_min_c,
                b.temperature_opt_c,
                b.temperature_max_c,
            ],
            "bio.temperature_min_c < bio.temperature_opt_c < bio.temperature_max_c",
        );
        for (key, value) in [
            ("bio.temperature_min_c", b.temperature_min_c),
            ("bio.temperature_opt_c", b.temperature_opt_c),
            ("bio.temperature_max_c", b.temperature_max_c),
        ] {
            c.range(key, value, -20.0, 60.0);
        }
        for (key, value) in [
            ("bio.ph_min", b.ph_min),
            ("bio.ph_opt", b.ph_opt),
            ("bio.ph_max", b.ph_max),
        ] {
            c.range(key, value, 0.0, 14.0);
        }
        c.ordered(
            "bio.ph_opt",
            [b.ph_min, b.ph_opt, b.ph_max],
            "bio.ph_min < bio.ph_opt < bio.ph_max",
        );
        c.positive_max("bio.do_max_percent", b.do_max_percent, 2000.0);
        c.positive_max("bio.do_exponent", b.do_exponent, 10.0);
        c.range("bio.growth_yield", b.growth_yield, 0.0, 2.0);
        c.range(
            "bio.biomass_per_carbon_g_mol",
            b.biomass_per_carbon_g_mol,
            12.0,
            100.0,
        );
        c.range(
            "bio.photosynthetic_quotient",
            b.photosynthetic_quotient,
            0.5,
            2.0,
        );
        c.range("bio.maintenance_20_s", b.maintenance_20_s, 0.0, 1e-4);
        c.range("bio.maintenance_dark_s", b.maintenance_dark_s, 0.0, 1e-4);
        c.range("bio.q10", b.q10, 1.0, 5.0);
        c.range("bio.alpha_n_eq_mol", b.alpha_n_eq_mol, -1.0, 1.0);
    }

    fn validate_gas(&self, c: &mut Checker) {
        let g = &self.gas;
        c.range("gas.channel_kla_o2_s", g.channel_kla_o2_s, 0.0, 0.1);
        c.range("gas.channel_kla_co2_s", g.channel_kla_co2_s, 0.0, 0.1);
        c.positive_max("gas.reference_depth_m", g.reference_depth_m, 5.0);
        c.range("gas.kla_coefficient", g.kla_coefficient, 0.0, 100.0);
        c.range("gas.kla_exponent", g.kla_exponent, 0.1, 2.0);
        c.range("gas.kla_factor", g.kla_factor, 0.0, 10.0);
        c.range("gas.kla_ratio_co2_o2", g.kla_ratio_co2_o2, 0.1, 2.0);
        c.range("gas.pressure_factor", g.pressure_factor, 0.5, 2.0);
        c.positive_max("gas.min_gas_flow_l_min", g.min_gas_flow_l_min, 10.0);
        c.range(
            "gas.normal_temperature_c",
            g.normal_temperature_c,
            -10.0,
            40.0,
        );
        c.range(
            "gas.bm_kla_co2_coefficient",
            g.bm_kla_co2_coefficient,
            0.0,
            1000.0,
        );
        c.range("gas.bm_kla_co2_exponent", g.bm_kla_co2_exponent, 0.1, 3.0);
        c.range(
            "gas.bm_kla_o2_coefficient",
            g.bm_kla_o2_coefficient,
            0.0,
            1000.0,
        );
        c.range("gas.bm_kla_o2_exponent", g.bm_kla_o2_exponent, 0.1, 3.0);
        c.positive_max("gas.bm_sump_area_m2", g.bm_sump_area_m2, 100.0);
        c.range("gas.bm_strip_co2_by_air", g.bm_strip_co2_by_air, 0.0, 1.0);
        c.range("gas.bm_strip_o2_by_co2", g.bm_strip_o2_by_co2, 0.0, 1.0);
    }
}

/// A number as a message shows it: plain in [1e-4, 1e6), else in exponent form (1e300, not
/// three hundred digits).
pub fn number(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() || (1e-4..1e6).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Collects validation problems.
#[derive(Default)]
struct Checker {
    issues: Vec<ParamIssue>,
}

impl Checker {
    fn issue(&mut self, key: &str, message: String) {
        self.issues.push(ParamIssue {
            key: key.to_string(),
            message,
        });
    }
    fn positive_max(&mut self, key: &str, v: f64, hi: f64) {
        if !(v.is_finite() && v > 0.0 && v <= hi) {
            self.issue(
                key,
                format!("value {} must be in (0, {}]", number(v), number(hi)),
            );
        }
    }
    fn range(&mut self, key: &str, v: f64, lo: f64, hi: f64) {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            self.issue(
                key,
                format!(
                    "value {} must be in [{}, {}]",
                    number(v),
                    number(lo),
                    number(hi)
                ),
            );
        }
    }
    fn ordered(&mut self, key: &str, v: [f64; 3], rule: &str) {
        if !(v.iter().all(|x| x.is_finite()) && v[0] < v[1] && v[1] < v[2]) {
            self.issue(
                key,
                format!(
                    "values {}, {}, {} must satisfy {rule}",
                    number(v[0]),
                    number(v[1]),
                    number(v[2])
                ),
            );
        }
    }
    fn finish(self) -> Result<(), ParamsError> {
        if self.issues.is_empty() {
            Ok(())
        } else {
            Err(ParamsError::Invalid(self.issues))
        }
    }
}

/// Overlays `user` onto `base`, collecting unknown keys and type mismatches with their paths.
fn overlay(base: &mut toml::Table, user: toml::Table, prefix: &str, issues: &mut Vec<ParamIssue>) {
    for (key, value) in user {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        let Some(slot) = base.get_mut(&key) else {
            issues.push(ParamIssue {
                key: path,
                message: "unknown key".to_string(),
            });
            continue;
        };
        match (slot, value) {
            (toml::Value::Table(b), toml::Value::Table(u)) => overlay(b, u, &path, issues),
            (slot @ toml::Value::Float(_), toml::Value::Integer(i)) => {
                *slot = toml::Value::Float(i as f64)
            }
            (slot, value) => {
                if std::mem::discriminant(slot) == std::mem::discriminant(&value) {
                    *slot = value;
                } else {
                    issues.push(ParamIssue {
                        key: path,
                        message: format!(
                            "expected a {}, found a {} ({value})",
                            slot.type_str(),
                            value.type_str()
                        ),
                    });
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_presets_are_valid() {
        for name in PRESET_NAMES {
            let p = PlantParams::preset(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            p.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        assert!(matches!(
            PlantParams::preset("nope"),
            Err(ParamsError::UnknownPreset { .. })
        ));
    }

    #[test]
    fn presets_change_what_they_say() {
        let bm = PlantParams::preset("benchmark").unwrap_or_default();
        assert_eq!(bm.chem.constants, ConstantSet::Benchmark);
        assert_eq!(bm.gas.sump_model, SumpModel::Benchmark);
        assert_eq!(bm.evaporation.base_m_s, 0.01);
        let geo = PlantParams::preset("geometric").unwrap_or_default();
        assert!((geo.transport.circulation_time_s - 80.0 / 0.29).abs() < 1e-9);
        let st = PlantParams::preset("stationary").unwrap_or_default();
        assert_eq!(st.bio.alpha_n_eq_mol, 0.0);
        assert_eq!(st.dilution.alkalinity_eq_m3, st.initial.alkalinity_eq_m3);
    }

    #[test]
    fn toml_round_trip_and_partial_override() {
        let p = PlantParams::from_toml_str(
            "[transport]\ncompartments = 20\n[chem]\nconstants = \"benchmark\"\npressure_atm = 1\n",
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.transport.compartments, 20);
        assert_eq!(p.chem.constants, ConstantSet::Benchmark);
        assert_eq!(p.chem.pressure_atm, 1.0);
        assert_eq!(p.bio, BioParams::default());
        let text = toml::to_string(&p).unwrap_or_default();
        assert_eq!(PlantParams::from_toml_str(&text), Ok(p));
    }

    #[test]
    fn toml_reports_all_unknown_and_mistyped_keys() {
        let err = PlantParams::from_toml_str(
            "bogus = 1\n[chem]\nph = 8\npressure_atm = \"high\"\n[bio.x]\ny = 1\n",
        )
        .err();
        let Some(ParamsError::Invalid(issues)) = err else {
            panic!("expected Invalid, got {err:?}")
        };
        let keys: Vec<&str> = issues.iter().map(|i| i.key.as_str()).collect();
        for want in ["bogus", "chem.ph", "chem.pressure_atm", "bio.x"] {
            assert!(keys.contains(&want), "missing {want} in {keys:?}");
        }
    }

    #[test]
    fn validation_reports_all_bad_values_with_paths() {
        let text = "[transport]\ncompartments = 0\ncirculation_time_s = -1\n[bio]\nph_opt = 11.0\n[initial]\ndepth_m = 0.5\n";
        let Err(ParamsError::Invalid(issues)) = PlantParams::from_toml_str(text) else {
            panic!("expected errors")
        };
        let keys: Vec<&str> = issues.iter().map(|i| i.key.as_str()).collect();
        for want in [
            "transport.compartments",
            "transport.circulation_time_s",
            "bio.ph_opt",
            "initial.depth_m",
        ] {
            assert!(keys.contains(&want), "missing {want} in {keys:?}");
        }
        let msg = ParamsError::Invalid(issues).to_string();
        assert!(
            msg.contains("parameter transport.compartments: value 0"),
            "{msg}"
        );
    }

    #[test]
    fn bad_enum_value_is_rejected() {
        assert!(matches!(
            PlantParams::from_toml_str("[gas]\nsump_model = \"magic\"\n"),
            Err(ParamsError::Toml(_))
        ));
    }

    /// Every numeric leaf of the defaults, with its key path.
    fn numeric_leaves(table: &toml::Table, prefix: &str, out: &mut Vec<(String, toml::Value)>) {
        for (key, value) in table {
            let path = if prefix.is_empty() {
                key.clone()
            } else {
                format!("{prefix}.{key}")
            };
            match value {
                toml::Value::Table(t) => numeric_leaves(t, &path, out),
                toml::Value::Float(_) | toml::Value::Integer(_) => out.push((path, value.clone())),
                _ => {}
            }
        }
    }

    fn toml_setting(path: &str, value: &str) -> String {
        let (table, key) = path.rsplit_once('.').unwrap_or(("", path));
        format!("[{table}]\n{key} = {value}\n")
    }

    #[test]
    fn every_parameter_has_a_physical_range_checked_at_load() {
        let defaults = toml::Table::try_from(PlantParams::default()).unwrap_or_default();
        let mut leaves = Vec::new();
        numeric_leaves(&defaults, "", &mut leaves);
        assert!(leaves.len() > 80, "{}", leaves.len());
        for (path, value) in leaves {
            // An integer (a count) cannot be negative: its type refuses it before the range.
            let bads: &[&str] = if matches!(value, toml::Value::Integer(_)) {
                &["1000000000"]
            } else {
                &["1e300", "-1e300"]
            };
            for &bad in bads {
                let text = toml_setting(&path, bad);
                let err = PlantParams::from_toml_str(&text).err();
                let Some(ParamsError::Invalid(issues)) = &err else {
                    panic!("{path} = {bad}: expected a range error, got {err:?}")
                };
                assert!(
                    issues.iter().any(|i| i.key == path
                        && i.message.contains(&format!(
                            "value {}",
                            if bads.len() == 1 {
                                bad.to_string()
                            } else {
                                number(bad.parse::<f64>().unwrap_or(0.0))
                            }
                        ))),
                    "{path} = {bad}: {issues:?}"
                );
            }
        }
        let message = PlantParams::from_toml_str("[bio]\nmu_max_s = 1e300\n")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert_eq!(
            message,
            "invalid plant parameters: parameter bio.mu_max_s: value 1e300 must be in [0, 0.0001]"
        );
    }
}

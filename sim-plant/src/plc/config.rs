//! `PlcConfig`: every PLC setting (§11) with its default, loadable from TOML (`[plc]` tables with
//! per-field defaults, unknown keys rejected), validated with all problems reported at once.

use serde::{Deserialize, Serialize};

use super::PlcError;

/// Who drives the CO2 valve.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Co2Mode {
    /// The remote setpoint (the controller), with the local PI taking over while the heartbeat
    /// is stale (fallback).
    Remote,
    /// The local PI always (the `simulate --controller pi` case).
    Local,
    /// CO2 always off (open loop).
    Off,
}

/// Where the local PI takes its pH from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PhInput {
    /// The last 1 s sample of pH at S2.
    Last,
    /// The mean of the good 1 s samples since the previous PI sample.
    Mean,
}

/// Air behaviour at night (G below the daylight threshold).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NightAir {
    /// Air off at night (default).
    Off,
    /// Air on continuously at night (seen in the data).
    Continuous,
}

/// The harvest pattern (§11.4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HarvestMode {
    /// No harvest.
    None,
    /// At a fixed hour, pulses of a fixed depth drop, each refilled, until a daily fraction is out.
    DataLike,
    /// A random start, fraction and skipped days, drawn once per day from the events stream.
    Random,
    /// One 20 % depth drop at 09:00 on odd days of the year, 12:00 on even days, then refill.
    Benchmark,
}

/// The local PI (nominal controller of the paper).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PiConfig {
    /// Proportional gain, L/min per pH (negative: more CO2 lowers pH).
    pub kp_l_min_per_ph: f64,
    /// Integral time, s.
    pub ti_s: f64,
    /// Sampling period, s.
    pub ts_s: f64,
    /// Output lower limit, L/min.
    pub u_min_l_min: f64,
    /// Output upper limit, L/min (the integrator is clamped to the same range).
    pub u_max_l_min: f64,
    /// pH input: last sample or mean over the sampling period.
    pub ph_input: PhInput,
}

impl Default for PiConfig {
    fn default() -> Self {
        PiConfig {
            kp_l_min_per_ph: -32.0,
            ti_s: 1200.0,
            ts_s: 10.0,
            u_min_l_min: 0.0,
            u_max_l_min: 10.0,
            ph_input: PhInput::Last,
        }
    }
}

/// The activation latch of the pH loop.
///
/// Rule (evaluated at every PI sample, on the measured G and pH at S2): an inactive loop becomes
/// active when G > `g_on_w_m2` and pH > setpoint and it has been inactive for at least
/// `min_off_s`; an active loop resets (u = 0, integrator = 0) once G has stayed below
/// `g_off_w_m2` for at least `off_delay_s` (0: at the first sample with G < `g_off_w_m2`).
/// A bad-quality or non-finite G or pH leaves the latch as it is. Defaults = the paper's rule
/// (on: G > 100 and pH > 8; off: G < 100).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActivationConfig {
    /// Irradiance above which the loop may activate, W/m².
    pub g_on_w_m2: f64,
    /// Irradiance below which the loop resets, W/m² (≤ `g_on_w_m2`).
    pub g_off_w_m2: f64,
    /// How long G must stay below `g_off_w_m2` before the reset, s.
    pub off_delay_s: f64,
    /// Minimum time inactive before a new activation, s.
    pub min_off_s: f64,
}

impl Default for ActivationConfig {
    fn default() -> Self {
        ActivationConfig {
            g_on_w_m2: 100.0,
            g_off_w_m2: 100.0,
            off_delay_s: 0.0,
            min_off_s: 0.0,
        }
    }
}

/// DO/air on/off loop (§11.2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AirConfig {
    /// Air on when DO at S2 exceeds this, % sat.
    pub do_on_percent: f64,
    /// Air off when DO at S2 falls below this, % sat.
    pub do_off_percent: f64,
    /// Minimum on time, s.
    pub min_on_s: f64,
    /// Minimum off time, s.
    pub min_off_s: f64,
    /// The hysteresis loop runs while measured G exceeds this, W/m².
    pub daylight_g_w_m2: f64,
    /// Behaviour at night.
    pub night: NightAir,
}

impl Default for AirConfig {
    fn default() -> Self {
        AirConfig {
            do_on_percent: 200.0,
            do_off_percent: 180.0,
            min_on_s: 60.0,
            min_off_s: 60.0,
            daylight_g_w_m2: 50.0,
            night: NightAir::Off,
        }
    }
}

impl AirConfig {
    /// The benchmark's baseline: 150 % ± 5 % (use with 500 L/min air in the actuator config).
    pub fn benchmark() -> AirConfig {
        AirConfig {
            do_on_percent: 155.0,
            do_off_percent: 145.0,
            ..AirConfig::default()
        }
    }
}

/// Level / evaporation make-up (§11.3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LevelConfig {
    /// Depth setpoint, m.
    pub setpoint_m: f64,
    /// Dilution on below setpoint − this, m.
    pub low_band_m: f64,
    /// Dilution off above setpoint + this, m (also the end of a harvest refill).
    pub high_band_m: f64,
    /// Minimum on/off time of the pumps, s.
    pub pump_min_time_s: f64,
}

impl Default for LevelConfig {
    fn default() -> Self {
        LevelConfig {
            setpoint_m: 0.150,
            low_band_m: 0.0012,
            high_band_m: 0.0005,
            pump_min_time_s: 60.0,
        }
    }
}

/// Harvest presets (§11.4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HarvestConfig {
    /// Which pattern runs. The simulation sets it from the scenario unless a config overrides.
    pub mode: HarvestMode,
    /// Data-like: start hour, local.
    pub data_like_start_hour: f64,
    /// Data-like and random: depth drop of one harvest pulse, m.
    pub pulse_drop_m: f64,
    /// Data-like: fraction of the volume removed per day.
    pub data_like_fraction: f64,
    /// Random: earliest start hour.
    pub random_start_min_hour: f64,
    /// Random: latest start hour.
    pub random_start_max_hour: f64,
    /// Random: smallest daily fraction.
    pub random_fraction_min: f64,
    /// Random: largest daily fraction.
    pub random_fraction_max: f64,
    /// Random: probability of a day without harvest.
    pub random_skip_probability: f64,
    /// Benchmark: fraction of the depth removed in one pulse.
    pub benchmark_fraction: f64,
    /// Benchmark: start hour on odd days of the year.
    pub benchmark_odd_day_hour: f64,
    /// Benchmark: start hour on even days of the year.
    pub benchmark_even_day_hour: f64,
}

impl Default for HarvestConfig {
    fn default() -> Self {
        HarvestConfig {
            mode: HarvestMode::None,
            data_like_start_hour: 11.0,
            pulse_drop_m: 0.004,
            data_like_fraction: 0.10,
            random_start_min_hour: 9.0,
            random_start_max_hour: 13.0,
            random_fraction_min: 0.05,
            random_fraction_max: 0.25,
            random_skip_probability: 0.3,
            benchmark_fraction: 0.20,
            benchmark_odd_day_hour: 9.0,
            benchmark_even_day_hour: 12.0,
        }
    }
}

/// Interlocks (§11.6).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InterlockConfig {
    /// CO2 forced off while measured pH at S1 is below this.
    pub co2_off_ph_s1_below: f64,
    /// CO2 forced off while measured depth is below this, m.
    pub co2_off_depth_below_m: f64,
    /// Air forced on while measured DO at S2 is above this, % sat.
    pub air_on_do_above_percent: f64,
}

impl Default for InterlockConfig {
    fn default() -> Self {
        InterlockConfig {
            co2_off_ph_s1_below: 6.5,
            co2_off_depth_below_m: 0.10,
            air_on_do_above_percent: 300.0,
        }
    }
}

/// Every PLC setting.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlcConfig {
    /// pH setpoint of the local PI and of the activation rule.
    pub ph_setpoint: f64,
    /// Who drives the CO2 valve.
    pub co2_mode: Co2Mode,
    /// The local PI takes over when the heartbeat input has not changed for this long, s
    /// (default 25: within three 10 s sampling periods of the loss of the controller, counting
    /// the PLC's 1 s scan and a loss just after a heartbeat).
    pub heartbeat_timeout_s: f64,
    /// Local PI.
    pub pi: PiConfig,
    /// Activation latch.
    pub activation: ActivationConfig,
    /// DO/air loop.
    pub air: AirConfig,
    /// Level make-up.
    pub level: LevelConfig,
    /// Harvest presets.
    pub harvest: HarvestConfig,
    /// Interlocks.
    pub interlocks: InterlockConfig,
}

impl Default for PlcConfig {
    fn default() -> Self {
        PlcConfig {
            ph_setpoint: 8.0,
            co2_mode: Co2Mode::Remote,
            heartbeat_timeout_s: 25.0,
            pi: PiConfig::default(),
            activation: ActivationConfig::default(),
            air: AirConfig::default(),
            level: LevelConfig::default(),
            harvest: HarvestConfig::default(),
            interlocks: InterlockConfig::default(),
        }
    }
}

impl PlcConfig {
    /// Parses a TOML document holding PLC settings (every key optional) and validates it.
    pub fn from_toml_str(text: &str) -> Result<PlcConfig, PlcError> {
        let config: PlcConfig =
            toml::from_str(text).map_err(|e| PlcError::Toml(e.message().to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Checks ranges and orderings; reports every problem at once.
    pub fn validate(&self) -> Result<(), PlcError> {
        let h = &self.harvest;
        let checks: Vec<(&'static str, f64, bool, &'static str)> = vec![
            (
                "ph_setpoint",
                self.ph_setpoint,
                (4.0..=11.0).contains(&self.ph_setpoint),
                "must be in [4, 11]",
            ),
            (
                "heartbeat_timeout_s",
                self.heartbeat_timeout_s,
                self.heartbeat_timeout_s > 0.0,
                "must be positive",
            ),
            ("pi.kp_l_min_per_ph", self.pi.kp_l_min_per_ph, true, ""),
            (
                "pi.ti_s",
                self.pi.ti_s,
                self.pi.ti_s > 0.0,
                "must be positive",
            ),
            (
                "pi.ts_s",
                self.pi.ts_s,
                self.pi.ts_s >= 1.0,
                "must be at least 1",
            ),
            (
                "pi.u_min_l_min",
                self.pi.u_min_l_min,
                self.pi.u_min_l_min >= 0.0,
                "must be >= 0",
            ),
            (
                "pi.u_max_l_min",
                self.pi.u_max_l_min,
                self.pi.u_max_l_min > self.pi.u_min_l_min,
                "must exceed pi.u_min_l_min",
            ),
            (
                "activation.g_on_w_m2",
                self.activation.g_on_w_m2,
                self.activation.g_on_w_m2 >= 0.0,
                "must be >= 0",
            ),
            (
                "activation.g_off_w_m2",
                self.activation.g_off_w_m2,
                (0.0..=self.activation.g_on_w_m2).contains(&self.activation.g_off_w_m2),
                "must be in [0, activation.g_on_w_m2]",
            ),
            (
                "activation.off_delay_s",
                self.activation.off_delay_s,
                self.activation.off_delay_s >= 0.0,
                "must be >= 0",
            ),
            (
                "activation.min_off_s",
                self.activation.min_off_s,
                self.activation.min_off_s >= 0.0,
                "must be >= 0",
            ),
            (
                "air.do_off_percent",
                self.air.do_off_percent,
                self.air.do_off_percent < self.air.do_on_percent,
                "must be below air.do_on_percent",
            ),
            (
                "air.min_on_s",
                self.air.min_on_s,
                self.air.min_on_s >= 0.0,
                "must be >= 0",
            ),
            (
                "air.min_off_s",
                self.air.min_off_s,
                self.air.min_off_s >= 0.0,
                "must be >= 0",
            ),
            (
                "air.daylight_g_w_m2",
                self.air.daylight_g_w_m2,
                self.air.daylight_g_w_m2 >= 0.0,
                "must be >= 0",
            ),
            (
                "level.setpoint_m",
                self.level.setpoint_m,
                (0.05..=0.30).contains(&self.level.setpoint_m),
                "must be in [0.05, 0.30]",
            ),
            (
                "level.low_band_m",
                self.level.low_band_m,
                self.level.low_band_m >= 0.0,
                "must be >= 0",
            ),
            (
                "level.high_band_m",
                self.level.high_band_m,
                self.level.high_band_m >= 0.0,
                "must be >= 0",
            ),
            (
                "level.pump_min_time_s",
                self.level.pump_min_time_s,
                self.level.pump_min_time_s >= 0.0,
                "must be >= 0",
            ),
            (
                "harvest.data_like_start_hour",
                h.data_like_start_hour,
                (0.0..24.0).contains(&h.data_like_start_hour),
                "must be in [0, 24)",
            ),
            (
                "harvest.pulse_drop_m",
                h.pulse_drop_m,
                h.pulse_drop_m > 0.0 && h.pulse_drop_m < 0.1,
                "must be in (0, 0.1)",
            ),
            (
                "harvest.data_like_fraction",
                h.data_like_fraction,
                (0.0..0.5).contains(&h.data_like_fraction),
                "must be in [0, 0.5)",
            ),
            (
                "harvest.random_start_min_hour",
                h.random_start_min_hour,
                (0.0..24.0).contains(&h.random_start_min_hour),
                "must be in [0, 24)",
            ),
            (
                "harvest.random_start_max_hour",
                h.random_start_max_hour,
                (h.random_start_min_hour..24.0).contains(&h.random_start_max_hour),
                "must be in [harvest.random_start_min_hour, 24)",
            ),
            (
                "harvest.random_fraction_min",
                h.random_fraction_min,
                (0.0..0.5).contains(&h.random_fraction_min),
                "must be in [0, 0.5)",
            ),
            (
                "harvest.random_fraction_max",
                h.random_fraction_max,
                (h.random_fraction_min..0.5).contains(&h.random_fraction_max),
                "must be in [harvest.random_fraction_min, 0.5)",
            ),
            (
                "harvest.random_skip_probability",
                h.random_skip_probability,
                (0.0..=1.0).contains(&h.random_skip_probability),
                "must be in [0, 1]",
            ),
            (
                "harvest.benchmark_fraction",
                h.benchmark_fraction,
                (0.0..0.5).contains(&h.benchmark_fraction),
                "must be in [0, 0.5)",
            ),
            (
                "harvest.benchmark_odd_day_hour",
                h.benchmark_odd_day_hour,
                (0.0..24.0).contains(&h.benchmark_odd_day_hour),
                "must be in [0, 24)",
            ),
            (
                "harvest.benchmark_even_day_hour",
                h.benchmark_even_day_hour,
                (0.0..24.0).contains(&h.benchmark_even_day_hour),
                "must be in [0, 24)",
            ),
            (
                "interlocks.co2_off_ph_s1_below",
                self.interlocks.co2_off_ph_s1_below,
                true,
                "",
            ),
            (
                "interlocks.co2_off_depth_below_m",
                self.interlocks.co2_off_depth_below_m,
                true,
                "",
            ),
            (
                "interlocks.air_on_do_above_percent",
                self.interlocks.air_on_do_above_percent,
                true,
                "",
            ),
        ];
        let problems: Vec<String> = checks
            .into_iter()
            .filter_map(|(key, value, ok, reason)| {
                if !value.is_finite() {
                    Some(format!("parameter plc.{key}: value {value} must be finite"))
                } else if !ok {
                    Some(format!("parameter plc.{key}: value {value} {reason}"))
                } else {
                    None
                }
            })
            .collect();
        if problems.is_empty() {
            Ok(())
        } else {
            Err(PlcError::Invalid(problems))
        }
    }
}

//! The `--params FILE.toml` file of the command line: plant parameters at the top level (as
//! `PlantParams::from_toml_str` reads them), plus optional `[plc]`, `[sensors]` and `[actuators]`
//! tables for the PLC, instrument and actuator settings. Every problem names the file and key.

use std::path::Path;

use crate::actuators::ActuatorConfig;
use crate::params::PlantParams;
use crate::plc::PlcConfig;
use crate::sensors::SensorConfig;

/// Errors of reading a settings file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// The file cannot be read.
    #[error("file {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        message: String,
    },
    /// The contents are invalid.
    #[error("file {path}: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// Every problem, with key paths.
        message: String,
    },
}

/// Everything a settings file can set.
#[derive(Clone, Debug, Default)]
pub struct Settings {
    /// Plant model parameters.
    pub params: PlantParams,
    /// PLC settings.
    pub plc: PlcConfig,
    /// Instruments.
    pub sensors: SensorConfig,
    /// Actuators.
    pub actuators: ActuatorConfig,
}

impl Settings {
    /// `config` with these settings' parameters, PLC, instruments and actuators.
    pub fn apply_to(&self, config: &mut crate::sim::SimConfig) {
        config.params = self.params.clone();
        config.plc = self.plc;
        config.sensors = self.sensors;
        config.actuators = self.actuators;
    }

    /// Parses settings from TOML text (`origin` names it in errors).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Settings, ConfigFileError> {
        let invalid = |message: String| ConfigFileError::Invalid {
            path: origin.to_string(),
            message,
        };
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| invalid(e.message().to_string()))?;
        let plc = match table.remove("plc") {
            Some(value) => {
                let text = toml::to_string(&value).map_err(|e| invalid(e.to_string()))?;
                PlcConfig::from_toml_str(&text).map_err(|e| invalid(e.to_string()))?
            }
            None => PlcConfig::default(),
        };
        let sensors = section(&mut table, "sensors", SensorConfig::validate).map_err(invalid)?;
        let actuators =
            section(&mut table, "actuators", ActuatorConfig::validate).map_err(invalid)?;
        let rest = toml::to_string(&table).map_err(|e| invalid(e.to_string()))?;
        let params = PlantParams::from_toml_str(&rest).map_err(|e| invalid(e.to_string()))?;
        Ok(Settings {
            params,
            plc,
            sensors,
            actuators,
        })
    }

    /// Reads settings from a file.
    pub fn from_path(path: &Path) -> Result<Settings, ConfigFileError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigFileError::Io {
            path: origin.clone(),
            message: e.to_string(),
        })?;
        Settings::from_toml_str(&text, &origin)
    }
}

/// The table `key` of `table` (removed from it) over `T::default()`, validated: a key absent
/// at any depth keeps its default (`[sensors.ph_s1]` with `noise_sd` alone keeps the pH probe's
/// lag, range and the rest), an unknown one is refused. The error is the message of every
/// problem, with the table name.
fn section<T, E>(
    table: &mut toml::Table,
    key: &str,
    validate: impl Fn(&T) -> Result<(), Vec<E>>,
) -> Result<T, String>
where
    T: serde::de::DeserializeOwned + serde::Serialize + Default,
    E: std::fmt::Display,
{
    let Some(value) = table.remove(key) else {
        return Ok(T::default());
    };
    let mut merged = toml::Value::try_from(T::default())
        .map_err(|e| format!("{key}: the defaults as TOML: {e}"))?;
    merge_over(&mut merged, value);
    let section: T = serde_path_to_error::deserialize(merged).map_err(
        |e: serde_path_to_error::Error<toml::de::Error>| match e.path().to_string().as_str() {
            "." => format!("{key}: {}", e.inner().message()),
            path => format!("{key}.{path}: {}", e.inner().message()),
        },
    )?;
    validate(&section).map_err(|errors| {
        errors
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("; ")
    })?;
    Ok(section)
}

/// `given` over `base`: tables merge key by key at every depth, any other value replaces.
fn merge_over(base: &mut toml::Value, given: toml::Value) {
    match (base, given) {
        (toml::Value::Table(base), toml::Value::Table(given)) => {
            for (k, v) in given {
                match base.get_mut(&k) {
                    Some(b) => merge_over(b, v),
                    None => {
                        base.insert(k, v);
                    }
                }
            }
        }
        (base, given) => *base = given,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_plant_plc_sensor_and_actuator_tables() {
        let settings = Settings::from_toml_str(
            "[initial]\nalkalinity_eq_m3 = 12.0\n[plc]\nheartbeat_timeout_s = 50.0\n[actuators]\nair_on_flow_l_min = 500.0\n",
            "test.toml",
        )
        .expect("valid");
        assert_eq!(settings.params.initial.alkalinity_eq_m3, 12.0);
        assert_eq!(settings.plc.heartbeat_timeout_s, 50.0);
        assert_eq!(settings.actuators.air_on_flow_l_min, 500.0);
        assert_eq!(settings.sensors, SensorConfig::default());
    }

    #[test]
    fn a_partial_instrument_table_keeps_that_instruments_other_defaults() {
        let settings = Settings::from_toml_str(
            "[sensors.ph_s1]\nnoise_sd = 0.02\n[sensors.do_s2]\ngain = 0.9\n",
            "test.toml",
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let defaults = SensorConfig::default();
        let mut expected = defaults;
        expected.ph_s1.noise_sd = 0.02;
        expected.do_s2.gain = 0.9;
        assert_eq!(settings.sensors, expected);
        assert_eq!(settings.sensors.ph_s1.lag_s, defaults.ph_s1.lag_s);
        // Unknown keys are still refused at any depth, and values still checked.
        for (text, needle) in [
            ("[sensors.ph_s1]\nnoise = 0.02\n", "unknown field `noise`"),
            ("[sensors.ph_s1]\nlag_s = -3.0\n", "lag_s"),
            (
                "[sensors.ph_s1]\nlag_s = \"slow\"\n",
                "sensors.ph_s1.lag_s: invalid type: string \"slow\"",
            ),
        ] {
            let message = match Settings::from_toml_str(text, "test.toml") {
                Ok(_) => format!("{text:?} was accepted"),
                Err(e) => e.to_string(),
            };
            assert!(message.contains(needle), "{text:?}: {message}");
        }
    }

    #[test]
    fn errors_name_file_key_and_value() {
        let cases = [
            ("[plc]\nheartbeat_timeout_s = -2.0\n", "heartbeat_timeout_s"),
            ("[actuators]\nco2_lag_s = -1.0\n", "co2_lag_s"),
            (
                "[sensors]\nph_s9 = 1\n",
                "sensors.ph_s9: unknown field `ph_s9`",
            ),
            ("[transport]\ncompartments = 0\n", "transport.compartments"),
            ("[nonsense]\nx = 1\n", "nonsense"),
            ("this is not toml", "test.toml"),
        ];
        for (text, needle) in cases {
            let message = match Settings::from_toml_str(text, "test.toml") {
                Ok(_) => format!("{text:?} was accepted"),
                Err(e) => e.to_string(),
            };
            assert!(message.starts_with("file test.toml: "), "{message}");
            assert!(message.contains(needle), "{text:?}: {message}");
        }
    }

    #[test]
    fn missing_file_is_named() {
        let message = Settings::from_path(Path::new("/nonexistent/p.toml"))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            message.starts_with("file /nonexistent/p.toml: "),
            "{message}"
        );
    }
}

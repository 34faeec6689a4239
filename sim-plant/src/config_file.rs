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

/// The table `key` of `table` (removed from it) as a `T`, validated; `T::default()` when absent.
/// The error is the message of every problem, with the table name.
fn section<T, E>(
    table: &mut toml::Table,
    key: &str,
    validate: impl Fn(&T) -> Result<(), Vec<E>>,
) -> Result<T, String>
where
    T: serde::de::DeserializeOwned + Default,
    E: std::fmt::Display,
{
    let Some(value) = table.remove(key) else {
        return Ok(T::default());
    };
    let section: T = value
        .try_into()
        .map_err(|e: toml::de::Error| format!("{key}: {}", e.message()))?;
    validate(&section).map_err(|errors| {
        errors
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("; ")
    })?;
    Ok(section)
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
    fn errors_name_file_key_and_value() {
        let cases = [
            ("[plc]\nheartbeat_timeout_s = -2.0\n", "heartbeat_timeout_s"),
            ("[actuators]\nco2_lag_s = -1.0\n", "co2_lag_s"),
            ("[sensors]\nph_s9 = 1\n", "sensors: unknown field `ph_s9`"),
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

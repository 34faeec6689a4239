//! The plants a study runs on: the nominal calibrated plant, the documented variants of
//! sim-plant (`sim_plant::variants`) and any settings file (`--plant FILE`). A plant carries
//! its settings' text, so a study plan is self-contained: a cell run on another machine builds
//! the same plant without the file.

use std::path::Path;

use serde::{Deserialize, Serialize};
use sim_plant::config_file::Settings;
use sim_plant::scenario::Scenario;
use sim_plant::sim::SimConfig;

use crate::study::StudyError;

/// The variants the test split's default ensemble adds to the nominal plant: the ends of the
/// buffer-capacity range (the process gain), the dense culture (the load), the slow
/// circulation (the dead time). Chosen by what each changes in the loop, before any study ran
/// on them; every variant runs with `--plant-variant NAME` (or `--plant FILE`).
pub const STUDY_VARIANTS: [&str; 4] = [
    "alkalinity-5",
    "alkalinity-17",
    "biomass-1.0",
    "circulation-slow",
];

/// One plant of a study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plant {
    /// Its name in tables (`nominal`, the variant's name, the file's stem).
    pub name: String,
    /// Where it came from (`built-in`, `variant`, or the file's path).
    pub origin: String,
    /// Its settings file's text (empty: the calibrated defaults).
    pub settings_toml: String,
}

impl Plant {
    /// The calibrated defaults.
    pub fn nominal() -> Plant {
        Plant {
            name: "nominal".into(),
            origin: "built-in".into(),
            settings_toml: String::new(),
        }
    }

    /// The documented variant `name` of sim-plant.
    pub fn variant(name: &str) -> Result<Plant, StudyError> {
        let text = sim_plant::variants::text(name).ok_or_else(|| StudyError::Plant {
            name: name.to_owned(),
            message: format!(
                "no such plant variant (known: {})",
                sim_plant::variants::names().join(", ")
            ),
        })?;
        let plant = Plant {
            name: name.to_owned(),
            origin: "variant".into(),
            settings_toml: text.to_owned(),
        };
        plant.settings()?;
        Ok(plant)
    }

    /// A sim-plant settings file (plant parameters, optional `[plc]`, `[sensors]`,
    /// `[actuators]`), named by its stem.
    pub fn from_file(path: &Path) -> Result<Plant, StudyError> {
        let text = std::fs::read_to_string(path).map_err(|e| StudyError::Plant {
            name: path.display().to_string(),
            message: e.to_string(),
        })?;
        let plant = Plant {
            name: path.file_stem().map_or_else(
                || path.display().to_string(),
                |s| s.to_string_lossy().into_owned(),
            ),
            origin: path.display().to_string(),
            settings_toml: text,
        };
        plant.settings()?;
        Ok(plant)
    }

    /// Its settings, validated.
    pub fn settings(&self) -> Result<Settings, StudyError> {
        if self.settings_toml.is_empty() {
            return Ok(Settings::default());
        }
        Settings::from_toml_str(&self.settings_toml, &self.origin).map_err(|e| StudyError::Plant {
            name: self.name.clone(),
            message: e.to_string(),
        })
    }

    /// The simulation of `scenario` on this plant with `seed`.
    pub fn sim_config(&self, scenario: &str, seed: u64) -> Result<SimConfig, StudyError> {
        let scenario_value = Scenario::by_name(scenario).map_err(|e| StudyError::Scenario {
            name: scenario.to_owned(),
            message: e.to_string(),
        })?;
        let mut config = SimConfig::new(scenario_value, Default::default());
        self.settings()?.apply_to(&mut config);
        config.seed = seed;
        Ok(config)
    }
}

/// The ensemble of a split: the nominal plant, and for the test split the variants of
/// [`STUDY_VARIANTS`].
pub fn default_ensemble(split: crate::study::protocol::Split) -> Result<Vec<Plant>, StudyError> {
    let mut plants = vec![Plant::nominal()];
    if split == crate::study::protocol::Split::Test {
        for name in STUDY_VARIANTS {
            plants.push(Plant::variant(name)?);
        }
    }
    Ok(plants)
}

/// Refuses two plants of one name (their rows would merge in the tables).
pub fn require_distinct(plants: &[Plant]) -> Result<(), StudyError> {
    for (k, p) in plants.iter().enumerate() {
        if plants[..k].iter().any(|q| q.name == p.name) {
            return Err(StudyError::Plant {
                name: p.name.clone(),
                message: format!(
                    "given twice (from {}): each plant needs its own name",
                    p.origin
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plants_from_variants_and_files_build_their_simulation() {
        let nominal = Plant::nominal()
            .sim_config("april-15", 3)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(nominal.seed, 3);
        let low = Plant::variant("alkalinity-5").unwrap_or_else(|e| panic!("{e}"));
        let config = low
            .sim_config("april-15", 3)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(config.params.initial.alkalinity_eq_m3, 5.0);
        assert_ne!(nominal.params, config.params);
        let noisy = Plant::variant("probe-noise").unwrap_or_else(|e| panic!("{e}"));
        let config = noisy
            .sim_config("april-15", 1)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(config.sensors.ph_s2.noise_sd, 0.01);
        let e = Plant::variant("mars").unwrap_err().to_string();
        assert!(e.contains("mars") && e.contains("alkalinity-5"), "{e}");

        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("site-b.toml");
        std::fs::write(&path, "[initial]\nalkalinity_eq_m3 = 9.0\n").unwrap_or_default();
        let file = Plant::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(file.name, "site-b");
        let config = file
            .sim_config("april-15", 1)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(config.params.initial.alkalinity_eq_m3, 9.0);
        std::fs::write(&path, "[initial]\nbiomass_g_m3 = -9.0\n").unwrap_or_default();
        let e = Plant::from_file(&path).unwrap_err().to_string();
        assert!(
            e.contains("site-b") && e.contains("initial.biomass_g_m3"),
            "{e}"
        );
        let e = require_distinct(&[file.clone(), file])
            .unwrap_err()
            .to_string();
        assert!(e.contains("given twice"), "{e}");
    }

    #[test]
    fn the_test_ensemble_is_the_nominal_plant_and_the_study_variants() {
        use crate::study::protocol::Split;
        let names = |s| -> Vec<String> {
            default_ensemble(s)
                .unwrap_or_default()
                .into_iter()
                .map(|p| p.name)
                .collect()
        };
        assert_eq!(names(Split::Development), vec!["nominal"]);
        assert_eq!(
            names(Split::Test),
            vec![
                "nominal",
                "alkalinity-5",
                "alkalinity-17",
                "biomass-1.0",
                "circulation-slow"
            ]
        );
    }
}

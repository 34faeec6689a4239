//! The documented plant variants of `params/variants/` (plausible plants around the calibrated
//! defaults: buffer capacity, biomass, sump transfer, circulation and probe path, probe noise),
//! built into the library so that a study or a test finds them from any directory. Each is a
//! settings file ([`Settings`]); `params/variants/README.md` says what each changes and shows
//! that the PLC's PI holds every one.

use crate::config_file::{ConfigFileError, Settings};

/// Every variant: its name (the file's stem) and its text.
pub const VARIANTS: [(&str, &str); 9] = [
    (
        "alkalinity-5",
        include_str!("../params/variants/alkalinity-5.toml"),
    ),
    (
        "alkalinity-17",
        include_str!("../params/variants/alkalinity-17.toml"),
    ),
    (
        "biomass-0.3",
        include_str!("../params/variants/biomass-0.3.toml"),
    ),
    (
        "biomass-1.0",
        include_str!("../params/variants/biomass-1.0.toml"),
    ),
    (
        "sump-kla-0.5",
        include_str!("../params/variants/sump-kla-0.5.toml"),
    ),
    (
        "sump-kla-1.5",
        include_str!("../params/variants/sump-kla-1.5.toml"),
    ),
    (
        "circulation-slow",
        include_str!("../params/variants/circulation-slow.toml"),
    ),
    (
        "circulation-fast",
        include_str!("../params/variants/circulation-fast.toml"),
    ),
    (
        "probe-noise",
        include_str!("../params/variants/probe-noise.toml"),
    ),
];

/// The names of every variant, in the order of [`VARIANTS`].
pub fn names() -> Vec<&'static str> {
    VARIANTS.iter().map(|(name, _)| *name).collect()
}

/// The settings file's text of the variant called `name`.
pub fn text(name: &str) -> Option<&'static str> {
    VARIANTS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// The settings of the variant called `name`.
pub fn settings(name: &str) -> Result<Settings, ConfigFileError> {
    let text = text(name).ok_or_else(|| ConfigFileError::Invalid {
        path: format!("variant {name}"),
        message: format!("unknown (known: {})", names().join(", ")),
    })?;
    Settings::from_toml_str(text, &format!("params/variants/{name}.toml"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_file_of_the_directory_is_built_in_and_loads() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("params/variants");
        let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
            .collect();
        on_disk.sort();
        let mut built_in: Vec<String> = names().iter().map(|n| (*n).to_owned()).collect();
        built_in.sort();
        assert_eq!(on_disk, built_in);
        for name in names() {
            let s = settings(name).unwrap_or_else(|e| panic!("{e}"));
            let d = Settings::default();
            assert_ne!((&s.params, &s.sensors), (&d.params, &d.sensors), "{name}");
        }
        let e = settings("mars").map(|_| ()).unwrap_err().to_string();
        assert!(
            e.contains("variant mars: unknown (known: alkalinity-5,"),
            "{e}"
        );
    }
}

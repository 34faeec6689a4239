//! The plant variants of `params/variants/` (issue 14, item 6): each file is documented (starts
//! with a comment), loads as a settings file, and is a plant the PLC's PI can hold: on the clear
//! June day the active-period pH mean is within 0.05 of the set point.

use std::path::Path;

use sim_plant::config_file::Settings;
use sim_plant::summary::{run_simulate, ControllerKind, SimulateOptions};

#[test]
fn every_variant_is_documented_and_held_by_the_plc_pi_on_the_june_day() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("params/variants");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 9, "{files:?}");
    for path in files {
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(text.starts_with("# Plant variant: "), "{}", path.display());
        let settings = Settings::from_path(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_ne!(
            (&settings.params, &settings.sensors),
            (&Settings::default().params, &Settings::default().sensors),
            "{} changes nothing",
            path.display()
        );
        let options = SimulateOptions {
            params: settings.params,
            plc: settings.plc,
            sensors: settings.sensors,
            actuators: settings.actuators,
            ..SimulateOptions::new("june-21", ControllerKind::Pi)
        };
        let setpoint = options.plc.ph_setpoint;
        let result = run_simulate(&options).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            (result.ph.ph_mean - setpoint).abs() < 0.05,
            "{}: {:?}",
            path.display(),
            result.ph
        );
        assert!(result.ph.active_s > 10.0 * 3600.0, "{}", path.display());
    }
}

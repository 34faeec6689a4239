//! `sim-plant replay` and `simulate` as a new user runs them with bad input: the built binary,
//! its one-line messages and exit code 2 (bad input) for an output naming an input, impossible
//! values, a parameter out of its range and too many days.

use std::path::{Path, PathBuf};
use std::process::Command;

const HEADER: &str = "day,minute,G_global_Wm2,PAR_sensor,Q_air_Lmin,Q_CO2_Lmin,dilution_on,harvest_on,RH_pct,T_air_C,u8_const,wind_ms,X_gL,pH,DO_pct,depth_m,T_culture_C";

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("replay-cli-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    dir
}

/// A dark hour of data, one row a minute, with `ph` on every row.
fn night_csv(dir: &Path, ph: &str) -> PathBuf {
    let mut text = format!("{HEADER}\n");
    for minute in 0..61 {
        text.push_str(&format!(
            "0,{minute},0,0,200,0,0,0,50,22,-90,1,0.5,{},90,0.150,22\n",
            if minute == 30 { ph } else { "8.3" }
        ));
    }
    let path = dir.join("night.csv");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    path
}

/// Runs `sim-plant args…`; returns (exit code, stdout, stderr).
fn sim_plant(args: &[&std::ffi::OsStr]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sim-plant"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("sim-plant: {e}"));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn os(s: &str) -> &std::ffi::OsStr {
    s.as_ref()
}

/// `sim-plant simulate --scenario june-21 --controller pi` with `extra` arguments.
fn simulate_june_pi(extra: &[&std::ffi::OsStr]) -> (Option<i32>, String, String) {
    let mut args = vec![
        os("simulate"),
        os("--scenario"),
        os("june-21"),
        os("--controller"),
        os("pi"),
    ];
    args.extend_from_slice(extra);
    sim_plant(&args)
}

#[test]
fn a_trajectory_naming_the_input_is_refused_and_the_input_kept() {
    let dir = scratch("same");
    let csv = night_csv(&dir, "8.3");
    let before = std::fs::read(&csv).unwrap_or_default();
    let spelled = dir.join(".").join("night.csv");
    for target in [&csv, &spelled] {
        let (code, _, err) = sim_plant(&[
            os("replay"),
            os("--csv"),
            csv.as_os_str(),
            os("--trajectory"),
            target.as_os_str(),
        ]);
        assert_eq!(code, Some(2), "{err}");
        assert!(
            err.contains("same file as input") && err.contains("refused"),
            "{err}"
        );
        assert_eq!(std::fs::read(&csv).unwrap_or_default(), before);
    }
    // A distinct trajectory is written whole, and nothing else is left in the directory.
    let trajectory = dir.join("trajectory.csv");
    let (code, out, err) = sim_plant(&[
        os("replay"),
        os("--csv"),
        csv.as_os_str(),
        os("--trajectory"),
        trajectory.as_os_str(),
        os("--estimate-window-h"),
        os("0"),
    ]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("left out of scoring 1 min"), "{out}");
    // The default 6 h estimation window leaves nothing of a one-hour file to replay: an error.
    let (code, _, err) = sim_plant(&[os("replay"), os("--csv"), csv.as_os_str()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("estimation window of 6 h"), "{err}");
    let rows = std::fs::read_to_string(&trajectory).unwrap_or_default();
    assert_eq!(rows.lines().count(), 1 + 60);
    let names = std::fs::read_dir(&dir).map(|d| d.count()).unwrap_or(0);
    assert_eq!(names, 2);
}

#[test]
fn impossible_values_stop_the_replay_naming_line_and_column() {
    let dir = scratch("values");
    let csv = night_csv(&dir, "1e300");
    let (code, out, err) = sim_plant(&[os("replay"), os("--csv"), csv.as_os_str()]);
    assert_eq!(code, Some(2), "{out}");
    // Minute 30 is on line 32 (the header is line 1).
    assert!(
        err.contains("line 32, column pH: value \"1e300\" is outside the physical range [0, 14]"),
        "{err}"
    );
}

#[test]
fn a_parameter_out_of_its_range_and_too_many_days_are_refused() {
    let dir = scratch("params");
    let params = dir.join("fast.toml");
    std::fs::write(&params, "[bio]\nmu_max_s = 1e300\n").unwrap_or_default();
    let (code, _, err) = simulate_june_pi(&[os("--params"), params.as_os_str()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("bio.mu_max_s: value 1e300 must be in [0, 0.0001]"),
        "{err}"
    );
    let (code, _, err) = simulate_june_pi(&[os("--days"), os("400")]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("option --days: value 400 must be in 1..=366"),
        "{err}"
    );
    let (code, _, err) = simulate_june_pi(&[
        os("--params"),
        params.as_os_str(),
        os("--csv"),
        params.as_os_str(),
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("same file as input"), "{err}");
    assert_eq!(
        std::fs::read_to_string(&params).unwrap_or_default(),
        "[bio]\nmu_max_s = 1e300\n"
    );
}

#[test]
fn the_assimilating_replay_reports_forecast_errors_at_30_and_60_min() {
    let dir = scratch("assimilate");
    // Three hours of a morning: light rising, CO2 stepped, the pH following roughly.
    let mut text = format!("{HEADER}\n");
    for minute in 360..540u32 {
        let g = 3.0 * f64::from(minute - 360);
        let co2 = [0.0, 2.0, 4.0][(minute / 20 % 3) as usize];
        let ph = 8.3 - 0.002 * f64::from(minute - 360) * (co2 / 4.0);
        text.push_str(&format!(
            "0,{minute},{g:.1},0,200,{co2},0,0,50,24,-90,1,0.5,{ph:.3},{:.1},0.150,24\n",
            100.0 + 0.1 * g
        ));
    }
    let csv = dir.join("morning.csv");
    std::fs::write(&csv, text).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    let replay = |extra: &[&str]| {
        let mut args = vec![os("replay"), os("--csv"), csv.as_os_str()];
        args.extend(["--estimate-window-h", "1", "--json"].map(os));
        args.extend(extra.iter().map(|s| os(s)));
        let (code, out, err) = sim_plant(&args);
        assert_eq!(code, Some(0), "{err}");
        serde_json::from_str::<serde_json::Value>(&out).unwrap_or_else(|e| panic!("{e}: {out}"))
    };
    let json = replay(&["--assimilate"]);
    for horizon in ["30", "60"] {
        let h = &json["prediction"][horizon];
        for key in ["ph_rmse", "do_rmse_percent", "persistence_ph_rmse"] {
            let value = h[key].as_f64().unwrap_or(f64::NAN);
            assert!(value.is_finite() && value >= 0.0, "{horizon} {key}: {h}");
        }
        assert!(h["samples"].as_u64().unwrap_or(0) > 5, "{horizon}: {h}");
    }
    // Origins every 10 min from minute 370 to 530: 60 min ahead scored up to minute 539.
    assert_eq!(json["prediction"]["60"]["samples"], 11);
    assert!(json["per_day"][0]["ph_rmse"].as_f64().is_some(), "{json}");
    // Without --assimilate the result keeps its shape: no prediction, no twin.
    let plain = replay(&[]);
    assert!(plain.get("prediction").is_none() && plain.get("twin").is_none());
    assert_eq!(plain["overall"], json["overall"]);
}

#[test]
fn identify_prints_the_fopdt_table_of_each_day_as_json() {
    let dir = scratch("identify");
    // One day, CO2 stepped 0/2/6/4 L/min in 25-min blocks from 08:00 to 18:00, the pH falling
    // with the CO2 (a first-order response, 20 min) and rising with the light.
    let mut text = format!("{HEADER}\n");
    let mut ph = 8.3;
    for minute in 0..1440u32 {
        let hour = f64::from(minute) / 60.0;
        let g = if (7.0..21.0).contains(&hour) {
            800.0 * (std::f64::consts::PI * (hour - 7.0) / 14.0).sin()
        } else {
            0.0
        };
        let co2 = if (480..1080).contains(&minute) {
            [0.0, 2.0, 6.0, 4.0][((minute - 480) / 25 % 4) as usize]
        } else {
            0.0
        };
        ph += (8.3 + 0.0003 * g - 0.1 * co2 - ph) / 20.0;
        text.push_str(&format!(
            "0,{minute},{g:.1},0,200,{co2},0,0,50,25,-90,1,0.5,{ph:.4},120,0.150,25\n"
        ));
    }
    let csv = dir.join("staircase.csv");
    std::fs::write(&csv, text).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    let (code, out, err) = sim_plant(&[os("identify"), os("--csv"), csv.as_os_str(), os("--json")]);
    assert_eq!(code, Some(0), "{err}");
    let json: serde_json::Value =
        serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    let day = &json["per_day"][0];
    for source in ["data", "model_replay", "model_step"] {
        let k = day[source]["gain_ph_per_l_min"]
            .as_f64()
            .unwrap_or(f64::NAN);
        assert!(k.is_finite() && k < 0.0, "{source}: {day}");
    }
    // The data's gain is the file's −0.1 pH per L/min.
    let k = day["data"]["gain_ph_per_l_min"]
        .as_f64()
        .unwrap_or(f64::NAN);
    assert!((k + 0.1).abs() < 0.02, "{day}");
    assert_eq!(json["benchmark"][0], -0.047);
}

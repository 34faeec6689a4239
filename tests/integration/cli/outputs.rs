//! No command destroys its own input: every command that takes a path, given an output that
//! is one of its inputs (the same path, another spelling, a link), exits 2 before writing, and
//! the input is byte for byte what it was. A run that fails half-way leaves an existing output
//! file as it was. Bad plant files and transition files are named with the file's line.

use std::path::{Path, PathBuf};
use std::process::Output;

use chrono::{Duration, TimeZone, Utc};
use phagent::historian::Historian;

use super::{phagent as run, stderr};

const PLANT_HEADER: &str = "day,minute,G_global_Wm2,PAR_sensor,Q_air_Lmin,Q_CO2_Lmin,dilution_on,harvest_on,RH_pct,T_air_C,u8_const,wind_ms,X_gL,pH,DO_pct,depth_m,T_culture_C";

/// A plant file of `minutes` one-minute rows from 10:00, sunny and above the setpoint.
fn plant_csv(dir: &Path, minutes: u32) -> PathBuf {
    let mut text = String::from(PLANT_HEADER);
    for m in 0..minutes {
        text.push_str(&format!(
            "\n0,{},300,0,200,2,0,0,40,24,-90,0.1,0.6,8.3,150,0.15,25",
            600 + m
        ));
    }
    let path = dir.join("plant.csv");
    std::fs::write(&path, text + "\n").unwrap();
    path
}

fn historian(dir: &Path) -> PathBuf {
    let db = dir.join("historian.sqlite");
    let start = Utc
        .with_ymd_and_hms(2023, 11, 14, 10, 0, 0)
        .single()
        .unwrap();
    crate::store::cli::write_historian(&db, start, Duration::seconds(10), 30);
    db
}

/// `phagent dataset import-plant --csv CSV --out OUT`.
fn import_plant(csv: &Path, out: &Path) -> Output {
    run(&[
        "dataset",
        "import-plant",
        "--csv",
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
}

/// Runs `args`, expects exit 2 with every needle in stderr and `input` unchanged.
fn refused(args: &[&str], input: &Path, needles: &[&str]) {
    let before = std::fs::read(input).unwrap();
    let out = run(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    for needle in needles {
        assert!(
            err.contains(needle),
            "{args:?}: {needle:?} missing in {err}"
        );
    }
    assert_eq!(
        std::fs::read(input).unwrap(),
        before,
        "{args:?} changed {}",
        input.display()
    );
}

#[test]
fn an_output_naming_an_input_is_refused_and_the_input_kept() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &Path| p.to_str().unwrap().to_owned();
    let db = historian(dir.path());
    let db_link = dir.path().join("link-to-db");
    std::os::unix::fs::symlink(&db, &db_link).unwrap();
    let db_respelled = dir.path().join(".").join("historian.sqlite");
    let range = ["--from", "2023-11-14", "--to", "2023-11-14"];
    for output in [&db, &db_link, &db_respelled] {
        let mut args = vec!["export".to_owned(), "--db".to_owned(), d(&db)];
        args.extend(range.iter().map(|s| s.to_string()));
        args.extend(["--csv".to_owned(), d(output)]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        refused(&args, &db, &["is the input", "refused before writing"]);
    }
    // The historian still opens and holds every tick.
    assert_eq!(Historian::open_read_only(&db).unwrap().count().unwrap(), 30);

    let plant = plant_csv(dir.path(), 30);
    refused(
        &[
            "dataset",
            "import-plant",
            "--csv",
            &d(&plant),
            "--out",
            &d(&plant),
        ],
        &plant,
        &["is the input"],
    );
    let transitions = dir.path().join("transitions.csv");
    let out = import_plant(&plant, &transitions);
    assert!(out.status.success(), "{}", stderr(&out));
    refused(
        &[
            "train",
            "--dataset",
            &d(&transitions),
            "--out",
            &d(&transitions),
        ],
        &transitions,
        &["output directory", "is the input file"],
    );
    let (parent, _) = crate::agent::support::tiny_artifact(dir.path(), 0);
    refused(
        &[
            "finetune",
            "--policy",
            &d(&parent),
            "--recent",
            &d(&transitions),
            "--out",
            &d(&transitions),
        ],
        &transitions,
        &["is the input file"],
    );
    // A directory is no output file.
    let out = run(&[
        "dataset",
        "generate",
        "--out",
        &d(dir.path()),
        "--scenario",
        "april-15",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("is a directory"), "{}", stderr(&out));
    // A directory is no database either.
    let out = run(&[
        "export",
        "--db",
        &d(dir.path()),
        "--from",
        "2023-11-14",
        "--to",
        "2023-11-14",
        "--csv",
        "-",
    ]);
    assert!(stderr(&out).contains("is a directory"), "{}", stderr(&out));
}

#[test]
fn a_failed_import_leaves_the_existing_output_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("kept.csv");
    std::fs::write(&out_path, "yesterday's good file\n").unwrap();
    let plant = plant_csv(dir.path(), 30);
    // Line 12 of the file (header = line 1) holds a pH that is not a number.
    let text = std::fs::read_to_string(&plant).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    lines[11] = lines[11].replace(",8.3,", ",eight,");
    std::fs::write(&plant, lines.join("\n")).unwrap();
    let out = import_plant(&plant, &out_path);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!(
            "plant csv {}: line 12, column pH: value \"eight\"",
            plant.display()
        )),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(&out_path).unwrap(),
        "yesterday's good file\n"
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        2,
        "no partial file is left beside the output"
    );
}

#[test]
fn empty_and_binary_plant_files_are_errors_printed_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &Path| p.to_str().unwrap().to_owned();
    let header_only = dir.path().join("header-only.csv");
    std::fs::write(&header_only, format!("{PLANT_HEADER}\n")).unwrap();
    let binary = dir.path().join("binary.csv");
    std::fs::write(&binary, [0xffu8, 0xfe, 0x00, 0x81, b'\n', 0xc3, 0x28]).unwrap();
    for (input, needle) in [
        (&header_only, "0 data rows give 0 transitions, none usable"),
        (&binary, "not utf-8"),
    ] {
        let out_path = dir.path().join("out.csv");
        let out = import_plant(input, &out_path);
        let err = stderr(&out).to_lowercase();
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert_eq!(err.matches(needle).count(), 1, "{needle:?} once in {err}");
        assert!(err.contains(&d(input).to_lowercase()), "{err}");
        assert!(
            !out_path.exists(),
            "nothing written for {}",
            input.display()
        );
    }
}

#[test]
fn a_usable_row_with_a_nan_reward_is_named_by_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &Path| p.to_str().unwrap().to_owned();
    let plant = plant_csv(dir.path(), 30);
    let transitions = dir.path().join("transitions.csv");
    let out = import_plant(&plant, &transitions);
    assert!(out.status.success(), "{}", stderr(&out));
    // Line 21 (version line 1, header 2): its reward made NaN, its usable flag left set.
    let text = std::fs::read_to_string(&transitions).unwrap();
    let header: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
    let reward = header.iter().position(|c| *c == "reward").unwrap();
    let usable = header.iter().position(|c| *c == "usable").unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut cells: Vec<String> = lines[20].split(',').map(str::to_owned).collect();
    assert_eq!(cells[usable], "1", "line 21 is a usable row");
    cells[reward] = "NaN".into();
    lines[20] = cells.join(",");
    std::fs::write(&transitions, lines.join("\n") + "\n").unwrap();
    let out = run(&[
        "train",
        "--dataset",
        &d(&transitions),
        "--out",
        &d(&dir.path().join("policy")),
    ]);
    let err = stderr(&out);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!(
            "{}: transition file: line 21, column reward: value \"NaN\" is not finite in a row marked usable",
            transitions.display()
        )),
        "{err}"
    );
}

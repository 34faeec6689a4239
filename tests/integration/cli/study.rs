//! `phagent study` as a user runs it: the protocol's refusals (exit 2, naming the role and the
//! value), and the study's cells — in child processes (`--jobs 2`), or planned, run one by one
//! and merged — giving the single-process report byte for byte.

use std::path::Path;
use std::process::Output;

use super::{phagent, stderr};

/// `phagent study ARGS…`.
fn study(args: &[&str]) -> Output {
    phagent(&[&["study"][..], args].concat())
}

/// Two plants, the raw PI only (no tuning, no training): the cheapest study with two cells.
const SMALL: [&str; 9] = [
    "--split",
    "development",
    "--quick",
    "--controllers",
    "pid",
    "--plant-variant",
    "nominal",
    "--plant-variant",
    "alkalinity-5",
];

fn json_arg(path: &Path) -> [&str; 2] {
    ["--json", path.to_str().unwrap()]
}

#[test]
fn runs_off_the_protocol_are_refused_with_the_role_and_the_value() {
    let cases: [(&[&str], &str); 4] = [
        (
            &["--quick", "--ft-check-scenario", "november-15"],
            "gate check day (--ft-check-scenario): scenario november-15 has the day 2023-11-15",
        ),
        (
            &["--quick", "--seeds", "3"],
            "test evaluation: seed 3 is a development seed",
        ),
        (
            &["--quick", "--split", "development", "--seeds", "101"],
            "seed 101 is not a development seed",
        ),
        (
            &["--quick", "--plant-variant", "mars"],
            "plant mars: no such plant variant",
        ),
    ];
    for (args, expected) in cases {
        let out = study(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(
            stderr(&out).contains(expected),
            "{args:?}: {}",
            stderr(&out)
        );
    }
}

#[test]
fn cells_in_processes_and_merged_cell_files_give_the_single_process_report() {
    let dir = tempfile::tempdir().unwrap();
    let single = dir.path().join("single.json");
    let parallel = dir.path().join("parallel.json");
    let merged = dir.path().join("merged.json");
    let plan = dir.path().join("plan.json");
    let cells = dir.path().join("cells");

    let out = study(&[&SMALL[..], &["--jobs", "1"], &json_arg(&single)].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        table.contains("**pooled**") && table.contains("**alkalinity-5**"),
        "{table}"
    );

    let out = study(&[&SMALL[..], &["--jobs", "2"], &json_arg(&parallel)].concat());
    assert!(out.status.success(), "{}", stderr(&out));

    let out = study(&[&SMALL[..], &["--plan", plan.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("2 cells written"));
    for k in ["1", "0"] {
        let out = study(&[
            "--plan",
            plan.to_str().unwrap(),
            "--cell",
            k,
            "--out",
            cells.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "cell {k}: {}", stderr(&out));
    }
    let out = study(
        &[
            &["--merge", cells.to_str().unwrap()][..],
            &json_arg(&merged),
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", stderr(&out));

    let read = |p: &Path| std::fs::read_to_string(p).unwrap();
    let single = read(&single);
    assert!(single.contains("\"plant\": \"alkalinity-5\""), "{single}");
    assert!(read(&parallel) == single, "--jobs 2 differs");
    assert!(read(&merged) == single, "--plan / --cell / --merge differs");

    // A missing cell is named, not merged around.
    std::fs::remove_file(cells.join("cell-1.json")).unwrap();
    let out = study(&["--merge", cells.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("cells [1] of 2 are missing"),
        "{}",
        stderr(&out)
    );
}

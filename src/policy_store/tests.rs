//! Tests of the policy store on real directories, with tiny artifacts built without training.

use std::fs;
use std::path::{Path, PathBuf};

use chrono::{Duration, TimeZone, Utc};

use super::*;
use crate::agent::artifact::{
    DatasetRecord, Manifest, ObservationRecord, TrainingMetrics, MANIFEST_FILE, WEIGHTS_FILE,
};
use crate::agent::{
    ActionBounds, Architecture, DatasetWindow, ObservationNormaliser, Preset, TrainConfig,
};
use crate::control::observation::OBSERVATION_FIELDS;

/// A valid artifact with 3 hidden units, created `k` minutes after a fixed time, weights from
/// seed `k`, saved under `dir/artifact-k`.
fn artifact(dir: &Path, k: u64, parent: Option<&str>) -> (PathBuf, PolicyArtifact) {
    let architecture = Architecture {
        observation_size: OBSERVATION_FIELDS.len(),
        hidden_units: 3,
        critic_count: 2,
    };
    let created = Utc
        .with_ymd_and_hms(2023, 11, 14, 23, 59, 0)
        .single()
        .unwrap()
        + Duration::minutes(k as i64);
    let manifest = Manifest::draft(
        parent.map(str::to_owned),
        created,
        TrainConfig {
            hidden_units: 3,
            ..TrainConfig::preset(Preset::Td3Bc)
        },
        architecture,
        ObservationRecord {
            names: OBSERVATION_FIELDS.iter().map(|s| (*s).to_owned()).collect(),
            normalisation: ObservationNormaliser::identity(OBSERVATION_FIELDS.len()),
        },
        ActionBounds::CO2_VALVE,
        DatasetRecord {
            window: DatasetWindow {
                start: created - Duration::hours(12),
                end: created,
            },
            transitions: 100,
            historical_transitions: 0,
            sha256: "00".repeat(32),
        },
        TrainingMetrics {
            epochs: 0,
            gradient_steps: 0,
            wall_time_s: 0.0,
            last_epoch: None,
        },
    );
    let a = PolicyArtifact::new(manifest, architecture.initial_weights(k)).unwrap();
    let out = dir.join(format!("artifact-{k}"));
    a.save(&out).unwrap();
    (out, a)
}

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    store: PolicyStore,
    ids: Vec<String>,
}

/// A store with `n` versions added (none promoted).
fn fixture(n: u64) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("store");
    let store = PolicyStore::open(&root).unwrap();
    let mut ids = Vec::new();
    for k in 0..n {
        let (path, a) = artifact(dir.path(), k, ids.last().map(String::as_str));
        let id = store.add(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(id, a.manifest.version_id);
        ids.push(id);
    }
    Fixture {
        _dir: dir,
        root,
        store,
        ids,
    }
}

fn current_id(store: &PolicyStore) -> Option<String> {
    store
        .load_current()
        .unwrap_or_else(|e| panic!("{e}"))
        .map(|c| c.version_id)
}

fn statuses(store: &PolicyStore) -> Vec<VersionStatus> {
    store
        .list()
        .unwrap()
        .into_iter()
        .map(|v| v.status)
        .collect()
}

#[test]
fn add_promote_rollback_cycle() {
    let f = fixture(3);
    let (a, b, c) = (&f.ids[0], &f.ids[1], &f.ids[2]);
    assert_eq!(current_id(&f.store), None, "no current ever set");
    assert!(matches!(
        f.store.rollback("x"),
        Err(StoreError::NoCurrent { .. })
    ));
    use VersionStatus::*;
    assert_eq!(statuses(&f.store), vec![Candidate, Candidate, Candidate]);
    for id in [a, b, c] {
        f.store.promote(id, "nightly swap").unwrap();
    }
    assert_eq!(current_id(&f.store).as_ref(), Some(c));
    assert_eq!(statuses(&f.store), vec![Previous, Previous, Current]);
    assert_eq!(f.store.rollback("operator").unwrap(), *b);
    assert_eq!(current_id(&f.store).as_ref(), Some(b));
    assert_eq!(f.store.rollback("operator").unwrap(), *a);
    let e = f.store.rollback("operator").unwrap_err();
    assert!(
        matches!(&e, StoreError::NoPrevious { current, .. } if current == a),
        "{e}"
    );
    assert_eq!(statuses(&f.store), vec![Current, Previous, Previous]);
    // Promoting the current one again changes nothing.
    f.store.promote(a, "again").unwrap();
    let history = f.store.history_entries().unwrap();
    let actions: Vec<(Action, &str, Option<&str>)> = history
        .iter()
        .map(|e| (e.action, e.version.as_str(), e.previous.as_deref()))
        .collect();
    use Action::*;
    assert_eq!(
        actions,
        vec![
            (Add, a.as_str(), None),
            (Add, b, None),
            (Add, c, None),
            (Promote, a, None),
            (Promote, b, Some(a.as_str())),
            (Promote, c, Some(b.as_str())),
            (Rollback, b, Some(c.as_str())),
            (Rollback, a, Some(b.as_str())),
        ]
    );
    assert_eq!(history[7].reason, "operator");
    let list = f.store.list().unwrap();
    assert_eq!(list[1].parent.as_ref(), Some(a));
    assert_eq!(list[1].dir, f.root.join("versions").join(b));
}

#[test]
fn the_current_version_survives_reopening() {
    let f = fixture(2);
    f.store.promote(&f.ids[1], "first").unwrap();
    let before = f.store.load_current().unwrap().unwrap();
    let reopened = PolicyStore::open(&f.root).unwrap();
    let after = reopened.load_current().unwrap().unwrap();
    assert_eq!(after, before);
    assert_eq!(after.version_id, f.ids[1]);
    assert!(after.skipped.is_empty());
    assert_eq!(
        fs::read_to_string(f.root.join("current")).unwrap(),
        format!("{}\n", f.ids[1])
    );
}

/// Ways to damage a stored version.
fn damage(dir: &Path, how: &str) {
    let weights = dir.join(WEIGHTS_FILE);
    match how {
        "truncate weights" => {
            let bytes = fs::read(&weights).unwrap();
            fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
        }
        "change a byte" => {
            let mut bytes = fs::read(&weights).unwrap();
            let last = bytes.len() - 1;
            bytes[last] ^= 0x01;
            fs::write(&weights, &bytes).unwrap();
        }
        "delete manifest" => fs::remove_file(dir.join(MANIFEST_FILE)).unwrap(),
        "delete version" => fs::remove_dir_all(dir).unwrap(),
        other => panic!("{other}"),
    }
}

#[test]
fn a_damaged_current_falls_back_to_the_newest_previous_that_loads() {
    for how in [
        "truncate weights",
        "change a byte",
        "delete manifest",
        "delete version",
    ] {
        let f = fixture(3);
        let (a, b, c) = (&f.ids[0], &f.ids[1], &f.ids[2]);
        for id in [a, b, c] {
            f.store.promote(id, "swap").unwrap();
        }
        damage(&f.root.join("versions").join(c), how);
        let loaded = f.store.load_current().unwrap().unwrap();
        assert_eq!(&loaded.version_id, b, "{how}");
        assert_eq!(loaded.skipped.len(), 1, "{how}");
        assert_eq!(&loaded.skipped[0].0, c);
        assert!(
            loaded.skipped[0].1.contains(c.as_str()),
            "{how}: {}",
            loaded.skipped[0].1
        );
        // Two broken: back to the first.
        damage(&f.root.join("versions").join(b), "change a byte");
        let loaded = f.store.load_current().unwrap().unwrap();
        assert_eq!(&loaded.version_id, a, "{how}");
        let skipped: Vec<&String> = loaded.skipped.iter().map(|(v, _)| v).collect();
        assert_eq!(skipped, vec![c, b], "newest first");
        assert_eq!(f.store.rollback("damaged").unwrap(), *a, "rollback skips b");
        if how != "delete version" {
            let problems: Vec<bool> = f
                .store
                .list()
                .unwrap()
                .iter()
                .map(|v| v.problem.is_some())
                .collect();
            assert_eq!(problems, vec![false, true, true], "{how}");
        }
    }
    // The checksum error names the file.
    let f = fixture(2);
    f.store.promote(&f.ids[0], "swap").unwrap();
    f.store.promote(&f.ids[1], "swap").unwrap();
    damage(&f.root.join("versions").join(&f.ids[1]), "truncate weights");
    let loaded = f.store.load_current().unwrap().unwrap();
    assert!(
        loaded.skipped[0].1.contains("weights.safetensors"),
        "{}",
        loaded.skipped[0].1
    );
}

#[test]
fn nothing_valid_is_an_error_naming_every_version() {
    let f = fixture(2);
    f.store.promote(&f.ids[0], "swap").unwrap();
    f.store.promote(&f.ids[1], "swap").unwrap();
    for id in &f.ids {
        damage(&f.root.join("versions").join(id), "truncate weights");
    }
    let e = f.store.load_current().unwrap_err();
    let StoreError::NothingLoads { tried, .. } = &e else {
        panic!("{e}")
    };
    assert_eq!(tried.len(), 2);
    let message = e.to_string();
    for id in &f.ids {
        assert!(message.contains(id.as_str()), "{message}");
    }
    assert!(message.contains("checksum"), "{message}");
    assert!(matches!(
        f.store.rollback("x"),
        Err(StoreError::NothingLoads { .. })
    ));
    // A damaged version cannot be promoted either.
    let e = f.store.promote(&f.ids[0], "x").unwrap_err();
    assert!(matches!(e, StoreError::VersionDoesNotLoad { .. }), "{e}");
}

#[test]
fn a_rejection_is_recorded_and_the_current_cannot_be_rejected() {
    let f = fixture(3);
    f.store.promote(&f.ids[0], "first").unwrap();
    f.store
        .reject(&f.ids[1], "gate: cost 12.0 worse than 10.0")
        .unwrap();
    let e = f.store.reject(&f.ids[0], "x").unwrap_err();
    assert!(matches!(e, StoreError::RejectCurrent { .. }), "{e}");
    let list = f.store.list().unwrap();
    assert_eq!(
        list[1].status,
        VersionStatus::Rejected {
            reason: "gate: cost 12.0 worse than 10.0".into()
        }
    );
    let last = f.store.history_entries().unwrap().pop().unwrap();
    assert_eq!((last.action, &last.version), (Action::Reject, &f.ids[1]));
    // A rejected former current is never fallen back to.
    f.store.promote(&f.ids[2], "second").unwrap();
    f.store.promote(&f.ids[1], "operator override").unwrap();
    assert_eq!(f.store.list().unwrap()[1].status, VersionStatus::Current);
    f.store.promote(&f.ids[0], "back").unwrap();
    f.store.reject(&f.ids[2], "bad nights").unwrap();
    damage(&f.root.join("versions").join(&f.ids[0]), "change a byte");
    let loaded = f.store.load_current().unwrap().unwrap();
    assert_eq!(loaded.version_id, f.ids[1], "skips the rejected one");
}

#[test]
fn a_half_written_staging_directory_never_becomes_a_version() {
    let f = fixture(0);
    let staging = f.store.staging_dir("nightly 2023-11-14").unwrap();
    let other = f.store.staging_dir("nightly 2023-11-14").unwrap();
    assert_ne!(staging, other);
    assert!(staging.starts_with(f.root.join("staging")));
    assert!(staging
        .file_name()
        .unwrap()
        .to_string_lossy()
        .starts_with("nightly-2023-11-14-"));
    assert_eq!(fs::read_dir(&staging).unwrap().count(), 0, "empty");
    // Weights written, manifest not yet (PolicyArtifact::save writes the manifest last).
    let (complete, _) = artifact(f._dir.path(), 7, None);
    fs::copy(complete.join(WEIGHTS_FILE), staging.join(WEIGHTS_FILE)).unwrap();
    let e = f.store.add(&staging).unwrap_err();
    assert!(
        matches!(&e, StoreError::Artifact { dir, .. } if *dir == staging),
        "{e}"
    );
    assert!(e.to_string().contains("manifest.json"), "{e}");
    // Manifest there but the weights cut short.
    fs::copy(complete.join(MANIFEST_FILE), staging.join(MANIFEST_FILE)).unwrap();
    damage(&staging, "truncate weights");
    assert!(matches!(
        f.store.add(&staging),
        Err(StoreError::Artifact { .. })
    ));
    assert!(f.store.list().unwrap().is_empty());
    assert_eq!(
        fs::read_dir(f.root.join("versions")).unwrap().count(),
        0,
        "no leftovers"
    );
    // Complete: now it is one.
    fs::copy(complete.join(WEIGHTS_FILE), staging.join(WEIGHTS_FILE)).unwrap();
    let id = f.store.add(&staging).unwrap();
    assert_eq!(f.store.list().unwrap().len(), 1);
    assert_eq!(f.store.list().unwrap()[0].version_id, id);
}

#[test]
fn adding_the_same_version_again_is_fine_and_a_clash_is_refused() {
    let f = fixture(1);
    let path = f._dir.path().join("artifact-0");
    assert_eq!(f.store.add(&path).unwrap(), f.ids[0]);
    let adds = f
        .store
        .history_entries()
        .unwrap()
        .iter()
        .filter(|e| e.action == Action::Add)
        .count();
    assert_eq!(adds, 1);
    // Same id, other contents: a hand-edited stored copy.
    let stored = f.root.join("versions").join(&f.ids[0]);
    let mut manifest: serde_json::Value =
        serde_json::from_slice(&fs::read(stored.join(MANIFEST_FILE)).unwrap()).unwrap();
    let other = artifact(f._dir.path(), 1, None).1;
    manifest["weights"]["sha256"] = other.manifest.weights.sha256.clone().into();
    fs::write(stored.join(MANIFEST_FILE), manifest.to_string()).unwrap();
    fs::write(
        stored.join(WEIGHTS_FILE),
        other.weights.to_safetensors().unwrap(),
    )
    .unwrap();
    let e = f.store.add(&path).unwrap_err();
    assert!(matches!(e, StoreError::Conflict { .. }), "{e}");
}

#[test]
fn an_unknown_or_invalid_version_id_is_an_error_naming_it() {
    let f = fixture(1);
    for id in ["20991231T000000.000Z-000000000000", "../../etc", ""] {
        for e in [
            f.store.promote(id, "x").unwrap_err(),
            f.store.reject(id, "x").unwrap_err(),
            f.store.show(id).unwrap_err(),
        ] {
            assert!(matches!(e, StoreError::UnknownVersion { .. }), "{e}");
            assert!(e.to_string().contains(&format!("no version {id}")), "{e}");
        }
    }
    let shown = f.store.show(&f.ids[0]).unwrap();
    assert_eq!(shown.version_id, f.ids[0]);
}

#[test]
fn the_list_table_has_a_header_and_a_row_per_version() {
    let f = fixture(2);
    f.store.promote(&f.ids[1], "first").unwrap();
    damage(&f.root.join("versions").join(&f.ids[0]), "truncate weights");
    let table = format_table(&f.store.list().unwrap());
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 3, "{table}");
    assert!(
        lines[0].starts_with("version") && lines[0].ends_with("problem"),
        "{table}"
    );
    assert!(
        lines[1].starts_with(f.ids[0].as_str()) && lines[1].contains("checksum"),
        "{table}"
    );
    assert!(
        lines[2].contains("current") && lines[2].contains(f.ids[0].as_str()),
        "{table}"
    );
    assert!(lines[2].contains("2023-11-15 00:00:00 UTC"), "{table}");
}

#[test]
fn open_existing_refuses_a_directory_that_is_not_a_store() {
    let dir = tempfile::tempdir().unwrap();
    let typo = dir.path().join("stor");
    let e = PolicyStore::open_existing(&typo).unwrap_err();
    assert!(
        matches!(&e, StoreError::NoStore { root } if *root == typo),
        "{e}"
    );
    assert!(!typo.exists(), "nothing created");
    PolicyStore::open(&typo).unwrap();
    for sub in ["versions", "staging"] {
        assert!(typo.join(sub).is_dir(), "{sub}");
    }
    assert!(PolicyStore::open_existing(&typo).is_ok());
}

#[test]
fn what_a_killed_process_left_is_removed_and_live_work_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let store = PolicyStore::open(&dir.path().join("store")).unwrap();
    let (a, _) = artifact(dir.path(), 1, None);
    let id = store.add(&a).unwrap();
    // No process has pid 0x7ffffffe (beyond Linux's pid_max).
    let dead = 2_147_483_646u32;
    let abandoned_staging = store
        .root()
        .join("staging")
        .join(format!("night-20231114T235900.000Z-{dead}-0"));
    let abandoned_copy = store
        .root()
        .join("versions")
        .join(format!(".incoming-{id}-{dead}-17"));
    for d in [&abandoned_staging, &abandoned_copy] {
        fs::create_dir_all(d.join("candidate")).unwrap();
        fs::write(d.join("candidate/weights.safetensors"), b"partial").unwrap();
    }
    let live = store.staging_dir("night").unwrap();
    let mut removed = store.remove_abandoned();
    removed.sort();
    let mut expected = vec![abandoned_staging.clone(), abandoned_copy.clone()];
    expected.sort();
    assert_eq!(removed, expected);
    assert!(live.exists(), "this process's staging directory stays");
    assert!(!abandoned_staging.exists() && !abandoned_copy.exists());
    assert_eq!(store.list().unwrap().len(), 1, "the version stays");
    assert!(store.remove_abandoned().is_empty());
}

#[test]
fn operator_promotes_racing_nightly_swaps_leave_pointer_and_history_consistent() {
    let f = fixture(4);
    f.store.promote(&f.ids[0], "first").unwrap();
    // The night's candidates, trained beforehand (saving artifacts is not what races).
    let candidates: Vec<PathBuf> = (10..40)
        .map(|k| artifact(f._dir.path(), k, None).0)
        .collect();
    let nightly = {
        let store = PolicyStore::open(&f.root).unwrap();
        std::thread::spawn(move || {
            let mut swaps = Vec::new();
            for dir in candidates {
                let expected = store.current_version().unwrap();
                let id = store.add(&dir).unwrap_or_else(|e| panic!("{e}"));
                match store
                    .promote_if_current(expected.as_deref(), &id, "nightly")
                    .unwrap_or_else(|e| panic!("{e}"))
                {
                    Ok(()) => swaps.push((expected, id)),
                    Err(_) => store.reject(&id, "superseded").unwrap(),
                }
            }
            swaps
        })
    };
    let operators: Vec<_> = (0..2)
        .map(|o| {
            let store = PolicyStore::open(&f.root).unwrap();
            let ids = f.ids.clone();
            std::thread::spawn(move || {
                for i in 0..40 {
                    if (i + o) % 3 == 0 {
                        match store.rollback("operator") {
                            Ok(_)
                            | Err(
                                StoreError::NoPrevious { .. } | StoreError::NothingLoads { .. },
                            ) => {}
                            Err(e) => panic!("{e}"),
                        }
                    } else {
                        store
                            .promote(&ids[(i + o) % ids.len()], "operator")
                            .unwrap_or_else(|e| panic!("{e}"));
                    }
                }
            })
        })
        .collect();
    for t in operators {
        t.join().unwrap();
    }
    let swaps = nightly.join().unwrap();
    let entries = f.store.history_entries().unwrap();
    // Each change names the version it replaced: the one the change before it made current.
    let mut current: Option<String> = None;
    for e in &entries {
        if matches!(
            e.action,
            history::Action::Promote | history::Action::Rollback
        ) {
            assert_eq!(e.previous, current, "history out of order at {e:?}");
            current = Some(e.version.clone());
        }
    }
    let pointer = f.store.current_version().unwrap();
    assert_eq!(pointer, current);
    assert_eq!(history::current_stack(&entries).last(), pointer.as_ref());
    assert_eq!(current_id(&f.store), pointer);
    // A nightly swap replaced exactly the version it was trained from.
    for (expected, id) in &swaps {
        let entry = entries
            .iter()
            .find(|e| e.action == history::Action::Promote && e.version == *id)
            .unwrap();
        assert_eq!(entry.previous, *expected);
    }
}

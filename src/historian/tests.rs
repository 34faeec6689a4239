//! Tests of the historian against real SQLite files in temporary directories.

use std::path::Path;

use chrono::{DateTime, Duration, TimeZone, Utc};
use rusqlite::Connection;

use super::export::csv_header;
use super::record::{columns, to_values, LATER_OBSERVATION_ENTRIES_FROM};
use super::schema::{self, CURRENT_VERSION};
use super::*;
use crate::control::observation::{Observation, OBSERVATION_DIM};
use crate::control::{Channel, Mode, PerChannel, Quality, Sample, TickTime};
use crate::dataset::read_transitions;

fn start() -> DateTime<Utc> {
    Utc.with_ymd_and_hms(2023, 11, 15, 9, 0, 0)
        .single()
        .unwrap()
}

/// Tick `k` (10 s apart) in `mode`, with values that differ per tick and field.
fn tick(k: i64, mode: Mode) -> TickRecord {
    let t = start() + Duration::seconds(10 * k);
    let samples = PerChannel::from_fn(|c| {
        Sample::good(
            8.0 + k as f64 + c.index() as f64 / 7.0,
            t - Duration::milliseconds(250),
        )
    });
    let observation = Observation(std::array::from_fn(|i| 0.3 * i as f64 - k as f64 / 3.0));
    let active = mode != Mode::Idle;
    TickRecord {
        time: TickTime::new(t, 3600),
        wall_time: t + Duration::nanoseconds(1_234_567),
        samples,
        read_error: None,
        mode,
        active,
        usable: active,
        observation,
        co2_setpoint_l_min: 2.0 + k as f64 / 9.0,
        reward: active.then_some(5.0 + k as f64 / 11.0),
        policy_version: (mode == Mode::Agent).then(|| "20231114T235900.000Z-abcdef012345".into()),
        reason: None,
        faults: Vec::new(),
        write_error: None,
    }
}

/// Debug text compares NaN equal to NaN and everything else exactly.
fn same(a: &TickRecord, b: &TickRecord) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

fn open(path: &Path) -> (Historian, OpenReport) {
    Historian::open(path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn records_read_back_equal_with_nan_missing_samples_and_every_mode() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("historian.sqlite");
    let (mut h, report) = open(&path);
    assert!(report.created && report.migrated_from.is_none() && report.quarantined.is_none());
    let mut ticks: Vec<TickRecord> = [Mode::Idle, Mode::Agent, Mode::Pi, Mode::Fallback]
        .iter()
        .enumerate()
        .map(|(k, m)| tick(k as i64, *m))
        .collect();
    // A failed read: every sample missing, the observation partly NaN, no reward.
    let failed = &mut ticks[3];
    failed.samples = PerChannel::from_fn(|_| Sample::missing(failed.time.utc));
    failed.read_error = Some("read timed out after 2 s".into());
    failed.reason = Some("tag ph: no value (read failed or timed out)".into());
    failed.faults = vec![
        "tag ph: no value".into(),
        "tag co2_flow_l_min: no value".into(),
    ];
    failed.observation.0[8] = f64::NAN;
    failed.reward = None;
    failed.usable = false;
    failed.write_error = Some("write timed out".into());
    // Odd values: infinity, uncertain and bad qualities, OPC UA's null source time (1601).
    let agent = &mut ticks[1];
    agent.samples[Channel::Irradiance].value = f64::INFINITY;
    agent.samples[Channel::CultureTemperature].quality = Quality::Uncertain;
    agent.samples[Channel::DissolvedOxygen].quality = Quality::Bad;
    agent.samples[Channel::AirFlow].source_time =
        Utc.with_ymd_and_hms(1601, 1, 1, 0, 0, 0).single().unwrap();
    agent.time.utc_offset_s = -7200;
    for t in &ticks {
        h.record(t).unwrap_or_else(|e| panic!("{e}"));
    }
    assert_eq!(h.count().unwrap(), 4);
    let back = h.ticks(start(), start() + Duration::hours(1)).unwrap();
    assert_eq!(back.len(), 4);
    for (written, read) in ticks.iter().zip(&back) {
        assert!(same(written, read), "{written:?}\n{read:?}");
    }
    assert!(back[3].samples.iter().all(|s| s.value.is_nan()));
    let last = h.last_tick().unwrap().unwrap();
    assert!(same(&last, &ticks[3]));
    // Reopening keeps everything.
    drop(h);
    let (h, report) = open(&path);
    assert!(!report.created && report.migrated_from.is_none());
    assert_eq!(h.count().unwrap(), 4);
    h.integrity_check().unwrap();
}

#[test]
fn ticks_select_the_half_open_range_by_tick_time() {
    let dir = tempfile::tempdir().unwrap();
    let (mut h, _) = open(&dir.path().join("h.sqlite"));
    assert!(h.last_tick().unwrap().is_none());
    // Rows come back in the order they were recorded (a_repeated_or_earlier_tick_time_is_kept
    // covers times that go back).
    for k in [0, 1, 2, 3, 4] {
        h.record(&tick(k, Mode::Pi)).unwrap();
    }
    let at = |k: i64| start() + Duration::seconds(10 * k);
    let check = |from: i64, to: i64, expected: &[i64]| {
        let got: Vec<DateTime<Utc>> = h
            .ticks(at(from), at(to))
            .unwrap()
            .iter()
            .map(|t| t.time.utc)
            .collect();
        let expected: Vec<DateTime<Utc>> = expected.iter().map(|k| at(*k)).collect();
        assert_eq!(got, expected, "[{from}, {to})");
    };
    check(0, 5, &[0, 1, 2, 3, 4]);
    check(1, 3, &[1, 2]);
    check(2, 2, &[]);
    check(-100, 1, &[0]);
    let all = h
        .ticks(DateTime::<Utc>::MIN_UTC, DateTime::<Utc>::MAX_UTC)
        .unwrap();
    assert_eq!(all.len(), 5);
    assert_eq!(h.last_tick().unwrap().map(|t| t.time.utc), Some(at(4)));
}

#[test]
fn a_repeated_or_earlier_tick_time_is_kept_in_call_order() {
    let dir = tempfile::tempdir().unwrap();
    let (mut h, _) = open(&dir.path().join("h.sqlite"));
    let first = tick(1, Mode::Pi);
    h.record(&first).unwrap();
    // The plant clock stalls, then jumps back one tick.
    let mut again = tick(1, Mode::Fallback);
    again.co2_setpoint_l_min = 9.0;
    h.record(&again).unwrap();
    let earlier = tick(0, Mode::Pi);
    h.record(&earlier).unwrap();
    assert_eq!(h.count().unwrap(), 3);
    let all = h
        .ticks(DateTime::<Utc>::MIN_UTC, DateTime::<Utc>::MAX_UTC)
        .unwrap();
    assert!(same(&all[0], &first) && same(&all[1], &again) && same(&all[2], &earlier));
    assert!(same(&h.last_tick().unwrap().unwrap(), &earlier));
    // No transition pairs a tick with a repeated or earlier one.
    let mut out = Vec::new();
    let rows = h
        .write_transitions(
            DateTime::<Utc>::MIN_UTC,
            DateTime::<Utc>::MAX_UTC,
            10.0,
            &mut out,
        )
        .unwrap();
    assert_eq!(rows, 0);
}

#[test]
fn transitions_pair_consecutive_ticks_and_never_span_a_gap() {
    let dir = tempfile::tempdir().unwrap();
    let (mut h, _) = open(&dir.path().join("h.sqlite"));
    // Ticks 0..=3, a 50 s gap, ticks 8..=9, then one 1.5 periods after 9 (kept with it).
    let mut ticks: Vec<TickRecord> = [0, 1, 2, 3, 8, 9]
        .iter()
        .map(|k| tick(*k, Mode::Agent))
        .collect();
    let mut late = tick(10, Mode::Agent);
    late.time.utc += Duration::seconds(5);
    ticks.push(late);
    ticks[1].write_error = Some("write refused".into());
    for t in &ticks {
        h.record(t).unwrap();
    }
    let mut out = Vec::new();
    let rows = h
        .write_transitions(start(), start() + Duration::hours(1), 10.0, &mut out)
        .unwrap();
    let read = read_transitions(out.as_slice()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((rows, read.len()), (5, 5), "3 + 2 transitions");
    let pairs: Vec<(DateTime<Utc>, DateTime<Utc>)> =
        read.iter().map(|r| (r.time_utc, r.next_time_utc)).collect();
    let at = |i: usize| ticks[i].time.utc;
    assert_eq!(
        pairs,
        vec![
            (at(0), at(1)),
            (at(1), at(2)),
            (at(2), at(3)),
            (at(4), at(5)),
            (at(5), at(6))
        ]
    );
    assert_eq!(read[0].observation, ticks[0].observation);
    assert_eq!(read[0].next_observation, ticks[1].observation);
    assert_eq!(read[0].action_co2_l_min, ticks[0].co2_setpoint_l_min);
    assert_eq!(read[0].reward, ticks[1].reward.unwrap());
    let usable: Vec<bool> = read.iter().map(|r| r.usable).collect();
    assert_eq!(
        usable,
        vec![true, false, true, true, true],
        "a failed write is not usable"
    );
    assert!(matches!(
        h.write_transitions(start(), start(), 0.0, Vec::new()),
        Err(HistorianError::TickPeriod { .. })
    ));
}

#[test]
fn csv_export_has_the_header_and_one_row_per_tick() {
    let dir = tempfile::tempdir().unwrap();
    let (mut h, _) = open(&dir.path().join("h.sqlite"));
    for k in 0..5 {
        let mut t = tick(k, if k % 2 == 0 { Mode::Pi } else { Mode::Agent });
        if k == 2 {
            t.samples[Channel::Ph] = Sample::missing(t.time.utc);
            t.reward = None;
            t.faults = vec!["a".into(), "b".into()];
        }
        h.record(&t).unwrap();
    }
    let mut out = Vec::new();
    let rows = h
        .export_csv(
            start() + Duration::seconds(10),
            start() + Duration::seconds(50),
            &mut out,
        )
        .unwrap();
    assert_eq!(rows, 4);
    let mut reader = csv::Reader::from_reader(out.as_slice());
    let header: Vec<String> = reader
        .headers()
        .unwrap()
        .iter()
        .map(str::to_owned)
        .collect();
    assert_eq!(header, csv_header());
    assert_eq!(header.len(), columns().len(), "every column exported");
    let records: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(records.len(), 4);
    let cell = |row: usize, name: &str| {
        let i = header.iter().position(|h| h == name).unwrap();
        records[row][i].to_owned()
    };
    assert_eq!(cell(0, "time_utc"), "2023-11-15T09:00:10.000000000Z");
    assert_eq!(cell(0, "mode"), "agent");
    assert_eq!(
        (cell(1, "ph"), cell(1, "ph_quality")),
        ("NaN".into(), "missing".into())
    );
    assert_eq!(
        (cell(1, "reward"), cell(1, "faults")),
        (String::new(), "a; b".into())
    );
    assert_eq!(cell(2, "reward"), (5.0 + 3.0 / 11.0).to_string());
}

#[test]
fn a_file_that_is_not_a_database_is_renamed_aside_with_its_wal() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.sqlite");
    let garbage: Vec<u8> = (0..8192u32).map(|i| (i * 7919 % 251) as u8).collect();
    std::fs::write(&path, &garbage).unwrap();
    std::fs::write(dir.path().join("h.sqlite-wal"), b"torn wal").unwrap();
    let (mut h, report) = open(&path);
    assert!(report.created);
    let moved = report.quarantined.clone().unwrap();
    let name = moved.file_name().unwrap().to_string_lossy().into_owned();
    assert!(name.starts_with("h.sqlite.corrupt-20"), "{name}");
    assert_eq!(
        std::fs::read(&moved).unwrap(),
        garbage,
        "old file kept as it was"
    );
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let wal = format!("{}-wal", moved.display());
    assert_eq!(
        std::fs::read(wal).ok().as_deref(),
        Some(&b"torn wal"[..]),
        "{names:?}"
    );
    let reason = report.quarantine_reason.unwrap();
    assert!(
        reason.contains("not a readable SQLite database"),
        "{reason}"
    );
    h.record(&tick(0, Mode::Pi)).unwrap();
    assert_eq!(h.count().unwrap(), 1);
}

#[test]
fn a_database_of_another_application_or_damaged_is_renamed_aside() {
    let dir = tempfile::tempdir().unwrap();
    let foreign = dir.path().join("foreign.sqlite");
    Connection::open(&foreign)
        .unwrap()
        .execute_batch("CREATE TABLE t (x INTEGER); INSERT INTO t VALUES (1);")
        .unwrap();
    let (_, report) = open(&foreign);
    let reason = report.quarantine_reason.unwrap();
    assert!(reason.contains("another application"), "{reason}");

    // Damage: overwrite the middle of a file of 3000 rows.
    let damaged = dir.path().join("damaged.sqlite");
    {
        let (mut h, _) = open(&damaged);
        for k in 0..3000 {
            h.record(&tick(k, Mode::Pi)).unwrap();
        }
    }
    let mut bytes = std::fs::read(&damaged).unwrap();
    assert!(bytes.len() > 200_000, "{} bytes", bytes.len());
    let middle = bytes.len() / 2 / 4096 * 4096;
    for b in &mut bytes[middle..middle + 4096] {
        *b = 0x5a;
    }
    std::fs::write(&damaged, &bytes).unwrap();
    let (h, report) = open(&damaged);
    assert!(report.created, "{report:?}");
    assert!(report.quarantined.is_some());
    let reason = report.quarantine_reason.unwrap();
    assert!(
        reason.contains("integrity") || reason.contains("malformed"),
        "{reason}"
    );
    assert_eq!(h.count().unwrap(), 0);
}

#[test]
fn a_newer_schema_is_refused_and_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.sqlite");
    {
        let (mut h, _) = open(&path);
        h.record(&tick(0, Mode::Pi)).unwrap();
    }
    Connection::open(&path)
        .unwrap()
        .pragma_update(None, "user_version", CURRENT_VERSION + 1)
        .unwrap();
    let e = Historian::open(&path).unwrap_err();
    assert!(
        matches!(e, HistorianError::SchemaTooNew { found, known, .. } if found == CURRENT_VERSION + 1 && known == CURRENT_VERSION)
    );
    let message = e.to_string();
    assert!(
        message.contains(&format!("schema version {}", CURRENT_VERSION + 1)),
        "{message}"
    );
    assert!(message.contains("h.sqlite"), "{message}");
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains("corrupt")), "{names:?}");
    assert!(matches!(
        Historian::open_read_only(&path),
        Err(HistorianError::SchemaTooNew { .. })
    ));
}

#[test]
fn a_version_1_file_is_migrated_and_keeps_its_rows() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.sqlite");
    let old = tick(0, Mode::Fallback);
    {
        let mut connection = Connection::open(&path).unwrap();
        schema::migrate(&mut connection, &path, 0, 1).unwrap();
        // Version 1 lacks the faults column (2) and the later observation entries (4), which
        // sit at the end of a row.
        let v1 = columns().len() - 1 - (OBSERVATION_DIM - LATER_OBSERVATION_ENTRIES_FROM);
        let v1_columns = &columns()[..v1];
        let mut values = to_values(&old).unwrap();
        values.truncate(v1);
        let sql = format!(
            "INSERT INTO ticks ({}) VALUES ({})",
            v1_columns.join(", "),
            vec!["?"; v1_columns.len()].join(", ")
        );
        connection
            .execute(&sql, rusqlite::params_from_iter(values))
            .unwrap();
        let version: u32 = connection
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(version, 1);
    }
    assert!(matches!(
        Historian::open_read_only(&path),
        Err(HistorianError::SchemaTooOld { found: 1, .. })
    ));
    let (mut h, report) = open(&path);
    assert_eq!((report.created, report.migrated_from), (false, Some(1)));
    let back = h.last_tick().unwrap().unwrap();
    // The entries schema 4 added read back as NaN: such a row is never a training transition.
    let mut expected = old.clone();
    for o in &mut expected.observation.0[LATER_OBSERVATION_ENTRIES_FROM..] {
        *o = f64::NAN;
    }
    assert!(same(&back, &expected), "{back:?}");
    assert!(!back.observation.is_finite());
    let mut new = tick(1, Mode::Fallback);
    new.faults = vec!["tag ph: quality Bad".into()];
    h.record(&new).unwrap();
    assert!(same(&h.last_tick().unwrap().unwrap(), &new));
    // The transition from the migrated row to the new one is exported, marked not usable.
    let mut file = Vec::new();
    let written = h
        .write_transitions(start(), start() + Duration::hours(1), 10.0, &mut file)
        .unwrap();
    let rows = read_transitions(file.as_slice()).unwrap();
    assert_eq!((written, rows.len()), (1, 1));
    assert!(!rows[0].usable, "{:?}", rows[0]);
    drop(h);
    let (_, report) = open(&path);
    assert_eq!(report.migrated_from, None);
}

#[test]
fn read_only_open_reads_beside_a_writer_and_never_creates_or_renames() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.sqlite");
    let e = Historian::open_read_only(&path).unwrap_err();
    assert!(e.to_string().contains("h.sqlite"), "{e}");
    assert!(!path.exists());
    let (mut writer, _) = open(&path);
    writer.record(&tick(0, Mode::Pi)).unwrap();
    let reader = Historian::open_read_only(&path).unwrap_or_else(|e| panic!("{e}"));
    writer.record(&tick(1, Mode::Pi)).unwrap();
    assert_eq!(reader.count().unwrap(), 2, "sees the writer's commits");
    drop((reader, writer));
    // After a clean close (no -wal, -shm left).
    let reader = Historian::open_read_only(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(reader.count().unwrap(), 2);
    drop(reader);
    let garbage = dir.path().join("g.sqlite");
    std::fs::write(&garbage, [0x42u8; 4096]).unwrap();
    assert!(matches!(
        Historian::open_read_only(&garbage),
        Err(HistorianError::NotAHistorian { .. })
    ));
    assert!(garbage.exists(), "left in place");
}

#[test]
fn a_record_from_a_decision_carries_its_fields_and_dataset_tick() {
    use crate::control::{ControlConfig, Controller, Snapshot};
    let mut controller = Controller::new(ControlConfig::default()).unwrap();
    let time = TickTime::new(start(), 3600);
    let snapshot = Snapshot::all_missing(start());
    let decision = controller.step(&snapshot, time);
    let wall = start() + Duration::milliseconds(3);
    let r = TickRecord::new(&snapshot, &decision, time, wall, Some("v1"));
    assert_eq!(
        (r.mode, r.active, r.usable),
        (decision.mode, decision.active, false)
    );
    assert_eq!(r.co2_setpoint_l_min, decision.co2_setpoint_l_min);
    assert_eq!(r.reason, decision.reason.as_ref().map(ToString::to_string));
    assert_eq!(r.faults.len(), decision.faults.len());
    assert!(
        r.faults.iter().any(|f| f.starts_with("tag ph:")),
        "{:?}",
        r.faults
    );
    assert_eq!(r.policy_version.as_deref(), Some("v1"));
    assert!(r.samples.iter().all(|s| s.quality == Quality::Missing));
    let d = r.dataset_tick();
    assert_eq!((d.time, d.mode, d.usable), (time, r.mode, false));
    assert_eq!(d.action_co2_l_min, r.co2_setpoint_l_min);
}

#[test]
fn checkpoints_run_off_the_recording_connection() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.sqlite");
    let (mut h, _) = open(&path);
    let autocheckpoint: i64 = h
        .connection
        .query_row("PRAGMA wal_autocheckpoint", [], |r| r.get(0))
        .unwrap();
    assert_eq!(autocheckpoint, 0, "the writer never checkpoints itself");
    let main_file_bytes = || std::fs::metadata(&path).unwrap().len();
    let before = main_file_bytes();
    for k in 0..i64::from(super::checkpoint::ROWS_PER_CHECKPOINT) + 10 {
        h.record(&tick(k, Mode::Pi)).unwrap();
    }
    // Only a checkpoint moves pages from the WAL into the main file.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while main_file_bytes() <= before && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(main_file_bytes() > before, "{} bytes", main_file_bytes());
    drop(h);
    let wal = dir.path().join("h.sqlite-wal");
    assert!(
        !wal.exists(),
        "the last close checkpoints and removes the WAL"
    );
}

#[test]
fn the_historian_and_its_errors_can_move_to_another_thread() {
    fn send<T: Send>() {}
    send::<Historian>();
    send::<HistorianError>();
    send::<TickRecord>();
}

#[test]
fn the_wal_stays_bounded_while_ticks_are_recorded_without_pause() {
    // A writer that never pauses (a lockstep run records a tick every few milliseconds) leaves
    // a passive checkpoint no moment at which the WAL is wholly copied back: SQLite then never
    // starts the WAL over, and it grows by a few pages per tick for as long as the writer runs.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.sqlite");
    let (mut h, _) = open(&path);
    let wal = dir.path().join("h.sqlite-wal");
    let rows = 40 * i64::from(super::checkpoint::ROWS_PER_CHECKPOINT);
    let mut largest = 0;
    for k in 0..rows {
        h.record(&tick(k, Mode::Pi)).unwrap();
        largest = largest.max(std::fs::metadata(&wal).map(|m| m.len()).unwrap_or(0));
    }
    // Without the truncating checkpoint: 77 MB here, ≈ 9.7 kB a row. With it the WAL is
    // truncated once above the limit, and grows meanwhile by what the writer records while a
    // checkpoint copies.
    assert!(
        largest < 4 * super::checkpoint::WAL_LIMIT_BYTES,
        "the WAL reached {largest} bytes over {rows} rows"
    );
    drop(h);
    assert!(
        !wal.exists(),
        "the last close checkpoints and removes the WAL"
    );
}

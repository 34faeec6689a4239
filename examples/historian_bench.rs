//! Measures the historian: the latency of `Historian::record` (one committed row per tick, WAL,
//! `synchronous=NORMAL`) over a run of ticks, then the cost of reopening the file (its
//! integrity check reads it whole), of reading the ticks back and of the transition export.
//!
//! The daemon records one row per 10 s tick; here rows come back to back (the worst case: the
//! checkpoint thread then syncs while the next rows are written) or with a pause between them
//! that gives each checkpoint time to finish, as the daemon's period does.
//!
//! `cargo run --release --example historian_bench [rows, default 10000] [pause between rows,
//! ms, default 0] [directory, default a temporary one]`

use std::time::Instant;

use chrono::{Duration, TimeZone, Utc};
use phagent::control::observation::Observation;
use phagent::control::{Mode, PerChannel, Quality, Sample, TickTime};
use phagent::historian::{Historian, TickRecord};

fn tick(k: i64) -> TickRecord {
    let start = Utc
        .with_ymd_and_hms(2023, 11, 14, 0, 0, 0)
        .single()
        .unwrap_or_default();
    let t = start + Duration::seconds(10 * k);
    let phase = k as f64 / 8640.0 * std::f64::consts::TAU;
    let samples = PerChannel::from_fn(|c| Sample {
        value: 8.0 + phase.sin() * (c.index() + 1) as f64,
        quality: Quality::Good,
        source_time: t - Duration::milliseconds(300),
    });
    let mode = [Mode::Idle, Mode::Agent, Mode::Pi, Mode::Fallback][(k / 100 % 4) as usize];
    TickRecord {
        time: TickTime::new(t, 3600),
        wall_time: t + Duration::milliseconds(12),
        samples,
        read_error: None,
        mode,
        active: mode != Mode::Idle,
        usable: mode == Mode::Agent,
        observation: Observation(std::array::from_fn(|i| phase.cos() * i as f64)),
        co2_setpoint_l_min: 5.0 + 5.0 * phase.sin(),
        reward: Some(4.0 + phase.cos()),
        policy_version: Some("20231113T235900.000Z-0123456789ab".to_owned()),
        reason: (mode == Mode::Fallback).then(|| "tag ph: value 15 outside [4, 12]".to_owned()),
        faults: Vec::new(),
        write_error: None,
    }
}

fn percentile(sorted_us: &[f64], p: f64) -> f64 {
    let i = ((sorted_us.len() as f64 - 1.0) * p).round() as usize;
    sorted_us.get(i).copied().unwrap_or(f64::NAN)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let rows: i64 = args
        .next()
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(10_000);
    let pause_ms: u64 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(0);
    let temporary = tempfile::tempdir()?;
    let dir = args
        .next()
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| temporary.path().to_owned());
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("historian_bench.sqlite");
    for side in ["", "-wal", "-shm"] {
        let _ = std::fs::remove_file(format!("{}{side}", path.display()));
    }
    let (mut historian, _) = Historian::open(&path)?;
    let mut latencies_us = Vec::with_capacity(rows as usize);
    for k in 0..rows {
        let record = tick(k);
        let started = Instant::now();
        historian.record(&record)?;
        latencies_us.push(started.elapsed().as_secs_f64() * 1e6);
        if pause_ms > 0 {
            std::thread::sleep(std::time::Duration::from_millis(pause_ms));
        }
    }
    let mut sorted = latencies_us.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "record: {rows} rows, {pause_ms} ms apart, in {}: p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs",
        path.display(),
        percentile(&sorted, 0.5),
        percentile(&sorted, 0.99),
        percentile(&sorted, 0.999),
        sorted.last().copied().unwrap_or(f64::NAN)
    );
    let slow: Vec<(usize, f64)> = latencies_us
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, us)| *us > 1000.0)
        .collect();
    println!(
        "records over 1 ms: {} (row: µs) {:?}",
        slow.len(),
        slow.iter()
            .take(12)
            .map(|(k, us)| (*k, us.round()))
            .collect::<Vec<_>>()
    );
    drop(historian);
    let bytes = std::fs::metadata(&path)?.len();
    let started = Instant::now();
    let (historian, _) = Historian::open(&path)?;
    println!(
        "reopen with integrity check: {:.0} ms ({:.1} MB, {} bytes per row)",
        started.elapsed().as_secs_f64() * 1e3,
        bytes as f64 / 1e6,
        bytes / rows.max(1) as u64
    );
    let (from, to) = (
        chrono::DateTime::<Utc>::MIN_UTC,
        chrono::DateTime::<Utc>::MAX_UTC,
    );
    let started = Instant::now();
    let read = historian.ticks(from, to)?.len();
    println!(
        "read back {read} ticks: {:.0} ms",
        started.elapsed().as_secs_f64() * 1e3
    );
    let started = Instant::now();
    let transitions = historian.write_transitions(from, to, 10.0, std::io::sink())?;
    println!(
        "transition export of {transitions} rows: {:.0} ms",
        started.elapsed().as_secs_f64() * 1e3
    );
    Ok(())
}

//! `phagent run` as a process through a June day of the real sim-plant server in lockstep while
//! the server's fault schedule acts on the field: every measurement tag frozen, of bad quality,
//! NaN and out of range in turn, a pH recalibration step of +0.3 and of −0.3, a stuck CO2
//! valve, and the plant clock set back over the nightly job's time and forward again.
//!
//! Asserted: what the plant sees (the true pH stays in its band, the CO2 setpoint is always a
//! finite value in [0, 10] L/min and the daemon keeps writing it), what the daemon records and
//! logs (a fallback naming the faulty tag within the ticks its check needs, control back after
//! the fault, the stuck valve raised and cleared, both clock jumps, a nightly job not started
//! twice for one date), and a historian row for every tick.

use std::time::Duration;

use phagent::control::{Channel, Mode};
use phagent::historian::Historian;
use sim_plant::model::Site;

use super::support::{self, audit_events, of_kind, phagent};

/// Plant seconds of local 09:00 after the scenario's start (local midnight).
const FIRST_WINDOW_S: u64 = 9 * 3600;
/// Each tag fault lasts this long, s.
const TAG_FAULT_S: u64 = 180;
/// Tag faults start this far apart, s.
const TAG_SLOT_S: u64 = 600;
/// The daemon starts at local 08:30 and runs to 16:30.
const DAEMON_START_S: i64 = 8 * 3600 + 1800;
const DAEMON_TICKS: u64 = 8 * 360;

/// `(served tag, daemon channel, out-of-range value)` of every measurement the daemon reads.
const TAGS: [(&str, &str, f64); 7] = [
    ("ph_s2", "ph", 15.0),
    ("irradiance_w_m2", "irradiance_w_m2", 5000.0),
    ("culture_temperature_c", "culture_temperature_c", 250.0),
    (
        "dissolved_oxygen_s2_percent",
        "dissolved_oxygen_percent",
        1000.0,
    ),
    ("air_flow_l_min", "air_flow_l_min", 5000.0),
    ("dilution_flow_l_min", "dilution_flow_l_min", 5000.0),
    ("co2_flow_l_min", "co2_flow_l_min", 500.0),
];
const KINDS: [&str; 4] = ["freeze", "bad_quality", "nan", "out_of_range"];

struct TagWindow {
    tag: &'static str,
    channel: &'static str,
    kind: &'static str,
    at_s: u64,
}

impl TagWindow {
    /// Ticks after the start the check needs: a frozen value only fails once older than the
    /// 30 s maximum age.
    fn detection_s(&self) -> u64 {
        if self.kind == "freeze" {
            50
        } else {
            10
        }
    }
}

fn tag_windows() -> Vec<TagWindow> {
    let mut windows = Vec::new();
    for (t, &(tag, channel, _)) in TAGS.iter().enumerate() {
        for (k, &kind) in KINDS.iter().enumerate() {
            let slot = (t * KINDS.len() + k) as u64;
            windows.push(TagWindow {
                tag,
                channel,
                kind,
                at_s: FIRST_WINDOW_S + slot * TAG_SLOT_S,
            });
        }
    }
    windows
}

/// After the 28 tag windows (09:00–13:40): recalibrations, the stuck valve, the clock.
const RECAL_UP_S: u64 = 13 * 3600 + 40 * 60;
const RECAL_DOWN_S: u64 = 14 * 3600 + 10 * 60;
const RECAL_S: u64 = 900;
const STUCK_S: u64 = 14 * 3600 + 40 * 60;
const STUCK_FOR_S: u64 = 300;
/// The nightly job's time (local 15:00), the clock set back 1 h at 15:20 (so 15:00 comes
/// again at 16:00 plant time) and forward 3 h at 16:10 (a forward jump is told from a stalled
/// loop by the wall time at the configured plant seconds per wall second: at the tests' 3 ms
/// ticks 3 h are 3.2 wall seconds, more than any stall of a busy test machine).
const NIGHTLY_AT: &str = "15:00";
const CLOCK_BACK_S: u64 = 15 * 3600 + 20 * 60;
const CLOCK_FORWARD_S: u64 = 16 * 3600 + 10 * 60;

fn fault_schedule() -> String {
    let mut text = String::new();
    for w in tag_windows() {
        text.push_str(&format!(
            "[[faults]]\nat_s = {}\nkind = \"{}\"\ntag = \"{}\"\nduration_s = {TAG_FAULT_S}\n",
            w.at_s, w.kind, w.tag
        ));
        if w.kind == "out_of_range" {
            let value = TAGS.iter().find(|t| t.0 == w.tag).map_or(0.0, |t| t.2);
            text.push_str(&format!("value = {value:?}\n"));
        }
    }
    for (at, offset) in [(RECAL_UP_S, 0.3), (RECAL_DOWN_S, -0.3)] {
        text.push_str(&format!(
            "[[faults]]\nat_s = {at}\nkind = \"recalibration\"\ntag = \"ph_s2\"\n\
             value = {offset}\nduration_s = {RECAL_S}\n"
        ));
    }
    text.push_str(&format!(
        "[[faults]]\nat_s = {STUCK_S}\nkind = \"stuck_actuator\"\nduration_s = {STUCK_FOR_S}\n\
         [[faults]]\nat_s = {CLOCK_BACK_S}\nkind = \"clock_jump\"\nvalue = -3600\n\
         [[faults]]\nat_s = {CLOCK_FORWARD_S}\nkind = \"clock_jump\"\nvalue = 10800\n"
    ));
    text
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_field_fault_of_a_day_falls_back_recovers_and_keeps_the_plant_in_band() {
    let server = support::start(support::server_config_with(
        "june-21",
        11,
        false,
        true,
        &fault_schedule(),
    ))
    .await;
    let start_utc = server.with_plant(|p| {
        while p.elapsed_s() < DAEMON_START_S {
            p.advance(60);
        }
        p.simulation().start_time().utc
    });
    let dir = tempfile::tempdir().unwrap();
    let config = support::write_daemon_config(
        dir.path(),
        &server,
        0.003,
        &format!(
            "[nightly]\nat_local = \"{NIGHTLY_AT}\"\nepochs = 1\nsteps_per_epoch = 10\n\
             train_epochs = 1\ntrain_steps_per_epoch = 10\ntime_limit_s = 300.0\n"
        ),
    );
    let mut child = tokio::process::Command::new(phagent())
        .args(["run", "--config"])
        .arg(&config)
        .args(["--max-ticks", &DAEMON_TICKS.to_string()])
        .env("OMP_NUM_THREADS", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The plant's truth, once per plant tick, while the daemon runs.
    let mut truth: Vec<(i64, f64, bool)> = Vec::new();
    let status = loop {
        let (elapsed, ph, plc_local) = server.with_plant(|p| {
            let sim = p.simulation();
            (
                p.elapsed_s(),
                sim.truth().ph(Site::S2),
                sim.plc_local_control_active(),
            )
        });
        if truth.last().is_none_or(|l| l.0 != elapsed) {
            truth.push((elapsed, ph, plc_local));
        }
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    };
    let stderr = {
        use tokio::io::AsyncReadExt;
        let mut text = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut text).await;
        }
        text
    };
    assert!(status.success(), "phagent run failed:\n{stderr}");

    let historian = Historian::open_read_only(&dir.path().join("state/historian.sqlite")).unwrap();
    let rows = historian
        .ticks(
            chrono::DateTime::<chrono::Utc>::MIN_UTC,
            chrono::DateTime::<chrono::Utc>::MAX_UTC,
        )
        .unwrap();
    assert_eq!(rows.len() as u64, DAEMON_TICKS, "a row for every tick");
    for r in &rows {
        assert!(
            r.co2_setpoint_l_min.is_finite() && (0.0..=10.0).contains(&r.co2_setpoint_l_min),
            "setpoint {} at {}",
            r.co2_setpoint_l_min,
            r.time.utc
        );
        assert!(
            r.read_error.is_none() && r.write_error.is_none(),
            "field ok"
        );
    }
    // Rows by plant second of the PLC clock (unique before the clock is set back).
    let at = |s: u64| {
        rows.iter()
            .find(|r| (r.time.utc - start_utc).num_seconds() >= s as i64)
            .unwrap_or_else(|| panic!("no row at {s} s"))
    };
    let rows_in = |from: u64, to: u64| {
        rows.iter().filter(move |r| {
            let s = (r.time.utc - start_utc).num_seconds();
            s >= from as i64 && s < to as i64
        })
    };
    for w in tag_windows() {
        let what = format!("{} {}", w.kind, w.tag);
        assert_ne!(at(w.at_s - 10).mode, Mode::Idle, "{what}: active before");
        for r in rows_in(w.at_s + w.detection_s(), w.at_s + TAG_FAULT_S) {
            assert_eq!(r.mode, Mode::Fallback, "{what} at {}", r.time.utc);
            let reason = r.reason.as_deref().unwrap_or_default();
            assert!(
                reason.contains(&format!("tag {}:", w.channel)),
                "{what}: reason {reason:?}"
            );
        }
        let after = at(w.at_s + TAG_FAULT_S + 60);
        assert_eq!(after.mode, Mode::Pi, "{what}: control back a minute after");
    }
    // The true pH stays in the band while the tags are faulty (09:00–13:40) and while the
    // valve sticks.
    let worst = |from: u64, to: u64| {
        truth
            .iter()
            .filter(|t| t.0 >= from as i64 && t.0 < to as i64)
            .map(|t| (t.1 - 8.0).abs())
            .fold(0.0, f64::max)
    };
    let tag_worst = worst(FIRST_WINDOW_S, RECAL_UP_S);
    assert!(tag_worst <= 0.3, "pH off by {tag_worst} under tag faults");
    let stuck_worst = worst(STUCK_S, STUCK_S + STUCK_FOR_S + 300);
    assert!(
        stuck_worst <= 0.3,
        "pH off by {stuck_worst} with the valve stuck"
    );
    assert!(
        truth
            .iter()
            .filter(|t| t.0 >= FIRST_WINDOW_S as i64)
            .all(|t| !t.2),
        "the daemon held the valve all day (the PLC never took over)"
    );
    // A recalibration step is a step of the measured pH: the nominal PI (the paper's slow
    // gains) has taken back more than half of it within the quarter hour, without overshoot
    // (with less CO2 the pH rises only as fast as photosynthesis takes up carbon). The true
    // pH moves by the step (the instrument says so) and no further.
    for (from, step) in [(RECAL_UP_S, 0.3_f64), (RECAL_DOWN_S, -0.3)] {
        let last: Vec<_> = rows_in(from + RECAL_S - 120, from + RECAL_S).collect();
        let n = last.len().max(1) as f64;
        let error = last
            .iter()
            .map(|r| r.samples[Channel::Ph].value - 8.0)
            .sum::<f64>()
            / n;
        let setpoint = last.iter().map(|r| r.co2_setpoint_l_min).sum::<f64>() / n;
        eprintln!(
            "recalibration {step:+}: after {} s measured pH error {error:+.3}, CO2 {setpoint:.2} L/min",
            RECAL_S - 60
        );
        let overshoot = error * step.signum() < -0.05;
        assert!(
            error.abs() <= 0.5 * step.abs() && !overshoot,
            "recalibration {step:+}: measured pH {error:+.3} off with CO2 at {setpoint:.2} L/min"
        );
        let shifted = worst(from + RECAL_S - 120, from + RECAL_S);
        assert!(
            shifted <= step.abs() + 0.15,
            "recalibration {step:+}: true pH off by {shifted}"
        );
    }
    let truth_worst = worst(FIRST_WINDOW_S, DAEMON_START_S as u64 + DAEMON_TICKS * 10);
    eprintln!(
        "true pH off by at most {tag_worst:.3} under tag faults, {stuck_worst:.3} with the valve stuck, {truth_worst:.3} all day"
    );

    let events = audit_events(&dir.path().join("log"));
    let mismatch = of_kind(&events, "actuator_mismatch");
    assert_eq!(mismatch.len(), 1, "the stuck valve raised once:\n{stderr}");
    assert_eq!(
        of_kind(&events, "actuator_recovered").len(),
        1,
        "and cleared"
    );
    let jumps = of_kind(&events, "plant_clock_jumped");
    assert_eq!(jumps.len(), 2, "{jumps:?}");
    assert!((jumps[0]["jump_s"].as_f64().unwrap() + 3600.0).abs() < 1.0);
    assert!((jumps[1]["jump_s"].as_f64().unwrap() - 10800.0).abs() < 1.0);
    assert_eq!(
        of_kind(&events, "nightly_started").len(),
        1,
        "one job for the date"
    );
    assert_eq!(
        of_kind(&events, "nightly_skipped").len(),
        1,
        "15:00 came again after the clock went back:\n{stderr}"
    );
    for w in tag_windows() {
        let named = events.iter().any(|e| {
            (e["event"] == "mode_changed" || e["event"] == "fallback_reason")
                && e.to_string().contains(&format!("tag {}:", w.channel))
        });
        assert!(named, "the audit log names {} of {}", w.kind, w.tag);
    }
    server.shutdown().await.unwrap();
}

//! The report of one plant day from the daemon's own records: `phagent report --day D`, and
//! `state/reports/YYYY-MM-DD.md` (with its PNGs in `YYYY-MM-DD/`) that the daemon writes after
//! each night. An operator reads what the day and the night did without reading JSON.
//!
//! Inputs: the historian's ticks of the local day (opened read-only) and the policy store's
//! history of the night that follows it (the candidate, the gate's verdict and why). Indices are
//! the study's own ([`closed_loop::compute_indices`]) on the measured pH (a tick without a valid
//! pH does not count); plots are the study's day plots ([`write_day_plots`]).

use std::path::{Path, PathBuf};

use chrono::{DateTime, Duration, NaiveDate, Utc};
use serde::Serialize;

use crate::closed_loop::{self, IndexTick};
use crate::control::{Channel, Mode, Quality, Sample};
use crate::historian::{Historian, HistorianError, TickRecord};
use crate::policy_store::history::{Action, HistoryEntry};
use crate::study::plots::{write_day_plots, ControllerTrace, PlotError, TracePoint};

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The historian cannot be read.
    #[error(transparent)]
    Historian(#[from] HistorianError),
    /// The policy store's history cannot be read.
    #[error(transparent)]
    Store(#[from] crate::policy_store::StoreError),
    /// The plots could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// The report file cannot be written where it goes.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// The report's directory cannot be made.
    #[error("report directory {}: {error}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The historian has no tick of that day.
    #[error("historian: no tick on local date {0}")]
    NoTicks(NaiveDate),
}

/// The measured-pH indices of one day (what an operator computes from the historian).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct DayIndices {
    /// Local date.
    pub date: String,
    /// Σ|e|·Ts over active ticks, measured pH, pH·s.
    pub iae_ph_s: f64,
    /// Σ|Δu| over consecutive active ticks, L/min.
    pub cce_l_min: f64,
    /// Largest |e| over active ticks, pH.
    pub max_abs_error_ph: f64,
    /// Share of active ticks with |e| ≤ 0.1.
    pub within_0_1_fraction: f64,
    /// Ticks per mode: idle, agent, pid, fallback.
    pub mode_ticks: [u32; 4],
}

/// One tick as the indices need it.
pub struct IndexInput {
    /// Local date.
    pub date: NaiveDate,
    /// Controller active.
    pub active: bool,
    /// Setpoint − measured pH (NaN: no valid pH).
    pub error_ph: f64,
    /// CO2 setpoint written, L/min.
    pub setpoint_l_min: f64,
    /// Who set it.
    pub mode: Mode,
}

impl IndexInput {
    /// The input of a historian row, `setpoint_ph` the controller's.
    pub fn of_record(r: &TickRecord, setpoint_ph: f64) -> IndexInput {
        IndexInput {
            date: r.time.local_date(),
            active: r.active,
            error_ph: setpoint_ph - good(r.sample(Channel::Ph)),
            setpoint_l_min: r.co2_setpoint_l_min,
            mode: r.mode,
        }
    }
}

fn mode_index(mode: Mode) -> usize {
    match mode {
        Mode::Idle => 0,
        Mode::Agent => 1,
        Mode::Pi => 2,
        Mode::Fallback => 3,
    }
}

/// The indices of each local day, by the study's own [`closed_loop::compute_indices`] on the
/// measured error (a tick without a valid pH does not count), and the ticks per mode.
pub fn per_day(ticks: &[IndexInput], tick_period_s: f64) -> Vec<DayIndices> {
    let mut days = Vec::new();
    for day in ticks.chunk_by(|a, b| a.date == b.date) {
        let mut mode_ticks = [0; 4];
        for t in day {
            mode_ticks[mode_index(t.mode)] += 1;
        }
        let measured: Vec<IndexTick> = day
            .iter()
            .filter(|t| t.error_ph.is_finite())
            .map(|t| IndexTick {
                active: t.active,
                activated: false,
                true_error_ph: t.error_ph,
                measured_error_ph: t.error_ph,
                co2_setpoint_l_min: t.setpoint_l_min,
                fallback: t.mode == Mode::Fallback,
                irradiance_w_m2: f64::NAN,
            })
            .collect();
        let indices = closed_loop::compute_indices(
            &measured,
            tick_period_s,
            &closed_loop::RunTotals::default(),
        );
        days.push(DayIndices {
            date: day[0].date.to_string(),
            iae_ph_s: indices.iae_ph_s,
            cce_l_min: indices.cce_l_min,
            max_abs_error_ph: indices.max_abs_error_ph,
            within_0_1_fraction: indices.within_0_1_fraction,
            mode_ticks,
        });
    }
    days
}

/// A sample's value when its quality is good, else NaN.
fn good(s: &Sample) -> f64 {
    if s.quality == Quality::Good {
        s.value
    } else {
        f64::NAN
    }
}

/// The day plots' trace of `rows` (one local day of the historian).
pub fn trace_of_records(label: &str, rows: &[&TickRecord], setpoint_ph: f64) -> ControllerTrace {
    ControllerTrace {
        controller: label.into(),
        points: rows
            .iter()
            .map(|r| TracePoint {
                local_time_h: r.time.local_seconds_of_day() / 3600.0,
                measured_ph: good(r.sample(Channel::Ph)),
                true_ph: f64::NAN,
                setpoint_ph,
                co2_setpoint_l_min: r.co2_setpoint_l_min,
                irradiance_w_m2: good(r.sample(Channel::Irradiance)),
                dilution_flow_l_min: good(r.sample(Channel::DilutionFlow)),
                reward: r.reward.unwrap_or(f64::NAN),
                active: r.active,
            })
            .collect(),
    }
}

/// What one day and its night did.
#[derive(Clone, Debug, Serialize)]
pub struct DayReport {
    /// The local date.
    pub date: NaiveDate,
    /// Ticks recorded.
    pub ticks: usize,
    /// The indices on the measured pH.
    pub indices: DayIndices,
    /// Ticks whose field read failed.
    pub read_failures: usize,
    /// Ticks whose setpoint write failed.
    pub write_failures: usize,
    /// Fallback ticks by reason, most frequent first.
    pub fallback_reasons: Vec<(String, usize)>,
    /// Policy versions that acted during the day.
    pub policy_versions: Vec<String>,
    /// The policy store's history of the night after the day (its candidate and verdict).
    pub night: Vec<HistoryEntry>,
    /// The plots written.
    pub plots: Vec<PathBuf>,
}

/// Seconds of the local day from which a night closes the day it starts on.
const NOON_S: u32 = 12 * 3600;

/// The local date on which the night closing `day` starts, for nights at `night_at_s` seconds
/// of the local day (`nightly.at_local`): `day` itself for a night from noon on (23:59, the
/// default), the date after it for a night before noon (one after midnight).
pub fn night_date(day: NaiveDate, night_at_s: u32) -> NaiveDate {
    if night_at_s >= NOON_S {
        day
    } else {
        day + Duration::days(1)
    }
}

/// The day closed by the night that started on the local date `night` (the inverse of
/// [`night_date`]): the day a night's report is about.
pub fn day_closed_by(night: NaiveDate, night_at_s: u32) -> NaiveDate {
    if night_at_s >= NOON_S {
        night
    } else {
        night - Duration::days(1)
    }
}

/// The ticks of the local day `date` and of the two days after it, in time order (a window
/// around them, then filtered by the ticks' own offsets): the day, the night that closes it
/// and the next night, wherever in those days the nights fall.
pub fn ticks_of_day_and_after(
    historian: &Historian,
    date: NaiveDate,
) -> Result<Vec<TickRecord>, ReportError> {
    let midnight = date.and_time(chrono::NaiveTime::MIN).and_utc();
    let rows = historian.ticks(midnight - Duration::days(1), midnight + Duration::days(4))?;
    let last = date + Duration::days(2);
    Ok(rows
        .into_iter()
        .filter(|r| (date..=last).contains(&r.time.local_date()))
        .collect())
}

/// The wall time at which the night starting on the local date `night` began: the first tick
/// of that date at or after `night_at_s` (when the nightly job falls due).
fn night_start(rows: &[TickRecord], night: NaiveDate, night_at_s: u32) -> Option<DateTime<Utc>> {
    rows.iter()
        .find(|r| {
            r.time.local_date() == night && r.time.local_seconds_of_day() >= f64::from(night_at_s)
        })
        .map(|r| r.wall_time)
}

/// The wall-time window of the night closing `day` (`rows`: ticks of the day and the two after
/// it, [`ticks_of_day_and_after`]; nights at `night_at_s`): from its start to the next night's
/// (open while there is none).
pub fn night_window(
    rows: &[TickRecord],
    day: NaiveDate,
    night_at_s: u32,
) -> Option<(DateTime<Utc>, Option<DateTime<Utc>>)> {
    let night = night_date(day, night_at_s);
    Some((
        night_start(rows, night, night_at_s)?,
        night_start(rows, night + Duration::days(1), night_at_s),
    ))
}

/// The report of `date` from `rows` (its ticks) and the store's `history` within `window`
/// (wall times: the night's start and the next night's, [`night_window`]); the plots go into
/// `plots_dir` when given.
pub fn build(
    date: NaiveDate,
    rows: &[TickRecord],
    history: &[HistoryEntry],
    window: Option<(DateTime<Utc>, Option<DateTime<Utc>>)>,
    setpoint_ph: f64,
    tick_period_s: f64,
    plots_dir: Option<&Path>,
) -> Result<DayReport, ReportError> {
    if rows.is_empty() {
        return Err(ReportError::NoTicks(date));
    }
    let inputs: Vec<IndexInput> = rows
        .iter()
        .map(|r| IndexInput::of_record(r, setpoint_ph))
        .collect();
    let indices = per_day(&inputs, tick_period_s)
        .into_iter()
        .next()
        .unwrap_or_default();
    let mut fallback_reasons: Vec<(String, usize)> = Vec::new();
    for r in rows.iter().filter(|r| r.mode == Mode::Fallback) {
        let reason = r.reason.clone().unwrap_or_else(|| "unknown".into());
        match fallback_reasons.iter_mut().find(|(k, _)| *k == reason) {
            Some((_, n)) => *n += 1,
            None => fallback_reasons.push((reason, 1)),
        }
    }
    fallback_reasons.sort_by_key(|(_, n)| std::cmp::Reverse(*n));
    let mut policy_versions: Vec<String> = Vec::new();
    for v in rows.iter().filter_map(|r| r.policy_version.as_ref()) {
        if !policy_versions.contains(v) {
            policy_versions.push(v.clone());
        }
    }
    // The night after the day: the store's entries from the wall time of the night's first
    // tick to that of the next night's (the policy store keeps wall times; a night ends before
    // the next one can start).
    let night: Vec<HistoryEntry> = match window {
        Some((start, end)) => history
            .iter()
            .filter(|e| e.time >= start && end.is_none_or(|end| e.time < end))
            .cloned()
            .collect(),
        None => Vec::new(),
    };
    let plots = match plots_dir {
        Some(dir) => {
            let refs: Vec<&TickRecord> = rows.iter().collect();
            write_day_plots(dir, &[trace_of_records("daemon", &refs, setpoint_ph)])?
        }
        None => Vec::new(),
    };
    Ok(DayReport {
        date,
        ticks: rows.len(),
        indices,
        read_failures: rows.iter().filter(|r| r.read_error.is_some()).count(),
        write_failures: rows.iter().filter(|r| r.write_error.is_some()).count(),
        fallback_reasons,
        policy_versions,
        night,
        plots,
    })
}

impl DayReport {
    /// The report as Markdown.
    pub fn markdown(&self) -> String {
        let i = &self.indices;
        let hours = |n: u32| f64::from(n) * 10.0 / 3600.0;
        let mut s = format!(
            "# Plant day {}\n\n{} ticks recorded.\n\n## Control\n\n| IAE (pH·s) | CCE (L/min) | max \\|e\\| (pH) | within ±0.1 |\n|---|---|---|---|\n| {:.1} | {:.1} | {:.3} | {:.1} % |\n\nModes (ticks; hours at 10 s): idle {} ({:.1} h), agent {} ({:.1} h), PI {} ({:.1} h), fallback {} ({:.1} h).\n",
            self.date,
            self.ticks,
            i.iae_ph_s,
            i.cce_l_min,
            i.max_abs_error_ph,
            100.0 * i.within_0_1_fraction,
            i.mode_ticks[0],
            hours(i.mode_ticks[0]),
            i.mode_ticks[1],
            hours(i.mode_ticks[1]),
            i.mode_ticks[2],
            hours(i.mode_ticks[2]),
            i.mode_ticks[3],
            hours(i.mode_ticks[3]),
        );
        s.push_str(&format!(
            "\nField: {} failed reads, {} failed writes.\n",
            self.read_failures, self.write_failures
        ));
        if self.fallback_reasons.is_empty() {
            s.push_str("\nNo fallback tick.\n");
        } else {
            s.push_str("\nFallbacks by reason:\n\n");
            for (reason, n) in &self.fallback_reasons {
                s.push_str(&format!("- {n} ticks: {reason}\n"));
            }
        }
        s.push_str(&format!(
            "\nPolicies that acted: {}.\n\n## The night\n\n",
            if self.policy_versions.is_empty() {
                "none (the PI)".to_string()
            } else {
                self.policy_versions.join(", ")
            }
        ));
        if self.night.is_empty() {
            s.push_str("The policy store has no entry for the night.\n");
        }
        for e in &self.night {
            let what = match e.action {
                Action::Add => "candidate stored",
                Action::Promote => "ACCEPTED and made current",
                Action::Rollback => "rolled back to",
                Action::Reject => "REJECTED",
            };
            s.push_str(&format!(
                "- {} {what}: `{}` — {}\n",
                e.time.format("%Y-%m-%d %H:%M:%S UTC"),
                e.version,
                e.reason
            ));
        }
        if !self.plots.is_empty() {
            s.push_str("\n## Plots\n\n");
            for p in &self.plots {
                let name = p
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let dir = p
                    .parent()
                    .and_then(|d| d.file_name())
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                s.push_str(&format!("![{name}]({dir}/{name})\n"));
            }
        }
        s
    }
}

/// Writes the report of `date` from the state directory `state_dir` into `out_dir`
/// (`YYYY-MM-DD.md` and the PNGs in `YYYY-MM-DD/`): the historian opened read-only, the
/// policy store's history read if there is one; the night that closes the day is the one of
/// nights at `night_at_s` seconds of the local day ([`night_date`]).
pub fn write_day_report(
    state_dir: &Path,
    date: NaiveDate,
    setpoint_ph: f64,
    tick_period_s: f64,
    night_at_s: u32,
    out_dir: &Path,
) -> Result<DayReport, ReportError> {
    let historian_path = state_dir.join(crate::daemon::recorder::HISTORIAN_FILE);
    let historian = Historian::open_read_only(&historian_path)?;
    let mut rows = ticks_of_day_and_after(&historian, date)?;
    let window = night_window(&rows, date, night_at_s);
    rows.retain(|r| r.time.local_date() == date);
    let store_dir = state_dir.join(crate::daemon::POLICIES_DIR);
    let history = if store_dir.is_dir() {
        crate::policy_store::PolicyStore::open_existing(&store_dir)?.history_entries()?
    } else {
        Vec::new()
    };
    let plots_dir = out_dir.join(date.to_string());
    let report = build(
        date,
        &rows,
        &history,
        window,
        setpoint_ph,
        tick_period_s,
        Some(&plots_dir),
    )?;
    let path = out_dir.join(format!("{date}.md"));
    std::fs::create_dir_all(out_dir).map_err(|error| ReportError::Write {
        path: out_dir.to_owned(),
        error,
    })?;
    crate::output::write_whole(&path, &[&historian_path], report.markdown().as_bytes())?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use chrono::TimeZone;

    use super::*;
    use crate::control::{Observation, PerChannel, TickTime};

    /// 16 November 2023, the day the tests report on.
    fn day() -> NaiveDate {
        NaiveDate::from_ymd_opt(2023, 11, 16).unwrap_or_default()
    }

    /// A tick a minute from local midnight of `day()` (UTC+1) for three days, each recorded
    /// 5 s after its tick time.
    fn three_days_of_minute_ticks() -> Vec<TickRecord> {
        let offset_s = 3600;
        let midnight_utc = Utc
            .with_ymd_and_hms(2023, 11, 15, 23, 0, 0)
            .single()
            .unwrap_or_default();
        (0..3 * 1440)
            .map(|k| {
                let utc = midnight_utc + Duration::minutes(k);
                TickRecord {
                    time: TickTime::new(utc, offset_s),
                    wall_time: utc + Duration::seconds(5),
                    samples: PerChannel::from_fn(|_| Sample::good(8.0, utc)),
                    read_error: None,
                    mode: Mode::Pi,
                    active: false,
                    usable: false,
                    observation: Observation([0.0; crate::control::observation::OBSERVATION_DIM]),
                    co2_setpoint_l_min: 0.0,
                    reward: None,
                    policy_version: None,
                    reason: None,
                    faults: Vec::new(),
                    write_error: None,
                }
            })
            .collect()
    }

    /// The wall time of the tick at `hh:mm` local, `days` after `day()`.
    fn wall(days: i64, hh: i64, mm: i64) -> DateTime<Utc> {
        Utc.with_ymd_and_hms(2023, 11, 15, 23, 0, 5)
            .single()
            .unwrap_or_default()
            + Duration::days(days)
            + Duration::hours(hh)
            + Duration::minutes(mm)
    }

    #[test]
    fn a_night_from_noon_on_closes_its_own_date_one_before_noon_the_date_before() {
        let (late, early) = (23 * 3600 + 59 * 60, 2 * 3600);
        assert_eq!(night_date(day(), late), day());
        assert_eq!(day_closed_by(day(), late), day());
        let next = day() + Duration::days(1);
        assert_eq!(night_date(day(), early), next);
        assert_eq!(day_closed_by(next, early), day());
        for at in [0, early, NOON_S - 1, NOON_S, late] {
            assert_eq!(
                day_closed_by(night_date(day(), at), at),
                day(),
                "night at {at} s"
            );
        }
    }

    #[test]
    fn the_night_window_follows_the_configured_night_time() {
        let rows = three_days_of_minute_ticks();
        assert_eq!(
            night_window(&rows, day(), 23 * 3600 + 59 * 60),
            Some((wall(0, 23, 59), Some(wall(1, 23, 59)))),
            "the default night: 23:59 of the day, to 23:59 of the next"
        );
        assert_eq!(
            night_window(&rows, day(), 2 * 3600),
            Some((wall(1, 2, 0), Some(wall(2, 2, 0)))),
            "a night at 02:00 closes the day before it"
        );
        assert_eq!(
            night_window(&rows, day(), 20 * 3600),
            Some((wall(0, 20, 0), Some(wall(1, 20, 0))))
        );
        // No tick of the night's date at its time yet: no night, whatever the day holds.
        let first_day: Vec<TickRecord> = rows
            .iter()
            .filter(|r| r.time.local_date() == day())
            .cloned()
            .collect();
        assert_eq!(night_window(&first_day, day(), 2 * 3600), None);
        assert_eq!(
            night_window(&first_day, day(), 23 * 3600 + 59 * 60),
            Some((wall(0, 23, 59), None)),
            "the night has begun, the next one has not"
        );
    }
}

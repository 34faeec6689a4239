//! What leaves the historian: the `phagent-transitions v2` file that fine-tuning reads, and the
//! operator's CSV export of every column.
//!
//! Transitions pair consecutive ticks only: a gap of more than 1.5 tick periods between two
//! rows (the daemon was down, a tick was skipped) ends a segment, and no transition spans it.
//!
//! CSV export: a header, then one row per tick in tick-time order; times RFC 3339 UTC with
//! nanoseconds, flags 0/1, NaN as `NaN`, an absent value (reward, texts) as an empty field, the
//! faults joined with `; `.

use std::io::Write;

use chrono::{DateTime, Utc};

use super::record::{exact_time_text, quality_name};
use super::{Historian, HistorianError};
use crate::control::observation::OBSERVATION_FIELDS;
use crate::control::snapshot::seconds_between;
use crate::control::Channel;
use crate::dataset::TransitionWriter;

/// The header of the CSV export.
pub fn csv_header() -> Vec<String> {
    let mut h: Vec<String> = ["time_utc", "utc_offset_s", "wall_time_utc"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    for channel in Channel::ALL {
        let name = channel.name();
        h.push(name.to_owned());
        h.push(format!("{name}_quality"));
        h.push(format!("{name}_source_time_utc"));
    }
    h.extend(
        ["read_error", "mode", "active", "usable"]
            .iter()
            .map(|s| (*s).to_owned()),
    );
    h.extend(OBSERVATION_FIELDS.iter().map(|f| format!("o.{f}")));
    h.extend(
        [
            "co2_setpoint_l_min",
            "reward",
            "policy_version",
            "reason",
            "faults",
            "write_error",
        ]
        .iter()
        .map(|s| (*s).to_owned()),
    );
    h
}

fn flag(b: bool) -> String {
    if b { "1" } else { "0" }.to_owned()
}

fn optional(text: &Option<String>) -> String {
    text.clone().unwrap_or_default()
}

impl Historian {
    /// Writes the `phagent-transitions v2` file of the ticks of [from, to) to `out`: consecutive
    /// ticks only, a gap longer than 1.5 × `tick_period_s` between two rows starts a new
    /// segment, and so does a tick time that repeats or goes back (a plant clock jump). Returns
    /// the transitions written.
    pub fn write_transitions<W: Write>(
        &self,
        from: DateTime<Utc>,
        to: DateTime<Utc>,
        tick_period_s: f64,
        out: W,
    ) -> Result<usize, HistorianError> {
        if !(tick_period_s.is_finite() && tick_period_s > 0.0) {
            return Err(HistorianError::TickPeriod {
                value: tick_period_s,
            });
        }
        let max_gap_s = 1.5 * tick_period_s;
        let mut writer = TransitionWriter::new(out)?;
        let mut previous: Option<DateTime<Utc>> = None;
        self.for_each_tick(from, to, |tick| {
            let step_s = previous.map(|p| seconds_between(p, tick.time.utc));
            if step_s.is_some_and(|dt| dt <= 0.0 || dt > max_gap_s) {
                writer.start_segment();
            }
            previous = Some(tick.time.utc);
            writer.push(tick.dataset_tick())?;
            Ok(())
        })?;
        Ok(writer.finish()?)
    }

    /// Writes the CSV export of the ticks of [from, to) to `out`: the header, then one row per
    /// tick with every column. Returns the rows written.
    pub fn export_csv<W: Write>(
        &self,
        from: DateTime<Utc>,
        to: DateTime<Utc>,
        out: W,
    ) -> Result<usize, HistorianError> {
        let mut writer = csv::Writer::from_writer(out);
        writer.write_record(csv_header())?;
        let rows = self.for_each_tick(from, to, |tick| {
            let mut row = vec![
                exact_time_text(tick.time.utc),
                tick.time.utc_offset_s.to_string(),
                exact_time_text(tick.wall_time),
            ];
            for s in &tick.samples {
                row.push(s.value.to_string());
                row.push(quality_name(s.quality).to_owned());
                row.push(exact_time_text(s.source_time));
            }
            row.push(optional(&tick.read_error));
            row.push(tick.mode.name().to_owned());
            row.push(flag(tick.active));
            row.push(flag(tick.usable));
            row.extend(tick.observation.0.iter().map(f64::to_string));
            row.push(tick.co2_setpoint_l_min.to_string());
            row.push(tick.reward.map(|r| r.to_string()).unwrap_or_default());
            row.push(optional(&tick.policy_version));
            row.push(optional(&tick.reason));
            row.push(tick.faults.join("; "));
            row.push(optional(&tick.write_error));
            writer.write_record(&row)?;
            Ok(())
        })?;
        writer.flush().map_err(|e| HistorianError::Csv(e.into()))?;
        Ok(rows)
    }
}

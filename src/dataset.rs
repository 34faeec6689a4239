//! The transition file format: what training reads, whoever wrote it (the PI on simulated
//! days, the historian's export, an import of plant data from elsewhere).
//!
//! Format `phagent-transitions v2` (v1 had the first 10 observation entries; its files are
//! refused by the version line: regenerate or re-export them): UTF-8 CSV; the first line is exactly
//! `# phagent-transitions v2`, the second the header, then one row per transition from tick k
//! to tick k+1 (consecutive ticks, one tick period apart):
//!
//! | column | meaning |
//! |---|---|
//! | `time_utc` | tick k, RFC 3339 UTC with milliseconds |
//! | `utc_offset_s` | local plant time − UTC at tick k, s |
//! | `mode` | `idle`, `agent`, `pid` or `fallback` at tick k |
//! | `active` | 1 when the controller was active at tick k |
//! | `usable` | 1 when the row may be used for training: ticks k and k+1 active, tick k nominal (no fallback), both observations finite, reward present |
//! | `o.<field>` × 13 | observation at tick k (layout of `control::observation`) |
//! | `action_co2_l_min` | CO2 flow applied from tick k, L/min |
//! | `reward` | reward of tick k+1, `−ln(e² + 1e−6)` (`NaN` when tick k+1's pH was invalid) |
//! | `next_time_utc` | tick k+1 |
//! | `next_active` | 1 when active at tick k+1 |
//! | `next_o.<field>` × 13 | observation at tick k+1 |
//!
//! Numbers are written with Rust's shortest round-trip formatting (`NaN` for missing), so a
//! write–read cycle is exact. The action is the setpoint the controller wrote (simulation) or,
//! for plant data without logged setpoints, the CO2 flow measured at tick k+1 (the flow that
//! was applied over the interval).

pub mod plant_import;

use std::io::{BufRead, BufReader, Read, Write};

use chrono::{DateTime, SecondsFormat, Utc};

use crate::agent::{Dataset as AgentDataset, DatasetWindow, Transition as AgentTransition};
use crate::control::observation::{Observation, OBSERVATION_DIM, OBSERVATION_FIELDS};
use crate::control::{Decision, Mode, TickTime};

/// The version line.
pub const VERSION_LINE: &str = "# phagent-transitions v2";

/// Errors reading or writing a transition file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// An I/O error.
    #[error("transition file: {0}")]
    Io(#[from] std::io::Error),
    /// A CSV error (its message only: `csv::Error` repeats its cause in its own text).
    #[error("transition file: {0}")]
    Csv(String),
    /// The first line is not the version line.
    #[error("transition file: first line {0:?} is not {VERSION_LINE:?}")]
    Version(String),
    /// The header differs from the format's.
    #[error("transition file: header {found:?} differs from the v2 header {expected:?}")]
    Header {
        /// Header found.
        found: String,
        /// Header expected.
        expected: String,
    },
    /// A field could not be parsed, or a usable row holds a non-finite value.
    #[error("transition file: line {line}, column {column}: value {value:?} {reason}")]
    Field {
        /// The file's line (the version line is 1, the header 2).
        line: u64,
        /// Column name.
        column: String,
        /// The text found.
        value: String,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// No row of the file may be trained on.
    #[error("transition file: none of its {rows} rows is usable for training")]
    NoUsableRows {
        /// Rows in the file.
        rows: usize,
    },
}

impl From<csv::Error> for DatasetError {
    fn from(e: csv::Error) -> Self {
        // The CSV reader starts after the version line: its line 1 is the file's line 2.
        DatasetError::Csv(csv_error_text(&e, 1))
    }
}

/// A CSV reader's error as one message with the file's line (`line_offset` lines come before
/// what the reader read): `csv::Error`'s own text repeats its cause and counts records.
pub fn csv_error_text(e: &csv::Error, line_offset: u64) -> String {
    let line = |p: &csv::Position| p.line() + line_offset;
    match e.kind() {
        csv::ErrorKind::Utf8 { pos: Some(p), err } => format!(
            "line {}: not UTF-8 (field {}, after byte {} of it)",
            line(p),
            err.field() + 1,
            err.valid_up_to()
        ),
        csv::ErrorKind::UnequalLengths {
            pos: Some(p),
            expected_len,
            len,
        } => format!(
            "line {}: {len} fields where the header has {expected_len}",
            line(p)
        ),
        csv::ErrorKind::Io(io) => io.to_string(),
        _ => e.to_string(),
    }
}

/// The header columns of v2.
pub fn header() -> Vec<String> {
    let mut h: Vec<String> = ["time_utc", "utc_offset_s", "mode", "active", "usable"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    h.extend(OBSERVATION_FIELDS.iter().map(|f| format!("o.{f}")));
    h.extend(
        ["action_co2_l_min", "reward", "next_time_utc", "next_active"]
            .iter()
            .map(|s| s.to_string()),
    );
    h.extend(OBSERVATION_FIELDS.iter().map(|f| format!("next_o.{f}")));
    h
}

/// What the format keeps of one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DatasetTick {
    /// When.
    pub time: TickTime,
    /// Mode.
    pub mode: Mode,
    /// Active.
    pub active: bool,
    /// Nominal and complete (see `Decision::usable_for_training`).
    pub usable: bool,
    /// Observation.
    pub observation: Observation,
    /// CO2 flow applied from this tick, L/min.
    pub action_co2_l_min: f64,
    /// Reward of this tick.
    pub reward: Option<f64>,
}

impl DatasetTick {
    /// The tick of a decision taken at `time`, with its setpoint as the action.
    pub fn from_decision(decision: &Decision, time: TickTime) -> DatasetTick {
        DatasetTick {
            time,
            mode: decision.mode,
            active: decision.active,
            usable: decision.usable_for_training(),
            observation: decision.observation,
            action_co2_l_min: decision.co2_setpoint_l_min,
            reward: decision.reward,
        }
    }
}

/// One transition read back.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TransitionRow {
    /// Tick k.
    pub time_utc: DateTime<Utc>,
    /// Local offset at tick k, s.
    pub utc_offset_s: i32,
    /// Mode at tick k.
    pub mode: Mode,
    /// Active at tick k.
    pub active: bool,
    /// Usable for training.
    pub usable: bool,
    /// Observation at tick k.
    pub observation: Observation,
    /// Action, L/min.
    pub action_co2_l_min: f64,
    /// Reward of tick k+1 (NaN when absent).
    pub reward: f64,
    /// Tick k+1.
    pub next_time_utc: DateTime<Utc>,
    /// Active at tick k+1.
    pub next_active: bool,
    /// Observation at tick k+1.
    pub next_observation: Observation,
}

/// A tick time as the transition file writes it: RFC 3339 UTC with milliseconds.
fn transition_time_text(t: DateTime<Utc>) -> String {
    t.to_rfc3339_opts(SecondsFormat::Millis, true)
}

fn flag(b: bool) -> &'static str {
    if b {
        "1"
    } else {
        "0"
    }
}

/// Writes transitions from a stream of consecutive ticks.
pub struct TransitionWriter<W: Write> {
    out: csv::Writer<W>,
    previous: Option<DatasetTick>,
    rows: usize,
    usable_rows: usize,
}

impl<W: Write> TransitionWriter<W> {
    /// Writes the version line and the header to `out`.
    pub fn new(mut out: W) -> Result<TransitionWriter<W>, DatasetError> {
        writeln!(out, "{VERSION_LINE}")?;
        let mut out = csv::Writer::from_writer(out);
        out.write_record(header())?;
        Ok(TransitionWriter {
            out,
            previous: None,
            rows: 0,
            usable_rows: 0,
        })
    }

    /// Adds the next tick; writes the transition from the previous one.
    pub fn push(&mut self, tick: DatasetTick) -> Result<(), DatasetError> {
        if let Some(p) = self.previous.replace(tick) {
            // Both observations are checked: a row recorded before an observation entry
            // existed holds NaN there even though its tick was usable when it ran.
            let usable = p.usable
                && p.active
                && tick.active
                && p.observation.is_finite()
                && tick.observation.is_finite()
                && p.action_co2_l_min.is_finite()
                && tick.reward.is_some_and(f64::is_finite);
            let mut row: Vec<String> = vec![
                transition_time_text(p.time.utc),
                p.time.utc_offset_s.to_string(),
                p.mode.name().to_owned(),
                flag(p.active).to_owned(),
                flag(usable).to_owned(),
            ];
            row.extend(p.observation.0.iter().map(|v| v.to_string()));
            row.push(p.action_co2_l_min.to_string());
            row.push(tick.reward.unwrap_or(f64::NAN).to_string());
            row.push(transition_time_text(tick.time.utc));
            row.push(flag(tick.active).to_owned());
            row.extend(tick.observation.0.iter().map(|v| v.to_string()));
            self.out.write_record(&row)?;
            self.rows += 1;
            self.usable_rows += usize::from(usable);
        }
        Ok(())
    }

    /// Ends the run of consecutive ticks: the next tick pairs with none before it (a gap in
    /// the data, so no transition spans it).
    pub fn start_segment(&mut self) {
        self.previous = None;
    }

    /// Rows written so far that are usable for training.
    pub fn usable(&self) -> usize {
        self.usable_rows
    }

    /// Flushes; returns the number of rows written.
    pub fn finish(mut self) -> Result<usize, DatasetError> {
        self.out.flush()?;
        Ok(self.rows)
    }
}

struct RowReader<'a> {
    record: &'a csv::StringRecord,
    line: u64,
    header: &'a [String],
}

impl RowReader<'_> {
    fn text(&self, i: usize) -> &str {
        self.record.get(i).unwrap_or("")
    }
    fn err(&self, i: usize, reason: &'static str) -> DatasetError {
        DatasetError::Field {
            line: self.line,
            column: self.header.get(i).cloned().unwrap_or_default(),
            value: self.text(i).to_owned(),
            reason,
        }
    }
    fn number(&self, i: usize) -> Result<f64, DatasetError> {
        self.text(i)
            .parse::<f64>()
            .map_err(|_| self.err(i, "is not a number"))
    }
    fn flag(&self, i: usize) -> Result<bool, DatasetError> {
        match self.text(i) {
            "0" => Ok(false),
            "1" => Ok(true),
            _ => Err(self.err(i, "is not 0 or 1")),
        }
    }
    fn time(&self, i: usize) -> Result<DateTime<Utc>, DatasetError> {
        DateTime::parse_from_rfc3339(self.text(i))
            .map(|t| t.with_timezone(&Utc))
            .map_err(|_| self.err(i, "is not an RFC 3339 time"))
    }
    fn observation(&self, start: usize) -> Result<Observation, DatasetError> {
        let mut o = [0.0; OBSERVATION_DIM];
        for (k, v) in o.iter_mut().enumerate() {
            *v = self.number(start + k)?;
        }
        Ok(Observation(o))
    }
}

/// The usable rows of a transition file as the agent's training [`AgentDataset`]: the one
/// conversion from this format to training data. A row is kept only when its `usable` flag is
/// set (ticks k and k+1 active, tick k nominal, finite observations and reward); the
/// observation names are the control core's layout; a row is terminal when the controller was
/// inactive at tick k+1 (never the case for a usable row, kept for the format's sake); the
/// window spans the first kept tick to the last kept next tick.
pub fn training_dataset(rows: &[TransitionRow]) -> Result<AgentDataset, DatasetError> {
    training_dataset_of(rows)
}

/// [`training_dataset`] of rows that are not one slice (the days of a nightly buffer).
pub fn training_dataset_of<'a>(
    rows: impl IntoIterator<Item = &'a TransitionRow>,
) -> Result<AgentDataset, DatasetError> {
    let mut count = 0;
    let kept: Vec<&TransitionRow> = rows
        .into_iter()
        .inspect(|_| count += 1)
        .filter(|r| r.usable)
        .collect();
    let (Some(first), Some(last)) = (kept.first(), kept.last()) else {
        return Err(DatasetError::NoUsableRows { rows: count });
    };
    let window = DatasetWindow {
        start: first.time_utc,
        end: last.next_time_utc,
    };
    let to_f32 = |o: &Observation| o.0.iter().map(|&v| v as f32).collect::<Vec<f32>>();
    let transitions = kept
        .iter()
        .map(|r| AgentTransition {
            observation: to_f32(&r.observation),
            action_l_min: r.action_co2_l_min as f32,
            reward: r.reward as f32,
            next_observation: to_f32(&r.next_observation),
            terminal: !r.next_active,
        })
        .collect();
    Ok(AgentDataset {
        observation_names: OBSERVATION_FIELDS.iter().map(|s| (*s).to_owned()).collect(),
        transitions,
        window,
    })
}

/// Reads every transition of a v2 file, checking the version line and the header.
pub fn read_transitions<R: Read>(input: R) -> Result<Vec<TransitionRow>, DatasetError> {
    let mut out = Vec::new();
    visit_transitions(input, |row| out.push(row))?;
    Ok(out)
}

/// Reads a transition file row by row, checked as [`read_transitions`] checks it, handing each
/// row to `visit` and keeping none: what counts or filters a file of any length in constant
/// memory.
pub fn visit_transitions<R: Read>(
    input: R,
    mut visit: impl FnMut(TransitionRow),
) -> Result<(), DatasetError> {
    let mut input = BufReader::new(input);
    let mut first = String::new();
    input.read_line(&mut first)?;
    let first = first.trim_end_matches(['\r', '\n']);
    if first != VERSION_LINE {
        return Err(DatasetError::Version(first.to_owned()));
    }
    let mut reader = csv::Reader::from_reader(input);
    let expected = header();
    let found: Vec<String> = reader.headers()?.iter().map(str::to_owned).collect();
    if found != expected {
        return Err(DatasetError::Header {
            found: found.join(","),
            expected: expected.join(","),
        });
    }
    let n = OBSERVATION_DIM;
    for record in reader.records() {
        let record = record?;
        // The reader started after the version line: its line 1 is the file's line 2.
        let line = record.position().map_or(0, |p| p.line() + 1);
        let r = RowReader {
            record: &record,
            line,
            header: &expected,
        };
        let mode = Mode::from_name(r.text(2)).ok_or_else(|| r.err(2, "is not a mode"))?;
        let offset = r
            .text(1)
            .parse::<i32>()
            .map_err(|_| r.err(1, "is not a whole number of seconds"))?;
        let transition = TransitionRow {
            time_utc: r.time(0)?,
            utc_offset_s: offset,
            mode,
            active: r.flag(3)?,
            usable: r.flag(4)?,
            observation: r.observation(5)?,
            action_co2_l_min: r.number(5 + n)?,
            reward: r.number(6 + n)?,
            next_time_utc: r.time(7 + n)?,
            next_active: r.flag(8 + n)?,
            next_observation: r.observation(9 + n)?,
        };
        if transition.usable {
            // A row marked usable is trained on as it is: every number of it must be finite.
            let numbers = (5..5 + n).chain([5 + n, 6 + n]).chain(9 + n..9 + 2 * n);
            if let Some(i) = numbers
                .into_iter()
                .find(|&i| !r.number(i).is_ok_and(f64::is_finite))
            {
                return Err(r.err(i, "is not finite in a row marked usable"));
            }
        }
        visit(transition);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::{Duration, TimeZone};

    fn tick(k: i64, active: bool, reward: Option<f64>) -> DatasetTick {
        let t = Utc
            .with_ymd_and_hms(2023, 4, 14, 9, 0, 0)
            .single()
            .unwrap_or_default()
            + Duration::seconds(10 * k);
        let mut o = [0.0; OBSERVATION_DIM];
        for (i, v) in o.iter_mut().enumerate() {
            *v = 0.1 * (i as f64) + k as f64 + 1.0 / 3.0;
        }
        DatasetTick {
            time: TickTime::new(t, 7200),
            mode: if active { Mode::Pi } else { Mode::Idle },
            active,
            usable: active,
            observation: Observation(o),
            action_co2_l_min: 2.0 + k as f64 / 7.0,
            reward,
        }
    }

    fn write(ticks: &[DatasetTick]) -> Vec<u8> {
        let mut buf = Vec::new();
        let mut w = TransitionWriter::new(&mut buf).unwrap_or_else(|e| panic!("{e}"));
        for t in ticks {
            w.push(*t).unwrap_or_else(|e| panic!("{e}"));
        }
        assert_eq!(
            w.finish().unwrap_or_else(|e| panic!("{e}")),
            ticks.len().saturating_sub(1)
        );
        buf
    }

    #[test]
    fn write_then_read_is_exact_and_pairs_consecutive_ticks() {
        let ticks = [
            tick(0, false, Some(5.0)),
            tick(1, true, Some(6.5)),
            tick(2, true, None),
            tick(3, true, Some(9.25)),
        ];
        let buf = write(&ticks);
        let text = String::from_utf8(buf.clone()).unwrap_or_default();
        assert!(text.starts_with("# phagent-transitions v2\ntime_utc,utc_offset_s,mode,active,usable,o.culture_temperature_c,"));
        let read = read_transitions(buf.as_slice()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read.len(), 3);
        let r = &read[0];
        assert_eq!(
            (r.mode, r.active, r.usable, r.next_active),
            (Mode::Idle, false, false, true)
        );
        assert_eq!(r.observation, ticks[0].observation);
        assert_eq!(r.next_observation, ticks[1].observation);
        assert_eq!(r.action_co2_l_min, ticks[0].action_co2_l_min);
        assert_eq!((r.reward, r.utc_offset_s), (6.5, 7200));
        assert_eq!(
            (r.time_utc, r.next_time_utc),
            (ticks[0].time.utc, ticks[1].time.utc)
        );
        // Reward of tick 2 absent: not usable, NaN.
        assert!(read[1].reward.is_nan() && !read[1].usable);
        assert!(read[2].usable);
    }

    /// An idle tick, then four active ones, the second without a reward: the transitions 2→3
    /// and 3→4 are usable.
    fn ticks_with_a_missing_reward() -> [DatasetTick; 5] {
        [
            tick(0, false, Some(5.0)),
            tick(1, true, Some(6.5)),
            tick(2, true, None),
            tick(3, true, Some(9.25)),
            tick(4, true, Some(3.0)),
        ]
    }

    #[test]
    fn training_dataset_keeps_only_usable_rows_in_the_control_layout() {
        let ticks = ticks_with_a_missing_reward();
        let read = read_transitions(write(&ticks).as_slice()).unwrap_or_else(|e| panic!("{e}"));
        let usable: Vec<&TransitionRow> = read.iter().filter(|r| r.usable).collect();
        assert_eq!(usable.len(), 2, "rows 2→3 and 3→4 only");
        let d = training_dataset(&read).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(d.observation_names, OBSERVATION_FIELDS.to_vec());
        assert_eq!(d.transitions.len(), 2);
        assert_eq!(
            (d.window.start, d.window.end),
            (ticks[2].time.utc, ticks[4].time.utc)
        );
        let t = &d.transitions[0];
        assert_eq!(t.action_l_min, ticks[2].action_co2_l_min as f32);
        assert_eq!(t.reward, 9.25_f32);
        assert_eq!(t.observation[0], ticks[2].observation.0[0] as f32);
        assert_eq!(t.next_observation[0], ticks[3].observation.0[0] as f32);
        assert!(!t.terminal);
        let idle_only = read_transitions(write(&ticks[..2]).as_slice()).unwrap_or_default();
        assert!(matches!(
            training_dataset(&idle_only),
            Err(DatasetError::NoUsableRows { rows: 1 })
        ));
    }

    #[test]
    fn the_counted_transitions_are_those_a_training_run_reads_with_the_same_errors() {
        use crate::training::{count_training_transitions, read_training_file};
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let file = |name: &str, bytes: &[u8]| {
            let path = dir.path().join(name);
            std::fs::write(&path, bytes).unwrap_or_else(|e| panic!("{e}"));
            path
        };
        let ticks = ticks_with_a_missing_reward();
        let mixed = file("mixed.csv", &write(&ticks));
        let read = read_training_file(&mixed).map(|d| d.transitions.len());
        assert_eq!(read.ok(), Some(2));
        assert_eq!(count_training_transitions(&mixed).ok(), Some(2));
        let message =
            |r: Result<usize, crate::training::TrainingError>| r.err().map(|e| e.to_string());
        let idle = file("idle.csv", &write(&ticks[..2]));
        let read = message(read_training_file(&idle).map(|d| d.transitions.len()));
        assert!(
            read.as_deref().is_some_and(|m| m.contains("idle.csv")),
            "{read:?}"
        );
        assert_eq!(message(count_training_transitions(&idle)), read);
        let text = String::from_utf8(write(&ticks)).unwrap_or_default();
        let corrupt = file(
            "corrupt.csv",
            text.replacen(",pid,", ",manual,", 1).as_bytes(),
        );
        let read = message(read_training_file(&corrupt).map(|d| d.transitions.len()));
        assert!(
            read.as_deref().is_some_and(|m| m.contains("manual")),
            "{read:?}"
        );
        assert_eq!(message(count_training_transitions(&corrupt)), read);
        let missing = dir.path().join("missing.csv");
        assert_eq!(
            message(count_training_transitions(&missing)),
            message(read_training_file(&missing).map(|d| d.transitions.len()))
        );
    }

    #[test]
    fn wrong_version_header_or_field_is_rejected_with_its_place() {
        let buf = write(&[tick(0, true, Some(1.0)), tick(1, true, Some(2.0))]);
        let text = String::from_utf8(buf).unwrap_or_default();
        // A v1 file (10 observation entries) is refused by its version line, which the
        // error quotes.
        let v1 = text.replacen("v2", "v1", 1);
        let e = read_transitions(v1.as_bytes());
        assert!(
            matches!(&e, Err(DatasetError::Version(v)) if v == "# phagent-transitions v1"),
            "{e:?}"
        );
        let bad_header = text.replacen("o.irradiance_w_m2", "o.irr", 1);
        assert!(matches!(
            read_transitions(bad_header.as_bytes()),
            Err(DatasetError::Header { .. })
        ));
        let bad_mode = text.replacen(",pid,", ",manual,", 1);
        let e = read_transitions(bad_mode.as_bytes())
            .map(|_| ())
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("transition file: line 3, column mode: value \"manual\" is not a mode")
        );
    }
}

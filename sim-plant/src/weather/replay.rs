//! Replay of measured one‑minute plant data (spec §8.7), interpolated linearly to any instant.
//!
//! File format: the CSV of `shared/data/ifapa-raceway-4days-1min.csv`, one header row, then one
//! row per minute. Time base: the columns `day` and `minute` (0–1439) give the local
//! (Europe/Madrid) wall time of the sample. The `day` numbers are taken relative to the first
//! row's: a file whose `day` column starts at 4 reads exactly as the same file numbered from 0
//! (day 4 becomes day 0 of the data), so a file cut from a longer log has no phantom days. Times
//! are minutes since 00:00 local time of that first day: `(day − day₀)·1440 + minute`. The file
//! carries no calendar date, so the caller gives the local date of the first day (spec §5: the
//! days are mid‑July, summer time; the irradiance is centred on ≈ 14:07 local, i.e. solar noon
//! ≈ 12:07 UTC + 2 h, which confirms CEST wall time). Rows are taken as uniformly spaced in real
//! time from that local midnight (1440 rows a day: no DST change inside the file).
//!
//! Columns: required ones are listed in [`REQUIRED_COLUMNS`]; any other column (`PAR_sensor`,
//! `u8_const`, …) is ignored. Errors name the missing column, or the line (the header is line 1)
//! and column of a malformed value.
//!
//! Values, two rules:
//! - **Impossible values are an error.** Every column has a physical range ([`column_range`]):
//!   a value outside it (pH 1e300, Q_CO2 1e300, a negative flow beyond the meter's zero noise of
//!   [`FLOW_ZERO_TOLERANCE_L_MIN`] / [`AIR_ZERO_TOLERANCE_L_MIN`], `inf`) stops the read with
//!   the line, column, value and range. Text that is not a number is an error too.
//! - **A logger's missing-value mark is excluded and counted.** An empty field or `NaN`/`NA`
//!   (any case) is what a logger writes when a channel had no reading. In `pH` or `DO_pct` (the
//!   scored outputs) the row is kept for its inputs but not scored ([`ReplayData::unscored_rows`]).
//!   In any other required column the row is dropped ([`ReplayData::dropped_rows`]): its minute
//!   becomes part of a gap.
//!
//! Gaps: rows need not be contiguous. [`ReplayData::segments`] splits the rows where two
//! consecutive rows are more than [`MAX_BRIDGED_GAP_MIN`] minutes apart; a replay restarts from
//! the measured state after such a gap instead of interpolating the inputs across it. Missing
//! minutes are never scored ([`ReplayData::missing_minutes`] counts them).
//!
//! Sampling: continuous signals are interpolated linearly between minutes; the pump flags
//! (`dilution_on`, `harvest_on`) are held from the minute that contains the instant. Before the
//! first day, the first day is repeated (same time of day: the warm‑up day replays day 0); after
//! the last day, the last day is repeated.

use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

use chrono::NaiveDate;

use super::{Weather, WeatherSource};
use crate::clock::PlantTime;

/// Columns the replay needs, in the order of the internal value table (after `day`, `minute`).
pub const REQUIRED_COLUMNS: [&str; 15] = [
    "day",
    "minute",
    "G_global_Wm2",
    "T_air_C",
    "RH_pct",
    "wind_ms",
    "T_culture_C",
    "Q_CO2_Lmin",
    "Q_air_Lmin",
    "dilution_on",
    "harvest_on",
    "pH",
    "DO_pct",
    "depth_m",
    "X_gL",
];

/// Consecutive rows further apart than this, min, split the data into segments (a gap).
pub const MAX_BRIDGED_GAP_MIN: f64 = 5.0;

/// A CO₂ flow down to minus this is the meter's zero noise (read as 0), L min⁻¹.
pub const FLOW_ZERO_TOLERANCE_L_MIN: f64 = 0.1;

/// An air flow down to minus this is the meter's zero noise (read as 0), L min⁻¹.
pub const AIR_ZERO_TOLERANCE_L_MIN: f64 = 5.0;

const VALUES: usize = REQUIRED_COLUMNS.len() - 2;
const MINUTES_PER_DAY: f64 = 1440.0;
// Indices into a row's values.
const G: usize = 0;
const T_AIR: usize = 1;
const RH: usize = 2;
const WIND: usize = 3;
const T_CULTURE: usize = 4;
const Q_CO2: usize = 5;
const Q_AIR: usize = 6;
const DILUTION: usize = 7;
const HARVEST: usize = 8;
const PH: usize = 9;
const DO: usize = 10;
const DEPTH: usize = 11;
const BIOMASS: usize = 12;

/// The physical range `[lo, hi]` a value of `column` must lie in (units of the file). Wide on
/// purpose: they catch what no sensor of this plant can read, not unusual days.
pub fn column_range(column: &str) -> (f64, f64) {
    match column {
        "G_global_Wm2" => (-50.0, 1500.0),
        "T_air_C" => (-40.0, 60.0),
        "RH_pct" => (0.0, 105.0),
        "wind_ms" => (0.0, 75.0),
        "T_culture_C" => (-5.0, 50.0),
        "Q_CO2_Lmin" => (-FLOW_ZERO_TOLERANCE_L_MIN, 100.0),
        "Q_air_Lmin" => (-AIR_ZERO_TOLERANCE_L_MIN, 5000.0),
        "dilution_on" | "harvest_on" => (0.0, 1.0),
        "pH" => (0.0, 14.0),
        "DO_pct" => (0.0, 1000.0),
        "depth_m" => (0.0, 1.0),
        "X_gL" => (0.0, 50.0),
        _ => (f64::NEG_INFINITY, f64::INFINITY),
    }
}

/// Errors reading replay data.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be opened or read.
    #[error("replay file {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A required column is absent from the header.
    #[error("replay csv: missing required column {column}")]
    MissingColumn {
        /// The column name.
        column: &'static str,
    },
    /// A value is not a number, outside its physical range, or `day`/`minute` not a whole
    /// number in range.
    #[error("replay csv line {line}, column {column}: value {value:?} {problem}")]
    Malformed {
        /// 1‑based line of the file (the header is line 1).
        line: u64,
        /// Column name.
        column: &'static str,
        /// The text found.
        value: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A row's time does not come after the previous row's.
    #[error(
        "replay csv line {line}: time day {day} minute {minute} does not follow the previous row"
    )]
    NotIncreasing {
        /// 1‑based line.
        line: u64,
        /// The `day` value.
        day: i64,
        /// The `minute` value.
        minute: i64,
    },
    /// The CSV itself is malformed (wrong number of fields, bad UTF‑8, …).
    #[error("replay csv line {line}: {message}")]
    Csv {
        /// 1‑based line (0 when unknown).
        line: u64,
        /// The parser's message.
        message: String,
    },
    /// The file has a header but no usable data rows.
    #[error("replay csv: no data rows")]
    Empty,
}

/// The measured plant signals at one instant (as logged, interpolated).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredSignals {
    /// Measured CO₂ flow.
    pub co2_flow_l_min: f64,
    /// Measured air flow.
    pub air_flow_l_min: f64,
    /// Dilution (make‑up) pump on.
    pub dilution_on: bool,
    /// Harvest pump on.
    pub harvest_on: bool,
    /// Logged pH (a missing reading holds the previous logged one; see the module doc).
    pub ph: f64,
    /// Logged dissolved oxygen, % of air saturation (missing readings held as pH's).
    pub dissolved_oxygen_percent: f64,
    /// Logged culture depth.
    pub depth_m: f64,
    /// Logged culture temperature.
    pub culture_temperature_c: f64,
    /// Logged biomass (the file's g/L × 1000).
    pub biomass_g_m3: f64,
}

/// Weather and measured signals at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplaySample {
    /// Weather (G as logged by the pyranometer; culture temperature as logged).
    pub weather: Weather,
    /// Measured plant signals.
    pub measured: MeasuredSignals,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Row {
    minute_index: f64,
    values: [f64; VALUES],
    /// Both pH and DO were logged on this row.
    scored: bool,
}

/// Measured data, ready to be sampled at any instant.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayData {
    start: PlantTime,
    first_day: i64,
    rows: Vec<Row>,
    dropped_rows: usize,
    unscored_rows: usize,
}

/// What one field of a row holds.
enum Field {
    Value(f64),
    /// A logger's missing-value mark (empty, `NaN`, `NA`).
    Missing,
}

fn is_missing_mark(text: &str) -> bool {
    text.is_empty() || text.eq_ignore_ascii_case("nan") || text.eq_ignore_ascii_case("na")
}

fn parse_value(text: &str, line: u64, column: &'static str) -> Result<Field, ReplayError> {
    if is_missing_mark(text) {
        return Ok(Field::Missing);
    }
    let malformed = |problem: String| ReplayError::Malformed {
        line,
        column,
        value: text.to_string(),
        problem,
    };
    let v: f64 = text
        .parse()
        .map_err(|_| malformed("is not a number".to_string()))?;
    let (lo, hi) = column_range(column);
    if !v.is_finite() {
        return Err(malformed("is not a finite number".to_string()));
    }
    if !(lo..=hi).contains(&v) {
        return Err(malformed(format!(
            "is outside the physical range [{lo}, {hi}]"
        )));
    }
    Ok(Field::Value(v))
}

fn parse_whole(text: &str, line: u64, column: &'static str, max: i64) -> Result<i64, ReplayError> {
    let malformed = |problem: &str| ReplayError::Malformed {
        line,
        column,
        value: text.to_string(),
        problem: problem.to_string(),
    };
    let v: f64 = text.parse().map_err(|_| malformed("is not a number"))?;
    if !v.is_finite() || v.fract() != 0.0 || v < 0.0 || v >= max as f64 {
        return Err(malformed(if max == 1440 {
            "is not a whole minute in 0..1440"
        } else {
            "is not a whole number in 0..1000000"
        }));
    }
    // Whole and in [0, max): exact.
    Ok(v as i64)
}
/// Byte offsets of the line starts of a text, for 1-based line numbers of byte positions.
struct LineIndex<'a> {
    bytes: &'a [u8],
    /// Byte offset just after every `\n`.
    starts: Vec<u64>,
}

impl<'a> LineIndex<'a> {
    fn new(bytes: &'a [u8]) -> LineIndex<'a> {
        LineIndex {
            bytes,
            starts: bytes
                .iter()
                .enumerate()
                .filter(|(_, &b)| b == b'\n')
                .map(|(i, _)| i as u64 + 1)
                .collect(),
        }
    }

    /// 1-based line (the first line is 1) of the record or error at byte offset `byte`. The
    /// parser may place a record's start on the `\n` of the previous CRLF; line ends at the
    /// offset are skipped, since a record never starts with one.
    fn line_at(&self, byte: u64) -> u64 {
        let skipped = self
            .bytes
            .iter()
            .skip(usize::try_from(byte).unwrap_or(usize::MAX))
            .take_while(|&&b| b == b'\r' || b == b'\n')
            .count() as u64;
        let byte = byte + skipped;
        self.starts.partition_point(|&start| start <= byte) as u64 + 1
    }
}

/// Largest accepted `day` value.
const MAX_DAY: i64 = 1_000_000;

impl ReplayData {
    /// Read a file; `first_date` is the local date of the file's first day.
    pub fn from_path(path: &Path, first_date: NaiveDate) -> Result<ReplayData, ReplayError> {
        let file = std::fs::File::open(path).map_err(|source| ReplayError::Io {
            path: path.display().to_string(),
            source,
        })?;
        ReplayData::from_reader(std::io::BufReader::new(file), first_date)
    }

    /// Read CSV text from any reader; `first_date` is the local date of the file's first day.
    /// Line numbers in errors are 1-based lines of the text (the header is line 1), counted from
    /// the byte offsets, so that CRLF files are numbered like LF files.
    pub fn from_reader(
        mut reader: impl std::io::Read,
        first_date: NaiveDate,
    ) -> Result<ReplayData, ReplayError> {
        let mut bytes = Vec::new();
        reader
            .read_to_end(&mut bytes)
            .map_err(|e| ReplayError::Csv {
                line: 0,
                message: format!("reading the replay text failed: {e}"),
            })?;
        let lines = LineIndex::new(&bytes);
        let line_of = |p: Option<&csv::Position>| p.map_or(0, |p| lines.line_at(p.byte()));
        let csv_error = |e: csv::Error| ReplayError::Csv {
            line: line_of(e.position()),
            message: e.to_string(),
        };
        let mut csv = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(bytes.as_slice());
        let header = csv.headers().map_err(csv_error)?.clone();
        let mut index = [0usize; REQUIRED_COLUMNS.len()];
        for (slot, column) in index.iter_mut().zip(REQUIRED_COLUMNS) {
            *slot = header
                .iter()
                .position(|h| h == column)
                .ok_or(ReplayError::MissingColumn { column })?;
        }
        let mut rows: Vec<Row> = Vec::new();
        let mut first_day: Option<i64> = None;
        let mut last_time: Option<i64> = None;
        let (mut dropped_rows, mut unscored_rows) = (0usize, 0usize);
        for record in csv.records() {
            let record = record.map_err(csv_error)?;
            let line = line_of(record.position());
            let field = |i: usize| record.get(index[i]).unwrap_or("");
            let day = parse_whole(field(0), line, REQUIRED_COLUMNS[0], MAX_DAY)?;
            let minute = parse_whole(field(1), line, REQUIRED_COLUMNS[1], 1440)?;
            let absolute = day * 1440 + minute;
            if last_time.is_some_and(|t| t >= absolute) {
                return Err(ReplayError::NotIncreasing { line, day, minute });
            }
            last_time = Some(absolute);
            let day0 = *first_day.get_or_insert(day);
            let mut values = [f64::NAN; VALUES];
            let mut missing_input = false;
            for (k, v) in values.iter_mut().enumerate() {
                match parse_value(field(k + 2), line, REQUIRED_COLUMNS[k + 2])? {
                    Field::Value(x) => *v = x,
                    Field::Missing if k == PH || k == DO => {}
                    Field::Missing => missing_input = true,
                }
            }
            if missing_input {
                dropped_rows += 1;
                continue;
            }
            let scored = values[PH].is_finite() && values[DO].is_finite();
            if !scored {
                unscored_rows += 1;
            }
            rows.push(Row {
                minute_index: ((day - day0) * 1440 + minute) as f64,
                values,
                scored,
            });
        }
        // A missing pH or DO holds the previous logged value (the first logged one before it),
        // so that sampling stays finite; such rows are never scored.
        for k in [PH, DO] {
            let Some(first) = rows.iter().map(|r| r.values[k]).find(|v| v.is_finite()) else {
                return Err(ReplayError::Empty);
            };
            let mut held = first;
            for row in &mut rows {
                if row.values[k].is_finite() {
                    held = row.values[k];
                } else {
                    row.values[k] = held;
                }
            }
        }
        if !rows.iter().any(|r| r.scored) {
            return Err(ReplayError::Empty);
        }
        Ok(ReplayData {
            start: PlantTime::local_midnight(first_date),
            first_day: first_day.unwrap_or(0),
            rows,
            dropped_rows,
            unscored_rows,
        })
    }

    /// 00:00 local time of the file's first day.
    pub fn start_time(&self) -> PlantTime {
        self.start
    }

    /// The file's `day` value of its first row (day 0 of the data).
    pub fn first_day(&self) -> i64 {
        self.first_day
    }

    /// Time of the last row.
    pub fn end_time(&self) -> PlantTime {
        self.start.plus_seconds(self.last_minute() * 60.0)
    }

    fn last_minute(&self) -> f64 {
        self.rows.last().map_or(0.0, |r| r.minute_index)
    }

    /// Number of rows kept.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there are no rows (never true for data that were read successfully).
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Number of days covered (relative day of the last row + 1).
    pub fn days(&self) -> u32 {
        (self.last_minute() / MINUTES_PER_DAY).floor() as u32 + 1
    }

    /// Rows dropped for a missing input value (see the module doc).
    pub fn dropped_rows(&self) -> usize {
        self.dropped_rows
    }

    /// Rows kept for their inputs whose pH or DO was missing (never scored).
    pub fn unscored_rows(&self) -> usize {
        self.unscored_rows
    }

    /// Minutes between the first and the last row that have no row (dropped rows included).
    pub fn missing_minutes(&self) -> u64 {
        self.rows
            .windows(2)
            .map(|w| (w[1].minute_index - w[0].minute_index - 1.0).max(0.0) as u64)
            .sum()
    }

    /// Minutes since 00:00 local time of day 0 of row `i`.
    pub fn row_minutes(&self, i: usize) -> f64 {
        self.rows.get(i).map_or(f64::NAN, |r| r.minute_index)
    }

    /// Whether row `i` has logged pH and DO.
    pub fn row_scored(&self, i: usize) -> bool {
        self.rows.get(i).is_some_and(|r| r.scored)
    }

    /// Index ranges of the rows between gaps of more than [`MAX_BRIDGED_GAP_MIN`]; each starts
    /// at a row with logged pH and DO (the state a replay can start from) and has at least one
    /// more row. Rows before a segment's first scored row belong to no segment.
    pub fn segments(&self) -> Vec<Range<usize>> {
        let mut out = Vec::new();
        let mut begin = 0;
        for i in 1..=self.rows.len() {
            let split = i == self.rows.len()
                || self.rows[i].minute_index - self.rows[i - 1].minute_index > MAX_BRIDGED_GAP_MIN;
            if split {
                if let Some(first) = (begin..i).find(|&k| self.rows[k].scored) {
                    if i - first >= 2 {
                        out.push(first..i);
                    }
                }
                begin = i;
            }
        }
        out
    }

    /// Sample at `time` (see the module doc for times outside the data).
    pub fn at(&self, time: &PlantTime) -> ReplaySample {
        self.at_minutes(time.seconds_since(&self.start) / 60.0)
    }

    /// Sample at `minutes` since 00:00 local time of day 0.
    pub fn at_minutes(&self, minutes: f64) -> ReplaySample {
        let first = self.rows[0].minute_index;
        let last = self.rows[self.rows.len() - 1].minute_index;
        let wrap_into = |m: f64, edge: f64| {
            let day_start = (edge / MINUTES_PER_DAY).floor() * MINUTES_PER_DAY;
            day_start + (m - day_start).rem_euclid(MINUTES_PER_DAY)
        };
        let m = if minutes < first {
            wrap_into(minutes, first)
        } else if minutes > last {
            wrap_into(minutes, last)
        } else {
            minutes
        };
        let m = m.clamp(first, last);
        // First row strictly after m; the bracketing pair is (i - 1, i).
        let after = self.rows.partition_point(|r| r.minute_index <= m);
        let lo = &self.rows[after.saturating_sub(1)];
        let hi = self.rows.get(after).unwrap_or(lo);
        let w = if hi.minute_index > lo.minute_index {
            (m - lo.minute_index) / (hi.minute_index - lo.minute_index)
        } else {
            0.0
        };
        let v = |k: usize| lo.values[k] + w * (hi.values[k] - lo.values[k]);
        ReplaySample {
            weather: Weather {
                global_irradiance_w_m2: v(G).max(0.0),
                air_temperature_c: v(T_AIR),
                relative_humidity_percent: v(RH),
                wind_speed_m_s: v(WIND).max(0.0),
                culture_temperature_c: v(T_CULTURE),
            },
            measured: MeasuredSignals {
                co2_flow_l_min: v(Q_CO2).max(0.0),
                air_flow_l_min: v(Q_AIR).max(0.0),
                dilution_on: lo.values[DILUTION] >= 0.5,
                harvest_on: lo.values[HARVEST] >= 0.5,
                ph: v(PH),
                dissolved_oxygen_percent: v(DO),
                depth_m: v(DEPTH),
                culture_temperature_c: v(T_CULTURE),
                biomass_g_m3: v(BIOMASS) * 1000.0,
            },
        }
    }
}
/// A [`WeatherSource`] that replays measured weather.
#[derive(Clone, Debug)]
pub struct ReplayWeather {
    data: Arc<ReplayData>,
    irradiance_scale: f64,
}

impl ReplayWeather {
    /// Replay `data` as logged.
    pub fn new(data: Arc<ReplayData>) -> ReplayWeather {
        ReplayWeather {
            data,
            irradiance_scale: 1.0,
        }
    }

    /// Multiply the logged irradiance by `scale` (e.g. 1/0.9 to undo the pyranometer's low gain).
    pub fn with_irradiance_scale(mut self, scale: f64) -> ReplayWeather {
        self.irradiance_scale = scale;
        self
    }

    /// The data.
    pub fn data(&self) -> &Arc<ReplayData> {
        &self.data
    }
}

impl WeatherSource for ReplayWeather {
    fn sample(&mut self, time: &PlantTime) -> Weather {
        let mut w = self.data.at(time).weather;
        w.global_irradiance_w_m2 *= self.irradiance_scale;
        w
    }

    fn boxed_clone(&self) -> Box<dyn WeatherSource> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    const HEADER: &str = "day,minute,G_global_Wm2,PAR_sensor,Q_air_Lmin,Q_CO2_Lmin,dilution_on,harvest_on,RH_pct,T_air_C,u8_const,wind_ms,X_gL,pH,DO_pct,depth_m,T_culture_C";

    fn date() -> NaiveDate {
        NaiveDate::from_ymd_opt(2023, 7, 15).unwrap()
    }

    fn parse(text: &str) -> Result<ReplayData, ReplayError> {
        ReplayData::from_reader(text.as_bytes(), date())
    }

    fn two_rows() -> String {
        format!(
            "{HEADER}\n\
             0,600,500,260,200,2,0,1,50,25,-90,2,0.5,8.0,150,0.150,24\n\
             0,601,560,290,300,4,1,0,52,26,-90,3,0.6,8.2,160,0.152,25\n"
        )
    }

    #[test]
    fn interpolates_linearly_and_holds_flags() {
        let data = parse(&two_rows()).unwrap();
        let start = data.start_time();
        // Local midnight of 15 July 2023 (CEST) is 22:00 UTC the day before.
        assert_eq!(start.local().to_string(), "2023-07-15 00:00:00");
        let s = data.at(&start.plus_seconds(600.0 * 60.0 + 30.0));
        assert!((s.weather.global_irradiance_w_m2 - 530.0).abs() < 1e-9);
        assert!((s.weather.air_temperature_c - 25.5).abs() < 1e-9);
        assert!((s.measured.co2_flow_l_min - 3.0).abs() < 1e-9);
        assert!((s.measured.air_flow_l_min - 250.0).abs() < 1e-9);
        assert!((s.measured.ph - 8.1).abs() < 1e-9);
        assert!((s.measured.biomass_g_m3 - 550.0).abs() < 1e-9);
        assert!((s.measured.depth_m - 0.151).abs() < 1e-12);
        assert!(!s.measured.dilution_on && s.measured.harvest_on);
        let s = data.at(&start.plus_seconds(601.0 * 60.0));
        assert!(s.measured.dilution_on && !s.measured.harvest_on);
        assert_eq!(data.len(), 2);
        assert_eq!(data.days(), 1);
    }

    #[test]
    fn before_the_data_replays_the_first_day_at_the_same_time_of_day() {
        let data = parse(&two_rows()).unwrap();
        let a = data.at(&data.start_time().plus_seconds(-86_400.0 + 600.5 * 60.0));
        let b = data.at(&data.start_time().plus_seconds(600.5 * 60.0));
        assert_eq!(a, b);
    }

    #[test]
    fn errors_name_the_column_and_line() {
        let missing = two_rows().replace("DO_pct", "DO");
        assert!(matches!(
            parse(&missing),
            Err(ReplayError::MissingColumn { column: "DO_pct" })
        ));
        let bad = two_rows().replace("0,601,560", "0,601,abc");
        let err = parse(&bad).unwrap_err();
        assert!(
            matches!(
                err,
                ReplayError::Malformed {
                    line: 3,
                    column: "G_global_Wm2",
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(
            err.to_string(),
            "replay csv line 3, column G_global_Wm2: value \"abc\" is not a number"
        );
        let bad_minute = two_rows().replace("0,601,560", "0,1440,560");
        assert!(matches!(
            parse(&bad_minute),
            Err(ReplayError::Malformed {
                line: 3,
                column: "minute",
                ..
            })
        ));
        let backwards = two_rows().replace("0,601,560", "0,599,560");
        assert!(matches!(
            parse(&backwards),
            Err(ReplayError::NotIncreasing {
                line: 3,
                day: 0,
                minute: 599
            })
        ));
        let short = two_rows().replace(",0.152,25\n", "\n");
        assert!(matches!(
            parse(&short),
            Err(ReplayError::Csv { line: 3, .. })
        ));
        assert!(matches!(
            parse(&format!("{HEADER}\n")),
            Err(ReplayError::Empty)
        ));
    }

    #[test]
    fn malformed_value_on_the_fourth_line_is_reported_as_line_4() {
        // Header = line 1, data rows = lines 2, 3, 4: the bad value sits on line 4.
        let text = format!(
            "{}0,602,abc,290,300,4,1,0,52,26,-90,3,0.6,8.2,160,0.152,25\n",
            two_rows()
        );
        let err = parse(&text).unwrap_err();
        assert!(
            matches!(
                err,
                ReplayError::Malformed {
                    line: 4,
                    column: "G_global_Wm2",
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().starts_with("replay csv line 4,"), "{err}");
        // The same with CRLF line ends (the csv parser's own count was one short there).
        let crlf = text.replace('\n', "\r\n");
        let err = parse(&crlf).unwrap_err();
        assert!(
            matches!(err, ReplayError::Malformed { line: 4, .. }),
            "{err}"
        );
        let short = two_rows()
            .replace(",0.152,25\n", "\n")
            .replace('\n', "\r\n");
        assert!(matches!(
            parse(&short),
            Err(ReplayError::Csv { line: 3, .. })
        ));
    }

    #[test]
    fn unknown_columns_are_ignored_and_order_is_free() {
        let text = "extra,T_culture_C,depth_m,DO_pct,pH,X_gL,wind_ms,T_air_C,RH_pct,harvest_on,dilution_on,Q_CO2_Lmin,Q_air_Lmin,G_global_Wm2,minute,day\n\
                    x,24,0.15,150,8,0.5,2,25,50,0,0,1,200,700,5,0\n";
        let data = parse(text).unwrap();
        let s = data.at_minutes(5.0);
        assert_eq!(s.weather.global_irradiance_w_m2, 700.0);
        assert_eq!(s.measured.co2_flow_l_min, 1.0);
    }

    #[test]
    fn shared_data_file_when_present() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/ifapa-raceway-4days-1min.csv");
        if !path.exists() {
            eprintln!("skipped: {} not found", path.display());
            return;
        }
        let data = ReplayData::from_path(&path, date()).unwrap();
        assert_eq!(data.len(), 4 * 1440);
        assert_eq!(data.days(), 4);
        // Midday of day 2: sunny, pH around the set‑point, depth near 0.15 m.
        let s = data.at_minutes(2.0 * 1440.0 + 13.0 * 60.0);
        assert!(s.weather.global_irradiance_w_m2 > 500.0);
        assert!((7.0..9.0).contains(&s.measured.ph));
        assert!((0.14..0.16).contains(&s.measured.depth_m));
        let mut weather = ReplayWeather::new(Arc::new(data));
        let w = weather.sample(&weather.data().start_time().plus_seconds(0.5));
        assert!(w.global_irradiance_w_m2 < 5.0, "night at 00:00");
    }

    #[test]
    fn impossible_values_are_errors_naming_line_column_and_range() {
        // Row on line 3: day,minute,G,PAR,Q_air,Q_CO2,dil,harv,RH,T_air,u8,wind,X,pH,DO,depth,T.
        let cases = [
            (
                "0,601,560,290,300,4,1,0,52,26,-90,3,0.6,8.2,",
                "0,601,560,290,300,4,1,0,52,26,-90,3,0.6,1e300,",
                "pH",
                "1e300",
            ),
            (
                "0,601,560,290,300,4,",
                "0,601,560,290,300,1e300,",
                "Q_CO2_Lmin",
                "1e300",
            ),
            (
                "0,601,560,290,300,",
                "0,601,560,290,-50,",
                "Q_air_Lmin",
                "-50",
            ),
            (
                "0,601,560,290,300,4,",
                "0,601,560,290,300,-0.5,",
                "Q_CO2_Lmin",
                "-0.5",
            ),
            ("0,601,560,", "0,601,inf,", "G_global_Wm2", "inf"),
            ("0.6,8.2,160,", "0.6,8.2,1e9,", "DO_pct", "1e9"),
        ];
        for (from, to, column, value) in cases {
            let text = two_rows().replacen(from, to, 1);
            assert_ne!(text, two_rows(), "{from}");
            let err = parse(&text).unwrap_err();
            let message = err.to_string();
            assert!(
                matches!(&err, ReplayError::Malformed { line: 3, column: c, .. } if *c == column),
                "{message}"
            );
            assert!(
                message.starts_with(&format!(
                    "replay csv line 3, column {column}: value \"{value}\""
                )),
                "{message}"
            );
        }
        let text = two_rows().replacen("0,601,560,290,300,4,", "0,601,560,290,300,1e300,", 1);
        assert!(parse(&text)
            .unwrap_err()
            .to_string()
            .contains("outside the physical range [-0.1, 100]"),);
        // The meter's zero noise is accepted and read as no flow.
        let noise = two_rows().replacen("0,601,560,290,300,4,", "0,601,560,290,300,-0.05,", 1);
        let data = parse(&noise).unwrap();
        assert_eq!(data.at_minutes(601.0).measured.co2_flow_l_min, 0.0);
    }

    #[test]
    fn day_numbers_are_relative_to_the_first_row() {
        let shifted = two_rows().replace("\n0,", "\n4,");
        let a = parse(&two_rows()).unwrap();
        let b = parse(&shifted).unwrap();
        assert_eq!(b.first_day(), 4);
        assert_eq!(b.days(), 1);
        assert_eq!(a.start_time(), b.start_time());
        assert_eq!(a.end_time(), b.end_time());
        assert_eq!(a.at_minutes(600.5), b.at_minutes(600.5));
        assert_eq!(a.segments(), b.segments());
    }

    #[test]
    fn gaps_split_segments_and_missing_marks_are_counted() {
        let text = format!(
            "{HEADER}\n\
             0,600,500,260,200,2,0,1,50,25,-90,2,0.5,,150,0.150,24\n\
             0,601,500,260,200,2,0,1,50,25,-90,2,0.5,8.0,150,0.150,24\n\
             0,602,500,260,200,2,0,1,50,25,-90,2,0.5,8.0,na,0.150,24\n\
             0,603,500,260,200,2,0,1,50,25,-90,2,0.5,8.1,150,0.150,24\n\
             0,605,500,260,,2,0,1,50,25,-90,2,0.5,8.1,150,0.150,24\n\
             0,700,500,260,200,2,0,1,50,25,-90,2,0.5,8.2,150,0.150,24\n\
             0,701,500,260,200,2,0,1,50,25,-90,2,0.5,8.2,150,0.150,24\n"
        );
        let data = parse(&text).unwrap();
        assert_eq!(data.len(), 6);
        assert_eq!((data.unscored_rows(), data.dropped_rows()), (2, 1));
        // 603 → 700: 96 minutes without a row (605 dropped among them).
        assert_eq!(data.missing_minutes(), 96);
        // The first segment starts at the first row with pH and DO (601).
        assert_eq!(data.segments(), vec![1..4, 4..6]);
        // A missing pH holds the next logged value before the first one; never NaN.
        assert_eq!(data.at_minutes(600.0).measured.ph, 8.0);
        assert_eq!(
            data.at_minutes(602.0).measured.dissolved_oxygen_percent,
            150.0
        );
        assert!(!data.row_scored(0) && data.row_scored(1) && !data.row_scored(2));
    }
}

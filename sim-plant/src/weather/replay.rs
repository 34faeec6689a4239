//! Replay of measured one‑minute plant data (spec §8.7), interpolated linearly to any instant.
//!
//! File format: the CSV of `shared/data/ifapa-raceway-4days-1min.csv`, one header row, then one
//! row per minute. Time base: the columns `day` (0, 1, …) and `minute` (0–1439) give the local
//! (Europe/Madrid) wall time of the sample, as minutes since 00:00 local time of day 0:
//! `day·1440 + minute`. The file carries no calendar date, so the caller gives the local date of
//! day 0 (spec §5: the days are mid‑July, summer time; the irradiance is centred on ≈ 14:07 local,
//! i.e. solar noon ≈ 12:07 UTC + 2 h, which confirms CEST wall time). Rows are taken as uniformly spaced in real
//! time from local midnight of day 0 (1440 rows a day: no DST change inside the file).
//!
//! Columns: required ones are listed in [`REQUIRED_COLUMNS`]; any other column (`PAR_sensor`,
//! `u8_const`, …) is ignored. Errors name the missing column, or the line and column of a
//! malformed value.
//!
//! Sampling: continuous signals are interpolated linearly between minutes; the pump flags
//! (`dilution_on`, `harvest_on`) are held from the minute that contains the instant. Before the
//! first day, the first day is repeated (same time of day: the warm‑up day replays day 0); after
//! the last day, the last day is repeated.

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
    /// A value is not a finite number (or `day`/`minute` not a whole number in range).
    #[error("replay csv line {line}, column {column}: value {value:?} {problem}")]
    Malformed {
        /// 1‑based line of the file (the header is line 1).
        line: u64,
        /// Column name.
        column: &'static str,
        /// The text found.
        value: String,
        /// What is wrong with it.
        problem: &'static str,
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
    /// The file has a header but no data rows.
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
    /// Logged pH.
    pub ph: f64,
    /// Logged dissolved oxygen, % of air saturation.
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
}

/// Measured data, ready to be sampled at any instant.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayData {
    start: PlantTime,
    rows: Vec<Row>,
}

fn parse_number(text: &str, line: u64, column: &'static str) -> Result<f64, ReplayError> {
    let malformed = |problem| ReplayError::Malformed {
        line,
        column,
        value: text.to_string(),
        problem,
    };
    let v: f64 = text.parse().map_err(|_| malformed("is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(malformed("is not a finite number"))
    }
}

fn parse_whole(text: &str, line: u64, column: &'static str, max: i64) -> Result<i64, ReplayError> {
    let v = parse_number(text, line, column)?;
    if v.fract() != 0.0 || v < 0.0 || v >= max as f64 {
        return Err(ReplayError::Malformed {
            line,
            column,
            value: text.to_string(),
            problem: if max == 1440 {
                "is not a whole minute in 0..1440"
            } else {
                "is not a whole non-negative number"
            },
        });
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

impl ReplayData {
    /// Read a file; `first_date` is the local date of `day` 0.
    pub fn from_path(path: &Path, first_date: NaiveDate) -> Result<ReplayData, ReplayError> {
        let file = std::fs::File::open(path).map_err(|source| ReplayError::Io {
            path: path.display().to_string(),
            source,
        })?;
        ReplayData::from_reader(std::io::BufReader::new(file), first_date)
    }

    /// Read CSV text from any reader; `first_date` is the local date of `day` 0.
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
        for record in csv.records() {
            let record = record.map_err(csv_error)?;
            let line = line_of(record.position());
            let field = |i: usize| record.get(index[i]).unwrap_or("");
            let day = parse_whole(field(0), line, REQUIRED_COLUMNS[0], i64::MAX / 2)?;
            let minute = parse_whole(field(1), line, REQUIRED_COLUMNS[1], 1440)?;
            let minute_index = (day * 1440 + minute) as f64;
            if rows.last().is_some_and(|r| r.minute_index >= minute_index) {
                return Err(ReplayError::NotIncreasing { line, day, minute });
            }
            let mut values = [0.0; VALUES];
            for (k, v) in values.iter_mut().enumerate() {
                *v = parse_number(field(k + 2), line, REQUIRED_COLUMNS[k + 2])?;
            }
            rows.push(Row {
                minute_index,
                values,
            });
        }
        if rows.is_empty() {
            return Err(ReplayError::Empty);
        }
        Ok(ReplayData {
            start: PlantTime::local_midnight(first_date),
            rows,
        })
    }

    /// 00:00 local time of `day` 0.
    pub fn start_time(&self) -> PlantTime {
        self.start
    }

    /// Time of the last row.
    pub fn end_time(&self) -> PlantTime {
        let last = self.rows.last().map_or(0.0, |r| r.minute_index);
        self.start.plus_seconds(last * 60.0)
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there are no rows (never true for data that were read successfully).
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Number of whole days covered (`day` of the last row + 1).
    pub fn days(&self) -> u32 {
        let last = self.rows.last().map_or(0.0, |r| r.minute_index);
        (last / MINUTES_PER_DAY).floor() as u32 + 1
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
}

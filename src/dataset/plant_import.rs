//! Import of plant data logged elsewhere: the one-minute CSV of the IFAPA raceway
//! (`ifapa-raceway-4days-1min.csv`: columns `day`, `minute` (local), `G_global_Wm2`,
//! `Q_air_Lmin`, `Q_CO2_Lmin`, `dilution_on`, `pH`, `DO_pct`, `T_culture_C`, others ignored),
//! resampled to the controller's ticks and passed through the same [`Controller::step`] as live
//! data, so observation, activation and reward are computed by the one implementation.
//!
//! Resampling: continuous signals are interpolated linearly between consecutive minutes;
//! `dilution_on` (a pump state) is held from the previous minute and converted to a flow with
//! `dilution_pump_l_min`. Ticks inside a gap of more than one minute get a missing snapshot
//! (a fallback, so not usable). The action of a transition is the CO2 flow measured at the
//! next tick (setpoints are not in the file). The file has no dates: `start_date` and a fixed
//! `utc_offset_s` place it in time.

use std::io::{Read, Write};

use chrono::{Duration, NaiveDate, TimeZone, Utc};

use super::{DatasetError, DatasetTick, TransitionWriter};
use crate::control::{ControlConfig, ControlError, Controller, Snapshot, TickTime};

/// Errors of the import. Lines are the file's own line numbers (the header is line 1), as
/// every CSV reader of the project counts them; the caller names the file.
#[derive(Debug, thiserror::Error)]
pub enum PlantImportError {
    /// The CSV itself could not be read (not UTF-8, a row of the wrong width, I/O).
    #[error("{0}")]
    Csv(String),
    /// A needed column is absent.
    #[error("column {0} is missing")]
    MissingColumn(&'static str),
    /// A value could not be parsed.
    #[error("line {line}, column {column}: value {value:?} is not a number")]
    Value {
        /// The file's line (header = 1).
        line: u64,
        /// Column.
        column: &'static str,
        /// Text found.
        value: String,
    },
    /// Rows are not in increasing time order.
    #[error("line {line}: time {seconds} s is not after the previous row")]
    Order {
        /// The file's line (header = 1).
        line: u64,
        /// Its time since the start, s.
        seconds: i64,
    },
    /// The file holds no data row, or no tick of it may be trained on.
    #[error("{rows} data rows give {transitions} transitions, none usable for training (the controller was never active on valid data)")]
    NothingUsable {
        /// Data rows read.
        rows: usize,
        /// Transitions they gave.
        transitions: usize,
    },
    /// The controller config is invalid.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// Writing the transitions failed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

impl From<csv::Error> for PlantImportError {
    /// The message only: `csv::Error` repeats its cause in its own text.
    fn from(e: csv::Error) -> Self {
        PlantImportError::Csv(super::csv_error_text(&e, 0))
    }
}

/// What an import wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImportSummary {
    /// Transitions written.
    pub rows: usize,
    /// Of which usable for training.
    pub usable: usize,
}

/// How to place and convert the plant file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantImportOptions {
    /// Local date of `day` 0.
    pub start_date: NaiveDate,
    /// Local time − UTC, s (fixed over the file).
    pub utc_offset_s: i32,
    /// Flow of the dilution pump when on, L/min.
    pub dilution_pump_l_min: f64,
    /// The controller config whose observation, activation and validity rules apply.
    pub control: ControlConfig,
}

const COLUMNS: [&str; 9] = [
    "day",
    "minute",
    "pH",
    "G_global_Wm2",
    "T_culture_C",
    "DO_pct",
    "Q_air_Lmin",
    "dilution_on",
    "Q_CO2_Lmin",
];

/// One minute row: seconds since day 0 00:00 local, then the values in [`COLUMNS`] order from pH.
struct Row {
    seconds: i64,
    values: [f64; 7],
}

fn read_rows<R: Read>(input: R) -> Result<Vec<Row>, PlantImportError> {
    let mut reader = csv::Reader::from_reader(input);
    let headers = reader.headers()?.clone();
    let mut index = [0usize; 9];
    for (slot, name) in index.iter_mut().zip(COLUMNS) {
        *slot = headers
            .iter()
            .position(|h| h == name)
            .ok_or(PlantImportError::MissingColumn(name))?;
    }
    let mut rows: Vec<Row> = Vec::new();
    for record in reader.records() {
        let record = record?;
        let line = record.position().map_or(0, csv::Position::line);
        let mut v = [0.0f64; 9];
        for (j, slot) in v.iter_mut().enumerate() {
            let text = record.get(index[j]).unwrap_or("");
            *slot = text
                .trim()
                .parse::<f64>()
                .map_err(|_| PlantImportError::Value {
                    line,
                    column: COLUMNS[j],
                    value: text.to_owned(),
                })?;
        }
        let seconds = (v[0] * 86_400.0 + v[1] * 60.0).round() as i64;
        if rows.last().is_some_and(|r| r.seconds >= seconds) {
            return Err(PlantImportError::Order { line, seconds });
        }
        rows.push(Row {
            seconds,
            values: [v[2], v[3], v[4], v[5], v[6], v[7], v[8]],
        });
    }
    Ok(rows)
}

/// Values in `Channel::ALL` order at `t` seconds, or `None` inside a gap.
fn resample(rows: &[Row], i: usize, t: i64, dilution_pump_l_min: f64) -> Option<[f64; 7]> {
    let a = &rows[i];
    let b = rows.get(i + 1);
    let frac = match b {
        Some(b) if b.seconds - a.seconds <= 60 => {
            (t - a.seconds) as f64 / (b.seconds - a.seconds) as f64
        }
        _ if t == a.seconds => 0.0,
        _ => return None,
    };
    let lerp = |j: usize| match b {
        Some(b) => a.values[j] + frac * (b.values[j] - a.values[j]),
        None => a.values[j],
    };
    // values: pH, G, T, DO, Q_air, dilution_on, Q_CO2 → channels pH, G, T, DO, Q_air, Q_d, Q_CO2.
    Some([
        lerp(0),
        lerp(1),
        lerp(2),
        lerp(3),
        lerp(4),
        a.values[5] * dilution_pump_l_min,
        lerp(6),
    ])
}

/// Reads the plant CSV and writes its transitions. A file that gives no usable transition is
/// an error here, not at training.
pub fn import_plant_csv<R: Read, W: Write>(
    input: R,
    options: &PlantImportOptions,
    output: W,
) -> Result<ImportSummary, PlantImportError> {
    let rows = read_rows(input)?;
    let mut controller = Controller::new(options.control)?;
    let tick_s = options.control.tick_period_s.round().max(1.0) as i64;
    let midnight = options.start_date.and_hms_opt(0, 0, 0).unwrap_or_default();
    let start_utc =
        Utc.from_utc_datetime(&midnight) - Duration::seconds(i64::from(options.utc_offset_s));
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        return Err(PlantImportError::NothingUsable {
            rows: 0,
            transitions: 0,
        });
    };
    let mut ticks: Vec<(TickTime, Snapshot, f64)> = Vec::new();
    let mut i = 0;
    let mut t = first.seconds;
    while t <= last.seconds {
        while i + 1 < rows.len() && rows[i + 1].seconds <= t {
            i += 1;
        }
        let utc = start_utc + Duration::seconds(t);
        let snapshot = match resample(&rows, i, t, options.dilution_pump_l_min) {
            Some(values) => Snapshot::all_good(values, utc),
            None => Snapshot::all_missing(utc),
        };
        ticks.push((
            TickTime::new(utc, options.utc_offset_s),
            snapshot,
            snapshot.co2_flow_l_min.value,
        ));
        t += tick_s;
    }
    let mut writer = TransitionWriter::new(output)?;
    for k in 0..ticks.len() {
        let (time, snapshot, _) = &ticks[k];
        let decision = controller.step(snapshot, *time);
        let mut tick = DatasetTick::from_decision(&decision, *time);
        tick.action_co2_l_min = ticks.get(k + 1).map_or(f64::NAN, |n| n.2);
        tick.usable = tick.usable && tick.action_co2_l_min.is_finite();
        writer.push(tick)?;
    }
    let usable = writer.usable();
    let written = writer.finish()?;
    if usable == 0 {
        return Err(PlantImportError::NothingUsable {
            rows: rows.len(),
            transitions: written,
        });
    }
    Ok(ImportSummary {
        rows: written,
        usable,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Mode;
    use crate::dataset::read_transitions;

    const HEADER: &str = "day,minute,G_global_Wm2,PAR_sensor,Q_air_Lmin,Q_CO2_Lmin,dilution_on,harvest_on,RH_pct,T_air_C,u8_const,wind_ms,X_gL,pH,DO_pct,depth_m,T_culture_C";

    fn row(minute: u32, g: f64, co2: f64, dil: u8, ph: f64) -> String {
        format!("0,{minute},{g},0,200,{co2},{dil},0,40,24,-90,0.1,0.6,{ph},150,0.15,25")
    }

    fn options() -> PlantImportOptions {
        PlantImportOptions {
            start_date: NaiveDate::from_ymd_opt(2025, 6, 10).unwrap_or_default(),
            utc_offset_s: 7200,
            dilution_pump_l_min: 35.0,
            control: ControlConfig::default(),
        }
    }

    #[test]
    fn resamples_to_ticks_and_uses_the_controllers_observation() {
        let csv = [
            HEADER.to_owned(),
            row(600, 300.0, 0.0, 0, 8.30),
            row(601, 306.0, 6.0, 1, 8.24),
            row(602, 312.0, 6.0, 1, 8.18),
        ]
        .join("\n");
        let mut out = Vec::new();
        let n = import_plant_csv(csv.as_bytes(), &options(), &mut out)
            .unwrap_or_else(|e| panic!("{e}"));
        // 13 ticks from 10:00:00 to 10:02:00 → 12 transitions.
        assert_eq!(
            n,
            ImportSummary {
                rows: 12,
                usable: 12
            }
        );
        let t = read_transitions(out.as_slice()).unwrap_or_else(|e| panic!("{e}"));
        // 10:00 local = 08:00 UTC.
        assert_eq!(t[0].time_utc.to_rfc3339(), "2025-06-10T08:00:00+00:00");
        // Tick 3 (10:00:30): pH and G interpolated half way, dilution held off, CO2 half way.
        let o = t[3].observation.0;
        assert!(
            (o[1] - 303.0).abs() < 1e-9 && (o[8] - (8.0 - 8.27)).abs() < 1e-9,
            "{o:?}"
        );
        assert_eq!((o[3], o[5]), (0.0, 3.0));
        // The action is the next tick's measured CO2 flow.
        assert!((t[3].action_co2_l_min - 4.0).abs() < 1e-9);
        // After 10:01 the dilution pump is on: 35 L/min.
        assert_eq!(t[6].observation.0[3], 35.0);
        // Irradiance above 100 and pH above 8 from the first tick: active all along.
        assert!(t.iter().all(|r| r.active && r.mode == Mode::Pi && r.usable));
        assert!(t[5].observation.error_integral_ph_s() < 0.0);
    }

    #[test]
    fn gaps_give_missing_snapshots_and_bad_values_are_named() {
        let csv = [
            HEADER.to_owned(),
            row(600, 300.0, 2.0, 0, 8.3),
            row(603, 300.0, 2.0, 0, 8.3),
            row(604, 300.0, 2.0, 0, 8.3),
            row(605, 300.0, 2.0, 0, 8.3),
        ]
        .join("\n");
        let mut out = Vec::new();
        let n = import_plant_csv(csv.as_bytes(), &options(), &mut out)
            .unwrap_or_else(|e| panic!("{e}"));
        // 18 ticks in the gap (none usable), then 12 after it.
        assert_eq!(
            n,
            ImportSummary {
                rows: 30,
                usable: 12
            }
        );
        let t = read_transitions(out.as_slice()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(t[1].mode, Mode::Fallback);
        assert!(!t[1].usable);
        let bad = [
            HEADER.to_owned(),
            row(600, 300.0, 2.0, 0, 8.3).replace(",8.3,", ",x,"),
        ]
        .join("\n");
        let e = import_plant_csv(bad.as_bytes(), &options(), Vec::new())
            .map(|_| ())
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("line 2, column pH: value \"x\" is not a number")
        );
    }

    #[test]
    fn the_shared_plant_file_imports_when_present() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/ifapa-raceway-4days-1min.csv");
        let Ok(file) = std::fs::File::open(&path) else {
            eprintln!("skipped: {} not present", path.display());
            return;
        };
        let mut out = Vec::new();
        let n = import_plant_csv(file, &options(), &mut out).unwrap_or_else(|e| panic!("{e}"));
        // Four days of 1-min rows → about 4·8640 ticks.
        assert!(n.rows > 30_000, "{n:?}");
        let t = read_transitions(out.as_slice()).unwrap_or_else(|e| panic!("{e}"));
        let usable = t.iter().filter(|r| r.usable).count();
        assert_eq!(usable, n.usable);
        assert!(usable > 5_000 && usable < n.rows, "{usable} of {n:?}");
    }
}

//! One tick as the historian keeps it, and its mapping to and from a row of the `ticks` table.
//!
//! The column order of [`columns`], [`to_values`] and [`from_row`] is one list: a test checks
//! it against the table the migrations build, so the record and the schema cannot drift apart.
//!
//! Encoding: the tick time and the wall time are INTEGER nanoseconds since the Unix epoch
//! (UTC; the primary key is the sequence number `seq`, which SQLite assigns on insert, and the
//! tick time is indexed but not unique), sample source times RFC 3339 text with nanoseconds
//! (a device may send any date, e.g. OPC UA's null time of 1601, which nanosecond integers
//! cannot hold), NaN as NULL (SQLite has no NaN; it reads back as NaN), infinities as REAL
//! infinities, flags as 0/1, the mode and the qualities by name, the faults as a JSON array of
//! their messages.

use chrono::{DateTime, SecondsFormat, Utc};
use rusqlite::types::Value;
use rusqlite::Row;

use super::HistorianError;
use crate::control::observation::{Observation, OBSERVATION_DIM, OBSERVATION_FIELDS};
use crate::control::{Channel, Decision, Mode, PerChannel, Quality, Sample, Snapshot, TickTime};
use crate::dataset::DatasetTick;

/// Everything the historian keeps of one tick.
#[derive(Clone, Debug, PartialEq)]
pub struct TickRecord {
    /// Tick time (plant clock or system clock) and the plant's UTC offset; not unique: a tick
    /// time may repeat or go back (a plant clock jump).
    pub time: TickTime,
    /// System clock when the tick was recorded.
    pub wall_time: DateTime<Utc>,
    /// The sample of every channel.
    pub samples: PerChannel<Sample>,
    /// Why the field read failed (its samples are then all missing).
    pub read_error: Option<String>,
    /// Who set the CO2 flow.
    pub mode: Mode,
    /// Whether the controller was active.
    pub active: bool,
    /// `Decision::usable_for_training` of the tick.
    pub usable: bool,
    /// The observation of the tick.
    pub observation: Observation,
    /// The CO2 flow setpoint decided, L/min.
    pub co2_setpoint_l_min: f64,
    /// The reward of the tick, when the pH was valid.
    pub reward: Option<f64>,
    /// The policy version loaded, if any.
    pub policy_version: Option<String>,
    /// Why the tick was not nominal (`Decision::reason`, rendered).
    pub reason: Option<String>,
    /// Every invalid channel of the tick (`Decision::faults`, rendered; empty for rows written
    /// by schema 1, which did not keep them).
    pub faults: Vec<String>,
    /// Why writing the setpoint failed, if it did.
    pub write_error: Option<String>,
}

impl TickRecord {
    /// The record of `decision`, taken on `snapshot` at `time`, recorded at `wall_time` with
    /// `policy_version` loaded. `read_error` and `write_error` start empty: the caller sets them
    /// when the field read or write failed.
    pub fn new(
        snapshot: &Snapshot,
        decision: &Decision,
        time: TickTime,
        wall_time: DateTime<Utc>,
        policy_version: Option<&str>,
    ) -> TickRecord {
        TickRecord {
            time,
            wall_time,
            samples: snapshot.samples(),
            read_error: None,
            mode: decision.mode,
            active: decision.active,
            usable: decision.usable_for_training(),
            observation: decision.observation,
            co2_setpoint_l_min: decision.co2_setpoint_l_min,
            reward: decision.reward,
            policy_version: policy_version.map(str::to_owned),
            reason: decision.reason.as_ref().map(ToString::to_string),
            faults: decision.faults.iter().map(ToString::to_string).collect(),
            write_error: None,
        }
    }

    /// The tick as the transition format keeps it; the action is the setpoint decided. A tick
    /// whose write failed is not usable: the flow applied after it is unknown.
    pub fn dataset_tick(&self) -> DatasetTick {
        DatasetTick {
            time: self.time,
            mode: self.mode,
            active: self.active,
            usable: self.usable && self.write_error.is_none(),
            observation: self.observation,
            action_co2_l_min: self.co2_setpoint_l_min,
            reward: self.reward,
        }
    }

    /// The sample of `channel`.
    pub fn sample(&self, channel: Channel) -> &Sample {
        &self.samples[channel]
    }
}

/// The name of a quality, as stored.
pub fn quality_name(quality: Quality) -> &'static str {
    match quality {
        Quality::Good => "good",
        Quality::Uncertain => "uncertain",
        Quality::Bad => "bad",
        Quality::Missing => "missing",
    }
}

fn quality_from_name(name: &str) -> Option<Quality> {
    [
        Quality::Good,
        Quality::Uncertain,
        Quality::Bad,
        Quality::Missing,
    ]
    .into_iter()
    .find(|q| quality_name(*q) == name)
}

/// The columns of the `ticks` table of the current schema, in order.
pub fn columns() -> Vec<String> {
    let mut c: Vec<String> = ["time_utc_ns", "utc_offset_s", "wall_time_ns"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    for channel in Channel::ALL {
        let name = channel.name();
        c.push(name.to_owned());
        c.push(format!("{name}_quality"));
        c.push(format!("{name}_source_time"));
    }
    c.extend(
        ["read_error", "mode", "active", "usable"]
            .iter()
            .map(|s| (*s).to_owned()),
    );
    let (first, later) = OBSERVATION_FIELDS.split_at(LATER_OBSERVATION_ENTRIES_FROM);
    c.extend(first.iter().map(|f| format!("o_{f}")));
    c.extend(
        [
            "co2_setpoint_l_min",
            "reward",
            "policy_version",
            "reason",
            "write_error",
            "faults",
        ]
        .iter()
        .map(|s| (*s).to_owned()),
    );
    c.extend(later.iter().map(|f| format!("o_{f}")));
    c
}

/// Observation entries from this index on were added by schema 4 and sit at the end of a row
/// (`ALTER TABLE … ADD COLUMN` appends); rows recorded before hold NULL there (NaN: such a row's
/// observation is not finite, so it is never a training transition).
pub const LATER_OBSERVATION_ENTRIES_FROM: usize = 10;

/// Nanoseconds since the Unix epoch, or an error naming `what`.
pub fn nanos(time: DateTime<Utc>, what: &'static str) -> Result<i64, HistorianError> {
    time.timestamp_nanos_opt()
        .ok_or(HistorianError::TimeOutOfRange { what, time })
}

/// Nanoseconds since the Unix epoch, clamped into i64 (query bounds).
pub fn nanos_clamped(time: DateTime<Utc>) -> i64 {
    time.timestamp_nanos_opt()
        .unwrap_or(if time.timestamp() < 0 {
            i64::MIN
        } else {
            i64::MAX
        })
}

/// A time as RFC 3339 UTC text with nanoseconds: the historian's stored and exported form
/// (it reads back to the same instant).
pub fn exact_time_text(time: DateTime<Utc>) -> String {
    time.to_rfc3339_opts(SecondsFormat::Nanos, true)
}

fn real(v: f64) -> Value {
    if v.is_nan() {
        Value::Null
    } else {
        Value::Real(v)
    }
}

fn text(v: &Option<String>) -> Value {
    v.as_ref().map_or(Value::Null, |s| Value::Text(s.clone()))
}

/// The values of one row, in [`columns`] order.
pub fn to_values(tick: &TickRecord) -> Result<Vec<Value>, HistorianError> {
    let mut v = vec![
        Value::Integer(nanos(tick.time.utc, "tick time")?),
        Value::Integer(i64::from(tick.time.utc_offset_s)),
        Value::Integer(nanos(tick.wall_time, "wall time")?),
    ];
    for s in &tick.samples {
        v.push(real(s.value));
        v.push(Value::Text(quality_name(s.quality).to_owned()));
        v.push(Value::Text(exact_time_text(s.source_time)));
    }
    v.push(text(&tick.read_error));
    v.push(Value::Text(tick.mode.name().to_owned()));
    v.push(Value::Integer(i64::from(tick.active)));
    v.push(Value::Integer(i64::from(tick.usable)));
    let (first, later) = tick.observation.0.split_at(LATER_OBSERVATION_ENTRIES_FROM);
    v.extend(first.iter().map(|o| real(*o)));
    v.push(real(tick.co2_setpoint_l_min));
    v.push(tick.reward.map_or(Value::Null, real));
    v.push(text(&tick.policy_version));
    v.push(text(&tick.reason));
    v.push(text(&tick.write_error));
    v.push(if tick.faults.is_empty() {
        Value::Null
    } else {
        Value::Text(
            serde_json::to_string(&tick.faults).map_err(|e| HistorianError::Encode {
                what: "faults",
                message: e.to_string(),
            })?,
        )
    });
    v.extend(later.iter().map(|o| real(*o)));
    Ok(v)
}

/// Reads the columns of a row in order, naming the row's tick time in errors.
struct Cursor<'a, 'r> {
    row: &'a Row<'r>,
    next: usize,
    tick_ns: i64,
}

impl Cursor<'_, '_> {
    fn get<T: rusqlite::types::FromSql>(&mut self) -> Result<T, HistorianError> {
        let i = self.next;
        self.next += 1;
        self.row
            .get::<_, T>(i)
            .map_err(|e| self.bad(i, e.to_string()))
    }

    fn bad(&self, column: usize, problem: String) -> HistorianError {
        HistorianError::BadRow {
            tick_time: DateTime::<Utc>::from_timestamp_nanos(self.tick_ns),
            column: columns().get(column).cloned().unwrap_or_default(),
            problem,
        }
    }

    fn real(&mut self) -> Result<f64, HistorianError> {
        Ok(self.get::<Option<f64>>()?.unwrap_or(f64::NAN))
    }

    fn flag(&mut self) -> Result<bool, HistorianError> {
        match self.get::<i64>()? {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(self.bad(self.next - 1, format!("value {other} is not 0 or 1"))),
        }
    }

    fn time(&mut self) -> Result<DateTime<Utc>, HistorianError> {
        let t: String = self.get()?;
        DateTime::parse_from_rfc3339(&t)
            .map(|t| t.with_timezone(&Utc))
            .map_err(|_| {
                self.bad(
                    self.next - 1,
                    format!("value {t:?} is not an RFC 3339 time"),
                )
            })
    }
}

/// The record of a row selected with [`columns`].
pub fn from_row(row: &Row<'_>) -> Result<TickRecord, HistorianError> {
    let tick_ns: i64 = row.get(0).map_err(|e| HistorianError::BadRow {
        tick_time: DateTime::<Utc>::UNIX_EPOCH,
        column: "time_utc_ns".to_owned(),
        problem: e.to_string(),
    })?;
    let mut c = Cursor {
        row,
        next: 1,
        tick_ns,
    };
    let offset: i64 = c.get()?;
    let utc_offset_s = i32::try_from(offset)
        .map_err(|_| c.bad(1, format!("value {offset} is not a UTC offset in seconds")))?;
    let wall_time = DateTime::<Utc>::from_timestamp_nanos(c.get::<i64>()?);
    let mut samples = PerChannel::from_fn(|_| Sample::missing(DateTime::<Utc>::UNIX_EPOCH));
    for sample in &mut samples {
        let value = c.real()?;
        let name: String = c.get()?;
        let quality = quality_from_name(&name)
            .ok_or_else(|| c.bad(c.next - 1, format!("value {name:?} is not a quality")))?;
        let source_time = c.time()?;
        *sample = Sample {
            value,
            quality,
            source_time,
        };
    }
    let read_error = c.get()?;
    let name: String = c.get()?;
    let mode = Mode::from_name(&name)
        .ok_or_else(|| c.bad(c.next - 1, format!("value {name:?} is not a mode")))?;
    let active = c.flag()?;
    let usable = c.flag()?;
    let mut observation = [0.0; OBSERVATION_DIM];
    for o in &mut observation[..LATER_OBSERVATION_ENTRIES_FROM] {
        *o = c.real()?;
    }
    let co2_setpoint_l_min = c.real()?;
    let reward = c.get::<Option<f64>>()?;
    let policy_version = c.get()?;
    let reason = c.get()?;
    let write_error = c.get()?;
    let faults = match c.get::<Option<String>>()? {
        None => Vec::new(),
        Some(json) => serde_json::from_str(&json).map_err(|e| {
            c.bad(
                c.next - 1,
                format!("value {json:?} is not a JSON list: {e}"),
            )
        })?,
    };
    for o in &mut observation[LATER_OBSERVATION_ENTRIES_FROM..] {
        *o = c.real()?;
    }
    Ok(TickRecord {
        time: TickTime::new(DateTime::<Utc>::from_timestamp_nanos(tick_ns), utc_offset_s),
        wall_time,
        samples,
        read_error,
        mode,
        active,
        usable,
        observation: Observation(observation),
        co2_setpoint_l_min,
        reward,
        policy_version,
        reason,
        faults,
        write_error,
    })
}

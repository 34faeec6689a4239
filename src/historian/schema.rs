//! The historian's schema: an ordered list of migrations, the checks a file passes before it
//! is used, and the quarantine of a file that fails them.
//!
//! Invariants:
//! - `PRAGMA user_version` is the number of migrations applied; each migration runs in its own
//!   transaction together with the `user_version` update, so a file is always at one version.
//! - Migrations are append-only: a released migration's SQL never changes (files in the field
//!   were built by it); a schema change is a new migration at the end of [`MIGRATIONS`].
//! - `PRAGMA application_id` is [`APPLICATION_ID`] from the first migration on; a file with
//!   another id, or an SQLite file with tables but no id, is not ours.

use std::path::{Path, PathBuf};

use chrono::Utc;
use rusqlite::{Connection, ErrorCode};

use super::HistorianError;

/// `PRAGMA application_id` of a historian file ("phHi").
pub const APPLICATION_ID: i32 = 0x7068_4869;

/// One schema step: the SQL that takes a file from `version - 1` to `version`.
pub struct Migration {
    /// The version the file has after it.
    pub version: u32,
    /// What it changes, for the record.
    pub summary: &'static str,
    /// The statements.
    pub sql: &'static str,
}

/// Every migration, in order; the last one's version is [`CURRENT_VERSION`].
pub const MIGRATIONS: &[Migration] = &[
    Migration {
        version: 1,
        summary: "ticks table: one row per tick (samples, mode, observation, action, reward, policy, reasons)",
        sql: "
PRAGMA application_id = 1885882473;
CREATE TABLE ticks (
    time_utc_ns INTEGER PRIMARY KEY,
    utc_offset_s INTEGER NOT NULL,
    wall_time_ns INTEGER NOT NULL,
    ph REAL, ph_quality TEXT NOT NULL, ph_source_time TEXT NOT NULL,
    irradiance_w_m2 REAL, irradiance_w_m2_quality TEXT NOT NULL, irradiance_w_m2_source_time TEXT NOT NULL,
    culture_temperature_c REAL, culture_temperature_c_quality TEXT NOT NULL, culture_temperature_c_source_time TEXT NOT NULL,
    dissolved_oxygen_percent REAL, dissolved_oxygen_percent_quality TEXT NOT NULL, dissolved_oxygen_percent_source_time TEXT NOT NULL,
    air_flow_l_min REAL, air_flow_l_min_quality TEXT NOT NULL, air_flow_l_min_source_time TEXT NOT NULL,
    dilution_flow_l_min REAL, dilution_flow_l_min_quality TEXT NOT NULL, dilution_flow_l_min_source_time TEXT NOT NULL,
    co2_flow_l_min REAL, co2_flow_l_min_quality TEXT NOT NULL, co2_flow_l_min_source_time TEXT NOT NULL,
    read_error TEXT,
    mode TEXT NOT NULL,
    active INTEGER NOT NULL,
    usable INTEGER NOT NULL,
    o_culture_temperature_c REAL,
    o_irradiance_w_m2 REAL,
    o_dissolved_oxygen_percent REAL,
    o_dilution_flow_l_min REAL,
    o_air_flow_l_min REAL,
    o_co2_flow_l_min REAL,
    o_time_of_day_sin REAL,
    o_time_of_day_cos REAL,
    o_error_ph REAL,
    o_error_integral_ph_s REAL,
    co2_setpoint_l_min REAL,
    reward REAL,
    policy_version TEXT,
    reason TEXT,
    write_error TEXT
);
",
    },
    Migration {
        version: 2,
        summary: "faults column: every invalid channel of the tick, not only the first (the reason)",
        sql: "ALTER TABLE ticks ADD COLUMN faults TEXT;",
    },
    Migration {
        version: 3,
        summary: "ticks keyed by a sequence number, tick time indexed but not unique: a tick whose time repeats or goes back (a plant clock jump) is kept, in the order it happened",
        sql: "
CREATE TABLE ticks_v3 (
    seq INTEGER PRIMARY KEY,
    time_utc_ns INTEGER NOT NULL,
    utc_offset_s INTEGER NOT NULL,
    wall_time_ns INTEGER NOT NULL,
    ph REAL, ph_quality TEXT NOT NULL, ph_source_time TEXT NOT NULL,
    irradiance_w_m2 REAL, irradiance_w_m2_quality TEXT NOT NULL, irradiance_w_m2_source_time TEXT NOT NULL,
    culture_temperature_c REAL, culture_temperature_c_quality TEXT NOT NULL, culture_temperature_c_source_time TEXT NOT NULL,
    dissolved_oxygen_percent REAL, dissolved_oxygen_percent_quality TEXT NOT NULL, dissolved_oxygen_percent_source_time TEXT NOT NULL,
    air_flow_l_min REAL, air_flow_l_min_quality TEXT NOT NULL, air_flow_l_min_source_time TEXT NOT NULL,
    dilution_flow_l_min REAL, dilution_flow_l_min_quality TEXT NOT NULL, dilution_flow_l_min_source_time TEXT NOT NULL,
    co2_flow_l_min REAL, co2_flow_l_min_quality TEXT NOT NULL, co2_flow_l_min_source_time TEXT NOT NULL,
    read_error TEXT,
    mode TEXT NOT NULL,
    active INTEGER NOT NULL,
    usable INTEGER NOT NULL,
    o_culture_temperature_c REAL,
    o_irradiance_w_m2 REAL,
    o_dissolved_oxygen_percent REAL,
    o_dilution_flow_l_min REAL,
    o_air_flow_l_min REAL,
    o_co2_flow_l_min REAL,
    o_time_of_day_sin REAL,
    o_time_of_day_cos REAL,
    o_error_ph REAL,
    o_error_integral_ph_s REAL,
    co2_setpoint_l_min REAL,
    reward REAL,
    policy_version TEXT,
    reason TEXT,
    write_error TEXT,
    faults TEXT
);
INSERT INTO ticks_v3 (
        time_utc_ns, utc_offset_s, wall_time_ns, ph, ph_quality, ph_source_time, irradiance_w_m2,
        irradiance_w_m2_quality, irradiance_w_m2_source_time, culture_temperature_c, culture_temperature_c_quality,
        culture_temperature_c_source_time, dissolved_oxygen_percent, dissolved_oxygen_percent_quality,
        dissolved_oxygen_percent_source_time, air_flow_l_min, air_flow_l_min_quality, air_flow_l_min_source_time,
        dilution_flow_l_min, dilution_flow_l_min_quality, dilution_flow_l_min_source_time,
        co2_flow_l_min, co2_flow_l_min_quality, co2_flow_l_min_source_time, read_error, mode,
        active, usable, o_culture_temperature_c, o_irradiance_w_m2, o_dissolved_oxygen_percent,
        o_dilution_flow_l_min, o_air_flow_l_min, o_co2_flow_l_min, o_time_of_day_sin, o_time_of_day_cos,
        o_error_ph, o_error_integral_ph_s, co2_setpoint_l_min, reward, policy_version, reason,
        write_error, faults
)
    SELECT time_utc_ns, utc_offset_s, wall_time_ns, ph, ph_quality, ph_source_time, irradiance_w_m2,
        irradiance_w_m2_quality, irradiance_w_m2_source_time, culture_temperature_c, culture_temperature_c_quality,
        culture_temperature_c_source_time, dissolved_oxygen_percent, dissolved_oxygen_percent_quality,
        dissolved_oxygen_percent_source_time, air_flow_l_min, air_flow_l_min_quality, air_flow_l_min_source_time,
        dilution_flow_l_min, dilution_flow_l_min_quality, dilution_flow_l_min_source_time,
        co2_flow_l_min, co2_flow_l_min_quality, co2_flow_l_min_source_time, read_error, mode,
        active, usable, o_culture_temperature_c, o_irradiance_w_m2, o_dissolved_oxygen_percent,
        o_dilution_flow_l_min, o_air_flow_l_min, o_co2_flow_l_min, o_time_of_day_sin, o_time_of_day_cos,
        o_error_ph, o_error_integral_ph_s, co2_setpoint_l_min, reward, policy_version, reason,
        write_error, faults
    FROM ticks ORDER BY time_utc_ns;
DROP TABLE ticks;
ALTER TABLE ticks_v3 RENAME TO ticks;
CREATE INDEX ticks_time ON ticks (time_utc_ns);
",
    },
    Migration {
        version: 4,
        summary: "observation entries 10–12: the filtered control error and irradiance, the reference PI's request (NULL, read as NaN, in rows recorded before)",
        sql: "
ALTER TABLE ticks ADD COLUMN o_error_filtered_ph REAL;
ALTER TABLE ticks ADD COLUMN o_irradiance_filtered_w_m2 REAL;
ALTER TABLE ticks ADD COLUMN o_reference_co2_l_min REAL;
",
    },
];

/// The schema version this build writes and the newest it reads.
pub const CURRENT_VERSION: u32 = 4;

/// What the checks found in an existing file.
pub enum Found {
    /// An empty database (new or zero-length file): the schema is laid from version 0.
    Empty,
    /// One of ours at this schema version.
    Ours(u32),
}

/// Why a file cannot be used as it is.
pub enum Unusable {
    /// Not a database of ours, or damaged: rename it aside and start anew.
    Quarantine(String),
    /// Do not touch it (newer schema, I/O trouble): the error to return.
    Refuse(HistorianError),
}

fn is_damage(e: &rusqlite::Error) -> bool {
    matches!(
        e.sqlite_error_code(),
        Some(ErrorCode::NotADatabase | ErrorCode::DatabaseCorrupt)
    )
}

fn sqlite_problem(path: &Path, e: rusqlite::Error) -> Unusable {
    if is_damage(&e) {
        Unusable::Quarantine(format!("not a readable SQLite database: {e}"))
    } else {
        Unusable::Refuse(HistorianError::Sqlite {
            path: path.to_owned(),
            cause: e,
        })
    }
}

/// Checks an opened file: readable, ours, not newer than this build, intact.
pub fn check(connection: &Connection, path: &Path) -> Result<Found, Unusable> {
    let pragma = |name: &str| -> Result<i64, Unusable> {
        connection
            .query_row(&format!("PRAGMA {name}"), [], |r| r.get::<_, i64>(0))
            .map_err(|e| sqlite_problem(path, e))
    };
    let application_id = pragma("application_id")?;
    let version = pragma("user_version")?;
    if application_id == 0 && version == 0 {
        let objects: i64 = connection
            .query_row("SELECT count(*) FROM sqlite_master", [], |r| r.get(0))
            .map_err(|e| sqlite_problem(path, e))?;
        if objects == 0 {
            return Ok(Found::Empty);
        }
        return Err(Unusable::Quarantine(format!(
            "an SQLite database of another application ({objects} schema objects, no application id)"
        )));
    }
    if application_id != i64::from(APPLICATION_ID) {
        return Err(Unusable::Quarantine(format!(
            "application id {application_id:#x} is not the historian's {APPLICATION_ID:#x}"
        )));
    }
    let version = u32::try_from(version)
        .map_err(|_| Unusable::Quarantine(format!("schema version {version} is not a version")))?;
    if version > CURRENT_VERSION {
        return Err(Unusable::Refuse(HistorianError::SchemaTooNew {
            path: path.to_owned(),
            found: version,
            known: CURRENT_VERSION,
        }));
    }
    let problems = integrity_problems(connection).map_err(|e| sqlite_problem(path, e))?;
    if !problems.is_empty() {
        return Err(Unusable::Quarantine(format!(
            "integrity check: {}",
            problems.join("; ")
        )));
    }
    Ok(Found::Ours(version))
}

/// The messages of `PRAGMA integrity_check` (at most 10), empty when the file is intact.
pub fn integrity_problems(connection: &Connection) -> Result<Vec<String>, rusqlite::Error> {
    let mut statement = connection.prepare("PRAGMA integrity_check(10)")?;
    let rows = statement.query_map([], |r| r.get::<_, String>(0))?;
    let messages = rows.collect::<Result<Vec<String>, _>>()?;
    Ok(if messages == ["ok"] {
        Vec::new()
    } else {
        messages
    })
}

/// Applies the migrations after `from` up to `to`, each in its own transaction.
pub fn migrate(
    connection: &mut Connection,
    path: &Path,
    from: u32,
    to: u32,
) -> Result<(), HistorianError> {
    let sqlite = |source| HistorianError::Sqlite {
        path: path.to_owned(),
        cause: source,
    };
    for migration in MIGRATIONS
        .iter()
        .filter(|m| m.version > from && m.version <= to)
    {
        let transaction = connection.transaction().map_err(sqlite)?;
        transaction
            .execute_batch(migration.sql)
            .map_err(|source| HistorianError::Migration {
                path: path.to_owned(),
                version: migration.version,
                cause: source,
            })?;
        transaction
            .pragma_update(None, "user_version", migration.version)
            .map_err(sqlite)?;
        transaction.commit().map_err(sqlite)?;
    }
    Ok(())
}

/// `path` with `suffix` appended to its file name (SQLite's `-wal` and `-shm` files).
pub(super) fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Renames `path` and its `-wal` and `-shm` files aside, to `<path>.corrupt-<UTC stamp>`
/// (`-wal`, `-shm` appended, so SQLite can still open them together); returns the new path.
pub fn quarantine(path: &Path) -> Result<PathBuf, HistorianError> {
    let stamp = Utc::now().format("%Y%m%dT%H%M%S%.3fZ").to_string();
    let mut target = with_suffix(path, &format!(".corrupt-{stamp}"));
    let mut n = 1;
    while target.exists() {
        target = with_suffix(path, &format!(".corrupt-{stamp}-{n}"));
        n += 1;
    }
    let rename = |from: &Path, to: &Path| {
        std::fs::rename(from, to).map_err(|source| HistorianError::Io {
            path: from.to_owned(),
            cause: source,
        })
    };
    for side in ["-wal", "-shm"] {
        let file = with_suffix(path, side);
        if file.exists() {
            rename(&file, &with_suffix(&target, side))?;
        }
    }
    rename(path, &target)?;
    Ok(target)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn migrations_are_numbered_in_order_and_end_at_the_current_version() {
        for (i, m) in MIGRATIONS.iter().enumerate() {
            assert_eq!(m.version as usize, i + 1, "{}", m.summary);
        }
        assert_eq!(MIGRATIONS.last().map(|m| m.version), Some(CURRENT_VERSION));
        assert!(MIGRATIONS[0]
            .sql
            .contains(&format!("application_id = {APPLICATION_ID};")));
    }

    #[test]
    fn the_migrated_table_has_exactly_the_record_columns() {
        let mut connection = Connection::open_in_memory().unwrap();
        migrate(&mut connection, Path::new(":memory:"), 0, CURRENT_VERSION).unwrap();
        let mut statement = connection.prepare("PRAGMA table_info(ticks)").unwrap();
        let names: Vec<String> = statement
            .query_map([], |r| r.get::<_, String>(1))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(names[0], "seq");
        assert_eq!(names[1..], super::super::record::columns());
        assert!(matches!(
            check(&connection, Path::new(":memory:")),
            Ok(Found::Ours(CURRENT_VERSION))
        ));
    }
}

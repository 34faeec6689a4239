//! The historian: one SQLite row per control tick (every sample with its quality and source
//! time, mode, observation, action, reward, policy version, reasons), the source of the
//! fine-tuning data and of the operator's CSV export.
//!
//! Storage: SQLite (bundled) in WAL mode with `synchronous=NORMAL`. Each [`Historian::record`]
//! is one committed transaction before it returns, so a SIGKILL of the process loses no
//! recorded tick (the WAL is in the OS's page cache). A power loss or kernel crash can lose the
//! ticks committed since the last WAL sync (with `NORMAL`, commits do not fsync; checkpoints
//! do, after every 200 rows or 60 s: up to about half an hour of ticks at a 10 s period), but
//! never corrupts the file: it opens at an earlier consistent state. Checkpoints run on a
//! thread of their own ([`checkpoint`]), so no `record` waits for a sync.
//!
//! Opening ([`Historian::open`]) creates the file or checks it: a file that is not a readable
//! SQLite database, belongs to another application (`PRAGMA application_id`) or fails
//! `PRAGMA integrity_check` is renamed aside with its `-wal`/`-shm` files
//! (`<name>.corrupt-<UTC stamp>`) and a new one is created; the [`OpenReport`] says so. A file
//! written by a newer schema is refused and left alone. An older one is migrated forward by
//! [`schema::MIGRATIONS`]. The integrity check reads the whole file: about 0.2 s per
//! hundred thousand rows here (`examples/historian_bench.rs`).
//!
//! Readers that must never alter the file (the `export` command, while the daemon writes)
//! open it with [`Historian::open_read_only`].
//!
//! Invariants: one row per recorded tick, keyed by a sequence number (`seq`, since schema
//! migration 3; the tick time is indexed but not unique), so a tick time that repeats or goes
//! back (a plant clock jump) is a row of its own; rows are read back in the order they were
//! recorded; a record reads back equal to what was written (NaN as NaN).

mod checkpoint;
mod error;
mod export;
mod record;
pub mod schema;

use std::path::{Path, PathBuf};
use std::time::Duration;

use chrono::{DateTime, Utc};
use rusqlite::config::DbConfig;
use rusqlite::{Connection, OpenFlags};

pub use error::HistorianError;
pub use export::csv_header;
pub use record::{quality_name, TickRecord};
use schema::{Found, Unusable};

/// How long a statement waits for a lock held by another connection (a reader's checkpoint),
/// ms. Bounded: the control loop never waits longer than this on the historian.
pub const BUSY_TIMEOUT_MS: u64 = 200;

/// What [`Historian::open`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenReport {
    /// The database file.
    pub path: PathBuf,
    /// The schema was laid anew (no file, an empty one, or one renamed aside).
    pub created: bool,
    /// The file was migrated from this schema version.
    pub migrated_from: Option<u32>,
    /// Where an unusable file was renamed to.
    pub quarantined: Option<PathBuf>,
    /// Why it was unusable.
    pub quarantine_reason: Option<String>,
}

/// The open historian file.
pub struct Historian {
    // Declared first: dropped (stopped) before the connection, whose close then checkpoints
    // and removes the WAL as the last connection.
    checkpointer: Option<checkpoint::Checkpointer>,
    connection: Connection,
    path: PathBuf,
    insert_sql: String,
    select_sql: String,
}

impl std::fmt::Debug for Historian {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Historian")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

fn open_and_check(path: &Path) -> Result<(Connection, Found), Unusable> {
    let refuse = |source| {
        Unusable::Refuse(HistorianError::Sqlite {
            path: path.to_owned(),
            cause: source,
        })
    };
    let connection = Connection::open(path).map_err(refuse)?;
    connection
        .busy_timeout(Duration::from_millis(BUSY_TIMEOUT_MS))
        .map_err(refuse)?;
    // Until the file has passed its checks, closing must not checkpoint or delete its WAL:
    // a file renamed aside keeps what it held.
    let no_checkpoint_on_close = |on| {
        connection
            .set_db_config(DbConfig::SQLITE_DBCONFIG_NO_CKPT_ON_CLOSE, on)
            .map_err(refuse)
    };
    no_checkpoint_on_close(true)?;
    let found = schema::check(&connection, path)?;
    no_checkpoint_on_close(false)?;
    let mode: String = connection
        .query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))
        .map_err(refuse)?;
    if !mode.eq_ignore_ascii_case("wal") {
        return Err(Unusable::Refuse(HistorianError::NotWal {
            path: path.to_owned(),
            mode,
        }));
    }
    connection
        .pragma_update(None, "synchronous", "NORMAL")
        .map_err(refuse)?;
    Ok((connection, found))
}

impl Historian {
    fn with_connection(
        connection: Connection,
        path: &Path,
        checkpointer: Option<checkpoint::Checkpointer>,
    ) -> Historian {
        let columns = record::columns();
        let placeholders = vec!["?"; columns.len()].join(", ");
        let list = columns.join(", ");
        Historian {
            checkpointer,
            connection,
            path: path.to_owned(),
            insert_sql: format!("INSERT INTO ticks ({list}) VALUES ({placeholders})"),
            select_sql: format!("SELECT {list} FROM ticks"),
        }
    }

    /// Creates or opens and migrates the historian at `path`. A file that is not a readable
    /// SQLite database of this application or fails `PRAGMA integrity_check` is renamed aside
    /// (`<name>.corrupt-<UTC stamp>`, with its -wal/-shm), a new one is created, and the report
    /// says so. A file of a newer schema is refused and left alone.
    pub fn open(path: &Path) -> Result<(Historian, OpenReport), HistorianError> {
        let mut report = OpenReport {
            path: path.to_owned(),
            created: false,
            migrated_from: None,
            quarantined: None,
            quarantine_reason: None,
        };
        let (mut connection, found) = match open_and_check(path) {
            Ok(opened) => opened,
            Err(Unusable::Refuse(e)) => return Err(e),
            Err(Unusable::Quarantine(reason)) => {
                report.quarantined = Some(schema::quarantine(path)?);
                report.quarantine_reason = Some(reason);
                match open_and_check(path) {
                    Ok(opened) => opened,
                    Err(Unusable::Refuse(e)) => return Err(e),
                    Err(Unusable::Quarantine(reason)) => {
                        return Err(HistorianError::Unusable {
                            path: path.to_owned(),
                            reason,
                        })
                    }
                }
            }
        };
        let from = match found {
            Found::Empty => {
                report.created = true;
                0
            }
            Found::Ours(version) => {
                if version < schema::CURRENT_VERSION {
                    report.migrated_from = Some(version);
                }
                version
            }
        };
        schema::migrate(&mut connection, path, from, schema::CURRENT_VERSION)?;
        let sqlite = |cause| HistorianError::Sqlite {
            path: path.to_owned(),
            cause,
        };
        connection
            .pragma_update(None, "wal_autocheckpoint", 0)
            .map_err(sqlite)?;
        let checkpointer = checkpoint::Checkpointer::start(path);
        if checkpointer.is_none() {
            connection
                .pragma_update(None, "wal_autocheckpoint", 1000)
                .map_err(sqlite)?;
        }
        Ok((
            Historian::with_connection(connection, path, checkpointer),
            report,
        ))
    }

    /// Opens an existing historian for reading only: never creates, migrates or renames it.
    /// Refuses a missing file, one that is not a historian, and one of another schema version.
    pub fn open_read_only(path: &Path) -> Result<Historian, HistorianError> {
        if !path.is_file() {
            let (kind, what) = if path.is_dir() {
                (
                    std::io::ErrorKind::IsADirectory,
                    "is a directory, not a database file",
                )
            } else {
                (std::io::ErrorKind::NotFound, "no such file")
            };
            return Err(HistorianError::Io {
                path: path.to_owned(),
                cause: std::io::Error::new(kind, what),
            });
        }
        let sqlite = |source| HistorianError::Sqlite {
            path: path.to_owned(),
            cause: source,
        };
        let connection =
            Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY).map_err(sqlite)?;
        connection
            .busy_timeout(Duration::from_millis(BUSY_TIMEOUT_MS))
            .map_err(sqlite)?;
        let not_ours = |reason| HistorianError::NotAHistorian {
            path: path.to_owned(),
            reason,
        };
        match schema::check(&connection, path) {
            Ok(Found::Ours(version)) if version == schema::CURRENT_VERSION => {
                Ok(Historian::with_connection(connection, path, None))
            }
            Ok(Found::Ours(found)) => Err(HistorianError::SchemaTooOld {
                path: path.to_owned(),
                found,
                current: schema::CURRENT_VERSION,
            }),
            Ok(Found::Empty) => Err(not_ours("an empty database, no tick recorded".to_owned())),
            Err(Unusable::Quarantine(reason)) => Err(not_ours(reason)),
            Err(Unusable::Refuse(e)) => Err(e),
        }
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn sqlite(&self) -> impl Fn(rusqlite::Error) -> HistorianError + '_ {
        |source| HistorianError::Sqlite {
            path: self.path.clone(),
            cause: source,
        }
    }

    /// Records one tick: one row, committed before returning. Rows keep the order of the calls
    /// (a sequence number): a tick time that repeats or goes back, as after a jump of the plant
    /// clock, is a row like any other.
    pub fn record(&mut self, tick: &TickRecord) -> Result<(), HistorianError> {
        let values = record::to_values(tick)?;
        let mut statement = self
            .connection
            .prepare_cached(&self.insert_sql)
            .map_err(self.sqlite())?;
        match statement.execute(rusqlite::params_from_iter(values)) {
            Ok(_) => {
                if let Some(c) = &self.checkpointer {
                    c.recorded();
                }
                Ok(())
            }
            Err(e) => Err(self.sqlite()(e)),
        }
    }

    /// Calls `each` with every tick of [from, to) by tick time, in order, reading them one at a
    /// time; returns how many.
    fn for_each_tick(
        &self,
        from: DateTime<Utc>,
        to: DateTime<Utc>,
        mut each: impl FnMut(TickRecord) -> Result<(), HistorianError>,
    ) -> Result<usize, HistorianError> {
        let sql = format!(
            "{} WHERE time_utc_ns >= ?1 AND time_utc_ns < ?2 ORDER BY seq",
            self.select_sql
        );
        let mut statement = self
            .connection
            .prepare_cached(&sql)
            .map_err(self.sqlite())?;
        let mut rows = statement
            .query([record::nanos_clamped(from), record::nanos_clamped(to)])
            .map_err(self.sqlite())?;
        let mut count = 0;
        while let Some(row) = rows.next().map_err(self.sqlite())? {
            each(record::from_row(row)?)?;
            count += 1;
        }
        Ok(count)
    }

    /// The ticks whose tick time lies in [from, to), in the order they were recorded.
    pub fn ticks(
        &self,
        from: DateTime<Utc>,
        to: DateTime<Utc>,
    ) -> Result<Vec<TickRecord>, HistorianError> {
        let mut out = Vec::new();
        self.for_each_tick(from, to, |t| {
            out.push(t);
            Ok(())
        })?;
        Ok(out)
    }

    /// The number of ticks recorded.
    pub fn count(&self) -> Result<u64, HistorianError> {
        let n: i64 = self
            .connection
            .query_row("SELECT count(*) FROM ticks", [], |r| r.get(0))
            .map_err(self.sqlite())?;
        Ok(u64::try_from(n).unwrap_or(0))
    }

    /// The tick recorded last (which is the latest tick time unless the clock went back).
    pub fn last_tick(&self) -> Result<Option<TickRecord>, HistorianError> {
        let sql = format!("{} ORDER BY seq DESC LIMIT 1", self.select_sql);
        let mut statement = self
            .connection
            .prepare_cached(&sql)
            .map_err(self.sqlite())?;
        let mut rows = statement.query([]).map_err(self.sqlite())?;
        match rows.next().map_err(self.sqlite())? {
            Some(row) => Ok(Some(record::from_row(row)?)),
            None => Ok(None),
        }
    }

    /// Runs `PRAGMA integrity_check` on the whole file.
    pub fn integrity_check(&self) -> Result<(), HistorianError> {
        let problems = schema::integrity_problems(&self.connection).map_err(self.sqlite())?;
        if problems.is_empty() {
            Ok(())
        } else {
            Err(HistorianError::Integrity {
                path: self.path.clone(),
                problems,
            })
        }
    }
}

#[cfg(test)]
mod tests;

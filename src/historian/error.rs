//! The historian's errors: each names the file or the value concerned.

use std::path::PathBuf;

use chrono::{DateTime, Utc};

/// Errors of the historian; each names the file or the value concerned.
#[derive(Debug, thiserror::Error)]
pub enum HistorianError {
    /// A file operation failed.
    #[error("historian {path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// SQLite failed.
    #[error("historian {path}: {cause}")]
    Sqlite {
        /// The database file.
        path: PathBuf,
        /// What SQLite said.
        cause: rusqlite::Error,
    },
    /// A migration failed (the file stays at the version before it).
    #[error("historian {path}: migration to schema version {version} failed: {cause}")]
    Migration {
        /// The database file.
        path: PathBuf,
        /// The version the migration leads to.
        version: u32,
        /// What SQLite said.
        cause: rusqlite::Error,
    },
    /// The file was written by a newer schema than this build knows; it is left untouched.
    #[error("historian {path}: schema version {found} is newer than this build's {known}; run a newer phagent or move the file aside")]
    SchemaTooNew {
        /// The database file.
        path: PathBuf,
        /// Its `user_version`.
        found: u32,
        /// [`super::schema::CURRENT_VERSION`].
        known: u32,
    },
    /// A read-only open found an older schema (only a read-write open migrates).
    #[error("historian {path}: schema version {found} is older than {current}; the daemon migrates it when it next opens it")]
    SchemaTooOld {
        /// The database file.
        path: PathBuf,
        /// Its `user_version`.
        found: u32,
        /// [`super::schema::CURRENT_VERSION`].
        current: u32,
    },
    /// A read-only open found a file that is not a historian (it is left untouched).
    #[error("historian {path}: {reason}")]
    NotAHistorian {
        /// The file.
        path: PathBuf,
        /// What it is instead.
        reason: String,
    },
    /// The file refused WAL mode.
    #[error("historian {path}: journal mode is {mode:?}, not wal")]
    NotWal {
        /// The database file.
        path: PathBuf,
        /// The mode SQLite kept.
        mode: String,
    },
    /// A time outside what nanosecond integers hold.
    #[error(
        "historian: {what} {time} is outside the years 1677 to 2262 that the historian stores"
    )]
    TimeOutOfRange {
        /// Which time.
        what: &'static str,
        /// The time.
        time: DateTime<Utc>,
    },
    /// A value could not be encoded.
    #[error("historian: cannot encode {what}: {message}")]
    Encode {
        /// Which value.
        what: &'static str,
        /// Why.
        message: String,
    },
    /// A stored row holds a value this build cannot read.
    #[error("historian: row of tick {tick_time}, column {column}: {problem}")]
    BadRow {
        /// The row's tick time.
        tick_time: DateTime<Utc>,
        /// The column.
        column: String,
        /// What is wrong, with the value.
        problem: String,
    },
    /// A file that failed its checks again after being renamed aside and recreated.
    #[error("historian {path}: unusable even after renaming the old file aside: {reason}")]
    Unusable {
        /// The database file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// `PRAGMA integrity_check` found problems.
    #[error("historian {path}: integrity check failed: {}", .problems.join("; "))]
    Integrity {
        /// The database file.
        path: PathBuf,
        /// SQLite's messages (at most 10).
        problems: Vec<String>,
    },
    /// The tick period given to the transition export is not a positive number.
    #[error("historian: tick period {value} s is not a positive number")]
    TickPeriod {
        /// The value.
        value: f64,
    },
    /// Writing the transition file failed.
    #[error("historian: {0}")]
    Transitions(crate::dataset::DatasetError),
    /// Writing the CSV export failed.
    #[error("historian: csv export: {0}")]
    Csv(csv::Error),
}

// Plain conversions, not `#[from]`: the message already holds the inner error, and a
// `source` would make chain printers (anyhow's `{:#}`) repeat it.
impl From<crate::dataset::DatasetError> for HistorianError {
    fn from(e: crate::dataset::DatasetError) -> Self {
        HistorianError::Transitions(e)
    }
}

impl From<csv::Error> for HistorianError {
    fn from(e: csv::Error) -> Self {
        HistorianError::Csv(e)
    }
}

//! The policy store's errors: each names the directory, file or version concerned.

use std::path::PathBuf;

use crate::agent::ArtifactError;

/// Errors of the policy store; each names the directory, file or version concerned.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A file operation failed.
    #[error("policy store {path}: {cause}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// Another process kept the store's lock for longer than the wait.
    #[error("policy store {root}: locked by another process (a promote, rollback, reject, add or the nightly swap) for more than {waited_s} s")]
    Locked {
        /// The store.
        root: PathBuf,
        /// How long this one waited, s.
        waited_s: f64,
    },
    /// The directory is not a policy store (no `versions/` in it).
    #[error("policy store {root}: not a policy store (no versions directory)")]
    NoStore {
        /// The directory given.
        root: PathBuf,
    },
    /// A text that cannot be a version id (and so a directory name).
    #[error("policy store: {version_id:?} is not a version id (letters, digits, '.', '-', '_'; not starting with '.')")]
    InvalidVersionId {
        /// The text given.
        version_id: String,
    },
    /// No such version in the store.
    #[error("policy store {root}: no version {version_id}")]
    UnknownVersion {
        /// The version asked for.
        version_id: String,
        /// The store's root.
        root: PathBuf,
    },
    /// An artifact to add does not load.
    #[error("policy store: artifact {dir} does not load: {cause}")]
    Artifact {
        /// The artifact directory.
        dir: PathBuf,
        /// Why.
        cause: Box<ArtifactError>,
    },
    /// A stored version does not load.
    #[error("policy store: version {version_id} does not load: {problem}")]
    VersionDoesNotLoad {
        /// The version.
        version_id: String,
        /// Why.
        problem: String,
    },
    /// A version id already stored with other contents.
    #[error("policy store: version {version_id} is already stored in {dir} with other weights")]
    Conflict {
        /// The version.
        version_id: String,
        /// The stored directory.
        dir: PathBuf,
    },
    /// Neither the current version nor any before it loads.
    #[error("policy store {root}: no version loads: {}", describe(.tried))]
    NothingLoads {
        /// The store's root.
        root: PathBuf,
        /// Each version tried, newest first, and why it failed.
        tried: Vec<(String, String)>,
    },
    /// A rollback without a current version.
    #[error("policy store {root}: no current version to roll back from")]
    NoCurrent {
        /// The store's root.
        root: PathBuf,
    },
    /// A rollback from a version with none before it.
    #[error("policy store {root}: version {current} is the first current version, there is none to roll back to")]
    NoPrevious {
        /// The store's root.
        root: PathBuf,
        /// The current version.
        current: String,
    },
    /// A rejection of the current version.
    #[error("policy store: version {version_id} is current; promote another or roll back before rejecting it")]
    RejectCurrent {
        /// The version.
        version_id: String,
    },
    /// The current pointer holds no version id.
    #[error("policy store: current pointer {path} holds {content:?}, not a version id")]
    Pointer {
        /// The pointer file.
        path: PathBuf,
        /// What it holds.
        content: String,
    },
    /// A line of the history is not an entry.
    #[error("policy store history {path}: line {line}: {message}")]
    History {
        /// The history file.
        path: PathBuf,
        /// Line number, from 1.
        line: usize,
        /// What the parser said.
        message: String,
    },
    /// A stored manifest cannot be read.
    #[error("policy store: manifest {path}: {message}")]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

fn describe(tried: &[(String, String)]) -> String {
    if tried.is_empty() {
        return "no version to try".to_owned();
    }
    tried
        .iter()
        .map(|(v, why)| format!("{v} ({why})"))
        .collect::<Vec<_>>()
        .join("; ")
}

//! What the store holds, as an operator sees it: every version with its status and problem
//! ([`PolicyStore::list`]), one manifest ([`PolicyStore::show`]) and the `policy list` table.

use std::fs;
use std::path::{Path, PathBuf};

use chrono::{DateTime, Utc};

use super::files::io;
use super::{history, PolicyStore, StoreError};
use crate::agent::artifact::{Manifest, MANIFEST_FILE};

/// Where a version stands.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum VersionStatus {
    /// The current version.
    Current,
    /// Was current before.
    Previous,
    /// Added, never current.
    Candidate,
    /// Declared unfit, with the reason.
    Rejected {
        /// Why.
        reason: String,
    },
}

impl std::fmt::Display for VersionStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            VersionStatus::Current => f.write_str("current"),
            VersionStatus::Previous => f.write_str("previous"),
            VersionStatus::Candidate => f.write_str("candidate"),
            VersionStatus::Rejected { reason } => write!(f, "rejected: {reason}"),
        }
    }
}

/// One stored version, as [`PolicyStore::list`] reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredVersion {
    /// The version id (its directory name).
    pub version_id: String,
    /// The version it was fine-tuned from.
    pub parent: Option<String>,
    /// Creation time from the manifest (the directory's time when the manifest is unreadable).
    pub created: DateTime<Utc>,
    /// Where it stands.
    pub status: VersionStatus,
    /// Its directory.
    pub dir: PathBuf,
    /// Why it does not load, if it does not.
    pub problem: Option<String>,
}

impl PolicyStore {
    /// Every stored version, oldest first (by creation time, then id).
    pub fn list(&self) -> Result<Vec<StoredVersion>, StoreError> {
        let entries = self.history()?;
        let current = self.pointer()?;
        let versions = self.versions_dir();
        let mut out = Vec::new();
        for item in fs::read_dir(&versions).map_err(io(&versions))? {
            let item = item.map_err(io(&versions))?;
            let name = item.file_name().to_string_lossy().into_owned();
            let dir = item.path();
            if name.starts_with('.') || !dir.is_dir() {
                continue;
            }
            let (parent, created, problem) = match self.load_version(&name) {
                Ok(a) => (a.manifest.parent, a.manifest.created, None),
                Err(problem) => {
                    let (parent, created) = loose_manifest(&dir);
                    (parent, created, Some(problem))
                }
            };
            let status = if current.as_deref() == Some(name.as_str()) {
                VersionStatus::Current
            } else if let Some(reason) = history::rejection(&entries, &name) {
                VersionStatus::Rejected { reason }
            } else if history::was_current(&entries, &name) {
                VersionStatus::Previous
            } else {
                VersionStatus::Candidate
            };
            out.push(StoredVersion {
                version_id: name,
                parent,
                created,
                status,
                dir,
                problem,
            });
        }
        out.sort_by(|a, b| (a.created, &a.version_id).cmp(&(b.created, &b.version_id)));
        Ok(out)
    }

    /// The manifest of a stored version (read even when its weights are damaged).
    pub fn show(&self, version_id: &str) -> Result<Manifest, StoreError> {
        let path = self.require(version_id)?.join(MANIFEST_FILE);
        let bytes = fs::read(&path).map_err(io(&path))?;
        serde_json::from_slice(&bytes).map_err(|e| StoreError::Manifest {
            path,
            message: e.to_string(),
        })
    }
}

/// Parent and creation time from a manifest that does not load as a whole; the directory's
/// modification time when even that fails.
fn loose_manifest(dir: &Path) -> (Option<String>, DateTime<Utc>) {
    let value: Option<serde_json::Value> = fs::read(dir.join(MANIFEST_FILE))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    let parent = value
        .as_ref()
        .and_then(|v| v.get("parent"))
        .and_then(|p| p.as_str())
        .map(str::to_owned);
    let created = value
        .as_ref()
        .and_then(|v| v.get("created"))
        .and_then(|c| c.as_str())
        .and_then(|c| DateTime::parse_from_rfc3339(c).ok())
        .map(|c| c.with_timezone(&Utc))
        .or_else(|| {
            fs::metadata(dir)
                .and_then(|m| m.modified())
                .ok()
                .map(DateTime::<Utc>::from)
        })
        .unwrap_or(DateTime::<Utc>::UNIX_EPOCH);
    (parent, created)
}

/// The `phagent policy list` table: version, parent, created, status, problem.
pub fn format_table(versions: &[StoredVersion]) -> String {
    let rows: Vec<[String; 5]> = versions
        .iter()
        .map(|v| {
            [
                v.version_id.clone(),
                v.parent.clone().unwrap_or_else(|| "-".to_owned()),
                v.created.format("%Y-%m-%d %H:%M:%S UTC").to_string(),
                v.status.to_string(),
                v.problem.clone().unwrap_or_else(|| "-".to_owned()),
            ]
        })
        .collect();
    let header = ["version", "parent", "created", "status", "problem"].map(str::to_owned);
    let mut widths = header.clone().map(|h| h.chars().count());
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut out = String::new();
    for row in std::iter::once(&header).chain(&rows) {
        let cells: Vec<String> = row
            .iter()
            .zip(widths)
            .enumerate()
            .map(|(i, (cell, w))| {
                if i + 1 == row.len() {
                    cell.clone()
                } else {
                    format!("{cell:<w$}")
                }
            })
            .collect();
        out.push_str(cells.join("  ").trim_end());
        out.push('\n');
    }
    out
}

//! The policy store: every policy version the daemon ever had, which one is current, and how
//! it got there.
//!
//! Layout under the root directory:
//! - `versions/<version_id>/`: one [`PolicyArtifact`] directory per version, never modified
//!   once in place (copied into a hidden `versions/.incoming-*` directory, synced, verified,
//!   then renamed);
//! - `staging/`: fresh directories where a child process writes a candidate
//!   ([`PolicyStore::staging_dir`]); nothing there is a version until [`PolicyStore::add`]
//!   verifies and copies it, so a half-written candidate never becomes one;
//! - `current`: the current version id, replaced atomically (synced temporary, rename, synced
//!   directory); it is the authority on which version is current;
//! - `history.jsonl`: append-only, one JSON line per add, promote, rollback and reject (time,
//!   action, version, previous, reason), synced after each line. It is written after the
//!   pointer, so a crash between the two can lose the last line, never the pointer.
//!
//! Loading ([`PolicyStore::load_current`]) verifies the artifact (checksum, shapes, finite
//! weights); a current version that does not load falls back to the newest version below it
//! on the history's stack of current versions that loads, and says which ones it skipped and
//! why. It never changes the pointer: a rollback is an explicit act.
//!
//! One writer at a time: every change (add, promote, rollback, reject) holds an exclusive
//! advisory lock on `lock` ([`files::StoreLock`], `flock`), so an operator's command racing the
//! daemon's nightly swap waits for it instead of interleaving pointer and history writes. The
//! nightly swap promotes its candidate only if the version it was trained from is still
//! current ([`PolicyStore::promote_if_current`]): an operator's promote during the night wins.

mod error;
mod files;
pub mod history;
mod listing;

use std::fs;
use std::path::{Path, PathBuf};

use chrono::Utc;

use crate::agent::artifact::MANIFEST_FILE;
use crate::agent::PolicyArtifact;
pub use error::StoreError;
use files::{io, StoreLock};
use history::{Action, HistoryEntry};
pub use listing::{format_table, StoredVersion, VersionStatus};

/// The policy to run, as [`PolicyStore::load_current`] found it.
#[derive(Clone, Debug, PartialEq)]
pub struct CurrentPolicy {
    /// The version loaded.
    pub version_id: String,
    /// Its artifact, verified.
    pub artifact: PolicyArtifact,
    /// Versions of the history tried before it that failed to load, with the reason, newest
    /// first (empty when the current version loaded).
    pub skipped: Vec<(String, String)>,
}

/// The store at one root directory.
#[derive(Clone, Debug)]
pub struct PolicyStore {
    root: PathBuf,
}

/// Checks that `id` can name a version directory.
fn check_version_id(id: &str) -> Result<(), StoreError> {
    let fine = !id.is_empty()
        && id.len() <= 200
        && !id.starts_with('.')
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_'));
    if fine {
        Ok(())
    } else {
        Err(StoreError::InvalidVersionId {
            version_id: id.to_owned(),
        })
    }
}

impl PolicyStore {
    /// Opens the store at `root`, creating the layout (root, `versions/`, `staging/`) if absent.
    pub fn open(root: &Path) -> Result<PolicyStore, StoreError> {
        fs::create_dir_all(root).map_err(io(root))?;
        let store = PolicyStore {
            root: root.to_owned(),
        };
        files::ensure_dir(&store.versions_dir())?;
        files::ensure_dir(&store.root.join("staging"))?;
        Ok(store)
    }

    /// Opens an existing store at `root`; refuses a directory without `versions/` (so a
    /// mistyped path is an error, not a new empty store).
    pub fn open_existing(root: &Path) -> Result<PolicyStore, StoreError> {
        if !root.join("versions").is_dir() {
            return Err(StoreError::NoStore {
                root: root.to_owned(),
            });
        }
        PolicyStore::open(root)
    }

    /// The root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    fn versions_dir(&self) -> PathBuf {
        self.root.join("versions")
    }

    fn pointer_path(&self) -> PathBuf {
        self.root.join("current")
    }

    fn history_path(&self) -> PathBuf {
        self.root.join("history.jsonl")
    }

    /// The directory of `version_id` (whether or not it exists).
    pub fn version_dir(&self, version_id: &str) -> Result<PathBuf, StoreError> {
        check_version_id(version_id)?;
        Ok(self.versions_dir().join(version_id))
    }

    /// A fresh, empty directory under `staging/`, unique to this call, named after `label`
    /// (reduced to letters, digits, '-' and '_'): where a child process writes a candidate.
    pub fn staging_dir(&self, label: &str) -> Result<PathBuf, StoreError> {
        let label: String = label
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '-'
                }
            })
            .take(64)
            .collect();
        let label = if label.is_empty() {
            "candidate"
        } else {
            &label
        };
        let stamp = Utc::now().format("%Y%m%dT%H%M%S%.3fZ");
        let staging = self.root.join("staging");
        for n in 0u32.. {
            let dir = staging.join(format!("{label}-{stamp}-{}-{n}", std::process::id()));
            match fs::create_dir(&dir) {
                Ok(()) => return Ok(dir),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(io(&dir)(e)),
            }
        }
        Err(io(&staging)(std::io::Error::other(
            "no unused staging directory name",
        )))
    }

    /// Removes what a process killed in the middle of its work left behind: the directories of
    /// `staging/` and the hidden `versions/.incoming-*` copies whose creating process (the pid
    /// in their name) no longer runs. Returns the paths removed; a path that cannot be removed
    /// is left (it is ignored by every reader anyway).
    pub fn remove_abandoned(&self) -> Vec<PathBuf> {
        let mut removed = Vec::new();
        let candidates = |dir: PathBuf, hidden: bool| {
            fs::read_dir(&dir)
                .into_iter()
                .flatten()
                .flatten()
                .map(|e| e.path())
                .filter(move |p| {
                    let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
                    name.is_some_and(|n| n.starts_with(".incoming-") == hidden)
                })
        };
        let abandoned = candidates(self.root.join("staging"), false)
            .chain(candidates(self.versions_dir(), true))
            .filter(|p| creator_pid(p).is_some_and(|pid| !process_alive(pid)));
        for path in abandoned {
            if fs::remove_dir_all(&path).is_ok() {
                removed.push(path);
            }
        }
        removed
    }

    /// Verifies the artifact in `artifact_dir` ([`PolicyArtifact::load`]) and stores it as
    /// `versions/<version_id>`: copied into a hidden temporary directory, synced, verified
    /// again, renamed into place. The same version added again is fine (nothing changes).
    /// Returns the version id.
    pub fn add(&self, artifact_dir: &Path) -> Result<String, StoreError> {
        let _lock = StoreLock::take(&self.root)?;
        let artifact =
            PolicyArtifact::load(artifact_dir).map_err(|source| StoreError::Artifact {
                dir: artifact_dir.to_owned(),
                cause: Box::new(source),
            })?;
        let id = artifact.manifest.version_id.clone();
        let target = self.version_dir(&id)?;
        if target.exists() {
            return match self.load_version(&id) {
                Ok(stored) if stored.manifest.weights == artifact.manifest.weights => Ok(id),
                Ok(_) => Err(StoreError::Conflict {
                    version_id: id,
                    dir: target,
                }),
                Err(problem) => Err(StoreError::VersionDoesNotLoad {
                    version_id: id,
                    problem,
                }),
            };
        }
        let incoming = self.versions_dir().join(format!(
            ".incoming-{id}-{}-{}",
            std::process::id(),
            Utc::now().timestamp_nanos_opt().unwrap_or_default()
        ));
        fs::create_dir(&incoming).map_err(io(&incoming))?;
        let copied = (|| {
            for file in [MANIFEST_FILE, artifact.manifest.weights.file.as_str()] {
                let from = artifact_dir.join(file);
                let bytes = fs::read(&from).map_err(io(&from))?;
                files::write_new(&incoming.join(file), &bytes)?;
            }
            files::sync_dir(&incoming)?;
            let copy = PolicyArtifact::load(&incoming).map_err(|source| StoreError::Artifact {
                dir: artifact_dir.to_owned(),
                cause: Box::new(source),
            })?;
            if copy.manifest != artifact.manifest {
                return Err(StoreError::Conflict {
                    version_id: id.clone(),
                    dir: artifact_dir.to_owned(),
                });
            }
            fs::rename(&incoming, &target).map_err(io(&target))?;
            files::sync_dir(&self.versions_dir())
        })();
        if let Err(e) = copied {
            // Best effort: the hidden directory is ignored by every reader anyway.
            let _ = fs::remove_dir_all(&incoming);
            return Err(e);
        }
        self.append(
            Action::Add,
            &id,
            None,
            &format!("added from {}", artifact_dir.display()),
        )?;
        Ok(id)
    }

    /// The version the `current` pointer names (whether or not it loads).
    pub fn current_version(&self) -> Result<Option<String>, StoreError> {
        self.pointer()
    }

    /// Loads and verifies a stored version; the error is the reason it does not load.
    fn load_version(&self, id: &str) -> Result<PolicyArtifact, String> {
        let dir = self.version_dir(id).map_err(|e| e.to_string())?;
        if !dir.is_dir() {
            return Err(format!("no directory {}", dir.display()));
        }
        let artifact = PolicyArtifact::load(&dir).map_err(|e| e.to_string())?;
        if artifact.manifest.version_id != id {
            return Err(format!(
                "directory {} holds version {}",
                dir.display(),
                artifact.manifest.version_id
            ));
        }
        Ok(artifact)
    }

    /// The current pointer: `None` when never set.
    fn pointer(&self) -> Result<Option<String>, StoreError> {
        let path = self.pointer_path();
        match fs::read_to_string(&path) {
            Ok(text) => {
                let id = text.trim();
                check_version_id(id).map_err(|_| StoreError::Pointer {
                    path: path.clone(),
                    content: text.clone(),
                })?;
                Ok(Some(id.to_owned()))
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io(&path)(e)),
        }
    }

    fn history(&self) -> Result<Vec<HistoryEntry>, StoreError> {
        history::read(&self.history_path())
    }

    fn append(
        &self,
        action: Action,
        version: &str,
        previous: Option<String>,
        reason: &str,
    ) -> Result<(), StoreError> {
        let entry = HistoryEntry {
            time: Utc::now(),
            action,
            version: version.to_owned(),
            previous,
            reason: reason.to_owned(),
        };
        let path = self.history_path();
        let line = serde_json::to_string(&entry).map_err(|e| StoreError::History {
            path: path.clone(),
            line: 0,
            message: e.to_string(),
        })?;
        files::append_line(&path, &line)
    }

    /// The versions to try, newest first: `current`, then the history's stack below it.
    fn chain(&self, current: &str) -> Result<Vec<String>, StoreError> {
        let mut chain = vec![current.to_owned()];
        for v in history::current_stack(&self.history()?).into_iter().rev() {
            if !chain.contains(&v) {
                chain.push(v);
            }
        }
        Ok(chain)
    }

    /// The policy to run. `None`: no current version was ever set. A current version that
    /// does not load gives the newest version before it (history) that does, the failed ones
    /// listed in `skipped`; when none loads, an error names each version and why.
    pub fn load_current(&self) -> Result<Option<CurrentPolicy>, StoreError> {
        let Some(current) = self.pointer()? else {
            return Ok(None);
        };
        let first = match self.load_version(&current) {
            Ok(artifact) => {
                return Ok(Some(CurrentPolicy {
                    version_id: current,
                    artifact,
                    skipped: Vec::new(),
                }))
            }
            Err(problem) => problem,
        };
        let mut skipped = vec![(current.clone(), first)];
        for id in self.chain(&current)?.into_iter().skip(1) {
            match self.load_version(&id) {
                Ok(artifact) => {
                    return Ok(Some(CurrentPolicy {
                        version_id: id,
                        artifact,
                        skipped,
                    }))
                }
                Err(problem) => skipped.push((id, problem)),
            }
        }
        Err(StoreError::NothingLoads {
            root: self.root.clone(),
            tried: skipped,
        })
    }

    /// Makes `version_id` current; it must be stored and load. Promoting the current version
    /// changes nothing.
    pub fn promote(&self, version_id: &str, reason: &str) -> Result<(), StoreError> {
        let _lock = StoreLock::take(&self.root)?;
        self.promote_locked(version_id, reason)
    }

    /// Makes `version_id` current only if `expected` is current now (`None`: no version is),
    /// both under one lock: the nightly swap of a candidate trained from `expected`. Returns
    /// the version found current instead when it is not `expected` (nothing changed).
    pub fn promote_if_current(
        &self,
        expected: Option<&str>,
        version_id: &str,
        reason: &str,
    ) -> Result<Result<(), Option<String>>, StoreError> {
        let _lock = StoreLock::take(&self.root)?;
        let found = self.pointer()?;
        if found.as_deref() != expected {
            return Ok(Err(found));
        }
        self.promote_locked(version_id, reason).map(Ok)
    }

    fn promote_locked(&self, version_id: &str, reason: &str) -> Result<(), StoreError> {
        self.require(version_id)?;
        self.load_version(version_id)
            .map_err(|problem| StoreError::VersionDoesNotLoad {
                version_id: version_id.to_owned(),
                problem,
            })?;
        let previous = self.pointer()?;
        if previous.as_deref() == Some(version_id) {
            return Ok(());
        }
        files::replace_atomically(&self.pointer_path(), format!("{version_id}\n").as_bytes())?;
        self.append(Action::Promote, version_id, previous, reason)
    }

    /// Makes current the version that was current before the present one (skipping ones that
    /// do not load); returns it.
    pub fn rollback(&self, reason: &str) -> Result<String, StoreError> {
        let _lock = StoreLock::take(&self.root)?;
        let Some(current) = self.pointer()? else {
            return Err(StoreError::NoCurrent {
                root: self.root.clone(),
            });
        };
        let chain = self.chain(&current)?;
        if chain.len() < 2 {
            return Err(StoreError::NoPrevious {
                root: self.root.clone(),
                current,
            });
        }
        let mut tried = Vec::new();
        for id in chain.into_iter().skip(1) {
            match self.load_version(&id) {
                Ok(_) => {
                    files::replace_atomically(&self.pointer_path(), format!("{id}\n").as_bytes())?;
                    self.append(Action::Rollback, &id, Some(current), reason)?;
                    return Ok(id);
                }
                Err(problem) => tried.push((id, problem)),
            }
        }
        Err(StoreError::NothingLoads {
            root: self.root.clone(),
            tried,
        })
    }

    /// Records that `version_id` is unfit (it stays stored); the current version cannot be
    /// rejected.
    pub fn reject(&self, version_id: &str, reason: &str) -> Result<(), StoreError> {
        let _lock = StoreLock::take(&self.root)?;
        self.require(version_id)?;
        if self.pointer()?.as_deref() == Some(version_id) {
            return Err(StoreError::RejectCurrent {
                version_id: version_id.to_owned(),
            });
        }
        self.append(Action::Reject, version_id, None, reason)
    }

    /// The directory of a stored version, or an error naming the unknown id.
    fn require(&self, version_id: &str) -> Result<PathBuf, StoreError> {
        let unknown = || StoreError::UnknownVersion {
            version_id: version_id.to_owned(),
            root: self.root.clone(),
        };
        let dir = self.version_dir(version_id).map_err(|_| unknown())?;
        if dir.is_dir() {
            Ok(dir)
        } else {
            Err(unknown())
        }
    }

    /// The history, oldest first.
    pub fn history_entries(&self) -> Result<Vec<HistoryEntry>, StoreError> {
        self.history()
    }
}

/// The creating process of a staging or incoming directory: the pid before the last `-`.
fn creator_pid(dir: &Path) -> Option<u32> {
    let name = dir.file_name()?.to_str()?;
    let mut parts = name.rsplit('-');
    parts.next()?;
    parts.next()?.parse().ok()
}

/// Whether a process `pid` exists (Linux `/proc`).
fn process_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

#[cfg(test)]
mod tests;

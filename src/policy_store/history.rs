//! The store's append-only history (`history.jsonl`): one JSON object per line for every
//! add, promotion, rollback and rejection, and the replay that turns it into the stack of
//! versions that were current.
//!
//! The stack: a promotion pushes the version (moving it to the top if it was already on the
//! stack), a rollback pops down to the version it went back to, a rejection takes the version
//! off. Its top is the current version, the ones below it, newest first, are where a rollback
//! or a fallback goes. A last line torn by a crash (no newline, not JSON) is ignored.

use std::path::Path;

use chrono::{DateTime, Utc};
use serde::{Deserialize, Serialize};

use super::StoreError;

/// What an entry records.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    /// A version was stored.
    Add,
    /// A version was made current.
    Promote,
    /// The current version was replaced by an earlier one.
    Rollback,
    /// A version was declared unfit (the validation gate, or an operator).
    Reject,
}

/// One line of `history.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HistoryEntry {
    /// When, UTC.
    #[serde(with = "crate::agent::dataset::rfc3339")]
    pub time: DateTime<Utc>,
    /// What happened.
    pub action: Action,
    /// The version concerned (for promote and rollback: the new current one).
    pub version: String,
    /// For promote and rollback: the version current before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub previous: Option<String>,
    /// Why.
    pub reason: String,
}

/// Reads every entry of `path` (none when the file does not exist).
pub fn read(path: &Path) -> Result<Vec<HistoryEntry>, StoreError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => {
            return Err(StoreError::Io {
                path: path.to_owned(),
                cause: source,
            })
        }
    };
    let torn_tail = !text.is_empty() && !text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    let mut entries = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<HistoryEntry>(line) {
            Ok(entry) => entries.push(entry),
            Err(_) if torn_tail && i + 1 == lines.len() => {}
            Err(e) => {
                return Err(StoreError::History {
                    path: path.to_owned(),
                    line: i + 1,
                    message: e.to_string(),
                })
            }
        }
    }
    Ok(entries)
}

/// The stack of versions that were current, bottom first (see the module docs).
pub fn current_stack(entries: &[HistoryEntry]) -> Vec<String> {
    let mut stack: Vec<String> = Vec::new();
    for e in entries {
        match e.action {
            Action::Add => {}
            Action::Promote => {
                stack.retain(|v| *v != e.version);
                stack.push(e.version.clone());
            }
            Action::Rollback => match stack.iter().rposition(|v| *v == e.version) {
                Some(at) => stack.truncate(at + 1),
                None => stack.push(e.version.clone()),
            },
            Action::Reject => stack.retain(|v| *v != e.version),
        }
    }
    stack
}

/// Whether `version` was ever current.
pub fn was_current(entries: &[HistoryEntry], version: &str) -> bool {
    entries.iter().any(|e| {
        (matches!(e.action, Action::Promote | Action::Rollback) && e.version == version)
            || e.previous.as_deref() == Some(version)
    })
}

/// The reason of the version's rejection, when a rejection is its last promote, rollback or
/// reject entry.
pub fn rejection(entries: &[HistoryEntry], version: &str) -> Option<String> {
    entries
        .iter()
        .rev()
        .find(|e| e.version == version && e.action != Action::Add)
        .filter(|e| e.action == Action::Reject)
        .map(|e| e.reason.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(action: Action, version: &str) -> HistoryEntry {
        HistoryEntry {
            time: DateTime::<Utc>::UNIX_EPOCH,
            action,
            version: version.to_owned(),
            previous: None,
            reason: String::new(),
        }
    }

    #[test]
    fn the_stack_follows_promotions_rollbacks_and_rejections() {
        use Action::*;
        let check = |steps: &[(Action, &str)], expected: &[&str]| {
            let entries: Vec<HistoryEntry> = steps.iter().map(|(a, v)| entry(*a, v)).collect();
            assert_eq!(current_stack(&entries), expected, "{steps:?}");
        };
        check(&[], &[]);
        check(&[(Add, "a"), (Promote, "a")], &["a"]);
        check(
            &[(Promote, "a"), (Promote, "b"), (Promote, "c")],
            &["a", "b", "c"],
        );
        check(
            &[
                (Promote, "a"),
                (Promote, "b"),
                (Promote, "c"),
                (Rollback, "b"),
            ],
            &["a", "b"],
        );
        check(
            &[
                (Promote, "a"),
                (Promote, "b"),
                (Promote, "c"),
                (Rollback, "a"),
            ],
            &["a"],
        );
        check(
            &[(Promote, "a"), (Promote, "b"), (Promote, "a")],
            &["b", "a"],
        );
        check(&[(Promote, "a"), (Promote, "b"), (Reject, "a")], &["b"]);
        check(&[(Promote, "a"), (Rollback, "z")], &["a", "z"]);
    }

    #[test]
    fn a_torn_last_line_is_ignored_and_a_bad_middle_line_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("history.jsonl");
        let good = serde_json::to_string(&entry(Action::Promote, "a")).unwrap();
        std::fs::write(&path, format!("{good}\n{{\"time\":\"2023")).unwrap();
        assert_eq!(read(&path).unwrap().len(), 1);
        std::fs::write(&path, format!("{good}\nnot json\n{good}\n")).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("history.jsonl") && e.contains("line 2"), "{e}");
        assert!(read(&dir.path().join("absent")).unwrap().is_empty());
    }
}

//! A training dataset (named observations, transitions, the time window they come from), its
//! validation and its SHA-256 fingerprint, recorded in every artifact's manifest.
//!
//! Invariants: a dataset that passes [`Dataset::validate`] has at least one transition, and
//! every transition has one finite value per observation name, a finite reward and an action
//! inside the bounds. The fingerprint covers the names and every field of every transition in
//! order (f32 little-endian bytes), so any change of data or order changes it.

use chrono::{DateTime, Utc};
use sha2::{Digest, Sha256};

use crate::agent::networks::ActionBounds;
use crate::agent::replay::{check_transition, ReplayError, Transition};

/// The time span the transitions were logged in (UTC).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetWindow {
    /// First tick, UTC.
    #[serde(with = "crate::agent::dataset::rfc3339")]
    pub start: DateTime<Utc>,
    /// Last tick, UTC.
    #[serde(with = "crate::agent::dataset::rfc3339")]
    pub end: DateTime<Utc>,
}

/// Transitions with the names of their observation components.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// Names of the observation components, in order (the control core defines them).
    pub observation_names: Vec<String>,
    /// Transitions, oldest first; only ticks where the controller was active.
    pub transitions: Vec<Transition>,
    /// When they were logged.
    pub window: DatasetWindow,
}

/// Why a dataset cannot be trained on.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DatasetError {
    /// No transition.
    #[error("dataset {start}..{end}: no transitions")]
    Empty {
        /// Window start.
        start: DateTime<Utc>,
        /// Window end.
        end: DateTime<Utc>,
    },
    /// No observation names.
    #[error("dataset: no observation names")]
    NoObservationNames,
    /// The window ends before it starts.
    #[error("dataset: window end {end} is before its start {start}")]
    Window {
        /// Window start.
        start: DateTime<Utc>,
        /// Window end.
        end: DateTime<Utc>,
    },
    /// A transition has the wrong size or a non-finite value.
    #[error("dataset {which}: {error}")]
    Transition {
        /// `recent` or `historical`.
        which: &'static str,
        /// What is wrong with it (in the message, not a separate cause: printed once).
        error: ReplayError,
    },
    /// An action outside the action bounds.
    #[error("dataset {which}: transition {index}: action {action_l_min} L/min is outside [{min_l_min}, {max_l_min}]")]
    ActionOutOfBounds {
        /// `recent` or `historical`.
        which: &'static str,
        /// Position of the transition.
        index: usize,
        /// The action, L/min.
        action_l_min: f32,
        /// Lower bound, L/min.
        min_l_min: f32,
        /// Upper bound, L/min.
        max_l_min: f32,
    },
}

/// Checks transitions against an observation size and the action bounds.
pub(crate) fn check_transitions(
    which: &'static str,
    transitions: &[Transition],
    observation_size: usize,
    bounds: ActionBounds,
) -> Result<(), DatasetError> {
    for (index, transition) in transitions.iter().enumerate() {
        check_transition(index, transition, observation_size)
            .map_err(|error| DatasetError::Transition { which, error })?;
        let action_l_min = transition.action_l_min;
        if !(bounds.min_l_min..=bounds.max_l_min).contains(&action_l_min) {
            return Err(DatasetError::ActionOutOfBounds {
                which,
                index,
                action_l_min,
                min_l_min: bounds.min_l_min,
                max_l_min: bounds.max_l_min,
            });
        }
    }
    Ok(())
}

impl Dataset {
    /// Values per observation.
    pub fn observation_size(&self) -> usize {
        self.observation_names.len()
    }

    /// Checks the dataset (see the module invariants).
    pub fn validate(&self, bounds: ActionBounds) -> Result<(), DatasetError> {
        if self.observation_names.is_empty() {
            return Err(DatasetError::NoObservationNames);
        }
        let DatasetWindow { start, end } = self.window;
        if end < start {
            return Err(DatasetError::Window { start, end });
        }
        if self.transitions.is_empty() {
            return Err(DatasetError::Empty { start, end });
        }
        check_transitions("recent", &self.transitions, self.observation_size(), bounds)
    }
}

/// SHA-256 of observation names and transition sequences (in the order given), lowercase hex.
pub fn fingerprint(observation_names: &[String], parts: &[&[Transition]]) -> String {
    let mut hasher = Sha256::new();
    hasher.update((observation_names.len() as u64).to_le_bytes());
    for name in observation_names {
        hasher.update((name.len() as u64).to_le_bytes());
        hasher.update(name.as_bytes());
    }
    for part in parts {
        hasher.update((part.len() as u64).to_le_bytes());
        for transition in *part {
            for value in transition
                .observation
                .iter()
                .chain([&transition.action_l_min, &transition.reward])
                .chain(&transition.next_observation)
            {
                hasher.update(value.to_le_bytes());
            }
            hasher.update([u8::from(transition.terminal)]);
        }
    }
    hex(&hasher.finalize())
}

/// Lowercase hex of bytes.
pub(crate) fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes
        .iter()
        .fold(String::with_capacity(2 * bytes.len()), |mut s, b| {
            // Writing into a String cannot fail.
            let _ = write!(s, "{b:02x}");
            s
        })
}

/// Serde of `DateTime<Utc>` as an RFC 3339 string (chrono's serde feature is not enabled).
pub(crate) mod rfc3339 {
    use chrono::{DateTime, SecondsFormat, Utc};
    use serde::{Deserialize, Deserializer, Serializer};

    pub(crate) fn serialize<S: Serializer>(time: &DateTime<Utc>, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&time.to_rfc3339_opts(SecondsFormat::Millis, true))
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<DateTime<Utc>, D::Error> {
        let text = String::deserialize(d)?;
        DateTime::parse_from_rfc3339(&text)
            .map(|t| t.with_timezone(&Utc))
            .map_err(|e| serde::de::Error::custom(format!("time {text:?}: {e}")))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;

    fn dataset() -> Dataset {
        let start = DateTime::parse_from_rfc3339("2023-04-01T08:00:00Z")
            .unwrap()
            .with_timezone(&Utc);
        Dataset {
            observation_names: vec!["error".into(), "integral".into()],
            transitions: (0..3)
                .map(|i| Transition {
                    observation: vec![i as f32, 0.0],
                    action_l_min: 2.0,
                    reward: 9.0,
                    next_observation: vec![i as f32 + 1.0, 0.0],
                    terminal: i == 2,
                })
                .collect(),
            window: DatasetWindow {
                start,
                end: start + chrono::Duration::hours(10),
            },
        }
    }

    #[test]
    fn fingerprint_changes_with_any_value_or_order() {
        let base = dataset();
        let hash = fingerprint(&base.observation_names, &[&base.transitions]);
        assert_eq!(hash.len(), 64);
        assert_eq!(
            hash,
            fingerprint(&base.observation_names, &[&base.transitions])
        );
        let mut changed = base.clone();
        changed.transitions[1].reward = 9.000001;
        assert_ne!(
            hash,
            fingerprint(&changed.observation_names, &[&changed.transitions])
        );
        let mut reordered = base.clone();
        reordered.transitions.swap(0, 1);
        assert_ne!(
            hash,
            fingerprint(&reordered.observation_names, &[&reordered.transitions])
        );
        let mut terminal = base.clone();
        terminal.transitions[0].terminal = true;
        assert_ne!(
            hash,
            fingerprint(&terminal.observation_names, &[&terminal.transitions])
        );
    }

    #[test]
    fn validation_names_the_problem() {
        let bounds = ActionBounds::CO2_VALVE;
        dataset().validate(bounds).unwrap();
        let mut out_of_bounds = dataset();
        out_of_bounds.transitions[2].action_l_min = 10.5;
        assert_eq!(
            out_of_bounds.validate(bounds).unwrap_err().to_string(),
            "dataset recent: transition 2: action 10.5 L/min is outside [0, 10]"
        );
        let mut empty = dataset();
        empty.transitions.clear();
        assert!(matches!(
            empty.validate(bounds),
            Err(DatasetError::Empty { .. })
        ));
        let window = dataset().window;
        let json = serde_json::to_string(&window).unwrap();
        assert_eq!(
            json,
            r#"{"start":"2023-04-01T08:00:00.000Z","end":"2023-04-01T18:00:00.000Z"}"#
        );
        assert_eq!(
            serde_json::from_str::<DatasetWindow>(&json).unwrap(),
            window
        );
    }
}

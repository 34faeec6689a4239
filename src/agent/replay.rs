//! Transitions and the replay buffer the trainer samples from.
//!
//! Invariants:
//! - Every stored transition has `observation_size` finite observation and next-observation
//!   values and a finite action and reward; [`ReplayBuffer::push`] refuses anything else.
//! - The buffer never holds more than `capacity` transitions: once full, each push replaces the
//!   oldest (FIFO), so a buffer filled with historical data and then fed recent data keeps the
//!   most recent `capacity`.
//! - The protected pool (optional) is a separate, never-evicted set; when it is set, exactly
//!   `round(fraction × batch_size)` of each batch come from it, the rest from the FIFO part.
//! - Sampling is uniform with replacement and driven only by the buffer's seeded stream.

use std::collections::VecDeque;

use crate::agent::rng::{Stream, TrainingRng};

/// One step of logged operation while the controller was active.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Transition {
    /// The observation the action was taken on (raw, not normalised).
    pub observation: Vec<f32>,
    /// The CO2 flow applied, L/min.
    pub action_l_min: f32,
    /// The reward received for the step, r = −ln(e² + ε).
    pub reward: f32,
    /// The observation at the next tick.
    pub next_observation: Vec<f32>,
    /// The controller deactivated after this step: the target does not bootstrap.
    pub terminal: bool,
}

/// Why a transition or a batch request was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ReplayError {
    /// The observation or next observation has the wrong number of values.
    #[error("transition {index}: {field} has {got} values, the buffer expects {expected}")]
    ObservationSize {
        /// Position of the transition in the pushed sequence.
        index: usize,
        /// `observation` or `next_observation`.
        field: &'static str,
        /// Values found.
        got: usize,
        /// Values expected.
        expected: usize,
    },
    /// A value of the transition is NaN or infinite.
    #[error("transition {index}: {field} holds a non-finite value ({value})")]
    NonFinite {
        /// Position of the transition in the pushed sequence.
        index: usize,
        /// The field holding it.
        field: &'static str,
        /// The offending value.
        value: f32,
    },
    /// Capacity zero, observation size zero or a batch size of zero.
    #[error("replay buffer: {what} must be positive, got 0")]
    Zero {
        /// Which quantity.
        what: &'static str,
    },
    /// The protected fraction is outside [0, 1].
    #[error("replay buffer: protected fraction {0} is outside [0, 1]")]
    ProtectedFraction(f64),
    /// A batch was asked of a part of the buffer that holds nothing.
    #[error("replay buffer: cannot sample {wanted} transitions from an empty {part} part")]
    Empty {
        /// `fifo` or `protected`.
        part: &'static str,
        /// Transitions asked of it.
        wanted: usize,
    },
}

/// A sampled mini-batch, row-major: `observations[i * observation_size + j]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// Observation values, `len × observation_size`.
    pub observations: Vec<f32>,
    /// Actions, L/min.
    pub actions_l_min: Vec<f32>,
    /// Rewards.
    pub rewards: Vec<f32>,
    /// Next observation values, `len × observation_size`.
    pub next_observations: Vec<f32>,
    /// 1.0 where the transition is terminal, else 0.0.
    pub terminal: Vec<f32>,
}

impl Batch {
    fn with_capacity(batch_size: usize, observation_size: usize) -> Self {
        Self {
            observations: Vec::with_capacity(batch_size * observation_size),
            actions_l_min: Vec::with_capacity(batch_size),
            rewards: Vec::with_capacity(batch_size),
            next_observations: Vec::with_capacity(batch_size * observation_size),
            terminal: Vec::with_capacity(batch_size),
        }
    }

    fn push(&mut self, transition: &Transition) {
        self.observations.extend_from_slice(&transition.observation);
        self.actions_l_min.push(transition.action_l_min);
        self.rewards.push(transition.reward);
        self.next_observations
            .extend_from_slice(&transition.next_observation);
        self.terminal
            .push(if transition.terminal { 1.0 } else { 0.0 });
    }

    /// Number of transitions in the batch.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}

/// Checks one transition against the observation size and finiteness.
pub(crate) fn check_transition(
    index: usize,
    transition: &Transition,
    observation_size: usize,
) -> Result<(), ReplayError> {
    for (field, values) in [
        ("observation", &transition.observation),
        ("next_observation", &transition.next_observation),
    ] {
        if values.len() != observation_size {
            return Err(ReplayError::ObservationSize {
                index,
                field,
                got: values.len(),
                expected: observation_size,
            });
        }
        if let Some(&value) = values.iter().find(|v| !v.is_finite()) {
            return Err(ReplayError::NonFinite {
                index,
                field,
                value,
            });
        }
    }
    for (field, value) in [
        ("action_l_min", transition.action_l_min),
        ("reward", transition.reward),
    ] {
        if !value.is_finite() {
            return Err(ReplayError::NonFinite {
                index,
                field,
                value,
            });
        }
    }
    Ok(())
}

/// A fixed-capacity FIFO replay buffer with an optional protected historical pool.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    observation_size: usize,
    capacity: usize,
    fifo: VecDeque<Transition>,
    protected: Vec<Transition>,
    protected_fraction: f64,
    rng: TrainingRng,
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions of `observation_size` values, sampling from
    /// the stream of `seed`.
    pub fn new(capacity: usize, observation_size: usize, seed: u64) -> Result<Self, ReplayError> {
        if capacity == 0 {
            return Err(ReplayError::Zero { what: "capacity" });
        }
        if observation_size == 0 {
            return Err(ReplayError::Zero {
                what: "observation size",
            });
        }
        Ok(Self {
            observation_size,
            capacity,
            fifo: VecDeque::with_capacity(capacity.min(1 << 20)),
            protected: Vec::new(),
            protected_fraction: 0.0,
            rng: TrainingRng::new(seed, Stream::Sampling),
        })
    }

    /// Appends one transition, evicting the oldest when full.
    pub fn push(&mut self, transition: Transition) -> Result<(), ReplayError> {
        check_transition(0, &transition, self.observation_size)?;
        if self.fifo.len() == self.capacity {
            self.fifo.pop_front();
        }
        self.fifo.push_back(transition);
        Ok(())
    }

    /// Appends transitions in order (oldest first); all are checked before any is stored, and
    /// an error names the position of the first bad one.
    pub fn extend(&mut self, transitions: &[Transition]) -> Result<(), ReplayError> {
        for (index, transition) in transitions.iter().enumerate() {
            check_transition(index, transition, self.observation_size)?;
        }
        let skip = transitions.len().saturating_sub(self.capacity);
        for transition in &transitions[skip..] {
            if self.fifo.len() == self.capacity {
                self.fifo.pop_front();
            }
            self.fifo.push_back(transition.clone());
        }
        Ok(())
    }

    /// Sets the protected pool and the fraction of each batch drawn from it (0 disables it).
    pub fn set_protected(
        &mut self,
        transitions: &[Transition],
        fraction: f64,
    ) -> Result<(), ReplayError> {
        if !(0.0..=1.0).contains(&fraction) {
            return Err(ReplayError::ProtectedFraction(fraction));
        }
        for (index, transition) in transitions.iter().enumerate() {
            check_transition(index, transition, self.observation_size)?;
        }
        self.protected = transitions.to_vec();
        self.protected_fraction = fraction;
        Ok(())
    }

    /// Transitions in the FIFO part.
    pub fn len(&self) -> usize {
        self.fifo.len()
    }

    /// Whether the FIFO part is empty.
    pub fn is_empty(&self) -> bool {
        self.fifo.is_empty()
    }

    /// Transitions in the protected pool.
    pub fn protected_len(&self) -> usize {
        self.protected.len()
    }

    /// The capacity of the FIFO part.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The number of values in an observation.
    pub fn observation_size(&self) -> usize {
        self.observation_size
    }

    /// The FIFO part, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &Transition> {
        self.fifo.iter()
    }

    /// How many of a batch of `batch_size` come from the protected pool.
    pub fn protected_per_batch(&self, batch_size: usize) -> usize {
        if self.protected.is_empty() {
            0
        } else {
            ((self.protected_fraction * batch_size as f64).round() as usize).min(batch_size)
        }
    }

    /// Draws a batch uniformly with replacement: the protected share first, then the rest.
    pub fn sample(&mut self, batch_size: usize) -> Result<Batch, ReplayError> {
        if batch_size == 0 {
            return Err(ReplayError::Zero { what: "batch size" });
        }
        let from_protected = self.protected_per_batch(batch_size);
        let from_fifo = batch_size - from_protected;
        if from_fifo > 0 && self.fifo.is_empty() {
            return Err(ReplayError::Empty {
                part: "fifo",
                wanted: from_fifo,
            });
        }
        let mut batch = Batch::with_capacity(batch_size, self.observation_size);
        for _ in 0..from_protected {
            let index = self.rng.index_below(self.protected.len());
            batch.push(&self.protected[index]);
        }
        for _ in 0..from_fifo {
            let index = self.rng.index_below(self.fifo.len());
            batch.push(&self.fifo[index]);
        }
        Ok(batch)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;

    fn transition(tag: f32) -> Transition {
        Transition {
            observation: vec![tag, 0.0],
            action_l_min: 1.0,
            reward: 10.0,
            next_observation: vec![tag, 1.0],
            terminal: false,
        }
    }

    #[test]
    fn fifo_keeps_the_most_recent_capacity() {
        let mut buffer = ReplayBuffer::new(3, 2, 0).unwrap();
        let historical: Vec<_> = (0..3).map(|i| transition(i as f32)).collect();
        buffer.extend(&historical).unwrap();
        buffer.push(transition(10.0)).unwrap();
        buffer.extend(&[transition(11.0)]).unwrap();
        let tags: Vec<f32> = buffer.iter().map(|t| t.observation[0]).collect();
        assert_eq!(tags, vec![2.0, 10.0, 11.0]);
        // A sequence longer than the capacity keeps only its tail.
        buffer
            .extend(&(20..30).map(|i| transition(i as f32)).collect::<Vec<_>>())
            .unwrap();
        let tags: Vec<f32> = buffer.iter().map(|t| t.observation[0]).collect();
        assert_eq!(tags, vec![27.0, 28.0, 29.0]);
    }

    #[test]
    fn protected_share_is_exact_per_batch() {
        let mut buffer = ReplayBuffer::new(100, 2, 1).unwrap();
        buffer
            .extend(&(0..50).map(|i| transition(i as f32)).collect::<Vec<_>>())
            .unwrap();
        buffer
            .set_protected(&[transition(-1.0), transition(-2.0)], 0.25)
            .unwrap();
        for _ in 0..20 {
            let batch = buffer.sample(64).unwrap();
            let protected = batch.observations.chunks(2).filter(|o| o[0] < 0.0).count();
            assert_eq!(protected, 16);
        }
    }

    #[test]
    fn sampling_is_seeded() {
        let make = |seed| {
            let mut buffer = ReplayBuffer::new(100, 2, seed).unwrap();
            buffer
                .extend(&(0..100).map(|i| transition(i as f32)).collect::<Vec<_>>())
                .unwrap();
            buffer.sample(32).unwrap()
        };
        assert_eq!(make(5), make(5));
        assert_ne!(make(5), make(6));
    }

    #[test]
    fn bad_transitions_are_refused_with_their_position() {
        let mut buffer = ReplayBuffer::new(10, 2, 0).unwrap();
        let mut short = transition(0.0);
        short.next_observation.pop();
        let mut nan = transition(0.0);
        nan.reward = f32::NAN;
        let error = buffer
            .extend(&[transition(0.0), short, nan.clone()])
            .unwrap_err();
        assert_eq!(
            error.to_string(),
            "transition 1: next_observation has 1 values, the buffer expects 2"
        );
        assert!(
            buffer.is_empty(),
            "nothing is stored from a refused sequence"
        );
        let error = buffer.push(nan).unwrap_err();
        assert_eq!(
            error.to_string(),
            "transition 0: reward holds a non-finite value (NaN)"
        );
        assert!(matches!(
            buffer.sample(4),
            Err(ReplayError::Empty { part: "fifo", .. })
        ));
    }
}

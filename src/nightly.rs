//! The nightly cycle, one for the daemon (`phagent run`) and the study's `rl-ft` row: the
//! plant's own transitions of the last [`NightlySettings::buffer_days`] days (a FIFO of days,
//! [`DayBuffer`]) → a fine-tune of the parent policy with one seed rule and one step budget
//! ([`NightlySettings::overrides`]) → the gate ([`crate::agent::gate::validate_candidate`],
//! typed verdicts) → promote or reject.
//!
//! What differs between the two is the [`NightHost`]: the daemon's buffer is rebuilt every
//! night from the historian (deterministically: the same rows give the same buffer), its
//! fine-tune runs in a child process (`phagent finetune`) and its versions live in the policy
//! store; the study keeps the days of its run in memory and fine-tunes in process. Both train
//! with [`crate::agent::fine_tune`] on the parent's hyperparameters with
//! [`TrainOverrides::apply_fine_tune`] of the same overrides, so the same night gives the same
//! candidate in either.

use std::collections::VecDeque;
use std::future::Future;

use chrono::{DateTime, Duration, NaiveDate, Utc};
use serde::{Deserialize, Serialize};

use crate::agent::gate::{self, CostEstimate, GateConfig, GateEvidence, GateRejection};
use crate::agent::{
    fine_tune, Dataset, PolicyArtifact, TrainConfig, TrainError, TrainOutcome, Transition,
};
use crate::dataset::{training_dataset_of, DatasetError, TransitionRow};
use crate::training::TrainOverrides;

/// Fine-tuning epochs of a night: the paper's 50.
pub const DEFAULT_EPOCHS: usize = 50;
/// Gradient steps of one nightly epoch: 50 × 20 = 1 000 actor-critic steps a night (the paper
/// does not say how many steps its fine-tuning epoch has; with the critic-only steps before
/// them a night of the study's 64-unit networks takes about a second on one core).
pub const DEFAULT_STEPS_PER_EPOCH: usize = 20;
/// Days of the plant's own transitions in a night's buffer.
pub const DEFAULT_BUFFER_DAYS: u32 = 14;

/// Where the gate's check day runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CheckPlant {
    /// The plant's twin, re-estimated every night from the newest records
    /// ([`crate::twin::check_day`]): the plant being controlled, as its records show it.
    #[default]
    Twin,
    /// One day of a named scenario on the nominal model (the same plant every night, whatever
    /// plant is controlled).
    Model,
}

impl CheckPlant {
    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            CheckPlant::Twin => "twin",
            CheckPlant::Model => "model",
        }
    }

    /// The check of `name`.
    pub fn parse(name: &str) -> Option<CheckPlant> {
        [CheckPlant::Twin, CheckPlant::Model]
            .into_iter()
            .find(|c| c.name() == name)
    }
}

/// What a night runs: the one seed rule, the one step budget, the buffer's length, the gate.
#[derive(Clone, Debug, PartialEq)]
pub struct NightlySettings {
    /// Fine-tuning epochs.
    pub epochs: usize,
    /// Gradient steps per epoch.
    pub steps_per_epoch: usize,
    /// Adam learning rate of actor and critics; absent: the parent's own.
    pub learning_rate: Option<f64>,
    /// Days of the plant's own transitions in the buffer (the newest kept).
    pub buffer_days: u32,
    /// Base of the night's seed.
    pub seed: u64,
    /// The gate's thresholds.
    pub gate: GateConfig,
}

impl NightlySettings {
    /// The seed of the night that starts at `started_at`: the base seed plus the UTC day number
    /// (so every night draws differently, and the same night the same).
    pub fn seed_of(&self, started_at: DateTime<Utc>) -> u64 {
        self.seed
            .wrapping_add(started_at.timestamp().div_euclid(86_400) as u64)
    }

    /// The night's overrides of the parent's hyperparameters; the daemon's child passes them
    /// as its options, the study applies them in process, both with
    /// [`TrainOverrides::apply_fine_tune`].
    pub fn overrides(&self, started_at: DateTime<Utc>) -> TrainOverrides {
        TrainOverrides {
            epochs: Some(self.epochs),
            steps_per_epoch: Some(self.steps_per_epoch),
            seed: Some(self.seed_of(started_at)),
            learning_rate: self.learning_rate,
        }
    }

    /// Actor-critic gradient steps of one night (after them come none; before them the
    /// parent's own critic-only steps, `critic_pretraining_steps`, 1 000 in the `residual`
    /// preset, which fit the critic to the night's buffer before the actor moves).
    pub fn gradient_steps(&self) -> usize {
        self.epochs * self.steps_per_epoch
    }
}

/// The options of `phagent finetune` (or `train`) that carry `overrides`: what the daemon's
/// child gets, so that it trains as [`fine_tune_candidate`] does in process.
pub fn child_options(overrides: TrainOverrides) -> Vec<String> {
    let mut args = Vec::new();
    for (flag, value) in [
        ("--epochs", overrides.epochs.map(|v| v.to_string())),
        (
            "--steps-per-epoch",
            overrides.steps_per_epoch.map(|v| v.to_string()),
        ),
        ("--seed", overrides.seed.map(|v| v.to_string())),
        (
            "--learning-rate",
            overrides.learning_rate.map(|v| v.to_string()),
        ),
    ] {
        if let Some(value) = value {
            args.extend([flag.to_string(), value]);
        }
    }
    args
}

/// A night's fine-tune: `overrides` applied to `base` (the parent's hyperparameters, or a
/// training config file's over them), then [`crate::agent::fine_tune`] on `recent` and the
/// protected `historical` share. The daemon's child (`phagent finetune`) and the study's
/// in-process night both call it.
pub fn fine_tune_candidate(
    parent: &PolicyArtifact,
    base: TrainConfig,
    recent: &Dataset,
    historical: &[Transition],
    overrides: TrainOverrides,
) -> Result<TrainOutcome, TrainError> {
    let config = TrainConfig {
        progress_bar: false,
        ..overrides.apply_fine_tune(base)
    };
    fine_tune(parent, recent, historical, &config)
}

/// The local date of a transition's tick.
fn local_date(row: &TransitionRow) -> NaiveDate {
    (row.time_utc + Duration::seconds(i64::from(row.utc_offset_s))).date_naive()
}

/// A FIFO of the plant's own transitions by local day: the newest `capacity_days` days are
/// kept, the oldest day goes first. Rows are pushed in time order (as a run or the historian
/// gives them).
#[derive(Clone, Debug)]
pub struct DayBuffer {
    capacity_days: u32,
    days: VecDeque<(NaiveDate, Vec<TransitionRow>)>,
}

impl DayBuffer {
    /// An empty buffer of `capacity_days` days (at least one).
    pub fn new(capacity_days: u32) -> DayBuffer {
        DayBuffer {
            capacity_days: capacity_days.max(1),
            days: VecDeque::new(),
        }
    }

    /// The buffer `rows` make (the historian's export of the buffer's window).
    pub fn from_rows(rows: Vec<TransitionRow>, capacity_days: u32) -> DayBuffer {
        let mut buffer = DayBuffer::new(capacity_days);
        buffer.push(rows);
        buffer
    }

    /// Appends `rows`; a row of a new local date opens a day, and past the capacity the oldest
    /// day is dropped.
    pub fn push(&mut self, rows: impl IntoIterator<Item = TransitionRow>) {
        for row in rows {
            let date = local_date(&row);
            match self.days.back_mut() {
                Some((last, day)) if *last == date => day.push(row),
                _ => self.days.push_back((date, vec![row])),
            }
        }
        while self.days.len() > self.capacity_days as usize {
            self.days.pop_front();
        }
    }

    /// The buffer's usable transitions as training data.
    pub fn dataset(&self) -> Result<Dataset, DatasetError> {
        training_dataset_of(self.days.iter().flat_map(|(_, rows)| rows))
    }

    /// What is in the buffer, day by day.
    pub fn summary(&self, historical_transitions: usize) -> BufferSummary {
        let days: Vec<BufferDay> = self
            .days
            .iter()
            .map(|(date, rows)| BufferDay {
                date: *date,
                rows: rows.len(),
                usable: rows.iter().filter(|r| r.usable).count(),
            })
            .collect();
        BufferSummary {
            capacity_days: self.capacity_days,
            usable_transitions: days.iter().map(|d| d.usable).sum(),
            days,
            historical_transitions,
        }
    }
}

/// One day of a buffer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BufferDay {
    /// Local date.
    pub date: NaiveDate,
    /// Transition rows of the day.
    pub rows: usize,
    /// Of them usable for training.
    pub usable: usize,
}

/// What a night trained on (the audit event's `buffer`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BufferSummary {
    /// Days the buffer keeps.
    pub capacity_days: u32,
    /// The days in it, oldest first.
    pub days: Vec<BufferDay>,
    /// Usable transitions of those days.
    pub usable_transitions: usize,
    /// Transitions of the protected historical share.
    pub historical_transitions: usize,
}

impl BufferSummary {
    /// One line: `N days D1..D2, U usable transitions + H historical`.
    pub fn text(&self) -> String {
        let span = match (self.days.first(), self.days.last()) {
            (Some(a), Some(b)) => format!("{}..{}", a.date, b.date),
            _ => "none".to_string(),
        };
        format!(
            "{} of {} days {span}, {} usable transitions + {} historical",
            self.days.len(),
            self.capacity_days,
            self.usable_transitions,
            self.historical_transitions
        )
    }
}

/// A trained candidate and the name it is recorded under (the daemon: its store version id;
/// the study: its training seed, weather seed and night).
#[derive(Clone, Debug)]
pub struct Candidate {
    /// The artifact.
    pub artifact: PolicyArtifact,
    /// Its name in records.
    pub name: String,
}

/// What a night did.
#[derive(Debug)]
pub struct NightReport {
    /// The night's start.
    pub started_at: DateTime<Utc>,
    /// Its seed ([`NightlySettings::seed_of`]).
    pub seed: u64,
    /// The candidate's gradient steps (its manifest's: the critic-only ones included).
    pub gradient_steps: usize,
    /// What it trained on.
    pub buffer: BufferSummary,
    /// The candidate.
    pub candidate: Candidate,
    /// How it ended.
    pub outcome: NightOutcome,
}

/// How a night's candidate ended.
#[derive(Debug, PartialEq)]
pub enum NightOutcome {
    /// It passed the gate and was promoted.
    Accepted(GateEvidence),
    /// The gate refused it.
    Rejected(GateRejection),
    /// It passed, but the host did not promote it (an operator made another version current
    /// while the night ran, or it cannot drive the control step); the host's reason.
    NotPromoted(String),
}

impl NightOutcome {
    /// Whether the candidate is now the current policy.
    pub fn accepted(&self) -> bool {
        matches!(self, NightOutcome::Accepted(_))
    }

    /// The reason of a candidate that was not promoted.
    /// The refusing check's kind ([`GateRejection::kind`]), or `not-promoted`; none when
    /// accepted.
    pub fn refusal_kind(&self) -> Option<&'static str> {
        match self {
            NightOutcome::Accepted(_) => None,
            NightOutcome::Rejected(r) => Some(r.kind()),
            NightOutcome::NotPromoted(_) => Some("not-promoted"),
        }
    }

    pub fn reason(&self) -> Option<String> {
        match self {
            NightOutcome::Accepted(_) => None,
            NightOutcome::Rejected(r) => Some(r.to_string()),
            NightOutcome::NotPromoted(r) => Some(r.clone()),
        }
    }

    /// The gate's costs, when the check ran.
    pub fn cost(&self) -> Option<CostEstimate> {
        match self {
            NightOutcome::Accepted(e) => Some(e.cost),
            NightOutcome::Rejected(GateRejection::WorseThanCurrent {
                candidate, current, ..
            })
            | NightOutcome::Rejected(GateRejection::NonFiniteCost {
                candidate, current, ..
            }) => Some(CostEstimate {
                candidate: *candidate,
                current: *current,
            }),
            _ => None,
        }
    }
}

/// Whether the host promoted a candidate that passed the gate.
#[derive(Debug, Clone, PartialEq)]
pub enum Promotion {
    /// It is the current policy now.
    Promoted,
    /// Not promoted; why.
    NotPromoted(String),
}

/// What the daemon and the study do differently in a night. Every step returns a future: the
/// daemon's wait on a child process and on the recorder, the study's are ready at once.
pub trait NightHost {
    /// The host's error (a failed step ends the night without a verdict).
    type Error: From<DatasetError>;

    /// Trains the candidate from `parent` (absent: a first policy, the daemon only) on
    /// `recent` and the host's protected historical share, with `overrides` applied to the
    /// parent's hyperparameters by [`TrainOverrides::apply_fine_tune`].
    fn fine_tune(
        &mut self,
        parent: Option<&PolicyArtifact>,
        recent: &Dataset,
        overrides: TrainOverrides,
    ) -> impl Future<Output = Result<Candidate, Self::Error>> + Send;

    /// The gate's cost estimate of `candidate` against `current` (absent: the PI).
    fn costs(
        &mut self,
        candidate: &PolicyArtifact,
        current: Option<&PolicyArtifact>,
    ) -> impl Future<Output = Result<CostEstimate, Self::Error>> + Send;

    /// Makes the candidate current.
    fn promote(
        &mut self,
        candidate: &Candidate,
        evidence: &GateEvidence,
    ) -> impl Future<Output = Result<Promotion, Self::Error>> + Send;

    /// Records the candidate's rejection.
    fn reject(
        &mut self,
        candidate: &Candidate,
        reason: &str,
    ) -> impl Future<Output = Result<(), Self::Error>> + Send;
}

/// One night of the cycle.
pub struct Night<'a> {
    /// The cycle's settings.
    pub settings: &'a NightlySettings,
    /// When the night starts (its seed comes from it).
    pub started_at: DateTime<Utc>,
    /// Transitions of the host's protected historical share (for the summary).
    pub historical_transitions: usize,
}

impl Night<'_> {
    /// Runs the night on `buffer`: fine-tune `parent`, gate against `current` (absent: the
    /// PI), promote or reject. An error of a step ends it without a verdict (the current policy
    /// stays).
    pub async fn run<H: NightHost>(
        &self,
        host: &mut H,
        buffer: &DayBuffer,
        parent: Option<&PolicyArtifact>,
        current: Option<&PolicyArtifact>,
    ) -> Result<NightReport, H::Error> {
        let recent = buffer.dataset()?;
        let overrides = self.settings.overrides(self.started_at);
        let candidate = host.fine_tune(parent, &recent, overrides).await?;
        let gate = &self.settings.gate;
        // The gate's checks of the actions are cheap, its cost estimate is not: the estimate
        // runs only for a candidate that passed them.
        let judged = match gate::check_actions(&candidate.artifact, &recent, gate) {
            Ok(actions) => {
                let cost = host.costs(&candidate.artifact, current).await?;
                let version = &candidate.artifact.manifest.version_id;
                gate::judge_cost(version, actions, cost, gate)
            }
            Err(rejection) => Err(rejection),
        };
        let outcome = match judged {
            Ok(evidence) => match host.promote(&candidate, &evidence).await? {
                Promotion::Promoted => NightOutcome::Accepted(evidence),
                Promotion::NotPromoted(reason) => NightOutcome::NotPromoted(reason),
            },
            Err(rejection) => {
                host.reject(&candidate, &rejection.to_string()).await?;
                NightOutcome::Rejected(rejection)
            }
        };
        Ok(NightReport {
            started_at: self.started_at,
            seed: self.settings.seed_of(self.started_at),
            gradient_steps: candidate.artifact.manifest.training.gradient_steps,
            buffer: buffer.summary(self.historical_transitions),
            candidate,
            outcome,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::observation::Observation;
    use crate::control::Mode;
    use chrono::TimeZone;

    /// A row at `hour` UTC of 2023-04-`day` (CEST: local = UTC + 2 h).
    fn row(day: u32, hour: u32, usable: bool) -> TransitionRow {
        let time_utc = Utc
            .with_ymd_and_hms(2023, 4, day, hour, 0, 0)
            .single()
            .unwrap_or_default();
        TransitionRow {
            time_utc,
            utc_offset_s: 7200,
            mode: Mode::Pi,
            active: usable,
            usable,
            observation: Observation([0.0; 13]),
            action_co2_l_min: 1.0,
            reward: 1.0,
            next_time_utc: time_utc + Duration::seconds(10),
            next_active: usable,
            next_observation: Observation([0.0; 13]),
        }
    }

    #[test]
    fn the_buffer_keeps_the_newest_local_days_and_drops_the_oldest_first() {
        let mut buffer = DayBuffer::new(2);
        // 22:30 UTC on the 10th is 00:30 local on the 11th.
        buffer.push([row(10, 8, true), row(10, 22, true), row(11, 9, false)]);
        let s = buffer.summary(5);
        let dates: Vec<String> = s.days.iter().map(|d| d.date.to_string()).collect();
        assert_eq!(dates, ["2023-04-10", "2023-04-11"]);
        assert_eq!((s.days[1].rows, s.days[1].usable), (2, 1));
        assert_eq!((s.usable_transitions, s.historical_transitions), (2, 5));
        buffer.push([row(12, 9, true)]);
        let s = buffer.summary(0);
        assert_eq!(s.days.len(), 2);
        assert_eq!(
            s.days[0].date.to_string(),
            "2023-04-11",
            "the oldest day went"
        );
        assert_eq!(buffer.dataset().map(|d| d.transitions.len()).ok(), Some(2));
        assert!(
            s.text().starts_with("2 of 2 days 2023-04-11..2023-04-12"),
            "{}",
            s.text()
        );
        // The same rows give the same buffer (the daemon rebuilds it from the historian).
        let rebuilt = DayBuffer::from_rows(
            vec![
                row(10, 8, true),
                row(10, 22, true),
                row(11, 9, false),
                row(12, 9, true),
            ],
            2,
        );
        assert_eq!(rebuilt.summary(0), s);
        assert!(
            DayBuffer::new(3).dataset().is_err(),
            "an empty buffer has no data"
        );
    }

    #[test]
    fn every_night_has_its_own_seed_and_the_same_night_the_same() {
        let settings = NightlySettings {
            epochs: 50,
            steps_per_epoch: 20,
            learning_rate: None,
            buffer_days: 14,
            seed: 100_000,
            gate: GateConfig::default(),
        };
        let at = |d, h| {
            Utc.with_ymd_and_hms(2023, 4, d, h, 59, 0)
                .single()
                .unwrap_or_default()
        };
        assert_eq!(settings.seed_of(at(15, 21)), settings.seed_of(at(15, 3)));
        assert_eq!(
            settings.seed_of(at(16, 21)),
            settings.seed_of(at(15, 21)) + 1
        );
        let o = settings.overrides(at(15, 21));
        assert_eq!((o.epochs, o.steps_per_epoch), (Some(50), Some(20)));
        assert_eq!(settings.gradient_steps(), 1000);
        assert_eq!(
            child_options(o)[..4],
            ["--epochs", "50", "--steps-per-epoch", "20"]
        );
    }
}

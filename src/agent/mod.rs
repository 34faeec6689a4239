//! The learned controller: the DDPG / TD3+BC actor–critic trained offline on the PI's logged
//! operation and fine-tuned every night, and the plain-Rust policy the control loop calls.
//! What it learns from and acts on is the control core's: the observation
//! ([`crate::control::observation`]), the reward ([`crate::control::reward`]) and the
//! [`Policy`](crate::control::policy::Policy) trait; `agent` depends on `control`, never the
//! reverse.
//!
//! In the order data flows through them (only these name tch types):
//! - [`replay`]: [`Transition`]s and the fixed-capacity FIFO [`ReplayBuffer`] (seeded sampling,
//!   optional protected share of historical transitions).
//! - [`config`]: [`TrainConfig`], its documented defaults and named [`Preset`]s.
//! - [`normalise`]: observation mean/std taken from the dataset and frozen into the artifact.
//! - [`networks`]: the tch actor and critics, their initial weights and their export.
//! - [`head`]: the actor's output as an action (absolute, or a bounded residual on a reference
//!   PI of the observation), in tch and in plain f32.
//! - [`dataset`]: [`Dataset`] (names, transitions, window) and its SHA-256 fingerprint.
//! - `learner`: the gradient step of DDPG / TD3+BC.
//! - [`trainer`]: [`train`] (offline) and [`fine_tune`] (Step 3 of the paper).
//! - [`weights`]: plain named f32 tensors and their safetensors encoding.
//! - [`artifact`]: the [`PolicyArtifact`] (weights + JSON manifest), saved and verified.
//! - [`inference`]: [`InferencePolicy`], a `Send + Sync` forward pass with no tch types.
//! - [`learned_policy`]: [`LearnedPolicy`], the inference policy as a control
//!   [`Policy`](crate::control::policy::Policy) (f64 observation → f32; a failure makes the step fall back).
//! - [`gate`]: the validation gate a fine-tuned candidate passes before it may be used.
//!
//! Invariants kept across the module:
//! - Actions are L/min outside the networks and normalised to [−1, 1] inside them: the actor ends
//!   in tanh, critics take the normalised action, the BC term compares normalised actions.
//! - Every random draw of training (initial weights, batch indices, target smoothing noise) comes
//!   from a ChaCha RNG seeded by the config: two runs with the same seed and data give the same
//!   weights bit for bit, whatever else the process does with libtorch's global generator.
//! - A saved artifact is never modified: a fine-tuned candidate is a new version whose manifest
//!   names its parent.

pub mod artifact;
pub mod config;
pub mod dataset;
pub mod gate;
pub mod head;
pub mod inference;
pub mod learned_policy;
mod learner;
pub mod networks;
pub mod normalise;
mod optimiser;
pub mod replay;
mod rng;
pub mod trainer;
pub mod weights;

pub use artifact::{ArtifactError, Manifest, PolicyArtifact};
pub use config::{
    ActorBase, Algorithm, ConfigError, FineTuneConfig, Preset, Residual, TrainConfig,
};
pub use dataset::{Dataset, DatasetError, DatasetWindow};
pub use gate::{
    validate_candidate, CostEstimate, GateConfig, GateEvidence, GateRejection, Verdict,
};
pub use inference::{InferenceError, InferencePolicy};
pub use learned_policy::{LearnedPolicy, LearnedPolicyError};
pub use networks::{reference_actions_l_min, ActionBounds, Architecture, NetworkError};
pub use normalise::ObservationNormaliser;
pub use replay::{Batch, ReplayBuffer, ReplayError, Transition};
pub use trainer::{fine_tune, train, EpochLog, Phase, TrainError, TrainOutcome, TrainingLog};
pub use weights::{NamedWeights, WeightTensor, WeightsError};

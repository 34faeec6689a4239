//! The control core: every decision the daemon makes each tick, as pure code.
//!
//! No I/O, no clock, no OPC UA, tch or SQLite: time comes in as an argument ([`TickTime`]),
//! measurements as a [`Snapshot`], and the result is a [`Decision`]. The daemon, the
//! closed-loop runner, the study and the tests all call the same [`Controller::step`].
//!
//! - [`pid`]: the nominal PI (ideal form, conditional-integration anti-windup, bumpless init);
//! - [`filter`]: the first-order pH filter of `pi-filt`;
//! - [`activation`]: when the controller is on (hysteresis, off delay, minimum times);
//! - [`validity`]: range, age and quality checks (the watchdog's inputs);
//! - [`limits`]: clamp and rate limit of the CO2 setpoint;
//! - [`snapshot`]: the input types;
//! - [`config`]: the configuration;
//! - [`observation`]: the agent's inputs in a fixed layout and the [`Tracker`] that keeps
//!   their state (filters, error integral, reference PI) tick by tick;
//! - [`reward`]: `−ln(e² + ε)`;
//! - [`policy`]: the [`Policy`] trait (what the step calls when the agent acts) and the PI as a
//!   policy;
//! - [`step`]: the tick step and its modes.

pub mod activation;
pub mod config;
pub mod filter;
pub mod limits;
pub mod observation;
pub mod pid;
pub mod policy;
pub mod reward;
pub mod snapshot;
pub mod step;
pub mod validity;

pub use activation::{ActivationConfig, ActivationState, Switch};
pub use config::{ControlConfig, FallbackAction, PiConfig, Primary};
pub use observation::{Observation, Tracker};
pub use pid::{PiController, PiGains, PiLaw};
pub use policy::{Policy, PolicyError};
pub use snapshot::{seconds_between, Channel, PerChannel, Quality, Sample, Snapshot, TickTime};
pub use step::{Controller, Decision, FallbackReason, Mode};

/// Errors of the control core.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// The configuration has problems (every one listed, with its key).
    #[error("invalid control config: {}", .0.join("; "))]
    InvalidConfig(Vec<String>),
}

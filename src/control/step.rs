//! The tick step: the single decision function of the daemon, the study and the tests.
//!
//! [`Controller::step`] takes a snapshot and the tick time and returns a [`Decision`]. Order
//! of one tick:
//! 1. validate every channel ([`super::validity`]); remember the last good value of each;
//! 2. feed a valid pH and irradiance to the PI's measurement filters (the feedforward uses the
//!    irradiance through the same filter as the pH: its noise would otherwise reach the valve)
//!    and to the observation's (fixed time constant, part of the observation's definition);
//! 3. activation ([`super::activation`]) on this tick's valid irradiance and pH (it holds its
//!    state while they are invalid); on the first tick, take over a PLC that is dosing CO2;
//! 4. inactive: CO2 at `idle_co2_flow_l_min`, the PI's and the observation's integrators
//!    emptied (mode `Idle`); activated: both integrators start empty (the plant's behaviour);
//! 5. the observation (last good values where a channel is invalid) and the reward (only when
//!    the pH is valid);
//! 6. active: the policy (`Agent`) or the PI (`Pi`) when all is well; otherwise `Fallback`
//!    with the first reason: the PI on last good values (its integrator frozen while the pH is
//!    invalid) or a hold, as configured. A transfer to the PI from anything but itself or a
//!    fresh activation is bumpless (integrator initialised from the setpoint last written, or
//!    from the measured flow when taking over the PLC);
//! 7. limits ([`super::limits`]).
//!
//! Invariant: `co2_setpoint_l_min` is finite and inside the limits for every input.
//! Back from `Fallback`: the first tick whose snapshot is valid (and whose policy answers).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::activation::{Activation, Switch};
use super::config::{ControlConfig, FallbackAction, Primary};
use super::filter::FirstOrderFilter;
use super::observation::{Observation, Tracker};
use super::pid::{PiController, PiLaw};
use super::policy::{Policy, PolicyError};
use super::reward::reward;
use super::snapshot::{Channel, Snapshot, TickTime};
use super::validity::{check_snapshot, ChannelFault};
use super::ControlError;

/// Who sets the CO2 flow on a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Inactive (night or not yet activated): CO2 at its idle value.
    Idle,
    /// The policy acts.
    Agent,
    /// The nominal PI acts (`pid` in files, logs, the status and the SCADA's mode tag, as the
    /// plant names its controller).
    #[serde(rename = "pid")]
    Pi,
    /// Something is wrong: the PI on last good values, or a hold.
    Fallback,
}

impl Mode {
    /// The name used in logs and files.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Idle => "idle",
            Mode::Agent => "agent",
            Mode::Pi => "pid",
            Mode::Fallback => "fallback",
        }
    }
}

impl Mode {
    /// The mode called `name` (as written by [`Mode::name`]).
    pub fn from_name(name: &str) -> Option<Mode> {
        [Mode::Idle, Mode::Agent, Mode::Pi, Mode::Fallback]
            .into_iter()
            .find(|m| m.name() == name)
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a tick is not nominal.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FallbackReason {
    /// A measurement failed its validity check (the first one, in channel order).
    #[error("{0}")]
    Measurement(ChannelFault),
    /// The agent should act but no policy is loaded.
    #[error("no policy loaded")]
    NoPolicy,
    /// The policy returned NaN or an infinity.
    #[error("policy action {value} is not finite")]
    PolicyNonFinite {
        /// What it returned.
        value: f64,
    },
    /// The policy failed.
    #[error("{0}")]
    PolicyFailed(PolicyError),
}

/// The outcome of one tick.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    /// The CO2 flow setpoint to write, L/min (finite, inside the limits).
    pub co2_setpoint_l_min: f64,
    /// Who set it.
    pub mode: Mode,
    /// Why the tick is not nominal (also in `Idle` when a measurement is invalid).
    pub reason: Option<FallbackReason>,
    /// Every invalid channel of this tick.
    pub faults: Vec<ChannelFault>,
    /// The observation of this tick (last good values where a channel is invalid; NaN where
    /// none was ever seen).
    pub observation: Observation,
    /// The reward of this tick, when the measured pH is valid.
    pub reward: Option<f64>,
    /// Whether the controller is active (the activation rule).
    pub active: bool,
    /// What the activation rule did at this tick.
    pub switch: Switch,
}

impl Decision {
    /// Whether the tick may be used for training: active, nominal, finite observation and reward.
    pub fn usable_for_training(&self) -> bool {
        self.active
            && self.reason.is_none()
            && self.observation.is_finite()
            && self.reward.is_some()
    }
}

/// Who acted on the previous tick (decides whether a PI takeover needs bumpless initialisation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Actor {
    /// Nothing yet (before the first tick) or inactive.
    Idle,
    /// Just activated: the PI starts with an empty integrator.
    Fresh,
    /// The PLC's own PI (the first tick took over a dosing plant).
    Plc,
    /// The PI.
    Pi,
    /// The policy.
    Agent,
    /// A fallback hold.
    Hold,
}

/// The controller: its configuration and every piece of state a tick needs. A clone continues
/// from the same state (its policy shared).
#[derive(Clone)]
pub struct Controller {
    config: ControlConfig,
    pi: PiController,
    /// The PI's measurement filters (pH, irradiance for the feedforward).
    ph_filter: FirstOrderFilter,
    irradiance_filter: FirstOrderFilter,
    /// The observation's state, run whoever acts.
    observation: Tracker,
    activation: Activation,
    policy: Option<Arc<dyn Policy>>,
    previous_setpoint_l_min: Option<f64>,
    last_actor: Actor,
    started: bool,
    /// Since the last activation the error has been inside the agent handover band.
    handed_over: bool,
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("config", &self.config)
            .field("pi", &self.pi)
            .field("activation", &self.activation)
            .field("policy", &self.policy.as_ref().map(|p| p.name().to_owned()))
            .field("previous_setpoint_l_min", &self.previous_setpoint_l_min)
            .finish_non_exhaustive()
    }
}

impl Controller {
    /// A controller in its start state (inactive, no policy), after validating `config`.
    pub fn new(config: ControlConfig) -> Result<Controller, ControlError> {
        config.validate()?;
        let law = PiLaw {
            gains: config.pi.gains,
            tick_period_s: config.tick_period_s,
            output_min_l_min: config.limits.min_l_min,
            output_max_l_min: config.limits.max_l_min,
        };
        Ok(Controller {
            config,
            pi: PiController::new(law),
            ph_filter: FirstOrderFilter::new(config.pi.ph_filter_time_constant_s),
            irradiance_filter: FirstOrderFilter::new(config.pi.ph_filter_time_constant_s),
            observation: Tracker::new(config.setpoint_ph, config.tick_period_s),
            activation: Activation::new(config.activation),
            policy: None,
            previous_setpoint_l_min: None,
            last_actor: Actor::Idle,
            started: false,
            handed_over: false,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ControlConfig {
        &self.config
    }

    /// Installs (or removes) the policy; takes effect at the next tick.
    pub fn set_policy(&mut self, policy: Option<Arc<dyn Policy>>) {
        self.policy = policy;
    }

    /// Who acts when all is well, from the next tick on (the daemon switches to the agent when a
    /// policy is installed). A change hands over bumplessly: the PI initialises from the
    /// setpoint last written.
    pub fn set_primary(&mut self, primary: Primary) {
        self.config.primary = primary;
    }

    /// The plant reports its PLC's local PI in control (the heartbeat was silent): the next PI
    /// tick initialises bumplessly from the measured CO2 flow, the flow the PLC applies, rather
    /// than from the setpoint this controller wrote last.
    pub fn note_plc_local_control(&mut self) {
        self.last_actor = Actor::Plc;
        self.previous_setpoint_l_min = None;
    }

    /// The PI's integral, pH·s (for logs and tests).
    pub fn pi_integral_ph_s(&self) -> f64 {
        self.pi.integral_ph_s()
    }

    /// One tick: the decision for `snapshot` at `now` (the phases of the module docs).
    pub fn step(&mut self, snapshot: &Snapshot, now: TickTime) -> Decision {
        let cfg = self.config;
        // 1. Validity.
        let faults = check_snapshot(snapshot, &cfg.validity, now);
        let valid = |c: Channel| faults.iter().all(|f| f.channel != c);
        let current = |c: Channel| valid(c).then(|| snapshot.get(c).value);
        let ph_now = current(Channel::Ph);
        let irradiance_now = current(Channel::Irradiance);
        let co2_now = current(Channel::Co2Flow);
        // 2. Filters: the PI's and the observation's see every valid sample.
        if let Some(ph) = ph_now {
            self.ph_filter.update(ph, cfg.tick_period_s);
        }
        if let Some(irradiance) = irradiance_now {
            self.irradiance_filter.update(irradiance, cfg.tick_period_s);
        }
        self.observation.feed(current);
        // 3–4. Activation, and what it empties.
        let switch = self.update_activation(irradiance_now, ph_now, co2_now, now);
        let active = self.activation.is_active();
        self.follow_activation(active, switch);
        // 5. Observation and reward.
        let error_now = ph_now.map(|ph| cfg.setpoint_ph - ph);
        let observation = self.observation.observe(active, error_now, now);
        let reward = error_now.map(reward);
        // 6. Who acts.
        let first_fault = faults.first().copied().map(FallbackReason::Measurement);
        let (requested, mode, reason) = if !active {
            (cfg.idle_co2_flow_l_min, Mode::Idle, first_fault)
        } else if let Some(r) = first_fault {
            self.fallback(r, ph_now.is_some(), co2_now)
        } else {
            self.act(&observation, error_now, co2_now)
        };
        // 7. Limits.
        let previous = self.previous_setpoint_l_min.or(co2_now);
        let co2_setpoint_l_min = cfg.limits.apply(requested, previous, cfg.tick_period_s);
        self.previous_setpoint_l_min = Some(co2_setpoint_l_min);
        Decision {
            co2_setpoint_l_min,
            mode,
            reason,
            faults,
            observation,
            reward,
            active,
            switch,
        }
    }

    /// Inactive: the PI's and the observation's integrators emptied; activated: both start
    /// empty (the plant's behaviour), unless the first tick took over a dosing PLC.
    fn follow_activation(&mut self, active: bool, switch: Switch) {
        if !active || switch == Switch::Activated {
            self.handed_over = false;
        }
        if !active {
            self.pi.reset();
            self.observation.deactivate();
            self.last_actor = Actor::Idle;
        } else if switch == Switch::Activated {
            let took_over_plc = self.last_actor == Actor::Plc;
            self.observation.activate(took_over_plc);
            if !took_over_plc {
                self.pi.reset();
                self.last_actor = Actor::Fresh;
            }
        }
    }

    /// An active tick whose measurements are all valid: the PI, or the policy (once it owns
    /// the tick), or a fallback when the policy is missing or fails.
    fn act(
        &mut self,
        observation: &Observation,
        error_now: Option<f64>,
        co2_now: Option<f64>,
    ) -> (f64, Mode, Option<FallbackReason>) {
        match (self.config.primary, self.policy.clone()) {
            (Primary::Pi, _) => self.pi_acts(co2_now),
            (Primary::Agent, None) => self.fallback(FallbackReason::NoPolicy, true, co2_now),
            (Primary::Agent, Some(_)) if !self.agent_owns_tick(error_now) => self.pi_acts(co2_now),
            (Primary::Agent, Some(policy)) => match policy.act(observation) {
                Ok(u) if u.is_finite() => {
                    self.last_actor = Actor::Agent;
                    (u, Mode::Agent, None)
                }
                Ok(value) => {
                    self.fallback(FallbackReason::PolicyNonFinite { value }, true, co2_now)
                }
                Err(e) => self.fallback(FallbackReason::PolicyFailed(e), true, co2_now),
            },
        }
    }

    /// The PI acts on a valid pH.
    fn pi_acts(&mut self, co2_now: Option<f64>) -> (f64, Mode, Option<FallbackReason>) {
        match self.run_pi(true, co2_now) {
            Some(u) => (u, Mode::Pi, None),
            // Not reached while this tick's pH is valid (it fed the filter); kept so that the
            // type, not a comment, proves the PI never acts without a pH.
            None => self.hold(FallbackReason::Measurement(missing_ph_fault())),
        }
    }

    fn update_activation(
        &mut self,
        irradiance_w_m2: Option<f64>,
        ph: Option<f64>,
        measured_co2_l_min: Option<f64>,
        now: TickTime,
    ) -> Switch {
        let first = !self.started;
        self.started = true;
        let (Some(irradiance), Some(ph)) = (irradiance_w_m2, ph) else {
            return Switch::None;
        };
        let on = self.config.activation.irradiance_on_above_w_m2;
        let dosing =
            measured_co2_l_min.is_some_and(|q| q >= self.config.takeover_min_co2_flow_l_min);
        if first && irradiance > on && dosing {
            self.last_actor = Actor::Plc;
            return self.activation.force_active(now.utc);
        }
        self.activation
            .update(irradiance, ph, self.config.setpoint_ph, now.utc)
    }

    /// Whether the policy acts this tick: always without a handover band; with one, from the
    /// first tick since activation whose measured |error| is inside the band.
    fn agent_owns_tick(&mut self, error_ph: Option<f64>) -> bool {
        let band = self.config.agent_handover_band_ph;
        if band > 0.0 && !self.handed_over {
            self.handed_over = error_ph.is_some_and(|e| e.abs() <= band);
        }
        band <= 0.0 || self.handed_over
    }

    /// The PI's output this tick, or `None` when no pH has ever been valid. `ph_valid`: whether
    /// this tick's pH is valid (otherwise the integrator is frozen).
    fn run_pi(&mut self, ph_valid: bool, measured_co2_l_min: Option<f64>) -> Option<f64> {
        let ph = self.ph_filter.value()?;
        let cfg = &self.config;
        let error = cfg.setpoint_ph - ph;
        let ff = cfg.pi.feedforward_l_min_per_w_m2 * self.irradiance_filter.value().unwrap_or(0.0);
        match self.last_actor {
            Actor::Pi | Actor::Fresh => {}
            Actor::Idle | Actor::Plc | Actor::Agent | Actor::Hold => {
                let applied = self
                    .previous_setpoint_l_min
                    .or(measured_co2_l_min)
                    .unwrap_or(cfg.idle_co2_flow_l_min);
                self.pi.initialise_bumpless(applied, error, ff);
            }
        }
        self.last_actor = Actor::Pi;
        Some(if ph_valid {
            self.pi.update(error, ff)
        } else {
            self.pi.law().output(error, self.pi.integral_ph_s(), ff)
        })
    }

    fn fallback(
        &mut self,
        reason: FallbackReason,
        ph_valid: bool,
        measured_co2_l_min: Option<f64>,
    ) -> (f64, Mode, Option<FallbackReason>) {
        match self.config.fallback {
            FallbackAction::PiOnLastGood => match self.run_pi(ph_valid, measured_co2_l_min) {
                Some(u) => (u, Mode::Fallback, Some(reason)),
                None => self.hold(reason),
            },
            FallbackAction::Hold => self.hold(reason),
        }
    }

    fn hold(&mut self, reason: FallbackReason) -> (f64, Mode, Option<FallbackReason>) {
        self.last_actor = Actor::Hold;
        let u = self
            .previous_setpoint_l_min
            .unwrap_or(self.config.idle_co2_flow_l_min);
        (u, Mode::Fallback, Some(reason))
    }
}

/// The fault reported when the PI must act but no pH was ever valid.
fn missing_ph_fault() -> ChannelFault {
    ChannelFault {
        channel: Channel::Ph,
        fault: super::validity::Fault::Missing,
    }
}

#[cfg(test)]
#[path = "step_tests.rs"]
mod tests;

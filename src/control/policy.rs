//! The policy interface: observation → CO2 flow.
//!
//! A [`Policy`] is `Send + Sync` so the daemon can hand one to the control loop and swap it
//! atomically. Its output is checked by the step (a non-finite action is a fallback) and then
//! limited, so a policy need not clamp. The learned controller implements it (its
//! `LearnedPolicy`); [`PiPolicy`] is the nominal PI as a policy of the observation.

use crate::control::observation::Observation;
use crate::control::pid::PiLaw;

/// Why a policy could not act.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    /// The policy failed to evaluate (e.g. its inference backend reported an error).
    #[error("policy {name}: {message}")]
    Failed {
        /// Policy name.
        name: String,
        /// What went wrong.
        message: String,
    },
}

/// A control policy.
pub trait Policy: Send + Sync {
    /// A short name for logs (e.g. "pi" or "agent v12").
    fn name(&self) -> &str;
    /// The CO2 flow to apply for `observation`, L/min (limited by the caller).
    fn act(&self, observation: &Observation) -> Result<f64, PolicyError>;
}

/// The nominal PI as a policy: `u = sat(Kp·(e + I/Ti))` with `e` and `I` from the observation.
/// Fed by the controller's observation it reproduces the nominal PI's output exactly, as long
/// as the PI acted since activation (its integrator and the observation's are the same law).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PiPolicy {
    /// The PI law.
    pub law: PiLaw,
}

impl Policy for PiPolicy {
    fn name(&self) -> &str {
        "pi"
    }

    fn act(&self, observation: &Observation) -> Result<f64, PolicyError> {
        Ok(self.law.output(
            observation.error_ph(),
            observation.error_integral_ph_s(),
            0.0,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::observation::OBSERVATION_DIM;
    use crate::control::pid::PiGains;

    #[test]
    fn pi_policy_reads_error_and_integral() {
        let law = PiLaw {
            gains: PiGains::default(),
            tick_period_s: 10.0,
            output_min_l_min: 0.0,
            output_max_l_min: 10.0,
        };
        let p = PiPolicy { law };
        let mut o = Observation([0.0; OBSERVATION_DIM]);
        o.0[8] = -0.1;
        o.0[9] = -150.0;
        let u = p.act(&o).unwrap_or(f64::NAN);
        assert!((u - (3.2 + 4.0)).abs() < 1e-12, "{u}");
        o.0[8] = 0.5;
        assert_eq!(p.act(&o), Ok(0.0));
        assert_eq!(p.name(), "pi");
    }
}

//! The local pH PI of the PLC (§11.1) and its activation latch.
//!
//! Ideal PI u = Kp·(e + (1/Ti)·∫e dt), e = setpoint − pH, sampled every Ts. The integral part is
//! kept in output units (`integral_l_min` = Kp/Ti·∫e dt), clamped to [u_min, u_max], and frozen
//! while the output is saturated in the direction the increment would push it (conditional
//! integration). Invariant: the output is always finite and within [u_min, u_max].

use super::config::{ActivationConfig, PiConfig};

/// The PI state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PiController {
    config: PiConfig,
    integral_l_min: f64,
    output_l_min: f64,
}

impl PiController {
    /// A reset PI (u = 0, integral = 0).
    pub fn new(config: PiConfig) -> PiController {
        PiController {
            config,
            integral_l_min: 0.0,
            output_l_min: 0.0,
        }
    }

    /// One sample with control error `error_ph`; returns the new output, L/min.
    pub fn update(&mut self, error_ph: f64) -> f64 {
        let c = &self.config;
        let proportional = c.kp_l_min_per_ph * error_ph;
        let unsaturated = proportional + self.integral_l_min;
        let increment = c.kp_l_min_per_ph * c.ts_s / c.ti_s * error_ph;
        let pushes_into_upper = unsaturated >= c.u_max_l_min && increment > 0.0;
        let pushes_into_lower = unsaturated <= c.u_min_l_min && increment < 0.0;
        if !(pushes_into_upper || pushes_into_lower) {
            self.integral_l_min =
                (self.integral_l_min + increment).clamp(c.u_min_l_min, c.u_max_l_min);
        }
        self.output_l_min =
            (proportional + self.integral_l_min).clamp(c.u_min_l_min, c.u_max_l_min);
        self.output_l_min
    }

    /// Resets output and integral to 0 (activation reset).
    pub fn reset(&mut self) {
        self.integral_l_min = 0.0;
        self.output_l_min = 0.0;
    }

    /// Bumpless initialisation: sets the integral so that the output for `error_ph` equals
    /// `current_l_min` (within the integrator clamp), and the held output to `current_l_min`.
    pub fn initialise_bumpless(&mut self, current_l_min: f64, error_ph: f64) {
        let c = &self.config;
        let current = if current_l_min.is_finite() {
            current_l_min.clamp(c.u_min_l_min, c.u_max_l_min)
        } else {
            0.0
        };
        let error = if error_ph.is_finite() { error_ph } else { 0.0 };
        self.integral_l_min =
            (current - c.kp_l_min_per_ph * error).clamp(c.u_min_l_min, c.u_max_l_min);
        self.output_l_min = current;
    }

    /// The last output, L/min.
    pub fn output_l_min(&self) -> f64 {
        self.output_l_min
    }

    /// The integral part, L/min.
    pub fn integral_l_min(&self) -> f64 {
        self.integral_l_min
    }
}

/// The activation latch of the pH loop (rule documented on [`ActivationConfig`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Activation {
    config: ActivationConfig,
    active: bool,
    below_off_s: f64,
    inactive_s: f64,
}

/// What an activation update did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActivationChange {
    /// No change.
    None,
    /// The latch was set.
    Activated,
    /// The latch was reset.
    Reset,
}

impl Activation {
    /// An inactive latch.
    pub fn new(config: ActivationConfig) -> Activation {
        Activation {
            config,
            active: false,
            below_off_s: 0.0,
            inactive_s: f64::INFINITY,
        }
    }

    /// One evaluation `dt_s` after the previous one, with measured G and pH (None = unusable).
    pub fn update(
        &mut self,
        irradiance_w_m2: Option<f64>,
        ph: Option<f64>,
        setpoint_ph: f64,
        dt_s: f64,
    ) -> ActivationChange {
        let (Some(g), Some(ph)) = (irradiance_w_m2, ph) else {
            if !self.active {
                self.inactive_s += dt_s;
            }
            return ActivationChange::None;
        };
        if self.active {
            if g < self.config.g_off_w_m2 {
                self.below_off_s += dt_s;
            } else {
                self.below_off_s = 0.0;
            }
            // below_off_s counts the samples below the threshold including this one, less one
            // period: the first sample below resets at once when off_delay_s = 0.
            if g < self.config.g_off_w_m2 && self.below_off_s - dt_s >= self.config.off_delay_s {
                self.active = false;
                self.inactive_s = 0.0;
                return ActivationChange::Reset;
            }
            ActivationChange::None
        } else {
            self.inactive_s += dt_s;
            if g > self.config.g_on_w_m2
                && ph > setpoint_ph
                && self.inactive_s >= self.config.min_off_s
            {
                self.active = true;
                self.below_off_s = 0.0;
                return ActivationChange::Activated;
            }
            ActivationChange::None
        }
    }

    /// Forces the latch set (bumpless takeover of an injecting remote controller).
    pub fn force_active(&mut self) {
        self.active = true;
        self.below_off_s = 0.0;
    }

    /// Whether the loop is active.
    pub fn is_active(&self) -> bool {
        self.active
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pi() -> PiController {
        PiController::new(PiConfig::default())
    }

    #[test]
    fn proportional_and_integral_action() {
        // e = −0.05 held: u_k = 1.6·(1 + k·10/1200) for samples k = 1, 2, ...
        let mut c = pi();
        for k in 1..=30 {
            let u = c.update(-0.05);
            let expected = 1.6 * (1.0 + f64::from(k) * 10.0 / 1200.0);
            assert!((u - expected).abs() < 1e-9, "sample {k}: {u} vs {expected}");
        }
    }

    #[test]
    fn output_saturates_without_windup() {
        // Table: (error, samples, expected output, expected integral).
        let cases = [
            (-0.42, 100, 10.0, 0.0), // large positive demand: saturated at once, integral frozen at 0
            (0.3, 100, 0.0, 0.0), // pH below setpoint: output 0, integral held at its lower clamp
        ];
        for (error, samples, output, integral) in cases {
            let mut c = pi();
            let mut u = 0.0;
            for _ in 0..samples {
                u = c.update(error);
            }
            assert_eq!(u, output, "error {error}");
            assert_eq!(c.integral_l_min(), integral, "error {error}");
        }
    }

    #[test]
    fn integral_is_clamped_and_recovers_quickly() {
        // Small error with the proportional part under the limit: the integral grows to the clamp
        // (10) only through unsaturated samples, then a reversed error brings the output down.
        let mut c = pi();
        for _ in 0..5000 {
            c.update(-0.01);
        }
        assert!(c.integral_l_min() <= 10.0);
        assert_eq!(c.output_l_min(), 10.0);
        let u = c.update(0.2);
        assert!(
            u < 10.0 - 6.0,
            "one sample of negative error cuts the output: {u}"
        );
    }

    #[test]
    fn bumpless_initialisation_keeps_the_output() {
        let mut c = pi();
        c.initialise_bumpless(4.3, -0.02);
        assert_eq!(c.output_l_min(), 4.3);
        let u = c.update(-0.02);
        let expected = 4.3 + 32.0 * 0.02 * 10.0 / 1200.0;
        assert!((u - expected).abs() < 1e-9, "{u} vs {expected}");
        c.initialise_bumpless(f64::NAN, f64::NAN);
        assert_eq!(c.output_l_min(), 0.0);
    }

    fn run_latch(config: ActivationConfig, samples: &[(f64, f64)]) -> Vec<bool> {
        let mut latch = Activation::new(config);
        samples
            .iter()
            .map(|(g, ph)| {
                latch.update(Some(*g), Some(*ph), 8.0, 10.0);
                latch.is_active()
            })
            .collect()
    }

    #[test]
    fn activation_rule_table() {
        let paper = ActivationConfig::default();
        let delayed = ActivationConfig {
            off_delay_s: 30.0,
            ..paper
        };
        let hysteresis = ActivationConfig {
            g_on_w_m2: 120.0,
            g_off_w_m2: 80.0,
            ..paper
        };
        let min_off = ActivationConfig {
            min_off_s: 60.0,
            ..paper
        };
        type Case = (&'static str, ActivationConfig, Vec<(f64, f64)>, Vec<bool>);
        let cases: Vec<Case> = vec![
            (
                "dark: no activation",
                paper,
                vec![(50.0, 8.5), (100.0, 8.5)],
                vec![false, false],
            ),
            (
                "light, pH low: no activation",
                paper,
                vec![(500.0, 7.9), (500.0, 8.0)],
                vec![false, false],
            ),
            (
                "activates, holds when pH falls, resets in the dark",
                paper,
                vec![(150.0, 8.1), (150.0, 7.8), (99.0, 7.8), (150.0, 7.9)],
                vec![true, true, false, false],
            ),
            (
                "off delay rides through a 30 s dip",
                delayed,
                vec![
                    (150.0, 8.1),
                    (90.0, 8.0),
                    (90.0, 8.0),
                    (90.0, 8.0),
                    (150.0, 8.0),
                    (90.0, 8.0),
                    (90.0, 8.0),
                    (90.0, 8.0),
                    (90.0, 8.0),
                ],
                vec![true, true, true, true, true, true, true, true, false],
            ),
            (
                "hysteresis band",
                hysteresis,
                vec![
                    (110.0, 8.2),
                    (125.0, 8.2),
                    (90.0, 8.2),
                    (79.0, 8.2),
                    (110.0, 8.2),
                ],
                vec![false, true, true, false, false],
            ),
            (
                "minimum off time after a reset",
                min_off,
                vec![
                    (150.0, 8.2),
                    (50.0, 8.2),
                    (150.0, 8.2),
                    (150.0, 8.2),
                    (150.0, 8.2),
                    (150.0, 8.2),
                    (150.0, 8.2),
                    (150.0, 8.2),
                ],
                vec![true, false, false, false, false, false, false, true],
            ),
        ];
        for (name, config, samples, expected) in cases {
            assert_eq!(run_latch(config, &samples), expected, "{name}");
        }
    }

    #[test]
    fn unusable_inputs_hold_the_latch() {
        let mut latch = Activation::new(ActivationConfig::default());
        assert_eq!(
            latch.update(Some(500.0), None, 8.0, 10.0),
            ActivationChange::None
        );
        assert!(!latch.is_active());
        assert_eq!(
            latch.update(Some(500.0), Some(8.2), 8.0, 10.0),
            ActivationChange::Activated
        );
        assert_eq!(
            latch.update(None, Some(8.2), 8.0, 10.0),
            ActivationChange::None
        );
        assert!(latch.is_active());
        assert_eq!(
            latch.update(Some(10.0), Some(8.2), 8.0, 10.0),
            ActivationChange::Reset
        );
    }
}

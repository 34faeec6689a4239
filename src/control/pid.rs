//! The nominal PI controller of the plant, in ideal form without derivative:
//! `u = Kp·(e + (1/Ti)·∫e dt) + u_ff`, with `e = pH_SP − pH`, `Kp = −32 L/min per pH`,
//! `Ti = 1200 s`, sampled at `Ts = 10 s`, output clamped to the actuator range.
//!
//! Anti-windup is **conditional integration** plus a clamp of the integrator: the integral is
//! not advanced on a tick where the unclamped output is beyond a limit and the error would push
//! it further out, and it is always kept where its term `Kp·I/Ti` lies within one output span
//! of zero (`I ∈ [−375, 375] pH·s` for the nominal gains; from an empty integrator conditional
//! integration alone keeps it in `[−375, 0]`, the plant PLC's "integrator in [0, 10] L/min"). Conditional integration needs no extra tuning
//! constant (back-calculation needs a tracking time, which with ≈ 3.3 min of dead time is one
//! more thing to get wrong), it is what the PLC's local PI does (so the daemon's PI and the
//! PLC's behave alike on a hand-over), and the clamp bounds the recovery time after any
//! saturation: the integral can never hold more than one full output range.
//!
//! Bumpless transfer: [`PiController::initialise_bumpless`] sets the integral so that the
//! output at the current error equals the flow now applied.
//!
//! [`PiLaw`] is the pure law (no state); [`PiController`] adds the integrator. The agent's
//! observation uses the same law for its clipped error integral, so the PI is also a policy of
//! the observation (`control::policy::PiPolicy`).

use serde::{Deserialize, Serialize};

/// PI gains, ideal form.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PiGains {
    /// Proportional gain, L/min per pH unit (negative: more CO2 when pH is above the setpoint).
    pub kp_l_min_per_ph: f64,
    /// Integral time, s.
    pub ti_s: f64,
}

impl Default for PiGains {
    /// The plant's nominal gains (paper): Kp = −32 L/min per pH, Ti = 1200 s.
    fn default() -> Self {
        PiGains {
            kp_l_min_per_ph: -32.0,
            ti_s: 1200.0,
        }
    }
}

impl PiGains {
    /// Every problem of the gains, as `key: reason` lines.
    pub fn problems(&self, key: &str) -> Vec<String> {
        let mut out = Vec::new();
        if !(self.kp_l_min_per_ph.is_finite() && self.kp_l_min_per_ph != 0.0) {
            out.push(format!(
                "{key}.kp_l_min_per_ph: value {:?} must be finite and non-zero",
                self.kp_l_min_per_ph
            ));
        }
        if !(self.ti_s.is_finite() && self.ti_s > 0.0) {
            out.push(format!(
                "{key}.ti_s: value {:?} must be positive",
                self.ti_s
            ));
        }
        out
    }
}

/// The PI law with its sampling period and output range; pure and `Copy`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PiLaw {
    /// Gains.
    pub gains: PiGains,
    /// Sampling period, s.
    pub tick_period_s: f64,
    /// Lowest output, L/min.
    pub output_min_l_min: f64,
    /// Highest output, L/min.
    pub output_max_l_min: f64,
}

impl PiLaw {
    /// The range `[lo, hi]` of the integral, pH·s: the integral term `Kp·I/Ti` stays within one
    /// output span of zero, `±(max − min)` (±375 pH·s for the nominal PI). From an empty
    /// integrator, conditional integration keeps the term inside `[min, max]` (`I ∈ [−375, 0]`);
    /// the negative half is there for bumpless initialisation from a flow below the P action.
    pub fn integral_bounds_ph_s(&self) -> (f64, f64) {
        let g = &self.gains;
        let span =
            (self.output_max_l_min - self.output_min_l_min) * g.ti_s / g.kp_l_min_per_ph.abs();
        (-span, span)
    }

    /// The output before clamping, L/min.
    pub fn unclamped_output(
        &self,
        error_ph: f64,
        integral_ph_s: f64,
        feedforward_l_min: f64,
    ) -> f64 {
        let g = &self.gains;
        g.kp_l_min_per_ph * (error_ph + integral_ph_s / g.ti_s) + feedforward_l_min
    }

    /// The output clamped to the range, L/min (NaN gives the lower bound).
    pub fn output(&self, error_ph: f64, integral_ph_s: f64, feedforward_l_min: f64) -> f64 {
        let v = self.unclamped_output(error_ph, integral_ph_s, feedforward_l_min);
        if v.is_nan() {
            self.output_min_l_min
        } else {
            v.clamp(self.output_min_l_min, self.output_max_l_min)
        }
    }

    /// The integral after one tick with error `error_ph`: advanced by `e·Ts` unless that would
    /// push a saturated output further out (conditional integration), then clamped to
    /// [`PiLaw::integral_bounds_ph_s`]. A non-finite error leaves it unchanged.
    pub fn next_integral(&self, integral_ph_s: f64, error_ph: f64, feedforward_l_min: f64) -> f64 {
        if !error_ph.is_finite() {
            return integral_ph_s;
        }
        let candidate = integral_ph_s + error_ph * self.tick_period_s;
        let v = self.unclamped_output(error_ph, candidate, feedforward_l_min);
        let push = self.gains.kp_l_min_per_ph * error_ph;
        let winds_up =
            (v > self.output_max_l_min && push > 0.0) || (v < self.output_min_l_min && push < 0.0);
        let next = if winds_up { integral_ph_s } else { candidate };
        let (lo, hi) = self.integral_bounds_ph_s();
        next.clamp(lo, hi)
    }

    /// The integral for which the output at `error_ph` equals `applied_l_min` (bumpless
    /// transfer), clamped to the bounds.
    pub fn bumpless_integral(
        &self,
        applied_l_min: f64,
        error_ph: f64,
        feedforward_l_min: f64,
    ) -> f64 {
        let g = &self.gains;
        let i = ((applied_l_min - feedforward_l_min) / g.kp_l_min_per_ph - error_ph) * g.ti_s;
        let (lo, hi) = self.integral_bounds_ph_s();
        if i.is_finite() {
            i.clamp(lo, hi)
        } else {
            0.0_f64.clamp(lo, hi)
        }
    }
}

/// A PI controller: the law and its integrator state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PiController {
    law: PiLaw,
    integral_ph_s: f64,
}

impl PiController {
    /// A controller with an empty integrator.
    pub fn new(law: PiLaw) -> PiController {
        PiController {
            law,
            integral_ph_s: 0.0_f64
                .clamp(law.integral_bounds_ph_s().0, law.integral_bounds_ph_s().1),
        }
    }

    /// The law.
    pub fn law(&self) -> &PiLaw {
        &self.law
    }

    /// The integral of the error, pH·s.
    pub fn integral_ph_s(&self) -> f64 {
        self.integral_ph_s
    }

    /// Empties the integrator (start of an active period).
    pub fn reset(&mut self) {
        let (lo, hi) = self.law.integral_bounds_ph_s();
        self.integral_ph_s = 0.0_f64.clamp(lo, hi);
    }

    /// Sets the integrator so that the output at `error_ph` is `applied_l_min`.
    pub fn initialise_bumpless(
        &mut self,
        applied_l_min: f64,
        error_ph: f64,
        feedforward_l_min: f64,
    ) {
        self.integral_ph_s = self
            .law
            .bumpless_integral(applied_l_min, error_ph, feedforward_l_min);
    }

    /// One tick: advance the integrator with `error_ph` and return the clamped output, L/min.
    pub fn update(&mut self, error_ph: f64, feedforward_l_min: f64) -> f64 {
        self.integral_ph_s =
            self.law
                .next_integral(self.integral_ph_s, error_ph, feedforward_l_min);
        self.law
            .output(error_ph, self.integral_ph_s, feedforward_l_min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn nominal() -> PiLaw {
        PiLaw {
            gains: PiGains::default(),
            tick_period_s: 10.0,
            output_min_l_min: 0.0,
            output_max_l_min: 10.0,
        }
    }

    #[test]
    fn nominal_integral_bounds_are_one_output_span() {
        assert_eq!(nominal().integral_bounds_ph_s(), (-375.0, 375.0));
    }

    proptest! {
        /// From an empty integrator the integral term never leaves the output range [0, 10].
        #[test]
        fn from_empty_the_integral_term_stays_inside_the_output_range(
            errors in proptest::collection::vec(-3.0f64..3.0, 0..3000),
        ) {
            let mut pi = PiController::new(nominal());
            for e in errors {
                pi.update(e, 0.0);
                prop_assert!((-375.0..=0.0).contains(&pi.integral_ph_s()), "{}", pi.integral_ph_s());
            }
        }
    }

    #[test]
    fn proportional_and_integral_actions_have_the_paper_gains() {
        let mut pi = PiController::new(nominal());
        // pH 0.1 above the setpoint: P part 3.2 L/min, plus one tick of integral 32·1/1200.
        let u = pi.update(-0.1, 0.0);
        assert!(
            (u - (3.2 + 32.0 * 0.1 * 10.0 / 1200.0)).abs() < 1e-12,
            "{u}"
        );
        // After 120 ticks (= Ti) at constant error the integral part equals the P part.
        for _ in 1..120 {
            pi.update(-0.1, 0.0);
        }
        assert!(
            (pi.integral_ph_s() + 120.0).abs() < 1e-9,
            "{}",
            pi.integral_ph_s()
        );
        assert!((pi.update(-0.1, 0.0) - (3.2 + 32.0 * 0.1 * 1210.0 / 1200.0)).abs() < 1e-9);
    }

    #[test]
    fn conditional_integration_freezes_when_saturated_in_the_direction_of_the_error() {
        let law = nominal();
        let check = |integral: f64, error: f64, expected: f64| {
            let got = law.next_integral(integral, error, 0.0);
            assert!(
                (got - expected).abs() < 1e-12,
                "I {integral} e {error}: {got} != {expected}"
            );
        };
        // Far above the setpoint: output 10 saturated, the error pushes up: frozen.
        check(-100.0, -0.5, -100.0);
        // Saturated high but the error pulls down: integrates.
        check(-375.0, 0.01, -374.9);
        // Not saturated: integrates.
        check(-100.0, -0.01, -100.1);
        // Below the setpoint with output 0: would push below 0: frozen.
        check(0.0, 0.2, 0.0);
        // Clamped at the bounds (reachable only from a bumpless initialisation).
        check(380.0, -0.01, 375.0);
        check(-380.0, 0.5, -375.0);
        check(-10.0, f64::NAN, -10.0);
    }

    #[test]
    fn bumpless_initialisation_reproduces_the_applied_flow() {
        let law = nominal();
        for (applied, error, ff) in [
            (4.0, -0.05, 0.0),
            (0.5, 0.02, 0.0),
            (6.0, -0.1, 2.0),
            (9.9, -0.2, 0.0),
        ] {
            let mut pi = PiController::new(law);
            pi.initialise_bumpless(applied, error, ff);
            let u = law.output(error, pi.integral_ph_s(), ff);
            assert!(
                (u - applied).abs() < 1e-9,
                "applied {applied} e {error} ff {ff}: {u}"
            );
            // The next tick moves only by the integral of one tick, not by a step.
            let next = pi.update(error, ff);
            assert!((next - applied).abs() <= 32.0 * error.abs() * 10.0 / 1200.0 + 1e-9);
        }
    }

    #[test]
    fn gain_problems_are_reported_with_their_key() {
        let g = PiGains {
            kp_l_min_per_ph: 0.0,
            ti_s: -1.0,
        };
        let p = g.problems("pi");
        assert_eq!(p.len(), 2);
        assert!(p[0].starts_with("pi.kp_l_min_per_ph: value 0"), "{p:?}");
    }

    proptest! {
        /// After any history, an error of +δ (pH below the setpoint) brings the output to ≈ 0 within
        /// the time the clamped integral needs to cross its range: no unbounded windup.
        #[test]
        fn windup_recovers_within_a_bounded_time(
            history in proptest::collection::vec(-3.0f64..3.0, 0..2000),
            delta in 0.01f64..0.5,
        ) {
            let law = nominal();
            let mut pi = PiController::new(law);
            for e in history {
                pi.update(e, 0.0);
            }
            let (lo, hi) = law.integral_bounds_ph_s();
            let bound_ticks = ((hi - lo) / (delta * law.tick_period_s)).ceil() as usize + 1;
            // Conditional integration stops the integrator on the tick before the output would
            // cross 0, so "off" means within one tick of integral action of 0.
            let one_tick_l_min = 32.0 * delta * law.tick_period_s / 1200.0 + 1e-9;
            let ticks = (0..=bound_ticks).position(|_| pi.update(delta, 0.0) <= one_tick_l_min);
            prop_assert!(ticks.is_some(), "output still on after {} ticks", bound_ticks);
            // And symmetric: a pH far above the setpoint saturates at 10 at once (P action).
            prop_assert_eq!(pi.update(-1.0, 0.0), 10.0);
        }
    }
}

//! The reward of the paper: `r = −ln(e² + ε)`, `ε = 1e−6`, with `e = pH_SP − pH`.
//!
//! Maximum `−ln(1e−6) ≈ 13.8` at zero error, about 11 at 0.004 pH and 6 at 0.05 pH (the paper's
//! stated `ε = 10⁶` contradicts its own description; see paper-facts.md). Pure.

/// ε of the reward.
pub const REWARD_EPSILON: f64 = 1e-6;

/// The reward of a tick whose control error is `error_ph`.
pub fn reward(error_ph: f64) -> f64 {
    -(error_ph * error_ph + REWARD_EPSILON).ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_values_stated_in_the_paper() {
        let check = |e: f64, expected: f64| {
            let r = reward(e);
            assert!((r - expected).abs() < 5e-3, "e {e}: r {r} != {expected}");
        };
        check(0.0, 13.8155);
        check(0.004, 10.9823);
        check(-0.004, 10.9823);
        check(0.05, 5.9911);
        check(1.0, -1e-6);
    }

    #[test]
    fn decreases_with_the_size_of_the_error() {
        let errors = [0.0, 0.001, 0.01, 0.1, 0.5, 2.0];
        let rewards: Vec<f64> = errors.iter().map(|e| reward(*e)).collect();
        assert!(rewards.windows(2).all(|w| w[0] > w[1]), "{rewards:?}");
    }
}

//! First-order low-pass filter of a sampled signal (used on the measured pH by `pi-filt`).
//!
//! Exact discretisation of `τ·dy/dt = x − y` for a signal held over each sample:
//! `y_k = y_{k−1} + α·(x_k − y_{k−1})`, `α = 1 − exp(−Δt/τ)`. A time constant of 0 passes the
//! signal through. The first sample initialises the state, so there is no start-up transient.
//! Non-finite samples are ignored (the state holds).

/// A first-order filter with its state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirstOrderFilter {
    time_constant_s: f64,
    state: Option<f64>,
}

impl FirstOrderFilter {
    /// A filter of time constant `time_constant_s` (0 or less: no filtering).
    pub fn new(time_constant_s: f64) -> FirstOrderFilter {
        FirstOrderFilter {
            time_constant_s,
            state: None,
        }
    }

    /// Feeds one sample taken `dt_s` after the previous one; returns the filtered value (the
    /// held state when `x` is not finite, `None` while no finite sample has arrived).
    pub fn update(&mut self, x: f64, dt_s: f64) -> Option<f64> {
        if x.is_finite() {
            let y = match self.state {
                Some(y) if self.time_constant_s > 0.0 => {
                    let alpha = 1.0 - (-dt_s / self.time_constant_s).exp();
                    y + alpha * (x - y)
                }
                _ => x,
            };
            self.state = Some(y);
        }
        self.state
    }

    /// The filtered value, if any sample has arrived.
    pub fn value(&self) -> Option<f64> {
        self.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_reaches_63_percent_after_one_time_constant() {
        let mut f = FirstOrderFilter::new(30.0);
        assert_eq!(f.update(0.0, 10.0), Some(0.0));
        let mut y = 0.0;
        for _ in 0..3 {
            y = f.update(1.0, 10.0).unwrap_or(f64::NAN);
        }
        assert!((y - (1.0 - (-1.0f64).exp())).abs() < 1e-12, "{y}");
    }

    #[test]
    fn zero_time_constant_passes_through_and_nan_holds() {
        let mut f = FirstOrderFilter::new(0.0);
        assert_eq!(f.update(f64::NAN, 10.0), None);
        assert_eq!(f.update(8.2, 10.0), Some(8.2));
        assert_eq!(f.update(8.4, 10.0), Some(8.4));
        assert_eq!(f.update(f64::NAN, 10.0), Some(8.4));
        assert_eq!(f.value(), Some(8.4));
    }
}

//! The one source of randomness for training: a seeded ChaCha8 stream with the two draws the
//! trainer needs (uniform and standard normal), so runs never depend on libtorch's global RNG.
//!
//! Invariant: every stream is derived from the config seed and a fixed stream label, so adding
//! a draw to one stream (say, sampling) does not shift another (say, weight initialisation).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Stream labels: one independent sequence per use.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Stream {
    /// Initial network weights.
    Initialisation,
    /// Replay buffer batch indices.
    Sampling,
    /// Target policy smoothing noise.
    SmoothingNoise,
}

/// A seeded random stream.
#[derive(Clone, Debug)]
pub(crate) struct TrainingRng {
    inner: ChaCha8Rng,
}

impl TrainingRng {
    /// The stream `stream` of seed `seed`.
    pub(crate) fn new(seed: u64, stream: Stream) -> Self {
        let mut inner = ChaCha8Rng::seed_from_u64(seed);
        inner.set_stream(stream as u64);
        Self { inner }
    }

    /// A uniform index in `0..upper` (`upper` > 0).
    pub(crate) fn index_below(&mut self, upper: usize) -> usize {
        self.inner.random_range(0..upper)
    }

    /// A uniform value in `[low, high)`.
    pub(crate) fn uniform(&mut self, low: f32, high: f32) -> f32 {
        low + (high - low) * self.inner.random::<f32>()
    }

    /// A standard normal value (Box–Muller on two uniforms; the first uniform is kept away
    /// from zero so the logarithm is finite).
    pub(crate) fn standard_normal(&mut self) -> f32 {
        let u1 = 1.0 - self.inner.random::<f64>(); // in (0, 1]
        let u2 = self.inner.random::<f64>();
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;

    #[test]
    fn streams_are_repeatable_and_independent() {
        let draw = |seed, stream| {
            let mut rng = TrainingRng::new(seed, stream);
            (0..8).map(|_| rng.index_below(1000)).collect::<Vec<_>>()
        };
        assert_eq!(draw(3, Stream::Sampling), draw(3, Stream::Sampling));
        assert_ne!(draw(3, Stream::Sampling), draw(3, Stream::Initialisation));
        assert_ne!(draw(3, Stream::Sampling), draw(4, Stream::Sampling));
    }

    #[test]
    fn standard_normal_has_unit_moments() {
        let mut rng = TrainingRng::new(11, Stream::SmoothingNoise);
        let n = 20_000;
        let values: Vec<f64> = (0..n).map(|_| f64::from(rng.standard_normal())).collect();
        let mean = values.iter().sum::<f64>() / n as f64;
        let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        // Standard errors: 1/sqrt(n) = 0.007 for the mean, sqrt(2/n) = 0.01 for the variance.
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((variance - 1.0).abs() < 0.05, "variance {variance}");
    }
}

//! What the loop measures of itself: each tick's work time (read → decide → write, with the
//! record hand-off) and each tick start's lateness against its scheduled instant, the lateness
//! split into ticks that start while a nightly job runs and the others.
//!
//! Bounded: a fixed log-bucket histogram (8 buckets per doubling, 1 µs to about 19 h; about
//! 9 % resolution), never a list that grows with the ticks. A quantile is the upper bound of
//! its bucket, never more than the largest value recorded.

use std::time::Duration;

/// Buckets per doubling of the value.
const PER_OCTAVE: usize = 8;
/// Doublings above 1 µs covered (2^36 µs ≈ 19 h); a longer value counts in the last bucket.
const OCTAVES: usize = 36;
/// Bucket 0 holds values below 1 µs.
const BUCKETS: usize = PER_OCTAVE * OCTAVES + 1;

/// A histogram of durations with fixed logarithmic buckets.
#[derive(Clone, Debug, PartialEq)]
pub struct LatencyHistogram {
    counts: [u64; BUCKETS],
    count: u64,
    max_s: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            counts: [0; BUCKETS],
            count: 0,
            max_s: 0.0,
        }
    }
}

/// The figures of one histogram.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LatencySummary {
    /// Values recorded.
    pub count: u64,
    /// Median, s (`None` when empty).
    pub p50_s: Option<f64>,
    /// 99th percentile, s.
    pub p99_s: Option<f64>,
    /// Largest value, s.
    pub max_s: Option<f64>,
}

fn bucket_of(seconds: f64) -> usize {
    let micros = seconds * 1e6;
    if micros.is_nan() || micros < 1.0 {
        return 0;
    }
    // log2 of a value ≥ 1 is ≥ 0; the cast saturates for huge values.
    let index = (micros.log2() * PER_OCTAVE as f64).floor() as usize + 1;
    index.min(BUCKETS - 1)
}

/// Upper bound of bucket `index`, s (the last one has none).
fn upper_bound_s(index: usize) -> f64 {
    if index == 0 {
        return 1e-6;
    }
    if index == BUCKETS - 1 {
        return f64::INFINITY;
    }
    2f64.powf(index as f64 / PER_OCTAVE as f64) * 1e-6
}

impl LatencyHistogram {
    /// Counts one duration.
    pub fn record(&mut self, value: Duration) {
        let seconds = value.as_secs_f64();
        self.counts[bucket_of(seconds)] += 1;
        self.count += 1;
        self.max_s = self.max_s.max(seconds);
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The `q` quantile (0 < q ≤ 1), s: the upper bound of the bucket holding the value of
    /// rank ⌈q·n⌉, at most the largest value; `None` when empty.
    pub fn quantile_s(&self, q: f64) -> Option<f64> {
        if self.count == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (index, &n) in self.counts.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return Some(upper_bound_s(index).min(self.max_s));
            }
        }
        Some(self.max_s)
    }

    /// Both histograms' values in one.
    pub fn merged(&self, other: &LatencyHistogram) -> LatencyHistogram {
        let mut out = self.clone();
        for (a, b) in out.counts.iter_mut().zip(other.counts.iter()) {
            *a += b;
        }
        out.count += other.count;
        out.max_s = out.max_s.max(other.max_s);
        out
    }

    /// Count, p50, p99 and max.
    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            count: self.count,
            p50_s: self.quantile_s(0.5),
            p99_s: self.quantile_s(0.99),
            max_s: (self.count > 0).then_some(self.max_s),
        }
    }
}

/// The loop's own timing over a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TickLatencies {
    /// Work of each tick, from its start to the end of its write and record hand-off.
    pub work: LatencyHistogram,
    /// Lateness of tick starts while a nightly job (or the initial import) ran.
    pub lateness_nightly: LatencyHistogram,
    /// Lateness of the other tick starts.
    pub lateness_otherwise: LatencyHistogram,
}

impl TickLatencies {
    /// Counts a tick start `lateness` after its scheduled instant.
    pub fn record_lateness(&mut self, lateness: Duration, nightly_running: bool) {
        if nightly_running {
            self.lateness_nightly.record(lateness);
        } else {
            self.lateness_otherwise.record(lateness);
        }
    }

    /// The lateness of every tick start.
    pub fn lateness(&self) -> LatencyHistogram {
        self.lateness_nightly.merged(&self.lateness_otherwise)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn histogram(micros: &[u64]) -> LatencyHistogram {
        let mut h = LatencyHistogram::default();
        for &m in micros {
            h.record(Duration::from_micros(m));
        }
        h
    }

    fn check(micros: &[u64], q: f64, low_s: f64, high_s: f64) {
        let got = histogram(micros)
            .quantile_s(q)
            .expect("a non-empty histogram has quantiles");
        assert!(
            (low_s..=high_s).contains(&got),
            "q{q} of {} values: {got} not in [{low_s}, {high_s}]",
            micros.len()
        );
    }

    #[test]
    fn quantiles_lie_within_one_bucket_above_the_exact_value() {
        let ramp: Vec<u64> = (1..=1000).collect();
        // Exact: p50 = 500 µs, p99 = 990 µs; a bucket is 2^(1/8) ≈ 1.09 wide.
        check(&ramp, 0.5, 500e-6, 500e-6 * 1.091);
        check(&ramp, 0.99, 990e-6, 1000e-6);
        check(&ramp, 1.0, 1000e-6, 1000e-6);
        // One slow tick in a hundred is the p99, not hidden by the fast ones.
        let mut spiky = vec![200; 98];
        spiky.extend([40_000, 40_000]);
        check(&spiky, 0.99, 40_000e-6, 40_000e-6);
        check(&spiky, 0.5, 200e-6, 200e-6 * 1.091);
        // Below 1 µs, and beyond the last bucket: still counted, bounded by the max.
        check(&[0, 0, 0], 0.5, 0.0, 0.0);
        check(&[200_000_000_000], 0.5, 200_000.0, 200_000.0);
    }

    #[test]
    fn an_empty_histogram_has_no_figures_and_merging_adds_counts() {
        let empty = LatencyHistogram::default();
        assert_eq!(empty.summary(), LatencySummary::default());
        let mut latencies = TickLatencies::default();
        latencies.record_lateness(Duration::from_millis(2), false);
        latencies.record_lateness(Duration::from_millis(80), true);
        latencies.record_lateness(Duration::from_millis(3), false);
        let all = latencies.lateness().summary();
        assert_eq!(all.count, 3);
        assert_eq!(all.max_s, Some(0.08));
        assert_eq!(latencies.lateness_nightly.summary().p50_s, Some(0.08));
        let quiet = latencies.lateness_otherwise.summary();
        assert_eq!(quiet.count, 2);
        assert!(quiet.p99_s.is_some_and(|p| (0.003..0.0033).contains(&p)));
    }
}

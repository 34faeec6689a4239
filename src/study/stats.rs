//! Paired differences between two controllers with a 95 % confidence interval.
//!
//! The design is crossed: every (plant, weather seed) *unit* is run by every controller, and a
//! learned row's policies of one training seed run every weather seed of their plant. A
//! difference `d[u][t]` (row minus baseline on unit `u`, training seed `t`; baselines have one
//! column) is therefore correlated along both factors, and resampling cells as if independent
//! would understate the uncertainty of the training seeds. The interval is a *two-way
//! ("pigeonhole") bootstrap* (Owen 2007): each replicate draws the units and the training seeds
//! with replacement, independently, and takes the mean of the drawn cells; the interval is the
//! 2.5 % and 97.5 % percentiles of [`BOOTSTRAP_REPLICATES`] replicates of a fixed seed (the same
//! data give the same interval). With few units (a single plant's five weather seeds) a
//! percentile interval is somewhat narrow; the pooled one rests on every plant's units.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Bootstrap replicates of an interval.
pub const BOOTSTRAP_REPLICATES: usize = 4000;
/// Seed of the bootstrap's random stream.
const BOOTSTRAP_SEED: u64 = 0x5eed_0095;

/// A paired difference `row − baseline` and its 95 % interval, also relative to the baseline's
/// mean.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedDifference {
    /// Units (plant × weather seed).
    pub units: usize,
    /// Training seeds per unit (1 for a baseline row).
    pub train_seeds: usize,
    /// Mean difference over every cell.
    pub mean: f64,
    /// Lower end of the 95 % interval.
    pub ci_low: f64,
    /// Upper end of the 95 % interval.
    pub ci_high: f64,
    /// The baseline's mean over the units.
    pub baseline_mean: f64,
}

impl PairedDifference {
    /// `mean` as a percentage of the baseline's mean (NaN when that is 0).
    pub fn percent(&self) -> (f64, f64, f64) {
        let p = |x: f64| 100.0 * x / self.baseline_mean;
        (p(self.mean), p(self.ci_low), p(self.ci_high))
    }

    /// Whether the interval excludes 0.
    pub fn excludes_zero(&self) -> bool {
        self.ci_low > 0.0 || self.ci_high < 0.0
    }

    /// `−3.1 % [−4.0, −2.2]`, the interval as percentages of the baseline's mean.
    pub fn text(&self) -> String {
        let (m, lo, hi) = self.percent();
        format!("{m:+.1} % [{lo:+.1}, {hi:+.1}]")
    }
}

/// The paired difference of `row[u][t]` against `baseline[u]`: every unit's row of the same
/// length (its training seeds). `None` without a unit or a training seed.
pub fn paired(row: &[Vec<f64>], baseline: &[f64]) -> Option<PairedDifference> {
    let units = row.len().min(baseline.len());
    let seeds = row.first().map_or(0, Vec::len);
    if units == 0 || seeds == 0 || row.iter().any(|r| r.len() != seeds) {
        return None;
    }
    let d: Vec<Vec<f64>> = row
        .iter()
        .zip(baseline)
        .map(|(r, b)| r.iter().map(|x| x - b).collect())
        .collect();
    let mean_of = |us: &[usize], ts: &[usize]| -> f64 {
        let mut sum = 0.0;
        for &u in us {
            for &t in ts {
                sum += d[u][t];
            }
        }
        sum / (us.len() * ts.len()) as f64
    };
    let all_units: Vec<usize> = (0..units).collect();
    let all_seeds: Vec<usize> = (0..seeds).collect();
    let mean = mean_of(&all_units, &all_seeds);
    let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
    let mut replicates: Vec<f64> = (0..BOOTSTRAP_REPLICATES)
        .map(|_| {
            let us: Vec<usize> = (0..units).map(|_| rng.random_range(0..units)).collect();
            let ts: Vec<usize> = (0..seeds).map(|_| rng.random_range(0..seeds)).collect();
            mean_of(&us, &ts)
        })
        .collect();
    replicates.sort_by(f64::total_cmp);
    let at = |q: f64| replicates[((q * (BOOTSTRAP_REPLICATES - 1) as f64).round()) as usize];
    Some(PairedDifference {
        units,
        train_seeds: seeds,
        mean,
        ci_low: at(0.025),
        ci_high: at(0.975),
        baseline_mean: baseline[..units].iter().sum::<f64>() / units as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_difference_has_a_point_interval_and_noise_widens_it() {
        let baseline = [100.0, 120.0, 90.0, 110.0, 105.0];
        let row: Vec<Vec<f64>> = baseline.iter().map(|b| vec![b - 10.0; 3]).collect();
        let p = paired(&row, &baseline).unwrap_or_else(|| panic!("no difference"));
        assert_eq!((p.units, p.train_seeds), (5, 3));
        assert!((p.mean + 10.0).abs() < 1e-12 && (p.ci_low + 10.0).abs() < 1e-12);
        assert!((p.ci_high + 10.0).abs() < 1e-12 && p.excludes_zero());
        assert!((p.baseline_mean - 105.0).abs() < 1e-12);
        assert_eq!(p.text(), "-9.5 % [-9.5, -9.5]");

        // One training seed far better than the others: the interval spans the seeds' spread,
        // and the row is no longer clearly better.
        let row: Vec<Vec<f64>> = baseline
            .iter()
            .map(|b| vec![b - 30.0, b + 5.0, b + 10.0])
            .collect();
        let p = paired(&row, &baseline).unwrap_or_else(|| panic!("no difference"));
        assert!((p.mean + 5.0).abs() < 1e-12, "{p:?}");
        assert!(
            p.ci_low <= -25.0 && p.ci_high >= 5.0 && !p.excludes_zero(),
            "{p:?}"
        );
        assert_eq!(paired(&row, &baseline), Some(p), "same data, same interval");
        assert_eq!(paired(&[], &[]), None);
        assert_eq!(paired(&[vec![1.0], vec![]], &[1.0, 2.0]), None);
    }

    #[test]
    fn the_interval_covers_the_true_difference_about_95_in_100_times() {
        // Units with a known mean difference of -2 and unit noise of sd 1: the percentile
        // interval over 25 units covers -2 in roughly 95 % of 200 experiments.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut covered = 0;
        for _ in 0..200 {
            let baseline: Vec<f64> = (0..25).map(|_| 50.0).collect();
            let row: Vec<Vec<f64>> = (0..25)
                .map(|_| {
                    let z: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
                    vec![48.0 + z]
                })
                .collect();
            let p = paired(&row, &baseline).unwrap_or_else(|| panic!("no difference"));
            if p.ci_low <= -2.0 && -2.0 <= p.ci_high {
                covered += 1;
            }
        }
        assert!((175..=199).contains(&covered), "covered {covered} of 200");
    }
}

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
//! data give the same interval). The relative difference is `(row − baseline) / |baseline|` of
//! the means, its interval from the same replicates (each replicate's own baseline mean). With few units (a single plant's five weather seeds) a
//! percentile interval is somewhat narrow; the pooled one rests on every plant's units.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Bootstrap replicates of an interval.
pub const BOOTSTRAP_REPLICATES: usize = 4000;
/// Seed of the bootstrap's random stream.
const BOOTSTRAP_SEED: u64 = 0x5eed_0095;

/// A paired difference `row − baseline` and its 95 % interval, and the same relative to the
/// baseline's mean (`(row − baseline) / |baseline|`, its interval from the same replicates:
/// each replicate's difference over that replicate's baseline mean).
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
    /// `mean / |baseline_mean|`, % (NaN when the baseline's mean is 0).
    pub percent: f64,
    /// Lower end of the relative interval, %.
    pub percent_ci_low: f64,
    /// Upper end of the relative interval, %.
    pub percent_ci_high: f64,
}

impl PairedDifference {
    /// The relative difference and its interval, %.
    pub fn percent(&self) -> (f64, f64, f64) {
        (self.percent, self.percent_ci_low, self.percent_ci_high)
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

/// The paired difference of `row[u][t]` against `baseline[u][t]`: every unit's row of the same
/// length (its training seeds); a baseline unit of one value (a classic controller) pairs with
/// every training seed of the row, one of the row's length (another learned row) seed by seed.
/// `None` without a unit or a training seed, or for ragged rows.
pub fn paired(row: &[Vec<f64>], baseline: &[Vec<f64>]) -> Option<PairedDifference> {
    let units = row.len().min(baseline.len());
    let seeds = row.first().map_or(0, Vec::len);
    if units == 0
        || seeds == 0
        || row.iter().any(|r| r.len() != seeds)
        || baseline.iter().any(|b| b.len() != 1 && b.len() != seeds)
    {
        return None;
    }
    let base = |u: usize, t: usize| -> f64 {
        let b = &baseline[u];
        if b.len() == 1 {
            b[0]
        } else {
            b[t]
        }
    };
    // The mean difference and the baseline's mean over the drawn units and seeds.
    let means_of = |us: &[usize], ts: &[usize]| -> (f64, f64) {
        let (mut diff, mut sum) = (0.0, 0.0);
        for &u in us {
            for &t in ts {
                diff += row[u][t] - base(u, t);
                sum += base(u, t);
            }
        }
        let n = (us.len() * ts.len()) as f64;
        (diff / n, sum / n)
    };
    let relative = |(diff, base): (f64, f64)| 100.0 * diff / base.abs();
    let all_units: Vec<usize> = (0..units).collect();
    let all_seeds: Vec<usize> = (0..seeds).collect();
    let whole = means_of(&all_units, &all_seeds);
    let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
    let (mut differences, mut percents): (Vec<f64>, Vec<f64>) = (0..BOOTSTRAP_REPLICATES)
        .map(|_| {
            let us: Vec<usize> = (0..units).map(|_| rng.random_range(0..units)).collect();
            let ts: Vec<usize> = (0..seeds).map(|_| rng.random_range(0..seeds)).collect();
            let m = means_of(&us, &ts);
            (m.0, relative(m))
        })
        .unzip();
    differences.sort_by(f64::total_cmp);
    percents.sort_by(f64::total_cmp);
    let at = |v: &[f64], q: f64| v[((q * (BOOTSTRAP_REPLICATES - 1) as f64).round()) as usize];
    Some(PairedDifference {
        units,
        train_seeds: seeds,
        mean: whole.0,
        ci_low: at(&differences, 0.025),
        ci_high: at(&differences, 0.975),
        baseline_mean: whole.1,
        percent: relative(whole),
        percent_ci_low: at(&percents, 0.025),
        percent_ci_high: at(&percents, 0.975),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn units(baseline: &[f64]) -> Vec<Vec<f64>> {
        baseline.iter().map(|b| vec![*b]).collect()
    }

    #[test]
    fn a_constant_difference_has_a_point_interval_and_noise_widens_it() {
        let baseline = [100.0, 120.0, 90.0, 110.0, 105.0];
        let row: Vec<Vec<f64>> = baseline.iter().map(|b| vec![b - 10.0; 3]).collect();
        let p = paired(&row, &units(&baseline)).unwrap_or_else(|| panic!("no difference"));
        assert_eq!((p.units, p.train_seeds), (5, 3));
        assert!((p.mean + 10.0).abs() < 1e-12 && (p.ci_low + 10.0).abs() < 1e-12);
        assert!((p.ci_high + 10.0).abs() < 1e-12 && p.excludes_zero());
        assert!((p.baseline_mean - 105.0).abs() < 1e-12);
        // Relative to each replicate's own baseline mean: the constant −10 is −8.3 % to −11.1 %
        // of the unit baselines' means; the whole sample's −9.5 % is inside.
        let (m, lo, hi) = p.percent();
        assert!((m + 100.0 * 10.0 / 105.0).abs() < 1e-9, "{p:?}");
        assert!(-11.2 < lo && lo < m && m < hi && hi < -8.3, "{p:?}");
        assert!(p.text().starts_with("-9.5 % [-1"), "{}", p.text());

        // One training seed far better than the others: the interval spans the seeds' spread,
        // and the row is no longer clearly better.
        let row: Vec<Vec<f64>> = baseline
            .iter()
            .map(|b| vec![b - 30.0, b + 5.0, b + 10.0])
            .collect();
        let p = paired(&row, &units(&baseline)).unwrap_or_else(|| panic!("no difference"));
        assert!((p.mean + 5.0).abs() < 1e-12, "{p:?}");
        assert!(
            p.ci_low <= -25.0 && p.ci_high >= 5.0 && !p.excludes_zero(),
            "{p:?}"
        );
        assert_eq!(
            paired(&row, &units(&baseline)),
            Some(p),
            "same data, same interval"
        );
        assert_eq!(paired(&[], &[]), None);
        assert_eq!(paired(&[vec![1.0], vec![]], &units(&[1.0, 2.0])), None);
        assert_eq!(paired(&[vec![1.0, 2.0]], &[vec![1.0, 2.0, 3.0]]), None);
    }

    #[test]
    fn a_learned_baseline_pairs_seed_by_seed() {
        // rl-ft against rl: each training seed's policy against its own parent.
        let rl = vec![vec![100.0, 200.0], vec![110.0, 210.0]];
        let ft: Vec<Vec<f64>> = rl
            .iter()
            .map(|u| u.iter().map(|x| x - 1.0).collect())
            .collect();
        let p = paired(&ft, &rl).unwrap_or_else(|| panic!("no difference"));
        assert!(
            (p.mean + 1.0).abs() < 1e-12 && (p.ci_low + 1.0).abs() < 1e-12,
            "{p:?}"
        );
        assert!((p.baseline_mean - 155.0).abs() < 1e-12, "{p:?}");
    }

    #[test]
    fn a_negative_baseline_keeps_the_sign_of_the_difference() {
        // A productivity that is negative (a culture losing biomass): a row losing more is worse.
        let baseline = [-1.0, -1.2, -0.8];
        let row: Vec<Vec<f64>> = baseline.iter().map(|b| vec![b - 0.1]).collect();
        let p = paired(&row, &units(&baseline)).unwrap_or_else(|| panic!("no difference"));
        let (m, lo, hi) = p.percent();
        assert!(m < 0.0 && lo <= m && m <= hi && hi < 0.0, "{p:?}");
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
            let p = paired(&row, &units(&baseline)).unwrap_or_else(|| panic!("no difference"));
            if p.ci_low <= -2.0 && -2.0 <= p.ci_high {
                covered += 1;
            }
        }
        assert!((175..=199).contains(&covered), "covered {covered} of 200");
    }
}

//! Clear‑sky index process k(t) (spec §8.4), G = k·G_cs, and the per‑day sky schedules.
//!
//! Three sky classes:
//! - clear: k = 1 + OU(σ 0.005, τ 300 s);
//! - broken: an alternating renewal process of clear spells (log‑normal, median 8 min) and cloud
//!   spells (log‑normal, median 3 min, or with probability 0.1 a long spell of median 40 min) with
//!   a target k ~ U(0.20, 0.55) plus OU noise (σ 0.025, τ 60 s), first‑order edges (τ 5–10 s)
//!   and an enhancement spike ΔK ~ U(0.05, 0.25), τ 30 s, on each exit from a cloud (added to
//!   the clear level the edge rises to, so k overshoots to about 1 + 0.8·ΔK);
//! - overcast: k = clamp(0.3 + OU(σ 0.06, τ 300 s), 0.1, 0.6).
//!
//! A [`DaySchedule`] ([`super::sky`]) says which class holds at each local hour. A change of
//! class goes through a first‑order edge (τ = `class_change_tau_s`, 60 s by default).
//!
//! Invariants (fixed draw rate): every [`CloudProcess::advance`] draws exactly three standard
//! normals (the three OU noises, whatever the class), and the renewal process runs all the time
//! and draws only at its own spell boundaries, so the random numbers used depend only on time and
//! the stream, never on the plant or the controller.

use rand::{Rng, RngExt};
use rand_distr::StandardNormal;

pub use super::sky::{DaySchedule, SkyClass, SkyPeriod};

/// Parameters of the broken‑cloud renewal process (§8.4 defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BrokenParams {
    /// Median clear‑spell duration.
    pub clear_median_s: f64,
    /// Log‑normal σ of clear spells.
    pub clear_sigma_ln: f64,
    /// Median duration of ordinary cloud spells.
    pub cloud_median_s: f64,
    /// Log‑normal σ of cloud spells (ordinary and long).
    pub cloud_sigma_ln: f64,
    /// Probability that a cloud spell is a long one.
    pub long_probability: f64,
    /// Median duration of long cloud spells.
    pub long_median_s: f64,
    /// Range of the cloud target k (uniform).
    pub cloud_k_min: f64,
    /// Upper end of the cloud target k.
    pub cloud_k_max: f64,
    /// OU noise inside clouds: σ.
    pub cloud_noise_sigma: f64,
    /// OU noise inside clouds: τ.
    pub cloud_noise_tau_s: f64,
    /// Edge time constant range (uniform per edge).
    pub edge_tau_min_s: f64,
    /// Upper end of the edge time constant.
    pub edge_tau_max_s: f64,
    /// Enhancement spike on cloud exit, ΔK range (uniform).
    pub spike_min: f64,
    /// Upper end of ΔK.
    pub spike_max: f64,
    /// Decay time of the spike.
    pub spike_tau_s: f64,
}

impl Default for BrokenParams {
    fn default() -> BrokenParams {
        BrokenParams {
            clear_median_s: 480.0,
            clear_sigma_ln: 0.8,
            cloud_median_s: 180.0,
            cloud_sigma_ln: 0.8,
            long_probability: 0.1,
            long_median_s: 2400.0,
            cloud_k_min: 0.20,
            cloud_k_max: 0.55,
            cloud_noise_sigma: 0.025,
            cloud_noise_tau_s: 60.0,
            edge_tau_min_s: 5.0,
            edge_tau_max_s: 10.0,
            spike_min: 0.05,
            spike_max: 0.25,
            spike_tau_s: 30.0,
        }
    }
}

/// Parameters of all three sky classes (§8.4 defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudParams {
    /// Clear sky OU σ.
    pub clear_sigma: f64,
    /// Clear sky OU τ.
    pub clear_tau_s: f64,
    /// Overcast mean k.
    pub overcast_mean: f64,
    /// Overcast OU σ.
    pub overcast_sigma: f64,
    /// Overcast OU τ.
    pub overcast_tau_s: f64,
    /// Overcast clamp, low end.
    pub overcast_min: f64,
    /// Overcast clamp, high end.
    pub overcast_max: f64,
    /// Broken clouds.
    pub broken: BrokenParams,
    /// Time constant of the edge at a change of sky class.
    pub class_change_tau_s: f64,
}

impl Default for CloudParams {
    fn default() -> CloudParams {
        CloudParams {
            clear_sigma: 0.005,
            clear_tau_s: 300.0,
            overcast_mean: 0.3,
            overcast_sigma: 0.06,
            overcast_tau_s: 300.0,
            overcast_min: 0.1,
            overcast_max: 0.6,
            broken: BrokenParams::default(),
            class_change_tau_s: 60.0,
        }
    }
}

impl CloudParams {
    /// Expected daytime mean of k for a class (used for the cloudy‑day air temperature
    /// correction; not a statistic of any realisation).
    pub fn nominal_mean_k(&self, class: SkyClass) -> f64 {
        match class {
            SkyClass::Clear => 1.0,
            SkyClass::Overcast => self.overcast_mean,
            SkyClass::Broken => {
                let b = &self.broken;
                let mean = |median: f64, s: f64| median * (0.5 * s * s).exp();
                let clear = mean(b.clear_median_s, b.clear_sigma_ln);
                let cloud = (1.0 - b.long_probability) * mean(b.cloud_median_s, b.cloud_sigma_ln)
                    + b.long_probability * mean(b.long_median_s, b.cloud_sigma_ln);
                let p = cloud / (cloud + clear);
                (1.0 - p) + p * 0.5 * (b.cloud_k_min + b.cloud_k_max)
            }
        }
    }
}

/// Ornstein–Uhlenbeck process, stationary standard deviation σ and correlation time τ, advanced
/// exactly over any step with one standard normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrnsteinUhlenbeck {
    /// Current value (zero mean).
    pub value: f64,
    sigma: f64,
    tau_s: f64,
    cached_dt_s: f64,
    decay: f64,
    innovation: f64,
}

impl OrnsteinUhlenbeck {
    /// A process at zero.
    pub fn new(sigma: f64, tau_s: f64) -> OrnsteinUhlenbeck {
        OrnsteinUhlenbeck {
            value: 0.0,
            sigma,
            tau_s,
            cached_dt_s: f64::NAN,
            decay: 1.0,
            innovation: 0.0,
        }
    }

    /// Advance by `dt_s` with the standard normal `xi`; returns the new value.
    pub fn step(&mut self, dt_s: f64, xi: f64) -> f64 {
        if dt_s != self.cached_dt_s {
            self.cached_dt_s = dt_s;
            self.decay = (-dt_s / self.tau_s).exp();
            self.innovation = self.sigma * (1.0 - self.decay * self.decay).max(0.0).sqrt();
        }
        self.value = self.decay * self.value + self.innovation * xi;
        self.value
    }
}

/// Decay factor exp(−dt/τ) cached for a repeated step.
#[derive(Clone, Copy, Debug, PartialEq)]
struct CachedDecay {
    dt_s: f64,
    tau_s: f64,
    factor: f64,
}

impl CachedDecay {
    fn new() -> CachedDecay {
        CachedDecay {
            dt_s: f64::NAN,
            tau_s: f64::NAN,
            factor: 1.0,
        }
    }

    fn get(&mut self, dt_s: f64, tau_s: f64) -> f64 {
        if dt_s != self.dt_s || tau_s != self.tau_s {
            self.dt_s = dt_s;
            self.tau_s = tau_s;
            self.factor = (-dt_s / tau_s).exp();
        }
        self.factor
    }
}

/// State of the clear‑sky index process (all classes).
#[derive(Clone, Debug, PartialEq)]
pub struct CloudProcess {
    params: CloudParams,
    clear_noise: OrnsteinUhlenbeck,
    overcast_noise: OrnsteinUhlenbeck,
    cloud_noise: OrnsteinUhlenbeck,
    in_cloud: bool,
    spell_left_s: f64,
    cloud_target: f64,
    edge_tau_s: f64,
    last_class: Option<SkyClass>,
    class_edge_left_s: f64,
    level: f64,
    spike: f64,
    level_decay: CachedDecay,
    spike_decay: CachedDecay,
}

impl CloudProcess {
    /// A process at k = 1, at the start of a clear spell whose length is drawn from `rng`.
    pub fn new(params: CloudParams, rng: &mut impl Rng) -> CloudProcess {
        let mut p = CloudProcess {
            params,
            clear_noise: OrnsteinUhlenbeck::new(params.clear_sigma, params.clear_tau_s),
            overcast_noise: OrnsteinUhlenbeck::new(params.overcast_sigma, params.overcast_tau_s),
            cloud_noise: OrnsteinUhlenbeck::new(
                params.broken.cloud_noise_sigma,
                params.broken.cloud_noise_tau_s,
            ),
            in_cloud: false,
            spell_left_s: 0.0,
            cloud_target: 1.0,
            edge_tau_s: params.broken.edge_tau_min_s,
            last_class: None,
            class_edge_left_s: 0.0,
            level: 1.0,
            spike: 0.0,
            level_decay: CachedDecay::new(),
            spike_decay: CachedDecay::new(),
        };
        p.spell_left_s = p.draw_clear_spell_s(rng);
        p
    }

    /// The parameters.
    pub fn params(&self) -> &CloudParams {
        &self.params
    }

    fn lognormal(median_s: f64, sigma_ln: f64, rng: &mut impl Rng) -> f64 {
        let xi: f64 = rng.sample(StandardNormal);
        median_s * (sigma_ln * xi).exp()
    }

    fn draw_clear_spell_s(&self, rng: &mut impl Rng) -> f64 {
        let b = &self.params.broken;
        CloudProcess::lognormal(b.clear_median_s, b.clear_sigma_ln, rng).max(1.0)
    }

    fn uniform(lo: f64, hi: f64, rng: &mut impl Rng) -> f64 {
        lo + (hi - lo) * rng.random::<f64>()
    }

    /// Renewal transitions that fall within the next `dt_s`; returns whether a cloud was left.
    fn renew(&mut self, dt_s: f64, rng: &mut impl Rng) -> bool {
        let b = self.params.broken;
        let mut left_cloud = false;
        self.spell_left_s -= dt_s;
        while self.spell_left_s <= 0.0 {
            self.edge_tau_s = CloudProcess::uniform(b.edge_tau_min_s, b.edge_tau_max_s, rng);
            if self.in_cloud {
                self.in_cloud = false;
                left_cloud = true;
                self.spell_left_s += self.draw_clear_spell_s(rng);
            } else {
                self.in_cloud = true;
                let long = rng.random::<f64>() < b.long_probability;
                let median = if long {
                    b.long_median_s
                } else {
                    b.cloud_median_s
                };
                self.spell_left_s +=
                    CloudProcess::lognormal(median, b.cloud_sigma_ln, rng).max(1.0);
                self.cloud_target = CloudProcess::uniform(b.cloud_k_min, b.cloud_k_max, rng);
            }
        }
        left_cloud
    }

    /// Advance by `dt_s` under sky class `class`; returns the new clear‑sky index k ≥ 0.
    pub fn advance(&mut self, dt_s: f64, class: SkyClass, rng: &mut impl Rng) -> f64 {
        let xi_clear: f64 = rng.sample(StandardNormal);
        let xi_overcast: f64 = rng.sample(StandardNormal);
        let xi_cloud: f64 = rng.sample(StandardNormal);
        let n_clear = self.clear_noise.step(dt_s, xi_clear);
        let n_overcast = self.overcast_noise.step(dt_s, xi_overcast);
        let n_cloud = self.cloud_noise.step(dt_s, xi_cloud);
        let left_cloud = self.renew(dt_s, rng);
        // Drawn at every cloud exit, used only under broken skies (fixed draw rate).
        let spike = if left_cloud {
            CloudProcess::uniform(
                self.params.broken.spike_min,
                self.params.broken.spike_max,
                rng,
            )
        } else {
            0.0
        };
        let p = &self.params;
        if self.last_class.is_some_and(|c| c != class) {
            self.class_edge_left_s = 3.0 * p.class_change_tau_s;
        }
        self.last_class = Some(class);
        self.spike *= self.spike_decay.get(dt_s, p.broken.spike_tau_s);
        if class == SkyClass::Broken {
            self.spike += spike;
        }
        let target = match class {
            SkyClass::Clear => 1.0 + n_clear,
            SkyClass::Overcast => {
                (p.overcast_mean + n_overcast).clamp(p.overcast_min, p.overcast_max)
            }
            SkyClass::Broken if self.in_cloud => {
                (self.cloud_target + n_cloud).clamp(0.02, p.broken.cloud_k_max + 0.2)
            }
            SkyClass::Broken => 1.0 + n_clear + self.spike,
        };
        let tau = if self.class_edge_left_s > 0.0 {
            self.class_edge_left_s -= dt_s;
            p.class_change_tau_s
        } else {
            self.edge_tau_s
        };
        let a = self.level_decay.get(dt_s, tau);
        self.level = target + a * (self.level - target);
        self.level.max(0.0)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// k sampled once a minute (as the plant logger records it) over `minutes` of simulated time
    /// stepped at 1 s under `class`.
    fn minute_samples(class: SkyClass, minutes: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut p = CloudProcess::new(CloudParams::default(), &mut rng);
        (0..minutes)
            .map(|_| {
                (0..60)
                    .map(|_| p.advance(1.0, class, &mut rng))
                    .last()
                    .unwrap_or(0.0)
            })
            .collect()
    }

    fn median(v: &mut [f64]) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    #[test]
    fn broken_statistics_match_section_5_12_in_wide_bands() {
        // 40 "days" of 11 daylight hours, as the 1‑min logged data would see them.
        let days = 40;
        let per_day = 660;
        let k = minute_samples(SkyClass::Broken, days * per_day, 7);
        let below: Vec<bool> = k.iter().map(|&x| x < 0.7).collect();
        let fraction = below.iter().filter(|&&b| b).count() as f64 / k.len() as f64;
        let mut spells = Vec::new();
        let mut longest_per_day = Vec::new();
        for day in below.chunks(per_day) {
            let (mut run, mut longest) = (0usize, 0usize);
            for &b in day.iter().chain([false].iter()) {
                if b {
                    run += 1;
                } else if run > 0 {
                    spells.push(run as f64);
                    longest = longest.max(run);
                    run = 0;
                }
            }
            longest_per_day.push(longest as f64);
        }
        let spell_median = median(&mut spells);
        let longest_median = median(&mut longest_per_day);
        let k_max = k.iter().cloned().fold(f64::MIN, f64::max);
        // |ΔG| > 100 W/m² per minute at a midday G_cs of 850 W/m².
        let jumps = k
            .windows(2)
            .filter(|w| (w[1] - w[0]).abs() * 850.0 > 100.0)
            .count() as f64
            / k.len() as f64;
        eprintln!(
            "broken: below 0.7 {fraction:.3}, spell median {spell_median} min, daily longest median \
             {longest_median} min, k_max {k_max:.2}, |dG|>100 {jumps:.3}"
        );
        assert!((0.20..=0.55).contains(&fraction), "fraction {fraction}");
        assert!(
            (2.0..=6.0).contains(&spell_median),
            "spell median {spell_median}"
        );
        assert!(
            (30.0..=180.0).contains(&longest_median),
            "longest {longest_median}"
        );
        assert!((1.05..=1.4).contains(&k_max), "k_max {k_max}");
        assert!((0.02..=0.15).contains(&jumps), "jumps {jumps}");
    }

    #[test]
    fn clear_and_overcast_levels() {
        let mut clear = minute_samples(SkyClass::Clear, 600, 3);
        let clear_median = median(&mut clear);
        assert!((clear_median - 1.0).abs() < 0.01, "clear {clear_median}");
        assert!(clear.iter().all(|&x| (x - 1.0).abs() < 0.03));
        let overcast = minute_samples(SkyClass::Overcast, 3000, 4);
        let mean = overcast.iter().sum::<f64>() / overcast.len() as f64;
        assert!((mean - 0.3).abs() < 0.05, "overcast mean {mean}");
        assert!(overcast.iter().all(|&x| (0.1..=0.6).contains(&x)));
    }

    #[test]
    fn fixed_draw_rate_keeps_streams_aligned_whatever_the_class() {
        // Two processes under different classes consume the same number of draws per step as
        // long as their renewal events coincide (same stream): their renewal state stays equal.
        let mut r1 = ChaCha8Rng::seed_from_u64(11);
        let mut r2 = ChaCha8Rng::seed_from_u64(11);
        let mut a = CloudProcess::new(CloudParams::default(), &mut r1);
        let mut b = CloudProcess::new(CloudParams::default(), &mut r2);
        for i in 0..20_000 {
            a.advance(1.0, SkyClass::Clear, &mut r1);
            let class = if i % 7_000 < 3_500 {
                SkyClass::Overcast
            } else {
                SkyClass::Broken
            };
            b.advance(1.0, class, &mut r2);
        }
        assert_eq!(a.in_cloud, b.in_cloud);
        assert_eq!(a.spell_left_s, b.spell_left_s);
        assert_eq!(r1.random::<u64>(), r2.random::<u64>());
    }

    #[test]
    fn ou_stationary_spread() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut ou = OrnsteinUhlenbeck::new(2.0, 10.0);
        let n = 200_000;
        let var = (0..n)
            .map(|_| {
                let xi: f64 = rng.sample(StandardNormal);
                ou.step(1.0, xi).powi(2)
            })
            .sum::<f64>()
            / f64::from(n);
        assert!((var.sqrt() - 2.0).abs() < 0.1, "sd {}", var.sqrt());
    }
}

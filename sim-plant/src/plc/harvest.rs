//! Harvest sequencer (§11.4): a daily plan (start hour, fraction of the depth to remove, depth
//! drop per pulse) and a state machine `Idle → Harvesting → Refilling → (Harvesting | Done)`.
//!
//! Invariants: the random preset draws exactly three numbers from the events stream at every new
//! local day, whatever the preset or the plant state, so the event sequence is the same for every
//! controller. A pulse ends when the measured depth has dropped by the pulse depth (or by what is
//! left of the daily amount); a refill ends when the depth exceeds setpoint + high band.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::config::{HarvestConfig, HarvestMode};

/// Today's harvest plan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HarvestPlan {
    /// Start hour, local.
    pub start_hour: f64,
    /// Depth to remove in total, m.
    pub total_drop_m: f64,
    /// Depth drop of one pulse, m.
    pub pulse_drop_m: f64,
}

/// Where the sequencer is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HarvestState {
    /// Waiting for today's start (or no plan).
    Idle,
    /// Harvest pump on since the depth was `start_depth_m`.
    Harvesting {
        /// Measured depth when the pulse began, m.
        start_depth_m: f64,
    },
    /// Dilution pump refilling after a pulse.
    Refilling,
    /// Today's amount is out and refilled.
    Done,
}

/// What the sequencer wants from the pumps this scan.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HarvestDemand {
    /// The sequence owns the pumps (level make-up inhibited).
    pub active: bool,
    /// Harvest pump wanted.
    pub harvest: bool,
    /// Dilution pump wanted (refill).
    pub refill: bool,
}

/// The harvest sequencer.
#[derive(Clone, Debug)]
pub struct Harvester {
    config: HarvestConfig,
    setpoint_m: f64,
    refill_to_m: f64,
    current_day: Option<u32>,
    plan: Option<HarvestPlan>,
    state: HarvestState,
    removed_m: f64,
}

impl Harvester {
    /// A sequencer for `config`, refilling to `setpoint_m + high_band_m`.
    pub fn new(config: HarvestConfig, setpoint_m: f64, high_band_m: f64) -> Harvester {
        Harvester {
            config,
            setpoint_m,
            refill_to_m: setpoint_m + high_band_m,
            current_day: None,
            plan: None,
            state: HarvestState::Idle,
            removed_m: 0.0,
        }
    }

    /// Changes the pattern; takes effect at the next local day.
    pub fn set_mode(&mut self, mode: HarvestMode) {
        self.config.mode = mode;
    }

    /// The plan for a day of the year, consuming the day's three random draws.
    fn plan_for_day(&self, day_of_year: u32, rng: &mut ChaCha8Rng) -> Option<HarvestPlan> {
        let c = &self.config;
        let u_start: f64 = rng.random();
        let u_fraction: f64 = rng.random();
        let u_skip: f64 = rng.random();
        match c.mode {
            HarvestMode::None => None,
            HarvestMode::DataLike => (c.data_like_fraction > 0.0).then_some(HarvestPlan {
                start_hour: c.data_like_start_hour,
                total_drop_m: c.data_like_fraction * self.setpoint_m,
                pulse_drop_m: c.pulse_drop_m,
            }),
            HarvestMode::Random => (u_skip >= c.random_skip_probability).then_some(HarvestPlan {
                start_hour: c.random_start_min_hour
                    + u_start * (c.random_start_max_hour - c.random_start_min_hour),
                total_drop_m: (c.random_fraction_min
                    + u_fraction * (c.random_fraction_max - c.random_fraction_min))
                    * self.setpoint_m,
                pulse_drop_m: c.pulse_drop_m,
            }),
            HarvestMode::Benchmark => {
                let drop = c.benchmark_fraction * self.setpoint_m;
                (drop > 0.0).then_some(HarvestPlan {
                    start_hour: if day_of_year % 2 == 1 {
                        c.benchmark_odd_day_hour
                    } else {
                        c.benchmark_even_day_hour
                    },
                    total_drop_m: drop,
                    pulse_drop_m: drop,
                })
            }
        }
    }

    /// One scan with the local time and the measured depth (None = unusable: pulses stop).
    pub fn update(
        &mut self,
        day_of_year: u32,
        local_hour: f64,
        depth_m: Option<f64>,
        rng: &mut ChaCha8Rng,
    ) -> HarvestDemand {
        if self.current_day != Some(day_of_year) {
            self.current_day = Some(day_of_year);
            self.plan = self.plan_for_day(day_of_year, rng);
            // A sequence running over midnight is finished by the refill below.
            if matches!(self.state, HarvestState::Done | HarvestState::Idle) {
                self.state = HarvestState::Idle;
                self.removed_m = 0.0;
            }
        }
        let Some(depth) = depth_m else {
            let refilling = self.state == HarvestState::Refilling;
            return HarvestDemand {
                active: self.state != HarvestState::Idle && self.state != HarvestState::Done,
                harvest: false,
                refill: refilling,
            };
        };
        match self.state {
            HarvestState::Idle => {
                if let Some(plan) = self.plan {
                    if local_hour >= plan.start_hour {
                        self.removed_m = 0.0;
                        self.state = HarvestState::Harvesting {
                            start_depth_m: depth,
                        };
                    }
                }
            }
            HarvestState::Harvesting { start_depth_m } => {
                let (total, pulse) = self
                    .plan
                    .map_or((0.0, 0.0), |p| (p.total_drop_m, p.pulse_drop_m));
                let target = pulse.min(total - self.removed_m);
                if start_depth_m - depth >= target {
                    self.removed_m += start_depth_m - depth;
                    self.state = HarvestState::Refilling;
                }
            }
            HarvestState::Refilling => {
                if depth > self.refill_to_m {
                    let total = self.plan.map_or(0.0, |p| p.total_drop_m);
                    // Tolerance: one level quantum, so a pulse stopped 0.1 mm short ends the day.
                    self.state = if self.removed_m >= total - 1e-4 {
                        HarvestState::Done
                    } else {
                        HarvestState::Harvesting {
                            start_depth_m: depth,
                        }
                    };
                }
            }
            HarvestState::Done => {}
        }
        match self.state {
            HarvestState::Harvesting { .. } => HarvestDemand {
                active: true,
                harvest: true,
                refill: false,
            },
            HarvestState::Refilling => HarvestDemand {
                active: true,
                harvest: false,
                refill: true,
            },
            HarvestState::Idle | HarvestState::Done => HarvestDemand::default(),
        }
    }

    /// The sequencer state.
    pub fn state(&self) -> HarvestState {
        self.state
    }

    /// Today's plan.
    pub fn plan(&self) -> Option<HarvestPlan> {
        self.plan
    }

    /// Depth removed so far today, m.
    pub fn removed_today_m(&self) -> f64 {
        self.removed_m
    }
}

//! Time as the loop sees it: the wall clock it stamps records and status with (injected: the
//! system clock in a run, a clock that follows tokio's, paused or not, in tests), and the
//! plant-clock jump detector (pure).
//!
//! Monotonic time in the loop is `tokio::time::Instant` throughout, so that a test under
//! `tokio::time::pause` drives every timer, timeout and elapsed-time rule of the loop.

use std::fmt::Debug;

use chrono::{DateTime, Utc};
use tokio::time::Instant;

use crate::control::seconds_between;

/// The wall clock of the loop.
pub trait Clock: Debug + Send + Sync {
    /// Now, UTC.
    fn now(&self) -> DateTime<Utc>;
}

/// The system's wall clock.
#[derive(Clone, Copy, Debug, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> DateTime<Utc> {
        Utc::now()
    }
}

/// A wall clock that starts at a given UTC instant and advances with tokio's clock: under
/// `tokio::time::pause` it moves only when tokio's time does.
#[derive(Clone, Copy, Debug)]
pub struct TokioClock {
    origin_utc: DateTime<Utc>,
    origin: Instant,
}

impl TokioClock {
    /// A clock reading `utc` now.
    pub fn starting_at(utc: DateTime<Utc>) -> TokioClock {
        TokioClock {
            origin_utc: utc,
            origin: Instant::now(),
        }
    }
}

impl Clock for TokioClock {
    fn now(&self) -> DateTime<Utc> {
        self.origin_utc + chrono::Duration::from_std(self.origin.elapsed()).unwrap_or_default()
    }
}

/// A plant-clock step this much beyond what the ticks (or the wall time) since the last plant
/// time explain, or this much backwards, is a clock jump, s.
pub const CLOCK_JUMP_TOLERANCE_S: f64 = 30.0;

/// A plant-clock step that the ticks and the wall time since the previous plant time do not
/// explain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockJump {
    /// The previous plant time.
    pub from: DateTime<Utc>,
    /// The plant time read now.
    pub to: DateTime<Utc>,
    /// The step beyond one tick period per tick, s (negative: backwards).
    pub excess_s: f64,
}

/// The last plant time read, when and at which tick: jumps of the plant clock, and the plant
/// time estimated while the clock tag is unavailable.
#[derive(Clone, Copy, Debug, Default)]
pub struct ClockJumpDetector {
    last: Option<(DateTime<Utc>, Instant, u64)>,
}

impl ClockJumpDetector {
    /// A plant time `t` read at `now` at tick `tick`: a step that neither the ticks since the
    /// last one (`tick_period_s` plant seconds each) nor the wall time since then (at
    /// `tick_period_s / wall_period_s` plant seconds per wall second: a stalled loop skips
    /// ticks) explain, back or forward by more than [`CLOCK_JUMP_TOLERANCE_S`], is a jump.
    pub fn observe(
        &mut self,
        t: DateTime<Utc>,
        now: Instant,
        tick: u64,
        tick_period_s: f64,
        wall_period_s: f64,
    ) -> Option<ClockJump> {
        let previous = self.last.replace((t, now, tick));
        let (from, read_at, at_tick) = previous?;
        let step_s = seconds_between(from, t);
        let ticks = tick.saturating_sub(at_tick).max(1);
        let by_ticks_s = ticks as f64 * tick_period_s;
        let by_wall_s = now.saturating_duration_since(read_at).as_secs_f64() * tick_period_s
            / wall_period_s.max(1e-6);
        let explained_s = by_ticks_s.max(by_wall_s);
        let jumped =
            step_s < -CLOCK_JUMP_TOLERANCE_S || step_s > explained_s + CLOCK_JUMP_TOLERANCE_S;
        // Reported against one period per tick: exact in lockstep and for a running loop.
        jumped.then_some(ClockJump {
            from,
            to: t,
            excess_s: step_s - by_ticks_s,
        })
    }

    /// The plant time now, estimated from the last one read and the wall time since (none read
    /// yet: `None`).
    pub fn estimate(&self, now: Instant) -> Option<DateTime<Utc>> {
        self.last.map(|(t, at, _)| {
            t + chrono::Duration::from_std(now.saturating_duration_since(at)).unwrap_or_default()
        })
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    fn at(s: i64) -> DateTime<Utc> {
        DateTime::from_timestamp(1_750_000_000 + s, 0).unwrap()
    }

    #[test]
    fn steady_ticks_and_a_stalled_loop_are_no_jump_but_a_step_ahead_or_back_is() {
        let t0 = Instant::now();
        let mut d = ClockJumpDetector::default();
        assert_eq!(d.observe(at(0), t0, 0, 10.0, 10.0), None);
        assert_eq!(
            d.observe(at(10), t0 + Duration::from_secs(10), 1, 10.0, 10.0),
            None
        );
        // The loop stalled 5 minutes and skipped ticks: the wall time explains the step.
        assert_eq!(
            d.observe(at(310), t0 + Duration::from_secs(310), 2, 10.0, 10.0),
            None
        );
        // An hour ahead in one tick.
        let jump = d
            .observe(at(3_920), t0 + Duration::from_secs(320), 3, 10.0, 10.0)
            .expect("a jump");
        assert_eq!((jump.from, jump.to), (at(310), at(3_920)));
        assert!((jump.excess_s - 3_600.0).abs() < 1e-9);
        // Back by a minute.
        let back = d
            .observe(at(3_870), t0 + Duration::from_secs(330), 4, 10.0, 10.0)
            .expect("a jump back");
        assert!((back.excess_s + 60.0).abs() < 1e-9);
        // Within the tolerance: no jump.
        assert_eq!(
            d.observe(at(3_900), t0 + Duration::from_secs(340), 5, 10.0, 10.0),
            None
        );
    }

    #[test]
    fn a_scaled_loop_counts_plant_seconds_per_wall_second() {
        let t0 = Instant::now();
        let mut d = ClockJumpDetector::default();
        d.observe(at(0), t0, 0, 10.0, 0.5);
        // 20 plant seconds per wall second: 10 wall s explain 200 plant s.
        assert_eq!(
            d.observe(at(200), t0 + Duration::from_secs(10), 1, 10.0, 0.5),
            None
        );
        assert!(d
            .observe(at(600), t0 + Duration::from_secs(11), 2, 10.0, 0.5)
            .is_some());
    }

    #[test]
    fn the_estimate_runs_on_from_the_last_plant_time() {
        let t0 = Instant::now();
        let mut d = ClockJumpDetector::default();
        assert_eq!(d.estimate(t0), None);
        d.observe(at(100), t0, 0, 10.0, 10.0);
        assert_eq!(d.estimate(t0 + Duration::from_secs(25)), Some(at(125)));
    }
}

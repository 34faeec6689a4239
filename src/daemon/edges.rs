//! The loop's audit edge detectors (pure): each turns a per-tick observation into an event only
//! when something changed — a connection lost or restored, a mode or fallback reason changed,
//! a burst of failed writes begun or ended — so that the audit log has one line per change,
//! never one per tick.

use chrono::{DateTime, Utc};
use tokio::time::Instant;

use crate::control::Mode;

/// A change of the field connection.
#[derive(Clone, Debug, PartialEq)]
pub enum ConnectionEvent {
    /// The first read that succeeded since the start.
    FirstGoodRead,
    /// A read failed after a good one (or as the first).
    Lost,
    /// A read succeeded after failed ones.
    Restored {
        /// Wall seconds since the first failed read.
        outage_s: f64,
        /// Reads that failed.
        failed_reads: u64,
    },
}

/// Whether the field reads succeed.
#[derive(Clone, Copy, Debug, Default)]
pub struct ConnectionWatch {
    connected: Option<bool>,
    /// Since when reads fail, and how many did.
    outage: Option<(Instant, u64)>,
    ready: bool,
}

impl ConnectionWatch {
    /// A read at `now` succeeded (`ok`) or failed; the events in the order they are audited.
    pub fn observe(&mut self, ok: bool, now: Instant) -> Vec<ConnectionEvent> {
        let mut events = Vec::new();
        if ok {
            if self.connected == Some(false) {
                let (since, failed_reads) = self.outage.take().unwrap_or((now, 0));
                events.push(ConnectionEvent::Restored {
                    outage_s: now.saturating_duration_since(since).as_secs_f64(),
                    failed_reads,
                });
            }
            if !self.ready {
                self.ready = true;
                events.push(ConnectionEvent::FirstGoodRead);
            }
        } else {
            if self.connected != Some(false) {
                events.push(ConnectionEvent::Lost);
                self.outage = Some((now, 0));
            }
            if let Some((_, failed)) = self.outage.as_mut() {
                *failed += 1;
            }
        }
        self.connected = Some(ok);
        events
    }
}

/// A change of the controller's mode, or of the fallback's reason.
#[derive(Clone, Debug, PartialEq)]
pub enum ModeEvent {
    /// The mode changed (`from` is `None` at the first tick).
    Changed {
        /// The previous mode.
        from: Option<Mode>,
        /// The new mode.
        to: Mode,
        /// The decision's reason.
        reason: Option<String>,
    },
    /// Still in fallback, for another reason.
    FallbackReason(String),
}

/// The mode of the last decision and the last fallback's reason.
#[derive(Clone, Debug, Default)]
pub struct ModeWatch {
    mode: Option<Mode>,
    reason: Option<String>,
    last_fallback: Option<(String, DateTime<Utc>)>,
}

impl ModeWatch {
    /// The decision of the tick at `utc`: its mode and its reason.
    pub fn observe(
        &mut self,
        mode: Mode,
        reason: Option<String>,
        utc: DateTime<Utc>,
    ) -> Option<ModeEvent> {
        if mode == Mode::Fallback {
            if let Some(r) = &reason {
                self.last_fallback = Some((r.clone(), utc));
            }
        }
        let event = if self.mode != Some(mode) {
            Some(ModeEvent::Changed {
                from: self.mode,
                to: mode,
                reason: reason.clone(),
            })
        } else if mode == Mode::Fallback && reason != self.reason {
            reason.clone().map(ModeEvent::FallbackReason)
        } else {
            None
        };
        self.mode = Some(mode);
        self.reason = reason;
        event
    }

    /// The last fallback's reason and its time.
    pub fn last_fallback(&self) -> Option<&(String, DateTime<Utc>)> {
        self.last_fallback.as_ref()
    }
}

/// The start and the end of a burst of failures (writes, records).
#[derive(Clone, Copy, Debug, Default)]
pub struct Burst {
    failed: u64,
}

/// What one outcome means for a burst.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BurstEvent {
    /// The first failure after a success.
    Began,
    /// A success after this many failures.
    Ended(u64),
}

impl Burst {
    /// Failures since the last success (0: the last outcome was a success).
    pub fn failing(&self) -> u64 {
        self.failed
    }

    /// One outcome.
    pub fn observe(&mut self, ok: bool) -> Option<BurstEvent> {
        if ok {
            let failed = std::mem::take(&mut self.failed);
            (failed > 0).then_some(BurstEvent::Ended(failed))
        } else {
            self.failed += 1;
            (self.failed == 1).then_some(BurstEvent::Began)
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[test]
    fn an_outage_is_one_lost_and_one_restored_with_its_length_and_count() {
        let t0 = Instant::now();
        let mut w = ConnectionWatch::default();
        assert_eq!(w.observe(true, t0), vec![ConnectionEvent::FirstGoodRead]);
        assert!(w.observe(true, t0).is_empty());
        assert_eq!(
            w.observe(false, t0 + Duration::from_secs(10)),
            vec![ConnectionEvent::Lost]
        );
        assert!(w.observe(false, t0 + Duration::from_secs(20)).is_empty());
        assert!(w.observe(false, t0 + Duration::from_secs(30)).is_empty());
        assert_eq!(
            w.observe(true, t0 + Duration::from_secs(40)),
            vec![ConnectionEvent::Restored {
                outage_s: 30.0,
                failed_reads: 3
            }]
        );
    }

    #[test]
    fn a_first_failed_read_then_a_good_one_is_lost_restored_and_first_good_read() {
        let t0 = Instant::now();
        let mut w = ConnectionWatch::default();
        assert_eq!(w.observe(false, t0), vec![ConnectionEvent::Lost]);
        assert_eq!(
            w.observe(true, t0 + Duration::from_secs(10)),
            vec![
                ConnectionEvent::Restored {
                    outage_s: 10.0,
                    failed_reads: 1
                },
                ConnectionEvent::FirstGoodRead
            ]
        );
    }

    #[test]
    fn modes_are_reported_on_change_and_a_new_fallback_reason_too() {
        let utc = DateTime::from_timestamp(1_750_000_000, 0).unwrap();
        let stale = || Some("ph: stale".to_string());
        let mut w = ModeWatch::default();
        assert!(matches!(
            w.observe(Mode::Idle, None, utc),
            Some(ModeEvent::Changed {
                from: None,
                to: Mode::Idle,
                ..
            })
        ));
        assert_eq!(w.observe(Mode::Idle, None, utc), None);
        assert!(matches!(
            w.observe(Mode::Fallback, stale(), utc),
            Some(ModeEvent::Changed {
                to: Mode::Fallback,
                ..
            })
        ));
        assert_eq!(w.observe(Mode::Fallback, stale(), utc), None);
        assert_eq!(
            w.observe(Mode::Fallback, Some("no policy loaded".into()), utc),
            Some(ModeEvent::FallbackReason("no policy loaded".into()))
        );
        assert_eq!(
            w.last_fallback().map(|(r, _)| r.as_str()),
            Some("no policy loaded")
        );
    }

    #[test]
    fn a_burst_begins_once_and_ends_with_its_count() {
        let mut b = Burst::default();
        assert_eq!(b.observe(true), None);
        assert_eq!(b.observe(false), Some(BurstEvent::Began));
        assert_eq!(b.observe(false), None);
        assert_eq!(b.observe(true), Some(BurstEvent::Ended(2)));
        assert_eq!(b.observe(true), None);
    }
}

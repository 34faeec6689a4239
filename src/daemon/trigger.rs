//! The nightly trigger (pure): the first tick at or after `nightly.at_local` of each local plant
//! day, once per day, never again for a day whose job already ran (the plant clock went back).

use chrono::NaiveDate;

use crate::control::TickTime;

/// What a tick means for the nightly job.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NightlyDue {
    /// The trigger time was crossed: the job of this local date is due.
    Due(NaiveDate),
    /// The trigger time was crossed again for a date whose job already ran.
    AlreadyRan(NaiveDate),
}

/// Crossings of the trigger time of day.
#[derive(Clone, Copy, Debug, Default)]
pub struct NightlyTrigger {
    previous_local_s: Option<f64>,
    last_date: Option<NaiveDate>,
}

impl NightlyTrigger {
    /// A tick at `time`, with the trigger at `at_local_s` seconds of the local day (`None`:
    /// nightly jobs are disabled; the tick still counts as the previous one).
    pub fn observe(&mut self, time: &TickTime, at_local_s: Option<u32>) -> Option<NightlyDue> {
        let local_s = time.local_seconds_of_day();
        let previous = self.previous_local_s.replace(local_s);
        let at = f64::from(at_local_s?);
        // Crossed: from before the trigger to at or after it, or past midnight without it.
        let crossed = previous.is_some_and(|p| p < at && (local_s >= at || local_s < p));
        if !crossed {
            return None;
        }
        let date = time.local_date();
        Some(if self.last_date == Some(date) {
            NightlyDue::AlreadyRan(date)
        } else {
            NightlyDue::Due(date)
        })
    }

    /// The job of `date` ran (or was skipped for good): a later crossing on that date is
    /// [`NightlyDue::AlreadyRan`].
    pub fn mark_ran(&mut self, date: NaiveDate) {
        self.last_date = Some(date);
    }

    /// The plant clock jumped: the next tick starts the comparison afresh, so that a jump over
    /// (or back across) the trigger time starts no job.
    pub fn restart(&mut self) {
        self.previous_local_s = None;
    }
}

#[cfg(test)]
mod tests {
    use chrono::{DateTime, Utc};

    use super::*;

    /// 2025-06-21 at `hh:mm:ss` UTC, at UTC+2.
    fn local(hh: i64, mm: i64, ss: i64) -> TickTime {
        let midnight_local = DateTime::parse_from_rfc3339("2025-06-21T00:00:00+02:00")
            .unwrap()
            .with_timezone(&Utc);
        let utc = midnight_local + chrono::Duration::seconds(hh * 3600 + mm * 60 + ss);
        TickTime::new(utc, 7200)
    }

    const AT: Option<u32> = Some(23 * 3600 + 59 * 60);

    #[test]
    fn due_once_at_the_first_tick_at_or_after_the_time() {
        let mut t = NightlyTrigger::default();
        assert_eq!(t.observe(&local(23, 58, 50), AT), None);
        let due = t.observe(&local(23, 59, 0), AT);
        let date = local(23, 59, 0).local_date();
        assert_eq!(due, Some(NightlyDue::Due(date)));
        t.mark_ran(date);
        assert_eq!(t.observe(&local(23, 59, 10), AT), None);
        // Past midnight: nothing more.
        assert_eq!(t.observe(&local(24, 0, 10), AT), None);
    }

    #[test]
    fn a_tick_skipping_over_midnight_still_crosses() {
        let mut t = NightlyTrigger::default();
        t.observe(&local(23, 58, 0), AT);
        assert!(matches!(
            t.observe(&local(24, 0, 30), AT),
            Some(NightlyDue::Due(_))
        ));
    }

    #[test]
    fn the_first_tick_and_a_disabled_job_start_nothing() {
        let mut t = NightlyTrigger::default();
        assert_eq!(t.observe(&local(23, 59, 30), AT), None);
        let mut off = NightlyTrigger::default();
        off.observe(&local(23, 58, 50), None);
        assert_eq!(off.observe(&local(23, 59, 0), None), None);
    }

    #[test]
    fn the_same_date_again_after_the_clock_went_back_already_ran() {
        let mut t = NightlyTrigger::default();
        t.observe(&local(23, 58, 50), AT);
        let Some(NightlyDue::Due(date)) = t.observe(&local(23, 59, 0), AT) else {
            panic!("due");
        };
        t.mark_ran(date);
        t.observe(&local(23, 50, 0), AT);
        assert_eq!(
            t.observe(&local(23, 59, 0), AT),
            Some(NightlyDue::AlreadyRan(date))
        );
    }

    #[test]
    fn after_a_restart_a_jump_across_the_time_starts_nothing() {
        let mut t = NightlyTrigger::default();
        t.observe(&local(22, 0, 0), AT);
        t.restart();
        // The jumped-to tick is the first of a fresh comparison.
        assert_eq!(t.observe(&local(23, 59, 30), AT), None);
        assert_eq!(t.observe(&local(23, 59, 40), AT), None);
    }
}

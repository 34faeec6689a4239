//! `FakeField`: a scripted plant behind [`FieldIo`], for tests of the loop that need no server:
//! readings from a closure, every write recorded, failures and delays injected from a
//! [`FakeFieldHandle`] while the loop owns the field. Delays are `tokio::time::sleep`s, so
//! under `tokio::time::pause` a hang costs no wall time.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use super::{FieldCommand, FieldError, FieldIo, FieldReading, StatusWriteRefusal};

/// What the plant closure sees at each read.
#[derive(Clone, Debug, Default)]
pub struct FakeTick {
    /// Reads so far, this one not counted.
    pub reads: u64,
    /// The last command written (accepted or not), if any.
    pub last_write: Option<FieldCommand>,
}

type Plant = Box<dyn FnMut(&FakeTick) -> FieldReading + Send>;

struct Script {
    plant: Plant,
    tick: FakeTick,
    read_error: Option<FieldError>,
    read_delay: Duration,
    write_error: Option<FieldError>,
    status_refusal: Option<StatusWriteRefusal>,
    writes: Vec<(FieldCommand, bool)>,
}

/// The scripted field the loop owns.
pub struct FakeField {
    script: Arc<Mutex<Script>>,
}

/// The test's side of a [`FakeField`].
#[derive(Clone)]
pub struct FakeFieldHandle {
    script: Arc<Mutex<Script>>,
}

fn lock(script: &Mutex<Script>) -> MutexGuard<'_, Script> {
    // A test that panicked while holding the lock has failed already; its script is still
    // usable for the report.
    script.lock().unwrap_or_else(|e| e.into_inner())
}

impl FakeField {
    /// A field whose every good read is `plant(tick)`.
    pub fn new(
        plant: impl FnMut(&FakeTick) -> FieldReading + Send + 'static,
    ) -> (FakeField, FakeFieldHandle) {
        let script = Arc::new(Mutex::new(Script {
            plant: Box::new(plant),
            tick: FakeTick::default(),
            read_error: None,
            read_delay: Duration::ZERO,
            write_error: None,
            status_refusal: None,
            writes: Vec::new(),
        }));
        (
            FakeField {
                script: script.clone(),
            },
            FakeFieldHandle { script },
        )
    }
}

impl FakeFieldHandle {
    /// From now on every read fails with `error` (`None`: reads succeed again).
    pub fn fail_reads(&self, error: Option<FieldError>) {
        lock(&self.script).read_error = error;
    }

    /// From now on every read takes `delay` before it answers.
    pub fn delay_reads(&self, delay: Duration) {
        lock(&self.script).read_delay = delay;
    }

    /// From now on every write fails with `error` (`None`: writes are accepted again).
    pub fn fail_writes(&self, error: Option<FieldError>) {
        lock(&self.script).write_error = error;
    }

    /// From now on a write that carries status strings has `refusal` refused (the setpoint
    /// and heartbeat are accepted); `None`: every status string is accepted again.
    pub fn refuse_status(&self, refusal: Option<StatusWriteRefusal>) {
        lock(&self.script).status_refusal = refusal;
    }

    /// Reads so far (failed ones included).
    pub fn reads(&self) -> u64 {
        lock(&self.script).tick.reads
    }

    /// Every command written, with whether it was accepted, in order.
    pub fn writes(&self) -> Vec<(FieldCommand, bool)> {
        lock(&self.script).writes.clone()
    }
}

impl FieldIo for FakeField {
    async fn read(&mut self) -> Result<FieldReading, FieldError> {
        let delay = lock(&self.script).read_delay;
        if !delay.is_zero() {
            tokio::time::sleep(delay).await;
        }
        let mut s = lock(&self.script);
        let result = match s.read_error.clone() {
            Some(e) => Err(e),
            None => {
                let Script { plant, tick, .. } = &mut *s;
                Ok(plant(tick))
            }
        };
        s.tick.reads += 1;
        result
    }

    async fn write(&mut self, command: FieldCommand) -> Result<(), FieldError> {
        let mut s = lock(&self.script);
        let result = match s.write_error.clone() {
            Some(e) => Err(e),
            None => Ok(()),
        };
        s.writes.push((command.clone(), result.is_ok()));
        s.tick.last_write = Some(command);
        result
    }

    fn status_refusal(&self) -> Option<StatusWriteRefusal> {
        let s = lock(&self.script);
        let carried = s
            .tick
            .last_write
            .as_ref()
            .is_some_and(|c| c.status.is_some());
        s.status_refusal.clone().filter(|_| carried)
    }
}

#[cfg(test)]
mod tests {
    use chrono::DateTime;

    use super::*;
    use crate::control::Snapshot;

    fn reading() -> FieldReading {
        FieldReading {
            snapshot: Snapshot::all_missing(DateTime::from_timestamp(0, 0).unwrap()),
            plant_time: None,
            plc_local_control: None,
        }
    }

    fn command(heartbeat: u64) -> FieldCommand {
        FieldCommand {
            co2_setpoint_l_min: 1.0,
            heartbeat,
            status: None,
        }
    }

    #[tokio::test(start_paused = true)]
    async fn reads_follow_the_script_and_failures_and_delays_are_injected() {
        let (mut field, handle) = FakeField::new(|tick| FieldReading {
            plc_local_control: Some(tick.last_write.is_none()),
            ..reading()
        });
        assert_eq!(field.read().await.unwrap().plc_local_control, Some(true));
        field.write(command(1)).await.unwrap();
        assert_eq!(field.read().await.unwrap().plc_local_control, Some(false));
        handle.fail_reads(Some(FieldError::Config(vec!["x".into()])));
        assert!(field.read().await.is_err());
        handle.fail_reads(None);
        handle.delay_reads(Duration::from_secs(30));
        let started = tokio::time::Instant::now();
        field.read().await.unwrap();
        assert_eq!(started.elapsed(), Duration::from_secs(30));
        handle.fail_writes(Some(FieldError::NonFiniteSetpoint(f64::NAN)));
        assert!(field.write(command(2)).await.is_err());
        assert_eq!(handle.reads(), 4);
        let writes = handle.writes();
        assert_eq!(writes.len(), 2);
        assert_eq!((writes[0].0.heartbeat, writes[0].1), (1, true));
        assert_eq!((writes[1].0.heartbeat, writes[1].1), (2, false));
    }
}

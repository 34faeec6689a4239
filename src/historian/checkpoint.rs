//! WAL checkpoints off the recording path.
//!
//! SQLite's automatic checkpoint runs inside the commit that crosses its threshold and syncs
//! the file there: tens of milliseconds on a busy disk, in the middle of a control tick. The
//! historian turns it off on its writing connection and runs passive checkpoints from a thread
//! of its own, on a second connection, after every [`ROWS_PER_CHECKPOINT`] records or
//! [`MAX_CHECKPOINT_INTERVAL`], whichever comes first. A passive checkpoint never blocks the
//! writer. A failed one is retried at the next; the WAL keeps every commit meanwhile.
//!
//! A passive checkpoint copies the WAL back but never starts it over: SQLite does that at the
//! writer's next commit, and only when no commit came between the checkpoint's end and that
//! commit. A writer that records faster than a checkpoint completes (a lockstep run, a busy
//! disk) would grow the WAL by a few pages per tick without end. So once the WAL file is above
//! [`WAL_LIMIT_BYTES`] the thread runs a truncating checkpoint: it holds the writer off for the
//! copy (the recorder's commits wait on their busy timeout, off the control loop) and waits at
//! most [`TRUNCATE_WAIT`] for readers; one that does not succeed is retried at the next round.

use std::path::Path;
use std::sync::mpsc::{self, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::Duration;

use rusqlite::Connection;

/// Records between two checkpoints.
pub const ROWS_PER_CHECKPOINT: u32 = 200;
/// Longest time between two checkpoints while records arrive.
pub const MAX_CHECKPOINT_INTERVAL: Duration = Duration::from_secs(60);
/// WAL file size above which the checkpoint thread truncates the WAL.
pub const WAL_LIMIT_BYTES: u64 = 8 * 1024 * 1024;
/// Longest a truncating checkpoint waits for the writer and the readers.
pub const TRUNCATE_WAIT: Duration = Duration::from_millis(100);

/// The checkpoint thread; stopped and joined on drop.
pub struct Checkpointer {
    sender: Option<Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Checkpointer {
    /// Starts the thread on a connection of its own to `path`; `None` when that is not
    /// possible (the caller keeps SQLite's automatic checkpoints then).
    pub fn start(path: &Path) -> Option<Checkpointer> {
        let connection = Connection::open(path).ok()?;
        connection
            .busy_timeout(Duration::from_millis(super::BUSY_TIMEOUT_MS))
            .ok()?;
        let wal = super::schema::with_suffix(path, "-wal");
        let (sender, receiver) = mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("historian-checkpoint".to_owned())
            .spawn(move || {
                let mut pending = 0u32;
                loop {
                    match receiver.recv_timeout(MAX_CHECKPOINT_INTERVAL) {
                        Ok(()) => {
                            pending += 1;
                            if pending < ROWS_PER_CHECKPOINT {
                                continue;
                            }
                        }
                        Err(RecvTimeoutError::Timeout) if pending == 0 => continue,
                        Err(RecvTimeoutError::Timeout) => {}
                        Err(RecvTimeoutError::Disconnected) => break,
                    }
                    // Retried at the next round when it fails (busy, I/O): nothing is lost.
                    let _ = connection.query_row("PRAGMA wal_checkpoint(PASSIVE)", [], |_| Ok(()));
                    let wal_bytes = std::fs::metadata(&wal).map_or(0, |m| m.len());
                    if wal_bytes > WAL_LIMIT_BYTES {
                        truncate(&connection);
                    }
                    pending = 0;
                }
            })
            .ok()?;
        Some(Checkpointer {
            sender: Some(sender),
            thread: Some(thread),
        })
    }

    /// Tells the thread one more row was committed.
    pub fn recorded(&self) {
        if let Some(sender) = &self.sender {
            // A stopped thread cannot receive: the writer's final close checkpoints anyway.
            let _ = sender.send(());
        }
    }
}

/// A truncating checkpoint that waits at most [`TRUNCATE_WAIT`]; best effort (a busy or failed
/// one leaves the WAL as it was, every commit in it).
fn truncate(connection: &Connection) {
    let wait = |d| connection.busy_timeout(d).is_ok();
    if wait(TRUNCATE_WAIT) {
        let _ = connection.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()));
    }
    let _ = wait(Duration::from_millis(super::BUSY_TIMEOUT_MS));
}

impl Drop for Checkpointer {
    fn drop(&mut self) {
        self.sender.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

//! WAL checkpoints off the recording path.
//!
//! SQLite's automatic checkpoint runs inside the commit that crosses its threshold and syncs
//! the file there: tens of milliseconds on a busy disk, in the middle of a control tick. The
//! historian turns it off on its writing connection and runs passive checkpoints from a thread
//! of its own, on a second connection, after every [`ROWS_PER_CHECKPOINT`] records or
//! [`MAX_CHECKPOINT_INTERVAL`], whichever comes first. A passive checkpoint never blocks the
//! writer. A failed one is retried at the next; the WAL keeps every commit meanwhile.

use std::path::Path;
use std::sync::mpsc::{self, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::Duration;

use rusqlite::Connection;

/// Records between two checkpoints.
pub const ROWS_PER_CHECKPOINT: u32 = 200;
/// Longest time between two checkpoints while records arrive.
pub const MAX_CHECKPOINT_INTERVAL: Duration = Duration::from_secs(60);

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

impl Drop for Checkpointer {
    fn drop(&mut self) {
        self.sender.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

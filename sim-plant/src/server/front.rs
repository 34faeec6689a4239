//! The TCP front of the server: clients connect to the public port and each connection is
//! relayed byte for byte to the OPC UA stack listening on a loopback port. The relay is where
//! connection faults act, without parsing OPC UA: drop every connection, hang (connections are
//! accepted, no byte moves either way), and the closed port of a restart.
//!
//! Invariants: while a hang lasts no byte is relayed in either direction (a chunk read just
//! before is held and delivered when the hang ends, as by a stalled process); a drop closes
//! every connection open at that moment and nothing else; a connection is relayed to the stack
//! that served when it was accepted. A deferred fault (lockstep) takes effect when the next
//! chunk arrives from any client, before that chunk is relayed, so the request that advanced
//! the plant to the fault's time still gets its answer.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

use super::faults::ConnectionFault;

/// Size of the relay buffer of each direction, bytes.
const CHUNK_BYTES: usize = 64 * 1024;

struct Inner {
    /// `Some(t)`: hung until `t`.
    hung_until: watch::Sender<Option<Instant>>,
    /// Bumped by each drop: connections accepted before close.
    drops: watch::Sender<u64>,
    /// Faults waiting for the next client chunk (lockstep).
    deferred: Mutex<Vec<ConnectionFault>>,
    has_deferred: AtomicBool,
    /// Restarts for the server's fault driver (the front cannot restart the stack itself).
    restarts: mpsc::UnboundedSender<Duration>,
    connections: AtomicUsize,
}

/// The relay in front of the OPC UA stack (cheap to clone, shared by every connection).
#[derive(Clone)]
pub(crate) struct Front {
    inner: Arc<Inner>,
}

struct Counted(Arc<Inner>);

impl Drop for Counted {
    fn drop(&mut self) {
        self.0.connections.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Front {
    /// A front with no hang and no connection; restarts it asks for arrive on the receiver.
    pub(crate) fn new() -> (Front, mpsc::UnboundedReceiver<Duration>) {
        let (restarts, requests) = mpsc::unbounded_channel();
        let front = Front {
            inner: Arc::new(Inner {
                hung_until: watch::Sender::new(None),
                drops: watch::Sender::new(0),
                deferred: Mutex::new(Vec::new()),
                has_deferred: AtomicBool::new(false),
                restarts,
                connections: AtomicUsize::new(0),
            }),
        };
        (front, requests)
    }

    /// Accepts clients on `listener` and relays each to `upstream` until the task is aborted
    /// (which closes the listener).
    pub(crate) fn accept(&self, listener: TcpListener, upstream: SocketAddr) -> JoinHandle<()> {
        let front = self.clone();
        tokio::spawn(async move {
            loop {
                let Ok((client, _)) = listener.accept().await else {
                    // Out of descriptors or a reset before accept: try again shortly.
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                };
                let drops = front.inner.drops.subscribe();
                let generation = *drops.borrow();
                tokio::spawn(front.clone().relay(client, upstream, drops, generation));
            }
        })
    }

    /// Relays one connection accepted at drop `generation` until either side closes or a drop.
    async fn relay(
        self,
        client: TcpStream,
        upstream: SocketAddr,
        mut drops: watch::Receiver<u64>,
        generation: u64,
    ) {
        self.inner.connections.fetch_add(1, Ordering::Relaxed);
        let _counted = Counted(self.inner.clone());
        let Ok(server) = TcpStream::connect(upstream).await else {
            return;
        };
        // Small request/response messages: never wait to coalesce them.
        let _ = client.set_nodelay(true);
        let _ = server.set_nodelay(true);
        let (client_read, client_write) = client.into_split();
        let (server_read, server_write) = server.into_split();
        tokio::select! {
            () = self.pump(client_read, server_write, true, generation) => {}
            () = self.pump(server_read, client_write, false, generation) => {}
            _ = drops.wait_for(|g| *g != generation) => {}
        }
    }

    async fn pump(
        &self,
        mut from: OwnedReadHalf,
        mut to: OwnedWriteHalf,
        from_client: bool,
        generation: u64,
    ) {
        let mut gate = self.inner.hung_until.subscribe();
        let mut buffer = vec![0u8; CHUNK_BYTES];
        loop {
            wait_open(&mut gate).await;
            let n = match from.read(&mut buffer).await {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            if from_client && self.inner.has_deferred.load(Ordering::Acquire) {
                self.apply_deferred();
            }
            if *self.inner.drops.borrow() != generation {
                return;
            }
            wait_open(&mut gate).await;
            if to.write_all(&buffer[..n]).await.is_err() {
                return;
            }
        }
    }

    fn apply_deferred(&self) {
        let faults: Vec<ConnectionFault> = {
            let mut deferred = self
                .inner
                .deferred
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            self.inner.has_deferred.store(false, Ordering::Release);
            std::mem::take(&mut *deferred)
        };
        for fault in faults {
            self.apply(fault);
        }
    }

    /// Applies `fault` now; a restart is handed to the server's fault driver (after dropping
    /// every connection at once).
    pub(crate) fn apply(&self, fault: ConnectionFault) {
        match fault {
            ConnectionFault::DropConnections => self.drop_connections(),
            ConnectionFault::Hang { duration } => self.hang(duration),
            ConnectionFault::Restart { down } => {
                self.drop_connections();
                let _ = self.inner.restarts.send(down);
            }
        }
    }

    /// Keeps `fault` until the next chunk from any client arrives.
    pub(crate) fn defer(&self, fault: ConnectionFault) {
        self.inner
            .deferred
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push(fault);
        self.inner.has_deferred.store(true, Ordering::Release);
    }

    /// Closes every open connection (the listener stays).
    pub(crate) fn drop_connections(&self) {
        self.inner.drops.send_modify(|g| *g += 1);
    }

    /// Relays nothing for `duration` from now (replacing any hang in progress).
    pub(crate) fn hang(&self, duration: Duration) {
        self.inner
            .hung_until
            .send_replace(Some(Instant::now() + duration));
    }

    /// Ends a hang now.
    pub(crate) fn end_hang(&self) {
        self.inner.hung_until.send_replace(None);
    }

    /// Whether a hang is in progress.
    pub(crate) fn is_hung(&self) -> bool {
        self.inner
            .hung_until
            .borrow()
            .is_some_and(|until| until > Instant::now())
    }

    /// Number of client connections being relayed.
    pub(crate) fn connections(&self) -> usize {
        self.inner.connections.load(Ordering::Relaxed)
    }
}

/// Returns once no hang is in progress.
async fn wait_open(gate: &mut watch::Receiver<Option<Instant>>) {
    loop {
        let until = *gate.borrow_and_update();
        match until {
            Some(until) if until > Instant::now() => {
                tokio::select! {
                    () = tokio::time::sleep_until(until) => {}
                    _ = gate.changed() => {}
                }
            }
            _ => return,
        }
    }
}

#[cfg(test)]
#[path = "front_tests.rs"]
mod tests;

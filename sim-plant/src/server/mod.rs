//! The plant's OPC UA server (`sim-plant serve`): the [`Simulation`](crate::sim::Simulation)
//! and its PLC logic behind an async-opcua server, with realtime, scaled and lockstep clocks,
//! None and Basic256Sha256/SignAndEncrypt endpoints, anonymous and user/password logins, and
//! faults on a schedule (`[[faults]]`) and on demand through [`PlantServer`].
//!
//! - [`config`]: the serve config file (plant, clock, network, endpoints, users, tag ids,
//!   fault schedule);
//! - [`tags`]: the tags, their types, access and identifiers;
//! - [`plant`]: the plant behind the server (no OPC UA types): tag values, controller status,
//!   tag and plant faults, the schedule, lockstep;
//! - [`faults`]: the fault kinds and the schedule's validation;
//! - `front`: the TCP relay in front of the stack, where connection faults act;
//! - `endpoint`: the async-opcua server instance (address space, callbacks, security).
//!
//! Clients connect to the public port, served by the front, which relays each connection to
//! the stack on a loopback port; the stack advertises the public port in its endpoints.
//!
//! Invariants: every tag is served from the plant's state at the moment of the read, with the
//! plant time as source timestamp and `BadSensorFailure` when the instrument (or an injected
//! fault) says the reading is not good; in lockstep the plant advances only on a heartbeat
//! change, inside the Write that carries it; the plant keeps its state across a server stop
//! and restart (a restart is a communication fault, not a plant reset); a hang stops the
//! relay, never the plant or its clock. In lockstep a connection fault takes effect at the
//! first request after it falls due (so the Write that advanced the plant to it is answered);
//! in realtime and scaled modes at once.

pub mod config;
mod endpoint;
pub mod faults;
mod front;
pub mod plant;
pub mod tags;

use std::net::{Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU16, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::sim::{SimError, Simulation};

use front::Front;

pub use config::{EndpointSecurity, ServeConfig, ServeConfigError, TimeMode};
pub use faults::{ConnectionFault, Fault, FaultKind, PlantFault, ScheduledFault};
pub use plant::{PlantCore, TagData, TagFault, TagValue, WriteRefusal};
pub use tags::{Tag, TagIds, TagType, DEFAULT_NAMESPACE_URI};

/// Errors of starting or running the server.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] ServeConfigError),
    /// Another process listens on the port.
    #[error("listen address {address}: port already in use")]
    PortInUse {
        /// `ip:port`.
        address: SocketAddr,
    },
    /// The listener cannot be opened for another reason.
    #[error("listen address {address}: {message}")]
    Bind {
        /// `ip:port`.
        address: SocketAddr,
        /// The OS error.
        message: String,
    },
    /// The PKI directory cannot be used.
    #[error("pki directory {path}: {message}")]
    Pki {
        /// The directory.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The simulation cannot be built.
    #[error("simulation: {0}")]
    Simulation(#[from] SimError),
    /// The OPC UA stack refused the set-up or stopped with an error.
    #[error("opc ua server: {0}")]
    Stack(String),
}

impl ServerError {
    /// Exit code of `sim-plant serve` for this error: 2 config, 3 port in use, 4 PKI, 1 other.
    pub fn exit_code(&self) -> u8 {
        match self {
            ServerError::Config(_) => 2,
            ServerError::PortInUse { .. } => 3,
            ServerError::Pki { .. } => 4,
            _ => 1,
        }
    }
}

struct Running {
    handle: opcua::server::ServerHandle,
    task: JoinHandle<Result<(), String>>,
    accept: JoinHandle<()>,
}

/// What the server handle, its clock and its fault driver share.
struct Shared {
    config: ServeConfig,
    plant: Arc<Mutex<PlantCore>>,
    front: Front,
    /// The public address (the front's).
    address: SocketAddr,
    namespace_index: AtomicU16,
    running: tokio::sync::Mutex<Option<Running>>,
    /// The first error of a stack that ended by itself, or of a scheduled restart.
    failure: watch::Sender<Option<String>>,
}

/// A running plant server: the plant, its clock, its fault schedule, and the OPC UA server in
/// front of it (which can be stopped, restarted, hung and cut while the plant keeps its state).
pub struct PlantServer {
    shared: Arc<Shared>,
    clock: Option<JoinHandle<()>>,
    driver: Option<JoinHandle<()>>,
}

fn check_pki_dir(dir: &Path) -> Result<(), ServerError> {
    let pki = |message: String| ServerError::Pki {
        path: dir.to_path_buf(),
        message,
    };
    std::fs::create_dir_all(dir).map_err(|e| pki(format!("cannot be created: {e}")))?;
    std::fs::read_dir(dir).map_err(|e| pki(format!("cannot be read: {e}")))?;
    let probe = dir.join(".sim-plant-write-check");
    std::fs::write(&probe, b"").map_err(|e| pki(format!("cannot be written: {e}")))?;
    std::fs::remove_file(&probe).map_err(|e| pki(format!("cannot be written: {e}")))?;
    for sub in ["own", "private", "trusted", "rejected"] {
        let path = dir.join(sub);
        if path.exists() {
            std::fs::read_dir(&path).map_err(|e| pki(format!("{sub}: cannot be read: {e}")))?;
        }
    }
    Ok(())
}

async fn bind(address: SocketAddr) -> Result<tokio::net::TcpListener, ServerError> {
    tokio::net::TcpListener::bind(address)
        .await
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::AddrInUse => ServerError::PortInUse { address },
            _ => ServerError::Bind {
                address,
                message: e.to_string(),
            },
        })
}

impl Shared {
    /// Starts a stack instance on a loopback port and the front on `listener` (the public
    /// port), relaying to it.
    async fn serve_on(&self, listener: tokio::net::TcpListener) -> Result<(), ServerError> {
        let inner = bind(SocketAddr::new(Ipv4Addr::LOCALHOST.into(), 0)).await?;
        let upstream = inner.local_addr().map_err(|e| ServerError::Bind {
            address: SocketAddr::new(Ipv4Addr::LOCALHOST.into(), 0),
            message: e.to_string(),
        })?;
        let (server, handle, ns) =
            endpoint::build(&self.config, self.address.port(), self.plant.clone())
                .map_err(ServerError::Stack)?;
        let secure = self
            .config
            .endpoints
            .iter()
            .any(|e| e.security != EndpointSecurity::None);
        if secure && handle.info().server_certificate.is_none() {
            handle.cancel();
            return Err(ServerError::Pki {
                path: self.config.pki_dir.clone(),
                message: "no usable certificate and private key (own/cert.der, private/private.pem) and none could be generated".to_string(),
            });
        }
        self.namespace_index.store(ns, Ordering::Relaxed);
        let failure = self.failure.clone();
        let task = tokio::spawn(async move {
            let result = server.run_with(inner).await;
            if let Err(e) = &result {
                failure.send_if_modified(|f| {
                    let first = f.is_none();
                    if first {
                        *f = Some(e.clone());
                    }
                    first
                });
            }
            result
        });
        // `run_with` records the port it listens on (the loopback one) as the port of its
        // endpoint URLs; clients must see the public port, so it is put back once recorded.
        let waited = tokio::time::Instant::now();
        while handle.info().port.load(Ordering::Relaxed) != upstream.port() {
            if task.is_finished() || waited.elapsed() > Duration::from_secs(10) {
                handle.cancel();
                return Err(ServerError::Stack(
                    "the opc ua server did not start listening within 10 s".to_string(),
                ));
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        handle
            .info()
            .port
            .store(self.address.port(), Ordering::Relaxed);
        let accept = self.front.accept(listener, upstream);
        *self.running.lock().await = Some(Running {
            handle,
            task,
            accept,
        });
        Ok(())
    }

    async fn stop(&self) -> Result<(), ServerError> {
        let Some(running) = self.running.lock().await.take() else {
            return Ok(());
        };
        running.accept.abort();
        self.front.drop_connections();
        running.handle.cancel();
        match tokio::time::timeout(Duration::from_secs(10), running.task).await {
            Ok(Ok(Ok(()))) => Ok(()),
            Ok(Ok(Err(e))) => Err(ServerError::Stack(e)),
            Ok(Err(e)) => Err(ServerError::Stack(format!("server task: {e}"))),
            Err(_) => Err(ServerError::Stack(
                "server did not stop within 10 s".to_string(),
            )),
        }
    }

    async fn restart(&self, down: Duration) -> Result<(), ServerError> {
        self.stop().await?;
        tokio::time::sleep(down).await;
        let listener = bind(self.address).await?;
        self.serve_on(listener).await
    }

    fn record_failure(&self, error: &ServerError) {
        let text = error.to_string();
        self.failure.send_if_modified(|f| {
            let first = f.is_none();
            if first {
                *f = Some(text.clone());
            }
            first
        });
    }

    /// Applies a connection fault now (a restart in the background).
    fn apply_now(self: &Arc<Self>, fault: ConnectionFault) {
        match fault {
            ConnectionFault::Restart { down } => {
                let shared = self.clone();
                tokio::spawn(async move {
                    if let Err(e) = shared.restart(down).await {
                        shared.record_failure(&e);
                    }
                });
            }
            other => self.front.apply(other),
        }
    }
}

impl PlantServer {
    /// Builds the simulation of `config` (its warm-up runs here), starts its clock and its
    /// fault schedule, and serves it on `bind_address:port` (port 0: a free one, see
    /// [`PlantServer::port`]).
    pub async fn start(config: ServeConfig) -> Result<PlantServer, ServerError> {
        check_pki_dir(&config.pki_dir)?;
        let listener = bind(SocketAddr::new(config.bind_address, config.port)).await?;
        let address = listener.local_addr().map_err(|e| ServerError::Bind {
            address: SocketAddr::new(config.bind_address, config.port),
            message: e.to_string(),
        })?;
        let sim_config = config.sim.clone();
        let sim = tokio::task::spawn_blocking(move || Simulation::new(sim_config))
            .await
            .map_err(|e| ServerError::Stack(format!("simulation set-up task: {e}")))??;
        let plant = PlantCore::new(sim, config.time).with_schedule(&config.faults);
        let (front, restarts) = Front::new();
        let shared = Arc::new(Shared {
            config,
            plant: Arc::new(Mutex::new(plant)),
            front,
            address,
            namespace_index: AtomicU16::new(0),
            running: tokio::sync::Mutex::new(None),
            failure: watch::Sender::new(None),
        });
        shared.serve_on(listener).await?;
        let clock = start_clock(&shared);
        let driver = Some(start_driver(&shared, restarts));
        Ok(PlantServer {
            shared,
            clock,
            driver,
        })
    }

    /// The TCP port served.
    pub fn port(&self) -> u16 {
        self.shared.address.port()
    }

    /// The endpoint URL, `opc.tcp://host_name:port/`.
    pub fn endpoint_url(&self) -> String {
        format!(
            "opc.tcp://{}:{}/",
            self.shared.config.host_name,
            self.port()
        )
    }

    /// Index of the plant namespace.
    pub fn namespace_index(&self) -> u16 {
        self.shared.namespace_index.load(Ordering::Relaxed)
    }

    /// The node id of `tag`, `ns=<index>;s=<identifier>`.
    pub fn node_id(&self, tag: Tag) -> String {
        format!(
            "ns={};s={}",
            self.namespace_index(),
            self.shared.config.tags.get(tag)
        )
    }

    /// The config served.
    pub fn config(&self) -> &ServeConfig {
        &self.shared.config
    }

    /// Whether the OPC UA server is up (not stopped, not ended).
    pub async fn is_serving(&self) -> bool {
        self.shared
            .running
            .lock()
            .await
            .as_ref()
            .is_some_and(|r| !r.task.is_finished())
    }

    /// Runs `f` on the plant under its lock (read the truth, step it, set sensor faults…).
    pub fn with_plant<R>(&self, f: impl FnOnce(&mut PlantCore) -> R) -> R {
        f(&mut endpoint::lock(&self.shared.plant))
    }

    /// Sets a fault on what the server serves for `tag`.
    pub fn set_fault(&self, tag: Tag, fault: TagFault) {
        self.with_plant(|p| p.set_fault(tag, fault));
    }

    /// Removes the fault on `tag`.
    pub fn clear_fault(&self, tag: Tag) {
        self.with_plant(|p| p.clear_fault(tag));
    }

    /// Removes every tag fault.
    pub fn clear_faults(&self) {
        self.with_plant(PlantCore::clear_faults);
    }

    /// Starts a plant fault now (tag fault, recalibration step, stuck CO2 valve).
    pub fn apply_fault(&self, fault: PlantFault) {
        self.with_plant(|p| p.apply_fault(fault));
    }

    /// Ends a plant fault started by [`PlantServer::apply_fault`].
    pub fn end_fault(&self, fault: PlantFault) {
        self.with_plant(|p| p.end_fault(fault));
    }

    /// Closes every client connection now (the port stays open, sessions survive).
    pub fn drop_connections(&self) {
        self.shared.front.drop_connections();
    }

    /// Answers nothing for `duration` from now: connections stay open and new ones are
    /// accepted, but no byte is relayed either way; the plant and its clock keep running.
    pub fn hang(&self, duration: Duration) {
        self.shared.front.hang(duration);
    }

    /// Ends a hang now.
    pub fn end_hang(&self) {
        self.shared.front.end_hang();
    }

    /// Whether a hang is in progress.
    pub fn is_hung(&self) -> bool {
        self.shared.front.is_hung()
    }

    /// Number of client connections open through the front.
    pub fn connections(&self) -> usize {
        self.shared.front.connections()
    }

    /// Stops serving: closes every connection and the port (the plant and its clock keep
    /// running). Returns the stack's error if it had ended with one.
    pub async fn stop(&self) -> Result<(), ServerError> {
        self.shared.stop().await
    }

    /// Serves again on the same port after [`PlantServer::stop`] (or stops first if running):
    /// clients see a dropped connection and a server that comes back with the same plant and
    /// no session.
    pub async fn restart(&self) -> Result<(), ServerError> {
        self.shared.restart(Duration::ZERO).await
    }

    /// As [`PlantServer::restart`], with the port closed for `down` in between.
    pub async fn restart_after(&self, down: Duration) -> Result<(), ServerError> {
        self.shared.restart(down).await
    }

    /// Waits until the OPC UA server fails by itself (an error of the stack or of a scheduled
    /// restart) or `shutdown` completes, then stops everything.
    pub async fn serve_until(
        self,
        shutdown: impl std::future::Future<Output = ()>,
    ) -> Result<(), ServerError> {
        let mut failure = self.shared.failure.subscribe();
        let failed = tokio::select! {
            r = failure.wait_for(Option::is_some) => r.ok().and_then(|f| f.clone()),
            () = shutdown => None,
        };
        let stopped = self.shutdown().await;
        match failed {
            Some(e) => Err(ServerError::Stack(e)),
            None => stopped,
        }
    }

    fn abort_tasks(&mut self) {
        if let Some(clock) = self.clock.take() {
            clock.abort();
        }
        if let Some(driver) = self.driver.take() {
            driver.abort();
        }
    }

    /// Stops the server, the plant clock and the fault schedule.
    pub async fn shutdown(mut self) -> Result<(), ServerError> {
        self.abort_tasks();
        self.shared.stop().await
    }
}

fn start_clock(shared: &Arc<Shared>) -> Option<JoinHandle<()>> {
    let factor = match shared.config.time {
        TimeMode::Realtime => 1.0,
        TimeMode::Scaled { factor } => factor,
        TimeMode::Lockstep { .. } => return None,
    };
    let plant = shared.plant.clone();
    Some(tokio::spawn(async move {
        let period = Duration::from_secs_f64((1.0 / factor).max(0.01));
        let mut interval = tokio::time::interval(period);
        interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let started = tokio::time::Instant::now();
        let mut done_s: u64 = 0;
        loop {
            interval.tick().await;
            let due_s = (started.elapsed().as_secs_f64() * factor) as u64;
            // After a stall, catch up at most one hour at once and drop the rest.
            let steps = due_s.saturating_sub(done_s).min(3600) as u32;
            if steps > 0 {
                endpoint::lock(&plant).advance(steps);
            }
            done_s = due_s;
        }
    }))
}

/// The fault driver: connection faults that fall due in the plant (applied at once, or at the
/// next request in lockstep) and restarts the front asks for.
fn start_driver(
    shared: &Arc<Shared>,
    mut restarts: tokio::sync::mpsc::UnboundedReceiver<Duration>,
) -> JoinHandle<()> {
    let shared = shared.clone();
    let signal = endpoint::lock(&shared.plant).connection_fault_signal();
    let lockstep = matches!(shared.config.time, TimeMode::Lockstep { .. });
    tokio::spawn(async move {
        loop {
            tokio::select! {
                () = signal.notified() => {
                    let due = endpoint::lock(&shared.plant).take_due_connection_faults();
                    for fault in due {
                        if lockstep {
                            shared.front.defer(fault);
                        } else {
                            shared.apply_now(fault);
                        }
                    }
                }
                Some(down) = restarts.recv() => {
                    shared.apply_now(ConnectionFault::Restart { down });
                }
            }
        }
    })
}

impl Drop for PlantServer {
    fn drop(&mut self) {
        self.abort_tasks();
        if let Ok(mut running) = self.shared.running.try_lock() {
            if let Some(running) = running.take() {
                running.accept.abort();
                running.handle.cancel();
            }
        }
        self.shared.front.drop_connections();
    }
}

/// `sim-plant serve --config FILE`: reads the config, starts the server, prints its endpoint
/// URL and node ids to stderr, and serves until SIGINT or SIGTERM.
pub fn run_serve(path: &Path) -> Result<(), ServerError> {
    let config = ServeConfig::from_path(path)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| ServerError::Stack(format!("tokio runtime: {e}")))?;
    runtime.block_on(async move {
        let server = PlantServer::start(config).await?;
        let shutdown = shutdown_signal();
        eprintln!(
            "sim-plant: serving {} ({} endpoint(s), time {:?}); tags:",
            server.endpoint_url(),
            server.config().endpoints.len(),
            server.config().time
        );
        for tag in Tag::ALL {
            eprintln!("  {:<28} {}", tag.key(), server.node_id(tag));
        }
        server.serve_until(shutdown).await
    })
}

/// Installs the SIGINT and SIGTERM handlers now and completes on either (or never, if no
/// handler can be installed). Installed before the server says it serves, so a signal sent as
/// soon as the tags are listed stops it cleanly instead of killing it.
fn shutdown_signal() -> impl std::future::Future<Output = ()> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let term = signal(SignalKind::terminate()).ok();
        let int = signal(SignalKind::interrupt()).ok();
        async move {
            match (term, int) {
                (Some(mut term), Some(mut int)) => {
                    tokio::select! {
                        _ = int.recv() => {}
                        _ = term.recv() => {}
                    }
                }
                (Some(mut term), None) => {
                    let _ = term.recv().await;
                }
                (None, Some(mut int)) => {
                    let _ = int.recv().await;
                }
                (None, None) => std::future::pending().await,
            }
        }
    }
    #[cfg(not(unix))]
    {
        async {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

#[cfg(test)]
mod tests;

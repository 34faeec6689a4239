//! The plant's OPC UA server (`sim-plant serve`): the [`Simulation`](crate::sim::Simulation)
//! and its PLC logic behind an async-opcua server, with realtime, scaled and lockstep clocks,
//! None and Basic256Sha256/SignAndEncrypt endpoints, anonymous and user/password logins, and
//! faults on demand through [`PlantServer`].
//!
//! - [`config`]: the serve config file (plant, clock, network, endpoints, users, tag ids);
//! - [`tags`]: the tags, their types, access and identifiers;
//! - [`plant`]: the plant behind the server (no OPC UA types): tag values, faults, lockstep;
//! - `endpoint`: the async-opcua server instance (address space, callbacks, security).
//!
//! Invariants: every tag is served from the plant's state at the moment of the read, with the
//! plant time as source timestamp and `BadSensorFailure` when the instrument (or an injected
//! fault) says the reading is not good; in lockstep the plant advances only on a heartbeat
//! change, inside the Write that carries it; the plant keeps its state across a server stop
//! and restart (a restart is a communication fault, not a plant reset).

pub mod config;
mod endpoint;
pub mod plant;
pub mod tags;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::task::JoinHandle;

use crate::sim::{SimError, Simulation};

pub use config::{EndpointSecurity, ServeConfig, ServeConfigError, TimeMode};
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
}

/// A running plant server: the plant, its clock, and the OPC UA server in front of it (which
/// can be stopped and restarted while the plant keeps its state).
pub struct PlantServer {
    config: ServeConfig,
    plant: Arc<Mutex<PlantCore>>,
    address: SocketAddr,
    namespace_index: u16,
    running: Option<Running>,
    clock: Option<JoinHandle<()>>,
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

impl PlantServer {
    /// Builds the simulation of `config` (its warm-up runs here), starts its clock and serves it
    /// on `bind_address:port` (port 0: a free one, see [`PlantServer::port`]).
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
        let plant = Arc::new(Mutex::new(PlantCore::new(sim, config.time)));
        let mut server = PlantServer {
            config,
            plant,
            address,
            namespace_index: 0,
            running: None,
            clock: None,
        };
        server.serve_on(listener)?;
        server.clock = server.start_clock();
        Ok(server)
    }

    fn serve_on(&mut self, listener: tokio::net::TcpListener) -> Result<(), ServerError> {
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
        self.namespace_index = ns;
        let task = tokio::spawn(server.run_with(listener));
        self.running = Some(Running { handle, task });
        Ok(())
    }

    fn start_clock(&self) -> Option<JoinHandle<()>> {
        let factor = match self.config.time {
            TimeMode::Realtime => 1.0,
            TimeMode::Scaled { factor } => factor,
            TimeMode::Lockstep { .. } => return None,
        };
        let plant = self.plant.clone();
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

    /// The TCP port served.
    pub fn port(&self) -> u16 {
        self.address.port()
    }

    /// The endpoint URL, `opc.tcp://host_name:port/`.
    pub fn endpoint_url(&self) -> String {
        format!("opc.tcp://{}:{}/", self.config.host_name, self.port())
    }

    /// Index of the plant namespace.
    pub fn namespace_index(&self) -> u16 {
        self.namespace_index
    }

    /// The node id of `tag`, `ns=<index>;s=<identifier>`.
    pub fn node_id(&self, tag: Tag) -> String {
        format!(
            "ns={};s={}",
            self.namespace_index,
            self.config.tags.get(tag)
        )
    }

    /// The config served.
    pub fn config(&self) -> &ServeConfig {
        &self.config
    }

    /// Whether the OPC UA server is up (not stopped, not ended).
    pub fn is_serving(&self) -> bool {
        self.running.as_ref().is_some_and(|r| !r.task.is_finished())
    }

    /// Runs `f` on the plant under its lock (read the truth, step it, set sensor faults…).
    pub fn with_plant<R>(&self, f: impl FnOnce(&mut PlantCore) -> R) -> R {
        f(&mut endpoint::lock(&self.plant))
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

    /// Stops serving: closes every connection and the listener (the plant and its clock keep
    /// running). Returns the stack's error if it had ended with one.
    pub async fn stop(&mut self) -> Result<(), ServerError> {
        let Some(running) = self.running.take() else {
            return Ok(());
        };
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

    /// Serves again on the same port after [`PlantServer::stop`] (or stops first if running):
    /// clients see a dropped connection and a server that comes back with the same plant.
    pub async fn restart(&mut self) -> Result<(), ServerError> {
        self.stop().await?;
        let listener = bind(self.address).await?;
        self.serve_on(listener)
    }

    /// Waits until the OPC UA server ends by itself (an error of the stack) or `shutdown`
    /// completes, then stops everything.
    pub async fn serve_until(
        mut self,
        shutdown: impl std::future::Future<Output = ()>,
    ) -> Result<(), ServerError> {
        let ended = match self.running.as_mut() {
            Some(running) => {
                tokio::select! {
                    r = &mut running.task => Some(r),
                    () = shutdown => None,
                }
            }
            None => None,
        };
        if let Some(result) = ended {
            self.running = None;
            self.shutdown_clock();
            return match result {
                Ok(Ok(())) => Ok(()),
                Ok(Err(e)) => Err(ServerError::Stack(e)),
                Err(e) => Err(ServerError::Stack(format!("server task: {e}"))),
            };
        }
        self.shutdown().await
    }

    fn shutdown_clock(&mut self) {
        if let Some(clock) = self.clock.take() {
            clock.abort();
        }
    }

    /// Stops the server and the plant clock.
    pub async fn shutdown(mut self) -> Result<(), ServerError> {
        self.shutdown_clock();
        self.stop().await
    }
}

impl Drop for PlantServer {
    fn drop(&mut self) {
        if let Some(running) = &self.running {
            running.handle.cancel();
        }
        if let Some(clock) = &self.clock {
            clock.abort();
        }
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
        eprintln!(
            "sim-plant: serving {} ({} endpoint(s), time {:?}); tags:",
            server.endpoint_url(),
            server.config().endpoints.len(),
            server.config().time
        );
        for tag in Tag::ALL {
            eprintln!("  {:<28} {}", tag.key(), server.node_id(tag));
        }
        server.serve_until(shutdown_signal()).await
    })
}

/// Completes on SIGINT or SIGTERM (or never, if no handler can be installed).
async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

#[cfg(test)]
mod tests;

//! sim-plant: a physically grounded simulator of the IFAPA/UAL 80 m² open raceway
//! photobioreactor, as specified in `docs/raceway-model.md` (§ numbers below refer to it).
//!
//! The plant model knows nothing of the daemon: it takes actuator commands and weather, and gives
//! sensor readings. Every random process draws from its own seeded stream ([`rng`]), so two runs
//! with the same seed see the same weather, noise and events whatever the controller does.
//!
//! [`server`] puts the simulation behind an OPC UA server (`sim-plant serve`); it is the only
//! module that knows tokio or OPC UA.
#![forbid(unsafe_code)]

pub mod actuators;
pub mod assimilate;
pub mod bio;
pub mod calibrate;
pub mod chem;
pub mod clock;
pub mod config_file;
pub mod estimate;
pub mod exit;
pub mod gas;
pub mod identify;
pub mod model;
pub mod output;
pub mod params;
pub mod plc;
pub mod rng;
pub mod scenario;
pub mod sensors;
pub mod server;
pub mod sim;
pub mod summary;
pub mod targets;
pub mod thermal;
pub mod twin_day;
pub mod validation;
pub mod variants;
pub mod weather;

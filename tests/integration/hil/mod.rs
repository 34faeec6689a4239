//! Hardware-in-the-loop tests: the real sim-plant OPC UA server, in process, on 127.0.0.1 with
//! a free port, in lockstep; the daemon's OPC UA client and control step against it.

// A panicking unwrap is how a test reports failure (helpers included).
#![allow(clippy::unwrap_used)]

mod daemon;
mod daemon_faults;
mod daemon_field_faults;
mod daemon_kill;
mod daemon_sabotage;
mod faults;
mod foreign_plant;
mod full_disk;
mod parity;
mod plc_types;
mod python;
mod security;
pub(crate) mod support;

//! Integration tests of package phagent, in one binary (one link against libtorch).

mod agent;
mod cli;
mod hil;
mod libtorch;
mod store;

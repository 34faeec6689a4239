//! phagent: pH control of an open raceway photobioreactor by CO2 injection.
//!
//! The library holds everything the `phagent` binary does; `main.rs` only parses the command
//! line and maps errors to exit codes. See `ARCHITECTURE.md` for the codemap.

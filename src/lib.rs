//! phagent: pH control of an open raceway photobioreactor by CO2 injection, with a learned
//! controller that starts as a copy of the plant's PI and a PI fallback.
//!
//! Module map: [`control`] is the pure decision core (PI, activation, validity, limits, the
//! observation, the reward, the policy trait, the tick step); [`agent`] holds the learned
//! controller (networks, training, artifacts, inference, the gate) and depends on `control`;
//! [`field`] reads the plant and writes to it (the `FieldIo` trait, its OPC UA client, a scripted
//! `FakeField` for tests); [`daemon`] is `phagent run`, generic over its field;
//! [`dataset`] is the one transition file format training reads; [`closed_loop`] drives the
//! `sim-plant` simulation with any controller and computes the performance indices;
//! [`study`] is the evaluation: its protocol (splits), plant ensemble, cells and paired
//! report; [`training`] holds the `train` and
//! `finetune` commands (transition files → policy artifacts); [`historian`] records every tick
//! in SQLite and exports transitions and CSV; [`policy_store`] keeps every policy version with
//! the current pointer, promotion, rollback and the fallback past a corrupt version;
//! [`nightly`] is the nightly cycle (the last days' transitions → fine-tune → gate → promote or
//! reject) shared by the daemon and the study's `rl-ft` row; [`twin`] builds the gate's check
//! day on the plant's twin from the recorded ticks; [`day_report`] writes the report of one
//! plant day (`phagent report --day D`, and the daemon's after each night) from the historian
//! and the policy store; [`demo`] is `phagent demo`, the paper's pipeline end to end over OPC UA
//! on an in-process `sim-plant`;
//! [`output`] writes the commands' output files, never over one of their inputs; [`cli`] is
//! the command line and [`error`] the one error type its commands end with.

pub mod agent;
pub mod cli;
pub mod closed_loop;
pub mod control;
pub mod daemon;
pub mod dataset;
pub mod day_report;
pub mod demo;
pub mod error;
pub mod field;
pub mod historian;
pub mod nightly;
pub mod output;
pub mod policy_store;
pub mod study;
pub mod training;
pub mod twin;

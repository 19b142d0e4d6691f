//! ppybench: a terminal lab bench for the robust adaptive control of conjugated-polymer
//! (polypyrrole trilayer) actuators, after Fang, Tan and Alici.
//!
//! The pure core (physics, controllers, the simulated plant, the run loop) is the
//! `ppybench-core` crate, re-exported here under the same paths; this crate puts the edges
//! around it: the CLI, the TUI, logs, figures, the serial port. The layers and what may import
//! what: `docs/architecture.md`.

pub use ppybench_core::{config, control, model, numeric, signal, units};

pub mod commands;
pub mod experiment;
pub mod json;
pub mod outcome;
pub mod output;
pub mod plant;
pub mod report;
#[cfg(test)]
mod scratch;
pub mod session;
pub mod tui;

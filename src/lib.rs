//! ppybench: a terminal lab bench for the robust adaptive control of conjugated-polymer
//! (polypyrrole trilayer) actuators, after Fang, Tan and Alici.
//!
//! The core (`model`, `control`, `experiment::metrics`) is pure; plants, logs, figures and
//! the terminal sit at the edges. The layers and what may import what:
//! `docs/architecture.md`.

pub mod commands;
pub mod config;
pub mod control;
pub mod experiment;
pub mod model;
pub mod numeric;
pub mod outcome;
pub mod plant;
pub mod report;
pub mod session;
pub mod signal;
pub mod tui;
pub mod units;

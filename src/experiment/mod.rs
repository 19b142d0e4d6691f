//! Experiments: the core's profile, run loop, guard, metrics and summary (re-exported from
//! `ppybench_core::experiment`), and at the edge the logs, replay, setup and sweeps.

pub use ppybench_core::experiment::*;

pub mod export;
pub mod log;
pub mod replay;
pub mod setup;
pub mod sweep;

//! Plants: the core's (the `Plant` trait, the simulated trilayer, the flags; re-exported) and
//! the serial DAQ's port and emulator at the edge.

pub use ppybench_core::plant::*;

pub mod realtime;
pub mod serial;

//! The serial DAQ at the edge: the host driver (`SerialPlant`, on a real port) and, on Unix, a
//! device emulator on a pseudo-terminal (`emulator`); the protocol, the device model and the
//! latency statistics are the core's, re-exported here. The protocol is specified in
//! docs/protocol.md.

pub use ppybench_core::plant::serial::*;

pub mod calibration;
pub mod driver;
#[cfg(unix)]
pub mod emulator;
pub mod link;

pub use driver::{DeviceReport, LoopSetup, SerialConfig, SerialPlant, LOOP_ON_DEVICE};

//! The core of ppybench, the lab bench for the robust adaptive control of conjugated-polymer
//! (polypyrrole trilayer) actuators after Fang, Tan and Alici: the physics (`model`), the
//! controllers (`control`), the simulated trilayer and the serial protocol's device side
//! (`plant`), and the one run loop with its guard, metrics and summary (`experiment`).
//!
//! It depends on no terminal, file-format, serial-port or command-line crate: numbers in,
//! numbers out. The `ppybench` crate puts the edges around it (TUI, logs, figures, the
//! serial port, the CLI). The layers and what may import what: `docs/architecture.md`.

pub mod config;
pub mod control;
pub mod experiment;
pub mod model;
pub mod numeric;
pub mod plant;
pub mod signal;
pub mod units;

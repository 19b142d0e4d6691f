//! The end-to-end tests: the binary, the logs, the serial path, the TUI in buffers and in a
//! pseudo-terminal, property tests. One binary, so the suite links once (24 binaries each
//! linking parquet, plotters and ratatui took most of the test build); a test file is a module
//! here. `cargo test --release --test integration NAME` runs the tests whose path holds NAME.
#![allow(clippy::disallowed_macros)] // a test or bench prints to its own terminal

mod common;

// libtest starts the tests in the order of their names, one per thread as threads come free,
// and the suite mostly waits (pseudo-terminals, 1-kHz devices, real-time runs). The 60-s run
// under abuse, the longest wait, was started last and ended the suite 30-40 s after every
// other test: its module's name sorts it first.
mod abuse;
mod architecture;
mod batch_e2e;
mod cli_model;
mod cli_openloop;
mod compare_report;
mod device_loop;
mod drying;
mod exit_codes;
mod export;
mod log_csv;
mod log_zstd;
mod outputs;
mod profiles;
mod properties;
mod replay;
mod reproduction;
mod rerun;
mod robustness;
mod serial;
mod serial_batch;
mod serial_cal;
mod session;
mod sim_plant;
mod sweep;
mod sweep_resume;
mod tui_panes;
mod tui_pty;

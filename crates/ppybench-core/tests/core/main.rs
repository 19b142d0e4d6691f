//! The core's own tests, in one binary (one link instead of one per file): the controllers and
//! identification on plants simulated here, the metrics e_a and e_m, and the paper's numbers.
//! `cargo test -p ppybench-core` runs them without building the front ends.
#![allow(clippy::disallowed_macros)] // a test or bench prints to its own terminal

mod controllers;
mod firmware_vectors;
mod metrics;
mod model_paper;

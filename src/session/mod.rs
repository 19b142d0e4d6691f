//! A run and its screens: the [`feed`] the control loop publishes into, which the screen of the
//! starting terminal reads directly.
//!
//! What front ends share about watching a run lives here, below `tui` and `commands` (see
//! `docs/architecture.md`): this module imports the core and `outcome`, never a front end.

pub mod feed;

//! A run and its screens: the [`feed`] the control loop publishes into, which the screen of the
//! starting terminal reads directly; the [`server`] every run (TUI or batch) starts, which
//! serves that feed on a Unix-domain socket in this user's runtime directory ([`dir`]) in the
//! format of [`wire`]; and the [`client`] side, with which `ppybench ls`, `stop` and `attach`
//! find a run, stop it or watch it from any terminal of the same user.
//!
//! What front ends share about watching a run lives here, below `tui` and `commands` (see
//! `docs/architecture.md`): this module imports the core, never a front end.

pub mod client;
pub mod dir;
pub mod feed;
pub mod server;
pub mod wire;

//! The experiment's core: the profile, the one run loop (`runner`), the voltage guard, the
//! per-sample accounting (`tally`), metrics, summary, stop handling, pacing and the logged
//! record. Logs, replay, setup and sweeps are at the edge (`ppybench::experiment`).

pub mod drying;
pub mod guard;
pub mod info;
pub mod keys;
pub mod metrics;
pub mod onboard;
pub mod pacer;
pub mod profile;
pub mod record;
pub mod runner;
pub mod stop;
pub mod summary;
pub mod tally;

pub use profile::Profile;

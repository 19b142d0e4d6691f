//! Experiments: profiles, reference signals, the runner loop, metrics and logs.

pub mod guard;
pub mod log;
pub mod metrics;
pub mod pacer;
pub mod profile;
pub mod replay;
pub mod runner;
pub mod setup;
pub mod stop;
pub mod summary;
pub mod sweep;
pub mod tally;

pub use profile::Profile;

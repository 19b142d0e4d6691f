//! Experiments: profiles, reference signals, the runner loop, metrics and logs.

pub mod log;
pub mod metrics;
pub mod profile;
pub mod signal;

pub use profile::Profile;
pub mod guard;
pub mod pacer;
pub mod summary;

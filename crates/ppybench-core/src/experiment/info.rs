//! What a run is, in facts that do not change while it runs: a leaf, so the loop (`runner`),
//! its accounting (`tally`) and every front end can name it without naming each other.

use std::path::PathBuf;

/// Static facts about a run, for headers, status lines and summaries.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub profile: String,
    pub controller: String,
    pub plant: String,
    pub seed: u64,
    pub h: f64,
    pub duration_s: f64,
    pub v_limit: f64,
    pub v_warn: f64,
    pub theta_bounds: (f64, f64),
    pub log_path: Option<PathBuf>,
    /// The metrics' window T and checkpoint spacing, s.
    pub metric_window_s: f64,
    pub checkpoint_every_s: f64,
}

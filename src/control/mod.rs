//! Controllers: the robust self-tuning regulator and the paper's two baselines.
//! Pure: numbers in, numbers out; the runner owns time, limits and I/O.

/// What a controller is given each sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInput {
    /// Reference r(t), mm.
    pub r: f64,
    /// Desired output y_m = G_m r, mm (computed by the runner).
    pub ym: f64,
    /// Filtered measured output y, mm.
    pub y: f64,
    /// Sample step, s.
    pub h: f64,
    /// The voltage actually applied over the last step (after every limit), V.
    pub v_applied: f64,
}

/// What the TUI and the log show of a controller's internal estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// θ̂ = (â1, â2, b̂1, b̂2) of model (24), mm-based units.
    pub theta: [f64; 4],
    /// trace(P) of the estimator (0 for fixed controllers).
    pub trace_p: f64,
}

pub trait Controller: Send {
    /// `adaptive`, `pid` or `fixed-mf`.
    fn name(&self) -> &'static str;

    /// One line describing the controller and its settings, for log headers.
    fn describe(&self) -> String;

    /// The voltage requested for the next step, V.
    fn update(&mut self, input: &ControlInput) -> f64;

    /// The model the controller currently uses, if it has one.
    fn estimate(&self) -> Option<Estimate>;
}
pub mod excitation;

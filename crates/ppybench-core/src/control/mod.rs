//! Controllers: the robust self-tuning regulator and the paper's two baselines.
//! Pure: numbers in, numbers out; the runner owns time, limits and I/O.

pub mod adaptive;
pub mod estimator;
pub mod excitation;
pub mod filters;
pub mod fixed_mf;
pub mod identify;
pub mod on_device;
pub mod pid;

use anyhow::{bail, Result};
use nalgebra::Complex;

use serde::{Deserialize, Serialize};

use crate::config::{in_range, Invalid};
use crate::model::SecondOrder;
use estimator::EstimatorConfig;
use fixed_mf::FixedMfConfig;
use identify::IdentifyConfig;
use pid::PidConfig;

pub use adaptive::Adaptive;
pub use fixed_mf::FixedMf;
pub use on_device::OnDevice;
pub use pid::Pid;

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
    /// The estimator's bound on P acts at this sample ([`crate::plant::flags::P_BOUND`]).
    pub p_bound: bool,
}

impl Estimate {
    /// θ̂ as the model (24).
    pub fn model(&self) -> SecondOrder {
        SecondOrder::from_theta(self.theta)
    }

    /// Poles of the estimated (24), rad/s.
    pub fn poles(&self) -> [Complex<f64>; 2] {
        self.model().poles()
    }

    /// Zero −b̂2/b̂1 of the estimated (24), rad/s.
    pub fn zero(&self) -> f64 {
        self.model().zero()
    }

    /// Static gain b̂2/â2, mm/V.
    pub fn static_gain(&self) -> f64 {
        self.model().static_gain()
    }
}

pub trait Controller: std::any::Any + Send {
    /// `adaptive`, `pid` or `fixed-mf`.
    fn name(&self) -> &'static str;

    /// One line describing the controller and its settings, for log headers.
    fn describe(&self) -> String;

    /// The voltage requested for the next step, V.
    fn update(&mut self, input: &ControlInput) -> f64;

    /// The model the controller currently uses, if it has one.
    fn estimate(&self) -> Option<Estimate>;

    /// What the device did at this sample, before `update`, when the loop runs on the device
    /// (`plant::Plant::device_step`); only [`OnDevice`] uses it.
    #[inline(always)]
    fn device_step(&mut self, _step: &crate::plant::DeviceStep) {}
}

/// A built controller by its kind. The runner matches on it to inline the paper's three
/// controllers and the open-loop excitation into its loop; any other runs through the same
/// loop by dynamic dispatch.
pub enum BuiltController {
    Adaptive(Box<Adaptive>),
    Pid(Box<Pid>),
    FixedMf(Box<FixedMf>),
    Excitation(Box<excitation::Excitation>),
    /// The loop runs on the device: the runner takes its steps from the plant.
    OnDevice(Box<OnDevice>),
    Other(Box<dyn Controller>),
}

impl BuiltController {
    pub fn as_dyn(&self) -> &dyn Controller {
        match self {
            BuiltController::Adaptive(c) => &**c,
            BuiltController::Pid(c) => &**c,
            BuiltController::FixedMf(c) => &**c,
            BuiltController::Excitation(c) => &**c,
            BuiltController::OnDevice(c) => &**c,
            BuiltController::Other(c) => &**c,
        }
    }

    pub fn as_dyn_mut(&mut self) -> &mut dyn Controller {
        match self {
            BuiltController::Adaptive(c) => &mut **c,
            BuiltController::Pid(c) => &mut **c,
            BuiltController::FixedMf(c) => &mut **c,
            BuiltController::Excitation(c) => &mut **c,
            BuiltController::OnDevice(c) => &mut **c,
            BuiltController::Other(c) => &mut **c,
        }
    }

    /// Whether this is the adaptive controller, on the host or on the device (the drying
    /// observer reads its θ̂).
    pub fn is_adaptive(&self) -> bool {
        match self {
            BuiltController::Adaptive(_) => true,
            BuiltController::OnDevice(c) => c.kind() == ControllerKind::Adaptive,
            _ => false,
        }
    }

    /// This controller's loop on the device instead (`controller.location = "device"`).
    pub fn on_device(self, kind: ControllerKind) -> BuiltController {
        let host = self.into_dyn();
        BuiltController::OnDevice(Box::new(OnDevice::new(kind, &*host)))
    }

    pub fn into_dyn(self) -> Box<dyn Controller> {
        match self {
            BuiltController::Adaptive(c) => c,
            BuiltController::Pid(c) => c,
            BuiltController::FixedMf(c) => c,
            BuiltController::Excitation(c) => c,
            BuiltController::OnDevice(c) => c,
            BuiltController::Other(c) => c,
        }
    }
}

/// The controller a profile asks for. `v_limit` is the runner's guard (V), h the step (s).
/// `fixed_theta` is θ = (a1, a2, b1, b2) for `fixed-mf` (from an identification; required
/// there, ignored by the other kinds).
pub fn build(
    cfg: &ControllerConfig,
    v_limit: f64,
    h: f64,
    fixed_theta: Option<[f64; 4]>,
) -> Result<BuiltController> {
    build_with_output_filter(cfg, v_limit, h, fixed_theta, None)
}

/// As [`build`], for a y that reaches the controller through a first-order low-pass at
/// `output_filter_hz` (the runner's, `experiment.output_filter_hz`): the adaptive estimator
/// then filters V the same way and identifies the plant rather than plant × filter.
pub fn build_with_output_filter(
    cfg: &ControllerConfig,
    v_limit: f64,
    h: f64,
    fixed_theta: Option<[f64; 4]>,
    output_filter_hz: Option<f64>,
) -> Result<BuiltController> {
    if let Some(hz) = output_filter_hz {
        if !(hz.is_finite() && hz > 0.0 && hz < 0.5 / h) {
            bail!(
                "controller: output filter corner must be within 0…{} Hz (got {})",
                0.5 / h,
                crate::config::short(hz)
            );
        }
    }
    if !(h.is_finite() && h > 0.0) {
        bail!("controller: step h must be a finite number > 0 s (got {h})");
    }
    if !(v_limit.is_finite() && v_limit > 0.0) {
        bail!("controller: v_limit must be a finite number > 0 V (got {v_limit})");
    }
    Ok(match cfg.kind {
        ControllerKind::Adaptive => BuiltController::Adaptive(Box::new(
            Adaptive::with_output_filter(cfg, h, output_filter_hz),
        )),
        ControllerKind::Pid => BuiltController::Pid(Box::new(Pid::new(&cfg.pid, v_limit, h))),
        ControllerKind::FixedMf => {
            let Some(theta) = fixed_theta else {
                bail!(
                    "controller fixed-mf needs an identified θ (a theta file, or identify first)"
                );
            };
            BuiltController::FixedMf(Box::new(FixedMf::new(&cfg.reference_model, theta)?))
        }
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    Adaptive,
    Pid,
    FixedMf,
}

impl ControllerKind {
    /// Every controller, in the order front ends list them (`--controller`, `sweep
    /// --controllers`, `compare`, the profile key `controller.kind`): a new one is added here
    /// and in [`ControllerKind::as_str`], and every front end takes it.
    pub const ALL: [ControllerKind; 3] = [
        ControllerKind::Adaptive,
        ControllerKind::Pid,
        ControllerKind::FixedMf,
    ];

    /// Its name in profiles, on the command line and in logs (the serde name too).
    pub const fn as_str(&self) -> &'static str {
        match self {
            ControllerKind::Adaptive => "adaptive",
            ControllerKind::Pid => "pid",
            ControllerKind::FixedMf => "fixed-mf",
        }
    }

    /// The names of [`ControllerKind::ALL`] joined by `, ` (for errors and help).
    pub fn names() -> String {
        Self::ALL.map(|k| k.as_str()).join(", ")
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A controller name that is not one of [`ControllerKind::ALL`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownController(pub String);

impl std::fmt::Display for UnknownController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unknown controller '{}'; expected one of {}",
            self.0,
            ControllerKind::names()
        )
    }
}

impl std::error::Error for UnknownController {}

impl std::str::FromStr for ControllerKind {
    type Err = UnknownController;

    fn from_str(s: &str) -> Result<Self, UnknownController> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownController(s.to_string()))
    }
}

/// The allowed values of `controller.kind` as the key table writes them (markdown):
/// `` `"adaptive"`, `"pid"` or `"fixed-mf"` ``, made from [`ControllerKind::ALL`].
pub const KIND_RANGE: &str = match std::str::from_utf8(&KIND_RANGE_BYTES) {
    Ok(s) => s,
    Err(_) => panic!("controller names are UTF-8"),
};

const KIND_RANGE_BYTES: [u8; kind_range(&mut [])] = {
    let mut out = [0u8; kind_range(&mut [])];
    kind_range(&mut out);
    out
};

/// Writes the range text into `out` when it has room (a first call with no room gives the
/// length): each name as `` `"name"` ``, separated by `, ` and the last by ` or `.
const fn kind_range(out: &mut [u8]) -> usize {
    const fn put(out: &mut [u8], mut pos: usize, text: &[u8]) -> usize {
        let mut i = 0;
        while i < text.len() {
            if pos < out.len() {
                out[pos] = text[i];
            }
            pos += 1;
            i += 1;
        }
        pos
    }
    let all = ControllerKind::ALL;
    let mut pos = 0;
    let mut i = 0;
    while i < all.len() {
        if i > 0 {
            let sep: &[u8] = if i + 1 == all.len() { b" or " } else { b", " };
            pos = put(out, pos, sep);
        }
        pos = put(out, pos, b"`\"");
        pos = put(out, pos, all[i].as_str().as_bytes());
        pos = put(out, pos, b"\"`");
        i += 1;
    }
    pos
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    /// Where the loop runs: `host` (ppybench computes every command) or `device` (the DAQ's
    /// firmware runs it, docs/protocol.md §14; needs `plant.kind = "serial"`).
    #[serde(skip_serializing_if = "ControllerLocation::is_host")]
    pub location: ControllerLocation,
    /// Device loop: the device drives 0 V and ends the loop after this long without a frame
    /// from the host, s, 1 … 3600 (protocol §14.2 index 5).
    #[serde(skip_serializing_if = "is_default_link_loss")]
    pub link_loss_s: f64,
    pub reference_model: ReferenceModelConfig,
    pub estimator: EstimatorConfig,
    pub pid: PidConfig,
    pub fixed_mf: FixedMfConfig,
    pub identify: IdentifyConfig,
}

/// Where the control loop runs (`controller.location`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerLocation {
    /// ppybench computes every command and answers each sample (protocol v1).
    #[default]
    Host,
    /// The DAQ runs the loop itself and streams its telemetry (protocol §14, LOOP).
    Device,
}

impl ControllerLocation {
    pub fn is_host(&self) -> bool {
        *self == ControllerLocation::Host
    }

    pub const fn as_str(&self) -> &'static str {
        match self {
            ControllerLocation::Host => "host",
            ControllerLocation::Device => "device",
        }
    }
}

/// Default of `controller.link_loss_s`: a minute. Long enough for a host to be restarted or
/// a cable replugged without losing the experiment (the ring covers the first seconds of it,
/// a reattached host reads why and what is left), short enough that an actuator left alone
/// by a host that is gone for good is not driven for long unwatched (no drying observer, no
/// forecast stop on the device).
pub const DEFAULT_LINK_LOSS_S: f64 = 60.0;

// Left out of the resolved profile at its default, so that logs of host-loop runs read as
// before.
fn is_default_link_loss(x: &f64) -> bool {
    *x == DEFAULT_LINK_LOSS_S
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            kind: ControllerKind::Adaptive,
            location: ControllerLocation::Host,
            link_loss_s: DEFAULT_LINK_LOSS_S,
            reference_model: ReferenceModelConfig::default(),
            estimator: EstimatorConfig::default(),
            pid: PidConfig::default(),
            fixed_mf: FixedMfConfig::default(),
            identify: IdentifyConfig::default(),
        }
    }
}

impl ControllerConfig {
    /// Every subsection's checks; fields are named below `controller`'s subsections
    /// (`estimator.beta`, `pid.kp`).
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("link_loss_s", self.link_loss_s, 1.0, 3600.0, "s")?;
        self.reference_model
            .validate()
            .map_err(|e| e.within("reference_model"))?;
        self.estimator
            .validate()
            .map_err(|e| e.within("estimator"))?;
        self.pid.validate().map_err(|e| e.within("pid"))?;
        self.identify.validate().map_err(|e| e.within("identify"))
    }
}

/// G_m(s) = (b1m s + b2m)/(s² + a1m s + a2m), eq. (29). Output in mm per mm of reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReferenceModelConfig {
    /// 1/s, 0 … 1000.
    pub b1m: f64,
    /// 1/s², 1e-4 … 1e6.
    pub b2m: f64,
    /// 1/s, 0.01 … 1000.
    pub a1m: f64,
    /// 1/s², 1e-4 … 1e6.
    pub a2m: f64,
}

impl Default for ReferenceModelConfig {
    fn default() -> Self {
        ReferenceModelConfig {
            b1m: 1.0,
            b2m: 1.5,
            a1m: 4.0,
            a2m: 4.0,
        }
    }
}

impl ReferenceModelConfig {
    /// A stable G_m with a positive static gain: a1m, a2m, b2m > 0, b1m ≥ 0, each within its
    /// range (poles and zero from 1e-7 to 1e6 rad/s, well inside what law (30) keeps finite).
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("a1m", self.a1m, 0.01, 1000.0, "1/s")?;
        in_range("a2m", self.a2m, 1e-4, 1e6, "1/s²")?;
        in_range("b2m", self.b2m, 1e-4, 1e6, "1/s²")?;
        in_range("b1m", self.b1m, 0.0, 1000.0, "1/s")
    }
}

//! The drying observer: the actuator's physical state, live. From the logged θ̂ of the
//! adaptive controller, about once a second of plant time: D̂ and Ĉ_m by the inversion of
//! [`crate::model::inversion`], gated by its residual, smoothed, their trend over a window
//! (exponential or linear, whichever fits better), and the forecast time until the peak |V|
//! the present reference needs reaches `guard.v_warn`, with an uncertainty band.
//!
//! It is fed from the record as the log holds it ([`DryingObserver::update`], called by the
//! [`crate::experiment::tally::Tally`] the run and replay share), so a replay of a log gives
//! the same figures as the run. Derivation, assumptions and measurements: `docs/observer.md`.

use std::collections::VecDeque;
use std::fmt;

use nalgebra::Complex;
use serde::de::{self, Unexpected, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config::{in_range, Invalid};
use crate::control::ReferenceModelConfig;
use crate::experiment::record::format::round_sig_like_log;
use crate::experiment::record::{Record, EST_SIG_DIGITS};
use crate::model::inversion::{invert, play_factors, spectrum, Inverted, Method};
use crate::model::{full_tf, Actuator};
use crate::signal::Signal;
use crate::units::{format_duration, DurationStyle};

type C64 = Complex<f64>;

/// How θ̂ is turned into D̂ and Ĉ_m (`observer.method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InversionMethod {
    /// Eq. (16)'s response fitted to θ̂'s at the reference's frequencies (the default).
    Band,
    /// θ̂ matched coefficient by coefficient to the (18) → (24) reduction.
    Coefficients,
}

/// Whether R is fitted with D and C_m (`observer.fit_r`): `"auto"` (the default) where the
/// reference has two sines or more, `true` always (the observer is unavailable on one sine),
/// `false` never. Written `"auto"`, `true` or `false` (the text `"true"` as `--set` gives it,
/// too).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitR {
    Auto,
    Always,
    Never,
}

impl Serialize for FitR {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            FitR::Auto => s.serialize_str("auto"),
            FitR::Always => s.serialize_bool(true),
            FitR::Never => s.serialize_bool(false),
        }
    }
}

impl<'de> Deserialize<'de> for FitR {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<FitR, D::Error> {
        struct Choice;
        impl Visitor<'_> for Choice {
            type Value = FitR;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("\"auto\", true or false")
            }
            fn visit_bool<E: de::Error>(self, b: bool) -> Result<FitR, E> {
                Ok(if b { FitR::Always } else { FitR::Never })
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<FitR, E> {
                match v {
                    "auto" => Ok(FitR::Auto),
                    "true" => Ok(FitR::Always),
                    "false" => Ok(FitR::Never),
                    _ => Err(E::invalid_value(Unexpected::Str(v), &self)),
                }
            }
        }
        d.deserialize_any(Choice)
    }
}

/// The drying observer's profile section, `[observer]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverConfig {
    /// Run the observer (it runs only with the adaptive controller, whose θ̂ it reads).
    pub enabled: bool,
    /// `band` or `coefficients` (see `docs/observer.md`).
    pub method: InversionMethod,
    /// Fit R too: `"auto"` where the reference has two sines or more (a trilayer's R changes
    /// as it dries, and a fixed R reads that change as D and C_m), `true` always (needs two
    /// sines), `false` never (R stays the actuator's).
    pub fit_r: FitR,
    /// Plant time between two inversions, s, 0.01 … 3600.
    pub update_every_s: f64,
    /// θ̂ is ignored before this plant time, while the estimator leaves its θ0, s, 0 … 1e6.
    pub settle_s: f64,
    /// Time constant of the smoothing of ln D̂ and ln Ĉ_m, s, 0 … 1e5 (0 = none).
    pub smoothing_s: f64,
    /// An inversion whose relative residual exceeds this is ignored, 1e-6 … 1.
    pub max_residual: f64,
    /// The trend is fitted over this much of the latest plant time, s, 60 … 1e6 (a forecast
    /// needs ten trend points over 300 s or half the window).
    pub trend_window_s: f64,
    /// Width of the forecast's band, in standard deviations of the trend, 0.5 … 10.
    pub band_sigmas: f64,
    /// The inversion's systematic relative error on D̂ and Ĉ_m, added to the band, 0 … 0.5
    /// (measured within 2 % on batch one and two: `docs/observer.md`).
    pub systematic: f64,
    /// The forecast looks this far ahead, s, 60 … 1e7.
    pub forecast_max_s: f64,
    /// A forecast under this is shown as a warning (red), s, 0 … 1e7.
    pub warn_horizon_s: f64,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        ObserverConfig {
            enabled: true,
            method: InversionMethod::Band,
            fit_r: FitR::Auto,
            update_every_s: 1.0,
            // The estimator's slowest direction settles within a few minutes (p0 = 1e4).
            settle_s: 300.0,
            smoothing_s: 60.0,
            max_residual: 0.05,
            trend_window_s: 3600.0,
            band_sigmas: 3.0,
            systematic: 0.02,
            forecast_max_s: 86_400.0,
            warn_horizon_s: 1800.0,
        }
    }
}

impl ObserverConfig {
    /// Every value in range; fields named within the section (`update_every_s`).
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("update_every_s", self.update_every_s, 0.01, 3600.0, "s")?;
        in_range("settle_s", self.settle_s, 0.0, 1e6, "s")?;
        in_range("smoothing_s", self.smoothing_s, 0.0, 1e5, "s")?;
        in_range("max_residual", self.max_residual, 1e-6, 1.0, "")?;
        in_range("trend_window_s", self.trend_window_s, 60.0, 1e6, "s")?;
        in_range("band_sigmas", self.band_sigmas, 0.5, 10.0, "")?;
        in_range("systematic", self.systematic, 0.0, 0.5, "")?;
        in_range("forecast_max_s", self.forecast_max_s, 60.0, 1e7, "s")?;
        in_range("warn_horizon_s", self.warn_horizon_s, 0.0, 1e7, "s")
    }
}

/// Whether the observer has figures, and why not.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DryingStatus {
    /// No figures at all in this run (the reason, for the screen and the summary).
    Unavailable(&'static str),
    /// Waiting for the estimator to settle or for the first trustworthy θ̂.
    Settling,
    /// D̂ and Ĉ_m are known; the trend and forecast once the window holds enough points.
    Tracking,
    /// θ̂ cannot be read as the actuator now (the reason): the last good D̂ and Ĉ_m are held
    /// (NaN when there were none), and neither the trend nor the forecast takes anything in.
    Held(HoldReason),
}

/// Why θ̂ cannot be inverted at the moment (see `docs/observer.md`, "When it cannot see").
/// Each holds the figures while its cause lasts and for [`HOLD_MEMORIES`] memories of the
/// estimator (1/β each) after, until the estimate has forgotten the stretch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldReason {
    /// The guard clipped the command (or the plant clamped it): the loop is saturated, the
    /// actuator no longer follows the reference model, and θ̂ is fitted to a clipped input.
    Saturated,
    /// The estimator's bound on P acted in a direction the inversion reads: the prior, not
    /// the data, holds θ̂ there.
    Bound,
    /// The directions of θ̂ the reference excites are held mostly by the estimator's prior
    /// (their share of tr P is over half the prior's level): too little excitation.
    Excitation,
}

impl HoldReason {
    /// Every reason, in the order of their status codes.
    pub const ALL: [HoldReason; 3] = [
        HoldReason::Saturated,
        HoldReason::Bound,
        HoldReason::Excitation,
    ];

    /// The reason in the status (`held: …`).
    pub fn text(self) -> &'static str {
        match self {
            HoldReason::Saturated => "held: the loop saturates (the guard clips V)",
            HoldReason::Bound => "held: the estimator's bound on P acts (too little excitation)",
            HoldReason::Excitation => "held: too little excitation at the reference's frequencies",
        }
    }

    /// A few words for a narrow screen.
    pub fn short(self) -> &'static str {
        match self {
            HoldReason::Saturated => "saturated",
            HoldReason::Bound => "P bound",
            HoldReason::Excitation => "weak excitation",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// The first status code of [`DryingStatus::Held`] on the session wire (16 + the reason's
/// index; a screen from before reads an unknown code as `unavailable`).
const HELD_CODE: u8 = 16;

/// The reasons an observer gives for having no figures (numbered by [`DryingStatus::code`]).
const UNAVAILABLE: [&str; 4] = [
    "unavailable: observer off",
    "unavailable: no online estimate",
    "unavailable: no sine in the reference",
    "unavailable: fit_r needs two sines",
];

impl DryingStatus {
    /// A small number for the session wire: 0 settling, 1 tracking, 2 + i the i-th reason
    /// of unavailability, 16 + i the i-th reason for holding.
    pub fn code(&self) -> u8 {
        match self {
            DryingStatus::Settling => 0,
            DryingStatus::Tracking => 1,
            DryingStatus::Held(why) => HELD_CODE + why.index() as u8,
            DryingStatus::Unavailable(why) => UNAVAILABLE
                .iter()
                .position(|u| u == why)
                .map_or(u8::MAX, |i| 2 + i as u8),
        }
    }

    /// The status of [`DryingStatus::code`] (an unknown code: a plain `unavailable`).
    pub fn from_code(code: u8) -> DryingStatus {
        match code {
            0 => DryingStatus::Settling,
            1 => DryingStatus::Tracking,
            c if c >= HELD_CODE && usize::from(c - HELD_CODE) < HoldReason::ALL.len() => {
                DryingStatus::Held(HoldReason::ALL[usize::from(c - HELD_CODE)])
            }
            c => DryingStatus::Unavailable(
                UNAVAILABLE
                    .get(usize::from(c).wrapping_sub(2))
                    .copied()
                    .unwrap_or("unavailable"),
            ),
        }
    }

    pub fn text(&self) -> &'static str {
        match self {
            DryingStatus::Unavailable(why) => why,
            DryingStatus::Settling => "settling",
            DryingStatus::Tracking => "tracking",
            DryingStatus::Held(why) => why.text(),
        }
    }

    /// True while the figures are held (see [`HoldReason`]).
    pub fn is_held(&self) -> bool {
        matches!(self, DryingStatus::Held(_))
    }
}

/// What a screen shows of the observer: its state and the profile's warning horizon
/// (`observer.warn_horizon_s`: a forecast whose early edge is nearer is shown in red).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DryingGlance {
    pub state: DryingState,
    pub warn_horizon_s: f64,
}

/// Which law the trend of a parameter follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrendLaw {
    Exponential,
    Linear,
}

/// When the reference will need more than v_warn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Forecast {
    /// Not yet: the trend window holds too few points.
    Unknown,
    /// Not within `forecast_max_s` along the trend (the value: that horizon, s).
    Beyond(f64),
    /// In `in_s` seconds from now, between `early_s` and `late_s` (the band; `late_s` is
    /// infinite when the slow edge of the band does not cross within the horizon).
    In {
        in_s: f64,
        early_s: f64,
        late_s: f64,
    },
    /// The loop saturates: the reference already needs more than the guard lets through,
    /// and no forecast is fitted to the clipped stretch.
    Saturated,
}

impl Forecast {
    /// The same forecast `dt` s after it was made: the moments it names stay where they were
    /// (a forecast of 2 h made a minute ago says 1 h 59 min now).
    fn aged(self, dt: f64) -> Forecast {
        match self {
            Forecast::In {
                in_s,
                early_s,
                late_s,
            } => Forecast::In {
                in_s: (in_s - dt).max(0.0),
                early_s: (early_s - dt).max(0.0),
                late_s: (late_s - dt).max(0.0),
            },
            other => other,
        }
    }
}

/// What the observer says at one moment. NaN where a figure is not known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DryingState {
    /// Plant time of the last update, s.
    pub t_s: f64,
    pub status: DryingStatus,
    /// Smoothed D̂ (m²/s), Ĉ_m (m/C) and R̂ (Ω), and each over the profile's value.
    pub d: f64,
    pub cm: f64,
    pub r: f64,
    pub d_ratio: f64,
    pub cm_ratio: f64,
    /// The residual of the last inversion (relative; NaN before the first).
    pub residual: f64,
    /// Inversions used and ignored (residual, pinned θ̂, no answer), and updates held.
    pub accepted: u64,
    pub rejected: u64,
    pub held: u64,
    /// Plant time the present hold began, s (NaN when not held).
    pub held_since_s: f64,
    /// Rates of change from the trend, per hour (d ln D/dt·3600: −0.4 = falling 40 %/h).
    pub d_rate_per_h: f64,
    pub cm_rate_per_h: f64,
    pub d_law: Option<TrendLaw>,
    pub cm_law: Option<TrendLaw>,
    /// The peak |V| the reference needs at the present D̂, Ĉ_m, V.
    pub v_needed: f64,
    pub forecast: Forecast,
    /// The true D(t)/D0 and C_m(t)/C_m0 where the plant knows them (the simulated trilayer).
    pub true_d_ratio: f64,
    pub true_cm_ratio: f64,
}

impl DryingState {
    /// A state with this status and no figures (NaN) yet.
    pub fn new(status: DryingStatus) -> DryingState {
        DryingState {
            t_s: 0.0,
            status,
            d: f64::NAN,
            cm: f64::NAN,
            r: f64::NAN,
            d_ratio: f64::NAN,
            cm_ratio: f64::NAN,
            residual: f64::NAN,
            accepted: 0,
            rejected: 0,
            held: 0,
            held_since_s: f64::NAN,
            d_rate_per_h: f64::NAN,
            cm_rate_per_h: f64::NAN,
            d_law: None,
            cm_law: None,
            v_needed: f64::NAN,
            forecast: Forecast::Unknown,
            true_d_ratio: f64::NAN,
            true_cm_ratio: f64::NAN,
        }
    }

    /// The forecast in words: `1.5 V in 2 h 14 min ± 12 min`, a lopsided band as
    /// `1.5 V in 3 h 40 min (2 h 5 min to 3 h 52 min)`, `1.5 V needed now`,
    /// `1.5 V not within 24 h`.
    pub fn forecast_text(&self, v_warn: f64) -> String {
        match self.forecast {
            Forecast::Unknown => format!("{v_warn} V: forecast not yet"),
            Forecast::Saturated => format!("{v_warn} V passed: the loop saturates"),
            Forecast::Beyond(s) => format!(
                "{v_warn} V not within {}",
                format_duration(s, DurationStyle::Words)
            ),
            Forecast::In { in_s, .. } if in_s <= 0.0 => format!("{v_warn} V needed now"),
            Forecast::In {
                in_s,
                early_s,
                late_s,
            } => {
                let (before, after) = (in_s - early_s, late_s - in_s);
                // Within a minute or a factor 1.5 of each other: one ± says it.
                let even =
                    (before - after).abs() <= 60.0 || before.max(after) <= 1.5 * before.min(after);
                if late_s.is_finite() && even {
                    format!(
                        "{v_warn} V in {} ± {}",
                        format_duration(in_s, DurationStyle::Words),
                        format_duration(before.max(after), DurationStyle::Words)
                    )
                } else if late_s.is_finite() {
                    format!(
                        "{v_warn} V in {} ({} to {})",
                        format_duration(in_s, DurationStyle::Words),
                        format_duration(early_s, DurationStyle::Words),
                        format_duration(late_s, DurationStyle::Words)
                    )
                } else {
                    format!(
                        "{v_warn} V in {} (from {})",
                        format_duration(in_s, DurationStyle::Words),
                        format_duration(early_s, DurationStyle::Words)
                    )
                }
            }
        }
    }

    /// True when the forecast's early edge is under `horizon_s` from now (a warning).
    pub fn warns(&self, horizon_s: f64) -> bool {
        self.early_s().is_some_and(|e| e < horizon_s)
    }

    /// Seconds until the forecast crossing's early edge, if one is forecast (0 once the
    /// loop saturates: the level is passed).
    pub fn early_s(&self) -> Option<f64> {
        match self.forecast {
            Forecast::In { early_s, .. } => Some(early_s),
            Forecast::Saturated => Some(0.0),
            _ => None,
        }
    }
}

/// A least-squares line y = a + b·(t − t̄) over the trend window, with what its prediction
/// uncertainty needs.
#[derive(Debug, Clone, Copy)]
struct Line {
    t_mean: f64,
    a: f64,
    b: f64,
    /// Residual variance per point, inflated for the points' correlation.
    s2: f64,
    n: f64,
    sxx: f64,
}

impl Line {
    fn fit(
        points: &VecDeque<TrendPoint>,
        value: impl Fn(&TrendPoint) -> f64,
        inflate: f64,
    ) -> Line {
        let n = points.len() as f64;
        let t_mean = points.iter().map(|p| p[0]).sum::<f64>() / n;
        let y_mean = points.iter().map(&value).sum::<f64>() / n;
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for p in points {
            let dt = p[0] - t_mean;
            sxx += dt * dt;
            sxy += dt * (value(p) - y_mean);
        }
        let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        let rss: f64 = points
            .iter()
            .map(|p| (value(p) - y_mean - b * (p[0] - t_mean)).powi(2))
            .sum();
        Line {
            t_mean,
            a: y_mean,
            b,
            s2: inflate * rss / (n - 2.0).max(1.0),
            n,
            sxx,
        }
    }

    fn at(&self, t: f64) -> f64 {
        self.a + self.b * (t - self.t_mean)
    }

    /// Standard deviation of the fitted line at t.
    fn sd(&self, t: f64) -> f64 {
        let dt = t - self.t_mean;
        (self.s2
            * (1.0 / self.n
                + if self.sxx > 0.0 {
                    dt * dt / self.sxx
                } else {
                    0.0
                }))
        .sqrt()
    }
}

/// The trend of one parameter: a line in ln x (exponential law) or in x (linear law).
#[derive(Debug, Clone, Copy)]
struct Trend {
    law: TrendLaw,
    line: Line,
}

/// The other law stays in the forecast's band until the trend window is full and its squared
/// error is this many times the better one's. Over a short trend a line and an exponential
/// fit a drying actuator alike — and the estimator's settling can make the line fit better
/// by far (batch two from 0.18 h to 0.5 h: the line's crossing at 2.1–2.4 h with a band
/// that missed the log's 4.265 h at every one of 20 forecasts, the squared errors more than 4
/// apart) — so neither law is ruled out on a part of the window.
const LAW_DECISIVE: f64 = 4.0;

/// Both laws' trends of one parameter: the better fit, and the other while it is not ruled
/// out ([`LAW_DECISIVE`]).
#[derive(Debug, Clone, Copy)]
struct Trends {
    best: Trend,
    other: Option<Trend>,
}

impl Trends {
    /// Both laws fitted over the window, ranked by the squared error in x itself.
    /// `column`: 1 for D, 2 for C_m (ln x there, x two columns on); `full`: the points span
    /// the whole trend window.
    fn fit(points: &VecDeque<TrendPoint>, column: usize, inflate: f64, full: bool) -> Trends {
        let exp = Line::fit(points, |p| p[column], inflate);
        let lin = Line::fit(points, |p| p[column + 2], inflate);
        let rss_exp: f64 = points
            .iter()
            .map(|p| (p[column + 2] - exp.at(p[0]).exp()).powi(2))
            .sum();
        let rss_lin: f64 = points
            .iter()
            .map(|p| (p[column + 2] - lin.at(p[0])).powi(2))
            .sum();
        let lin = Trend {
            law: TrendLaw::Linear,
            line: lin,
        };
        let exp = Trend {
            law: TrendLaw::Exponential,
            line: exp,
        };
        let (best, other, ratio) = if rss_lin < rss_exp {
            (lin, exp, rss_exp / rss_lin)
        } else {
            (exp, lin, rss_lin / rss_exp)
        };
        Trends {
            best,
            // (NaN, 0/0 for a perfect fit of both: not ruled out.)
            other: (!(full && ratio >= LAW_DECISIVE)).then_some(other),
        }
    }

    /// The best trend, then the other while it is in play.
    fn each(&self) -> impl Iterator<Item = Trend> + '_ {
        std::iter::once(self.best).chain(self.other)
    }
}

impl Trend {
    /// The parameter at t, `sigmas` standard deviations off the fit (NaN when a linear law
    /// has run through zero).
    fn at(&self, t: f64, sigmas: f64) -> f64 {
        let y = self.line.at(t) + sigmas * self.line.sd(t);
        match self.law {
            TrendLaw::Exponential => y.exp(),
            TrendLaw::Linear if y > 0.0 => y,
            TrendLaw::Linear => f64::NAN,
        }
    }

    /// d ln x/dt at t, per hour.
    fn rate_per_h(&self, t: f64) -> f64 {
        3600.0
            * match self.law {
                TrendLaw::Exponential => self.line.b,
                TrendLaw::Linear => self.line.b / self.line.at(t),
            }
    }
}

/// A point of the trend: (t, ln D, ln C_m, D, C_m), the exponentials kept so that a fit
/// does not take them again.
type TrendPoint = [f64; 5];

/// Periods of the reference's slowest sine over which the hysteresis' describing function is
/// taken (once, when the observer is built).
const HYSTERESIS_PERIODS: f64 = 10.0;

/// Points kept in the trend window, at most (the spacing grows with the window).
const TREND_POINTS: usize = 720;
/// Plant time between two forecasts, s, at least (a fit of the window and three crossing
/// searches: once a minute keeps the observer near 1 % of a run's instructions, and a
/// forecast of minutes' resolution moves little in a minute).
const FORECAST_EVERY_S: f64 = 60.0;
/// Fewest points, and shortest span, s (at most half the window), before a trend is fitted.
const TREND_MIN_POINTS: usize = 10;
const TREND_MIN_SPAN_S: f64 = 300.0;

/// A hold lasts this many memories of the estimator (1/β each) after its cause was last seen.
/// θ̂ minimises an error whose samples weigh e^{−β·age}, so a stretch that ended Δ s ago holds at
/// most e^{−βΔ} of the weight: after 5/β (100 s at β = 0.05 1/s) 0.7 %, under the observer's 2 %
/// systematic error even where the stretch's own θ̂ was off by its whole value. The estimator's
/// filter H_f (poles at −2 rad/s by default) and the loop's recovery settle well within that.
pub const HOLD_MEMORIES: f64 = 5.0;

/// The excited directions' share of tr P, over the prior's level per direction, above which
/// θ̂ there is more the prior's than the data's (the estimator's own bound acts at the same
/// half, `control::estimator`). Batch one and two run at 0.05–0.09; batch two's sines at a
/// hundredth at 1.3, one sine of 0.005 mm at 0.95 (`docs/observer.md`).
const PRIOR_SHARE_HELD: f64 = 0.5;

/// What the tally has counted of the run so far that the observer needs (per sample it is
/// counted anyway; the observer compares the counts once an update).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counted {
    /// Samples whose command was clipped or clamped (flag `SATURATED`).
    pub saturated: u64,
    /// Samples on which the estimator's bound on P acted (flag `P_BOUND`).
    pub p_bound: u64,
}

/// The observer of one run (see the module's doc).
#[derive(Debug, Clone)]
pub struct DryingObserver {
    cfg: ObserverConfig,
    base: Actuator,
    method: Method,
    /// R is fitted (`observer.fit_r` on this reference).
    fit_r: bool,
    /// The counts at the last update, and the plant time each [`HoldReason`]'s cause was last
    /// seen (−∞: never).
    counted: Counted,
    last_seen: [f64; 3],
    /// How long a hold outlasts its cause, s ([`HOLD_MEMORIES`]/β).
    hold_after_s: f64,
    /// The inversion reads every direction of θ̂ (two sines or more, or the coefficient
    /// match): the estimator's bound acting anywhere is in a direction it needs.
    reads_every_direction: bool,
    /// Directions of θ̂ the reference cannot excite (4 less two a sine, one for a step), and
    /// the level of P per direction at which the prior holds it all (p_max; trace_max/4).
    unexcited: f64,
    p_level: f64,
    /// The last forecast as made, and when (the state shows it aged to the present).
    made: Forecast,
    made_t: f64,
    /// The reference's (ω, amplitude) and |G_m(jω)| at each.
    spectrum: Vec<(f64, f64, f64)>,
    v_warn: f64,
    theta_bounds: (f64, f64),
    /// How far behind the actuator the smoothed values are, s: the smoothing's time constant
    /// plus the estimator's memory 1/β (θ̂ weighs the last samples by e^{−β·age}).
    lag_s: f64,
    /// The trend's present rates d ln D/dt, d ln C_m/dt, 1/s (0 before a trend).
    rates: [f64; 2],
    next_update_t: f64,
    last_t: Option<f64>,
    /// The last answer (D, R), the warm start of the next.
    start: Option<(f64, f64)>,
    /// Smoothed (ln D, ln C_m, ln R).
    smooth: Option<[f64; 3]>,
    /// A point every `trend_every` s over the window.
    trend: VecDeque<TrendPoint>,
    trend_every: f64,
    next_trend_t: f64,
    next_forecast_t: f64,
    state: DryingState,
}

/// What the observer needs of a run's profile.
pub struct ObserverSetup<'a> {
    pub cfg: &'a ObserverConfig,
    pub actuator: Actuator,
    /// The controller estimates θ online (the adaptive one): without, the observer has
    /// nothing to read (a fixed θ̂ would give a fixed, wrong D̂).
    pub online_estimate: bool,
    pub reference: &'a Signal,
    pub reference_model: &'a ReferenceModelConfig,
    pub v_warn: f64,
    pub theta_bounds: (f64, f64),
    /// The estimator's forgetting rate β, 1/s.
    pub beta: f64,
    /// The actuator's hysteresis (weight, play half-width mm), where the profile describes
    /// it (the simulated trilayer's `sim.hysteresis`): folded into the band fit.
    pub hysteresis: Option<(f64, f64)>,
    /// The sample period, s (the step of the hysteresis' describing function).
    pub h: f64,
    /// The level of P per direction at which the estimator's prior holds all of θ̂ there:
    /// p_max with stabilized forgetting, trace_max/4 with the trace cap.
    pub p_level: f64,
}

impl DryingObserver {
    /// The observer of a run of `profile` on `reference`, with or without an online estimate.
    pub fn for_profile(
        profile: &crate::experiment::Profile,
        reference: &Signal,
        online_estimate: bool,
    ) -> DryingObserver {
        let e = &profile.controller.estimator;
        DryingObserver::new(&ObserverSetup {
            cfg: &profile.observer,
            actuator: profile.actuator.to_actuator(),
            online_estimate,
            reference,
            reference_model: &profile.controller.reference_model,
            v_warn: profile.guard.v_warn,
            theta_bounds: (e.theta_min, e.theta_max),
            beta: e.beta,
            hysteresis: {
                let hy = &profile.sim.hysteresis;
                (profile.plant.kind == crate::plant::PlantKind::Sim
                    && hy.enabled
                    && hy.weight > 0.0
                    && hy.play_mm > 0.0)
                    .then_some((hy.weight, hy.play_mm))
            },
            h: 1.0 / profile.plant.sample_rate_hz,
            p_level: match e.bound {
                crate::control::estimator::PBound::Stabilized => e.p_max,
                crate::control::estimator::PBound::Trace => e.trace_max / 4.0,
            },
        })
    }

    pub fn new(s: &ObserverSetup) -> DryingObserver {
        let cfg = s.cfg.clone();
        let rm = s.reference_model;
        let gm_c = |w: f64| {
            let z = C64::new(0.0, w);
            (z * rm.b1m + rm.b2m) / ((z + rm.a1m) * z + rm.a2m)
        };
        let gm = |w: f64| gm_c(w).norm();
        let spectrum: Vec<(f64, f64, f64)> = spectrum(s.reference)
            .into_iter()
            .map(|(w, a)| (w, a, gm(w)))
            .collect();
        let sines = spectrum.iter().filter(|(w, _, _)| *w > 0.0).count();
        let status = first_status(&cfg, s.online_estimate, sines);
        let method = match cfg.method {
            InversionMethod::Band => {
                let omegas: Vec<f64> = spectrum.iter().map(|&(w, _, _)| w).collect();
                // (Not worked out for an observer that will never update.)
                match s.hysteresis.filter(|_| status == DryingStatus::Settling) {
                    // y follows y_m = G_m r: the play acts on that signal.
                    Some((weight, play)) => {
                        let components: Vec<(f64, f64, f64)> = spectrum
                            .iter()
                            .map(|&(w, a, g)| (w, a * g, gm_c(w).arg()))
                            .collect();
                        let factors = play_factors(
                            &components,
                            weight,
                            play,
                            HYSTERESIS_PERIODS,
                            s.h.max(1e-4),
                        );
                        Method::BandScaled(omegas, factors)
                    }
                    None => Method::Band(omegas),
                }
            }
            InversionMethod::Coefficients => Method::Coefficients,
        };
        let trend_every = (cfg.trend_window_s / TREND_POINTS as f64).max(10.0 * cfg.update_every_s);
        let steps = spectrum.iter().any(|(w, _, _)| *w == 0.0);
        let excited = 2 * sines + usize::from(steps);
        let hold_after_s = HOLD_MEMORIES / s.beta;
        DryingObserver {
            base: s.actuator,
            fit_r: match cfg.fit_r {
                FitR::Auto => sines >= 2,
                FitR::Always => true,
                FitR::Never => false,
            },
            counted: Counted::default(),
            last_seen: [f64::NEG_INFINITY; 3],
            hold_after_s,
            reads_every_direction: excited >= 4 || cfg.method == InversionMethod::Coefficients,
            unexcited: 4usize.saturating_sub(excited) as f64,
            p_level: s.p_level,
            made: Forecast::Unknown,
            made_t: 0.0,
            method,
            spectrum,
            v_warn: s.v_warn,
            theta_bounds: s.theta_bounds,
            lag_s: cfg.smoothing_s + 1.0 / s.beta,
            rates: [0.0; 2],
            // A first look at the counts a hold's length before settle_s, so that a cause
            // seen before then (a clip at start-up) is known to have ended, or not.
            next_update_t: (cfg.settle_s - hold_after_s).max(0.0),
            last_t: None,
            start: None,
            smooth: None,
            trend: VecDeque::new(),
            trend_every,
            next_trend_t: 0.0,
            next_forecast_t: 0.0,
            state: DryingState::new(status),
            cfg,
        }
    }

    pub fn state(&self) -> &DryingState {
        &self.state
    }

    /// What a screen shows (the runner's `Live` carries it).
    pub fn glance(&self) -> DryingGlance {
        DryingGlance {
            state: self.state,
            warn_horizon_s: self.cfg.warn_horizon_s,
        }
    }

    pub fn config(&self) -> &ObserverConfig {
        &self.cfg
    }

    /// The level the forecast is for, V.
    pub fn v_warn(&self) -> f64 {
        self.v_warn
    }

    /// True when the observer can give figures in this run.
    pub fn available(&self) -> bool {
        !matches!(self.state.status, DryingStatus::Unavailable(_))
    }

    /// True when the record at plant time `t_s` is the next the observer works on: the
    /// caller then passes it to [`DryingObserver::update`] (the loop asks the plant for the
    /// truth only then).
    #[inline(always)]
    pub fn due(&self, t_s: f64) -> bool {
        t_s >= self.next_update_t
    }

    /// Work on one record as the log holds it, with the plant's truth (D in m²/s, C_m in m/C;
    /// NaN where unknown) and what the tally has counted so far. Returns true when the state
    /// changed.
    #[cold]
    pub fn update(&mut self, rec: &Record, truth: [f64; 2], counted: Counted) -> bool {
        if !self.available() {
            self.next_update_t = f64::INFINITY;
            return false;
        }
        let t = rec.t_s;
        // Clipped samples, or the bound acting, since the last update.
        if counted.saturated > self.counted.saturated {
            self.last_seen[HoldReason::Saturated.index()] = t;
        }
        if counted.p_bound > self.counted.p_bound && self.reads_every_direction {
            self.last_seen[HoldReason::Bound.index()] = t;
        }
        self.counted = counted;
        if t < self.cfg.settle_s {
            // The first look (see `new`): the counts only.
            self.next_update_t = self.cfg.settle_s;
            return false;
        }
        self.next_update_t = t + self.cfg.update_every_s;
        self.state.t_s = t;
        self.state.true_d_ratio = truth[0] / self.base.d;
        self.state.true_cm_ratio = truth[1] / self.base.cm;
        // tr P as the log holds it: the prior's share of the excited directions (those the
        // reference cannot excite sit at the prior's level, p_level each).
        let trace_p = round_sig_like_log(rec.trace_p, EST_SIG_DIGITS);
        if (trace_p - self.unexcited * self.p_level) / self.p_level > PRIOR_SHARE_HELD {
            self.last_seen[HoldReason::Excitation.index()] = t;
        }
        if let Some(why) = HoldReason::ALL
            .into_iter()
            .find(|why| t < self.last_seen[why.index()] + self.hold_after_s)
        {
            self.hold(t, why);
            return true;
        }
        // θ̂ exactly as the log holds it, whether the record came from the loop or a log.
        let theta = rec.theta.map(|x| round_sig_like_log(x, EST_SIG_DIGITS));
        let (lo, hi) = self.theta_bounds;
        let pinned = theta.iter().any(|&x| !(x > lo && x < hi));
        let found = if pinned {
            None
        } else {
            invert(theta, &self.base, &self.method, self.fit_r, self.start)
        };
        let Some(inv) = found else {
            self.state.rejected += 1;
            return true;
        };
        self.state.residual = inv.residual;
        if inv.residual > self.cfg.max_residual {
            self.state.rejected += 1;
            return true;
        }
        self.start = Some((inv.d, inv.r));
        self.accept(t, &inv);
        true
    }

    /// Keep the last good figures, say why, and take nothing into the trend or the forecast;
    /// a saturated loop replaces the forecast (it is passed), any other cause leaves the last
    /// one, aged.
    fn hold(&mut self, t: f64, why: HoldReason) {
        let st = &mut self.state;
        if !st.status.is_held() {
            st.held_since_s = t;
        }
        st.status = DryingStatus::Held(why);
        st.held += 1;
        if why == HoldReason::Saturated {
            self.made = Forecast::Saturated;
            self.made_t = t;
        }
        st.forecast = self.made.aged(t - self.made_t);
    }

    fn accept(&mut self, t: f64, inv: &Inverted) {
        let x = [inv.d.ln(), inv.cm.ln(), inv.r.ln()];
        let smooth = match (self.smooth, self.last_t) {
            (Some(s), Some(last)) if self.cfg.smoothing_s > 0.0 => {
                let k = 1.0 - (-(t - last) / self.cfg.smoothing_s).exp();
                [0, 1, 2].map(|i| s[i] + k * (x[i] - s[i]))
            }
            _ => x,
        };
        self.smooth = Some(smooth);
        self.last_t = Some(t);
        let st = &mut self.state;
        st.accepted += 1;
        st.status = DryingStatus::Tracking;
        st.held_since_s = f64::NAN;
        if self.made == Forecast::Saturated {
            // The loop no longer saturates: no forecast until the trend is refitted.
            self.made = Forecast::Unknown;
        }
        // Moved on by the trend over the lag: the actuator now, not a minute ago.
        st.d = (smooth[0] + self.rates[0] * self.lag_s).exp();
        st.cm = (smooth[1] + self.rates[1] * self.lag_s).exp();
        st.r = smooth[2].exp();
        st.d_ratio = st.d / self.base.d;
        st.cm_ratio = st.cm / self.base.cm;
        let (d, cm, r) = (st.d, st.cm, st.r);
        self.state.v_needed = self.v_needed(d, cm, r);
        if t >= self.next_trend_t {
            self.next_trend_t = t + self.trend_every;
            self.trend
                .push_back([t, smooth[0], smooth[1], smooth[0].exp(), smooth[1].exp()]);
            while self
                .trend
                .front()
                .is_some_and(|p| p[0] < t - self.cfg.trend_window_s)
                || self.trend.len() > TREND_POINTS
            {
                self.trend.pop_front();
            }
            if t >= self.next_forecast_t {
                self.next_forecast_t = t + FORECAST_EVERY_S;
                self.forecast(t);
            }
        }
        self.state.forecast = self.made.aged(t - self.made_t);
    }

    /// The peak |V| the reference needs from an actuator with D, C_m and R (the others the
    /// profile's): Σ_k A_k·|G_m(jω_k)/G(jω_k)| with G of eq. (16) in mm/V.
    fn v_needed(&self, d: f64, cm: f64, r: f64) -> f64 {
        if !(d > 0.0 && cm > 0.0) {
            return f64::INFINITY;
        }
        let p = Actuator {
            d,
            cm,
            r,
            ..self.base
        };
        self.spectrum
            .iter()
            .map(|&(w, amp, gm)| amp * gm / (full_tf(&p, C64::new(0.0, w)).norm() * 1e3))
            .sum()
    }

    /// Plant time between the trend window's first and last points, s.
    fn trend_span_s(&self) -> f64 {
        match (self.trend.front(), self.trend.back()) {
            (Some(a), Some(b)) => b[0] - a[0],
            _ => 0.0,
        }
    }

    /// True once the trend's points span the whole window (`observer.trend_window_s`): only
    /// then can a forecast rule one law of the trend out; before, its central line may jump
    /// from one law to the other.
    pub fn trend_window_full(&self) -> bool {
        self.trend_span_s() + self.trend_every >= self.cfg.trend_window_s
    }

    fn forecast(&mut self, t: f64) {
        let span = self.trend_span_s();
        let min_span = TREND_MIN_SPAN_S.min(0.5 * self.cfg.trend_window_s);
        if self.trend.len() < TREND_MIN_POINTS || span < min_span {
            return;
        }
        self.made_t = t;
        // Neighbouring points share the smoothing's memory: count about one independent
        // point per two time constants.
        let inflate = (2.0 * self.cfg.smoothing_s / self.trend_every).max(1.0);
        // (A point every trend step: full once the span is within a step of the window.)
        let full = self.trend_window_full();
        let d_fits = Trends::fit(&self.trend, 1, inflate, full);
        let cm_fits = Trends::fit(&self.trend, 2, inflate, full);
        let (d, cm) = (d_fits.best, cm_fits.best);
        let r = self.state.r;
        let st = &mut self.state;
        st.d_law = Some(d.law);
        st.cm_law = Some(cm.law);
        st.d_rate_per_h = d.rate_per_h(t);
        st.cm_rate_per_h = cm.rate_per_h(t);
        self.rates = [st.d_rate_per_h / 3600.0, st.cm_rate_per_h / 3600.0];
        let z = self.cfg.band_sigmas;
        let horizon = self.cfg.forecast_max_s;
        let sys = self.cfg.systematic;
        // Lower D and C_m need more voltage: the early edge of the band is both trends
        // z σ low and off by the systematic error, the late edge both high.
        let lag = self.lag_s;
        let needed = |d: &Trend, cm: &Trend, sig: f64, dt: f64| {
            // The trend is of the smoothed values, which trail the actuator by the lag.
            let tt = t + dt + lag;
            // (signum of 0.0 is 1: the central forecast takes no systematic shift.)
            let k = 1.0 + sys * if sig == 0.0 { 0.0 } else { sig.signum() };
            self.v_needed(k * d.at(tt, sig), k * cm.at(tt, sig), r)
        };
        let crossing = |d: &Trend, cm: &Trend, sig: f64| {
            first_crossing(|dt| needed(d, cm, sig, dt) - self.v_warn, horizon)
        };
        let forecast = match crossing(&d, &cm, 0.0) {
            None => Forecast::Beyond(horizon),
            Some(in_s) => {
                // The band's edges over every law not ruled out.
                let (mut early_s, mut late_s) = (in_s, in_s);
                for dl in d_fits.each() {
                    for cl in cm_fits.each() {
                        early_s = early_s.min(crossing(&dl, &cl, -z).unwrap_or(0.0));
                        late_s = late_s.max(crossing(&dl, &cl, z).unwrap_or(f64::INFINITY));
                    }
                }
                Forecast::In {
                    in_s,
                    early_s,
                    late_s,
                }
            }
        };
        self.made = forecast;
    }
}

/// The first dt in [0, horizon] where f(dt) ≥ 0 (f NaN counts as ≥ 0: a linear trend through
/// zero needs unbounded voltage): a scan, then bisection to [`CROSSING_RESOLUTION_S`]. None
/// if none.
/// How finely a forecast crossing is located, s (a forecast is shown to the minute).
const CROSSING_RESOLUTION_S: f64 = 5.0;

fn first_crossing(f: impl Fn(f64) -> f64, horizon: f64) -> Option<f64> {
    let above = |dt: f64| {
        let v = f(dt);
        v.is_nan() || v >= 0.0
    };
    if above(0.0) {
        return Some(0.0);
    }
    let steps = 24;
    let mut lo = 0.0;
    for i in 1..=steps {
        // Denser near now, where a forecast matters most.
        let hi = horizon * (i as f64 / steps as f64).powi(2);
        if above(hi) {
            let mut hi = hi;
            while hi - lo > CROSSING_RESOLUTION_S {
                let mid = 0.5 * (lo + hi);
                if above(mid) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return Some(hi);
        }
        lo = hi;
    }
    None
}

/// A finite number, or None (JSON `null`).
fn known(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// The observer at one moment, as the summary JSON holds it (`null` where unknown).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverRow {
    /// Plant time, h.
    pub t_h: f64,
    /// `tracking`, `settling`, `held: …` (why θ̂ cannot be read now) or why the observer is
    /// unavailable.
    pub status: String,
    /// While held: since when, h (the figures are the last good ones, from before then).
    #[serde(default)]
    pub held_since_h: Option<f64>,
    /// D̂/D0 and Ĉ_m/C_m0 (smoothed), R̂ in Ω.
    pub d_ratio: Option<f64>,
    pub cm_ratio: Option<f64>,
    pub r_ohm: Option<f64>,
    /// The last inversion's relative residual.
    pub residual: Option<f64>,
    /// d ln D/dt and d ln C_m/dt from the trend, 1/h, and the laws chosen.
    pub d_rate_per_h: Option<f64>,
    pub cm_rate_per_h: Option<f64>,
    pub d_law: Option<TrendLaw>,
    pub cm_law: Option<TrendLaw>,
    /// Peak |V| the reference needs now, V.
    pub v_needed: Option<f64>,
    /// Seconds until the peak needed reaches v_warn, and the band's edges (late: null when
    /// beyond the horizon); all null when none is forecast within `forecast_max_s`.
    pub forecast_s: Option<f64>,
    pub forecast_early_s: Option<f64>,
    pub forecast_late_s: Option<f64>,
    /// The forecast in words (`1.5 V in 2 h 14 min ± 12 min`).
    pub forecast: String,
    /// The truth where the plant knows it (the simulated trilayer).
    pub true_d_ratio: Option<f64>,
    pub true_cm_ratio: Option<f64>,
    pub accepted: u64,
    pub rejected: u64,
    /// Updates held (see `status`).
    #[serde(default)]
    pub held: u64,
}

impl ObserverRow {
    pub fn new(s: &DryingState, v_warn: f64) -> ObserverRow {
        let (f, e, l) = match s.forecast {
            Forecast::In {
                in_s,
                early_s,
                late_s,
            } => (Some(in_s), Some(early_s), known(late_s)),
            // Passed: the level is needed now.
            Forecast::Saturated => (Some(0.0), Some(0.0), Some(0.0)),
            _ => (None, None, None),
        };
        ObserverRow {
            t_h: s.t_s / 3600.0,
            status: s.status.text().to_string(),
            held_since_h: known(s.held_since_s / 3600.0),
            d_ratio: known(s.d_ratio),
            cm_ratio: known(s.cm_ratio),
            r_ohm: known(s.r),
            residual: known(s.residual),
            d_rate_per_h: known(s.d_rate_per_h),
            cm_rate_per_h: known(s.cm_rate_per_h),
            d_law: s.d_law,
            cm_law: s.cm_law,
            v_needed: known(s.v_needed),
            forecast_s: f,
            forecast_early_s: e,
            forecast_late_s: l,
            forecast: if matches!(s.status, DryingStatus::Tracking | DryingStatus::Held(_)) {
                s.forecast_text(v_warn)
            } else {
                s.status.text().to_string()
            },
            true_d_ratio: known(s.true_d_ratio),
            true_cm_ratio: known(s.true_cm_ratio),
            accepted: s.accepted,
            rejected: s.rejected,
            held: s.held,
        }
    }

    /// One line for `--batch` at a checkpoint.
    pub fn line(&self) -> String {
        let pct = |x: Option<f64>| x.map_or("—".to_string(), |v| format!("{:.1} %", 100.0 * v));
        let truth = match (self.true_d_ratio, self.true_cm_ratio) {
            (Some(d), Some(c)) => format!(" (true {:.1} %, {:.1} %)", 100.0 * d, 100.0 * c),
            _ => String::new(),
        };
        if let Some(since) = self.held_since_h {
            // The figures are from before the hold, and say so; the truth is today's.
            let figures = match (self.d_ratio, self.cm_ratio) {
                (Some(_), Some(_)) => format!(
                    "D/D0 = {}, C_m/C_m0 = {} as before {since:.3} h",
                    pct(self.d_ratio),
                    pct(self.cm_ratio)
                ),
                _ => format!("no figures since {since:.3} h"),
            };
            return format!(
                "observer at {:.3} h: {}: {figures}{truth}; {}",
                self.t_h, self.status, self.forecast
            );
        }
        if self.status != "tracking" {
            return format!("observer at {:.3} h: {}", self.t_h, self.status);
        }
        format!(
            "observer at {:.3} h: D/D0 = {}, C_m/C_m0 = {}{truth}, D {} /h, needs {} V; {}",
            self.t_h,
            pct(self.d_ratio),
            pct(self.cm_ratio),
            self.d_rate_per_h
                .map_or("—".to_string(), |r| format!("{:+.1} %", 100.0 * r)),
            self.v_needed.map_or("—".to_string(), |v| format!("{v:.3}")),
            self.forecast
        )
    }
}

/// The observer in the summary JSON (`observer`): its settings' gist, a row at every
/// checkpoint, and the last state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverSummary {
    /// `band` or `coefficients`.
    pub method: InversionMethod,
    /// The level the forecast is for, V.
    pub v_warn: f64,
    pub checkpoints: Vec<ObserverRow>,
    pub at_end: ObserverRow,
}

/// What an observer can do from the start: settle, or nothing and why (off, no online
/// estimate, no sine in the reference, or one sine where R is to be fitted too).
fn first_status(cfg: &ObserverConfig, online_estimate: bool, sines: usize) -> DryingStatus {
    if !cfg.enabled {
        DryingStatus::Unavailable(UNAVAILABLE[0])
    } else if !online_estimate {
        DryingStatus::Unavailable(UNAVAILABLE[1])
    } else if sines == 0 {
        DryingStatus::Unavailable(UNAVAILABLE[2])
    } else if cfg.fit_r == FitR::Always && sines < 2 {
        DryingStatus::Unavailable(UNAVAILABLE[3])
    } else {
        DryingStatus::Settling
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Trend points of D(t) = e^{−rate·t} (C_m constant) every `step` s over `span` s, with a
    /// deterministic ±`wobble` relative ripple (the smoothed estimate's scatter).
    fn points(rate: f64, span: f64, step: f64, wobble: f64) -> VecDeque<TrendPoint> {
        (0..=(span / step) as usize)
            .map(|i| {
                let t = i as f64 * step;
                let d = (-rate * t).exp() * (1.0 + wobble * (1.7 * i as f64).sin());
                [t, d.ln(), 0.0, d, 1.0]
            })
            .collect()
    }

    #[test]
    fn a_short_trend_keeps_both_laws_and_a_long_one_only_the_exponential() {
        // Batch two's drying (−40 %/h) seen over its first 5 minutes: a line fits as well.
        let rate = 0.4 / 3600.0;
        let short = Trends::fit(&points(rate, 300.0, 10.0, 2e-4), 1, 1.0, true);
        assert!(short.other.is_some(), "the line was ruled out over 5 min");
        assert_eq!(short.each().count(), 2);
        // Over two hours the curvature shows: the line is ruled out.
        let long = Trends::fit(&points(rate, 7200.0, 10.0, 2e-4), 1, 1.0, true);
        // …but not on a part of the window, however well the exponential fits.
        let part = Trends::fit(&points(rate, 7200.0, 10.0, 2e-4), 1, 1.0, false);
        assert!(part.other.is_some());
        assert_eq!(long.best.law, TrendLaw::Exponential);
        assert!(long.other.is_none(), "the line still in play over 2 h");
        assert!((long.best.rate_per_h(7200.0) + 0.4).abs() < 1e-3);
    }

    #[test]
    fn forecast_text_says_a_lopsided_band_and_a_crossing_already_reached() {
        let mut s = DryingState::new(DryingStatus::Tracking);
        s.forecast = Forecast::In {
            in_s: 8040.0,
            early_s: 7500.0,
            late_s: 8580.0,
        };
        assert_eq!(s.forecast_text(1.5), "1.5 V in 2 h 14 min ± 9 min");
        s.forecast = Forecast::In {
            in_s: 13500.0,
            early_s: 6100.0,
            late_s: 14300.0,
        };
        assert_eq!(
            s.forecast_text(1.5),
            "1.5 V in 3 h 45 min (1 h 42 min to 3 h 58 min)"
        );
        s.forecast = Forecast::In {
            in_s: 0.0,
            early_s: 0.0,
            late_s: 0.0,
        };
        assert_eq!(s.forecast_text(1.5), "1.5 V needed now");
    }

    /// Every status, a held one with each reason too, crosses the session wire as itself; a
    /// code no status has reads as unavailable, never as tracking.
    #[test]
    fn every_status_crosses_the_wire_as_itself() {
        let mut all = vec![DryingStatus::Settling, DryingStatus::Tracking];
        all.extend(HoldReason::ALL.map(DryingStatus::Held));
        all.extend(UNAVAILABLE.map(DryingStatus::Unavailable));
        for s in &all {
            assert_eq!(DryingStatus::from_code(s.code()), *s, "{}", s.text());
        }
        for code in [2 + UNAVAILABLE.len() as u8, HELD_CODE + 3, 255] {
            assert!(matches!(
                DryingStatus::from_code(code),
                DryingStatus::Unavailable(_)
            ));
        }
    }

    /// `observer.fit_r` reads `"auto"`, `true`, `false` (and `--set`'s texts of the two), and
    /// names what it takes otherwise.
    #[test]
    fn fit_r_reads_auto_true_or_false() {
        #[derive(Deserialize)]
        struct T {
            fit_r: FitR,
        }
        let read = |v: &str| toml::from_str::<T>(&format!("fit_r = {v}")).map(|t| t.fit_r);
        assert_eq!(read("\"auto\"").unwrap(), FitR::Auto);
        assert_eq!(read("true").unwrap(), FitR::Always);
        assert_eq!(read("\"false\"").unwrap(), FitR::Never);
        let err = read("\"maybe\"").unwrap_err().to_string();
        assert!(err.contains("\"auto\", true or false"), "{err}");
        assert!(read("1").is_err());
        assert_eq!(ObserverConfig::default().fit_r, FitR::Auto);
    }
}

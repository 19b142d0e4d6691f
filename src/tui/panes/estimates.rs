//! The estimates θ̂ = (â1, â2, b̂1, b̂2) on a log scale between the projection bounds m and M,
//! with the model they make (poles, zero, gain) and tr P: a parameter pinned at a bound, or
//! the estimator's bound on P acting, is what tells a user the estimate cannot be trusted. A
//! controller without an estimator takes one line. Below, the drying observer read from θ̂
//! (`docs/observer.md`): D/D0, C_m/C0 and D's trend, and when the reference will need more
//! than v_warn, red when that is nearer than `observer.warn_horizon_s`; while θ̂ cannot be
//! read (a saturated loop, too little excitation) the last good figures marked `held` and why.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Widget};

use super::sig4;
use crate::control::Estimate;
use crate::experiment::drying::{DryingGlance, DryingState, DryingStatus, Forecast};
use crate::model::SecondOrder;
use crate::session::feed::Shared;
use crate::tui::theme::THEME;
use crate::units::{format_duration, DurationStyle};

/// Rows of the drying observer's lines under the estimates, at every size: D/D0 with C_m/C0,
/// then the forecast with its band (80×24 shows both).
const OBSERVER_ROWS: u16 = 2;

/// The controller's estimate and, in replay with `--reestimate`, the second one beside it.
/// `compact` (a short screen) leaves out the second estimate's gain lines.
pub struct EstimatesPane<'a> {
    pub shared: &'a Shared,
    pub compact: bool,
}

impl EstimatesPane<'_> {
    /// Whether there is an estimate to show (before the first sample: whether the controller
    /// is the one with an estimator).
    fn has_estimate(s: &Shared) -> bool {
        s.reestimate.is_some()
            || s.live
                .map_or(s.info.controller == "adaptive", |l| l.estimate.is_some())
    }

    /// The rows the pane needs (its place in the layout: fixed, so nothing moves).
    pub fn rows(s: &Shared, compact: bool) -> u16 {
        if s.reestimate.is_some() {
            if compact {
                12
            } else {
                14
            }
        } else if Self::has_estimate(s) {
            // Borders, θ̂, poles, zero and gain (a short screen: no zero), the observer.
            if compact {
                8 + OBSERVER_ROWS
            } else {
                9 + OBSERVER_ROWS
            }
        } else {
            4
        }
    }
}

impl Widget for EstimatesPane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        let bounds = s.info.theta_bounds;
        let logged = s.live.and_then(|l| l.estimate);
        let inner = area.width.saturating_sub(2);
        let mut lines = Vec::new();
        let mut block = Block::bordered();
        match &s.reestimate {
            Some((label, second)) => {
                block = block.title(if inner >= 40 {
                    " estimates: logged vs re-estimated "
                } else {
                    " estimates: logged vs re-est. "
                });
                for (label, est) in [("logged", logged), (label.as_str(), Some(*second))] {
                    let trace = est.map(|e| format!("  tr P {:.2e}", e.trace_p));
                    let head = match trace {
                        Some(t) if label.chars().count() + t.chars().count() <= inner as usize => {
                            format!("{label}{t}")
                        }
                        _ => label.to_string(),
                    };
                    lines.push(Line::from(head).style(THEME.heading));
                    theta_lines(est, bounds, inner, &mut lines);
                    if let Some(e) = est.filter(|_| !self.compact) {
                        let model = SecondOrder::from_theta(e.theta);
                        lines.push(Line::from(format!(
                            " gain {} mm/V",
                            sig4(model.static_gain())
                        )));
                    }
                }
            }
            None if !Self::has_estimate(s) => {
                block = block.title(" estimates ");
                lines.push(
                    Line::from(format!(" none: {} has no estimator", s.info.controller))
                        .style(THEME.note),
                );
                // Without θ̂ there is nothing to read D and C_m from: no number, not a wrong one.
                lines.push(Line::from(" observer: unavailable").style(THEME.note));
            }
            None => {
                let title = if inner >= 40 {
                    " estimates θ̂ (log scale m…M) "
                } else {
                    " estimates θ̂ (log m…M) "
                };
                block = block.title(title);
                theta_lines(logged, bounds, inner, &mut lines);
                if let Some(e) = logged {
                    model_lines(e, inner, self.compact, &mut lines);
                    block = block.title_bottom(format!(" tr P {:.2e} ", e.trace_p));
                }
                // The observer's lines at the pane's foot, wherever the estimate's end.
                let rows = OBSERVER_ROWS;
                let top = (area.height.saturating_sub(2 + rows)) as usize;
                lines.truncate(top);
                lines.resize(top, Line::default());
                let drying = s.live.and_then(|l| l.drying);
                observer_lines(drying, s.info.v_warn, inner, &mut lines);
            }
        }
        // On the border, so it shows however short the pane: a direction the reference does
        // not excite is held by the estimator's prior (see control::estimator).
        let bounded = logged.is_some_and(|e| e.p_bound)
            || s.reestimate.as_ref().is_some_and(|(_, e)| e.p_bound);
        if bounded {
            let mark = Line::styled(" P BOUND ", THEME.p_bound).right_aligned();
            // Two estimates' title fills the top border.
            block = if s.reestimate.is_some() {
                block.title_bottom(mark)
            } else {
                block.title_top(mark)
            };
        }
        Paragraph::new(lines).block(block).render(area, buf);
    }
}

/// The drying observer in two lines: `D/D0 0.44  C_m/C0 0.98  D −39 %/h`, then
/// `1.5 V in 2 h 12 min ± 10 min` (red when its early edge is under the warning horizon), or
/// its status while it has no figures; while it holds them, `D/D0 0.31  C_m/C0 0.77  held`
/// and the reason (`held: the loop saturates (the guard clips V)`) in red.
fn observer_lines(
    glance: Option<DryingGlance>,
    v_warn: f64,
    width: u16,
    lines: &mut Vec<Line<'static>>,
) {
    let Some(g) = glance else {
        lines.push(Line::from(" observer: waiting").style(THEME.note));
        return;
    };
    let st = &g.state;
    if let DryingStatus::Held(why) = st.status {
        // The last good figures, marked: never shown as the actuator's state now.
        let reason = Line::styled(
            first_fitting(
                width,
                vec![
                    format!(" {}", why.text()),
                    format!(" held: {}", why.short()),
                ],
            ),
            THEME.danger,
        );
        let ratios = if st.d_ratio.is_finite() {
            format!(" D/D0 {:.2}  C_m/C0 {:.2}", st.d_ratio, st.cm_ratio)
        } else {
            " D/D0 —  C_m/C0 —".to_string()
        };
        lines.push(Line::from(vec![
            Span::raw(ratios),
            Span::styled("  held", THEME.danger),
        ]));
        lines.push(reason);
        return;
    }
    if !matches!(st.status, DryingStatus::Tracking) {
        let why = st.status.text();
        let short = why.split(':').next().unwrap_or(why);
        lines.push(
            Line::from(first_fitting(
                width,
                vec![format!(" observer: {why}"), format!(" observer: {short}")],
            ))
            .style(THEME.note),
        );
        return;
    }
    let style = if st.warns(g.warn_horizon_s) {
        THEME.danger
    } else {
        THEME.plain
    };
    let forecast = format!(
        " {}",
        forecast_line(st, v_warn, (width as usize).saturating_sub(1))
    );
    let ratios = format!(" D/D0 {:.2}  C_m/C0 {:.2}", st.d_ratio, st.cm_ratio);
    let mut forms = Vec::new();
    if st.d_rate_per_h.is_finite() {
        let rate = 100.0 * st.d_rate_per_h;
        forms.push(format!("{ratios}  D {rate:+.0} %/h"));
        forms.push(format!("{ratios} {rate:+.0}%/h"));
    }
    forms.push(ratios);
    lines.push(Line::from(first_fitting(width, forms)));
    lines.push(Line::styled(forecast, style));
}

/// A labelled bar per parameter, on a log scale between m and M, red and `PINNED` at either.
fn theta_lines(
    est: Option<Estimate>,
    (m, big_m): (f64, f64),
    width: u16,
    lines: &mut Vec<Line<'static>>,
) {
    let Some(e) = est else {
        lines.push(Line::from(" (no estimate yet)").style(THEME.note));
        return;
    };
    let names = ["â1", "â2", "b̂1", "b̂2"];
    let value = |th: f64| {
        if th.abs() < 1e5 {
            format!("{th:>10.4}")
        } else {
            format!("{th:>10.3e}")
        }
    };
    let label_w = 4 + value(e.theta[0]).chars().count().max(10) + 1;
    let bar_w = (width as usize)
        .saturating_sub(label_w + 2 + 7)
        .clamp(4, 30);
    for (i, name) in names.iter().enumerate() {
        let th = e.theta[i];
        let pos = ((th / m).ln() / (big_m / m).ln()).clamp(0.0, 1.0);
        let at = (pos * (bar_w - 1) as f64).round() as usize;
        let bar: String = (0..bar_w)
            .map(|k| if k == at { '●' } else { '─' })
            .collect();
        let pinned = th <= m * (1.0 + 1e-9) || th >= big_m * (1.0 - 1e-9);
        let style = if pinned { THEME.pinned } else { THEME.plain };
        lines.push(Line::from(vec![
            Span::raw(format!(" {name} {} ", value(th))),
            Span::styled(format!("[{bar}]"), style),
            Span::styled(if pinned { " PINNED" } else { "" }, style),
        ]));
    }
}

/// The first of `forms` that fits `width` (the last one otherwise).
fn first_fitting(width: u16, forms: Vec<String>) -> String {
    let last = forms.last().cloned().unwrap_or_default();
    forms
        .into_iter()
        .find(|f| f.chars().count() <= width as usize)
        .unwrap_or(last)
}

/// The model (24) θ̂ makes: its poles, its zero (rad/s), its static gain (mm/V); `compact`
/// (a short screen): the zero only where it shares the gain's line.
fn model_lines(e: Estimate, width: u16, compact: bool, lines: &mut Vec<Line<'static>>) {
    let model = SecondOrder::from_theta(e.theta);
    let p = model.poles();
    let short = |x: f64| format!("{x:.2e}");
    let poles = |f: &dyn Fn(f64) -> String| {
        if p[0].im.abs() < 1e-12 {
            format!(" poles {}, {} rad/s", f(p[0].re), f(p[1].re))
        } else {
            format!(" poles {} ± {}j rad/s", f(p[0].re), f(p[0].im.abs()))
        }
    };
    lines.push(Line::from(first_fitting(
        width,
        vec![poles(&sig4), poles(&short)],
    )));
    let zero = model.zero();
    let gain = model.static_gain();
    let zero_line = format!(" zero {} rad/s", sig4(zero));
    let gain_line = format!(" gain {} mm/V", sig4(gain));
    let both = format!("{zero_line}  {}", gain_line.trim_start());
    if both.chars().count() <= width as usize && width >= 40 {
        lines.push(Line::from(both));
    } else if compact {
        lines.push(Line::from(gain_line));
    } else {
        lines.push(Line::from(zero_line));
        lines.push(Line::from(gain_line));
    }
}

/// The forecast's line, to fit `width` characters: the band left out first
/// (`1.5 V in 2 h 14 min ± 12 min`, then `1.5 V in 2 h 14 min`); the status while there are no
/// figures.
fn forecast_line(st: &DryingState, v_warn: f64, width: usize) -> String {
    if !matches!(st.status, DryingStatus::Tracking | DryingStatus::Held(_)) {
        return st.status.text().to_string();
    }
    let full = st.forecast_text(v_warn);
    if full.chars().count() <= width {
        return full;
    }
    match st.forecast {
        Forecast::In { in_s, .. } if in_s > 0.0 => {
            format!(
                "{v_warn} V in {}",
                format_duration(in_s, DurationStyle::Words)
            )
        }
        _ => full,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_forecast_line_drops_its_band_before_it_would_not_fit() {
        let mut s = DryingState::new(DryingStatus::Tracking);
        s.forecast = Forecast::In {
            in_s: 8040.0,
            early_s: 7500.0,
            late_s: 8580.0,
        };
        assert_eq!(forecast_line(&s, 1.5, 40), "1.5 V in 2 h 14 min ± 9 min");
        assert_eq!(forecast_line(&s, 1.5, 27), "1.5 V in 2 h 14 min ± 9 min");
        assert_eq!(forecast_line(&s, 1.5, 26), "1.5 V in 2 h 14 min");
        s.forecast = Forecast::In {
            in_s: 0.0,
            early_s: 0.0,
            late_s: 0.0,
        };
        assert_eq!(forecast_line(&s, 1.5, 10), "1.5 V needed now");
        s.status = DryingStatus::Settling;
        assert_eq!(forecast_line(&s, 1.5, 40), "settling");
    }
}

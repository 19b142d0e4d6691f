//! The estimates θ̂ = (â1, â2, b̂1, b̂2) on a log scale between the projection bounds m and M,
//! with the model they make (poles, zero, gain) and tr P: a parameter pinned at a bound, or
//! the estimator's bound on P acting, is what tells a user the estimate cannot be trusted.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Widget};

use crate::control::Estimate;
use crate::model::SecondOrder;
use crate::session::feed::Shared;
use crate::tui::theme::THEME;

/// The controller's estimate and, in replay with `--reestimate`, the second one beside it.
pub struct EstimatesPane<'a> {
    pub shared: &'a Shared,
}

impl Widget for EstimatesPane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        let bounds = s.info.theta_bounds;
        let logged = s.live.and_then(|l| l.estimate);
        let mut lines = Vec::new();
        let block_title = match &s.reestimate {
            Some((label, second)) => {
                estimate_lines("logged", logged, bounds, area.width, &mut lines);
                estimate_lines(label, Some(*second), bounds, area.width, &mut lines);
                " estimates: logged vs re-estimated "
            }
            None => {
                estimate_lines("", logged, bounds, area.width, &mut lines);
                " estimates θ̂ (log scale m…M) "
            }
        };
        let mut block = Block::bordered().title(block_title);
        // On the border, so it shows however short the pane: a direction the reference does
        // not excite is held by the estimator's prior (see control::estimator).
        let bounded = logged.is_some_and(|e| e.p_bound)
            || s.reestimate.as_ref().is_some_and(|(_, e)| e.p_bound);
        if bounded {
            block = block.title_top(Line::styled(" P BOUND ", THEME.p_bound).right_aligned());
        }
        Paragraph::new(lines).block(block).render(area, buf);
    }
}

/// One estimate: a labelled bar per parameter, then poles, zero, gain and tr P.
fn estimate_lines(
    label: &str,
    est: Option<Estimate>,
    (m, big_m): (f64, f64),
    width: u16,
    lines: &mut Vec<Line<'static>>,
) {
    if !label.is_empty() {
        lines.push(Line::from(label.to_string()).style(THEME.heading));
    }
    let Some(e) = est else {
        lines.push(Line::from("  (this controller has no estimate)").style(THEME.note));
        return;
    };
    let names = ["â1", "â2", "b̂1", "b̂2"];
    let bar_w = (width as usize).saturating_sub(26).clamp(4, 30);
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
            Span::raw(format!(" {name} {th:>9.4} ")),
            Span::styled(format!("[{bar}]"), style),
            Span::styled(if pinned { " PINNED" } else { "" }, style),
        ]));
    }
    let model = SecondOrder::from_theta(e.theta);
    let p = model.poles();
    let fmt_pole = |c: nalgebra::Complex<f64>| {
        if c.im.abs() < 1e-12 {
            format!("{:.3}", c.re)
        } else {
            format!("{:.3}{:+.3}j", c.re, c.im)
        }
    };
    lines.push(Line::from(format!(
        " poles {}, {} rad/s",
        fmt_pole(p[0]),
        fmt_pole(p[1])
    )));
    lines.push(Line::from(format!(
        " zero {:.3} rad/s  gain {:.3} mm/V  tr P {:.3e}",
        model.zero(),
        model.static_gain(),
        e.trace_p
    )));
}

//! The panes, one file each, every one a ratatui [`Widget`](ratatui::widgets::Widget) that
//! borrows what it shows from a [`Snapshot`](super::app::Snapshot): a pane can be rendered and
//! checked alone, and [`super::layout`] only decides where each goes.

pub mod banner;
pub mod estimates;
pub mod help;
pub mod metrics;
pub mod mode_line;
pub mod safety;
pub mod sparklines;
pub mod status;
pub mod traces;
pub mod voltage;

pub use banner::WarningBanner;
pub use estimates::EstimatesPane;
pub use help::HelpPopup;
pub use metrics::MetricsPane;
pub use mode_line::ModeLine;
pub use safety::SafetyPane;
pub use sparklines::Sparklines;
pub use status::StatusLine;
pub use traces::TracePane;
pub use voltage::VoltagePane;

use ratatui::symbols::Marker;
use ratatui::widgets::Axis;

use super::theme::THEME;
use crate::session::feed::{Bucket, Span, View};
use crate::units::format_clock;

/// Braille (two dots a column) or plain dots.
pub fn marker(braille: bool) -> Marker {
    if braille {
        Marker::Braille
    } else {
        Marker::Dot
    }
}

/// A trace of the window as points: each column's smallest and largest value.
fn series(view: &View, get: fn(&Bucket) -> Span) -> Vec<(f64, f64)> {
    let mut pts = Vec::with_capacity(2 * view.columns.len());
    for b in &view.columns {
        let sp = get(b);
        if !sp.is_empty() {
            pts.push((b.t, sp.lo));
            pts.push((b.t, sp.hi));
        }
    }
    pts
}

/// The range of every point in `series`, at least `min_span` wide, with a 10 % margin.
fn bounds(series: &[&Vec<(f64, f64)>], min_span: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for &(_, y) in s.iter() {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    if lo > hi {
        return (-1.0, 1.0);
    }
    let mid = 0.5 * (lo + hi);
    let half = (0.5 * (hi - lo)).max(min_span / 2.0) * 1.1;
    (mid - half, mid + half)
}

fn time_axis(window: [f64; 2]) -> Axis<'static> {
    Axis::default()
        .bounds(window)
        .labels([
            format_clock(window[0].max(0.0)),
            format!("{} [t]", format_clock(window[1])),
        ])
        .style(THEME.axis)
}

fn value_axis(lo: f64, hi: f64, unit: &str) -> Axis<'static> {
    Axis::default()
        .bounds([lo, hi])
        .labels([format!("{lo:.2}"), format!("{hi:.2} {unit}")])
        .style(THEME.axis)
}

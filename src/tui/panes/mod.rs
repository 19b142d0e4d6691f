//! The panes, one file each, every one a ratatui [`Widget`] that
//! borrows what it shows from a [`Snapshot`](super::app::Snapshot): a pane can be rendered and
//! checked alone, and [`super::layout`] only decides where each goes.
//!
//! A pane never cuts a number or its unit: what does not fit its width is left out whole
//! (the status and info lines drop their least important fields first) or set in a shorter
//! form chosen by the width.

pub mod banner;
pub mod ended;
pub mod estimates;
pub mod help;
pub mod info;
pub mod metrics;
pub mod mode_line;
pub mod safety;
pub mod sparklines;
pub mod status;
pub mod traces;
pub mod voltage;

pub use banner::{EndLine, WarningBanner};
pub use ended::FaultPopup;
pub use estimates::EstimatesPane;
pub use help::HelpPopup;
pub use info::InfoLine;
pub use metrics::MetricsPane;
pub use mode_line::{KeyHint, ModeLine};
pub use safety::SafetyPane;
pub use sparklines::Sparklines;
pub use status::StatusLine;
pub use traces::TracePane;
pub use voltage::VoltagePane;

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Line as Segment};
use ratatui::widgets::{Block, Widget};

use crate::session::feed::{Bucket, Span as Range, View};
use crate::units::{format_duration, DurationStyle};

/// Braille (2 × 4 dots a cell) or, for fonts without Braille, half blocks (1 × 2 a cell:
/// `▀ ▄ █`, in every terminal font), both fine enough for a line to read as one.
pub fn marker(braille: bool) -> Marker {
    if braille {
        Marker::Braille
    } else {
        Marker::HalfBlock
    }
}

/// Dots per cell row of `marker`.
fn dots_per_row(marker: Marker) -> usize {
    match marker {
        Marker::Braille => 4,
        Marker::HalfBlock => 2,
        _ => 1,
    }
}

/// A trace of the window as points: each column's smallest and largest value.
fn series(view: &View, get: fn(&Bucket) -> Range) -> Vec<(f64, f64)> {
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
        return (-min_span / 2.0 * 1.1, min_span / 2.0 * 1.1);
    }
    let mid = 0.5 * (lo + hi);
    let half = (0.5 * (hi - lo)).max(min_span / 2.0) * 1.1;
    (mid - half, mid + half)
}

/// A value to the precision a span of `span` needs on an axis: two decimals, three for a span
/// under 0.05.
fn axis_number(x: f64, span: f64) -> String {
    let text = if span < 0.05 {
        format!("{x:.3}")
    } else {
        format!("{x:.2}")
    };
    // No `-0.00`.
    match text.strip_prefix('-') {
        Some(rest) if rest.bytes().all(|b| b == b'0' || b == b'.') => rest.to_string(),
        _ => text,
    }
}

/// `x` with four significant digits, at most 9 characters (`-2.110`, `1235`, `0.001023`,
/// `1.235e6`).
pub fn sig4(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    let a = x.abs();
    if a != 0.0 && !(1e-4..1e5).contains(&a) {
        return format!("{x:.3e}");
    }
    let digits = if a == 0.0 {
        3
    } else {
        (3 - a.log10().floor() as i32).clamp(0, 7) as usize
    };
    format!("{x:.digits$}")
}

/// A plant time as the screen shows it, `3:59:40` (one formatter: `units::format_duration`).
pub fn hms(seconds: f64) -> String {
    crate::units::format_duration(seconds.max(0.0), crate::units::DurationStyle::ClockSeconds)
}

/// Pieces of a one-line pane: shown by priority (0 first) while they fit `width`, in their
/// own order; none is ever cut.
fn fit(width: u16, pieces: Vec<(u8, Vec<Span<'static>>)>) -> Line<'static> {
    let mut order: Vec<usize> = (0..pieces.len()).collect();
    order.sort_by_key(|&i| pieces[i].0);
    let len = |spans: &[Span]| spans.iter().map(Span::width).sum::<usize>();
    let mut keep = vec![false; pieces.len()];
    let mut used = 0;
    for i in order {
        let w = len(&pieces[i].1);
        if used + w <= width as usize {
            used += w;
            keep[i] = true;
        }
    }
    Line::from(
        pieces
            .into_iter()
            .zip(keep)
            .filter(|(_, k)| *k)
            .flat_map(|((_, s), _)| s)
            .collect::<Vec<_>>(),
    )
}

/// One trace of a [`Plot`]: its points, colour, and whether it is drawn dashed (so a trace
/// under it shows through).
struct Trace<'a> {
    pts: &'a [(f64, f64)],
    color: Color,
    dashed: bool,
}

/// A level drawn across a [`Plot`] and labelled in its gutter, when in view.
struct Level {
    value: f64,
    style: Style,
    label: String,
}

/// A framed plot: the traces on a canvas, the value range in a gutter on the left (top, bottom
/// and each level in view on its own row), the window's start and end on the bottom border.
struct Plot<'a> {
    block: Block<'a>,
    window: [f64; 2],
    range: (f64, f64),
    marker: Marker,
    traces: Vec<Trace<'a>>,
    levels: Vec<Level>,
    axis: Style,
}

impl Widget for Plot<'_> {
    /// The frame, the value gutter (range and level labels on their rows) and the canvas share one
    /// scaling (`row_of`); kept together so that a label and its dots cannot disagree.
    fn render(self, area: Rect, buf: &mut Buffer) {
        let [t0, t1] = self.window;
        let block = self
            .block
            .title_bottom(Line::styled(
                format!(" {} ", format_duration(t0.max(0.0), DurationStyle::Clock)),
                self.axis,
            ))
            .title_bottom(
                Line::styled(
                    format!(" {} ", format_duration(t1, DurationStyle::Clock)),
                    self.axis,
                )
                .right_aligned(),
            );
        let inner = block.inner(area);
        block.render(area, buf);
        if inner.height == 0 || inner.width < 8 {
            return;
        }
        let (lo, hi) = self.range;
        let span = hi - lo;
        let rows = inner.height as usize;
        let res = rows * dots_per_row(self.marker);
        let row_of = |v: f64| -> Option<usize> {
            if !(lo..=hi).contains(&v) || span <= 0.0 {
                return None;
            }
            let dot = ((hi - v) * (res as f64 - 1.0) / span).round() as usize;
            Some(dot / dots_per_row(self.marker))
        };
        let in_view: Vec<&Level> = self
            .levels
            .iter()
            .filter(|l| row_of(l.value).is_some())
            .collect();
        let mut labels: Vec<(usize, String, Style)> = vec![
            (0, axis_number(hi, span), self.axis),
            (rows - 1, axis_number(lo, span), self.axis),
        ];
        if rows >= 7 {
            labels.push((rows / 2, axis_number(0.5 * (lo + hi), span), self.axis));
        }
        // Levels after the range: a level's label replaces a range label on its row.
        for l in &in_view {
            let row = row_of(l.value).unwrap_or(0);
            labels.retain(|(r, _, _)| *r != row);
            labels.push((row, l.label.clone(), l.style));
        }
        let gutter = labels
            .iter()
            .map(|(_, s, _)| s.chars().count())
            .max()
            .unwrap_or(0) as u16
            + 1;
        let [left, plot] =
            Layout::horizontal([Constraint::Length(gutter), Constraint::Min(1)]).areas(inner);
        for (row, text, style) in &labels {
            let y = left.y + *row as u16;
            buf.set_stringn(
                left.x,
                y,
                format!("{text:>w$}", w = gutter as usize - 1),
                gutter as usize,
                *style,
            );
        }
        let dash_every = 2.0 * (t1 - t0) / f64::from(plot.width.max(1));
        Canvas::default()
            .marker(self.marker)
            .x_bounds([t0, t1])
            .y_bounds([lo, hi])
            .paint(|ctx| {
                for l in &in_view {
                    ctx.draw(&Segment::new(
                        t0,
                        l.value,
                        t1,
                        l.value,
                        l.style.fg.unwrap_or(Color::Reset),
                    ));
                }
                for tr in &self.traces {
                    for w in tr.pts.windows(2) {
                        let ((xa, ya), (xb, yb)) = (w[0], w[1]);
                        // Dashes two cells long, two cells apart.
                        if tr.dashed && ((xa - t0) / dash_every).floor() as i64 % 2 == 1 {
                            continue;
                        }
                        ctx.draw(&Segment::new(
                            xa,
                            ya.clamp(lo, hi),
                            xb,
                            yb.clamp(lo, hi),
                            tr.color,
                        ));
                    }
                }
            })
            .render(plot, buf);
    }
}

/// A legend for a title: `━ y` per entry, each in its trace's colour.
fn legend(entries: &[(&str, &str, Style)]) -> Line<'static> {
    let mut spans = Vec::new();
    for (mark, name, style) in entries {
        spans.push(Span::styled(format!(" {mark}{name}"), *style));
    }
    spans.push(Span::raw(" "));
    Line::from(spans).right_aligned()
}

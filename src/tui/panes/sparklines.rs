//! |e| = |y − y_m| and |V| over the window as sparklines: how tracking error and effort
//! move together. Four rows under the plots on a tall screen, or one above the other at the
//! foot of the side column when it has rows to spare; one row, the largest value before each
//! line, on a short one.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::Span;
use ratatui::widgets::{Block, Borders, Sparkline, Widget};

use crate::session::feed::{Bucket, View};
use crate::tui::theme::THEME;

/// |e| beside |V|, half the width each (`stacked`: one above the other, half the height
/// each); `compact` for the one-row form.
pub struct Sparklines<'a> {
    pub view: &'a View,
    pub compact: bool,
    pub stacked: bool,
}

impl Sparklines<'_> {
    /// The largest of `get` over the window, and the window in `width` bins of its largest
    /// value (scaled to integers for the sparkline).
    fn data(&self, get: fn(&Bucket) -> f64, width: u16) -> (f64, Vec<u64>) {
        let cols = &self.view.columns;
        let max = cols.iter().map(get).fold(0.0, f64::max);
        let width = usize::from(width.max(1));
        let bins = (0..width)
            .map(|i| {
                let (a, b) = (
                    i * cols.len() / width,
                    ((i + 1) * cols.len() / width).max(i * cols.len() / width + 1),
                );
                cols.get(a..b.min(cols.len()))
                    .unwrap_or(&[])
                    .iter()
                    .map(get)
                    .fold(0.0, f64::max)
            })
            .map(|x| (x * 1e5).round().max(0.0) as u64)
            .collect();
        (max, bins)
    }

    fn one(&self, area: Rect, buf: &mut Buffer, line: &One) {
        let One {
            name,
            get,
            unit,
            decimals,
            style,
        } = *line;
        // The layout gives an empty area on a terminal too small for the pane (and one
        // below the screen's last row, where a write would be outside the buffer).
        if area.is_empty() || !buf.area.contains(area.as_position()) {
            return;
        }
        if self.compact {
            let label_text = format!(" {name}≤{:.decimals$} {unit} ", self.data(get, 1).0);
            let label = Span::styled(label_text, style);
            let lw = (label.width() as u16).min(area.width);
            buf.set_span(area.x, area.y, &label, lw);
            let rest = Rect {
                x: area.x + lw,
                width: area.width - lw,
                ..area
            };
            let (_, bins) = self.data(get, rest.width);
            Sparkline::default()
                .data(&bins)
                .style(style)
                .render(rest, buf);
        } else {
            let (max, bins) = self.data(get, area.width);
            Sparkline::default()
                .block(
                    Block::new()
                        .borders(Borders::TOP)
                        .title(format!(" {name} (max {max:.decimals$} {unit}) ")),
                )
                .data(&bins)
                .style(style)
                .render(area, buf);
        }
    }
}

/// One of the two sparklines: its name, what it plots, the unit and decimals of its largest
/// value, its colour.
#[derive(Clone, Copy)]
struct One {
    name: &'static str,
    get: fn(&Bucket) -> f64,
    unit: &'static str,
    decimals: usize,
    style: ratatui::style::Style,
}

impl Widget for Sparklines<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let halves = [Constraint::Percentage(50), Constraint::Percentage(50)];
        let [a, b] = if self.stacked {
            Layout::vertical(halves).areas(area)
        } else {
            Layout::horizontal(halves).areas(area)
        };
        let e = One {
            name: "|e|",
            get: |c| c.e_abs,
            unit: "mm",
            decimals: 4,
            style: THEME.error,
        };
        let v = One {
            name: "|V|",
            get: |c| c.v_abs,
            unit: "V",
            decimals: 3,
            style: THEME.voltage,
        };
        self.one(a, buf, &e);
        self.one(b, buf, &v);
    }
}

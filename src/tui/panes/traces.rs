//! The displacement plot: the measured y against the model output y_m it should follow, and
//! the reference r on request, over the chosen window.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Block, Chart, Dataset, GraphType, Widget};

use super::{bounds, marker, series, time_axis, value_axis};
use crate::session::feed::View;
use crate::tui::theme::THEME;
use crate::units::format_duration;

/// y, y_m (and r) over `view`; the title names the window the keys chose.
pub struct TracePane<'a> {
    pub view: &'a View,
    pub window_s: f64,
    pub show_r: bool,
    pub braille: bool,
}

impl Widget for TracePane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let v = self.view;
        let y = series(v, |b| b.y);
        let ym = series(v, |b| b.ym);
        let r = if self.show_r {
            series(v, |b| b.r)
        } else {
            Vec::new()
        };
        let (lo, hi) = bounds(&[&y, &ym, &r], 0.1);
        let line = |name: &'static str, data, style| {
            Dataset::default()
                .name(name)
                .marker(marker(self.braille))
                .graph_type(GraphType::Line)
                .style(style)
                .data(data)
        };
        let mut sets = vec![line("y_m", &ym, THEME.y_m), line("y", &y, THEME.y)];
        if self.show_r {
            sets.push(line("r", &r, THEME.r));
        }
        Chart::new(sets)
            .block(Block::bordered().title(format!(
                " displacement [mm]  window {} ",
                format_duration(self.window_s)
            )))
            .x_axis(time_axis(v.window))
            .y_axis(value_axis(lo, hi, "mm"))
            .render(area, buf);
    }
}

//! The displacement plot: the measured y against the model output y_m it should follow, and
//! the reference r on request, over the chosen window. y_m is drawn dashed over y, so where
//! the two agree both still show; the legend on the border names the colours.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Block, Widget};

use super::{bounds, legend, marker, series, Plot, Trace};
use crate::session::feed::View;
use crate::tui::theme::THEME;
use crate::units::{format_duration, DurationStyle};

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
        let range = bounds(&[&y, &ym, &r], 0.1);
        let color = |s: ratatui::style::Style| s.fg.unwrap_or_default();
        let mut traces = Vec::new();
        let mut entries = vec![("━", "y", THEME.y), ("╍", "y_m", THEME.y_m)];
        if self.show_r {
            traces.push(Trace {
                pts: &r,
                color: color(THEME.r),
                dashed: false,
            });
            entries.push(("━", "r", THEME.r));
        }
        traces.push(Trace {
            pts: &y,
            color: color(THEME.y),
            dashed: false,
        });
        traces.push(Trace {
            pts: &ym,
            color: color(THEME.y_m),
            dashed: true,
        });
        let block = Block::bordered()
            .title(format!(
                " displacement [mm] {} ",
                format_duration(self.window_s, DurationStyle::Typed)
            ))
            .title_top(legend(&entries));
        Plot {
            block,
            window: v.window,
            range,
            marker: marker(self.braille),
            traces,
            levels: Vec::new(),
            axis: THEME.axis,
        }
        .render(area, buf);
    }
}

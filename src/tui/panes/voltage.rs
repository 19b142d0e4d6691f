//! The voltage plot, with the limit the guard clips to and the warning level drawn across it,
//! so how close the controller runs to either reads at a glance.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Block, Chart, Dataset, GraphType, Widget};

use super::{marker, series, time_axis, value_axis};
use crate::experiment::runner::RunInfo;
use crate::session::feed::View;
use crate::tui::theme::THEME;

/// V over `view` between ±limit and ±warn of `info`.
pub struct VoltagePane<'a> {
    pub view: &'a View,
    pub info: &'a RunInfo,
    pub braille: bool,
}

impl Widget for VoltagePane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let (v, info) = (self.view, self.info);
        let pts = series(v, |b| b.v);
        let [t0, t1] = v.window;
        let hline = |level: f64| vec![(t0, level), (t1, level)];
        let limit_hi = hline(info.v_limit);
        let limit_lo = hline(-info.v_limit);
        let warn_hi = hline(info.v_warn);
        let warn_lo = hline(-info.v_warn);
        let line = |name: &'static str, data, style| {
            Dataset::default()
                .name(name)
                .marker(marker(self.braille))
                .graph_type(GraphType::Line)
                .style(style)
                .data(data)
        };
        let sets = vec![
            line("±limit", &limit_hi, THEME.v_limit),
            line("", &limit_lo, THEME.v_limit),
            line("±warn", &warn_hi, THEME.v_warn),
            line("", &warn_lo, THEME.v_warn),
            line("V", &pts, THEME.voltage),
        ];
        let top = info.v_limit * 1.1;
        Chart::new(sets)
            .block(Block::bordered().title(" voltage [V] "))
            .x_axis(time_axis(v.window))
            .y_axis(value_axis(-top, top, "V"))
            .render(area, buf);
    }
}

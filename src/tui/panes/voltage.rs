//! The voltage plot, fitted to the signal (a 0.2 V command fills the pane) or, with `v`, fixed
//! at ±limit; the limit the guard clips to and the warning level are drawn across it and
//! labelled whenever they are in view, so how close the controller runs to either reads at a
//! glance.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Block, Widget};

use super::{bounds, legend, marker, series, Level, Plot, Trace};
use crate::experiment::runner::RunInfo;
use crate::session::feed::View;
use crate::tui::theme::THEME;

/// V over `view`, with ±limit and ±warn of `info`; `fixed` for the ±limit axis.
pub struct VoltagePane<'a> {
    pub view: &'a View,
    pub info: &'a RunInfo,
    pub braille: bool,
    pub fixed: bool,
}

impl Widget for VoltagePane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let (v, info) = (self.view, self.info);
        let pts = series(v, |b| b.v);
        let range = if self.fixed {
            let top = info.v_limit * 1.1;
            (-top, top)
        } else {
            bounds(&[&pts], 0.1)
        };
        let level = |value: f64, style| Level {
            value,
            style,
            label: format!("{value:+.2}"),
        };
        let levels = vec![
            level(info.v_warn, THEME.v_warn),
            level(-info.v_warn, THEME.v_warn),
            level(info.v_limit, THEME.v_limit),
            level(-info.v_limit, THEME.v_limit),
        ];
        let title = if self.fixed {
            " voltage [V] ±limit "
        } else {
            " voltage [V] "
        };
        let warn = format!("{} V", info.v_warn);
        let block = Block::bordered().title(title).title_top(legend(&[
            ("━", "V", THEME.voltage),
            ("━", "limit", THEME.v_limit),
            ("━", &warn, THEME.v_warn),
        ]));
        Plot {
            block,
            window: v.window,
            range,
            marker: marker(self.braille),
            traces: vec![Trace {
                pts: &pts,
                color: THEME.voltage.fg.unwrap_or_default(),
                dashed: false,
            }],
            levels,
            axis: THEME.axis,
        }
        .render(area, buf);
    }
}

//! |e| = |y − y_m| and |V| over the window as sparklines: how tracking error and effort
//! move together, in four rows under the plots.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::widgets::{Block, Borders, Sparkline, Widget};

use crate::session::feed::{Bucket, View};
use crate::tui::theme::THEME;

/// |e| (titled with its largest value) beside |V|, half the width each.
pub struct Sparklines<'a> {
    pub view: &'a View,
}

impl Widget for Sparklines<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let [a, b] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)])
            .areas(area);
        let scaled = |get: fn(&Bucket) -> f64, scale: f64| -> Vec<u64> {
            self.view
                .columns
                .iter()
                .map(|c| (get(c) * scale).round().max(0.0) as u64)
                .collect()
        };
        let e: Vec<u64> = scaled(|c| c.e_abs, 1e4);
        let e_max = e.iter().copied().max().unwrap_or(0) as f64 / 1e4;
        let vv: Vec<u64> = scaled(|c| c.v_abs, 1e4);
        Sparkline::default()
            .block(
                Block::new()
                    .borders(Borders::TOP)
                    .title(format!(" |e| (max {e_max:.4} mm) ")),
            )
            .data(&e)
            .style(THEME.error)
            .render(a, buf);
        Sparkline::default()
            .block(Block::new().borders(Borders::TOP).title(" |V| "))
            .data(&vv)
            .style(THEME.voltage)
            .render(b, buf);
    }
}

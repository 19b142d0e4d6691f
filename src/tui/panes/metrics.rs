//! The paper's figures of merit, e_a and e_m (eq. 34–35), one row per checkpoint and the
//! rolling value of the last window under them: the numbers a run is judged by.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Rect};
use ratatui::widgets::{Block, Row, Table, Widget};

use crate::session::feed::Shared;
use crate::tui::theme::THEME;

/// The latest checkpoints that fit, then the rolling e_a / e_m.
pub struct MetricsPane<'a> {
    pub shared: &'a Shared,
}

impl Widget for MetricsPane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        let header = Row::new(["t0 [h]", "e_a [%]", "e_m [%]", "max|V|"]).style(THEME.heading);
        let mut rows: Vec<Row> = s
            .checkpoints
            .iter()
            .map(|c| {
                Row::new([
                    format!("{:.2}", c.t_h),
                    format!("{:.2}", 100.0 * c.e_a),
                    format!("{:.2}", 100.0 * c.e_m),
                    format!("{:.3}", c.v_max),
                ])
            })
            .collect();
        let visible = area.height.saturating_sub(4) as usize;
        if rows.len() > visible {
            rows.drain(..rows.len() - visible);
        }
        if let Some((a, m)) = s.live.and_then(|l| l.rolling) {
            rows.push(
                Row::new([
                    "last T".to_string(),
                    format!("{:.2}", 100.0 * a),
                    format!("{:.2}", 100.0 * m),
                    String::new(),
                ])
                .style(THEME.rolling),
            );
        }
        let widths = [
            Constraint::Length(7),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(7),
        ];
        Table::new(rows, widths)
            .header(header)
            .block(Block::bordered().title(" e_a, e_m (34-35) every 30 min "))
            .render(area, buf);
    }
}

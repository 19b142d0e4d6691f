//! The voltage the actuator sees now and what the guard has counted (largest |V|, saturated
//! samples, time above the warning level) and, when there is room, the serial link's
//! counters: sustained high voltage damages a polymer actuator, so this pane stays in view.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::Line;
use ratatui::widgets::{Block, Paragraph, Widget, Wrap};

use crate::session::feed::Shared;
use crate::tui::theme::THEME;

/// The guard's figures; `short` leaves out the link counters.
pub struct SafetyPane<'a> {
    pub shared: &'a Shared,
    pub short: bool,
}

impl Widget for SafetyPane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        let (v_now, g) = match (s.last, s.live) {
            (Some(r), Some(l)) => (r.v_V, l.guard),
            _ => (0.0, Default::default()),
        };
        let danger = v_now.abs() > s.info.v_warn;
        let style = if danger { THEME.danger } else { THEME.plain };
        let mut lines = vec![
            Line::styled(
                format!(" V now {:+.4} V   max |V| {:.4} V", v_now, g.v_max_abs),
                style,
            ),
            Line::from(format!(" saturated samples {}", g.saturated_samples)),
            Line::from(format!(
                " above {} V: {:.2} s (longest {:.2} s)",
                s.info.v_warn, g.above_warn_s, g.longest_above_warn_s
            )),
        ];
        if !self.short {
            if let Some(l) = s.live {
                let c = l.counters;
                lines.push(Line::from(format!(
                    " link: crc {} gaps {} late {}",
                    c.crc_errors, c.sequence_gaps, c.late_answers
                )));
            }
        }
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(
                Block::bordered().title(format!(" voltage safety (limit ±{} V) ", s.info.v_limit)),
            )
            .render(area, buf);
    }
}

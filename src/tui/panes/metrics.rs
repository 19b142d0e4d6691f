//! The paper's figures of merit, e_a and e_m (eq. 34–35), one row per checkpoint (t0 as
//! h:mm:ss, at the spacing the profile sets) and the rolling value of the last window T under
//! them, each with the largest |V| over its window: the numbers a run is judged by. A serial
//! plant's link counters go on its lower border.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Rect};
use ratatui::widgets::{Block, Row, Table, Widget};

use super::hms;
use crate::session::feed::Shared;
use crate::tui::theme::THEME;
use crate::units::{format_duration, DurationStyle};

/// The latest checkpoints that fit, then the rolling e_a / e_m; `v_max_last_t` is the
/// largest |V| over the last T (from the screen's history).
pub struct MetricsPane<'a> {
    pub shared: &'a Shared,
    pub v_max_last_t: Option<f64>,
}

impl Widget for MetricsPane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        // RMS V too when there is room.
        let wide = area.width >= 42;
        let mut head = vec!["t0", "e_a [%]", "e_m [%]", "max [V]"];
        if wide {
            head.push("RMS [V]");
        }
        let header = Row::new(head).style(THEME.heading);
        // The last T before the end is labelled on a line of its own above its start time.
        let mut rows: Vec<Row> = s
            .checkpoints
            .iter()
            .map(|c| {
                let t0 = if c.final_window {
                    format!("final T\n{}", hms(c.t0_s))
                } else {
                    hms(c.t0_s)
                };
                let mut cells = vec![
                    t0,
                    format!("{:.2}", 100.0 * c.e_a),
                    format!("{:.2}", 100.0 * c.e_m),
                    format!("{:.3}", c.v_max),
                ];
                if wide {
                    cells.push(format!("{:.3}", c.v_rms));
                }
                let lines = if c.final_window { 2 } else { 1 };
                Row::new(cells).height(lines)
            })
            .collect();
        let final_extra = usize::from(s.checkpoints.last().is_some_and(|c| c.final_window));
        let visible = (area.height.saturating_sub(4) as usize).saturating_sub(final_extra);
        if rows.len() > visible {
            rows.drain(..rows.len() - visible);
        }
        if let Some((a, m)) = s.live.and_then(|l| l.rolling) {
            rows.push(
                Row::new(vec![
                    "last T".to_string(),
                    format!("{:.2}", 100.0 * a),
                    format!("{:.2}", 100.0 * m),
                    self.v_max_last_t
                        .map(|v| format!("{v:.3}"))
                        .unwrap_or_default(),
                ])
                .style(THEME.rolling),
            );
        }
        let mut widths = vec![
            Constraint::Length(8),
            Constraint::Length(7),
            Constraint::Length(7),
            Constraint::Length(7),
        ];
        if wide {
            widths.push(Constraint::Length(7));
        }
        let every = format_duration(s.info.checkpoint_every_s, DurationStyle::Typed);
        let title = if area.width >= 40 {
            format!(
                " e_a, e_m (34-35) every {every}, T = {} ",
                format_duration(s.info.metric_window_s, DurationStyle::Typed)
            )
        } else {
            format!(" e_a, e_m (34-35) every {every} ")
        };
        let mut block = Block::bordered().title(title);
        if let Some(link) = super::safety::link_line(s, area.width) {
            block = block.title_bottom(link);
        }
        Table::new(rows, widths)
            .header(header)
            .column_spacing(1)
            .block(block)
            .render(area, buf);
    }
}

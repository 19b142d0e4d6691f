//! The paper's figures of merit, e_a and e_m (eq. 34–35), one row per checkpoint (t0 as
//! h:mm:ss, at the spacing the profile sets, named in the title with the window T) and the
//! rolling value of the last window T under them, each with the largest |V| and the RMS of V
//! over its window: the numbers a run is judged by. A narrow side column (80×24) sets the
//! same columns with shorter headings and numbers of at most five characters. A serial
//! plant's link counters go on its lower border.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Rect};
use ratatui::widgets::{Block, Row, Table, Widget};

use super::hms;
use crate::session::feed::Shared;
use crate::tui::theme::THEME;
use crate::units::{format_duration, DurationStyle};

/// The latest checkpoints that fit, then the rolling e_a / e_m; `v_max_last_t` and
/// `v_rms_last_t` are the largest |V| and the RMS of V over the last T (from the screen's
/// history).
pub struct MetricsPane<'a> {
    pub shared: &'a Shared,
    pub v_max_last_t: Option<f64>,
    pub v_rms_last_t: Option<f64>,
}

/// From this width the headings carry their units in brackets (`e_a [%]`).
const WIDE: u16 = 42;

/// A percentage in at most five characters: `1.02`, `12.34`, `123.4`, `1234`.
fn percent(x: f64) -> String {
    let p = 100.0 * x;
    if p.abs() < 99.995 {
        format!("{p:.2}")
    } else if p.abs() < 999.95 {
        format!("{p:.1}")
    } else if p.abs() < 99_999.5 {
        format!("{p:.0}")
    } else {
        format!("{p:.0e}")
    }
}

/// A voltage in at most five characters (the guard's limit is at most 10 V).
fn volts(v: f64) -> String {
    if v.abs() < 9.9995 {
        format!("{v:.3}")
    } else {
        format!("{v:.2}")
    }
}

impl MetricsPane<'_> {
    /// The rows the table takes now: borders, heading, every checkpoint so far (the final
    /// window on two lines) and the last T. A tall screen gives the pane no more than this,
    /// and the rest of the side column to the sparklines: it grows a row per checkpoint,
    /// never with empty rows waiting for them.
    pub fn rows_needed(s: &Shared) -> u16 {
        let last_final = s.checkpoints.last().is_some_and(|c| c.final_window);
        let rows = s.checkpoints.len().min(1000) + usize::from(last_final);
        rows as u16 + 4
    }
}

impl Widget for MetricsPane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        let wide = area.width >= WIDE;
        let head = if wide {
            ["t0", "e_a [%]", "e_m [%]", "max [V]", "RMS [V]"]
        } else {
            ["t0", "e_a%", "e_m%", "max V", "RMS V"]
        };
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
                let cells = vec![
                    t0,
                    percent(c.e_a),
                    percent(c.e_m),
                    volts(c.v_max),
                    volts(c.v_rms),
                ];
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
            let v = |x: Option<f64>| x.map(volts).unwrap_or_default();
            rows.push(
                Row::new(vec![
                    "last T".to_string(),
                    percent(a),
                    percent(m),
                    v(self.v_max_last_t),
                    v(self.v_rms_last_t),
                ])
                .style(THEME.rolling),
            );
        }
        // t0 takes 8 (`71:30:00`, `final T`); the numbers 7 with units, 5 without.
        let num = if wide { 7 } else { 5 };
        let mut widths = vec![Constraint::Length(8)];
        widths.extend([Constraint::Length(num); 4]);
        let every = format_duration(s.info.checkpoint_every_s, DurationStyle::Typed);
        let window = format_duration(s.info.metric_window_s, DurationStyle::Typed);
        let title = if wide {
            format!(" e_a, e_m (34-35) every {every}, T = {window} ")
        } else {
            format!(" e_a e_m every {every}, T = {window} ")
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_fit_five_characters() {
        for (x, want) in [
            (0.0102, "1.02"),
            (0.1234, "12.34"),
            (1.234, "123.4"),
            (12.34, "1234"),
        ] {
            assert_eq!(percent(x), want);
        }
        assert!(percent(1e4).chars().count() <= 5, "{}", percent(1e4));
        assert_eq!(volts(0.7214), "0.721");
        assert_eq!(volts(10.0), "10.00");
    }
}

//! The top line: the run's state, how far it has got and how much is left, how well the loop
//! keeps time, dropped samples, the log. On a narrow terminal the fields go in the reverse of
//! that order (the name first), never cut; who ran what is on the info line and in the help.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::Span;
use ratatui::widgets::{Paragraph, Widget};

use super::{fit, hms};
use crate::session::feed::Shared;
use crate::tui::mode::State;
use crate::tui::theme::THEME;
use crate::units::{format_duration, DurationStyle};

/// The status of `shared` in `state`; `frozen` when the panes show a frozen snapshot.
pub struct StatusLine<'a> {
    pub shared: &'a Shared,
    pub state: &'a State,
    pub frozen: bool,
}

impl Widget for StatusLine<'_> {
    /// The status line's pieces with their priorities, in the order they appear; `fit` drops the
    /// lowest-priority pieces that do not fit. One piece, so the order on the screen and the order
    /// here are the same.
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        let info = &s.info;
        let (k, total, timing, dropped) = match s.live {
            Some(l) => (l.k, l.total, l.timing, l.dropped),
            None => (
                0,
                (info.duration_s / info.h).round() as u64,
                Default::default(),
                0,
            ),
        };
        let elapsed = k as f64 * info.h;
        // A replay's total is its log's length (unknown until the scan or the player gets
        // there), a run's its planned length.
        let planned = if self.state.replay {
            self.state.log_length_s
        } else {
            Some(total as f64 * info.h)
        };
        let state_style = if self.state.alarm {
            THEME.warning
        } else if s.ended.is_some() {
            THEME.ended
        } else {
            THEME.running
        };
        let mut state = vec![Span::styled(format!(" {} ", self.state.word), state_style)];
        if self.frozen {
            state.push(Span::raw(" "));
            state.push(Span::styled(" FROZEN ", THEME.frozen));
        }
        let mut pieces = vec![
            (
                5,
                vec![Span::styled(" ppybench ", THEME.brand), Span::raw(" ")],
            ),
            (0, state),
            (
                1,
                vec![Span::raw(format!(
                    " {} / {}",
                    format_duration(elapsed, DurationStyle::Clock),
                    planned.map_or("…".into(), |p| format_duration(p, DurationStyle::Clock))
                ))],
            ),
        ];
        if let (None, Some(planned)) = (&s.ended, planned) {
            pieces.push((
                1,
                vec![Span::raw(format!("  {} left", hms(planned - elapsed)))],
            ));
        }
        if timing.achieved_hz > 0.0 && self.state.replay {
            // Plant seconds per wall second: what a replay's pace means to its viewer.
            let speed = timing.achieved_hz * info.h;
            let speed = if speed >= 100.0 {
                format!("{speed:.0}")
            } else {
                format!("{speed:.1}")
            };
            pieces.push((2, vec![Span::raw(format!("  replay ×{speed}"))]));
        } else if timing.achieved_hz > 0.0 {
            pieces.push((
                2,
                vec![Span::raw(format!("  {:.1} Hz", timing.achieved_hz))],
            ));
        }
        let dropped_style = if dropped > 0 {
            THEME.danger
        } else {
            THEME.plain
        };
        pieces.push((
            3,
            vec![Span::styled(format!("  dropped {dropped}"), dropped_style)],
        ));
        let log = match &info.log_path {
            Some(p) => p.display().to_string(),
            None => "no log".into(),
        };
        let used: usize = pieces
            .iter()
            .filter(|(p, _)| *p < 4)
            .flat_map(|(_, s)| s)
            .map(Span::width)
            .sum();
        let room = (area.width as usize).saturating_sub(used + 2);
        // The file's name survives a long path: `…/run.csv`.
        let log = if log.chars().count() <= room {
            log
        } else {
            let name = info
                .log_path
                .as_ref()
                .and_then(|p| p.file_name())
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or(log);
            format!("…/{name}")
        };
        pieces.push((4, vec![Span::raw(format!("  {log}"))]));
        Paragraph::new(fit(area.width, pieces)).render(area, buf);
    }
}

//! The top line: which run this is (plant, controller, profile, log), how far it has got and
//! how well the loop keeps time, with the `FROZEN` and `ENDED` markers first so a narrow
//! terminal cuts the figures, not the markers.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Paragraph, Widget};

use crate::session::feed::Shared;
use crate::tui::theme::THEME;
use crate::units::format_clock;

/// The status of `shared`; `frozen` when the screen shows a frozen snapshot.
pub struct StatusLine<'a> {
    pub shared: &'a Shared,
    pub frozen: bool,
}

impl Widget for StatusLine<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        Paragraph::new(self.line()).render(area, buf);
    }
}

impl StatusLine<'_> {
    fn line(&self) -> Line<'static> {
        let s = self.shared;
        let info = &s.info;
        let (k, total, timing, dropped) = match s.live {
            Some(l) => (l.k, l.total, l.timing, l.dropped),
            None => (0, 0, Default::default(), 0),
        };
        let elapsed = k as f64 * info.h;
        let log = info
            .log_path
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "no log".into());
        let mut spans = vec![Span::styled(" ppybench ", THEME.brand)];
        if self.frozen {
            spans.push(Span::styled(" FROZEN ", THEME.frozen));
        }
        if let Some(reason) = &s.ended {
            spans.push(Span::styled(format!(" ENDED: {reason} "), THEME.ended));
        }
        spans.push(Span::raw(format!(
            " {} | {} | {} | {} / {} | {:.1} Hz | jitter p99 {:.2} ms | dropped {} | {}",
            // The plant's one-line description starts with its short name.
            info.plant.split(':').next().unwrap_or(&info.plant),
            info.controller,
            info.profile,
            format_clock(elapsed),
            format_clock(total as f64 * info.h),
            timing.achieved_hz,
            timing.jitter_p99_s * 1e3,
            dropped,
            log
        )));
        Line::from(spans)
    }
}

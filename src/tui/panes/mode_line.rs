//! The mode's own line under the status line (replay: playing or paused, speed, position),
//! shown when no warning needs the row.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Paragraph, Widget};

use crate::tui::theme::THEME;

/// A mode line's text, as [`Mode::line`](crate::tui::mode::Mode::line) wrote it.
pub struct ModeLine<'a> {
    pub text: &'a str,
}

impl Widget for ModeLine<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        Paragraph::new(self.text)
            .style(THEME.mode_line)
            .render(area, buf);
    }
}

//! The mode's own line under the status line (replay: playing or paused, speed, position),
//! shown when no warning needs the row.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Paragraph, Widget};

use super::fit;
use crate::tui::mode::ModeText;
use crate::tui::theme::THEME;
use ratatui::text::Span;

/// A mode line's text, as [`Mode::line`](crate::tui::mode::Mode::line) wrote it: the pieces
/// that fit the width, by their priority.
pub struct ModeLine<'a> {
    pub text: &'a ModeText,
}

impl Widget for ModeLine<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let pieces = self
            .text
            .0
            .iter()
            .map(|(p, s)| (*p, vec![Span::raw(s.clone())]))
            .collect();
        Paragraph::new(fit(area.width, pieces))
            .style(THEME.mode_line)
            .render(area, buf);
    }
}

/// The most used keys, on a tall screen's reserved line while it has nothing else to say.
pub struct KeyHint;

impl Widget for KeyHint {
    fn render(self, area: Rect, buf: &mut Buffer) {
        Paragraph::new(" ? keys · space freeze · + - window · r reference · v voltage axis")
            .style(THEME.note)
            .render(area, buf);
    }
}

//! The `?` popup: every key the screen answers to, the common ones and then the mode's, so
//! the help is always the key table actually in force.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, Paragraph, Widget};

use crate::tui::theme::THEME;

/// Key tables (keys, what they do), listed in order in a box centred on the area given.
pub struct HelpPopup<'a> {
    pub tables: &'a [&'a [(&'a str, &'a str)]],
}

impl Widget for HelpPopup<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let lines: Vec<Line> = self
            .tables
            .iter()
            .flat_map(|t| t.iter())
            .map(|(k, what)| {
                Line::from(vec![
                    Span::styled(format!(" {k:<14}"), THEME.key),
                    Span::raw(*what),
                ])
            })
            .collect();
        let h = (lines.len() as u16 + 2).min(area.height);
        let w = 70.min(area.width);
        let popup = Rect {
            x: area.x + (area.width - w) / 2,
            y: area.y + (area.height - h) / 2,
            width: w,
            height: h,
        };
        Clear.render(popup, buf);
        Paragraph::new(lines)
            .block(Block::bordered().title(" keys "))
            .render(popup, buf);
    }
}

//! The `?` popup: every key the screen answers to, the mode's and then the common ones, so the
//! help is always the key table actually in force; under them, the run in full (the plant's
//! whole description, which no status line has room for).

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, Paragraph, Widget, Wrap};

use crate::tui::theme::THEME;

/// Key tables (keys, what they do), listed in order in a box centred on the area given, and
/// lines `about` the run under them.
pub struct HelpPopup<'a> {
    pub tables: &'a [&'a [(&'a str, &'a str)]],
    pub about: Vec<String>,
}

impl Widget for HelpPopup<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let w = 78.min(area.width);
        let inner = usize::from(w.saturating_sub(2)).max(1);
        // Word wrapping may take a row more per line than its characters need.
        let rows_of = |n: usize| n.div_ceil(inner).max(1) + usize::from(n > inner);
        let mut rows = 0;
        let mut lines: Vec<Line> = Vec::new();
        for (k, what) in self.tables.iter().flat_map(|t| t.iter()) {
            let line = Line::from(vec![
                Span::styled(format!(" {k:<14}"), THEME.key),
                Span::raw(*what),
            ]);
            rows += rows_of(line.width());
            lines.push(line);
        }
        if !self.about.is_empty() {
            lines.push(Line::from(""));
            rows += 1;
            for a in &self.about {
                rows += rows_of(a.chars().count() + 1);
                lines.push(Line::styled(format!(" {a}"), THEME.note));
            }
        }
        let h = (rows as u16 + 2).min(area.height);
        let popup = Rect {
            x: area.x + (area.width - w) / 2,
            y: area.y + (area.height - h) / 2,
            width: w,
            height: h,
        };
        Clear.render(popup, buf);
        Paragraph::new(lines)
            .wrap(Wrap { trim: false })
            .block(Block::bordered().title(" keys "))
            .render(popup, buf);
    }
}

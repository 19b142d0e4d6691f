//! The `?` popup: every key the screen answers to, the mode's and then the common ones, so the
//! help is always the key table actually in force; under them, the run in full (the plant's
//! whole description, which no status line has room for).

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, Paragraph, Widget};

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
        let mut lines: Vec<Line> = Vec::new();
        for (k, what) in self.tables.iter().flat_map(|t| t.iter()) {
            // A key wider than its column still leaves a space before what it does; what it
            // does wraps under itself, never under the keys or against the border.
            let key = format!(" {k:<15} ");
            let indent = key.chars().count();
            let mut rows = wrap(what, inner.saturating_sub(indent + 1)).into_iter();
            let first = rows.next().unwrap_or_default();
            lines.push(Line::from(vec![
                Span::styled(key, THEME.key),
                Span::raw(first),
            ]));
            lines.extend(rows.map(|r| Line::raw(format!("{:indent$}{r}", ""))));
        }
        if !self.about.is_empty() {
            lines.push(Line::from(""));
            for a in &self.about {
                for r in wrap(a, inner.saturating_sub(2)) {
                    lines.push(Line::styled(format!(" {r}"), THEME.note));
                }
            }
        }
        let h = (lines.len() as u16 + 2).min(area.height);
        let popup = Rect {
            x: area.x + (area.width - w) / 2,
            y: area.y + (area.height - h) / 2,
            width: w,
            height: h,
        };
        // A cleared margin round the box where there is room: its border never runs into the
        // borders of the panes behind it.
        let (x, y) = (
            popup.x.saturating_sub(1).max(area.x),
            popup.y.saturating_sub(1).max(area.y),
        );
        let margin = Rect {
            x,
            y,
            width: (popup.right() + 1).min(area.right()) - x,
            height: (popup.bottom() + 1).min(area.bottom()) - y,
        };
        Clear.render(margin, buf);
        Paragraph::new(lines)
            .block(Block::bordered().title(" keys "))
            .render(popup, buf);
    }
}

/// `text` in rows of at most `width` characters, broken between words (a word longer than a
/// row is cut).
fn wrap(text: &str, width: usize) -> Vec<String> {
    let width = width.max(1);
    let mut rows = vec![String::new()];
    for word in text.split_whitespace() {
        let mut word: Vec<char> = word.chars().collect();
        loop {
            let row = rows.last_mut().expect("rows starts with one");
            let used = row.chars().count();
            let gap = usize::from(used > 0);
            if used + gap + word.len() <= width {
                if gap == 1 {
                    row.push(' ');
                }
                row.extend(word.iter());
                break;
            }
            if used == 0 {
                // Longer than a row: cut it.
                let rest = word.split_off(width);
                row.extend(word.iter());
                word = rest;
            }
            rows.push(String::new());
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::wrap;

    #[test]
    fn wrapping_breaks_between_words_and_cuts_only_a_word_longer_than_a_row() {
        assert_eq!(
            wrap("stop the run safely", 8),
            ["stop the", "run", "safely"]
        );
        assert_eq!(wrap("abcdefghij k", 4), ["abcd", "efgh", "ij k"]);
        assert_eq!(wrap("", 10), [""]);
        assert_eq!(wrap("one", 3), ["one"]);
    }
}

//! A run that ended on a fault (a plant stop, a safe stop, an error) says so in red over the
//! middle of the screen, the reason in full and wrapped: a serial stall's reason is too long
//! for any status line, and it is the one thing to read.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::Line;
use ratatui::widgets::{Block, Clear, Paragraph, Widget, Wrap};

use crate::experiment::stop::StopReason;
use crate::tui::theme::THEME;

/// The fault `reason`; `leave` is what `q` does here.
pub struct FaultPopup<'a> {
    pub reason: &'a StopReason,
    pub leave: &'a str,
}

impl Widget for FaultPopup<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let w = 64.min(area.width.saturating_sub(2)).max(10);
        let log = match self.reason {
            // Disk full, a size limit, an I/O error: the footer is there only if it fitted.
            StopReason::LogFailed(_) => {
                "0 V was commanded. The log ends at the last whole row written; its footer is \
                 there only if it still fitted; the --summary file, if given, has the reason."
            }
            _ => "0 V was commanded; the log (if any) has its footer.",
        };
        let texts = [
            format!("The run stopped: {}", self.reason),
            String::new(),
            log.into(),
            self.leave.to_string(),
        ];
        // Word wrapping may take a row more per line than the characters need.
        let inner = usize::from(w - 2);
        let rows: usize = texts
            .iter()
            .map(|t| t.chars().count().div_ceil(inner).max(1) + usize::from(t.len() > inner))
            .sum();
        let h = (rows as u16 + 2).min(area.height);
        let text: Vec<Line> = texts.into_iter().map(Line::from).collect();
        let para = Paragraph::new(text).wrap(Wrap { trim: true });
        let popup = Rect {
            x: area.x + (area.width - w) / 2,
            y: area.y + (area.height - h) / 2,
            width: w,
            height: h,
        };
        Clear.render(popup, buf);
        para.block(Block::bordered().title(" FAULT "))
            .style(THEME.warning)
            .render(popup, buf);
    }
}

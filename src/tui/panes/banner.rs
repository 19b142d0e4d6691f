//! The line that must not be missed, across the full width in a row of its own that is always
//! there (a warning never moves the panes): the controller saturating against the voltage
//! limit, or the voltage held above the warning level, which damages the actuator; at the end,
//! that the run ended and how to leave.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Paragraph, Widget};

use crate::experiment::stop::StopReason;
use crate::session::feed::Shared;
use crate::tui::theme::THEME;

/// The banner's text; [`WarningBanner::of`] gives one only when there is something to warn of.
pub struct WarningBanner {
    text: String,
}

impl WarningBanner {
    /// The warning for `s`, if any: saturation first, then sustained high voltage.
    pub fn of(s: &Shared) -> Option<WarningBanner> {
        if s.ended.is_some() {
            return None;
        }
        let (live, last) = (s.live?, s.last?);
        let info = &s.info;
        let text = if live.v_requested.abs() > info.v_limit {
            format!(
                " ⚠ SATURATING: controller asks {:+.3} V, clipped to ±{} V ({} samples so far) ",
                live.v_requested, info.v_limit, live.guard.saturated_samples
            )
        } else if last.v_V.abs() > info.v_warn {
            format!(
                " ⚠ ABOVE {} V for {:.2} s: sustained high voltage damages the actuator ",
                info.v_warn, live.guard.current_above_warn_s
            )
        } else {
            return None;
        };
        Some(WarningBanner { text })
    }

    pub fn text(&self) -> &str {
        &self.text
    }
}

impl Widget for &WarningBanner {
    fn render(self, area: Rect, buf: &mut Buffer) {
        Paragraph::new(self.text.as_str())
            .style(THEME.warning)
            .render(area, buf);
    }
}

/// ` ENDED: completed — q to quit`, in the warning's colours for a fault (the reason in full
/// is then also in the [`FaultPopup`](super::FaultPopup)); `leave` is what `q` does here.
pub struct EndLine<'a> {
    pub reason: &'a StopReason,
    pub leave: &'a str,
}

/// A reason that is neither the planned end nor a stop someone asked for.
pub fn is_fault(reason: &StopReason) -> bool {
    !reason.completed() && !matches!(reason, StopReason::Requested(_))
}

impl Widget for EndLine<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let (word, style) = if is_fault(self.reason) {
            ("FAULT", THEME.warning)
        } else {
            ("ENDED", THEME.end_line)
        };
        let full = format!(" {word}: {} — {} ", self.reason, self.leave);
        // A reason too long for the line is in the popup, whole; never cut here.
        let text = if full.chars().count() <= usize::from(area.width) {
            full
        } else {
            format!(" {word}: the reason is below — {} ", self.leave)
        };
        Paragraph::new(text).style(style).render(area, buf);
    }
}

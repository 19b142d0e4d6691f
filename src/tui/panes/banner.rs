//! The warning that must not be missed, across the full width under the status line: the
//! controller saturating against the voltage limit, or the voltage held above the warning
//! level, which damages the actuator.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Paragraph, Widget};

use crate::session::feed::Shared;
use crate::tui::theme::THEME;

/// The banner's text; [`WarningBanner::of`] gives one only when there is something to warn of.
pub struct WarningBanner {
    text: String,
}

impl WarningBanner {
    /// The warning for `s`, if any: saturation first, then sustained high voltage.
    pub fn of(s: &Shared) -> Option<WarningBanner> {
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

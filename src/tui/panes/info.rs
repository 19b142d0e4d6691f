//! Which run this is and how fast it goes: profile, controller, the plant's short name, the
//! speed achieved against the plant's clock, when it will end on the wall clock, the loop's
//! jitter. The plant's full description is in the `?` help.

use chrono::{DateTime, Local};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::Span;
use ratatui::widgets::{Paragraph, Widget};

use super::fit;
use crate::session::feed::Shared;
use crate::tui::theme::THEME;

/// The info line of `shared` at wall time `now` (for the ETA).
#[derive(Clone, Copy)]
pub struct InfoLine<'a> {
    pub shared: &'a Shared,
    pub now: DateTime<Local>,
}

/// The plant's description up to its first detail: `sim trilayer 'batch-one'`,
/// `serial DAQ on /dev/ttyACM0`.
pub fn plant_name(describe: &str) -> &str {
    let end = [":", " (", ";", ","]
        .iter()
        .filter_map(|sep| describe.find(sep))
        .min()
        .unwrap_or(describe.len());
    describe[..end].trim()
}

impl Widget for InfoLine<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        let info = &s.info;
        let mut pieces = vec![
            (
                1,
                vec![Span::styled(format!(" {}", info.profile), THEME.heading)],
            ),
            (
                0,
                vec![Span::styled(
                    format!(" · {}", info.controller),
                    THEME.heading,
                )],
            ),
            // The plant's name goes before the jitter on a narrow line: it is in the help too,
            // the jitter nowhere else.
            (
                5,
                vec![Span::raw(format!(" · {}", plant_name(&info.plant)))],
            ),
        ];
        if let Some(l) = s.live.filter(|l| l.timing.achieved_hz > 0.0) {
            let speed = l.timing.achieved_hz * l.h;
            let speed = if speed >= 100.0 {
                format!("{speed:.0}")
            } else {
                format!("{speed:.1}")
            };
            pieces.push((2, vec![Span::raw(format!(" · ×{speed}"))]));
            if s.ended.is_none() {
                let left_s = l.total.saturating_sub(l.k) as f64 / l.timing.achieved_hz;
                // A rate from the socket may be tiny: no ETA rather than an overflow.
                let eta = std::time::Duration::try_from_secs_f64(left_s)
                    .ok()
                    .and_then(|d| chrono::Duration::from_std(d).ok())
                    .and_then(|left| self.now.checked_add_signed(left));
                if let Some(eta) = eta {
                    let format = if left_s < 86_400.0 {
                        "%H:%M"
                    } else {
                        "%a %H:%M"
                    };
                    pieces.push((3, vec![Span::raw(format!(" · ETA {}", eta.format(format)))]));
                }
            }
            if l.timing.jitter_p99_s > 0.0 {
                pieces.push((
                    4,
                    vec![Span::raw(format!(
                        " · jitter p99 {:.2} ms",
                        l.timing.jitter_p99_s * 1e3
                    ))],
                ));
            }
        }
        Paragraph::new(fit(area.width, pieces))
            .style(THEME.info)
            .render(area, buf);
    }
}

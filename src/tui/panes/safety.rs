//! The voltage the actuator sees now and what the guard has counted (largest |V|, saturated
//! samples, time above the warning level and its longest stretch), and on its lower border
//! the keys that leave or stop (the bottom right corner of every screen size): sustained high
//! voltage damages a polymer actuator, so this pane stays in view at every size, in four
//! lines that never wrap. The serial link's counters, drawn on the e_a/e_m pane's border for
//! a serial plant, are written here too.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::Line;
use ratatui::widgets::{Block, Paragraph, Widget};

use crate::experiment::stop::StopReason;
use crate::plant::serial::LOOP_ON_DEVICE;
use crate::plant::LinkCounters;
use crate::session::feed::Shared;
use crate::tui::theme::THEME;

/// The guard's figures, and `hint` (the mode's keys to leave) on the border.
pub struct SafetyPane<'a> {
    pub shared: &'a Shared,
    pub hint: &'a str,
}

impl SafetyPane<'_> {
    /// The rows the pane takes.
    pub const ROWS: u16 = 6;
}

impl Widget for SafetyPane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let s = self.shared;
        let (mut v_now, g) = match (s.last, s.live) {
            (Some(r), Some(l)) => (r.v_V, l.guard),
            _ => (0.0, Default::default()),
        };
        // Every way out of a run commands 0 V; only a failed shutdown leaves it unknown.
        if s.ended
            .as_ref()
            .is_some_and(|r| !matches!(r, StopReason::ShutdownFailed { .. }))
        {
            v_now = 0.0;
        }
        let danger = v_now.abs() > s.info.v_warn;
        let style = if danger { THEME.danger } else { THEME.plain };
        let wide = area.width >= 40;
        let first = if wide {
            format!(" V now {:+.4} V   max |V| {:.4} V", v_now, g.v_max_abs)
        } else {
            format!(" V now {:+.4} V  max {:.4} V", v_now, g.v_max_abs)
        };
        let above_style = if g.above_warn_s > 0.0 {
            THEME.danger
        } else {
            THEME.plain
        };
        let lines = vec![
            Line::styled(first, style),
            Line::from(format!(" saturated samples {}", g.saturated_samples)),
            Line::styled(
                format!(" above {} V: {:.2} s", s.info.v_warn, g.above_warn_s),
                above_style,
            ),
            Line::from(format!(" longest above: {:.2} s", g.longest_above_warn_s)),
        ];
        let limit = s.info.v_limit;
        // Where the guard runs, in the title: on the device with its loop (the driver's
        // description says so, crate::plant::serial::driver), shorter where the full one
        // does not fit.
        let title = if s.info.plant.contains(LOOP_ON_DEVICE) {
            let full = format!(" voltage safety (limit ±{limit} V, loop on device) ");
            if full.chars().count() + 2 <= area.width as usize {
                full
            } else {
                format!(" loop on device (limit ±{limit} V) ")
            }
        } else {
            format!(" voltage safety (limit ±{limit} V) ")
        };
        Paragraph::new(lines)
            .block(
                Block::bordered()
                    .title(title)
                    .title_bottom(Line::styled(self.hint, THEME.key)),
            )
            .render(area, buf);
    }
}

/// The link's counters for a border `width` columns wide: for a serial plant (a live run's or
/// a replayed log's), or any plant whose counters are not all zero; in the warning colour when
/// one that means trouble is not zero.
pub fn link_line(s: &Shared, width: u16) -> Option<Line<'static>> {
    let c = s.live.map(|l| l.counters).unwrap_or_default();
    let trouble = c.crc_errors
        + c.sequence_gaps
        + c.late_answers
        + c.missing_samples
        + c.clamped_commands
        + c.device_errors.iter().sum::<u64>()
        > 0
        || c.stop_ack_missing;
    // The serial driver's description starts so (crate::plant::serial::driver).
    let serial = s.info.plant.starts_with("serial");
    if !(serial || trouble) {
        return None;
    }
    let style = if trouble { THEME.p_bound } else { THEME.note };
    let text = link_counters(&c, width.saturating_sub(4) as usize);
    Some(Line::styled(text, style))
}

/// The border's link counters: CRC errors, gaps and late answers always, then those of the
/// others that are not zero, as many as fit in `width` columns (whole, never cut).
fn link_counters(c: &LinkCounters, width: usize) -> String {
    let device_errors: u64 = c.device_errors.iter().sum();
    let mut parts = vec![
        format!("crc {}", c.crc_errors),
        format!("gaps {}", c.sequence_gaps),
        format!("late {}", c.late_answers),
    ];
    for (name, n) in [
        ("miss", c.missing_samples),
        ("clamp", c.clamped_commands),
        ("dev err", device_errors),
    ] {
        if n > 0 {
            parts.push(format!("{name} {n}"));
        }
    }
    if c.stop_ack_missing {
        parts.push("no STOP ack".into());
    }
    let mut out = String::from(" link:");
    for p in parts {
        if out.chars().count() + 1 + p.chars().count() + 1 > width {
            break;
        }
        out.push(' ');
        out.push_str(&p);
    }
    out.push(' ');
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_counters_show_the_nonzero_extras_whole_as_far_as_they_fit() {
        let mut c = LinkCounters {
            crc_errors: 3,
            missing_samples: 12,
            clamped_commands: 5,
            ..Default::default()
        };
        c.device_errors[2] = 1;
        assert_eq!(
            link_counters(&c, 80),
            " link: crc 3 gaps 0 late 0 miss 12 clamp 5 dev err 1 "
        );
        assert_eq!(link_counters(&c, 30), " link: crc 3 gaps 0 late 0 ");
        c.stop_ack_missing = true;
        assert!(link_counters(&c, 80).ends_with("no STOP ack "));
        assert_eq!(
            link_counters(&LinkCounters::default(), 80),
            " link: crc 0 gaps 0 late 0 "
        );
    }
}

//! Where each pane goes: the screen split by its size and nothing else, so a pane is changed
//! in its own file and placed here. Every size has the same rows at the top — the status line,
//! then a reserved line for warnings (the info line and the mode's line share it when there is
//! nothing to warn of; a tall screen gives the info line a row of its own) — so a warning
//! never moves a pane. 80×24 is a first-class size: the side column narrows to 34, the
//! sparklines take one row; at 160 columns and more the side column widens again, and from 30
//! rows up the sparklines get four, or, when the side column has rows to spare beyond the
//! checkpoint table so far, that spare room at its foot (the plots take their rows).

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::widgets::Widget;

use super::app::{App, Snapshot, KEYS};
use super::panes::banner::is_fault;
use super::panes::{
    EndLine, EstimatesPane, FaultPopup, HelpPopup, InfoLine, KeyHint, MetricsPane, ModeLine,
    SafetyPane, Sparklines, StatusLine, TracePane, VoltagePane, WarningBanner,
};

/// The whole screen for one frame: status and warning lines from the live snapshot, the panes
/// from the app's frozen snapshot if frozen, else the live one.
pub struct Screen<'a> {
    app: &'a App,
    live: &'a Snapshot,
    snap: &'a Snapshot,
}

impl<'a> Screen<'a> {
    pub fn new(app: &'a App, live: &'a Snapshot) -> Screen<'a> {
        Screen {
            app,
            live,
            snap: app.frozen.as_ref().unwrap_or(live),
        }
    }
}

/// Below this height the info line shares the reserved row and the sparklines take one row.
pub const TALL: u16 = 30;

/// The fewest spare rows of the side column that take the sparklines (two of four rows).
const SIDE_SPARKS_MIN: u16 = 8;

/// The side column's width for a screen `width` wide.
pub fn side_width(width: u16) -> u16 {
    match width {
        0..100 => 34,
        100..160 => 44,
        _ => 56,
    }
}

impl Widget for Screen<'_> {
    /// The whole screen's geometry in one place: which panes a size gets and their rectangles,
    /// read top to bottom as the screen is (docs/tui.md, "Screen sizes"); each pane draws itself.
    /// Kept as one piece so that a size's layout is read in one pass rather than across helpers.
    fn render(self, area: Rect, buf: &mut Buffer) {
        let (app, live, snap) = (self.app, self.live, self.snap);
        let s = &snap.shared;
        let tall = area.height >= TALL;
        let [status, info, reserved, body] = Layout::vertical([
            Constraint::Length(1),
            Constraint::Length(u16::from(tall)),
            Constraint::Length(1),
            Constraint::Min(0),
        ])
        .areas(area);
        let state = app.mode.state(&live.shared);
        StatusLine {
            shared: &live.shared,
            state: &state,
            frozen: app.frozen.is_some(),
        }
        .render(status, buf);
        let info_line = InfoLine {
            shared: &live.shared,
            now: live.wall,
        };
        if tall {
            info_line.render(info, buf);
        }
        let leave = app.mode.leave();
        let ended = live.shared.ended.as_ref().filter(|_| leave.is_some());
        if let Some(w) = WarningBanner::of(&live.shared) {
            w.render(reserved, buf);
        } else if let (Some(reason), Some(leave)) = (ended, leave) {
            EndLine { reason, leave }.render(reserved, buf);
        } else if !live.mode_line.is_empty() {
            ModeLine {
                text: &live.mode_line,
            }
            .render(reserved, buf);
        } else if !tall {
            info_line.render(reserved, buf);
        } else {
            KeyHint.render(reserved, buf);
        }

        let [left, right] = Layout::horizontal([
            Constraint::Min(20),
            Constraint::Length(side_width(area.width)),
        ])
        .areas(body);
        // The side column's panes at the height they need; on a tall screen what it has to
        // spare goes to the sparklines at its foot, and their rows under the plots to the plots.
        let est_rows = EstimatesPane::rows(s, !tall);
        let table_rows = MetricsPane::rows_needed(s);
        let spare = right
            .height
            .saturating_sub(est_rows + table_rows + SafetyPane::ROWS);
        let side_sparks = tall && spare >= SIDE_SPARKS_MIN;
        let sparks = match (tall, side_sparks) {
            (_, true) => 0,
            (true, false) => 4,
            (false, _) => 1,
        };
        let [traces, volts, spark] = Layout::vertical([
            Constraint::Percentage(60),
            Constraint::Min(5),
            Constraint::Length(sparks),
        ])
        .areas(left);
        TracePane {
            view: &snap.view,
            window_s: app.window_s(),
            show_r: app.show_r,
            braille: app.braille,
        }
        .render(traces, buf);
        VoltagePane {
            view: &snap.view,
            info: &s.info,
            braille: app.braille,
            fixed: app.v_fixed,
        }
        .render(volts, buf);
        let (table, side) = if side_sparks {
            (Constraint::Length(table_rows), Constraint::Min(0))
        } else {
            (Constraint::Min(4), Constraint::Length(0))
        };
        // The safety pane stays at the foot: its border holds the keys that leave.
        let [est, metrics, side_spark, safety] = Layout::vertical([
            Constraint::Length(est_rows),
            table,
            side,
            Constraint::Length(SafetyPane::ROWS),
        ])
        .areas(right);
        Sparklines {
            view: &snap.view,
            compact: !tall,
            stacked: side_sparks,
        }
        .render(if side_sparks { side_spark } else { spark }, buf);
        EstimatesPane {
            shared: s,
            compact: !tall,
        }
        .render(est, buf);
        MetricsPane {
            shared: s,
            v_max_last_t: snap.v_max_last_t,
            v_rms_last_t: snap.v_rms_last_t,
        }
        .render(metrics, buf);
        SafetyPane {
            shared: s,
            hint: app.mode.hint(live.shared.ended.is_some()),
        }
        .render(safety, buf);
        if let (Some(reason), Some(leave)) = (ended, leave) {
            if is_fault(reason) {
                FaultPopup { reason, leave }.render(body, buf);
            }
        }
        if app.help {
            let info = &live.shared.info;
            let about = vec![
                format!("profile {}, controller {}", info.profile, info.controller),
                format!("plant: {}", info.plant),
                match &info.log_path {
                    Some(p) => format!(
                        "log: {}",
                        crate::output::printable(&p.display().to_string())
                    ),
                    None => "no log".into(),
                },
            ];
            HelpPopup {
                tables: &[app.mode.keys(), KEYS],
                about,
            }
            .render(area, buf);
        }
    }
}

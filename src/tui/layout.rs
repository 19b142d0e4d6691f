//! Where each pane goes: the screen split by its size (narrow terminals get a narrower side
//! column, short ones lose the sparklines and the link counters) and nothing else, so a pane
//! is changed in its own file and placed here.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::widgets::Widget;

use super::app::{App, Snapshot, KEYS};
use super::panes::{
    EstimatesPane, HelpPopup, MetricsPane, ModeLine, SafetyPane, Sparklines, StatusLine, TracePane,
    VoltagePane, WarningBanner,
};

/// The whole screen for one frame: the app's frozen snapshot if frozen, else the live one.
pub struct Screen<'a> {
    app: &'a App,
    snap: &'a Snapshot,
}

impl<'a> Screen<'a> {
    pub fn new(app: &'a App, live: &'a Snapshot) -> Screen<'a> {
        Screen {
            app,
            snap: app.frozen.as_ref().unwrap_or(live),
        }
    }
}

impl Widget for Screen<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let (app, snap) = (self.app, self.snap);
        let s = &snap.shared;
        let warning = WarningBanner::of(s);
        let [status, banner, body] = Layout::vertical([
            Constraint::Length(1),
            Constraint::Length(u16::from(warning.is_some() || !snap.mode_line.is_empty())),
            Constraint::Min(0),
        ])
        .areas(area);
        StatusLine {
            shared: s,
            frozen: app.frozen.is_some(),
        }
        .render(status, buf);
        if let Some(w) = &warning {
            w.render(banner, buf);
        } else if !snap.mode_line.is_empty() {
            ModeLine {
                text: &snap.mode_line,
            }
            .render(banner, buf);
        }
        let narrow = area.width < 100;
        let side_width = if narrow { 34 } else { 44 };
        let [left, right] =
            Layout::horizontal([Constraint::Min(20), Constraint::Length(side_width)]).areas(body);
        let short = area.height < 30;
        let sparks = if short { 0 } else { 4 };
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
        }
        .render(volts, buf);
        if sparks > 0 {
            Sparklines { view: &snap.view }.render(spark, buf);
        }
        let est_h = if s.reestimate.is_some() { 15 } else { 8 };
        let [est, metrics, safety] = Layout::vertical([
            Constraint::Length(est_h),
            Constraint::Min(4),
            Constraint::Length(if short { 5 } else { 7 }),
        ])
        .areas(right);
        EstimatesPane { shared: s }.render(est, buf);
        MetricsPane { shared: s }.render(metrics, buf);
        SafetyPane { shared: s, short }.render(safety, buf);
        if app.help {
            HelpPopup {
                tables: &[KEYS, app.mode.keys()],
            }
            .render(area, buf);
        }
    }
}

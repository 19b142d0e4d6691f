//! Screen state (window, freeze, help, …), key bindings and the panes. Rendering reads a
//! [`Snapshot`] of data taken from the feed; it never touches the loop.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style, Stylize};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Borders, Chart, Clear, Dataset, GraphType, Paragraph, Row, Sparkline, Table, Wrap,
};
use ratatui::Frame as TermFrame;

use super::feed::{Shared, View};
use crate::control::Estimate;
use crate::model::SecondOrder;
use crate::units::{format_clock, format_duration};

/// Time windows offered by `+` / `-`, s.
pub const WINDOWS_S: &[f64] = &[2.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0, 600.0];

/// A key binding: keys, what they do (the `?` help lists these).
pub const KEYS: &[(&str, &str)] = &[
    ("q, Esc", "quit safely: 0 V, log footer, summary"),
    ("space", "freeze / unfreeze the display (the loop goes on)"),
    ("+ / -", "longer / shorter time window"),
    ("r", "show / hide the reference r"),
    ("?", "show / hide this help"),
];

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    None,
    Quit,
    /// Handled by the front end (replay uses its own keys through this).
    Other(KeyCode),
}

/// Everything drawn in one frame, copied out of the feed under its lock.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub shared: Shared,
    pub view: View,
}

impl Snapshot {
    /// Copy what a frame needs: everything but the bucket history, plus the decimated window.
    pub fn take(shared: &Shared, window_s: f64, columns: usize) -> Snapshot {
        Snapshot {
            shared: shared.clone_without_buckets(),
            view: shared.view(window_s, columns),
        }
    }
}

impl Shared {
    fn clone_without_buckets(&self) -> Shared {
        Shared {
            info: self.info.clone(),
            buckets: Default::default(),
            live: self.live,
            last: self.last,
            checkpoints: self.checkpoints.clone(),
            summary: self.summary.clone(),
            mode_line: self.mode_line.clone(),
            reestimate: self.reestimate.clone(),
        }
    }
}

pub struct App {
    pub window: usize,
    pub frozen: Option<Snapshot>,
    pub show_r: bool,
    pub help: bool,
    pub braille: bool,
}

impl App {
    pub fn new(braille: bool) -> App {
        App {
            window: 3,
            frozen: None,
            show_r: false,
            help: false,
            braille,
        }
    }

    pub fn window_s(&self) -> f64 {
        WINDOWS_S[self.window]
    }

    /// Apply a key. `on_screen` is what the last frame showed (space freezes exactly that).
    pub fn on_key(&mut self, key: KeyEvent, on_screen: &Snapshot) -> Action {
        let ctrl_c =
            key.code == KeyCode::Char('c') && key.modifiers.contains(KeyModifiers::CONTROL);
        match key.code {
            _ if ctrl_c => Action::Quit,
            KeyCode::Char('q') | KeyCode::Esc => Action::Quit,
            KeyCode::Char(' ') => {
                self.frozen = match self.frozen {
                    Some(_) => None,
                    None => Some(on_screen.clone()),
                };
                Action::None
            }
            KeyCode::Char('+') | KeyCode::Char('=') => {
                self.window = (self.window + 1).min(WINDOWS_S.len() - 1);
                Action::None
            }
            KeyCode::Char('-') | KeyCode::Char('_') => {
                self.window = self.window.saturating_sub(1);
                Action::None
            }
            KeyCode::Char('r') => {
                self.show_r = !self.show_r;
                Action::None
            }
            KeyCode::Char('?') | KeyCode::Char('h') => {
                self.help = !self.help;
                Action::None
            }
            other => Action::Other(other),
        }
    }

    /// Draw a frame: the frozen snapshot if frozen, else `live`.
    pub fn render(&self, frame: &mut TermFrame, live: &Snapshot, extra_keys: &[(&str, &str)]) {
        let snap = self.frozen.as_ref().unwrap_or(live);
        let area = frame.area();
        let s = &snap.shared;
        let warning = warning_text(s);
        let [status, banner, body] = Layout::vertical([
            Constraint::Length(1),
            Constraint::Length(u16::from(warning.is_some() || !s.mode_line.is_empty())),
            Constraint::Min(0),
        ])
        .areas(area);
        frame.render_widget(
            Paragraph::new(status_line(s, self.frozen.is_some())),
            status,
        );
        if let Some(w) = &warning {
            frame.render_widget(
                Paragraph::new(w.as_str())
                    .style(Style::new().fg(Color::White).bg(Color::Red).bold()),
                banner,
            );
        } else if !s.mode_line.is_empty() {
            frame.render_widget(
                Paragraph::new(s.mode_line.as_str()).style(Style::new().reversed()),
                banner,
            );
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
        self.traces(frame, traces, snap);
        self.voltage(frame, volts, snap);
        if sparks > 0 {
            sparklines(frame, spark, &snap.view);
        }
        let est_h = if s.reestimate.is_some() { 15 } else { 8 };
        let [est, metrics, safety] = Layout::vertical([
            Constraint::Length(est_h),
            Constraint::Min(4),
            Constraint::Length(if short { 5 } else { 7 }),
        ])
        .areas(right);
        self.estimates(frame, est, s);
        metrics_pane(frame, metrics, s);
        safety_pane(frame, safety, s, short);
        if self.help {
            help_popup(frame, area, extra_keys);
        }
    }

    fn marker(&self) -> Marker {
        if self.braille {
            Marker::Braille
        } else {
            Marker::Dot
        }
    }

    fn traces(&self, frame: &mut TermFrame, area: Rect, snap: &Snapshot) {
        let v = &snap.view;
        let series = |get: fn(&super::feed::Bucket) -> super::feed::Span| -> Vec<(f64, f64)> {
            let mut pts = Vec::with_capacity(2 * v.columns.len());
            for b in &v.columns {
                let sp = get(b);
                if !sp.is_empty() {
                    pts.push((b.t, sp.lo));
                    pts.push((b.t, sp.hi));
                }
            }
            pts
        };
        let y = series(|b| b.y);
        let ym = series(|b| b.ym);
        let r = if self.show_r {
            series(|b| b.r)
        } else {
            Vec::new()
        };
        let (lo, hi) = bounds(&[&y, &ym, &r], 0.1);
        let mut sets = vec![
            Dataset::default()
                .name("y_m")
                .marker(self.marker())
                .graph_type(GraphType::Line)
                .style(Style::new().fg(Color::Green))
                .data(&ym),
            Dataset::default()
                .name("y")
                .marker(self.marker())
                .graph_type(GraphType::Line)
                .style(Style::new().fg(Color::Yellow))
                .data(&y),
        ];
        if self.show_r {
            sets.push(
                Dataset::default()
                    .name("r")
                    .marker(self.marker())
                    .graph_type(GraphType::Line)
                    .style(Style::new().fg(Color::DarkGray))
                    .data(&r),
            );
        }
        let chart = Chart::new(sets)
            .block(Block::bordered().title(format!(
                " displacement [mm]  window {} ",
                format_duration(self.window_s())
            )))
            .x_axis(time_axis(v.window))
            .y_axis(value_axis(lo, hi, "mm"));
        frame.render_widget(chart, area);
    }

    fn voltage(&self, frame: &mut TermFrame, area: Rect, snap: &Snapshot) {
        let v = &snap.view;
        let info = &snap.shared.info;
        let mut pts = Vec::with_capacity(2 * v.columns.len());
        for b in &v.columns {
            if !b.v.is_empty() {
                pts.push((b.t, b.v.lo));
                pts.push((b.t, b.v.hi));
            }
        }
        let [t0, t1] = v.window;
        let hline = |level: f64| vec![(t0, level), (t1, level)];
        let limit_hi = hline(info.v_limit);
        let limit_lo = hline(-info.v_limit);
        let warn_hi = hline(info.v_warn);
        let warn_lo = hline(-info.v_warn);
        let red = Style::new().fg(Color::Red);
        let amber = Style::new().fg(Color::LightRed);
        let line = |name: &'static str, data, style| {
            Dataset::default()
                .name(name)
                .marker(self.marker())
                .graph_type(GraphType::Line)
                .style(style)
                .data(data)
        };
        let sets = vec![
            line("±limit", &limit_hi, red),
            line("", &limit_lo, red),
            line("±warn", &warn_hi, amber),
            line("", &warn_lo, amber),
            line("V", &pts, Style::new().fg(Color::Cyan)),
        ];
        let top = info.v_limit * 1.1;
        let chart = Chart::new(sets)
            .block(Block::bordered().title(" voltage [V] "))
            .x_axis(time_axis(v.window))
            .y_axis(value_axis(-top, top, "V"));
        frame.render_widget(chart, area);
    }

    fn estimates(&self, frame: &mut TermFrame, area: Rect, s: &Shared) {
        let (m, big_m) = s.info.theta_bounds;
        let mut lines = Vec::new();
        let logged = s.live.and_then(|l| l.estimate);
        let mut block_title = " estimates θ̂ (log scale m…M) ".to_string();
        let show = |label: &str, est: Option<Estimate>, lines: &mut Vec<Line<'static>>| {
            if !label.is_empty() {
                lines.push(Line::from(label.to_string()).bold());
            }
            let Some(e) = est else {
                lines.push(Line::from("  (this controller has no estimate)").dim());
                return;
            };
            let names = ["â1", "â2", "b̂1", "b̂2"];
            let bar_w = (area.width as usize).saturating_sub(26).clamp(4, 30);
            for (i, name) in names.iter().enumerate() {
                let th = e.theta[i];
                let pos = ((th / m).ln() / (big_m / m).ln()).clamp(0.0, 1.0);
                let at = (pos * (bar_w - 1) as f64).round() as usize;
                let bar: String = (0..bar_w)
                    .map(|k| if k == at { '●' } else { '─' })
                    .collect();
                let pinned = th <= m * (1.0 + 1e-9) || th >= big_m * (1.0 - 1e-9);
                let style = if pinned {
                    Style::new().fg(Color::Red).bold()
                } else {
                    Style::new()
                };
                lines.push(Line::from(vec![
                    Span::raw(format!(" {name} {th:>9.4} ")),
                    Span::styled(format!("[{bar}]"), style),
                    Span::styled(if pinned { " PINNED" } else { "" }, style),
                ]));
            }
            let model = SecondOrder::from_theta(e.theta);
            let p = model.poles();
            let fmt_pole = |c: nalgebra::Complex<f64>| {
                if c.im.abs() < 1e-12 {
                    format!("{:.3}", c.re)
                } else {
                    format!("{:.3}{:+.3}j", c.re, c.im)
                }
            };
            lines.push(Line::from(format!(
                " poles {}, {} rad/s",
                fmt_pole(p[0]),
                fmt_pole(p[1])
            )));
            lines.push(Line::from(format!(
                " zero {:.3} rad/s  gain {:.3} mm/V  tr P {:.3e}",
                model.zero(),
                model.static_gain(),
                e.trace_p
            )));
        };
        match &s.reestimate {
            Some((label, second)) => {
                block_title = " estimates: logged vs re-estimated ".into();
                show("logged", logged, &mut lines);
                show(label, Some(*second), &mut lines);
            }
            None => show("", logged, &mut lines),
        }
        let mut block = Block::bordered().title(block_title);
        // On the border, so it shows however short the pane: a direction the reference does
        // not excite is held by the estimator's prior (see control::estimator).
        let bounded = logged.is_some_and(|e| e.p_bound)
            || s.reestimate.as_ref().is_some_and(|(_, e)| e.p_bound);
        if bounded {
            block = block.title_top(
                Line::styled(" P BOUND ", Style::new().fg(Color::Yellow).bold()).right_aligned(),
            );
        }
        frame.render_widget(Paragraph::new(lines).block(block), area);
    }
}

fn bounds(series: &[&Vec<(f64, f64)>], min_span: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for &(_, y) in s.iter() {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    if lo > hi {
        return (-1.0, 1.0);
    }
    let mid = 0.5 * (lo + hi);
    let half = (0.5 * (hi - lo)).max(min_span / 2.0) * 1.1;
    (mid - half, mid + half)
}

fn time_axis(window: [f64; 2]) -> Axis<'static> {
    Axis::default()
        .bounds(window)
        .labels([
            format_clock(window[0].max(0.0)),
            format!("{} [t]", format_clock(window[1])),
        ])
        .style(Style::new().fg(Color::Gray))
}

fn value_axis(lo: f64, hi: f64, unit: &str) -> Axis<'static> {
    Axis::default()
        .bounds([lo, hi])
        .labels([format!("{lo:.2}"), format!("{hi:.2} {unit}")])
        .style(Style::new().fg(Color::Gray))
}

fn sparklines(frame: &mut TermFrame, area: Rect, v: &View) {
    let [a, b] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(area);
    let scaled = |get: fn(&super::feed::Bucket) -> f64, scale: f64| -> Vec<u64> {
        v.columns
            .iter()
            .map(|c| (get(c) * scale).round().max(0.0) as u64)
            .collect()
    };
    let e: Vec<u64> = scaled(|c| c.e_abs, 1e4);
    let e_max = e.iter().copied().max().unwrap_or(0) as f64 / 1e4;
    let vv: Vec<u64> = scaled(|c| c.v_abs, 1e4);
    frame.render_widget(
        Sparkline::default()
            .block(
                Block::new()
                    .borders(Borders::TOP)
                    .title(format!(" |e| (max {e_max:.4} mm) ")),
            )
            .data(&e)
            .style(Style::new().fg(Color::Magenta)),
        a,
    );
    frame.render_widget(
        Sparkline::default()
            .block(Block::new().borders(Borders::TOP).title(" |V| "))
            .data(&vv)
            .style(Style::new().fg(Color::Cyan)),
        b,
    );
}

fn status_line(s: &Shared, frozen: bool) -> Line<'static> {
    let info = &s.info;
    let (k, total, timing, dropped) = match s.live {
        Some(l) => (l.k, l.total, l.timing, l.dropped),
        None => (0, 0, Default::default(), 0),
    };
    let elapsed = k as f64 * info.h;
    let log = info
        .log_path
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| "no log".into());
    // Markers first: the rest may be cut off on a narrow terminal.
    let mut spans = vec![Span::styled(" ppybench ", Style::new().reversed().bold())];
    if frozen {
        spans.push(Span::styled(
            " FROZEN ",
            Style::new().fg(Color::Black).bg(Color::Yellow),
        ));
    }
    if let Some(sum) = &s.summary {
        spans.push(Span::styled(
            format!(" ENDED: {} ", sum.stop_reason),
            Style::new().fg(Color::Black).bg(Color::Cyan),
        ));
    }
    spans.push(Span::raw(format!(
        " {} | {} | {} | {} / {} | {:.1} Hz | jitter p99 {:.2} ms | dropped {} | {}",
        // The plant's one-line description starts with its short name.
        info.plant.split(':').next().unwrap_or(&info.plant),
        info.controller,
        info.profile,
        format_clock(elapsed),
        format_clock(total as f64 * info.h),
        timing.achieved_hz,
        timing.jitter_p99_s * 1e3,
        dropped,
        log
    )));
    Line::from(spans)
}

/// The warning that must not be missed, if any.
fn warning_text(s: &Shared) -> Option<String> {
    let (live, last) = (s.live?, s.last?);
    let info = &s.info;
    if live.v_requested.abs() > info.v_limit {
        Some(format!(
            " ⚠ SATURATING: controller asks {:+.3} V, clipped to ±{} V ({} samples so far) ",
            live.v_requested, info.v_limit, live.guard.saturated_samples
        ))
    } else if last.v_V.abs() > info.v_warn {
        Some(format!(
            " ⚠ ABOVE {} V for {:.2} s: sustained high voltage damages the actuator ",
            info.v_warn, live.guard.current_above_warn_s
        ))
    } else {
        None
    }
}

fn metrics_pane(frame: &mut TermFrame, area: Rect, s: &Shared) {
    let header = Row::new(["t0 [h]", "e_a [%]", "e_m [%]", "max|V|"]).bold();
    let mut rows: Vec<Row> = s
        .checkpoints
        .iter()
        .map(|c| {
            Row::new([
                format!("{:.2}", c.t_h),
                format!("{:.2}", 100.0 * c.e_a),
                format!("{:.2}", 100.0 * c.e_m),
                format!("{:.3}", c.v_max),
            ])
        })
        .collect();
    let visible = area.height.saturating_sub(4) as usize;
    if rows.len() > visible {
        rows.drain(..rows.len() - visible);
    }
    if let Some((a, m)) = s.live.and_then(|l| l.rolling) {
        rows.push(
            Row::new([
                "last T".to_string(),
                format!("{:.2}", 100.0 * a),
                format!("{:.2}", 100.0 * m),
                String::new(),
            ])
            .style(Style::new().fg(Color::Cyan)),
        );
    }
    let widths = [
        Constraint::Length(7),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(7),
    ];
    frame.render_widget(
        Table::new(rows, widths)
            .header(header)
            .block(Block::bordered().title(" e_a, e_m (34-35) every 30 min ")),
        area,
    );
}

fn safety_pane(frame: &mut TermFrame, area: Rect, s: &Shared, short: bool) {
    let (v_now, g) = match (s.last, s.live) {
        (Some(r), Some(l)) => (r.v_V, l.guard),
        _ => (0.0, Default::default()),
    };
    let danger = v_now.abs() > s.info.v_warn;
    let style = if danger {
        Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
    } else {
        Style::new()
    };
    let mut lines = vec![
        Line::styled(
            format!(" V now {:+.4} V   max |V| {:.4} V", v_now, g.v_max_abs),
            style,
        ),
        Line::from(format!(" saturated samples {}", g.saturated_samples)),
        Line::from(format!(
            " above {} V: {:.2} s (longest {:.2} s)",
            s.info.v_warn, g.above_warn_s, g.longest_above_warn_s
        )),
    ];
    if !short {
        if let Some(l) = s.live {
            let c = l.counters;
            lines.push(Line::from(format!(
                " link: crc {} gaps {} late {}",
                c.crc_errors, c.sequence_gaps, c.late_answers
            )));
        }
    }
    frame.render_widget(
        Paragraph::new(lines).wrap(Wrap { trim: true }).block(
            Block::bordered().title(format!(" voltage safety (limit ±{} V) ", s.info.v_limit)),
        ),
        area,
    );
}

fn help_popup(frame: &mut TermFrame, area: Rect, extra: &[(&str, &str)]) {
    let lines: Vec<Line> = KEYS
        .iter()
        .chain(extra.iter())
        .map(|(k, what)| {
            Line::from(vec![
                Span::styled(format!(" {k:<14}"), Style::new().bold()),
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
    frame.render_widget(Clear, popup);
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" keys ")),
        popup,
    );
}

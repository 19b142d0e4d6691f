//! Every colour and emphasis the panes use, in one place: what must not be missed (saturation,
//! a pinned estimate, high voltage) is red everywhere, and a change of palette is one edit.

use ratatui::style::{Color, Modifier, Style};

/// The styles of the screen, by what they mark.
#[derive(Debug, Clone, Copy)]
pub struct Theme {
    /// The model output y_m, the measured y and the reference r.
    pub y_m: Style,
    pub y: Style,
    pub r: Style,
    /// The applied voltage, its limit and its warning level.
    pub voltage: Style,
    pub v_limit: Style,
    pub v_warn: Style,
    /// Axis lines and labels.
    pub axis: Style,
    /// The |e| sparkline (the |V| one uses `voltage`).
    pub error: Style,
    /// The warning banner (saturation, sustained high voltage).
    pub warning: Style,
    /// The mode line under the status line (replay's player).
    pub mode_line: Style,
    /// The status line's name, its state while running, `FROZEN` and `ENDED` markers.
    pub brand: Style,
    pub running: Style,
    pub frozen: Style,
    pub ended: Style,
    /// The line under the status line saying the run ended (a fault uses `warning`).
    pub end_line: Style,
    /// The info line (profile, controller, plant, speed, ETA).
    pub info: Style,
    /// An estimate pinned at m or M, and the estimator's bound on P acting.
    pub pinned: Style,
    pub p_bound: Style,
    /// A pane's heading, and a note that there is nothing to show.
    pub heading: Style,
    pub note: Style,
    /// The rolling e_a / e_m row under the checkpoints.
    pub rolling: Style,
    /// |V| above the warning level in the safety pane.
    pub danger: Style,
    /// The keys in the help popup.
    pub key: Style,
    /// Text with no emphasis.
    pub plain: Style,
}

/// The one theme.
pub const THEME: Theme = Theme {
    y_m: Style::new().fg(Color::Green),
    y: Style::new().fg(Color::Yellow),
    r: Style::new().fg(Color::DarkGray),
    voltage: Style::new().fg(Color::Cyan),
    v_limit: Style::new().fg(Color::Red),
    v_warn: Style::new().fg(Color::LightRed),
    axis: Style::new().fg(Color::Gray),
    error: Style::new().fg(Color::Magenta),
    warning: Style::new()
        .fg(Color::White)
        .bg(Color::Red)
        .add_modifier(Modifier::BOLD),
    mode_line: Style::new().add_modifier(Modifier::REVERSED),
    brand: Style::new()
        .add_modifier(Modifier::REVERSED)
        .add_modifier(Modifier::BOLD),
    running: Style::new().fg(Color::Black).bg(Color::Green),
    frozen: Style::new().fg(Color::Black).bg(Color::Yellow),
    ended: Style::new().fg(Color::Black).bg(Color::Cyan),
    end_line: Style::new()
        .fg(Color::Black)
        .bg(Color::Cyan)
        .add_modifier(Modifier::BOLD),
    info: Style::new(),
    pinned: Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
    p_bound: Style::new().fg(Color::Yellow).add_modifier(Modifier::BOLD),
    heading: Style::new().add_modifier(Modifier::BOLD),
    note: Style::new().add_modifier(Modifier::DIM),
    rolling: Style::new().fg(Color::Cyan),
    danger: Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
    key: Style::new().add_modifier(Modifier::BOLD),
    plain: Style::new(),
};

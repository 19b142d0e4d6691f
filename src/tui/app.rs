//! The screen's state (time window, freeze, help, the reference, the voltage axis, the
//! [`Mode`]) and the keys that change it, apart from drawing: a frame is drawn from a
//! [`Snapshot`] by [`super::layout::Screen`], so a key never waits on a frame and a pane never changes
//! state.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

pub use super::action::Action;
use super::action::ModeText;
use super::mode::Mode;
use crate::session::feed::{Shared, View};

/// Time windows offered by `+` / `-`, s.
pub const WINDOWS_S: &[f64] = &[2.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0, 600.0];

/// The keys of every mode: keys, what they do (the `?` help lists the mode's keys, then these).
pub const KEYS: &[(&str, &str)] = &[
    ("space", "freeze / unfreeze the screen (the data goes on)"),
    ("+ / -", "longer / shorter time window"),
    ("r", "show / hide the reference r"),
    ("v", "voltage axis: fit the signal / fixed ±limit"),
    ("?, h", "show / hide this help"),
];

/// Everything drawn in one frame, copied out of the feed under its lock.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub shared: Shared,
    pub view: View,
    /// Largest |V| over the last metric window T (what of it the feed holds), V.
    pub v_max_last_t: Option<f64>,
    /// RMS of V over the last T, V.
    pub v_rms_last_t: Option<f64>,
    /// The wall clock when it was taken (the ETA counts from it).
    pub wall: chrono::DateTime<chrono::Local>,
    /// The mode's line when the snapshot was taken (empty: none).
    pub mode_line: ModeText,
}

impl Snapshot {
    /// Copy what a frame needs: everything but the bucket history, plus the decimated window.
    pub fn take(shared: &Shared, window_s: f64, columns: usize) -> Snapshot {
        Snapshot {
            shared: shared.clone_without_buckets(),
            view: shared.view(window_s, columns),
            v_max_last_t: shared.v_max_over(shared.info.metric_window_s),
            v_rms_last_t: shared.v_rms_over(shared.info.metric_window_s),
            wall: chrono::Local::now(),
            mode_line: ModeText::default(),
        }
    }

    /// The same snapshot with `line` as its mode line.
    pub fn with_mode_line(mut self, line: ModeText) -> Snapshot {
        self.mode_line = line;
        self
    }
}

/// The screen's state.
pub struct App {
    /// Index into [`WINDOWS_S`].
    pub window: usize,
    /// What space froze, drawn in the panes instead of the live data until space again (the
    /// status and warning lines stay live).
    pub frozen: Option<Snapshot>,
    pub show_r: bool,
    pub help: bool,
    pub braille: bool,
    /// The voltage axis at ±limit instead of fitted to the signal.
    pub v_fixed: bool,
    /// Live run, attached screen or replay: the mode's own keys and line.
    pub mode: Mode,
}

impl App {
    /// A live run's screen.
    pub fn new(braille: bool) -> App {
        App::with_mode(braille, Mode::Live(Default::default()))
    }

    pub fn with_mode(braille: bool, mode: Mode) -> App {
        App {
            window: 3,
            frozen: None,
            show_r: false,
            help: false,
            braille,
            v_fixed: false,
            mode,
        }
    }

    pub fn window_s(&self) -> f64 {
        WINDOWS_S[self.window]
    }

    /// Apply a key: the mode's first (it may be asking for a confirmation), then the common
    /// ones. `on_screen` is what the last frame showed (space freezes exactly that).
    pub fn on_key(&mut self, key: KeyEvent, on_screen: &Snapshot) -> Action {
        let ctrl_c =
            key.code == KeyCode::Char('c') && key.modifiers.contains(KeyModifiers::CONTROL);
        if ctrl_c {
            return Action::Interrupt;
        }
        if let Some(action) = self.mode.on_key(key.code, &on_screen.shared) {
            return action;
        }
        match key.code {
            KeyCode::Char('q') | KeyCode::Esc => return Action::Quit,
            KeyCode::Char(' ') => {
                self.frozen = match self.frozen {
                    Some(_) => None,
                    None => Some(on_screen.clone()),
                };
            }
            KeyCode::Char('+') | KeyCode::Char('=') => {
                self.window = (self.window + 1).min(WINDOWS_S.len() - 1);
            }
            KeyCode::Char('-') | KeyCode::Char('_') => {
                self.window = self.window.saturating_sub(1);
            }
            KeyCode::Char('r') => self.show_r = !self.show_r,
            KeyCode::Char('v') => self.v_fixed = !self.v_fixed,
            KeyCode::Char('?') | KeyCode::Char('h') => self.help = !self.help,
            _ => {}
        }
        Action::None
    }
}

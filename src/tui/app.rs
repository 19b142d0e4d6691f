//! The screen's state (time window, freeze, help, the reference, the [`Mode`]) and the keys
//! that change it, apart from drawing: a frame is drawn from a [`Snapshot`] by
//! [`super::layout`], so a key never waits on a frame and a pane never changes state.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::Frame as TermFrame;

use super::feed::{Shared, View};
use super::layout::Screen;
use super::mode::Mode;

/// Time windows offered by `+` / `-`, s.
pub const WINDOWS_S: &[f64] = &[2.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0, 600.0];

/// The keys of every mode: keys, what they do (the `?` help lists these, then the mode's).
pub const KEYS: &[(&str, &str)] = &[
    ("q, Esc", "quit safely: 0 V, log footer, summary"),
    ("space", "freeze / unfreeze the display (the loop goes on)"),
    ("+ / -", "longer / shorter time window"),
    ("r", "show / hide the reference r"),
    ("?", "show / hide this help"),
];

/// What a key asks of the UI loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    None,
    Quit,
}

/// Everything drawn in one frame, copied out of the feed under its lock.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub shared: Shared,
    pub view: View,
    /// The mode's line when the snapshot was taken (empty: none).
    pub mode_line: String,
}

impl Snapshot {
    /// Copy what a frame needs: everything but the bucket history, plus the decimated window.
    pub fn take(shared: &Shared, window_s: f64, columns: usize) -> Snapshot {
        Snapshot {
            shared: shared.clone_without_buckets(),
            view: shared.view(window_s, columns),
            mode_line: String::new(),
        }
    }

    /// The same snapshot with `line` as its mode line.
    pub fn with_mode_line(mut self, line: String) -> Snapshot {
        self.mode_line = line;
        self
    }
}

/// The screen's state.
pub struct App {
    /// Index into [`WINDOWS_S`].
    pub window: usize,
    /// What space froze, drawn instead of the live data until space again.
    pub frozen: Option<Snapshot>,
    pub show_r: bool,
    pub help: bool,
    pub braille: bool,
    /// Live run or replay: the mode's own keys and line.
    pub mode: Mode,
}

impl App {
    /// A live run's screen.
    pub fn new(braille: bool) -> App {
        App::with_mode(braille, Mode::Live)
    }

    pub fn with_mode(braille: bool, mode: Mode) -> App {
        App {
            window: 3,
            frozen: None,
            show_r: false,
            help: false,
            braille,
            mode,
        }
    }

    pub fn window_s(&self) -> f64 {
        WINDOWS_S[self.window]
    }

    /// Apply a key: the common keys first, then the mode's. `on_screen` is what the last
    /// frame showed (space freezes exactly that).
    pub fn on_key(&mut self, key: KeyEvent, on_screen: &Snapshot) -> Action {
        let ctrl_c =
            key.code == KeyCode::Char('c') && key.modifiers.contains(KeyModifiers::CONTROL);
        match key.code {
            _ if ctrl_c => return Action::Quit,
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
            KeyCode::Char('?') | KeyCode::Char('h') => self.help = !self.help,
            other => return self.mode.on_key(other),
        }
        Action::None
    }

    /// Draw a frame: the frozen snapshot if frozen, else `live`.
    pub fn render(&self, frame: &mut TermFrame, live: &Snapshot) {
        frame.render_widget(Screen::new(self, live), frame.area());
    }
}

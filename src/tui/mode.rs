//! A live run and a replay are two modes of one screen: the common keys and panes are the
//! same, and each mode adds its own key table (listed in the `?` help) and its own mode line.
//! The UI loop knows only [`Mode`], never which front end started it.

use crossterm::event::KeyCode;

use super::app::Action;
use super::replay::{Player, REPLAY_KEYS};

/// What the screen is showing.
pub enum Mode {
    /// A run in progress: no keys and no mode line of its own.
    Live,
    /// A logged run played back, with the player's controls.
    Replay(Player),
}

impl Mode {
    /// The mode's keys (after the common ones in the help).
    pub fn keys(&self) -> &'static [(&'static str, &'static str)] {
        match self {
            Mode::Live => &[],
            Mode::Replay(_) => REPLAY_KEYS,
        }
    }

    /// A key none of the common bindings use.
    pub fn on_key(&mut self, code: KeyCode) -> Action {
        match self {
            Mode::Live => Action::None,
            Mode::Replay(player) => player.on_key(code),
        }
    }

    /// The line under the status line (empty: none).
    pub fn line(&self) -> String {
        match self {
            Mode::Live => String::new(),
            Mode::Replay(player) => player.line(),
        }
    }
}

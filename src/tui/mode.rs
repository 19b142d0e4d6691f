//! A live run, a screen attached to a run of another process and a replay are three modes of
//! one screen: the common keys and panes are the same, and each mode adds its own key table
//! (listed first in the `?` help: what `q` does is the mode's), its own mode line and the
//! state word the status line starts with. The UI loop knows only [`Mode`], never which front
//! end started it.

use crossterm::event::KeyCode;

use super::app::Action;
use super::replay::{Player, REPLAY_KEYS};
use crate::session::feed::Shared;

/// The starting terminal's keys for its run.
pub const LIVE_KEYS: &[(&str, &str)] = &[
    (
        "q, Esc",
        "stop the run safely and quit: 0 V, log footer, summary (exit 0)",
    ),
    ("Ctrl-C", "the same as SIGINT (exit 130)"),
];

/// What the screen is showing.
pub enum Mode {
    /// The run this process drives.
    Live,
    /// A logged run played back, with the player's controls.
    Replay(Player),
}

/// The status line's first word, and whether it is a warning.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct State {
    pub word: String,
    pub alarm: bool,
}

impl Mode {
    /// The mode's keys (before the common ones in the help).
    pub fn keys(&self) -> &'static [(&'static str, &'static str)] {
        match self {
            Mode::Live => LIVE_KEYS,
            Mode::Replay(_) => REPLAY_KEYS,
        }
    }

    /// A key for the mode: `Some` if the mode took it (the common bindings do not see it).
    pub fn on_key(&mut self, code: KeyCode) -> Option<Action> {
        match self {
            Mode::Live => None,
            Mode::Replay(player) => player.on_key(code),
        }
    }

    /// The line under the status line when no warning needs it (empty: none).
    pub fn line(&self) -> String {
        match self {
            Mode::Live => String::new(),
            Mode::Replay(player) => player.line(),
        }
    }

    /// What the status line starts with: the run running, ended, or the player's state.
    pub fn state(&self, s: &Shared) -> State {
        let ended = s.ended.is_some();
        let fault = s.ended.as_ref().is_some_and(|r| {
            !r.completed() && !matches!(r, crate::experiment::stop::StopReason::Requested(_))
        });
        let word = match (self, ended) {
            (Mode::Replay(_), false) => "REPLAY",
            (Mode::Replay(_), true) => "REPLAY END",
            (_, false) => "RUNNING",
            (_, true) if fault => "FAULT",
            (_, true) => "ENDED",
        };
        State {
            word: word.into(),
            alarm: fault,
        }
    }
}

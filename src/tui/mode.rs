//! A live run, a screen attached to a run of another process and a replay are three modes of
//! one screen: the common keys and panes are the same, and each mode adds its own key table
//! (listed first in the `?` help: what `q` does is the mode's), its own mode line and the
//! state word the status line starts with. The UI loop knows only [`Mode`], never which front
//! end started it.

use crossterm::event::KeyCode;

use super::action::Action;
pub use super::action::ModeText;
use super::attached::{Attached, ATTACHED_KEYS};
use super::live::{Live, LIVE_KEYS};
use super::replay::{PlayerKeys, REPLAY_KEYS};
use crate::session::feed::Shared;

/// What the screen is showing.
pub enum Mode {
    /// The run this process drives.
    Live(Live),
    /// A run of another process, watched over its socket (`ppybench attach`).
    Attached(Attached),
    /// A logged run played back, with the player's controls.
    Replay(PlayerKeys),
}

/// The status line's first word, and whether it is a warning.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    pub word: String,
    pub alarm: bool,
    /// Replay's player: the pace shown is the replay's speed, not a sample rate.
    pub replay: bool,
    /// Replay: the log's length, s, once known (the total the status line shows; the
    /// profile's planned length is not the log's).
    pub log_length_s: Option<f64>,
}

impl Mode {
    /// The mode's keys (before the common ones in the help).
    pub fn keys(&self) -> &'static [(&'static str, &'static str)] {
        match self {
            Mode::Live(_) => LIVE_KEYS,
            Mode::Attached(_) => ATTACHED_KEYS,
            Mode::Replay(_) => REPLAY_KEYS,
        }
    }

    /// What `q` does once the run has ended, for the end line (None: the mode says it).
    pub fn leave(&self) -> Option<&'static str> {
        match self {
            Mode::Live(_) => Some("q to quit"),
            Mode::Attached(_) => Some("q to close this screen"),
            Mode::Replay(_) => None,
        }
    }

    /// A key for the mode, on the run as `shared` last showed it: `Some` if the mode took it
    /// (the common bindings do not see it).
    pub fn on_key(&mut self, code: KeyCode, shared: &Shared) -> Option<Action> {
        match self {
            Mode::Live(live) => live.on_key(code, shared),
            Mode::Attached(a) => a.on_key(code),
            Mode::Replay(player) => player.on_key(code),
        }
    }

    /// The line under the status line when no warning needs it (empty: none).
    pub fn line(&self) -> ModeText {
        match self {
            Mode::Live(live) => live.line(),
            Mode::Attached(a) => a.line(),
            Mode::Replay(player) => player.line(),
        }
    }

    /// The keys that leave or stop, for the hint every screen size shows.
    pub fn hint(&self, ended: bool) -> &'static str {
        match (self, ended) {
            (Mode::Live(_), false) => " q stop · d detach · ? keys ",
            (Mode::Attached(_), false) => " q detach · x stop · ? keys ",
            _ => " q quit · ? keys ",
        }
    }

    /// What the status line starts with: the run running, ended, or the player's state.
    pub fn state(&self, s: &Shared) -> State {
        let ended = s.ended.is_some();
        let fault = s.ended.as_ref().is_some_and(|r| {
            !r.completed() && !matches!(r, crate::experiment::stop::StopReason::Requested(_))
        });
        // A run whose link went before it said it had ended: what it does now is unknown.
        let lost = matches!(self, Mode::Attached(a) if !ended && a.link_lost());
        let word = match (self, ended) {
            _ if lost => "LINK LOST",
            (Mode::Replay(_), false) => "REPLAY",
            (Mode::Replay(_), true) => "REPLAY END",
            (Mode::Attached(_), false) => "ATTACHED",
            (_, false) => "RUNNING",
            (_, true) if fault => "FAULT",
            (_, true) => "ENDED",
        };
        State {
            word: word.into(),
            alarm: fault || lost,
            replay: matches!(self, Mode::Replay(_)),
            log_length_s: match self {
                Mode::Replay(p) => p.log_length_s(),
                _ => None,
            },
        }
    }
}

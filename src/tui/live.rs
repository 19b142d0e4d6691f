//! The screen of the run this process drives. A four-hour experiment on a drying actuator
//! cannot be repeated, so no single key ends it: `q` asks first (`y` stops it safely, any
//! other key keeps it running), `d` closes the screen and leaves the run going in this
//! process (it survives the terminal's hang-up; `ppybench attach` shows it again). Once the
//! run has ended, `q` quits at once. Ctrl-C is SIGINT's, as in every mode.

use crossterm::event::KeyCode;

use super::action::{Action, ModeText};
use crate::session::feed::Shared;

/// The live mode's keys (the `?` help lists them before the common ones).
pub const LIVE_KEYS: &[(&str, &str)] = &[
    (
        "q, Esc",
        "stop the run (asks first: y stops it safely); ended: quit",
    ),
    (
        "d",
        "detach: the run goes on (ppybench attach shows it again)",
    ),
    ("Ctrl-C", "stop at once, as SIGINT (exit 130)"),
];

/// A live run's screen: whether `q` is waiting for its answer.
#[derive(Debug, Default)]
pub struct Live {
    /// `q` was pressed on a running experiment: the time it had left then; the next key is the
    /// answer.
    confirming: Option<String>,
}

impl Live {
    /// A key for the mode: `Some` if it took it (while asking, every key).
    pub fn on_key(&mut self, key: KeyCode, shared: &Shared) -> Option<Action> {
        // A run that ended while the question was up has nothing left to stop: the key is
        // read as on any ended run.
        if self.confirming.take().is_some() && shared.ended.is_none() {
            return Some(match key {
                KeyCode::Char('y') | KeyCode::Char('Y') => Action::Quit,
                _ => Action::None,
            });
        }
        match key {
            KeyCode::Char('q') | KeyCode::Esc if shared.ended.is_none() => {
                self.confirming = Some(left(shared));
                Some(Action::None)
            }
            KeyCode::Char('d') | KeyCode::Char('D') if shared.ended.is_none() => {
                Some(Action::Detach)
            }
            _ => None,
        }
    }

    /// The question while it is asked; nothing otherwise.
    pub fn line(&self) -> ModeText {
        match &self.confirming {
            Some(left) => ModeText(vec![
                (0, format!(" STOP the run? {left} left —")),
                (
                    0,
                    " y stops it (0 V, footer), any other key keeps it".into(),
                ),
            ]),
            None => ModeText::default(),
        }
    }
}

/// The plant time the run has left, as the status line shows it.
fn left(shared: &Shared) -> String {
    let info = &shared.info;
    let (k, total) = match shared.live {
        Some(l) => (l.k, l.total),
        None => (0, (info.duration_s / info.h).round() as u64),
    };
    super::panes::hms(total.saturating_sub(k) as f64 * info.h)
}

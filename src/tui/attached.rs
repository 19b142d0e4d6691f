//! The screen of `ppybench attach`, the TUI's third mode: a run of another process, fed over
//! its socket. `q` only closes the screen (the run goes on); stopping the run is `x`, then `y`
//! to confirm, and it stops as safely as any other way (0 V, the log's footer,
//! `stopped by request`). The mode line says which run this is and whether the link is up.

use std::sync::Arc;

use crossterm::event::KeyCode;

use super::action::{Action, ModeText};
use crate::session::client::{Link, LinkState};

/// The attached mode's keys (the `?` help lists them before the common ones).
pub const ATTACHED_KEYS: &[(&str, &str)] = &[
    (
        "q, Esc, Ctrl-C",
        "detach: close this screen, the run goes on",
    ),
    (
        "x, then y",
        "stop the run safely (0 V, log footer, summary)",
    ),
];

/// A screen attached to a run over its link.
pub struct Attached {
    link: Arc<Link>,
    /// `x` was pressed: the next key is the answer.
    confirming: bool,
    /// What became of a stop asked for.
    asked: Option<String>,
}

impl Attached {
    pub fn new(link: Arc<Link>) -> Attached {
        Attached {
            link,
            confirming: false,
            asked: None,
        }
    }

    /// Whether the link to the run has closed.
    pub fn link_lost(&self) -> bool {
        self.link.state() != LinkState::Open
    }

    /// A key for the mode: `Some` if it took it (while asking for a confirmation, every key).
    pub fn on_key(&mut self, key: KeyCode) -> Option<Action> {
        if self.confirming {
            self.confirming = false;
            if key == KeyCode::Char('y') {
                self.asked = Some(match self.link.request_stop() {
                    Ok(()) => "stop requested: 0 V, then the log's footer".into(),
                    Err(e) => format!("could not ask the run to stop: {e:#}"),
                });
            }
            return Some(Action::None);
        }
        match key {
            KeyCode::Char('x') | KeyCode::Char('X') => {
                self.confirming = true;
                Some(Action::None)
            }
            _ => None,
        }
    }

    /// ` ATTACHED to run 1 (pid 4242) · q detach · x stop the run`, the question while it is
    /// asked, or what happened to the link.
    pub fn line(&self) -> ModeText {
        let who = format!(" ATTACHED to run {} (pid {})", self.link.id, self.link.pid);
        if self.confirming {
            return ModeText(vec![
                (0, format!(" STOP run {}? 0 V, log footer —", self.link.id)),
                (0, " y to stop, any other key to keep it running".into()),
            ]);
        }
        let mut pieces = vec![(0, who)];
        match self.link.state() {
            LinkState::Closed(why) => pieces.push((1, format!(" · {why}"))),
            LinkState::Open => {
                if let Some(asked) = &self.asked {
                    pieces.push((1, format!(" · {asked}")));
                } else {
                    pieces.push((1, " · q detach · x stop the run".into()));
                }
            }
        }
        pieces.push((2, "   (? for keys)".into()));
        ModeText(pieces)
    }
}

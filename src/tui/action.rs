//! What a key asks of the UI loop and a mode's line of text: the words the screen's modes and
//! its state share, in a leaf of their own so that neither imports the other for them.

/// What a key asks of the UI loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    None,
    /// `q` or Esc: leave the screen (what that does to the run is the mode's).
    Quit,
    /// Ctrl-C: leave as SIGINT would.
    Interrupt,
    /// `d` on a live run: close the screen, the run goes on.
    Detach,
}

/// A mode's line in pieces, each with its priority (0 is kept longest): a narrow screen drops
/// whole pieces, never cuts one.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ModeText(pub Vec<(u8, String)>);

impl ModeText {
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl std::fmt::Display for ModeText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.iter().try_for_each(|(_, s)| f.write_str(s))
    }
}

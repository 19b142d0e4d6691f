//! The error kind for a problem in what the user gave, apart from the rest of [`super`] so that
//! the layers below the process rules (the output layer) can raise it without depending on them.

/// An error in what the user gave — an argument, a profile, a `--set`, a file or a path —
/// found before anything ran: the process exits with `exit::BAD_ARGS` (2) where any error
/// in the chain is one of these (see `main`).
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// A [`BadInput`] error with this message.
pub fn bad_input(message: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(message.into()))
}

/// `err` as a [`BadInput`] with the same text (its whole chain, `a: b: c`): for an error about
/// the user's input from code that cannot tell (a profile that does not load, a θ file, a log
/// that does not open). One that is already a [`BadInput`] stays as it is.
pub fn as_bad_input(err: anyhow::Error) -> anyhow::Error {
    if is_bad_input(&err) {
        err
    } else {
        bad_input(format!("{err:#}"))
    }
}

/// Whether `err`, or any error in its chain, is a [`BadInput`].
pub fn is_bad_input(err: &anyhow::Error) -> bool {
    err.downcast_ref::<BadInput>().is_some() || err.chain().any(|e| e.is::<BadInput>())
}

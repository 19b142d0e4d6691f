//! How a run ends for the process, shared by every front end (`--batch`, the TUI, `compare`,
//! `sweep`, `identify`, `replay`, `emulate`): signals raise the stop flag, and the run's outcome
//! becomes the exit code. A hang-up (SIGHUP, what a dropped SSH session sends) does not stop an
//! experiment: [`on_hangup`] only detaches it from its terminal. Front ends use this module
//! instead of each other (see `docs/architecture.md`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};

use crate::experiment::stop::{StopFlag, StopReason, StopRequest};

/// `print!` for command output that a reader going away cannot turn into a panic: once stdout is
/// a closed pipe (`ppybench model | head -n 3`) the rest of the output is dropped quietly and the
/// command finishes as it would have (logs, summaries and 0 V are never behind it). Any other
/// write error is returned.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::outcome::write_out(format_args!($($arg)*))
    };
}

/// [`out!`] with a newline.
#[macro_export]
macro_rules! outln {
    () => {
        $crate::outcome::write_out(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::outcome::write_out(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// What [`out!`] calls.
pub fn write_out(args: std::fmt::Arguments) -> std::io::Result<()> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    match stdout.write_fmt(args).and_then(|()| stdout.flush()) {
        Err(e) if reader_gone(&e) => Ok(()),
        Err(e) => Err(std::io::Error::new(
            e.kind(),
            format!("writing to standard output: {e}"),
        )),
        Ok(()) => Ok(()),
    }
}

/// A closed pipe, or a terminal that hung up (EIO): nobody is reading any more.
fn reader_gone(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::BrokenPipe || e.raw_os_error() == Some(libc::EIO)
}

/// `eprintln!` that never panics: a message to a terminal that has gone away (a dropped SSH
/// session) is lost, and the run it reports on goes on.
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::outcome::write_err(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// What [`errln!`] calls; also for progress lines redrawn in place (no newline).
pub fn write_err(args: std::fmt::Arguments) {
    use std::io::Write;
    let mut stderr = std::io::stderr().lock();
    let _ = stderr.write_fmt(args).and_then(|()| stderr.flush());
}

/// An error in what the user gave — an argument, a profile, a `--set`, a file or a path —
/// found before anything ran: the process exits with [`exit::BAD_ARGS`] (2) where any error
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

/// The exit code for an error a command returned: 2 if it is about the user's input
/// ([`BadInput`] anywhere in its chain), else 1.
pub fn exit_code_of_error(err: &anyhow::Error) -> u8 {
    if err.chain().any(|e| e.is::<BadInput>()) {
        exit::BAD_ARGS
    } else {
        exit::FAULT
    }
}

/// Exit codes of a run (also listed in `--help` and the README).
pub mod exit {
    /// The run completed and no `--fail-if` held.
    pub const OK: u8 = 0;
    /// An error, a plant fault, a safe stop or a log that could not be written, before the end.
    pub const FAULT: u8 = 1;
    /// Bad arguments (also clap's own code).
    pub const BAD_ARGS: u8 = 2;
    /// A `--fail-if` condition held.
    pub const FAIL_IF: u8 = 3;
    /// Stopped by SIGINT (Ctrl-C) / SIGTERM, cleanly.
    pub const SIGINT: u8 = 130;
    pub const SIGTERM: u8 = 143;
    /// Stopped by SIGQUIT, cleanly (128 + 3).
    pub const SIGQUIT: u8 = 131;
}

/// The exit code of a run that ended: a signal's own code; 0 for a stop the user asked for
/// (`q` in the TUI, `ppybench stop`); otherwise 1 if it did not complete, 3 if a `--fail-if`
/// held, else 0.
pub fn exit_code(stop: Option<StopRequest>, completed: bool, fail_if_held: bool) -> u8 {
    match stop {
        Some(StopRequest::Interrupt) => exit::SIGINT,
        Some(StopRequest::Terminate) => exit::SIGTERM,
        Some(StopRequest::Quit) => exit::SIGQUIT,
        Some(StopRequest::User | StopRequest::Request) => exit::OK,
        None if !completed => exit::FAULT,
        None if fail_if_held => exit::FAIL_IF,
        None => exit::OK,
    }
}

/// The exit code of a run from the reason it ended with (so a signal after the end, or a key
/// pressed on a finished run, does not change it).
pub fn exit_code_of(reason: &StopReason, fail_if_held: bool) -> u8 {
    let request = match reason {
        StopReason::Requested(why) => Some(*why),
        _ => None,
    };
    exit_code(request, reason.completed(), fail_if_held)
}

/// Set once the process got SIGHUP (see [`on_hangup`]).
#[derive(Debug, Clone, Default)]
pub struct Hangup(Arc<AtomicBool>);

impl Hangup {
    pub fn happened(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// What SIGHUP does to a run: nothing to the experiment, which goes on to its end (log, footer,
/// summary as usual); the returned flag tells a screen to let go of the terminal. With
/// `detach_now` (headless runs) the standard streams that are terminals are also pointed at
/// `/dev/null` there and then, so progress lines cannot fail on a terminal that went away.
#[allow(unsafe_code)] // a signal action (signal_hook's low-level register)
pub fn on_hangup(detach_now: bool) -> Result<Hangup> {
    let flag = Hangup::default();
    let raised = flag.0.clone();
    let action = move || {
        raised.store(true, Ordering::SeqCst);
        if detach_now {
            detach_std_ttys();
        }
    };
    // SAFETY: the action only stores to an atomic and calls isatty, open and dup2, which are
    // async-signal-safe; it allocates nothing and takes no lock.
    unsafe { signal_hook::low_level::register(signal_hook::consts::SIGHUP, action) }
        .context("installing the SIGHUP handler")?;
    Ok(flag)
}

/// Point each of stdin, stdout and stderr that is a terminal at `/dev/null`: what a process
/// does when its terminal goes away (a dropped SSH session, a killed tmux pane) and it carries
/// on without one. A terminal that has hung up no longer answers `isatty`, so any character
/// device counts; streams redirected to files or pipes are left alone. Async-signal-safe.
#[allow(unsafe_code)] // libc's open, fstat, dup2, close
pub fn detach_std_ttys() {
    // SAFETY: plain system calls on the process's own descriptors 0–2; `st` is written by
    // fstat before it is read.
    unsafe {
        let null = libc::open(c"/dev/null".as_ptr(), libc::O_RDWR);
        if null < 0 {
            return;
        }
        for fd in 0..3 {
            let mut st: libc::stat = std::mem::zeroed();
            let chr = libc::fstat(fd, &mut st) == 0 && st.st_mode & libc::S_IFMT == libc::S_IFCHR;
            if libc::isatty(fd) == 1 || chr {
                libc::dup2(null, fd);
            }
        }
        if null > 2 {
            libc::close(null);
        }
    }
}

/// Route SIGINT, SIGTERM and SIGQUIT to a run's stop flag, so the loop ends at the next sample
/// with 0 V commanded and the log's footer written. (SIGHUP, what a dropped SSH session sends,
/// is a run's front end's to handle with [`on_hangup`]: it detaches, it does not stop.)
///
/// SIGXFSZ is caught too, and does nothing: by default a log that reaches the file size limit
/// (`ulimit -f`) kills the process on the spot, with the actuator powered; caught, the write
/// fails with EFBIG instead and the run stops safely on it (`log write failed: …`).
pub fn install_signal_handlers(stop: &StopFlag) -> Result<()> {
    use signal_hook::consts::{SIGINT, SIGQUIT, SIGTERM, SIGXFSZ};
    signal_hook::flag::register(SIGXFSZ, Arc::new(AtomicBool::new(false)))
        .context("installing the SIGXFSZ handler")?;
    for (sig, why, name) in [
        (SIGINT, StopRequest::Interrupt, "SIGINT"),
        (SIGTERM, StopRequest::Terminate, "SIGTERM"),
        (SIGQUIT, StopRequest::Quit, "SIGQUIT"),
    ] {
        signal_hook::flag::register_usize(sig, stop.raw(), why as usize)
            .with_context(|| format!("installing the {name} handler"))?;
    }
    Ok(())
}

/// Raise `flag` on SIGINT, SIGTERM, SIGQUIT or SIGHUP: for a service that runs until told to stop
/// (`emulate`) and has no run outcome to report.
pub fn install_quit_handlers(flag: &Arc<AtomicBool>) -> Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGQUIT, SIGTERM};
    for sig in [SIGINT, SIGTERM, SIGQUIT, SIGHUP] {
        signal_hook::flag::register(sig, flag.clone())
            .with_context(|| format!("installing the handler for signal {sig}"))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_signal_decides_then_completion_then_fail_if() {
        use StopRequest::*;
        for (completed, held) in [(true, false), (true, true), (false, false), (false, true)] {
            assert_eq!(exit_code(Some(Interrupt), completed, held), 130);
            assert_eq!(exit_code(Some(Terminate), completed, held), 143);
            assert_eq!(exit_code(Some(Quit), completed, held), 131);
            assert_eq!(exit_code(Some(User), completed, held), 0);
            assert_eq!(exit_code(Some(Request), completed, held), 0);
        }
        assert_eq!(exit_code(None, false, false), 1);
        assert_eq!(exit_code(None, false, true), 1);
        assert_eq!(exit_code(None, true, true), 3);
        assert_eq!(exit_code(None, true, false), 0);
        assert_eq!(exit_code_of(&StopReason::Requested(Interrupt), true), 130);
        assert_eq!(exit_code_of(&StopReason::Completed, true), 3);
        assert_eq!(exit_code_of(&StopReason::Completed, false), 0);
        assert_eq!(
            exit_code_of(&StopReason::PlantStopped("x".into()), false),
            1
        );
        let failed = StopReason::ShutdownFailed {
            reason: Box::new(StopReason::Requested(Terminate)),
            error: "port gone".into(),
        };
        assert_eq!(exit_code_of(&failed, false), 1);
    }
}

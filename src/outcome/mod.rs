//! How a process of ppybench ends, the same for every command: one set of signal rules
//! ([`install_process_rules`], called once by `main`), one table of exit codes ([`exit`]), and
//! the print macros that never panic on a terminal that went away. Front ends use this module
//! instead of each other (see `docs/architecture.md`).
//!
//! The rules: SIGINT, SIGTERM and SIGQUIT raise one process-wide [`StopFlag`]. A command whose
//! work polls it says so by taking it ([`stop_flag`]) and ends through its own path (0 V, the
//! log's footer) with the signal's code; any other command (`model`, `ls`, `replay --batch`…)
//! is ended by a watcher thread with the same code, its temporaries removed. SIGHUP, what a
//! dropped SSH session sends, stops nothing: it raises the process's [`Hangup`] and points the
//! standard streams that are terminals at `/dev/null`, unless a screen owns the terminal
//! ([`tui_owns_terminal`]), which then lets go of it by itself. SIGXFSZ is caught and ignored.

pub mod input;

pub use input::{as_bad_input, bad_input, is_bad_input, BadInput};

use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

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

/// The exit code for an error a command returned: 2 if it is about the user's input
/// ([`BadInput`] anywhere in its chain), else 1.
pub fn exit_code_of_error(err: &anyhow::Error) -> u8 {
    if is_bad_input(err) {
        exit::BAD_ARGS
    } else {
        exit::FAULT
    }
}

/// The process's exit code for what its command returned: the command's own code; for an
/// error, the code of a stop signal taken before it (the error is how the command's work ended
/// on the signal: an identification cut short by Ctrl-C is 130, not 1), else
/// [`exit_code_of_error`]. The error is printed and the temporaries are removed.
pub fn finish(result: Result<std::process::ExitCode>) -> std::process::ExitCode {
    match result {
        Ok(code) => code,
        Err(err) => {
            // A message may have several lines, but no escape sequence (from a file's name or
            // contents) reaches the terminal.
            let text = format!("{err:#}");
            crate::errln!("ppybench: error: {}", crate::config::printable_lines(&text));
            crate::output::remove_temporaries();
            let code = match process().stop.requested() {
                Some(
                    why @ (StopRequest::Interrupt | StopRequest::Terminate | StopRequest::Quit),
                ) => exit_code(Some(why), false, false),
                _ => exit_code_of_error(&err),
            };
            std::process::ExitCode::from(code)
        }
    }
}

/// The exit codes of every command: one table, shown by `--help` ([`exit::help_text`]) and
/// docs/usage.md ([`exit::markdown`]; a test holds docs/usage.md to it).
pub mod exit {
    /// Done: the work went to its end and no `--fail-if` held, or a run was stopped with `q`
    /// or by `ppybench stop`.
    pub const OK: u8 = 0;
    /// The run or the device failed: an error, a plant fault, a safe stop, a log that could
    /// not be written, a conformance check that failed, a run to stop or attach to that is
    /// not running.
    pub const FAULT: u8 = 1;
    /// Bad arguments or inputs, found before anything ran (also clap's own code).
    pub const BAD_ARGS: u8 = 2;
    /// A `--fail-if` condition held.
    pub const FAIL_IF: u8 = 3;
    /// Stopped by SIGINT (Ctrl-C), cleanly: 128 + 2.
    pub const SIGINT: u8 = 128 + 2;
    /// Stopped by SIGQUIT (Ctrl-\), cleanly: 128 + 3.
    pub const SIGQUIT: u8 = 128 + 3;
    /// Stopped by SIGTERM, cleanly: 128 + 15.
    pub const SIGTERM: u8 = 128 + 15;

    /// Each code and what it means, in the order `--help` and docs/usage.md list them.
    pub const TABLE: &[(u8, &str)] = &[
        (
            OK,
            "done: the work went to its end (no --fail-if held), or a run was stopped with q \
             in the TUI or by `ppybench stop`",
        ),
        (
            FAULT,
            "the run or the device failed: an error, a plant fault, a safe stop (voltage \
             budget; serial stall, corrupt link, hang-up, device error, blind or too many \
             samples lost), a log that could not be written (disk full, quota, ulimit -f), a \
             conformance check that failed; `stop` or `attach` of a run that is not running (it \
             may have ended: as `pkill` when nothing matched)",
        ),
        (
            BAD_ARGS,
            "bad arguments or inputs, found before anything ran: an option, a profile, a \
             --set, a θ file, a log, a path or a value (the message names it and what to \
             change); `attach` with no terminal to draw on",
        ),
        (FAIL_IF, "a --fail-if condition held"),
        (
            SIGINT,
            "stopped by SIGINT (Ctrl-C, in the TUI too): 0 V, the log's footer written",
        ),
        (SIGQUIT, "stopped by SIGQUIT (Ctrl-\\), as cleanly"),
        (SIGTERM, "stopped by SIGTERM, as cleanly"),
    ];

    /// What SIGHUP does, under the table.
    pub const HANGUP: &str = "SIGHUP (a dropped SSH session, a killed tmux pane) stops nothing: \
        the TUI lets go of the terminal and the run goes on headless to its end; headless \
        commands (--batch, compare, identify, openloop, replay --batch, rerun, sweep, emulate) go \
        on as if nothing happened. The exit code is then the work's own.";

    /// The code a process ends with on signal `sig`: 128 + its number.
    pub fn of_signal(sig: i32) -> u8 {
        u8::try_from(128 + sig).unwrap_or(FAULT)
    }

    /// The table as `--help` shows it.
    pub fn help_text() -> String {
        let mut text = String::from("Exit codes (every command):\n");
        for (code, what) in TABLE {
            text += &format!("  {code:>3}  {what}\n");
        }
        text + "\n" + HANGUP
    }

    /// The table as docs/usage.md shows it (Markdown).
    pub fn markdown() -> String {
        let mut text = String::from("| code | meaning |\n|---|---|\n");
        for (code, what) in TABLE {
            text += &format!("| {code} | {} |\n", what.replace('|', "\\|"));
        }
        text + "\n" + HANGUP + "\n"
    }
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

/// Set once the process got SIGHUP (see [`hangup`]).
#[derive(Debug, Clone, Default)]
pub struct Hangup(Arc<AtomicBool>);

impl Hangup {
    pub fn happened(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// What the process rules keep: the one stop flag and the one hang-up.
#[derive(Default)]
struct Process {
    stop: StopFlag,
    hangup: Hangup,
}

fn process() -> &'static Process {
    static PROCESS: OnceLock<Process> = OnceLock::new();
    PROCESS.get_or_init(Process::default)
}

/// Whether the command polls the stop flag: not yet said, it does, or the watcher is ending
/// the process on a signal (then it never starts work that would need one).
const UNDECLARED: u8 = 0;
const POLLS: u8 = 1;
const EXITING: u8 = 2;
static POLLING: AtomicU8 = AtomicU8::new(UNDECLARED);

/// Set by a screen that owns the terminal: SIGHUP then leaves the streams to it.
static TUI_OWNS_TERMINAL: AtomicBool = AtomicBool::new(false);

/// The process's stop flag, raised by SIGINT, SIGTERM and SIGQUIT (with the request naming the
/// signal). Taking it says that this command polls it and ends through its own path with the
/// signal's code: the watcher then leaves the process alone. (If the watcher is already ending
/// the process on a signal, this never returns: no work starts that the exit would cut.)
pub fn stop_flag() -> StopFlag {
    if POLLING
        .compare_exchange(UNDECLARED, POLLS, Ordering::SeqCst, Ordering::SeqCst)
        .is_err_and(|state| state == EXITING)
    {
        loop {
            std::thread::park();
        }
    }
    process().stop.clone()
}

/// The process's hang-up: set once SIGHUP came.
pub fn hangup() -> Hangup {
    process().hangup.clone()
}

/// A screen owns the terminal from now on: SIGHUP only raises [`hangup`], and the screen lets
/// go of the terminal itself (restoring it, then [`detach_std_ttys`]), as the TUI does.
pub fn tui_owns_terminal() {
    TUI_OWNS_TERMINAL.store(true, Ordering::SeqCst);
}

/// Install the process's signal rules (see the module's doc); once, from `main`, after the
/// arguments parsed and before any command runs. Calling it again does nothing.
#[allow(unsafe_code)] // a signal action (signal_hook's low-level register)
pub fn install_process_rules() -> Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGQUIT, SIGTERM, SIGXFSZ};
    static INSTALLED: Mutex<bool> = Mutex::new(false);
    let mut installed = INSTALLED.lock().unwrap_or_else(|p| p.into_inner());
    if *installed {
        return Ok(());
    }
    // By default a log that reaches the file size limit (`ulimit -f`) kills the process on the
    // spot, with the actuator powered; caught, the write fails with EFBIG instead and the run
    // stops safely on it (`log write failed: …`).
    signal_hook::flag::register(SIGXFSZ, Arc::new(AtomicBool::new(false)))
        .context("installing the SIGXFSZ handler")?;
    let stop = &process().stop;
    for (sig, why, name) in [
        (SIGINT, StopRequest::Interrupt, "SIGINT"),
        (SIGTERM, StopRequest::Terminate, "SIGTERM"),
        (SIGQUIT, StopRequest::Quit, "SIGQUIT"),
    ] {
        signal_hook::flag::register_usize(sig, stop.raw(), why as usize)
            .with_context(|| format!("installing the {name} handler"))?;
    }
    let raised = process().hangup.0.clone();
    let on_hup = move || {
        raised.store(true, Ordering::SeqCst);
        if !TUI_OWNS_TERMINAL.load(Ordering::SeqCst) {
            detach_std_ttys();
        }
    };
    // SAFETY: the action only loads and stores atomics and calls isatty, fstat, open, dup2 and
    // close, which are async-signal-safe; it allocates nothing and takes no lock.
    unsafe { signal_hook::low_level::register(SIGHUP, on_hup) }
        .context("installing the SIGHUP handler")?;
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGQUIT])
        .context("installing the signal watcher")?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            for sig in signals.forever() {
                let ending = POLLING
                    .compare_exchange(UNDECLARED, EXITING, Ordering::SeqCst, Ordering::SeqCst)
                    .is_ok();
                if ending {
                    // A command that does not poll has no footer to write and nothing powered.
                    crate::output::remove_temporaries();
                    std::process::exit(i32::from(exit::of_signal(sig)));
                }
            }
        })
        .context("starting the signal watcher")?;
    *installed = true;
    Ok(())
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

/// Raise `flag` on SIGINT, SIGTERM or SIGQUIT, for a service that polls a flag of its own
/// (`emulate`), and say that the process polls: it ends through its own path, with the code
/// of [`stop_flag`]'s request. SIGHUP does not stop it (see the module's doc).
pub fn install_quit_handlers(flag: &Arc<AtomicBool>) -> Result<()> {
    use signal_hook::consts::{SIGINT, SIGQUIT, SIGTERM};
    install_process_rules()?;
    let _ = stop_flag();
    for sig in [SIGINT, SIGTERM, SIGQUIT] {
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

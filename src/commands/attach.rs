//! `ppybench attach [RUN]`: the full TUI on a running experiment of this user, from any
//! terminal — its last ten minutes of traces and every checkpoint so far, then live. `q`
//! detaches (the run goes on); `x` then `y` stops the run safely.

use std::io::IsTerminal;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;

use super::run::parse_fps;
use crate::outcome::{self, exit, exit_code};
use crate::session::client;
use crate::tui::{self, app::App, attached::Attached, mode::Mode, Ending};

#[derive(Args, Debug)]
pub struct AttachArgs {
    /// The run: its id or name from `ppybench ls`, or the path of its socket (default: the
    /// only running experiment, or the one started last).
    pub run: Option<String>,
    /// Frame rate limit, frames per second (0.1 to 240; the run sends at most 60).
    #[arg(long, default_value_t = 30.0, value_name = "FPS", value_parser = parse_fps, allow_hyphen_values = true)]
    pub fps: f64,
    /// Draw charts with block characters instead of Braille (for fonts without Braille).
    #[arg(long)]
    pub no_braille: bool,
}

pub fn run(args: AttachArgs) -> Result<ExitCode> {
    let found = client::find(args.run.as_deref())?;
    if !std::io::stdout().is_terminal() {
        // How it was started, not the run's state: exit 2, as a bad argument is.
        return Err(crate::outcome::bad_input(
            "attach shows the TUI: it needs a terminal on standard output (`ppybench ls` \
             shows the runs' progress without one)",
        ));
    }
    let (feed, link) = client::watch(&found.entry.path, args.fps)?;
    // Signals to this screen end the screen, never the run (they are this process's).
    outcome::tui_owns_terminal();
    let (quit, hangup) = (outcome::stop_flag(), outcome::hangup());
    let id = link.id.clone();
    let mut app = App::with_mode(!args.no_braille, Mode::Attached(Attached::new(link)));
    let ending = tui::show(&feed, &mut app, args.fps, false, &quit, Some(&hangup))?;
    let code = match ending {
        Ending::Interrupt => exit::SIGINT,
        Ending::Signal => exit_code(quit.requested(), true, false),
        _ => exit::OK,
    };
    if ending != Ending::Detached {
        let ended = crate::session::feed::lock(&feed).ended.clone();
        match ended {
            Some(reason) => crate::outln!("run {id} ended: {reason}")?,
            None => crate::outln!(
                "detached from run {id}; it goes on (`ppybench attach {id}` to watch it again)"
            )?,
        }
    }
    Ok(ExitCode::from(code))
}

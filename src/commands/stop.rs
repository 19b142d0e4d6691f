//! `ppybench stop RUN`: stop one of this user's running experiments safely, as `q` would in
//! its own terminal — 0 V, the log's footer (reason `stopped by request`), the summary — and
//! wait for it to end.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use clap::Args;

use crate::errln;
use crate::outcome::exit;
use crate::session::client;

#[derive(Args, Debug)]
pub struct StopArgs {
    /// The run: its id from `ppybench ls`, or the path of its socket.
    pub run: String,
    /// How long to wait for the run to confirm it has ended, s.
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    pub wait: f64,
}

pub fn run(args: StopArgs) -> Result<ExitCode> {
    let entry = client::find(Some(&args.run))?;
    let wait = Duration::try_from_secs_f64(args.wait).unwrap_or(Duration::from_secs(30));
    match client::stop(&entry.path, wait)? {
        Some(reason) => {
            crate::outln!("run {} ended: {reason}", entry.id)?;
            Ok(ExitCode::SUCCESS)
        }
        None => {
            errln!(
                "ppybench: run {} was asked to stop but did not confirm its end within {} s",
                entry.id,
                args.wait
            );
            Ok(ExitCode::from(exit::FAULT))
        }
    }
}

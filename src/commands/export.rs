//! `ppybench export LOG --to csv|parquet`: a log (plain or `.csv.zst`) as a file that
//! spreadsheets, PlotJuggler, pandas and polars open without options; the work is in
//! [`crate::experiment::export`]. SIGINT, SIGTERM and SIGQUIT stop it at the next chunk, with
//! nothing written and the signal's exit code; SIGHUP (a dropped SSH session) does not: the
//! export goes on to its end without the terminal.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;

use crate::experiment::export::{
    check_selection, default_out, export, parse_time, sidecar_path, Interrupted, Selection, Target,
    Thin,
};
use crate::units::parse_duration;

use super::outputs::{check, Kind, Output};

#[derive(Debug, clap::Args)]
#[command(after_help = "Examples:\n  \
ppybench export logs/run.csv.zst --to parquet\n  \
ppybench export logs/run.csv --to csv --every 10ms --out out/run-100hz.csv\n  \
ppybench export logs/run.csv --to parquet --start 3h --end 190m --out out/last.parquet")]
pub struct ExportArgs {
    /// A log written by ppybench (.csv or .csv.zst).
    #[arg(value_name = "LOG")]
    pub log: PathBuf,
    /// Output format: csv (the column row on line 1, metadata in NAME.meta.json beside it) or
    /// parquet (typed columns, metadata in the file under the key "ppybench").
    #[arg(long, value_enum, value_name = "FORMAT")]
    pub to: Target,
    /// Output file (default: beside the log, LOG.parquet or LOG.export.csv). A CSV name
    /// ending in .zst is written zstd-compressed.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Replace an existing output file (and sidecar): a regular file only (never a
    /// directory, FIFO, device or symbolic link, which are refused).
    #[arg(long)]
    pub force: bool,
    /// First plant time kept (rows with t_s at or after it): 0, 90s, 1.5h …
    #[arg(long, value_name = "TIME", value_parser = parse_time, allow_hyphen_values = true)]
    pub start: Option<f64>,
    /// End of the range (rows with t_s before it): 10m, 4h …
    #[arg(long, value_name = "TIME", value_parser = parse_duration, allow_hyphen_values = true)]
    pub end: Option<f64>,
    /// Keep every N-th row of the range (its first row first).
    #[arg(
        long,
        value_name = "N",
        conflicts_with = "every",
        allow_hyphen_values = true
    )]
    pub decimate: Option<u64>,
    /// Keep one row per DUR of plant time (the first at or after each multiple of DUR from
    /// the range's start): 10ms for 100 Hz, 1s …
    #[arg(long, value_name = "DUR", value_parser = parse_duration, allow_hyphen_values = true)]
    pub every: Option<f64>,
    /// Skip and count bad rows instead of stopping at the first one.
    #[arg(long)]
    pub lenient: bool,
}

pub fn run(args: ExportArgs) -> Result<ExitCode> {
    let sel = Selection {
        start_s: args.start,
        end_s: args.end,
        thin: match (args.decimate, args.every) {
            (Some(n), _) => Thin::Decimate(n),
            (None, Some(dt)) => Thin::Every(dt),
            (None, None) => Thin::All,
        },
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_out(&args.log, args.to));
    let side = sidecar_path(&out);
    let mut outputs = vec![Output {
        option: "--out",
        path: &out,
        kind: Kind::Data,
    }];
    if args.to == Target::Csv {
        outputs.push(Output {
            option: "the metadata sidecar",
            path: &side,
            kind: Kind::Data,
        });
    }
    let refused = check_selection(&sel)
        .map_err(|e| e.to_string())
        .and_then(|()| check(&[("log", &args.log)], &outputs, args.force));
    refused.map_err(crate::outcome::bad_input)?;
    // The export polls it every POLL_ROWS rows; SIGHUP does not stop it (the process rules).
    let stop = crate::outcome::stop_flag();
    let wall = Instant::now();
    let done = match export(
        &args.log,
        &out,
        args.to,
        sel,
        args.lenient,
        args.force,
        &stop,
    ) {
        Ok(done) => done,
        Err(e) => match e.downcast_ref::<Interrupted>() {
            Some(&Interrupted(why)) => {
                crate::errln!("ppybench: {e}: {} is as it was", out.display());
                return Ok(ExitCode::from(crate::outcome::exit_code(
                    Some(why),
                    false,
                    false,
                )));
            }
            None => return Err(e),
        },
    };
    for w in &done.warnings {
        crate::errln!("ppybench: warning: {w}");
    }
    let files: Vec<String> = done.files.iter().map(|f| f.display().to_string()).collect();
    crate::outln!(
        "{}: {} of {} rows in {:.1} s",
        files.join(" + "),
        done.rows_written,
        done.rows_read,
        wall.elapsed().as_secs_f64()
    )?;
    Ok(ExitCode::SUCCESS)
}

//! The `ppybench` command line: parse, pick the front end. Nothing else.
//! Each subcommand's arguments and work live in `ppybench::commands::<name>`.

use std::io::IsTerminal;
use std::process::ExitCode;

use anyhow::Result;
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

use ppybench::commands;

#[derive(Parser)]
#[command(
    name = "ppybench",
    version,
    about = "Lab bench for robust adaptive control of conjugated-polymer (PPy trilayer) actuators",
    long_about = "Lab bench for the robust adaptive control of polypyrrole trilayer actuators \
(Fang, Tan, Alici, Robust Adaptive Control of Conjugated Polymer Actuators).\n\n\
Without a subcommand, runs an experiment: in the terminal UI on a terminal, headless with \
--batch or when stdout is not a terminal. With no arguments at all it runs batch one of the \
paper on the built-in simulated trilayer in real time.\n\n\
Built-in profiles: typical, batch-one, batch-two, non-pe (or give a path to a .toml file).",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: commands::run::RunArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Print a resolved profile (every key: unit, default, range), or check one without running.
    Profile(commands::profile::ProfileArgs),
    /// The paper's reduced models (eq. 18, 24) from a profile's physical parameters.
    Model(commands::model::ModelArgs),
    /// Drive the simulated trilayer open loop with a voltage signal; optionally log every sample.
    Openloop(commands::openloop::OpenloopArgs),
    /// Identify θ of model (24) from an open-loop excitation; write a θ file for fixed-mf.
    Identify(commands::identify::IdentifyArgs),
    /// Play a logged run back (TUI), or recompute its e_a / e_m table (--batch).
    Replay(commands::replay::ReplayArgs),
    /// Run a logged simulated run again from its header alone: the same rows, bit for bit.
    Rerun(commands::rerun::RerunArgs),
    /// The paper's Section V: adaptive, PID and fixed model-following side by side.
    Compare(commands::compare::CompareArgs),
    /// Robustness over seeds, controllers and profile keys: a grid of headless runs, the spread.
    #[command(long_about = commands::sweep::LONG_ABOUT)]
    Sweep(commands::sweep::SweepArgs),
    /// Publication-style SVG and PNG figures from logs, or the spread of a sweep.json.
    Report(commands::report::ReportArgs),
    /// A log as CSV (column row on line 1) or Parquet for other tools; thinned, cut to a range.
    Export(commands::export::ExportArgs),
    /// A protocol-v1 serial DAQ on a pseudo-terminal, the actuator behind it (until Ctrl-C).
    Emulate(commands::emulate::EmulateArgs),
    /// List the serial ports (to pick the DAQ's --port).
    Ports(commands::ports::PortsArgs),
    /// Check a serial DAQ against protocol v1 (docs/protocol.md §12, document revision 1.3: the streaming checks, and LOOP and CAL where the device offers them): pass/fail per check.
    Conform(commands::conform::ConformArgs),
    /// Calibrate a serial DAQ with the extension CAL (docs/calibration.md): sensor zero and
    /// scale, DAC zero and span with the output's readback, the record written to the device.
    Calibrate(commands::calibrate::CalibrateArgs),
    /// This user's running experiments: id, name, profile, controller, plant, elapsed / total,
    /// started, from (terminal), log, pid.
    Ls(commands::ls::LsArgs),
    /// Open the TUI on a running experiment from any terminal (q detaches, x then y stops it).
    Attach(commands::attach::AttachArgs),
    /// Stop a running experiment safely (0 V, log footer "stopped by request"), and wait for it;
    /// on a terminal it shows the run and asks first (--yes: without asking).
    Stop(commands::stop::StopArgs),
}

fn run(cli: Cli) -> Result<ExitCode> {
    let ok = |()| ExitCode::SUCCESS;
    match cli.command {
        Some(Command::Profile(args)) => commands::profile::run(args),
        Some(Command::Model(args)) => commands::model::run(args).map(ok),
        Some(Command::Openloop(args)) => commands::openloop::run(args),
        Some(Command::Identify(args)) => commands::identify::run(args),
        Some(Command::Replay(args)) => commands::replay::run(args),
        Some(Command::Rerun(args)) => commands::rerun::run(args),
        Some(Command::Compare(args)) => commands::compare::run(args),
        Some(Command::Sweep(args)) => commands::sweep::run(args),
        Some(Command::Report(args)) => commands::report::run(args).map(ok),
        Some(Command::Export(args)) => commands::export::run(args),
        Some(Command::Emulate(args)) => commands::emulate::run(args),
        Some(Command::Ports(args)) => commands::ports::run(args).map(ok),
        Some(Command::Conform(args)) => commands::conform::run(args),
        Some(Command::Calibrate(args)) => commands::calibrate::run(args),
        Some(Command::Ls(args)) => commands::ls::run(args).map(ok),
        Some(Command::Attach(args)) => commands::attach::run(args),
        Some(Command::Stop(args)) => commands::stop::run(args),
        None => commands::run::run(cli.run),
    }
}

/// What `--help` shows under the options: the exit codes (from the one table,
/// `outcome::exit`), then examples.
fn after_help() -> String {
    ppybench::outcome::exit::help_text()
        + "\n\nExamples:\n  ppybench                                   # TUI, batch one, adaptive, real time\n  \
ppybench --batch --duration 10m --fail-if 'max(e_a)>0.05'   # exit 3 if any checkpoint's e_a > 5 %\n  \
ppybench --controller pid --speed 20       # TUI, PID, 20x faster\n  \
ppybench replay logs/<file>.csv            # play a log back\n  \
ppybench profile show batch-one            # every key: value, unit, default, range\n  \
ppybench ls; ppybench attach 1; ppybench stop 1   # runs of this user, from any terminal (stop asks y/N)\n  \
ppybench --batch --speed 1 --no-log --name nightly   # headless, in real time, by a name\n  \
ppybench stop --yes nightly                # from another terminal or script, without asking\n  \
ppybench sweep --seeds 1..16 --controllers adaptive,pid   # the spread over 32 runs"
}

/// The command line's grammar, with the help texts' exit codes and examples.
fn command() -> clap::Command {
    Cli::command()
        .after_help(after_help())
        .mut_subcommands(|sub| match sub.get_after_help() {
            // A subcommand with a text of its own (sweep's codes, export's examples) keeps it.
            Some(_) => sub,
            None => sub.after_help(ppybench::outcome::exit::help_text()),
        })
}

fn main() -> ExitCode {
    // clap's own errors (and --help, --version) end here, before any signal rule: exit 2 (0).
    let args = commands::join_duration_units(std::env::args_os());
    let matches = match command().try_get_matches_from(&args) {
        Ok(m) => m,
        Err(e) => match commands::split_set(&args) {
            // clap's own words for it ("the subcommand '0.1' cannot be used") name neither.
            Some(hint) if e.use_stderr() => {
                ppybench::errln!("error: {hint}");
                return ExitCode::from(2);
            }
            // --help and --version into a file or a pipe, through the one writer: a full disk
            // is exit 1, said (clap's own print took it as done, exit 0); a terminal keeps
            // clap's colours.
            _ if !e.use_stderr() && !std::io::stdout().is_terminal() => {
                let text = e.render().to_string();
                return ppybench::outcome::finish(
                    ppybench::out!("{text}")
                        .map(|()| ExitCode::SUCCESS)
                        .map_err(Into::into),
                );
            }
            _ => e.exit(),
        },
    };
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    if let Err(e) = ppybench::outcome::install_process_rules() {
        return ppybench::outcome::finish(Err(e));
    }
    ppybench::outcome::finish(run(cli))
}

#[cfg(test)]
mod tests {
    //! The examples a newcomer pastes: every `ppybench …` line of the shell blocks of
    //! README.md and docs/*.md, and of the examples in `--help` and each subcommand's, parses as the command line it
    //! shows (its flags exist, their values are of the right form), so that renaming or
    //! dropping a flag fails here rather than on a reader's terminal.

    use super::*;

    /// The words of one shell command line, quotes taken off. An unquoted `#` starting a
    /// word (a comment) ends it, as do `&`, `|` and a redirection (what follows is the
    /// shell's).
    fn shell_words(line: &str) -> Vec<String> {
        let (mut words, mut word, mut quote, mut in_word) =
            (Vec::new(), String::new(), None, false);
        let mut chars = line.chars().peekable();
        while let Some(c) = chars.next() {
            match (quote, c) {
                (Some(q), c) if c == q => quote = None,
                (Some(_), c) => word.push(c),
                (None, '\'' | '"') => {
                    quote = Some(c);
                    in_word = true;
                }
                (None, '\\') => {
                    if let Some(n) = chars.next() {
                        word.push(n);
                        in_word = true;
                    }
                }
                (None, '#') if !in_word => break,
                (None, '&' | '|') => break,
                // A redirection (`> f`, `2> f`), not a placeholder's `<file>` inside a word.
                (None, '>' | '<') if !in_word || word.chars().all(|d| d.is_ascii_digit()) => {
                    in_word = false;
                    break;
                }
                (None, c) if c.is_whitespace() => {
                    if in_word {
                        words.push(std::mem::take(&mut word));
                        in_word = false;
                    }
                }
                (None, c) => {
                    word.push(c);
                    in_word = true;
                }
            }
        }
        if in_word {
            words.push(word);
        }
        words
    }

    /// The arguments of a command line that runs ppybench: `ppybench …`, a path to the
    /// binary (`target/release/ppybench …`, also behind `/usr/bin/time -v`), or
    /// `cargo run [--release] [-- …]`.
    fn ppybench_args(words: &[String]) -> Option<&[String]> {
        if let [cargo, run, rest @ ..] = words {
            if cargo == "cargo" && run == "run" {
                return Some(match rest.iter().position(|w| w == "--") {
                    Some(i) => &rest[i + 1..],
                    None => &[],
                });
            }
        }
        let i = words
            .iter()
            .position(|w| w == "ppybench" || (w.ends_with("/ppybench") && !w.contains('=')))?;
        // Only where the binary is the command, or what `time` runs.
        let runner = |w: &String| w.ends_with("time") || w.starts_with('-');
        words[..i].iter().all(runner).then(|| &words[i + 1..])
    }

    /// (where, the command's words) of every ppybench command in `text`'s shell blocks
    /// (```sh, ```bash, ```console): continuation lines joined, a `$ ` prompt and
    /// `cmd; cmd` split. A `[--flag]` the text marks optional is taken with the flag, an
    /// ellipsis dropped.
    fn commands_in(name: &str, text: &str) -> Vec<(String, Vec<String>)> {
        let mut found = Vec::new();
        let mut shell = None::<bool>;
        let mut pending = String::new();
        let mut pending_line = 0;
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if let Some(info) = line.strip_prefix("```") {
                shell = match shell {
                    None => Some(matches!(info.trim(), "sh" | "bash" | "console" | "shell")),
                    Some(_) => None,
                };
                continue;
            }
            if shell != Some(true) {
                continue;
            }
            if pending.is_empty() {
                pending_line = i + 1;
            }
            let line = line.strip_prefix("$ ").unwrap_or(line);
            match line.strip_suffix('\\') {
                Some(head) => {
                    pending.push_str(head);
                    pending.push(' ');
                    continue;
                }
                None => pending.push_str(line),
            }
            let full = std::mem::take(&mut pending);
            for part in full.split(';') {
                let words: Vec<String> = shell_words(part)
                    .into_iter()
                    .filter(|w| w != "..." && w != "…")
                    .map(|w| w.trim_start_matches('[').trim_end_matches(']').to_string())
                    .collect();
                if let Some(args) = ppybench_args(&words) {
                    let mut line = vec!["ppybench".to_string()];
                    line.extend_from_slice(args);
                    found.push((format!("{name}:{pending_line}"), line));
                }
            }
        }
        found
    }

    /// The line parses, and its `--set KEY=VALUE`s (and a sweep's `--vary` values) apply to
    /// its built-in profile (batch-one where it names none, or names a file: the keys are the
    /// same in every profile).
    fn parses(words: &[String]) -> Result<(), String> {
        let matches = command()
            .try_get_matches_from(commands::join_duration_units(words))
            .map_err(|e| e.to_string())?;
        Cli::from_arg_matches(&matches).map_err(|e| e.to_string())?;
        let after = |flag: &'static str| {
            words
                .windows(2)
                .filter(move |w| w[0] == flag)
                .map(|w| w[1].clone())
        };
        let builtin = |name: &String| {
            ppybench::experiment::profile::BUILTIN
                .iter()
                .any(|(n, _)| n == name)
        };
        let profile = after("--profile")
            .chain(after("-p"))
            .find(builtin)
            .unwrap_or_else(|| "batch-one".into());
        let sets: Vec<String> = after("--set").collect();
        let base = ppybench::experiment::Profile::load(&profile)
            .and_then(|p| p.with_overrides(&sets))
            .map_err(|e| format!("{e:#}"))?;
        // A sweep's `--vary KEY=V1,V2,…`: each value on its own.
        for text in after("--vary") {
            let vary: ppybench::experiment::sweep::Vary =
                text.parse().map_err(|e| format!("{e:#}"))?;
            for value in &vary.values {
                base.with_overrides(&[format!("{}={value}", vary.key)])
                    .map_err(|e| format!("--vary {text}: {e:#}"))?;
            }
        }
        Ok(())
    }

    #[test]
    fn every_documented_command_line_parses() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut docs = vec![root.join("README.md")];
        let mut more: Vec<_> = std::fs::read_dir(root.join("docs"))
            .expect("docs/")
            .map(|e| e.expect("docs/ entry").path())
            .filter(|p| p.extension().is_some_and(|x| x == "md"))
            .collect();
        more.sort();
        docs.extend(more);
        let mut lines = Vec::new();
        for path in &docs {
            let text = std::fs::read_to_string(path).expect("a doc");
            let name = path
                .strip_prefix(root)
                .unwrap_or(path)
                .display()
                .to_string();
            lines.extend(commands_in(&name, &text));
        }
        // The examples of `--help` and of each subcommand's: the help's lines that start
        // with the command.
        let root = command();
        for cmd in std::iter::once(&root).chain(root.get_subcommands()) {
            let help = cmd.clone().render_long_help().to_string();
            let examples: Vec<&str> = help
                .lines()
                .map(str::trim)
                .filter(|l| l.starts_with("ppybench "))
                .collect();
            let block = format!("```sh\n{}\n```\n", examples.join("\n"));
            lines.extend(commands_in(&format!("{} --help", cmd.get_name()), &block));
        }
        // The docs and helps hold ~120: a parser that found next to none would pass anything.
        assert!(
            lines.len() >= 110,
            "only {} command lines found",
            lines.len()
        );
        let bad: Vec<String> = lines
            .iter()
            .filter_map(|(at, words)| {
                let e = parses(words).err()?;
                Some(format!("{at}: {}\n{e}", words.join(" ")))
            })
            .collect();
        assert!(
            bad.is_empty(),
            "documented commands that do not parse:\n{}",
            bad.join("\n")
        );
    }

    #[test]
    fn shell_words_take_quotes_comments_and_redirections() {
        assert_eq!(
            shell_words("ppybench --set 'a=\"x y\"' --fail-if \"e_a>0.05\" > out.txt"),
            ["ppybench", "--set", "a=\"x y\"", "--fail-if", "e_a>0.05"]
        );
        assert_eq!(shell_words("ppybench ls   # a comment"), ["ppybench", "ls"]);
        assert_eq!(
            shell_words("ppybench replay logs/<file>.csv 2> e"),
            ["ppybench", "replay", "logs/<file>.csv"]
        );
        assert_eq!(
            shell_words("ppybench emulate --link daq &"),
            ["ppybench", "emulate", "--link", "daq"]
        );
        let found = commands_in(
            "t",
            "```sh\nppybench a \\\n  --b 1; ppybench ls\ncargo x\n```\n```text\nppybench c\n```\n",
        );
        let words: Vec<_> = found.iter().map(|(_, w)| w.join(" ")).collect();
        assert_eq!(words, ["ppybench a --b 1", "ppybench ls"]);
    }
}

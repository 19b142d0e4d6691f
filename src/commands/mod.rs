//! The subcommands' edges: each turns parsed arguments into calls on the pure core and
//! prints or writes the result.

pub mod attach;
pub mod calibrate;
pub mod compare;
pub mod conform;
pub mod emulate;
pub mod export;
pub mod identify;
pub mod ls;
pub mod model;
pub mod openloop;
pub mod outputs;
pub mod ports;
pub mod profile;
pub mod replay;
pub mod report;
pub mod rerun;
pub mod run;
pub mod stop;
pub mod sweep;

/// The options whose value is a duration or a plant time (export's range and step, emulate's
/// fault times), which take a unit as a word of its own (`--start 1 min`) as `--duration` does.
const DURATION_OPTIONS: [&str; 6] = [
    "--duration",
    "--start",
    "--end",
    "--every",
    "--stall-after",
    "--hangup-after",
];

/// The command line with `--duration 4 hours` (two words) joined into `--duration 4 hours`
/// (one): a unit word after a duration's number is the duration's, never a subcommand or a
/// stray argument. Only a word that is a unit on its own is taken (`hours`, `min`, `h`).
pub fn join_duration_units<I, T>(args: I) -> Vec<std::ffi::OsString>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString>,
{
    let mut out: Vec<std::ffi::OsString> = Vec::new();
    // Whether the last word pushed is a duration's bare number (`4` after `--duration`, or
    // `--duration=4`): only then may a unit word follow.
    let mut value_last = false;
    let mut option_last = false;
    for arg in args.into_iter().map(Into::into) {
        let text = arg.to_str().unwrap_or("");
        if value_last && crate::units::is_duration_unit(text) {
            if let Some(last) = out.last_mut() {
                last.push(" ");
                last.push(&arg);
            }
            value_last = false;
            continue;
        }
        let number = |t: &str| t.trim().parse::<f64>().is_ok();
        let joined_number = text
            .split_once('=')
            .is_some_and(|(option, value)| DURATION_OPTIONS.contains(&option) && number(value));
        value_last = option_last && number(text) || joined_number;
        option_last = text == "-d" || DURATION_OPTIONS.contains(&text);
        out.push(arg);
    }
    out
}

/// The profile a subcommand works on and the keys it overrides: `--profile` and `--set`,
/// declared once and flattened into each subcommand that takes a profile; a subcommand sets
/// its own default, short flag and help text with `mut_arg` (`profile`, `sets`).
#[derive(Debug, Clone, clap::Args)]
pub struct ProfileArgs {
    /// Built-in profile (batch-one, batch-two, non-pe, typical) or a path to a TOML file.
    #[arg(long, short, default_value = "batch-one")]
    pub profile: String,
    /// Override any profile key, e.g. --set controller.estimator.beta=0.1 (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE", value_parser = parse_set)]
    pub sets: Vec<String>,
}

/// `--set KEY VALUE` (a space for the `=`) in a command line that did not parse: what to
/// type instead.
pub fn split_set(args: &[std::ffi::OsString]) -> Option<String> {
    args.windows(3).find_map(|w| {
        let (key, value) = (w[1].to_str()?, w[2].to_str()?);
        (w[0] == "--set" && !key.contains('=') && !value.starts_with('-')).then(|| {
            format!("--set {key} {value}: a --set is one word, KEY=VALUE: --set {key}={value}")
        })
    })
}

/// A `--set` has its `=` in the same word: `--set KEY VALUE` would otherwise end as clap's
/// "the subcommand 'VALUE' cannot be used", which names neither the option nor the fix.
fn parse_set(text: &str) -> Result<String, String> {
    if text.contains('=') {
        Ok(text.to_string())
    } else {
        Err(format!(
            "expected SECTION.KEY=VALUE, one word with '=' (e.g. --set {text}=…, no space)"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::join_duration_units;

    fn joined(words: &[&str]) -> Vec<String> {
        join_duration_units(words.iter().copied())
            .into_iter()
            .map(|w| w.into_string().unwrap())
            .collect()
    }

    #[test]
    fn a_unit_word_after_a_duration_joins_it() {
        assert_eq!(
            joined(&[
                "ppybench",
                "--batch",
                "--duration",
                "4",
                "hours",
                "--no-log"
            ]),
            ["ppybench", "--batch", "--duration", "4 hours", "--no-log"]
        );
        assert_eq!(
            joined(&["ppybench", "compare", "-d", "90", "min"]),
            ["ppybench", "compare", "-d", "90 min"]
        );
        assert_eq!(
            joined(&["ppybench", "--duration=4", "h"]),
            ["ppybench", "--duration=4 h"]
        );
        // export's range and step, emulate's fault times: the same.
        assert_eq!(
            joined(&["ppybench", "export", "L", "--start", "1", "min", "--end=2", "h"]),
            ["ppybench", "export", "L", "--start", "1 min", "--end=2 h"]
        );
        assert_eq!(
            joined(&["ppybench", "emulate", "--stall-after", "3", "s"]),
            ["ppybench", "emulate", "--stall-after", "3 s"]
        );
        // Anything else is clap's to judge: a subcommand, a value already with its unit, a
        // unit word that follows no duration.
        for words in [
            &["ppybench", "--duration", "4h", "hours"][..],
            &["ppybench", "--duration", "4", "compare"],
            &["ppybench", "replay", "h"],
            &["ppybench", "--seed", "4", "h"],
            &["ppybench", "--duration", "--batch", "h"],
        ] {
            assert_eq!(joined(words), words, "{words:?}");
        }
    }
}

//! What every configuration section shares: the error of a refused value and the checks that
//! make one. A section's type, `Default` and `validate()` live beside the code that uses it
//! (see `docs/architecture.md`); `experiment::profile` assembles the sections, loads them from
//! TOML and says where a refused value came from (a file's line, a `--set` argument).

/// A value the checks refuse: the field's dotted path (`controller.estimator.beta`,
/// `controller.estimator.theta0[2]`) and what is wrong with it. Whoever knows where the value
/// came from (a file's line, a `--set` argument) adds that.
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    pub field: String,
    pub msg: String,
}

impl Invalid {
    /// The same refusal with the field's path below `section` (a section checks its own
    /// keys, `beta`; the profile mounts it at `controller.estimator`).
    /// A refusal of the section as a whole (an empty `field`) names the section alone.
    pub fn within(self, section: &str) -> Invalid {
        let field = if self.field.is_empty() {
            section.to_string()
        } else {
            format!("{section}.{}", self.field)
        };
        Invalid {
            field,
            msg: self.msg,
        }
    }
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.msg)
    }
}

impl std::error::Error for Invalid {}

/// `bytes` as text, or where it stops being UTF-8 text: a binary file given for a profile,
/// a θ file or a summary is named as such (std's "stream did not contain valid UTF-8" says
/// neither where nor what).
pub fn utf8_text(bytes: Vec<u8>) -> Result<String, String> {
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..at].iter().filter(|&&c| c == b'\n').count() + 1;
        format!("not UTF-8 text (byte {}, line {line})", at + 1)
    })
}

/// Largest text file [`read_text`] reads: a profile or θ file is a few kB.
pub const TEXT_MAX: u64 = 4 << 20;

/// The text file at `path` (a profile, a θ file, a calibration file): a regular file of at
/// most [`TEXT_MAX`] bytes, UTF-8 ([`utf8_text`]'s message if not). Anything else is refused
/// before it is opened or read: a FIFO would block the open for ever, `/dev/zero` would be
/// read until memory ran out.
pub fn read_text(path: impl AsRef<std::path::Path>) -> std::io::Result<String> {
    use std::io::{Error, ErrorKind, Read};
    let path = path.as_ref();
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        let what = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a device, FIFO or socket)"
        };
        return Err(Error::new(ErrorKind::InvalidInput, what));
    }
    if meta.len() > TEXT_MAX {
        return Err(Error::new(
            ErrorKind::InvalidData,
            format!(
                "{} bytes, more than a text input can be ({} MiB)",
                meta.len(),
                TEXT_MAX >> 20
            ),
        ));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)?
        .take(TEXT_MAX + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > TEXT_MAX {
        return Err(Error::new(
            ErrorKind::InvalidData,
            format!("more than a text input can be ({} MiB)", TEXT_MAX >> 20),
        ));
    }
    utf8_text(bytes).map_err(|msg| Error::new(ErrorKind::InvalidData, msg))
}

pub fn invalid(field: &str, msg: impl std::fmt::Display) -> Invalid {
    Invalid {
        field: field.into(),
        msg: msg.to_string(),
    }
}

pub fn check(ok: bool, field: &str, msg: impl std::fmt::Display) -> Result<(), Invalid> {
    if ok {
        Ok(())
    } else {
        Err(invalid(field, msg))
    }
}

pub fn positive(field: &str, x: f64) -> Result<(), Invalid> {
    check(
        x.is_finite() && x > 0.0,
        field,
        format!("must be a finite number > 0 (got {})", short(x)),
    )
}

pub fn non_negative(field: &str, x: f64) -> Result<(), Invalid> {
    check(
        x.is_finite() && x >= 0.0,
        field,
        format!("must be a finite number >= 0 (got {})", short(x)),
    )
}

/// A value within its physical range, `lo ≤ x ≤ hi` in `unit` (NaN and ±∞ are outside). The
/// message gives the range, so a refusal says what would be accepted. Every profile key's range
/// is in its doc comment and in `docs/profiles.md`.
pub fn in_range(field: &str, x: f64, lo: f64, hi: f64, unit: &str) -> Result<(), Invalid> {
    check(
        x >= lo && x <= hi,
        field,
        format!(
            "must be within {} (got {})",
            range_text(lo, hi, unit),
            short(x)
        ),
    )
}

/// `lo … hi unit` as the messages and `docs/profiles.md` write a range.
pub fn range_text(lo: f64, hi: f64, unit: &str) -> String {
    let unit = if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    };
    format!("{} … {}{unit}", short(lo), short(hi))
}

/// `text` to show on a terminal: a control character (an escape sequence in a file name, say,
/// which would move the cursor or clear the screen) written as its escape (`\u{1b}`), the
/// rest as it is.
pub fn printable(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.chars().any(char::is_control) {
        return text.into();
    }
    text.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect::<String>()
        .into()
}

/// [`printable`] line by line: a text of several lines (a table, an error) keeps them.
pub fn printable_lines(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.chars().any(|c| c.is_control() && c != '\n') {
        return text.into();
    }
    let lines: Vec<_> = text.split('\n').map(printable).collect();
    lines.join("\n").into()
}

/// A bound as a person writes it: `0`, `0.01`, `10`, `1e-14`, `4e6`.
pub fn short(x: f64) -> String {
    if x == 0.0 || (1e-3..1e5).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// What a mistyped `word` most likely meant, for an error's "did you mean": the candidates
/// nearest by edit distance (letters inserted, deleted or changed), within half the word's
/// length, as `a` or `a or b` when they tie (`batch-1` is as near to `batch-one` as to
/// `batch-two`); None when nothing is that near.
pub fn closest<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<String> {
    let limit = word.chars().count().div_ceil(2).max(1);
    let near: Vec<(usize, &str)> = candidates
        .into_iter()
        .map(|c| (edit_distance(word, c), c))
        .filter(|&(d, _)| d <= limit)
        .collect();
    let best = near.iter().map(|&(d, _)| d).min()?;
    let names: Vec<&str> = near
        .iter()
        .filter(|&&(d, _)| d == best)
        .map(|&(_, c)| c)
        .collect();
    Some(names.join(" or "))
}

/// Levenshtein distance over characters.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let above = row[j + 1];
            row[j + 1] = (above + 1)
                .min(row[j] + 1)
                .min(diagonal + usize::from(ca != cb));
            diagonal = above;
        }
    }
    row[b.len()]
}

#[cfg(test)]
mod message_tests {
    use super::{closest, edit_distance, printable, printable_lines};

    #[test]
    fn a_control_character_is_shown_as_its_escape() {
        assert!(matches!(
            printable("plain ü"),
            std::borrow::Cow::Borrowed("plain ü")
        ));
        assert_eq!(printable("x\u{1b}[2Jy\n"), "x\\u{1b}[2Jy\\n");
        assert_eq!(printable_lines("a\u{7}\nb\n"), "a\\u{7}\nb\n");
    }

    #[test]
    fn the_nearest_name_within_half_the_word() {
        assert_eq!(edit_distance("batch-1", "batch-one"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("same", "same"), 0);
        let profiles = ["typical", "batch-one", "batch-two", "non-pe"];
        let guess = |w| closest(w, profiles);
        assert_eq!(guess("batch-1").as_deref(), Some("batch-one or batch-two"));
        assert_eq!(guess("batch-tow").as_deref(), Some("batch-two"));
        assert_eq!(guess("nonpe").as_deref(), Some("non-pe"));
        assert_eq!(guess("xyz"), None);
        let kinds = ["adaptive", "pid", "fixed-mf"];
        assert_eq!(closest("adaptve", kinds).as_deref(), Some("adaptive"));
    }
}

#[cfg(test)]
mod text_tests {
    use super::utf8_text;

    #[test]
    fn only_a_regular_text_file_of_bounded_size_is_read() {
        use super::{read_text, TEXT_MAX};
        let err = |p: &str| read_text(p).unwrap_err().to_string();
        assert!(
            err("/dev/zero").contains("not a regular file"),
            "{}",
            err("/dev/zero")
        );
        assert!(err("/").contains("a directory"));
        let dir = std::env::temp_dir().join(format!("ppybench-text-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let big = dir.join("big.toml");
        std::fs::write(&big, vec![b'#'; TEXT_MAX as usize + 1]).unwrap();
        let e = read_text(&big).unwrap_err().to_string();
        assert!(e.contains("more than a text input can be"), "{e}");
        let ok = dir.join("ok.toml");
        std::fs::write(&ok, "a = 1\n").unwrap();
        assert_eq!(read_text(&ok).unwrap(), "a = 1\n");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn text_that_is_not_utf8_is_named_by_byte_and_line() {
        assert_eq!(utf8_text(b"a = 1\n".to_vec()).as_deref(), Ok("a = 1\n"));
        assert_eq!(
            utf8_text(b"\xffrest".to_vec()),
            Err("not UTF-8 text (byte 1, line 1)".into())
        );
        assert_eq!(
            utf8_text(b"a = 1\nb = \"\xc3\"\n".to_vec()),
            Err("not UTF-8 text (byte 12, line 2)".into())
        );
        // A character cut short at the end is where it starts.
        assert_eq!(
            utf8_text("ü".as_bytes()[..1].to_vec()),
            Err("not UTF-8 text (byte 1, line 1)".into())
        );
    }
}

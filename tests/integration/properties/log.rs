//! The log reader and `replay --batch`'s recount on mutated logs: a real short log written by
//! a run, then bytes, lines, cells, header and footer values changed.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

use proptest::prelude::*;

use ppybench::experiment::log::Backpressure;
use ppybench::experiment::replay::{footer_summary, log_info, open_log, Recompute};
use ppybench::experiment::runner::StopFlag;
use ppybench::experiment::setup::{self, LogChoice};
use ppybench::experiment::Profile;

use super::alloc::peak_during;
use super::{config, number_text, run};

/// The log of a 0.3-s batch-one run at 1 kHz with checkpoints every 0.1 s, written once.
fn short_log() -> &'static [u8] {
    static LOG: OnceLock<Vec<u8>> = OnceLock::new();
    LOG.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("ppybench-prop-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("short.csv");
        let _ = std::fs::remove_file(&path);
        let sets: Vec<String> = [
            "experiment.duration_s=0.3",
            "experiment.metric_window_s=0.1",
            "experiment.checkpoint_every_s=0.1",
            "experiment.speed=max",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let p = Profile::load("batch-one")
            .unwrap()
            .with_overrides(&sets)
            .unwrap();
        let stop = StopFlag::default();
        let runner = setup::prepare(
            &p,
            &LogChoice::File(path.clone()),
            Backpressure::Block,
            &stop,
        )
        .unwrap();
        struct Quiet;
        impl ppybench::experiment::runner::Observer for Quiet {}
        setup::run(&p, runner, &stop, &mut Quiet).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        bytes
    })
}

/// Texts for a cell or a header/footer value.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => number_text(),
        1 => prop::sample::select(vec![
            "", "nan", "NaN", "inf", "-inf", "1.7e308", "-1.7e308", "1e-320", "-0", "0x10",
            "18446744073709551616", "4294967296", "-1", " 1", "1 ", "1,2", "#", "\"1\"",
        ])
        .prop_map(String::from),
        1 => "[ -~]{0,12}",
        1 => any::<String>().prop_map(|s| s.replace(['\n', '\r'], "")),
    ]
}

#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(prop::sample::Index, u8),
    Insert(prop::sample::Index, Vec<u8>),
    Delete(prop::sample::Index, usize),
    Truncate(prop::sample::Index),
    DeleteLine(prop::sample::Index),
    DuplicateLine(prop::sample::Index),
    SwapLines(prop::sample::Index, prop::sample::Index),
    /// One cell of a data row.
    Cell(prop::sample::Index, prop::sample::Index, String),
    /// The value of a `# key: value` line of the header or footer (or a profile line's).
    Value(prop::sample::Index, String),
    /// A cell or value made very long.
    Long(prop::sample::Index, usize),
    LineEnds(&'static str),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    use prop::sample::Index;
    prop_oneof![
        2 => (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        1 => (any::<Index>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        1 => (any::<Index>(), 1usize..200).prop_map(|(i, n)| Mutation::Delete(i, n)),
        1 => any::<Index>().prop_map(Mutation::Truncate),
        1 => any::<Index>().prop_map(Mutation::DeleteLine),
        1 => any::<Index>().prop_map(Mutation::DuplicateLine),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        4 => (any::<Index>(), any::<Index>(), value()).prop_map(|(r, c, v)| Mutation::Cell(r, c, v)),
        4 => (any::<Index>(), value()).prop_map(|(i, v)| Mutation::Value(i, v)),
        1 => (any::<Index>(), prop_oneof![1000usize..5000, 1_000_000usize..1_100_000])
            .prop_map(|(i, n)| Mutation::Long(i, n)),
        1 => prop::sample::select(vec!["\r\n", "\r"]).prop_map(Mutation::LineEnds),
    ]
}

fn lines_of(bytes: &[u8]) -> Vec<Vec<u8>> {
    bytes
        .split_inclusive(|&b| b == b'\n')
        .map(|l| l.to_vec())
        .collect()
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    if bytes.is_empty() {
        return;
    }
    let mut lines = lines_of(bytes);
    let is_row = |l: &[u8]| l.first().is_some_and(|b| b.is_ascii_digit() || *b == b'-');
    let rows: Vec<usize> = (0..lines.len()).filter(|&i| is_row(&lines[i])).collect();
    let values: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].starts_with(b"#") && lines[i].contains(&b':'))
        .collect();
    match m {
        Mutation::FlipBit(i, b) => {
            let i = i.index(bytes.len());
            bytes[i] ^= 1 << b;
            return;
        }
        Mutation::Insert(i, b) => {
            let i = i.index(bytes.len() + 1);
            bytes.splice(i..i, b.iter().copied());
            return;
        }
        Mutation::Delete(i, n) => {
            let i = i.index(bytes.len());
            let end = (i + n).min(bytes.len());
            bytes.drain(i..end);
            return;
        }
        Mutation::Truncate(i) => {
            bytes.truncate(i.index(bytes.len()));
            return;
        }
        Mutation::DeleteLine(i) => {
            lines.remove(i.index(lines.len()));
        }
        Mutation::DuplicateLine(i) => {
            let i = i.index(lines.len());
            let l = lines[i].clone();
            lines.insert(i, l);
        }
        Mutation::SwapLines(a, b) => {
            let (a, b) = (a.index(lines.len()), b.index(lines.len()));
            lines.swap(a, b);
        }
        Mutation::Cell(r, c, v) => {
            if rows.is_empty() {
                return;
            }
            let line = &mut lines[rows[r.index(rows.len())]];
            let body = String::from_utf8_lossy(line).trim_end().to_string();
            let mut cells: Vec<String> = body.split(',').map(String::from).collect();
            let k = c.index(cells.len());
            cells[k] = v.clone();
            *line = format!("{}\n", cells.join(",")).into_bytes();
        }
        Mutation::Value(i, v) => {
            if values.is_empty() {
                return;
            }
            let line = &mut lines[values[i.index(values.len())]];
            let text = String::from_utf8_lossy(line).into_owned();
            // `# key: value`, or `# profile.toml | key = value`.
            let cut = match text.find(" = ") {
                Some(at) if text.starts_with("# profile.toml |") => at + 3,
                _ => text.find(':').map_or(0, |at| at + 1),
            };
            *line = format!("{} {v}\n", &text[..cut].trim_end()).into_bytes();
        }
        Mutation::Long(i, n) => {
            let n_lines = lines.len();
            let line = &mut lines[i.index(n_lines)];
            let at = line.len().saturating_sub(1);
            line.splice(at..at, std::iter::repeat_n(b'7', *n));
        }
        Mutation::LineEnds(end) => {
            for l in &mut lines {
                if l.ends_with(b"\n") {
                    l.pop();
                    l.extend_from_slice(end.as_bytes());
                }
            }
        }
    }
    *bytes = lines.concat();
}

/// What `replay --batch` does with a log: open it, recount every row, read the footer.
fn replay(path: &Path, lenient: bool) -> anyhow::Result<u64> {
    let (mut reader, profile) = open_log(path, lenient)?;
    let info = log_info(reader.header(), &profile, path);
    let mut re = Recompute::new(info, &profile)?;
    let mut n = 0;
    while let Some(rec) = reader.next_record()? {
        re.push(&rec);
        n += 1;
    }
    let summary = re.finish(&reader, 0.0);
    let _ = footer_summary(&reader);
    let _ = serde_json::to_string(&summary)?;
    Ok(n)
}

/// Whole-file refusals (no line to name): the file is empty, or what it lacks is no line.
const FILE_LEVEL: [&str; 6] = [
    "whose lines end in CR only",
    "the log's header holds no profile",
    "empty file",
    "the header ends after line",
    "not a complete ppybench header",
    "the log's header says sample_rate_hz",
];

fn scratch_file() -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    // Under target/: the files are removed, the directory stays for the next run.
    let dir =
        PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("prop-mut-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(format!("m{}.csv", N.fetch_add(1, Ordering::Relaxed)))
}

/// A log written by a run, then mutated (bits, bytes, lines, cells, header and footer values,
/// very long lines, CRLF or CR line ends), read strictly and leniently the way `replay
/// --batch` reads it: never a panic; an error names the file and the line (`FILE:LINE:` or
/// `line N`), or is one of the few whole-file refusals; the reader and recount never hold
/// more than 16 times the file plus 8 MiB: the reader's buffers (1 MiB, a line of at most
/// 1 MiB), the metrics, and the header's profile, which TOML parsing and its error messages
/// copy a few times (a 1-MB profile line measured 13 MB). A size taken from a value (a rate
/// of 1e-300, a window of 1e7 s) would be far beyond that.
#[test]
fn fuzz_log_reader_on_mutated_logs() {
    let original = short_log();
    let strategy = prop::collection::vec(mutation(), 1..5);
    run(
        config(128),
        "log reader: mutated logs",
        &strategy,
        |mutations| {
            let mut bytes = original.to_vec();
            for m in &mutations {
                apply(&mut bytes, m);
            }
            let path = scratch_file();
            std::fs::write(&path, &bytes).unwrap();
            let shown = path.display().to_string();
            let bound = 16 * bytes.len() + (8 << 20);
            for lenient in [false, true] {
                let (result, peak) = peak_during(|| replay(&path, lenient));
                prop_assert!(
                    peak <= bound,
                    "{peak} bytes held reading {} bytes (lenient {lenient})",
                    bytes.len()
                );
                if let Err(e) = result {
                    let msg = format!("{e:#}");
                    let digit_after = |mark: &str| {
                        msg.split(mark)
                            .skip(1)
                            .any(|rest| rest.starts_with(|c: char| c.is_ascii_digit()))
                    };
                    let names_line = digit_after(&format!("{shown}:"))
                        || digit_after("line ")
                        || digit_after("lines ");
                    prop_assert!(
                        msg.contains(&shown)
                            && (names_line || FILE_LEVEL.iter().any(|w| msg.contains(w))),
                        "{mutations:?} (lenient {lenient}): {msg}"
                    );
                }
            }
            let _ = std::fs::remove_file(&path);
            Ok(())
        },
    );
    // The log as written replays, with every row.
    let path = scratch_file();
    std::fs::write(&path, original).unwrap();
    assert_eq!(replay(&path, false).unwrap(), 300);
    let _ = std::fs::remove_file(&path);
}

/// Found by the property above: a bad value on a `# profile.toml |` line was named by its
/// line within the profile (`the log's profile header:2:15`), not by its line in the log.
#[test]
fn a_bad_profile_value_in_a_log_is_named_by_its_line_in_the_log() {
    let text = String::from_utf8(short_log().to_vec()).unwrap();
    let (at, line) = text
        .lines()
        .enumerate()
        .filter(|(_, l)| l.starts_with("# profile.toml | "))
        .nth(1)
        .unwrap();
    let key = line.split(" = ").next().unwrap();
    let mutated = text.replacen(line, &format!("{key} = -0e0"), 1);
    let path = scratch_file();
    std::fs::write(&path, mutated).unwrap();
    let e = format!("{:#}", open_log(&path, false).err().unwrap());
    let _ = std::fs::remove_file(&path);
    let want = format!(
        "{}:{}: the profile in the header, line 2",
        path.display(),
        at + 1
    );
    assert!(e.starts_with(&want), "{e}");
}

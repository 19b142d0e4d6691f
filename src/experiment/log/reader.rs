//! The streaming log reader: header first, then one record at a time; never holds the file.
//!
//! Hand-written rather than the `csv` crate: reading a run's log measured 1.8–2.4× faster
//! than `csv` (in eight later runs on a shared 2-core machine 1.5–1.9×, median 1.8×, against
//! `csv` with `str::parse`, and still 1.6–2.2×, median 1.7×, with this module's number parser
//! behind `csv`: most of the gain is the splitting of lines and cells). And csv's comment
//! option, which would skip the `#` header, drops the `#` footer too, whose stop reason and
//! summary a replay needs. The alternative is in `benches/log.rs` (`cargo bench --bench log`).
//!
//! Columns are found by name through [`LOG_COLUMNS`], so logs with other orders, unknown
//! columns or without the optional ones read; a log with exactly the standard columns takes
//! a straight-line parser instead (checked against the table by a test below).

use std::fs::File;
use std::io::{BufRead, BufReader, Seek, SeekFrom};

use super::compress::Source;
use super::parallel::parse_standard;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use chrono::{DateTime, Utc};

use super::columns::column_index;
use super::{
    Format, LogFooter, LogHeader, Record, FOOTER_KEYS, LOG_COLUMNS, MAGIC, N_COLUMNS, TOML_PREFIX,
};
use crate::experiment::record::format::{scan_f64_padded, scan_u32};
use crate::experiment::stop::StopReason;

/// Where a column of the file goes: its index in [`LOG_COLUMNS`], or None for a column this
/// version does not know (read past).
type Slot = Option<usize>;

/// Longest line accepted: a ppybench row is ~100 bytes, a header line a few hundred; a file
/// without line ends is not read into memory whole.
const MAX_LINE: usize = 1 << 20;

/// What one checkpoint can add to a footer line (the summary JSON's row of five numbers is
/// under 200 bytes). A run has at most one checkpoint per sample, so a footer line may be
/// `MAX_LINE` plus this much per row read — and never more than the file.
const FOOTER_BYTES_PER_ROW: usize = 256;

/// The rows' mean time step may differ this much (relative) from the header's sample rate: a
/// serial device's clock may drift by 0.1 % (docs/protocol.md §5.3), rows are rounded to 1 µs.
const RATE_TOLERANCE: f64 = 0.01;

/// Row problems listed one by one in `warnings()` (the count is in `skipped_rows()`).
const MAX_ROW_WARNINGS: usize = 20;

/// `#` lines that are not `# key: value`, listed one by one in `warnings()` (the rest are
/// counted in one more): a few compressed kilobytes can hold millions of them, and each kept
/// would be ~100 bytes of memory and a line of every report.
const MAX_COMMENT_WARNINGS: usize = 20;

/// `# key: value` lines kept of a footer; past them the footer is not the writer's (which
/// has ~40) and the rest are counted as ignored, not kept.
const MAX_FOOTER_LINES: usize = 1_000;

/// A header (its `# key: value` lines and the profile's TOML, ~10 KB from the writer) that
/// runs on past this without its column row is not a log's.
const MAX_HEADER_BYTES: usize = 8 << 20;

/// Reads a ppybench CSV log row by row.
///
/// Strict (`lenient = false`): the first bad row is an error naming the file, line and
/// column, and ends the stream. Lenient: bad rows are skipped and counted. Either way a last
/// line cut off mid-row (a crash while writing) ends the stream with a warning, not an error —
/// even if what is left of it would parse, since its last cell may have lost digits.
pub struct LogReader {
    path: PathBuf,
    /// The file, or the text its zstd stream decodes to.
    input: BufReader<Source>,
    lenient: bool,
    header: LogHeader,
    names: Vec<String>,
    slots: Vec<Slot>,
    /// The columns are exactly [`super::COLUMNS`]: rows take the straight-line path.
    standard: bool,
    /// The current line, then 8 zero bytes.
    buf: Vec<u8>,
    /// Length of the current line in `buf`.
    len: usize,
    line_no: u64,
    rows: u64,
    skipped: u64,
    row_warnings: usize,
    warnings: Vec<String>,
    /// `#` lines ignored in the header and after the rows (see [`MAX_COMMENT_WARNINGS`]).
    header_ignored: usize,
    footer_ignored: usize,
    footer_lines: Vec<(u64, String, String)>,
    footer: Option<LogFooter>,
    done: bool,
    /// Bytes of the file consumed so far (the start of the next line).
    offset: u64,
    /// Where the rows begin (after the column row).
    data_start: u64,
    /// `warnings.len()` when the end of the stream was reached.
    end_warnings_from: usize,
    /// (offset, line number) just after the last row read or skipped: footer lines past it
    /// are read again after a seek.
    row_end: (u64, u64),
    /// The file's size when opened: no line is longer.
    file_len: u64,
    /// Time and line of the last row returned (NaN before the first, and after a seek): the
    /// next row's time must be later.
    prev_t: (f64, u64),
    /// Time and line of the first row returned.
    first_t: Option<(f64, u64)>,
    /// The rows come parsed from other threads ([`LogReader::read_in_parallel`]).
    parallel: bool,
    /// The record [`LogReader::next_records`] hands out when it reads one.
    one: Record,
}

/// A place between two rows of a log, to come back to with [`LogReader::seek`] (e.g. an
/// index of one point per minute for seeking in a replay).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResumePoint {
    offset: u64,
    line_no: u64,
    rows: u64,
    skipped: u64,
    row_warnings: usize,
    warnings: usize,
}

/// `# key: value` → (key, value); `# key:` gives an empty value.
fn key_value(line: &str) -> Option<(&str, &str)> {
    let body = line.strip_prefix('#')?.trim_start();
    let (k, v) = body.split_once(':')?;
    let k = k.trim();
    if k.is_empty() {
        return None;
    }
    Some((k, v.strip_prefix(' ').unwrap_or(v)))
}

fn parse_time(v: &str) -> Result<DateTime<Utc>> {
    Ok(DateTime::parse_from_rfc3339(v.trim())
        .map_err(|e| anyhow!("'{v}' is not an ISO 8601 time ({e})"))?
        .with_timezone(&Utc))
}

/// `1.2.3` (and `1.2.3-rc1`, `v1.2`) as numbers to compare; None for anything else.
fn version_key(v: &str) -> Option<[u64; 3]> {
    let v = v.trim().trim_start_matches('v');
    let core = v.split(['-', '+', ' ']).next()?;
    let mut key = [0u64; 3];
    let mut parts = core.split('.');
    for slot in key.iter_mut() {
        match parts.next() {
            Some(p) => *slot = p.parse().ok()?,
            None => break,
        }
    }
    if parts.next().is_some() || core.is_empty() {
        return None;
    }
    Some(key)
}

fn parse_count(v: &str) -> Result<u64> {
    v.trim()
        .parse()
        .map_err(|_| anyhow!("'{v}' is not a whole number"))
}

/// A cell for an error message: lossy text, cut short.
fn show(cell: &[u8]) -> String {
    let s = String::from_utf8_lossy(cell);
    if s.chars().count() > 40 {
        format!("{}…", s.chars().take(40).collect::<String>())
    } else {
        s.into_owned()
    }
}

impl LogReader {
    /// Open a log and read its header and column row.
    pub fn open(path: &Path, lenient: bool) -> Result<LogReader> {
        // Looked at before opening: open() on a FIFO without a writer blocks for ever.
        let meta = std::fs::metadata(path)
            .with_context(|| format!("cannot open log {}", path.display()))?;
        if !meta.is_file() {
            bail!(
                "{}: not a regular file ({}); a log is read from a file",
                path.display(),
                file_kind(&meta.file_type())
            );
        }
        let file =
            File::open(path).with_context(|| format!("cannot open log {}", path.display()))?;
        let source = Source::new(file, path)?;
        let mut r = LogReader {
            path: path.to_path_buf(),
            input: BufReader::with_capacity(1 << 20, source),
            lenient,
            header: LogHeader {
                version: String::new(),
                profile_name: String::new(),
                profile_toml: String::new(),
                plant: String::new(),
                controller: String::new(),
                seed: 0,
                sample_rate_hz: 0.0,
                started_utc: DateTime::<Utc>::UNIX_EPOCH,
                extra: Vec::new(),
            },
            names: Vec::new(),
            slots: Vec::new(),
            standard: false,
            buf: Vec::with_capacity(256),
            len: 0,
            line_no: 0,
            rows: 0,
            skipped: 0,
            row_warnings: 0,
            warnings: Vec::new(),
            header_ignored: 0,
            footer_ignored: 0,
            footer_lines: Vec::new(),
            footer: None,
            done: false,
            offset: 0,
            data_start: 0,
            end_warnings_from: 0,
            row_end: (0, 0),
            file_len: meta.len(),
            prev_t: (f64::NAN, 0),
            first_t: None,
            parallel: false,
            one: Record::default(),
        };
        r.refuse_cr_only()?;
        r.read_header()?;
        Ok(r)
    }

    /// A log saved with old Mac line endings (CR only) is one line to this reader: say so,
    /// instead of "not a ppybench log".
    fn refuse_cr_only(&mut self) -> Result<()> {
        let head = self
            .input
            .fill_buf()
            .with_context(|| format!("cannot read log {}", self.path.display()))?;
        let head = head.strip_prefix("\u{feff}".as_bytes()).unwrap_or(head);
        let first_line = &head[..memchr::memchr(b'\n', head).unwrap_or(head.len())];
        let cr_only = memchr::memchr(b'\r', first_line).is_some_and(|i| i + 1 < first_line.len());
        if head.starts_with(MAGIC.as_bytes()) && cr_only {
            let p = self.path.display();
            bail!(
                "{p}: a ppybench log whose lines end in CR only (old Mac line endings), not LF \
                 or CR LF: convert it first, e.g. tr '\\r' '\\n' < {p} > fixed.csv"
            );
        }
        Ok(())
    }

    fn at(&self, line: u64) -> String {
        format!("{}:{line}", self.path.display())
    }

    /// Next line into `self.buf` without its line ending (then 8 zero bytes, so the number
    /// scanner can always load 8 bytes). None at end of file; Some(false) for a last line
    /// that has no newline (cut off).
    fn read_line(&mut self) -> Result<Option<bool>> {
        self.buf.clear();
        // read_until, with a SIMD search for the line end (std's is a plain loop).
        let mut n = 0;
        loop {
            let chunk = match self.input.fill_buf() {
                Ok(c) => c,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(e)
                        .with_context(|| format!("cannot read log {}", self.path.display()))
                }
            };
            if chunk.is_empty() {
                break;
            }
            match memchr::memchr(b'\n', chunk) {
                Some(i) => {
                    self.buf.extend_from_slice(&chunk[..=i]);
                    self.input.consume(i + 1);
                    n += i + 1;
                    break;
                }
                None => {
                    let k = chunk.len();
                    self.buf.extend_from_slice(chunk);
                    self.input.consume(k);
                    n += k;
                    if n > MAX_LINE && n > self.line_cap() {
                        return Err(self.too_long());
                    }
                }
            }
        }
        if n == 0 {
            self.len = 0;
            return Ok(None);
        }
        self.offset += n as u64;
        self.line_no += 1;
        let complete = self.buf.last() == Some(&b'\n');
        if complete {
            self.buf.pop();
        }
        if self.buf.last() == Some(&b'\r') {
            self.buf.pop();
        }
        self.len = self.buf.len();
        self.buf.extend_from_slice(&[0; 8]);
        Ok(Some(complete))
    }

    /// The longest the line being read may be: `MAX_LINE`, or for a footer line (its summary
    /// JSON holds every checkpoint) a bound from the rows read and the file's size.
    fn line_cap(&self) -> usize {
        let footer = self.data_start > 0 && self.buf.first() == Some(&b'#');
        if !footer {
            return MAX_LINE;
        }
        let rows = (self.rows + self.skipped + 1) as usize;
        let by_rows = MAX_LINE.saturating_add(rows.saturating_mul(FOOTER_BYTES_PER_ROW));
        by_rows.min(usize::try_from(self.file_len).unwrap_or(usize::MAX))
    }

    #[cold]
    fn too_long(&self) -> anyhow::Error {
        let (p, line) = (self.path.display(), self.line_no + 1);
        if self.line_cap() > MAX_LINE {
            anyhow!(
                "{p}: footer line {line} is longer than {} bytes, more than a summary of {} rows \
                 can need: not a ppybench log's footer",
                self.line_cap(),
                self.rows + self.skipped
            )
        } else if self.data_start > 0 {
            // Past the header: a log whose rows are its own, damaged at this line.
            anyhow!(
                "{p}: line {line} is longer than {MAX_LINE} bytes, far more than any row a \
                 ppybench log holds: the file is damaged there"
            )
        } else {
            anyhow!("{p}: line {line} is longer than {MAX_LINE} bytes: not a ppybench log")
        }
    }

    /// The current line, without its line ending.
    fn line(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    fn text_line(&self) -> Result<&str> {
        std::str::from_utf8(self.line())
            .map_err(|_| anyhow!("{}: not UTF-8 text", self.at(self.line_no)))
    }

    /// The header: line 1 (the magic and version), then `# key: value` lines and the
    /// profile's TOML up to the column row.
    fn read_header(&mut self) -> Result<()> {
        self.read_magic()?;
        let shown = self.path.display().to_string();
        let mut toml = String::new();
        let mut seen: Vec<&'static str> = Vec::new();
        let mut header_bytes = 0usize;
        loop {
            let complete = match self.read_line()? {
                None => bail!(
                    "{shown}: the header ends after line {} without the column row ({})",
                    self.line_no,
                    super::COLUMNS
                ),
                Some(c) => c,
            };
            if self.len == 0 {
                continue;
            }
            if !complete {
                bail!(
                    "{}: the header is cut off (the log was never started properly)",
                    self.at(self.line_no)
                );
            }
            let line_no = self.line_no;
            let text = self.text_line()?.to_string();
            if !text.starts_with('#') {
                self.header.profile_toml = toml;
                if self.header_ignored > MAX_COMMENT_WARNINGS {
                    self.warnings.push(format!(
                        "{shown}: {} more header lines ignored (not '# key: value')",
                        self.header_ignored - MAX_COMMENT_WARNINGS
                    ));
                }
                return self.read_columns(&text, &seen);
            }
            header_bytes += text.len() + 1;
            if header_bytes > MAX_HEADER_BYTES {
                bail!(
                    "{}: the header runs past {} MiB without the column row ({}): not a \
                     ppybench log",
                    self.at(line_no),
                    MAX_HEADER_BYTES >> 20,
                    super::COLUMNS
                );
            }
            if let Some(rest) = text.strip_prefix(TOML_PREFIX) {
                toml.push_str(rest.strip_prefix(' ').unwrap_or(rest));
                toml.push('\n');
                continue;
            }
            let Some((k, v)) = key_value(&text) else {
                self.header_ignored += 1;
                if self.header_ignored <= MAX_COMMENT_WARNINGS {
                    self.warnings.push(format!(
                        "{}: header line ignored (not '# key: value')",
                        self.at(line_no)
                    ));
                }
                continue;
            };
            if let Some(key) = self.header_field(k, v, line_no)? {
                seen.push(key);
            }
        }
    }

    /// Line 1: `MAGIC <version>` (a byte-order mark allowed before it).
    fn read_magic(&mut self) -> Result<()> {
        let shown = self.path.display().to_string();
        match self.read_line()? {
            None if self.file_len == 0 => bail!("{shown}: empty file, not a ppybench log"),
            // Bytes that decode to no text: a zstd stream cut off inside its first block.
            None => bail!(
                "{shown}: a compressed log cut off before its first block ended ({} bytes that \
                 hold no text yet), not a whole ppybench log",
                self.file_len
            ),
            Some(_) => {
                let first = String::from_utf8_lossy(self.line());
                let first = first.trim_start_matches('\u{feff}');
                let version = first
                    .strip_prefix(MAGIC)
                    .filter(|rest| rest.is_empty() || rest.starts_with(' '));
                match version {
                    Some(v) => {
                        self.header.version = v.trim().to_string();
                        self.warn_if_newer();
                    }
                    None => bail!(
                        "{shown}: not a ppybench log (line 1 should be '{MAGIC} <version>', \
                         found '{}')",
                        show(first.as_bytes())
                    ),
                }
            }
        }
        Ok(())
    }

    /// A `# key: value` line of the header into its field: the key, if it is one of the
    /// header's own (the rest are kept as extra fields).
    fn header_field(&mut self, k: &str, v: &str, line_no: u64) -> Result<Option<&'static str>> {
        let at = self.at(line_no);
        let bad = |what: anyhow::Error| anyhow!("{at}: header field '{k}': {what}");
        let h = &mut self.header;
        let key: &'static str = match k {
            "started_utc" => {
                h.started_utc = parse_time(v).map_err(bad)?;
                "started_utc"
            }
            "profile" => {
                h.profile_name = v.to_string();
                "profile"
            }
            "plant" => {
                h.plant = v.to_string();
                "plant"
            }
            "controller" => {
                h.controller = v.to_string();
                "controller"
            }
            "seed" => {
                h.seed = parse_count(v).map_err(bad)?;
                "seed"
            }
            "sample_rate_hz" => {
                h.sample_rate_hz = match v.trim().parse::<f64>() {
                    Ok(x) if x.is_finite() && x > 0.0 => x,
                    _ => return Err(bad(anyhow!("'{v}' is not a rate > 0"))),
                };
                "sample_rate_hz"
            }
            _ => {
                h.extra.push((k.to_string(), v.to_string()));
                return Ok(None);
            }
        };
        Ok(Some(key))
    }

    /// A log from a newer ppybench may hold what this one does not know (it reads by name and
    /// ignores the rest): say so, naming both versions.
    fn warn_if_newer(&mut self) {
        let ours = env!("CARGO_PKG_VERSION");
        if let (Some(theirs), Some(mine)) = (version_key(&self.header.version), version_key(ours)) {
            if theirs > mine {
                self.warnings.push(format!(
                    "{}: written by ppybench {}, newer than this ppybench {ours}: columns and \
                     lines it does not know are ignored (update ppybench to read them)",
                    self.at(1),
                    self.header.version
                ));
            }
        }
    }

    fn read_columns(&mut self, text: &str, seen: &[&str]) -> Result<()> {
        for key in super::HEADER_KEYS {
            if !seen.contains(&key) {
                bail!(
                    "{}: not a complete ppybench header: no '# {key}:' line before the column row",
                    self.path.display()
                );
            }
        }
        let at = self.at(self.line_no);
        for name in text.split(',') {
            let name = name.trim();
            let slot = column_index(name);
            if slot.is_some() && self.slots.contains(&slot) {
                bail!("{at}: column '{name}' appears twice");
            }
            self.names.push(name.to_string());
            self.slots.push(slot);
        }
        for (k, col) in LOG_COLUMNS.iter().enumerate() {
            if col.required && !self.slots.contains(&Some(k)) {
                bail!(
                    "{at}: missing column '{}' (the column row is '{text}')",
                    col.name
                );
            }
        }
        self.standard = self.slots.iter().copied().eq((0..N_COLUMNS).map(Some));
        self.data_start = self.offset;
        self.row_end = (self.offset, self.line_no);
        Ok(())
    }

    pub fn header(&self) -> &LogHeader {
        &self.header
    }

    /// Column names as the file gives them.
    pub fn columns(&self) -> &[String] {
        &self.names
    }

    /// Rows returned so far.
    pub fn rows_read(&self) -> u64 {
        self.rows
    }

    /// Bad rows skipped (lenient mode).
    pub fn skipped_rows(&self) -> u64 {
        self.skipped
    }

    /// Problems that did not stop the stream: a cut-off last line, no footer, skipped rows, …
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The footer, once the stream is exhausted (None for a log whose run never ended
    /// cleanly).
    pub fn footer(&self) -> Option<&LogFooter> {
        self.footer.as_ref()
    }

    fn fields_error(&self) -> String {
        let n = self.line().iter().filter(|&&b| b == b',').count() + 1;
        format!("{n} fields, the column row has {}", self.slots.len())
    }

    fn cell_error(&self, i: usize, start: usize, end: usize, what: &str) -> String {
        format!(
            "column '{}' (field {}): '{}' is not {what}",
            self.names[i],
            i + 1,
            show(&self.line()[start..end])
        )
    }

    /// One pass over the line: each cell is scanned and parsed in place.
    fn parse_row(&self) -> std::result::Result<Record, String> {
        if self.standard {
            return self.parse_standard_row();
        }
        let (buf, len) = (&self.buf[..], self.len);
        // Values by column (no per-cell jump: a `match` on the column mispredicts); a
        // missing optional column stays NaN.
        let mut vals = [f64::NAN; N_COLUMNS];
        let last = self.slots.len() - 1;
        let mut pos = 0;
        for (i, &slot) in self.slots.iter().enumerate() {
            let end = match slot {
                None => buf[pos..len]
                    .iter()
                    .position(|&b| b == b',')
                    .map_or(len, |p| pos + p),
                Some(k) if LOG_COLUMNS[k].format == Format::Integer => {
                    let (v, end) = scan_u32(&buf[..len], pos);
                    let v = v.ok_or_else(|| self.cell_error(i, pos, end, "a whole number"))?;
                    vals[k] = v as f64;
                    end
                }
                Some(k) => {
                    let (v, end) = scan_f64_padded(buf, pos, len);
                    vals[k] = v.ok_or_else(|| self.cell_error(i, pos, end, "a number"))?;
                    end
                }
            };
            pos = self.next_cell(i, last, end)?;
        }
        Ok(Record::from_cells(&vals))
    }

    /// [`Self::parse_row`] for the columns in the writer's order: no dispatch per cell, and
    /// the error text is only built for a bad row.
    #[inline(always)]
    fn parse_standard_row(&self) -> std::result::Result<Record, String> {
        parse_standard(&self.buf, self.len).map_err(|(i, start, end)| self.row_error(i, start, end))
    }

    /// What is wrong with field `i` (from `start` to `end`) of a standard row.
    #[cold]
    fn row_error(&self, i: usize, start: usize, end: usize) -> String {
        let integer = LOG_COLUMNS[i].format == Format::Integer;
        let what = if integer {
            "a whole number"
        } else {
            "a number"
        };
        let cell = &self.line()[start..end];
        let parses = if integer {
            super::parse_u32(cell).is_some()
        } else {
            super::parse_f64(cell).is_some()
        };
        if parses {
            // The cell is fine: the row has too few or too many fields.
            self.fields_error()
        } else {
            self.cell_error(i, start, end, what)
        }
    }

    /// After field `i` ended at `end`: the start of the next one, or an error when the row
    /// has too few or too many fields.
    #[inline(always)]
    fn next_cell(&self, i: usize, last: usize, end: usize) -> std::result::Result<usize, String> {
        let at_end = end >= self.len;
        if (i < last) == at_end {
            return Err(self.fields_error());
        }
        Ok(end + 1)
    }

    fn warn_row(&mut self, msg: String) {
        self.row_warnings += 1;
        if self.row_warnings <= MAX_ROW_WARNINGS {
            self.warnings.push(msg);
        }
    }

    /// Where the next record will come from.
    pub fn resume_point(&self) -> ResumePoint {
        ResumePoint {
            offset: self.row_end.0,
            line_no: self.row_end.1,
            rows: self.rows,
            skipped: self.skipped,
            row_warnings: self.row_warnings,
            warnings: if self.done {
                self.end_warnings_from
            } else {
                self.warnings.len()
            },
        }
    }

    /// Continue reading from `point`, taken from [`LogReader::resume_point`] on this log
    /// (earlier or later than where the reader is). Counters and warnings are as they were
    /// at that point; the footer is read again at the end.
    pub fn seek(&mut self, point: ResumePoint) -> Result<()> {
        if point.offset < self.data_start {
            bail!(
                "{}: cannot seek to byte {}: the rows start at byte {}",
                self.path.display(),
                point.offset,
                self.data_start
            );
        }
        self.input
            .seek(SeekFrom::Start(point.offset))
            .with_context(|| format!("cannot seek in log {}", self.path.display()))?;
        self.offset = point.offset;
        self.line_no = point.line_no;
        self.rows = point.rows;
        self.skipped = point.skipped;
        self.row_warnings = point.row_warnings;
        self.warnings.truncate(point.warnings);
        self.row_end = (point.offset, point.line_no);
        // The row before the point is not known here: the next one is not compared with it.
        self.prev_t = (f64::NAN, 0);
        self.footer_lines.clear();
        self.footer_ignored = 0;
        self.footer = None;
        self.done = false;
        Ok(())
    }

    /// Read the rows from here on with every core: the text is read (a compressed log
    /// decoded) on a thread of its own and the rows parsed on one worker thread per core,
    /// then taken in order (the `parallel` module). The rows, warnings and errors are the same
    /// as read on this thread; [`LogReader::seek`] is refused afterwards. Nothing changes on
    /// a single core, or for a log whose columns are not the standard ones (their rows take
    /// the table-driven parser). Call it before the first row is read.
    pub fn read_in_parallel(&mut self) -> Result<()> {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cores < 2 {
            return Ok(());
        }
        self.read_in_parallel_with(cores, super::parallel::BLOCK)
    }

    /// Whether the rows are read on other threads ([`LogReader::read_in_parallel`]).
    pub fn is_parallel(&self) -> bool {
        self.parallel
    }

    /// [`LogReader::read_in_parallel`] with `workers` parsing threads and blocks of `block`
    /// bytes, whatever the number of cores (for tests: small blocks put many block ends
    /// among the rows).
    pub fn read_in_parallel_with(&mut self, workers: usize, block: usize) -> Result<()> {
        if self.parallel || !self.standard || self.done || self.offset != self.data_start {
            return Ok(());
        }
        let cap = self.input.capacity();
        let stand_in = BufReader::with_capacity(
            cap,
            Source::Parallel(Box::new(super::parallel::Pipeline::inert())),
        );
        let input = std::mem::replace(&mut self.input, stand_in);
        let first = input.buffer().to_vec();
        let started = super::parallel::Pipeline::start(
            input.into_inner(),
            Source::cut_off,
            first,
            workers,
            block,
        );
        // Without its threads the source is gone: the stream is over.
        self.done = started.is_err();
        let pipeline = started.with_context(|| {
            format!(
                "cannot start the threads reading log {}",
                self.path.display()
            )
        })?;
        *self.input.get_mut() = Source::Parallel(Box::new(pipeline));
        self.parallel = true;
        Ok(())
    }

    /// The next records, at least one and at most `max` (at least 1); empty at the end of the
    /// rows. Read in parallel, these are the rows a worker parsed that come next, handed out
    /// without a copy; otherwise one record, as [`LogReader::next_record`] reads it. After an
    /// error the stream is over.
    #[inline]
    pub fn next_records(&mut self, max: usize) -> Result<&[Record]> {
        let ready = self.parallel
            && !self.done
            && self.footer_lines.is_empty()
            && self.input.buffer().is_empty();
        if ready {
            let taken = match self.input.get_mut() {
                Source::Parallel(p) => p.take_rows(self.prev_t.0, max),
                _ => None,
            };
            if let Some(taken) = taken {
                let n = taken.count as u64;
                self.offset += taken.bytes as u64;
                if self.first_t.is_none() {
                    self.first_t = Some((taken.t_first, self.line_no + 1));
                }
                self.line_no += n;
                self.rows += n;
                self.row_end = (self.offset, self.line_no);
                self.prev_t = (taken.t_last, self.line_no);
                // (Only a pipeline hands out rows.)
                return Ok(match self.input.get_ref() {
                    Source::Parallel(p) => p.taken(&taken),
                    _ => &[],
                });
            }
        }
        match self.read_record()? {
            Some(rec) => {
                self.one = rec;
                Ok(std::slice::from_ref(&self.one))
            }
            None => Ok(&[]),
        }
    }

    /// The next record; None at the end of the rows. After an error the stream is over.
    pub fn next_record(&mut self) -> Result<Option<Record>> {
        if self.parallel {
            return Ok(self.next_records(1)?.first().copied());
        }
        self.read_record()
    }

    /// The next record read on this thread, from the text.
    fn read_record(&mut self) -> Result<Option<Record>> {
        if let Some(rec) = self.next_in_place() {
            return Ok(Some(rec));
        }
        while !self.done {
            let line = self.read_line();
            let Some(complete) = line.inspect_err(|_| self.done = true)? else {
                self.end_of_stream()?;
                break;
            };
            if !complete {
                let what = if self.line().first() == Some(&b'#') {
                    "footer line"
                } else {
                    "row"
                };
                self.warnings.push(format!(
                    "{}: last {what} cut off (no line end; a crash while writing?): ignored",
                    self.at(self.line_no)
                ));
                self.end_of_stream()?;
                break;
            }
            if self.len == 0 {
                continue;
            }
            if self.buf[0] == b'#' {
                self.footer_line()?;
                continue;
            }
            let result = if self.footer_lines.is_empty() {
                self.parse_row()
                    .and_then(|rec| self.time_error(rec.t_s).map_or(Ok(rec), Err))
            } else {
                Err("data row after the footer".to_string())
            };
            match result {
                Ok(rec) => {
                    self.rows += 1;
                    self.row_end = (self.offset, self.line_no);
                    self.took_time(rec.t_s);
                    return Ok(Some(rec));
                }
                Err(msg) => {
                    let msg = format!("{}: {msg}", self.at(self.line_no));
                    if self.lenient {
                        self.skipped += 1;
                        self.row_end = (self.offset, self.line_no);
                        self.warn_row(format!("{msg}: row skipped"));
                    } else {
                        self.done = true;
                        bail!(msg);
                    }
                }
            }
        }
        Ok(None)
    }

    /// The common case without a copy: a whole standard row in the read buffer, with 8
    /// bytes after it. Anything else (or any problem) is left to the general path.
    #[inline]
    fn next_in_place(&mut self) -> Option<Record> {
        if !self.standard || self.done || !self.footer_lines.is_empty() {
            return None;
        }
        let chunk = self.input.fill_buf().ok()?;
        let nl = memchr::memchr(b'\n', chunk)?;
        if chunk.len() < nl + 9 || chunk[0] == b'#' {
            return None;
        }
        let len = if nl > 0 && chunk[nl - 1] == b'\r' {
            nl - 1
        } else {
            nl
        };
        if len == 0 {
            return None;
        }
        let rec = parse_standard(chunk, len).ok()?;
        // A time that does not go on is the general path's to report.
        // (Before the first row `prev_t` is NaN and any finite time follows it.)
        if !rec.t_s.is_finite() || rec.t_s <= self.prev_t.0 {
            return None;
        }
        self.input.consume(nl + 1);
        self.offset += nl as u64 + 1;
        self.line_no += 1;
        self.rows += 1;
        self.row_end = (self.offset, self.line_no);
        self.took_time(rec.t_s);
        Some(rec)
    }

    /// Why a row's time cannot follow the last row returned: not finite, or not later.
    #[cold]
    fn time_error(&self, t: f64) -> Option<String> {
        let (prev, line) = self.prev_t;
        if !t.is_finite() {
            Some(format!("column 't_s': time {t} is not a finite number"))
        } else if t <= prev {
            Some(format!(
                "column 't_s': time {t} s does not come after {prev} s (line {line}): rows \
                 out of order or repeated"
            ))
        } else {
            None
        }
    }

    #[inline(always)]
    fn took_time(&mut self, t: f64) {
        self.prev_t = (t, self.line_no);
        if self.first_t.is_none() {
            self.first_t = Some((t, self.line_no));
        }
    }

    /// The rows' mean time step against the header's sample rate: a header from another run,
    /// or an edited one, would size every figure of a replay wrong.
    fn check_rate(&mut self) -> Result<()> {
        let (Some((t0, first)), (t1, last)) = (self.first_t, self.prev_t) else {
            return Ok(());
        };
        let steps = (self.rows + self.skipped).saturating_sub(1);
        if steps == 0 || !t1.is_finite() {
            return Ok(());
        }
        let step = (t1 - t0) / steps as f64;
        let h = 1.0 / self.header.sample_rate_hz;
        if (step / h - 1.0).abs() <= RATE_TOLERANCE {
            return Ok(());
        }
        let msg = format!(
            "{}: lines {first}–{last}: the rows are {:.6} ms apart on average ({:.6} Hz), but \
             the header says sample_rate_hz: {} ({:.6} ms): a header from another run, or \
             rows missing",
            self.path.display(),
            1e3 * step,
            1.0 / step,
            self.header.sample_rate_hz,
            1e3 * h
        );
        if !self.lenient {
            bail!(msg);
        }
        self.warnings.push(msg);
        Ok(())
    }

    fn footer_line(&mut self) -> Result<()> {
        let text = String::from_utf8_lossy(self.line()).into_owned();
        match key_value(&text) {
            Some((k, v)) if self.footer_lines.len() < MAX_FOOTER_LINES => {
                self.footer_lines
                    .push((self.line_no, k.to_string(), v.to_string()))
            }
            kv => {
                self.footer_ignored += 1;
                if self.footer_ignored <= MAX_COMMENT_WARNINGS {
                    let why = match kv {
                        Some(_) => format!("the footer's first {MAX_FOOTER_LINES} kept"),
                        None => "not '# key: value'".to_string(),
                    };
                    self.warnings.push(format!(
                        "{}: comment line ignored ({why})",
                        self.at(self.line_no)
                    ));
                }
            }
        }
        Ok(())
    }

    fn end_of_stream(&mut self) -> Result<()> {
        self.done = true;
        self.end_warnings_from = self.warnings.len();
        if let Some(cut) = self.input.get_ref().cut_off() {
            self.warnings
                .push(format!("{}: {cut}", self.path.display()));
        }
        self.check_rate()?;
        if self.row_warnings > MAX_ROW_WARNINGS {
            self.warnings.push(format!(
                "{} more bad rows not listed",
                self.row_warnings - MAX_ROW_WARNINGS
            ));
        }
        if self.footer_ignored > MAX_COMMENT_WARNINGS {
            self.warnings.push(format!(
                "{}: {} more comment lines ignored, not listed",
                self.path.display(),
                self.footer_ignored - MAX_COMMENT_WARNINGS
            ));
        }
        if self.footer_lines.is_empty() {
            self.warnings.push(format!(
                "{}: no footer: the run did not end cleanly (crash or power loss?)",
                self.path.display()
            ));
            return Ok(());
        }
        let (f, seen) = self.footer_fields()?;
        let missing: Vec<&str> = FOOTER_KEYS
            .iter()
            .copied()
            .filter(|k| !seen.contains(k))
            .collect();
        if !missing.is_empty() {
            self.warnings.push(format!(
                "{}: incomplete footer (no {}): ignored",
                self.path.display(),
                missing.join(", ")
            ));
            return Ok(());
        }
        let data_rows = self.rows + self.skipped;
        if f.samples != data_rows {
            self.warnings.push(format!(
                "{}: the footer counts {} samples, the file has {data_rows} rows",
                self.path.display(),
                f.samples
            ));
        }
        if let Err(why) = super::read_footer_summary(&f) {
            self.warnings.push(format!(
                "{}: the footer's summary does not read ({why}): it is ignored",
                self.path.display()
            ));
        }
        self.footer = Some(f);
        Ok(())
    }

    /// The footer's `# key: value` lines as a footer, and which of its own keys were there
    /// (the rest are kept as extra fields). A bad value is an error, or a warning when
    /// lenient.
    fn footer_fields(&mut self) -> Result<(LogFooter, Vec<&'static str>)> {
        let mut f = LogFooter {
            ended_utc: DateTime::<Utc>::UNIX_EPOCH,
            samples: 0,
            saturated_samples: 0,
            dropped_samples: 0,
            stop_reason: StopReason::Other(String::new()),
            extra: Vec::new(),
        };
        let mut seen: Vec<&'static str> = Vec::new();
        for (line_no, k, v) in std::mem::take(&mut self.footer_lines) {
            let parsed = match k.as_str() {
                "ended_utc" => parse_time(&v).map(|t| f.ended_utc = t),
                "samples" => parse_count(&v).map(|n| f.samples = n),
                "saturated_samples" => parse_count(&v).map(|n| f.saturated_samples = n),
                "dropped_samples" => parse_count(&v).map(|n| f.dropped_samples = n),
                "stop_reason" => {
                    f.stop_reason = StopReason::parse(&v);
                    Ok(())
                }
                _ => {
                    f.extra.push((k, v));
                    continue;
                }
            };
            match parsed {
                Ok(()) => {
                    if let Some(key) = FOOTER_KEYS.iter().find(|key| **key == k) {
                        seen.push(*key);
                    }
                }
                Err(e) => {
                    let msg = format!("{}: footer field '{k}': {e}", self.at(line_no));
                    if !self.lenient {
                        bail!(msg);
                    }
                    self.warnings.push(msg);
                }
            }
        }
        Ok((f, seen))
    }
}

impl Iterator for LogReader {
    type Item = Result<Record>;
    fn next(&mut self) -> Option<Result<Record>> {
        self.next_record().transpose()
    }
}

/// What a path that is not a regular file is, for an error message.
fn file_kind(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a file"
    }
}

#[cfg(test)]
mod tests {
    use super::super::columns::awkward_records;
    use super::super::NumWriter;
    use super::*;
    use crate::scratch::Scratch;

    fn header_text(columns: &str) -> String {
        let header = LogHeader::for_tests();
        header
            .to_text()
            .unwrap()
            .replace(super::super::COLUMNS, columns)
    }

    /// Every record of the log at `path`, through the straight-line parser when `fast` and
    /// the table-driven one otherwise.
    fn read(path: &Path, fast: bool) -> (bool, Vec<Record>) {
        let mut r = LogReader::open(path, false).unwrap();
        let standard = r.standard;
        r.standard &= fast;
        let mut out = Vec::new();
        while let Some(rec) = r.next_record().unwrap() {
            out.push(rec);
        }
        assert_eq!(r.rows_read(), out.len() as u64);
        (standard, out)
    }

    /// The bits of each column (any NaN as the one NaN the text reads back as).
    fn bits(r: &Record) -> Vec<u64> {
        let bits = |x: f64| if x.is_nan() { f64::NAN } else { x }.to_bits();
        LOG_COLUMNS.iter().map(|c| bits((c.get)(r))).collect()
    }

    /// The straight-line parser reads what the table says, bit for bit, and a log with the
    /// columns in another order reads the same through the name map.
    #[test]
    fn the_fast_row_parser_agrees_with_the_table() {
        // Awkward values in every column but the time, which must go on (the reader refuses
        // rows whose time does not); the other columns use the same number scanner.
        let mut records = awkward_records(50_000);
        for (k, r) in records.iter_mut().enumerate() {
            r.t_s = k as f64 * 1e-3;
        }
        let dir = Scratch::new("reader");
        let standard = dir.join("standard.csv");
        let mut text = header_text(super::super::COLUMNS).into_bytes();
        for r in &records {
            r.write_row(&mut text);
        }
        std::fs::write(&standard, &text).unwrap();

        // The same rows, the columns reversed and an unknown one in the middle.
        let order: Vec<usize> = (0..N_COLUMNS).rev().collect();
        let mut names: Vec<&str> = order.iter().map(|&k| LOG_COLUMNS[k].name).collect();
        names.insert(3, "comment");
        let shuffled = dir.join("shuffled.csv");
        let mut text = header_text(&names.join(",")).into_bytes();
        let mut nw = NumWriter::new();
        for r in &records {
            for (i, &k) in order.iter().enumerate() {
                if i == 3 {
                    text.extend_from_slice(b"x,");
                }
                let col = &LOG_COLUMNS[k];
                col.format.write(&mut nw, &mut text, (col.get)(r));
                text.push(if i + 1 < order.len() { b',' } else { b'\n' });
            }
        }
        std::fs::write(&shuffled, &text).unwrap();

        let (is_standard, fast) = read(&standard, true);
        assert!(is_standard);
        let (_, by_table) = read(&standard, false);
        let (is_standard, by_name) = read(&shuffled, true);
        assert!(!is_standard);
        assert_eq!(fast.len(), records.len());
        assert_eq!(by_table.len(), records.len());
        assert_eq!(by_name.len(), records.len());
        for (i, rec) in records.iter().enumerate() {
            let want = bits(&rec.rounded());
            assert_eq!(bits(&fast[i]), want, "row {i}: {rec:?}");
            assert_eq!(bits(&by_table[i]), want, "row {i}: {rec:?}");
            assert_eq!(bits(&by_name[i]), want, "row {i}: {rec:?}");
        }
    }

    #[test]
    fn a_standard_row_with_a_bad_cell_names_its_column() {
        let dir = Scratch::new("reader-bad");
        for (k, col) in LOG_COLUMNS.iter().enumerate() {
            let mut cells = ["1"; N_COLUMNS];
            cells[k] = "1.5x";
            let path = dir.join(format!("{k}.csv"));
            let text = format!(
                "{}{}\n",
                header_text(super::super::COLUMNS),
                cells.join(",")
            );
            std::fs::write(&path, text).unwrap();
            let mut r = LogReader::open(&path, false).unwrap();
            let e = r.next_record().unwrap_err().to_string();
            let what = if col.format == Format::Integer {
                "a whole number"
            } else {
                "a number"
            };
            let want = format!(
                "column '{}' (field {}): '1.5x' is not {what}",
                col.name,
                k + 1
            );
            assert!(e.contains(&want), "{e}");
        }
    }
}

#[cfg(test)]
mod comment_bounds {
    use super::super::columns::awkward_records;
    use super::*;
    use crate::scratch::Scratch;

    /// A log whose header holds `header_junk` and whose end holds `footer_junk` lines `#`
    /// (not `# key: value`) and `footer_kv` lines `# k: v`, around ten rows.
    fn log_with(
        dir: &Scratch,
        header_junk: usize,
        footer_junk: usize,
        footer_kv: usize,
    ) -> PathBuf {
        let text = LogHeader::for_tests().to_text().unwrap();
        let (head, columns) = text.split_at(text.rfind("\nt_s,").unwrap() + 1);
        let mut out = head.as_bytes().to_vec();
        out.extend(b"#\n".repeat(header_junk));
        out.extend_from_slice(columns.as_bytes());
        for (k, mut r) in awkward_records(10).into_iter().enumerate() {
            r.t_s = k as f64 * 1e-3;
            r.write_row(&mut out);
        }
        out.extend(b"#\n".repeat(footer_junk));
        for k in 0..footer_kv {
            out.extend(format!("# k{k}: v\n").as_bytes());
        }
        let path = dir.join("junk.csv");
        std::fs::write(&path, out).unwrap();
        path
    }

    fn warnings_of(path: &Path) -> Vec<String> {
        let mut r = LogReader::open(path, true).unwrap();
        while r.next_record().unwrap().is_some() {}
        assert_eq!(r.rows_read(), 10);
        r.warnings().to_vec()
    }

    /// Millions of `#` lines fit in a few compressed kilobytes: they are counted, and only the
    /// first few listed, in the header and after the rows alike; a footer's `# key: value`
    /// lines are kept only up to a bound.
    #[test]
    fn comment_lines_are_listed_up_to_a_bound_and_counted_past_it() {
        let dir = Scratch::new("reader-comment-bounds");
        let w = warnings_of(&log_with(&dir, 5_000, 100_000, 5_000));
        let header = w
            .iter()
            .filter(|m| m.contains("header line ignored"))
            .count();
        let footer = w
            .iter()
            .filter(|m| m.contains("comment line ignored"))
            .count();
        assert_eq!(
            (header, footer),
            (MAX_COMMENT_WARNINGS, MAX_COMMENT_WARNINGS),
            "{w:#?}"
        );
        assert!(
            w.iter()
                .any(|m| m.contains("4980 more header lines ignored")),
            "{w:#?}"
        );
        let past = 100_000 + 5_000 - MAX_FOOTER_LINES - MAX_COMMENT_WARNINGS;
        assert!(
            w.iter()
                .any(|m| m.contains(&format!("{past} more comment lines ignored"))),
            "{w:#?}"
        );
        assert!(w.len() < 3 * MAX_COMMENT_WARNINGS, "{} warnings", w.len());
        // A few of them are listed one by one, as before.
        let w = warnings_of(&log_with(&dir, 2, 3, 0));
        assert_eq!(
            w.iter().filter(|m| m.contains("ignored")).count(),
            5,
            "{w:#?}"
        );
    }

    /// A header that never reaches its column row is refused once it is past any header's size.
    #[test]
    fn a_header_past_its_bound_is_refused() {
        let dir = Scratch::new("reader-header-bound");
        let path = dir.join("long.csv");
        let text = LogHeader::for_tests().to_text().unwrap();
        let head = &text[..text.rfind("\nt_s,").unwrap() + 1];
        let mut out = head.as_bytes().to_vec();
        out.extend(b"# profile.toml | x = 1\n".repeat((MAX_HEADER_BYTES / 20) + 1));
        std::fs::write(&path, out).unwrap();
        let err = format!("{:#}", LogReader::open(&path, true).err().unwrap());
        assert!(err.contains("the header runs past 8 MiB"), "{err}");
    }
}

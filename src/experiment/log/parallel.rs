//! Reading a log's rows on every core: a reader thread reads (or decodes) the text in blocks
//! split at line ends, worker threads parse each block's rows, and [`LogReader`] takes the
//! blocks back in the file's order, so the rows, their checks and every message are the
//! sequential reader's.
//!
//! A worker parses only what the reader's in-place fast path would take: from the start of a
//! block, standard rows whose time is finite and goes on. It stops at the first line that is
//! anything else (a `#` line, an empty line, a bad cell, a time that does not go on, a line
//! without its end); the reader reads the rest of that block as text through
//! [`Pipeline`]'s `Read`, with its usual code (so a bad row is reported at its line, a footer
//! is read as a footer), and takes the next block's parsed rows again. A block that does not
//! start at a line start (after a line longer than a block) is all text.
//!
//! Memory is bounded: at most [`IN_ORDER`] blocks wait for the reader, one is being read and
//! one per worker parsed, whatever the file's size. A compressed log decodes on the reader
//! thread (zstd frames are one stream: a frame's text offsets are known only once the frames
//! before it are decoded), so only its parsing is spread over the workers.
//!
//! [`LogReader`]: super::LogReader

use std::io::{self, Read};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use super::columns::FLAGS_COLUMN;
use super::{Record, N_COLUMNS};
use crate::experiment::record::format::{scan_f64_padded, scan_u32};

/// A row in the writer's column order from `buf[..len]`, where `buf` has 8 readable bytes
/// past `len` and `buf[len]` is not a digit. Err: (field, start, end) of the first bad cell.
///
/// The reader's hot path: the numbers of [`LOG_COLUMNS`], then the flags (the last column, the
/// core checks) with no dispatch per cell. A test checks that it reads what the table-driven
/// path reads.
#[inline(always)]
pub fn parse_standard(
    buf: &[u8],
    len: usize,
) -> std::result::Result<Record, (usize, usize, usize)> {
    let mut vals = [0.0; N_COLUMNS];
    let mut pos = 0;
    for (i, val) in vals[..FLAGS_COLUMN].iter_mut().enumerate() {
        let (v, end) = scan_f64_padded(buf, pos, len);
        match v {
            // A cell ends at ',' or at the end of the line: here a ',' must follow.
            Some(v) if end < len => {
                *val = v;
                pos = end + 1;
            }
            _ => return Err((i, pos, end)),
        }
    }
    let (flags, end) = scan_u32(&buf[..len], pos);
    match flags {
        Some(flags) if end == len => {
            vals[FLAGS_COLUMN] = f64::from(flags);
            Ok(Record::from_cells(&vals))
        }
        _ => Err((FLAGS_COLUMN, pos, end)),
    }
}

/// Text read per block. 256 KiB is ~2700 rows: the hand-overs cost nothing next to them,
/// and the blocks in flight hold ~5 MB.
pub const BLOCK: usize = 256 * 1024;
/// Blocks queued in the file's order for the reader (parsed or being parsed).
const IN_ORDER: usize = 4;
/// Zero bytes after a block's text: the number scanner loads 8 bytes at a time.
const PAD: usize = 8;

/// One block of the log's text and its rows as parsed by a worker.
pub struct Batch {
    /// The text in `text[..len]`, then at least [`PAD`] zero bytes.
    text: Vec<u8>,
    len: usize,
    /// The block begins at the start of a line (not within a line longer than a block).
    line_start: bool,
    /// The rows parsed from the block's start, in order, and where each one's line ends
    /// (the byte after its `\n`).
    records: Vec<Record>,
    ends: Vec<u32>,
}

impl Batch {
    fn new() -> Batch {
        Batch {
            text: Vec::new(),
            len: 0,
            line_start: true,
            records: Vec::new(),
            ends: Vec::new(),
        }
    }

    /// Room for `n` bytes of text and the padding (the buffer only grows: it is reused).
    fn reserve(&mut self, n: usize) {
        if self.text.len() < n + PAD {
            self.text.resize(n + PAD, 0);
        }
    }

    /// The rows the reader's fast path would take, from the block's start to the first line
    /// it would not.
    fn parse(&mut self) {
        self.records.clear();
        self.ends.clear();
        if !self.line_start {
            return;
        }
        let (text, len) = (&self.text[..], self.len);
        let mut pos = 0;
        let mut prev = f64::NAN;
        while let Some(nl) = memchr::memchr(b'\n', &text[pos..len]) {
            let cr = nl > 0 && text[pos + nl - 1] == b'\r';
            let n = nl - cr as usize;
            if n == 0 || text[pos] == b'#' {
                break;
            }
            let Ok(rec) = parse_standard(&text[pos..], n) else {
                break;
            };
            // (NaN before the first row: any finite time follows it.)
            if !rec.t_s.is_finite() || rec.t_s <= prev {
                break;
            }
            prev = rec.t_s;
            pos += nl + 1;
            self.records.push(rec);
            // A block is far below 4 GiB.
            self.ends.push(pos as u32);
        }
    }
}

/// What the reader thread hands on, in the file's order.
enum Item {
    /// A block, parsed by a worker once it arrives.
    Block(Receiver<Batch>),
    /// Reading failed here (after the text before it).
    Error(io::ErrorKind, String),
    /// The end of the text, and what the source says about it (a cut-off zstd stream).
    End(Option<String>),
}

/// Rows handed out by [`Pipeline::take_rows`]: where they are in the block, the length of
/// their lines, the first and the last one's time.
pub struct Taken {
    first: usize,
    pub count: usize,
    pub bytes: usize,
    pub t_first: f64,
    pub t_last: f64,
}

struct Job {
    batch: Batch,
    reply: SyncSender<Batch>,
}

/// A log's text and parsed rows from the reader and worker threads, in order. As a `Read` it
/// serves the text of the current block from where the rows taken stop.
pub struct Pipeline {
    order: Option<Receiver<Item>>,
    recycle: Option<Sender<Batch>>,
    threads: Vec<JoinHandle<()>>,
    current: Option<Batch>,
    /// Text of the current block served (as rows taken or through `read`).
    pos: usize,
    /// The next parsed row of the current block to hand out.
    next: usize,
    /// The parsed rows of the current block are still being taken (no text served since).
    live: bool,
    /// The end (or a failure) has been reached.
    failed: Option<(io::ErrorKind, String)>,
    ended: bool,
    cut_off: Option<String>,
}

impl Pipeline {
    /// A pipeline that has nothing to give (a stand-in while the real one starts).
    pub fn inert() -> Pipeline {
        Pipeline {
            order: None,
            recycle: None,
            threads: Vec::new(),
            current: None,
            pos: 0,
            next: 0,
            live: false,
            failed: None,
            ended: true,
            cut_off: None,
        }
    }

    /// Read `source` on a thread of its own from where it is, after the text `first` already
    /// read from it, in blocks of `block` bytes parsed by `workers` threads.
    pub fn start<S: Read + Send + 'static>(
        source: S,
        cut_off: fn(&S) -> Option<String>,
        first: Vec<u8>,
        workers: usize,
        block: usize,
    ) -> io::Result<Pipeline> {
        let (order_tx, order) = mpsc::sync_channel(IN_ORDER);
        let (job_tx, jobs) = mpsc::sync_channel::<Job>(workers);
        let (recycle, recycled) = mpsc::channel();
        let jobs = Arc::new(Mutex::new(jobs));
        let mut p = Pipeline::inert();
        p.order = Some(order);
        p.recycle = Some(recycle);
        p.ended = false;
        for i in 0..workers.max(1) {
            let jobs = jobs.clone();
            let handle = std::thread::Builder::new()
                .name(format!("ppybench-parse-{i}"))
                .spawn(move || work(&jobs))?;
            p.threads.push(handle);
        }
        let block = block.max(1);
        let handle = std::thread::Builder::new()
            .name("ppybench-read".into())
            .spawn(move || {
                read_blocks(source, cut_off, first, block, &order_tx, &job_tx, &recycled)
            })?;
        p.threads.push(handle);
        Ok(p)
    }

    /// Take up to `max` parsed rows from where the reader is, if nothing of this block has
    /// been served as text since and the first row's time comes after `prev`. None: the text
    /// is next (through `read`), or the end. The rows are then [`Pipeline::taken`].
    #[inline]
    pub fn take_rows(&mut self, prev: f64, max: usize) -> Option<Taken> {
        loop {
            if let Some(b) = &self.current {
                let next = self.next;
                if self.live && next < b.records.len() {
                    // The row before it may be in another block: what does not follow is the
                    // reader's to report, from the text. (The worker checked the rest.)
                    if b.records[next].t_s <= prev {
                        self.live = false;
                        return None;
                    }
                    let last = b.records.len().min(next + max.max(1));
                    let end = b.ends[last - 1] as usize;
                    let taken = Taken {
                        first: next,
                        count: last - next,
                        bytes: end - self.pos,
                        t_first: b.records[next].t_s,
                        t_last: b.records[last - 1].t_s,
                    };
                    self.pos = end;
                    self.next = last;
                    return Some(taken);
                }
                if self.pos < b.len {
                    self.live = false;
                    return None;
                }
            }
            if !self.next_block() {
                return None;
            }
        }
    }

    /// The rows of the current block that `taken` says.
    #[inline]
    pub fn taken(&self, taken: &Taken) -> &[Record] {
        match &self.current {
            Some(b) => &b.records[taken.first..taken.first + taken.count],
            None => &[],
        }
    }

    /// Move on to the next block (the current one is all served). False at the end or a
    /// failure, which `read` then reports.
    fn next_block(&mut self) -> bool {
        if let Some(b) = self.current.take() {
            if let Some(r) = &self.recycle {
                // The reader thread may be gone (at the end): the block is simply freed.
                let _ = r.send(b);
            }
        }
        if self.ended || self.failed.is_some() {
            return false;
        }
        let Some(order) = &self.order else {
            self.ended = true;
            return false;
        };
        let stopped = || {
            (
                io::ErrorKind::Other,
                "the thread reading the log stopped".to_string(),
            )
        };
        match order.recv() {
            Ok(Item::Block(rx)) => match rx.recv() {
                Ok(b) => {
                    self.current = Some(b);
                    self.pos = 0;
                    self.next = 0;
                    self.live = true;
                    true
                }
                Err(_) => {
                    self.failed = Some(stopped());
                    false
                }
            },
            Ok(Item::Error(kind, msg)) => {
                self.failed = Some((kind, msg));
                false
            }
            Ok(Item::End(cut_off)) => {
                self.cut_off = cut_off;
                self.ended = true;
                false
            }
            Err(_) => {
                self.failed = Some(stopped());
                false
            }
        }
    }

    /// What the source said at its end (a zstd stream cut off mid-frame).
    pub fn cut_off(&self) -> Option<String> {
        self.cut_off.clone()
    }

    /// Stop the threads (they end at their next hand-over) and wait for them.
    fn stop(&mut self) {
        self.order = None;
        self.recycle = None;
        self.current = None;
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Read for Pipeline {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        loop {
            if let Some(b) = &self.current {
                if self.pos < b.len {
                    let n = buf.len().min(b.len - self.pos);
                    buf[..n].copy_from_slice(&b.text[self.pos..self.pos + n]);
                    self.pos += n;
                    self.live = false;
                    return Ok(n);
                }
            }
            if !self.next_block() {
                return match &self.failed {
                    Some((kind, msg)) => Err(io::Error::new(*kind, msg.clone())),
                    None => Ok(0),
                };
            }
        }
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A worker: parse blocks until the reader thread hangs up.
fn work(jobs: &Mutex<Receiver<Job>>) {
    loop {
        let job = jobs.lock().unwrap_or_else(|e| e.into_inner()).recv();
        let Ok(Job { mut batch, reply }) = job else {
            return;
        };
        batch.parse();
        // The reader may have stopped reading (an error, the end): nothing to do then.
        let _ = reply.send(batch);
    }
}

/// The reader thread: `source` in blocks of about `block` bytes, each cut after its last line
/// end (the rest begins the next block), handed to the workers and, in order, to the reader.
fn read_blocks<S: Read>(
    mut source: S,
    cut_off: fn(&S) -> Option<String>,
    first: Vec<u8>,
    block: usize,
    order: &SyncSender<Item>,
    jobs: &SyncSender<Job>,
    recycled: &Receiver<Batch>,
) {
    // The text read before the switch comes first, in blocks like the rest.
    let mut head = io::Cursor::new(first);
    let mut carry = Vec::new();
    let mut line_start = true;
    loop {
        let mut b = recycled.try_recv().unwrap_or_else(|_| Batch::new());
        // What is carried is less than a block (it followed the last line end of one).
        let want = block.max(carry.len() + 1);
        b.reserve(want);
        b.text[..carry.len()].copy_from_slice(&carry);
        b.len = carry.len();
        carry.clear();
        let mut end: Option<Item> = None;
        while b.len < want {
            let into = &mut b.text[b.len..want];
            let read = match head.read(into) {
                Ok(0) | Err(_) => source.read(into),
                n => n,
            };
            match read {
                Ok(0) => {
                    end = Some(Item::End(cut_off(&source)));
                    break;
                }
                Ok(n) => b.len += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    end = Some(Item::Error(e.kind(), e.to_string()));
                    break;
                }
            }
        }
        b.line_start = line_start;
        if end.is_none() {
            match memchr::memrchr(b'\n', &b.text[..b.len]) {
                Some(i) => {
                    carry.extend_from_slice(&b.text[i + 1..b.len]);
                    b.len = i + 1;
                    line_start = true;
                }
                // A line longer than the block: the next block starts within it.
                None => line_start = false,
            }
        }
        b.text[b.len..b.len + PAD].fill(0);
        if b.len > 0 {
            let (reply, rx) = mpsc::sync_channel(1);
            // Either send fails only when the reader has stopped reading: stop too.
            if order.send(Item::Block(rx)).is_err() {
                return;
            }
            if jobs.send(Job { batch: b, reply }).is_err() {
                return;
            }
        }
        if let Some(item) = end {
            let _ = order.send(item);
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::columns::awkward_records;
    use super::super::{LogFooter, LogHeader, LogReader, COLUMNS};
    use crate::experiment::stop::StopReason;
    use crate::scratch::Scratch;
    use chrono::{TimeZone, Utc};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};
    use std::path::Path;

    /// A scratch directory of the test's own, removed when it ends.
    fn scratch(name: &str) -> Scratch {
        Scratch::new(&format!("parallel-{name}"))
    }

    /// A log of `rows` rows of every kind of value (times going on), with its footer.
    fn log_text(rows: usize) -> String {
        let header = LogHeader::for_tests();
        let mut text = header.to_text().unwrap().into_bytes();
        assert!(text.ends_with(format!("{COLUMNS}\n").as_bytes()));
        for (k, mut r) in awkward_records(rows).into_iter().enumerate() {
            r.t_s = k as f64 * 1e-3;
            r.write_row(&mut text);
        }
        let footer = LogFooter {
            ended_utc: Utc.with_ymd_and_hms(2025, 1, 1, 1, 0, 0).unwrap(),
            samples: rows as u64,
            saturated_samples: 0,
            dropped_samples: 0,
            stop_reason: StopReason::Completed,
            // A footer line longer than the small blocks below.
            extra: vec![("note".into(), "x".repeat(700))],
        };
        text.extend_from_slice(footer.to_text().unwrap().as_bytes());
        String::from_utf8(text).unwrap()
    }

    /// Everything a reader of `path` tells: each row's bits, how the stream ended (the error's
    /// text), the counters, warnings and footer, and where it stopped.
    fn outcome(path: &Path, lenient: bool, parallel: Option<(usize, &mut StdRng)>) -> String {
        let mut r = match LogReader::open(path, lenient) {
            Ok(r) => r,
            Err(e) => return format!("open: {e:#}"),
        };
        let mut out = String::new();
        let mut rng = None;
        if let Some((block, g)) = parallel {
            r.read_in_parallel_with(2, block).unwrap();
            assert!(r.is_parallel(), "a standard log reads in parallel");
            rng = Some(g);
        }
        let end = loop {
            // In parallel, rows taken a few at a time and one at a time, mixed.
            let take = match rng.as_mut() {
                Some(g) => g.random_bool(0.5).then(|| g.random_range(1..200)),
                None => None,
            };
            let step = match take {
                Some(n) => r.next_records(n).map(|rows| rows.to_vec()),
                None => r.next_record().map(|rec| rec.into_iter().collect()),
            };
            match step.as_deref() {
                Ok([]) => break "end".to_string(),
                Ok(rows) => {
                    for rec in rows {
                        let bits: Vec<u64> = rec.to_cells().iter().map(|x| x.to_bits()).collect();
                        out.push_str(&format!("{bits:x?}\n"));
                    }
                }
                Err(e) => break format!("error: {e:#}"),
            }
        };
        format!(
            "{out}{end}\nrows {} skipped {} at {:?}\nwarnings {:#?}\nfooter {:?}\n",
            r.rows_read(),
            r.skipped_rows(),
            r.resume_point(),
            r.warnings(),
            r.footer()
        )
    }

    /// Read on one thread and in parallel with blocks of `blocks` bytes, strict and lenient:
    /// the same in every way.
    fn same_both_ways(path: &Path, rng: &mut StdRng, what: &str, blocks: &[usize]) {
        for lenient in [false, true] {
            let want = outcome(path, lenient, None);
            for &block in blocks {
                let got = outcome(path, lenient, Some((block, rng)));
                if got != want {
                    let at = got
                        .lines()
                        .zip(want.lines())
                        .position(|(a, b)| a != b)
                        .unwrap_or(0);
                    panic!(
                        "{what}, block {block}, lenient {lenient}: differs at line {at}:\n  \
                         parallel:   {:?}\n  sequential: {:?}\n(tails: {} / {})",
                        got.lines().nth(at),
                        want.lines().nth(at),
                        got.lines().last().unwrap_or(""),
                        want.lines().last().unwrap_or("")
                    );
                }
            }
        }
    }

    /// The damage a log may have, by name: bad cells, times that do not go on, blank and
    /// comment lines, CR LF, a row after the footer, a cut-off end, no footer; and 40 logs
    /// with bytes changed, put in and taken out at random among the rows.
    fn damaged_logs() -> (Vec<(String, String)>, usize) {
        let mut rng = StdRng::seed_from_u64(26);
        let text = log_text(800);
        let lines: Vec<&str> = text.split_inclusive('\n').collect();
        let first_row = lines.iter().position(|l| l.starts_with(COLUMNS)).unwrap() + 1;
        let footer = lines.iter().rposition(|l| !l.starts_with('#')).unwrap() + 1;
        let with = |at: usize, line: &str| {
            let mut l = lines.clone();
            l[at] = line;
            l.concat()
        };
        let row = |k: usize| first_row + k;
        let mut cases: Vec<(String, String)> = vec![
            ("whole".into(), text.clone()),
            (
                "bad cell".into(),
                with(row(500), "0.700000,1.5x,0,0,0,0,1,1,1,1,1,0\n"),
            ),
            (
                "time back".into(),
                with(row(500), "0.001000,0,0,0,0,0,1,1,1,1,1,0\n"),
            ),
            (
                "time repeated".into(),
                with(row(500), "0.499000,0,0,0,0,0,1,1,1,1,1,0\n"),
            ),
            (
                "nan time".into(),
                with(row(0), "nan,0,0,0,0,0,1,1,1,1,1,0\n"),
            ),
            ("few fields".into(), with(row(3), "0.003000,0,0\n")),
            ("blank line".into(), with(row(600), "\n")),
            (
                "comment".into(),
                with(row(600), "# a comment among the rows\n"),
            ),
            ("not a comment".into(), with(row(600), "#\n")),
            ("no footer".into(), lines[..footer].concat()),
            ("cut off".into(), {
                let t = lines[..row(700)].concat();
                t[..t.len() - 5].to_string()
            }),
            ("cut off footer".into(), text[..text.len() - 3].to_string()),
            ("crlf".into(), text.replace('\n', "\r\n")),
            ("after the footer".into(), text.clone() + lines[row(10)]),
            ("no rows".into(), lines[..first_row].concat()),
        ];
        // Random damage: bytes changed, put in and taken out anywhere among the rows.
        let body = lines[..first_row].concat().len();
        let named = cases.len();
        for k in 0..40 {
            let mut t = text.as_bytes().to_vec();
            for _ in 0..rng.random_range(1..6) {
                let at = rng.random_range(body..t.len());
                let alphabet = b"0123456789.,-\n\r#xe+";
                let b = alphabet[rng.random_range(0..alphabet.len())];
                match rng.random_range(0..3) {
                    0 => t[at] = b,
                    1 => t.insert(at, b),
                    _ => {
                        t.remove(at);
                    }
                }
            }
            cases.push((
                format!("random {k}"),
                String::from_utf8_lossy(&t).into_owned(),
            ));
        }
        (cases, named)
    }

    /// Each damaged log (above) reads the same way in parallel as on one thread, with blocks
    /// from a few bytes (block ends at every place of a line) to the default. Three tests, so
    /// that they run at once: each block is a hand-off between threads, most of the time here.
    #[test]
    fn a_log_reads_the_same_in_parallel_whatever_is_wrong_with_it() {
        let (cases, named) = damaged_logs();
        each_read_both_ways(
            "damage",
            27,
            &cases[..named],
            &[29, 97, 333, 4096, super::BLOCK],
        );
    }

    /// As above, for the logs damaged at random.
    #[test]
    fn a_log_damaged_at_random_reads_the_same_in_parallel() {
        let (cases, named) = damaged_logs();
        each_read_both_ways("damage-random", 28, &cases[named..], &[61, 211]);
    }

    /// Each of `cases` written as a plain log and read both ways with `blocks`.
    fn each_read_both_ways(name: &str, seed: u64, cases: &[(String, String)], blocks: &[usize]) {
        let dir = scratch(name);
        let mut rng = StdRng::seed_from_u64(seed);
        for (what, text) in cases {
            let plain = dir.join("log.csv");
            std::fs::write(&plain, text).unwrap();
            same_both_ways(&plain, &mut rng, what, blocks);
        }
    }

    /// As above, compressed: frames of the writer's kind, and a stream cut off mid-frame.
    #[test]
    fn a_compressed_log_reads_the_same_in_parallel_whole_or_cut_off() {
        let dir = scratch("damage-zst");
        let mut rng = StdRng::seed_from_u64(29);
        let (cases, _) = damaged_logs();
        for (what, text) in &cases[..4] {
            let mut z = Vec::new();
            for part in text.as_bytes().chunks(10_000) {
                z.extend(zstd::encode_all(part, 1).unwrap());
            }
            let zst = dir.join("log.csv.zst");
            std::fs::write(&zst, &z).unwrap();
            let blocks = [7, 333, super::BLOCK];
            same_both_ways(&zst, &mut rng, &format!("{what}, compressed"), &blocks);
            std::fs::write(&zst, &z[..z.len() - 20]).unwrap();
            let what = format!("{what}, compressed, cut off");
            same_both_ways(&zst, &mut rng, &what, &blocks);
        }
    }

    /// Dropped half-way, the reader stops its threads (they would otherwise read on into
    /// the channel) and returns.
    #[test]
    fn a_reader_dropped_half_way_stops_its_threads() {
        let dir = scratch("drop");
        let path = dir.join("log.csv");
        std::fs::write(&path, log_text(20_000)).unwrap();
        for _ in 0..20 {
            let mut r = LogReader::open(&path, false).unwrap();
            r.read_in_parallel_with(2, 512).unwrap();
            let mut rows = 0;
            while rows < 10 {
                rows += r.next_records(10 - rows).unwrap().len();
            }
            drop(r);
        }
        // The reader's seek is refused after the switch, naming the file.
        let mut r = LogReader::open(&path, false).unwrap();
        let start = r.resume_point();
        r.read_in_parallel_with(2, 512).unwrap();
        let e = format!("{:#}", r.seek(start).unwrap_err());
        assert!(e.contains("log.csv") && e.contains("forward only"), "{e}");
    }
}

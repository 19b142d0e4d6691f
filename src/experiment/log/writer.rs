//! The log writer: the runner's thread copies records into batches; a writer thread formats
//! them (a large batch half on a helper thread, `Formatter`), writes, flushes at least every 100 ms and syncs about every
//! second, so a crash loses at most about a second of rows. A `.zst` path gets a zstd stream
//! ([`super::compress`]), compressed on the same thread: a block end at every flush, a frame
//! end before every sync.
//!
//! A write that fails (disk full, a file size limit, an I/O error) stops the writing, not the
//! writer: the error is published at once for the producer ([`LogWriter::failure`]; the runner
//! then stops the run), later rows are discarded, and the footer is still tried at the end —
//! after the last whole row (a compressed log: after the last whole frame, so it still
//! decodes), and on a full disk (or at a size limit) in the room the unfinished rows (frames)
//! leave when they are cut back.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use chrono::Utc;

use super::columns::write_row_exact;
use super::compress::{is_zstd_name, Sink};
use super::{put_row, LogFooter, LogHeader, Record, DEFAULT_ZSTD_LEVEL, ROW_MAX};
use crate::experiment::runner::RecordSink;
use crate::experiment::stop::StopReason;
use crate::experiment::summary::Summary;
use crate::plant::flags;

/// Records per batch handed to the writer thread (~400 KiB).
const BATCH: usize = 4096;
/// Batches queued before the channel counts as full: in real time a batch is ~50 ms of rows,
/// so this rides out ~0.8 s of a stalled disk without a backpressure event; in batch runs
/// it holds at most ~6.5 MiB.
const QUEUE: usize = 16;
/// A partial batch is handed over once it is this old, so a slow (real-time) producer's
/// rows reach the file promptly.
const HANDOVER: Duration = Duration::from_millis(50);
/// The producer looks at the clock every this many records (the clock costs ~25 ns).
const CLOCK_EVERY: u32 = 16;
/// The writer writes its text buffer out at least this often…
const FLUSH: Duration = Duration::from_millis(100);
/// …or when it holds this much.
const WRITE_CHUNK: usize = 256 * 1024;
/// …and asks the disk to make it durable this often (a compressed log ends its frame first).
const SYNC: Duration = Duration::from_secs(1);
/// Boundaries remembered (the ends of the last chunks of rows written; of a compressed log,
/// the ends of its last frames): how far back a footer may cut rows to find room on a full
/// disk.
const BOUNDARIES: usize = 64;
/// A compressed log also ends its frame after this much text (a fast batch run writes
/// hundreds of MB a second), so that complete frames cover all but the last MiB: what a
/// failed write can cost it (the footer goes after the last whole frame). No larger than
/// 8-MiB frames: a 1-h batch-one log was 84.39 MB with these, 84.72 MB with those.
const FRAME_TEXT: u64 = 1 << 20;

/// A batch of at least this many rows is formatted on two threads (the writer and its
/// helper, half each); a smaller one (real time: ~50 rows a hand-over) on the writer alone.
const SPLIT_MIN: usize = 1024;

/// What to do when the writer thread falls behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backpressure {
    /// Batch runs: a full channel slows the producer (`push` waits).
    Block,
    /// Real time: `push` never waits; the rows are kept (never dropped) and each time the
    /// channel was found full is counted in [`LogWriter::backpressure_events`].
    Count,
}

enum Msg {
    Rows(Vec<Record>),
    /// End of the log: the footer (None: dropped without `finish`, write an "aborted" one).
    Finish(Option<LogFooter>),
}

/// The first write error, published by the writer thread the moment it happens.
#[derive(Default)]
struct Failure {
    happened: AtomicBool,
    text: Mutex<Option<String>>,
}

impl Failure {
    fn set(&self, text: String) {
        let mut slot = self.text.lock().unwrap_or_else(|e| e.into_inner());
        if slot.is_none() {
            *slot = Some(text);
        }
        self.happened.store(true, Ordering::Release);
    }

    fn get(&self) -> Option<String> {
        if !self.happened.load(Ordering::Acquire) {
            return None;
        }
        self.text.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// How the writer thread ended: whether every row was written, and whether the footer was.
struct Ended {
    rows: Result<()>,
    footer: Result<()>,
}

/// Writes a log file on its own thread. Dropped without [`finish`](LogWriter::finish) (a panic
/// or an early return), it still hands over every row and writes a footer with stop reason
/// `aborted`.
pub struct LogWriter {
    path: PathBuf,
    mode: Backpressure,
    batch: Vec<Record>,
    tx: Option<SyncSender<Msg>>,
    recycled: Receiver<Vec<Record>>,
    thread: Option<JoinHandle<Ended>>,
    events: u64,
    pushed: u64,
    /// Set from `shared` at a hand-over once the writer thread has failed.
    failure: Option<String>,
    shared: Arc<Failure>,
    last_handover: Instant,
    clock_countdown: u32,
    /// Batch length that triggers a hand-over (grows while the channel is full).
    handover_len: usize,
}

impl LogWriter {
    /// Create (or truncate) `path`, creating parent directories, and write the header. A
    /// name ending in `.zst` gets a zstd stream at [`DEFAULT_ZSTD_LEVEL`].
    pub fn create(path: &Path, header: &LogHeader, mode: Backpressure) -> Result<LogWriter> {
        Self::create_with_level(path, header, mode, DEFAULT_ZSTD_LEVEL)
    }

    /// [`LogWriter::create`], a `.zst` log compressed at `zstd_level` (the profile's
    /// `logging.zstd_level`). Opened through the output layer (`crate::output::open_stream`):
    /// a regular file only, never through a symbolic link, never waiting on a FIFO.
    pub fn create_with_level(
        path: &Path,
        header: &LogHeader,
        mode: Backpressure,
        zstd_level: i32,
    ) -> Result<LogWriter> {
        // The header's text first: a header that cannot be written truncates nothing.
        let text = header
            .to_text()
            .with_context(|| format!("log {}", path.display()))?;
        let file = crate::output::open_stream("log", path, true)?;
        let level = is_zstd_name(path).then_some(zstd_level);
        Self::start(file, path, true, &text, mode, level)
    }

    /// A plain log on this process's standard output (`openloop --csv -`): written to the
    /// descriptor it was given (not opened again by name), never synced or cut back.
    pub fn to_stdout(header: &LogHeader, mode: Backpressure) -> Result<LogWriter> {
        use std::os::fd::AsFd;
        let name = Path::new("standard output");
        let text = header
            .to_text()
            .with_context(|| format!("log on {}", name.display()))?;
        let fd = std::io::stdout()
            .as_fd()
            .try_clone_to_owned()
            .context("cannot log to standard output")?;
        Self::start(File::from(fd), name, false, &text, mode, None)
    }

    /// Write the header to `file` and start the writer thread. Only a regular file is synced
    /// and cut back after a failed write.
    fn start(
        file: File,
        path: &Path,
        regular: bool,
        text: &str,
        mode: Backpressure,
        level: Option<i32>,
    ) -> Result<LogWriter> {
        let mut sink = Sink::new(file, level).with_context(|| {
            format!(
                "cannot start zstd level {} for {}",
                level.unwrap_or_default(),
                path.display()
            )
        })?;
        // The header as a frame of its own: it decodes whatever happens to the run.
        sink.write_all(text.as_bytes())
            .and_then(|()| sink.end_frame())
            .with_context(|| format!("cannot write log file {}", path.display()))?;

        let (tx, rx) = mpsc::sync_channel(QUEUE);
        let (recycle_tx, recycled) = mpsc::channel();
        let shared = Arc::new(Failure::default());
        // The header's end: a row's end of a plain log, a frame's end of a compressed one.
        let header_len = sink.position().unwrap_or(text.len() as u64);
        let out = Output::new(sink, regular, header_len);
        let (name, published) = (path.display().to_string(), shared.clone());
        let thread = std::thread::Builder::new()
            .name("ppybench-log".into())
            .spawn(move || writer_thread(out, &name, &published, rx, recycle_tx))
            .with_context(|| format!("cannot start the log writer for {}", path.display()))?;
        Ok(LogWriter {
            path: path.to_path_buf(),
            mode,
            batch: Vec::with_capacity(BATCH),
            tx: Some(tx),
            recycled,
            thread: Some(thread),
            events: 0,
            pushed: 0,
            failure: None,
            shared,
            last_handover: Instant::now(),
            clock_countdown: CLOCK_EVERY,
            handover_len: BATCH,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Queue one row. Cheap: a copy into the current batch; formatting happens on the writer
    /// thread. After a write error ([`failure`](LogWriter::failure), seen at the next
    /// hand-over: within a batch or 50 ms) the rows are discarded and `finish` reports it.
    #[inline]
    pub fn push(&mut self, rec: &Record) {
        if self.failure.is_some() {
            return;
        }
        self.batch.push(*rec);
        self.pushed += 1;
        if self.batch.len() >= self.handover_len {
            self.hand_over(self.mode == Backpressure::Block);
            return;
        }
        self.clock_countdown -= 1;
        if self.clock_countdown == 0 {
            self.clock_countdown = CLOCK_EVERY;
            if self.last_handover.elapsed() >= HANDOVER {
                self.hand_over(self.mode == Backpressure::Block);
            }
        }
    }

    /// Hand the rows pushed so far to the writer thread now (e.g. when a run pauses); in
    /// `Count` mode this never waits.
    pub fn flush(&mut self) {
        if !self.batch.is_empty() && self.failure.is_none() {
            self.hand_over(self.mode == Backpressure::Block);
        }
    }

    /// How often the channel was found full in `Count` mode (rows are kept, never dropped).
    pub fn backpressure_events(&self) -> u64 {
        self.events
    }

    /// Rows pushed so far.
    pub fn rows(&self) -> u64 {
        self.pushed
    }

    /// True once the writer has failed to write (`finish` returns the error).
    pub fn failed(&self) -> bool {
        self.failure.is_some()
    }

    /// The write error that stopped the log (`FILE: error`), once the producer has seen it.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    fn fresh_batch(&mut self) -> Vec<Record> {
        self.recycled
            .try_recv()
            .unwrap_or_else(|_| Vec::with_capacity(BATCH))
    }

    fn hand_over(&mut self, block: bool) {
        self.last_handover = Instant::now();
        if let Some(why) = self.shared.get() {
            self.failure = Some(why);
            self.batch.clear();
            return;
        }
        let Some(tx) = &self.tx else { return };
        let msg = Msg::Rows(std::mem::take(&mut self.batch));
        let result = if block {
            tx.send(msg).map_err(|e| TrySendError::Disconnected(e.0))
        } else {
            tx.try_send(msg)
        };
        match result {
            Ok(()) => {
                self.batch = self.fresh_batch();
                self.handover_len = BATCH;
            }
            Err(TrySendError::Full(Msg::Rows(rows))) => {
                // Keep the rows; try again after another batch (or HANDOVER) of them.
                self.events += 1;
                self.handover_len = rows.len() + BATCH;
                self.batch = rows;
            }
            Err(_) => {
                // Only a panicked writer thread hangs up; `close` reports it.
                self.failure = Some(format!("{}: the log writer stopped", self.path.display()));
            }
        }
    }

    fn end(&mut self, footer: Option<LogFooter>) -> Ended {
        if !self.batch.is_empty() && self.failure.is_none() {
            self.hand_over(true);
        }
        if let Some(tx) = self.tx.take() {
            // If the thread is gone, join below says why.
            let _ = tx.send(Msg::Finish(footer));
        }
        let Some(thread) = self.thread.take() else {
            return Ended {
                rows: Ok(()),
                footer: Ok(()),
            };
        };
        let path = self.path.display().to_string();
        match thread.join() {
            Ok(ended) => Ended {
                rows: ended.rows.with_context(|| format!("writing log {path}")),
                footer: ended
                    .footer
                    .with_context(|| format!("writing the footer of log {path}")),
            },
            Err(_) => Ended {
                rows: Err(anyhow!("the log writer for {path} panicked")),
                footer: Err(anyhow!("the log writer for {path} panicked")),
            },
        }
    }

    /// Write the footer, flush, sync, and stop the writer thread. Returns the log's path;
    /// any write error since `create` comes out here (saying whether the footer was written
    /// after it).
    pub fn finish(mut self, footer: &LogFooter) -> Result<PathBuf> {
        let ended = self.end(Some(footer.clone()));
        match (ended.rows, ended.footer) {
            (Ok(()), Ok(())) => Ok(std::mem::take(&mut self.path)),
            (Ok(()), Err(e)) => Err(e),
            (Err(e), Ok(())) => Err(e.context("the footer is written, after the last whole row")),
            (Err(e), Err(f)) => Err(e.context(format!("no footer either: {f:#}"))),
        }
    }
}

/// The runner's sink: the footer comes from the run's summary (its counts, stop reason and
/// the summary itself as JSON).
impl RecordSink for LogWriter {
    #[inline]
    fn push(&mut self, rec: &Record) -> bool {
        LogWriter::push(self, rec);
        self.failure.is_none()
    }

    fn failure(&self) -> Option<String> {
        self.failure.clone()
    }

    fn path(&self) -> &Path {
        LogWriter::path(self)
    }

    /// A write error the summary already names (the run stopped on it) is not reported
    /// again: only a footer that could not be written, or rows lost that it does not name.
    fn close(mut self: Box<Self>, summary: &Summary) -> Result<PathBuf> {
        let footer = LogFooter {
            ended_utc: Utc::now(),
            samples: summary.samples,
            saturated_samples: summary.saturated_samples,
            dropped_samples: summary.dropped_samples,
            stop_reason: summary.stop_reason.clone(),
            extra: super::summary_footer_lines(summary)?,
        };
        let ended = self.end(Some(footer));
        ended.footer?;
        if !matches!(summary.stop_reason, StopReason::LogFailed(_)) {
            ended.rows?;
        }
        Ok(std::mem::take(&mut self.path))
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        if self.thread.is_some() {
            // Nowhere to report an error from a drop; the log keeps every complete row.
            let _ = self.end(None);
        }
    }
}

struct Output {
    sink: Sink,
    regular: bool,
    /// Rows are formatted straight into this (WRITE_CHUNK + ROW_MAX bytes), no copy per row.
    buf: Vec<u8>,
    /// Bytes of `buf` in use.
    pos: usize,
    unsynced: bool,
    /// Asks the syncer thread for a `sync_data`, so formatting goes on while the disk works.
    sync_tx: Option<SyncSender<()>>,
    syncer: Option<JoinHandle<std::io::Result<()>>>,
    /// Bytes of the file that end with a whole row (the header's end at first).
    committed: u64,
    /// The end of the header: a footer never cuts into it.
    header_len: u64,
    /// Earlier values of `committed`, oldest first (at most BOUNDARIES).
    boundaries: VecDeque<u64>,
}

/// A write that failed for want of room (disk full, quota, file size limit): cutting rows
/// back frees room for the footer. Any other error (EIO) is not worth the rows.
fn out_of_room(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENOSPC) | Some(libc::EDQUOT) | Some(libc::EFBIG)
    )
}

impl Output {
    fn new(sink: Sink, regular: bool, header_len: u64) -> Output {
        let mut out = Output {
            sink,
            regular,
            buf: vec![0; WRITE_CHUNK + ROW_MAX],
            pos: 0,
            unsynced: false,
            sync_tx: None,
            syncer: None,
            committed: header_len,
            header_len,
            boundaries: VecDeque::with_capacity(BOUNDARIES),
        };
        if regular {
            // Without a clone (or a thread) the writer syncs inline instead.
            if let Ok(clone) = out.sink.file().try_clone() {
                let (tx, rx) = mpsc::sync_channel::<()>(1);
                let spawned = std::thread::Builder::new()
                    .name("ppybench-log-sync".into())
                    .spawn(move || {
                        while rx.recv().is_ok() {
                            clone.sync_data()?;
                        }
                        Ok(())
                    });
                if let Ok(handle) = spawned {
                    out.sync_tx = Some(tx);
                    out.syncer = Some(handle);
                }
            }
        }
        out
    }

    /// Write the buffer out. On an error the whole rows that reached the file still count
    /// (`committed`; a compressed log's count at its frame ends), the rest of the buffer is
    /// dropped.
    fn write_out(&mut self) -> std::io::Result<()> {
        if self.pos == 0 {
            return Ok(());
        }
        let pos = std::mem::take(&mut self.pos);
        // (Taken out for the write, not copied.)
        let buf = std::mem::take(&mut self.buf);
        let written = self.write_rows(&buf[..pos]);
        self.buf = buf;
        written
    }

    /// Write whole rows (`rows` ends with a row's end). On an error the whole rows that
    /// reached the file still count, as for [`Output::write_out`].
    fn write_rows(&mut self, rows: &[u8]) -> std::io::Result<()> {
        self.unsynced = true;
        let Sink::Plain(file) = &mut self.sink else {
            self.sink.write_all(rows)?;
            if self.sink.frame_text() >= FRAME_TEXT {
                self.end_frame()?;
            }
            return Ok(());
        };
        let mut done = 0;
        while done < rows.len() {
            match file.write(&rows[done..]) {
                Ok(0) => {
                    self.cut_short(&rows[..done]);
                    return Err(std::io::ErrorKind::WriteZero.into());
                }
                Ok(n) => done += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    self.cut_short(&rows[..done]);
                    return Err(e);
                }
            }
        }
        self.commit(self.committed + rows.len() as u64);
        Ok(())
    }

    /// The file is whole up to `at` (a row's or a frame's end).
    fn commit(&mut self, at: u64) {
        // (An empty frame's end, or an empty write: no new boundary.)
        if at == self.committed {
            return;
        }
        if self.boundaries.len() == BOUNDARIES {
            self.boundaries.pop_front();
        }
        self.boundaries.push_back(self.committed);
        self.committed = at;
    }

    /// `written` reached a plain file: the rows among them that are whole count.
    fn cut_short(&mut self, written: &[u8]) {
        if let Some(nl) = memchr::memrchr(b'\n', written) {
            self.commit(self.committed + nl as u64 + 1);
        }
    }

    /// End a compressed log's frame (nothing for a plain one): what precedes it decodes on
    /// its own, so it counts as written.
    fn end_frame(&mut self) -> std::io::Result<()> {
        if let Sink::Zstd(_) = self.sink {
            self.sink.end_frame()?;
            let at = self.sink.position()?;
            self.commit(at);
        }
        Ok(())
    }

    /// Everything so far into the file: written out, and (compressed) a block end, so it
    /// decodes.
    fn flush(&mut self) -> std::io::Result<()> {
        self.write_out()?;
        self.sink.flush()
    }

    /// Append one row; write the chunk out when it is full.
    #[inline]
    fn row(&mut self, r: &Record) -> std::io::Result<()> {
        match put_row(&mut self.buf, self.pos, r) {
            Some(end) => self.pos = end,
            None => {
                let mut text = Vec::new();
                write_row_exact(r, &mut text);
                // An exact row is at most 300 bytes: it fits in the ROW_MAX margin (a
                // compile-time check beside ROW_MAX).
                self.buf[self.pos..self.pos + text.len()].copy_from_slice(&text);
                self.pos += text.len();
            }
        }
        if self.pos >= WRITE_CHUNK {
            self.write_out()?;
        }
        Ok(())
    }

    /// Append whole rows already formatted (`text` ends with a row's end): the rows in the
    /// buffer are written out, then `text` as it is (no copy).
    fn text(&mut self, text: &[u8]) -> std::io::Result<()> {
        self.write_out()?;
        if text.is_empty() {
            return Ok(());
        }
        self.write_rows(text)
    }

    /// About once a second: have the data made durable, in the background if possible.
    fn periodic_sync(&mut self) -> Result<()> {
        // Complete frames up to here, whether or not the disk is asked to keep them.
        self.write_out()?;
        self.end_frame()?;
        if !(self.regular && self.unsynced) {
            return Ok(());
        }
        match &self.sync_tx {
            Some(tx) => match tx.try_send(()) {
                Ok(()) => self.unsynced = false,
                // The previous sync is still running: ask again at the next tick.
                Err(TrySendError::Full(())) => {}
                // The syncer stopped on an error: report it.
                Err(TrySendError::Disconnected(())) => self.stop_syncer()?,
            },
            None => {
                self.sink.file().sync_data()?;
                self.unsynced = false;
            }
        }
        Ok(())
    }

    /// Stop the syncer thread and return its error, if it had one.
    fn stop_syncer(&mut self) -> Result<()> {
        self.sync_tx = None;
        match self.syncer.take().map(|h| h.join()) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(e.into()),
            Some(Err(_)) => Err(anyhow!("the log sync thread panicked")),
        }
    }

    /// The final sync, after the syncer has stopped.
    fn final_sync(&mut self) -> Result<()> {
        self.stop_syncer()?;
        if self.regular {
            self.sink.file().sync_data()?;
        }
        self.unsynced = false;
        Ok(())
    }

    /// The footer of a healthy log: the rest of the rows, then the footer (a frame of its
    /// own when compressed).
    fn footer(&mut self, text: &str) -> Result<()> {
        self.write_out()?;
        self.end_frame()?;
        self.sink.write_all(text.as_bytes())?;
        self.sink.end_frame()?;
        self.sink.flush()?;
        self.final_sync()
    }

    /// The footer of a log whose writing failed with `error`: after the last whole row (the
    /// last whole frame); when the file had no room, cut back by chunks of rows (frames),
    /// those written last first, until it fits. Returns the bytes of the file cut.
    fn footer_after(&mut self, text: &str, error: &std::io::Error) -> Result<u64> {
        // The syncer may be stuck on the same error; it has nothing left to sync anyway.
        let _ = self.stop_syncer();
        let end = self.sink.position().unwrap_or(self.committed);
        let mut at = self.committed;
        loop {
            if self.regular {
                let mut file = self.sink.file();
                file.set_len(at)?;
                file.seek(SeekFrom::Start(at))?;
            } else if at != end {
                anyhow::bail!("a row was cut off and the log is not a file to shorten");
            }
            // A compressed log's encoder forgets the frame it was in: the footer is a new one.
            self.sink.restart_at(at)?;
            let written = self
                .sink
                .write_all(text.as_bytes())
                .and_then(|()| self.sink.end_frame())
                .and_then(|()| self.sink.flush());
            match written {
                Ok(()) => break,
                Err(e) if self.regular && out_of_room(&e) && out_of_room(error) => {
                    match self.boundaries.pop_back() {
                        Some(b) if b >= self.header_len => at = b,
                        _ => return Err(e.into()),
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
        if self.regular {
            self.sink.file().sync_data()?;
        }
        Ok(end.saturating_sub(at))
    }
}

fn writer_thread(
    mut out: Output,
    path: &str,
    failure: &Failure,
    rx: Receiver<Msg>,
    recycle: mpsc::Sender<Vec<Record>>,
) -> Ended {
    let (mut samples, mut saturated, mut dropped) = (0u64, 0u64, 0u64);
    let mut helper = Formatter::start();
    let mut next_flush = Instant::now() + FLUSH;
    let mut next_sync = Instant::now() + SYNC;
    // The first write error: from then on rows are counted and dropped, nothing is written
    // but the footer.
    let mut broken: Option<std::io::Error> = None;
    let fail = |broken: &mut Option<std::io::Error>, e: std::io::Error| {
        failure.set(format!("{path}: {e}"));
        *broken = Some(e);
    };
    loop {
        let wait = match broken {
            // Nothing to flush or sync: wait for the footer.
            Some(_) => Duration::from_secs(3600),
            None => next_flush.saturating_duration_since(Instant::now()),
        };
        match rx.recv_timeout(wait) {
            Ok(Msg::Rows(rows)) => {
                let mut rows = match helper.as_mut().filter(|_| rows.len() >= SPLIT_MIN) {
                    Some(h) if broken.is_none() => {
                        h.write_split(rows, &mut out, &mut broken, &fail)
                    }
                    _ => {
                        for r in &rows {
                            if broken.is_none() {
                                if let Err(e) = out.row(r) {
                                    fail(&mut broken, e);
                                }
                            }
                        }
                        rows
                    }
                };
                for r in &rows {
                    saturated += (r.flags & flags::SATURATED != 0) as u64;
                    dropped += (r.flags & (flags::MISSING | flags::CORRUPT) != 0) as u64;
                }
                samples += rows.len() as u64;
                rows.clear();
                // The producer may be gone already; then the batch is simply freed.
                let _ = recycle.send(rows);
            }
            Ok(Msg::Finish(footer)) => {
                return finish(
                    &mut out,
                    footer,
                    (samples, saturated, dropped),
                    broken,
                    &fail,
                )
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return disconnected(&mut out, broken),
        }
        if broken.is_some() {
            continue;
        }
        keep_up(
            &mut out,
            &mut next_flush,
            &mut next_sync,
            &mut broken,
            &fail,
        );
    }
}

/// A thread that formats the second half of each large batch while the writer formats the
/// first: formatting is most of the writer's time (a 4-h batch run's rows took ~75 % of its
/// thread, the writes the rest), and the run's loop holds the other core for less long.
struct Formatter {
    jobs: SyncSender<(Arc<Vec<Record>>, Vec<u8>)>,
    /// The helper's text and its length (the buffer keeps its size: it is reused).
    done: Receiver<(Vec<u8>, usize)>,
    /// The text buffer, while it is here.
    text: Option<Vec<u8>>,
    thread: Option<JoinHandle<()>>,
}

impl Formatter {
    /// None on a single core (nothing would run beside the writer), or without a thread.
    fn start() -> Option<Formatter> {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cores < 2 {
            return None;
        }
        let (jobs, job_rx) = mpsc::sync_channel::<(Arc<Vec<Record>>, Vec<u8>)>(1);
        let (done_tx, done) = mpsc::sync_channel(1);
        let thread = std::thread::Builder::new()
            .name("ppybench-log-fmt".into())
            .spawn(move || {
                while let Ok((rows, mut text)) = job_rx.recv() {
                    let len = format_rows(&rows[rows.len() / 2..], &mut text);
                    // The batch goes back to the writer whole before the text says it is done.
                    drop(rows);
                    if done_tx.send((text, len)).is_err() {
                        return;
                    }
                }
            })
            .ok()?;
        Some(Formatter {
            jobs,
            done,
            text: Some(Vec::new()),
            thread: Some(thread),
        })
    }

    /// Write `rows` to `out`: the first half formatted here, the second by the helper
    /// meanwhile, then its text. The same bytes and writes as row by row (a helper that has
    /// stopped leaves its half to the writer). Returns the batch, for reuse.
    fn write_split(
        &mut self,
        rows: Vec<Record>,
        out: &mut Output,
        broken: &mut Option<std::io::Error>,
        fail: &Fail,
    ) -> Vec<Record> {
        let rows = Arc::new(rows);
        let half = rows.len() / 2;
        let text = self.text.take().unwrap_or_default();
        let sent = self.jobs.send((rows.clone(), text)).is_ok();
        for r in &rows[..half] {
            if broken.is_none() {
                if let Err(e) = out.row(r) {
                    fail(broken, e);
                }
            }
        }
        match self.done.recv().ok().filter(|_| sent) {
            Some((text, len)) => {
                if broken.is_none() {
                    if let Err(e) = out.text(&text[..len]) {
                        fail(broken, e);
                    }
                }
                self.text = Some(text);
            }
            None => {
                for r in &rows[half..] {
                    if broken.is_none() {
                        if let Err(e) = out.row(r) {
                            fail(broken, e);
                        }
                    }
                }
            }
        }
        Arc::unwrap_or_clone(rows)
    }
}

impl Drop for Formatter {
    fn drop(&mut self) {
        // Hang up, then wait: the helper ends at its next receive.
        let (jobs, _) = mpsc::sync_channel(1);
        drop(std::mem::replace(&mut self.jobs, jobs));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// `rows` as the log's text at the start of `text`, exactly as [`Output::row`] formats them;
/// the text's length.
fn format_rows(rows: &[Record], text: &mut Vec<u8>) -> usize {
    // Room for every row at its longest, and the margin `put_row` may write past a row.
    let room = (rows.len() + 1) * ROW_MAX;
    if text.len() < room {
        text.resize(room, 0);
    }
    let mut pos = 0;
    let mut exact = Vec::new();
    for r in rows {
        match put_row(text, pos, r) {
            Some(end) => pos = end,
            None => {
                exact.clear();
                write_row_exact(r, &mut exact);
                text[pos..pos + exact.len()].copy_from_slice(&exact);
                pos += exact.len();
            }
        }
    }
    pos
}

/// What a failed write does: the first error is kept (`broken`) and published for the
/// producer.
type Fail<'a> = dyn Fn(&mut Option<std::io::Error>, std::io::Error) + 'a;

/// The end of a log at `Msg::Finish`: the rest of the rows, then the footer (`None`: the
/// writer was dropped, stop reason `aborted`) with `counts` (samples, saturated, dropped) —
/// after the rows, or after the last whole row when writing them failed (`broken`).
fn finish(
    out: &mut Output,
    footer: Option<LogFooter>,
    counts: (u64, u64, u64),
    mut broken: Option<std::io::Error>,
    fail: &Fail,
) -> Ended {
    let (samples, saturated, dropped) = counts;
    let footer = footer.unwrap_or_else(|| LogFooter {
        ended_utc: Utc::now(),
        samples,
        saturated_samples: saturated,
        dropped_samples: dropped,
        // Dropped without `finish`.
        stop_reason: StopReason::Aborted,
        extra: Vec::new(),
    });
    // An invalid footer extra must not cost the log its footer: write the
    // standard lines, then report.
    let (text, bad) = match footer.to_text() {
        Ok(t) => (t, None),
        Err(e) => {
            let plain = LogFooter {
                extra: Vec::new(),
                ..footer
            };
            match plain.to_text() {
                Ok(t) => (t, Some(e)),
                Err(e) => {
                    return Ended {
                        rows: broken.map_or(Ok(()), |b| Err(b.into())),
                        footer: Err(e),
                    }
                }
            }
        }
    };
    if broken.is_none() {
        // The rest of the rows may fail too: then the footer goes where it fits.
        if let Err(e) = out.write_out() {
            fail(&mut broken, e);
        }
    }
    let (footer, cut) = match &broken {
        None => (out.footer(&text), 0),
        Some(e) => match out.footer_after(&text, e) {
            Ok(cut) => (Ok(()), cut),
            Err(f) => (Err(f), 0),
        },
    };
    let rows = match broken {
        None => Ok(()),
        Some(b) if cut > 0 => Err(anyhow::Error::from(b).context(format!(
            "the last {cut} bytes of rows were cut so that the footer fits after a whole row (a compressed log: a whole frame)"
        ))),
        Some(b) => Err(b.into()),
    };
    Ended {
        rows,
        footer: footer.and_then(|()| bad.map_or(Ok(()), Err)),
    }
}

/// The end of a log whose producer went without `Finish`: the rows kept, no footer.
fn disconnected(out: &mut Output, broken: Option<std::io::Error>) -> Ended {
    // Unreachable through LogWriter (it always sends Finish); keep the rows.
    let rows = match broken {
        Some(b) => Err(b.into()),
        None => out
            .write_out()
            .map_err(anyhow::Error::from)
            .and_then(|()| out.end_frame().map_err(anyhow::Error::from))
            .and_then(|()| out.final_sync()),
    };
    Ended {
        rows,
        footer: Err(anyhow!("the log ended without a footer")),
    }
}

/// Flush every `FLUSH` and sync every `SYNC`; a failure breaks the log (`fail`).
fn keep_up(
    out: &mut Output,
    next_flush: &mut Instant,
    next_sync: &mut Instant,
    broken: &mut Option<std::io::Error>,
    fail: &Fail,
) {
    let now = Instant::now();
    if now >= *next_flush {
        if let Err(e) = out.flush() {
            fail(broken, e);
        }
        *next_flush = now + FLUSH;
    }
    if now >= *next_sync {
        if let Err(e) = out.periodic_sync() {
            let io = match e.downcast::<std::io::Error>() {
                Ok(io) => io,
                Err(other) => std::io::Error::other(format!("{other:#}")),
            };
            fail(broken, io);
        }
        *next_sync = now + SYNC;
    }
}

#[cfg(test)]
mod tests {
    use super::super::columns::awkward_records;
    use super::*;
    use crate::scratch::Scratch;
    use chrono::TimeZone;

    /// The rows of a batch run (batches of 4096: formatted half on the helper thread, where
    /// there are two cores) and of a real-time one (small batches, on the writer alone) come
    /// out as the rows' text, byte for byte, in order, through the chunk boundaries, for
    /// values of every kind (exact forms included).
    #[test]
    fn rows_formatted_on_two_threads_are_the_rows_text() {
        let dir = Scratch::new("writer");
        let header = LogHeader::for_tests();
        let records = awkward_records(30_000);
        let mut want = header.to_text().unwrap().into_bytes();
        for r in &records {
            r.write_row(&mut want);
        }
        for mode in [Backpressure::Block, Backpressure::Count] {
            let path = dir.join(format!("{mode:?}.csv"));
            let mut w = LogWriter::create(&path, &header, mode).unwrap();
            for r in &records {
                w.push(r);
            }
            let footer = LogFooter {
                ended_utc: Utc.with_ymd_and_hms(2025, 1, 1, 1, 0, 0).unwrap(),
                samples: records.len() as u64,
                saturated_samples: 0,
                dropped_samples: 0,
                stop_reason: StopReason::Completed,
                extra: Vec::new(),
            };
            w.finish(&footer).unwrap();
            let got = std::fs::read(&path).unwrap();
            let rows = &got[..want.len().min(got.len())];
            assert!(rows == want.as_slice(), "{mode:?}: the rows differ");
            assert!(got[want.len()..].starts_with(b"# ended_utc:"), "{mode:?}");
        }
    }

    /// Whole rows appended at once reach the file as row by row, and the file counts as
    /// whole at row ends only (where a footer may go after a failed write).
    #[test]
    fn formatted_text_is_written_whole_rows_at_a_time() {
        let records = awkward_records(12_000);
        let mut text = Vec::new();
        let len = format_rows(&records, &mut text);
        let dir = Scratch::new("chunks");
        let path = dir.join("rows.csv");
        let file = File::create(&path).unwrap();
        let mut out = Output::new(Sink::new(file, None).unwrap(), false, 0);
        // Rows one by one and in uneven pieces of whole rows, as the halves come.
        let mut at = 0;
        let mut k = 0;
        while at < len {
            let next = memchr::memchr_iter(b'\n', &text[at..len])
                .nth(96)
                .map_or(len, |i| at + i + 1);
            if k % 2 == 0 {
                out.text(&text[at..next]).unwrap();
            } else {
                let rows = memchr::memchr_iter(b'\n', &text[..next]).count();
                let before = memchr::memchr_iter(b'\n', &text[..at]).count();
                for r in &records[before..rows] {
                    out.row(r).unwrap();
                }
            }
            at = next;
            k += 1;
        }
        out.write_out().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), &text[..len]);
        assert_eq!(out.committed, len as u64);
        assert!(out.boundaries.len() >= 4, "{:?}", out.boundaries);
        for &b in &out.boundaries {
            assert!(b == 0 || text[b as usize - 1] == b'\n', "{b}");
        }
    }
}

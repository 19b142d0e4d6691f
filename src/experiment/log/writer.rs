//! The log writer: the runner's thread copies records into batches; a writer thread formats
//! them (on the second core), writes, flushes at least every 100 ms and syncs about every
//! second, so a crash loses at most about a second of rows. A `.zst` path gets a zstd stream
//! ([`super::compress`]), compressed on the same thread: a block end at every flush, a frame
//! end before every sync.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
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
/// A compressed log also ends its frame after this much text (a fast batch run writes
/// hundreds of MB a second), so that complete frames cover all but the last few MB.
const FRAME_TEXT: u64 = 8 << 20;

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

/// Writes a log file on its own thread. Dropped without [`finish`](LogWriter::finish) (a panic
/// or an early return), it still hands over every row and writes a footer with stop reason
/// `aborted`.
pub struct LogWriter {
    path: PathBuf,
    mode: Backpressure,
    batch: Vec<Record>,
    tx: Option<SyncSender<Msg>>,
    recycled: Receiver<Vec<Record>>,
    thread: Option<JoinHandle<Result<()>>>,
    events: u64,
    pushed: u64,
    failed: bool,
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
    /// `logging.zstd_level`).
    pub fn create_with_level(
        path: &Path,
        header: &LogHeader,
        mode: Backpressure,
        zstd_level: i32,
    ) -> Result<LogWriter> {
        let text = header
            .to_text()
            .with_context(|| format!("log {}", path.display()))?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create log directory {}", dir.display()))?;
        }
        let file = File::create(path)
            .with_context(|| format!("cannot create log file {}", path.display()))?;
        // Only regular files can be synced (not /dev/null, pipes, terminals).
        let regular = file.metadata().map(|m| m.is_file()).unwrap_or(false);
        let level = is_zstd_name(path).then_some(zstd_level);
        let mut sink = Sink::new(file, level).with_context(|| {
            format!(
                "cannot start zstd level {zstd_level} for {}",
                path.display()
            )
        })?;
        // The header as a frame of its own: it decodes whatever happens to the run.
        sink.write_all(text.as_bytes())
            .and_then(|()| sink.end_frame())
            .with_context(|| format!("cannot write log file {}", path.display()))?;

        let (tx, rx) = mpsc::sync_channel(QUEUE);
        let (recycle_tx, recycled) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("ppybench-log".into())
            .spawn(move || writer_thread(sink, regular, rx, recycle_tx))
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
            failed: false,
            last_handover: Instant::now(),
            clock_countdown: CLOCK_EVERY,
            handover_len: BATCH,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Queue one row. Cheap: a copy into the current batch; formatting happens on the writer
    /// thread. After a write error the rows are discarded and `finish` reports the error.
    #[inline]
    pub fn push(&mut self, rec: &Record) {
        if self.failed {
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
        if !self.batch.is_empty() && !self.failed {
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

    /// True once the writer thread has stopped on an error (`finish` returns it).
    pub fn failed(&self) -> bool {
        self.failed
    }

    fn fresh_batch(&mut self) -> Vec<Record> {
        self.recycled
            .try_recv()
            .unwrap_or_else(|_| Vec::with_capacity(BATCH))
    }

    fn hand_over(&mut self, block: bool) {
        self.last_handover = Instant::now();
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
                self.failed = true;
            }
        }
    }

    fn close(&mut self, footer: Option<LogFooter>) -> Result<()> {
        if !self.batch.is_empty() && !self.failed {
            self.hand_over(true);
        }
        if let Some(tx) = self.tx.take() {
            // If the thread is gone, its error comes out of join below.
            let _ = tx.send(Msg::Finish(footer));
        }
        let Some(thread) = self.thread.take() else {
            return Ok(());
        };
        match thread.join() {
            Ok(result) => result.with_context(|| format!("writing log {}", self.path.display())),
            Err(_) => Err(anyhow!(
                "the log writer for {} panicked",
                self.path.display()
            )),
        }
    }

    /// Write the footer, flush, sync, and stop the writer thread. Returns the log's path;
    /// any write error since `create` comes out here.
    pub fn finish(mut self, footer: &LogFooter) -> Result<PathBuf> {
        self.close(Some(footer.clone()))?;
        Ok(std::mem::take(&mut self.path))
    }
}

/// The runner's sink: the footer comes from the run's summary (its counts, stop reason and
/// the summary itself as JSON).
impl RecordSink for LogWriter {
    #[inline]
    fn push(&mut self, rec: &Record) {
        LogWriter::push(self, rec);
    }

    fn path(&self) -> &Path {
        LogWriter::path(self)
    }

    fn close(self: Box<Self>, summary: &Summary) -> Result<PathBuf> {
        let footer = LogFooter {
            ended_utc: Utc::now(),
            samples: summary.samples,
            saturated_samples: summary.saturated_samples,
            dropped_samples: summary.dropped_samples,
            stop_reason: summary.stop_reason.clone(),
            extra: vec![("summary_json".into(), serde_json::to_string(summary)?)],
        };
        self.finish(&footer)
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        if self.thread.is_some() {
            // Nowhere to report an error from a drop; the log keeps every complete row.
            let _ = self.close(None);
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
}

impl Output {
    fn new(sink: Sink, regular: bool) -> Output {
        let mut out = Output {
            sink,
            regular,
            buf: vec![0; WRITE_CHUNK + ROW_MAX],
            pos: 0,
            unsynced: false,
            sync_tx: None,
            syncer: None,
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

    fn write_out(&mut self) -> Result<()> {
        if self.pos > 0 {
            self.sink.write_all(&self.buf[..self.pos])?;
            self.pos = 0;
            self.unsynced = true;
            if self.sink.frame_text() >= FRAME_TEXT {
                self.sink.end_frame()?;
            }
        }
        Ok(())
    }

    /// Everything so far into the file: written out, and (compressed) a block end, so it
    /// decodes.
    fn flush(&mut self) -> Result<()> {
        self.write_out()?;
        self.sink.flush()?;
        Ok(())
    }

    /// Append one row; write the chunk out when it is full.
    #[inline]
    fn row(&mut self, r: &Record) -> Result<()> {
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

    /// About once a second: have the data made durable, in the background if possible.
    fn periodic_sync(&mut self) -> Result<()> {
        // Complete frames up to here, whether or not the disk is asked to keep them.
        self.write_out()?;
        self.sink.end_frame()?;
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
}

fn writer_thread(
    sink: Sink,
    regular: bool,
    rx: Receiver<Msg>,
    recycle: mpsc::Sender<Vec<Record>>,
) -> Result<()> {
    let mut out = Output::new(sink, regular);
    let (mut samples, mut saturated, mut dropped) = (0u64, 0u64, 0u64);
    let mut next_flush = Instant::now() + FLUSH;
    let mut next_sync = Instant::now() + SYNC;
    loop {
        let wait = next_flush.saturating_duration_since(Instant::now());
        match rx.recv_timeout(wait) {
            Ok(Msg::Rows(mut rows)) => {
                for r in &rows {
                    out.row(r)?;
                    saturated += (r.flags & flags::SATURATED != 0) as u64;
                    dropped += (r.flags & (flags::MISSING | flags::CORRUPT) != 0) as u64;
                }
                samples += rows.len() as u64;
                rows.clear();
                // The producer may be gone already; then the batch is simply freed.
                let _ = recycle.send(rows);
            }
            Ok(Msg::Finish(footer)) => {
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
                        (plain.to_text()?, Some(e))
                    }
                };
                out.write_out()?;
                out.sink.write_all(text.as_bytes())?;
                out.sink.end_frame()?;
                out.sink.flush()?;
                out.final_sync()?;
                return bad.map_or(Ok(()), Err);
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                // Unreachable through LogWriter (it always sends Finish); keep the rows.
                out.write_out()?;
                out.sink.end_frame()?;
                return out.final_sync();
            }
        }
        let now = Instant::now();
        if now >= next_flush {
            out.flush()?;
            next_flush = now + FLUSH;
        }
        if now >= next_sync {
            out.periodic_sync()?;
            next_sync = now + SYNC;
        }
    }
}

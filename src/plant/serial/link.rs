//! The host's end of a protocol-v1 line, shared by the driver (`SerialPlant`) and the
//! conformance tester (`ppybench conform`): the port, the frame decoder, the rules of one read
//! (three empty reads are a hang-up; a read that times out is a quiet line, not an error),
//! `recv(until)`, `send`, `send_raw` and `hello` (HELLO resent until an ID comes).
//!
//! A link reads either on the caller's thread (`Link::here`: conform, which waits for one
//! answer at a time) or on a reader thread of its own (`Link::threaded`: the driver, whose
//! deadlines must hold while the runner's thread computes; frames are stamped with their
//! arrival time as they are read, and the thread counts the reads that found nothing, which
//! is how the driver knows every byte the OS held has been read). Both run [`Reader::read`].
//! The emulator is the device's end of the line (the master side of a pty): it has no host
//! side and reads with the device's own rules.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::SerialPort;

use super::protocol::{Decoder, Frame, FrameError, Identity, PROTOCOL_VERSION};

/// What came over the line.
#[derive(Debug)]
pub enum Event {
    /// A frame and when the read that brought it returned.
    Frame(Frame, Instant),
    /// Bytes between two delimiters that are not a frame.
    Bad(FrameError),
}

/// Why the line cannot be used any more.
#[derive(Debug)]
pub enum LinkError {
    /// Three reads in a row returned nothing: a port that polls readable and reads nothing
    /// has hung up.
    EndOfFile,
    /// A read failed with something other than a timeout.
    Read(std::io::Error),
    /// A write failed (`ErrorKind::TimedOut`: the device is not reading).
    Write(std::io::Error),
    /// The reader thread is gone.
    ReaderStopped,
    /// The caller's interrupt ([`Link::set_interrupt`]) was raised.
    Interrupted,
    /// The port refused a setting (its timeout).
    Port(String),
}

/// What one read found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadOutcome {
    /// Bytes (decoded and handed on), an empty read short of a hang-up, or an interrupted read.
    Busy,
    /// The read timed out with nothing to read: every byte that came before it has been
    /// decoded and handed on.
    Idle,
}

/// The read half: the port, the decoder and the count of empty reads.
pub struct Reader {
    port: Box<dyn SerialPort>,
    decoder: Decoder,
    empty_reads: u32,
    buf: Box<[u8]>,
}

impl Reader {
    pub fn new(port: Box<dyn SerialPort>) -> Reader {
        Reader {
            port,
            decoder: Decoder::new(),
            empty_reads: 0,
            buf: vec![0; 1024].into_boxed_slice(),
        }
    }

    /// One read of the port (its own timeout): the frames and rejects it completes go to
    /// `sink` in order, stamped with the time the read returned.
    pub fn read(&mut self, mut sink: impl FnMut(Event)) -> Result<ReadOutcome, LinkError> {
        match self.port.read(&mut self.buf) {
            Ok(0) => {
                self.empty_reads += 1;
                if self.empty_reads >= 3 {
                    return Err(LinkError::EndOfFile);
                }
                Ok(ReadOutcome::Busy)
            }
            Ok(n) => {
                self.empty_reads = 0;
                let at = Instant::now();
                self.decoder.push(&self.buf[..n], |r| {
                    sink(match r {
                        Ok(f) => Event::Frame(f, at),
                        Err(e) => Event::Bad(e),
                    })
                });
                Ok(ReadOutcome::Busy)
            }
            Err(e) => match e.kind() {
                ErrorKind::TimedOut | ErrorKind::WouldBlock => Ok(ReadOutcome::Idle),
                ErrorKind::Interrupted => Ok(ReadOutcome::Busy),
                _ => Err(LinkError::Read(e)),
            },
        }
    }
}

/// The reader thread's hand-off: what it read, or why it stopped.
type Received = Result<Event, LinkError>;

/// What the reader thread and the link share besides the channel.
#[derive(Debug, Default)]
struct ReaderControl {
    /// Raised to end the thread.
    stop: AtomicBool,
    /// Reads that timed out with nothing to read: each one proves every byte that came
    /// before it has been decoded and sent over the channel.
    idle_reads: AtomicU64,
}

enum Source {
    /// Read on the caller's thread, in `recv`; the reader's port is written to as well.
    Here {
        reader: Reader,
        inbox: VecDeque<Event>,
    },
    /// Read on a thread of its own, from a clone of `port`, which is written to.
    Thread {
        port: Box<dyn SerialPort>,
        events: Receiver<Received>,
        thread: Option<JoinHandle<()>>,
        control: Arc<ReaderControl>,
    },
}

pub struct Link {
    name: String,
    wire: Vec<u8>,
    source: Source,
    /// While set, `recv` on the caller's thread ends with `Interrupted` once it returns true.
    interrupt: Option<Box<dyn Fn() -> bool + Send>>,
}

/// How often `hello` resends HELLO.
pub const HELLO_RETRY: Duration = Duration::from_millis(200);

impl Link {
    /// A link read on the caller's thread; `name` names the port in messages. Each `recv`
    /// sets the port's timeout to what is left of its wait (1 to 10 ms).
    pub fn here(port: Box<dyn SerialPort>, name: &str) -> Link {
        Link {
            name: name.to_string(),
            wire: Vec::with_capacity(64),
            source: Source::Here {
                reader: Reader::new(port),
                inbox: VecDeque::new(),
            },
            interrupt: None,
        }
    }

    /// A link read by a thread of its own, on a clone of `port` with `read_timeout` (how soon
    /// the thread notices a stop request or a quiet line). `on_start` runs first on that
    /// thread (the driver's real-time priority).
    pub fn threaded(
        port: Box<dyn SerialPort>,
        name: &str,
        read_timeout: Duration,
        on_start: impl FnOnce() + Send + 'static,
    ) -> Result<Link, String> {
        let mut reader_port = port
            .try_clone()
            .map_err(|e| format!("serial port {name}: cannot clone the handle: {e}"))?;
        reader_port
            .set_timeout(read_timeout)
            .map_err(|e| format!("serial port {name}: {e}"))?;
        let (tx, events) = mpsc::channel();
        let control = Arc::new(ReaderControl::default());
        let thread_control = control.clone();
        let thread = std::thread::Builder::new()
            .name("serial-reader".into())
            .spawn(move || {
                on_start();
                read_loop(Reader::new(reader_port), tx, thread_control)
            })
            .map_err(|e| format!("cannot start the serial reader thread: {e}"))?;
        Ok(Link {
            name: name.to_string(),
            wire: Vec::with_capacity(64),
            source: Source::Thread {
                port,
                events,
                thread: Some(thread),
                control,
            },
            interrupt: None,
        })
    }

    /// The port as given.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// End every wait of `recv` (on the caller's thread) with `Interrupted` once `check`
    /// returns true; None: never.
    pub fn set_interrupt(&mut self, check: Option<Box<dyn Fn() -> bool + Send>>) {
        self.interrupt = check;
    }

    /// The next event, or None when `until` passes first.
    pub fn recv(&mut self, until: Instant) -> Result<Option<Event>, LinkError> {
        match &mut self.source {
            Source::Thread { events, .. } => {
                let left = until.saturating_duration_since(Instant::now());
                match events.recv_timeout(left) {
                    Ok(received) => received.map(Some),
                    Err(RecvTimeoutError::Timeout) => Ok(None),
                    Err(RecvTimeoutError::Disconnected) => Err(LinkError::ReaderStopped),
                }
            }
            Source::Here { reader, inbox } => loop {
                if let Some(ev) = inbox.pop_front() {
                    return Ok(Some(ev));
                }
                if self.interrupt.as_ref().is_some_and(|raised| raised()) {
                    return Err(LinkError::Interrupted);
                }
                let now = Instant::now();
                if now >= until {
                    return Ok(None);
                }
                let wait = (until - now).clamp(Duration::from_millis(1), Duration::from_millis(10));
                reader
                    .port
                    .set_timeout(wait)
                    .map_err(|e| LinkError::Port(e.to_string()))?;
                reader.read(|ev| inbox.push_back(ev))?;
            },
        }
    }

    /// An event already received, without waiting (None: none waiting, or the reader gone
    /// without a word).
    pub fn try_recv(&mut self) -> Result<Option<Event>, LinkError> {
        match &mut self.source {
            Source::Thread { events, .. } => events.try_recv().ok().transpose(),
            Source::Here { inbox, .. } => Ok(inbox.pop_front()),
        }
    }

    /// Reads the reader thread found nothing to read (0 for a link read here): once it grows
    /// past a value taken before, every byte received before then has been handed on.
    pub fn idle_reads(&self) -> u64 {
        match &self.source {
            Source::Thread { control, .. } => control.idle_reads.load(Ordering::Acquire),
            Source::Here { .. } => 0,
        }
    }

    pub fn send(&mut self, frame: &Frame) -> Result<(), LinkError> {
        let mut wire = std::mem::take(&mut self.wire);
        wire.clear();
        frame.encode(&mut wire);
        let r = self.send_raw(&wire);
        self.wire = wire;
        r
    }

    /// Bytes as they are (a delimiter, a corrupted or hand-made frame).
    pub fn send_raw(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        let port = match &mut self.source {
            Source::Here { reader, .. } => &mut reader.port,
            Source::Thread { port, .. } => port,
        };
        port.write_all(bytes).map_err(LinkError::Write)
    }

    /// A new session: a delimiter (ending whatever partial frame the device holds) and HELLO,
    /// resent every `retry` until an ID comes or `within` passes (Ok(None)). Every other event
    /// meanwhile goes to `other`.
    pub fn hello(
        &mut self,
        within: Duration,
        retry: Duration,
        mut other: impl FnMut(Event),
    ) -> Result<Option<Identity>, LinkError> {
        let deadline = Instant::now() + within;
        loop {
            self.send_raw(&[0])?;
            self.send(&Frame::Hello {
                version: PROTOCOL_VERSION,
            })?;
            let next = (Instant::now() + retry).min(deadline);
            while let Some(ev) = self.recv(next)? {
                match ev {
                    Event::Frame(Frame::Id(id), _) => return Ok(Some(id)),
                    ev => other(ev),
                }
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Stop the reader thread (a link read here has none); idempotent.
    pub fn close(&mut self) {
        if let Source::Thread {
            thread, control, ..
        } = &mut self.source
        {
            control.stop.store(true, Ordering::Relaxed);
            if let Some(h) = thread.take() {
                let _ = h.join();
            }
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.close();
    }
}

/// The reader thread: [`Reader::read`] until stopped, the line gone or the link dropped.
fn read_loop(mut reader: Reader, tx: Sender<Received>, control: Arc<ReaderControl>) {
    while !control.stop.load(Ordering::Relaxed) {
        let mut gone = false;
        match reader.read(|ev| gone |= tx.send(Ok(ev)).is_err()) {
            Ok(ReadOutcome::Idle) => {
                control.idle_reads.fetch_add(1, Ordering::Release);
            }
            Ok(ReadOutcome::Busy) => {}
            Err(e) => {
                let _ = tx.send(Err(e));
                return;
            }
        }
        if gone {
            return;
        }
    }
}

//! Every run serves its feed on a Unix-domain socket in this user's runtime directory (see
//! [`super::dir`]), so screens in other terminals can list it, watch it and stop it (the
//! messages are in [`super::wire`]). The socket is readable and writable by its owner only
//! (0600, in a 0700 directory), and a connection from another user is closed unanswered.
//!
//! The server never makes the control loop wait, and nothing that arrives on the socket can
//! cost the run more than a bounded amount of memory, descriptors or threads:
//! - one thread (`socket`) accepts connections and reads their requests without blocking, for
//!   all of them at once: a request is at most [`wire::MAX_REQUEST`] bytes (a longer one is
//!   refused from its length prefix, before anything is allocated for it) and must be whole
//!   within [`REQUEST_DEADLINE`] of the connection (a total deadline, however slowly its bytes
//!   come); a request already there when its connection is accepted is answered at once; at
//!   most [`MAX_WAITING`] connections wait for theirs (one more pushes out the one that has
//!   waited longest, if it has had a poll since it came; else accepting pauses until the next
//!   poll), so a prompt `ppybench ls` is always heard;
//! - that thread answers `Status` itself and holds up to [`MAX_STOPPERS`] `Stop` connections
//!   until the run has ended (at most [`STOP_WAIT`]);
//! - at most [`MAX_WATCHERS`] screens watch at once, each on a thread of its own that copies
//!   what is new out of the feed (under the feed's lock, at most [`wire::FRAME_BUCKETS`] buckets
//!   a frame) and writes it when the screen can take it. A slow screen gets fewer frames; one
//!   that takes no frame for [`FRAME_DEADLINE`] is let go, and so is one that sends more than
//!   [`MAX_WATCH_INPUT`] bytes (a screen sends only its stop key). One screen more is answered
//!   `Busy` and closed;
//! - all of these together hold at most a quarter of the descriptors the process may open
//!   (RLIMIT_NOFILE; the numbers above are for a limit of 224 or more, and shrink in proportion
//!   below it), so the run's own files — the log, the summary — always find one. Out of
//!   descriptors all the same (EMFILE, ENFILE) or of kernel memory, the accepting thread stops
//!   accepting for [`BACKOFF`], never spinning.

#![allow(unsafe_code)] // libc's poll, ttyname_r and getrlimit, each call with its SAFETY note

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::io::{AsRawFd, RawFd};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result};

use super::dir::{self, DirLock, RunCard};
use super::feed::{lock, Feed, Shared};
use super::wire::{self, Frame, Reply, Request, RunStatus, WireCheckpoint, PROTOCOL};
use crate::experiment::stop::{StopFlag, StopRequest};

/// Connections that have not sent their whole request yet, at most.
pub const MAX_WAITING: usize = 32;
/// How long a connection has to send its whole request, from when it was accepted.
pub const REQUEST_DEADLINE: Duration = Duration::from_secs(2);
/// Screens watching at once, at most.
pub const MAX_WATCHERS: usize = 8;
/// `Stop` connections waiting for the run's end at once, at most (one more pushes out the
/// oldest, whose stop has been asked for all the same).
pub const MAX_STOPPERS: usize = 16;
/// How long a `Stop` connection is kept for the run's end.
pub const STOP_WAIT: Duration = Duration::from_secs(60);
/// A watching screen must take each frame within this, or it is let go.
pub const FRAME_DEADLINE: Duration = Duration::from_secs(10);
/// What a watching screen may send in all (its stop key a few hundred times), bytes.
pub const MAX_WATCH_INPUT: usize = 4096;
/// How long the accepting thread stops accepting when the process is out of descriptors.
pub const BACKOFF: Duration = Duration::from_millis(100);
/// The accepting thread's longest sleep: how soon it sees the server closing or the run end.
const TICK: Duration = Duration::from_millis(50);
/// Connections accepted in one go before the ones already waiting are read again.
const ACCEPT_BURST: usize = 64;

/// A run's socket, served until dropped (then removed, with its card).
pub struct Server {
    id: String,
    dir: PathBuf,
    path: PathBuf,
    ino: u64,
    closing: Arc<AtomicBool>,
    /// Connections that still owe their screen the run's end (watchers, stop requests).
    pending: Arc<AtomicUsize>,
    accept: Option<JoinHandle<()>>,
}

/// How many connections of each kind the server holds at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Room {
    waiting: usize,
    watchers: usize,
    stoppers: usize,
}

impl Room {
    /// The room for a process that may open `files` descriptors: the full numbers, or a
    /// quarter of `files` shared out in the same proportions (one of each at least).
    fn for_files(files: u64) -> Room {
        let full = Room {
            waiting: MAX_WAITING,
            watchers: MAX_WATCHERS,
            stoppers: MAX_STOPPERS,
        };
        let total = (MAX_WAITING + MAX_WATCHERS + MAX_STOPPERS) as u64;
        let budget = files / 4;
        if budget >= total {
            return full;
        }
        let share = |n: usize| ((n as u64 * budget / total) as usize).max(1);
        Room {
            waiting: share(MAX_WAITING),
            watchers: share(MAX_WATCHERS),
            stoppers: share(MAX_STOPPERS),
        }
    }

    /// The room for this process, from its RLIMIT_NOFILE.
    fn here() -> Room {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit writes into `lim`.
        let files = if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } == 0 {
            // rlim_t is u64 on Linux, not everywhere.
            #[allow(clippy::unnecessary_cast)]
            let files = lim.rlim_cur as u64;
            files
        } else {
            u64::MAX
        };
        Room::for_files(files)
    }
}

/// How long to stop accepting after `e` (other than `WouldBlock`): none for a connection that
/// went away or a signal, [`BACKOFF`] for the rest — out of descriptors or memory above all.
fn backoff_after(e: &std::io::Error) -> Option<Duration> {
    match e.kind() {
        ErrorKind::Interrupted | ErrorKind::ConnectionAborted => None,
        _ => Some(BACKOFF),
    }
}

/// What each connection's thread shares.
#[derive(Clone)]
struct Ctx {
    room: Room,
    id: String,
    name: Option<String>,
    tty: Option<String>,
    feed: Feed,
    stop: StopFlag,
    started_unix_s: f64,
    closing: Arc<AtomicBool>,
    pending: Arc<AtomicUsize>,
    /// Screens watching now.
    watchers: Arc<AtomicUsize>,
}

/// Counts a connection in [`Server::pending`] until it has told its screen the end, or left.
struct Owes(Arc<AtomicUsize>, bool);

impl Owes {
    fn new(pending: &Arc<AtomicUsize>) -> Owes {
        pending.fetch_add(1, Ordering::SeqCst);
        Owes(pending.clone(), true)
    }

    fn paid(&mut self) {
        if std::mem::take(&mut self.1) {
            self.0.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

impl Drop for Owes {
    fn drop(&mut self) {
        self.paid();
    }
}

/// A watcher's place among [`MAX_WATCHERS`], given back when dropped.
struct Seat(Arc<AtomicUsize>);

impl Drop for Seat {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Server {
    /// Serve `feed` (stops through `stop`) on a new socket in the runtime directory, as the
    /// run named `name` if it has one.
    pub fn start(feed: &Feed, stop: &StopFlag, name: Option<&str>) -> Result<Server> {
        Server::start_in(&dir::runtime_dir()?, feed, stop, name)
    }

    /// [`Server::start`] in `dir` (a private directory: see [`dir::runtime_dir`]).
    pub fn start_in(
        dir: &Path,
        feed: &Feed,
        stop: &StopFlag,
        name: Option<&str>,
    ) -> Result<Server> {
        let started_unix_s = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let tty = start_tty();
        let info = lock(feed).info.clone();
        let (id, path, listener) = {
            let _lock = DirLock::take(dir)?;
            dir::sweep(dir)?;
            let id = dir::next_id(dir)?.to_string();
            let path = dir.join(format!("{id}.sock"));
            // A new id has no socket; one made by hand under that name is in the way.
            let _ = std::fs::remove_file(&path);
            let listener =
                UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
            let card = RunCard {
                pid: std::process::id(),
                name: name.map(str::to_string),
                profile: info.profile.clone(),
                controller: info.controller.clone(),
                plant: info.plant.clone(),
                log: info.log_path.as_ref().map(|p| p.display().to_string()),
                total_s: info.duration_s,
                started_unix_s,
                tty: tty.clone(),
            };
            let made = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
                .with_context(|| format!("making {} private", path.display()))
                .and_then(|()| dir::write_card(dir, &id, &card));
            if let Err(e) = made {
                let _ = std::fs::remove_file(&path);
                return Err(e);
            }
            (id, path, listener)
        };
        let ino = std::fs::metadata(&path)?.ino();
        let closing = Arc::new(AtomicBool::new(false));
        let pending = Arc::new(AtomicUsize::new(0));
        let ctx = Ctx {
            room: Room::here(),
            id: id.clone(),
            name: name.map(str::to_string),
            tty,
            feed: feed.clone(),
            stop: stop.clone(),
            started_unix_s,
            closing: closing.clone(),
            pending: pending.clone(),
            watchers: Arc::new(AtomicUsize::new(0)),
        };
        let accept = std::thread::Builder::new()
            .name("socket".into())
            .spawn(move || serve(listener, ctx))
            .context("starting the socket thread")?;
        Ok(Server {
            id,
            dir: dir.to_path_buf(),
            path,
            ino,
            closing,
            pending,
            accept: Some(accept),
        })
    }

    /// The run's id (`ppybench attach ID`).
    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Server {
    /// Stop serving, once every screen has been told how the run ended (a second at most).
    fn drop(&mut self) {
        let t0 = Instant::now();
        while self.pending.load(Ordering::SeqCst) > 0 && t0.elapsed() < Duration::from_secs(1) {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.closing.store(true, Ordering::SeqCst);
        if let Some(t) = self.accept.take() {
            let _ = t.join();
        }
        // Only our own socket: never one bound under this name since (by hand: ids are new).
        if std::fs::metadata(&self.path).is_ok_and(|m| m.ino() == self.ino) {
            let _ = std::fs::remove_file(&self.path);
            dir::remove_card(&self.dir, &self.id);
        }
    }
}

/// The terminal this process was started from: its standard input's, or else its output's.
fn start_tty() -> Option<String> {
    for fd in [0, 1] {
        let mut buf = [0 as libc::c_char; 256];
        // SAFETY: ttyname_r writes at most `buf.len()` bytes, NUL included, into `buf`.
        if unsafe { libc::ttyname_r(fd, buf.as_mut_ptr(), buf.len()) } == 0 {
            // SAFETY: on success `buf` holds a NUL-terminated string.
            let name = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) };
            return Some(name.to_string_lossy().into_owned());
        }
    }
    None
}

/// Wait until one of `fds` is ready or `timeout` passes (EINTR is a wake-up like any other).
fn poll(fds: &mut [libc::pollfd], timeout: Duration) {
    let ms = timeout.as_millis().clamp(1, 1000) as libc::c_int;
    // SAFETY: `fds` is a valid slice of pollfd for the duration of the call.
    unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, ms) };
}

fn pollfd(fd: RawFd, events: libc::c_short) -> libc::pollfd {
    libc::pollfd {
        fd,
        events,
        revents: 0,
    }
}

/// A connection whose request has not all come yet.
struct Waiting {
    stream: UnixStream,
    /// The prefix and body so far (at most 4 + [`wire::MAX_REQUEST`] bytes).
    got: Vec<u8>,
    since: Instant,
}

/// What reading a waiting connection came to.
enum Came {
    /// More is to come.
    Partial,
    Request(Request),
    /// It closed, failed, or sent what is not a request of ours (too long, not JSON).
    Done,
}

impl Waiting {
    /// The bytes the whole request takes, as far as the prefix has told (None: too long).
    fn need(&self) -> Option<usize> {
        match self.got.get(..4) {
            None => Some(4),
            Some(p) => wire::body_len([p[0], p[1], p[2], p[3]], wire::MAX_REQUEST)
                .ok()
                .map(|len| 4 + len),
        }
    }

    /// Read what has come, without waiting.
    fn read(&mut self) -> Came {
        let mut buf = [0u8; 512];
        loop {
            let Some(need) = self.need() else {
                return Came::Done;
            };
            if self.got.len() >= 4 && self.got.len() == need {
                return match wire::decode::<Request>(&self.got[4..]) {
                    Ok(req) => Came::Request(req),
                    Err(_) => Came::Done,
                };
            }
            let want = (need - self.got.len()).min(buf.len());
            match self.stream.read(&mut buf[..want]) {
                Ok(0) => return Came::Done,
                Ok(n) => self.got.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Came::Partial,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(_) => return Came::Done,
            }
        }
    }
}

/// A `Stop` connection waiting for the run's end.
struct Stopper {
    stream: UnixStream,
    since: Instant,
    _owes: Owes,
}

/// Write a small reply on a non-blocking connection, all or nothing (a reply that does not fit
/// the socket's empty buffer at once is not waited for).
fn answer(stream: &UnixStream, reply: &Reply) {
    if let Ok(bytes) = wire::encode(reply) {
        let _ = (&*stream).write_all(&bytes);
    }
}

/// The accepting thread: accept, read requests, answer or hand over (see the module's doc).
/// Each turn: one poll over the listener and every open connection, then the stop
/// connections, the requests coming in and the new connections, each a step of its own.
fn serve(listener: UnixListener, ctx: Ctx) {
    let _ = listener.set_nonblocking(true);
    let me = dir::uid();
    let mut waiting: VecDeque<Waiting> = VecDeque::new();
    let mut stoppers: VecDeque<Stopper> = VecDeque::new();
    let mut accept_from = Instant::now();
    let mut fds = Vec::new();
    while !ctx.closing.load(Ordering::SeqCst) {
        let now = Instant::now();
        let accepting = now >= accept_from;
        poll_all(&listener, now, accept_from, &waiting, &stoppers, &mut fds);
        let ready = |i: usize| fds.get(i).is_some_and(|p| p.revents != 0);
        // The poll's entries: the listener, the waiting connections, the stop connections.
        let first_stopper = 1 + waiting.len();
        tend_stoppers(&mut stoppers, &ctx, |i| ready(first_stopper + i));
        let now = Instant::now();
        waiting = tend_waiting(waiting, now, &ctx, &mut stoppers, |i| ready(1 + i));
        if accepting && fds[0].revents != 0 {
            accept_burst(
                &listener,
                (me, now),
                &ctx,
                &mut waiting,
                &mut stoppers,
                &mut accept_from,
            );
        }
    }
    // Closing: the run has ended, and a stop that came in since this thread's last turn is
    // answered now, not left to read the end of the socket as "no confirmation" (a loaded
    // machine can hold this thread back for the whole of the close).
    tend_stoppers(&mut stoppers, &ctx, |_| false);
}

/// Wait (at most a tick, less when a deadline is nearer) until the listener (while
/// `accepting`) or a connection is ready; `fds` holds the poll's entries after.
fn poll_all(
    listener: &UnixListener,
    now: Instant,
    accept_from: Instant,
    waiting: &VecDeque<Waiting>,
    stoppers: &VecDeque<Stopper>,
    fds: &mut Vec<libc::pollfd>,
) {
    let accepting = now >= accept_from;
    let mut timeout = TICK;
    if !accepting {
        timeout = timeout.min(accept_from - now);
    }
    if let Some(w) = waiting.front() {
        timeout = timeout.min((w.since + REQUEST_DEADLINE).saturating_duration_since(now));
    }
    fds.clear();
    fds.push(pollfd(
        listener.as_raw_fd(),
        if accepting { libc::POLLIN } else { 0 },
    ));
    fds.extend(
        waiting
            .iter()
            .map(|w| pollfd(w.stream.as_raw_fd(), libc::POLLIN)),
    );
    fds.extend(
        stoppers
            .iter()
            .map(|s| pollfd(s.stream.as_raw_fd(), libc::POLLIN)),
    );
    poll(fds, timeout);
}

/// Stop connections: the end, once it is there; a client that left or sent more is done.
/// `ready(i)`: the i-th stop connection's poll saw something.
fn tend_stoppers(stoppers: &mut VecDeque<Stopper>, ctx: &Ctx, ready: impl Fn(usize) -> bool) {
    let ended = lock(&ctx.feed).ended.as_ref().map(|r| r.to_string());
    let mut i = 0;
    stoppers.retain(|s| {
        let gone = ready(i);
        i += 1;
        if let Some(reason) = &ended {
            answer(&s.stream, &Reply::Stopped(reason.clone()));
            return false;
        }
        !gone && s.since.elapsed() < STOP_WAIT
    });
}

/// Requests coming in: read what is there, answer what is whole, drop the late. The
/// connections still waiting; `ready(i)`: the i-th one's poll saw something.
fn tend_waiting(
    waiting: VecDeque<Waiting>,
    now: Instant,
    ctx: &Ctx,
    stoppers: &mut VecDeque<Stopper>,
    ready: impl Fn(usize) -> bool,
) -> VecDeque<Waiting> {
    let mut still = VecDeque::with_capacity(waiting.len());
    for (i, mut w) in waiting.into_iter().enumerate() {
        let came = if ready(i) { w.read() } else { Came::Partial };
        match came {
            Came::Partial if now < w.since + REQUEST_DEADLINE => still.push_back(w),
            Came::Partial | Came::Done => {}
            Came::Request(req) => dispatch(w.stream, req, ctx, stoppers),
        }
    }
    still
}

/// New connections, a burst of them: each of this user's answered at once if its request is
/// there, or queued (the oldest pushed out when the queue is full); `accept_from` put off when
/// the process is out of descriptors or memory.
fn accept_burst(
    listener: &UnixListener,
    (me, now): (u32, Instant),
    ctx: &Ctx,
    waiting: &mut VecDeque<Waiting>,
    stoppers: &mut VecDeque<Stopper>,
    accept_from: &mut Instant,
) {
    for _ in 0..ACCEPT_BURST {
        // Only a connection that has had a poll of its own is pushed out: when all that
        // wait came in this burst, the rest wait in the backlog for the next poll.
        if waiting.len() >= ctx.room.waiting && waiting.front().is_some_and(|f| f.since >= now) {
            break;
        }
        match listener.accept() {
            Ok((stream, _)) => {
                // Another user is not answered at all (the directory and the socket's
                // mode keep them out already; this holds even if those were loosened).
                if dir::peer(&stream).uid != Some(me) || stream.set_nonblocking(true).is_err() {
                    continue;
                }
                let mut w = Waiting {
                    stream,
                    got: Vec::new(),
                    since: Instant::now(),
                };
                // A prompt client (`ls`) has sent its request before it was accepted:
                // answered here, it cannot be pushed out by the connections behind it.
                match w.read() {
                    Came::Request(req) => {
                        dispatch(w.stream, req, ctx, stoppers);
                        continue;
                    }
                    Came::Done => continue,
                    Came::Partial => {}
                }
                if waiting.len() >= ctx.room.waiting {
                    waiting.pop_front();
                }
                waiting.push_back(w);
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => break,
            // EMFILE, ENFILE, ENOBUFS, ENOMEM, or worse: back off, never spin.
            Err(e) => {
                if let Some(pause) = backoff_after(&e) {
                    *accept_from = Instant::now() + pause;
                    break;
                }
            }
        }
    }
}

/// Act on a whole request: answer it here, keep it for the end, or give it a watcher's thread.
fn dispatch(stream: UnixStream, req: Request, ctx: &Ctx, stoppers: &mut VecDeque<Stopper>) {
    match req {
        Request::Status => {
            let st = status(ctx, &lock(&ctx.feed));
            answer(&stream, &Reply::Status(st));
        }
        Request::Stop => {
            ctx.stop.request(StopRequest::Request);
            answer(&stream, &Reply::Stopping);
            if stoppers.len() >= ctx.room.stoppers {
                stoppers.pop_front();
            }
            stoppers.push_back(Stopper {
                stream,
                since: Instant::now(),
                _owes: Owes::new(&ctx.pending),
            });
        }
        Request::Watch { fps } => {
            let most = ctx.room.watchers;
            if ctx.watchers.fetch_add(1, Ordering::SeqCst) >= most {
                ctx.watchers.fetch_sub(1, Ordering::SeqCst);
                answer(
                    &stream,
                    &Reply::Busy(format!(
                        "run {} already has {most} screens watching it, the most it serves at \
                         once: close one of them",
                        ctx.id
                    )),
                );
                return;
            }
            let seat = Seat(ctx.watchers.clone());
            if stream.set_nonblocking(false).is_err() {
                return;
            }
            let ctx = ctx.clone();
            // A thread that cannot start drops its closure, and with it the seat.
            let _ = std::thread::Builder::new()
                .name("screen".into())
                .spawn(move || {
                    let _seat = seat;
                    let _ = watch(stream, &ctx, fps);
                });
        }
    }
}

fn status(ctx: &Ctx, s: &Shared) -> RunStatus {
    let info = &s.info;
    let (k, total) = s
        .live
        .map_or((0, (info.duration_s / info.h).round() as u64), |l| {
            (l.k, l.total)
        });
    RunStatus {
        protocol: PROTOCOL,
        id: ctx.id.clone(),
        pid: std::process::id(),
        profile: info.profile.clone(),
        controller: info.controller.clone(),
        plant: info.plant.clone(),
        elapsed_s: k as f64 * info.h,
        total_s: total as f64 * info.h,
        log: info.log_path.as_ref().map(|p| p.display().to_string()),
        started_unix_s: ctx.started_unix_s,
        ended: s.ended.as_ref().map(|r| r.to_string()),
        name: ctx.name.clone(),
        tty: ctx.tty.clone(),
    }
}

/// What a watching screen has been sent so far.
#[derive(Default)]
struct Cursor {
    started: bool,
    published: u64,
    checkpoints: usize,
}

/// The next frame for a screen at `cur` (at most [`wire::FRAME_BUCKETS`] buckets, copied in one
/// hold of the feed's lock), and whether more buckets are waiting after it.
fn next_frame(feed: &Feed, cur: &mut Cursor) -> (Frame, bool) {
    let mut frame = Frame::default();
    let s = lock(feed);
    // The first frame, a history that aged out under a slow screen, or a feed cleared.
    let behind = s.published - cur.published > s.buckets.len() as u64;
    if !cur.started || behind || s.checkpoints.len() < cur.checkpoints {
        frame.reset = true;
        frame.info = Some((&s.info).into());
        *cur = Cursor {
            started: true,
            ..Cursor::default()
        };
    }
    let first = s.published - s.buckets.len() as u64;
    let start = cur.published.max(first);
    let end = (start + wire::FRAME_BUCKETS as u64).min(s.published);
    frame.buckets = s
        .buckets
        .range((start - first) as usize..(end - first) as usize)
        .map(<[wire::F; 13]>::from)
        .collect();
    frame.published = end;
    cur.published = end;
    let more = end < s.published;
    frame.checkpoints_before = cur.checkpoints;
    frame.checkpoints = s.checkpoints[cur.checkpoints.min(s.checkpoints.len())..]
        .iter()
        .map(WireCheckpoint::from)
        .collect();
    cur.checkpoints = s.checkpoints.len();
    frame.live = s.live.as_ref().map(Into::into);
    frame.last = s.last.as_ref().map(Into::into);
    // The end is told with the last of the history, not before it.
    frame.ended = (!more)
        .then(|| s.ended.as_ref().map(|r| r.to_string()))
        .flatten();
    (frame, more)
}

/// Write `reply` whole by `deadline` (a total deadline, not one per write), or fail.
fn send_by(stream: &mut UnixStream, reply: &Reply, deadline: Instant) -> std::io::Result<()> {
    let bytes = wire::encode(reply)?;
    let mut done = 0;
    while done < bytes.len() {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(std::io::Error::new(
                ErrorKind::TimedOut,
                "the screen took no frame in time",
            ));
        }
        stream.set_write_timeout(Some(left))?;
        match stream.write(&bytes[done..]) {
            Ok(0) => return Err(ErrorKind::WriteZero.into()),
            Ok(n) => done += n,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// What a watching screen sends: its stop key, at most [`MAX_WATCH_INPUT`] bytes in all.
#[derive(Default)]
struct Keys {
    got: Vec<u8>,
    total: usize,
}

impl Keys {
    /// Until `due`, read what the screen sends and act on its stop requests; an error when it
    /// has left, sent more than it may, or sent what is not a request.
    fn wait(&mut self, stream: &mut UnixStream, due: Instant, stop: &StopFlag) -> Result<()> {
        loop {
            let left = due.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(());
            }
            let mut fd = [pollfd(stream.as_raw_fd(), libc::POLLIN)];
            poll(&mut fd, left);
            if fd[0].revents == 0 {
                continue;
            }
            let mut buf = [0u8; 512];
            // Ready: a read returns what is there (or the end) without waiting.
            let n = match stream.read(&mut buf) {
                Ok(0) => anyhow::bail!("the screen has left"),
                Ok(n) => n,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            };
            self.total += n;
            if self.total > MAX_WATCH_INPUT {
                anyhow::bail!("the screen sent more than {MAX_WATCH_INPUT} bytes");
            }
            self.got.extend_from_slice(&buf[..n]);
            while self.got.len() >= 4 {
                let prefix = [self.got[0], self.got[1], self.got[2], self.got[3]];
                let len = wire::body_len(prefix, wire::MAX_REQUEST)?;
                if self.got.len() < 4 + len {
                    break;
                }
                if wire::decode::<Request>(&self.got[4..4 + len])? == Request::Stop {
                    stop.request(StopRequest::Request);
                }
                self.got.drain(..4 + len);
            }
        }
    }
}

fn watch(mut stream: UnixStream, ctx: &Ctx, fps: f64) -> Result<()> {
    let fps = if fps.is_finite() {
        fps.clamp(1.0, 60.0)
    } else {
        20.0
    };
    let period = Duration::from_secs_f64(1.0 / fps);
    let mut cur = Cursor::default();
    let mut keys = Keys::default();
    let mut owes = Owes::new(&ctx.pending);
    loop {
        if ctx.closing.load(Ordering::SeqCst) {
            return Ok(());
        }
        let due = Instant::now() + period;
        let (frame, more) = next_frame(&ctx.feed, &mut cur);
        let ended = frame.ended.is_some();
        // Blocks while the screen is slow: it gets the next frame when it can take one.
        send_by(
            &mut stream,
            &Reply::Frame(Box::new(frame)),
            Instant::now() + FRAME_DEADLINE,
        )?;
        if ended {
            owes.paid();
        }
        // The rest of a history at once; after the end, a frame a second shows the screen the
        // link is up.
        let due = if more {
            Instant::now()
        } else if ended {
            Instant::now() + Duration::from_secs(1)
        } else {
            due
        };
        keys.wait(&mut stream, due, &ctx.stop)?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_descriptors_backs_off_and_a_lost_connection_does_not() {
        for errno in [libc::EMFILE, libc::ENFILE, libc::ENOBUFS, libc::ENOMEM] {
            let e = std::io::Error::from_raw_os_error(errno);
            assert_eq!(backoff_after(&e), Some(BACKOFF), "{e}");
        }
        for errno in [libc::EINTR, libc::ECONNABORTED] {
            let e = std::io::Error::from_raw_os_error(errno);
            assert_eq!(backoff_after(&e), None, "{e}");
        }
        assert!(BACKOFF >= Duration::from_millis(10));
    }

    #[test]
    fn the_server_holds_at_most_a_quarter_of_the_descriptors() {
        let full = Room::for_files(1024);
        assert_eq!(
            (full.waiting, full.watchers, full.stoppers),
            (MAX_WAITING, MAX_WATCHERS, MAX_STOPPERS)
        );
        for files in [8u64, 32, 64, 100, 223, 224] {
            let r = Room::for_files(files);
            let held = (r.waiting + r.watchers + r.stoppers) as u64;
            // A quarter, or one of each when even that is less.
            assert!(held <= (files / 4).max(3), "{files}: {r:?}");
            assert!(r.waiting >= 1 && r.watchers >= 1 && r.stoppers >= 1);
        }
        assert_eq!(Room::for_files(224), full);
    }

    #[test]
    fn a_request_is_read_in_pieces_and_a_long_one_refused_from_its_prefix() {
        let (mut theirs, ours) = UnixStream::pair().unwrap();
        ours.set_nonblocking(true).unwrap();
        let mut w = Waiting {
            stream: ours,
            got: Vec::new(),
            since: Instant::now(),
        };
        assert!(matches!(w.read(), Came::Partial));
        let bytes = wire::encode(&Request::Watch { fps: 30.0 }).unwrap();
        let (head, tail) = bytes.split_at(3);
        theirs.write_all(head).unwrap();
        assert!(matches!(w.read(), Came::Partial));
        theirs.write_all(tail).unwrap();
        assert!(matches!(w.read(), Came::Request(Request::Watch { fps }) if fps == 30.0));
        // A prefix of 64 MiB: refused as it is read, nothing else waited for or kept.
        let (mut theirs, ours) = UnixStream::pair().unwrap();
        ours.set_nonblocking(true).unwrap();
        let mut w = Waiting {
            stream: ours,
            got: Vec::new(),
            since: Instant::now(),
        };
        theirs.write_all(&[4, 0, 0, 0]).unwrap();
        assert!(matches!(w.read(), Came::Done));
        assert!(w.got.capacity() <= 4 + wire::MAX_REQUEST);
        // Not a request of ours.
        let (mut theirs, ours) = UnixStream::pair().unwrap();
        ours.set_nonblocking(true).unwrap();
        let mut w = Waiting {
            stream: ours,
            got: Vec::new(),
            since: Instant::now(),
        };
        theirs.write_all(&[0, 0, 0, 2, b'{', b'}']).unwrap();
        assert!(matches!(w.read(), Came::Done));
    }

    #[test]
    fn a_watchers_input_is_read_for_its_stop_key_and_bounded() {
        let (mut theirs, mut ours) = UnixStream::pair().unwrap();
        let stop = StopFlag::default();
        let mut keys = Keys::default();
        // Nothing sent: the wait ends at its time.
        let t0 = Instant::now();
        keys.wait(&mut ours, t0 + Duration::from_millis(30), &stop)
            .unwrap();
        assert!(t0.elapsed() >= Duration::from_millis(30));
        assert_eq!(stop.requested(), None);
        wire::send(&mut theirs, &Request::Stop).unwrap();
        keys.wait(&mut ours, Instant::now() + Duration::from_millis(50), &stop)
            .unwrap();
        assert_eq!(stop.requested(), Some(StopRequest::Request));
        // More than it may send in all: the wait fails (the connection is then closed).
        let junk = wire::encode(&Request::Status).unwrap();
        let stop = StopFlag::default();
        let mut keys = Keys::default();
        let mut sent = 0;
        let failed = loop {
            theirs.write_all(&junk).unwrap();
            sent += junk.len();
            if keys
                .wait(&mut ours, Instant::now() + Duration::from_millis(5), &stop)
                .is_err()
            {
                break true;
            }
            if sent > 2 * MAX_WATCH_INPUT {
                break false;
            }
        };
        assert!(failed, "{sent} bytes taken");
        assert!(keys.total <= MAX_WATCH_INPUT + 512);
        // A screen that has left.
        drop(theirs);
        let mut keys = Keys::default();
        assert!(keys
            .wait(&mut ours, Instant::now() + Duration::from_secs(5), &stop)
            .is_err());
    }
}

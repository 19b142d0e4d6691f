//! Every run serves its feed on a Unix-domain socket in this user's runtime directory (see
//! [`super::dir`]), so screens in other terminals can list it, watch it and stop it (the
//! messages are in [`super::wire`]). The socket is readable and writable by its owner only
//! (0600, in a 0700 directory), and a connection from another user is closed unanswered.
//!
//! The server never makes the control loop wait: each screen has a thread of its own that
//! copies what is new out of the feed (under the feed's lock, a few buckets at a time) and
//! writes it when the screen can take it. A slow screen gets fewer frames; a stuck one only
//! blocks its own thread.

#![allow(unsafe_code)] // libc's getsockopt (SO_PEERCRED: the peer's uid), each call with its SAFETY note

use std::io::Write;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::io::AsRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result};

use super::dir::{self, DirLock};
use super::feed::{lock, Feed, Shared};
use super::wire::{self, Frame, Reply, Request, RunStatus, WireCheckpoint, PROTOCOL};
use crate::experiment::stop::{StopFlag, StopRequest};

/// Buckets copied per hold of the feed's lock while a screen's history is sent.
const CHUNK: u64 = 2048;

/// A run's socket, served until dropped (then removed).
pub struct Server {
    id: String,
    path: PathBuf,
    ino: u64,
    closing: Arc<AtomicBool>,
    /// Connections that still owe their screen the run's end (watchers, stop requests).
    pending: Arc<AtomicUsize>,
    accept: Option<JoinHandle<()>>,
}

/// What each connection's thread shares.
#[derive(Clone)]
struct Ctx {
    id: String,
    feed: Feed,
    stop: StopFlag,
    started_unix_s: f64,
    closing: Arc<AtomicBool>,
    pending: Arc<AtomicUsize>,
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

impl Server {
    /// Serve `feed` (stops through `stop`) on a new socket in the runtime directory.
    pub fn start(feed: &Feed, stop: &StopFlag) -> Result<Server> {
        Server::start_in(&dir::runtime_dir()?, feed, stop)
    }

    /// [`Server::start`] in `dir` (a private directory: see [`dir::runtime_dir`]).
    pub fn start_in(dir: &Path, feed: &Feed, stop: &StopFlag) -> Result<Server> {
        let (id, path, listener) = {
            let _lock = DirLock::take(dir)?;
            let taken: Vec<String> = dir::sweep(dir)?.into_iter().map(|e| e.id).collect();
            let id = (1u64..)
                .map(|n| n.to_string())
                .find(|n| !taken.contains(n))
                .unwrap_or_default();
            let path = dir.join(format!("{id}.sock"));
            // A dead run's socket of that name was swept; one left by a racing sweep is gone.
            let _ = std::fs::remove_file(&path);
            let listener =
                UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
                .with_context(|| format!("making {} private", path.display()))?;
            (id, path, listener)
        };
        let ino = std::fs::metadata(&path)?.ino();
        let closing = Arc::new(AtomicBool::new(false));
        let pending = Arc::new(AtomicUsize::new(0));
        let ctx = Ctx {
            id: id.clone(),
            feed: feed.clone(),
            stop: stop.clone(),
            started_unix_s: SystemTime::now()
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            closing: closing.clone(),
            pending: pending.clone(),
        };
        let accept = std::thread::Builder::new()
            .name("socket".into())
            .spawn(move || accept_loop(listener, ctx))
            .context("starting the socket thread")?;
        Ok(Server {
            id,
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
        // Wake the accepting thread.
        let _ = UnixStream::connect(&self.path);
        if let Some(t) = self.accept.take() {
            let _ = t.join();
        }
        // Only our own socket: never one another run bound under this name since.
        if std::fs::metadata(&self.path).is_ok_and(|m| m.ino() == self.ino) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// The user at the other end of `s`.
fn peer_uid(s: &UnixStream) -> Option<u32> {
    #[cfg(target_os = "linux")]
    {
        let mut cred = libc::ucred {
            pid: 0,
            uid: 0,
            gid: 0,
        };
        let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
        // SAFETY: getsockopt writes at most `len` bytes into `cred`.
        let rc = unsafe {
            libc::getsockopt(
                s.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_PEERCRED,
                (&mut cred as *mut libc::ucred).cast(),
                &mut len,
            )
        };
        (rc == 0).then_some(cred.uid)
    }
    #[cfg(not(target_os = "linux"))]
    {
        let (mut uid, mut gid) = (0, 0);
        // SAFETY: getpeereid writes the two ids.
        let rc = unsafe { libc::getpeereid(s.as_raw_fd(), &mut uid, &mut gid) };
        (rc == 0).then_some(uid)
    }
}

fn accept_loop(listener: UnixListener, ctx: Ctx) {
    let me = dir::uid();
    for conn in listener.incoming() {
        if ctx.closing.load(Ordering::SeqCst) {
            break;
        }
        let Ok(stream) = conn else { continue };
        // Another user is not answered at all (the directory and the socket's mode keep them
        // out already; this holds even if those were loosened).
        if peer_uid(&stream) != Some(me) {
            continue;
        }
        let ctx = ctx.clone();
        let _ = std::thread::Builder::new()
            .name("screen".into())
            .spawn(move || {
                let _ = serve_one(stream, &ctx);
            });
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
    }
}

fn serve_one(mut stream: UnixStream, ctx: &Ctx) -> Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(5)))?;
    let Some(request) = wire::recv::<Request>(&mut stream)? else {
        return Ok(());
    };
    stream.set_read_timeout(None)?;
    match request {
        Request::Status => {
            let st = status(ctx, &lock(&ctx.feed));
            wire::send(&mut stream, &Reply::Status(st))?;
        }
        Request::Stop => {
            let mut owes = Owes::new(&ctx.pending);
            ctx.stop.request(StopRequest::Request);
            wire::send(&mut stream, &Reply::Stopping)?;
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(60) {
                if let Some(reason) = lock(&ctx.feed).ended.clone() {
                    wire::send(&mut stream, &Reply::Stopped(reason.to_string()))?;
                    owes.paid();
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        Request::Watch { fps } => watch(stream, ctx, fps)?,
    }
    Ok(())
}

/// What a watching screen has been sent so far.
#[derive(Default)]
struct Cursor {
    started: bool,
    published: u64,
    checkpoints: usize,
}

/// The buckets from the absolute index `from` on, a chunk per hold of the lock; with the count
/// published after them. (Buckets that age out of the feed meanwhile are skipped.)
fn buckets_since(feed: &Feed, from: Option<u64>) -> (Vec<[wire::F; 11]>, u64) {
    let mut out = Vec::new();
    let mut next = from;
    loop {
        let s = lock(feed);
        let first = s.published - s.buckets.len() as u64;
        let start = next.map_or(first, |n| n.max(first));
        let end = (start + CHUNK).min(s.published);
        out.extend(
            s.buckets
                .range((start - first) as usize..(end - first) as usize)
                .map(<[wire::F; 11]>::from),
        );
        if end == s.published {
            return (out, end);
        }
        next = Some(end);
    }
}

/// The next frame for a screen at `cur`, and the cursor after it.
fn next_frame(feed: &Feed, cur: &mut Cursor) -> Frame {
    let mut frame = Frame::default();
    {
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
    }
    let from = (!frame.reset).then_some(cur.published);
    let (buckets, published) = buckets_since(feed, from);
    frame.buckets = buckets;
    frame.published = published;
    cur.published = published;
    let s = lock(feed);
    frame.checkpoints_before = cur.checkpoints;
    frame.checkpoints = s.checkpoints[cur.checkpoints.min(s.checkpoints.len())..]
        .iter()
        .map(WireCheckpoint::from)
        .collect();
    cur.checkpoints = s.checkpoints.len();
    frame.live = s.live.as_ref().map(Into::into);
    frame.last = s.last.as_ref().map(Into::into);
    frame.ended = s.ended.as_ref().map(|r| r.to_string());
    frame
}

fn watch(mut stream: UnixStream, ctx: &Ctx, fps: f64) -> Result<()> {
    // The screen's own requests while it watches: its stop key.
    let mut reader = stream.try_clone()?;
    let stop = ctx.stop.clone();
    std::thread::Builder::new()
        .name("screen-keys".into())
        .spawn(move || {
            while let Ok(Some(req)) = wire::recv::<Request>(&mut reader) {
                if req == Request::Stop {
                    stop.request(StopRequest::Request);
                }
            }
        })?;
    let fps = if fps.is_finite() {
        fps.clamp(1.0, 60.0)
    } else {
        20.0
    };
    let period = Duration::from_secs_f64(1.0 / fps);
    let mut cur = Cursor::default();
    let mut owes = Owes::new(&ctx.pending);
    loop {
        if ctx.closing.load(Ordering::SeqCst) {
            return Ok(());
        }
        let due = Instant::now() + period;
        let frame = next_frame(&ctx.feed, &mut cur);
        let ended = frame.ended.is_some();
        // Blocks while the screen is slow: it gets the next frame when it can take one.
        wire::send(&mut stream, &Reply::Frame(Box::new(frame)))?;
        if ended {
            owes.paid();
        }
        let now = Instant::now();
        // Nothing changes after the end: a frame a second shows the screen the link is up.
        let due = if ended {
            now + Duration::from_secs(1)
        } else {
            due
        };
        if due > now {
            std::thread::sleep(due - now);
        }
        stream.flush()?;
    }
}

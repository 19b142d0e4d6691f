//! The screens' side of a run's socket: find a run, ask how it is, stop it, or watch it — its
//! frames applied to a [`Feed`] of this process, which the TUI draws exactly as it draws a run
//! of its own.

use std::io::ErrorKind;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};

use super::dir::{self, Entry};
use super::feed::{lock, new_feed, Feed, Shared};
use super::wire::{self, bucket, Frame, Reply, Request, RunStatus};
use crate::experiment::stop::StopReason;

fn connect(path: &Path) -> Result<UnixStream> {
    match dir::probe(path)? {
        dir::Probe::Live(s) => Ok(s),
        dir::Probe::Stale => bail!(
            "{}: the run is no longer there (a stale socket)",
            path.display()
        ),
        dir::Probe::Gone => bail!("{}: no such run (it has ended?)", path.display()),
    }
}

/// What a run that closes a connection unanswered means (it answers its own user only).
fn unanswered(path: &Path) -> anyhow::Error {
    anyhow!(
        "{}: the run closed the connection unanswered (a run answers its own user only)",
        path.display()
    )
}

fn is_reset(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == ErrorKind::ConnectionReset)
    })
}

/// Send `request`, read the answer (None: the run closed the connection).
fn ask(path: &Path, request: &Request) -> Result<(UnixStream, Reply)> {
    let mut s = connect(path)?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    match wire::send(&mut s, request) {
        Ok(()) => {}
        Err(e) if matches!(e.kind(), ErrorKind::BrokenPipe | ErrorKind::ConnectionReset) => {
            return Err(unanswered(path))
        }
        Err(e) => return Err(e).with_context(|| format!("writing to {}", path.display())),
    }
    match wire::recv::<Reply>(&mut s) {
        Ok(Some(reply)) => Ok((s, reply)),
        Ok(None) => Err(unanswered(path)),
        // A run that refuses closes before reading what was sent: the kernel may then
        // answer the read with a reset rather than end-of-file.
        Err(e) if is_reset(&e) => Err(unanswered(path)),
        Err(e) => Err(e.context(format!("reading {}", path.display()))),
    }
}

/// How the run at `path` is.
pub fn status(path: &Path) -> Result<RunStatus> {
    match ask(path, &Request::Status)?.1 {
        Reply::Status(st) => Ok(st),
        other => bail!("{}: unexpected answer {other:?}", path.display()),
    }
}

/// The live runs, each with its status (runs that end meanwhile are left out).
pub fn list() -> Result<Vec<(Entry, RunStatus)>> {
    Ok(dir::live_runs()?
        .into_iter()
        .filter_map(|e| status(&e.path).ok().map(|st| (e, st)))
        .collect())
}

/// The run `run` names — an id from `ppybench ls` or a socket's path — or, without one, the
/// only run, or the one started last. A path must lead to a run that answers.
pub fn find(run: Option<&str>) -> Result<Entry> {
    if let Some(r) = run.filter(|r| r.contains('/')) {
        let path = PathBuf::from(r);
        let st = status(&path)?;
        return Ok(Entry { id: st.id, path });
    }
    let runs = list()?;
    match run {
        Some(id) => runs
            .into_iter()
            .find(|(e, _)| e.id == id)
            .map(|(e, _)| e)
            .ok_or_else(|| anyhow!("no running experiment has id {id} (`ppybench ls` lists them)")),
        None => runs
            .into_iter()
            .max_by(|(_, a), (_, b)| a.started_unix_s.total_cmp(&b.started_unix_s))
            .map(|(e, _)| e)
            .ok_or_else(|| anyhow!("no experiment is running (as this user)")),
    }
}

/// Stop the run at `path` safely and wait up to `wait` for it to end: why it ended, if it said
/// so in time (None: it was asked, and its process went away or took longer).
pub fn stop(path: &Path, wait: Duration) -> Result<Option<String>> {
    let (mut s, reply) = ask(path, &Request::Stop)?;
    match reply {
        Reply::Stopping => {}
        Reply::Stopped(reason) => return Ok(Some(reason)),
        other => bail!("{}: unexpected answer {other:?}", path.display()),
    }
    s.set_read_timeout(Some(wait))?;
    match wire::recv::<Reply>(&mut s) {
        Ok(Some(Reply::Stopped(reason))) => Ok(Some(reason)),
        _ => Ok(None),
    }
}

/// Whether a watched run's link is up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkState {
    Open,
    /// Closed, and why.
    Closed(String),
}

/// A watched run: its id, its process, the link's state, and the way back for a stop.
pub struct Link {
    pub id: String,
    pub pid: u32,
    writer: Mutex<UnixStream>,
    state: Mutex<LinkState>,
}

impl Link {
    /// The link to run `id` of process `pid` over `stream` (its stop requests go there).
    pub fn new(id: String, pid: u32, stream: UnixStream) -> Link {
        Link {
            id,
            pid,
            writer: Mutex::new(stream),
            state: Mutex::new(LinkState::Open),
        }
    }

    pub fn state(&self) -> LinkState {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Mark the link closed, for `why`.
    pub fn close(&self, why: String) {
        *self.state.lock().unwrap_or_else(|p| p.into_inner()) = LinkState::Closed(why);
    }

    /// Ask the run to stop safely (0 V, footer: `stopped by request`).
    pub fn request_stop(&self) -> Result<()> {
        let mut w = self.writer.lock().unwrap_or_else(|p| p.into_inner());
        wire::send(&mut *w, &Request::Stop).context("asking the run to stop")
    }
}

/// Put `frame` into `s`.
fn apply(s: &mut Shared, frame: Frame) {
    if let Some(info) = frame.info {
        s.info = info.into();
    }
    if frame.reset {
        s.buckets.clear();
        s.checkpoints.clear();
    }
    for b in &frame.buckets {
        s.push_bucket(bucket(b));
    }
    s.published = frame.published;
    s.checkpoints.truncate(frame.checkpoints_before);
    s.checkpoints.extend(
        frame
            .checkpoints
            .into_iter()
            .map(crate::experiment::metrics::Checkpoint::from),
    );
    s.live = frame.live.map(Into::into);
    s.last = frame.last.map(Into::into);
    s.ended = frame.ended.as_deref().map(StopReason::parse);
}

/// Watch the run at `path`, at most `fps` frames a second: a feed that follows it, kept up to
/// date by a thread of its own, and the link.
pub fn watch(path: &Path, fps: f64) -> Result<(Feed, Arc<Link>)> {
    let st = status(path)?;
    let mut s = connect(path)?;
    wire::send(&mut s, &Request::Watch { fps }).context("asking to watch")?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    let first = match wire::recv::<Reply>(&mut s)? {
        Some(Reply::Frame(f)) if f.reset && f.info.is_some() => f,
        other => bail!("{}: not a run's first frame: {other:?}", path.display()),
    };
    s.set_read_timeout(None)?;
    let info = first.info.clone().map(Into::into).unwrap();
    let feed = new_feed(info);
    apply(&mut lock(&feed), *first);
    let link = Arc::new(Link::new(st.id, st.pid, s.try_clone()?));
    let (f, l) = (feed.clone(), link.clone());
    std::thread::Builder::new()
        .name("link".into())
        .spawn(move || {
            let why = loop {
                match wire::recv::<Reply>(&mut s) {
                    Ok(Some(Reply::Frame(frame))) => apply(&mut lock(&f), *frame),
                    Ok(Some(_)) => {}
                    Ok(None) => break "the run's process has exited".to_string(),
                    Err(e) => break format!("link lost: {e:#}"),
                }
            };
            l.close(why);
        })?;
    Ok((feed, link))
}

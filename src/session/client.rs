//! The screens' side of a run's socket: find a run (by id, name or socket path), ask how it is,
//! stop it, or watch it — its frames applied to a [`Feed`] of this process, which the TUI draws
//! exactly as it draws a run of its own.
//!
//! A run has [`ANSWER_DEADLINE`] to answer a status request, all of it (connecting, the request,
//! the whole answer): one that does not — its process stopped (SIGSTOP, Ctrl-Z) or hung — is
//! listed as not answering, with its pid and what to do, never taken for absent. A path that
//! is not a run's socket, or a socket that answers with something else, is said to be not a
//! ppybench run (a [`BadInput`](crate::outcome::BadInput) error: exit 2).

use std::io::{ErrorKind, Read};
use std::os::unix::fs::FileTypeExt;
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};

use super::dir::{self, Entry, RunCard};
use super::feed::{lock, new_feed, Feed, Shared};
use super::wire::{self, bucket, Frame, NotOurs, Reply, Request, RunStatus};
use crate::experiment::stop::StopReason;
use crate::outcome::bad_input;

/// How long a run has to answer a status request, from the connection to the answer's last
/// byte.
pub const ANSWER_DEADLINE: Duration = Duration::from_millis(750);

/// Runs asked at once by [`list`] (so one that does not answer costs one deadline, not one
/// each).
pub const ASK_AT_ONCE: usize = 16;

/// A run that did not answer in time: what is known of it without its answer.
#[derive(Debug, Clone)]
pub struct Silence {
    /// Its process: from the socket (the process listening on it) or its card.
    pub pid: Option<u32>,
    /// Whether that process is stopped (SIGSTOP, Ctrl-Z): it cannot answer until continued.
    pub stopped: bool,
    pub card: Option<RunCard>,
}

impl Silence {
    fn of(pid: Option<u32>, card: Option<RunCard>) -> Silence {
        let pid = pid.or(card.as_ref().map(|c| c.pid));
        Silence {
            pid,
            stopped: pid.is_some_and(process_stopped),
            card,
        }
    }

    /// What `ls` shows in the run's progress column.
    pub fn state(&self) -> &'static str {
        if self.stopped {
            "not answering (stopped)"
        } else {
            "not answering"
        }
    }

    /// Why run `id` does not answer, and what to do about it.
    pub fn explain(&self, id: &str) -> String {
        let deadline = ANSWER_DEADLINE.as_secs_f64();
        match self.pid {
            Some(pid) if self.stopped => format!(
                "run {id} (pid {pid}) is not answering: its process is stopped (SIGSTOP, or \
                 Ctrl-Z in its terminal). `kill -CONT {pid}` lets it go on, and then `ppybench \
                 stop {id}` stops it safely; `kill -TERM {pid}; kill -CONT {pid}` stops it \
                 safely at once"
            ),
            Some(pid) => format!(
                "run {id} (pid {pid}) is not answering within {deadline} s (a hung process, or \
                 one starved of CPU?): try again; `kill -TERM {pid}` asks it to stop safely (0 V, \
                 the log's footer) if its loop still runs"
            ),
            None => format!("run {id} is not answering within {deadline} s: try again"),
        }
    }
}

/// Whether process `pid` is stopped (its state in /proc is T or t).
fn process_stopped(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // pid (comm) STATE …: comm may hold spaces and parentheses, so the state follows the last ')'.
    stat.rsplit_once(')')
        .and_then(|(_, rest)| rest.split_whitespace().next())
        .is_some_and(|state| state == "T" || state == "t")
}

/// How a run answered.
#[derive(Debug, Clone)]
pub enum Seen {
    Answering(RunStatus),
    /// Its socket is there and a process listens on it, but it did not answer in time.
    NotAnswering(Silence),
}

/// A run of the runtime directory, and how it answered.
#[derive(Debug, Clone)]
pub struct Listed {
    pub entry: Entry,
    pub seen: Seen,
}

impl Listed {
    /// Its name: from its answer, or else its card.
    pub fn name(&self) -> Option<&str> {
        match &self.seen {
            Seen::Answering(st) => st.name.as_deref(),
            Seen::NotAnswering(_) => self.entry.card.as_ref().and_then(|c| c.name.as_deref()),
        }
    }
}

/// A stream whose reads share one deadline.
struct By<'a> {
    stream: &'a UnixStream,
    deadline: Instant,
}

impl Read for By<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let left = self.deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(ErrorKind::TimedOut.into());
        }
        self.stream.set_read_timeout(Some(left))?;
        let mut stream = self.stream;
        stream.read(buf)
    }
}

/// What asking a run came to.
enum Answer {
    Reply(UnixStream, Box<Reply>),
    /// Connected (or its queue full), but no whole answer in time; the listening process.
    Silent(Option<u32>),
}

fn is_kind(e: &anyhow::Error, kinds: &[ErrorKind]) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| kinds.contains(&io.kind()))
    })
}

/// What a run that closes a connection unanswered means (it answers its own user only).
fn unanswered(path: &Path) -> anyhow::Error {
    anyhow!(
        "{}: the run closed the connection unanswered (a run answers its own user only)",
        path.display()
    )
}

fn not_a_run(path: &Path, why: &dyn std::fmt::Display) -> anyhow::Error {
    bad_input(format!("{} is not a ppybench run: {why}", path.display()))
}

/// Send `request` to the run at `path` and read its first answer, all within `deadline`.
fn ask(path: &Path, request: &Request, deadline: Duration) -> Result<Answer> {
    let by = Instant::now() + deadline;
    let s = match dir::probe(path)? {
        dir::Probe::Live(s) => s,
        dir::Probe::Full => return Ok(Answer::Silent(None)),
        dir::Probe::Stale => bail!(
            "{}: the run is no longer there (a stale socket)",
            path.display()
        ),
        dir::Probe::Gone => bail!("{}: no such run (it has ended?)", path.display()),
    };
    let peer = dir::peer(&s);
    let pid = peer.pid;
    // A run closes unanswered only on another user; a socket of this user's that does so is
    // something else (a web server's, a test's), whatever the kernel's timing shows of it.
    let ours = peer.uid == Some(dir::uid());
    let unanswered = |path: &Path| {
        if ours {
            not_a_run(path, &"it closed the connection without a run's answer")
        } else {
            unanswered(path)
        }
    };
    s.set_write_timeout(Some(deadline))?;
    match wire::send(&mut &s, request) {
        Ok(()) => {}
        Err(e) if matches!(e.kind(), ErrorKind::BrokenPipe | ErrorKind::ConnectionReset) => {
            return Err(unanswered(path))
        }
        Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
            return Ok(Answer::Silent(pid))
        }
        Err(e) => return Err(e).with_context(|| format!("writing to {}", path.display())),
    }
    let got = wire::recv::<Reply>(&mut By {
        stream: &s,
        deadline: by,
    });
    match got {
        Ok(Some(reply)) => Ok(Answer::Reply(s, Box::new(reply))),
        Ok(None) => Err(unanswered(path)),
        Err(e) if e.chain().any(|c| c.is::<NotOurs>()) => Err(not_a_run(path, &e)),
        Err(e) if is_kind(&e, &[ErrorKind::WouldBlock, ErrorKind::TimedOut]) => {
            Ok(Answer::Silent(pid))
        }
        // A run that refuses closes before reading what was sent: the kernel may then
        // answer the read with a reset rather than end-of-file.
        Err(e) if is_kind(&e, &[ErrorKind::ConnectionReset]) => Err(unanswered(path)),
        Err(e) => Err(e.context(format!("reading {}", path.display()))),
    }
}

/// How the run at `path` is (its card, if known, for a run that does not answer).
fn look(path: &Path, card: Option<RunCard>) -> Result<Seen> {
    match ask(path, &Request::Status, ANSWER_DEADLINE)? {
        Answer::Reply(_, reply) => match *reply {
            Reply::Status(st) => Ok(Seen::Answering(st)),
            other => Err(not_a_run(path, &format!("it answered {other:?}"))),
        },
        Answer::Silent(pid) => Ok(Seen::NotAnswering(Silence::of(pid, card))),
    }
}

/// How the run at `path` is, if it answers.
pub fn status(path: &Path) -> Result<RunStatus> {
    match look(path, None)? {
        Seen::Answering(st) => Ok(st),
        // The message begins "run PATH": the path once.
        Seen::NotAnswering(silence) => bail!("{}", silence.explain(&path.display().to_string())),
    }
}

/// This user's live runs, each as it answered; runs that end meanwhile are left out. They are
/// asked [`ASK_AT_ONCE`] at a time.
pub fn list() -> Result<Vec<Listed>> {
    Ok(survey()?.0)
}

/// [`list`], and what was said of each socket that answered as no run of ours does (another
/// program's, or a ppybench of another protocol): `ls` warns of them rather than hide them.
pub fn survey() -> Result<(Vec<Listed>, Vec<String>)> {
    let entries = dir::live_runs()?;
    let (mut out, mut strangers) = (Vec::with_capacity(entries.len()), Vec::new());
    // A link among the sockets (made by hand) is no run: said, not listed twice or hidden.
    for link in dir::linked_sockets(&dir::runtime_dir()?) {
        let to = std::fs::read_link(&link).map_or_else(|_| "?".into(), |t| t.display().to_string());
        strangers.push(format!(
            "{} is not a ppybench run: it is a symbolic link (to {to}), not a run's socket",
            link.display()
        ));
    }
    for chunk in entries.chunks(ASK_AT_ONCE) {
        std::thread::scope(|scope| {
            let asked: Vec<_> = chunk
                .iter()
                .map(|e| scope.spawn(move || look(&e.path, e.card.clone())))
                .collect();
            for (entry, seen) in chunk.iter().zip(asked) {
                match seen.join() {
                    Ok(Ok(seen)) => out.push(Listed {
                        entry: entry.clone(),
                        seen,
                    }),
                    Ok(Err(e)) if crate::outcome::is_bad_input(&e) => {
                        strangers.push(format!("{e:#}"));
                    }
                    _ => {}
                }
            }
        });
    }
    Ok((out, strangers))
}

/// Why `--name` could not be claimed.
#[derive(Debug)]
pub enum NameTaken {
    /// A live run has it: its id, and its pid from its card.
    By { id: String, pid: Option<u32> },
    /// A run holds it that has no card yet: one starting at this moment.
    Starting,
}

/// Claim `name` for a run about to start, held while the returned claim is. The outer error is
/// a runtime directory that cannot be used (then nothing can take the name from this run
/// either: it will have no socket).
pub fn claim_name(name: &str) -> Result<std::result::Result<dir::NameClaim, NameTaken>> {
    let dir = dir::runtime_dir()?;
    let _lock = dir::DirLock::take(&dir)?;
    let live = dir::sweep(&dir)?;
    // A run of a version before the claims has the name on its card only.
    if let Some(e) = live
        .into_iter()
        .find(|e| e.card.as_ref().and_then(|c| c.name.as_deref()) == Some(name))
    {
        return Ok(Err(NameTaken::By {
            pid: e.card.map(|c| c.pid),
            id: e.id,
        }));
    }
    Ok(dir::claim_name(&dir, name)?.ok_or(NameTaken::Starting))
}

/// A run found to act on, and how it answered.
#[derive(Debug, Clone)]
pub struct Found {
    pub entry: Entry,
    pub status: RunStatus,
}

/// The run `run` names — an id or a name from `ppybench ls`, or a socket's path — or, without
/// one, the only run, or the one started last. It must answer: one that does not is an error
/// that says why and what to do.
pub fn find(run: Option<&str>) -> Result<Found> {
    if let Some(r) = run.filter(|r| r.contains('/')) {
        return find_path(Path::new(r));
    }
    // What no run can be called (empty, a space, a control character) is a mistyped argument,
    // not a run that has ended.
    if let Some(key) = run.filter(|k| !k.chars().all(|c| c.is_ascii_digit()) || k.is_empty()) {
        if let Err(why) = dir::check_name(key) {
            return Err(bad_input(format!(
                "RUN {why}: give an id or a name that `ppybench ls` lists"
            )));
        }
    }
    let runs = list()?;
    let chosen = match run {
        Some(key) => {
            let by_id: Vec<&Listed> = runs.iter().filter(|l| l.entry.id == key).collect();
            let by_name: Vec<&Listed> = runs.iter().filter(|l| l.name() == Some(key)).collect();
            match (by_id.first(), by_name.as_slice()) {
                (Some(l), _) => (*l).clone(),
                (None, [l]) => (*l).clone(),
                (None, []) if key.chars().all(|c| c.is_ascii_digit()) => {
                    bail!("no running experiment has id {key} (`ppybench ls` lists them)")
                }
                (None, []) => {
                    bail!("no running experiment is named {key:?} (`ppybench ls` lists them)")
                }
                (None, several) => {
                    let ids: Vec<&str> = several.iter().map(|l| l.entry.id.as_str()).collect();
                    bail!(
                        "{} running experiments are named {key:?} (ids {}): give the id",
                        several.len(),
                        ids.join(", ")
                    )
                }
            }
        }
        None => {
            let latest = runs
                .iter()
                .filter_map(|l| match &l.seen {
                    Seen::Answering(st) => Some((l, st.started_unix_s)),
                    Seen::NotAnswering(_) => None,
                })
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(l, _)| l.clone());
            match (latest, runs.first()) {
                (Some(l), _) => l,
                (None, Some(l)) => l.clone(),
                (None, None) => bail!("no experiment is running (as this user)"),
            }
        }
    };
    match chosen.seen {
        Seen::Answering(status) => Ok(Found {
            entry: chosen.entry,
            status,
        }),
        Seen::NotAnswering(silence) => bail!("{}", silence.explain(&chosen.entry.id)),
    }
}

/// The run whose socket is at `path`: it must be a socket, and a run must answer on it.
fn find_path(path: &Path) -> Result<Found> {
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == ErrorKind::NotFound => {
            bail!("{}: no such run (it has ended?)", path.display())
        }
        Err(e) => return Err(e).with_context(|| format!("{}", path.display())),
    };
    let kind = meta.file_type();
    if !kind.is_socket() {
        let what = if kind.is_dir() {
            "a directory"
        } else if kind.is_file() {
            "a regular file"
        } else if kind.is_fifo() {
            "a FIFO"
        } else {
            "a device or other special file"
        };
        return Err(not_a_run(
            path,
            &format!("it is {what}, not a run's socket (`ppybench ls` lists the runs)"),
        ));
    }
    match look(path, None)? {
        Seen::Answering(status) => Ok(Found {
            entry: Entry {
                id: status.id.clone(),
                path: path.to_path_buf(),
                card: None,
            },
            status,
        }),
        Seen::NotAnswering(silence) => bail!(
            "{} (or it is not a ppybench run's socket)",
            silence.explain(&path.display().to_string())
        ),
    }
}

/// Stop the run at `path` safely and wait up to `wait` for it to end: why it ended, if it said
/// so in time (None: it was asked, and its process went away or took longer).
pub fn stop(path: &Path, wait: Duration) -> Result<Option<String>> {
    let (s, reply) = match ask(path, &Request::Stop, ANSWER_DEADLINE)? {
        Answer::Reply(s, reply) => (s, *reply),
        Answer::Silent(pid) => bail!(
            "{}",
            Silence::of(pid, None).explain(&path.display().to_string())
        ),
    };
    match reply {
        Reply::Stopping => {}
        Reply::Stopped(reason) => return Ok(Some(reason)),
        other => bail!("{}: unexpected answer {other:?}", path.display()),
    }
    s.set_read_timeout(Some(wait))?;
    match wire::recv::<Reply>(&mut &s) {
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
    let mut s = match dir::probe(path)? {
        dir::Probe::Live(s) => s,
        _ => bail!("{}: the run has ended", path.display()),
    };
    wire::send(&mut s, &Request::Watch { fps }).context("asking to watch")?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    let first = match wire::recv::<Reply>(&mut s)? {
        Some(Reply::Frame(f)) if f.reset && f.info.is_some() => f,
        Some(Reply::Busy(why)) => bail!("{why}"),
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

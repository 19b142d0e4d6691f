//! Where runs put their sockets: `$XDG_RUNTIME_DIR/ppybench/`, or, without a runtime
//! directory, `ppybench-<uid>` in the temporary directory. Either is a directory of this user's
//! alone (0700, owned by them, not a symbolic link), checked every time it is used, so no other
//! user can reach a socket in it, nor put one there.
//!
//! A run's socket is `<id>.sock`, beside it its card `<id>.run` (a [`RunCard`]: what it is,
//! which process, started when and from which terminal — what `ls` shows of a run that does not
//! answer). Ids are never taken twice while the directory exists: the next one is kept in
//! `next-id`, so `ppybench stop 2` cannot reach a run that started after run 2 ended. Picking
//! the id and clearing the sockets of runs that died without removing theirs (a SIGKILL, a
//! power cut) happen under a lock on `lock` in the same directory, so two runs starting
//! together never take one id and a run just binding its socket is never taken for a dead one.
//!
//! A run may also have a name (`--name`, checked by [`check_name`]), which `ls` shows and
//! `attach` and `stop` take in place of the id. A run holds its name as a flock on
//! `<name>.name` ([`claim_name`]) from before it opens anything until it ends.

#![allow(unsafe_code)] // libc's getuid, flock, socket, connect and getsockopt, each call with its SAFETY note

use std::fs::{DirBuilder, File, OpenOptions};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::os::unix::io::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};

/// This process's user id.
pub fn uid() -> u32 {
    // SAFETY: getuid cannot fail and has no preconditions.
    unsafe { libc::getuid() }
}

/// The directory of this user's run sockets, created if need be and checked to be theirs
/// alone.
pub fn runtime_dir() -> Result<PathBuf> {
    let base = std::env::var_os("XDG_RUNTIME_DIR")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute() && p.is_dir());
    let dir = match base {
        Some(base) => base.join("ppybench"),
        None => std::env::temp_dir().join(format!("ppybench-{}", uid())),
    };
    match DirBuilder::new().mode(0o700).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e).with_context(|| format!("creating {}", dir.display())),
    }
    check_private(&dir)?;
    Ok(dir)
}

/// `dir` must be a real directory owned by this user; one of theirs that others could enter is
/// made private again.
fn check_private(dir: &Path) -> Result<()> {
    let meta = std::fs::symlink_metadata(dir).with_context(|| format!("{}", dir.display()))?;
    if !meta.file_type().is_dir() {
        bail!(
            "{} is not a directory: refusing to keep run sockets there",
            dir.display()
        );
    }
    if meta.uid() != uid() {
        bail!(
            "{} belongs to another user (uid {}): refusing to keep run sockets there",
            dir.display(),
            meta.uid()
        );
    }
    if meta.mode() & 0o077 != 0 {
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
            .with_context(|| format!("making {} private", dir.display()))?;
    }
    Ok(())
}

/// The lock on a runtime directory, held while ids are picked and dead sockets cleared.
pub struct DirLock {
    _file: File,
}

impl DirLock {
    /// How long a run or `ls` waits for another process's hold on the lock (held for
    /// milliseconds to pick an id; longer only by a process stopped with Ctrl-Z or hung).
    pub const PATIENCE: Duration = Duration::from_secs(5);

    /// The lock, waited for at most [`DirLock::PATIENCE`]: a lock held longer, or a `lock`
    /// that is not a regular file (a FIFO would block `open` for ever), is an error naming it,
    /// never a wait that no signal ends.
    pub fn take(dir: &Path) -> Result<DirLock> {
        let path = dir.join("lock");
        let file = open_lock_file(&path)?;
        let deadline = Instant::now() + Self::PATIENCE;
        while !try_flock(&file, &path)? {
            if Instant::now() >= deadline {
                bail!(
                    "{} has been held by another process for over {} s: a ppybench stopped \
                     with Ctrl-Z (`fg` it) or hung?",
                    path.display(),
                    Self::PATIENCE.as_secs()
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(DirLock { _file: file })
    }
}

/// `path` opened (made if need be) to be flocked: a regular file only, never through a link,
/// and never a wait (a FIFO would block `open` for ever).
fn open_lock_file(path: &Path) -> Result<File> {
    let not_a_file = || {
        anyhow!(
            "{} is not a regular file: remove it (ppybench makes it again)",
            path.display()
        )
    };
    if std::fs::symlink_metadata(path).is_ok_and(|m| !m.is_file()) {
        return Err(not_a_file());
    }
    let file = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .mode(0o600)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOFOLLOW)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    if !file.metadata().is_ok_and(|m| m.is_file()) {
        return Err(not_a_file());
    }
    Ok(file)
}

/// Take `file`'s exclusive flock if nobody holds it: whether it was taken.
fn try_flock(file: &File, path: &Path) -> Result<bool> {
    // SAFETY: flock on a descriptor the caller owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let err = std::io::Error::last_os_error();
    if err.kind() == ErrorKind::WouldBlock {
        return Ok(false);
    }
    Err(err).with_context(|| format!("locking {}", path.display()))
}

/// A run's hold on its `--name`: a flock on `<name>.name` in the runtime directory, taken before
/// the run opens anything and kept while it runs. The kernel lets go of it when the process
/// ends, however it ends, so a dead run never keeps a name; and two runs starting at once with
/// one name cannot both get it, as they could when a name was only read from the live runs'
/// cards (a card is written once the log is open).
#[derive(Debug)]
pub struct NameClaim {
    _file: File,
}

fn claim_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.name"))
}

/// Claim `name` in `dir` (the caller holds its lock, so that [`sweep`]'s removal of claims
/// nobody holds cannot race it): `None` when a live process holds it.
pub fn claim_name(dir: &Path, name: &str) -> Result<Option<NameClaim>> {
    let path = claim_path(dir, name);
    let file = open_lock_file(&path)?;
    Ok(try_flock(&file, &path)?.then_some(NameClaim { _file: file }))
}

/// The most characters a run's name has.
pub const NAME_MAX_CHARS: usize = 32;

/// `--name`: 1 to [`NAME_MAX_CHARS`] printable characters, no space and no `/` (a name is one
/// word in `ls`, and a `/` would make it a socket's path to `stop`), not only digits (that is
/// an id).
pub fn check_name(text: &str) -> std::result::Result<String, String> {
    let shown = format!("{text:?}");
    let n = text.chars().count();
    let why = if text.is_empty() {
        "it is empty".to_string()
    } else if n > NAME_MAX_CHARS {
        format!("{n} characters, more than {NAME_MAX_CHARS}")
    } else if text.contains('/') {
        "a '/' is not allowed (that makes it a socket's path to `stop` and `attach`)".to_string()
    } else if let Some(c) = text.chars().find(|c| c.is_control()) {
        format!("{c:?} is not printable")
    } else if text.chars().any(char::is_whitespace) {
        "a space is not allowed (a name is one word in `ppybench ls`)".to_string()
    } else if text.chars().all(|c| c.is_ascii_digit()) {
        "only digits is an id's form, not a name's".to_string()
    } else {
        return Ok(text.to_string());
    };
    Err(format!("{shown} is not a run's name: {why}"))
}

/// What a run writes beside its socket when it starts: what it is and where it came from, for
/// `ls` and `stop` to show even when it does not answer.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunCard {
    pub pid: u32,
    #[serde(default)]
    pub name: Option<String>,
    pub profile: String,
    pub controller: String,
    pub plant: String,
    pub log: Option<String>,
    /// Plant time planned, s.
    pub total_s: f64,
    /// When the run started, s since the Unix epoch.
    pub started_unix_s: f64,
    /// The terminal it was started from, if any.
    #[serde(default)]
    pub tty: Option<String>,
}

/// The largest card read back, bytes (one is a few hundred).
const MAX_CARD: u64 = 16 << 10;

fn card_path(dir: &Path, id: &str) -> PathBuf {
    dir.join(format!("{id}.run"))
}

/// Write run `id`'s card (the caller holds the directory's lock).
pub fn write_card(dir: &Path, id: &str, card: &RunCard) -> Result<()> {
    let path = card_path(dir, id);
    let text = serde_json::to_vec(card)?;
    // Never through a link, never waiting on a FIFO that has the name.
    let mut file = OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOFOLLOW)
        .open(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    file.write_all(&text)
        .with_context(|| format!("writing {}", path.display()))
}

/// Run `id`'s card, if it has a readable one.
pub fn read_card(dir: &Path, id: &str) -> Option<RunCard> {
    serde_json::from_slice(&read_small(&card_path(dir, id), MAX_CARD)?).ok()
}

/// The first `limit` bytes of the regular file at `path`; None for anything else (a FIFO, which
/// a plain open would wait on for ever, a device, a link) or a file that does not read.
fn read_small(path: &Path, limit: u64) -> Option<Vec<u8>> {
    let file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOFOLLOW)
        .open(path)
        .ok()?;
    if !file.metadata().is_ok_and(|m| m.is_file()) {
        return None;
    }
    let mut text = Vec::new();
    file.take(limit).read_to_end(&mut text).ok()?;
    Some(text)
}

/// Remove run `id`'s card.
pub fn remove_card(dir: &Path, id: &str) {
    let _ = std::fs::remove_file(card_path(dir, id));
}

/// The id for a new run in `dir` (the caller holds its lock): the one after every id ever
/// handed out there, never one taken before (the counter in `next-id`, or, if that is missing
/// or unreadable, one more than any id in use).
pub fn next_id(dir: &Path) -> Result<u64> {
    let counter = dir.join("next-id");
    let kept = read_small(&counter, 64)
        .and_then(|t| String::from_utf8(t).ok())
        .and_then(|t| t.trim().parse::<u64>().ok())
        .unwrap_or(1);
    let in_use = entries(dir)?
        .iter()
        .filter_map(|e| e.id.parse::<u64>().ok())
        .max()
        .map_or(1, |n| n.saturating_add(1));
    let id = kept.max(in_use).max(1);
    // Written aside, then renamed: a crash never leaves a cut counter.
    let fresh = dir.join("next-id.new");
    OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOFOLLOW)
        .open(&fresh)
        .and_then(|mut f| writeln!(f, "{}", id.saturating_add(1)))
        .with_context(|| format!("writing {}", fresh.display()))?;
    std::fs::rename(&fresh, &counter).with_context(|| format!("writing {}", counter.display()))?;
    Ok(id)
}

/// A run's socket in a runtime directory.
#[derive(Debug, Clone)]
pub struct Entry {
    pub id: String,
    pub path: PathBuf,
    /// Its card, when it has one (a run of an older version has none).
    pub card: Option<RunCard>,
}

/// The `*.sock` names in `dir` that are symbolic links: no run's (its socket is its own file),
/// passed over by [`entries`], and for `ls` to warn of.
pub fn linked_sockets(dir: &Path) -> Vec<PathBuf> {
    let Ok(read) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut links: Vec<PathBuf> = read
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_symlink()))
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "sock"))
        .collect();
    links.sort();
    links
}

/// The sockets in `dir`, by id.
pub fn entries(dir: &Path) -> Result<Vec<Entry>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let e = e?;
        // A run's socket is its own file: a link to one (made by hand) would list its run twice.
        if e.file_type().is_ok_and(|t| t.is_symlink()) {
            continue;
        }
        let path = e.path();
        let Some(id) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix(".sock"))
        else {
            continue;
        };
        out.push(Entry {
            id: id.to_string(),
            card: read_card(dir, id),
            path: path.clone(),
        });
    }
    out.sort_by_key(|e| (e.id.parse::<u64>().unwrap_or(u64::MAX), e.id.clone()));
    Ok(out)
}

/// What connecting to a socket found.
pub enum Probe {
    /// Something listens and took the connection (a run, if the socket is one of ours).
    Live(UnixStream),
    /// Something listens but its queue of connections is full: a process that does not accept
    /// (stopped, or hung).
    Full,
    /// Nobody listens: the socket of a run that died.
    Stale,
    /// The socket went away meanwhile (its run ended).
    Gone,
}

/// Connect to `path` without ever waiting (a full queue is [`Probe::Full`], not a wait), and say
/// what is there; any other failure (not allowed, say) is an error.
pub fn probe(path: &Path) -> Result<Probe> {
    match connect_now(path) {
        Ok(s) => Ok(Probe::Live(s)),
        Err(e) if e.kind() == ErrorKind::WouldBlock => Ok(Probe::Full),
        Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(Probe::Stale),
        Err(e) if e.kind() == ErrorKind::NotFound => Ok(Probe::Gone),
        Err(e) => Err(e).with_context(|| format!("connecting to {}", path.display())),
    }
}

/// A non-blocking connect to the Unix socket at `path` (a full backlog is `WouldBlock` at once,
/// where `UnixStream::connect` would wait for room), the stream then made blocking again.
fn connect_now(path: &Path) -> std::io::Result<UnixStream> {
    use std::os::unix::ffi::OsStrExt;
    let bytes = path.as_os_str().as_bytes();
    // SAFETY: an all-zero sockaddr_un is a valid (empty) address.
    let mut addr: libc::sockaddr_un = unsafe { std::mem::zeroed() };
    if bytes.len() >= addr.sun_path.len() || bytes.contains(&0) {
        return Err(std::io::Error::new(
            ErrorKind::InvalidInput,
            format!(
                "a socket's path is at most {} bytes, without NUL",
                addr.sun_path.len() - 1
            ),
        ));
    }
    addr.sun_family = libc::AF_UNIX as libc::sa_family_t;
    for (dst, src) in addr.sun_path.iter_mut().zip(bytes) {
        *dst = *src as libc::c_char;
    }
    // SAFETY: socket has no preconditions; the descriptor is owned at once.
    let fd = unsafe {
        libc::socket(
            libc::AF_UNIX,
            libc::SOCK_STREAM | libc::SOCK_CLOEXEC | libc::SOCK_NONBLOCK,
            0,
        )
    };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: fd is a fresh descriptor nothing else owns.
    let fd = unsafe { OwnedFd::from_raw_fd(fd) };
    let len = std::mem::size_of::<libc::sa_family_t>() + bytes.len() + 1;
    // SAFETY: addr is a valid sockaddr_un of at least `len` bytes.
    let rc = unsafe {
        libc::connect(
            fd.as_raw_fd(),
            (&addr as *const libc::sockaddr_un).cast(),
            len as libc::socklen_t,
        )
    };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    let stream = UnixStream::from(fd);
    stream.set_nonblocking(false)?;
    Ok(stream)
}

/// The process at the other end of a Unix stream: for an accepted connection the client, for
/// a connected one the process that listens.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Peer {
    pub pid: Option<u32>,
    pub uid: Option<u32>,
}

/// Who is at the other end of `s`.
pub fn peer(s: &UnixStream) -> Peer {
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
        if rc != 0 {
            return Peer::default();
        }
        Peer {
            pid: u32::try_from(cred.pid).ok().filter(|p| *p > 0),
            uid: Some(cred.uid),
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let (mut uid, mut gid) = (0, 0);
        // SAFETY: getpeereid writes the two ids.
        let rc = unsafe { libc::getpeereid(s.as_raw_fd(), &mut uid, &mut gid) };
        Peer {
            pid: None,
            uid: (rc == 0).then_some(uid),
        }
    }
}

/// Remove the sockets (and cards) of dead runs from `dir` (the caller holds its lock); the
/// live ones — those that took the connection, and those that listen without taking it.
pub fn sweep(dir: &Path) -> Result<Vec<Entry>> {
    let mut live = Vec::new();
    for e in entries(dir)? {
        match probe(&e.path) {
            Ok(Probe::Live(_) | Probe::Full) => live.push(e),
            // Only a socket is a dead run's: anything else with the name is not ours to
            // remove (nor a run to list).
            Ok(Probe::Stale) if !is_socket(&e.path) => {}
            Ok(Probe::Stale) => {
                let _ = std::fs::remove_file(&e.path);
                remove_card(dir, &e.id);
            }
            Ok(Probe::Gone) => {}
            // Not ours to judge (cannot be, in a private directory): left alone.
            Err(_) => live.push(e),
        }
    }
    // Cards whose socket is gone (a run that died while starting), and the name claims no
    // process holds (that of a run that ended).
    if let Ok(read) = std::fs::read_dir(dir) {
        for f in read.flatten() {
            let file_name = f.file_name();
            let Some(file_name) = file_name.to_str() else {
                continue;
            };
            if let Some(id) = file_name.strip_suffix(".run") {
                if !dir.join(format!("{id}.sock")).exists() {
                    remove_card(dir, id);
                }
            } else if let Some(name) = file_name.strip_suffix(".name") {
                let path = claim_path(dir, name);
                // Only a regular file nobody holds, removed while this holds its flock.
                let unheld = open_lock_file(&path)
                    .ok()
                    .filter(|f| try_flock(f, &path).unwrap_or(false));
                if unheld.is_some() {
                    let _ = std::fs::remove_file(&path);
                }
            }
        }
    }
    Ok(live)
}

/// Whether `path` is a Unix socket itself (not a link to one).
fn is_socket(path: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_socket())
}

/// The sockets of the live runs in this user's runtime directory, the dead ones cleared.
pub fn live_runs() -> Result<Vec<Entry>> {
    let dir = runtime_dir()?;
    let _lock = DirLock::take(&dir)?;
    sweep(&dir)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scratch::Scratch;

    /// A lock held by another open file (a stopped or hung process) is waited for a few
    /// seconds, then an error naming it; a `lock` that is a FIFO is refused at once (opening
    /// one blocked for ever, deaf to signals). Once let go, the lock is taken.
    #[test]
    fn the_directory_lock_is_never_waited_for_without_end() {
        let dir = Scratch::new("dir-lock-patience");
        let held = DirLock::take(&dir).unwrap();
        let t0 = Instant::now();
        let err = format!("{:#}", DirLock::take(&dir).err().unwrap());
        let waited = t0.elapsed();
        assert!(err.contains("has been held by another process"), "{err}");
        assert!(
            waited >= DirLock::PATIENCE && waited < DirLock::PATIENCE * 3,
            "{waited:?}"
        );
        drop(held);
        drop(DirLock::take(&dir).unwrap());
        let fifo = dir.join("lock");
        std::fs::remove_file(&fifo).unwrap();
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a NUL-terminated path of our own.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let t0 = Instant::now();
        let err = format!("{:#}", DirLock::take(&dir).err().unwrap());
        assert!(err.contains("is not a regular file"), "{err}");
        assert!(t0.elapsed() < Duration::from_secs(1));
    }

    #[test]
    fn a_name_is_one_short_printable_word_that_is_no_id() {
        for good in ["anna", "bench-2", "ü-test", "n".repeat(32).as_str(), "2b"] {
            assert_eq!(check_name(good).as_deref(), Ok(good));
        }
        for (bad, why) in [
            ("", "empty"),
            ("a/b", "'/'"),
            ("tab\there", "printable"),
            ("two words", "space"),
            ("42", "digits"),
            (&"n".repeat(33), "33 characters"),
        ] {
            let err = check_name(bad).unwrap_err();
            assert!(err.contains(why), "{bad:?}: {err}");
        }
    }

    /// One claim holds a name at a time, until it is dropped; the sweep removes the file of a
    /// claim nobody holds, never a held one, nor a file that is not a regular one.
    #[test]
    fn a_name_is_held_by_one_claim_until_it_is_let_go() {
        let dir = Scratch::new("claims");
        let anna = claim_name(&dir, "anna").unwrap().expect("a free name");
        assert!(claim_name(&dir, "anna").unwrap().is_none());
        drop(
            claim_name(&dir, "bert")
                .unwrap()
                .expect("another free name"),
        );
        sweep(&dir).unwrap();
        assert!(dir.join("anna.name").exists(), "a held claim was removed");
        assert!(!dir.join("bert.name").exists(), "a claim let go was kept");
        drop(anna);
        assert!(claim_name(&dir, "anna").unwrap().is_some());
        let fifo = std::ffi::CString::new(dir.join("fifo.name").to_str().unwrap()).unwrap();
        // SAFETY: mkfifo reads the NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o600) }, 0);
        let err = format!("{:#}", claim_name(&dir, "fifo").unwrap_err());
        assert!(err.contains("is not a regular file"), "{err}");
        sweep(&dir).unwrap();
        assert!(std::fs::symlink_metadata(dir.join("fifo.name")).is_ok());
        assert!(!dir.join("anna.name").exists());
    }

    #[test]
    fn ids_go_on_from_the_counter_and_past_any_in_use() {
        let dir = Scratch::new("ids");
        assert_eq!(next_id(&dir).unwrap(), 1);
        assert_eq!(next_id(&dir).unwrap(), 2);
        // A socket of a run with a higher id (one of a version without the counter).
        drop(std::os::unix::net::UnixListener::bind(dir.join("7.sock")).unwrap());
        assert_eq!(next_id(&dir).unwrap(), 8);
        // A counter gone or spoiled: still past the ids in use, never back to 1.
        std::fs::write(dir.join("next-id"), "garbage").unwrap();
        assert_eq!(next_id(&dir).unwrap(), 8);
        std::fs::remove_file(dir.join("next-id")).unwrap();
        assert_eq!(next_id(&dir).unwrap(), 8);
        assert_eq!(next_id(&dir).unwrap(), 9);
    }

    /// A FIFO where the counter or a card should be is passed over at once: opening one to
    /// read waited for a writer for ever, deaf to SIGTERM (a run and `ls` hung; an audit).
    #[test]
    fn a_fifo_for_the_counter_or_a_card_is_never_waited_on() {
        let dir = Scratch::new("fifos");
        for name in ["next-id", "5.run"] {
            let c = std::ffi::CString::new(dir.join(name).to_str().unwrap()).unwrap();
            // SAFETY: mkfifo reads the NUL-terminated path.
            assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        }
        let t0 = Instant::now();
        assert!(read_card(&dir, "5").is_none());
        assert_eq!(next_id(&dir).unwrap(), 1);
        assert!(t0.elapsed() < Duration::from_secs(1));
        // The counter was written anew over the FIFO.
        assert_eq!(next_id(&dir).unwrap(), 2);
    }

    #[test]
    fn the_sweep_removes_dead_sockets_only() {
        let dir = Scratch::new("sweep");
        // A dead run: its socket (nobody listens) and its card.
        drop(std::os::unix::net::UnixListener::bind(dir.join("1.sock")).unwrap());
        std::fs::write(dir.join("1.run"), "card").unwrap();
        // Files that only have the name: a regular file, a FIFO, a link to a dead socket.
        std::fs::write(dir.join("2.sock"), "not a socket").unwrap();
        let fifo = std::ffi::CString::new(dir.join("3.sock").to_str().unwrap()).unwrap();
        // SAFETY: mkfifo reads the NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o600) }, 0);
        drop(std::os::unix::net::UnixListener::bind(dir.join("dead")).unwrap());
        std::os::unix::fs::symlink(dir.join("dead"), dir.join("4.sock")).unwrap();
        let live = sweep(&dir).unwrap();
        assert!(
            live.is_empty(),
            "{:?}",
            live.iter().map(|e| &e.id).collect::<Vec<_>>()
        );
        assert!(!dir.join("1.sock").exists() && !dir.join("1.run").exists());
        for kept in ["2.sock", "3.sock", "4.sock", "dead"] {
            assert!(
                std::fs::symlink_metadata(dir.join(kept)).is_ok(),
                "{kept} was removed"
            );
        }
    }

    /// A link to a live run's socket is not a second run: `ls` listed the run twice (an audit).
    #[test]
    fn a_link_to_a_live_socket_is_not_another_run() {
        let dir = Scratch::new("linked");
        let _listener = std::os::unix::net::UnixListener::bind(dir.join("1.sock")).unwrap();
        std::os::unix::fs::symlink(dir.join("1.sock"), dir.join("7.sock")).unwrap();
        std::os::unix::fs::symlink("1.sock", dir.join("x.sock")).unwrap();
        let live = sweep(&dir).unwrap();
        assert_eq!(
            live.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(),
            ["1"]
        );
        assert!(std::fs::symlink_metadata(dir.join("7.sock")).is_ok());
        assert_eq!(
            linked_sockets(&dir),
            [dir.join("7.sock"), dir.join("x.sock")]
        );
    }

    #[test]
    fn a_full_queue_is_said_at_once_not_waited_for() {
        let dir = Scratch::new("full");
        let path = dir.join("1.sock");
        // A listener that never accepts: its queue (of two) fills, then a connect would wait
        // for ever.
        let listener = std::os::unix::net::UnixListener::bind(&path).unwrap();
        // SAFETY: listen again on a listening socket this test owns only sets its backlog.
        assert_eq!(unsafe { libc::listen(listener.as_raw_fd(), 2) }, 0);
        let mut held = Vec::new();
        let t0 = std::time::Instant::now();
        let full = loop {
            match probe(&path).unwrap() {
                Probe::Live(s) => held.push(s),
                Probe::Full => break true,
                _ => break false,
            }
            assert!(held.len() < 100, "no end to the queue");
        };
        assert!(full, "not found full");
        assert!(t0.elapsed() < std::time::Duration::from_secs(10));
        // The listener's pid, from the connected end.
        assert_eq!(peer(&held[0]).pid, Some(std::process::id()));
        drop(held);
    }
}

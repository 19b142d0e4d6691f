//! Where runs put their sockets: `$XDG_RUNTIME_DIR/ppybench/`, or, without a runtime
//! directory, `ppybench-<uid>` in the temporary directory. Either is a directory of this user's
//! alone (0700, owned by them, not a symbolic link), checked every time it is used, so no other
//! user can reach a socket in it, nor put one there.
//!
//! A run's socket is `<id>.sock`, the id the smallest number no live run uses. Picking it and
//! clearing the sockets of runs that died without removing theirs (a SIGKILL, a power cut)
//! happen under a lock on `lock` in the same directory, so two runs starting together never
//! take one id and a run just binding its socket is never taken for a dead one.

#![allow(unsafe_code)] // libc's getuid and flock, each call with its SAFETY note

use std::fs::{DirBuilder, File, OpenOptions};
use std::io::ErrorKind;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::os::unix::io::AsRawFd;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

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
    pub fn take(dir: &Path) -> Result<DirLock> {
        let path = dir.join("lock");
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .mode(0o600)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) } != 0 {
            return Err(std::io::Error::last_os_error())
                .with_context(|| format!("locking {}", path.display()));
        }
        Ok(DirLock { _file: file })
    }
}

/// A run's socket in a runtime directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    pub id: String,
    pub path: PathBuf,
}

/// The sockets in `dir`, by id.
pub fn entries(dir: &Path) -> Result<Vec<Entry>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = e?.path();
        let Some(id) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix(".sock"))
        else {
            continue;
        };
        out.push(Entry {
            id: id.to_string(),
            path: path.clone(),
        });
    }
    out.sort_by_key(|e| (e.id.parse::<u64>().unwrap_or(u64::MAX), e.id.clone()));
    Ok(out)
}

/// What connecting to a socket found.
pub enum Probe {
    /// A run answers.
    Live(UnixStream),
    /// Nobody listens: the socket of a run that died.
    Stale,
    /// The socket went away meanwhile (its run ended).
    Gone,
}

/// Connect to `path` and say what is there; any other failure (not allowed, say) is an error.
pub fn probe(path: &Path) -> Result<Probe> {
    match UnixStream::connect(path) {
        Ok(s) => Ok(Probe::Live(s)),
        Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(Probe::Stale),
        Err(e) if e.kind() == ErrorKind::NotFound => Ok(Probe::Gone),
        Err(e) => Err(e).with_context(|| format!("connecting to {}", path.display())),
    }
}

/// Remove the sockets of dead runs from `dir` (the caller holds its lock); the live ones.
pub fn sweep(dir: &Path) -> Result<Vec<Entry>> {
    let mut live = Vec::new();
    for e in entries(dir)? {
        match probe(&e.path) {
            Ok(Probe::Live(_)) => live.push(e),
            Ok(Probe::Stale) => {
                let _ = std::fs::remove_file(&e.path);
            }
            Ok(Probe::Gone) => {}
            // Not ours to judge (cannot be, in a private directory): left alone.
            Err(_) => live.push(e),
        }
    }
    Ok(live)
}

/// The sockets of the live runs in this user's runtime directory, the dead ones cleared.
pub fn live_runs() -> Result<Vec<Entry>> {
    let dir = runtime_dir()?;
    let _lock = DirLock::take(&dir)?;
    sweep(&dir)
}

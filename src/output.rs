//! The one output layer: every file ppybench writes goes through here, so every command keeps
//! the same promises.
//!
//! - An existing target that is not a regular file (a directory, FIFO, socket or device) is
//!   refused, naming the option and what is there; a symbolic link is refused too (give the file
//!   it points to): the same in every command. Nothing here ever blocks in `open` (a FIFO is
//!   refused before it is opened, and the open itself is non-blocking, so one made in between
//!   fails instead of waiting for a reader).
//! - A regular file is replaced only where the caller says it may be: [`check_kind`] holds the
//!   rule of each [`Kind`] of file (`--force` for data and θ files; a summary over a summary and
//!   a figure over a figure without it). Commands check every output this way before anything
//!   runs (`commands::outputs`, which also refuses a file the command reads or writes twice);
//!   the opens here enforce the file-type rules again, so a target that changed in between is
//!   still never a FIFO, a device or a link.
//! - Whole-file outputs (summaries, sweep files, θ files, Bode and ratio data, exports, figures)
//!   are written to a temporary file beside the target, synced, and renamed over it when
//!   complete ([`WholeFile`]): a crash, a signal or a full disk leaves the old file or the new
//!   one, never a partial or an empty file. A temporary is removed when its writer is dropped
//!   unfinished, by [`remove_temporaries`] on a signal's way out, and, if the process was
//!   killed, by the next writer of the same target once its owner is gone.
//! - Every error names the file (and the option, where an option named it): the writer of a
//!   whole file ([`Contents`]) puts the name into every I/O error it returns, so a library
//!   writing through it (Parquet, zstd, serde) reports the file too.
//!
//! The log is the exception to the whole-file rule: it is the record of a live experiment and
//! is streamed ([`open_stream`]), with its own footer guarantees (`experiment::log`).

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result};

use crate::control::identify::THETA_FILE_MARK;
use crate::outcome::input::bad_input;

pub use crate::config::printable;

/// What stands at a path, in words for an error.
fn what_is_there(meta: &std::fs::Metadata) -> &'static str {
    let t = meta.file_type();
    if t.is_symlink() {
        "a symbolic link"
    } else if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO (named pipe)"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else {
        "not a regular file"
    }
}

/// Ok if `path` may be written: nothing there, or a regular file and `replace` (the caller's
/// decision: `--force`, or a file of a kind the command owns). Otherwise a bad-input error
/// (exit 2) naming `option`, the path and what is there.
pub fn check_target(option: &str, path: &Path, replace: bool) -> Result<()> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return may_create_in(option, path, path.parent())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
            return Err(bad_input(not_a_directory(option, path)))
        }
        Err(e) => {
            return Err(bad_input(format!(
                "{option} {}: cannot look at it: {e}",
                path.display()
            )))
        }
    };
    if meta.file_type().is_file() {
        if replace {
            // Replaced by a rename from a temporary beside it (or truncated, a log).
            return may_create_in(option, path, path.parent());
        }
        return Err(bad_input(format!(
            "{option} {} exists and is a file: pass --force to replace it, or choose another \
             name",
            path.display()
        )));
    }
    let hint = if meta.file_type().is_symlink() {
        "give the file it points to, or another name"
    } else {
        "choose a file name"
    };
    Err(bad_input(format!(
        "{option} {} exists and is {}: ppybench writes only regular files; {hint}",
        path.display(),
        what_is_there(&meta)
    )))
}

/// Ok if this user may create files in `dir` (None or empty: the working directory), or where
/// it is missing (it is created) in the nearest of its ancestors that exists: else a bad-input
/// error naming `option` and `path`. A summary, a θ file or a figure in a directory without
/// write permission (or on a read-only file system) failed after the work was done, a 4-h
/// run's summary with it (an audit).
#[allow(unsafe_code)] // access(2): may this user write and search there
fn may_create_in(option: &str, path: &Path, dir: Option<&Path>) -> Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let dir = dir
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let Some(existing) = dir
        .ancestors()
        .map(|a| {
            if a.as_os_str().is_empty() {
                Path::new(".")
            } else {
                a
            }
        })
        .find(|a| std::fs::symlink_metadata(a).is_ok())
    else {
        return Ok(());
    };
    let Ok(c) = std::ffi::CString::new(existing.as_os_str().as_bytes()) else {
        return Ok(());
    };
    // SAFETY: access reads the NUL-terminated path and touches nothing else.
    if unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } == 0 {
        return Ok(());
    }
    let e = std::io::Error::last_os_error();
    // Only a refusal is the user's to mend; anything else is left to the write itself.
    if !matches!(
        e.raw_os_error(),
        Some(libc::EACCES | libc::EPERM | libc::EROFS)
    ) {
        return Ok(());
    }
    Err(bad_input(format!(
        "{option} {}: cannot create files in {}: {e}",
        path.display(),
        existing.display()
    )))
}

/// For a path under something that is not a directory (`--out FILE/x.svg`): which of its
/// directories is not one.
fn not_a_directory(option: &str, path: &Path) -> String {
    let found = path.ancestors().skip(1).find_map(|a| {
        let meta = std::fs::metadata(a).ok().filter(|m| !m.is_dir())?;
        Some((a, meta))
    });
    match found {
        Some((a, meta)) => format!(
            "{option} {}: {} is {}, not a directory: give a directory (it is created if \
             missing)",
            path.display(),
            a.display(),
            if meta.is_file() {
                "a file"
            } else {
                what_is_there(&meta)
            }
        ),
        None => format!(
            "{option} {}: a part of the path is not a directory",
            path.display()
        ),
    }
}

/// Ok if `dir` may hold a command's outputs (named by `option` in errors): nothing there (it is
/// created when the first file is written), or a directory (a link to one counts). A file or
/// anything else at that name is a bad-input error saying what is there, checked before
/// anything runs instead of failing at the first write with "File exists".
pub fn check_dir(option: &str, dir: &Path) -> Result<()> {
    let meta = match std::fs::metadata(dir) {
        Ok(m) => m,
        // A symbolic link to nothing: creating the directory would fail with "File exists".
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return match std::fs::read_link(dir) {
                Ok(to) => Err(bad_input(format!(
                    "{option} {} is a symbolic link to {}, which does not exist: make that \
                     directory, or give another",
                    dir.display(),
                    to.display()
                ))),
                Err(_) => may_create_in(option, dir, Some(dir)),
            }
        }
        Err(e) => {
            return Err(bad_input(format!(
                "{option} {}: cannot look at it: {e}",
                dir.display()
            )))
        }
    };
    if meta.is_dir() {
        return may_create_in(option, dir, Some(dir));
    }
    let what = if meta.is_file() {
        "a file"
    } else {
        what_is_there(&meta)
    };
    Err(bad_input(format!(
        "{option} {} exists and is {what}, not a directory: give a directory (it is created if \
         missing)",
        dir.display()
    )))
}

/// What an output is, for whether an existing file of that name may be replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A log (an experiment's, an open loop's): an existing file is replaced only with
    /// `--force`.
    Log,
    /// Data computed from a run (an export, Bode or ratio data): as [`Kind::Log`] here, and
    /// never over a ppybench log, plain or compressed, even with `--force` — which
    /// `commands::outputs::check` adds, as telling a log takes the log module (`model --bode
    /// run.csv.zst --force` replaced an experiment's log with a Bode table; an audit).
    Data,
    /// A summary JSON: an existing summary may be replaced (CI rewrites them), anything else
    /// not, even with `--force`.
    Json,
    /// A θ file: an existing one `identify` wrote is replaced only with `--force` (fixed-mf
    /// runs and their logs name it, like a log it is a record), anything else never.
    Theta,
    /// A figure (`.svg`, `.png`): an existing figure of the same format may be replaced (a
    /// report is drawn again into its directory), anything else not.
    Figure,
}

/// Ok if `path` may be written as an output of `kind` (named by `option` in errors): nothing
/// there, or a regular file the kind's rule lets go (see [`Kind`]). Otherwise a bad-input error
/// (exit 2) naming the option and the file.
pub fn check_kind(option: &str, path: &Path, kind: Kind, force: bool) -> Result<()> {
    // The file-type rules first: only a regular file, never through a link.
    check_target(option, path, true)?;
    if std::fs::symlink_metadata(path).is_err() {
        return Ok(());
    }
    let head = head_of(path);
    let name = path.display();
    let refusal = match kind {
        Kind::Log | Kind::Data if force => return Ok(()),
        Kind::Log | Kind::Data => {
            format!("{option} {name} exists: pass --force to overwrite it, or choose another file")
        }
        Kind::Json if is_json_text(&head) => return Ok(()),
        Kind::Json => {
            format!("{option} {name} exists and is not a summary JSON: choose another file")
        }
        Kind::Theta if !head.starts_with(THETA_FILE_MARK.as_bytes()) => format!(
            "{option} {name} exists and is not a θ file written by ppybench identify: choose \
             another file"
        ),
        Kind::Theta if force => return Ok(()),
        Kind::Theta => format!(
            "{option} {name} exists (a θ file): pass --force to replace it, or choose another \
             file"
        ),
        Kind::Figure if is_figure_of(path, &head) => return Ok(()),
        Kind::Figure => format!(
            "{option} {name} exists and is not a figure ppybench draws: choose another \
             directory"
        ),
    };
    Err(bad_input(refusal))
}

/// The first bytes of a regular file (what tells a summary, a θ file or a figure from the rest),
/// read without following a link or waiting on a FIFO; empty if it cannot be read.
fn head_of(path: &Path) -> Vec<u8> {
    use std::io::Read;
    let mut head = vec![0u8; 64];
    let file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK)
        .open(path);
    let n = match file {
        Ok(f) if f.metadata().is_ok_and(|m| m.is_file()) => {
            let mut f = f;
            f.read(&mut head).unwrap_or(0)
        }
        _ => 0,
    };
    head.truncate(n);
    head
}

/// Empty, or starting with `{`: what a summary written earlier looks like.
fn is_json_text(head: &[u8]) -> bool {
    head.iter()
        .find(|b| !b.is_ascii_whitespace())
        .is_none_or(|&b| b == b'{')
}

/// An SVG or PNG as its name says (what `report` and `model --plot` draw).
fn is_figure_of(path: &Path, head: &[u8]) -> bool {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("png") => head.starts_with(b"\x89PNG\r\n\x1a\n"),
        Some("svg") => head.starts_with(b"<svg") || head.starts_with(b"<?xml"),
        _ => false,
    }
}

/// Create the directory a target goes in, if it has one that is missing.
fn make_parent(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create directory {}", dir.display()))?;
    }
    Ok(())
}

/// Open a streamed output (a log) for writing, after [`check_target`]: created or truncated,
/// never through a symbolic link, never blocking (a FIFO that appears between the check and
/// the open makes the open fail), and checked to be a regular file once open.
#[allow(unsafe_code)] // fcntl to clear O_NONBLOCK once the file is known to be regular
pub fn open_stream(option: &str, path: &Path, replace: bool) -> Result<File> {
    check_target(option, path, replace)?;
    make_parent(path)?;
    let file = OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK)
        .open(path)
        .with_context(|| format!("{option}: cannot create {}", path.display()))?;
    let meta = file
        .metadata()
        .with_context(|| format!("{option}: cannot look at {}", path.display()))?;
    if !meta.is_file() {
        return Err(bad_input(format!(
            "{option} {} is {}: ppybench writes only regular files",
            path.display(),
            what_is_there(&meta)
        )));
    }
    use std::os::unix::io::AsRawFd;
    let fd = file.as_raw_fd();
    // SAFETY: fcntl on a descriptor this function owns; F_GETFL/F_SETFL touch only its flags.
    let cleared = unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        flags >= 0 && libc::fcntl(fd, libc::F_SETFL, flags & !libc::O_NONBLOCK) == 0
    };
    if !cleared {
        return Err(std::io::Error::last_os_error())
            .with_context(|| format!("{option}: cannot set up {}", path.display()));
    }
    Ok(file)
}

/// Temporaries not yet renamed into place or removed: what [`remove_temporaries`] clears.
static LIVE: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn live() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    LIVE.lock().unwrap_or_else(|p| p.into_inner())
}

/// Remove every temporary this process still has: for a signal's way out of a command that
/// does not unwind to its writers' drops.
pub fn remove_temporaries() {
    for path in live().drain(..) {
        let _ = std::fs::remove_file(path);
    }
}

/// `dir/.NAME.partial-PID`: beside the target, so the rename is atomic; hidden, and named for
/// its owner so that a later writer can tell a dead process's leftover from a live one's.
fn temporary_for(dest: &Path) -> PathBuf {
    dest.with_file_name(format!(
        ".{}.partial-{}",
        file_name(dest),
        std::process::id()
    ))
}

fn file_name(dest: &Path) -> String {
    dest.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into())
}

/// Remove `.NAME.partial-PID` files beside `dest` whose process is gone (a writer killed with
/// SIGKILL, which no handler sees).
fn clear_dead_temporaries(dest: &Path) {
    let dir = match dest.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(d) => d.to_path_buf(),
        None => PathBuf::from("."),
    };
    let prefix = format!(".{}.partial-", file_name(dest));
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(|p| p.parse::<i32>().ok())
        else {
            continue;
        };
        if pid > 0 && !process_exists(pid) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

#[allow(unsafe_code)] // kill(pid, 0): does the process exist
fn process_exists(pid: i32) -> bool {
    // SAFETY: signal 0 sends nothing; it only asks whether `pid` exists.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// A whole-file output being written: a temporary beside the target, moved into place by
/// [`WholeFile::commit`]. Dropped without a commit (an error, a signal), the temporary is
/// removed and the target is as it was.
pub struct WholeFile {
    dest: PathBuf,
    tmp: PathBuf,
    replace: bool,
    out: Option<Contents>,
}

/// The contents of a [`WholeFile`]: buffered, and every I/O error it returns names the target
/// (`--out: cannot write run.parquet: No space left on device`).
pub struct Contents {
    out: BufWriter<File>,
    /// `OPTION: cannot write PATH`, the start of every error.
    what: String,
}

impl Contents {
    fn named(&self, e: std::io::Error) -> std::io::Error {
        std::io::Error::new(e.kind(), format!("{}: {e}", self.what))
    }
}

impl Write for Contents {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.out.write(buf).map_err(|e| self.named(e))
    }

    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.out.write_all(buf).map_err(|e| self.named(e))
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush().map_err(|e| self.named(e))
    }
}

impl WholeFile {
    /// Start writing `dest` (named by `option` in errors), after [`check_target`] with
    /// `replace`. Without `replace` the commit never replaces a file either: one that appeared
    /// meanwhile makes it fail, and it stays as it is.
    pub fn create(option: &str, dest: &Path, replace: bool) -> Result<WholeFile> {
        check_target(option, dest, replace)?;
        make_parent(dest)?;
        clear_dead_temporaries(dest);
        let tmp = temporary_for(dest);
        let _ = std::fs::remove_file(&tmp);
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&tmp)
            .with_context(|| {
                format!(
                    "{option}: cannot create a temporary file beside {}",
                    dest.display()
                )
            })?;
        live().push(tmp.clone());
        Ok(WholeFile {
            dest: dest.to_path_buf(),
            tmp,
            replace,
            out: Some(Contents {
                out: BufWriter::new(file),
                what: format!("{option}: cannot write {}", dest.display()),
            }),
        })
    }

    /// Where to write the contents.
    pub fn writer(&mut self) -> &mut Contents {
        self.out
            .as_mut()
            .expect("a WholeFile writes until committed")
    }

    /// The target this writes.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// The temporary being written (for a library that wants a path rather than a writer).
    pub fn temporary(&self) -> &Path {
        &self.tmp
    }

    /// Flush, sync and move the temporary into place: renamed over the target, or (without
    /// `replace`) linked to its name, which fails rather than replace a file that appeared.
    pub fn commit(mut self) -> Result<()> {
        let Contents { out, what } = self.out.take().expect("committed once");
        let placed = (|| -> std::io::Result<()> {
            let file = out.into_inner().map_err(|e| e.into_error())?;
            file.sync_all()?;
            drop(file);
            if self.replace {
                std::fs::rename(&self.tmp, &self.dest)
            } else {
                std::fs::hard_link(&self.tmp, &self.dest)?;
                std::fs::remove_file(&self.tmp)
            }
        })();
        live().retain(|p| p != &self.tmp);
        if let Err(e) = placed {
            let _ = std::fs::remove_file(&self.tmp);
            return Err(e).context(what);
        }
        // The rename is durable once the directory is synced (best effort: not every
        // filesystem lets a directory be opened for that).
        if let Some(dir) = self.dest.parent().filter(|d| !d.as_os_str().is_empty()) {
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }
}

impl Drop for WholeFile {
    fn drop(&mut self) {
        if self.out.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
            live().retain(|p| p != &self.tmp);
        }
    }
}

/// Write `bytes` as the whole of `dest` (see [`WholeFile`]).
pub fn write_whole(option: &str, dest: &Path, replace: bool, bytes: &[u8]) -> Result<()> {
    let mut f = WholeFile::create(option, dest, replace)?;
    f.writer().write_all(bytes)?;
    f.commit()
}

/// Free bytes for an unprivileged writer on the filesystem that will hold `path`: that of its
/// nearest existing ancestor (the default `logs/` is made when the log opens).
#[allow(unsafe_code)] // libc's statvfs
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let existing = dir
        .ancestors()
        .find(|d| d.exists())
        .unwrap_or(Path::new("."));
    let c = std::ffi::CString::new(existing.as_os_str().as_bytes()).ok()?;
    let mut st = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: a NUL-terminated path and a statvfs buffer statvfs fills when it returns 0.
    let rc = unsafe { libc::statvfs(c.as_ptr(), st.as_mut_ptr()) };
    if rc != 0 {
        return None;
    }
    // SAFETY: statvfs returned 0, so it filled the buffer.
    let st = unsafe { st.assume_init() };
    Some(st.f_bavail.saturating_mul(st.f_frsize))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scratch::Scratch;

    fn scratch(name: &str) -> Scratch {
        Scratch::new(&format!("output-{name}"))
    }

    #[test]
    fn only_regular_files_are_replaced_and_only_when_allowed() {
        let dir = scratch("targets");
        let file = dir.join("a.json");
        std::fs::write(&file, "{}").unwrap();
        assert!(check_target("--out", &dir.join("new"), false).is_ok());
        let e = check_target("--out", &file, false).unwrap_err().to_string();
        assert!(
            e.contains("--out") && e.contains("exists and is a file"),
            "{e}"
        );
        assert!(check_target("--out", &file, true).is_ok());
        let e = check_target("--out", &dir, true).unwrap_err().to_string();
        assert!(e.contains("is a directory"), "{e}");
        let link = dir.join("link");
        std::os::unix::fs::symlink(&file, &link).unwrap();
        let e = check_target("--out", &link, true).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        let e = check_target("--out", Path::new("/dev/null"), true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("is a device"), "{e}");
        // Under a file, as if it were a directory: the file is named.
        let e = check_target("--out", &file.join("deeper/x.svg"), true)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("{} is a file, not a directory", file.display())),
            "{e}"
        );
    }

    #[test]
    fn an_output_directory_is_a_directory_or_nothing() {
        let dir = scratch("dirs");
        let file = dir.join("f");
        std::fs::write(&file, "x").unwrap();
        assert!(check_dir("--out", &dir).is_ok());
        assert!(check_dir("--out", &dir.join("new/deeper")).is_ok());
        let e = check_dir("--out", &file).unwrap_err().to_string();
        assert!(
            e.contains("--out") && e.contains("exists and is a file, not a directory"),
            "{e}"
        );
        let e = check_dir("--out", Path::new("/dev/null"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("is a device"), "{e}");
        let e = check_dir("--out", &file.join("below"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot look at it"), "{e}");
        // A link to a directory counts as one; a link to nothing is said to be one.
        std::os::unix::fs::symlink(&dir, dir.join("to-dir")).unwrap();
        assert!(check_dir("--out", &dir.join("to-dir")).is_ok());
        std::os::unix::fs::symlink(dir.join("nowhere"), dir.join("dangling")).unwrap();
        let e = check_dir("--out", &dir.join("dangling"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nowhere, which does not exist"), "{e}");
    }

    #[test]
    fn a_whole_file_is_the_old_one_or_the_new_one() {
        let dir = scratch("whole");
        let dest = dir.join("s.json");
        std::fs::write(&dest, "old").unwrap();
        {
            let mut f = WholeFile::create("--summary", &dest, true).unwrap();
            f.writer().write_all(b"half").unwrap();
            // Dropped unfinished: the old file stays and the temporary goes.
        }
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "old");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        write_whole("--summary", &dest, true, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "new");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        // A dead writer's leftover is cleared by the next writer.
        let stale = dir.join(".s.json.partial-999999999");
        std::fs::write(&stale, "x").unwrap();
        write_whole("--summary", &dest, true, b"newer").unwrap();
        assert!(!stale.exists());
    }

    #[test]
    fn each_kind_replaces_only_its_own_files() {
        let dir = scratch("kinds");
        let (data, json, theta, svg, png) = (
            dir.join("a.csv"),
            dir.join("s.json"),
            dir.join("th.toml"),
            dir.join("f.svg"),
            dir.join("f.png"),
        );
        std::fs::write(&data, "t_s\n").unwrap();
        std::fs::write(&json, " {\"a\": 1}").unwrap();
        std::fs::write(&theta, format!("{THETA_FILE_MARK}: …\na1 = 1\n")).unwrap();
        std::fs::write(&svg, "<svg>").unwrap();
        std::fs::write(&png, b"\x89PNG\r\n\x1a\n....").unwrap();
        let ok = |path: &Path, kind, force| check_kind("--x", path, kind, force).is_ok();
        let err = |path: &Path, kind, force| {
            check_kind("--x", path, kind, force)
                .unwrap_err()
                .to_string()
        };
        // Data: only with --force.
        assert!(err(&data, Kind::Log, false).contains("pass --force"));
        assert!(ok(&data, Kind::Log, true));
        assert!(ok(&data, Kind::Data, true));
        // A summary over a summary, never over anything else.
        assert!(ok(&json, Kind::Json, false));
        assert!(err(&data, Kind::Json, true).contains("not a summary JSON"));
        // A θ file over a θ file with --force; anything else never.
        assert!(err(&theta, Kind::Theta, false).contains("pass --force"));
        assert!(ok(&theta, Kind::Theta, true));
        assert!(err(&json, Kind::Theta, true).contains("not a θ file"));
        // A figure over a figure of its format.
        assert!(ok(&svg, Kind::Figure, false) && ok(&png, Kind::Figure, false));
        let fake = dir.join("g.png");
        std::fs::write(&fake, "<svg>").unwrap();
        assert!(err(&fake, Kind::Figure, false).contains("not a figure"));
        // Nothing there: every kind may write it; a link: none, even with --force.
        assert!(ok(&dir.join("new"), Kind::Theta, false));
        let link = dir.join("link.json");
        std::os::unix::fs::symlink(&json, &link).unwrap();
        assert!(err(&link, Kind::Json, true).contains("symbolic link"));
    }

    #[test]
    fn a_new_file_is_never_replaced_by_its_commit() {
        let dir = scratch("new");
        let dest = dir.join("copy.toml");
        let mut f = WholeFile::create("--copy", &dest, false).unwrap();
        f.writer().write_all(b"mine").unwrap();
        // Someone else's file appears before the commit: it stays, the commit fails.
        std::fs::write(&dest, "theirs").unwrap();
        let e = format!("{:#}", f.commit().unwrap_err());
        assert!(
            e.contains("--copy: cannot write") && e.contains("copy.toml"),
            "{e}"
        );
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "theirs");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        std::fs::remove_file(&dest).unwrap();
        write_whole("--copy", &dest, false, b"mine").unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "mine");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    }

    #[test]
    fn write_errors_name_the_file() {
        let dir = scratch("named");
        let dest = dir.join("out.parquet");
        let f = WholeFile::create("--out", &dest, false).unwrap();
        let c = f.out.as_ref().unwrap();
        let e = c.named(std::io::Error::from_raw_os_error(libc::ENOSPC));
        assert_eq!(e.kind(), std::io::ErrorKind::StorageFull);
        let text = e.to_string();
        assert!(
            text.starts_with(&format!("--out: cannot write {}: ", dest.display()))
                && text.contains("No space left"),
            "{text}"
        );
        drop(f);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
    }

    #[test]
    fn a_fifo_is_refused_without_blocking() {
        let dir = scratch("fifo");
        let fifo = dir.join("f.csv");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        assert!(made.is_ok_and(|s| s.success()), "mkfifo");
        let e = open_stream("--log", &fifo, true).unwrap_err().to_string();
        assert!(e.contains("FIFO"), "{e}");
        let e = WholeFile::create("--out", &fifo, true)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("FIFO"), "{e}");
    }
}

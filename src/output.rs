//! The one output layer: every file ppybench writes goes through here, so every command keeps
//! the same promises.
//!
//! - An existing target that is not a regular file (a directory, FIFO, socket or device) is
//!   refused, naming the option and what is there; a symbolic link is refused too (give the file
//!   it points to): the same in every command. Nothing here ever blocks in `open` (a FIFO is
//!   refused before it is opened, and the open itself is non-blocking, so one made in between
//!   fails instead of waiting for a reader).
//! - A regular file is replaced only where the caller says it may be (`--force`, or a kind of
//!   file the command owns, such as a summary over a summary).
//! - Whole-file outputs (summaries, sweep files, θ files, Bode and ratio data, exports, figures)
//!   are written to a temporary file beside the target, synced, and renamed over it when
//!   complete ([`WholeFile`]): a crash, a signal or a full disk leaves the old file or the new
//!   one, never a partial or an empty file. A temporary is removed when its writer is dropped
//!   unfinished, by [`remove_temporaries`] on a signal's way out, and, if the process was
//!   killed, by the next writer of the same target once its owner is gone.
//! - Every error names the file (and the option, where an option named it).
//!
//! The log is the exception to the whole-file rule: it is the record of a live experiment and
//! is streamed ([`open_stream`]), with its own footer guarantees (`experiment::log`).

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result};

use crate::outcome::bad_input;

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
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => {
            return Err(bad_input(format!(
                "{option} {}: cannot look at it: {e}",
                path.display()
            )))
        }
    };
    if meta.file_type().is_file() {
        if replace {
            return Ok(());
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

/// A whole-file output being written: a temporary beside the target, renamed over it by
/// [`WholeFile::commit`]. Dropped without a commit (an error, a signal), the temporary is
/// removed and the target is as it was.
pub struct WholeFile {
    option: String,
    dest: PathBuf,
    tmp: PathBuf,
    out: Option<BufWriter<File>>,
}

impl WholeFile {
    /// Start writing `dest` (named by `option` in errors), after [`check_target`] with
    /// `replace`.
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
            option: option.to_string(),
            dest: dest.to_path_buf(),
            tmp,
            out: Some(BufWriter::new(file)),
        })
    }

    /// Where to write the contents.
    pub fn writer(&mut self) -> &mut BufWriter<File> {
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

    /// Flush, sync and rename the temporary over the target.
    pub fn commit(mut self) -> Result<()> {
        let out = self.out.take().expect("committed once");
        let what = || format!("{}: cannot write {}", self.option, self.dest.display());
        let file = out
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(what)?;
        file.sync_all().with_context(what)?;
        drop(file);
        std::fs::rename(&self.tmp, &self.dest).with_context(what)?;
        live().retain(|p| p != &self.tmp);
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
    f.writer()
        .write_all(bytes)
        .with_context(|| format!("{option}: cannot write {}", dest.display()))?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("ppybench-output-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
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
        let _ = std::fs::remove_dir_all(&dir);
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
        let _ = std::fs::remove_dir_all(&dir);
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
        let _ = std::fs::remove_dir_all(&dir);
    }
}

//! What a command may write over: never a file it reads (the profile, a θ file, the log being
//! replayed), never one of its own outputs twice, and each output only as the output layer's
//! rules for its kind allow (`crate::output::check_kind`: only regular files, never through a
//! symbolic link; data and θ files replaced only with `--force`, a summary only over a summary).
//! Checked before anything runs, so a clash costs nothing (a mistyped `--log` once truncated an
//! 11 MB log; `--log X --summary X` replaced a log with JSON; `replay L --summary L` destroyed
//! the log it was reading; `--log FIFO --force` blocked for ever).

use std::path::{Path, PathBuf};

pub use crate::output::Kind;

/// One file a command is about to write, and how precious an existing one is.
pub struct Output<'a> {
    /// The option that names it, for the error (`--log`).
    pub option: &'a str,
    pub path: &'a Path,
    pub kind: Kind,
}

/// The same file for two names of it: an existing file is its device and inode (a hard link,
/// a symbolic link or `..` in the path reach the same), a new one its absolute path with a
/// canonical parent.
#[derive(PartialEq)]
enum Identity {
    File { dev: u64, ino: u64 },
    New(PathBuf),
}

fn identity(path: &Path) -> Identity {
    use std::os::unix::fs::MetadataExt;
    if let Ok(m) = std::fs::metadata(path) {
        return Identity::File {
            dev: m.dev(),
            ino: m.ino(),
        };
    }
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    Identity::New(match (abs.parent(), abs.file_name()) {
        (Some(dir), Some(name)) => dir
            .canonicalize()
            .map(|d| d.join(name))
            .unwrap_or(abs.clone()),
        _ => abs,
    })
}

/// Ok, or what clashes and how to fix it.
pub fn check(inputs: &[(&str, &Path)], outputs: &[Output], force: bool) -> Result<(), String> {
    for (i, out) in outputs.iter().enumerate() {
        let id = identity(out.path);
        for (what, input) in inputs {
            if identity(input) == id {
                return Err(format!(
                    "{} {} is the {what} this command reads: choose another file",
                    out.option,
                    out.path.display()
                ));
            }
        }
        for other in &outputs[..i] {
            if identity(other.path) == id {
                return Err(format!(
                    "{} and {} name the same file {}: choose two files",
                    other.option,
                    out.option,
                    out.path.display()
                ));
            }
        }
        crate::output::check_kind(out.option, out.path, out.kind, force)
            .map_err(|e| e.to_string())?;
        if out.kind == Kind::Data && crate::experiment::log::is_log_file(out.path) {
            return Err(format!(
                "{} {} exists and is a ppybench log, which only a run may replace: choose \
                 another file",
                out.option,
                out.path.display()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scratch::Scratch;

    #[test]
    fn clashes_are_refused_and_the_rest_allowed() {
        let dir = Scratch::new("outputs");
        let (log, json, profile) = (dir.join("a.csv"), dir.join("s.json"), dir.join("p.toml"));
        std::fs::write(&log, "# ppybench log\n").unwrap();
        std::fs::write(&profile, "name = \"x\"\n").unwrap();
        let out = |option, path, kind| Output { option, path, kind };
        let fresh = dir.join("new.csv");
        // New files, a summary over a summary: fine.
        assert!(check(&[], &[out("--log", &fresh, Kind::Log)], false).is_ok());
        std::fs::write(&json, "{\"a\": 1}").unwrap();
        assert!(check(&[], &[out("--summary", &json, Kind::Json)], false).is_ok());
        // An existing log: only with --force.
        let e = check(&[], &[out("--log", &log, Kind::Log)], false).unwrap_err();
        assert!(e.contains("--force"), "{e}");
        assert!(check(&[], &[out("--log", &log, Kind::Log)], true).is_ok());
        // A ppybench log, plain or compressed: a log over it with --force, computed data never.
        let (plain, zst) = (dir.join("run.csv"), dir.join("run.csv.zst"));
        std::fs::write(&plain, "# ppybench 0.1.0\n# started_utc: x\n").unwrap();
        std::fs::write(
            &zst,
            zstd::encode_all(&b"# ppybench 0.1.0\n# started_utc: x\n"[..], 3).unwrap(),
        )
        .unwrap();
        for log in [&plain, &zst] {
            assert!(check(&[], &[out("--log", log, Kind::Log)], true).is_ok());
            let e = check(&[], &[out("--out", log, Kind::Data)], true).unwrap_err();
            assert!(e.contains("is a ppybench log"), "{e}");
        }
        let other_zst = dir.join("other.zst");
        std::fs::write(&other_zst, zstd::encode_all(&b"t_s,y\n"[..], 3).unwrap()).unwrap();
        assert!(check(&[], &[out("--out", &other_zst, Kind::Data)], true).is_ok());
        // A log (or anything not JSON) as the summary, even with --force.
        let e = check(&[], &[out("--summary", &log, Kind::Json)], true).unwrap_err();
        assert!(e.contains("not a summary"), "{e}");
        // An input as an output, under another name for it too.
        let other_name = dir.join(".").join("p.toml");
        let e = check(
            &[("profile", &profile)],
            &[out("--log", &other_name, Kind::Log)],
            true,
        )
        .unwrap_err();
        assert!(e.contains("profile"), "{e}");
        // The same new file twice.
        let e = check(
            &[],
            &[
                out("--log", &fresh, Kind::Log),
                out("--summary", &fresh, Kind::Json),
            ],
            true,
        )
        .unwrap_err();
        assert!(e.contains("same file"), "{e}");
        // A hard link to the profile is the profile, --force or not (a path comparison let
        // `--log LINK --force` truncate it).
        let link = dir.join("link.csv");
        std::fs::hard_link(&profile, &link).unwrap();
        let e = check(
            &[("profile", &profile)],
            &[out("--log", &link, Kind::Log)],
            true,
        )
        .unwrap_err();
        assert!(e.contains("is the profile this command reads"), "{e}");
    }
}

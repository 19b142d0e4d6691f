//! What a command may write over: never a file it reads (the profile, a θ file, the log being
//! replayed), never one of its own outputs twice, never an existing log unless `--force`, and
//! never a non-JSON file in place of a summary. Checked before anything runs, so a clash costs
//! nothing (a mistyped `--log` once truncated an 11 MB log; `--log X --summary X` replaced a log
//! with JSON; `replay L --summary L` destroyed the log it was reading).

use std::path::{Path, PathBuf};

/// One file a command is about to write, and how precious an existing one is.
pub struct Output<'a> {
    /// The option that names it, for the error (`--log`).
    pub option: &'a str,
    pub path: &'a Path,
    pub kind: Kind,
}

#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Recorded data: an existing file is replaced only with `--force`.
    Log,
    /// A summary JSON: an existing summary may be replaced (CI rewrites them), anything else not.
    Json,
    /// A θ file: an existing one `identify` wrote may be replaced, anything else not.
    Theta,
}

/// The same file for two names of it: canonical where it exists, else its absolute path with
/// a canonical parent.
fn identity(path: &Path) -> PathBuf {
    if let Ok(p) = path.canonicalize() {
        return p;
    }
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    match (abs.parent(), abs.file_name()) {
        (Some(dir), Some(name)) => dir
            .canonicalize()
            .map(|d| d.join(name))
            .unwrap_or(abs.clone()),
        _ => abs,
    }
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
        let Ok(meta) = std::fs::metadata(out.path) else {
            continue;
        };
        let refuse = match out.kind {
            Kind::Log => !force,
            Kind::Json => !meta.is_file() || !looks_like_json(out.path),
            Kind::Theta => !meta.is_file() || !looks_like_theta(out.path),
        };
        if refuse {
            return Err(match out.kind {
                Kind::Log => format!(
                    "{} {} exists: pass --force to overwrite it, or choose another file",
                    out.option,
                    out.path.display()
                ),
                Kind::Json => format!(
                    "{} {} exists and is not a summary JSON: choose another file",
                    out.option,
                    out.path.display()
                ),
                Kind::Theta => format!(
                    "{} {} exists and is not a θ file written by ppybench identify: choose \
                     another file",
                    out.option,
                    out.path.display()
                ),
            });
        }
    }
    Ok(())
}

/// Starting with the line `ppybench identify` writes first: a θ file written earlier.
fn looks_like_theta(path: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 64];
    let Ok(mut f) = std::fs::File::open(path) else {
        return false;
    };
    let n = f.read(&mut head).unwrap_or(0);
    head[..n].starts_with(b"# ppybench identified model (24)")
}

/// Empty, or starting with `{`: what a summary file written earlier looks like.
fn looks_like_json(path: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 64];
    let Ok(mut f) = std::fs::File::open(path) else {
        return false;
    };
    let n = f.read(&mut head).unwrap_or(0);
    head[..n]
        .iter()
        .find(|b| !b.is_ascii_whitespace())
        .is_none_or(|&b| b == b'{')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clashes_are_refused_and_the_rest_allowed() {
        let dir = std::env::temp_dir().join(format!("ppybench-outputs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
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
        let _ = std::fs::remove_dir_all(&dir);
    }
}

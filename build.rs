//! The build's git commit for log headers (`# git_commit: …`): `git rev-parse HEAD` where the
//! source is a git checkout and git is installed, "unknown" otherwise (a source tarball, a
//! crate download). Rebuilt when HEAD or the branch it points to moves.

// A build script talks to cargo on stdout; the project's print rule is for the program.
#![allow(clippy::disallowed_macros)]
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (!text.is_empty()).then_some(text)
}

fn main() {
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=PPYBENCH_GIT_COMMIT={commit}");
    // Only files that exist: a missing one would rerun this script (and rebuild) every time.
    let mut watched = vec!["HEAD".to_string()];
    if let Some(branch) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watched.push(branch);
    }
    watched.push("packed-refs".into());
    for name in watched {
        if let Some(path) = git(&["rev-parse", "--git-path", &name]) {
            if std::path::Path::new(&path).exists() {
                println!("cargo:rerun-if-changed={path}");
            }
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}

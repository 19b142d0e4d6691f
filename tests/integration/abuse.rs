//! A run's socket under abuse (issue 25, finding 1): every case the audit tried, replayed
//! against a live 1 kHz run (`--batch --speed 1`) under the resource limits it used. Whatever
//! arrives on the socket, the run keeps every sample, completes, writes its footer and summary,
//! stays under 32 MB resident, and `ppybench ls` keeps answering within a second. The last test
//! replays them all at once against a 60-s run (60 000 samples) beside an unwatched twin: the
//! CPU the abused run's socket threads spend must stay within 10 % of the twin's CPU time.

use crate::common;

use std::io::Write;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::Scratch;
use ppybench::session::wire::{send, Request};

/// The most the abused run may have resident, kB.
const RSS_LIMIT_KB: i64 = 32 * 1024;
/// The longest `ppybench ls` may take while the run is abused.
const LS_LIMIT: Duration = Duration::from_secs(1);
/// The 4-byte length prefix of a 64 MiB message (big-endian), all the first case sends.
const PREFIX_64_MIB: [u8; 4] = [0x04, 0, 0, 0];

/// One way of abusing the socket, as the audit did it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Case {
    /// 80 connections that each send only the length prefix of a 64 MiB message (run under a
    /// 4 GiB address-space limit).
    Prefixes,
    /// 20 connections that send 48 MiB of a 64 MiB message, then a byte every 3 s.
    Slow,
    /// 5 watchers that send 60 MiB on their open watch connection.
    LoudWatchers,
    /// 600 watchers that never read (run with 1024 descriptors).
    SilentWatchers,
    /// 200 connections that send nothing at all, against a run with 32 descriptors.
    Idle,
}

/// The limits a run gets for these cases: (RLIMIT_AS, RLIMIT_NOFILE).
fn limits(cases: &[Case]) -> (Option<u64>, Option<u64>) {
    (
        cases.contains(&Case::Prefixes).then_some(4 << 30),
        if cases.contains(&Case::Idle) {
            Some(32)
        } else {
            cases.contains(&Case::SilentWatchers).then_some(1024)
        },
    )
}

/// A private runtime directory (0700), as `XDG_RUNTIME_DIR` must be.
fn runtime(scratch: &Scratch, name: &str) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch.path(name);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
    dir
}

/// A batch run in the background, its output in files; killed if a failing test leaves it
/// running.
struct Run {
    pid: i32,
    /// When it was started: its plant time runs from about here (--speed 1).
    started: Instant,
    /// Its peak resident size so far, kB, and the CPU ticks of its socket threads, kept by a
    /// sampler thread from `/proc`.
    sampled: Arc<Sampled>,
    reaped: std::cell::Cell<bool>,
    xdg: PathBuf,
    log: PathBuf,
    summary: PathBuf,
    stderr: PathBuf,
}

/// Start `ppybench --batch --speed 1 --duration SECS` with its runtime directory `xdg`, under
/// `limits` ([`limits`]), set between fork and exec as `batch_e2e` sets RLIMIT_FSIZE.
#[allow(unsafe_code)] // setrlimit in the child between fork and exec
fn start(
    scratch: &Scratch,
    tag: &str,
    xdg: &Path,
    secs: u32,
    limits: (Option<u64>, Option<u64>),
) -> Run {
    use std::os::unix::process::CommandExt;
    let (log, summary) = (
        scratch.path(&format!("{tag}.csv")),
        scratch.path(&format!("{tag}.json")),
    );
    let (out, err) = (
        scratch.path(&format!("{tag}.out")),
        scratch.path(&format!("{tag}.err")),
    );
    let mut cmd = common::ppybench();
    cmd.env("XDG_RUNTIME_DIR", xdg)
        .args(["--batch", "--speed", "1", "--duration"])
        .arg(format!("{secs}s"))
        .arg("--log")
        .arg(&log)
        .arg("--summary")
        .arg(&summary)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap());
    let (address_space, files) = limits;
    // SAFETY: between fork and exec only setrlimit, which is async-signal-safe, on structs of
    // the closure's own.
    unsafe {
        cmd.pre_exec(move || {
            for (resource, limit) in [
                (libc::RLIMIT_AS, address_space),
                (libc::RLIMIT_NOFILE, files),
            ] {
                let Some(limit) = limit else { continue };
                let lim = libc::rlimit {
                    rlim_cur: limit,
                    rlim_max: limit,
                };
                if libc::setrlimit(resource, &lim) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            Ok(())
        });
    }
    // Reaped by wait4 (for its resource usage) or by Run's drop, not by Child.
    #[allow(clippy::zombie_processes)]
    let child = cmd.spawn().unwrap();
    let pid = child.id() as i32;
    Run {
        pid,
        started: Instant::now(),
        sampled: sample_while_alive(pid),
        reaped: std::cell::Cell::new(false),
        xdg: xdg.to_path_buf(),
        log,
        summary,
        stderr: err,
    }
}

impl Drop for Run {
    #[allow(unsafe_code)] // kill and waitpid on our own child
    fn drop(&mut self) {
        if !self.reaped.get() {
            // SAFETY: our own child, not reaped yet (so the pid is still ours).
            unsafe {
                libc::kill(self.pid, libc::SIGKILL);
                libc::waitpid(self.pid, std::ptr::null_mut(), 0);
            }
        }
    }
}

impl Run {
    /// Wait for the run to end (killed after `secs`).
    fn reap(&self, secs: u64) -> Ended {
        let ended = reap(self.pid, secs, &self.sampled);
        self.reaped.set(true);
        ended
    }

    /// The run's socket, once it listens: its card is written after the socket is bound and
    /// listening (a socket file alone may be seen between `bind` and `listen`, and refuses).
    fn socket(&self) -> PathBuf {
        let dir = self.xdg.join("ppybench");
        let t0 = Instant::now();
        loop {
            let found = std::fs::read_dir(&dir).ok().and_then(|d| {
                d.filter_map(|e| e.ok().map(|e| e.path())).find(|p| {
                    p.extension().is_some_and(|x| x == "sock")
                        && p.file_stem()
                            .and_then(|id| id.to_str())
                            .is_some_and(|id| ppybench::session::dir::read_card(&dir, id).is_some())
                })
            });
            if let Some(sock) = found {
                return sock;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the run has no socket"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// How a run ended, from wait4: its exit code or signal, CPU time, peak resident size.
#[derive(Debug)]
struct Ended {
    code: Option<i32>,
    signal: Option<i32>,
    cpu_s: f64,
    max_rss_kb: i64,
    /// CPU of its socket server's threads ([`Sampled::server_ticks`]).
    server_cpu_s: f64,
}

/// The high-water mark of `pid`'s resident memory since its exec (`VmHWM`), kB.
fn resident_peak_kb(pid: i32) -> Option<i64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// What the sampler saw of a run while it lived.
#[derive(Default)]
struct Sampled {
    peak_kb: AtomicI64,
    /// CPU ticks (user + system) of each of the socket server's threads ("socket", "screen"),
    /// the last reading of each: what serving the socket cost the run, apart from its loop.
    server_ticks: std::sync::Mutex<std::collections::HashMap<i32, u64>>,
}

/// The CPU ticks of `pid`'s threads named "socket" or "screen" (the session server's).
fn server_threads_ticks(pid: i32) -> Vec<(i32, u64)> {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    tasks
        .filter_map(|t| {
            let tid: i32 = t.ok()?.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/stat")).ok()?;
            // pid (comm) state ... : the name is between the parentheses, utime and stime are
            // the 14th and 15th fields.
            let (name, rest) = stat.split_once(" (")?.1.rsplit_once(") ")?;
            if name != "socket" && name != "screen" {
                return None;
            }
            let f: Vec<&str> = rest.split_whitespace().collect();
            let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
            Some((tid, ticks))
        })
        .collect()
}

/// Keep the peak of `pid`'s resident memory and its server threads' CPU, read every 20 ms
/// from `/proc` until it has ended (a zombie has no `VmHWM`). Not wait4's `ru_maxrss`: that
/// counts the memory of this test process too, which the child shared until its exec (vfork).
fn sample_while_alive(pid: i32) -> Arc<Sampled> {
    let sampled = Arc::new(Sampled::default());
    let kept = sampled.clone();
    std::thread::spawn(move || {
        while let Some(kb) = resident_peak_kb(pid) {
            kept.peak_kb.fetch_max(kb, Ordering::SeqCst);
            let mut ticks = kept.server_ticks.lock().unwrap();
            for (tid, t) in server_threads_ticks(pid) {
                ticks.insert(tid, t);
            }
            drop(ticks);
            std::thread::sleep(Duration::from_millis(20));
        }
    });
    sampled
}

/// Wait for `pid` (a child of this process) to end, killing it after `secs`; `sampled` is what
/// the sampler saw of it.
#[allow(unsafe_code)] // wait4 and kill on our own child
fn reap(pid: i32, secs: u64, sampled: &Sampled) -> Ended {
    let reaped = Arc::new(AtomicBool::new(false));
    let watchdog = {
        let reaped = reaped.clone();
        std::thread::spawn(move || {
            let t0 = Instant::now();
            while !reaped.load(Ordering::SeqCst) {
                if t0.elapsed() > Duration::from_secs(secs) {
                    // SAFETY: kill on our own child, not yet reaped (so its pid is still ours).
                    unsafe { libc::kill(pid, libc::SIGKILL) };
                    return true;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            false
        })
    };
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value; wait4 fills it and the status.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: wait4 on our own child, writing into the two locals.
    let rc = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    reaped.store(true, Ordering::SeqCst);
    assert_eq!(rc, pid, "wait4: {}", std::io::Error::last_os_error());
    assert!(
        !watchdog.join().unwrap(),
        "the run was still going after {secs} s"
    );
    let secs_of = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Ended {
        code: libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status)),
        signal: libc::WIFSIGNALED(status).then(|| libc::WTERMSIG(status)),
        cpu_s: secs_of(usage.ru_utime) + secs_of(usage.ru_stime),
        max_rss_kb: sampled.peak_kb.load(Ordering::SeqCst),
        // SAFETY: sysconf has no preconditions.
        server_cpu_s: sampled.server_ticks.lock().unwrap().values().sum::<u64>() as f64
            / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64,
    }
}

/// This process may hold the abusers' 700 connections whatever its soft descriptor limit was.
#[allow(unsafe_code)] // getrlimit / setrlimit on this process
fn raise_own_file_limit() {
    // SAFETY: plain system calls writing into a local struct.
    unsafe {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) == 0 && lim.rlim_cur < lim.rlim_max {
            lim.rlim_cur = lim.rlim_max.min(65_536);
            libc::setrlimit(libc::RLIMIT_NOFILE, &lim);
        }
    }
}

/// Write `bytes` in 64 KiB pieces until done, the run closes the connection, or `quit`.
fn pour(s: &mut UnixStream, mut bytes: usize, quit: &AtomicBool) -> bool {
    let junk = vec![b'x'; 64 << 10];
    while bytes > 0 && !quit.load(Ordering::SeqCst) {
        let n = bytes.min(junk.len());
        if s.write_all(&junk[..n]).is_err() {
            return false;
        }
        bytes -= n;
    }
    true
}

/// Connect, with writes that give up after 5 s; the error says why a connection was not made
/// (refused, no room in the run's backlog, ...).
fn connect(sock: &Path) -> std::io::Result<UnixStream> {
    let s = UnixStream::connect(sock)?;
    s.set_write_timeout(Some(Duration::from_secs(5)))?;
    Ok(s)
}

impl Case {
    /// The connections the case opens.
    fn connections(self) -> usize {
        match self {
            Case::Prefixes => 80,
            Case::Slow => 20,
            Case::LoudWatchers => 5,
            Case::SilentWatchers => 600,
            Case::Idle => 200,
        }
    }
}

/// Start `case` on `sock` on threads of its own, which hold their connections until `quit`,
/// counting in `made` the connections they opened and sent their first bytes on. (They are not
/// joined: against a run that stops accepting, a connect may wait until the run is gone.)
fn abuse(case: Case, sock: &Path, quit: &Arc<AtomicBool>, made: &Arc<AtomicUsize>) {
    let sock = sock.to_path_buf();
    let quit = quit.clone();
    let made = made.clone();
    let hold = move |quit: &AtomicBool, held: Vec<UnixStream>| {
        while !quit.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(50));
        }
        drop(held);
    };
    match case {
        Case::Prefixes => {
            std::thread::spawn(move || {
                let mut held = Vec::new();
                for _ in 0..Case::Prefixes.connections() {
                    if let Ok(mut s) = connect(&sock) {
                        if s.write_all(&PREFIX_64_MIB).is_ok() {
                            made.fetch_add(1, Ordering::SeqCst);
                        }
                        held.push(s);
                    }
                }
                hold(&quit, held);
            });
        }
        Case::Slow => {
            for _ in 0..Case::Slow.connections() {
                let (sock, quit, made) = (sock.clone(), quit.clone(), made.clone());
                std::thread::spawn(move || {
                    let Ok(mut s) = connect(&sock) else { return };
                    if s.write_all(&PREFIX_64_MIB).is_err() {
                        return hold(&quit, vec![s]);
                    }
                    made.fetch_add(1, Ordering::SeqCst);
                    if !pour(&mut s, 48 << 20, &quit) {
                        return hold(&quit, vec![s]);
                    }
                    // A byte every 3 s: each read of the run's is answered in time.
                    while !quit.load(Ordering::SeqCst) {
                        if s.write_all(b"x").is_err() {
                            break;
                        }
                        let t0 = Instant::now();
                        while t0.elapsed() < Duration::from_secs(3) && !quit.load(Ordering::SeqCst)
                        {
                            std::thread::sleep(Duration::from_millis(50));
                        }
                    }
                    hold(&quit, vec![s]);
                });
            }
        }
        Case::LoudWatchers => {
            for _ in 0..Case::LoudWatchers.connections() {
                let (sock, quit, made) = (sock.clone(), quit.clone(), made.clone());
                std::thread::spawn(move || {
                    let Ok(mut s) = connect(&sock) else { return };
                    if send(&mut s, &Request::Watch { fps: 60.0 }).is_ok() {
                        made.fetch_add(1, Ordering::SeqCst);
                        let len = (60u32 << 20).to_be_bytes();
                        if s.write_all(&len).is_ok() {
                            pour(&mut s, 60 << 20, &quit);
                        }
                    }
                    hold(&quit, vec![s]);
                });
            }
        }
        Case::Idle => {
            std::thread::spawn(move || {
                let held: Vec<_> = (0..Case::Idle.connections())
                    .filter_map(|_| connect(&sock).ok())
                    .inspect(|_| {
                        made.fetch_add(1, Ordering::SeqCst);
                    })
                    .collect();
                hold(&quit, held);
            });
        }
        Case::SilentWatchers => {
            std::thread::spawn(move || {
                let mut held = Vec::new();
                for _ in 0..Case::SilentWatchers.connections() {
                    if quit.load(Ordering::SeqCst) {
                        break;
                    }
                    if let Ok(mut s) = connect(&sock) {
                        if send(&mut s, &Request::Watch { fps: 60.0 }).is_ok() {
                            made.fetch_add(1, Ordering::SeqCst);
                        }
                        held.push(s);
                    }
                }
                hold(&quit, held);
            });
        }
    }
}

/// What `ppybench ls` did while the run was abused.
#[derive(Debug, Default)]
struct LsSeen {
    calls: usize,
    slowest: Duration,
    /// Answers that did not list the run as answering, or came too late.
    wrong: Vec<String>,
}

/// Run `ppybench ls` every 200 ms until `until`, timing it and checking that it lists `pid`.
fn watch_ls(xdg: &Path, pid: i32, until: Instant) -> std::thread::JoinHandle<LsSeen> {
    let xdg = xdg.to_path_buf();
    std::thread::spawn(move || {
        let mut seen = LsSeen::default();
        while Instant::now() < until {
            let t0 = Instant::now();
            let mut child = common::ppybench()
                .env("XDG_RUNTIME_DIR", &xdg)
                .arg("ls")
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            let out = loop {
                if child.try_wait().unwrap().is_some() {
                    break Some(child.wait_with_output().unwrap());
                }
                if t0.elapsed() > Duration::from_secs(10) {
                    let _ = child.kill();
                    let _ = child.wait();
                    break None;
                }
                std::thread::sleep(Duration::from_millis(5));
            };
            let took = t0.elapsed();
            seen.calls += 1;
            seen.slowest = seen.slowest.max(took);
            let text = out.map_or("(no answer in 10 s)".to_string(), |o| {
                common::stdout(&o) + &common::stderr(&o)
            });
            let pid = pid.to_string();
            let listed = text.lines().any(|l| {
                l.split_whitespace().last() == Some(pid.as_str()) && !l.contains("not answering")
            });
            if !listed || took > LS_LIMIT {
                seen.wrong.push(format!(
                    "after {:.2} s: {}",
                    took.as_secs_f64(),
                    text.trim()
                ));
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        seen
    })
}

/// The share of the machine's CPU time that was busy between two readings of /proc/stat.
fn cpu_busy(before: &[u64], after: &[u64]) -> f64 {
    let d: Vec<u64> = after.iter().zip(before).map(|(a, b)| a - b).collect();
    let total: u64 = d.iter().sum();
    // user nice system idle iowait irq softirq steal ...
    let idle = d.get(3).copied().unwrap_or(0) + d.get(4).copied().unwrap_or(0);
    if total == 0 {
        return 0.0;
    }
    1.0 - idle as f64 / total as f64
}

fn proc_stat() -> Vec<u64> {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    text.lines()
        .next()
        .unwrap_or_default()
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect()
}

/// What a replay measured.
#[derive(Debug)]
struct Figures {
    ended: Ended,
    ls: LsSeen,
}

/// A run being abused: its abusers' flag and counts, and the `ls` watcher.
struct Abused {
    run: Run,
    secs: u32,
    quit: Arc<AtomicBool>,
    made: Vec<(Case, Arc<AtomicUsize>)>,
    ls: std::thread::JoinHandle<LsSeen>,
}

/// Start a `secs`-long run and replay `cases` against it.
fn replay(scratch: &Scratch, tag: &str, cases: &[Case], secs: u32, xdg: &Path) -> Abused {
    raise_own_file_limit();
    let run = start(scratch, tag, xdg, secs, limits(cases));
    let sock = run.socket();
    let quit = Arc::new(AtomicBool::new(false));
    let made: Vec<_> = cases
        .iter()
        .map(|&case| {
            let made = Arc::new(AtomicUsize::new(0));
            abuse(case, &sock, &quit, &made);
            (case, made)
        })
        .collect();
    // `ls` is watched until two seconds before the run's end, counted from its start (it then
    // leaves, by design; the socket and the abusers take a moment to come up).
    let ls = watch_ls(
        xdg,
        run.pid,
        run.started + Duration::from_secs(secs as u64 - 2),
    );
    Abused {
        run,
        secs,
        quit,
        made,
        ls,
    }
}

impl Abused {
    /// Wait for the run to end, stop its abusers, and check it kept everything.
    fn finish(self) -> Figures {
        let ended = self.run.reap(self.secs as u64 + 60);
        self.quit.store(true, Ordering::SeqCst);
        let ls = self.ls.join().unwrap();
        let figures = Figures { ended, ls };
        check(&self.run, self.secs, &figures);
        // The abuse took place: every connection was made and sent its first bytes.
        for (case, made) in &self.made {
            let made = made.load(Ordering::SeqCst);
            println!("{case:?}: {made} connections made");
            assert_eq!(made, case.connections(), "{case:?}: connections made");
        }
        figures
    }
}

fn check(run: &Run, secs: u32, f: &Figures) {
    let err = std::fs::read_to_string(&run.stderr).unwrap_or_default();
    let tail: String = err.lines().rev().take(5).collect::<Vec<_>>().join("\n");
    assert_eq!(
        (f.ended.code, f.ended.signal),
        (Some(0), None),
        "the run did not end well: {:?}\nits stderr ends:\n{tail}",
        f.ended
    );
    assert!(
        run.summary.exists(),
        "no summary; the run's stderr ends:\n{tail}"
    );
    let s = common::json(&run.summary);
    assert_eq!(s["stop_reason"], "completed", "{tail}");
    assert_eq!(s["samples"], secs as u64 * 1000, "{tail}");
    let (footer, rows) = common::read_log(&run.log);
    assert!(footer.is_some(), "the log has no footer");
    assert_eq!(rows, secs as u64 * 1000);
    assert!(
        f.ended.max_rss_kb <= RSS_LIMIT_KB,
        "{} kB resident at most (limit {RSS_LIMIT_KB} kB)",
        f.ended.max_rss_kb
    );
    assert!(f.ls.calls > 0, "ls never ran");
    assert!(
        f.ls.wrong.is_empty(),
        "{} of {} `ppybench ls` did not list the run within {LS_LIMIT:?} (slowest {:?}); the first:\n{}",
        f.ls.wrong.len(),
        f.ls.calls,
        f.ls.slowest,
        f.ls.wrong[0]
    );
    println!(
        "{}: {} kB peak resident, {:.3} s CPU, ls ×{} slowest {:.0} ms",
        run.summary.display(),
        f.ended.max_rss_kb,
        f.ended.cpu_s,
        f.ls.calls,
        f.ls.slowest.as_secs_f64() * 1e3
    );
}

/// One case against a 10-s run (10 000 samples).
fn one_case(case: Case) {
    let scratch = Scratch::new(&format!("abuse-{case:?}"));
    let xdg = runtime(&scratch, "xdg");
    replay(&scratch, "run", &[case], 10, &xdg).finish();
}

#[test]
fn length_prefixes_of_64_mib_under_a_4_gib_address_space_limit() {
    one_case(Case::Prefixes);
}

#[test]
fn slow_requests_that_feed_a_byte_every_3_s() {
    one_case(Case::Slow);
}

#[test]
fn watchers_that_send_60_mib_on_their_connection() {
    one_case(Case::LoudWatchers);
}

#[test]
fn six_hundred_watchers_that_never_read_under_1024_descriptors() {
    one_case(Case::SilentWatchers);
}

#[test]
fn two_hundred_idle_connections_under_32_descriptors() {
    let scratch = Scratch::new("abuse-idle");
    let xdg = runtime(&scratch, "xdg");
    let figures = replay(&scratch, "run", &[Case::Idle], 10, &xdg).finish();
    // Out of descriptors, the server backs off; it never spins (a spin is a core: 10 s).
    assert!(figures.ended.cpu_s < 2.0, "{:?}", figures.ended);
}

/// A run to probe for a minute at most (SIGTERM then ends it, and it must end cleanly).
fn probed(scratch: &Scratch) -> (Run, PathBuf) {
    let xdg = runtime(scratch, "xdg");
    let run = start(scratch, "run", &xdg, 60, (None, None));
    let sock = run.socket();
    (run, sock)
}

#[allow(unsafe_code)] // kill on our own child
fn end_probed(run: Run) {
    // SAFETY: kill on our own child, not yet reaped.
    unsafe { libc::kill(run.pid, libc::SIGTERM) };
    let ended = run.reap(30);
    assert_eq!(ended.code, Some(143), "{ended:?}");
    let footer = common::read_log(&run.log).0;
    assert!(footer.is_some(), "no footer");
}

/// When the run closed `s`, if it did within `secs`, and how many bytes it sent first (read and
/// dropped).
fn closed_within(s: &mut UnixStream, secs: u64) -> (Option<Duration>, usize) {
    use std::io::{ErrorKind, Read};
    let t0 = Instant::now();
    s.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut buf = [0u8; 65536];
    let mut got = 0;
    while t0.elapsed() < Duration::from_secs(secs) {
        match s.read(&mut buf) {
            Ok(0) => return (Some(t0.elapsed()), got),
            Ok(n) => got += n,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(_) => return (Some(t0.elapsed()), got),
        }
    }
    (None, got)
}

#[test]
fn a_request_must_be_whole_within_its_deadline_however_its_bytes_come() {
    let scratch = Scratch::new("abuse-deadline");
    let (run, sock) = probed(&scratch);
    let mut s = connect(&sock).expect("connecting to the run's socket");
    let request = ppybench::session::wire::encode(&Request::Status).unwrap();
    // A byte every 400 ms: each read is answered in time, the whole takes 4.8 s.
    let t0 = Instant::now();
    for b in &request {
        if s.write_all(std::slice::from_ref(b)).is_err() {
            break;
        }
        std::thread::sleep(Duration::from_millis(400));
    }
    let (closed, answered) = closed_within(&mut s, 5);
    assert_eq!(answered, 0, "answered after {:?}", t0.elapsed());
    assert!(closed.is_some(), "the connection is still open");
    // Closed at its deadline (2 s), with the request half sent.
    assert!(
        t0.elapsed() < Duration::from_secs(3),
        "closed after {:?}",
        t0.elapsed()
    );
    end_probed(run);
}

#[test]
fn a_watch_connection_that_sends_too_much_is_closed() {
    let scratch = Scratch::new("abuse-chatty");
    let (run, sock) = probed(&scratch);
    let mut s = connect(&sock).expect("connecting to the run's socket");
    send(&mut s, &Request::Watch { fps: 10.0 }).unwrap();
    let first: Option<ppybench::session::wire::Reply> =
        ppybench::session::wire::recv(&mut s).unwrap();
    assert!(first.is_some());
    // Requests a watcher has no use for, 24 kB of them.
    let status = ppybench::session::wire::encode(&Request::Status).unwrap();
    for _ in 0..2000 {
        if s.write_all(&status).is_err() {
            break;
        }
    }
    assert!(
        closed_within(&mut s, 5).0.is_some(),
        "still watched after 24 kB of requests"
    );
    end_probed(run);
}

#[test]
fn at_most_8_screens_watch_at_once_and_a_freed_place_is_taken_again() {
    use ppybench::session::wire::{recv, Reply};
    let scratch = Scratch::new("abuse-screens");
    let (run, sock) = probed(&scratch);
    // Eight screens that read every frame.
    let stop_reading: Vec<Arc<AtomicBool>> =
        (0..8)
            .map(|_| {
                let mut s = connect(&sock).expect("connecting to the run's socket");
                send(&mut s, &Request::Watch { fps: 10.0 }).unwrap();
                let first: Option<Reply> = recv(&mut s).unwrap();
                assert!(matches!(first, Some(Reply::Frame(_))), "{first:?}");
                let done = Arc::new(AtomicBool::new(false));
                let d = done.clone();
                std::thread::spawn(move || {
                    while !d.load(Ordering::SeqCst) && recv::<Reply>(&mut s).is_ok() {}
                });
                done
            })
            .collect();
    // The ninth is told why it is refused.
    let err = ppybench::session::client::watch(&sock, 10.0)
        .err()
        .expect("a ninth screen");
    assert!(format!("{err:#}").contains("8 screens watching"), "{err:#}");
    // One leaves: its place is free again.
    stop_reading[0].store(true, Ordering::SeqCst);
    let t0 = Instant::now();
    loop {
        match ppybench::session::client::watch(&sock, 10.0) {
            Ok(_) => break,
            Err(e) => assert!(t0.elapsed() < Duration::from_secs(5), "{e:#}"),
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    for done in &stop_reading {
        done.store(true, Ordering::SeqCst);
    }
    end_probed(run);
}

/// Every case at once against a 60-s run (60 000 samples), beside an unwatched twin started
/// with it: the abused run's CPU time at most 10 % above the twin's, unless the machine was too
/// busy to judge (then said, and only that is not asserted).
#[test]
fn every_case_at_once_against_a_60_s_run_costs_it_nothing() {
    const SECS: u32 = 60;
    let scratch = Scratch::new("abuse-all");
    let (xdg, quiet) = (runtime(&scratch, "xdg"), runtime(&scratch, "quiet"));
    let stat0 = proc_stat();
    let twin = start(&scratch, "twin", &quiet, SECS, (Some(4 << 30), Some(1024)));
    let cases = [
        Case::Prefixes,
        Case::Slow,
        Case::LoudWatchers,
        Case::SilentWatchers,
    ];
    let abused = replay(&scratch, "abused", &cases, SECS, &xdg).finish();
    let twin_ended = twin.reap(60);
    let busy = cpu_busy(&stat0, &proc_stat());
    let s = common::json(&twin.summary);
    assert_eq!(s["stop_reason"], "completed");
    let ratio = abused.ended.cpu_s / twin_ended.cpu_s;
    let serving = abused.ended.server_cpu_s / twin_ended.cpu_s;
    println!(
        "abused run: {:.3} s CPU, of it {:.3} s in its socket threads, {} kB peak resident, ls ×{} \
         slowest {:.0} ms; unwatched twin: {:.3} s CPU, {} kB; whole-process ratio {ratio:.3}; \
         serving / twin {serving:.3}; the machine {:.0} % busy",
        abused.ended.cpu_s,
        abused.ended.server_cpu_s,
        abused.ended.max_rss_kb,
        abused.ls.calls,
        abused.ls.slowest.as_secs_f64() * 1e3,
        twin_ended.cpu_s,
        twin_ended.max_rss_kb,
        busy * 100.0
    );
    // A machine busy to the last cycle (other builds, the rest of the suite) makes every
    // thread's CPU time dearer (cache, switches): the 10 % is then not judged, and said so.
    if busy > 0.95 {
        crate::common::skip::skip(
            "every_case_at_once…: the socket threads' CPU",
            &format!(
                "the machine was {:.0} % busy (socket threads {:.1} % of the twin)",
                busy * 100.0,
                serving * 100.0
            ),
            crate::common::skip::Need::Host,
        );
        return;
    }
    // What the abuse costs the run is what its socket threads spent, held to 10 % of the
    // unwatched twin's CPU. Not the two runs' whole CPU times: a paced run mostly sleeps, and
    // identical unwatched 20-s runs took 0.32–0.52 s of CPU on a quiet machine, a spread
    // wider than the 10 % to be judged.
    assert!(
        serving <= 0.10,
        "the abused run's socket threads took {:.3} s of CPU, {:.1} % of the unwatched run's {:.3} s",
        abused.ended.server_cpu_s,
        serving * 100.0,
        twin_ended.cpu_s
    );
}

//! A pseudo-terminal around the binary, and just enough of a terminal to read what it draws.

use std::io::{Read, Write};
use std::process::{Child, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};
use std::os::unix::io::AsRawFd;

pub struct Tui {
    pub child: Child,
    master: Option<TTYPort>,
    pub screen: Arc<Mutex<Vec<u8>>>,
    size: (usize, usize),
    /// Tells the reading thread to let go of its end of the terminal.
    closed: Arc<std::sync::atomic::AtomicBool>,
}

/// The text a terminal of `cols` × `rows` shows after `bytes`: just enough of a VT100 for what
/// the TUI writes (cursor moves and clears; colours and modes ignored). The byte stream alone
/// skips unchanged cells, so a changed word on the mode line is seldom written out whole.
pub fn screen_text(bytes: &[u8], cols: usize, rows: usize) -> String {
    let text = String::from_utf8_lossy(bytes);
    let mut grid = vec![vec![String::from(" "); cols]; rows];
    let (mut row, mut col) = (0usize, 0usize);
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\x1b' => match chars.next() {
                Some('[') => {
                    let mut params = String::new();
                    let mut end = None;
                    for p in chars.by_ref() {
                        if ('\x40'..='\x7e').contains(&p) {
                            end = Some(p);
                            break;
                        }
                        params.push(p);
                    }
                    let n: Vec<usize> = params
                        .trim_start_matches('?')
                        .split(';')
                        .map(|x| x.parse().unwrap_or(0))
                        .collect();
                    let arg = |i: usize| n.get(i).copied().unwrap_or(0);
                    match end {
                        Some('H') => {
                            row = arg(0).max(1) - 1;
                            col = arg(1).max(1) - 1;
                        }
                        Some('J') if arg(0) == 2 => {
                            grid.iter_mut().flatten().for_each(|c| *c = " ".into())
                        }
                        Some('K') if row < rows => {
                            grid[row].iter_mut().skip(col).for_each(|c| *c = " ".into())
                        }
                        Some('C') => col += arg(0).max(1),
                        Some('G') => col = arg(0).max(1) - 1,
                        _ => {}
                    }
                }
                // An operating system command: up to BEL or ST.
                Some(']') => {
                    while let Some(p) = chars.next() {
                        if p == '\x07' || (p == '\x1b' && chars.next_if_eq(&'\\').is_some()) {
                            break;
                        }
                    }
                }
                _ => {}
            },
            '\r' => col = 0,
            '\n' => row = (row + 1).min(rows - 1),
            // A combining mark (θ̂) belongs to the cell before it.
            '\u{300}'..='\u{36f}' if col > 0 && row < rows && col <= cols => {
                grid[row][col - 1].push(c)
            }
            c if c < ' ' => {}
            c => {
                if row < rows && col < cols {
                    grid[row][col] = c.to_string();
                }
                col += 1;
            }
        }
    }
    grid.iter()
        .map(|r| r.concat())
        .collect::<Vec<_>>()
        .join("\n")
}

/// `ppybench ARGS` in a `cols` × `rows` pseudo-terminal.
pub fn start(cols: u16, rows: u16, args: &[&str]) -> Tui {
    start_with(cols, rows, args, &[])
}

/// [`start`] with environment variables set.
#[allow(unsafe_code)] // libc's fcntl
pub fn start_with(cols: u16, rows: u16, args: &[&str], envs: &[(&str, &str)]) -> Tui {
    // One terminal made and handed out at a time, its descriptors closed on exec: a child must
    // not hold the master end of its own (or another test's) terminal, or the terminal can
    // never go away under it.
    static SPAWNING: Mutex<()> = Mutex::new(());
    let spawning = SPAWNING.lock().unwrap_or_else(|p| p.into_inner());
    let cloexec = |fd: std::os::unix::io::RawFd| {
        // SAFETY: fcntl on a descriptor this function owns.
        assert!(unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) } == 0);
    };
    let (master, slave) = TTYPort::pair().expect("pseudo-terminal pair");
    cloexec(master.as_raw_fd());
    cloexec(slave.as_raw_fd());
    let slave_path = slave.name().expect("slave name");
    let open = || {
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&slave_path)
            .unwrap()
    };
    let child = std::process::Command::new("sh")
        .arg("-c")
        // The shell holds the terminal open a moment after ppybench exits, so what it prints
        // after restoring the terminal is read before the pseudo-terminal hangs up.
        .arg(format!(
            "stty cols {cols} rows {rows} && \"$0\" \"$@\"; rc=$?; sleep 0.5; exit $rc"
        ))
        .arg(super::binary())
        .args(args)
        .env("TERM", "xterm-256color")
        .env("XDG_RUNTIME_DIR", super::runtime_dir())
        .envs(envs.iter().copied())
        .stdin(Stdio::from(open()))
        .stdout(Stdio::from(open()))
        .stderr(Stdio::from(open()))
        .spawn()
        .unwrap();
    drop(slave);
    let screen = Arc::new(Mutex::new(Vec::new()));
    let mut reader = master.try_clone_native().unwrap();
    cloexec(reader.as_raw_fd());
    drop(spawning);
    reader.set_timeout(Duration::from_millis(50)).unwrap();
    let sink = screen.clone();
    let closed = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let closing = closed.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 8192];
        loop {
            if closing.load(std::sync::atomic::Ordering::SeqCst) {
                break;
            }
            match reader.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => sink.lock().unwrap().extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(_) => break,
            }
        }
    });
    Tui {
        child,
        master: Some(master),
        screen,
        size: (cols as usize, rows as usize),
        closed,
    }
}

impl Tui {
    /// Close the terminal, as a killed terminal emulator or a dropped SSH session does (no
    /// signal: the processes on it only find their reads and writes failing). The process.
    pub fn hang_up(&mut self) {
        self.closed.store(true, std::sync::atomic::Ordering::SeqCst);
        // The reader's 50 ms timeout lets it see the flag and drop its descriptor.
        std::thread::sleep(Duration::from_millis(200));
        self.master = None;
    }

    pub fn wait_for(&self, text: &str, secs: u64) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(secs) {
            if String::from_utf8_lossy(&self.screen.lock().unwrap()).contains(text) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }

    /// Wait until the screen, as a terminal would show it, holds `text`; the screen either way.
    pub fn wait_screen(&self, text: &str, secs: u64) -> (bool, String) {
        let t0 = Instant::now();
        loop {
            let shown = screen_text(&self.screen.lock().unwrap(), self.size.0, self.size.1);
            if shown.contains(text) {
                return (true, shown);
            }
            if t0.elapsed() > Duration::from_secs(secs) {
                return (false, shown);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The ppybench process under the shell that starts it.
    pub fn pid(&self) -> u32 {
        let sh = self.child.id();
        let t0 = Instant::now();
        loop {
            let children = std::fs::read_to_string(format!("/proc/{sh}/task/{sh}/children"))
                .unwrap_or_default();
            if let Some(pid) = children.split_whitespace().next() {
                return pid.parse().unwrap();
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "ppybench did not start"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn signal(&self, sig: &str) {
        let ok = std::process::Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill {sig}");
    }

    /// Wait for the process to end by itself; its status and everything it wrote.
    pub fn wait_exit(mut self, secs: u64) -> (std::process::ExitStatus, String) {
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if t0.elapsed() > Duration::from_secs(secs) {
                let _ = self.child.kill();
                panic!("still running after {secs} s");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        std::thread::sleep(Duration::from_millis(200));
        let text = String::from_utf8_lossy(&self.screen.lock().unwrap()).into_owned();
        (status, text)
    }

    pub fn key(&mut self, k: &[u8]) {
        self.master.as_mut().unwrap().write_all(k).unwrap();
        self.master.as_mut().unwrap().flush().unwrap();
    }

    /// `q`, and `y` when a running experiment asks whether to stop it.
    pub fn quit(mut self) -> (std::process::ExitStatus, String) {
        self.key(b"q");
        let t0 = Instant::now();
        let mut answered = false;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if !answered
                && screen_text(&self.screen.lock().unwrap(), self.size.0, self.size.1)
                    .contains("STOP the run?")
            {
                self.key(b"y");
                answered = true;
            }
            if t0.elapsed() > Duration::from_secs(15) {
                let _ = self.child.kill();
                panic!("the TUI did not quit on q");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        std::thread::sleep(Duration::from_millis(200));
        let text = String::from_utf8_lossy(&self.screen.lock().unwrap()).into_owned();
        (status, text)
    }
}

/// A test that fails leaves no process behind: the shell and the ppybench under it are killed.
impl Drop for Tui {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let sh = self.child.id();
            if let Ok(children) = std::fs::read_to_string(format!("/proc/{sh}/task/{sh}/children"))
            {
                for pid in children.split_whitespace() {
                    let _ = std::process::Command::new("kill")
                        .args(["-9", pid])
                        .status();
                }
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

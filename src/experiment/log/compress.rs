//! Compressed logs: a `.csv.zst` file is the same text as a `.csv`, as a zstd stream.
//!
//! Writing ([`Sink`]): the writer thread compresses its text chunks; every write-out it
//! flushes (ends a block), so what reached the file decodes; at each periodic sync it ends
//! the frame, so a run killed at any moment leaves complete frames up to the last second plus
//! a flushed tail. The header is a frame of its own (it decodes even if the run dies at once).
//!
//! Reading ([`Source`]): whether a log is compressed is decided by its first bytes (the zstd
//! magic number), not by its name. The decoder's window is capped at [`WINDOW_LOG_MAX`]
//! (what zstd levels 1–19 use at most), so a crafted frame cannot make it allocate more; the
//! line reader caps lines, so the decoded text cannot pile up either. A stream cut off
//! mid-frame (a crash) ends where its last decodable block ends, and the reader says so; a
//! corrupt one is an error at the compressed byte where it stops decoding.

use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::Path;

use anyhow::{bail, Result};
use zstd::stream::raw::{CParameter, DParameter, Decoder, Encoder, InBuffer, Operation, OutBuffer};

/// The first four bytes of a zstd frame (0xFD2FB528, little-endian).
const ZSTD_MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];

/// Largest decoder window accepted, as a power of two: 8 MiB, which covers every level up to
/// 19 (level 19 uses 2^23 at most). zstd's own default limit is 2^27 (128 MiB).
pub const WINDOW_LOG_MAX: u32 = 23;

/// Compressed bytes read from the file at a time.
const IN_CHUNK: usize = 128 * 1024;

/// True for a path whose name says zstd (`….zst`, any case).
pub fn is_zstd_name(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("zst"))
}

/// A log's file name without `.csv`, `.zst` or `.csv.zst` (any case): `logs/x.csv.zst` →
/// `x`, the stem of the files made from it (figures, exports).
pub fn log_stem(path: &Path) -> String {
    let mut name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "log".into());
    for ext in [".zst", ".csv"] {
        if name.len() > ext.len() && name.to_ascii_lowercase().ends_with(ext) {
            name.truncate(name.len() - ext.len());
        }
    }
    name
}

/// True for a name that is a log's: `….csv` or `….csv.zst` (any case).
pub fn is_log_name(path: &Path) -> bool {
    let lower = path.to_string_lossy().to_ascii_lowercase();
    lower.ends_with(".csv") || lower.ends_with(".csv.zst")
}

/// What the first bytes of a file say it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Plain,
    Zstd,
}

/// Look at the first bytes of `file` (then rewind): zstd, plain text, or an error for another
/// compressor's format, which would otherwise read as "not a ppybench log".
fn sniff(file: &mut File, path: &Path) -> Result<Kind> {
    let mut head = [0u8; 6];
    let mut n = 0;
    while n < head.len() {
        match file.read(&mut head[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => {
                return Err(
                    anyhow::Error::new(e).context(format!("cannot read log {}", path.display()))
                )
            }
        }
    }
    file.seek(SeekFrom::Start(0)).map_err(|e| {
        anyhow::Error::new(e).context(format!("cannot read log {}", path.display()))
    })?;
    let head = &head[..n];
    // A skippable frame (0x184D2A50..5F) may lead a zstd stream too.
    let skippable = head.len() >= 4 && head[0] & 0xF0 == 0x50 && head[1..4] == [0x2A, 0x4D, 0x18];
    if head.starts_with(&ZSTD_MAGIC) || skippable {
        return Ok(Kind::Zstd);
    }
    let other = if head.starts_with(&[0x1F, 0x8B]) {
        Some("gzip (gunzip it first)")
    } else if head.starts_with(&[0xFD, b'7', b'z', b'X', b'Z', 0]) {
        Some("xz (unxz it first)")
    } else if head.len() >= 4 && head.starts_with(b"BZh") && head[3].is_ascii_digit() {
        Some("bzip2 (bunzip2 it first)")
    } else if head.starts_with(&[0x04, 0x22, 0x4D, 0x18]) {
        Some("lz4 (unlz4 it first)")
    } else {
        None
    };
    if let Some(what) = other {
        bail!(
            "{}: compressed with {what}; ppybench reads plain and zstd-compressed (.csv.zst) logs",
            path.display()
        );
    }
    Ok(Kind::Plain)
}

/// A log's bytes as the reader sees them: the file itself, or the text its zstd stream
/// decodes to. Offsets (and [`Seek`]) count text bytes either way.
pub enum Source {
    Plain(File),
    Zstd(Box<ZstdSource>),
    /// Either of them read on other threads, its rows parsed there ([`super::parallel`]).
    Parallel(Box<super::parallel::Pipeline>),
}

impl Source {
    /// Open `file` (at `path`, for messages) as plain text or as a zstd stream, by its first
    /// bytes.
    pub fn new(mut file: File, path: &Path) -> Result<Source> {
        Ok(match sniff(&mut file, path)? {
            Kind::Plain => Source::Plain(file),
            Kind::Zstd => Source::Zstd(Box::new(ZstdSource::new(file)?)),
        })
    }

    /// A compressed stream that ended mid-frame (no frame end after its last block): what the
    /// reader should warn about, once the text has been read to its end.
    pub fn cut_off(&self) -> Option<String> {
        match self {
            Source::Zstd(z) if z.cut_off => Some(format!(
                "the zstd stream is cut off after {} compressed bytes (a crash while writing?): \
                 read up to its last complete block",
                z.consumed()
            )),
            Source::Parallel(p) => p.cut_off(),
            _ => None,
        }
    }
}

impl Read for Source {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Source::Plain(f) => f.read(buf),
            Source::Zstd(z) => z.read(buf),
            Source::Parallel(p) => p.read(buf),
        }
    }
}

/// Seeking in a plain file is the file's; in a compressed one, to a text offset from the
/// start only, by decoding up to it (from the start again when it lies behind).
impl Seek for Source {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        match self {
            Source::Plain(f) => f.seek(pos),
            Source::Zstd(z) => match pos {
                SeekFrom::Start(to) => z.seek_to(to),
                _ => Err(io::Error::new(
                    io::ErrorKind::Unsupported,
                    "a compressed log seeks to an offset from its start only",
                )),
            },
            Source::Parallel(_) => Err(io::Error::new(
                io::ErrorKind::Unsupported,
                "a log read on several threads is read forward only",
            )),
        }
    }
}

/// The decoder of a `.csv.zst` log.
pub struct ZstdSource {
    file: File,
    decoder: Decoder<'static>,
    input: Vec<u8>,
    /// `input[pos..len]` is not yet given to the decoder.
    pos: usize,
    len: usize,
    /// Compressed bytes read from the file before `input`.
    before: u64,
    /// Text bytes handed out so far.
    out: u64,
    /// The decoder's last step ended a frame (or nothing has been decoded yet).
    frame_done: bool,
    eof: bool,
    /// The stream ended mid-frame.
    cut_off: bool,
    /// The first decoding error: every later read repeats it.
    failed: Option<String>,
}

impl ZstdSource {
    fn new(file: File) -> Result<ZstdSource> {
        Ok(ZstdSource {
            file,
            decoder: new_decoder()?,
            input: vec![0; IN_CHUNK],
            pos: 0,
            len: 0,
            before: 0,
            out: 0,
            frame_done: true,
            eof: false,
            cut_off: false,
            failed: None,
        })
    }

    /// Compressed bytes the decoder has taken so far.
    fn consumed(&self) -> u64 {
        self.before + self.pos as u64
    }

    fn fail(&mut self, e: io::Error) -> io::Error {
        let msg = format!(
            "corrupt zstd data at compressed byte {}: {e}",
            self.consumed()
        );
        self.failed = Some(msg.clone());
        io::Error::new(io::ErrorKind::InvalidData, msg)
    }

    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if let Some(msg) = &self.failed {
            return Err(io::Error::new(io::ErrorKind::InvalidData, msg.clone()));
        }
        if buf.is_empty() {
            return Ok(0);
        }
        loop {
            if self.pos == self.len && !self.eof {
                self.before += self.len as u64;
                self.pos = 0;
                self.len = 0;
                let n = loop {
                    match self.file.read(&mut self.input) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(e),
                    }
                };
                self.len = n;
                self.eof = n == 0;
            }
            // At the end of the input the decoder may still hold decoded text: offer it no
            // input until it gives none.
            let mut input = InBuffer::around(&self.input[self.pos..self.len]);
            let mut output = OutBuffer::around(&mut *buf);
            let step = self.decoder.run(&mut input, &mut output);
            let (taken, written) = (input.pos, output.pos());
            self.pos += taken;
            match step {
                Ok(hint) => {
                    if taken > 0 || written > 0 {
                        self.frame_done = hint == 0;
                    }
                }
                Err(e) => return Err(self.fail(e)),
            }
            if written > 0 {
                self.out += written as u64;
                return Ok(written);
            }
            if self.eof && self.pos == self.len {
                self.cut_off = !self.frame_done;
                return Ok(0);
            }
        }
    }

    /// Continue at text offset `to`: decode and drop up to it, from the start of the file
    /// when it lies behind.
    fn seek_to(&mut self, to: u64) -> io::Result<u64> {
        if to < self.out {
            self.file.seek(SeekFrom::Start(0))?;
            self.decoder = new_decoder().map_err(io::Error::other)?;
            (self.pos, self.len, self.before, self.out) = (0, 0, 0, 0);
            (self.frame_done, self.eof, self.cut_off, self.failed) = (true, false, false, None);
        }
        let mut scratch = vec![0u8; 64 * 1024];
        while self.out < to {
            let want = (to - self.out).min(scratch.len() as u64) as usize;
            if self.read(&mut scratch[..want])? == 0 {
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    format!("offset {to} is past the end of the decoded log"),
                ));
            }
        }
        Ok(to)
    }
}

fn new_decoder() -> Result<Decoder<'static>> {
    let mut d = Decoder::new()?;
    d.set_parameter(DParameter::WindowLogMax(WINDOW_LOG_MAX))?;
    Ok(d)
}

/// Where the writer thread's text goes: the file, or a zstd stream in it.
pub enum Sink {
    Plain(File),
    Zstd(Box<ZstdSink>),
}

impl Sink {
    /// A plain file, or a zstd stream at `level` when `zstd_level` is Some.
    pub fn new(file: File, zstd_level: Option<i32>) -> io::Result<Sink> {
        Ok(match zstd_level {
            None => Sink::Plain(file),
            Some(level) => Sink::Zstd(Box::new(ZstdSink::new(file, level)?)),
        })
    }

    pub fn file(&self) -> &File {
        match self {
            Sink::Plain(f) => f,
            Sink::Zstd(z) => &z.file,
        }
    }

    pub fn write_all(&mut self, data: &[u8]) -> io::Result<()> {
        match self {
            Sink::Plain(f) => f.write_all(data),
            Sink::Zstd(z) => z.compress(data),
        }
    }

    /// Make everything written so far reach the file (a zstd block end: it decodes).
    pub fn flush(&mut self) -> io::Result<()> {
        match self {
            Sink::Plain(f) => f.flush(),
            Sink::Zstd(z) => z.drain(|e, o| e.flush(o)),
        }
    }

    /// End the zstd frame (nothing for a plain file): the file is then a sequence of
    /// complete frames, which any zstd tool decodes.
    pub fn end_frame(&mut self) -> io::Result<()> {
        match self {
            Sink::Plain(_) => Ok(()),
            Sink::Zstd(z) => z.end_frame(),
        }
    }

    /// Bytes in the file so far: a plain file's write position (an error for a pipe), the
    /// compressed bytes a zstd stream has written (a pipe too).
    pub fn position(&self) -> io::Result<u64> {
        match self {
            Sink::Plain(file) => {
                let mut file: &File = file;
                file.stream_position()
            }
            Sink::Zstd(z) => Ok(z.written),
        }
    }

    /// The file was cut back to `at` bytes (after a failed write, to a frame's end): a zstd
    /// stream forgets the frame in progress, what is written next starts a new one. Nothing
    /// for a plain file.
    pub fn restart_at(&mut self, at: u64) -> io::Result<()> {
        if let Sink::Zstd(z) = self {
            z.encoder.reinit()?;
            z.frame_text = 0;
            z.written = at;
        }
        Ok(())
    }

    /// Text bytes given to [`Sink::write_all`] since the frame began (0 for a plain file).
    pub fn frame_text(&self) -> u64 {
        match self {
            Sink::Plain(_) => 0,
            Sink::Zstd(z) => z.frame_text,
        }
    }
}

/// The encoder of a `.csv.zst` log.
pub struct ZstdSink {
    file: File,
    encoder: Encoder<'static>,
    out: Vec<u8>,
    /// Text compressed since the frame began (a frame with none is not ended: no empty frames).
    frame_text: u64,
    /// Compressed bytes written to the file.
    written: u64,
}

impl ZstdSink {
    fn new(file: File, level: i32) -> io::Result<ZstdSink> {
        // Levels up to 19 keep the window within the reader's WINDOW_LOG_MAX.
        let mut encoder = Encoder::new(level)?;
        // Frames carry a checksum: a flipped bit is an error, not a wrong number.
        encoder.set_parameter(CParameter::ChecksumFlag(true))?;
        Ok(ZstdSink {
            file,
            encoder,
            out: vec![0; zstd::zstd_safe::CCtx::out_size()],
            frame_text: 0,
            written: 0,
        })
    }

    fn compress(&mut self, data: &[u8]) -> io::Result<()> {
        let mut input = InBuffer::around(data);
        while input.pos < data.len() {
            let mut output = OutBuffer::around(&mut self.out[..]);
            self.encoder.run(&mut input, &mut output)?;
            let n = output.pos();
            self.file.write_all(&self.out[..n])?;
            self.written += n as u64;
        }
        self.frame_text += data.len() as u64;
        Ok(())
    }

    /// Run `step` (flush or end) until the encoder holds nothing more, writing what it gives.
    fn drain(
        &mut self,
        mut step: impl FnMut(&mut Encoder<'static>, &mut OutBuffer<'_, [u8]>) -> io::Result<usize>,
    ) -> io::Result<()> {
        loop {
            let mut output = OutBuffer::around(&mut self.out[..]);
            let left = step(&mut self.encoder, &mut output)?;
            let n = output.pos();
            self.file.write_all(&self.out[..n])?;
            self.written += n as u64;
            if left == 0 {
                return Ok(());
            }
        }
    }

    fn end_frame(&mut self) -> io::Result<()> {
        if self.frame_text == 0 {
            return Ok(());
        }
        self.drain(|e, o| e.finish(o, true))?;
        self.encoder.reinit()?;
        self.frame_text = 0;
        Ok(())
    }
}

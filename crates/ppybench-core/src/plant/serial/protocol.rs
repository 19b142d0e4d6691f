//! Protocol v1 of the ppybench serial DAQ (document revision 1.1): CRC-32C, COBS framing and
//! the frame layouts.
//!
//! `docs/protocol.md` is the specification; `firmware/ppy_protocol.c` is the same thing in C
//! for the device, and both are checked against `firmware/test/vectors.txt`.
//!
//! On the wire a frame is `COBS(payload ‖ CRC-32C(payload) as 4 bytes LE) ‖ 0x00`; the payload
//! is one type byte and a fixed-length little-endian body.

use std::fmt;

pub const PROTOCOL_VERSION: u8 = 1;
/// The fastest sample rate protocol v1 allows, Hz.
pub const MAX_RATE_HZ: u32 = 1000;
/// Shortest and longest sample period a CONFIGURE may ask for, µs. The longest is half the
/// watchdog: a host answering every sample then feeds the watchdog with margin (v1.1; the
/// first revision allowed 1 s, which no host could keep alive).
pub const MIN_PERIOD_US: u32 = 1_000_000 / MAX_RATE_HZ;
pub const MAX_PERIOD_US: u32 = WATCHDOG_US / 2;
/// No SET_VOLTAGE for this long: the device drives 0 V.
pub const WATCHDOG_US: u32 = 100_000;
/// No SET_VOLTAGE for this long: the device stops streaming (fatal ERROR WATCHDOG_STOP).
pub const SILENCE_STOP_US: u32 = 1_000_000;
/// Bytes of the serial-number field of the ID frame (ASCII, NUL-padded).
pub const SERIAL_LEN: usize = 16;
/// Longest payload of v1 (the ID frame).
pub const MAX_PAYLOAD: usize = 37;
/// Longest COBS-encoded frame a decoder accepts (without the delimiter); longer is garbage.
pub const MAX_ENCODED: usize = 64;

/// Frame type bytes. Host → device below 0x80, device → host from 0x80.
pub mod kind {
    pub const HELLO: u8 = 0x01;
    pub const CONFIGURE: u8 = 0x02;
    pub const START: u8 = 0x03;
    pub const STOP: u8 = 0x04;
    pub const SET_VOLTAGE: u8 = 0x05;
    pub const HEARTBEAT: u8 = 0x06;
    pub const ID: u8 = 0x81;
    pub const ACK: u8 = 0x82;
    pub const SAMPLE: u8 = 0x83;
    pub const HEARTBEAT_ECHO: u8 = 0x84;
    pub const ERROR: u8 = 0x85;
}

/// Status bits of a SAMPLE frame.
pub mod status {
    /// The answer to the previous sample had not arrived when this one was taken.
    pub const STALE: u16 = 1 << 0;
    /// The watchdog holds the output at 0 V (no SET_VOLTAGE for 100 ms).
    pub const WATCHDOG: u16 = 1 << 1;
    /// The voltage held was clamped to the device's range.
    pub const CLAMPED: u16 = 1 << 2;
    /// The device discarded a bad frame since the previous sample.
    pub const RX_ERROR: u16 = 1 << 3;
    /// The sensor reading is at the end of its range.
    pub const OVERRANGE: u16 = 1 << 4;
}

/// ERROR frame codes. Codes with bit 7 set are fatal: the device has stopped streaming and
/// holds 0 V.
pub mod error_code {
    pub const BAD_FRAME: u8 = 0x01;
    pub const BAD_RATE: u8 = 0x02;
    pub const NOT_CONFIGURED: u8 = 0x03;
    pub const NOT_STREAMING: u8 = 0x04;
    pub const BUSY: u8 = 0x05;
    pub const BAD_SEQUENCE: u8 = 0x06;
    pub const WATCHDOG_STOP: u8 = 0x81;
    pub const SENSOR_FAULT: u8 = 0x82;

    pub fn is_fatal(code: u8) -> bool {
        code & 0x80 != 0
    }

    /// The code's name as docs/protocol.md spells it (`BAD_SEQUENCE`), `0xNN` for others.
    pub fn name(code: u8) -> String {
        match code {
            BAD_FRAME => "BAD_FRAME".into(),
            BAD_RATE => "BAD_RATE".into(),
            NOT_CONFIGURED => "NOT_CONFIGURED".into(),
            NOT_STREAMING => "NOT_STREAMING".into(),
            BUSY => "BUSY".into(),
            BAD_SEQUENCE => "BAD_SEQUENCE".into(),
            WATCHDOG_STOP => "WATCHDOG_STOP".into(),
            SENSOR_FAULT => "SENSOR_FAULT".into(),
            other => format!("{other:#04x}"),
        }
    }

    pub fn describe(code: u8) -> &'static str {
        match code {
            BAD_FRAME => "unknown frame type or wrong length",
            BAD_RATE => "sample period out of range",
            NOT_CONFIGURED => "START before CONFIGURE",
            NOT_STREAMING => "SET_VOLTAGE while not streaming",
            BUSY => "CONFIGURE or START while streaming",
            BAD_SEQUENCE => "SET_VOLTAGE answers a sample not yet sent",
            WATCHDOG_STOP => "no command for 1 s: streaming stopped, output at 0 V",
            SENSOR_FAULT => "sensor fault: streaming stopped, output at 0 V",
            _ => "unknown error code",
        }
    }
}

/// What the device says about itself in its ID frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    pub version: u8,
    /// Firmware major, minor, patch.
    pub firmware: [u8; 3],
    /// ASCII, NUL-padded.
    pub serial: [u8; SERIAL_LEN],
    pub max_rate_hz: u32,
    pub v_min_uv: i32,
    pub v_max_uv: i32,
    /// Displacement per sensor count, picometres.
    pub y_pm_per_count: u32,
}

impl Identity {
    /// The serial number as text (up to the first NUL; non-ASCII bytes shown as `?`).
    pub fn serial_str(&self) -> String {
        self.serial
            .iter()
            .take_while(|&&b| b != 0)
            .map(|&b| {
                if b.is_ascii_graphic() || b == b' ' {
                    b as char
                } else {
                    '?'
                }
            })
            .collect()
    }

    /// A serial-number field from text (truncated to 16 bytes).
    pub fn serial_field(text: &str) -> [u8; SERIAL_LEN] {
        let mut s = [0u8; SERIAL_LEN];
        for (d, b) in s.iter_mut().zip(text.bytes()) {
            *d = b;
        }
        s
    }

    /// Shortest sample period the device accepts, µs.
    pub fn min_period_us(&self) -> u32 {
        if self.max_rate_hz == 0 {
            return u32::MAX;
        }
        MIN_PERIOD_US.max(1_000_000u32.div_ceil(self.max_rate_hz))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleFrame {
    pub seq: u32,
    /// Device time of the sample, µs since sample 0.
    pub t_us: u64,
    /// Displacement, sensor counts (× `y_pm_per_count`).
    pub y: i32,
    /// Voltage held over the interval that ends at this sample, µV.
    pub v_uv: i32,
    /// Bits from [`status`].
    pub status: u16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    Hello { version: u8 },
    Configure { period_us: u32 },
    Start,
    Stop,
    SetVoltage { seq: u32, v_uv: i32 },
    Heartbeat { nonce: u32 },
    Id(Identity),
    Ack { of: u8 },
    Sample(SampleFrame),
    HeartbeatEcho { nonce: u32 },
    Error { code: u8, about: u8, detail: u32 },
}

/// Why bytes between two delimiters are not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// More than [`MAX_ENCODED`] bytes before a delimiter.
    TooLong,
    /// Not valid COBS.
    Cobs,
    /// Fewer bytes than a type byte and a CRC.
    TooShort,
    Crc {
        got: u32,
        want: u32,
    },
    /// CRC good, but no such frame type.
    UnknownType {
        kind: u8,
        len: usize,
    },
    /// CRC good, but the wrong length for its type.
    BadLength {
        kind: u8,
        len: usize,
    },
}

impl FrameError {
    /// The CRC held: the sender meant this frame (a protocol mismatch, not line noise).
    pub fn crc_was_good(&self) -> bool {
        matches!(
            self,
            FrameError::UnknownType { .. } | FrameError::BadLength { .. }
        )
    }
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::TooLong => write!(f, "frame longer than {MAX_ENCODED} bytes"),
            FrameError::Cobs => write!(f, "invalid COBS"),
            FrameError::TooShort => write!(f, "frame too short"),
            FrameError::Crc { got, want } => {
                write!(f, "CRC mismatch (got {got:#010x}, computed {want:#010x})")
            }
            FrameError::UnknownType { kind, len } => {
                write!(f, "unknown frame type {kind:#04x} ({len} bytes)")
            }
            FrameError::BadLength { kind, len } => {
                write!(f, "frame type {kind:#04x} with wrong length {len}")
            }
        }
    }
}

impl std::error::Error for FrameError {}

const fn crc32c_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0x82F6_3B78
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

static CRC32C: [u32; 256] = crc32c_table();

/// CRC-32C (Castagnoli): poly 0x1EDC6F41 reflected, init and xorout 0xFFFFFFFF,
/// check("123456789") = 0xE3069283.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c = CRC32C[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    !c
}

/// Append the COBS encoding of `data` (no delimiter) to `out`.
pub fn cobs_encode(data: &[u8], out: &mut Vec<u8>) {
    let mut code_at = out.len();
    out.push(0);
    let mut code = 1u8;
    for (i, &b) in data.iter().enumerate() {
        if b != 0 {
            out.push(b);
            code += 1;
        }
        if b == 0 || code == 0xFF {
            out[code_at] = code;
            code = 1;
            // A block that ends exactly at the end of the data needs no further code byte.
            if b != 0 && i + 1 == data.len() {
                return;
            }
            code_at = out.len();
            out.push(0);
        }
    }
    out[code_at] = code;
}

/// Decode COBS bytes (no delimiter) into `out` (cleared first).
pub fn cobs_decode(enc: &[u8], out: &mut Vec<u8>) -> Result<(), FrameError> {
    out.clear();
    let mut i = 0;
    while i < enc.len() {
        let code = enc[i] as usize;
        if code == 0 {
            return Err(FrameError::Cobs);
        }
        let end = i + code;
        if end > enc.len() {
            return Err(FrameError::Cobs);
        }
        let block = &enc[i + 1..end];
        if block.contains(&0) {
            return Err(FrameError::Cobs);
        }
        out.extend_from_slice(block);
        i = end;
        if code < 0xFF && i < enc.len() {
            out.push(0);
        }
    }
    Ok(())
}

struct Cursor<'a> {
    buf: &'a mut [u8; MAX_PAYLOAD],
    n: usize,
}

impl Cursor<'_> {
    fn u8(&mut self, b: u8) {
        self.buf[self.n] = b;
        self.n += 1;
    }

    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.n..self.n + b.len()].copy_from_slice(b);
        self.n += b.len();
    }
}

fn u16_at(p: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([p[at], p[at + 1]])
}

fn u32_at(p: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([p[at], p[at + 1], p[at + 2], p[at + 3]])
}

fn i32_at(p: &[u8], at: usize) -> i32 {
    u32_at(p, at) as i32
}

fn u64_at(p: &[u8], at: usize) -> u64 {
    u32_at(p, at) as u64 | (u32_at(p, at + 4) as u64) << 32
}

impl Frame {
    pub fn kind(&self) -> u8 {
        match self {
            Frame::Hello { .. } => kind::HELLO,
            Frame::Configure { .. } => kind::CONFIGURE,
            Frame::Start => kind::START,
            Frame::Stop => kind::STOP,
            Frame::SetVoltage { .. } => kind::SET_VOLTAGE,
            Frame::Heartbeat { .. } => kind::HEARTBEAT,
            Frame::Id(_) => kind::ID,
            Frame::Ack { .. } => kind::ACK,
            Frame::Sample(_) => kind::SAMPLE,
            Frame::HeartbeatEcho { .. } => kind::HEARTBEAT_ECHO,
            Frame::Error { .. } => kind::ERROR,
        }
    }

    /// Payload length (type byte included) of each frame type, `None` for unknown types.
    pub fn payload_len(kind: u8) -> Option<usize> {
        Some(match kind {
            kind::HELLO => 2,
            kind::CONFIGURE => 5,
            kind::START | kind::STOP => 1,
            kind::SET_VOLTAGE => 9,
            kind::HEARTBEAT => 5,
            kind::ID => 37,
            kind::ACK => 2,
            kind::SAMPLE => 23,
            kind::HEARTBEAT_ECHO => 5,
            kind::ERROR => 7,
            _ => return None,
        })
    }

    /// Write the payload (type byte and body) into `buf`; returns its length.
    pub fn put_payload(&self, buf: &mut [u8; MAX_PAYLOAD]) -> usize {
        let mut w = Cursor { buf, n: 0 };
        w.u8(self.kind());
        match *self {
            Frame::Hello { version } => w.u8(version),
            Frame::Configure { period_us } => w.bytes(&period_us.to_le_bytes()),
            Frame::Start | Frame::Stop => {}
            Frame::SetVoltage { seq, v_uv } => {
                w.bytes(&seq.to_le_bytes());
                w.bytes(&v_uv.to_le_bytes());
            }
            Frame::Heartbeat { nonce } | Frame::HeartbeatEcho { nonce } => {
                w.bytes(&nonce.to_le_bytes())
            }
            Frame::Id(id) => {
                w.u8(id.version);
                w.bytes(&id.firmware);
                w.bytes(&id.serial);
                w.bytes(&id.max_rate_hz.to_le_bytes());
                w.bytes(&id.v_min_uv.to_le_bytes());
                w.bytes(&id.v_max_uv.to_le_bytes());
                w.bytes(&id.y_pm_per_count.to_le_bytes());
            }
            Frame::Ack { of } => w.u8(of),
            Frame::Sample(s) => {
                w.bytes(&s.seq.to_le_bytes());
                w.bytes(&s.t_us.to_le_bytes());
                w.bytes(&s.y.to_le_bytes());
                w.bytes(&s.v_uv.to_le_bytes());
                w.bytes(&s.status.to_le_bytes());
            }
            Frame::Error {
                code,
                about,
                detail,
            } => {
                w.u8(code);
                w.u8(about);
                w.bytes(&detail.to_le_bytes());
            }
        }
        w.n
    }

    /// Append the payload (type byte and body) to `out`.
    pub fn write_payload(&self, out: &mut Vec<u8>) {
        let mut buf = [0u8; MAX_PAYLOAD];
        let n = self.put_payload(&mut buf);
        out.extend_from_slice(&buf[..n]);
    }

    /// The payload as a new vector.
    pub fn payload(&self) -> Vec<u8> {
        let mut p = Vec::with_capacity(MAX_PAYLOAD);
        self.write_payload(&mut p);
        p
    }

    /// Parse a payload (type byte and body, CRC already checked and removed).
    pub fn from_payload(p: &[u8]) -> Result<Frame, FrameError> {
        let Some(&k) = p.first() else {
            return Err(FrameError::TooShort);
        };
        let len = p.len();
        match Frame::payload_len(k) {
            None => return Err(FrameError::UnknownType { kind: k, len }),
            Some(want) if want != len => return Err(FrameError::BadLength { kind: k, len }),
            Some(_) => {}
        }
        Ok(match k {
            kind::HELLO => Frame::Hello { version: p[1] },
            kind::CONFIGURE => Frame::Configure {
                period_us: u32_at(p, 1),
            },
            kind::START => Frame::Start,
            kind::STOP => Frame::Stop,
            kind::SET_VOLTAGE => Frame::SetVoltage {
                seq: u32_at(p, 1),
                v_uv: i32_at(p, 5),
            },
            kind::HEARTBEAT => Frame::Heartbeat {
                nonce: u32_at(p, 1),
            },
            kind::ID => {
                let mut serial = [0u8; SERIAL_LEN];
                serial.copy_from_slice(&p[5..5 + SERIAL_LEN]);
                Frame::Id(Identity {
                    version: p[1],
                    firmware: [p[2], p[3], p[4]],
                    serial,
                    max_rate_hz: u32_at(p, 21),
                    v_min_uv: i32_at(p, 25),
                    v_max_uv: i32_at(p, 29),
                    y_pm_per_count: u32_at(p, 33),
                })
            }
            kind::ACK => Frame::Ack { of: p[1] },
            kind::SAMPLE => Frame::Sample(SampleFrame {
                seq: u32_at(p, 1),
                t_us: u64_at(p, 5),
                y: i32_at(p, 13),
                v_uv: i32_at(p, 17),
                status: u16_at(p, 21),
            }),
            kind::HEARTBEAT_ECHO => Frame::HeartbeatEcho {
                nonce: u32_at(p, 1),
            },
            kind::ERROR => Frame::Error {
                code: p[1],
                about: p[2],
                detail: u32_at(p, 3),
            },
            _ => unreachable!("payload_len covers every known type"),
        })
    }

    /// Append the frame as it goes on the wire, trailing 0x00 delimiter included.
    /// Allocation-free apart from growing `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut buf = [0u8; MAX_PAYLOAD];
        let n = self.put_payload(&mut buf);
        let mut raw = [0u8; MAX_PAYLOAD + 4];
        raw[..n].copy_from_slice(&buf[..n]);
        raw[n..n + 4].copy_from_slice(&crc32c(&buf[..n]).to_le_bytes());
        cobs_encode(&raw[..n + 4], out);
        out.push(0);
    }

    /// The wire bytes as a new vector.
    pub fn to_wire(&self) -> Vec<u8> {
        let mut w = Vec::with_capacity(MAX_ENCODED);
        self.encode(&mut w);
        w
    }
}

/// Decode one frame from its COBS bytes (without the delimiter), checking length and CRC.
/// `scratch` is reused to avoid allocating per frame.
pub fn decode_frame(enc: &[u8], scratch: &mut Vec<u8>) -> Result<Frame, FrameError> {
    if enc.len() > MAX_ENCODED {
        return Err(FrameError::TooLong);
    }
    cobs_decode(enc, scratch)?;
    if scratch.len() < 5 {
        return Err(FrameError::TooShort);
    }
    let n = scratch.len() - 4;
    let got = u32_at(scratch, n);
    let want = crc32c(&scratch[..n]);
    if got != want {
        return Err(FrameError::Crc { got, want });
    }
    Frame::from_payload(&scratch[..n])
}

/// A stream decoder: feed it bytes as they come, get frames and rejects in order.
/// It resynchronises on the next 0x00 after any garbage; empty frames (0x00 0x00) are skipped.
#[derive(Debug, Default)]
pub struct Decoder {
    raw: Vec<u8>,
    overflow: bool,
    scratch: Vec<u8>,
}

impl Decoder {
    pub fn new() -> Decoder {
        Decoder {
            raw: Vec::with_capacity(MAX_ENCODED),
            overflow: false,
            scratch: Vec::with_capacity(MAX_ENCODED),
        }
    }

    /// Bytes held of an unfinished frame.
    pub fn pending(&self) -> usize {
        self.raw.len()
    }

    pub fn push(&mut self, bytes: &[u8], mut sink: impl FnMut(Result<Frame, FrameError>)) {
        for &b in bytes {
            if b != 0 {
                if self.raw.len() < MAX_ENCODED {
                    self.raw.push(b);
                } else {
                    self.overflow = true;
                }
                continue;
            }
            if self.overflow {
                sink(Err(FrameError::TooLong));
            } else if !self.raw.is_empty() {
                sink(decode_frame(&self.raw, &mut self.scratch));
            }
            self.raw.clear();
            self.overflow = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn cobs_round_trips_every_length_and_zero_pattern() {
        let mut enc = Vec::new();
        let mut dec = Vec::new();
        for len in 0..600usize {
            for pattern in 0..4u32 {
                let data: Vec<u8> = (0..len)
                    .map(|i| match pattern {
                        0 => (i % 255 + 1) as u8,
                        1 => 0,
                        2 => (i % 7) as u8,
                        _ => ((i * 37) % 256) as u8,
                    })
                    .collect();
                enc.clear();
                cobs_encode(&data, &mut enc);
                assert!(!enc.contains(&0), "len {len} pattern {pattern}");
                assert!(enc.len() <= len + 1 + len / 254);
                cobs_decode(&enc, &mut dec).unwrap();
                assert_eq!(dec, data, "len {len} pattern {pattern}");
            }
        }
    }

    #[test]
    fn cobs_rejects_overrun_and_zero() {
        let mut out = Vec::new();
        assert_eq!(cobs_decode(&[0x05, 1, 2], &mut out), Err(FrameError::Cobs));
        assert_eq!(cobs_decode(&[0x03, 1, 0], &mut out), Err(FrameError::Cobs));
        assert_eq!(cobs_decode(&[0x00], &mut out), Err(FrameError::Cobs));
    }

    #[test]
    fn decoder_splits_and_resyncs() {
        let a = Frame::Sample(SampleFrame {
            seq: 7,
            t_us: 7000,
            y: -3,
            v_uv: 1_500_000,
            status: status::STALE,
        });
        let b = Frame::Ack { of: kind::START };
        let mut stream = vec![0x11, 0x22, 0x00, 0x00];
        stream.extend(a.to_wire());
        stream.extend([0x33; 100]);
        stream.push(0);
        stream.extend(b.to_wire());
        let mut dec = Decoder::new();
        let mut got = Vec::new();
        // Byte by byte: frames must not depend on how reads split the stream.
        for byte in &stream {
            dec.push(std::slice::from_ref(byte), |r| got.push(r));
        }
        assert_eq!(got.len(), 4, "{got:?}");
        assert!(got[0].is_err());
        assert_eq!(got[1], Ok(a));
        assert_eq!(got[2], Err(FrameError::TooLong));
        assert_eq!(got[3], Ok(b));
        assert_eq!(dec.pending(), 0);
    }

    #[test]
    fn valid_crc_with_wrong_shape_is_reported_as_such() {
        let mut p = vec![kind::ACK, 3, 4];
        let crc = crc32c(&p);
        p.extend(crc.to_le_bytes());
        let mut enc = Vec::new();
        cobs_encode(&p, &mut enc);
        let err = decode_frame(&enc, &mut Vec::new()).unwrap_err();
        assert_eq!(
            err,
            FrameError::BadLength {
                kind: kind::ACK,
                len: 3
            }
        );
        assert!(err.crc_was_good());
        p[0] = 0x7F;
        let n = p.len() - 4;
        let crc = crc32c(&p[..n]);
        p[n..].copy_from_slice(&crc.to_le_bytes());
        enc.clear();
        cobs_encode(&p, &mut enc);
        assert!(matches!(
            decode_frame(&enc, &mut Vec::new()),
            Err(FrameError::UnknownType { kind: 0x7F, .. })
        ));
    }

    #[test]
    fn every_frame_round_trips() {
        let id = Identity {
            version: 1,
            firmware: [1, 2, 3],
            serial: Identity::serial_field("SN-42"),
            max_rate_hz: 1000,
            v_min_uv: -2_000_000,
            v_max_uv: 2_000_000,
            y_pm_per_count: 10_000,
        };
        assert_eq!(id.serial_str(), "SN-42");
        assert_eq!(id.min_period_us(), 1000);
        let frames = [
            Frame::Hello { version: 1 },
            Frame::Configure { period_us: 1000 },
            Frame::Start,
            Frame::Stop,
            Frame::SetVoltage {
                seq: u32::MAX,
                v_uv: i32::MIN,
            },
            Frame::Heartbeat { nonce: 0 },
            Frame::Id(id),
            Frame::Ack { of: 0 },
            Frame::Sample(SampleFrame {
                seq: 0,
                t_us: u64::MAX,
                y: 0,
                v_uv: 0,
                status: u16::MAX,
            }),
            Frame::HeartbeatEcho { nonce: 0xDEAD_BEEF },
            Frame::Error {
                code: error_code::WATCHDOG_STOP,
                about: 0,
                detail: 1000,
            },
        ];
        let mut scratch = Vec::new();
        for f in frames {
            let p = f.payload();
            assert_eq!(Some(p.len()), Frame::payload_len(f.kind()));
            assert!(p.len() <= MAX_PAYLOAD);
            let w = f.to_wire();
            assert!(w.len() - 1 <= MAX_ENCODED);
            assert_eq!(w.iter().filter(|&&b| b == 0).count(), 1);
            assert_eq!(decode_frame(&w[..w.len() - 1], &mut scratch), Ok(f));
        }
    }
}

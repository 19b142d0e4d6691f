//! Protocol v1 of the ppybench serial DAQ (document revision 1.2): CRC-32C, COBS framing and
//! the frame layouts, with the optional extension LOOP (§14: the controller on the device).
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
/// Longest payload: LOOP_SAMPLE_EST of the extension LOOP (§14); v1's longest is the ID's 37.
pub const MAX_PAYLOAD: usize = 43;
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
    /// Extension LOOP (§14), host → device.
    pub const CAPS: u8 = 0x07;
    pub const LOOP_PARAM: u8 = 0x08;
    pub const LOOP_START: u8 = 0x09;
    pub const LOOP_ACK: u8 = 0x0A;
    pub const LOOP_STATUS_QUERY: u8 = 0x0B;
    pub const ID: u8 = 0x81;
    pub const ACK: u8 = 0x82;
    pub const SAMPLE: u8 = 0x83;
    pub const HEARTBEAT_ECHO: u8 = 0x84;
    pub const ERROR: u8 = 0x85;
    /// Extension LOOP (§14), device → host.
    pub const CAPS_INFO: u8 = 0x86;
    pub const LOOP_SAMPLE: u8 = 0x87;
    pub const LOOP_SAMPLE_EST: u8 = 0x88;
    pub const LOOP_STATUS: u8 = 0x89;

    /// The frames of the extension LOOP: a v1.1 device answers each with BAD_FRAME.
    pub fn is_loop(kind: u8) -> bool {
        matches!(
            kind,
            CAPS | LOOP_PARAM
                | LOOP_START
                | LOOP_ACK
                | LOOP_STATUS_QUERY
                | CAPS_INFO
                | LOOP_SAMPLE
                | LOOP_SAMPLE_EST
                | LOOP_STATUS
        )
    }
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
    /// Loop samples only (§14.1): the estimator's bound on P acts at this sample.
    pub const P_BOUND: u16 = 1 << 5;
    /// Loop samples only: |v| > v_warn.
    pub const ABOVE_WARN: u16 = 1 << 6;
    /// Loop samples only: no host frame for more than 1 s.
    pub const HOST_QUIET: u16 = 1 << 7;
}

/// Bits of CAPS_INFO's `caps` (§14.1).
pub mod caps {
    /// The device runs the control loop itself (extension LOOP).
    pub const LOOP: u32 = 1 << 0;
}

/// LOOP_STATUS's `state` (§14.4).
pub mod loop_state {
    pub const NOT_LOOPING: u8 = 0;
    pub const LOOPING: u8 = 1;
    /// A loop ended; its ring is kept.
    pub const ENDED: u8 = 2;
}

/// LOOP_STATUS's `reason`: why the loop ended (§14.4).
pub mod loop_reason {
    pub const NONE: u8 = 0;
    pub const STOP: u8 = 1;
    pub const LINK_LOSS: u8 = 2;
    pub const BUDGET_STOP: u8 = 3;
    /// A board fault (its fatal code was sent in the ERROR).
    pub const FAULT: u8 = 4;

    pub fn name(reason: u8) -> String {
        match reason {
            NONE => "none".into(),
            STOP => "STOP".into(),
            LINK_LOSS => "LINK_LOSS".into(),
            BUDGET_STOP => "BUDGET_STOP".into(),
            FAULT => "a board fault".into(),
            other => format!("{other:#04x}"),
        }
    }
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
    /// LOOP: an unknown parameter index, or LOOP_START with one missing or refused.
    pub const BAD_PARAM: u8 = 0x07;
    /// LOOP: LOOP_ACK resend from a sample the ring no longer holds (detail: its oldest).
    pub const LOST: u8 = 0x08;
    pub const WATCHDOG_STOP: u8 = 0x81;
    pub const SENSOR_FAULT: u8 = 0x82;
    /// LOOP: the time above v_warn exceeded its budget; the loop ended at 0 V.
    pub const BUDGET_STOP: u8 = 0x83;
    /// LOOP: no host frame for link_loss_s; the loop ended at 0 V.
    pub const LINK_LOSS: u8 = 0x84;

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
            BAD_PARAM => "BAD_PARAM".into(),
            LOST => "LOST".into(),
            WATCHDOG_STOP => "WATCHDOG_STOP".into(),
            SENSOR_FAULT => "SENSOR_FAULT".into(),
            BUDGET_STOP => "BUDGET_STOP".into(),
            LINK_LOSS => "LINK_LOSS".into(),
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
            BAD_PARAM => "loop parameter unknown, missing or out of range",
            LOST => "the samples asked for are no longer in the device's ring",
            WATCHDOG_STOP => "no command for 1 s: streaming stopped, output at 0 V",
            SENSOR_FAULT => "sensor fault: streaming stopped, output at 0 V",
            BUDGET_STOP => "time above v_warn beyond its budget: loop ended, output at 0 V",
            LINK_LOSS => "no host frame for link_loss_s: loop ended, output at 0 V",
            _ => "unknown error code",
        }
    }
}

/// The parameters of LOOP_PARAM (§14.2): each index and what it is in a profile. The host sends
/// a profile by walking [`loop_param::all`]; a device checks the whole at LOOP_START.
pub mod loop_param {
    pub const CONTROLLER_KIND: u16 = 0;
    pub const OUTPUT_FILTER_HZ: u16 = 1;
    pub const V_LIMIT: u16 = 2;
    pub const V_WARN: u16 = 3;
    pub const ABOVE_WARN_BUDGET_S: u16 = 4;
    pub const LINK_LOSS_S: u16 = 5;
    /// b1m, b2m, a1m, a2m at 10 … 13.
    pub const REFERENCE_MODEL: u16 = 10;
    /// beta, lambda1, lambda2, theta_min, theta_max at 20 … 24.
    pub const ESTIMATOR: u16 = 20;
    /// θ0 = (â1, â2, b̂1, b̂2) at 25 … 28.
    pub const THETA0: u16 = 25;
    pub const P0: u16 = 29;
    pub const BOUND: u16 = 30;
    pub const P_MAX: u16 = 31;
    pub const TRACE_MAX: u16 = 32;
    /// kp, ki, kd, derivative_filter_hz at 40 … 43.
    pub const PID: u16 = 40;
    /// θ of fixed-mf (a1, a2, b1, b2) at 50 … 53.
    pub const FIXED_THETA: u16 = 50;
    pub const REFERENCE_TERMS: u16 = 60;
    /// Term i: kind at 61 + 3i, amplitude at 62 + 3i, frequency at 63 + 3i.
    pub const REFERENCE_TERM0: u16 = 61;
    /// Terms of the reference a device holds.
    pub const MAX_TERMS: u16 = 8;
    /// The default of `link_loss_s` when the host sends none, s.
    pub const LINK_LOSS_DEFAULT_S: f64 = 60.0;
    /// How many indices the table has (CAPS_INFO's `n_params` of a device that knows them all).
    pub const COUNT: u16 = 32 + 3 * MAX_TERMS;

    /// What a reference term's index holds.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum TermPart {
        /// 0 step, 1 sine.
        Kind,
        /// mm.
        Amplitude,
        /// Hz (0 for a step).
        Frequency,
    }

    /// What an index holds.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Param {
        /// A scalar profile key, in its unit; an enum as its number (`controller.kind`: 0
        /// adaptive, 1 pid, 2 fixed-mf; `controller.estimator.bound`: 0 stabilized, 1 trace).
        Key(&'static str),
        /// Element `i` of a four-element key (θ0; fixed-mf's θ, from its theta file).
        Element(&'static str, u8),
        /// How many terms `experiment.reference` has, 1 … 8.
        ReferenceTerms,
        /// One part of term `term` of `experiment.reference`.
        ReferenceTerm { term: u8, part: TermPart },
    }

    const SCALARS: [(u16, &str); 21] = [
        (CONTROLLER_KIND, "controller.kind"),
        (OUTPUT_FILTER_HZ, "experiment.output_filter_hz"),
        (V_LIMIT, "guard.v_limit"),
        (V_WARN, "guard.v_warn"),
        (ABOVE_WARN_BUDGET_S, "guard.above_warn_budget_s"),
        (LINK_LOSS_S, "controller.link_loss_s"),
        (REFERENCE_MODEL, "controller.reference_model.b1m"),
        (REFERENCE_MODEL + 1, "controller.reference_model.b2m"),
        (REFERENCE_MODEL + 2, "controller.reference_model.a1m"),
        (REFERENCE_MODEL + 3, "controller.reference_model.a2m"),
        (ESTIMATOR, "controller.estimator.beta"),
        (ESTIMATOR + 1, "controller.estimator.lambda1"),
        (ESTIMATOR + 2, "controller.estimator.lambda2"),
        (ESTIMATOR + 3, "controller.estimator.theta_min"),
        (ESTIMATOR + 4, "controller.estimator.theta_max"),
        (P0, "controller.estimator.p0"),
        (BOUND, "controller.estimator.bound"),
        (P_MAX, "controller.estimator.p_max"),
        (TRACE_MAX, "controller.estimator.trace_max"),
        (PID, "controller.pid.kp"),
        (PID + 1, "controller.pid.ki"),
    ];
    const MORE_SCALARS: [(u16, &str); 2] = [
        (PID + 2, "controller.pid.kd"),
        (PID + 3, "controller.pid.derivative_filter_hz"),
    ];

    /// What index `index` holds, `None` for an index the table does not have.
    pub fn lookup(index: u16) -> Option<Param> {
        if let Some(&(_, key)) = SCALARS.iter().chain(&MORE_SCALARS).find(|p| p.0 == index) {
            return Some(Param::Key(key));
        }
        let element = |base: u16, key| {
            (base..base + 4)
                .contains(&index)
                .then(|| Param::Element(key, (index - base) as u8))
        };
        if let Some(p) = element(THETA0, "controller.estimator.theta0") {
            return Some(p);
        }
        if let Some(p) = element(FIXED_THETA, "controller.fixed_mf.theta") {
            return Some(p);
        }
        if index == REFERENCE_TERMS {
            return Some(Param::ReferenceTerms);
        }
        let rel = index.checked_sub(REFERENCE_TERM0)?;
        (rel < 3 * MAX_TERMS).then_some(Param::ReferenceTerm {
            term: (rel / 3) as u8,
            part: match rel % 3 {
                0 => TermPart::Kind,
                1 => TermPart::Amplitude,
                _ => TermPart::Frequency,
            },
        })
    }

    /// Every index of the table, in increasing order.
    pub fn all() -> impl Iterator<Item = (u16, Param)> {
        (0..=REFERENCE_TERM0 + 3 * MAX_TERMS).filter_map(|i| lookup(i).map(|p| (i, p)))
    }

    /// The index as a reader knows it: `controller.estimator.theta0[2]`,
    /// `experiment.reference term 1 frequency (Hz)`, or `index 7 (unknown)`.
    pub fn describe(index: u16) -> String {
        match lookup(index) {
            Some(Param::Key(k)) => k.to_string(),
            Some(Param::Element(k, i)) => format!("{k}[{i}]"),
            Some(Param::ReferenceTerms) => "the number of terms of experiment.reference".into(),
            Some(Param::ReferenceTerm { term, part }) => format!(
                "experiment.reference term {term} {}",
                match part {
                    TermPart::Kind => "kind (0 step, 1 sine)",
                    TermPart::Amplitude => "amplitude (mm)",
                    TermPart::Frequency => "frequency (Hz)",
                }
            ),
            None => format!("index {index} (unknown)"),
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

/// What CAPS_INFO says the device can do (§14.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Capabilities {
    /// Bits from [`caps`].
    pub caps: u32,
    /// Samples the ring holds (at least 5 s at `max_loop_rate_hz`).
    pub ring_samples: u32,
    pub max_loop_rate_hz: u32,
    /// How many parameter indices of §14.2 the device knows.
    pub n_params: u16,
}

impl Capabilities {
    pub fn has_loop(&self) -> bool {
        self.caps & caps::LOOP != 0
    }
}

/// θ̂ and trace(P) of a LOOP_SAMPLE_EST (f32 on the wire).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopEstimate {
    /// â1, â2, b̂1, b̂2.
    pub theta: [f32; 4],
    pub trace_p: f32,
}

/// The body of LOOP_STATUS (§14.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopStatus {
    /// From [`loop_state`].
    pub state: u8,
    /// From [`loop_reason`].
    pub reason: u8,
    /// The oldest sample the ring holds.
    pub oldest: u32,
    /// The sequence number of the next sample to be taken.
    pub next: u32,
    /// Time left before link loss, ms (0 once it has struck).
    pub link_loss_ms: u32,
}

/// One frame. `PartialEq` only: LOOP_PARAM and LOOP_SAMPLE_EST carry floats (compare their
/// wire bytes where a NaN may occur).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Frame {
    Hello {
        version: u8,
    },
    Configure {
        period_us: u32,
    },
    Start,
    Stop,
    SetVoltage {
        seq: u32,
        v_uv: i32,
    },
    Heartbeat {
        nonce: u32,
    },
    Id(Identity),
    Ack {
        of: u8,
    },
    Sample(SampleFrame),
    HeartbeatEcho {
        nonce: u32,
    },
    Error {
        code: u8,
        about: u8,
        detail: u32,
    },
    /// Extension LOOP (§14), host → device.
    Caps,
    LoopParam {
        index: u16,
        value: f64,
    },
    LoopStart,
    /// `resend` 1: send again from `next`; 0: the host holds every sample before `next`.
    LoopAck {
        next: u32,
        resend: u8,
    },
    LoopStatusQuery,
    /// Extension LOOP, device → host.
    CapsInfo(Capabilities),
    /// `v_uv` is the voltage applied from this sample's tick on (not held before it).
    LoopSample(SampleFrame),
    LoopSampleEst(SampleFrame, LoopEstimate),
    LoopStatus(LoopStatus),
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

    /// The 22 bytes a SAMPLE, a LOOP_SAMPLE and a LOOP_SAMPLE_EST share.
    #[inline(always)]
    fn sample(&mut self, s: &SampleFrame) {
        self.bytes(&s.seq.to_le_bytes());
        self.bytes(&s.t_us.to_le_bytes());
        self.bytes(&s.y.to_le_bytes());
        self.bytes(&s.v_uv.to_le_bytes());
        self.bytes(&s.status.to_le_bytes());
    }
}

#[inline(always)]
fn sample_at(p: &[u8]) -> SampleFrame {
    SampleFrame {
        seq: u32_at(p, 1),
        t_us: u64_at(p, 5),
        y: i32_at(p, 13),
        v_uv: i32_at(p, 17),
        status: u16_at(p, 21),
    }
}

#[inline(always)]
fn f32_at(p: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(p, at))
}

#[inline(always)]
fn u16_at(p: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([p[at], p[at + 1]])
}

#[inline(always)]
fn u32_at(p: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([p[at], p[at + 1], p[at + 2], p[at + 3]])
}

#[inline(always)]
fn i32_at(p: &[u8], at: usize) -> i32 {
    u32_at(p, at) as i32
}

#[inline(always)]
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
            Frame::Caps => kind::CAPS,
            Frame::LoopParam { .. } => kind::LOOP_PARAM,
            Frame::LoopStart => kind::LOOP_START,
            Frame::LoopAck { .. } => kind::LOOP_ACK,
            Frame::LoopStatusQuery => kind::LOOP_STATUS_QUERY,
            Frame::CapsInfo(_) => kind::CAPS_INFO,
            Frame::LoopSample(_) => kind::LOOP_SAMPLE,
            Frame::LoopSampleEst(..) => kind::LOOP_SAMPLE_EST,
            Frame::LoopStatus(_) => kind::LOOP_STATUS,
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
            kind::CAPS | kind::LOOP_START | kind::LOOP_STATUS_QUERY => 1,
            kind::LOOP_PARAM => 11,
            kind::LOOP_ACK => 6,
            kind::CAPS_INFO => 15,
            kind::LOOP_SAMPLE => 23,
            kind::LOOP_SAMPLE_EST => 43,
            kind::LOOP_STATUS => 15,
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
            Frame::Start
            | Frame::Stop
            | Frame::Caps
            | Frame::LoopStart
            | Frame::LoopStatusQuery => {}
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
            Frame::Sample(s) | Frame::LoopSample(s) => w.sample(&s),
            Frame::LoopSampleEst(s, e) => {
                w.sample(&s);
                for t in e.theta {
                    w.bytes(&t.to_le_bytes());
                }
                w.bytes(&e.trace_p.to_le_bytes());
            }
            Frame::LoopParam { index, value } => {
                w.bytes(&index.to_le_bytes());
                w.bytes(&value.to_le_bytes());
            }
            Frame::LoopAck { next, resend } => {
                w.bytes(&next.to_le_bytes());
                w.u8(resend);
            }
            Frame::CapsInfo(c) => {
                w.bytes(&c.caps.to_le_bytes());
                w.bytes(&c.ring_samples.to_le_bytes());
                w.bytes(&c.max_loop_rate_hz.to_le_bytes());
                w.bytes(&c.n_params.to_le_bytes());
            }
            Frame::LoopStatus(s) => {
                w.u8(s.state);
                w.u8(s.reason);
                w.bytes(&s.oldest.to_le_bytes());
                w.bytes(&s.next.to_le_bytes());
                w.bytes(&s.link_loss_ms.to_le_bytes());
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
    ///
    /// One match over every frame type with its layout (§5, §14.1): the table of the docs, in code;
    /// split, the layouts would be read in as many places.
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
            kind::SAMPLE => Frame::Sample(sample_at(p)),
            kind::HEARTBEAT_ECHO => Frame::HeartbeatEcho {
                nonce: u32_at(p, 1),
            },
            kind::ERROR => Frame::Error {
                code: p[1],
                about: p[2],
                detail: u32_at(p, 3),
            },
            kind::CAPS => Frame::Caps,
            kind::LOOP_PARAM => Frame::LoopParam {
                index: u16_at(p, 1),
                value: f64::from_bits(u64_at(p, 3)),
            },
            kind::LOOP_START => Frame::LoopStart,
            kind::LOOP_ACK => Frame::LoopAck {
                next: u32_at(p, 1),
                resend: p[5],
            },
            kind::LOOP_STATUS_QUERY => Frame::LoopStatusQuery,
            kind::CAPS_INFO => Frame::CapsInfo(Capabilities {
                caps: u32_at(p, 1),
                ring_samples: u32_at(p, 5),
                max_loop_rate_hz: u32_at(p, 9),
                n_params: u16_at(p, 13),
            }),
            kind::LOOP_SAMPLE => Frame::LoopSample(sample_at(p)),
            kind::LOOP_SAMPLE_EST => Frame::LoopSampleEst(
                sample_at(p),
                LoopEstimate {
                    theta: [f32_at(p, 23), f32_at(p, 27), f32_at(p, 31), f32_at(p, 35)],
                    trace_p: f32_at(p, 39),
                },
            ),
            kind::LOOP_STATUS => Frame::LoopStatus(LoopStatus {
                state: p[1],
                reason: p[2],
                oldest: u32_at(p, 3),
                next: u32_at(p, 7),
                link_loss_ms: u32_at(p, 11),
            }),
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

    /// Bytes on the wire, delimiter included: payload, CRC, one COBS code byte (every payload
    /// is far below COBS's 254-byte block) and the delimiter.
    pub fn wire_len(&self) -> usize {
        Frame::payload_len(self.kind()).unwrap_or(MAX_PAYLOAD) + 4 + 2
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
            Frame::Caps,
            Frame::LoopParam {
                index: 25,
                value: -1.5e-300,
            },
            Frame::LoopStart,
            Frame::LoopAck { next: 7, resend: 1 },
            Frame::LoopStatusQuery,
            Frame::CapsInfo(Capabilities {
                caps: caps::LOOP,
                ring_samples: 8192,
                max_loop_rate_hz: 1000,
                n_params: loop_param::COUNT,
            }),
            Frame::LoopSample(SampleFrame {
                seq: 1,
                t_us: 1000,
                y: -5,
                v_uv: 3,
                status: status::ABOVE_WARN,
            }),
            Frame::LoopSampleEst(
                SampleFrame {
                    seq: 10,
                    t_us: 10_000,
                    y: 5,
                    v_uv: -3,
                    status: status::P_BOUND,
                },
                LoopEstimate {
                    theta: [4.2, 1.45, 1.83, 5.01],
                    trace_p: 1e6,
                },
            ),
            Frame::LoopStatus(LoopStatus {
                state: loop_state::ENDED,
                reason: loop_reason::LINK_LOSS,
                oldest: 4,
                next: 6004,
                link_loss_ms: 0,
            }),
        ];
        let mut scratch = Vec::new();
        for f in frames {
            let p = f.payload();
            assert_eq!(Some(p.len()), Frame::payload_len(f.kind()));
            assert!(p.len() <= MAX_PAYLOAD);
            let w = f.to_wire();
            assert_eq!(w.len(), f.wire_len());
            assert!(w.len() - 1 <= MAX_ENCODED);
            assert_eq!(w.iter().filter(|&&b| b == 0).count(), 1);
            assert_eq!(decode_frame(&w[..w.len() - 1], &mut scratch), Ok(f));
        }
    }

    #[test]
    fn loop_frames_have_the_sizes_of_section_14() {
        // §14.1: payload bytes, and on the wire (COBS + CRC + delimiter) at most 49.
        for (k, len) in [
            (kind::CAPS, 1),
            (kind::LOOP_PARAM, 11),
            (kind::LOOP_START, 1),
            (kind::LOOP_ACK, 6),
            (kind::LOOP_STATUS_QUERY, 1),
            (kind::CAPS_INFO, 15),
            (kind::LOOP_SAMPLE, 23),
            (kind::LOOP_SAMPLE_EST, 43),
            (kind::LOOP_STATUS, 15),
        ] {
            assert_eq!(Frame::payload_len(k), Some(len), "{k:#04x}");
            assert!(kind::is_loop(k));
        }
        assert!(!kind::is_loop(kind::SAMPLE) && !kind::is_loop(kind::HEARTBEAT));
        assert_eq!(MAX_PAYLOAD, 43);
        const { assert!(MAX_PAYLOAD + 4 < MAX_ENCODED) };
        for code in [error_code::BUDGET_STOP, error_code::LINK_LOSS] {
            assert!(error_code::is_fatal(code), "{}", error_code::name(code));
        }
        for code in [error_code::BAD_PARAM, error_code::LOST] {
            assert!(!error_code::is_fatal(code), "{}", error_code::name(code));
        }
    }

    #[test]
    fn the_parameter_table_is_section_14_2() {
        use loop_param::{lookup, Param, TermPart};
        let all: Vec<_> = loop_param::all().collect();
        assert_eq!(all.len(), usize::from(loop_param::COUNT));
        assert_eq!(lookup(0), Some(Param::Key("controller.kind")));
        assert_eq!(lookup(5), Some(Param::Key("controller.link_loss_s")));
        assert_eq!(
            lookup(13),
            Some(Param::Key("controller.reference_model.a2m"))
        );
        assert_eq!(
            lookup(24),
            Some(Param::Key("controller.estimator.theta_max"))
        );
        assert_eq!(
            lookup(28),
            Some(Param::Element("controller.estimator.theta0", 3))
        );
        assert_eq!(
            lookup(32),
            Some(Param::Key("controller.estimator.trace_max"))
        );
        assert_eq!(
            lookup(43),
            Some(Param::Key("controller.pid.derivative_filter_hz"))
        );
        assert_eq!(
            lookup(50),
            Some(Param::Element("controller.fixed_mf.theta", 0))
        );
        assert_eq!(lookup(60), Some(Param::ReferenceTerms));
        assert_eq!(
            lookup(84),
            Some(Param::ReferenceTerm {
                term: 7,
                part: TermPart::Frequency
            })
        );
        assert_eq!(
            lookup(64),
            Some(Param::ReferenceTerm {
                term: 1,
                part: TermPart::Kind
            })
        );
        for gap in [6, 9, 14, 19, 33, 39, 44, 49, 54, 59, 85, u16::MAX] {
            assert_eq!(lookup(gap), None, "index {gap}");
        }
        assert_eq!(loop_param::describe(27), "controller.estimator.theta0[2]");
        assert_eq!(loop_param::describe(7), "index 7 (unknown)");
    }

    use proptest::prelude::*;

    fn sample_frame() -> impl Strategy<Value = SampleFrame> {
        (
            any::<u32>(),
            any::<u64>(),
            any::<i32>(),
            any::<i32>(),
            any::<u16>(),
        )
            .prop_map(|(seq, t_us, y, v_uv, status)| SampleFrame {
                seq,
                t_us,
                y,
                v_uv,
                status,
            })
    }

    /// Every frame of the extension LOOP, with any field values (floats as any bit pattern,
    /// NaNs included).
    fn loop_frame() -> impl Strategy<Value = Frame> {
        prop_oneof![
            Just(Frame::Caps),
            Just(Frame::LoopStart),
            Just(Frame::LoopStatusQuery),
            (any::<u16>(), any::<u64>()).prop_map(|(index, bits)| Frame::LoopParam {
                index,
                value: f64::from_bits(bits)
            }),
            (any::<u32>(), any::<u8>()).prop_map(|(next, resend)| Frame::LoopAck { next, resend }),
            (any::<u32>(), any::<u32>(), any::<u32>(), any::<u16>()).prop_map(|(c, r, m, n)| {
                Frame::CapsInfo(Capabilities {
                    caps: c,
                    ring_samples: r,
                    max_loop_rate_hz: m,
                    n_params: n,
                })
            }),
            sample_frame().prop_map(Frame::LoopSample),
            (sample_frame(), any::<[u32; 4]>(), any::<u32>()).prop_map(|(s, th, tr)| {
                Frame::LoopSampleEst(
                    s,
                    LoopEstimate {
                        theta: th.map(f32::from_bits),
                        trace_p: f32::from_bits(tr),
                    },
                )
            }),
            (
                any::<u8>(),
                any::<u8>(),
                any::<u32>(),
                any::<u32>(),
                any::<u32>()
            )
                .prop_map(|(state, reason, oldest, next, link_loss_ms)| {
                    Frame::LoopStatus(LoopStatus {
                        state,
                        reason,
                        oldest,
                        next,
                        link_loss_ms,
                    })
                }),
        ]
    }

    proptest! {
        #[test]
        fn loop_frames_round_trip(f in loop_frame()) {
            let wire = f.to_wire();
            prop_assert!(wire.len() - 1 <= MAX_ENCODED);
            prop_assert_eq!(wire.iter().filter(|&&b| b == 0).count(), 1);
            let back = decode_frame(&wire[..wire.len() - 1], &mut Vec::new()).unwrap();
            // Byte-identical again (a NaN is not equal to itself, its bits are).
            prop_assert_eq!(back.to_wire(), wire);
            prop_assert_eq!(back.kind(), f.kind());
            prop_assert_eq!(Some(f.payload().len()), Frame::payload_len(f.kind()));
            if !matches!(f, Frame::LoopParam { value, .. } if value.is_nan())
                && !matches!(f, Frame::LoopSampleEst(..))
            {
                prop_assert_eq!(back, f);
            }
        }

        #[test]
        fn a_loop_frame_one_byte_short_or_long_is_a_length_error(f in loop_frame(), longer: bool) {
            let mut p = f.payload();
            if longer { p.push(0x5A) } else { p.pop(); }
            if p.is_empty() {
                return Ok(());
            }
            prop_assert_eq!(
                Frame::from_payload(&p),
                Err(FrameError::BadLength { kind: f.kind(), len: p.len() })
            );
        }
    }
}

//! Protocol v1 on arbitrary bytes: the stream decoder, the device core and the host driver
//! (over an in-memory link), and the corpus `tests/corpus/serial/` that the C core is fed too
//! (`firmware/test/feed_corpus.c` in `.ci/firmware`).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::{RngAlgorithm, TestCaseError, TestRng, TestRunner};

use ppybench::plant::serial::device::Device;
use ppybench::plant::serial::protocol::{
    cobs_encode, crc32c, decode_frame, status, Decoder, Frame, FrameError, Identity, SampleFrame,
    MAX_ENCODED, SERIAL_LEN, SILENCE_STOP_US, WATCHDOG_US,
};
use ppybench::plant::serial::{SerialConfig, SerialPlant};
use ppybench::plant::{flags, Plant};

use super::{config, run};

fn identity() -> impl Strategy<Value = Identity> {
    (
        any::<[u8; 3]>(),
        any::<[u8; SERIAL_LEN]>(),
        any::<u32>(),
        any::<i32>(),
        any::<i32>(),
        any::<u32>(),
        any::<u8>(),
    )
        .prop_map(
            |(firmware, serial, max_rate_hz, v_min_uv, v_max_uv, y, version)| Identity {
                version,
                firmware,
                serial,
                max_rate_hz,
                v_min_uv,
                v_max_uv,
                y_pm_per_count: y,
            },
        )
}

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

/// Any frame of v1, host's or device's, with any fields.
fn frame() -> impl Strategy<Value = Frame> {
    prop_oneof![
        any::<u8>().prop_map(|version| Frame::Hello { version }),
        prop_oneof![Just(1000u32), Just(50_000), 0u32..60_000, any::<u32>()]
            .prop_map(|period_us| Frame::Configure { period_us }),
        Just(Frame::Start),
        Just(Frame::Stop),
        (any::<u32>(), any::<i32>()).prop_map(|(seq, v_uv)| Frame::SetVoltage { seq, v_uv }),
        any::<u32>().prop_map(|nonce| Frame::Heartbeat { nonce }),
        identity().prop_map(Frame::Id),
        any::<u8>().prop_map(|of| Frame::Ack { of }),
        sample_frame().prop_map(Frame::Sample),
        any::<u32>().prop_map(|nonce| Frame::HeartbeatEcho { nonce }),
        (any::<u8>(), any::<u8>(), any::<u32>()).prop_map(|(code, about, detail)| {
            Frame::Error {
                code,
                about,
                detail,
            }
        }),
    ]
}

/// A good CRC around any payload (an unknown type, a wrong length), COBS-framed.
fn shaped_wire(payload: &[u8]) -> Vec<u8> {
    let mut raw = payload.to_vec();
    raw.extend(crc32c(payload).to_le_bytes());
    let mut w = Vec::new();
    cobs_encode(&raw, &mut w);
    w.push(0);
    w
}

/// Pieces of a byte stream: whole frames, damaged frames, frames of the wrong shape with a
/// good CRC, garbage, runs of delimiters, runs too long for a frame.
#[derive(Debug, Clone)]
enum Piece {
    Frame(Frame),
    /// The frame with one bit flipped (its delimiter too, sometimes).
    Flip(Frame, usize, u8),
    /// The frame's first bytes only.
    Cut(Frame, usize),
    Shaped(Vec<u8>),
    Raw(Vec<u8>),
    Zeros(usize),
    Long(usize, u8),
    /// The host's answer to the device's sample `next_seq − 1 − back`, resolved as the stream
    /// is fed (a device-side test only).
    Answer(u8, i32),
}

fn piece(frames: BoxedStrategy<Frame>) -> impl Strategy<Value = Piece> {
    prop_oneof![
        6 => frames.clone().prop_map(Piece::Frame),
        2 => (frames.clone(), any::<usize>(), 0u8..8).prop_map(|(f, i, b)| Piece::Flip(f, i, b)),
        1 => (frames, any::<usize>()).prop_map(|(f, n)| Piece::Cut(f, n)),
        1 => prop::collection::vec(any::<u8>(), 1..45).prop_map(Piece::Shaped),
        2 => prop::collection::vec(any::<u8>(), 0..40).prop_map(Piece::Raw),
        1 => (0usize..4).prop_map(Piece::Zeros),
        1 => (60usize..140, 1u8..=255).prop_map(|(n, b)| Piece::Long(n, b)),
    ]
}

/// Bytes of a piece (an `Answer` needs the device's sequence number: see `Feed`).
fn piece_bytes(p: &Piece) -> Vec<u8> {
    match p {
        Piece::Frame(f) => f.to_wire(),
        Piece::Flip(f, i, b) => {
            let mut w = f.to_wire();
            let i = i % w.len();
            w[i] ^= 1 << b;
            w
        }
        Piece::Cut(f, n) => {
            let w = f.to_wire();
            w[..n % w.len()].to_vec()
        }
        Piece::Shaped(p) => shaped_wire(p),
        Piece::Raw(b) => b.clone(),
        Piece::Zeros(n) => vec![0; *n],
        Piece::Long(n, b) => {
            let mut v = vec![*b; *n];
            v.push(0);
            v
        }
        Piece::Answer(..) => Vec::new(),
    }
}

/// What the stream decoder must give for `bytes`: each non-empty run between delimiters
/// decoded on its own (a run longer than a frame is `TooLong`).
fn reference_decode(bytes: &[u8]) -> Vec<Result<Frame, FrameError>> {
    let mut out = Vec::new();
    let mut scratch = Vec::new();
    let mut segments = bytes.split(|&b| b == 0).peekable();
    while let Some(seg) = segments.next() {
        // The last run has no delimiter yet: still pending.
        if segments.peek().is_none() {
            break;
        }
        if seg.is_empty() {
            continue;
        }
        out.push(if seg.len() > MAX_ENCODED {
            Err(FrameError::TooLong)
        } else {
            decode_frame(seg, &mut scratch)
        });
    }
    out
}

fn decode_in_chunks(bytes: &[u8], cuts: &[usize]) -> (Vec<Result<Frame, FrameError>>, usize) {
    let mut dec = Decoder::new();
    let mut got = Vec::new();
    let mut at = 0;
    for &c in cuts {
        let end = (at + c).min(bytes.len());
        dec.push(&bytes[at..end], |r| got.push(r));
        assert!(dec.pending() <= MAX_ENCODED);
        at = end;
    }
    dec.push(&bytes[at..], |r| got.push(r));
    (got, dec.pending())
}

/// The stream decoder on arbitrary bytes and on streams of (damaged) frames: never a panic,
/// never more than a frame's worth held, the same frames however the reads split the
/// stream, each run between delimiters judged on its own, every frame accepted the one whose
/// encoding it was, and no intact frame after a delimiter lost.
#[test]
fn fuzz_serial_decoder_on_arbitrary_bytes() {
    let check = |bytes: &[u8], cuts: &[usize], intact: &[Frame]| -> Result<(), TestCaseError> {
        let want = reference_decode(bytes);
        let (whole, pending) = decode_in_chunks(bytes, &[]);
        let (split, _) = decode_in_chunks(bytes, cuts);
        let mut dec = Decoder::new();
        let mut bytewise = Vec::new();
        for b in bytes {
            dec.push(std::slice::from_ref(b), |r| bytewise.push(r));
        }
        prop_assert_eq!(&whole, &want);
        prop_assert_eq!(&split, &want);
        prop_assert_eq!(&bytewise, &want);
        let tail = bytes.rsplit(|&b| b == 0).next().unwrap_or(&[]);
        prop_assert_eq!(pending, tail.len().min(MAX_ENCODED));
        for f in want.iter().flatten() {
            // Accepted only as its own canonical encoding: re-encoded, it is a run of the stream.
            let w = f.to_wire();
            prop_assert!(
                bytes.windows(w.len()).any(|x| x == w.as_slice()),
                "{f:?} is not in the stream"
            );
        }
        let accepted: Vec<&Frame> = want.iter().flatten().collect();
        let mut from = 0;
        for f in intact {
            let pos = accepted[from..].iter().position(|g| *g == f);
            prop_assert!(pos.is_some(), "intact {f:?} lost");
            from += pos.unwrap() + 1;
        }
        Ok(())
    };
    let cuts = prop::collection::vec(0usize..80, 0..20);
    let cases = config(256);
    run(
        cases.clone(),
        "decoder: arbitrary bytes",
        &(prop::collection::vec(any::<u8>(), 0..400), cuts.clone()),
        |(bytes, cuts)| check(&bytes, &cuts, &[]),
    );
    run(
        cases.clone(),
        "decoder: streams of frames",
        &(prop::collection::vec(piece(frame().boxed()), 0..30), cuts),
        |(pieces, cuts)| {
            let mut bytes = Vec::new();
            let mut intact = Vec::new();
            for p in &pieces {
                let after_delimiter = bytes.last().is_none_or(|&b| b == 0);
                if let (Piece::Frame(f), true) = (p, after_delimiter) {
                    intact.push(*f);
                }
                bytes.extend(piece_bytes(p));
            }
            check(&bytes, &cuts, &intact)
        },
    );
}

/// A host's frames for the device: the session's own, often; anything, now and then.
fn host_frame() -> BoxedStrategy<Frame> {
    prop_oneof![
        3 => Just(Frame::Hello { version: 1 }),
        3 => prop_oneof![Just(1000u32), Just(2000), Just(50_000), any::<u32>()]
            .prop_map(|period_us| Frame::Configure { period_us }),
        4 => Just(Frame::Start),
        2 => Just(Frame::Stop),
        2 => (0u32..40, any::<i32>()).prop_map(|(seq, v_uv)| Frame::SetVoltage { seq, v_uv }),
        1 => any::<u32>().prop_map(|nonce| Frame::Heartbeat { nonce }),
        1 => frame(),
    ]
    .boxed()
}

fn host_piece() -> impl Strategy<Value = Piece> {
    prop_oneof![
        4 => piece(host_frame()),
        6 => (any::<u8>(), prop_oneof![
            any::<i32>(),
            -3_000_000i32..3_000_000,
            Just(i32::MIN),
            Just(i32::MAX),
        ])
        .prop_map(|(back, v)| Piece::Answer(back % 4, v)),
    ]
}

/// A device identity a board could report: a range that contains 0 V.
fn board_identity() -> impl Strategy<Value = Identity> {
    (
        -10_000_000i32..=0,
        0i32..=10_000_000,
        prop_oneof![Just(1000u32), 1u32..2000, Just(0)],
    )
        .prop_map(|(lo, hi, max_rate_hz)| Identity {
            version: 1,
            firmware: [1, 0, 0],
            serial: Identity::serial_field("PROP"),
            max_rate_hz,
            v_min_uv: lo,
            v_max_uv: hi,
            y_pm_per_count: 1000,
        })
}

/// What the device may be told between two of its frames.
#[derive(Debug, Clone)]
enum Event {
    Bytes(Piece),
    /// Time passes (µs), then the sample instant.
    Tick(u32, i32, bool),
    /// Time passes, then the main loop's watchdog service.
    Service(u32),
    Fault(u8, u32),
}

fn event() -> impl Strategy<Value = Event> {
    let dt = prop_oneof![
        8 => 0u32..2000,
        2 => 0u32..200_000,
        1 => 0u32..2_000_000,
        1 => any::<u32>(),
    ];
    prop_oneof![
        6 => host_piece().prop_map(Event::Bytes),
        5 => (dt.clone(), any::<i32>(), any::<bool>()).prop_map(|(d, y, o)| Event::Tick(d, y, o)),
        2 => dt.prop_map(Event::Service),
        1 => (any::<u8>(), any::<u32>()).prop_map(|(c, d)| Event::Fault(c, d)),
    ]
}

/// The device's invariants after any event: its output within its range, 0 V when idle or
/// when the watchdog holds it.
fn device_state_ok(d: &Device) -> Result<(), TestCaseError> {
    let id = d.identity();
    let v = d.dac_uv();
    prop_assert!(
        (id.v_min_uv..=id.v_max_uv).contains(&v),
        "output {v} µV outside {}…{}",
        id.v_min_uv,
        id.v_max_uv
    );
    prop_assert!(d.streaming() || v == 0, "idle at {v} µV");
    prop_assert!(!d.watchdog_tripped() || v == 0, "watchdog at {v} µV");
    Ok(())
}

/// The device core on arbitrary host bytes, ticks and clock jumps (the 32-bit clock wraps):
/// never a panic; the output in range, 0 V when idle, after the watchdog's 100 ms and once
/// streaming has stopped after 1 s of silence; samples numbered one after another, each
/// reporting the voltage held; it sends device frames only.
#[test]
fn fuzz_serial_device_on_arbitrary_bytes() {
    let strategy = (
        board_identity(),
        any::<u32>(),
        prop::collection::vec(event(), 0..120),
    );
    run(
        config(256),
        "device: arbitrary events",
        &strategy,
        |(id, t0, events)| {
            let mut d = Device::new(id);
            let mut dec = Decoder::new();
            let mut now = t0;
            // µs since the last SET_VOLTAGE or START seen while streaming: at most the
            // device's own silence (it counts only the SET_VOLTAGEs it takes).
            let mut quiet: u64 = 0;
            // µs since the START that began the streaming: at least the device's silence.
            let mut since_start: u64 = 0;
            let mut next_seq: Option<u32> = None;
            let sent = |f: &Frame| -> Result<(), TestCaseError> {
                prop_assert!(f.kind() >= 0x80, "the device sent a host frame {f:?}");
                let w = f.to_wire();
                prop_assert_eq!(decode_frame(&w[..w.len() - 1], &mut Vec::new()), Ok(*f));
                Ok(())
            };
            for ev in events {
                let mut timed = false;
                match ev {
                    Event::Bytes(p) => {
                        let bytes = match p {
                            Piece::Answer(back, v) => Frame::SetVoltage {
                                seq: d.next_seq().wrapping_sub(1 + back as u32),
                                v_uv: v,
                            }
                            .to_wire(),
                            other => piece_bytes(&other),
                        };
                        let mut results = Vec::new();
                        dec.push(&bytes, |r| results.push(r));
                        for r in results {
                            let answer = match r {
                                Ok(f) => {
                                    let was_streaming = d.streaming();
                                    let a = d.on_frame(now, &f);
                                    if !d.streaming() {
                                        next_seq = None;
                                    } else if matches!(f, Frame::Start) && !was_streaming {
                                        next_seq = Some(0);
                                        quiet = 0;
                                        since_start = 0;
                                    } else if matches!(f, Frame::SetVoltage { .. }) {
                                        quiet = 0;
                                    }
                                    a
                                }
                                Err(
                                    FrameError::UnknownType { kind, len }
                                    | FrameError::BadLength { kind, len },
                                ) => d.on_malformed(kind, len),
                                Err(_) => {
                                    d.on_bad_frame();
                                    None
                                }
                            };
                            if let Some(a) = answer {
                                sent(&a)?;
                            }
                            device_state_ok(&d)?;
                        }
                    }
                    Event::Tick(dt, y, over) => {
                        now = now.wrapping_add(dt);
                        quiet += dt as u64;
                        since_start += dt as u64;
                        timed = true;
                        let dac = d.dac_uv();
                        let streaming = d.streaming();
                        let out = d.tick(now, y, over);
                        if let Some(f) = &out {
                            sent(f)?;
                        }
                        match out {
                            Some(Frame::Sample(s)) => {
                                prop_assert!(streaming);
                                prop_assert_eq!(Some(s.seq), next_seq, "sample numbering");
                                next_seq = Some(s.seq.wrapping_add(1));
                                prop_assert_eq!(s.y, y);
                                prop_assert_eq!(s.status & status::OVERRANGE != 0, over);
                                // The voltage held up to this instant, or 0 V if the watchdog
                                // tripped at it.
                                prop_assert_eq!(s.v_uv, d.dac_uv());
                                prop_assert!(s.v_uv == dac || s.v_uv == 0);
                            }
                            Some(Frame::Error { code, .. }) => {
                                prop_assert_eq!(code, 0x81, "only the watchdog stops a tick");
                                prop_assert!(!d.streaming());
                                next_seq = None;
                            }
                            Some(other) => prop_assert!(false, "a tick sent {other:?}"),
                            None => prop_assert!(!streaming),
                        }
                    }
                    Event::Service(dt) => {
                        now = now.wrapping_add(dt);
                        quiet += dt as u64;
                        since_start += dt as u64;
                        timed = true;
                        if let Some(f) = d.service(now) {
                            sent(&f)?;
                            prop_assert!(!d.streaming());
                            next_seq = None;
                        }
                    }
                    Event::Fault(code, detail) => {
                        let f = d.fault(code, detail);
                        sent(&f)?;
                        prop_assert!(!d.streaming());
                        next_seq = None;
                    }
                }
                device_state_ok(&d)?;
                // The clock wraps: a silence of 2³¹ µs or more reads as none at all, so the
                // watchdog is checked where the device's silence is surely below that.
                if timed && d.streaming() && since_start < 1 << 31 {
                    prop_assert!(
                        quiet < SILENCE_STOP_US as u64,
                        "still streaming after {quiet} µs of silence"
                    );
                    prop_assert!(
                        quiet < WATCHDOG_US as u64 || d.dac_uv() == 0,
                        "{} µV after {quiet} µs of silence",
                        d.dac_uv()
                    );
                }
            }
            Ok(())
        },
    );
}

/// The device end of an in-memory serial link: the device core answers the handshake (after
/// some noise), then the link plays a stream of (damaged) device frames and either hangs up
/// or goes quiet.
struct Link {
    to_host: VecDeque<u8>,
    from_host: Vec<u8>,
    decoder: Decoder,
    device: Device,
    noise: Vec<u8>,
    stream: Option<Vec<u8>>,
    streamed: bool,
    hang_up: bool,
}

type MemPort = crate::common::mem_port::MemPort<Link>;

fn mem_port(device: Device, noise: Vec<u8>, stream: Vec<u8>, hang_up: bool) -> MemPort {
    MemPort::new(Link {
        to_host: VecDeque::new(),
        from_host: Vec::new(),
        decoder: Decoder::new(),
        device,
        noise,
        stream: Some(stream),
        streamed: false,
        hang_up,
    })
}

/// What the host wrote to `port`.
fn written(port: &MemPort) -> Vec<u8> {
    port.link.0.lock().unwrap().from_host.clone()
}

impl crate::common::mem_port::DeviceEnd for Link {
    fn to_host(&mut self) -> &mut VecDeque<u8> {
        &mut self.to_host
    }

    fn hung_up(&self) -> bool {
        self.streamed && self.hang_up
    }

    fn on_host_bytes(&mut self, buf: &[u8]) {
        self.from_host.extend_from_slice(buf);
        let mut frames = Vec::new();
        self.decoder.push(buf, |r| frames.extend(r.ok()));
        for f in frames {
            let answer = match f {
                Frame::Hello { .. }
                | Frame::Configure { .. }
                | Frame::Heartbeat { .. }
                | Frame::Start
                | Frame::Stop => self.device.on_frame(0, &f),
                _ => None,
            };
            if matches!(f, Frame::Hello { .. }) {
                let noise = std::mem::take(&mut self.noise);
                self.to_host.extend(noise);
            }
            if let Some(a) = answer {
                self.to_host.extend(a.to_wire());
            }
            if matches!(f, Frame::Start) {
                if let Some(stream) = self.stream.take() {
                    self.to_host.extend(stream);
                    self.streamed = true;
                }
            }
        }
    }
}

/// A piece of what a device streams after START: a sample (its sequence number a step from
/// the last one, its device time off by some µs), or any other piece.
#[derive(Debug, Clone)]
enum DevPiece {
    Sample {
        dseq: u32,
        dt_err: i64,
        y: i32,
        status: u16,
        damage: Option<(usize, u8)>,
    },
    Other(Piece),
}

fn dev_piece() -> impl Strategy<Value = DevPiece> {
    let sample = (
        prop_oneof![12 => Just(1u32), 2 => 0u32..20, 1 => any::<u32>()],
        prop_oneof![12 => Just(0i64), 2 => -700i64..700, 1 => any::<i64>()],
        any::<i32>(),
        prop_oneof![8 => Just(0u16), 1 => any::<u16>()],
        prop::option::weighted(0.1, (any::<usize>(), 0u8..8)),
    )
        .prop_map(|(dseq, dt_err, y, status, damage)| DevPiece::Sample {
            dseq,
            dt_err,
            y,
            status,
            damage,
        });
    prop_oneof![10 => sample, 2 => piece(frame().boxed()).prop_map(DevPiece::Other)]
}

fn dev_stream(pieces: &[DevPiece], period_us: u64) -> (Vec<u8>, usize) {
    let mut bytes = Vec::new();
    let mut seq: Option<u32> = None;
    let mut samples = 0;
    for p in pieces {
        match p {
            DevPiece::Sample {
                dseq,
                dt_err,
                y,
                status,
                damage,
            } => {
                let s = seq.map_or(0, |q| q.wrapping_add(*dseq));
                seq = Some(s);
                samples += 1;
                let f = Frame::Sample(SampleFrame {
                    seq: s,
                    t_us: (s as u64 * period_us).saturating_add_signed(*dt_err),
                    y: *y,
                    v_uv: 0,
                    status: *status,
                });
                bytes.extend(piece_bytes(&match damage {
                    Some((i, b)) => Piece::Flip(f, *i, *b),
                    None => Piece::Frame(f),
                }));
            }
            DevPiece::Other(p) => bytes.extend(piece_bytes(p)),
        }
    }
    (bytes, samples)
}

/// The host driver on an in-memory link whose device, after an honest handshake behind some
/// noise, streams arbitrary (damaged, renumbered, retimed) frames and garbage, then hangs up
/// or goes quiet; the runner side asks for a non-zero voltage at every sample. Never a panic;
/// the run ends within a bound of samples and of time; every sample is later than the one
/// before; never more than `max_missing_run` unusable samples in a row get a voltage; once the
/// plant has stopped, a voltage is refused and only 0 V goes out; every voltage sent is one the
/// runner asked for, within the device's range.
#[test]
fn fuzz_serial_driver_on_a_device_streaming_arbitrary_bytes() {
    let strategy = (
        (-3_000_000i32..=0, 0i32..=3_000_000),
        prop::collection::vec(piece(frame().boxed()), 0..3),
        prop::collection::vec(dev_piece(), 0..60),
        1u64..=20,
        any::<bool>(),
        prop::collection::vec(-4.0f64..4.0, 1..8),
    );
    run(
        config(32),
        "driver: device streaming arbitrary bytes",
        &strategy,
        |((lo, hi), noise, pieces, max_missing_run, hang_up, volts)| {
            let period_us = 1000;
            let id = Identity {
                version: 1,
                firmware: [1, 0, 0],
                serial: Identity::serial_field("MEM"),
                max_rate_hz: 1000,
                v_min_uv: lo,
                v_max_uv: hi.max(lo + 1),
                y_pm_per_count: 1000,
            };
            let noise: Vec<u8> = noise.iter().flat_map(piece_bytes).collect();
            let mut noise_ids = vec![id];
            Decoder::new().push(&noise, |r| {
                if let Ok(Frame::Id(other)) = r {
                    noise_ids.push(other);
                }
            });
            let (stream, samples) = dev_stream(&pieces, period_us);
            let port = mem_port(Device::new(id), noise, stream, hang_up);
            let cfg = SerialConfig {
                handshake_timeout: Duration::from_millis(500),
                retry_interval: Duration::from_millis(50),
                stall_timeout: Duration::from_millis(10),
                stop_ack_timeout: Duration::from_millis(20),
                max_missing_run,
                ..SerialConfig::new(1000.0)
            };
            let began = Instant::now();
            let mut applied: Vec<i32> = Vec::new();
            match SerialPlant::on_port(Box::new(port.clone()), "mem", &cfg) {
                // The noise held an ID, ACK or ERROR the handshake took: refused, by message.
                Err(e) => {
                    let msg = format!("{e:#}");
                    prop_assert!(!msg.is_empty());
                }
                Ok(mut plant) => {
                    // The device's range is the one of the ID the handshake took: the device's,
                    // or one the noise after HELLO held (it comes first).
                    let met = *plant.identity();
                    prop_assert!(noise_ids.contains(&met), "an ID nobody sent: {met:?}");
                    let stall_samples = 10;
                    let bound = (samples as u64 + 1) * (stall_samples + 1) + 2;
                    let (mut steps, mut unusable, mut last_t) = (0u64, 0u64, f64::NEG_INFINITY);
                    let stop = loop {
                        match plant.next_sample() {
                            Ok(s) => {
                                steps += 1;
                                prop_assert!(steps <= bound, "{steps} samples from {samples}");
                                prop_assert!(s.t_s > last_t, "t {} after {last_t}", s.t_s);
                                last_t = s.t_s;
                                if s.flags & (flags::MISSING | flags::OVERRANGE) != 0 {
                                    unusable += 1;
                                } else {
                                    unusable = 0;
                                }
                                prop_assert!(
                                    unusable <= max_missing_run,
                                    "{unusable} unusable samples in a row delivered"
                                );
                                let v = volts[steps as usize % volts.len()];
                                match plant.apply(v) {
                                    Ok(held) => {
                                        let uv = (held * 1e6).round() as i32;
                                        prop_assert!(
                                            (met.v_min_uv..=met.v_max_uv).contains(&uv),
                                            "{uv} µV outside {met:?}"
                                        );
                                        applied.push(uv);
                                    }
                                    Err(e) => break e,
                                }
                            }
                            Err(e) => break e,
                        }
                    };
                    prop_assert!(stop.stop().is_some(), "not a plant stop: {stop:#}");
                    // A runner that went on regardless is refused.
                    prop_assert!(plant.apply(0.5).is_err(), "a voltage after {stop:#}");
                    let _ = plant.shutdown();
                }
            }
            prop_assert!(
                began.elapsed() < Duration::from_secs(10),
                "{:?}",
                began.elapsed()
            );
            let mut sets = Vec::new();
            Decoder::new().push(&written(&port), |r| {
                if let Ok(Frame::SetVoltage { v_uv, .. }) = r {
                    sets.push(v_uv);
                }
            });
            prop_assert!(sets.len() >= applied.len());
            prop_assert_eq!(&sets[..applied.len()], applied.as_slice());
            prop_assert!(
                sets[applied.len()..].iter().all(|&v| v == 0) && sets.len() <= applied.len() + 1,
                "after the stop: {:?}",
                &sets[applied.len()..]
            );
            Ok(())
        },
    );
}

// ---- The corpus shared with the C core ----------------------------------------------------

/// The device of the corpus transcripts (firmware/test/feed_corpus.c has the same).
fn corpus_identity() -> Identity {
    Identity {
        version: 1,
        firmware: [1, 0, 0],
        serial: Identity::serial_field("CORPUS"),
        max_rate_hz: 1000,
        v_min_uv: -2_000_000,
        v_max_uv: 1_500_000,
        y_pm_per_count: 1000,
    }
}

/// Byte `i` of a corpus file arrives at `i · BYTE_US` µs; before every `TICK_EVERY`-th byte
/// the device takes a sample (y = i, overrange every 17th tick).
const BYTE_US: u32 = 100;
const TICK_EVERY: usize = 10;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn reject_name(e: &FrameError) -> &'static str {
    match e {
        FrameError::TooLong => "long",
        FrameError::Cobs => "cobs",
        FrameError::TooShort => "short",
        FrameError::Crc { .. } => "crc",
        FrameError::UnknownType { .. } => "unknown",
        FrameError::BadLength { .. } => "length",
    }
}

/// A corpus file fed to the stream decoder and the device core byte by byte, as the C driver
/// feeds it; the transcript of what came out.
struct Feed {
    dev: Device,
    dec: Decoder,
    at: usize,
    lines: Vec<String>,
}

impl Feed {
    fn new() -> Feed {
        Feed {
            dev: Device::new(corpus_identity()),
            dec: Decoder::new(),
            at: 0,
            lines: Vec::new(),
        }
    }

    fn byte(&mut self, b: u8) -> Result<(), String> {
        let i = self.at;
        let now = (i as u32).wrapping_mul(BYTE_US);
        if i.is_multiple_of(TICK_EVERY) {
            let n = (i / TICK_EVERY) as u32;
            if let Some(f) = self.dev.tick(now, i as i32, n % 17 == 16) {
                self.lines.push(format!("tx {i} {}", hex(&f.payload())));
            }
        }
        let mut results = Vec::new();
        self.dec.push(&[b], |r| results.push(r));
        for r in results {
            let answer = match r {
                Ok(f) => {
                    self.lines
                        .push(format!("rx {i} frame {}", hex(&f.payload())));
                    self.dev.on_frame(now, &f)
                }
                Err(e) => {
                    self.lines
                        .push(format!("rx {i} reject {}", reject_name(&e)));
                    match e {
                        FrameError::UnknownType { kind, len }
                        | FrameError::BadLength { kind, len } => self.dev.on_malformed(kind, len),
                        _ => {
                            self.dev.on_bad_frame();
                            None
                        }
                    }
                }
            };
            if let Some(f) = answer {
                self.lines.push(format!("tx {i} {}", hex(&f.payload())));
            }
        }
        let (v, id) = (self.dev.dac_uv(), self.dev.identity());
        if !(id.v_min_uv..=id.v_max_uv).contains(&v)
            || (!self.dev.streaming() && v != 0)
            || (self.dev.watchdog_tripped() && v != 0)
        {
            return Err(format!("byte {i}: output {v} µV"));
        }
        self.at += 1;
        Ok(())
    }

    fn transcript(mut self, name: &str) -> String {
        self.lines.push(format!(
            "end seq={} dac_uv={} streaming={} period_us={}",
            self.dev.next_seq(),
            self.dev.dac_uv(),
            self.dev.streaming() as u8,
            self.dev.period_us()
        ));
        let mut t = format!(
            "# {name}.bin through the stream decoder and the device core (tests/integration/properties/serial.rs\n\
             # writes this; firmware/test/feed_corpus.c checks the C core against it)\n"
        );
        for l in self.lines {
            t.push_str(&l);
            t.push('\n');
        }
        t
    }
}

fn corpus_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus/serial")
}

/// A host session as a corpus file: the pieces fed one by one, each answer addressed to the
/// device's latest sample as it is at that byte.
fn host_session(pieces: &[Piece]) -> Vec<u8> {
    let mut feed = Feed::new();
    let mut bytes = Vec::new();
    for p in pieces {
        let b = match p {
            Piece::Answer(back, v) => Frame::SetVoltage {
                seq: feed.dev.next_seq().wrapping_sub(1 + *back as u32),
                v_uv: *v,
            }
            .to_wire(),
            other => piece_bytes(other),
        };
        for x in b {
            feed.byte(x).expect("the generator's own device");
            bytes.push(x);
        }
    }
    bytes
}

/// The generated part of the corpus (`gen-*.bin`), from fixed seeds: host sessions (a
/// handshake, then answers and damage), device streams, arbitrary bytes, and a session that
/// falls silent long enough for the watchdog and the silence stop.
fn generated_corpus() -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut draw = |name: String, seed: u8, f: &dyn Fn(&mut TestRunner) -> Vec<u8>| {
        let mut runner = TestRunner::new_with_rng(
            proptest::test_runner::Config::default(),
            TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
        );
        out.push((name, f(&mut runner)));
    };
    let handshake = [
        Piece::Frame(Frame::Hello { version: 1 }),
        Piece::Frame(Frame::Configure { period_us: 1000 }),
        Piece::Frame(Frame::Start),
    ];
    for k in 0..24u8 {
        let handshake = handshake.clone();
        draw(format!("gen-host-{k:02}"), k, &move |r| {
            let pieces = prop::collection::vec(host_piece(), 10..80)
                .new_tree(r)
                .unwrap()
                .current();
            let mut all = handshake.to_vec();
            all.extend(pieces);
            host_session(&all)
        });
    }
    for k in 0..8u8 {
        draw(format!("gen-device-{k:02}"), 100 + k, &|r| {
            let pieces = prop::collection::vec(dev_piece(), 5..60)
                .new_tree(r)
                .unwrap()
                .current();
            dev_stream(&pieces, 1000).0
        });
    }
    for k in 0..8u8 {
        draw(format!("gen-bytes-{k:02}"), 200 + k, &|r| {
            prop::collection::vec(any::<u8>(), 0..600)
                .new_tree(r)
                .unwrap()
                .current()
        });
    }
    // 0.1 s of silence is 1000 bytes here; 1 s is 10 000.
    let mut silent = handshake.to_vec();
    silent.push(Piece::Answer(0, 1_000_000));
    silent.push(Piece::Zeros(1_500));
    silent.push(Piece::Answer(0, -1_000_000));
    silent.push(Piece::Raw(vec![0x55; 10_500]));
    silent.push(Piece::Answer(0, 700_000));
    out.push(("gen-silence".to_string(), host_session(&silent)));
    out
}

/// `tests/corpus/serial/`: every `.bin` (generated or added by hand for a finding) gives the
/// transcript in its `.txt`, which the C core must give too (`.ci/firmware`); the generated
/// files are what their seeds give. `PPY_BLESS=1 cargo test --release --test integration properties::
/// serial_corpus` rewrites the generated files and every transcript (review the diff).
#[test]
fn serial_corpus_transcripts_are_current() {
    let dir = corpus_dir();
    let bless = std::env::var_os("PPY_BLESS").is_some();
    if bless {
        std::fs::create_dir_all(&dir).unwrap();
        for (name, bytes) in generated_corpus() {
            std::fs::write(dir.join(format!("{name}.bin")), bytes).unwrap();
        }
    } else {
        for (name, bytes) in generated_corpus() {
            let on_disk = std::fs::read(dir.join(format!("{name}.bin"))).unwrap_or_default();
            assert!(
                on_disk == bytes,
                "{name}.bin is not what its seed gives: PPY_BLESS=1 rewrites it"
            );
        }
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "bin"))
        .collect();
    files.sort();
    assert!(files.len() >= 40, "{} corpus files", files.len());
    for bin in files {
        let name = bin.file_stem().unwrap().to_string_lossy().into_owned();
        let mut feed = Feed::new();
        for b in std::fs::read(&bin).unwrap() {
            if let Err(e) = feed.byte(b) {
                panic!("{name}.bin: {e}");
            }
        }
        let text = feed.transcript(&name);
        let txt = bin.with_extension("txt");
        if bless {
            std::fs::write(&txt, &text).unwrap();
        } else {
            let want = std::fs::read_to_string(&txt).unwrap_or_default();
            assert!(
                want == text,
                "{}: transcript differs (PPY_BLESS=1 rewrites it)",
                txt.display()
            );
        }
    }
}

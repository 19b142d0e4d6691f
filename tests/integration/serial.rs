//! The serial DAQ: protocol v1 against the byte vectors shared with the C firmware, the
//! examples in docs/protocol.md, the decoder under random and mutated input, and the driver
//! against the emulator over a pseudo-terminal (streaming, every injected fault, the watchdog).

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Result;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use ppybench::experiment::onboard::CoreProgram;
use ppybench::experiment::setup::emulator_config;
use ppybench::experiment::Profile;
use ppybench::plant::serial::device::{CalStore, Device, OutputReading};
use ppybench::plant::serial::emulator::{
    Emulator, EmulatorConfig, Exit, Faults, Monitor, PlantFactory, RunReport,
};
use ppybench::plant::serial::protocol::{
    cal, cobs_decode, cobs_encode, crc32c, decode_frame, CalInfo, CalRecord, Capabilities, Decoder,
    Frame, FrameError, HoldEnd, Identity, LoopEstimate, LoopStatus, SampleFrame, Sense,
};
use ppybench::plant::serial::{SerialConfig, SerialPlant};
use ppybench::plant::{flags, Plant, PlantError, PlantStop, Sample};

// ---------------------------------------------------------------- the shared vectors

fn repo_file(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// Write via a temporary file, so that a test reading `path` meanwhile sees old or new.
fn write_atomically(path: &std::path::Path, text: &str) {
    let tmp = path.with_extension("blessing");
    std::fs::write(&tmp, text).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

fn bless() -> bool {
    std::env::var_os("PPY_BLESS").is_some()
}

fn hex(text: &str) -> Vec<u8> {
    assert!(text.len().is_multiple_of(2), "odd hex {text}");
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).unwrap())
        .collect()
}

fn to_hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn spaced(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn num(s: &str) -> i128 {
    let (neg, t) = match s.strip_prefix('-') {
        Some(t) => (true, t),
        None => (false, s),
    };
    let v = match t.strip_prefix("0x") {
        Some(h) => i128::from_str_radix(h, 16),
        None => t.parse(),
    }
    .unwrap_or_else(|e| panic!("bad number {s}: {e}"));
    if neg {
        -v
    } else {
        v
    }
}

type Fields<'a> = HashMap<&'a str, &'a str>;

fn fields<'a>(tokens: &[&'a str]) -> Fields<'a> {
    tokens
        .iter()
        .map(|t| {
            t.split_once('=')
                .unwrap_or_else(|| panic!("not key=value: {t}"))
        })
        .collect()
}

fn get(f: &Fields, key: &str) -> i128 {
    num(f
        .get(key)
        .unwrap_or_else(|| panic!("missing {key} in {f:?}")))
}

/// A float field (`value=` of LOOP_PARAM, θ̂ and trace(P)): decimal, as the shortest text
/// that reads back as the same number (C's strtod reads it so too).
fn float(f: &Fields, key: &str) -> f64 {
    let text = f
        .get(key)
        .unwrap_or_else(|| panic!("missing {key} in {f:?}"));
    text.parse()
        .unwrap_or_else(|e| panic!("bad float {key}={text}: {e}"))
}

fn sample_of(f: &Fields) -> SampleFrame {
    SampleFrame {
        seq: get(f, "seq") as u32,
        t_us: get(f, "t_us") as u64,
        y: get(f, "y") as i32,
        v_uv: get(f, "v_uv") as i32,
        status: get(f, "status") as u16,
    }
}

fn identity(f: &Fields) -> Identity {
    Identity {
        version: get(f, "version") as u8,
        firmware: [
            get(f, "fw_major") as u8,
            get(f, "fw_minor") as u8,
            get(f, "fw_patch") as u8,
        ],
        serial: Identity::serial_field(f["serial"]),
        max_rate_hz: get(f, "max_rate_hz") as u32,
        v_min_uv: get(f, "v_min_uv") as i32,
        v_max_uv: get(f, "v_max_uv") as i32,
        y_pm_per_count: get(f, "y_pm_per_count") as u32,
    }
}

/// The calibration record's fields (§15.1).
fn record_of(f: &Fields) -> CalRecord {
    CalRecord {
        stamp: get(f, "stamp") as u32,
        y_zero: get(f, "y_zero") as i32,
        y_pm_per_count: get(f, "y_pm_per_count") as u32,
        dac_zero_code: get(f, "dac_zero_code") as u16,
        dac_span_uv: get(f, "dac_span_uv") as u32,
        vsense_zero: get(f, "vsense_zero") as i32,
        vsense_nv_per_count: get(f, "vsense_nv_per_count") as u32,
        isense_zero: get(f, "isense_zero") as i32,
        isense_na_per_count: get(f, "isense_na_per_count") as u32,
    }
}

fn frame_of(kind: &str, f: &Fields) -> Frame {
    match kind {
        "hello" => Frame::Hello {
            version: get(f, "version") as u8,
        },
        "configure" => Frame::Configure {
            period_us: get(f, "period_us") as u32,
        },
        "start" => Frame::Start,
        "stop" => Frame::Stop,
        "set" => Frame::SetVoltage {
            seq: get(f, "seq") as u32,
            v_uv: get(f, "v_uv") as i32,
        },
        "heartbeat" => Frame::Heartbeat {
            nonce: get(f, "nonce") as u32,
        },
        "id" => Frame::Id(identity(f)),
        "ack" => Frame::Ack {
            of: get(f, "of") as u8,
        },
        "sample" => Frame::Sample(sample_of(f)),
        "heartbeat-echo" => Frame::HeartbeatEcho {
            nonce: get(f, "nonce") as u32,
        },
        "error" => Frame::Error {
            code: get(f, "code") as u8,
            about: get(f, "about") as u8,
            detail: get(f, "detail") as u32,
        },
        "caps" => Frame::Caps,
        "loop-param" => Frame::LoopParam {
            index: get(f, "index") as u16,
            value: float(f, "value"),
        },
        "loop-start" => Frame::LoopStart,
        "loop-ack" => Frame::LoopAck {
            next: get(f, "next") as u32,
            resend: get(f, "resend") as u8,
        },
        "loop-status?" => Frame::LoopStatusQuery,
        "caps-info" => Frame::CapsInfo(Capabilities {
            caps: get(f, "caps") as u32,
            ring_samples: get(f, "ring_samples") as u32,
            max_loop_rate_hz: get(f, "max_loop_rate_hz") as u32,
            n_params: get(f, "n_params") as u16,
        }),
        "loop-sample" => Frame::LoopSample(sample_of(f)),
        "loop-sample-est" => Frame::LoopSampleEst(
            sample_of(f),
            LoopEstimate {
                theta: ["theta0", "theta1", "theta2", "theta3"].map(|k| float(f, k) as f32),
                trace_p: float(f, "trace_p") as f32,
            },
        ),
        "loop-status" => Frame::LoopStatus(LoopStatus {
            state: get(f, "state") as u8,
            reason: get(f, "reason") as u8,
            oldest: get(f, "oldest") as u32,
            next: get(f, "next") as u32,
            link_loss_ms: get(f, "link_loss_ms") as u32,
        }),
        "cal-get" => Frame::CalGet,
        "cal-set" => Frame::CalSet(record_of(f)),
        "test-hold" => Frame::TestHold {
            v_uv: get(f, "v_uv") as i32,
            ms: get(f, "ms") as u32,
        },
        "sense-every" => Frame::SenseEvery {
            every: get(f, "every") as u16,
        },
        "cal-info" => Frame::CalInfo(CalInfo {
            source: get(f, "source") as u8,
            layout: get(f, "layout") as u8,
            features: get(f, "features") as u8,
            seq: get(f, "seq") as u32,
            record: record_of(f),
        }),
        "sense" => Frame::Sense(Sense {
            origin: get(f, "origin") as u8,
            seq: get(f, "seq") as u32,
            elapsed_us: get(f, "elapsed_us") as u32,
            dac_code: get(f, "dac_code") as u16,
            v_cmd_uv: get(f, "v_cmd_uv") as i32,
            v_sense_uv: get(f, "v_sense_uv") as i32,
            i_sense_ua: get(f, "i_sense_ua") as i32,
            flags: get(f, "flags") as u8,
        }),
        "hold-end" => Frame::HoldEnd(HoldEnd {
            reason: get(f, "reason") as u8,
            about: get(f, "about") as u8,
            elapsed_us: get(f, "elapsed_us") as u32,
        }),
        other => panic!("unknown frame kind {other}"),
    }
}

/// The frames of an answer: `none`, or frame specs separated by `;`.
fn answers(tokens: &[&str]) -> Vec<Frame> {
    if tokens == ["none"] {
        return Vec::new();
    }
    tokens
        .split(|t| *t == ";")
        .map(|spec| parse_spec(spec).0)
        .collect()
}

/// A frame spec `KIND k=v …` (the tokens up to `wire=` or the end).
fn parse_spec<'a>(tokens: &[&'a str]) -> (Frame, Fields<'a>) {
    let f = fields(&tokens[1..]);
    (frame_of(tokens[0], &f), f)
}

fn vectors_text() -> String {
    std::fs::read_to_string(repo_file("firmware/test/vectors.txt")).unwrap()
}

/// Lines of the vectors file as (line number, tokens), comments and blanks left out.
fn vector_lines(text: &str) -> Vec<(usize, Vec<&str>)> {
    text.lines()
        .enumerate()
        .filter_map(|(i, l)| {
            let l = l.split('#').next().unwrap().trim();
            (!l.is_empty()).then(|| (i + 1, l.split_whitespace().collect()))
        })
        .collect()
}

#[test]
fn crc_and_cobs_match_the_shared_vectors() {
    let _rt = realtime();
    let text = vectors_text();
    let (mut crcs, mut cobs) = (0, 0);
    for (no, t) in vector_lines(&text) {
        match t[0] {
            "crc32c" => {
                let f = fields(&t[1..]);
                let data = match f.get("ascii") {
                    Some(a) => a.as_bytes().to_vec(),
                    None => hex(f["hex"]),
                };
                assert_eq!(crc32c(&data) as i128, get(&f, "crc"), "line {no}");
                crcs += 1;
            }
            "cobs" => {
                let f = fields(&t[1..]);
                let (raw, enc) = (hex(f["raw"]), hex(f["enc"]));
                let mut out = Vec::new();
                cobs_encode(&raw, &mut out);
                assert_eq!(to_hex(&out), to_hex(&enc), "line {no}");
                let mut back = Vec::new();
                cobs_decode(&enc, &mut back).unwrap();
                assert_eq!(back, raw, "line {no}");
                cobs += 1;
            }
            _ => {}
        }
    }
    assert!(
        crcs >= 6 && cobs >= 12,
        "{crcs} CRC and {cobs} COBS vectors"
    );
}

#[test]
fn frames_match_the_shared_vectors() {
    let _rt = realtime();
    let text = vectors_text();
    let mut blessed = String::new();
    let mut n = 0;
    for (i, line) in text.lines().enumerate() {
        let t: Vec<&str> = line.split_whitespace().collect();
        // `frame-cal`: the frames of §15, checked alike (§15.8 has them by hand, so they are
        // not among §13's generated examples).
        if t.first() != Some(&"frame") && t.first() != Some(&"frame-cal") {
            blessed += line;
            blessed.push('\n');
            continue;
        }
        let at = t.iter().position(|w| w.starts_with("wire=")).unwrap();
        let (frame, _) = parse_spec(&t[1..at]);
        let wire = frame.to_wire();
        if bless() {
            blessed += &format!("{} wire={}\n", t[..at].join(" "), to_hex(&wire));
            continue;
        }
        let want = hex(&t[at][5..]);
        assert_eq!(to_hex(&wire), to_hex(&want), "line {}", i + 1);
        let got = decode_frame(&want[..want.len() - 1], &mut Vec::new());
        assert_eq!(got, Ok(frame), "line {}", i + 1);
        n += 1;
    }
    if bless() {
        write_atomically(&repo_file("firmware/test/vectors.txt"), &blessed);
    } else {
        assert!(n >= 11, "only {n} frame vectors");
    }
}

#[test]
fn rejects_and_streams_match_the_shared_vectors() {
    let _rt = realtime();
    let text = vectors_text();
    let mut n = 0;
    for (no, t) in vector_lines(&text) {
        let f = || fields(&t[1..]);
        match t[0] {
            "reject" => {
                let f = f();
                let mut got = Vec::new();
                Decoder::new().push(&hex(f["wire"]), |r| got.push(r));
                assert_eq!(got.len(), 1, "line {no}: {got:?}");
                let ok = matches!(
                    (f["why"], got[0]),
                    ("crc", Err(FrameError::Crc { .. }))
                        | ("cobs", Err(FrameError::Cobs))
                        | ("short", Err(FrameError::TooShort))
                        | ("long", Err(FrameError::TooLong))
                        | ("unknown", Err(FrameError::UnknownType { .. }))
                        | ("length", Err(FrameError::BadLength { .. }))
                );
                assert!(ok, "line {no}: want {}, got {:?}", f["why"], got[0]);
                n += 1;
            }
            "stream" => {
                let f = f();
                let (mut frames, mut errors) = (0, 0);
                Decoder::new().push(&hex(f["hex"]), |r| match r {
                    Ok(_) => frames += 1,
                    Err(_) => errors += 1,
                });
                assert_eq!(
                    (frames, errors),
                    (get(&f, "frames"), get(&f, "errors")),
                    "line {no}"
                );
                n += 1;
            }
            _ => {}
        }
    }
    assert!(n >= 7, "only {n} reject/stream vectors");
}

/// One `dev` line's event on the device; the frames it answers, in order. A tick or a `send`
/// of a looping device sends from its ring as far as `room=` bytes take (no `room=`: all),
/// a tick's own answer (a fatal ERROR) after those.
fn device_event(
    d: &mut Device,
    flash: &AtomicBool,
    now: u32,
    ev: &[&str],
    no: usize,
) -> Vec<Frame> {
    let f = || fields(&ev[1..]);
    let room = |f: &Fields| {
        f.get("room")
            .map_or(usize::MAX, |_| get(f, "room") as usize)
    };
    let mut out = Vec::new();
    match ev[0] {
        "rx" => {
            let answer = d.on_frame(now, &parse_spec(&ev[1..]).0);
            d.take_before(&mut out); // a hold's HOLD_END before the frame's answer
            out.extend(answer);
        }
        "bad" => d.on_bad_frame(),
        "malformed" => {
            let f = f();
            let answer = d.on_malformed(get(&f, "kind") as u8, get(&f, "len") as usize);
            d.take_before(&mut out);
            out.extend(answer);
        }
        "flash" => flash.store(get(&f(), "ok") != 0, Ordering::SeqCst),
        // In a hold: its end or its SENSE, the readings the core's (not measured).
        "service" if d.holding() => d.service_hold(
            now,
            |_| OutputReading {
                v_sense_uv: cal::NOT_MEASURED,
                i_sense_ua: cal::NOT_MEASURED,
                flags: 0,
            },
            &mut out,
        ),
        "tick" => {
            let f = f();
            let answer = d.tick(now, get(&f, "y") as i32, get(&f, "over") != 0);
            d.transmit(room(&f), &mut out);
            out.extend(answer);
        }
        "send" => d.transmit(room(&f()), &mut out),
        "service" => out.extend(d.service(now)),
        "seek" => d.seek_seq(get(&f(), "seq") as u32),
        "fault" => {
            let f = f();
            out.push(d.fault(get(&f, "code") as u8, get(&f, "detail") as u32));
        }
        other => panic!("line {no}: unknown event {other}"),
    }
    out
}

/// The shared scenario's store: it keeps nothing, and fails while the flag is clear.
struct ScenarioStore(Arc<AtomicBool>);

impl CalStore for ScenarioStore {
    fn store(&mut self, _: &CalInfo) -> Result<(), String> {
        if self.0.load(Ordering::SeqCst) {
            Ok(())
        } else {
            Err("the scenario's flash fails".into())
        }
    }
}

#[test]
fn device_core_follows_the_shared_scenario() {
    let _rt = realtime();
    let text = vectors_text();
    let mut dev: Option<Device> = None;
    let (mut n, mut loop_steps) = (0, 0);
    let flash_ok = Arc::new(AtomicBool::new(true));
    for (no, t) in vector_lines(&text) {
        match t[0] {
            // A LOOP device with the extension CAL: the reference board's build record, both
            // sense channels, a store that succeeds until `flash ok=0`.
            "dev-init-cal" => {
                let f = fields(&t[1..]);
                flash_ok.store(true, Ordering::SeqCst);
                let info = CalInfo {
                    source: cal::SOURCE_BUILD,
                    layout: cal::LAYOUT,
                    features: cal::FEATURE_VOLTAGE | cal::FEATURE_CURRENT,
                    seq: 0,
                    record: CalRecord::build_default(),
                };
                dev = Some(
                    Device::with_loop(
                        identity(&f),
                        Box::new(CoreProgram::new()),
                        get(&f, "ring") as u32,
                    )
                    .with_cal(info, Box::new(ScenarioStore(flash_ok.clone()))),
                );
            }
            "dev-init" => dev = Some(Device::new(identity(&fields(&t[1..])))),
            // A device with the extension LOOP, the core's loop and a ring of `ring=` samples.
            "dev-init-loop" => {
                let f = fields(&t[1..]);
                let ring = get(&f, "ring") as u32;
                dev = Some(Device::with_loop(
                    identity(&f),
                    Box::new(CoreProgram::new()),
                    ring,
                ));
            }
            "dev-check" => {
                let d = dev.as_ref().unwrap();
                let f = fields(&t[1..]);
                assert_eq!(d.dac_uv() as i128, get(&f, "dac_uv"), "line {no}");
                assert_eq!(d.streaming() as i128, get(&f, "streaming"), "line {no}");
                if f.contains_key("looping") {
                    assert_eq!(d.looping() as i128, get(&f, "looping"), "line {no}");
                }
            }
            "dev" => {
                let d = dev.as_mut().unwrap();
                let now = num(t[1].strip_prefix("now=").unwrap()) as u32;
                let arrow = t.iter().position(|w| *w == "=>").unwrap();
                let want = answers(&t[arrow + 1..]);
                let got = device_event(d, &flash_ok, now, &t[2..arrow], no);
                assert_eq!(got, want, "line {no}");
                n += 1;
                loop_steps += usize::from(d.capabilities().is_some());
            }
            _ => {}
        }
    }
    assert!(n >= 40, "only {n} device steps");
    assert!(loop_steps >= 40, "only {loop_steps} steps of a LOOP device");
}

// ---------------------------------------------------------------- docs/protocol.md

const BEGIN: &str =
    "<!-- BEGIN GENERATED EXAMPLES (tests/integration/serial.rs; PPY_BLESS=1 to update) -->";
const END: &str = "<!-- END GENERATED EXAMPLES -->";

/// Field names and sizes of each payload, in order after the type byte.
fn layout(kind: &str) -> &'static [(&'static str, usize)] {
    match kind {
        "hello" => &[("version", 1)],
        "configure" => &[("period_us", 4)],
        "start" | "stop" => &[],
        "set" => &[("seq", 4), ("v_uv", 4)],
        "heartbeat" | "heartbeat-echo" => &[("nonce", 4)],
        "id" => &[
            ("version", 1),
            ("fw_major", 1),
            ("fw_minor", 1),
            ("fw_patch", 1),
            ("serial", 16),
            ("max_rate_hz", 4),
            ("v_min_uv", 4),
            ("v_max_uv", 4),
            ("y_pm_per_count", 4),
        ],
        "ack" => &[("of", 1)],
        "sample" => &[
            ("seq", 4),
            ("t_us", 8),
            ("y", 4),
            ("v_uv", 4),
            ("status", 2),
        ],
        "error" => &[("code", 1), ("about", 1), ("detail", 4)],
        "caps" | "loop-start" | "loop-status?" => &[],
        "loop-param" => &[("index", 2), ("value", 8)],
        "loop-ack" => &[("next", 4), ("resend", 1)],
        "caps-info" => &[
            ("caps", 4),
            ("ring_samples", 4),
            ("max_loop_rate_hz", 4),
            ("n_params", 2),
        ],
        "loop-sample" => layout("sample"),
        "loop-sample-est" => &[
            ("seq", 4),
            ("t_us", 8),
            ("y", 4),
            ("v_uv", 4),
            ("status", 2),
            ("theta0", 4),
            ("theta1", 4),
            ("theta2", 4),
            ("theta3", 4),
            ("trace_p", 4),
        ],
        "loop-status" => &[
            ("state", 1),
            ("reason", 1),
            ("oldest", 4),
            ("next", 4),
            ("link_loss_ms", 4),
        ],
        _ => panic!("no layout for {kind}"),
    }
}

/// A frame's name as docs/protocol.md spells it (the vectors' kinds are short, lower case).
fn frame_name(kind: &str) -> &'static str {
    match kind {
        "hello" => "HELLO",
        "configure" => "CONFIGURE",
        "start" => "START",
        "stop" => "STOP",
        "set" => "SET_VOLTAGE",
        "heartbeat" => "HEARTBEAT",
        "id" => "ID",
        "ack" => "ACK",
        "sample" => "SAMPLE",
        "heartbeat-echo" => "HEARTBEAT_ECHO",
        "error" => "ERROR",
        "caps" => "CAPS",
        "loop-param" => "LOOP_PARAM",
        "loop-start" => "LOOP_START",
        "loop-ack" => "LOOP_ACK",
        "loop-status?" => "LOOP_STATUS?",
        "caps-info" => "CAPS_INFO",
        "loop-sample" => "LOOP_SAMPLE",
        "loop-sample-est" => "LOOP_SAMPLE_EST",
        "loop-status" => "LOOP_STATUS",
        _ => panic!("no name for {kind}"),
    }
}

fn render_examples(text: &str) -> String {
    let mut out = String::new();
    for (_, t) in vector_lines(text) {
        if t[0] != "frame" {
            continue;
        }
        let at = t.iter().position(|w| w.starts_with("wire=")).unwrap();
        let (frame, f) = parse_spec(&t[1..at]);
        let payload = frame.payload();
        let crc = crc32c(&payload);
        let wire = frame.to_wire();
        out += &format!(
            "**{} (0x{:02x})**: `{}`\n\n```text\n",
            frame_name(t[1]),
            frame.kind(),
            t[1..at].join(" ")
        );
        let mut rows = vec![(spaced(&payload[..1]), "type".to_string())];
        let mut off = 1;
        for (name, size) in layout(t[1]) {
            rows.push((
                spaced(&payload[off..off + size]),
                format!("{name} = {}", f[name]),
            ));
            off += size;
        }
        assert_eq!(off, payload.len(), "layout of {}", t[1]);
        let width = rows.iter().map(|r| r.0.len()).max().unwrap().min(23);
        for (i, (bytes, what)) in rows.iter().enumerate() {
            let head = if i == 0 { "payload" } else { "" };
            if bytes.len() > width {
                out += &format!("{head:<9}{bytes}\n{:<9}{:<width$}  {what}\n", "", "");
            } else {
                out += &format!("{head:<9}{bytes:<width$}  {what}\n");
            }
        }
        out += &format!(
            "{:<9}{:<width$}  CRC-32C = 0x{crc:08x}, little-endian\n",
            "crc",
            spaced(&crc.to_le_bytes())
        );
        out += &format!(
            "wire     {}   ({} bytes)\n```\n\n",
            spaced(&wire),
            wire.len()
        );
    }
    out
}

#[test]
fn protocol_doc_examples_are_the_encoders_output() {
    let _rt = realtime();
    let path = repo_file("docs/protocol.md");
    let doc = std::fs::read_to_string(&path).unwrap();
    let (Some(b), Some(e)) = (doc.find(BEGIN), doc.find(END)) else {
        panic!("docs/protocol.md lacks the generated-examples markers");
    };
    let body = render_examples(&vectors_text());
    let region = &doc[b + BEGIN.len()..e];
    let want = format!("\n\n{body}");
    if bless() {
        let new = format!("{}{want}{}", &doc[..b + BEGIN.len()], &doc[e..]);
        write_atomically(&path, &new);
        return;
    }
    assert!(
        region == want,
        "docs/protocol.md examples differ from the encoder; run PPY_BLESS=1 cargo test --release --test integration protocol_doc"
    );
    // The doc's check value and CRC parameters are the implementation's.
    assert!(doc.contains("0xE3069283") && crc32c(b"123456789") == 0xE306_9283);
}

// ---------------------------------------------------------------- the decoder under abuse

fn all_kinds(rng: &mut StdRng) -> Frame {
    match rng.random_range(0..16) {
        0 => Frame::Hello {
            version: rng.random(),
        },
        1 => Frame::Configure {
            period_us: rng.random(),
        },
        2 => Frame::Start,
        3 => Frame::Stop,
        4 => Frame::SetVoltage {
            seq: rng.random(),
            v_uv: rng.random(),
        },
        5 => Frame::Heartbeat {
            nonce: rng.random(),
        },
        6 => Frame::Id(Identity {
            version: rng.random(),
            firmware: rng.random(),
            serial: rng.random(),
            max_rate_hz: rng.random(),
            v_min_uv: rng.random(),
            v_max_uv: rng.random(),
            y_pm_per_count: rng.random(),
        }),
        7 => Frame::Ack { of: rng.random() },
        8 => Frame::HeartbeatEcho {
            nonce: rng.random(),
        },
        9 => Frame::Error {
            code: rng.random(),
            about: rng.random(),
            detail: rng.random(),
        },
        // Extension LOOP, floats as any bit pattern.
        10 => Frame::LoopParam {
            index: rng.random(),
            value: f64::from_bits(rng.random()),
        },
        11 => Frame::LoopAck {
            next: rng.random(),
            resend: rng.random(),
        },
        12 => Frame::CapsInfo(Capabilities {
            caps: rng.random(),
            ring_samples: rng.random(),
            max_loop_rate_hz: rng.random(),
            n_params: rng.random(),
        }),
        13 => Frame::LoopSampleEst(
            SampleFrame {
                seq: rng.random(),
                t_us: rng.random(),
                y: rng.random(),
                v_uv: rng.random(),
                status: rng.random(),
            },
            LoopEstimate {
                theta: [(); 4].map(|_| f32::from_bits(rng.random())),
                trace_p: f32::from_bits(rng.random()),
            },
        ),
        14 => Frame::LoopStatus(LoopStatus {
            state: rng.random(),
            reason: rng.random(),
            oldest: rng.random(),
            next: rng.random(),
            link_loss_ms: rng.random(),
        }),
        _ => Frame::Sample(SampleFrame {
            seq: rng.random(),
            t_us: rng.random(),
            y: rng.random(),
            v_uv: rng.random(),
            status: rng.random(),
        }),
    }
}

/// Every frame the decoder yields must be a CRC-valid frame whose encoding is in the input.
fn check_yield(input: &[u8], frame: &Frame) {
    let w = frame.to_wire();
    let body = &w[..w.len() - 1];
    assert!(
        input.windows(body.len()).any(|win| win == body),
        "decoded {frame:?}, which is not in the input"
    );
}

#[test]
fn random_bytes_never_panic_and_never_yield_a_frame() {
    let _rt = realtime();
    let mut rng = StdRng::seed_from_u64(1);
    let mut yielded = 0;
    for round in 0..300 {
        let len = rng.random_range(0..4000);
        // Some rounds are mostly zeros and small codes, where COBS parsing is busiest.
        let input: Vec<u8> = (0..len)
            .map(|_| match round % 3 {
                0 => rng.random(),
                1 => rng.random_range(0..8),
                _ => [0u8, 1, 2, 0xFF][rng.random_range(0..4)],
            })
            .collect();
        let mut dec = Decoder::new();
        for chunk in input.chunks(rng.random_range(1..64)) {
            dec.push(chunk, |r| {
                if let Ok(f) = r {
                    check_yield(&input, &f);
                    yielded += 1;
                }
            });
        }
    }
    assert_eq!(yielded, 0, "random bytes passed a CRC-32C");
}

#[test]
fn mutated_streams_yield_only_frames_that_were_sent() {
    let _rt = realtime();
    let mut rng = StdRng::seed_from_u64(2);
    let (mut sent_total, mut got_total, mut mutations) = (0usize, 0usize, 0usize);
    for _ in 0..200 {
        let frames: Vec<Frame> = (0..50).map(|_| all_kinds(&mut rng)).collect();
        let sent: HashSet<Vec<u8>> = frames.iter().map(|f| f.to_wire()).collect();
        let mut stream: Vec<u8> = frames.iter().flat_map(|f| f.to_wire()).collect();
        let m = rng.random_range(1..20);
        for _ in 0..m {
            let at = rng.random_range(0..stream.len());
            match rng.random_range(0..4) {
                0 => stream[at] ^= 1 << rng.random_range(0..8),
                1 => stream[at] = rng.random(),
                2 => {
                    stream.remove(at);
                }
                _ => stream.insert(at, rng.random()),
            }
        }
        mutations += m;
        let mut dec = Decoder::new();
        for chunk in stream.chunks(rng.random_range(1..100)) {
            dec.push(chunk, |r| {
                if let Ok(f) = r {
                    assert!(sent.contains(&f.to_wire()), "a mutated frame passed: {f:?}");
                    check_yield(&stream, &f);
                    got_total += 1;
                }
            });
        }
        sent_total += frames.len();
    }
    // Each mutation costs at most two frames (it can merge two into one bad one).
    assert!(
        got_total + 2 * mutations >= sent_total,
        "{got_total} of {sent_total}"
    );
    assert!(got_total < sent_total);
}

// ---------------------------------------------------------------- end to end over a pty

/// The tests here run [`realtime_slots`] at a time: the real-time ones measure timing on a
/// shared 2-core machine, and the others (fuzzing, the binary) would take the CPU they need.
/// Of the loop on the device's end-to-end tests (`device_loop`), those that judge the host's
/// timing take it too; those that judge none take [`untimed_device_runs`].
static REALTIME: Queue = Queue {
    state: Mutex::new(Turns {
        realtime: 0,
        untimed: 0,
    }),
    changed: Condvar::new(),
};

/// How many real-time tests run at once: 2, or `PPYBENCH_TEST_REALTIME_SLOTS`. A real-time
/// test is a host and an emulated device at 1 kHz, mostly asleep; what takes its timing is
/// the CPU the rest of the suite computes with, which it shares either way. One at a time, the
/// queue's ~80 s ended the integration run ~20 s after every other test; two at a time it
/// ends with them (docs/performance.md, "Two real-time tests at a time"), with no more tests
/// NOT JUDGED. `PPYBENCH_TEST_REALTIME_SLOTS=1` runs them one at a time.
fn realtime_slots() -> usize {
    static SLOTS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *SLOTS.get_or_init(|| {
        std::env::var("PPYBENCH_TEST_REALTIME_SLOTS")
            .ok()
            .and_then(|s| s.trim().parse().ok())
            .filter(|&n| n >= 1)
            .unwrap_or(REALTIME_SLOTS)
    })
}

const REALTIME_SLOTS: usize = 2;

/// The real-time queue: [`realtime_slots`] real-time tests at a time, or any number of
/// untimed device runs.
/// An untimed run joins those running even while a real-time test waits (std's `RwLock`
/// makes a reader wait behind a waiting writer): the few untimed runs, which libtest starts
/// near the suite's beginning, then share one window of the queue instead of two or three.
struct Queue {
    state: Mutex<Turns>,
    changed: Condvar,
}

struct Turns {
    realtime: usize,
    untimed: usize,
}

impl Queue {
    fn turns(&self) -> MutexGuard<'_, Turns> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn wait_until(&self, free: impl Fn(&Turns) -> bool) -> MutexGuard<'_, Turns> {
        let mut turns = self.turns();
        while !free(&turns) {
            turns = self.changed.wait(turns).unwrap_or_else(|e| e.into_inner());
        }
        turns
    }
}

/// A turn in the queue, given back when dropped (a failed test's too).
pub(crate) struct Turn {
    realtime: bool,
}

impl Drop for Turn {
    fn drop(&mut self) {
        let mut turns = REALTIME.turns();
        if self.realtime {
            turns.realtime -= 1;
        } else {
            turns.untimed -= 1;
        }
        REALTIME.changed.notify_all();
    }
}

/// A turn in the real-time queue: at most [`realtime_slots`] real-time tests at once, this
/// one included, and no untimed device run beside them.
pub(crate) fn realtime() -> Turn {
    let slots = realtime_slots();
    REALTIME
        .wait_until(|t| t.realtime < slots && t.untimed == 0)
        .realtime += 1;
    Turn { realtime: true }
}

/// For a test that runs emulated devices at 1 kHz but judges no timing (the device's loop,
/// held to the simulated plant): any number of these at once, never beside a real-time test,
/// whose timing their devices would take.
pub(crate) fn untimed_device_runs() -> Turn {
    REALTIME.wait_until(|t| t.realtime == 0).untimed += 1;
    Turn { realtime: false }
}

/// y' = (K v − y)/τ with K = 2 mm/V, τ = 20 ms, exactly discretised for a held voltage.
struct FirstOrder {
    a: f64,
    y: f64,
    v: f64,
    h: f64,
    k: u64,
    awaiting: bool,
}

const GAIN: f64 = 2.0;
const TAU: f64 = 0.02;

impl FirstOrder {
    fn new(rate: f64) -> FirstOrder {
        FirstOrder {
            a: (-1.0 / (rate * TAU)).exp(),
            y: 0.0,
            v: 0.0,
            h: 1.0 / rate,
            k: 0,
            awaiting: false,
        }
    }

    fn step(&mut self, v: f64) {
        self.y = self.a * self.y + (1.0 - self.a) * GAIN * v;
        self.k += 1;
    }
}

impl Plant for FirstOrder {
    fn sample_rate_hz(&self) -> f64 {
        1.0 / self.h
    }
    fn describe(&self) -> String {
        "first-order test plant".into()
    }
    fn next_sample(&mut self) -> Result<Sample, PlantError> {
        if self.awaiting {
            self.step(self.v);
        }
        self.awaiting = true;
        Ok(Sample {
            t_s: self.k as f64 * self.h,
            y_mm: self.y,
            flags: 0,
        })
    }
    fn apply(&mut self, volts: f64) -> Result<f64, PlantError> {
        self.v = volts;
        self.step(volts);
        self.awaiting = false;
        Ok(volts)
    }
    fn shutdown(&mut self) -> Result<(), PlantError> {
        Ok(())
    }
}

struct Bench {
    path: String,
    monitor: Arc<Monitor>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<RunReport>>>,
}

impl Bench {
    fn new(faults: Faults) -> Bench {
        let mut cfg = emulator_config(&Profile::default());
        cfg.faults = faults;
        Bench::with_config(cfg)
    }

    /// An emulator with its own identity (output range) as well as faults.
    fn with_config(mut cfg: EmulatorConfig) -> Bench {
        cfg.seed = 7;
        let factory: PlantFactory =
            Box::new(|rate| Ok(Box::new(FirstOrder::new(rate)) as Box<dyn Plant>));
        let mut emu = Emulator::new(cfg, factory).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        Bench {
            path: emu.slave_path().to_string(),
            monitor: emu.monitor(),
            stop,
            thread: Some(std::thread::spawn(move || emu.run(&flag))),
        }
    }

    /// The host side with the driver's own settings (a stall is 100 ms without a sample).
    fn open(&self, rate: f64) -> SerialPlant {
        SerialPlant::open(&self.path, 115_200, &SerialConfig::new(rate)).unwrap()
    }

    /// The host side for a test that is not about stalls: a scheduling gap of a starved
    /// machine (100 ms and more have been seen on a busy 2-core box) is not taken for one.
    fn open_patient(&self, rate: f64) -> SerialPlant {
        let cfg = SerialConfig {
            stall_timeout: Duration::from_secs(2),
            ..SerialConfig::new(rate)
        };
        SerialPlant::open(&self.path, 115_200, &cfg).unwrap()
    }

    /// The host side with its own settings (the rate of `cfg` is the one asked).
    fn open_with(&self, cfg: &SerialConfig) -> SerialPlant {
        SerialPlant::open(&self.path, 115_200, cfg).unwrap()
    }

    fn finish(mut self) -> RunReport {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap().unwrap()
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn stop_reason(err: &PlantError) -> PlantStop {
    err.stop()
        .unwrap_or_else(|| panic!("not a PlantStop: {err:#}"))
        .clone()
}

fn soak_seconds() -> f64 {
    std::env::var("PPY_SERIAL_SOAK_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2.0)
}

#[test]
fn streams_at_1khz_answering_every_sample() {
    let _rt = realtime();
    let bench = Bench::new(Faults::default());
    let mut plant = bench.open_patient(1000.0);
    assert!(
        plant.describe().contains("PPYBENCH-EMU"),
        "{}",
        plant.describe()
    );
    assert_eq!(plant.sample_rate_hz(), 1000.0);
    let n = (soak_seconds() * 1000.0) as u64;
    let mut y_model = FirstOrder::new(1000.0);
    let mut late = 0;
    let clock = crate::common::skip::Clock::watch();
    let started = Instant::now();
    for k in 0..n {
        let s = plant.next_sample().unwrap();
        assert_eq!(s.flags & (flags::MISSING | flags::CORRUPT), 0, "sample {k}");
        assert!(
            (s.t_s - k as f64 * 1e-3).abs() < 1e-9,
            "sample {k} at {}",
            s.t_s
        );
        let report = plant.last_report().unwrap();
        assert_eq!(report.seq as u64, k);
        // Check the physics through the link: the voltage the device held, stepped here.
        if k > 0 {
            y_model.apply(report.v_applied).unwrap();
        }
        let want = y_model.next_sample().unwrap().y_mm;
        assert!(
            (s.y_mm - want).abs() <= 0.5e-5 + 1e-9,
            "sample {k}: {} vs {want}",
            s.y_mm
        );
        if s.flags & flags::LATE != 0 {
            late += 1;
        }
        let v = 0.5 * (2.0 * std::f64::consts::PI * 5.0 * s.t_s).sin();
        let applied = plant.apply(v).unwrap();
        assert!((applied - v).abs() <= 0.5e-6);
    }
    let wall = started.elapsed().as_secs_f64();
    let c = plant.counters();
    let host = plant.answer_latency();
    plant.shutdown().unwrap();
    plant.shutdown().unwrap();
    let report = bench.finish();
    eprintln!(
        "1 kHz over a pty: {n} samples in {wall:.3} s = {:.1} Hz; {late} answered late; \
         host processing {host}; device-side answer round trip {}; tick lateness {}",
        n as f64 / wall,
        report.answer_rtt,
        report.tick_lateness
    );
    assert_eq!(c.missing_samples, 0);
    assert_eq!(c.crc_errors, 0);
    assert_eq!(c.sequence_gaps, 0);
    assert_eq!(c.late_answers, late);
    assert!(report.counters.commands >= n);
    assert!(report.counters.samples_sent >= n);
    assert!(!report.counters.streaming && report.counters.dac_uv == 0);
    // Device-timed: the host keeps up with the device clock, not with its own sleeps; and
    // late answers are a scheduling matter on a busy machine, while a wrong answer sequence
    // would make every one of them late: at most half may be late, as in the batch-one pair
    // over the line. A quarter was too tight: in the suite, at rest, a run once had 654 of
    // 2000 late (the host held back ~1 ms at a time, p99 3.8 ms) while its watcher lost under
    // a quarter of a second; six more runs had 10-63. Both are judged when the machine gave this
    // test its time, kept the device's own 1 ms ticks (the emulator runs here too) and carried
    // the median answer back within a period. (A wrong answer sequence leaves the round trip
    // unmeasured, and is still judged.)
    let kept_time = clock.kept_time(
        "1 kHz over a pty",
        "the wall time and the late answers",
        Duration::from_millis(250),
    );
    if !kept_time {
        return;
    }
    assert!(wall < n as f64 * 1e-3 + 0.5, "{wall} s for {n} samples");
    if report.tick_lateness.p50_us <= STARVED_TICK_P50_US
        && report.answer_rtt.p50_us <= STARVED_RTT_P50_US
    {
        assert!(late * 2 <= n, "{late} of {n} answered late");
    } else {
        crate::common::skip::skip(
            "1 kHz over a pty: late answers",
            &format!(
                "machine starved (device ticks late by {} µs, answers back after {} µs, at p50)",
                report.tick_lateness.p50_us, report.answer_rtt.p50_us
            ),
            crate::common::skip::Need::Host,
        );
    }
}

/// Device ticks later than this at the median mean the machine cannot keep a 1 ms clock.
const STARVED_TICK_P50_US: u64 = 500;
/// A device-side answer round trip longer than one period at the median: the same.
const STARVED_RTT_P50_US: u64 = 1000;

#[test]
fn dropped_samples_come_out_missing_in_order() {
    let _rt = realtime();
    let bench = Bench::new(Faults {
        drop: 0.05,
        ..Faults::default()
    });
    let mut plant = bench.open_patient(1000.0);
    let mut missing = 0;
    for k in 0..1000u64 {
        let s = plant.next_sample().unwrap();
        assert!((s.t_s - k as f64 * 1e-3).abs() < 1e-9, "sample {k}");
        if s.flags & flags::MISSING != 0 {
            assert!(s.y_mm.is_nan() && s.is_missing());
            assert_eq!(s.flags & flags::CORRUPT, 0, "dropped, not corrupted");
            missing += 1;
        } else {
            assert!(s.y_mm.is_finite());
        }
        plant.apply(0.2).unwrap();
    }
    let c = plant.counters();
    plant.shutdown().unwrap();
    let dropped = bench.finish().counters.samples_dropped;
    assert!(
        missing >= 20,
        "{missing} missing of 1000 at a 5 % drop rate"
    );
    assert_eq!(c.missing_samples, missing);
    assert!(c.sequence_gaps >= 1 && c.sequence_gaps <= missing);
    // The device may drop a few more between the last sample read and STOP.
    assert!(
        dropped >= missing && dropped <= missing + 10,
        "{dropped} vs {missing}"
    );
    assert_eq!(c.crc_errors, 0);
    // A dropped sample is never answered in time, so the next one reports a late answer.
    assert!(c.late_answers >= c.sequence_gaps - 1, "{c:?}");
}

#[test]
fn corrupted_frames_are_counted_and_flagged() {
    let _rt = realtime();
    let bench = Bench::new(Faults {
        corrupt: 0.05,
        ..Faults::default()
    });
    let mut plant = bench.open_patient(1000.0);
    let (mut corrupt, mut missing) = (0, 0);
    for k in 0..1000u64 {
        let s = plant.next_sample().unwrap();
        assert!((s.t_s - k as f64 * 1e-3).abs() < 1e-9, "sample {k}");
        if s.flags & flags::CORRUPT != 0 {
            corrupt += 1;
        }
        if s.flags & flags::MISSING != 0 {
            assert!(s.y_mm.is_nan());
            missing += 1;
        } else {
            // What gets through is what was sent: the plant never jumps.
            assert!(
                s.y_mm.is_finite() && s.y_mm.abs() < 0.5,
                "sample {k}: {}",
                s.y_mm
            );
        }
        plant.apply(0.1).unwrap();
    }
    let c = plant.counters();
    plant.shutdown().unwrap();
    let sent_corrupt = bench.finish().counters.samples_corrupted;
    assert!(c.crc_errors >= 20, "{c:?}");
    assert!(
        corrupt >= 20 && corrupt <= missing,
        "{corrupt} corrupt, {missing} missing"
    );
    assert_eq!(c.missing_samples, missing);
    assert!(
        c.crc_errors <= 2 * sent_corrupt,
        "{c:?} for {sent_corrupt} corrupted"
    );
}

/// Issue 20, U12: every sample frame corrupted (a wrong baud rate, a bad cable) was reported
/// as a stall, as if the device had stopped. It is a corrupt link, with the counts.
#[test]
fn a_link_that_corrupts_every_frame_is_named_as_such_not_as_a_stall() {
    let _rt = realtime();
    let bench = Bench::new(Faults {
        corrupt: 1.0,
        ..Faults::default()
    });
    let mut plant = bench.open(1000.0);
    let err = plant
        .next_sample()
        .expect_err("a sample through a link that corrupts all");
    let PlantStop::Corrupt(why) = stop_reason(&err) else {
        panic!("not a corrupt link: {err:#}");
    };
    assert!(
        why.contains("no valid sample for") && why.contains("CRC errors"),
        "{why}"
    );
    let crc: u64 = why
        .split_once("): ")
        .and_then(|(_, t)| t.split(" CRC errors").next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no CRC count in {why}"));
    assert!(crc >= 50, "{why}");
    assert!(plant.counters().crc_errors >= crc, "{:?}", plant.counters());
    assert!(err.to_string().starts_with("corrupt link: "), "{err}");
    plant.shutdown().unwrap();
}

#[test]
fn a_stall_stops_within_200_ms_and_the_device_goes_to_0v() {
    let _rt = realtime();
    let bench = Bench::new(Faults {
        stall_after: Some(Duration::from_millis(300)),
        ..Faults::default()
    });
    let mut plant = bench.open(1000.0);
    let mut last_ok = Instant::now();
    let mut n = 0;
    let err = loop {
        match plant.next_sample() {
            Ok(_) => {
                last_ok = Instant::now();
                n += 1;
                plant.apply(1.0).unwrap();
            }
            Err(e) => break e,
        }
    };
    let after = last_ok.elapsed();
    assert!(matches!(stop_reason(&err), PlantStop::Stall(_)), "{err:#}");
    assert!(err.to_string().contains(&bench.path), "{err}");
    assert!(
        after >= Duration::from_millis(80) && after <= Duration::from_millis(200),
        "stall reported {after:?} after the last sample"
    );
    assert!((200..=320).contains(&n), "{n} samples before the stall");
    // Sticky: the run is over.
    assert!(plant.next_sample().is_err() && plant.apply(0.0).is_err());
    std::thread::sleep(Duration::from_millis(30));
    assert_eq!(
        bench.monitor.snapshot().dac_uv,
        0,
        "the device watchdog holds 0 V"
    );
    plant.shutdown().unwrap();
    let report = bench.finish();
    assert!(report.counters.watchdog_trips >= 1);
}

#[test]
fn a_hang_up_stops_at_once() {
    let _rt = realtime();
    // The host waits 2 s for a sample before it calls the line stalled, so a hang-up seen
    // within 200 ms is the hang-up's own path, not the stall timer's; a reader thread held
    // back for less than the stall timeout still sees the end of file, not a silence. What the
    // code needs is a few ms, the bound allows 200: a run is judged where the watcher lost
    // no more than 100 ms in all and no single 50 ms. (Against the default 100-ms stall
    // timer the slack was 20 ms, and the test went unjudged in 8 of ~20 suite runs.)
    let slack = Duration::from_millis(100);
    for attempt in 1..=3 {
        let (err, after, late) = hang_up_once();
        if late.starved(slack) && attempt < 3 {
            continue;
        }
        if late.judged("a_hang_up_stops_at_once", "a hang-up within 200 ms", slack) {
            assert!(
                matches!(stop_reason(&err), PlantStop::HangUp(_)),
                "{err:#} after {after:?} (attempt {attempt}, the watcher: {late:?})"
            );
            assert!(
                after <= Duration::from_millis(200),
                "hang-up seen after {after:?} (attempt {attempt}, the watcher: {late:?})"
            );
        }
        return;
    }
}

/// A device that hangs up 300 ms into a 1-kHz stream, read by a host whose stall timeout is
/// 2 s: the error the plant stopped with, how long after the last good sample, and how the
/// machine kept time until then.
fn hang_up_once() -> (PlantError, Duration, crate::common::skip::Lateness) {
    let clock = crate::common::skip::Clock::watch();
    let bench = Bench::new(Faults {
        hangup_after: Some(Duration::from_millis(300)),
        ..Faults::default()
    });
    let mut plant = bench.open_patient(1000.0);
    let mut last_ok = Instant::now();
    let err = loop {
        match plant.next_sample() {
            Ok(_) => {
                last_ok = Instant::now();
                // The hang-up may come between the sample and its answer: then it is the
                // answer that fails, with the same stop reason.
                if let Err(e) = plant.apply(1.0) {
                    break e;
                }
            }
            Err(e) => break e,
        }
    };
    let after = last_ok.elapsed();
    let late = clock.lateness();
    plant.shutdown().unwrap();
    let mut bench = bench;
    let report = bench.thread.take().unwrap().join().unwrap().unwrap();
    assert_eq!(report.exit, Exit::HungUp);
    (err, after, late)
}

#[test]
fn the_watchdog_drives_0v_when_the_host_goes_silent() {
    let _rt = realtime();
    let bench = Bench::new(Faults::default());
    let mut plant = bench.open(1000.0);
    for _ in 0..50 {
        plant.next_sample().unwrap();
        plant.apply(1.0).unwrap();
    }
    let silent_from = plant.last_report().unwrap().seq;
    // Samples keep coming; the host answers none of them.
    let mut first_zero = None;
    for _ in 0..300 {
        let s = plant.next_sample().unwrap();
        let r = plant.last_report().unwrap();
        let since = r.seq - silent_from;
        if r.v_applied == 0.0 && first_zero.is_none() {
            first_zero = Some(since);
            assert_ne!(r.status & 0x02, 0, "WATCHDOG status with 0 V");
        }
        if since >= 2 {
            assert_ne!(s.flags & flags::LATE, 0, "unanswered samples are late");
        }
        if first_zero.is_none() {
            assert!(
                (r.v_applied - 1.0).abs() < 1e-9,
                "holds 1 V before the watchdog"
            );
        }
    }
    let first_zero = first_zero.expect("the watchdog never tripped");
    // 100 ms at 1 kHz: the last SET arrived just after sample `silent_from`.
    assert!(
        (100..=115).contains(&first_zero),
        "0 V {first_zero} samples after the last answer"
    );
    assert_eq!(bench.monitor.snapshot().dac_uv, 0);
    // An answer re-arms it (on a loaded machine the first may land after the next sample).
    let mut rearmed = None;
    for _ in 0..50 {
        plant.next_sample().unwrap();
        let r = plant.last_report().unwrap();
        if (r.v_applied - 0.5).abs() < 1e-9 && r.status & 0x02 == 0 {
            rearmed = Some(r);
            break;
        }
        plant.apply(0.5).unwrap();
    }
    assert!(rearmed.is_some(), "answers did not re-arm the watchdog");
    // Silent for a second: the device gives up streaming, and says so.
    let t0 = Instant::now();
    let err = loop {
        if let Err(e) = plant.next_sample() {
            break e;
        }
    };
    let PlantStop::DeviceError(why) = stop_reason(&err) else {
        panic!("{err:#}")
    };
    assert!(why.contains("no command for 1 s"), "{why}");
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_millis(950) && waited <= Duration::from_millis(1500),
        "{waited:?}"
    );
    plant.shutdown().unwrap();
    assert!(!bench.finish().counters.streaming);
}

#[test]
fn shutdown_commands_0v_and_a_new_session_can_follow() {
    let _rt = realtime();
    let bench = Bench::new(Faults::default());
    let mut plant = bench.open_patient(500.0);
    for k in 0..20 {
        let s = plant.next_sample().unwrap();
        assert!((s.t_s - k as f64 * 2e-3).abs() < 1e-9);
        plant.apply(1.5).unwrap();
    }
    assert!(bench.monitor.snapshot().streaming);
    assert_eq!(bench.monitor.snapshot().dac_uv, 1_500_000);
    // Exclusive: a second host cannot open the port meanwhile.
    let busy = SerialPlant::open(&bench.path, 115_200, &SerialConfig::new(500.0))
        .err()
        .expect("a second open succeeded");
    assert!(busy.to_string().contains("busy"), "{busy:#}");
    plant.shutdown().unwrap();
    plant.shutdown().unwrap();
    let m = bench.monitor.snapshot();
    assert!(!m.streaming && m.dac_uv == 0, "{m:?}");
    assert!(plant.next_sample().is_err());
    drop(plant);
    let mut again = bench.open_patient(1000.0);
    let s = again.next_sample().unwrap();
    assert_eq!(s.t_s, 0.0, "a new session starts at sample 0");
    again.apply(0.0).unwrap();
    drop(again);
    assert_eq!(bench.finish().counters.sessions, 2);
}

#[test]
fn nothing_answering_is_one_clear_error_naming_the_port() {
    let _rt = realtime();
    let (_master, slave) = serialport::TTYPort::pair().unwrap();
    use serialport::SerialPort;
    let path = slave.name().unwrap();
    let mut cfg = SerialConfig::new(1000.0);
    cfg.handshake_timeout = Duration::from_millis(300);
    let clock = crate::common::skip::Clock::watch();
    let t0 = Instant::now();
    let err = SerialPlant::open(&path, 115_200, &cfg)
        .err()
        .expect("opened a port where nothing answers");
    let waited = t0.elapsed();
    let msg = format!("{err:#}");
    assert!(msg.contains(&path) && msg.contains("no answer"), "{msg}");
    assert!(!msg.contains('\n'));
    // Never before the timeout; not much after it unless the machine withheld the time.
    assert!(waited >= Duration::from_millis(290), "{waited:?}");
    if clock.kept_time(
        "nothing_answering…",
        "the error within 0.8 s",
        Duration::from_millis(500),
    ) {
        assert!(waited < Duration::from_millis(800), "{waited:?}");
    }

    let gone = std::env::temp_dir().join("ppybench-no-such-port");
    let err = SerialPlant::open(gone.to_str().unwrap(), 115_200, &SerialConfig::new(1000.0))
        .err()
        .expect("opened a missing port");
    let msg = format!("{err:#}");
    assert!(
        msg.contains("no serial port") && msg.contains(gone.to_str().unwrap()),
        "{msg}"
    );
    assert!(!msg.contains('\n'));
}

#[test]
fn rates_a_v1_device_cannot_take_are_refused_before_anything_is_sent() {
    let _rt = realtime();
    let err = SerialPlant::open("unused", 115_200, &SerialConfig::new(2000.0))
        .err()
        .unwrap();
    assert!(err.to_string().contains("1000 Hz"), "{err}");
    // Issue 20, U12: 333 Hz is a period of 3003.003 µs, not a whole number: it once ran at
    // 333.000333 Hz though the docs said it is refused. Refused, naming the nearest rates.
    let err = SerialPlant::open("unused", 115_200, &SerialConfig::new(333.0))
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("not a whole number of µs")
            && err.contains("333.000333 Hz (3003 µs)")
            && err.contains("332.889481 Hz (3004 µs)"),
        "{err}"
    );
    assert_eq!(SerialConfig::new(1e6 / 3003.0).period_us().unwrap(), 3003);
    // Host bug 5: below 20 Hz the watchdog (100 ms) and the stall timeout cannot be fed.
    for rate in [5.0, 10.0] {
        let err = SerialPlant::open("unused", 115_200, &SerialConfig::new(rate))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("watchdog") && err.contains("20 Hz"), "{err}");
    }
    let mut p = Profile::default();
    p.plant.port = "unused".into();
    p.plant.sample_rate_hz = 50.0;
    p.plant.stall_timeout_s = 0.03;
    let err = SerialPlant::from_config(&p.plant)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("plant.stall_timeout_s"), "{err}");
    let mut p = Profile::default();
    p.plant.port = String::new();
    let err = SerialPlant::from_config(&p.plant).err().unwrap();
    assert!(err.to_string().contains("plant.port"), "{err}");
}

// ---------------------------------------------------------------- issue 18: the host bugs

fn blind(err: &PlantError) -> String {
    match stop_reason(err) {
        PlantStop::Blind(why) => why,
        other => panic!("not a blind stop: {other}"),
    }
}

/// Read samples, answering each with `v`, until the plant stops; the samples and the error.
fn until_stopped(plant: &mut SerialPlant, v: f64, limit: usize) -> (Vec<Sample>, PlantError) {
    let mut got = Vec::new();
    loop {
        match plant.next_sample() {
            Ok(s) => {
                got.push(s);
                plant.apply(v).unwrap();
                assert!(got.len() < limit, "no stop within {limit} samples");
            }
            Err(e) => return (got, e),
        }
    }
}

#[test]
fn a_sequence_jump_stops_the_run_before_any_invented_sample() {
    // Host bug 1: one CRC-valid sample 100 000 ahead became 7 000 MISSING samples and as
    // many answers the controller computed blind.
    let _rt = realtime();
    let bench = Bench::new(Faults {
        seq_jump: Some((300, 100_000)),
        ..Faults::default()
    });
    let mut plant = bench.open_patient(1000.0);
    let (got, err) = until_stopped(&mut plant, 0.3, 5000);
    let why = blind(&err);
    assert!(
        why.contains("sequence number jumped by 100001") && why.contains("sample 100300"),
        "{why}"
    );
    assert_eq!(got.len(), 300, "every sample before the jump, none after");
    assert!(got.iter().all(|s| !s.is_missing()));
    let c = plant.counters();
    assert_eq!(c.missing_samples, 0, "{c:?}");
    // Sticky, and the device ends at 0 V, stopped.
    assert!(plant.next_sample().is_err() && plant.apply(0.3).is_err());
    plant.shutdown().unwrap();
    assert!(!plant.counters().stop_ack_missing);
    let m = bench.finish().counters;
    assert!(!m.streaming && m.dac_uv == 0, "{m:?}");
    // 300 answers and the exit 0 V; nothing for the jumped samples.
    assert!(m.commands <= 302, "{m:?}");
}

#[test]
fn more_missing_samples_in_a_row_than_the_bound_stop_the_run() {
    let _rt = realtime();
    let bench = Bench::new(Faults {
        drop: 0.3,
        ..Faults::default()
    });
    let cfg = SerialConfig {
        stall_timeout: Duration::from_secs(2),
        max_missing_run: 3,
        ..SerialConfig::new(1000.0)
    };
    let mut plant = bench.open_with(&cfg);
    let (got, err) = until_stopped(&mut plant, 0.1, 20_000);
    let why = blind(&err);
    assert!(why.contains("plant.max_missing_run = 3"), "{why}");
    // Never more than the bound in a row reached the runner.
    let mut run = 0;
    for s in &got {
        run = if s.is_missing() { run + 1 } else { 0 };
        assert!(run <= 3, "{run} missing in a row delivered");
    }
    assert!(
        got.iter().any(|s| s.is_missing()),
        "the drops left no gap within the bound"
    );
    plant.shutdown().unwrap();
}

#[test]
fn a_lost_ack_to_configure_start_or_stop_is_retried_and_the_run_starts() {
    // Host bug 3: one corrupted byte in the ACK of START killed the run after 1 s, with the
    // samples that had arrived meanwhile ignored.
    let _rt = realtime();
    let bench = Bench::new(Faults {
        lose_first_ack: vec![0x02, 0x03, 0x04],
        ..Faults::default()
    });
    let mut plant = bench.open_patient(1000.0);
    for k in 0..1500u64 {
        let s = plant.next_sample().unwrap();
        assert_eq!(s.flags & flags::MISSING, 0, "sample {k}");
        assert!(
            (s.t_s - k as f64 * 1e-3).abs() < 1e-9,
            "sample {k} at {}",
            s.t_s
        );
        plant.apply(0.2).unwrap();
    }
    plant.shutdown().unwrap();
    let c = plant.counters();
    assert_eq!(c.crc_errors, 3, "the three corrupted ACKs: {c:?}");
    assert!(!c.stop_ack_missing, "STOP was resent and acknowledged");
    let m = bench.finish().counters;
    assert!(!m.streaming && m.dac_uv == 0, "{m:?}");
}

#[test]
fn a_device_range_without_0v_is_refused_at_the_handshake() {
    // Host bug 6: v_min 0.5 V was accepted, and the exit "0 V" clamped to 0.5 V.
    let _rt = realtime();
    let mut cfg = emulator_config(&Profile::default());
    cfg.identity.v_min_uv = 500_000;
    let bench = Bench::with_config(cfg);
    let err = SerialPlant::open(&bench.path, 115_200, &SerialConfig::new(1000.0))
        .err()
        .expect("a device that cannot drive 0 V was accepted");
    let msg = format!("{err:#}");
    assert!(
        msg.contains("does not contain 0 V") && msg.contains("0.500") && msg.contains(&bench.path),
        "{msg}"
    );
    let m = bench.finish().counters;
    assert!(!m.streaming, "the host never started it");
}

#[test]
fn overrange_samples_are_flagged_and_stop_the_run_past_the_bound() {
    // Host bug 7: OVERRANGE was ignored (flags 0) and the controller adapted on clipped
    // readings.
    let _rt = realtime();
    let bench = Bench::new(Faults {
        sensor_range_mm: Some(0.2),
        ..Faults::default()
    });
    let mut plant = bench.open_patient(1000.0);
    // 0.5 V into 2 mm/V: the output passes 0.2 mm within a few ms.
    let (got, err) = until_stopped(&mut plant, 0.5, 5000);
    let why = blind(&err);
    assert!(
        why.contains("overrange") && why.contains("max_missing_run = 50"),
        "{why}"
    );
    let over: Vec<&Sample> = got
        .iter()
        .filter(|s| s.flags & flags::OVERRANGE != 0)
        .collect();
    assert_eq!(
        over.len(),
        50,
        "the bound's worth of overrange samples, then the stop"
    );
    for s in &over {
        assert!(
            (s.y_mm - 0.2).abs() < 1e-9,
            "the clipped reading: {}",
            s.y_mm
        );
        assert!(s.is_unusable() && !s.is_missing());
    }
    assert!(got[..got.len() - 50]
        .iter()
        .all(|s| s.flags & flags::OVERRANGE == 0));
    plant.shutdown().unwrap();
}

#[test]
fn commands_beyond_the_device_range_are_clamped_and_counted() {
    // Host bug 8 (the link side): the host clamps to the ID frame's range and counts it; the
    // runner then flags the sample saturated (runner test below).
    let _rt = realtime();
    let mut cfg = emulator_config(&Profile::default());
    cfg.identity.v_min_uv = -500_000;
    cfg.identity.v_max_uv = 500_000;
    let bench = Bench::with_config(cfg);
    let mut plant = bench.open_patient(1000.0);
    for k in 0..100 {
        plant.next_sample().unwrap();
        let v = if k % 2 == 0 { 1.0 } else { 0.25 };
        let applied = plant.apply(v).unwrap();
        assert_eq!(applied, v.min(0.5));
    }
    assert_eq!(plant.counters().clamped_commands, 50);
    plant.shutdown().unwrap();
}

#[test]
fn device_time_that_disagrees_with_the_sequence_numbers_stops_the_run() {
    // Host bug 9: log time went backwards without a word.
    let _rt = realtime();
    let bench = Bench::new(Faults {
        time_jump: Some((200, -50_000)),
        ..Faults::default()
    });
    let mut plant = bench.open_patient(1000.0);
    let (got, err) = until_stopped(&mut plant, 0.1, 5000);
    let why = blind(&err);
    assert!(
        why.contains("device time jumped") && why.contains("sample 200"),
        "{why}"
    );
    assert_eq!(got.len(), 200);
    assert!(
        got.windows(2).all(|w| w[1].t_s > w[0].t_s),
        "time went back"
    );
    plant.shutdown().unwrap();
}

#[test]
fn a_line_that_never_goes_quiet_but_brings_no_sample_is_still_a_stall() {
    // The stall waits for the reader to find the line quiet; garbage that never stops must
    // not put it off for ever. A fake device: the device core for the handshake, then line
    // noise instead of samples.
    use serialport::SerialPort;
    use std::io::{Read, Write};
    let _rt = realtime();
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let fake = std::thread::spawn(move || {
        let mut dev = Device::new(emulator_config(&Profile::default()).identity);
        let mut dec = Decoder::new();
        let mut buf = [0u8; 256];
        master.set_timeout(Duration::from_millis(1)).unwrap();
        let t0 = Instant::now();
        while !flag.load(Ordering::Relaxed) {
            let now = t0.elapsed().as_micros() as u32;
            let mut answers = Vec::new();
            if let Ok(n) = master.read(&mut buf) {
                dec.push(&buf[..n], |r| {
                    if let Ok(f) = r {
                        answers.extend(dev.on_frame(now, &f));
                    }
                });
            }
            for a in answers {
                let _ = master.write_all(&a.to_wire());
            }
            if dev.streaming() {
                // Eight frames of noise a turn: more than the samples due even when a busy
                // machine runs this thread one turn in eight.
                let mut junk = vec![0x55u8; 28];
                junk.push(0);
                let _ = master.write_all(&junk.repeat(8));
            }
        }
    });
    let mut plant = SerialPlant::open(&path, 115_200, &SerialConfig::new(1000.0)).unwrap();
    let t0 = Instant::now();
    let err = plant.next_sample().expect_err("a sample out of garbage");
    let waited = t0.elapsed();
    // Garbage is not a device that went quiet: the stop says what came instead of samples.
    assert!(
        matches!(stop_reason(&err), PlantStop::Corrupt(_)),
        "{err:#}"
    );
    assert!(err.to_string().contains("CRC errors"), "{err:#}");
    assert!(waited < Duration::from_secs(3), "{waited:?}");
    assert!(plant.counters().crc_errors >= 50, "{:?}", plant.counters());
    plant.shutdown().unwrap();
    stop.store(true, Ordering::Relaxed);
    fake.join().unwrap();
    drop(slave);
}

// ---------------------------------------------------------------- the runner on such samples

/// A plant that plays a script of readings and clamps commands at ±`clamp_v`.
struct Script {
    y: Vec<(f64, u32)>,
    k: usize,
    clamp_v: f64,
}

impl Plant for Script {
    fn sample_rate_hz(&self) -> f64 {
        1000.0
    }
    fn describe(&self) -> String {
        "scripted plant".into()
    }
    fn next_sample(&mut self) -> Result<Sample, PlantError> {
        let (y, f) = self.y[self.k];
        self.k += 1;
        Ok(Sample {
            t_s: (self.k - 1) as f64 * 1e-3,
            y_mm: y,
            flags: f,
        })
    }
    fn apply(&mut self, volts: f64) -> Result<f64, PlantError> {
        Ok(volts.clamp(-self.clamp_v, self.clamp_v))
    }
    fn shutdown(&mut self) -> Result<(), PlantError> {
        Ok(())
    }
}

/// A controller that asks for 1 V and remembers the output it was given each sample.
struct Recorder(Arc<Mutex<Vec<f64>>>);

impl ppybench::control::Controller for Recorder {
    fn name(&self) -> &'static str {
        "recorder"
    }
    fn describe(&self) -> String {
        "recorder".into()
    }
    fn update(&mut self, input: &ppybench::control::ControlInput) -> f64 {
        self.0.lock().unwrap().push(input.y);
        1.0
    }
    fn estimate(&self) -> Option<ppybench::control::Estimate> {
        None
    }
}

struct Rows(Vec<ppybench::experiment::log::Record>);

impl ppybench::experiment::runner::Observer for Rows {
    fn sample(
        &mut self,
        rec: &ppybench::experiment::log::Record,
        _live: &dyn Fn() -> ppybench::experiment::runner::Live,
    ) {
        self.0.push(*rec);
    }
}

#[test]
fn the_runner_holds_the_output_over_missing_and_overrange_samples_and_counts_plant_clamps() {
    use ppybench::control::BuiltController;
    use ppybench::experiment::pacer::{Pacer, Speed};
    use ppybench::experiment::runner::{Runner, StopFlag};
    use ppybench::plant::BuiltPlant;
    let _rt = realtime();
    let n = 8;
    let mut profile = Profile::default();
    profile.experiment.duration_s = n as f64 * 1e-3;
    profile.experiment.metric_window_s = profile.experiment.duration_s;
    profile.experiment.checkpoint_every_s = profile.experiment.duration_s;
    // Two unusable samples of eight: far past the share that stops a run by default.
    profile.plant.max_missing_fraction = 1.0;
    let mut script = vec![(0.1, 0); n];
    script[3] = (f64::NAN, flags::MISSING);
    script[5] = (0.9, flags::OVERRANGE);
    for (k, s) in script.iter_mut().enumerate() {
        if s.1 == 0 {
            s.0 = 0.1 + 0.01 * k as f64;
        }
    }
    let seen = Arc::new(Mutex::new(Vec::new()));
    let plant = Script {
        y: script,
        k: 0,
        clamp_v: 0.5,
    };
    let mut runner = Runner::new(
        &profile,
        BuiltPlant::Other(Box::new(plant)),
        BuiltController::Other(Box::new(Recorder(seen.clone()))),
        &"step:0".parse().unwrap(),
        None,
        1,
    );
    let mut rows = Rows(Vec::new());
    let summary = runner
        .run(
            &mut Pacer::new(Speed::Max, 1e-3),
            &StopFlag::default(),
            &mut rows,
        )
        .unwrap();
    let y = seen.lock().unwrap().clone();
    assert_eq!(y.len(), n);
    // A single missing sample: the controller (and any estimator in it) updates once more
    // on the last filtered output, held; the log shows NaN for it.
    assert_eq!(y[3], y[2]);
    assert!(rows.0[3].y_mm.is_nan() && rows.0[3].yraw_mm.is_nan());
    // An overrange reading: logged as read, used like a missing one.
    assert_eq!(y[5], y[4]);
    assert!(rows.0[5].y_mm.is_nan());
    assert!((rows.0[5].yraw_mm - 0.9).abs() < 1e-9);
    assert_ne!(y[6], y[5], "the next good reading is used again");
    // Host bug 8: the plant's clamp (0.5 V, inside the guard's ±1.6 V) counts as saturated.
    assert!(rows
        .0
        .iter()
        .all(|r| r.flags & flags::SATURATED != 0 && r.v_V == 0.5));
    assert_eq!(summary.saturated_samples, n as u64);
    assert_eq!((summary.dropped_samples, summary.overrange_samples), (1, 1));
}

// ---------------------------------------------------------------- the binary

#[test]
fn ppybench_emulate_serves_a_link_until_interrupted() {
    let _rt = realtime();
    let dir = std::env::temp_dir().join(format!("ppybench-emulate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("daq");
    let child = std::process::Command::new(crate::common::binary())
        .args(["emulate", "--link"])
        .arg(&link)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while std::fs::symlink_metadata(&link).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(10), "no link appeared");
        std::thread::sleep(Duration::from_millis(10));
    }
    let port = link.to_str().unwrap();
    let mut plant = SerialPlant::open(port, 115_200, &SerialConfig::new(1000.0)).unwrap();
    let mut last = 0.0;
    for _ in 0..300 {
        let s = plant.next_sample().unwrap();
        assert_eq!(s.flags & flags::MISSING, 0);
        last = s.y_mm;
        plant.apply(1.0).unwrap();
    }
    // The model of the typical actuator bends the right way under 1 V.
    assert!(last > 0.0, "{last}");
    plant.shutdown().unwrap();
    drop(plant);
    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    // Stopped by SIGINT: 130, as every command (the exit-code table).
    assert_eq!(out.status.code(), Some(130), "{log}");
    assert!(
        log.contains("host connected") && log.contains("stopped"),
        "{log}"
    );
    assert!(
        std::fs::symlink_metadata(&link).is_err(),
        "the link outlived the emulator"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ppybench_emulate_refuses_bad_rates_and_ports_lists() {
    let _rt = realtime();
    let out = std::process::Command::new(crate::common::binary())
        .args(["emulate", "--link", "unused-link", "--drop", "1.5"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    // Refused by the argument parser, as every value out of its range (exit 2).
    assert!(
        err.contains("'1.5' for '--drop <RATE>'") && err.contains("from 0 to 1"),
        "{err}"
    );
    let out = std::process::Command::new(crate::common::binary())
        .arg("ports")
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(!out.stdout.is_empty());
}

// ---------------------------------------------------------------- ppybench conform

/// `ppybench emulate` on a link in a fresh directory; killed (SIGINT) and cleaned up on drop.
pub(crate) struct EmulateChild {
    child: std::process::Child,
    pub(crate) dir: PathBuf,
    pub(crate) link: PathBuf,
}

impl EmulateChild {
    pub(crate) fn spawn(name: &str, extra: &[&str]) -> EmulateChild {
        let dir = std::env::temp_dir().join(format!("ppybench-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("daq");
        let child = std::process::Command::new(crate::common::binary())
            .args(["emulate", "--link"])
            .arg(&link)
            .args(extra)
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while std::fs::symlink_metadata(&link).is_err() {
            assert!(t0.elapsed() < Duration::from_secs(10), "no link appeared");
            std::thread::sleep(Duration::from_millis(10));
        }
        EmulateChild { child, dir, link }
    }

    pub(crate) fn conform(&self, extra: &[&str]) -> (Option<i32>, String) {
        let out = std::process::Command::new(crate::common::binary())
            .args(["conform", "--port"])
            .arg(&self.link)
            .args(extra)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        (out.status.code(), text)
    }
}

impl Drop for EmulateChild {
    fn drop(&mut self) {
        let _ = std::process::Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A conformance run judged where the machine kept its time. `run` is one attempt: a device,
/// its conformance run, the exit code and the report. An attempt that failed while the
/// machine was starved is made again, up to three in all; the first that passed, or failed
/// with the machine keeping time, is the one returned, and a failure on time is never made
/// again. None (said NOT JUDGED, with the failed checks) when all three were starved.
///
/// The checks time the device to the millisecond (the watchdog's 100 ms, answers within a
/// deadline), and the tightest, `hold-time`'s SENSE within 2 ms of 10 ms × seq, fails on one
/// 2-ms delay of the emulator's process (a late report carries the time it was sent, as a
/// device's must). So the slack is those 2 ms: a machine that withheld more while the checks
/// ran could have caused the failure. (With 20 ms, emulate --cal's conformance failed one
/// 6-thread suite run of four here; beside two busy loops it failed 3 of 16 tries, hold-time
/// each time, with 31–55 ms withheld.) With one attempt, 5 of 24 suite runs here left one
/// of the five conformance runs not judged.
pub(crate) fn conform_judged(
    what: &str,
    mut run: impl FnMut() -> (Option<i32>, String),
) -> Option<(Option<i32>, String)> {
    const ATTEMPTS: usize = 3;
    let slack = Duration::from_millis(2);
    let mut attempt = 1;
    loop {
        let clock = crate::common::skip::Clock::watch();
        let (code, text) = run();
        if code == Some(0) {
            return Some((code, text));
        }
        let late = clock.lateness();
        if late.starved(slack) && attempt < ATTEMPTS {
            attempt += 1;
            continue;
        }
        // Said only when the last attempt was starved too.
        let failed: Vec<&str> = text.lines().filter(|l| l.starts_with("FAIL")).collect();
        let bound = format!(
            "checks timed to the millisecond, in each of {ATTEMPTS} runs (the last: {})",
            failed.join("; ")
        );
        return late.judged(what, &bound, slack).then_some((code, text));
    }
}

/// Every check named `name` in `text` has the verdict `tag` (and, if given, says `why`).
pub(crate) fn verdict_of(text: &str, name: &str, tag: &str, why: Option<&str>) {
    assert!(
        text.lines().any(|l| l.starts_with(tag)
            && l.split_whitespace().nth(1) == Some(name)
            && why.is_none_or(|w| l.contains(w))),
        "{name}: not {tag} {why:?}:\n{text}"
    );
}

#[test]
fn the_emulator_passes_every_conformance_check_and_skips_the_loop_and_cal_checks() {
    let _rt = realtime();
    let Some((code, text)) = conform_judged("the emulator's conformance", || {
        EmulateChild::spawn("conform-ok", &[]).conform(&["--drive", "--sign", "0.2"])
    }) else {
        return;
    };
    assert_eq!(code, Some(0), "{text}");
    let loop_checks = ppybench::commands::conform::loop_check_names();
    assert_eq!(loop_checks.len(), 7, "{loop_checks:?}");
    let cal_checks = ppybench::commands::conform::cal_check_names();
    assert_eq!(cal_checks.len(), 8, "{cal_checks:?}");
    for name in ppybench::commands::conform::check_names() {
        if loop_checks.contains(&name) {
            verdict_of(&text, name, "SKIP", Some("device has no LOOP capability"));
        } else if cal_checks.contains(&name) {
            verdict_of(&text, name, "SKIP", Some("device has no CAL capability"));
        } else {
            verdict_of(&text, name, "PASS", None);
        }
    }
    assert!(
        text.contains("21 passed, 0 warned, 0 failed, 15 skipped"),
        "{text}"
    );
}

#[test]
fn emulate_loop_passes_every_conformance_check_the_loop_checks_included() {
    let _rt = realtime();
    let Some((code, text)) = conform_judged("emulate --loop's conformance", || {
        EmulateChild::spawn("conform-loop", &["--loop"]).conform(&["--drive", "--sign", "0.2"])
    }) else {
        return;
    };
    assert_eq!(code, Some(0), "{text}");
    let cal_checks = ppybench::commands::conform::cal_check_names();
    for name in ppybench::commands::conform::check_names() {
        if cal_checks.contains(&name) {
            verdict_of(&text, name, "SKIP", Some("device has no CAL capability"));
        } else {
            verdict_of(&text, name, "PASS", None);
        }
    }
    assert!(
        text.contains("28 passed, 0 warned, 0 failed, 8 skipped"),
        "{text}"
    );
    verdict_of(&text, "caps-info", "PASS", Some("a ring of 6000 samples"));
}

#[test]
fn conform_fails_a_device_whose_range_excludes_0v_and_skips_the_opt_in_checks() {
    let _rt = realtime();
    let emu = EmulateChild::spawn("conform-range", &["--v-min", "0.5"]);
    let (code, text) = emu.conform(&[]);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.lines()
            .any(|l| l.starts_with("FAIL  id-fields") && l.contains("does not contain 0 V")),
        "{text}"
    );
    assert!(
        text.contains("SKIP  clamp") && text.contains("SKIP  sign"),
        "{text}"
    );
}

/// The C core over a real byte stream: `firmware/test/pty_device.c` (the board code of
/// docs/firmware.md on a pseudo-terminal) built with the system's C compiler, then checked by
/// `ppybench conform`. Skipped, saying so, where there is no `cc`.
#[test]
fn the_c_core_passes_every_conformance_check_over_a_pty() {
    let _rt = realtime();
    let dir = std::env::temp_dir().join(format!("ppybench-c-core-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exe = dir.join("pty_device");
    let fw = repo_file("firmware");
    let built = std::process::Command::new("cc")
        .args(["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(&fw)
        .arg("-o")
        .arg(&exe)
        .arg(fw.join("ppy_protocol.c"))
        .arg(fw.join("test/pty_device.c"))
        .arg("-lm")
        .status();
    match built {
        Ok(s) if s.success() => {}
        Ok(s) => panic!("building firmware/test/pty_device.c failed: {s}"),
        Err(e) => {
            crate::common::skip::skip(
                "the C core over a pty",
                &format!("no C compiler ({e})"),
                crate::common::skip::Need::Provided,
            );
            let _ = std::fs::remove_dir_all(&dir);
            return;
        }
    }
    let link = dir.join("daq");
    let judged = conform_judged("the C core's conformance", || {
        let mut device = std::process::Command::new(&exe).arg(&link).spawn().unwrap();
        let t0 = Instant::now();
        while std::fs::symlink_metadata(&link).is_err() {
            assert!(t0.elapsed() < Duration::from_secs(10), "no link appeared");
            std::thread::sleep(Duration::from_millis(10));
        }
        let out = std::process::Command::new(crate::common::binary())
            .args(["conform", "--drive", "--sign", "0.2", "--port"])
            .arg(&link)
            .output()
            .unwrap();
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &device.id().to_string()])
            .status();
        let _ = device.wait();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    });
    let _ = std::fs::remove_dir_all(&dir);
    let Some((code, text)) = judged else {
        return;
    };
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("21 passed, 0 warned, 0 failed, 15 skipped"),
        "{text}"
    );
}

// ---------------------------------------------------------------- emulate --loop, a host away

/// A bare host on `emulate --loop`'s terminal: frames out, frames in.
struct LoopHost {
    port: Box<dyn serialport::SerialPort>,
    decoder: Decoder,
    inbox: std::collections::VecDeque<Frame>,
}

impl LoopHost {
    fn open(link: &std::path::Path) -> LoopHost {
        let port = serialport::new(link.to_string_lossy(), 115_200)
            .timeout(Duration::from_millis(5))
            .open()
            .unwrap();
        LoopHost {
            port,
            decoder: Decoder::new(),
            inbox: Default::default(),
        }
    }

    fn send(&mut self, f: &Frame) {
        std::io::Write::write_all(&mut self.port, &f.to_wire()).unwrap();
    }

    /// The next frame within `d`.
    fn next(&mut self, d: Duration) -> Option<Frame> {
        let until = Instant::now() + d;
        let mut buf = [0u8; 4096];
        while self.inbox.is_empty() && Instant::now() < until {
            match std::io::Read::read(&mut self.port, &mut buf) {
                Ok(n) => {
                    let inbox = &mut self.inbox;
                    self.decoder.push(&buf[..n], |r| inbox.extend(r.ok()));
                }
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => panic!("reading the emulator: {e}"),
            }
        }
        self.inbox.pop_front()
    }

    /// The first frame that is not a loop sample, `f` resent every 200 ms (as a host does)
    /// for up to `d`.
    fn answer(&mut self, f: &Frame, d: Duration) -> Option<Frame> {
        let until = Instant::now() + d;
        while Instant::now() < until {
            self.send(f);
            let retry = Instant::now() + Duration::from_millis(200);
            while let Some(got) = self.next(retry.saturating_duration_since(Instant::now())) {
                if !matches!(got, Frame::LoopSample(_) | Frame::LoopSampleEst(..)) {
                    return Some(got);
                }
            }
        }
        None
    }

    /// Loop samples for `d`, in arrival order, acknowledged every 40 ms.
    fn samples(&mut self, d: Duration) -> Vec<SampleFrame> {
        let end = Instant::now() + d;
        let (mut got, mut acked) = (Vec::<SampleFrame>::new(), Instant::now());
        while Instant::now() < end {
            if let Some(Frame::LoopSample(s) | Frame::LoopSampleEst(s, _)) =
                self.next(Duration::from_millis(5))
            {
                got.push(s);
            }
            if acked.elapsed() > Duration::from_millis(40) {
                let next = got.last().map_or(0, |s| s.seq + 1);
                self.send(&Frame::LoopAck { next, resend: 0 });
                acked = Instant::now();
            }
        }
        got
    }
}

#[test]
fn emulate_loop_runs_on_while_the_host_is_away_and_loses_no_sample() {
    let _rt = realtime();
    use ppybench::experiment::onboard::LoopConfig;
    use ppybench::plant::serial::protocol::{kind, loop_state, status};
    let emu = EmulateChild::spawn("loop-away", &["--loop"]);
    let mut host = LoopHost::open(&emu.link);
    let ack = |of| Some(Frame::Ack { of });
    assert!(matches!(
        host.answer(&Frame::Hello { version: 1 }, Duration::from_secs(2)),
        Some(Frame::Id(_))
    ));
    let wait = Duration::from_millis(500);
    let configure = Frame::Configure { period_us: 1000 };
    assert_eq!(host.answer(&configure, wait), ack(kind::CONFIGURE));
    let profile = Profile::load("typical").unwrap();
    for (index, value) in LoopConfig::from_profile(&profile, None).unwrap().params() {
        let f = Frame::LoopParam { index, value };
        assert_eq!(
            host.answer(&f, wait),
            ack(kind::LOOP_PARAM),
            "index {index}"
        );
    }
    assert_eq!(host.answer(&Frame::LoopStart, wait), ack(kind::LOOP_START));
    let before = host.samples(Duration::from_millis(500));
    assert!(before.len() > 300, "{} samples in 0.5 s", before.len());
    let last = before.last().unwrap().seq;
    assert!(before.iter().enumerate().all(|(k, s)| s.seq == k as u32));

    // The host goes: the terminal closed for 2 s (longer than HOST_QUIET's 1 s, far below
    // link loss), then opened again; it asks where the loop is and for what it missed.
    drop(host);
    std::thread::sleep(Duration::from_secs(2));
    let mut host = LoopHost::open(&emu.link);
    // No resend needed: samples leave room in the device's buffer for answers.
    let st = match host.answer(&Frame::LoopStatusQuery, Duration::from_millis(150)) {
        Some(Frame::LoopStatus(st)) => st,
        other => panic!("LOOP_STATUS? answered with {other:?}"),
    };
    assert_eq!(st.state, loop_state::LOOPING, "{st:?}");
    assert!(
        st.next > last + 1500,
        "the loop ran on: {st:?} after {last}"
    );
    host.send(&Frame::LoopAck {
        next: last + 1,
        resend: 1,
    });
    let after = host.samples(Duration::from_millis(1500));
    let from = after
        .iter()
        .position(|s| s.seq == last + 1)
        .expect("the samples after the last one had, sent again");
    let caught_up = &after[from..];
    for (k, s) in caught_up.iter().enumerate() {
        assert_eq!(s.seq, last + 1 + k as u32, "a gap after the host came back");
    }
    assert!(
        caught_up.last().unwrap().seq >= st.next,
        "caught up past {}: {}",
        st.next,
        caught_up.last().unwrap().seq
    );
    assert!(
        caught_up.iter().any(|s| s.status & status::HOST_QUIET != 0),
        "samples taken while the host was away say so"
    );
    assert_eq!(host.answer(&Frame::Stop, wait), ack(kind::STOP));
}

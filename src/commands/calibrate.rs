//! `ppybench calibrate --port P`: the calibration of a DAQ with the extension CAL
//! (docs/protocol.md §15, docs/calibration.md) — (1) the sensor's zero with the stage off,
//! (2) its scale with a gauge block at two positions, (3) the DAC's zero and span by TEST_HOLD
//! at 0, +1 and −1 V with the output's readback (and a meter's readings, which calibrate the
//! sense channel too), (4) the record written with CAL_SET and read back after a new HELLO,
//! with a check hold — and a calibration record file. On a terminal each step says what to do
//! physically and waits for Enter; `--yes` and the flags make every step scriptable.

use std::io::BufRead;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use serde_json::{json, Value};
use serialport::ClearBuffer;

use crate::outcome::bad_input;
use crate::plant::serial::calibration::{check_bounds, info_json};
use crate::plant::serial::link::{Event, Link, LinkError, HELLO_RETRY};
use crate::plant::serial::protocol::{
    cal, error_code, kind, status, CalInfo, CalRecord, Frame, Identity, Sense,
};

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// The DAQ's serial port (a board's, or the link of `ppybench emulate --cal --link PATH`).
    #[arg(long, value_name = "PATH")]
    pub port: String,
    /// Baud rate (a UART's; USB CDC ignores it).
    #[arg(long, value_name = "B", default_value_t = 115_200)]
    pub baud: u32,
    /// The steps to run, in this order whatever the order given: zero (the sensor's zero),
    /// scale (its scale, with a gauge block), dac (the DAC's zero and span by TEST_HOLD at 0,
    /// +1 and -1 V), write (CAL_SET, read back, a check hold). Default: all four; values of
    /// steps not run stay as the device has them.
    #[arg(long = "step", value_name = "STEPS", value_delimiter = ',', value_parser = step)]
    pub steps: Vec<Step>,
    /// The gauge block's thickness, mm (the scale step; asked for on a terminal without it).
    #[arg(long, value_name = "MM", allow_hyphen_values = true, value_parser = gauge_mm)]
    pub gauge_mm: Option<f64>,
    /// A meter's readings of the output during the dac step's holds at 0, +1 and -1 V, in
    /// volts, comma-separated (e.g. 0.0021,1.0043,-0.9962): the DAC is then calibrated by the
    /// meter and the output-sense channel against it. Without: by the sense channel (on a
    /// terminal you are asked after each hold; Enter skips).
    #[arg(long, value_name = "V0,V+,V-", value_delimiter = ',', allow_hyphen_values = true, value_parser = meter_volts)]
    pub meter_v: Vec<f64>,
    /// Do not wait for Enter before each step: the physical setup each step asks for is done
    /// already (CI, a scripted lab).
    #[arg(long)]
    pub yes: bool,
    /// How long the sensor's zero averages (e.g. 10s).
    #[arg(long, value_name = "DUR", default_value = "10s", value_parser = duration)]
    pub zero_time: Duration,
    /// How long each position of the scale step averages.
    #[arg(long, value_name = "DUR", default_value = "2s", value_parser = duration)]
    pub scale_time: Duration,
    /// How long each hold of the dac step (and of the check) lasts, ms (100 ... 5000; long
    /// enough to read a meter).
    #[arg(long, value_name = "MS", default_value_t = 2000, value_parser = clap::value_parser!(u32).range(100..=5000))]
    pub hold_ms: u32,
    /// The calibration record file (JSON) this run writes: default
    /// calibration-SERIAL-UTC.json in the current directory. An existing file is refused
    /// unless --force.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Replace an existing --record file.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Step {
    Zero,
    Scale,
    Dac,
    Write,
}

fn step(text: &str) -> Result<Step, String> {
    match text.trim().to_ascii_lowercase().as_str() {
        "zero" => Ok(Step::Zero),
        "scale" => Ok(Step::Scale),
        "dac" => Ok(Step::Dac),
        "write" => Ok(Step::Write),
        other => Err(format!(
            "'{other}': a step is one of zero, scale, dac, write"
        )),
    }
}

fn gauge_mm(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 && x <= 100.0 => Ok(x),
        _ => Err(format!(
            "'{text}' is not a gauge block's thickness: give mm, above 0 and at most 100"
        )),
    }
}

fn meter_volts(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x.abs() <= 2.0 => Ok(x),
        _ => Err(format!(
            "'{text}' is not a meter reading: give volts within ±2 (the output reaches ±1.6 V at most)"
        )),
    }
}

fn duration(text: &str) -> Result<Duration, String> {
    match crate::units::parse_duration(text) {
        Ok(s) if (0.5..=600.0).contains(&s) => Ok(Duration::from_secs_f64(s)),
        Ok(s) => Err(format!("{s} s: give 0.5 s to 10 min")),
        Err(e) => Err(e.to_string()),
    }
}

/// The voltages of the dac step, µV: 0, +1 and −1 V (§15.3's holds).
const DAC_POINTS_UV: [i32; 3] = [0, 1_000_000, -1_000_000];

/// The device: the driver's link, read on this thread.
struct Dev {
    link: Link,
    port: String,
    id: Identity,
}

impl Dev {
    fn lost(&self, e: LinkError) -> anyhow::Error {
        match e {
            LinkError::EndOfFile | LinkError::ReaderStopped => anyhow!("{} hung up", self.port),
            LinkError::Read(e) => anyhow!("reading {}: {e}", self.port),
            LinkError::Write(e) => anyhow!("writing to {}: {e}", self.port),
            LinkError::Port(e) => anyhow!("{}: {e}", self.port),
            LinkError::Interrupted => anyhow!("stopped by a signal"),
        }
    }

    fn send(&mut self, f: &Frame) -> Result<()> {
        self.link.send(f).map_err(|e| self.lost(e))
    }

    fn recv(&mut self, until: Instant) -> Result<Option<Frame>> {
        loop {
            match self.link.recv(until).map_err(|e| self.lost(e))? {
                Some(Event::Frame(f, _)) => return Ok(Some(f)),
                Some(Event::Bad(_)) => {}
                None => return Ok(None),
            }
        }
    }

    /// The first frame within `d` that is no sample, no SENSE and no HEARTBEAT_ECHO: the
    /// echo of a hold's last keep-alive can trail its HOLD_END, and is no answer to anything.
    fn answer(&mut self, d: Duration) -> Result<Option<Frame>> {
        let until = Instant::now() + d;
        while let Some(f) = self.recv(until)? {
            if !matches!(
                f,
                Frame::Sample(_) | Frame::Sense(_) | Frame::HeartbeatEcho { .. }
            ) {
                return Ok(Some(f));
            }
        }
        Ok(None)
    }

    fn hello(&mut self) -> Result<Identity> {
        let id = self
            .link
            .hello(Duration::from_secs(2), HELLO_RETRY, |_| {})
            .map_err(|e| self.lost(e))?
            .ok_or_else(|| {
                anyhow!(
                    "no answer from a ppybench DAQ on {} within 2 s: is it connected, powered \
                     and running protocol-v1 firmware?",
                    self.port
                )
            })?;
        self.id = id;
        Ok(id)
    }

    /// A request resent every 200 ms for 2 s until `want` takes its answer.
    fn ask<T>(
        &mut self,
        f: &Frame,
        what: &str,
        mut want: impl FnMut(&Frame) -> Option<T>,
    ) -> Result<T> {
        for _ in 0..10 {
            self.send(f)?;
            let until = Instant::now() + Duration::from_millis(200);
            while let Some(a) = self.recv(until)? {
                if let Some(t) = want(&a) {
                    return Ok(t);
                }
                if let Frame::Error {
                    code,
                    about,
                    detail,
                } = a
                {
                    if about == f.kind() {
                        bail!(
                            "{what}: the device on {} refused it: {} ({}), detail {detail}",
                            self.port,
                            error_code::name(code),
                            error_code::describe(code)
                        );
                    }
                }
            }
        }
        bail!(
            "{what}: no answer from the device on {} within 2 s",
            self.port
        )
    }

    fn cal_get(&mut self) -> Result<CalInfo> {
        self.ask(&Frame::CalGet, "CAL_GET", |f| match *f {
            Frame::CalInfo(i) => Some(i),
            _ => None,
        })
    }

    /// Stream for `d` at the shortest period the device takes (at least 1 ms), every sample
    /// answered with 0 V: the readings (counts) of the samples with one.
    fn stream_y(&mut self, d: Duration) -> Result<Vec<f64>> {
        self.hello()?;
        let period_us = self.id.min_period_us().max(1000);
        self.ask(&Frame::Configure { period_us }, "CONFIGURE", |f| {
            matches!(f, Frame::Ack { of } if *of == kind::CONFIGURE).then_some(())
        })?;
        self.send(&Frame::Start)?;
        let end = Instant::now() + d;
        let mut ys = Vec::new();
        let mut last = Instant::now();
        while Instant::now() < end {
            match self.recv(end)? {
                Some(Frame::Sample(s)) => {
                    self.send(&Frame::SetVoltage {
                        seq: s.seq,
                        v_uv: 0,
                    })?;
                    last = Instant::now();
                    if s.status & status::OVERRANGE == 0 {
                        ys.push(f64::from(s.y));
                    }
                }
                Some(Frame::Error { code, detail, .. }) if error_code::is_fatal(code) => bail!(
                    "the device on {} stopped streaming: {} ({}), detail {detail}",
                    self.port,
                    error_code::name(code),
                    error_code::describe(code)
                ),
                Some(_) => {}
                None => {}
            }
            if last.elapsed() > Duration::from_millis(500) {
                bail!("the device on {} sent no sample for 500 ms", self.port);
            }
        }
        self.send(&Frame::Stop)?;
        self.answer(Duration::from_millis(200))?;
        Ok(ys)
    }

    /// TEST_HOLD (v, ms) with HEARTBEAT every 100 ms: the SENSE of its second half (the
    /// voltage settled) and HOLD_END.
    fn hold(&mut self, v_uv: i32, ms: u32) -> Result<Vec<Sense>> {
        self.send(&Frame::TestHold { v_uv, ms })?;
        match self.answer(Duration::from_millis(500))? {
            Some(Frame::Ack { of }) if of == kind::TEST_HOLD => {}
            Some(Frame::Error { code, detail, .. }) => bail!(
                "TEST_HOLD {:.3} V for {ms} ms: refused by the device on {}: {} (field {})",
                f64::from(v_uv) * 1e-6,
                self.port,
                error_code::name(code),
                cal::field_at(detail)
            ),
            other => bail!("TEST_HOLD: answered with {other:?}"),
        }
        let t0 = Instant::now();
        let end = t0 + Duration::from_millis(u64::from(ms) + 1000);
        let mut beat = t0 + Duration::from_millis(100);
        let mut got = Vec::new();
        loop {
            match self.recv(end.min(beat))? {
                Some(Frame::Sense(s)) if s.elapsed_us >= ms * 500 && s.v_cmd_uv == v_uv => {
                    got.push(s)
                }
                Some(Frame::HoldEnd(h)) => {
                    if h.reason != cal::hold_end::TIME {
                        bail!(
                            "the hold at {:.3} V ended early ({} after {} ms)",
                            f64::from(v_uv) * 1e-6,
                            cal::hold_end::name(h.reason),
                            h.elapsed_us / 1000
                        );
                    }
                    return Ok(got);
                }
                _ => {}
            }
            if Instant::now() >= end {
                bail!(
                    "the hold at {:.3} V did not end within {} ms",
                    f64::from(v_uv) * 1e-6,
                    ms + 1000
                );
            }
            if Instant::now() >= beat {
                self.send(&Frame::Heartbeat { nonce: 0xCA1B })?;
                beat = Instant::now() + Duration::from_millis(100);
            }
        }
    }
}

/// Mean and standard deviation.
fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = x.iter().map(|a| (a - m).powi(2)).sum::<f64>() / n;
    (m, v.sqrt())
}

/// `new` with the voltage-sense channel's zero and scale fitted to the meter's readings
/// `truth` (µV at 0, +1, −1 V), from its readbacks `sense` under the record in effect `rec`
/// (§15.1: raw counts = readback × 1000 / scale + zero). Unchanged without readbacks.
fn sense_by_meter(
    rec: &CalRecord,
    new: CalRecord,
    truth: &[f64; 3],
    sense: &[f64; 3],
) -> CalRecord {
    if sense.iter().any(|s| s.is_nan()) || (sense[1] - sense[2]).abs() <= 1.0 {
        return new;
    }
    let nv = f64::from(rec.vsense_nv_per_count);
    let nv_new = nv * (truth[1] - truth[2]) / (sense[1] - sense[2]);
    let raw0 = f64::from(rec.vsense_zero) + sense[0] * 1000.0 / nv;
    new.with_value(5, nv_new.round() as i64)
        .with_value(4, (raw0 - truth[0] * 1000.0 / nv_new).round() as i64)
}

/// What the user is told and asked: stderr for prompts, stdin for answers.
struct Ask {
    yes: bool,
    lines: std::io::Lines<std::io::StdinLock<'static>>,
}

impl Ask {
    fn say(&self, text: &str) {
        crate::errln!("{text}");
    }

    /// Say what a step needs done, and wait for Enter (unless --yes: it is done already).
    fn go(&mut self, what: &str) -> Result<()> {
        crate::errln!("{what}");
        if self.yes {
            return Ok(());
        }
        crate::errln!("  Press Enter when ready (Ctrl-C to stop).");
        self.line().map(|_| ())
    }

    fn line(&mut self) -> Result<String> {
        match self.lines.next() {
            Some(Ok(l)) => Ok(l),
            Some(Err(e)) => Err(anyhow!("reading the answer from stdin: {e}")),
            None => Err(bad_input(
                "stdin closed before the step was confirmed: give --yes (and --gauge-mm) to \
                 run the steps unattended",
            )),
        }
    }
}

pub fn run(args: CalibrateArgs) -> Result<ExitCode> {
    use crate::experiment::setup::not_a_serial_port;
    let mut steps = if args.steps.is_empty() {
        vec![Step::Zero, Step::Scale, Step::Dac, Step::Write]
    } else {
        args.steps.clone()
    };
    steps.sort();
    steps.dedup();
    if !args.meter_v.is_empty() && args.meter_v.len() != 3 {
        return Err(bad_input(format!(
            "--meter-v: {} readings given; give three, at 0, +1 and -1 V (e.g. 0.002,1.004,-0.996)",
            args.meter_v.len()
        )));
    }
    if steps.contains(&Step::Scale) && args.gauge_mm.is_none() && args.yes {
        return Err(bad_input(
            "--gauge-mm is needed for the scale step with --yes (the gauge block's thickness, mm)",
        ));
    }
    if let Some(r) = &args.record {
        crate::output::check_target("--record", r, args.force)?;
    }
    if let Some(msg) = not_a_serial_port(&args.port, false) {
        return Err(bad_input(msg));
    }
    let port = serialport::new(&args.port, args.baud)
        .timeout(Duration::from_millis(10))
        .open()
        .map_err(|e| match not_a_serial_port(&args.port, true) {
            Some(msg) => bad_input(msg),
            None => anyhow!("cannot open serial port {}: {}", args.port, e.description),
        })?;
    port.clear(ClearBuffer::All)
        .map_err(|e| anyhow!("serial port {}: cannot clear buffers: {e}", args.port))?;
    let mut dev = Dev {
        link: Link::here(port, &args.port),
        port: args.port.clone(),
        // Not answered yet; a scale of 1 until its ID comes in.
        id: Identity {
            y_pm_per_count: 1,
            ..Identity::default()
        },
    };
    let mut ask = Ask {
        yes: args.yes,
        lines: std::io::stdin().lock().lines(),
    };
    let result = calibrate(&mut dev, &mut ask, &args, &steps);
    // Whatever happened: a new session leaves the device idle at 0 V.
    let _ = dev
        .link
        .hello(Duration::from_millis(500), HELLO_RETRY, |_| {});
    result.map(|()| ExitCode::SUCCESS)
}

fn calibrate(dev: &mut Dev, ask: &mut Ask, args: &CalibrateArgs, steps: &[Step]) -> Result<()> {
    let id = dev.hello()?;
    let device = format!(
        "the device on {} (SN {}, firmware {}.{}.{})",
        args.port,
        id.serial_str(),
        id.firmware[0],
        id.firmware[1],
        id.firmware[2]
    );
    let caps = dev.ask(&Frame::Caps, "CAPS", |f| match *f {
        Frame::CapsInfo(c) => Some(Some(c)),
        Frame::Error { about, .. } if about == kind::CAPS => Some(None),
        _ => None,
    });
    let has_cal = matches!(caps, Ok(Some(c)) if c.has_cal());
    if !has_cal {
        bail!(
            "{device} has no calibration over the protocol (extension CAL, docs/protocol.md §15): \
             calibrate it with make variables and a rebuild (docs/firmware.md, Calibration), or \
             flash a firmware with CAL"
        );
    }
    let before = dev.cal_get()?;
    if before.layout != cal::LAYOUT {
        bail!(
            "{device} keeps a calibration record of layout {} (this ppybench knows {})",
            before.layout,
            cal::LAYOUT
        );
    }
    ask.say(&format!(
        "ppybench calibrate: {device}; its record: from {}{}",
        crate::plant::serial::calibration::source_name(before.source),
        if before.seq > 0 {
            format!(", seq {}", before.seq)
        } else {
            String::new()
        }
    ));
    let mut s = Calibration {
        dev,
        ask,
        args,
        device,
        rec: before.record,
        steps: serde_json::Map::new(),
        dac_done: false,
        after: None,
        new_id: None,
    };

    if steps.contains(&Step::Zero) {
        s.zero()?;
    }

    if steps.contains(&Step::Scale) {
        s.scale()?;
    }

    if steps.contains(&Step::Dac) {
        s.dac()?;
    }

    let stamp = chrono::Utc::now();
    s.rec.stamp = stamp.timestamp().clamp(1, i64::from(u32::MAX)) as u32;
    if steps.contains(&Step::Write) {
        s.write()?;
    }

    let path = args.record.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "calibration-{}-{}.json",
            id.serial_str()
                .replace(|c: char| !c.is_ascii_alphanumeric() && c != '-', "_"),
            stamp.format("%Y%m%dT%H%M%SZ")
        ))
    });
    let doc = json!({
        "format": "ppybench calibration record",
        "version": 1,
        "date_utc": stamp.to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        "port": args.port,
        "serial": id.serial_str(),
        "firmware": format!("{}.{}.{}", id.firmware[0], id.firmware[1], id.firmware[2]),
        "steps": Value::Object(s.steps),
        "before": info_json(&before),
        "record": s.rec,
        "written": s.after.is_some(),
        "after": s.after.as_ref().map(info_json),
        "range_uv": s.new_id.map(|i| json!([i.v_min_uv, i.v_max_uv])),
    });
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    crate::output::write_whole("--record", &path, args.force, text.as_bytes())?;
    crate::outln!(
        "ppybench calibrate: {} record written to {}{}",
        if s.after.is_some() {
            "calibration"
        } else {
            "calibration (not written to the device: no write step)"
        },
        path.display(),
        s.after.map_or(String::new(), |i| format!(
            "; the device holds it as seq {}",
            i.seq
        ))
    )?;
    Ok(())
}

/// One calibration: the device, the user, the record as the steps change it, what each step
/// measured (for the record file).
struct Calibration<'a> {
    dev: &'a mut Dev,
    ask: &'a mut Ask,
    args: &'a CalibrateArgs,
    /// The device as errors name it.
    device: String,
    rec: CalRecord,
    steps: serde_json::Map<String, Value>,
    dac_done: bool,
    after: Option<CalInfo>,
    new_id: Option<Identity>,
}

impl Calibration<'_> {
    /// Step 1: the sensor's zero, the stage off (the shunt holds the actuator at 0 V): the mean
    /// reading over `--zero-time` is added to `y_zero`.
    fn zero(&mut self) -> Result<()> {
        self.ask.go(&format!(
            "\nStep 1 of 4, the sensor's zero ({} s):\n  Switch the stage's supply OFF (the shunt relay closes and holds the actuator at \
             0 V), leave the actuator at rest and the target at the sensor's zero.",
            self.args.zero_time.as_secs_f64()
        ))?;
        let ys = self.dev.stream_y(self.args.zero_time)?;
        if ys.len() < 10 {
            bail!("the zero step got {} readings (OVERRANGE or none): is the sensor connected and in range?", ys.len());
        }
        let (m, sd) = mean_sd(&ys);
        let new = self
            .rec
            .with_value(0, i64::from(self.rec.y_zero) + m.round() as i64);
        check_bounds(&new, "the sensor's zero").context("the zero step")?;
        self.ask.say(&format!(
            "  y_zero: {} -> {} (the mean of {} readings: {m:+.1} counts, sd {sd:.1})",
            self.rec.y_zero,
            new.y_zero,
            ys.len()
        ));
        self.steps.insert(
            "zero".into(),
            json!({"readings": ys.len(), "mean_counts": m, "sd_counts": sd}),
        );
        self.rec = new;
        Ok(())
    }

    /// Step 2: the sensor's scale, a gauge block's thickness over the counts the reading moves
    /// between two positions.
    fn scale(&mut self) -> Result<()> {
        let gauge = match self.args.gauge_mm {
            Some(g) => g,
            None => {
                crate::errln!(
                    "\nStep 2 of 4, the sensor's scale: the gauge block's thickness in mm?"
                );
                let l = self.ask.line()?;
                gauge_mm(&l).map_err(|e| bad_input(format!("the gauge block's thickness: {e}")))?
            }
        };
        self.ask.go(&format!(
            "\nStep 2 of 4, the sensor's scale, position 1 of 2 ({} s):\n  The target on its reference, WITHOUT the gauge block (stage supply off as before).",
            self.args.scale_time.as_secs_f64()
        ))?;
        let a = self.dev.stream_y(self.args.scale_time)?;
        self.ask.go(&format!(
            "\nStep 2 of 4, position 2 of 2:\n  Put the {gauge} mm gauge block between the target and its reference (the target moved by {gauge} mm)."
        ))?;
        let b = self.dev.stream_y(self.args.scale_time)?;
        if a.len() < 10 || b.len() < 10 {
            bail!("the scale step got too few readings ({} and {}): is the sensor in range at both positions?", a.len(), b.len());
        }
        let ((ma, sda), (mb, sdb)) = (mean_sd(&a), mean_sd(&b));
        let moved = (mb - ma).abs();
        if moved < 10.0 || moved < 10.0 * sda.max(sdb) {
            bail!(
                "the reading moved only {moved:.1} counts between the positions (noise sd {:.1}): was the gauge block put in?",
                sda.max(sdb)
            );
        }
        let pm = (gauge * 1e9 / moved).round() as i64;
        let new = self.rec.with_value(1, pm);
        check_bounds(&new, "the sensor's scale").context("the scale step")?;
        self.ask.say(&format!(
            "  y_pm_per_count: {} -> {} ({gauge} mm over {moved:.1} counts)",
            self.rec.y_pm_per_count, new.y_pm_per_count
        ));
        self.steps.insert(
            "scale".into(),
            json!({"gauge_mm": gauge, "mean_counts": [ma, mb], "sd_counts": [sda, sdb], "moved_counts": moved}),
        );
        self.rec = new;
        Ok(())
    }

    /// Step 3: the DAC's zero and span from holds at 0, ±1 V (the meter's readings the truth
    /// when given, which then calibrate the sense channel too; else the readback's).
    fn dac(&mut self) -> Result<()> {
        let device = self.device.clone();
        let (lo, hi) = (self.dev.id.v_min_uv, self.dev.id.v_max_uv);
        if lo > -1_000_000 || hi < 1_000_000 {
            bail!(
                "{device} drives {:.3} … {:.3} V: the dac step holds ±1 V, outside it",
                f64::from(lo) * 1e-6,
                f64::from(hi) * 1e-6
            );
        }
        self.ask.go(&format!(
            "\nStep 3 of 4, the DAC's zero and span (three holds of {} ms at 0, +1 and -1 V):\n  Switch the stage's supply ON. Replace the actuator by a 15 ohm resistor (or leave it \
             mounted: it takes 1 V for {} ms), and put a meter across the output if you have one.",
            self.args.hold_ms, self.args.hold_ms
        ))?;
        let mut codes = [0i64; 3];
        let mut sense = [f64::NAN; 3];
        let mut current = [f64::NAN; 3];
        let mut meter = [f64::NAN; 3];
        for (k, &v) in DAC_POINTS_UV.iter().enumerate() {
            (codes[k], sense[k], current[k], meter[k]) = self.dac_point(k, v)?;
        }
        let by_meter = meter.iter().all(|m| !m.is_nan());
        let truth = if by_meter { meter } else { sense };
        if truth.iter().any(|t| t.is_nan()) {
            bail!("{device} does not measure its output: give the meter's readings (--meter-v V0,V+,V-)");
        }
        if codes[1] == codes[2] {
            bail!(
                "the holds at +1 and -1 V drove the same DAC code {}",
                codes[1]
            );
        }
        let span = 4096.0 * (truth[1] - truth[2]) / (codes[1] - codes[2]) as f64;
        let zero = codes[0] as f64 - truth[0] * 4096.0 / span;
        let mut new = self
            .rec
            .with_value(3, span.round() as i64)
            .with_value(2, zero.round() as i64);
        if by_meter {
            new = sense_by_meter(&self.rec, new, &truth, &sense);
        }
        if !current[0].is_nan() {
            let na = f64::from(self.rec.isense_na_per_count);
            let zero = i64::from(self.rec.isense_zero) + (current[0] * 1000.0 / na).round() as i64;
            new = new.with_value(6, zero);
        }
        check_bounds(&new, "the DAC step").context("the dac step")?;
        let residuals: Vec<f64> = (0..3)
            .map(|k| {
                truth[k]
                    - (codes[k] as f64 - f64::from(new.dac_zero_code)) * f64::from(new.dac_span_uv)
                        / 4096.0
            })
            .collect();
        self.ask.say(&format!(
            "  dac_zero_code: {} -> {}, dac_span_uv: {} -> {} (by the {}; residuals {:.0}, {:.0}, {:.0} µV)",
            self.rec.dac_zero_code,
            new.dac_zero_code,
            self.rec.dac_span_uv,
            new.dac_span_uv,
            if by_meter { "meter" } else { "readback" },
            residuals[0],
            residuals[1],
            residuals[2]
        ));
        let num = |a: &[f64]| {
            a.iter()
                .map(|x| if x.is_nan() { Value::Null } else { json!(x) })
                .collect::<Vec<_>>()
        };
        self.steps.insert(
            "dac".into(),
            json!({
                "hold_uv": DAC_POINTS_UV, "codes": codes, "readback_uv": num(&sense),
                "current_ua": num(&current), "meter_uv": num(&meter), "by": if by_meter { "meter" } else { "readback" },
                "residuals_uv": residuals,
            }),
        );
        self.rec = new;
        self.dac_done = true;
        Ok(())
    }

    /// One hold of the dac step: the DAC code, the mean readback of the hold's second half
    /// (voltage µV, current µA; NaN when not measured) and the meter's reading (µV, NaN: none).
    fn dac_point(&mut self, k: usize, v: i32) -> Result<(i64, f64, f64, f64)> {
        let (mut sense, mut current) = (f64::NAN, f64::NAN);
        self.ask.say(&format!(
            "  holding {:+.3} V for {} ms…",
            f64::from(v) * 1e-6,
            self.args.hold_ms
        ));
        let got = self.dev.hold(v, self.args.hold_ms)?;
        if got.is_empty() {
            bail!(
                "the hold at {:+.3} V sent no readback in its second half",
                f64::from(v) * 1e-6
            );
        }
        let code = i64::from(got[got.len() - 1].dac_code);
        let vs: Vec<f64> = got
            .iter()
            .filter(|s| s.v_sense_uv != cal::NOT_MEASURED)
            .map(|s| f64::from(s.v_sense_uv))
            .collect();
        let is: Vec<f64> = got
            .iter()
            .filter(|s| s.i_sense_ua != cal::NOT_MEASURED)
            .map(|s| f64::from(s.i_sense_ua))
            .collect();
        if !vs.is_empty() {
            sense = mean_sd(&vs).0;
        }
        if !is.is_empty() {
            current = mean_sd(&is).0;
        }
        let meter = if self.args.meter_v.len() == 3 {
            self.args.meter_v[k] * 1e6
        } else if !self.ask.yes {
            crate::errln!(
                "  the meter's reading during that hold, V (Enter: none, use the readback):"
            );
            let l = self.ask.line()?;
            if l.trim().is_empty() {
                f64::NAN
            } else {
                meter_volts(&l).map_err(|e| bad_input(format!("the meter's reading: {e}")))? * 1e6
            }
        } else {
            f64::NAN
        };
        self.ask.say(&format!(
            "  code {}: readback {}{}",
            code,
            if sense.is_nan() {
                "not measured".to_string()
            } else {
                format!("{:+.4} V", sense * 1e-6)
            },
            if meter.is_nan() {
                String::new()
            } else {
                format!(", meter {:+.4} V", meter * 1e-6)
            }
        ));
        Ok((code, sense, current, meter))
    }

    /// Step 4: CAL_SET, read back in a new session (the ID and CAL_INFO), and the check: the
    /// holds again under the new record.
    fn write(&mut self) -> Result<()> {
        let device = self.device.clone();
        self.ask
            .go("\nStep 4 of 4, writing the record to the device (the stage stays off).")?;
        self.dev.hello()?;
        self.dev.send(&Frame::CalSet(self.rec))?;
        match self.dev.answer(Duration::from_secs(5))? {
            Some(Frame::Ack { of }) if of == kind::CAL_SET => {}
            Some(Frame::Error {
                code,
                about,
                detail,
            }) if about == kind::CAL_SET => bail!(
                "{device} refused the record: {}{}",
                error_code::name(code),
                if code == error_code::BAD_VALUE {
                    format!(": {} out of its bounds", cal::field_at(detail))
                } else {
                    format!(" ({})", error_code::describe(code))
                }
            ),
            other => {
                let now = self.dev.cal_get().ok();
                bail!(
                    "{device} did not acknowledge CAL_SET within 5 s ({other:?}); its record is now {}",
                    now.map_or("unknown".into(), |i| format!("seq {}", i.seq))
                )
            }
        }
        // Read back in a new session: the ID and the record.
        let id2 = self.dev.hello()?;
        let info = self.dev.cal_get()?;
        if info.record != self.rec || info.source != cal::SOURCE_FLASH {
            bail!(
                "{device}: the record read back differs from the one written ({:?})",
                info.record
            );
        }
        self.ask.say(&format!(
            "  written as seq {}; the new ID: {:.4} … {:.4} V, {} pm/count",
            info.seq,
            f64::from(id2.v_min_uv) * 1e-6,
            f64::from(id2.v_max_uv) * 1e-6,
            id2.y_pm_per_count
        ));
        if self.dac_done && info.features & cal::FEATURE_VOLTAGE != 0 {
            // The check: the same holds under the new record; the readback's residuals.
            let mut res = Vec::new();
            for &v in &DAC_POINTS_UV {
                let got = self.dev.hold(v, self.args.hold_ms)?;
                let vs: Vec<f64> = got
                    .iter()
                    .filter(|s| s.v_sense_uv != cal::NOT_MEASURED)
                    .map(|s| f64::from(s.v_sense_uv))
                    .collect();
                res.push(if vs.is_empty() {
                    f64::NAN
                } else {
                    mean_sd(&vs).0 - f64::from(v)
                });
            }
            self.ask.say(&format!(
                "  check under the new record: readback − command at 0, +1, -1 V: {:.0}, {:.0}, {:.0} µV",
                res[0], res[1], res[2]
            ));
            self.steps.insert("check".into(), json!({"hold_uv": DAC_POINTS_UV, "residuals_uv": res.iter().map(|x| if x.is_nan() { Value::Null } else { json!(x) }).collect::<Vec<_>>()}));
        }
        self.after = Some(info);
        self.new_id = Some(id2);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The arguments' parsers take exactly what their help texts say, and anything else is
        /// an error naming what is wanted.
        #[test]
        fn the_argument_parsers_accept_their_ranges_only(text in ".{0,24}", x in -1e3f64..1e3) {
            if let Ok(g) = gauge_mm(&text) {
                prop_assert!(g > 0.0 && g <= 100.0);
            }
            if let Ok(v) = meter_volts(&text) {
                prop_assert!(v.abs() <= 2.0);
            }
            let _ = step(&text);
            prop_assert_eq!(gauge_mm(&x.to_string()).is_ok(), x > 0.0 && x <= 100.0);
            prop_assert_eq!(meter_volts(&x.to_string()).is_ok(), x.abs() <= 2.0);
            prop_assert!(gauge_mm("nan").is_err() && meter_volts("inf").is_err());
        }
    }

    /// A keep-alive's echo that trails a hold is skipped, not taken for the next request's
    /// answer (seen under load: "TEST_HOLD: answered with HeartbeatEcho").
    #[test]
    fn a_late_heartbeat_echo_is_no_answer() {
        use serialport::SerialPort;
        use std::io::Write;
        let (mut master, slave) = serialport::TTYPort::pair().unwrap();
        let name = slave.name().unwrap_or_default();
        let mut dev = Dev {
            link: Link::here(Box::new(slave), &name),
            port: name,
            id: Identity::default(),
        };
        let mut bytes = Vec::new();
        Frame::HeartbeatEcho { nonce: 0xCA1B }.encode(&mut bytes);
        Frame::Ack {
            of: kind::TEST_HOLD,
        }
        .encode(&mut bytes);
        master.write_all(&bytes).unwrap();
        let got = dev.answer(Duration::from_secs(2)).unwrap();
        assert_eq!(
            got,
            Some(Frame::Ack {
                of: kind::TEST_HOLD
            })
        );
    }

    #[test]
    fn a_meter_refits_the_sense_channel_to_its_readings() {
        let rec = CalRecord::build_default();
        // A channel reading 1 % low with a 5-count zero error: the meter's truth restores it.
        let truth = [0.0, 1e6, -1e6];
        let sense = [-260.0, 0.99e6 - 260.0, -0.99e6 - 260.0];
        let new = sense_by_meter(&rec, rec, &truth, &sense);
        let nv = f64::from(new.vsense_nv_per_count);
        assert!((nv - 100_708.0 / 0.99).abs() < 2.0, "{new:?}");
        let back = |s: f64| {
            let raw = f64::from(rec.vsense_zero) + s * 1000.0 / f64::from(rec.vsense_nv_per_count);
            (raw - f64::from(new.vsense_zero)) * nv / 1000.0
        };
        for (t, s) in truth.iter().zip(sense) {
            assert!((back(s) - t).abs() < 100.0, "{t} {s}: {}", back(s));
        }
        assert_eq!(sense_by_meter(&rec, rec, &truth, &[f64::NAN; 3]), rec);
    }
}

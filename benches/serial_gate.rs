//! The serial driver (`SerialPlant`: its reader thread, the decoder, the channel, the sequence
//! and time checks, the answers) on an in-memory link in lock step with the device core and
//! the model plant behind it: no pseudo-terminal and no clock, so the work per sample does not
//! depend on how fast the machine is. The device takes its next sample as soon as the host has
//! answered the last one (device time advances one period per sample), the host answers every
//! sample with 0.5 sin(πt) V, as `serial_link` does.
//!
//! This is the serial workload of the instruction-count gate (`.ci/perf`), where valgrind
//! counts it; it also prints the time per sample, which includes the two thread hand-offs per
//! sample that a real port has too.
//!
//!   cargo bench --bench serial_gate                        # 100 000 samples
//!   PPY_BENCH_SAMPLES=20000 cargo bench --bench serial_gate
#![allow(clippy::disallowed_macros)] // a test or bench prints to its own terminal

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use ppybench::experiment::setup::{emulator_config, model_plant};
use ppybench::experiment::Profile;
use ppybench::plant::serial::device::Device;
use ppybench::plant::serial::protocol::{Decoder, Frame};
use ppybench::plant::serial::{ModelPlant, SerialConfig, SerialPlant};
use ppybench::plant::Plant;

// The in-memory port the serial property tests use too.
#[path = "../tests/integration/common/mem_port.rs"]
mod mem_port;

const RATE_HZ: f64 = 1000.0;

/// The device end: frames from the host in, the device core's answers and samples out.
struct Link {
    to_host: VecDeque<u8>,
    decoder: Decoder,
    device: Device,
    /// Built at CONFIGURE, as the emulator does.
    plant: Option<ModelPlant>,
    profile: Profile,
    y_pm_per_count: u32,
    /// The device's µs clock: one period per sample taken.
    now_us: u32,
    wire: Vec<u8>,
}

impl Link {
    /// Take the next sample (applying the voltage the device holds) and queue it.
    fn tick(&mut self) {
        let plant = self.plant.as_mut().expect("configured before START");
        if self.device.next_seq() > 0 {
            self.now_us = self.now_us.wrapping_add(self.device.period_us());
            plant
                .apply(self.device.dac_uv() as f64 * 1e-6)
                .expect("apply");
        }
        let y_mm = plant.next_sample().expect("sample").y_mm;
        let y = (y_mm * 1e9 / self.y_pm_per_count as f64).round() as i32;
        if let Some(f) = self.device.tick(self.now_us, y, false) {
            self.send(&f);
        }
    }

    fn send(&mut self, f: &Frame) {
        self.wire.clear();
        f.encode(&mut self.wire);
        self.to_host.extend(&self.wire);
    }

    fn on_bytes(&mut self, buf: &[u8]) {
        let mut frames = Vec::new();
        self.decoder.push(buf, |r| frames.extend(r.ok()));
        for f in frames {
            let answer = self.device.on_frame(self.now_us, &f);
            if let (Frame::Configure { period_us }, Some(Frame::Ack { .. })) = (&f, &answer) {
                self.plant =
                    Some(model_plant(&self.profile, 1e6 / *period_us as f64).expect("plant"));
            }
            if let Some(a) = answer {
                self.send(&a);
            }
            match f {
                // The first sample at once, as a device does on START.
                Frame::Start if self.device.streaming() => self.tick(),
                // The answer to sample n: take sample n + 1.
                Frame::SetVoltage { .. } if self.device.streaming() => self.tick(),
                _ => {}
            }
        }
    }
}

impl mem_port::DeviceEnd for Link {
    fn to_host(&mut self) -> &mut VecDeque<u8> {
        &mut self.to_host
    }

    fn on_host_bytes(&mut self, bytes: &[u8]) {
        self.on_bytes(bytes);
    }
}

fn main() {
    let n: u64 = std::env::var("PPY_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let profile = Profile::default();
    let cfg = emulator_config(&profile);
    let port = mem_port::MemPort::new(Link {
        to_host: VecDeque::new(),
        decoder: Decoder::new(),
        device: Device::new(cfg.identity),
        plant: None,
        profile,
        y_pm_per_count: cfg.identity.y_pm_per_count,
        now_us: 0,
        wire: Vec::new(),
    });
    // No sample is ever late here: a stall timeout far above any pause of a loaded (or
    // valgrind-slowed) host keeps the driver on its one path, sample after sample.
    let serial = SerialConfig {
        stall_timeout: Duration::from_secs(3600),
        handshake_timeout: Duration::from_secs(60),
        retry_interval: Duration::from_secs(30),
        stop_ack_timeout: Duration::from_secs(30),
        ..SerialConfig::new(RATE_HZ)
    };
    let mut plant = SerialPlant::on_port(Box::new(port), "mem", &serial).expect("handshake");
    let t0 = Instant::now();
    let (mut sum_y, mut flagged) = (0.0f64, 0u64);
    for _ in 0..n {
        let s = plant.next_sample().expect("sample");
        sum_y += s.y_mm;
        flagged += (s.flags != 0) as u64;
        let v = 0.5 * (std::f64::consts::PI * s.t_s).sin();
        plant.apply(v).expect("apply");
    }
    let wall = t0.elapsed();
    let c = plant.counters();
    plant.shutdown().expect("shutdown");
    println!("serial driver on an in-memory link in lock step, {n} samples:");
    println!(
        "  {:.0} ns per sample ({:.3} s); flagged {flagged}, mean y {:.6} mm",
        wall.as_secs_f64() * 1e9 / n.max(1) as f64,
        wall.as_secs_f64(),
        sum_y / n.max(1) as f64
    );
    println!(
        "  counters: crc {}, gaps {}, late {}, missing {}, stop ack missing {}",
        c.crc_errors, c.sequence_gaps, c.late_answers, c.missing_samples, c.stop_ack_missing
    );
}

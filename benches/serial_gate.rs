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

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use ppybench::experiment::setup::{emulator_config, model_plant};
use ppybench::experiment::Profile;
use ppybench::plant::serial::device::Device;
use ppybench::plant::serial::protocol::{Decoder, Frame};
use ppybench::plant::serial::{ModelPlant, SerialConfig, SerialPlant};
use ppybench::plant::Plant;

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

#[derive(Clone)]
struct MemPort {
    link: Arc<(Mutex<Link>, Condvar)>,
    timeout: Duration,
}

impl Read for MemPort {
    /// What the device has queued; else wait for it up to the port's timeout (the driver's
    /// reader uses a short one to notice its stop flag), as a serial port does.
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let (lock, cv) = &*self.link;
        let mut link = lock.lock().unwrap();
        let until = Instant::now() + self.timeout;
        loop {
            if !link.to_host.is_empty() {
                let n = buf.len().min(link.to_host.len());
                for (d, s) in buf.iter_mut().zip(link.to_host.drain(..n)) {
                    *d = s;
                }
                return Ok(n);
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(std::io::ErrorKind::TimedOut.into());
            }
            link = cv.wait_timeout(link, left).unwrap().0;
        }
    }
}

impl Write for MemPort {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let (lock, cv) = &*self.link;
        lock.lock().unwrap().on_bytes(buf);
        cv.notify_all();
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl serialport::SerialPort for MemPort {
    fn name(&self) -> Option<String> {
        Some("mem".into())
    }
    fn baud_rate(&self) -> serialport::Result<u32> {
        Ok(115_200)
    }
    fn data_bits(&self) -> serialport::Result<serialport::DataBits> {
        Ok(serialport::DataBits::Eight)
    }
    fn flow_control(&self) -> serialport::Result<serialport::FlowControl> {
        Ok(serialport::FlowControl::None)
    }
    fn parity(&self) -> serialport::Result<serialport::Parity> {
        Ok(serialport::Parity::None)
    }
    fn stop_bits(&self) -> serialport::Result<serialport::StopBits> {
        Ok(serialport::StopBits::One)
    }
    fn timeout(&self) -> Duration {
        self.timeout
    }
    fn set_baud_rate(&mut self, _: u32) -> serialport::Result<()> {
        Ok(())
    }
    fn set_data_bits(&mut self, _: serialport::DataBits) -> serialport::Result<()> {
        Ok(())
    }
    fn set_flow_control(&mut self, _: serialport::FlowControl) -> serialport::Result<()> {
        Ok(())
    }
    fn set_parity(&mut self, _: serialport::Parity) -> serialport::Result<()> {
        Ok(())
    }
    fn set_stop_bits(&mut self, _: serialport::StopBits) -> serialport::Result<()> {
        Ok(())
    }
    fn set_timeout(&mut self, timeout: Duration) -> serialport::Result<()> {
        self.timeout = timeout;
        Ok(())
    }
    fn write_request_to_send(&mut self, _: bool) -> serialport::Result<()> {
        Ok(())
    }
    fn write_data_terminal_ready(&mut self, _: bool) -> serialport::Result<()> {
        Ok(())
    }
    fn read_clear_to_send(&mut self) -> serialport::Result<bool> {
        Ok(true)
    }
    fn read_data_set_ready(&mut self) -> serialport::Result<bool> {
        Ok(true)
    }
    fn read_ring_indicator(&mut self) -> serialport::Result<bool> {
        Ok(false)
    }
    fn read_carrier_detect(&mut self) -> serialport::Result<bool> {
        Ok(true)
    }
    fn bytes_to_read(&self) -> serialport::Result<u32> {
        Ok(self.link.0.lock().unwrap().to_host.len() as u32)
    }
    fn bytes_to_write(&self) -> serialport::Result<u32> {
        Ok(0)
    }
    fn clear(&self, _: serialport::ClearBuffer) -> serialport::Result<()> {
        Ok(())
    }
    fn try_clone(&self) -> serialport::Result<Box<dyn serialport::SerialPort>> {
        Ok(Box::new(self.clone()))
    }
    fn set_break(&self) -> serialport::Result<()> {
        Ok(())
    }
    fn clear_break(&self) -> serialport::Result<()> {
        Ok(())
    }
}

fn main() {
    let n: u64 = std::env::var("PPY_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let profile = Profile::default();
    let cfg = emulator_config(&profile);
    let port = MemPort {
        link: Arc::new((
            Mutex::new(Link {
                to_host: VecDeque::new(),
                decoder: Decoder::new(),
                device: Device::new(cfg.identity),
                plant: None,
                profile,
                y_pm_per_count: cfg.identity.y_pm_per_count,
                now_us: 0,
                wire: Vec::new(),
            }),
            Condvar::new(),
        )),
        timeout: Duration::from_millis(50),
    };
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

//! The serial link at 1 kHz through a pseudo-terminal: driver and emulator in one process,
//! the emulator running the model of the typical actuator, the host answering every sample.
//! Reports the achieved rate, lost samples, host processing per sample (reader decode to
//! answer written) and the device-side answer round trip; then the pure protocol cost.
//!
//!   cargo bench --bench serial_link              # 20 s
//!   PPY_BENCH_SECS=600 cargo bench --bench serial_link
#![allow(clippy::disallowed_macros)] // a test or bench prints to its own terminal

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use ppybench::experiment::setup::{emulator_config, model_plant};
use ppybench::experiment::Profile;
use ppybench::plant::serial::emulator::{Emulator, PlantFactory};
use ppybench::plant::serial::protocol::{Decoder, Frame, SampleFrame};
use ppybench::plant::serial::{LatencyHistogram, SerialConfig, SerialPlant};
use ppybench::plant::{flags, Plant};

fn link(seconds: f64) {
    let profile = Profile::default();
    let cfg = emulator_config(&profile);
    let factory: PlantFactory =
        Box::new(move |rate| Ok(Box::new(model_plant(&profile, rate)?) as Box<dyn Plant>));
    let mut emu = Emulator::new(cfg, factory).expect("emulator");
    let path = emu.slave_path().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let device = std::thread::spawn(move || emu.run(&flag));

    let mut plant =
        SerialPlant::open(&path, 115_200, &SerialConfig::new(1000.0)).expect("handshake");
    let n = (seconds * 1000.0) as u64;
    let (mut missing, mut late) = (0u64, 0u64);
    let mut gap = LatencyHistogram::new();
    let t0 = Instant::now();
    let mut prev = t0;
    for _ in 0..n {
        let s = plant.next_sample().expect("sample");
        let now = Instant::now();
        gap.record(now - prev);
        prev = now;
        if s.flags & flags::MISSING != 0 {
            missing += 1;
        }
        if s.flags & flags::LATE != 0 {
            late += 1;
        }
        let v = 0.5 * (2.0 * std::f64::consts::PI * 0.5 * s.t_s).sin();
        plant.apply(v).expect("apply");
    }
    let wall = t0.elapsed().as_secs_f64();
    let c = plant.counters();
    let host = plant.answer_latency();
    plant.shutdown().expect("shutdown");
    stop.store(true, Ordering::Relaxed);
    let report = device.join().unwrap().expect("emulator run");
    println!("serial link, 1 kHz over a pty, {seconds} s:");
    println!(
        "  {n} samples in {wall:.3} s = {:.2} Hz; missing {missing}, late answers {late} ({:.3} %)",
        n as f64 / wall,
        100.0 * late as f64 / n as f64
    );
    println!(
        "  counters: crc {}, gaps {}, late {}, missing {}",
        c.crc_errors, c.sequence_gaps, c.late_answers, c.missing_samples
    );
    println!("  host processing per sample: {host}");
    println!("  device-side answer round trip: {}", report.answer_rtt);
    println!("  emulator tick lateness: {}", report.tick_lateness);
    println!("  host gap between samples: {}", gap.stats());
    println!(
        "  emulator: {} sent, {} ticks missed, {} stale",
        report.counters.samples_sent, report.counters.ticks_missed, report.counters.stale_samples
    );
}

/// Decode a sample frame and encode the answer: the protocol's own share of a sample.
fn protocol_cost() {
    let wire = Frame::Sample(SampleFrame {
        seq: 42,
        t_us: 42_000,
        y: 123_456,
        v_uv: -1_250_000,
        status: 0,
    })
    .to_wire();
    let mut dec = Decoder::new();
    let mut out = Vec::with_capacity(64);
    let n = 2_000_000u32;
    let t0 = Instant::now();
    let mut acc = 0u64;
    for i in 0..n {
        dec.push(std::hint::black_box(&wire), |r| {
            if let Ok(Frame::Sample(s)) = r {
                acc += s.seq as u64;
            }
        });
        out.clear();
        Frame::SetVoltage { seq: i, v_uv: 1 }.encode(&mut out);
        acc += out.len() as u64;
    }
    let per = t0.elapsed() / n;
    std::hint::black_box(acc);
    println!("protocol per sample (decode SAMPLE + encode SET_VOLTAGE): {per:?}");
}

fn main() {
    let seconds = std::env::var("PPY_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    protocol_cost();
    link(seconds);
}

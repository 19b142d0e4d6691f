//! `ppybench openloop`: drive the plant with a voltage signal, open loop, as fast as it goes.
//!
//! Per sample: read y at t_k, apply V(t_k) (clamped by the plant), hold it to t_{k+1}. With
//! `--csv` every sample is a row `t_s,v_V,y_mm` (v the voltage actually held), after `#` header
//! lines; formatting and writing run on a second thread, handed rows in batches.

use std::io::Write;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{bail, Context, Result};

use crate::experiment::log::NumWriter;
use crate::experiment::profile::Profile;
use crate::experiment::setup;
use crate::plant::PlantKind;
use crate::plant::{flags, Plant};
use crate::signal::{Signal, SignalGen, SIGNAL_FORMS};
use crate::units::{format_duration, parse_duration};

/// `ppybench openloop`: drive the simulated trilayer with a voltage signal (no controller).
#[derive(Debug, clap::Args)]
pub struct OpenloopArgs {
    /// Built-in profile name or path to a TOML file.
    #[arg(long, default_value = "typical")]
    pub profile: String,
    /// The voltage, V: step:AMP, sine:AMP@FREQ_HZ, or a sum joined by '+'
    /// (e.g. sine:0.3@0.5+sine:0.2@0.1).
    #[arg(long, value_name = "SPEC", value_parser = parse_signal)]
    pub input: Signal,
    /// How long to run, in plant time: 500ms, 100s, 30m, 4h.
    #[arg(long, value_name = "DUR", value_parser = parse_duration_arg, allow_hyphen_values = true)]
    pub duration: f64,
    /// Write every sample to this CSV file ('-' for standard output).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Switch off drying, noise, quantisation, hysteresis and damage.
    #[arg(long)]
    pub ideal: bool,
    /// Seed of the sensor noise (default: the profile's experiment.seed).
    #[arg(long)]
    pub seed: Option<u64>,
}

fn parse_signal(text: &str) -> Result<Signal, String> {
    let signal: Signal = text.parse().map_err(|e: anyhow::Error| e.to_string())?;
    if signal.terms.is_empty() {
        return Err(format!("empty signal; accepted forms: {SIGNAL_FORMS}"));
    }
    Ok(signal)
}

fn parse_duration_arg(text: &str) -> Result<f64, String> {
    parse_duration(text).map_err(|e| e.to_string())
}

/// Rows handed to the writer thread at a time.
const BATCH: usize = 16_384;

/// Fixed-point decimals per column: 1 µs, 0.1 mV, 0.1 µm (the sensor resolves 5 µm).
const T_DECIMALS: u32 = 6;
const V_DECIMALS: u32 = 4;
const Y_DECIMALS: u32 = 4;

/// What a run saw, for the summary.
struct RunStats {
    samples: u64,
    clamped: u64,
    y_min: f64,
    y_max: f64,
    wall_s: f64,
}

/// Drive `plant` with `signal` for `samples` ticks; `row` gets (t, v held, y) of each.
fn drive(
    plant: &mut dyn Plant,
    signal: &Signal,
    samples: u64,
    mut row: impl FnMut(f64, f64, f64) -> Result<()>,
) -> Result<RunStats> {
    let start = Instant::now();
    let (mut y_min, mut y_max, mut clamped) = (f64::INFINITY, f64::NEG_INFINITY, 0);
    let mut result = Ok(());
    let mut input = SignalGen::new(signal, 1.0 / plant.sample_rate_hz());
    for _ in 0..samples {
        let s = match plant.next_sample() {
            Ok(s) => s,
            Err(e) => {
                result = Err(e);
                break;
            }
        };
        if s.flags & flags::INPUT_CLAMPED != 0 {
            clamped += 1;
        }
        y_min = y_min.min(s.y_mm);
        y_max = y_max.max(s.y_mm);
        let v = match plant.apply(input.next_value()) {
            Ok(v) => v,
            Err(e) => {
                result = Err(e);
                break;
            }
        };
        if let Err(e) = row(s.t_s, v, s.y_mm) {
            result = Err(e);
            break;
        }
    }
    // Every way out commands 0 V.
    let stop = plant.shutdown();
    result?;
    stop?;
    Ok(RunStats {
        samples,
        clamped,
        y_min,
        y_max,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// The writer thread: formats batches of rows and writes them; returns the emptied batches.
fn spawn_writer(
    mut out: Box<dyn Write + Send>,
    header: String,
    rx: mpsc::Receiver<Vec<[f64; 3]>>,
    back: mpsc::SyncSender<Vec<[f64; 3]>>,
) -> std::thread::JoinHandle<Result<Box<dyn Write + Send>>> {
    std::thread::spawn(move || {
        out.write_all(header.as_bytes())?;
        let mut buf = Vec::with_capacity(BATCH * 32);
        // The experiment log's fixed-point digits: one number formatter for the crate.
        let mut nw = NumWriter::new();
        for mut batch in rx {
            buf.clear();
            for &[t, v, y] in &batch {
                nw.fixed(&mut buf, t, T_DECIMALS);
                buf.push(b',');
                nw.fixed(&mut buf, v, V_DECIMALS);
                buf.push(b',');
                nw.fixed(&mut buf, y, Y_DECIMALS);
                buf.push(b'\n');
            }
            out.write_all(&buf)?;
            batch.clear();
            let _ = back.try_send(batch);
        }
        out.flush()?;
        Ok(out)
    })
}

fn header(profile: &Profile, plant: &dyn Plant, args: &OpenloopArgs, seed: u64) -> String {
    let mut h = String::new();
    h += &format!(
        "# ppybench {} openloop\n# profile: {}\n# plant: {}\n# input: {} (V)\n# duration_s: {}\n# seed: {}\n# ideal: {}\n# start_utc: {}\n",
        env!("CARGO_PKG_VERSION"),
        profile.name,
        plant.describe(),
        args.input,
        args.duration,
        seed,
        args.ideal,
        chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
    );
    h += "# resolved profile:\n";
    for line in profile.resolved_toml().lines() {
        h += "#   ";
        h += line;
        h += "\n";
    }
    h += "t_s,v_V,y_mm\n";
    h
}

pub fn run(args: OpenloopArgs) -> Result<()> {
    let profile = Profile::load(&args.profile)?;
    if profile.plant.kind != PlantKind::Sim {
        bail!(
            "profile '{}' has plant.kind = \"serial\": openloop drives the built-in simulated trilayer \
             only (set plant.kind = \"sim\")",
            profile.name
        );
    }
    let seed = args.seed.unwrap_or(profile.experiment.seed);
    let mut plant = setup::sim_plant(&profile, seed, args.ideal)?;
    let fs = plant.sample_rate_hz();
    let samples = (args.duration * fs).round() as u64;
    if samples == 0 {
        bail!(
            "duration {} s is shorter than one sample at {fs} Hz",
            args.duration
        );
    }
    let start_branches = plant.branches();
    let to_stdout = args.csv.as_deref().is_some_and(|p| p.as_os_str() == "-");

    let stats = match args.csv.as_deref() {
        None => drive(&mut plant, &args.input, samples, |_, _, _| Ok(()))?,
        Some(path) => {
            let out: Box<dyn Write + Send> = if to_stdout {
                Box::new(std::io::BufWriter::new(std::io::stdout()))
            } else {
                Box::new(
                    std::fs::File::create(path)
                        .with_context(|| format!("cannot create {}", path.display()))?,
                )
            };
            let head = header(&profile, &plant, &args, seed);
            let (tx, rx) = mpsc::sync_channel::<Vec<[f64; 3]>>(4);
            let (back_tx, back_rx) = mpsc::sync_channel::<Vec<[f64; 3]>>(8);
            let writer = spawn_writer(out, head, rx, back_tx);
            let mut batch = Vec::with_capacity(BATCH);
            let send = |batch: &mut Vec<[f64; 3]>| -> Result<()> {
                let next = back_rx
                    .try_recv()
                    .unwrap_or_else(|_| Vec::with_capacity(BATCH));
                let full = std::mem::replace(batch, next);
                tx.send(full)
                    .map_err(|_| anyhow::anyhow!("the CSV writer stopped"))
            };
            let run = drive(&mut plant, &args.input, samples, |t, v, y| {
                batch.push([t, v, y]);
                if batch.len() == BATCH {
                    send(&mut batch)?;
                }
                Ok(())
            });
            let flushed = if batch.is_empty() {
                Ok(())
            } else {
                send(&mut batch)
            };
            drop(tx);
            let written = writer
                .join()
                .map_err(|_| anyhow::anyhow!("the CSV writer panicked"))?;
            let place = path.display();
            let mut out = written.with_context(|| format!("cannot write {place}"))?;
            let stats = run?;
            flushed?;
            let footer = format!(
                "# end_utc: {}\n# samples: {}, clamped: {}, damage: {:.6}, stop: done\n",
                chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
                stats.samples,
                stats.clamped,
                plant.damage()
            );
            out.write_all(footer.as_bytes())
                .and_then(|()| out.flush())
                .with_context(|| format!("cannot write {place}"))?;
            stats
        }
    };

    let a = plant.actuator_now();
    let start = plant.actuator_start();
    let summary = format!(
        "openloop: {} samples ({} at {} Hz), input {} V{}\n\
         \x20 plant   D = {:.3e} m^2/s (start {:.3e}), R = {:.3} ohm, C_m = {:.4e} m/C, damage {:.4}\n\
         \x20 network {} branches (start {}), rebuilt {} times\n\
         \x20 y       {:.4} .. {:.4} mm; {} samples clamped to the plant's range\n\
         \x20 wall    {:.3} s ({:.2} M samples/s){}\n",
        stats.samples,
        format_duration(args.duration),
        fs,
        args.input,
        if args.ideal { ", ideal plant" } else { "" },
        a.d,
        start.d,
        a.r,
        a.cm,
        plant.damage(),
        plant.branches(),
        start_branches,
        plant.rediscretisations(),
        stats.y_min,
        stats.y_max,
        stats.clamped,
        stats.wall_s,
        stats.samples as f64 / stats.wall_s.max(1e-9) / 1e6,
        match args.csv.as_deref() {
            Some(p) if !to_stdout => format!("\n  csv     {}", p.display()),
            _ => String::new(),
        }
    );
    if to_stdout {
        eprint!("{summary}");
    } else {
        crate::out!("{summary}")?;
    }
    Ok(())
}

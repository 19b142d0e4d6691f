//! `ppybench emulate`: a protocol-v1 DAQ on a pseudo-terminal, the plant behind it, until
//! Ctrl-C. PATH becomes a symbolic link to the terminal a host connects to.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
pub struct EmulateArgs {
    /// Built-in profile name or path to a TOML file: the actuator behind the device and its
    /// input range (sim.input_limit_v).
    #[arg(long, default_value = "typical")]
    pub profile: String,
    /// Make PATH a symbolic link to the device's terminal (connect with --port PATH).
    #[arg(long, value_name = "PATH")]
    pub link: PathBuf,
    /// Flip one bit in this share of the sample frames (0…1).
    #[arg(long, value_name = "RATE", default_value_t = 0.0)]
    pub corrupt: f64,
    /// Leave out this share of the sample frames (0…1).
    #[arg(long, value_name = "RATE", default_value_t = 0.0)]
    pub drop: f64,
    /// Go silent this long after each START (250ms, 10s, 5m): the host must stop on a stall.
    #[arg(long, value_name = "DUR", value_parser = duration)]
    pub stall_after: Option<Duration>,
    /// Close the terminal this long after each START, as if unplugged; plugged back in 1 s later.
    #[arg(long, value_name = "DUR", value_parser = duration)]
    pub hangup_after: Option<Duration>,
    /// Seed of the fault injection (default: the profile's experiment.seed).
    #[arg(long)]
    pub seed: Option<u64>,
}

fn duration(text: &str) -> Result<Duration, String> {
    crate::units::parse_duration(text)
        .map(Duration::from_secs_f64)
        .map_err(|e| e.to_string())
}

/// Point `link` at `target`, replacing only a symbolic link (a stale one from an earlier run).
#[cfg(unix)]
fn make_link(link: &std::path::Path, target: &str) -> Result<()> {
    use anyhow::{bail, Context};
    match std::fs::symlink_metadata(link) {
        Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)
            .with_context(|| format!("cannot replace the old link {}", link.display()))?,
        Ok(_) => bail!(
            "{} exists and is not a symbolic link: refusing to replace it",
            link.display()
        ),
        Err(_) => {}
    }
    std::os::unix::fs::symlink(target, link)
        .with_context(|| format!("cannot create the link {} -> {target}", link.display()))
}

/// Remove `link` if it still points at `target` (another emulator may have taken it over).
#[cfg(unix)]
fn remove_link(link: &std::path::Path, target: &str) {
    if std::fs::read_link(link).is_ok_and(|t| t == std::path::Path::new(target)) {
        let _ = std::fs::remove_file(link);
    }
}

#[cfg(unix)]
pub fn run(args: EmulateArgs) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    use crate::experiment::{setup, Profile};
    use crate::plant::serial::emulator::{Emulator, Exit, Faults};
    use crate::plant::Plant;

    let profile = Profile::load(&args.profile)?;
    let mut cfg = setup::emulator_config(&profile);
    cfg.faults = Faults {
        corrupt: args.corrupt,
        drop: args.drop,
        stall_after: args.stall_after,
        hangup_after: args.hangup_after,
    };
    cfg.seed = args.seed.unwrap_or(cfg.seed);
    cfg.verbose = true;
    // The simulated trilayer behind the device, rebuilt fresh at the rate each CONFIGURE asks.
    let (plant_profile, plant_seed) = (profile.clone(), cfg.seed);
    let factory = Box::new(move |rate: f64| -> Result<Box<dyn Plant>> {
        let mut p = plant_profile.clone();
        p.plant.sample_rate_hz = rate;
        Ok(Box::new(setup::sim_plant(&p, plant_seed, false)?))
    });
    let mut emulator = Emulator::new(cfg.clone(), factory)?;

    let stop = Arc::new(AtomicBool::new(false));
    crate::outcome::install_quit_handlers(&stop)?;

    let id = &cfg.identity;
    eprintln!(
        "ppybench emulate: protocol v1 DAQ (SN {}, up to {} Hz, {:.3}…{:.3} V, {} nm/count), \
         profile {}",
        id.serial_str(),
        id.max_rate_hz,
        id.v_min_uv as f64 * 1e-6,
        id.v_max_uv as f64 * 1e-6,
        id.y_pm_per_count as f64 * 1e-3,
        profile.name
    );
    let f = &cfg.faults;
    if f.corrupt > 0.0 || f.drop > 0.0 || f.stall_after.is_some() || f.hangup_after.is_some() {
        let after = |d: Option<Duration>| {
            d.map_or("never".to_string(), |d| {
                crate::units::format_duration(d.as_secs_f64())
            })
        };
        eprintln!(
            "ppybench emulate: faults: corrupt {}, drop {}, stall after {}, hang up after {} (seed {})",
            f.corrupt,
            f.drop,
            after(f.stall_after),
            after(f.hangup_after),
            cfg.seed
        );
    }
    let result = loop {
        let target = emulator.slave_path().to_string();
        if let Err(e) = make_link(&args.link, &target) {
            break Err(e);
        }
        eprintln!(
            "ppybench emulate: {} -> {target}; connect with --plant serial --port {}; Ctrl-C to stop",
            args.link.display(),
            args.link.display()
        );
        let report = emulator.run(&stop);
        remove_link(&args.link, &target);
        match report {
            Err(e) => break Err(e),
            Ok(r) => {
                let c = r.counters;
                eprintln!(
                    "ppybench emulate: {} samples sent, {} dropped, {} corrupted, {} ticks missed, \
                     {} stale, {} watchdog trips, {} bad frames received",
                    c.samples_sent,
                    c.samples_dropped,
                    c.samples_corrupted,
                    c.ticks_missed,
                    c.stale_samples,
                    c.watchdog_trips,
                    c.bad_frames_received
                );
                if r.answer_rtt.count > 0 {
                    eprintln!("ppybench emulate: answer round trip: {}", r.answer_rtt);
                }
                if r.exit == Exit::Stopped {
                    break Ok(());
                }
            }
        }
        // Unplugged: wait, then plug a new terminal in (a host must reconnect).
        std::thread::sleep(Duration::from_secs(1));
        if stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        if let Err(e) = emulator.replug() {
            break Err(e);
        }
    };
    eprintln!("ppybench emulate: stopped");
    result
}

#[cfg(not(unix))]
pub fn run(args: EmulateArgs) -> Result<()> {
    let _ = args;
    anyhow::bail!("ppybench emulate needs a Unix pseudo-terminal")
}

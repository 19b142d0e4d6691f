//! `ppybench emulate`: a protocol-v1 DAQ on a pseudo-terminal, the plant behind it, until
//! Ctrl-C. PATH becomes a symbolic link to the terminal a host connects to. With `--loop` the
//! device has the extension LOOP (docs/protocol.md §14) and runs the core's loop itself.
//!
//! SIGINT, SIGTERM and SIGQUIT stop it (the link removed, exit 130 / 143 / 131, as every
//! command). SIGHUP does not: an emulator is a device other processes may be running an
//! experiment on, and the terminal it was started in going away (a dropped SSH session) is
//! no reason to pull that device from under them; its messages then go to /dev/null.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
#[command(mut_arg("profile", |a| a.help("Built-in profile name or path to a TOML file: the plant behind the device (sim.*: the trilayer, or model (24) alone with sim.model = \"second-order\") and its input range (sim.input_limit_v); typical is Table I's trilayer, the settings of the runs' default batch-one but for its name").default_value("typical").short(None)))]
#[command(mut_arg("sets", |a| a.help("Override any profile key, e.g. --set sim.model=second-order --set sim.second_order.a1=22 (repeatable)")))]
pub struct EmulateArgs {
    #[command(flatten)]
    pub profile: crate::commands::ProfileArgs,
    /// Make PATH a symbolic link to the device's terminal (connect with --port PATH).
    #[arg(long, value_name = "PATH")]
    pub link: PathBuf,
    /// Flip one bit in this share of the sample frames (0…1).
    #[arg(long, value_name = "RATE", default_value_t = 0.0, value_parser = rate, allow_hyphen_values = true)]
    pub corrupt: f64,
    /// Leave out this share of the sample frames (0…1).
    #[arg(long, value_name = "RATE", default_value_t = 0.0, value_parser = rate, allow_hyphen_values = true)]
    pub drop: f64,
    /// Go silent this long after each START (250ms, 10s, 5m): the host must stop on a stall.
    #[arg(long, value_name = "DUR", value_parser = duration)]
    pub stall_after: Option<Duration>,
    /// Close the terminal this long after each START, as if unplugged; plugged back in 1 s later.
    #[arg(long, value_name = "DUR", value_parser = duration)]
    pub hangup_after: Option<Duration>,
    /// With --hangup-after: the device keeps running through the hang-up (a board powered on
    /// its own whose link was pulled, or whose host closed its port), its loop and ring
    /// intact, at a new terminal behind the same link 1 s later; without it a freshly
    /// booted device is plugged back.
    #[arg(long, requires = "hangup_after")]
    pub hangup_keeps_state: bool,
    /// After N samples of each session the sequence counter jumps ahead by K (N:K): a device
    /// that loses count.
    #[arg(long, value_name = "N:K", value_parser = pair::<u64, u32>)]
    pub seq_jump: Option<(u64, u32)>,
    /// After N samples of each session every t_us sent is off by US µs (N:US; negative goes
    /// back): a clock that disagrees with the sequence numbers.
    #[arg(long, value_name = "N:US", value_parser = pair::<u64, i64>, allow_hyphen_values = true)]
    pub time_jump: Option<(u64, i64)>,
    /// Corrupt the first ACK of these frames in every session: configure, start, stop
    /// (comma-separated).
    #[arg(long, value_name = "FRAMES", value_delimiter = ',', value_parser = ack_kind)]
    pub lose_ack: Vec<u8>,
    /// The sensor's range, mm: readings beyond ±MM go out clipped, flagged OVERRANGE.
    #[arg(long, value_name = "MM", value_parser = sensor_range)]
    pub sensor_range: Option<f64>,
    /// The output range the device reports and clamps to, V (default ±sim.input_limit_v;
    /// within ±2147 V, what the ID's µV fields hold).
    #[arg(long, value_name = "V", allow_hyphen_values = true, value_parser = volts)]
    pub v_min: Option<f64>,
    /// The top of that output range, V (default +sim.input_limit_v); above --v-min.
    #[arg(long, value_name = "V", allow_hyphen_values = true, value_parser = volts)]
    pub v_max: Option<f64>,
    /// Run the device loop under SCHED_FIFO with locked memory, as a board's own processor
    /// would not share the host's load; a refusal is reported and the emulator runs on.
    #[arg(long)]
    pub realtime: bool,
    /// Seed of the fault injection (default: the profile's experiment.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Announce the extension LOOP (protocol §14) in CAPS_INFO and run the controller on the
    /// device, with a ring of 6 s of samples; without it the device is a v1.1 device.
    #[arg(long = "loop")]
    pub with_loop: bool,
    /// Announce the extension CAL (protocol §15): a calibration record set over the link,
    /// TEST_HOLD and the output's readback (voltage, and the simulated actuator's current).
    /// The record lives in memory unless --cal-file keeps it.
    #[arg(long = "cal")]
    pub with_cal: bool,
    /// With --cal: keep the record in this file, the emulated board's flash (read at start,
    /// written at every CAL_SET; a file that is not such a store is refused, never replaced).
    #[arg(long, value_name = "PATH", requires = "with_cal")]
    pub cal_file: Option<PathBuf>,
    /// With --cal: one of the emulated board's true values, FIELD=VALUE (repeatable; e.g.
    /// dac_zero_code=2051, dac_span_uv=2851000, y_zero=32711): what a calibration must find.
    #[arg(long, value_name = "FIELD=VALUE", requires = "with_cal", value_parser = cal_truth)]
    pub cal_true: Vec<(usize, i64)>,
    /// With --cal: a file holding the target's displacement in mm (a gauge block under the
    /// sensor), read at every START; missing or not a number: 0.
    #[arg(long, value_name = "PATH", requires = "with_cal")]
    pub target_file: Option<PathBuf>,
}

fn cal_truth(text: &str) -> Result<(usize, i64), String> {
    crate::plant::serial::calibration::parse_truth(text)
}

/// A share of the frames: a number from 0 to 1 (`nan` and `inf` are not).
fn rate(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(x) if (0.0..=1.0).contains(&x) => Ok(x),
        _ => Err(format!(
            "'{text}' is not a share of the frames: give a number from 0 to 1 (0.01 is 1 %)"
        )),
    }
}

/// A sensor range, mm: a finite number above 0.
fn sensor_range(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!(
            "'{text}' is not a range in mm: give a number above 0"
        )),
    }
}

/// The largest output voltage an ID frame can state, V (its fields are i32 µV).
const ID_VOLTS: f64 = i32::MAX as f64 * 1e-6;

/// An end of the output range, V: finite, within what the ID's µV fields hold.
fn volts(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(x) if x.abs() <= ID_VOLTS => Ok(x),
        _ => Err(format!(
            "'{text}' is not a voltage the device's ID can state: give a number within ±{:.0} V",
            ID_VOLTS.floor()
        )),
    }
}

fn pair<A: std::str::FromStr, B: std::str::FromStr>(text: &str) -> Result<(A, B), String> {
    let (a, b) = text
        .split_once(':')
        .ok_or_else(|| format!("'{text}': expected two numbers as N:M"))?;
    match (a.trim().parse(), b.trim().parse()) {
        (Ok(a), Ok(b)) => Ok((a, b)),
        _ => Err(format!("'{text}': expected two numbers as N:M")),
    }
}

fn ack_kind(text: &str) -> Result<u8, String> {
    use crate::plant::serial::protocol::kind;
    match text.trim().to_ascii_lowercase().as_str() {
        "configure" => Ok(kind::CONFIGURE),
        "start" => Ok(kind::START),
        "stop" => Ok(kind::STOP),
        other => Err(format!("'{other}': one of configure, start, stop")),
    }
}

fn duration(text: &str) -> Result<Duration, String> {
    let s = crate::units::parse_duration(text).map_err(|e| e.to_string())?;
    // At most the longest run a profile allows: a fault later than that never comes.
    if s > 1e7 {
        return Err(format!("'{text}': at most 1e7 s (~116 days)"));
    }
    Duration::try_from_secs_f64(s).map_err(|e| format!("'{text}': {e}"))
}

/// Point `link` at `target`, replacing a link to a terminal: one [`check_link`] found stale
/// at the start, or since then this emulator's own (after a hang-up its old terminal may still
/// be open on the host's side).
#[cfg(unix)]
fn make_link(link: &std::path::Path, target: &str) -> Result<()> {
    use anyhow::Context;
    if let Some(old) = stale_link(link, false).map_err(anyhow::Error::msg)? {
        std::fs::remove_file(link).with_context(|| {
            format!(
                "cannot replace the old link {} -> {}",
                link.display(),
                old.display()
            )
        })?;
    }
    std::os::unix::fs::symlink(target, link)
        .with_context(|| format!("cannot create the link {} -> {target}", link.display()))
}

/// What may be replaced at `link`: nothing there (None), or a link an emulator left (Some of
/// where it points): to a pseudo-terminal, one that is gone if `at_start`. Anything else is an
/// error saying what is there: a file, a user's link, or at the start a link to a terminal
/// still open — a second emulator took over a live one's link, and removed it as it ended
/// (an audit).
#[cfg(unix)]
fn stale_link(
    link: &std::path::Path,
    at_start: bool,
) -> Result<Option<std::path::PathBuf>, String> {
    let Ok(meta) = std::fs::symlink_metadata(link) else {
        return Ok(None);
    };
    if !meta.file_type().is_symlink() {
        return Err(format!(
            "--link {} exists and is not a symbolic link: refusing to replace it; choose another \
             path",
            link.display()
        ));
    }
    let to = std::fs::read_link(link).map_err(|e| format!("--link {}: {e}", link.display()))?;
    let terminal = to.starts_with("/dev/pts/");
    if terminal && !(at_start && to.exists()) {
        return Ok(Some(to));
    }
    Err(if terminal {
        format!(
            "--link {} points to {}, a terminal that is open (another emulator's?): stop that \
             one, or choose another path",
            link.display(),
            to.display()
        )
    } else {
        format!(
            "--link {} is a symbolic link to {}, not one an emulator left: refusing to replace \
             it; choose another path",
            link.display(),
            to.display()
        )
    })
}

/// Whether `--link` can be made, before anything starts: its directory exists, and what is
/// at the path already is at most a stale link (which [`make_link`] replaces).
#[cfg(unix)]
fn check_link(link: &std::path::Path) -> Result<(), String> {
    let dir = match link.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    if !dir.is_dir() {
        let what = if dir.exists() {
            "is not a directory"
        } else {
            "does not exist (create it, or choose another path)"
        };
        return Err(format!(
            "--link {}: {} {what}",
            link.display(),
            dir.display()
        ));
    }
    stale_link(link, true).map(|_| ())
}

/// Remove `link` if it still points at `target` (another emulator may have taken it over).
#[cfg(unix)]
fn remove_link(link: &std::path::Path, target: &str) {
    if std::fs::read_link(link).is_ok_and(|t| t == std::path::Path::new(target)) {
        let _ = std::fs::remove_file(link);
    }
}

/// The emulated device the arguments ask for.
#[cfg(unix)]
fn device_config(
    args: &EmulateArgs,
    profile: &crate::experiment::Profile,
) -> Result<crate::plant::serial::emulator::EmulatorConfig> {
    use crate::experiment::setup;
    use crate::plant::serial::emulator::Faults;

    if let (Some(lo), Some(hi)) = (args.v_min, args.v_max) {
        if lo >= hi {
            return Err(crate::outcome::bad_input(format!(
                "--v-min {lo} is not below --v-max {hi}: the output range needs v_min < v_max"
            )));
        }
    }
    let mut cfg = setup::emulator_config(profile);
    if args.with_loop {
        cfg = cfg.with_loop();
    }
    if args.with_cal {
        cfg = cfg.with_cal(args.cal_file.clone());
        if let Some(c) = cfg.cal.as_mut() {
            for &(i, v) in &args.cal_true {
                c.truth = c.truth.with_value(i, v);
            }
            c.target_file = args.target_file.clone();
        }
    }
    cfg.faults = Faults {
        corrupt: args.corrupt,
        drop: args.drop,
        stall_after: args.stall_after,
        hangup_after: args.hangup_after,
        hangup_keeps_state: args.hangup_keeps_state,
        seq_jump: args.seq_jump,
        time_jump: args.time_jump,
        lose_first_ack: args.lose_ack.clone(),
        sensor_range_mm: args.sensor_range,
    };
    let uv = |v: f64| (v * 1e6).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32;
    if let Some(v) = args.v_min {
        cfg.identity.v_min_uv = uv(v);
    }
    if let Some(v) = args.v_max {
        cfg.identity.v_max_uv = uv(v);
    }
    cfg.seed = args.seed.unwrap_or(cfg.seed);
    cfg.verbose = true;
    Ok(cfg)
}

/// The simulated plant behind the device (`sim.model`), rebuilt fresh at the rate each CONFIGURE asks.
/// Its helper threads inherit the scheduling of the thread that builds it: with --realtime
/// that is built at normal priority, so that only the device loop runs real-time (helpers
/// computing ahead at SCHED_FIFO held both cores of a 2-core host, device loop included).
#[cfg(unix)]
fn plant_factory(
    profile: &crate::experiment::Profile,
    seed: u64,
    rt: bool,
) -> crate::plant::serial::emulator::PlantFactory {
    use crate::experiment::setup;
    use crate::plant::Plant;

    let plant_profile = profile.clone();
    Box::new(move |rate: f64| -> Result<Box<dyn Plant>> {
        use crate::plant::sim::ahead::WorkAhead;
        use crate::plant::{realtime, BuiltPlant};
        let mut p = plant_profile.clone();
        p.plant.sample_rate_hz = rate;
        let rt_now = rt && realtime::normal().is_ok();
        let plant = setup::simulated_plant(&p, seed, WorkAhead::default());
        if rt_now {
            let _ = realtime::fifo(realtime::DEVICE_PRIORITY);
        }
        Ok(match plant? {
            BuiltPlant::Sim(p) => p,
            BuiltPlant::Other(p) => p,
        })
    })
}

/// --realtime for the device loop's thread: each refusal is reported, the emulator runs on.
#[cfg(unix)]
fn go_realtime() {
    use crate::plant::realtime;
    match realtime::lock_memory() {
        Ok(()) => crate::errln!("ppybench emulate: --realtime: memory locked"),
        Err(why) => crate::errln!("ppybench emulate: --realtime: {why}"),
    }
    match realtime::fifo(realtime::DEVICE_PRIORITY) {
        Ok(()) => crate::errln!(
            "ppybench emulate: --realtime: device loop at SCHED_FIFO {}",
            realtime::DEVICE_PRIORITY
        ),
        Err(why) => crate::errln!("ppybench emulate: --realtime: device loop: {why}"),
    }
}

/// What the device is and which faults it injects, on stderr.
#[cfg(unix)]
fn announce(cfg: &crate::plant::serial::emulator::EmulatorConfig, profile_name: &str) {
    use crate::plant::serial::emulator::Faults;

    let id = &cfg.identity;
    let mut with_loop = cfg.loop_ring.map_or(String::new(), |ring| {
        format!(", extension LOOP (ring of {ring} samples)")
    });
    if let Some(c) = &cfg.cal {
        with_loop += &format!(
            ", extension CAL (record {})",
            c.file
                .as_ref()
                .map_or("in memory".to_string(), |f| format!("in {}", f.display()))
        );
    }
    crate::errln!(
        "ppybench emulate: protocol v1 DAQ (SN {}, up to {} Hz, {:.3}…{:.3} V, {} nm/count{with_loop}), \
         profile {profile_name}",
        id.serial_str(),
        id.max_rate_hz,
        id.v_min_uv as f64 * 1e-6,
        id.v_max_uv as f64 * 1e-6,
        id.y_pm_per_count as f64 * 1e-3,
    );
    let f = &cfg.faults;
    if *f == Faults::default() {
        return;
    }
    let after = |d: Option<Duration>| {
        d.map_or("never".to_string(), |d| {
            crate::units::format_duration(d.as_secs_f64(), crate::units::DurationStyle::Typed)
        })
    };
    crate::errln!(
        "ppybench emulate: faults: corrupt {}, drop {}, stall after {}, hang up after {} (seed {})",
        f.corrupt,
        f.drop,
        after(f.stall_after),
        after(f.hangup_after),
        cfg.seed
    );
    if f.hangup_keeps_state {
        crate::errln!(
            "ppybench emulate: fault: a hang-up keeps the device running (only its link goes)"
        );
    }
    if let Some((n, k)) = f.seq_jump {
        crate::errln!("ppybench emulate: fault: sequence number jumps by {k} after {n} samples");
    }
    if let Some((n, us)) = f.time_jump {
        crate::errln!("ppybench emulate: fault: device time off by {us} µs after {n} samples");
    }
    if !f.lose_first_ack.is_empty() {
        crate::errln!(
            "ppybench emulate: fault: the first ACK of {:02x?} in each session is lost",
            f.lose_first_ack
        );
    }
    if let Some(r) = f.sensor_range_mm {
        crate::errln!("ppybench emulate: fault: sensor range ±{r} mm (OVERRANGE beyond)");
    }
}

/// Serve the device on its link until stopped; after a hang-up fault, plug a new terminal in
/// a second later.
#[cfg(unix)]
fn serve(
    emulator: &mut crate::plant::serial::emulator::Emulator,
    link: &std::path::Path,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<()> {
    use crate::plant::serial::emulator::Exit;
    use std::sync::atomic::Ordering;

    // A hang-up that keeps the state plugs a new terminal in within the run: the link follows.
    let relink = link.to_path_buf();
    emulator.on_replug(Box::new(move |target| {
        make_link(&relink, target)?;
        crate::errln!(
            "ppybench emulate: {} -> {target} (the device kept running)",
            relink.display()
        );
        Ok(())
    }));
    loop {
        let target = emulator.slave_path().to_string();
        make_link(link, &target)?;
        crate::errln!(
            "ppybench emulate: {} -> {target}; connect with --plant serial --port {}; Ctrl-C to stop",
            link.display(),
            link.display()
        );
        let report = emulator.run(stop);
        // A hang-up that kept the state moved the link to a new terminal meanwhile.
        remove_link(link, emulator.slave_path());
        let r = report?;
        let c = r.counters;
        crate::errln!(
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
            crate::errln!("ppybench emulate: answer round trip: {}", r.answer_rtt);
        }
        if r.exit == Exit::Stopped {
            return Ok(());
        }
        // Unplugged: wait, then plug a new terminal in (a host must reconnect).
        std::thread::sleep(Duration::from_secs(1));
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        emulator.replug()?;
    }
}

#[cfg(unix)]
pub fn run(args: EmulateArgs) -> Result<std::process::ExitCode> {
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;

    use crate::experiment::setup;
    use crate::plant::serial::emulator::Emulator;

    let overrides = setup::Overrides {
        sets: args.profile.sets.clone(),
        ..setup::Overrides::default()
    };
    let profile = setup::resolve_profile(&args.profile.profile, &overrides)
        .map_err(crate::outcome::as_bad_input)?;
    let cfg = device_config(&args, &profile)?;
    check_link(&args.link).map_err(crate::outcome::bad_input)?;
    let factory = plant_factory(&profile, cfg.seed, args.realtime);
    let mut emulator = Emulator::new(cfg.clone(), factory)?;

    // The device loop polls a flag of its own; the process's flag names the signal for the
    // exit code. A hang-up leaves both alone (see the module's doc).
    let stop = Arc::new(AtomicBool::new(false));
    crate::outcome::install_quit_handlers(&stop)?;
    let signal = crate::outcome::stop_flag();
    if args.realtime {
        go_realtime();
    }
    announce(&cfg, &profile.name);
    let result = serve(&mut emulator, &args.link, &stop);
    crate::errln!("ppybench emulate: stopped");
    result?;
    Ok(std::process::ExitCode::from(crate::outcome::exit_code(
        signal.requested(),
        true,
        false,
    )))
}

#[cfg(not(unix))]
pub fn run(args: EmulateArgs) -> Result<std::process::ExitCode> {
    let _ = args;
    anyhow::bail!("ppybench emulate needs a Unix pseudo-terminal")
}

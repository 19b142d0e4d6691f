//! The loop on the device end to end (issue 29, docs/protocol.md §14): `ppybench emulate
//! --loop` on a pseudo-terminal and `ppybench --batch --plant serial --set
//! controller.location=device` against it — the same figures as the host's loop (on the
//! simulated plant, always; over the line for batch one, where the host answered in time), no
//! sample lost to a paused host or a port that hung up and came back, and the refusals.

use crate::common;
use crate::serial_batch::emulate;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{assert_has, ppybench, records, run_ok, stderr, Scratch};
use ppybench::experiment::log::{LogReader, Record};
use ppybench::plant::flags;

/// The run's metrics over windows that fit a short run.
const SHORT: [&str; 4] = [
    "--set",
    "experiment.metric_window_s=4",
    "--set",
    "experiment.checkpoint_every_s=4",
];

/// A batch run on the emulator at `link` with the loop at `location`: its summary.
fn batch(link: &Path, location: &str, extra: &[&str], log: &Path) -> serde_json::Value {
    batch_summary(
        ppybench()
            .args(["--batch", "--plant", "serial", "--port"])
            .arg(link)
            .args(["--set", &format!("controller.location={location}")])
            // The host loop's stall rule is not under test: a starved machine's scheduling
            // gap must not end the reference run.
            .args(["--set", "plant.stall_timeout_s=2"])
            .args(SHORT)
            .args(extra)
            .arg("--log")
            .arg(log),
        log,
    )
}

/// Runs `cmd` with its summary beside `log` (a `.json` of the same name): the summary.
fn batch_summary(cmd: &mut Command, log: &Path) -> serde_json::Value {
    let sum = log.with_extension("json");
    run_ok(cmd.arg("--summary").arg(&sum));
    common::json(&sum)
}

/// e_a of the last checkpoint (the final window), as a fraction.
fn final_e_a(s: &serde_json::Value) -> f64 {
    let cps = s["checkpoints"].as_array().expect("checkpoints");
    cps.last().expect("a checkpoint")["e_a"].as_f64().unwrap()
}

/// Every row of a log once, in order, one period apart, none MISSING: (t_s, v_V) of each.
fn complete_rows(log: &Path, h: f64) -> Vec<(f64, f64)> {
    let mut r = LogReader::open(log, false).unwrap();
    let mut rows = Vec::new();
    while let Some(rec) = r.next_record().unwrap() {
        let n = rows.len();
        assert_eq!(rec.flags & (flags::MISSING | flags::CORRUPT), 0, "row {n}");
        assert!(
            (rec.t_s - n as f64 * h).abs() < 1e-6,
            "row {n} at t = {} s: the log is not continuous",
            rec.t_s
        );
        rows.push((rec.t_s, rec.v_V));
    }
    let f = r.footer().expect("a footer");
    assert_eq!(f.dropped_samples, 0);
    rows
}

/// Where e_a of the device's loop may lie from the host's on the same emulated plant, in
/// points: the two compute the same law; they differ in when the command takes effect (at
/// once on the device, one answer's latency later from the host), in the device's θ̂ sent
/// as f32, and in the noise each run meets.
const E_A_POINTS: f64 = 0.5;

/// Where e_a and e_m of the emulated device's loop may lie from the host's loop on the
/// simulated plant, in points. The emulator runs the host's law on the same simulated
/// actuator (its profile, its seeds), each tick simulated however late the emulator's process
/// woke; the two differ in the command's µV quantum (the DAC field the device drives), which
/// can move a sensor count now and then, and in the estimator's rounding (θ̂ as f32). In 8-s
/// runs of the five cases here, seeds 1-4, e_a and e_m were equal to the bit.
const SIM_POINTS: f64 = 0.01;
/// Where each logged y (mm) and command (V) of the device's loop may lie from the host's on
/// the simulated plant: 3 sensor counts and 10 log digits. They were equal in y, row for
/// row, and within one digit of v (1e-5 V, in 398 of 8000 rows); β of the estimator 2 % off
/// on one side moves y by 1e-3 mm and v by 4e-4 V.
const SIM_ROW: (f64, f64) = (3e-5, 1e-4);
/// Where θ̂ and trace P of the device's reports (every tenth sample, §14; the rows between
/// hold the last) may lie from the host's estimator on the simulated plant, relative: the
/// log's six digits on both sides and the report's f32. They were within 8e-6.
const SIM_THETA: f64 = 2e-5;

#[test]
fn the_simulated_plant_refuses_a_loop_on_the_device() {
    let out = ppybench()
        .args(["--batch", "--no-log", "--duration", "1s"])
        .args(["--set", "controller.location=device"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(
        &stderr(&out),
        "controller.location = device needs --plant serial: the simulated plant has no device \
         to run the loop",
    );
    // The key is checked like any other.
    let out = ppybench()
        .args(["--batch", "--no-log", "--duration", "1s"])
        .args(["--set", "controller.location=board"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(&stderr(&out), "controller.location");
    let out = ppybench()
        .args(["--batch", "--no-log", "--duration", "1s"])
        .args(["--set", "controller.link_loss_s=0.5"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(
        &stderr(&out),
        "controller.link_loss_s: must be within 1 … 3600 s",
    );
}

#[test]
fn a_device_without_the_loop_is_refused_naming_its_port_and_firmware() {
    let _rt = crate::serial::realtime();
    let dir = Scratch::new("loop-v1");
    let link = dir.path("daq");
    // A protocol-v1 device: it answers CAPS with BAD_FRAME.
    let _emu = emulate(&link, &[]);
    let out = ppybench()
        .args(["--batch", "--plant", "serial", "--no-log", "--port"])
        .arg(&link)
        .args(["--set", "controller.location=device", "--duration", "2s"])
        .output()
        .unwrap();
    assert!(!out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert_has(&err, &link.display().to_string());
    assert_has(&err, "firmware ");
    assert_has(&err, "cannot run the loop: it does not know CAPS");
    assert!(!err.contains("panicked"), "{err}");
}

/// A θ file of the emulator's actuator (profile `typical`) for fixed model-following.
fn theta_file(dir: &Scratch) -> PathBuf {
    let theta = dir.path("theta.toml");
    run_ok(
        ppybench()
            .args(["identify", "--profile", "typical", "--duration", "20s"])
            .arg("--out")
            .arg(&theta),
    );
    theta
}

/// The loop on the device over the line, side by side with the host's loop over a line of
/// its own (batch one, the paper's case), each on a fresh emulator of the same actuator: the
/// device's run tracks the host's loop on the simulated plant ([`on_the_device`]), and its e_a
/// lies within [`E_A_POINTS`] of the host's over the line where the host answered at least
/// half its samples in time.
/// This pair waits its turn with the real-time tests, which gives the host's answers their
/// best chance of being in time; the other cases are held to the simulated plant alone, as
/// untimed device runs (below).
#[test]
fn batch_one_on_the_device_tracks_the_host_loop_over_the_line() {
    let _rt = crate::serial::realtime();
    let test = "batch_one_on_the_device_tracks_the_host_loop_over_the_line";
    let dir = Scratch::new("loop-vs-host");
    let (name, args) = ("batch-one", ["--profile", "batch-one"]);
    let extra = eight_seconds(&args);
    let (host, device) = side_by_side(
        || {
            let link = dir.path(&format!("{name}-host-daq"));
            let _emu = emulate(&link, &emulator_args(&args));
            batch(
                &link,
                "host",
                &extra,
                &dir.path(&format!("{name}-host.csv")),
            )
        },
        || on_the_device(&dir, name, &args),
    );
    assert_eq!(device["controller"], host["controller"], "{name}");
    assert_eq!(device["profile"], host["profile"], "{name}");
    let (h, d) = (final_e_a(&host), final_e_a(&device));
    let late = host["late_answers"].as_u64().unwrap();
    eprintln!(
        "{name}: e_a {:.3} % with the loop on the device, {:.3} % on the host ({late} late \
         answers)",
        100.0 * d,
        100.0 * h
    );
    // A loaded machine answers late, and the device then holds the last command a step
    // longer: what the device's loop is for, not a difference of law. Measured (this pair
    // alone, beside 0-24 busy loops on 2 cores, and in the suite): 11-22 of the 8 000 late
    // at rest, 829-1 527 in the suite, 2 799-4 798 beside 8-24 busy loops, and the host's e_a
    // within 0.002, 0.04-0.11 and 0.11-0.18 points of the device's. So the comparison is
    // judged while the host answered at least half its samples in time; beyond that the
    // host's loop is not the one it runs, and the pair is not judged. (The rule was 0.25 %
    // late: never met in the suite, so never judged there.)
    let samples = host["samples"].as_u64().unwrap();
    if late * 2 > samples {
        common::skip::not_judged(
            test,
            &format!("{name}'s e_a against the host's loop, which answered {late} samples late"),
        );
        return;
    }
    assert!(
        (100.0 * (h - d)).abs() <= E_A_POINTS,
        "{name}: e_a {:.3} % on the device, {:.3} % on the host",
        100.0 * d,
        100.0 * h
    );
}

/// PID and fixed model-following with the loop on the device, each held to the host's loop
/// on the simulated plant. No timing is judged (the device's loop does not wait on the host),
/// so these run together with the other untimed device runs, not one at a time in the
/// real-time queue; never beside a real-time test (`serial::untimed_device_runs`).
#[test]
fn pid_and_fixed_mf_on_the_device_track_the_simulated_plant() {
    let _untimed = crate::serial::untimed_device_runs();
    let dir = Scratch::new("loop-vs-sim");
    let theta = theta_file(&dir);
    let theta_set = format!("controller.fixed_mf.theta_file={}", theta.display());
    side_by_side(
        || on_the_device(&dir, "pid", &["--controller", "pid"]),
        || {
            on_the_device(
                &dir,
                "fixed-mf",
                &["--controller", "fixed-mf", "--set", &theta_set],
            )
        },
    );
}

/// Batch two (two sines) and non-PE (one sine, which excites too few directions: the
/// estimator's bound on P acts) with the loop on the device, each held to the host's loop on
/// the simulated plant, an untimed device run as above.
#[test]
fn batch_two_and_non_pe_on_the_device_track_the_simulated_plant() {
    let _untimed = crate::serial::untimed_device_runs();
    let dir = Scratch::new("loop-vs-sim-2");
    // At the default p_max (50 p0) the bound first acts 40-100 s into non-PE; at twice p0 it
    // acts within 8 s (7225 of 8000 samples on the simulated plant), so a short run shows it.
    let (_, device) = side_by_side(
        || on_the_device(&dir, "batch-two", &["--profile", "batch-two"]),
        || {
            on_the_device(
                &dir,
                "non-pe",
                &[
                    "--profile",
                    "non-pe",
                    "--set",
                    "controller.estimator.p_max=2e4",
                ],
            )
        },
    );
    // The device said so sample by sample (P_BOUND), and the log counted it, as the host's
    // own estimator did on the simulated plant (within 1 %).
    assert!(device["p_bound_samples"].as_u64().unwrap() > 0, "{device}");
}

/// `a` and `b` at once, `a` on a thread of its own (a panic in either is the test's): two 8-s
/// runs on emulators of their own hold the real-time queue back 8 s, not 16.
fn side_by_side<A: Send, B>(a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B) -> (A, B) {
    std::thread::scope(|s| {
        let a = s.spawn(a);
        let b = b();
        (a.join().unwrap_or_else(|e| std::panic::resume_unwind(e)), b)
    })
}

/// A run's arguments `args` for the 8 s every device-loop comparison runs.
fn eight_seconds<'a>(args: &[&'a str]) -> Vec<&'a str> {
    [args, &["--duration", "8s"]].concat()
}

/// The emulator's arguments for a run with `args`: the loop, and the run's own profile, so
/// that the plant behind each device is the run's, as on the simulated plant.
fn emulator_args<'a>(args: &[&'a str]) -> Vec<&'a str> {
    let mut emulator = vec!["--loop"];
    if let Some(i) = args.iter().position(|a| *a == "--profile") {
        emulator.extend(&args[i..i + 2]);
    }
    emulator
}

/// An 8-s run with `args` and the loop on a freshly started emulated device: it must be
/// complete and continuous, its header saying where the loop ran, and track the host's loop
/// on the simulated plant ([`tracks_the_simulated_plant`]). Its summary.
fn on_the_device(dir: &Scratch, name: &str, args: &[&str]) -> serde_json::Value {
    let extra = eight_seconds(args);
    let log = dir.path(&format!("{name}-device.csv"));
    let device = {
        let link = dir.path(&format!("{name}-daq"));
        let _emu = emulate(&link, &emulator_args(args));
        batch(&link, "device", &extra, &log)
    };
    assert_eq!(device["stop_reason"], "completed", "{name}: {device}");
    assert_eq!(device["dropped_samples"], 0, "{name}: {device}");
    complete_rows(&log, 1e-3);
    // The header says where the loop ran.
    let r = LogReader::open(&log, false).unwrap();
    let header = r.header();
    assert!(
        header
            .extra
            .iter()
            .any(|(k, v)| k == "controller_location" && v == "device"),
        "{name}: {:?}",
        header.extra
    );
    assert!(
        header.plant.contains("loop on the device"),
        "{}",
        header.plant
    );
    assert!(
        header.profile_toml.contains("location = \"device\""),
        "{name}"
    );
    tracks_the_simulated_plant(dir, name, &extra, &device, &log);
    device
}

/// The device's loop against the host's loop on the simulated plant with the same `extra`
/// arguments: no line and no clock between the law and the actuator, so this comparison is
/// judged whatever the machine's load (the one against the host's loop over the line is
/// judged only where the host answered in time). Every checkpoint's e_a and e_m within
/// [`SIM_POINTS`], every row's y and v within [`SIM_ROW`], every report's estimates within
/// [`SIM_THETA`], and the bound on P acting at as many samples, within 1 %.
fn tracks_the_simulated_plant(
    dir: &Scratch,
    name: &str,
    extra: &[&str],
    device: &serde_json::Value,
    device_log: &Path,
) {
    let log = dir.path(&format!("{name}-sim.csv"));
    let sim = batch_summary(
        ppybench()
            .args(["--batch"])
            .args(SHORT)
            .args(extra)
            .arg("--log")
            .arg(&log),
        &log,
    );
    let (on_device, on_sim) = (&device["checkpoints"], &sim["checkpoints"]);
    let (dev_cps, sim_cps) = (on_device.as_array().unwrap(), on_sim.as_array().unwrap());
    assert_eq!(
        dev_cps.len(),
        sim_cps.len(),
        "{name}: {on_device} against {on_sim}"
    );
    assert!(!dev_cps.is_empty(), "{name}: no checkpoint");
    for (d, s) in dev_cps.iter().zip(sim_cps) {
        let off = |key: &str| (d[key].as_f64().unwrap() - s[key].as_f64().unwrap()).abs();
        assert!(
            100.0 * off("e_a") <= SIM_POINTS && 100.0 * off("e_m") <= SIM_POINTS,
            "{name}: checkpoint {d} on the device, {s} on the simulated plant"
        );
    }
    let (dev_rows, sim_rows) = (records(device_log), records(&log));
    assert_eq!(dev_rows.len(), sim_rows.len(), "{name}: rows");
    for (n, (d, s)) in dev_rows.iter().zip(&sim_rows).enumerate() {
        assert!(
            (d.y_mm - s.y_mm).abs() <= SIM_ROW.0 && (d.v_V - s.v_V).abs() <= SIM_ROW.1,
            "{name}: row {n}: y {} mm, v {} V on the device, {} mm, {} V on the simulated plant",
            d.y_mm,
            d.v_V,
            s.y_mm,
            s.v_V
        );
        let estimates = |r: &Record| [r.theta[0], r.theta[1], r.theta[2], r.theta[3], r.trace_p];
        // PID estimates nothing: no figure on either side.
        let near = |(a, b): (f64, f64)| {
            (a.is_nan() && b.is_nan()) || (a - b).abs() <= SIM_THETA * b.abs().max(1e-3)
        };
        assert!(
            n % 10 != 0 || estimates(d).into_iter().zip(estimates(s)).all(near),
            "{name}: row {n}: θ̂, trace P {:?} on the device, {:?} on the simulated plant",
            estimates(d),
            estimates(s)
        );
    }
    let bound = |s: &serde_json::Value| s["p_bound_samples"].as_u64().unwrap();
    assert!(
        bound(device).abs_diff(bound(&sim)) * 100 <= sim_rows.len() as u64,
        "{name}: the bound on P acted at {} samples on the device, {} on the simulated plant",
        bound(device),
        bound(&sim)
    );
    eprintln!(
        "{name}: final e_a {:.3} % on the device, {:.3} % on the simulated plant",
        100.0 * final_e_a(device),
        100.0 * final_e_a(&sim)
    );
}

/// Issue 29, must-hold 5: replay and `report` work on a device-loop log as on any other. The
/// replay's recount equals the run's own summary (the checkpoints, the counts, the voltage),
/// and `report` draws every figure of a run, θ̂'s poles and zero from the device's reports.
#[test]
fn replay_and_report_read_a_device_loop_log() {
    // No timing is judged here, and the device's loop does not wait on the host: the run
    // goes beside the other tests, not in the one-at-a-time queue of the real-time ones.
    let dir = Scratch::new("loop-replay");
    let link = dir.path("daq");
    let log = dir.path("run.csv");
    let run = {
        let _emu = emulate(&link, &["--loop"]);
        batch(
            &link,
            "device",
            // Past report's 10-s steps of θ̂ and its 20-s tracking windows.
            &["--profile", "batch-one", "--duration", "21s"],
            &log,
        )
    };
    assert_eq!(run["stop_reason"], "completed", "{run}");
    let re_sum = dir.path("replay.json");
    let out = run_ok(
        ppybench()
            .args(["replay", "--batch"])
            .arg(&log)
            .arg("--summary")
            .arg(&re_sum),
    );
    common::assert_has(&common::stdout(&out), "equal the run's own summary");
    let re = common::json(&re_sum);
    assert_eq!(re["matches_run_summary"], true, "{re}");
    assert_eq!(run["checkpoints"], re["checkpoints"]);
    assert!(run["checkpoints"].as_array().unwrap().len() >= 5);
    for key in [
        "samples",
        "saturated_samples",
        "dropped_samples",
        "above_warn_s",
        "v_max",
    ] {
        assert_eq!(run[key], re[key], "{key}");
    }
    let figs = dir.path("fig");
    run_ok(ppybench().arg("report").arg(&log).arg("--out").arg(&figs));
    let mut names: Vec<String> = std::fs::read_dir(&figs)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for want in ["tracking_end", "poles_zero", "voltage"] {
        let name = names
            .iter()
            .find(|n| n.contains(want) && n.ends_with(".svg"))
            .unwrap_or_else(|| panic!("no {want} figure in {names:?}"));
        let svg = std::fs::read_to_string(figs.join(name)).unwrap_or_default();
        assert!(svg.contains("<svg") && svg.len() > 2000, "{name}");
    }
    assert!(names.len() >= 5, "{names:?}");
}

/// Whether the completion of a host's run that leaned on its patience is judged: a run that
/// completed always is (a complete log is not a matter of timing); one that ended on a machine
/// that withheld 2 s of `clock`'s watch from it is not (NOT JUDGED).
fn completion_judged(test: &str, out: &std::process::Output, clock: common::skip::Clock) -> bool {
    out.status.success() || clock.kept_time(test, "the run's completion", Duration::from_secs(2))
}

fn signal(pid: u32, sig: &str) {
    assert!(Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap()
        .success());
}

/// Issue 29, must-hold 4: ppybench paused (SIGSTOP) for 3 s mid-run. The device's loop goes on
/// (its voltage changes while the host sleeps), keeps the samples in its ring and sends them
/// when the host reads again: the log is complete and continuous.
#[test]
fn a_host_paused_for_three_seconds_loses_no_sample() {
    // An untimed device run, not a turn in the real-time queue: the device's loop does not
    // wait on the host, and the one time this judges (the host's patience) is watched by the
    // clock below.
    let _untimed = crate::serial::untimed_device_runs();
    let dir = Scratch::new("loop-sigstop");
    let link = dir.path("daq");
    let _emu = emulate(&link, &["--loop"]);
    let log = dir.path("run.csv");
    let host = ppybench()
        .args(["--batch", "--plant", "serial", "--port"])
        .arg(&link)
        .args(["--set", "controller.location=device", "--duration", "8s"])
        .arg("--log")
        .arg(&log)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    common::wait_for_rows(&log, 1000);
    let clock = common::skip::Clock::watch();
    let rows_before = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .count();
    signal(host.id(), "-STOP");
    std::thread::sleep(Duration::from_secs(3));
    signal(host.id(), "-CONT");
    let out = host.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    // The host's patience (5 s without a byte) leaves 2 s over the pause.
    let test = "a_host_paused_for_three_seconds_loses_no_sample";
    if !completion_judged(test, &out, clock) {
        return;
    }
    assert!(out.status.success(), "{err}");
    let rows = complete_rows(&log, 1e-3);
    assert_eq!(rows.len(), 8000);
    // The rows the host had written before the pause lag its sleep by at most a few hundred
    // ms: the pause covers device time from there for 3 s. The loop's voltage moved in it.
    let t0 = rows_before as f64 * 1e-3 + 0.5;
    let during: Vec<f64> = rows
        .iter()
        .filter(|(t, _)| (t0..t0 + 2.0).contains(t))
        .map(|&(_, v)| v)
        .collect();
    let (lo, hi) = during
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    assert!(
        hi - lo > 0.01,
        "the voltage held at {lo}…{hi} V while the host slept"
    );
}

/// Issue 29, must-hold 4: the port hangs up under a running loop. emulate's --hangup-after
/// unplugs the board and plugs a freshly booted one back 1 s later, at a new terminal behind
/// the same link: the host opens the port again by its name, asks LOOP_STATUS? (never HELLO)
/// and, the loop being gone with the reboot, ends the run with that reason at once — not 5 s
/// later as a hang-up — with every sample before the hang-up in the log, continuous.
#[test]
fn a_port_that_hangs_up_is_reattached_and_a_rebooted_device_ends_the_run() {
    let _rt = crate::serial::realtime();
    let dir = Scratch::new("loop-hangup");
    let link = dir.path("daq");
    let _emu = emulate(&link, &["--loop", "--hangup-after", "2s"]);
    let log = dir.path("run.csv");
    let out = ppybench()
        .args(["--batch", "--plant", "serial", "--port"])
        .arg(&link)
        .args(["--set", "controller.location=device", "--duration", "20s"])
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let (footer, _) = common::read_log(&log);
    let why = footer.expect("a footer").stop_reason.to_string();
    assert!(
        why.contains("the device is not looping and holds no loop (it restarted"),
        "{why}"
    );
    let rows = complete_rows(&log, 1e-3);
    // LOOP_START to the hang-up is 2 s of samples; the host read up to it.
    assert!((1900..2300).contains(&rows.len()), "{} rows", rows.len());
}

/// The reader thread of process `pid`: its thread id, scheduling policy and real-time
/// priority (proc(5): fields 41 and 40 of its stat, counted after the name's parenthesis).
fn serial_reader(pid: u32) -> Option<(String, u32, u32)> {
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).ok()? {
        let dir = task.ok()?.path();
        let comm = std::fs::read_to_string(dir.join("comm")).unwrap_or_default();
        if comm.trim() != "serial-reader" {
            continue;
        }
        let stat = std::fs::read_to_string(dir.join("stat")).ok()?;
        let f: Vec<&str> = stat[stat.rfind(')')? + 2..].split_whitespace().collect();
        let tid = dir.file_name()?.to_string_lossy().into_owned();
        return Some((tid, f[41 - 3].parse().ok()?, f[40 - 3].parse().ok()?));
    }
    None
}

/// Issue 29, must-hold 4: the pty closed and reopened with the board's state intact (`emulate
/// --hangup-keeps-state`: the board is powered on its own, only its link goes for 1 s). The
/// host opens the port again by its name, asks for what it lacks from its ring and the run
/// goes on to its end: the log complete and continuous, no MISSING, every sequence number.
/// With --realtime the new reader thread runs at the reader's priority as the first did.
#[test]
fn a_port_closed_and_reopened_under_a_running_loop_loses_no_sample() {
    // An untimed device run, as the 3-s pause is: the device's loop does not wait on the
    // host, and the host's one timing here (its patience across the 1-s hang-up) is watched
    // by the clock below.
    let _untimed = crate::serial::untimed_device_runs();
    let dir = Scratch::new("loop-reopen");
    let link = dir.path("daq");
    let _emu = emulate(
        &link,
        &["--loop", "--hangup-after", "2s", "--hangup-keeps-state"],
    );
    let log = dir.path("run.csv");
    let sum = dir.path("run.json");
    let host = ppybench()
        .args(["--batch", "--plant", "serial", "--realtime", "--port"])
        .arg(&link)
        .args(["--set", "controller.location=device", "--duration", "8s"])
        .args(SHORT)
        .arg("--log")
        .arg(&log)
        .arg("--summary")
        .arg(&sum)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    common::wait_for_rows(&log, 500);
    let clock = common::skip::Clock::watch();
    let first = serial_reader(host.id());
    // The reader after the hang-up: another thread (the first one ended with the line).
    let mut second = None;
    let t0 = std::time::Instant::now();
    while t0.elapsed() < Duration::from_secs(8) {
        match serial_reader(host.id()) {
            Some(r) if first.as_ref().is_some_and(|f| f.0 != r.0) => {
                second = Some(r);
                break;
            }
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    let out = host.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    // The host's patience (5 s without a byte) leaves 4 s over the 1-s hang-up, the ring 6 s.
    let test = "a_port_closed_and_reopened_under_a_running_loop_loses_no_sample";
    if !completion_judged(test, &out, clock) {
        return;
    }
    assert!(out.status.success(), "{err}");
    let s = common::json(&sum);
    assert_eq!(s["stop_reason"], "completed", "{s}");
    let rows = complete_rows(&log, 1e-3);
    assert_eq!(rows.len(), 8000);
    const SCHED_FIFO: u32 = 1;
    match (first, second) {
        (Some((_, SCHED_FIFO, prio)), Some(again)) => {
            assert_eq!(prio, 20, "the first reader");
            assert_eq!(
                (again.1, again.2),
                (SCHED_FIFO, prio),
                "the reader after the reattach"
            );
        }
        (Some((_, SCHED_FIFO, _)), None) => panic!("no new reader thread after the hang-up: {err}"),
        (first, _) => common::skip::skip(
            "a_port_closed_and_reopened_under_a_running_loop_loses_no_sample",
            &format!(
                "the reader's priority after the reattach: --realtime was refused ({first:?})"
            ),
            common::skip::Need::Host,
        ),
    }
}

/// The device twin with the core's loop (`Device::with_loop`, `CoreProgram`) behind an
/// in-memory port, ticked at 1 kHz by a thread of its own, over a line that loses the first
/// copy of every 97th loop sample.
mod lossy {
    use std::collections::{HashSet, VecDeque};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use std::time::{Duration, Instant};

    use crate::common::mem_port::{DeviceEnd, MemPort};
    use ppybench::experiment::onboard::{CoreProgram, LoopConfig};
    use ppybench::experiment::Profile;
    use ppybench::plant::serial::device::Device;
    use ppybench::plant::serial::protocol::{Decoder, Frame, Identity};
    use ppybench::plant::serial::{LoopSetup, SerialConfig, SerialPlant};
    use ppybench::plant::{flags, Plant};

    pub struct Bench {
        dev: Device,
        out: VecDeque<u8>,
        decoder: Decoder,
        epoch: Instant,
        /// Sequence numbers already lost once (their resend gets through).
        lost: HashSet<u32>,
    }

    impl Bench {
        fn us(&self) -> u32 {
            self.epoch.elapsed().as_micros() as u32
        }

        fn put(&mut self, f: &Frame) {
            let mut wire = Vec::new();
            f.encode(&mut wire);
            self.out.extend(wire);
        }

        /// The tick at `now_us` on the device's clock (its schedule: a loaded test machine's
        /// late wake-up is not a device clock off its sequence numbers).
        fn tick(&mut self, now_us: u32) {
            // A steady reading: the loop's output is what it computes from it.
            if let Some(stop) = self.dev.tick(now_us, 20_000, false) {
                self.put(&stop);
            }
            let mut frames = Vec::new();
            self.dev
                .transmit(8192usize.saturating_sub(self.out.len()), &mut frames);
            for f in frames {
                let seq = match f {
                    Frame::LoopSample(s) | Frame::LoopSampleEst(s, _) => Some(s.seq),
                    _ => None,
                };
                if let Some(seq) = seq.filter(|q| q % 97 == 50) {
                    if self.lost.insert(seq) {
                        continue;
                    }
                }
                self.put(&f);
            }
        }
    }

    impl DeviceEnd for Bench {
        fn to_host(&mut self) -> &mut VecDeque<u8> {
            &mut self.out
        }

        fn on_host_bytes(&mut self, bytes: &[u8]) {
            let mut frames = Vec::new();
            self.decoder.push(bytes, |r| frames.extend(r.ok()));
            for f in frames {
                let now = self.us();
                if let Some(answer) = self.dev.on_frame(now, &f) {
                    self.put(&answer);
                }
            }
        }
    }

    fn identity() -> Identity {
        let mut serial = [0u8; 16];
        serial[..5].copy_from_slice(b"SN-29");
        Identity {
            version: 1,
            firmware: [1, 2, 0],
            serial,
            max_rate_hz: 1000,
            v_min_uv: -2_000_000,
            v_max_uv: 2_000_000,
            y_pm_per_count: 10_000,
        }
    }

    /// Every sample comes once, in order, none MISSING, though the line lost 1 in 97 of the
    /// frames: each gap was asked for again (LOOP_ACK with resend) and filled from the ring.
    /// The plant hands the device's step to the runner, and `apply` returns it unchanged.
    #[test]
    fn a_lossy_line_loses_no_loop_sample() {
        let epoch = Instant::now();
        let port = MemPort::new(Bench {
            dev: Device::with_loop(identity(), Box::new(CoreProgram::new()), 6000),
            out: VecDeque::new(),
            decoder: Decoder::new(),
            epoch,
            lost: HashSet::new(),
        });
        let done = Arc::new(AtomicBool::new(false));
        let ticker = {
            let (link, done) = (port.link.clone(), done.clone());
            std::thread::spawn(move || {
                let start = epoch;
                let mut n = 0u32;
                while !done.load(Ordering::Relaxed) {
                    n += 1;
                    let at = start + Duration::from_millis(n as u64);
                    std::thread::sleep(at.saturating_duration_since(Instant::now()));
                    link.0.lock().unwrap().tick(n * 1000);
                    link.1.notify_all();
                }
            })
        };
        let profile = Profile::default();
        let setup = LoopSetup {
            params: LoopConfig::from_profile(&profile, None).unwrap().params(),
            theta0: profile.controller.estimator.theta0,
            trace0: 4.0 * profile.controller.estimator.p0,
            link_loss_s: 60.0,
        };
        let cfg = SerialConfig::new(1000.0);
        let mut plant = SerialPlant::on_port_loop(Box::new(port.clone()), "mem", &cfg, setup)
            .expect("a LOOP device");
        assert!(
            plant.describe().contains("loop on the device"),
            "{}",
            plant.describe()
        );
        let mut moved = false;
        for k in 0..1500u32 {
            let s = plant.next_sample().unwrap();
            assert_eq!(s.flags & flags::MISSING, 0, "sample {k}");
            assert!(
                (s.t_s - k as f64 * 1e-3).abs() < 6e-4,
                "sample {k} at {}",
                s.t_s
            );
            assert!((s.y_mm - 0.2).abs() < 1e-12, "sample {k}: {} mm", s.y_mm);
            let step = plant.device_step().expect("the device's step");
            assert_eq!(plant.apply(step.v).unwrap(), step.v);
            moved |= step.v != 0.0;
        }
        assert!(moved, "the device's loop drove nothing");
        let c = plant.counters();
        assert!(c.sequence_gaps >= 10, "{c:?}");
        assert_eq!(c.missing_samples, 0, "{c:?}");
        plant.shutdown().unwrap();
        assert!(
            !port.link.0.lock().unwrap().dev.looping(),
            "STOP ended the loop"
        );
        assert_eq!(port.link.0.lock().unwrap().dev.dac_uv(), 0, "at 0 V");
        done.store(true, Ordering::Relaxed);
        ticker.join().unwrap();
    }
}

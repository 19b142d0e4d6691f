//! The extension CAL (docs/protocol.md §15) end to end: `ppybench emulate --cal` on a
//! pseudo-terminal against `conform`'s CAL checks, `ppybench calibrate` and a run's log header.

use std::process::Stdio;

use crate::common::{self, assert_has, ppybench, run_ok, stderr, Scratch};
use crate::serial::{conform_judged, realtime, verdict_of, EmulateChild};
use crate::serial_batch::emulate;
use ppybench::experiment::log::LogReader;

#[test]
fn emulate_cal_passes_every_conformance_check_the_cal_checks_included() {
    let _rt = realtime();
    let Some((code, text)) = conform_judged("emulate --cal's conformance", || {
        EmulateChild::spawn("conform-cal", &["--cal"]).conform(&["--drive"])
    }) else {
        return;
    };
    assert_eq!(code, Some(0), "{text}");
    let loop_checks = ppybench::commands::conform::loop_check_names();
    for name in ppybench::commands::conform::check_names() {
        if loop_checks.contains(&name) {
            verdict_of(&text, name, "SKIP", Some("device has no LOOP capability"));
        } else if name == "sign" {
            verdict_of(&text, name, "SKIP", None);
        } else {
            verdict_of(&text, name, "PASS", None);
        }
    }
    assert!(
        text.contains("28 passed, 0 warned, 0 failed, 8 skipped"),
        "{text}"
    );
    verdict_of(&text, "hold-time", "PASS", Some("30 SENSE (30 measured)"));
}

/// A board off by a little everywhere: the values `calibrate` must find.
const TRUTH: [&str; 4] = [
    "y_zero=32711",
    "y_pm_per_count=12500",
    "dac_zero_code=2051",
    "dac_span_uv=2851000",
];

fn truth_args(flash: &std::path::Path, target: &std::path::Path) -> Vec<String> {
    let mut a: Vec<String> = vec!["--cal".into(), "--cal-file".into()];
    a.push(flash.display().to_string());
    a.push("--target-file".into());
    a.push(target.display().to_string());
    for t in TRUTH {
        a.push("--cal-true".into());
        a.push(t.into());
    }
    a
}

/// Interactive on a pipe: every "Press Enter" answered, the gauge block "put in" (the
/// emulator's target file written) before position 2's; returns the exit code, stdout and
/// stderr.
fn calibrate_interactively(
    link: &std::path::Path,
    target: &std::path::Path,
    record: &std::path::Path,
) -> (Option<i32>, String, String) {
    use std::io::{BufRead, Write};
    let mut child = ppybench()
        .args([
            "calibrate",
            "--gauge-mm",
            "0.5",
            "--zero-time",
            "3s",
            "--scale-time",
            "1s",
        ])
        .args(["--step", "zero,scale,write", "--record"])
        .arg(record)
        .arg("--port")
        .arg(link)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut said = String::new();
    for line in err.lines() {
        let line = line.unwrap();
        said += &line;
        said.push('\n');
        if line.contains("Put the 0.5 mm gauge block") {
            std::fs::write(target, "0.5\n").unwrap();
        }
        if line.contains("Press Enter") || line.contains("the meter's reading") {
            // Enter; at a meter prompt: no meter, the readback calibrates.
            if stdin.write_all(b"\n").is_err() {
                break;
            }
        }
    }
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        said,
    )
}

#[test]
fn calibrate_finds_the_boards_true_values_writes_them_and_every_run_after_logs_them() {
    let _rt = realtime();
    let dir = Scratch::new("calibrate-e2e");
    let (link, flash, target) = (
        dir.path("daq"),
        dir.path("flash.json"),
        dir.path("target_mm"),
    );
    let args = truth_args(&flash, &target);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let emu = emulate(&link, &args);
    // The DAC first, by flags alone: the emulated stage has no supply to switch off, so its
    // zero step sees the DAC's zero error unless that is calibrated already.
    let dac = dir.path("dac.json");
    let out = ppybench()
        .args([
            "calibrate",
            "--yes",
            "--step",
            "write,dac",
            "--hold-ms",
            "600",
            "--record",
        ])
        .arg(&dac)
        .arg("--port")
        .arg(&link)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_has(&stderr(&out), "Step 3 of 4");
    // Then the sensor, interactively: the prompts say what to do.
    let record = dir.path("cal.json");
    let (code, out, said) = calibrate_interactively(&link, &target, &record);
    assert_eq!(code, Some(0), "{out}\n{said}");
    for step in [
        "Step 1 of 4",
        "position 1 of 2",
        "position 2 of 2",
        "Step 4 of 4",
    ] {
        assert!(said.contains(step), "{step}: {said}");
    }
    assert!(said.contains("Switch the stage's supply OFF"), "{said}");
    assert!(!said.contains("Step 3 of 4"), "{said}");
    let doc: serde_json::Value = common::json(&record);
    let rec = &doc["record"];
    let near = |k: &str, want: f64, tol: f64| {
        let got = rec[k].as_f64().unwrap_or(f64::NAN);
        assert!(
            (got - want).abs() <= tol,
            "{k}: {got}, want {want} ± {tol}\n{doc:#}"
        );
    };
    near("y_zero", 32711.0, 25.0);
    near("y_pm_per_count", 12500.0, 125.0);
    near("dac_zero_code", 2051.0, 0.0);
    near("dac_span_uv", 2_851_000.0, 3000.0);
    assert_eq!(doc["written"], true, "{doc:#}");
    assert_eq!(doc["after"]["source"], "flash", "{doc:#}");
    assert_eq!(doc["after"]["seq"], 2, "{doc:#}");
    assert_eq!(doc["before"]["seq"], 1, "{doc:#}");
    let first: serde_json::Value = common::json(&dac);
    assert_eq!(first["before"]["source"], "build", "{first:#}");
    // The check under the new record: the readback within 2 mV of 0 and ±1 V.
    for r in first["steps"]["check"]["residuals_uv"].as_array().unwrap() {
        assert!(r.as_f64().unwrap().abs() < 2000.0, "{first:#}");
    }
    // The emulator's flash holds it, and a run on it logs it in one header line.
    let stored: serde_json::Value = common::json(&flash);
    assert_eq!(&stored["record"], rec);
    let log = dir.path("run.csv");
    run_ok(
        ppybench()
            .args(["--batch", "--plant", "serial", "--port"])
            .arg(&link)
            .args([
                "--set",
                "plant.stall_timeout_s=2",
                "--duration",
                "1s",
                "--log",
            ])
            .arg(&log),
    );
    let text = std::fs::read_to_string(&log).unwrap();
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("# calibration: "))
        .collect();
    assert_eq!(lines.len(), 1, "{text}");
    let logged: serde_json::Value =
        serde_json::from_str(lines[0].trim_start_matches("# calibration: ")).unwrap();
    assert_eq!(logged["source"], "flash");
    assert_eq!(&logged["record"], rec);
    // Readers keep working: the line is one more header key.
    let r = LogReader::open(&log, false).unwrap();
    assert!(r
        .header()
        .extra
        .iter()
        .any(|(k, v)| k == "calibration" && v.contains("\"seq\":2")));
    drop(emu);
    // A reboot reads the stored record, its values, not the build's: the run's header says
    // so, and conform's cal-info (run before its cal-set writes one more).
    let _emu = emulate(&link, &args);
    let log = dir.path("after-reboot.csv");
    run_ok(
        ppybench()
            .args(["--batch", "--plant", "serial", "--port"])
            .arg(&link)
            .args([
                "--set",
                "plant.stall_timeout_s=2",
                "--duration",
                "0.2s",
                "--log",
            ])
            .arg(&log),
    );
    let text = std::fs::read_to_string(&log).unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with("# calibration: "))
        .unwrap();
    let logged: serde_json::Value =
        serde_json::from_str(line.trim_start_matches("# calibration: ")).unwrap();
    assert_eq!(&logged["record"], rec, "{line}");
    let (code, text) = conform_cal_info(&link);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("record from flash (seq 2)"), "{text}");
}

fn conform_cal_info(link: &std::path::Path) -> (Option<i32>, String) {
    let out = ppybench()
        .args(["conform", "--port"])
        .arg(link)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let cal_info = text
        .lines()
        .find(|l| l.contains(" cal-info "))
        .unwrap_or("")
        .to_string();
    (
        if cal_info.starts_with("PASS") {
            Some(0)
        } else {
            Some(1)
        },
        cal_info + "\n" + &text,
    )
}

#[test]
fn calibrate_refuses_a_device_without_cal_and_bad_arguments_by_name() {
    let dir = Scratch::new("calibrate-refusals");
    let link = dir.path("daq");
    let _emu = emulate(&link, &[]);
    let out = ppybench()
        .args(["calibrate", "--yes", "--step", "dac", "--port"])
        .arg(&link)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert_has(
        &stderr(&out),
        "has no calibration over the protocol (extension CAL",
    );
    for (args, want) in [
        (
            &["--yes", "--step", "scale"][..],
            "--gauge-mm is needed for the scale step",
        ),
        (
            &["--step", "zeros"],
            "a step is one of zero, scale, dac, write",
        ),
        (&["--gauge-mm", "-1"], "not a gauge block's thickness"),
        (&["--meter-v", "0,1"], "give three, at 0, +1 and -1 V"),
        (&["--meter-v", "0,1,-9"], "not a meter reading"),
        (&["--hold-ms", "6000"], "6000"),
    ] {
        let out = ppybench()
            .arg("calibrate")
            .args(args)
            .arg("--port")
            .arg(&link)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert_has(&stderr(&out), want);
    }
    // An existing record file is refused before anything is driven, and left as it was.
    let record = dir.path("mine.json");
    std::fs::write(&record, "my notes\n").unwrap();
    let out = ppybench()
        .args(["calibrate", "--yes", "--step", "dac", "--record"])
        .arg(&record)
        .arg("--port")
        .arg(&link)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(&stderr(&out), "exists and is a file: pass --force");
    assert_eq!(std::fs::read_to_string(&record).unwrap(), "my notes\n");
}

#[test]
fn calibrate_by_flags_alone_with_a_meter_calibrates_the_sense_channel_too() {
    let _rt = realtime();
    let dir = Scratch::new("calibrate-meter");
    let (link, flash, target) = (dir.path("daq"), dir.path("flash.json"), dir.path("t"));
    let mut args = truth_args(&flash, &target);
    // A sense channel whose true scale is 1 % above the build's: it reads 1 % low.
    args.extend([
        "--cal-true".to_string(),
        "vsense_nv_per_count=101715".to_string(),
    ]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let _emu = emulate(&link, &args);
    // What a meter shows at the codes the build's record drives for 0, +1, −1 V (2048, 3481,
    // 615) on this board: (code − 2051) · 2851000 / 4096 µV. The meter is the truth, for the
    // DAC and for the sense channel.
    let meter: Vec<String> = [2048.0f64, 3481.0, 615.0]
        .iter()
        .map(|c| format!("{:.6}", (c - 2051.0) * 2_851_000.0 / 4096.0 * 1e-6))
        .collect();
    let record = dir.path("cal.json");
    let out = ppybench()
        .args([
            "calibrate",
            "--yes",
            "--step",
            "dac,write",
            "--hold-ms",
            "400",
            "--meter-v",
        ])
        .arg(meter.join(","))
        .arg("--record")
        .arg(&record)
        .arg("--port")
        .arg(&link)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let doc: serde_json::Value = common::json(&record);
    assert_eq!(doc["steps"]["dac"]["by"], "meter", "{doc:#}");
    assert_eq!(doc["record"]["dac_zero_code"], 2051, "{doc:#}");
    let span = doc["record"]["dac_span_uv"].as_f64().unwrap();
    assert!((span - 2_851_000.0).abs() < 1500.0, "{doc:#}");
    let nv = doc["record"]["vsense_nv_per_count"].as_f64().unwrap();
    assert!((nv - 101_715.0).abs() < 200.0, "{doc:#}");
    // Steps not run keep the device's values.
    assert_eq!(doc["record"]["y_zero"], doc["before"]["record"]["y_zero"]);
    assert!(doc["steps"].get("zero").is_none());
}

/// §15.8's worked examples are what the encoder makes of these frames, in this order.
#[test]
fn the_worked_examples_of_section_15_are_the_encoders() {
    use ppybench::plant::serial::protocol::{
        cal, caps, error_code, CalInfo, CalRecord, Capabilities, Frame, HoldEnd, Sense,
    };
    let rec = CalRecord {
        stamp: 1_798_156_800,
        y_zero: 32711,
        y_pm_per_count: 163_810,
        dac_zero_code: 2051,
        dac_span_uv: 2_991_000,
        vsense_zero: 32744,
        vsense_nv_per_count: 52110,
        isense_zero: 32771,
        isense_na_per_count: 5035,
    };
    let frames = [
        Frame::CapsInfo(Capabilities {
            caps: caps::CAL,
            ring_samples: 0,
            max_loop_rate_hz: 0,
            n_params: 0,
        }),
        Frame::CalGet,
        Frame::CalSet(rec),
        Frame::CalInfo(CalInfo {
            source: cal::SOURCE_FLASH,
            layout: cal::LAYOUT,
            features: cal::FEATURE_VOLTAGE | cal::FEATURE_CURRENT,
            seq: 3,
            record: rec,
        }),
        Frame::TestHold {
            v_uv: 1_000_000,
            ms: 2000,
        },
        Frame::SenseEvery { every: 10 },
        Frame::Sense(Sense {
            origin: cal::ORIGIN_HOLD,
            seq: 12,
            elapsed_us: 120_000,
            dac_code: rec.code(1_000_000) as u16,
            v_cmd_uv: 1_000_000,
            v_sense_uv: 998_731,
            i_sense_ua: 1250,
            flags: 0,
        }),
        Frame::HoldEnd(HoldEnd {
            reason: cal::hold_end::TIME,
            about: 0,
            elapsed_us: 2_000_000,
        }),
        Frame::Error {
            code: error_code::BAD_VALUE,
            about: ppybench::plant::serial::protocol::kind::CAL_SET,
            detail: 13,
        },
    ];
    let doc = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/protocol.md"),
    )
    .unwrap();
    let section = doc.split("### 15.8").nth(1).expect("§15.8");
    let wires: Vec<Vec<u8>> = section
        .lines()
        .filter_map(|l| l.strip_prefix("wire "))
        .map(|l| {
            l.split("   (")
                .next()
                .unwrap()
                .split_whitespace()
                .map(|h| u8::from_str_radix(h, 16).unwrap())
                .collect()
        })
        .collect();
    assert_eq!(wires.len(), frames.len(), "{section}");
    for (f, w) in frames.iter().zip(&wires) {
        assert_eq!(&f.to_wire(), w, "{f:?}");
    }
    assert_eq!(rec.code(1_000_000), 3420);
}

//! The drying observer end to end (the binary): on a simulated trilayer that dries six times
//! faster than the default and loses a fifth of C_m, D̂ and Ĉ_m follow the truth within 3 %
//! from 10 minutes on and the forecast made at 20 minutes puts the first |V| above 1.5 V
//! within minutes, inside its band; replay of the log gives the run's figures; a controller
//! without an online estimate says the observer is unavailable.

use crate::common;

use common::{json, ppybench, run_ok, Scratch};
use ppybench::experiment::log::LogReader;
use serde_json::Value;

/// Batch two's reference on an actuator whose D falls to 0.2 and C_m to 0.8 in 40 min.
const FAST_DRYING: &str = r#"
name = "fast-drying"
[experiment]
duration_s = 2700.0
reference = "sine:2.1@0.2+sine:2.2@0.05"
checkpoint_every_s = 300.0
[sim.drying]
law = "exponential"
d_ratio = 0.2
cm_ratio = 0.8
over_s = 2400.0
[observer]
settle_s = 120.0
smoothing_s = 20.0
trend_window_s = 900.0
"#;

/// An observer row's D̂ and Ĉ_m within 3 % of the simulator's truth (issue 14, item 3).
fn assert_within_3_percent_of_the_truth(row: &Value) {
    let f = |k: &str| row[k].as_f64().unwrap_or_else(|| panic!("{k}: {row}"));
    let d_err = f("d_ratio") / f("true_d_ratio") - 1.0;
    let cm_err = f("cm_ratio") / f("true_cm_ratio") - 1.0;
    assert!(d_err.abs() < 0.03, "D off by {:.2} %: {row}", 100.0 * d_err);
    assert!(
        cm_err.abs() < 0.03,
        "C_m off by {:.2} %: {row}",
        100.0 * cm_err
    );
}

fn rows(summary: &Value) -> &Vec<Value> {
    summary["observer"]["checkpoints"].as_array().unwrap()
}

#[test]
fn the_observer_follows_the_truth_forecasts_the_limit_and_replays_the_same() {
    let dir = Scratch::new("drying");
    let profile = dir.path("fast.toml");
    std::fs::write(&profile, FAST_DRYING).unwrap();
    let (log, run) = (dir.path("run.csv"), dir.path("run.json"));
    run_ok(
        ppybench()
            .args(["--batch", "--speed", "max", "--profile"])
            .arg(&profile)
            .arg("--log")
            .arg(&log)
            .arg("--summary")
            .arg(&run),
    );
    let summary = json(&run);
    let rows = rows(&summary);
    assert_eq!(rows.len(), 10, "{rows:?}");

    // The first sample whose |V| exceeds 1.5 V, and the first the guard clipped, from the log.
    let mut reader = LogReader::open(&log, false).unwrap();
    let (mut crossed, mut clipped) = (None, None);
    while let Some(rec) = reader.next_record().unwrap() {
        if crossed.is_none() && rec.v_V.abs() > 1.5 {
            crossed = Some(rec.t_s);
        }
        if rec.flags & ppybench::plant::flags::SATURATED != 0 {
            clipped = Some(rec.t_s);
            break;
        }
    }
    let crossed = crossed.expect("the run needs more than 1.5 V before its end");
    let clipped = clipped.expect("the loop saturates before the end");
    // Until the loop saturates the observer tracks the truth; from then on it holds the
    // figures from before (issue 30), and says why.
    for row in rows
        .iter()
        .filter(|r| r["t_h"].as_f64().unwrap() >= 10.0 / 60.0)
    {
        if row["t_h"].as_f64().unwrap() * 3600.0 < clipped {
            assert_eq!(row["status"], "tracking", "{row}");
        }
        if row["status"] == "tracking" {
            assert_within_3_percent_of_the_truth(row);
        } else {
            assert_eq!(
                row["status"], "held: the loop saturates (the guard clips V)",
                "{row}"
            );
            let since = row["held_since_h"].as_f64().unwrap() * 3600.0;
            assert!(
                since >= clipped && since < clipped + 1.5,
                "{since} s: {row}"
            );
        }
    }
    assert!(
        rows.last().unwrap()["status"] != "tracking",
        "the last row tracks through the saturation"
    );
    let at_20 = rows
        .iter()
        .find(|r| r["t_h"].as_f64().unwrap() >= 20.0 / 60.0)
        .unwrap();
    let t = at_20["t_h"].as_f64().unwrap() * 3600.0;
    let at = |k: &str| t + at_20[k].as_f64().unwrap_or_else(|| panic!("{k}: {at_20}"));
    let (forecast, early, late) = (
        at("forecast_s"),
        at("forecast_early_s"),
        at("forecast_late_s"),
    );
    assert!(
        (forecast - crossed).abs() < 180.0,
        "forecast {forecast:.0} s, crossed at {crossed:.0} s: {at_20}"
    );
    assert!(
        early <= crossed && crossed <= late,
        "band {early:.0}…{late:.0} s misses {crossed:.0} s"
    );
    // Every forecast made before the crossing has it in its band, the first ones too (while
    // a line fits the short trend as well as an exponential, the band spans both laws).
    let mut forecasts = 0;
    for row in rows {
        let t = row["t_h"].as_f64().unwrap() * 3600.0;
        let (Some(early), Some(late)) = (
            row["forecast_early_s"].as_f64(),
            row["forecast_late_s"].as_f64(),
        ) else {
            continue;
        };
        if t < crossed {
            forecasts += 1;
            assert!(
                t + early <= crossed && crossed <= t + late,
                "made at {t:.0} s: band {:.0}…{:.0} s misses {crossed:.0} s",
                t + early,
                t + late
            );
        }
    }
    assert!(forecasts >= 3, "{forecasts} forecasts before the crossing");

    // report draws it: the observer against the truth, the forecast against the crossing.
    let figs = dir.path("figs");
    run_ok(ppybench().arg("report").arg(&log).arg("--out").arg(&figs));
    let svg = std::fs::read_to_string(figs.join("run_drying.svg")).unwrap();
    for want in [
        "D/D0 (observer)",
        "true D/D0 (simulator, open circles)",
        "true C_m/C_m0 (simulator, open circles)",
        "forecast, made at t",
        "first |V| &gt; 1.5 V in the log",
        "held: last good D/D0, C_m/C_m0 (saturated)",
    ] {
        assert!(svg.contains(want), "run_drying.svg has no {want:?}");
    }
    assert!(figs.join("run_drying.png").exists());
    // Issue 27, must-hold 7: the band has a legend line, the forecasts made before the trend
    // window is full are marked provisional, the truth is drawn over the observer in ink,
    // and the data stay in their panels, the labels in the image.
    for want in [
        "band: early to late edge",
        "provisional: before a 15 min trend window",
        "no forecast while the observer holds",
    ] {
        assert!(svg.contains(want), "run_drying.svg has no {want:?}");
    }
    let ink = svg.find("stroke=\"#282828\"").expect("the truth in ink");
    assert!(
        svg[..ink].contains("stroke=\"#0072B2\""),
        "the observer's line is drawn before (under) the truth"
    );
    assert!(crate::compare_report::assert_figures_fit(&figs) >= 5);

    // Replay: the same observer figures from the logged θ̂ (the log holds no truth).
    let replayed = dir.path("replay.json");
    run_ok(
        ppybench()
            .args(["replay", "--batch", "--summary"])
            .arg(&replayed)
            .arg(&log),
    );
    let replayed = json(&replayed);
    let strip = |rows: &Vec<Value>| -> Vec<Value> {
        rows.iter()
            .map(|r| {
                let mut r = r.clone();
                let o = r.as_object_mut().unwrap();
                o.remove("true_d_ratio");
                o.remove("true_cm_ratio");
                r
            })
            .collect()
    };
    assert_eq!(strip(rows), strip(self::rows(&replayed)));
    assert!(self::rows(&replayed)
        .iter()
        .all(|r| r["true_d_ratio"].is_null()));
}

#[test]
fn without_an_online_estimate_the_observer_is_unavailable() {
    let dir = Scratch::new("drying-pid");
    let path = dir.path("pid.json");
    run_ok(
        ppybench()
            .args([
                "--batch",
                "--no-log",
                "--speed",
                "max",
                "--controller",
                "pid",
                "--duration",
                "10m",
                "--summary",
            ])
            .arg(&path),
    );
    let s = json(&path);
    let end = &s["observer"]["at_end"];
    assert_eq!(end["status"], "unavailable: no online estimate", "{end}");
    assert!(
        end["d_ratio"].is_null() && end["forecast_s"].is_null(),
        "{end}"
    );
    assert!(rows(&s).iter().all(|r| r["cm_ratio"].is_null()));
}

#[test]
fn a_forecast_under_guard_forecast_stop_s_stops_the_run_safely_before_the_limit() {
    let dir = Scratch::new("drying-stop");
    let profile = dir.path("fast.toml");
    std::fs::write(&profile, FAST_DRYING).unwrap();
    let (log, path) = (dir.path("run.csv"), dir.path("run.json"));
    let out = ppybench()
        .args(["--batch", "--speed", "max", "--profile"])
        .arg(&profile)
        .args(["--set", "guard.forecast_stop_s=600", "--log"])
        .arg(&log)
        .arg("--summary")
        .arg(&path)
        .output()
        .unwrap();
    // A safe stop exits 1 (docs/usage.md, exit codes), with the reason in the log's footer.
    assert_eq!(out.status.code(), Some(1), "{}", common::stderr(&out));
    let (footer, rows) = common::read_log(&log);
    let footer = footer.expect("a footer");
    let reason = footer.stop_reason.to_string();
    assert!(
        reason.starts_with("safe stop") && reason.contains("forecast:"),
        "{reason}"
    );
    assert!(reason.contains("guard.forecast_stop_s = 600 s"), "{reason}");
    // Stopped before the actuator needed 1.5 V, and before the planned end.
    let s = json(&path);
    assert!(s["v_max"].as_f64().unwrap() < 1.5, "{}", s["v_max"]);
    assert!(rows < 2_700_000, "{rows} rows: the run was not stopped");
    let end = &s["observer"]["at_end"];
    assert!(end["forecast_early_s"].as_f64().unwrap() < 600.0, "{end}");
}

#[test]
fn on_batch_ones_small_sines_the_hysteresis_does_not_bias_the_observer() {
    // The simulated play (0.01 mm) is 2 % of these 0.5-mm sines: without its describing
    // function in the fit, D̂ read 6 % high once D had fallen to a fifth.
    let dir = Scratch::new("drying-one");
    let profile = dir.path("fast-one.toml");
    std::fs::write(
        &profile,
        FAST_DRYING.replace("sine:2.1@0.2+sine:2.2@0.05", "sine:0.5@0.5+sine:0.5@0.1"),
    )
    .unwrap();
    let path = dir.path("run.json");
    run_ok(
        ppybench()
            .args(["--batch", "--no-log", "--speed", "max", "--profile"])
            .arg(&profile)
            .arg("--summary")
            .arg(&path),
    );
    let summary = json(&path);
    for row in rows(&summary)
        .iter()
        .filter(|r| r["t_h"].as_f64().unwrap() >= 10.0 / 60.0)
    {
        assert_within_3_percent_of_the_truth(row);
    }
}

/// A batch run of `profile` with these `--set`s, its summary. Checkpoints every 5 min over
/// windows of 5 min, so that the windows tile the run and the first whose max |V| is at the
/// guard's limit holds the first clipped sample.
fn batch_summary(dir: &Scratch, name: &str, profile: &str, duration: &str, sets: &[&str]) -> Value {
    let path = dir.path(&format!("{name}.json"));
    let mut cmd = ppybench();
    cmd.args([
        "--batch",
        "--no-log",
        "--speed",
        "max",
        "--profile",
        profile,
    ])
    .args(["--duration", duration])
    .args(["--set", "experiment.checkpoint_every_s=300"])
    .args(["--set", "experiment.metric_window_s=300"]);
    for set in sets {
        cmd.args(["--set", set]);
    }
    run_ok(cmd.arg("--summary").arg(&path));
    json(&path)
}

/// The start, h, of the first metric window in which the guard clipped (max |V| at its limit).
fn first_clipped_window_h(summary: &Value, v_limit: f64) -> Option<f64> {
    summary["checkpoints"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["v_max"].as_f64().unwrap() >= v_limit - 1e-9)
        .map(|c| c["t_h"].as_f64().unwrap())
}

/// A row's relative errors of D̂ and Ĉ_m against the simulator's truth.
fn errors(row: &Value) -> (f64, f64) {
    let f = |k: &str| row[k].as_f64().unwrap_or_else(|| panic!("{k}: {row}"));
    (
        f("d_ratio") / f("true_d_ratio") - 1.0,
        f("cm_ratio") / f("true_cm_ratio") - 1.0,
    )
}

/// Issue 30, item 1: once the loop saturates, θ̂ is fitted to a clipped input and the
/// observer's figures drifted off the truth (C_m drying: Ĉ_m 0.026 against 0.051 at 5.5 h) while
/// it said `tracking`. From the first clipped window on, a row that says `tracking` is within
/// 10 % of the truth; the others hold the last good figures, say why, and the forecast says
/// that the loop saturates instead of refitting.
#[test]
fn past_the_saturation_no_row_says_tracking_with_a_wrong_estimate() {
    let dir = Scratch::new("drying-saturation");
    for (name, set) in [
        ("cm", "sim.drying.cm_ratio=0.7"),
        ("fast", "sim.drying.d_ratio=0.1"),
    ] {
        let summary = batch_summary(&dir, name, "batch-two", "6h", &[set]);
        let clip_h = first_clipped_window_h(&summary, 1.6)
            .unwrap_or_else(|| panic!("{set}: the loop never saturated"));
        let mut held_after_clip = 0;
        for row in rows(&summary) {
            let t_h = row["t_h"].as_f64().unwrap();
            let status = row["status"].as_str().unwrap();
            if t_h < clip_h {
                if t_h >= 10.0 / 60.0 {
                    assert_eq!(status, "tracking", "{set}: {row}");
                    assert_within_3_percent_of_the_truth(row);
                }
                continue;
            }
            if status == "tracking" {
                let (d, cm) = errors(row);
                assert!(
                    d.abs() < 0.1 && cm.abs() < 0.1,
                    "{set}: tracking at {t_h:.3} h with D off by {:.1} %, C_m by {:.1} %: {row}",
                    100.0 * d,
                    100.0 * cm
                );
            } else {
                assert!(
                    status.starts_with("held: the loop saturates"),
                    "{set}: {row}"
                );
                let forecast = row["forecast"].as_str().unwrap();
                assert!(forecast.contains("saturates"), "{set}: {row}");
                held_after_clip += 1;
            }
        }
        assert!(
            held_after_clip > 0,
            "{set}: no row held after the clip at {clip_h} h"
        );
        // The loop stays saturated to the end: the last row holds the figures from before.
        let end = &summary["observer"]["at_end"];
        assert!(
            end["status"].as_str().unwrap().starts_with("held"),
            "{set}: {end}"
        );
        let since = end["held_since_h"]
            .as_f64()
            .unwrap_or_else(|| panic!("{end}"));
        assert!(
            since >= clip_h && since < clip_h + 300.0 / 3600.0,
            "{set}: held since {since} h, the first clipped window starts at {clip_h} h"
        );
    }
}

/// Issue 30, item 2: R rising 50 % over 4 h was read as D and C_m (D̂ 31 % off at 4 h) while
/// the observer said `tracking`. Where the reference has two sines R is fitted by default:
/// D̂ and Ĉ_m stay within 3 % of the truth, R̂ within 3 % of the simulator's law.
#[test]
fn a_drifting_r_is_fitted_by_default() {
    let dir = Scratch::new("drying-r");
    for profile in ["batch-two", "batch-one"] {
        let summary = batch_summary(&dir, profile, profile, "4h", &["sim.drying.r_ratio=1.5"]);
        let mut checked = 0;
        for row in rows(&summary)
            .iter()
            .filter(|r| r["t_h"].as_f64().unwrap() >= 10.0 / 60.0)
        {
            assert_eq!(row["status"], "tracking", "{profile}: {row}");
            assert_within_3_percent_of_the_truth(row);
            let t_h = row["t_h"].as_f64().unwrap();
            let true_r = 15.0 * 1.5f64.powf(t_h / 4.0);
            let r = row["r_ohm"].as_f64().unwrap();
            assert!(
                (r / true_r - 1.0).abs() < 0.03,
                "{profile}: R {r:.2} Ω at {t_h:.3} h, the simulator's {true_r:.2} Ω"
            );
            checked += 1;
        }
        assert!(checked >= 40, "{profile}: {checked} rows");
    }
}

/// Issue 30, item 1: a reference too weak for the estimator (batch two's sines at a hundredth,
/// 0.02 mm; one sine of 0.005 mm) left θ̂ mostly the estimator's prior, and the observer read
/// D̂ up to 33 % and 25 % off (Ĉ_m 13 % and 28 %) as `tracking`. It now holds, and says why.
#[test]
fn too_little_excitation_holds_the_figures_instead_of_guessing() {
    let dir = Scratch::new("drying-weak");
    for reference in ["sine:0.021@0.2+sine:0.022@0.05", "sine:0.005@0.5"] {
        let set = format!("experiment.reference={reference}");
        let summary = batch_summary(&dir, "weak", "batch-two", "1h", &[&set]);
        let mut held = 0;
        for row in rows(&summary) {
            let status = row["status"].as_str().unwrap();
            if status == "tracking" {
                let (d, cm) = errors(row);
                assert!(d.abs() < 0.1 && cm.abs() < 0.1, "{reference}: {row}");
            } else if status.starts_with("held") {
                assert!(status.contains("excitation"), "{reference}: {row}");
                held += 1;
            }
        }
        assert!(held > 0, "{reference}: no row held");
    }
}

/// The table under "Measured" in `docs/observer.md`: each row's t (h) and the errors of D̂ and
/// Ĉ_m against the truth, per cent, on batch two, then batch one (the plain band fit's column,
/// the first version of the observer, is history and not rerun).
fn measured_table() -> Vec<(f64, [f64; 4])> {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/observer.md"))
        .expect("docs/observer.md");
    let section = doc
        .split("\n## Measured")
        .nth(1)
        .expect("docs/observer.md has no \"Measured\" section");
    section
        .lines()
        .skip_while(|l| !l.starts_with("| t (h)"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<f64> = l
                .trim_matches('|')
                .split('|')
                .map(|c| {
                    let c = c.trim().trim_end_matches('%').trim().replace('−', "-");
                    c.parse()
                        .unwrap_or_else(|_| panic!("docs/observer.md: {c:?} in {l:?}"))
                })
                .collect();
            (cells[0], [cells[1], cells[2], cells[3], cells[4]])
        })
        .collect()
}

/// Issue 30, item 3: the checkpoints `docs/observer.md` gives for batch one (4 h) and two (6 h)
/// at seed 1 are what the binary gives, to the table's 0.01 %; with R fitted by default
/// (two sines) they moved by up to 0.29 % on batch one, and the table says so.
#[test]
fn the_checkpoints_in_docs_observer_md_are_the_runs() {
    let table = measured_table();
    assert_eq!(table.len(), 5, "{table:?}");
    let dir = Scratch::new("drying-doc");
    for (col, profile, duration) in [(0, "batch-two", "6h"), (2, "batch-one", "4h")] {
        let path = dir.path(&format!("{profile}.json"));
        run_ok(
            ppybench()
                .args([
                    "--batch",
                    "--no-log",
                    "--speed",
                    "max",
                    "--profile",
                    profile,
                ])
                .args(["--duration", duration, "--seed", "1", "--summary"])
                .arg(&path),
        );
        let summary = json(&path);
        for (t_doc, want) in &table {
            // The doc's 4.00 of batch two is its row at 4.03 h.
            let row = rows(&summary)
                .iter()
                .find(|r| (r["t_h"].as_f64().unwrap() - t_doc).abs() < 0.04)
                .unwrap_or_else(|| panic!("{profile}: no row at {t_doc} h"));
            assert_eq!(row["status"], "tracking", "{profile}: {row}");
            let (d, cm) = errors(row);
            for (got, want, what) in [(d, want[col], "D"), (cm, want[col + 1], "C_m")] {
                assert!(
                    (100.0 * got - want).abs() < 0.0051,
                    "{profile} at {t_doc} h: {what} off by {:+.3} %, docs/observer.md says {want:+.2} %: {row}",
                    100.0 * got
                );
            }
        }
    }
}

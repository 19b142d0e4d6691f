//! `ppybench sweep` end to end: aggregates against the points' own summaries, `--list` run
//! line by line then `--merge` against the direct sweep, `--merge` refusing point files and
//! points.json files that do not agree, refused arguments (a grid over the limit at once),
//! `--fail-if` with fractions and percentages (also the main command's), `report sweep.json`.
//! Signals and `--resume`: `sweep_resume`.

use crate::common;

use std::path::Path;

use common::{assert_has, json, ppybench, run_ok, stderr, Scratch};
use ppybench::experiment::stop::StopReason;
use serde_json::Value;

/// Short points with three checkpoints each (t0 = 0, 20, 40 s over windows of 20 s).
const SHORT: [&str; 6] = [
    "--duration",
    "60s",
    "--set",
    "experiment.metric_window_s=20",
    "--set",
    "experiment.checkpoint_every_s=20",
];

fn sweep(out: &Path, extra: &[&str]) -> std::process::Output {
    ppybench()
        .arg("sweep")
        .args(SHORT)
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// The same definition as the module's (linear between closest ranks), written again here.
fn percentile(values: &[f64], p: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let h = (v.len() - 1) as f64 * p;
    let (lo, frac) = (h.floor() as usize, h - h.floor());
    if lo + 1 < v.len() {
        v[lo] + frac * (v[lo + 1] - v[lo])
    } else {
        v[lo]
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1e-12)
}

#[test]
fn aggregates_equal_the_spread_of_the_points_own_summaries() {
    let dir = Scratch::new("sweep-agg");
    let out = dir.path("out");
    let logs = dir.path("logs");
    let o = ppybench()
        .arg("sweep")
        .args(SHORT)
        .args(["--seeds", "1..5", "--controllers", "adaptive,pid"])
        .arg("--log-dir")
        .arg(&logs)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let table = common::stdout(&o);
    assert_has(&table, "adaptive: 5 points");
    assert_has(&table, "pid: 5 points");
    assert_has(&table, "worst: point-");

    let doc = json(&out.join("sweep.json"));
    let points = doc["points"].as_array().unwrap();
    assert_eq!(points.len(), 10);
    let aggregates = doc["aggregates"].as_array().unwrap();
    assert_eq!(aggregates.len(), 2);
    let mut rows_seen = 0;
    for agg in aggregates {
        let controller = agg["controller"].as_str().unwrap();
        let mine: Vec<&Value> = points
            .iter()
            .filter(|p| p["controller"] == controller)
            .collect();
        assert_eq!(mine.len(), 5);
        let cps = agg["checkpoints"].as_array().unwrap();
        assert_eq!(cps.len(), 3, "{controller}: {cps:?}");
        for (i, cp) in cps.iter().enumerate() {
            for p in &mine {
                assert_eq!(cp["t_h"], p["summary"]["checkpoints"][i]["t_h"]);
            }
            for q in ["e_a", "e_m", "v_max", "v_rms"] {
                let values: Vec<f64> = mine
                    .iter()
                    .map(|p| p["summary"]["checkpoints"][i][q].as_f64().unwrap())
                    .collect();
                for (stat, p) in [
                    ("min", 0.0),
                    ("p10", 0.1),
                    ("median", 0.5),
                    ("p90", 0.9),
                    ("max", 1.0),
                ] {
                    let got = cp[q][stat].as_f64().unwrap();
                    let want = percentile(&values, p);
                    assert!(
                        close(got, want),
                        "{controller} {i} {q} {stat}: {got} vs {want}"
                    );
                }
            }
            assert_eq!(cp["points"], 5);
            rows_seen += 1;
        }
        // The worst point is the one with the largest e_a at any checkpoint.
        let worst_e_a = mine
            .iter()
            .flat_map(|p| p["summary"]["checkpoints"].as_array().unwrap())
            .map(|c| c["e_a"].as_f64().unwrap())
            .fold(f64::NAN, f64::max);
        assert_eq!(agg["worst"]["e_a"].as_f64().unwrap(), worst_e_a);
    }
    assert_eq!(rows_seen, 6);

    // sweep.csv: a plain header, one row per point and checkpoint, read by a plain CSV reader.
    let mut r = csv::Reader::from_path(out.join("sweep.csv")).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    assert_eq!(
        header.join(","),
        "point,controller,seed,t_h,e_a,e_m,v_max,v_rms,saturated_samples,stop_reason"
    );
    let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 10 * 3);
    assert_eq!(&rows[0][0], "point-0001");
    let e_a: f64 = rows[4][4].parse().unwrap();
    assert_eq!(
        e_a,
        points[1]["summary"]["checkpoints"][1]["e_a"]
            .as_f64()
            .unwrap()
    );

    // One log per point, named after it, complete.
    for p in points {
        let log = logs.join(format!("{}.csv", p["name"].as_str().unwrap()));
        let (footer, rows) = common::read_log(&log);
        assert_eq!(footer.expect("footer").stop_reason, StopReason::Completed);
        assert_eq!(rows, 60_000);
    }
}

/// `value` without the wall-clock fields (`wall_s` anywhere), which differ between runs.
fn without_wall_clock(mut value: Value) -> Value {
    fn strip(v: &mut Value) {
        match v {
            Value::Object(map) => {
                map.remove("wall_s");
                map.values_mut().for_each(strip);
            }
            Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut value);
    value
}

#[test]
fn list_run_line_by_line_then_merge_gives_the_direct_sweep() {
    let dir = Scratch::new("sweep-list");
    let grid = [
        "--seeds",
        "1..3",
        "--vary",
        "controller.estimator.beta=0.05,0.1",
    ];
    let direct = dir.path("direct");
    let o = sweep(&direct, &grid);
    assert!(o.status.success(), "{}", stderr(&o));

    let listed = dir.path("listed");
    let o = sweep(&listed, &[&grid[..], &["--list"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<String> = common::stdout(&o).lines().map(String::from).collect();
    assert_eq!(lines.len(), 6);
    assert!(listed.join("points.json").exists());
    for (i, line) in lines.iter().enumerate() {
        assert_has(line, " --batch --no-log --profile batch-one ");
        assert_has(
            line,
            &format!(
                "--summary {}",
                listed.join(format!("point-{:04}.json", i + 1)).display()
            ),
        );
        // Self-contained: run as a shell would, from another directory.
        let o = std::process::Command::new("sh")
            .args(["-c", line])
            .current_dir(&dir.0)
            .output()
            .unwrap();
        assert!(o.status.success(), "{line}: {}", stderr(&o));
    }
    let o = run_ok(ppybench().arg("sweep").arg("--merge").arg(&listed));
    assert_has(&common::stdout(&o), "adaptive: 6 points (6 with a summary)");
    let a = without_wall_clock(json(&direct.join("sweep.json")));
    let b = without_wall_clock(json(&listed.join("sweep.json")));
    assert_eq!(a, b);
    let csv_a = std::fs::read_to_string(direct.join("sweep.csv")).unwrap();
    let csv_b = std::fs::read_to_string(listed.join("sweep.csv")).unwrap();
    assert_eq!(csv_a, csv_b);
    assert_has(
        csv_a.lines().next().unwrap(),
        "point,controller,seed,controller.estimator.beta,t_h,",
    );

    // A missing point file is named, and fails the merge unless --allow-missing.
    std::fs::remove_file(listed.join("point-0004.json")).unwrap();
    let o = ppybench()
        .args(["sweep", "--force", "--merge"])
        .arg(&listed)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(&stderr(&o), "point-0004.json");
    let o = ppybench()
        .args([
            "sweep",
            "--force",
            "--allow-missing",
            "--fail-if",
            "any(stopped)",
            "--merge",
        ])
        .arg(&listed)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let doc = json(&listed.join("sweep.json"));
    assert!(doc["points"][3]["summary"].is_null());
    assert_has(doc["points"][3]["error"].as_str().unwrap(), "missing");
    assert_eq!(doc["aggregates"][0]["with_summary"], 5);
}

#[test]
fn bad_grids_are_refused_naming_the_argument() {
    let dir = Scratch::new("sweep-bad");
    let out = dir.path("out");
    for (args, names) in [
        (
            &["--vary", "controller.estimator.betta=0.1,0.2"][..],
            "--vary",
        ),
        (
            &["--vary", "actuator.r_ohm=-1,10"],
            "--vary 'actuator.r_ohm=-1,10'",
        ),
        (&["--vary", "actuator.r_ohm=10..20:0"], "--vary"),
        (&["--vary", "actuator.r_ohm=20..10:3"], "--vary"),
        (&["--vary", "experiment.seed=1,2"], "--seeds"),
        (&["--seeds", "1..0"], "--seeds"),
        (&["--seeds", "x"], "--seeds"),
        (&["--controllers", "adaptive,lqr"], "--controllers"),
        (&["--fail-if", "p90(e_q)>0.05"], "--fail-if"),
        (&["--fail-if", "p90(v_max)>5%"], "--fail-if"),
        (
            &["--fail-if", "max(e_a)==0.03"],
            "'==' is no comparison here (write >= or <=",
        ),
        (
            &["--fail-if", "max(e_a)≥0.05"],
            "'≥' is no comparison here (write >=",
        ),
        (&["--jobs", "0"], "--jobs"),
        (&["--jobs", "1025"], "1..=1024"),
    ] {
        let o = sweep(&out, args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert_has(&stderr(&o), names);
        assert!(!out.join("sweep.json").exists(), "{args:?} ran");
    }
}

#[test]
fn a_file_where_a_directory_goes_is_refused_in_those_words() {
    // Finding 11: `sweep --out FILE` said `creating FILE: File exists`.
    let dir = Scratch::new("sweep-out-file");
    let file = dir.path("results");
    std::fs::write(&file, "a lab user's file\n").unwrap();
    let name = file.display().to_string();
    let out = dir.path("out").display().to_string();
    for (args, option) in [
        (&["sweep", "--duration", "1s", "--out", &name][..], "--out"),
        (
            &["sweep", "--duration", "1s", "--list", "--out", &name],
            "--out",
        ),
        (
            &[
                "sweep",
                "--duration",
                "1s",
                "--log-dir",
                &name,
                "--out",
                &out,
            ],
            "--log-dir",
        ),
        (&["sweep", "--merge", &name], "--merge"),
        (&["sweep", "--resume", &name], "--resume"),
    ] {
        let o = common::output_within(ppybench().args(args), 20);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert_has(
            &stderr(&o),
            &format!("{option} {name} exists and is a file, not a directory"),
        );
        assert_eq!(
            std::fs::read_to_string(&file).unwrap(),
            "a lab user's file\n"
        );
    }
}

#[test]
fn existing_results_are_not_overwritten_without_force() {
    let dir = Scratch::new("sweep-force");
    let out = dir.path("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("sweep.csv"), "a lab user's file\n").unwrap();
    let o = sweep(&out, &["--seeds", "1"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(&stderr(&o), "--force");
    assert_eq!(
        std::fs::read_to_string(out.join("sweep.csv")).unwrap(),
        "a lab user's file\n"
    );
    run_ok(
        ppybench()
            .arg("sweep")
            .args(SHORT)
            .args(["--seeds", "1", "--force", "--out"])
            .arg(&out),
    );
    assert_has(
        &std::fs::read_to_string(out.join("sweep.csv")).unwrap(),
        "point-0001",
    );
}

#[test]
fn percent_and_fraction_thresholds_mean_the_same() {
    let dir = Scratch::new("sweep-pct");
    let out = dir.path("out");
    let o = sweep(&out, &["--seeds", "1..3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let doc = json(&out.join("sweep.json"));
    let p90 = doc["aggregates"][0]["checkpoints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["e_a"]["p90"].as_f64().unwrap())
        .fold(f64::NAN, f64::max);
    // Just below the largest p90 (holds at that checkpoint) and just above (holds nowhere).
    for (factor, code) in [(0.99, 3), (1.01, 0)] {
        let t = p90 * factor;
        for expr in [
            format!("p90(e_a)>{t}"),
            format!("p90(e_a) > {} %", 100.0 * t),
        ] {
            let o = sweep(&out, &["--seeds", "1..3", "--force", "--fail-if", &expr]);
            assert_eq!(o.status.code(), Some(code), "{expr}: {}", stderr(&o));
            if code == 3 {
                assert_has(
                    &stderr(&o),
                    &format!("--fail-if '{expr}' holds for adaptive"),
                );
            }
        }
    }

    // The main command: the last checkpoint's e_a against the same threshold both ways.
    let summary = dir.path("one.json");
    run_ok(
        ppybench()
            .args(["--batch", "--no-log"])
            .args(SHORT)
            .arg("--summary")
            .arg(&summary),
    );
    let cps = json(&summary)["checkpoints"].as_array().unwrap().clone();
    let e_a = cps.last().unwrap()["e_a"].as_f64().unwrap();
    for (factor, code) in [(0.99, 3), (1.01, 0)] {
        let t = e_a * factor;
        for expr in [format!("e_a>{t}"), format!("e_a>{}%", 100.0 * t)] {
            let o = ppybench()
                .args(["--batch", "--no-log"])
                .args(SHORT)
                .args(["--fail-if", &expr])
                .output()
                .unwrap();
            assert_eq!(o.status.code(), Some(code), "{expr}: {}", stderr(&o));
        }
    }
}

/// A point whose e_a is infinite (its reference has no amplitude over the window) is the
/// worst, not dropped: a --fail-if on the spread holds, as it did when every point was so (an
/// audit: the spread was of the other points alone, and `max(e_a)>5` passed).
#[test]
fn an_infinite_e_a_counts_in_the_spread_and_the_fail_if() {
    let dir = Scratch::new("sweep-inf");
    let out = dir.path("out");
    let reference = "experiment.reference=step:0,sine:0.001@0.5";
    let o = sweep(&out, &["--vary", reference, "--fail-if", "max(e_a)>5"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert_has(&stderr(&o), "--fail-if 'max(e_a)>5' holds for adaptive");
    let doc = json(&out.join("sweep.json"));
    assert_eq!(
        doc["aggregates"][0]["worst"]["point"], "point-0001",
        "{doc:#}"
    );
}

#[test]
fn report_of_a_sweep_json_writes_its_figures() {
    let dir = Scratch::new("sweep-report");
    let out = dir.path("out");
    let o = sweep(&out, &["--seeds", "1..3", "--controllers", "adaptive,pid"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let figs = dir.path("figs");
    let o = run_ok(
        ppybench()
            .arg("report")
            .arg(out.join("sweep.json"))
            .arg("--out")
            .arg(&figs),
    );
    let listed = common::stdout(&o);
    for name in ["sweep_errors", "sweep_voltage"] {
        let svg = std::fs::read_to_string(figs.join(format!("{name}.svg"))).unwrap();
        // The p10–p90 band of each controller is a filled polygon.
        assert!(
            svg.matches("<polygon").count() >= 2,
            "{name}.svg has no bands"
        );
        assert_has(&svg, "adaptive (median");
        let png = std::fs::read(figs.join(format!("{name}.png"))).unwrap();
        assert_eq!(&png[..4], b"\x89PNG");
        assert_has(&listed, &format!("{name}.png"));
    }
    // Something else ending in .json is refused by name.
    let o = ppybench()
        .arg("report")
        .arg(out.join("sweep.csv"))
        .arg(dir.path("x.json"))
        .arg("--out")
        .arg(&figs)
        .output()
        .unwrap();
    assert!(!o.status.success());
}

#[test]
fn a_short_non_pe_sweep_with_fast_drying_never_saturates() {
    // Fig. 16's reference on four seeds for 30 min, the actuator drying to D/5 in those 30
    // min (eight times the default rate): the default estimator keeps every point tracking.
    let dir = Scratch::new("sweep-non-pe");
    let out = dir.path("out");
    let o = ppybench()
        .args([
            "sweep",
            "--profile",
            "non-pe",
            "--seeds",
            "1..4",
            "--duration",
            "30m",
        ])
        .args(["--set", "sim.drying.over_s=1800"])
        .args(["--set", "experiment.checkpoint_every_s=300"])
        .args(["--fail-if", "any(saturated)", "--fail-if", "max(e_a)>5%"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let doc = json(&out.join("sweep.json"));
    let points = doc["points"].as_array().unwrap();
    assert_eq!(points.len(), 4);
    for p in points {
        let s = &p["summary"];
        assert_eq!(s["saturated_samples"].as_u64(), Some(0), "{p}");
        // Every 5 min from t0 = 0, and the window that ends with the run.
        assert_eq!(s["checkpoints"].as_array().unwrap().len(), 7, "{p}");
        assert!(s["p_bound_samples"].as_u64().unwrap() > 0, "{p}");
    }
}

/// A `--list` of `--vary actuator.r_ohm=R_OHM` (two values, one seed, 2 min points) in
/// `dir/name`, its two lines run: the summaries `point-0001.json` and `point-0002.json`.
fn listed_and_run(dir: &Scratch, name: &str, r_ohm: &str) -> std::path::PathBuf {
    let listed = dir.path(name);
    let o = ppybench()
        .args([
            "sweep",
            "--profile",
            "non-pe",
            "--duration",
            "2m",
            "--seeds",
            "1",
        ])
        .args([
            "--vary",
            &format!("actuator.r_ohm={r_ohm}"),
            "--list",
            "--out",
        ])
        .arg(&listed)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    for line in common::stdout(&o).lines() {
        let o = std::process::Command::new("sh")
            .args(["-c", line])
            .output()
            .unwrap();
        assert!(o.status.success(), "{line}: {}", stderr(&o));
    }
    listed
}

fn merge_in(dir: &Path) -> std::process::Output {
    ppybench()
        .args(["sweep", "--force", "--merge"])
        .arg(dir)
        .output()
        .unwrap()
}

#[test]
fn merge_refuses_point_files_that_are_not_their_points_naming_both_files() {
    let dir = Scratch::new("sweep-merge-swap");
    let listed = listed_and_run(&dir, "listed", "10,20");
    let o = merge_in(&listed);
    assert!(o.status.success(), "{}", stderr(&o));
    let (one, two) = (
        listed.join("point-0001.json"),
        listed.join("point-0002.json"),
    );

    // Swapped: the seed and the controller agree, the actuator does not.
    let tmp = listed.join("swap");
    std::fs::rename(&one, &tmp).unwrap();
    std::fs::rename(&two, &one).unwrap();
    std::fs::rename(&tmp, &two).unwrap();
    let o = merge_in(&listed);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert_has(&err, &one.display().to_string());
    assert_has(&err, &listed.join("points.json").display().to_string());
    assert_has(&err, "actuator.r_ohm=10");

    // Points of another sweep with the same seeds and controller, over 20 and 30 Ω: its
    // 20 Ω point is this sweep's point-0002 (the same settings), its 30 Ω point is nobody's.
    std::fs::rename(&two, &one).unwrap();
    let other = listed_and_run(&dir, "other", "20,30");
    std::fs::copy(other.join("point-0001.json"), &two).unwrap();
    let o = merge_in(&listed);
    assert!(o.status.success(), "the same settings: {}", stderr(&o));
    std::fs::copy(other.join("point-0002.json"), &two).unwrap();
    let o = merge_in(&listed);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(&stderr(&o), &two.display().to_string());
    assert_has(&stderr(&o), "points.json");

    // A summary edited by hand: the field is named by its path.
    let mut summary = json(&one);
    summary["checkpoints"][0]["e_a"] = "x".into();
    std::fs::write(&one, serde_json::to_string(&summary).unwrap()).unwrap();
    let o = merge_in(&listed);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(&stderr(&o), &one.display().to_string());
    assert_has(&stderr(&o), "checkpoints[0].e_a: invalid type: string");
}

#[test]
fn merge_refuses_a_points_json_that_is_not_its_grid() {
    let dir = Scratch::new("sweep-merge-index");
    let listed = listed_and_run(&dir, "listed", "10,20");
    let index = listed.join("points.json");
    let good = json(&index);
    type Edit = fn(&mut Value);
    let cases: [(&str, Edit, &str); 12] = [
        (
            "a seed that is not a number (the field named by its path)",
            |f| f["points"][1]["seed"] = "x".into(),
            "points[1].seed: invalid type: string \"x\", expected u64",
        ),
        (
            "a grid's duration as a string",
            |f| f["grid"]["duration_s"] = "2".into(),
            "grid.duration_s: invalid type: string",
        ),
        (
            "a point without its index",
            |f| {
                f["points"][0].as_object_mut().unwrap().remove("index");
            },
            "points[0]: missing field `index`",
        ),
        (
            "a duplicate index",
            |f| f["points"][1]["index"] = 1.into(),
            "index 1 is given twice",
        ),
        (
            "index 0",
            |f| f["points"][0]["index"] = 0.into(),
            "index 0, not one of 1..=2",
        ),
        (
            "index 2^64 - 1",
            |f| f["points"][1]["index"] = u64::MAX.into(),
            "not one of 1..=2",
        ),
        (
            "a negative duration",
            |f| f["grid"]["duration_s"] = (-5.0).into(),
            "duration_s -5 is not a run length",
        ),
        (
            "a point's negative duration",
            |f| f["points"][0]["duration_s"] = (-5.0).into(),
            "point-0001: duration_s -5",
        ),
        (
            "a point's seed that is not the grid's",
            |f| f["points"][1]["seed"] = 7.into(),
            "seed 7",
        ),
        (
            "seeds that are not the grid's",
            |f| f["grid"]["seeds"] = serde_json::json!([5]),
            "seed",
        ),
        (
            "no points while point files exist",
            |f| f["points"] = serde_json::json!([]),
            "lists no points, but its grid has 2 (and 2 point files are beside it)",
        ),
        (
            "a --vary value that is not the grid's",
            |f| f["points"][1]["vary"]["actuator.r_ohm"] = "30.0".into(),
            "actuator.r_ohm",
        ),
    ];
    for (what, edit, says) in cases {
        let mut f = good.clone();
        edit(&mut f);
        std::fs::write(&index, serde_json::to_string_pretty(&f).unwrap()).unwrap();
        let o = merge_in(&listed);
        assert_eq!(o.status.code(), Some(2), "{what}: {}", stderr(&o));
        assert_has(&stderr(&o), &index.display().to_string());
        assert_has(&stderr(&o), says);
    }
    std::fs::write(&index, serde_json::to_string_pretty(&good).unwrap()).unwrap();
    let o = merge_in(&listed);
    assert!(o.status.success(), "{}", stderr(&o));
    let merged = std::fs::read_to_string(listed.join("sweep.csv")).unwrap();
    // The same entries in another order are the same grid, merged in grid order.
    let mut reversed = good.clone();
    reversed["points"].as_array_mut().unwrap().reverse();
    std::fs::write(&index, serde_json::to_string_pretty(&reversed).unwrap()).unwrap();
    let o = merge_in(&listed);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(listed.join("sweep.csv")).unwrap(),
        merged
    );
}

#[test]
fn a_grid_over_the_limit_is_refused_before_its_values_are_checked() {
    // 100 000 seeds × 100 000 values: refused by its size, not after checking each value
    // (about 4 ms each, 400 s in all). The refusal takes milliseconds; the bound leaves room
    // for a process started on a machine the rest of the suite keeps busy (over 1 s at 24
    // test threads on 2 cores).
    let dir = Scratch::new("sweep-limit");
    let t0 = std::time::Instant::now();
    let o = common::output_within(
        ppybench()
            .args(["sweep", "--seeds", "1..100000"])
            .args(["--vary", "actuator.r_ohm=10..20:100000", "--list", "--out"])
            .arg(dir.path("out")),
        20,
    );
    let took = t0.elapsed();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(&stderr(&o), "more than 100000 points");
    assert!(took.as_secs_f64() < 10.0, "refused after {took:?}");
    assert!(!dir.path("out").join("points.json").exists());
}

/// A value given twice in two spellings (10, 10.0, 1e1) is the same point three times, which
/// `--merge` and `--resume` refuse: the sweep refuses it before any point runs, naming both
/// points, and writes nothing.
#[test]
fn a_value_in_two_spellings_is_refused_before_the_sweep_runs() {
    let dir = Scratch::new("sweep-same-settings");
    let out = dir.path("out");
    let o = common::output_within(
        ppybench()
            .args([
                "sweep",
                "--duration",
                "2s",
                "--vary",
                "actuator.r_ohm=10,10.0,1e1",
                "--out",
            ])
            .arg(&out),
        60,
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(
        &stderr(&o),
        "point-0001 (adaptive, seed 1, actuator.r_ohm=10) and point-0002",
    );
    assert_has(&stderr(&o), "are the same settings");
    assert!(!out.join("points.json").exists());
}

/// `--force` starts a sweep over: none of the old sweep's point summaries is left to pass for
/// one of the new sweep's, those past the new grid included.
#[test]
fn force_leaves_no_point_summary_of_the_old_sweep() {
    let dir = Scratch::new("sweep-force-clears");
    let out = dir.path("out");
    let run = |seeds: &str, force: bool| {
        let mut cmd = ppybench();
        cmd.args(["sweep", "--seeds", seeds, "--duration", "2s", "--out"])
            .arg(&out);
        if force {
            cmd.arg("--force");
        }
        run_ok(&mut cmd)
    };
    run("1..4", false);
    assert!(out.join("point-0004.json").is_file());
    run("1..2", true);
    let mut left: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    left.sort();
    assert_eq!(
        left,
        [
            "point-0001.json",
            "point-0002.json",
            "points.json",
            "sweep.csv",
            "sweep.json"
        ]
    );
}

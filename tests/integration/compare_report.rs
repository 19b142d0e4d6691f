//! `compare`, `report` and `model --plot` end to end.

use crate::common;

use common::{ppybench, run_ok, stderr, stdout, Scratch};

fn is_png(path: &std::path::Path) -> bool {
    std::fs::read(path)
        .map(|b| b.starts_with(b"\x89PNG\r\n\x1a\n") && b.len() > 2000)
        .unwrap_or(false)
}

fn is_svg(path: &std::path::Path) -> bool {
    std::fs::read_to_string(path)
        .map(|t| t.contains("<svg") && t.len() > 2000)
        .unwrap_or(false)
}

#[test]
fn compare_runs_three_controllers_and_reports() {
    let dir = Scratch::new("compare");
    let out = run_ok(
        ppybench()
            .args([
                "compare",
                "--duration",
                "90s",
                "--set",
                "controller.identify.duration_s=60",
                "--out",
            ])
            .arg(&dir.0),
    );
    let table = stdout(&out);
    for c in ["adaptive", "pid", "fixed-mf"] {
        assert!(table.contains(c), "{table}");
        assert!(dir.path(&format!("batch-one_{c}.csv.zst")).exists());
    }
    let doc: serde_json::Value = common::json(&dir.path("compare.json"));
    assert_eq!(doc["profile"], "batch-one");
    for c in ["adaptive", "pid", "fixed-mf"] {
        let s = &doc["controllers"][c];
        assert_eq!(s["controller"], c, "{doc}");
        assert_eq!(s["samples"], 90_000);
        assert!(!s["checkpoints"].as_array().unwrap().is_empty());
    }

    let figs = dir.path("fig");
    let logs: Vec<_> = ["adaptive", "pid", "fixed-mf"]
        .iter()
        .map(|c| dir.path(&format!("batch-one_{c}.csv.zst")))
        .collect();
    run_ok(ppybench().arg("report").args(&logs).arg("--out").arg(&figs));
    let mut expected = vec![
        "errors".to_string(),
        "voltage".to_string(),
        "batch-one_adaptive_poles_zero".into(),
    ];
    for c in ["adaptive", "pid", "fixed-mf"] {
        expected.push(format!("batch-one_{c}_tracking_start"));
        expected.push(format!("batch-one_{c}_tracking_end"));
    }
    for name in expected {
        assert!(is_svg(&figs.join(format!("{name}.svg"))), "{name}.svg");
        assert!(is_png(&figs.join(format!("{name}.png"))), "{name}.png");
    }
}

#[test]
fn model_plot_draws_fig5_and_fig6() {
    let dir = Scratch::new("model-plot");
    run_ok(ppybench().args(["model", "--plot"]).arg(&dir.0));
    for name in ["fig5_separation_ratio", "fig6_bode"] {
        assert!(is_svg(&dir.path(&format!("{name}.svg"))), "{name}");
        assert!(is_png(&dir.path(&format!("{name}.png"))), "{name}");
    }
}

/// The text of an SVG's `<text>` elements.
fn svg_texts(path: &std::path::Path) -> Vec<String> {
    let svg = std::fs::read_to_string(path).unwrap();
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            let body = t.split_once('>')?.1;
            Some(body.split_once("</text>")?.0.trim().to_string())
        })
        .collect()
}

/// Issue 17, item 6: log axes labelled at powers of ten only, on whole decades.
#[test]
fn log_axes_label_powers_of_ten_only() {
    let dir = Scratch::new("model-ticks");
    run_ok(ppybench().args(["model", "--plot"]).arg(&dir.0));
    let texts = svg_texts(&dir.path("fig5_separation_ratio.svg"));
    for want in [
        "1e-14", "1e-13", "1e-12", "1e-11", "1e-10", "1e-9", "100", "1000",
    ] {
        assert!(
            texts.iter().any(|t| t == want),
            "no tick {want} in {texts:?}"
        );
    }
    for t in &texts {
        assert!(!t.starts_with("0.000") && !t.contains("346."), "tick {t:?}");
    }
    let bode = svg_texts(&dir.path("fig6_bode.svg"));
    for want in ["0.001", "0.01", "0.1", "1", "10", "100", "1000"] {
        assert!(bode.iter().any(|t| t == want), "no tick {want} in {bode:?}");
    }
    assert!(!bode.iter().any(|t| t == "1e0"), "{bode:?}");
}

/// Issue 17, item 6: time axes in h:mm:ss, and runs of one profile and controller told apart
/// in the legends (here by seed).
#[test]
fn time_axes_are_clocks_and_runs_are_told_apart() {
    let dir = Scratch::new("report-clock");
    let mut logs = Vec::new();
    for seed in ["1", "2"] {
        let log = dir.path(&format!("s{seed}.csv"));
        run_ok(
            ppybench()
                .args(["--batch", "--duration", "40s", "--seed", seed, "--log"])
                .arg(&log),
        );
        logs.push(log);
    }
    let figs = dir.path("fig");
    run_ok(ppybench().arg("report").args(&logs).arg("--out").arg(&figs));
    let end = svg_texts(&figs.join("s1_tracking_end.svg"));
    assert!(end.iter().any(|t| t == "t [h:mm:ss]"), "{end:?}");
    assert!(end.iter().any(|t| t == "0:00:30"), "{end:?}");
    assert!(!end.iter().any(|t| t.starts_with("t - ")), "{end:?}");
    let errors = svg_texts(&figs.join("errors.svg"));
    for want in [
        "adaptive (batch-one, seed 1)",
        "adaptive (batch-one, seed 2)",
    ] {
        assert!(
            errors.iter().any(|t| t == want),
            "no legend {want} in {errors:?}"
        );
    }
}

#[test]
fn report_refuses_a_file_that_is_not_a_log() {
    let dir = Scratch::new("report-bad");
    let f = dir.path("x.csv");
    std::fs::write(&f, "hello\n").unwrap();
    let out = ppybench()
        .arg("report")
        .arg(&f)
        .arg("--out")
        .arg(dir.path("o"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(!stderr(&out).contains("panicked"));
}

#[test]
fn report_of_a_log_with_an_absurd_value_still_ends() {
    // One voltage cell at 1.7e308 (a corrupt or edited log): the axis arithmetic overflowed
    // and plotters' tick search never ended.
    let dir = Scratch::new("report-huge");
    let log = common::record_log(&dir, "run.csv", "5s");
    let text = std::fs::read_to_string(&log).unwrap();
    let mut done = false;
    let edited: Vec<String> = text
        .lines()
        .map(|l| {
            if !done && l.starts_with(|c: char| c.is_ascii_digit()) {
                done = true;
                let mut cells: Vec<&str> = l.split(',').collect();
                cells[5] = "1.7e308";
                cells.join(",")
            } else {
                l.to_string()
            }
        })
        .collect();
    std::fs::write(&log, edited.join("\n") + "\n").unwrap();
    let out = common::output_within(
        ppybench()
            .arg("report")
            .arg(&log)
            .arg("--out")
            .arg(dir.path("figs")),
        60,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(is_png(&dir.path("figs").join("voltage.png")));
}

/// Issue 20, U6: `compare --set controller.fixed_mf.theta_file=…` was silently ignored (compare
/// identifies θ itself); it is a bad argument naming the set, before anything runs.
#[test]
fn compare_refuses_a_theta_file_it_would_ignore() {
    let dir = Scratch::new("compare-theta");
    let out = ppybench()
        .args([
            "compare",
            "--duration",
            "1s",
            "--set",
            "controller.fixed_mf.theta_file=theta.toml",
            "--out",
        ])
        .arg(dir.path("out"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains(
            "--set 'controller.fixed_mf.theta_file=theta.toml': compare identifies θ itself"
        ),
        "{err}"
    );
    assert!(!dir.path("out").exists(), "nothing ran");
}

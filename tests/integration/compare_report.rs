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

/// Issue 17, item 6: log axes over more than three decades labelled at powers of ten only, on
/// whole decades (issue 27: three decades or less at 1, 2 and 5).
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

/// Two logs of one file name would draw over each other's figures: refused, naming both,
/// before any figure is drawn (an audit: the second's overwrote the first's without a word).
#[test]
fn report_refuses_two_logs_of_one_name() {
    let dir = Scratch::new("report-same-name");
    let first = common::record_log(&dir, "run.csv", "2s");
    std::fs::create_dir(dir.path("other")).unwrap();
    let second = dir.path("other/run.csv");
    std::fs::copy(&first, &second).unwrap();
    let figs = dir.path("fig");
    let out = ppybench()
        .arg("report")
        .args([&first, &second])
        .arg("--out")
        .arg(&figs)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("would both draw run_*.svg"),
        "{}",
        stderr(&out)
    );
    assert!(!figs.exists());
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

/// An attribute of one SVG element's text (`name="value"`).
fn attr<'a>(element: &'a str, name: &str) -> Option<&'a str> {
    let key = format!(" {name}=\"");
    let from = element.find(&key)? + key.len();
    Some(&element[from..from + element[from..].find('"')?])
}

fn num(element: &str, name: &str) -> f64 {
    attr(element, name)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no number {name} in {element}"))
}

/// Each element `<tag …>` of an SVG, the text up to its closing `>`.
fn elements<'a>(svg: &'a str, tag: &str) -> Vec<&'a str> {
    let open = format!("<{tag} ");
    svg.match_indices(&open)
        .map(|(i, _)| &svg[i..i + svg[i..].find('>').unwrap() + 1])
        .collect()
}

/// The stroke and fill colours of data: the palette's and the truth's ink.
const DATA_COLOURS: [&str; 7] = [
    "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#282828",
];

type Rect = (f64, f64, f64, f64);

/// A data element: its text, its points, half its stroke.
type Drawn = (String, Vec<(f64, f64)>, f64);

/// The panels' frames: the unfilled black boxes that lie in no other one (a legend's box
/// lies in its panel's).
fn frames(svg: &str) -> Vec<Rect> {
    let boxes: Vec<Rect> = elements(svg, "rect")
        .into_iter()
        .filter(|r| attr(r, "fill") == Some("none") && attr(r, "stroke") == Some("#000000"))
        .map(|r| {
            let (x, y) = (num(r, "x"), num(r, "y"));
            (x, y, x + num(r, "width"), y + num(r, "height"))
        })
        .collect();
    let within =
        |a: &Rect, b: &Rect| a != b && a.0 >= b.0 && a.1 >= b.1 && a.2 <= b.2 && a.3 <= b.3;
    boxes
        .iter()
        .filter(|a| !boxes.iter().any(|b| within(a, b)))
        .copied()
        .collect()
}

/// Every data element (a line, a band, a marker in a data colour) with its points and half
/// its stroke.
fn data(svg: &str) -> Vec<Drawn> {
    let mut out = Vec::new();
    for tag in ["polyline", "polygon"] {
        for e in elements(svg, tag) {
            let colour = attr(e, "stroke")
                .filter(|c| *c != "none")
                .or_else(|| attr(e, "fill"));
            if !colour.is_some_and(|c| DATA_COLOURS.contains(&c)) {
                continue;
            }
            let pts = attr(e, "points")
                .unwrap()
                .split_whitespace()
                .map(|p| {
                    let (x, y) = p.split_once(',').unwrap();
                    (x.parse().unwrap(), y.parse().unwrap())
                })
                .collect();
            let half = attr(e, "stroke-width").map_or(0.0, |w| w.parse::<f64>().unwrap() / 2.0);
            out.push((e.to_string(), pts, half));
        }
    }
    for e in elements(svg, "circle") {
        out.push((e.to_string(), vec![(num(e, "cx"), num(e, "cy"))], 0.0));
    }
    out
}

/// Issue 27, must-hold 7: every point of every data element lies inside the frame of the
/// panel it starts in (within half its stroke).
fn assert_data_inside_frames(name: &str, svg: &str) {
    let frames = frames(svg);
    assert!(!frames.is_empty(), "{name}: no panel frame");
    let data = data(svg);
    assert!(!data.is_empty(), "{name}: no data");
    for (e, pts, half) in data {
        let Some(&(x, y)) = pts.first() else { continue };
        let h = half + 1e-9;
        let inside = |f: &Rect, (x, y): (f64, f64)| {
            x >= f.0 - h && x <= f.2 + h && y >= f.1 - h && y <= f.3 + h
        };
        let frame = frames
            .iter()
            .find(|f| inside(f, (x, y)))
            .unwrap_or_else(|| {
                panic!("{name}: ({x}, {y}) of {e:.200} lies in no panel {frames:?}")
            });
        for &q in &pts {
            assert!(
                inside(frame, q),
                "{name}: {q:?} of {e:.200} outside {frame:?}"
            );
        }
    }
}

/// Issue 27, must-hold 7: every text's extent, estimated at 0.6 em a character, lies at
/// least 2 px inside the image.
fn assert_texts_inside_image(name: &str, svg: &str) {
    let svg_el = elements(svg, "svg")[0];
    let (w, h) = (num(svg_el, "width"), num(svg_el, "height"));
    for (i, _) in svg.match_indices("<text ") {
        let e = &svg[i..i + svg[i..].find('>').unwrap() + 1];
        let body = &svg[i + e.len()..];
        let text = body[..body.find("</text>").unwrap()].trim();
        let chars = text
            .replace("&amp;", "&")
            .replace("&lt;", "<")
            .replace("&gt;", ">")
            .replace("&quot;", "\"")
            .chars()
            .count() as f64;
        let (x, y, fs) = (num(e, "x"), num(e, "y"), num(e, "font-size"));
        let len = chars * fs * 0.6;
        let along = match attr(e, "text-anchor") {
            Some("middle") => (-len / 2.0, len / 2.0),
            Some("end") => (-len, 0.0),
            _ => (0.0, len),
        };
        let across = match attr(e, "dy") {
            Some("0.76em") => (0.0, fs),
            Some("0.5ex") => (-fs / 2.0, fs / 2.0),
            Some("-0.5ex") => (-fs, 0.0),
            _ => (-fs, fs),
        };
        // Rotated by 270° (a y axis title): the text runs upwards, what lies below its
        // baseline unrotated lies right of it.
        let (left, right, top, bottom) =
            if attr(e, "transform").is_some_and(|t| t.starts_with("rotate(270")) {
                (x + across.0, x + across.1, y - along.1, y - along.0)
            } else {
                (x + along.0, x + along.1, y + across.0, y + across.1)
            };
        assert!(
            left >= 2.0 && right <= w - 2.0 && top >= 2.0 && bottom <= h - 2.0,
            "{name}: {text:?} spans x {left:.1}…{right:.1}, y {top:.1}…{bottom:.1} in {w}×{h}"
        );
    }
}

/// The two checks on every SVG in `dir`; returns how many were read.
pub(crate) fn assert_figures_fit(dir: &std::path::Path) -> usize {
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "svg") {
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            let svg = std::fs::read_to_string(&path).unwrap();
            assert_data_inside_frames(&name, &svg);
            assert_texts_inside_image(&name, &svg);
            n += 1;
        }
    }
    n
}

/// Issue 27, must-hold 7: the figures of a run and of the model keep their data inside
/// their panels and their labels inside the image; y_m is drawn over y and the legend says
/// so; a log axis over two decades is labelled at 1, 2 and 5.
#[test]
fn figures_keep_data_in_their_panels_and_labels_in_the_image() {
    let dir = Scratch::new("report-fit");
    let log = common::record_log(&dir, "run.csv", "40s");
    let figs = dir.path("fig");
    run_ok(ppybench().arg("report").arg(&log).arg("--out").arg(&figs));
    // tracking start and end, poles and zero, errors, voltage
    assert_eq!(assert_figures_fit(&figs), 5);
    let model = dir.path("model");
    run_ok(ppybench().args(["model", "--plot"]).arg(&model));
    assert_eq!(assert_figures_fit(&model), 2);

    let end = std::fs::read_to_string(figs.join("run_tracking_end.svg")).unwrap();
    let (y, y_m) = (
        end.find("y, measured (solid)").expect("a legend for y"),
        end.find("y_m, desired (dashed, on top)")
            .expect("a legend for y_m"),
    );
    assert!(y < y_m, "the legend lists y first, as drawn");
    // y_m's dashes (blue) come after y's line (orange): drawn over it.
    let first = |colour: &str| end.find(&format!("stroke=\"{colour}\"")).unwrap();
    assert!(first("#D55E00") < first("#0072B2"), "y_m is drawn over y");

    let pz = svg_texts(&figs.join("run_poles_zero.svg"));
    for want in ["0.1", "0.2", "0.5", "1", "2", "5", "10"] {
        assert!(pz.iter().any(|t| t == want), "no tick {want} in {pz:?}");
    }
    // Six decades: each labelled, the 2…9 between them ticked but not labelled.
    let bode = svg_texts(&model.join("fig6_bode.svg"));
    assert!(!bode.iter().any(|t| t == "2" || t == "50"), "{bode:?}");
}

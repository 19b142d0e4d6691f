//! The robust self-tuning regulator over seeds, end to end (the binary, 4 h of simulated
//! trilayer each): the paper's non-exciting test (Fig. 16) holds on every seed with the default
//! estimator, bursts with the trace cap, and batch one and two keep the tables of
//! `docs/reproduction.md`.

use crate::common;

use common::{json, ppybench, read_log, run_ok, Scratch};
use serde_json::Value;

/// A 4-h `--batch` run without a log; its summary.
fn summary(dir: &Scratch, name: &str, args: &[&str]) -> Value {
    let path = dir.path(&format!("{name}.json"));
    run_ok(
        ppybench()
            .args(["--batch", "--no-log", "--summary"])
            .arg(&path)
            .args(args),
    );
    json(&path)
}

/// Run these points two at a time (the machine has two cores).
fn summaries(dir: &Scratch, points: &[(String, Vec<String>)]) -> Vec<Value> {
    let mut out = Vec::new();
    for pair in points.chunks(2) {
        let got: Vec<Value> = std::thread::scope(|s| {
            let handles: Vec<_> = pair
                .iter()
                .map(|(name, args)| {
                    s.spawn(move || {
                        let args: Vec<&str> = args.iter().map(String::as_str).collect();
                        summary(dir, name, &args)
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        out.extend(got);
    }
    out
}

fn e_a(s: &Value) -> Vec<f64> {
    s["checkpoints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["e_a"].as_f64().unwrap())
        .collect()
}

fn count(s: &Value, key: &str) -> u64 {
    s[key].as_u64().unwrap_or_else(|| panic!("no {key} in {s}"))
}

#[test]
fn fig16_holds_on_every_seed_and_bursts_with_the_trace_cap() {
    let dir = Scratch::new("robust-fig16");
    let mut points: Vec<(String, Vec<String>)> = (1..=4)
        .map(|seed| {
            let args = ["--profile", "non-pe", "--seed", &seed.to_string()];
            (format!("seed{seed}"), args.map(String::from).to_vec())
        })
        .collect();
    points.push((
        "trace".into(),
        ["--profile", "non-pe", "--seed", "1"]
            .into_iter()
            .chain(["--set", "controller.estimator.bound=\"trace\""])
            .map(String::from)
            .collect(),
    ));
    let got = summaries(&dir, &points);
    for ((name, _), s) in points.iter().zip(&got).take(4) {
        let ea = e_a(s);
        assert_eq!(ea.len(), 9, "{name}: {s}");
        assert!(ea.iter().all(|&e| e <= 0.05), "{name}: e_a {ea:?}");
        assert_eq!(count(s, "saturated_samples"), 0, "{name}: {s}");
        // The reference excites two directions of four: the bound holds the others.
        assert!(
            count(s, "p_bound_samples") > count(s, "samples") * 9 / 10,
            "{name}: {s}"
        );
    }
    // The first version's bound on the same seed: the loop bursts to the voltage limit.
    let trace = &got[4];
    assert!(count(trace, "saturated_samples") > 1000, "{trace}");
    assert!(e_a(trace).iter().any(|&e| e > 0.15), "{trace}");
}

/// The adaptive e_a column of a table in docs/reproduction.md, under the heading that
/// starts with `heading`.
fn documented_e_a(heading: &str) -> Vec<f64> {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/reproduction.md"))
        .unwrap();
    let section = doc.split("\n## ").find(|s| s.starts_with(heading)).unwrap();
    section
        .lines()
        .filter(|l| l.starts_with("| ") && l.as_bytes().get(2).is_some_and(u8::is_ascii_digit))
        .map(|l| {
            let cell = l.split('|').nth(2).unwrap();
            cell.trim()
                .trim_end_matches('%')
                .trim()
                .parse::<f64>()
                .unwrap()
                / 100.0
        })
        .collect()
}

#[test]
fn batch_one_and_two_keep_their_documented_tables() {
    let dir = Scratch::new("robust-batches");
    let points: Vec<(String, Vec<String>)> = ["batch-one", "batch-two"]
        .iter()
        .map(|p| (p.to_string(), vec!["--profile".to_string(), p.to_string()]))
        .collect();
    let got = summaries(&dir, &points);
    for ((profile, heading), s) in [("batch-one", "Batch one"), ("batch-two", "Batch two")]
        .iter()
        .zip(&got)
    {
        let want = documented_e_a(heading);
        let ea = e_a(s);
        assert_eq!(want.len(), 9, "{profile}: the doc's table");
        assert_eq!(ea.len(), want.len(), "{profile}: {s}");
        for (got, want) in ea.iter().zip(&want) {
            // The table prints two decimals of a percent: within its rounding.
            assert!(
                (got - want).abs() <= 0.00005 + 1e-12,
                "{profile}: e_a {ea:?} against the doc's {want:?}"
            );
        }
        assert_eq!(count(s, "saturated_samples"), 0, "{profile}");
    }
}

#[test]
fn the_bound_is_flagged_in_the_log_and_counted_in_its_footer() {
    let dir = Scratch::new("robust-flag");
    let log = dir.path("non-pe.csv");
    // P starts at p0 = 1e4 and grows like e^{βt} in the unexcited directions: it passes
    // p_max/2 after about ln(25)/β ≈ 64 s.
    let out = run_ok(
        ppybench()
            .args([
                "--batch",
                "--profile",
                "non-pe",
                "--duration",
                "150s",
                "--log",
            ])
            .arg(&log),
    );
    let mut reader = ppybench::experiment::log::LogReader::open(&log, false).unwrap();
    let (mut flagged, mut first) = (0u64, None);
    while let Some(rec) = reader.next_record().unwrap() {
        if rec.flags & ppybench::plant::flags::P_BOUND != 0 {
            flagged += 1;
            first.get_or_insert(rec.t_s);
        }
    }
    let first = first.expect("the bound never acted");
    assert!((40.0..100.0).contains(&first), "first flagged at {first} s");
    let footer = read_log(&log).0.unwrap();
    let (_, text) = footer
        .extra
        .iter()
        .find(|(k, _)| k == "summary_json")
        .unwrap();
    let s: Value = serde_json::from_str(text).unwrap();
    assert_eq!(count(&s, "p_bound_samples"), flagged);
    // The batch table says so too.
    common::assert_has(
        &common::stdout(&out),
        &format!("estimator's bound on P acted on {flagged} samples"),
    );
    // A replay counts the same from the flags.
    let replayed = dir.path("replayed.json");
    run_ok(
        ppybench()
            .args(["replay", "--batch"])
            .arg(&log)
            .arg("--summary")
            .arg(&replayed),
    );
    assert_eq!(count(&json(&replayed), "p_bound_samples"), flagged);
}

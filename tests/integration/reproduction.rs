//! The paper's findings (issue 9) on a shortened, faster-drying run: the drying of 4 h squeezed
//! into 20 min, checkpoints every 150 s (the "30 min" of the full run) over T = 30 s.

use crate::common;

use common::{ppybench, run_ok, Scratch};
use serde_json::Value;

fn compare(profile: &str, dir: &Scratch) -> Value {
    run_ok(
        ppybench()
            .args(["compare", "--profile", profile, "--duration", "20m"])
            .args(["--set", "sim.drying.over_s=1200"])
            .args(["--set", "experiment.checkpoint_every_s=150"])
            .args(["--set", "experiment.metric_window_s=30"])
            .args(["--set", "controller.identify.duration_s=60"])
            .arg("--out")
            .arg(&dir.0),
    );
    common::json(&dir.path("compare.json"))
}

fn e_a(doc: &Value, controller: &str) -> Vec<f64> {
    doc["controllers"][controller]["checkpoints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["e_a"].as_f64().unwrap())
        .collect()
}

#[test]
fn batch_one_findings_hold() {
    let dir = Scratch::new("repro-one");
    let doc = compare("batch-one", &dir);
    let (ad, pid, fixed) = (
        e_a(&doc, "adaptive"),
        e_a(&doc, "pid"),
        e_a(&doc, "fixed-mf"),
    );
    let last = ad.len() - 1;
    assert_eq!(ad.len(), 9);
    // Adaptive: flat (end within 2 points of the "30-min" checkpoint) and ≤ 10 % throughout.
    assert!((ad[last] - ad[1]).abs() <= 0.02, "{ad:?}");
    assert!(ad.iter().all(|&e| e <= 0.10), "{ad:?}");
    // PID degrades by half again; fixed model-following falls apart; and the order at the end.
    assert!(pid[last] >= 1.5 * pid[0], "{pid:?}");
    assert!(fixed[last] >= 0.30, "{fixed:?}");
    assert!(ad[last] < pid[last] && pid[last] < fixed[last]);
}

#[test]
fn batch_two_findings_hold() {
    let dir = Scratch::new("repro-two");
    let doc = compare("batch-two", &dir);
    let (ad, fixed) = (e_a(&doc, "adaptive"), e_a(&doc, "fixed-mf"));
    assert!(ad.iter().all(|&e| e <= 0.05), "{ad:?}");
    assert!(*fixed.last().unwrap() >= 0.40, "{fixed:?}");
    // Below the voltage limit all the way: not one saturated sample.
    let s = &doc["controllers"]["adaptive"];
    assert_eq!(s["saturated_samples"], 0, "{s}");
    assert!(s["v_max"].as_f64().unwrap() < 1.6);
}

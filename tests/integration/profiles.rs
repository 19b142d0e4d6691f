//! Profiles: the built-ins load, and every non-physical or misspelt setting is refused with
//! an error naming the file, the line where it can, and the field.

use crate::common;

use common::{bounds, every_key, ranges_table};
use ppybench::experiment::Profile;

fn err_of(text: &str) -> String {
    match Profile::from_toml(text, "bad.toml") {
        Ok(_) => panic!("profile accepted:\n{text}"),
        Err(err) => format!("{err:#}"),
    }
}

#[test]
fn non_physical_table_one_values_are_refused_by_name() {
    for (key, value) in [
        ("d_m2_per_s", "0.0"),
        ("h_m", "-1e-5"),
        ("r_ohm", "0"),
        ("delta_m", "-3e-8"),
        ("c_f", "0.0"),
        ("cm_m_per_c", "-0.06"),
    ] {
        let msg = err_of(&format!("[actuator]\n{key} = {value}\n"));
        assert!(msg.contains("bad.toml"), "{msg}");
        assert!(msg.contains(&format!("actuator.{key}")), "{msg}");
    }
}

#[test]
fn bounds_must_be_ordered() {
    let msg = err_of("[controller.estimator]\ntheta_min = 10.0\ntheta_max = 1.0\n");
    assert!(msg.contains("bad.toml"), "{msg}");
    assert!(msg.contains("theta_min"), "{msg}");
}

#[test]
fn unknown_keys_name_file_line_and_key() {
    // The misspelt key starts line 4: the line is 4, not the end of line 3.
    let msg = err_of("name = \"x\"\n\n[actuator]\nr_ohn = 20.0\n");
    assert!(msg.starts_with("bad.toml:4:1: "), "{msg}");
    assert!(msg.contains("r_ohn"), "{msg}");
    let msg = err_of("[actuator]\n  r_ohm = 20.0\n  r_ohn = 20.0\n");
    assert!(msg.starts_with("bad.toml:3:3: "), "{msg}");
}

#[test]
fn refused_values_name_the_line_of_their_key() {
    let msg = err_of("name = \"x\"\n\n[actuator]\nh_m = 3e-5\nr_ohm = 0\n");
    assert!(
        msg.starts_with("bad.toml:5: actuator.r_ohm: must be within 0.1 … 10000 Ω (got 0)"),
        "{msg}"
    );
    // Dotted keys and inline tables are found too.
    let msg = err_of("name = \"x\"\ncontroller.estimator.beta = -1\n");
    assert!(
        msg.starts_with("bad.toml:2: controller.estimator.beta: must be"),
        "{msg}"
    );
    let msg = err_of("[guard]\nv_limit = 1.6\n\n[sim]\ndamage = { grace_s = -1 }\n");
    assert!(
        msg.starts_with("bad.toml:5: sim.damage.grace_s: must be"),
        "{msg}"
    );
    // An element of an array: its own line.
    let msg = err_of("[controller.estimator]\ntheta0 = [\n  4.0,\n  2.0,\n  -1.0,\n  3.0,\n]\n");
    assert!(
        msg.starts_with("bad.toml:5: controller.estimator.theta0[2]: must lie in"),
        "{msg}"
    );
    // A check across keys names the line of the key it reports.
    let msg = err_of("[controller.estimator]\ntheta_max = 1.0\ntheta_min = 10.0\n");
    assert!(
        msg.starts_with("bad.toml:3: controller.estimator.theta_min: must be < theta_max"),
        "{msg}"
    );
    // A refused default the file does not set has no line to name.
    let msg = err_of("[guard]\nv_limit = 1.0\n");
    assert!(
        msg.starts_with("bad.toml: guard.v_warn: must be <="),
        "{msg}"
    );
}

#[test]
fn set_errors_name_the_set_argument() {
    let base = Profile::default();
    let err_of_sets = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        format!("{:#}", base.with_overrides(&sets).unwrap_err())
    };
    let msg = err_of_sets(&["experiment.seed=3", "controller.estimator.beta=-1"]);
    assert!(
        msg.starts_with(
            "--set 'controller.estimator.beta=-1': controller.estimator.beta: must be within 1e-6 … 10 1/s"
        ),
        "{msg}"
    );
    let msg = err_of_sets(&["experiment.seed=3", "actuator.r_ohn=20"]);
    assert!(msg.starts_with("--set 'actuator.r_ohn=20': "), "{msg}");
    assert!(msg.contains("r_ohn"), "{msg}");
    let msg = err_of_sets(&["actuator.r_ohm=\"twenty\""]);
    assert!(
        msg.starts_with("--set 'actuator.r_ohm=\"twenty\"': "),
        "{msg}"
    );
    let msg = err_of_sets(&["controller.estimator.theta0=[4, 2, 1e6, 3]"]);
    assert!(
        msg.starts_with(
            "--set 'controller.estimator.theta0=[4, 2, 1e6, 3]': controller.estimator.theta0[2]: "
        ),
        "{msg}"
    );
    // No set names the refused field: the one that clashes with it is named, not every --set,
    // and what to change.
    let msg = err_of_sets(&["experiment.seed=3", "guard.v_limit=1.0"]);
    assert!(
        msg.starts_with("--set 'guard.v_limit=1.0': guard.v_warn: must be <= guard.v_limit"),
        "{msg}"
    );
    assert!(!msg.contains("experiment.seed"), "{msg}");
    assert!(msg.contains("--set guard.v_warn=VALUE"), "{msg}");
}

#[test]
fn wrong_types_and_bad_signals_are_refused() {
    let msg = err_of("[actuator]\nr_ohm = \"twenty\"\n");
    assert!(msg.starts_with("bad.toml:2:9: "), "{msg}");
    let msg = err_of("[experiment]\nreference = \"sine:0.5\"\n");
    assert!(
        msg.starts_with("bad.toml:2: experiment.reference: "),
        "{msg}"
    );
    assert!(msg.contains("sine:AMP@FREQ_HZ"), "{msg}");
}

#[test]
fn a_fifth_theta0_and_a_run_shorter_than_a_sample_are_refused() {
    // Both were taken silently: the fifth number dropped, a 0.1 ms run "completed".
    let msg = err_of("[controller.estimator]\ntheta0 = [4.0, 2.0, 1.0, 3.0, 9.0]\n");
    assert!(msg.starts_with("bad.toml:2:"), "{msg}");
    assert!(msg.contains("4 numbers"), "{msg}");
    let msg = err_of(
        "[plant]\nsample_rate_hz = 10\n[experiment]\nduration_s = 0.05\noutput_filter_hz = 1\n",
    );
    assert!(
        msg.starts_with("bad.toml:4: experiment.duration_s"),
        "{msg}"
    );
    assert!(msg.contains("at least one sample"), "{msg}");
}

#[test]
fn missing_profile_file_says_what_exists() {
    let err = Profile::load("no-such-profile").unwrap_err();
    let msg = format!("{err:#}");
    assert!(msg.contains("no-such-profile"), "{msg}");
    assert!(msg.contains("batch-one"), "{msg}");
}

#[test]
fn builtins_are_the_paper_experiments() {
    let one = Profile::load("batch-one").unwrap();
    assert_eq!(one.experiment.duration_s, 14_400.0);
    assert_eq!(one.plant.sample_rate_hz, 1000.0);
    assert_eq!(one.guard.v_limit, 1.6);
    let two = Profile::load("batch-two").unwrap();
    assert!(two.experiment.reference.contains("2.1@0.2"));
    let npe = Profile::load("non-pe").unwrap();
    assert_eq!(npe.experiment.reference, "sine:2@0.5");
}

/// Issue 20, U1: an unknown or duplicate key names the exact line (and column) of the key —
/// in nested sections, inline tables, dotted keys, after multi-line strings, with CRLF.
#[test]
fn unknown_and_duplicate_keys_name_their_exact_line() {
    for (text, want) in [
        (
            "name = \"x\"\n\n[sim.drying]\nd_rato = 0.2\n",
            "bad.toml:4:1: unknown field `d_rato`",
        ),
        (
            "name = \"x\"\n[sim]\ndamage = { grace_s = 1, gracee = 2 }\n",
            "bad.toml:3:25: unknown field `gracee`",
        ),
        (
            "name = \"x\"\ncontroller.estimator.betta = 1\n",
            "bad.toml:2:22: unknown field `betta`",
        ),
        (
            "name = \"x\"\n\n[actuatr]\nr_ohm = 1\n",
            "bad.toml:3:2: unknown field `actuatr`",
        ),
        (
            "name = \"x\"\r\n\r\n[actuator]\r\nr_ohn = 20.0\r\n",
            "bad.toml:4:1: unknown field `r_ohn`",
        ),
        (
            "description = \"\"\"\nmulti\nline\n\"\"\"\n[actuator]\nr_ohn = 1\n",
            "bad.toml:6:1: unknown field `r_ohn`",
        ),
        // A duplicate: the line of its second occurrence, and the key.
        (
            "[actuator]\nr_ohm = 15\nh_m = 3e-5\nr_ohm = 16\n",
            "bad.toml:4:1: duplicate key `r_ohm`",
        ),
        (
            "[actuator]\nr_ohm = 15\n\n[actuator]\nh_m = 3e-5\n",
            "bad.toml:4:2: duplicate key `actuator`",
        ),
        (
            "[sim]\ndamage = { grace_s = 1, grace_s = 2 }\n",
            "bad.toml:2:25: duplicate key `grace_s`",
        ),
        (
            "[sim]\ndrying.d_ratio = 1\ndrying.d_ratio = 2\n",
            "bad.toml:3:8: duplicate key `d_ratio`",
        ),
        (
            "[sim.drying]\nd_ratio = 0.2\n[sim]\ninput_limit_v = 2\n[sim.drying]\nr_ratio = 1\n",
            "bad.toml:5:6: duplicate key `drying`",
        ),
    ] {
        let msg = err_of(text);
        assert!(msg.starts_with(want), "{text:?}: {msg}");
    }
}

/// Issue 20, U1: a refused value names the line where the file sets it, in a nested section,
/// an inline table inside another, an array element on its own line, and a section whose keys
/// together are refused (the geometry's C_m).
#[test]
fn range_errors_name_the_line_in_nested_and_inline_tables() {
    for (text, want) in [
        (
            "[sim.drying]\nlaw = \"exponential\"\n\nd_ratio = 1e3\n",
            "bad.toml:4: sim.drying.d_ratio: must be within 0.01 … 100 (got 1000)",
        ),
        (
            "name = \"x\"\nsim = { drying = { d_ratio = 0.2, cm_ratio = 1e3 } }\n",
            "bad.toml:2: sim.drying.cm_ratio: must be within",
        ),
        (
            "[controller]\nestimator = { theta0 = [4, 2,\n  1e6,\n 3] }\n",
            "bad.toml:3: controller.estimator.theta0[2]: must lie in",
        ),
        (
            "[sim]\ninput_limit_v = 2\n\n[sim.sensor]\nnoise_sd_mm = 1e300\n",
            "bad.toml:5: sim.sensor.noise_sd_mm: must be within 0 … 1 mm (got 1e300)",
        ),
        (
            "name = \"x\"\n[actuator.geometry]\nlaser_distance_m = 0.001\nwidth_m = 0.05\nlength_m = 0.2\n",
            "bad.toml:2: actuator.geometry: gives C_m = ",
        ),
    ] {
        let msg = err_of(text);
        assert!(msg.starts_with(want), "{text:?}: {msg}");
    }
}

/// Issue 20, U2: a `--set` error names the argument and the key — never a line of the
/// document the sets edit — says what type the key wants, refuses a number beyond an f64
/// (it was read as a string) or below its smallest (it was read as 0), and refuses a value
/// with a control character (a line break once ended the value there).
#[test]
fn set_errors_name_the_argument_and_the_key() {
    let base = Profile::default();
    let err = |set: &str| format!("{:#}", base.with_overrides(&[set.to_string()]).unwrap_err());
    for (set, want) in [
        (
            "plant.sample_rate_hz=abc",
            "--set 'plant.sample_rate_hz=abc': plant.sample_rate_hz: expected a number, got the string \"abc\"",
        ),
        (
            "plant.sample_rate_hz=1e400",
            "--set 'plant.sample_rate_hz=1e400': plant.sample_rate_hz: 1e400 is out of range",
        ),
        (
            "sim.sensor.noise_sd_mm=1e-400",
            "--set 'sim.sensor.noise_sd_mm=1e-400': sim.sensor.noise_sd_mm: 1e-400 is out of range",
        ),
        (
            "controller.estimator.theta0=[4, 2, 1e400, 3]",
            "--set 'controller.estimator.theta0=[4, 2, 1e400, 3]': controller.estimator.theta0[2]: 1e400 is out of range",
        ),
        (
            "experiment.reference=sine:0.5@0.5\nsine:1@1",
            "--set 'experiment.reference=sine:0.5@0.5\\nsine:1@1': contains a line break (U+000A)",
        ),
        (
            "experiment.reference=sine:0.5@0.5\r",
            "--set 'experiment.reference=sine:0.5@0.5\\r': contains a carriage return (U+000D)",
        ),
        (
            "name=x\u{7}",
            "--set 'name=x\\u{7}': contains a control character (U+0007)",
        ),
        (
            "actuator.r_ohn=20",
            "--set 'actuator.r_ohn=20': actuator.r_ohn: unknown key `r_ohn` in [actuator] (did you mean r_ohm?); expected one of",
        ),
        (
            "actuator=20",
            "--set 'actuator=20': actuator: is a section, not a key",
        ),
        (
            "sim.hysteresis.enabled=yes",
            "--set 'sim.hysteresis.enabled=yes': sim.hysteresis.enabled: expected true or false, got the string \"yes\"",
        ),
        (
            "plant.baud=1.5",
            "--set 'plant.baud=1.5': plant.baud: expected a whole number >= 0, got the number 1.5",
        ),
        (
            "controller.kind=pidd",
            "--set 'controller.kind=pidd': controller.kind: unknown variant `pidd`",
        ),
        (
            "actuator.r_ohm",
            "--set 'actuator.r_ohm': expected SECTION.KEY=VALUE",
        ),
    ] {
        let msg = err(set);
        assert!(msg.starts_with(want), "{set:?}: {msg}");
        assert!(!msg.contains('\n') && !msg.contains("--set:"), "{set:?}: {msg}");
    }
    // A string key takes the text as typed, numbers too (`speed=10` was a type error).
    let p = base
        .with_overrides(&["experiment.speed=10".into(), "name=42".into()])
        .unwrap();
    assert_eq!((p.experiment.speed.as_str(), p.name.as_str()), ("10", "42"));
    // Numbers as people write them.
    let p = base
        .with_overrides(&["actuator.r_ohm=.5e2".into(), "plant.baud=1e4".into()])
        .unwrap();
    assert_eq!((p.actuator.r_ohm, p.plant.baud), (50.0, 10_000));
}

/// Other keys a bound needs set with it (a check across keys would refuse it otherwise).
fn companions(key: &str, value: f64) -> Vec<String> {
    let v = |s: &str| s.to_string();
    match key {
        "plant.sample_rate_hz" if value < 100.0 => vec![v("experiment.output_filter_hz=1")],
        "experiment.output_filter_hz" if value > 100.0 => vec![v("plant.sample_rate_hz=10000")],
        "experiment.checkpoint_every_s" if value < 1.0 => vec![
            v("experiment.duration_s=100"),
            v("experiment.metric_window_s=0.5"),
        ],
        "controller.estimator.theta_min" if value > 1.0 => {
            vec![v("controller.estimator.theta0=[200, 200, 200, 200]")]
        }
        "controller.estimator.theta_max" if value < 10.0 => {
            vec![v("controller.estimator.theta0=[0.5, 0.5, 0.5, 0.5]")]
        }
        "controller.estimator.p0" if value > 5e5 => vec![v("controller.estimator.p_max=1e10")],
        "controller.estimator.p_max" if value < 1e4 => vec![v("controller.estimator.p0=1e-6")],
        "guard.v_limit" if value < 1.5 => vec![v("guard.v_warn=0.01")],
        "guard.v_warn" if value > 1.6 => vec![v("guard.v_limit=10")],
        _ => Vec::new(),
    }
}

/// Issue 20, U4: the table of keys (`docs/profiles.md`) is the code's ranges. One row per key; each default
/// is the default; each numeric range is written as the errors write it, and its bounds are
/// accepted at and just inside them and refused just outside, naming the key.
#[test]
fn the_ranges_table_is_the_code() {
    let rows = ranges_table();
    let keys = every_key();
    let mut in_table: Vec<&str> = rows.iter().map(|r| r.key.as_str()).collect();
    let mut in_code: Vec<&str> = keys.iter().map(|(k, _)| k.as_str()).collect();
    in_table.sort_unstable();
    in_code.sort_unstable();
    assert_eq!(in_table, in_code, "keys.rs: one row per key");
    let base = Profile::default();
    let mut numeric = 0;
    for row in &rows {
        let (_, default) = keys.iter().find(|(k, _)| *k == row.key).unwrap();
        // The default, as the table writes it (the optional C_m is unset).
        if let Some(shown) = row
            .default
            .strip_prefix('`')
            .and_then(|d| d.strip_suffix('`'))
        {
            let shown: toml::Value = toml::from_str::<toml::Table>(&format!("v = {shown}"))
                .unwrap_or_else(|e| panic!("{}: default {shown}: {e}", row.key))
                .remove("v")
                .unwrap();
            let same = match (&shown, default) {
                (toml::Value::Integer(a), toml::Value::Float(b)) => *a as f64 == *b,
                (toml::Value::Array(a), toml::Value::Array(b)) => {
                    a.len() == b.len()
                        && a.iter().zip(b).all(|(x, y)| {
                            x.as_float().or(x.as_integer().map(|i| i as f64)) == y.as_float()
                        })
                }
                (a, b) => a == b,
            };
            assert!(
                same,
                "{}: the table says {shown}, the code {default}",
                row.key
            );
        } else {
            // The optional keys: unset, something else takes their place.
            if row.key.starts_with("sim.second_order.") {
                assert!(base.sim.second_order.is_unset());
            } else {
                assert_eq!(row.key, "actuator.cm_m_per_c", "{}: no default", row.key);
                assert!(base.actuator.cm_m_per_c.is_none());
            }
        }
        let Some((lo, hi, span)) = bounds(&row.range) else {
            continue;
        };
        numeric += 1;
        assert_eq!(
            span,
            ppybench::config::range_text(lo, hi, ""),
            "{}: write the range as the errors do",
            row.key
        );
        let whole = matches!(default, toml::Value::Integer(_));
        let set = |v: f64| {
            let mut sets = companions(&row.key, v);
            let v = if whole {
                format!("{}", v as i64)
            } else {
                format!("{v:e}")
            };
            sets.push(format!("{}={v}", row.key));
            (sets, v)
        };
        let (step_lo, step_hi) = if whole {
            (1.0, 1.0)
        } else {
            (if lo == 0.0 { 1e-12 } else { lo * 1e-9 }, hi * 1e-9)
        };
        for v in [lo, lo + step_lo, hi - step_hi, hi] {
            let (sets, shown) = set(v);
            if let Err(e) = base.with_overrides(&sets) {
                panic!(
                    "{} = {shown} is inside its range {span} but refused: {e:#}",
                    row.key
                );
            }
        }
        for v in [lo - step_lo, hi + step_hi] {
            let (sets, shown) = set(v);
            let msg = match base.with_overrides(&sets) {
                Ok(_) => panic!("{} = {shown} is outside {span} but accepted", row.key),
                Err(e) => format!("{e:#}"),
            };
            let want = format!("{}: must be within {span}", row.key);
            assert!(msg.contains(&want), "{} = {shown}: {msg}", row.key);
        }
    }
    assert!(numeric >= 50, "only {numeric} numeric rows");
}

/// Issue 20, U6: the θ table of `docs/profiles.md` is `model::THETA_RANGES`.
#[test]
fn the_theta_table_is_the_code() {
    let text = include_str!("../../docs/profiles.md");
    let theta = text.split("\n## θ files").nth(1).expect("a θ section");
    let rows: Vec<(String, String, String)> = theta
        .lines()
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let c: Vec<&str> = l.trim_matches('|').split(" | ").map(str::trim).collect();
            (
                c[0].trim_matches('`').into(),
                c[1].into(),
                c[2].trim_matches('`').into(),
            )
        })
        .collect();
    assert_eq!(rows.len(), 4, "{rows:?}");
    for ((name, unit, range), (code_name, lo, hi, code_unit)) in
        rows.iter().zip(ppybench::model::THETA_RANGES)
    {
        assert_eq!((name.as_str(), unit.as_str()), (code_name, code_unit));
        assert_eq!(range, &ppybench::config::range_text(lo, hi, ""), "{name}");
    }
}

/// The line `# … expect: TEXT` that heads a corpus file: TEXT.
fn expected(path: &std::path::Path, text: &str) -> String {
    let first = text.lines().next().unwrap_or("");
    match first.split_once("expect: ") {
        Some((_, want)) if first.starts_with('#') => want.to_string(),
        _ => panic!("{}: no '# … expect: …' first line", path.display()),
    }
}

fn corpus(dir: &str) -> Vec<std::path::PathBuf> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/corpus")
        .join(dir);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

/// Issue 20: the audit's inputs (`tests/corpus/`) are refused with the errors their first line
/// names: the bad profiles (U1, U4), the `--set` values (U2, U4) and the θ files (U6).
#[test]
fn the_audit_corpus_is_refused_as_expected() {
    let profiles = corpus("profiles");
    assert!(profiles.len() >= 20, "{profiles:?}");
    for path in &profiles {
        let text = std::fs::read_to_string(path).unwrap();
        let want = expected(path, &text);
        let name = path.display().to_string();
        match Profile::load(&name) {
            Ok(_) => panic!("{name}: accepted; expected {want}"),
            Err(e) => {
                let msg = format!("{e:#}");
                assert!(msg.starts_with(&name), "{msg}");
                assert!(msg.contains(&want), "{name}: {msg}\nlacks: {want}");
            }
        }
    }
    for path in corpus("theta") {
        let text = std::fs::read_to_string(&path).unwrap();
        let want = expected(&path, &text);
        let name = path.display().to_string();
        match ppybench::control::identify::read_theta_file(&path) {
            Ok(theta) => panic!("{name}: accepted as {theta:?}; expected {want}"),
            Err(e) => {
                let msg = format!("{e:#}");
                assert!(msg.starts_with(&name), "{msg}");
                assert!(msg.contains(&want), "{name}: {msg}\nlacks: {want}");
            }
        }
    }
    let sets_file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus/sets.toml");
    let sets: toml::Table = toml::from_str(&std::fs::read_to_string(sets_file).unwrap()).unwrap();
    let cases = sets["case"].as_array().unwrap();
    assert!(cases.len() >= 10);
    for case in cases {
        let set = case["set"].as_str().unwrap();
        let want = case["expect"].as_str().unwrap();
        match Profile::default().with_overrides(&[set.to_string()]) {
            Ok(_) => panic!("--set {set:?}: accepted; expected {want}"),
            Err(e) => {
                let msg = format!("{e:#}");
                assert!(msg.starts_with("--set '"), "{msg}");
                assert!(msg.contains(want), "--set {set:?}: {msg}\nlacks: {want}");
            }
        }
    }
}

/// Issue 17: the key table of `docs/profiles.md` is the one `profile show` prints from
/// (`keys::keys_markdown`). `PPYBENCH_BLESS=1` rewrites the block after a change to keys.rs.
#[test]
fn docs_profiles_md_is_the_key_table() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/profiles.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let (begin, end) = ("<!-- keys:begin", "<!-- keys:end -->");
    let a = text.find(begin).expect("a keys:begin marker");
    let a = a + text[a..].find('\n').unwrap() + 1;
    let b = text.find(end).expect("a keys:end marker");
    let want = ppybench::experiment::keys::keys_markdown();
    if text[a..b] != want {
        if std::env::var_os("PPYBENCH_BLESS").is_some() {
            std::fs::write(&path, format!("{}{want}{}", &text[..a], &text[b..])).unwrap();
        } else {
            panic!(
                "docs/profiles.md differs from the key table; rerun with PPYBENCH_BLESS=1 to \
                 rewrite it. The table is:\n{want}"
            );
        }
    }
}

/// Issue 17: `profile show` prints a valid profile that reads back to the resolved one, with
/// every key's unit, default and range; `--set` applies as in a run.
#[test]
fn profile_show_reads_back_with_every_key_annotated() {
    let dir = common::Scratch::new("profile-show");
    for (name, sets) in [
        ("batch-one", vec![]),
        (
            "typical",
            vec!["actuator.d_m2_per_s=1e-10", "plant.realtime=true"],
        ),
        ("non-pe", vec!["actuator.cm_m_per_c=0.05"]),
    ] {
        let mut cmd = common::ppybench();
        cmd.args(["profile", "show", name]);
        for s in &sets {
            cmd.args(["--set", s]);
        }
        let text = common::stdout(&common::run_ok(&mut cmd));
        let file = dir.path(&format!("{name}.toml"));
        std::fs::write(&file, &text).unwrap();
        let back = Profile::load(file.to_str().unwrap()).unwrap();
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let want = Profile::load(name).unwrap().with_overrides(&sets).unwrap();
        assert_eq!(back, want, "{text}");
        for (key, _) in every_key() {
            let leaf = key.rsplit('.').next().unwrap();
            let info = ppybench::experiment::keys::key_info(&key).unwrap();
            // The key's line (commented out when unset) in its section, right below its unit,
            // default and range.
            let (section, _) = key.rsplit_once('.').unwrap_or(("", ""));
            let mut here = "";
            let at = text
                .lines()
                .position(|l| {
                    if let Some(h) = l.strip_prefix('[') {
                        here = h.trim_end_matches(']');
                    }
                    here == section
                        && l.trim_start_matches("# ")
                            .starts_with(&format!("{leaf} = "))
                })
                .unwrap_or_else(|| panic!("{key} missing from\n{text}"));
            let notes: String = text.lines().take(at).collect::<Vec<_>>().join("\n");
            let facts = notes.rsplit('\n').find(|l| l.contains("· range ")).unwrap();
            assert!(facts.contains("default "), "{key}: {facts}");
            let range = info.range.replace('`', "");
            assert!(facts.ends_with(&format!("range {range}")), "{key}: {facts}");
            if info.unit != "—" {
                assert!(
                    facts.starts_with(&format!("# unit {}", info.unit)),
                    "{key}: {facts}"
                );
            }
        }
        assert!(
            text.contains("d_m2_per_s = ") && !text.contains("0.0000"),
            "{text}"
        );
    }
    // The default shown is the default, whatever the profile's value.
    let out = common::run_ok(common::ppybench().args([
        "profile",
        "show",
        "--set",
        "controller.estimator.beta=0.2",
    ]));
    let text = common::stdout(&out);
    let beta = text.find("\nbeta = 0.2\n").expect("beta = 0.2");
    assert!(
        text[..beta].ends_with("default 0.05 · range 1e-6 … 10"),
        "{text}"
    );
}

/// Issue 17: `profile check` validates without running: exit 0 for a good profile, 2 naming
/// the file, line and field (or the `--set` argument) for a bad one.
#[test]
fn profile_check_names_the_file_line_and_field() {
    let dir = common::Scratch::new("profile-check");
    let good = dir.path("good.toml");
    std::fs::write(&good, "name = \"mine\"\n[actuator]\nr_ohm = 20.0\n").unwrap();
    let out = common::run_ok(common::ppybench().args(["profile", "check"]).arg(&good));
    assert!(
        common::stdout(&out).contains("ok (profile 'mine'"),
        "{out:?}"
    );
    let bad = dir.path("bad.toml");
    std::fs::write(&bad, "name = \"mine\"\n\n[guard]\nv_limit = 20.0\n").unwrap();
    let out = common::ppybench()
        .args(["profile", "check"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let msg = common::stderr(&out);
    let want = format!(
        "{}:4: guard.v_limit: must be within 0.01 … 10 V",
        bad.display()
    );
    assert!(msg.contains(&want), "{msg}");
    let out = common::ppybench()
        .args(["profile", "check"])
        .arg(&good)
        .args(["--set", "plant.sample_rate_hz=abc"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        common::stderr(&out).contains("--set 'plant.sample_rate_hz=abc': plant.sample_rate_hz:"),
        "{out:?}"
    );
    // A fixed-mf profile whose θ file is missing is refused before any run.
    std::fs::write(
        &bad,
        "[controller]\nkind = \"fixed-mf\"\n[controller.fixed_mf]\ntheta_file = \"no-such.toml\"\n",
    )
    .unwrap();
    let out = common::ppybench()
        .args(["profile", "check"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(common::stderr(&out).contains("no-such.toml"), "{out:?}");
}

/// Issue 17: `--set` means the same in `model`, `identify` and `openloop` as in a run, and its
/// errors name the argument; `openloop`'s default profile is the main command's.
#[test]
fn model_identify_and_openloop_take_set() {
    let json = |sets: &[&str]| -> serde_json::Value {
        let mut cmd = common::ppybench();
        cmd.args(["model", "--json"]);
        for s in sets {
            cmd.args(["--set", s]);
        }
        serde_json::from_slice(&common::run_ok(&mut cmd).stdout).unwrap()
    };
    let base = json(&[]);
    let other = json(&["actuator.d_m2_per_s=1e-10"]);
    assert_ne!(base["poles"], other["poles"]);
    let out = common::ppybench()
        .args(["model", "--set", "actuator.d_m2_per_s=1"])
        .output()
        .unwrap();
    let msg = common::stderr(&out);
    assert!(!out.status.success());
    assert!(
        msg.contains("--set 'actuator.d_m2_per_s=1': actuator.d_m2_per_s: must be within"),
        "{msg}"
    );
    let dir = common::Scratch::new("set-everywhere");
    let csv = dir.path("open.csv");
    common::run_ok(
        common::ppybench()
            .args(["openloop", "--input", "step:0.1", "--duration", "50ms"])
            .args(["--set", "plant.sample_rate_hz=500", "--csv"])
            .arg(&csv),
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.contains("# profile: batch-one\n"), "{text}");
    assert!(text.contains("# sample_rate_hz: 500\n"), "{text}");
    let theta = dir.path("theta.toml");
    let out = common::ppybench()
        .args([
            "identify",
            "--duration",
            "10s",
            "--set",
            "controller.identify.input=\"sine:0.2@0.5\"",
        ])
        .arg("--out")
        .arg(&theta)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let out = common::stdout(&out);
    assert!(out.contains("input sine:0.2@0.5 V"), "{out}");
}

/// A mistyped profile or key gets the name it most likely meant; the short form of a key
/// (`estimator.beta`, as replay takes it) is pointed to its full path.
#[test]
fn mistyped_profiles_and_keys_say_what_was_meant() {
    for (args, want) in [
        (
            &["--profile", "batch-1"][..],
            "no profile 'batch-1' (did you mean batch-one or batch-two?)",
        ),
        (
            &["--profile", "nonpe"][..],
            "no profile 'nonpe' (did you mean non-pe?)",
        ),
        (
            &["--set", "estimator.beta=0.2"][..],
            "(did you mean controller.estimator.beta?)",
        ),
        (
            &["--set", "controller.estimator.beat=0.2"][..],
            "unknown key `beat` in [controller.estimator] (did you mean beta?)",
        ),
    ] {
        let out = common::ppybench()
            .args(["--batch", "--no-log", "--duration", "1s"])
            .args(args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        common::assert_has(&common::stderr(&out), want);
    }
}

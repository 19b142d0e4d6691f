//! Property tests (issue 20): whatever a user types — a profile, a `--set`, a signal SPEC, a
//! duration — is read or refused without a panic, and a refusal says where (a line, a field, the
//! `--set`); whatever the profile ranges (`docs/profiles.md`) accept gives finite models,
//! a simulated trilayer that builds and a run that ends with finite figures.
//!
//! Also the log reader on mutated logs (`properties/log.rs`, its memory counted by
//! `properties/alloc.rs`) and protocol v1 on arbitrary bytes: the stream decoder, the device
//! core, the host driver and the corpus the C core is fed (`properties/serial.rs`).
//!
//! Cases per property: `PROPTEST_CASES` if set (for a long campaign, `scripts/fuzz-campaign`),
//! a modest default otherwise so that the suite stays fast.

mod alloc;
use crate::common;

mod log;

mod serial;

#[global_allocator]
static COUNTING: alloc::Counting = alloc::Counting;

use std::path::PathBuf;

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

use common::{bounds, every_key, ranges_table, Scratch};
use ppybench::experiment::log::Backpressure;
use ppybench::experiment::runner::StopFlag;
use ppybench::experiment::setup::{self, LogChoice};
use ppybench::experiment::Profile;
use ppybench::model::report::ModelReport;
use ppybench::model::THETA_RANGES;
use ppybench::signal::Signal;
use ppybench::units::parse_duration;

/// `PROPTEST_CASES` cases, or `default` (no failure files are written into the tree).
fn config(default: u32) -> Config {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(default);
    Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    }
}

/// `test` on `cases.cases` cases of `strategy` (a runner of its own: a `TestRunner` counts
/// its cases over every `run`, so a second `run` on one runner would run none), failing the
/// test with the (shrunk) case. With `PPY_FUZZ_REPORT` set it prints `fuzz-report: LABEL
/// cases=N secs=S failed=F` (for `scripts/fuzz-campaign`).
fn run<S: Strategy>(
    cases: Config,
    label: &str,
    strategy: &S,
    test: impl Fn(S::Value) -> Result<(), TestCaseError>,
) {
    let mut runner = TestRunner::new(cases);
    let cases = std::sync::atomic::AtomicU64::new(0);
    let began = std::time::Instant::now();
    let result = runner.run(strategy, |v| {
        cases.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        test(v)
    });
    if std::env::var_os("PPY_FUZZ_REPORT").is_some() {
        eprintln!(
            "fuzz-report: {label} cases={} secs={:.3} failed={}",
            cases.into_inner(),
            began.elapsed().as_secs_f64(),
            result.is_err() as u8
        );
    }
    if let Err(e) = result {
        panic!("{label}: {e}");
    }
}

/// Every dotted key and section of a profile (`sim`, `sim.drying`, `sim.drying.d_ratio`).
fn known_paths() -> Vec<String> {
    let mut paths: Vec<String> = Vec::new();
    for (key, _) in every_key() {
        let parts: Vec<&str> = key.split('.').collect();
        for n in 1..=parts.len() {
            let p = parts[..n].join(".");
            if !paths.contains(&p) {
                paths.push(p);
            }
        }
    }
    paths
}

/// An error of `Profile::from_toml(_, "prop.toml")` names a line, or a field of the profile.
fn names_a_line_or_field(msg: &str, paths: &[String]) -> bool {
    let Some(rest) = msg.strip_prefix("prop.toml") else {
        return false;
    };
    if let Some(after) = rest.strip_prefix(':') {
        if after.starts_with(|c: char| c.is_ascii_digit()) {
            return true;
        }
    }
    let Some(rest) = rest.strip_prefix(": ") else {
        return false;
    };
    let field = rest.split(':').next().unwrap_or("");
    let field = field.split('[').next().unwrap_or("");
    paths.iter().any(|p| p == field)
}

/// Numbers as profiles and `--set` write them: ordinary, extreme, special, malformed.
fn number_text() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|x| format!("{x:e}")),
        any::<f64>().prop_map(|x| format!("{x}")),
        any::<i64>().prop_map(|i| i.to_string()),
        (-400i32..400).prop_map(|e| format!("1e{e}")),
        (0.0f64..20.0).prop_map(|x| format!("{x}")),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just(".5".to_string()),
        Just("1_000".to_string()),
        "[-+.eE0-9_]{1,8}",
    ]
}

/// Values of any TOML type, and some that are not TOML at all.
fn value_text() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => number_text(),
        1 => "\"[ -~]{0,16}\"",
        1 => "[a-z:@+.0-9-]{0,16}",
        1 => prop_oneof![Just("true".to_string()), Just("false".to_string())],
        1 => prop::collection::vec(number_text(), 0..6).prop_map(|v| format!("[{}]", v.join(", "))),
        1 => "\\{ ?[a-z_]{1,8} = [0-9.e-]{1,8} ?\\}",
        1 => "[ -~]{0,12}",
    ]
}

fn section_names() -> Vec<String> {
    let keys: Vec<String> = every_key().into_iter().map(|(k, _)| k).collect();
    let mut sections: Vec<String> = Vec::new();
    for k in &keys {
        if let Some((s, _)) = k.rsplit_once('.') {
            if !sections.contains(&s.to_string()) {
                sections.push(s.to_string());
            }
        }
    }
    sections
}

/// Text that looks like a profile: headers, `key = value` lines (known keys, their last
/// part, or made up), comments, junk; joined by LF or CRLF.
fn profile_text() -> impl Strategy<Value = String> {
    let keys: Vec<String> = every_key().into_iter().map(|(k, _)| k).collect();
    let leaves: Vec<String> = keys
        .iter()
        .map(|k| k.rsplit('.').next().unwrap().to_string())
        .collect();
    let key = prop_oneof![
        prop::sample::select(keys),
        prop::sample::select(leaves),
        "[a-z_]{1,10}",
    ];
    let header = prop_oneof![prop::sample::select(section_names()), "[a-z_.]{1,12}"];
    let line = prop_oneof![
        2 => header.prop_map(|h| format!("[{h}]")),
        6 => (key, value_text()).prop_map(|(k, v)| format!("{k} = {v}")),
        1 => "# [ -~]{0,20}",
        1 => "[ -~\t]{0,24}",
        1 => Just(String::new()),
    ];
    (prop::collection::vec(line, 0..14), any::<bool>())
        .prop_map(|(lines, crlf)| lines.join(if crlf { "\r\n" } else { "\n" }))
}

/// Profile text parses or is refused naming a line or a field; never a panic.
#[test]
fn profile_text_is_read_or_refused_by_line_or_field() {
    let paths = known_paths();
    let cases = config(256);
    run(
        cases.clone(),
        "profile: profile-like text",
        &profile_text(),
        |text| {
            if let Err(e) = Profile::from_toml(&text, "prop.toml") {
                let msg = format!("{e:#}");
                prop_assert!(names_a_line_or_field(&msg, &paths), "{text:?}\n→ {msg}");
            }
            Ok(())
        },
    );
    // Arbitrary text, too.
    run(
        cases.clone(),
        "profile: arbitrary text",
        &any::<String>(),
        |text| {
            if let Err(e) = Profile::from_toml(&text, "prop.toml") {
                let msg = format!("{e:#}");
                prop_assert!(names_a_line_or_field(&msg, &paths), "{text:?}\n→ {msg}");
            }
            Ok(())
        },
    );
}

/// A valid profile with one value replaced (every key sits on its own line of the resolved
/// profile): accepted — and then its model is finite — or refused naming a line.
#[test]
fn mutated_valid_profiles_are_accepted_finite_or_refused_by_line() {
    let texts: Vec<String> = ppybench::experiment::profile::BUILTIN
        .iter()
        .map(|(name, _)| Profile::load(name).unwrap().resolved_toml())
        .collect();
    let strategy = (
        prop::sample::select(texts.clone()),
        any::<prop::sample::Index>(),
        value_text(),
    );
    run(
        config(256),
        "profile: one value of a valid profile replaced",
        &strategy,
        |(text, which, value)| {
            let lines: Vec<&str> = text.lines().collect();
            let settable: Vec<usize> = (0..lines.len())
                .filter(|&i| lines[i].contains(" = "))
                .collect();
            let at = settable[which.index(settable.len())];
            let key = lines[at].split(" = ").next().unwrap();
            let mut mutated: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
            mutated[at] = format!("{key} = {value}");
            let mutated = mutated.join("\n");
            match Profile::from_toml(&mutated, "prop.toml") {
                Ok(p) => {
                    let report = ModelReport::new(p.actuator());
                    let json = report.json().to_string();
                    prop_assert!(!json.contains("null"), "{key} = {value}: {json}");
                }
                Err(e) => {
                    let msg = format!("{e:#}");
                    let line = msg
                        .strip_prefix("prop.toml:")
                        .and_then(|r| r.split(':').next())
                        .and_then(|n| n.parse::<usize>().ok());
                    prop_assert!(line.is_some(), "{key} = {value}: {msg}");
                    prop_assert!(!msg.contains('\n'), "{key} = {value}: {msg}");
                }
            }
            Ok(())
        },
    );
    // Every key of a built-in profile given a string with a line break: one line of error.
    let text = &texts[0];
    let lines: Vec<&str> = text.lines().collect();
    for (at, line) in lines.iter().enumerate().filter(|(_, l)| l.contains(" = ")) {
        let key = line.split(" = ").next().unwrap();
        let mut mutated: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
        mutated[at] = format!(r#"{key} = "a\nb""#);
        if let Err(e) = Profile::from_toml(&mutated.join("\n"), "prop.toml") {
            let msg = format!("{e:#}");
            assert!(!msg.contains('\n'), "{key}: {msg}");
        }
    }
}

/// `--set` arguments: arbitrary text, and known keys with any value. Never a panic; an error
/// names the `--set` (on one line, no line of the generated document), and a known key's
/// error names a key.
#[test]
fn set_arguments_are_applied_or_refused_naming_the_set() {
    let base = Profile::default();
    let paths = known_paths();
    let check = |set: &str| -> Result<(), TestCaseError> {
        if let Err(e) = base.with_overrides(&[set.to_string()]) {
            let msg = format!("{e:#}");
            prop_assert!(msg.starts_with("--set '"), "{set:?}: {msg}");
            prop_assert!(
                !msg.contains('\n') && !msg.contains("--set:"),
                "{set:?}: {msg}"
            );
            if let Some((key, _)) = set.split_once('=') {
                if paths.iter().any(|p| p == key) {
                    prop_assert!(
                        paths.iter().any(|p| msg.contains(&format!(" {p}"))),
                        "{set:?}: {msg}"
                    );
                }
            }
        }
        Ok(())
    };
    let cases = config(256);
    run(
        cases.clone(),
        "--set: arbitrary text",
        &any::<String>(),
        |set| check(&set),
    );
    let keys: Vec<String> = every_key().into_iter().map(|(k, _)| k).collect();
    // Every key with a string whose escapes are control characters: the parser's message
    // quotes the value (found at random once: `logging.compression="\n"`).
    for key in &keys {
        for value in [r#""\n""#, r#""a\tb""#, r#""\u001b[2J""#] {
            if let Err(e) = check(&format!("{key}={value}")) {
                panic!("{e}");
            }
        }
    }
    let structured = (
        prop::sample::select(keys),
        prop_oneof![4 => value_text(), 1 => any::<String>()],
    )
        .prop_map(|(k, v)| format!("{k}={v}"));
    run(
        cases.clone(),
        "--set: known keys, any value",
        &structured,
        |set| check(&set),
    );
}

fn spec_text() -> impl Strategy<Value = String> {
    let term = prop_oneof![
        number_text().prop_map(|a| format!("step:{a}")),
        (number_text(), number_text()).prop_map(|(a, f)| format!("sine:{a}@{f}")),
        "[a-z]{0,5}:[ -~]{0,8}",
    ];
    (prop::collection::vec(term, 1..5), "[ +]{0,2}").prop_map(|(t, sep)| {
        let sep = if sep.contains('+') { sep } else { "+".into() };
        t.join(&sep)
    })
}

/// A signal SPEC parses or is refused, never a panic; what parses reads back from its text
/// unchanged.
#[test]
fn signal_specs_round_trip_through_their_text() {
    let round_trip = |spec: &str| -> Result<(), TestCaseError> {
        if let Ok(signal) = spec.parse::<Signal>() {
            let text = signal.to_string();
            let again: Signal = text
                .parse()
                .map_err(|e| TestCaseError::fail(format!("{spec:?} → {text:?}: {e}")))?;
            prop_assert_eq!(&again, &signal, "{:?} → {:?}", spec, text);
        }
        Ok(())
    };
    let cases = config(256);
    run(cases.clone(), "signal: SPEC-like text", &spec_text(), |s| {
        round_trip(&s)
    });
    run(
        cases.clone(),
        "signal: arbitrary text",
        &any::<String>(),
        |s| round_trip(&s),
    );
}

/// A duration parses to a finite number of seconds > 0 — the number times its unit — or is
/// refused; never a panic.
#[test]
fn durations_are_finite_positive_seconds_or_refused() {
    let cases = config(256);
    run(
        cases.clone(),
        "duration: arbitrary text",
        &any::<String>(),
        |text| {
            if let Ok(s) = parse_duration(&text) {
                prop_assert!(s.is_finite() && s > 0.0, "{text:?} → {s}");
            }
            Ok(())
        },
    );
    let unit = prop::sample::select(vec![
        ("", 1.0),
        ("s", 1.0),
        ("ms", 1e-3),
        ("m", 60.0),
        ("h", 3600.0),
    ]);
    run(
        cases.clone(),
        "duration: numbers and units",
        &(number_text(), unit),
        |(n, (u, scale))| {
            let text = format!("{n}{u}");
            let want = n.trim().parse::<f64>().ok().map(|x| x * scale);
            match parse_duration(&text) {
                Ok(s) => {
                    prop_assert!(s.is_finite() && s > 0.0, "{text:?} → {s}");
                    prop_assert_eq!(Some(s), want, "{}", text);
                }
                Err(_) => prop_assert!(
                    !want.is_some_and(|w| w.is_finite() && w > 0.0),
                    "{text:?} refused"
                ),
            }
            Ok(())
        },
    );
}

/// A value drawn from a numeric row of `docs/profiles.md`: log-uniform over a range
/// that spans decades, uniform otherwise; the ends now and then.
fn within(lo: f64, hi: f64, u: f64, end: u8) -> f64 {
    match end {
        0 => lo,
        1 => hi,
        _ if lo > 0.0 && hi / lo > 100.0 => (lo.ln() + u * (hi.ln() - lo.ln())).exp().clamp(lo, hi),
        _ => (lo + u * (hi - lo)).clamp(lo, hi),
    }
}

/// The numeric rows of the ranges table: key, lo, hi.
fn numeric_rows() -> Vec<(String, f64, f64)> {
    ranges_table()
        .iter()
        .filter_map(|r| bounds(&r.range).map(|(lo, hi, _)| (r.key.clone(), lo, hi)))
        .collect()
}

/// A profile with the keys of `prefixes` drawn from their ranges, the others at their
/// defaults, as `--set` arguments.
fn drawn_sets(rows: &[(String, f64, f64)], prefixes: &[&str], draws: &[(f64, u8)]) -> Vec<String> {
    let whole: Vec<String> = ranges_table()
        .into_iter()
        .filter(|r| r.range.contains("whole number"))
        .map(|r| r.key)
        .collect();
    rows.iter()
        .zip(draws)
        .filter(|((key, _, _), _)| prefixes.iter().any(|p| key.starts_with(p)))
        .map(|((key, lo, hi), (u, end))| {
            let v = within(*lo, *hi, *u, *end % 8);
            if whole.contains(key) {
                format!("{key}={}", v.round())
            } else {
                format!("{key}={v:e}")
            }
        })
        .collect()
}

fn draws(n: usize) -> impl Strategy<Value = Vec<(f64, u8)>> {
    prop::collection::vec((0.0f64..=1.0, any::<u8>()), n)
}

/// Issue 20, U4: any actuator within the ranges — Table I's keys, C_m given or from the
/// geometry, the drying, the sample rate — gives a finite `ppybench model` whose model (24)
/// lies within the θ ranges, and a simulated trilayer that builds; the only refusal left is
/// a geometry whose C_m is out of range, by name.
#[test]
fn actuators_within_the_ranges_give_finite_models_and_a_plant() {
    let rows = numeric_rows();
    let strategy = (draws(rows.len()), any::<bool>());
    run(
        config(64),
        "actuator within the ranges: model and plant",
        &strategy,
        |(draws, cm_given)| {
            let mut sets = drawn_sets(
                &rows,
                &["actuator.", "sim.", "plant.sample_rate_hz"],
                &draws,
            );
            if !cm_given {
                sets.retain(|s| !s.starts_with("actuator.cm_m_per_c="));
            }
            sets.push("experiment.output_filter_hz=2".into());
            let p = match Profile::default().with_overrides(&sets) {
                Ok(p) => p,
                Err(e) => {
                    let msg = format!("{e:#}");
                    prop_assert!(
                        msg.contains("actuator.geometry: gives C_m"),
                        "{sets:?}: {msg}"
                    );
                    return Ok(());
                }
            };
            let report = ModelReport::new(p.actuator());
            let json = report.json().to_string();
            let text = report.text();
            prop_assert!(!json.contains("null"), "{sets:?}: {json}");
            prop_assert!(
                !text.contains("inf") && !text.contains("NaN"),
                "{sets:?}: {text}"
            );
            let theta = report.reduced_mm.theta();
            for ((name, lo, hi, _), v) in THETA_RANGES.iter().zip(theta) {
                prop_assert!(
                    v >= lo * 10.0 && v <= hi / 10.0,
                    "{sets:?}: {name} = {v:e} within ten of the θ range's ends"
                );
            }
            if let Err(e) = setup::sim_plant(&p, 1, false) {
                return Err(TestCaseError::fail(format!("{sets:?}: {e:#}")));
            }
            Ok(())
        },
    );
}

/// What a run logged: (t, y_m, y) of every sample.
struct Samples(Vec<(f64, f64, f64)>);

impl ppybench::experiment::runner::Observer for Samples {
    fn sample(
        &mut self,
        rec: &ppybench::experiment::log::Record,
        _live: &dyn Fn() -> ppybench::experiment::runner::Live,
    ) {
        self.0.push((rec.t_s, rec.ym_mm, rec.y_mm));
    }
}

/// Issue 20, U4: a whole profile drawn from the ranges — every numeric key, each controller —
/// starts and runs to its end (a short run) with finite figures: no internal error at the
/// start, no NaN in the table.
#[test]
fn profiles_within_the_ranges_run_to_a_finite_end() {
    let rows = numeric_rows();
    let dir = Scratch::new("properties-run");
    let strategy = (
        draws(rows.len()),
        prop::sample::select(vec!["adaptive", "pid", "fixed-mf"]),
        0.2f64..1.0,
        any::<bool>(),
    );
    let case = std::sync::atomic::AtomicUsize::new(0);
    run(
        config(24),
        "profile within the ranges: a short run",
        &strategy,
        |(draws, kind, duration, trace)| {
            let case = case.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let mut sets = drawn_sets(&rows, &[""], &draws);
            // The checks across keys, then a short run with its own metrics spacing.
            let value = |key: &str| -> f64 {
                let s = sets
                    .iter()
                    .find(|s| s.starts_with(&format!("{key}=")))
                    .unwrap();
                s.split_once('=').unwrap().1.parse().unwrap()
            };
            let (v_limit, v_warn) = (value("guard.v_limit"), value("guard.v_warn"));
            let (lo, hi) = (
                value("controller.estimator.theta_min"),
                value("controller.estimator.theta_max"),
            );
            let fs = value("plant.sample_rate_hz");
            let lo = lo.min(hi / 2.0);
            let t0 = (lo * hi).sqrt();
            let (p0, p_max, trace_max) = (
                value("controller.estimator.p0"),
                value("controller.estimator.p_max"),
                value("controller.estimator.trace_max"),
            );
            let fixed = [
                format!("guard.v_warn={:e}", v_warn.min(v_limit)),
                format!("controller.estimator.theta_min={lo:e}"),
                format!("controller.estimator.theta0=[{t0:e}, {t0:e}, {t0:e}, {t0:e}]"),
                format!("controller.estimator.trace_max={:e}", trace_max.max(4e-6)),
                format!(
                    "controller.estimator.p0={:e}",
                    if trace {
                        p0.min(trace_max.max(4e-6) / 4.0)
                    } else {
                        p0.min(p_max)
                    }
                ),
                format!(
                    "controller.estimator.bound={}",
                    if trace { "trace" } else { "stabilized" }
                ),
                format!(
                    "experiment.output_filter_hz={:e}",
                    value("experiment.output_filter_hz").min(fs / 4.0)
                ),
                format!(
                    "experiment.reference=sine:0.5@{:e}+step:0.1",
                    (fs / 4.0).min(0.5)
                ),
                format!("experiment.duration_s={duration:e}"),
                format!(
                    "experiment.metric_window_s={:e}",
                    (duration / 2.0).max(1.0 / fs)
                ),
                format!(
                    "experiment.checkpoint_every_s={:e}",
                    (duration / 2.0).max(1.0 / fs)
                ),
                "experiment.speed=max".to_string(),
                "logging.enabled=false".to_string(),
                format!("controller.kind={kind}"),
                "controller.identify.duration_s=1".to_string(),
            ];
            sets.extend(fixed);
            let p = match Profile::default().with_overrides(&sets) {
                Ok(p) => p,
                Err(e) => {
                    let msg = format!("{e:#}");
                    prop_assert!(
                        msg.contains("actuator.geometry: gives C_m"),
                        "{sets:?}: {msg}"
                    );
                    return Ok(());
                }
            };
            let mut p = p;
            if kind == "fixed-mf" {
                // A θ file of the actuator's own model (24), as `identify` would write.
                let theta = ModelReport::new(p.actuator()).reduced_mm.theta();
                let path: PathBuf = dir.path(&format!("theta{case}.toml"));
                let [a1, a2, b1, b2] = theta;
                std::fs::write(
                    &path,
                    format!("a1 = {a1:?}\na2 = {a2:?}\nb1 = {b1:?}\nb2 = {b2:?}\n"),
                )
                .unwrap();
                p.controller.fixed_mf.theta_file = path.display().to_string();
            }
            let stop = StopFlag::default();
            let runner = setup::prepare(&p, &LogChoice::Off, Backpressure::Block, &stop)
                .map_err(|e| TestCaseError::fail(format!("{sets:?}: start: {e:#}")))?;
            let mut seen = Samples(Vec::new());
            let summary = setup::run(&p, runner, &stop, &mut seen)
                .map_err(|e| TestCaseError::fail(format!("{sets:?}: run: {e:#}")))?;
            let reason = summary.stop_reason.to_string();
            prop_assert!(
                summary.completed() || reason.starts_with("safe stop"),
                "{sets:?}: {reason}"
            );
            prop_assert!(summary.v_max.is_finite(), "{sets:?}: {summary:?}");
            prop_assert!(
                seen.0
                    .iter()
                    .all(|(_, ym, y)| ym.is_finite() && y.is_finite()),
                "{sets:?}: a non-finite output"
            );
            let window = p.experiment.metric_window_s;
            for c in &summary.checkpoints {
                prop_assert!(
                    c.v_max.is_finite() && c.v_rms.is_finite(),
                    "{sets:?}: {c:?}"
                );
                // e_a and e_m divide by y_m over the window: over a window where the desired
                // output is 0 at the log's precision (a very slow G_m, a short run) they are
                // inf or NaN, as documented in experiment::metrics.
                // The window's samples as the metrics count them: k = round(t/h) within
                // [round(t0/h), round(t0/h) + round(T/h)).
                let h = 1.0 / p.plant.sample_rate_hz;
                let k0 = (c.t_h * 3600.0 / h).round();
                let n = (window / h).round().max(1.0);
                let ym: f64 = seen
                    .0
                    .iter()
                    .filter(|(t, _, _)| (k0..k0 + n).contains(&(t / h).round()))
                    .map(|(_, ym, _)| ym.abs())
                    .sum();
                if ym > 0.0 {
                    prop_assert!(c.e_a.is_finite() && c.e_m.is_finite(), "{sets:?}: {c:?}");
                }
            }
            Ok(())
        },
    );
}

//! The sweep's `--fail-if` language: an aggregate over the points compared with a threshold,
//! or `any(saturated)` / `any(stopped)`.

use anyhow::Result;

use super::grid::{Grid, PointResult};
use super::stats::{by_checkpoint, percentile, sorted_numbers};
use crate::experiment::summary::{parse_threshold, CheckpointRow, Op};

pub const SWEEP_FAIL_IF_FORMS: &str = "AGG(QUANTITY) OP NUMBER, AGG one of median, max, min, \
pNN (the NN-th percentile, 0..100, e.g. p90), QUANTITY one of e_a, e_m, v_max, v_rms, OP one of \
> >= < <=, NUMBER a fraction or, for e_a and e_m, a percentage (p90(e_a)>0.05 or p90(e_a)>5%); \
or any(saturated), any(stopped)";

/// A sweep's `--fail-if`: an aggregate over the points of a controller at a checkpoint,
/// compared with a threshold (holding if it holds at any checkpoint of any controller), or
/// `any(saturated)` / `any(stopped)` over all points.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepFailIf {
    text: String,
    test: Test,
}

#[derive(Debug, Clone, PartialEq)]
enum Test {
    Spread {
        /// The percentile, 0..=1 (median 0.5, max 1, min 0).
        p: f64,
        quantity: Qty,
        op: Op,
        threshold: f64,
    },
    AnySaturated,
    AnyStopped,
}

/// A checkpoint quantity of a sweep's `--fail-if`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Qty {
    Ea,
    Em,
    VMax,
    VRms,
}

impl Qty {
    fn of(self, r: &CheckpointRow) -> f64 {
        match self {
            Qty::Ea => r.e_a,
            Qty::Em => r.e_m,
            Qty::VMax => r.v_max,
            Qty::VRms => r.v_rms,
        }
    }
}

impl std::str::FromStr for SweepFailIf {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> Result<SweepFailIf> {
        let compact: String = text.chars().filter(|c| !c.is_whitespace()).collect();
        let bad = |why: String| anyhow::anyhow!("{why}; expected {SWEEP_FAIL_IF_FORMS}");
        let test = match compact.as_str() {
            "any(saturated)" => Test::AnySaturated,
            "any(stopped)" => Test::AnyStopped,
            _ => {
                let Some((lhs, op, rhs)) = Op::split(&compact) else {
                    return Err(bad(format!("'{text}': {}", Op::why_none(&compact))));
                };
                let Some((agg, name)) = lhs.strip_suffix(')').and_then(|l| l.split_once('('))
                else {
                    return Err(bad(format!(
                        "'{lhs}' is not an aggregate over the points (such as p90(e_a))"
                    )));
                };
                let p = match agg {
                    "median" => 0.5,
                    "max" => 1.0,
                    "min" => 0.0,
                    _ => match agg.strip_prefix('p').map(str::parse::<f64>) {
                        Some(Ok(nn)) if (0.0..=100.0).contains(&nn) => nn / 100.0,
                        _ => return Err(bad(format!("unknown aggregate '{agg}'"))),
                    },
                };
                let quantity = match name {
                    "e_a" => Qty::Ea,
                    "e_m" => Qty::Em,
                    "v_max" => Qty::VMax,
                    "v_rms" => Qty::VRms,
                    _ => return Err(bad(format!("unknown quantity '{name}'"))),
                };
                let threshold = parse_threshold(rhs, matches!(name, "e_a" | "e_m"))
                    .map_err(|why| bad(why.to_string()))?;
                Test::Spread {
                    p,
                    quantity,
                    op,
                    threshold,
                }
            }
        };
        Ok(SweepFailIf {
            text: text.trim().to_string(),
            test,
        })
    }
}

impl SweepFailIf {
    /// Messages for where the condition holds (empty when it holds nowhere).
    pub fn check(&self, grid: &Grid, points: &[PointResult]) -> Vec<String> {
        let text = &self.text;
        match &self.test {
            Test::AnySaturated => points
                .iter()
                .filter(|p| p.saturated_samples() > 0)
                .map(|p| {
                    format!(
                        "--fail-if '{text}' holds: {} saturated {} samples",
                        p.point.name,
                        p.saturated_samples()
                    )
                })
                .collect(),
            Test::AnyStopped => points
                .iter()
                .filter(|p| !p.completed())
                .map(|p| {
                    format!(
                        "--fail-if '{text}' holds: {} did not complete: {}",
                        p.point.name,
                        p.stop_reason()
                    )
                })
                .collect(),
            Test::Spread {
                p,
                quantity,
                op,
                threshold,
            } => {
                let mut found = Vec::new();
                for &c in &grid.controllers {
                    let groups = by_checkpoint(points, c);
                    // A controller without any checkpoint cannot show it met the condition.
                    if groups.is_empty() && points.iter().any(|q| q.point.controller == c) {
                        found.push(format!(
                            "--fail-if '{text}': {} has no checkpoint to test",
                            c.as_str()
                        ));
                    }
                    for (t_h, rows) in groups {
                        let values: Vec<f64> = rows.iter().map(|r| quantity.of(r)).collect();
                        let undefined = values.iter().filter(|x| x.is_nan()).count();
                        let value = percentile(&sorted_numbers(&values), *p);
                        // A point without a value cannot show it met the condition (nor can
                        // the spread be told without it); an infinite one is a value.
                        if undefined > 0 {
                            found.push(format!(
                                "--fail-if '{text}': {} at t0 = {t_h:.3} h: {undefined} of {} \
                                 points have no value (NaN), so the condition cannot be judged",
                                c.as_str(),
                                values.len()
                            ));
                        } else if op.holds(value, *threshold) {
                            let percent = match quantity {
                                Qty::Ea | Qty::Em => format!(" ({:.3} %)", 100.0 * value),
                                _ => String::new(),
                            };
                            found.push(format!(
                                "--fail-if '{text}' holds for {} at t0 = {t_h:.3} h: the value is {value:.6}{percent}",
                                c.as_str()
                            ));
                        }
                    }
                }
                found
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use proptest::collection::vec;
    use proptest::prelude::*;

    use super::*;
    use crate::control::ControllerKind;
    use crate::experiment::sweep::fixtures::{grid, result, small};

    const AGGS: [(&str, f64); 3] = [("median", 0.5), ("max", 1.0), ("min", 0.0)];
    const QTYS: [(&str, Qty); 4] = [
        ("e_a", Qty::Ea),
        ("e_m", Qty::Em),
        ("v_max", Qty::VMax),
        ("v_rms", Qty::VRms),
    ];
    const OPS: [(&str, Op); 4] = [(">", Op::Gt), (">=", Op::Ge), ("<", Op::Lt), ("<=", Op::Le)];

    /// One controller, a point per value, each with one checkpoint whose e_a is that value.
    fn one_checkpoint(e_a: &[f64]) -> (Grid, Vec<PointResult>) {
        let g = Grid {
            seeds: (1..=e_a.len() as u64).collect(),
            controllers: vec![ControllerKind::Adaptive],
            vary: vec![],
            ..grid()
        };
        let results = g
            .points()
            .iter()
            .zip(e_a)
            .map(|(p, &e)| result(p, &[e], 0, "completed"))
            .collect();
        (g, results)
    }

    fn holds(text: &str, g: &Grid, results: &[PointResult]) -> bool {
        let f: SweepFailIf = text.parse().unwrap();
        !f.check(g, results).is_empty()
    }

    /// `text` with a space before each character whose `gaps` entry is true.
    fn spaced(text: &str, gaps: &[bool]) -> String {
        let mut out = String::new();
        for (i, c) in text.chars().enumerate() {
            if gaps.get(i).copied().unwrap_or(false) {
                out.push(' ');
            }
            out.push(c);
        }
        out
    }

    proptest! {
        /// Any text is a condition or is refused with the forms named; none panics.
        #[test]
        fn any_text_parses_or_is_refused_with_the_forms(text in "\\PC{0,40}") {
            if let Err(e) = text.parse::<SweepFailIf>() {
                prop_assert!(e.to_string().contains(SWEEP_FAIL_IF_FORMS), "{}", e);
            }
        }

        /// The same for texts made of the language's own characters, which reach every branch
        /// of the parser far more often than arbitrary text.
        #[test]
        fn near_misses_parse_or_are_refused_with_the_forms(
            text in "[pmaxedinuvrsty_()<>=%.0-9e +-]{0,24}",
        ) {
            if let Err(e) = text.parse::<SweepFailIf>() {
                prop_assert!(e.to_string().contains(SWEEP_FAIL_IF_FORMS), "{}", e);
            }
        }

        /// Every well-formed condition, with spaces anywhere, parses to what it says: the
        /// percentile, the quantity, the comparison and the threshold (a percentage divided
        /// by 100).
        #[test]
        fn well_formed_conditions_parse_to_what_they_say(
            agg in 0usize..4,
            nn in 0u32..=100,
            qty in 0usize..4,
            op in 0usize..4,
            number in -1e3f64..1e3,
            percent in any::<bool>(),
            gaps in vec(any::<bool>(), 40),
        ) {
            let (agg_text, p) = match AGGS.get(agg) {
                Some(&(name, p)) => (name.to_string(), p),
                None => (format!("p{nn}"), f64::from(nn) / 100.0),
            };
            let (name, quantity) = QTYS[qty];
            let percent = percent && matches!(quantity, Qty::Ea | Qty::Em);
            let text = format!(
                "{agg_text}({name}){}{number}{}",
                OPS[op].0,
                if percent { "%" } else { "" }
            );
            let parsed: SweepFailIf = spaced(&text, &gaps)
                .parse()
                .map_err(|e| TestCaseError::fail(format!("{text}: {e}")))?;
            let threshold = if percent { number / 100.0 } else { number };
            prop_assert_eq!(
                parsed.test,
                Test::Spread { p, quantity, op: OPS[op].1, threshold }
            );
        }

        /// `max` and `min` are the extremes over the points: max(e_a) > t holds exactly when
        /// some point's e_a is over t, max(e_a) <= t when all are at most t, min(e_a) < t
        /// when some is under t.
        #[test]
        fn max_and_min_are_the_extremes(e_a in vec(0.0f64..1.0, 1..12), t in 0.0f64..1.0) {
            let (g, r) = one_checkpoint(&e_a);
            prop_assert_eq!(holds(&format!("max(e_a)>{t}"), &g, &r), e_a.iter().any(|&e| e > t));
            prop_assert_eq!(holds(&format!("max(e_a)<={t}"), &g, &r), e_a.iter().all(|&e| e <= t));
            prop_assert_eq!(holds(&format!("min(e_a)<{t}"), &g, &r), e_a.iter().any(|&e| e < t));
        }

        /// A higher percentile is never lower: where pA(e_a) > t holds, pB(e_a) > t holds for
        /// every B >= A; and the median is p50.
        #[test]
        fn higher_percentiles_hold_where_lower_ones_do(
            e_a in vec(0.0f64..1.0, 1..12),
            a in 0u32..=100,
            b in 0u32..=100,
            t in 0.0f64..1.0,
        ) {
            let (g, r) = one_checkpoint(&e_a);
            let (lo, hi) = (a.min(b), a.max(b));
            let higher = format!("p{hi}(e_a)>{t}");
            if holds(&format!("p{lo}(e_a)>{t}"), &g, &r) {
                prop_assert!(holds(&higher, &g, &r), "{} does not hold", higher);
            }
            prop_assert_eq!(
                holds(&format!("median(e_a)>{t}"), &g, &r),
                holds(&format!("p50(e_a)>{t}"), &g, &r)
            );
        }
    }

    #[test]
    fn sweep_fail_if_forms_and_semantics() {
        let (g, results) = small();
        let holds = |t: &str| {
            !t.parse::<SweepFailIf>()
                .unwrap()
                .check(&g, &results)
                .is_empty()
        };
        // p90 of e_a at t0 = 0 over 0.01, 0.02, 0.03, 0.04 is 0.037.
        assert!(holds("p90(e_a)>0.036"));
        assert!(!holds("p90(e_a)>0.038"));
        assert!(holds("p90(e_a)>3.6%"));
        assert!(!holds("p90(e_a) > 3.8 %"));
        assert!(holds("median(e_a)>=0.025"));
        assert!(!holds("median(e_a)>0.025"));
        assert!(holds("max(e_m)>0.07"));
        assert!(!holds("max(e_m)>8%"));
        assert!(holds("min(v_max)<0.05"));
        assert!(!holds("min(v_max)<0.04"));
        assert!(holds("any(saturated)"));
        assert!(holds("any(stopped)"));
        let ok: Vec<PointResult> = results[..1].to_vec();
        let f: SweepFailIf = "any(stopped)".parse().unwrap();
        assert!(f.check(&g, &ok).is_empty());
        let f: SweepFailIf = "any(saturated)".parse().unwrap();
        assert!(f.check(&g, &ok).is_empty());
        for bad in [
            "e_a>0.05",
            "p90(e_x)>1",
            "q90(e_a)>1",
            "p101(e_a)>1",
            "p90(e_a)",
            "p90(v_max)>5%",
            "any(nothing)",
            "median(e_a)>x",
        ] {
            let err = bad.parse::<SweepFailIf>().unwrap_err().to_string();
            assert!(err.contains("AGG(QUANTITY) OP NUMBER"), "{bad}: {err}");
        }
    }
}

//! The sweep's command-line values: `--seeds`, `--controllers` and `--vary`, parsed, the
//! forms their errors and help name, and the grid's size limit they enforce.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::control::ControllerKind;

/// Refuse grids larger than this (a typo such as `--seeds 1..1000000000` must not start).
pub const MAX_POINTS: usize = 100_000;

pub const SEEDS_FORMS: &str = "an inclusive range LO..HI (1..16 is 16 seeds), a list 1,2,5, \
or one seed 3";
pub const VARY_FORMS: &str = "SECTION.KEY=V1,V2,... (values as for --set) or \
SECTION.KEY=LO..HI:N (N >= 2 numbers evenly spaced from LO to HI, both included)";
/// What `--controllers` takes: a list of the core's controllers.
pub fn controllers_forms() -> String {
    format!("a list of {} (e.g. adaptive,pid)", ControllerKind::names())
}

/// `--seeds`: `1..16` (inclusive), `1,2,5` or `3`.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>> {
    let t = text.trim();
    let num = |s: &str| -> Result<u64> {
        let seed = s.trim().parse::<u64>().with_context(|| {
            format!(
                "'{}' is not a seed (a whole number >= 0); expected {SEEDS_FORMS}",
                s.trim()
            )
        })?;
        // A profile's whole numbers are TOML's, 64-bit signed.
        if seed > i64::MAX as u64 {
            bail!(
                "seed {seed} is past {}, the largest a profile holds",
                i64::MAX
            );
        }
        Ok(seed)
    };
    let seeds: Vec<u64> = if let Some((lo, hi)) = t.split_once("..") {
        let (lo, hi) = (num(lo)?, num(hi)?);
        if lo > hi {
            bail!("'{t}' is an empty range ({lo} > {hi}); expected {SEEDS_FORMS}");
        }
        if hi - lo >= MAX_POINTS as u64 {
            bail!("'{t}' has more than {MAX_POINTS} seeds");
        }
        (lo..=hi).collect()
    } else {
        t.split(',').map(num).collect::<Result<_>>()?
    };
    no_repeats(&seeds, "seed")?;
    Ok(seeds)
}

/// `--controllers`: `adaptive,pid,fixed-mf`.
pub fn parse_controllers(text: &str) -> Result<Vec<ControllerKind>> {
    let kinds = text
        .split(',')
        .map(|c| {
            let c = c.trim();
            c.parse::<ControllerKind>().map_err(|_| {
                anyhow::anyhow!("unknown controller '{c}'; expected {}", controllers_forms())
            })
        })
        .collect::<Result<Vec<_>>>()?;
    no_repeats(
        &kinds.iter().map(|k| k.as_str()).collect::<Vec<_>>(),
        "controller",
    )?;
    Ok(kinds)
}

/// The first item given twice, if any: in O(n) (a range of 100 000 seeds or values is checked
/// at once, where comparing each with all before it took seconds).
pub(super) fn no_repeats<T: Eq + std::hash::Hash + std::fmt::Debug>(
    items: &[T],
    what: &str,
) -> Result<()> {
    let mut seen = std::collections::HashSet::with_capacity(items.len());
    if let Some(x) = items.iter().find(|x| !seen.insert(*x)) {
        bail!("{what} {x:?} is given twice");
    }
    Ok(())
}

/// One `--vary KEY=…`: a profile key and the values it takes (as `--set` would write them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vary {
    pub key: String,
    pub values: Vec<String>,
}

/// Keys the sweep sets itself.
const OWN_KEYS: [(&str, &str); 3] = [
    ("experiment.seed", "--seeds"),
    ("controller.kind", "--controllers"),
    (
        "experiment.speed",
        "nothing (sweep points always run as fast as they can)",
    ),
];

impl std::str::FromStr for Vary {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> Result<Vary> {
        let Some((key, spec)) = text.split_once('=') else {
            bail!("no '=' in '{text}'; expected {VARY_FORMS}");
        };
        let key = key.trim();
        check_vary_key(key)?;
        let spec = spec.trim();
        let values = match spec.rsplit_once(':') {
            Some((range, n)) if range.contains("..") => linspace(range, n)?,
            // TOML would read `10:20` as a time of day: it is a range without its `..`.
            Some((lo, hi)) if [lo, hi].iter().all(|x| x.trim().parse::<f64>().is_ok()) => bail!(
                "'{spec}' is no range: write {key}={}..{}:N for N numbers evenly spaced from {} \
                 to {}, or list the values ({key}={},{})",
                lo.trim(),
                hi.trim(),
                lo.trim(),
                hi.trim(),
                lo.trim(),
                hi.trim()
            ),
            _ => spec
                .split(',')
                .map(|v| {
                    let v = v.trim();
                    if v.is_empty() {
                        bail!("an empty value in '{spec}'; expected {VARY_FORMS}");
                    }
                    Ok(v.to_string())
                })
                .collect::<Result<Vec<_>>>()?,
        };
        no_repeats(&values, "value")?;
        Ok(Vary {
            key: key.to_string(),
            values,
        })
    }
}

/// A `--vary` key: dotted words, and none the sweep sets itself.
/// What to use instead of `key` where the sweep sets it at every point itself (a `--vary` or
/// a `--set` of it): None for any other key.
pub fn set_by_the_sweep(key: &str) -> Option<&'static str> {
    OWN_KEYS
        .iter()
        .find(|(k, _)| *k == key)
        .map(|(_, instead)| *instead)
}

pub(super) fn check_vary_key(key: &str) -> Result<()> {
    let good_key = !key.is_empty()
        && key.split('.').all(|part| {
            !part.is_empty()
                && part
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        });
    if !good_key {
        bail!("'{key}' is not a profile key (section.key); expected {VARY_FORMS}");
    }
    if let Some(instead) = set_by_the_sweep(key) {
        bail!("{key} is set by the sweep: use {instead}");
    }
    Ok(())
}

/// `LO..HI` and `N`: N numbers evenly spaced from LO to HI, both ends included, written as TOML
/// floats (`0.2`, `1.0`, `1e-5`) rounded to 12 significant digits (so 0.1..0.3:3 gives 0.2, not
/// 0.20000000000000004).
fn linspace(range: &str, n: &str) -> Result<Vec<String>> {
    let (lo, hi) = range.split_once("..").unwrap_or((range, ""));
    let num = |s: &str| -> Result<f64> {
        match s.trim().parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => bail!("'{}' is not a number; expected {VARY_FORMS}", s.trim()),
        }
    };
    let (lo, hi) = (num(lo)?, num(hi)?);
    let n: usize = n.trim().parse().with_context(|| {
        format!(
            "'{}' is not a count of points; expected {VARY_FORMS}",
            n.trim()
        )
    })?;
    if n == 0 {
        bail!("'{range}:0' is an empty range (0 points); expected {VARY_FORMS}");
    }
    if lo > hi {
        bail!("'{range}' is an empty range ({lo} > {hi}); expected {VARY_FORMS}");
    }
    if n == 1 && lo != hi {
        bail!("'{range}:1' cannot hold both ends with one point: give N >= 2");
    }
    if n > MAX_POINTS {
        bail!("'{range}:{n}' has more than {MAX_POINTS} points");
    }
    let values: Vec<String> = (0..n)
        .map(|i| {
            let t = if n == 1 {
                0.0
            } else {
                i as f64 / (n - 1) as f64
            };
            // Both ends exactly: lo·(1 − t) + hi·t.
            let x = lo * (1.0 - t) + hi * t;
            let x: f64 = format!("{x:.11e}").parse().unwrap_or(x);
            format!("{x:?}")
        })
        .collect();
    if values.windows(2).any(|w| w[0] == w[1]) {
        bail!(
            "'{range}:{n}' spaces its points {} apart, closer than the 12 significant digits \
             a value is written with: give fewer points or a wider range",
            crate::config::short((hi - lo) / (n - 1) as f64)
        );
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_ranges_lists_and_one() {
        assert_eq!(parse_seeds("1..16").unwrap(), (1..=16).collect::<Vec<_>>());
        assert_eq!(parse_seeds("1,3").unwrap(), vec![1, 3]);
        assert_eq!(parse_seeds(" 1, 2,5 ").unwrap(), vec![1, 2, 5]);
        assert_eq!(parse_seeds("3").unwrap(), vec![3]);
        assert_eq!(parse_seeds("4..4").unwrap(), vec![4]);
        for (bad, says) in [
            ("1..0", "empty range"),
            ("", "not a seed"),
            ("1,,2", "not a seed"),
            ("a..3", "not a seed"),
            ("-1", "not a seed"),
            ("1,1", "twice"),
            ("0..999999999", "more than"),
        ] {
            let err = format!("{:#}", parse_seeds(bad).unwrap_err());
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn vary_lists_and_evenly_spaced_ranges() {
        let v: Vary = "controller.estimator.beta=0.1,0.2".parse().unwrap();
        assert_eq!(v.key, "controller.estimator.beta");
        assert_eq!(v.values, ["0.1", "0.2"]);
        let v: Vary = "actuator.r_ohm=10..20:3".parse().unwrap();
        assert_eq!(v.values, ["10.0", "15.0", "20.0"]);
        let v: Vary = "x.y=0.1..0.3:3".parse().unwrap();
        assert_eq!(v.values, ["0.1", "0.2", "0.3"]);
        let v: Vary = "x.y=0..1:5".parse().unwrap();
        assert_eq!(v.values, ["0.0", "0.25", "0.5", "0.75", "1.0"]);
        let v: Vary = "x.y=1e-5..3e-5:2".parse().unwrap();
        assert_eq!(v.values, ["1e-5", "3e-5"]);
        let v: Vary = "x.y=2..2:1".parse().unwrap();
        assert_eq!(v.values, ["2.0"]);
        // A colon without a range is a plain value.
        let v: Vary = "experiment.reference=sine:0.5@0.5,step:1".parse().unwrap();
        assert_eq!(v.values, ["sine:0.5@0.5", "step:1"]);
        assert!(
            format!("{:#}", parse_seeds("9223372036854775808").unwrap_err())
                .contains("the largest a profile holds")
        );
        assert_eq!(
            parse_seeds("9223372036854775807").unwrap(),
            [i64::MAX as u64]
        );
        for (bad, says) in [
            ("x.y=1..2:0", "empty range"),
            ("x.y=2..1:3", "empty range"),
            ("x.y=1..2:1", "N >= 2"),
            ("x.y=1..2:x", "count"),
            ("actuator.r_ohm=10:20", "write actuator.r_ohm=10..20:N"),
            (
                "x.y=10..10.0000000000001:3",
                "closer than the 12 significant digits",
            ),
            ("x.y=a..2:3", "not a number"),
            ("x.y=1,,2", "empty value"),
            ("x.y=", "empty value"),
            ("x.y=1,1", "twice"),
            ("noequals", "no '='"),
            ("=1", "not a profile key"),
            ("x..y=1", "not a profile key"),
            ("experiment.seed=1,2", "--seeds"),
            ("controller.kind=pid", "--controllers"),
        ] {
            let err = format!("{:#}", bad.parse::<Vary>().unwrap_err());
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn controllers_parse_and_refuse_unknown() {
        assert_eq!(
            parse_controllers("adaptive,pid,fixed-mf").unwrap(),
            [
                ControllerKind::Adaptive,
                ControllerKind::Pid,
                ControllerKind::FixedMf
            ]
        );
        let err = parse_controllers("adaptive,lqr").unwrap_err().to_string();
        assert_eq!(
            err,
            format!("unknown controller 'lqr'; expected {}", controllers_forms())
        );
        assert!(
            controllers_forms().starts_with("a list of adaptive, pid, fixed-mf"),
            "{err}"
        );
        assert!(parse_controllers("pid,pid").is_err());
    }
}

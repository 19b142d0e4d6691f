//! Profiles: every setting of an experiment, from TOML, validated, with the paper's defaults.
//!
//! Every section and key is optional: what a file leaves out takes the default shown by
//! `ppybench model --profile typical` and written into every log header. Unknown keys are
//! errors, so a typo never silently falls back to a default.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

pub use crate::config::Invalid;
use crate::control::ControllerConfig;
use crate::experiment::guard::GuardConfig;
use crate::experiment::pacer::Speed;
use crate::experiment::runner::ExperimentConfig;
use crate::experiment::setup::LoggingConfig;
use crate::model::{Actuator, ActuatorConfig};
use crate::plant::sim::SimConfig;
use crate::plant::PlantConfig;

/// Profiles built into the binary: `--profile NAME` works from any directory.
pub const BUILTIN: &[(&str, &str)] = &[
    ("typical", include_str!("../../profiles/typical.toml")),
    ("batch-one", include_str!("../../profiles/batch-one.toml")),
    ("batch-two", include_str!("../../profiles/batch-two.toml")),
    ("non-pe", include_str!("../../profiles/non-pe.toml")),
];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Profile {
    /// Short name, used in log file names.
    pub name: String,
    pub description: String,
    pub actuator: ActuatorConfig,
    pub plant: PlantConfig,
    pub sim: SimConfig,
    pub controller: ControllerConfig,
    pub experiment: ExperimentConfig,
    pub guard: GuardConfig,
    pub logging: LoggingConfig,
}

impl Default for Profile {
    fn default() -> Self {
        Profile {
            name: "typical".into(),
            description: "Table I of the paper on the 20 x 5 x 0.17 mm^3 trilayer".into(),
            actuator: ActuatorConfig::default(),
            plant: PlantConfig::default(),
            sim: SimConfig::default(),
            controller: ControllerConfig::default(),
            experiment: ExperimentConfig::default(),
            guard: GuardConfig::default(),
            logging: LoggingConfig::default(),
        }
    }
}

/// 1-based line and column (in characters) of byte `offset` in `text`.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text.as_bytes()[..offset];
    let line_start = before
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |i| i + 1);
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let col = text
        .get(line_start..offset)
        .map_or(offset - line_start, |s| s.chars().count());
    (line, col + 1)
}

/// The line of `field` (`a.b.c` or `a.b.c[i]`) in the TOML `text`, if the text sets it.
fn field_line(text: &str, field: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let (path, index) = match field.strip_suffix(']').and_then(|f| f.split_once('[')) {
        Some((path, i)) => (path, Some(i.parse::<usize>().ok()?)),
        None => (field, None),
    };
    let doc = DeTable::parse(text).ok()?;
    let mut table = doc.get_ref();
    let keys: Vec<&str> = path.split('.').collect();
    let mut span = None;
    for (n, key) in keys.iter().enumerate() {
        let (k, v) = table.iter().find(|(k, _)| k.get_ref().as_ref() == *key)?;
        span = Some(k.span());
        if n + 1 < keys.len() {
            match v.get_ref() {
                DeValue::Table(t) => table = t,
                _ => return None,
            }
        } else if let (Some(i), DeValue::Array(items)) = (index, v.get_ref()) {
            span = items.get(i).map(|item| item.span());
        }
    }
    span.map(|s| line_col(text, s.start).0)
}

impl Profile {
    /// Parse and validate TOML text; `origin` (a file path or `builtin:NAME`) names errors,
    /// with the line and column of a syntax or type error and the line of a refused value
    /// where the text sets it.
    pub fn from_toml(text: &str, origin: &str) -> Result<Profile> {
        let profile: Profile = toml::from_str(text).map_err(|e| match e.span() {
            Some(span) => {
                let (line, col) = line_col(text, span.start);
                // The parser says "duplicate key" at the second occurrence: name the key too.
                let key = text.get(span).map(str::trim).unwrap_or("");
                if e.message().trim() == "duplicate key" && !key.is_empty() && !key.contains('\n') {
                    anyhow::anyhow!("{origin}:{line}:{col}: duplicate key `{key}`")
                } else {
                    anyhow::anyhow!("{origin}:{line}:{col}: {}", e.message())
                }
            }
            None => anyhow::anyhow!("{origin}: {}", e.message()),
        })?;
        profile
            .check_values()
            .map_err(|e| match field_line(text, &e.field) {
                Some(line) => anyhow::anyhow!("{origin}:{line}: {e}"),
                None => anyhow::anyhow!("{origin}: {e}"),
            })?;
        Ok(profile)
    }

    /// `NAME` of a built-in profile, or a path to a TOML file.
    pub fn load(name_or_path: &str) -> Result<Profile> {
        let looks_like_path = name_or_path.contains('/')
            || name_or_path.contains('\\')
            || name_or_path.ends_with(".toml");
        if !looks_like_path {
            if let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
                return Profile::from_toml(text, &format!("builtin:{name_or_path}"));
            }
            if !Path::new(name_or_path).exists() {
                let names: Vec<&str> = BUILTIN.iter().map(|(n, _)| *n).collect();
                bail!(
                    "no profile '{name_or_path}': built-in profiles are {}; or give a path to a .toml file",
                    names.join(", ")
                );
            }
        }
        let text = std::fs::read_to_string(name_or_path)
            .with_context(|| format!("cannot read profile {name_or_path}"))?;
        Profile::from_toml(&text, name_or_path)
    }

    /// Every setting, defaults filled in, as TOML (written into log headers).
    pub fn resolved_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise profile: {e}\n"))
    }

    /// The physical actuator at t = 0.
    pub fn actuator(&self) -> Actuator {
        self.actuator.to_actuator()
    }

    pub fn speed(&self) -> Result<Speed> {
        self.experiment
            .speed
            .parse()
            .map_err(|e| anyhow::anyhow!("experiment.speed: {e}"))
    }

    /// Check every value for physical sense; errors name `file` and the field.
    pub fn validate(&self, file: &str) -> Result<()> {
        self.check_values()
            .map_err(|e| anyhow::anyhow!("{file}: {e}"))
    }

    /// Check every value for physical sense: the first refused field and why. Each section
    /// checks its own keys; this names them below the section's place in the profile.
    pub fn check_values(&self) -> Result<(), Invalid> {
        self.actuator.validate().map_err(|e| e.within("actuator"))?;
        self.plant.validate().map_err(|e| e.within("plant"))?;
        self.sim.validate().map_err(|e| e.within("sim"))?;
        self.controller
            .validate()
            .map_err(|e| e.within("controller"))?;
        self.experiment
            .validate(self.plant.sample_rate_hz)
            .map_err(|e| e.within("experiment"))?;
        self.guard.validate().map_err(|e| e.within("guard"))
    }

    /// Apply `section.key=value` overrides (as `--set` gives them), then validate again.
    /// Errors name the `--set` argument at fault (the document they edit has no lines a
    /// user wrote).
    pub fn with_overrides(&self, sets: &[String]) -> Result<Profile> {
        if sets.is_empty() {
            return Ok(self.clone());
        }
        let base: toml::Table = toml::from_str(&self.resolved_toml())?;
        let mut doc = base.clone();
        let mut paths = Vec::with_capacity(sets.len());
        for set in sets {
            paths.push(apply_set(&mut doc, set)?);
        }
        let named = |sets: &[&String]| {
            let names: Vec<String> = sets.iter().map(|s| format!("--set '{s}'")).collect();
            names.join(" ")
        };
        let profile = match parse_table(&doc)? {
            Ok(profile) => profile,
            Err(err) => {
                // A wrong key or type is wrong on its own: name the first set that fails alone.
                for set in sets {
                    let mut one = base.clone();
                    apply_set(&mut one, set)?;
                    if let Err(e) = parse_table(&one)? {
                        bail!("{}: {}", named(&[set]), e.message());
                    }
                }
                bail!(
                    "{}: {}",
                    named(&sets.iter().collect::<Vec<_>>()),
                    err.message()
                );
            }
        };
        profile.check_values().map_err(|e| {
            // The sets of the refused field (or of its section); a check across fields that
            // no set names directly (theta_min < theta_max) names them all.
            let at_fault: Vec<&String> = sets
                .iter()
                .zip(&paths)
                .filter(|(_, path)| {
                    let p = path.as_str();
                    let f = e.field.as_str();
                    p == f
                        || f.strip_prefix(p).is_some_and(|r| r.starts_with('['))
                        || p.strip_prefix(f).is_some_and(|r| r.starts_with('.'))
                })
                .map(|(set, _)| set)
                .collect();
            if at_fault.is_empty() {
                anyhow::anyhow!("{}: {e}", named(&sets.iter().collect::<Vec<_>>()))
            } else {
                anyhow::anyhow!("{}: {e}", named(&at_fault))
            }
        })?;
        Ok(profile)
    }
}

/// Put one `section.key=value` into `doc`; returns the key's dotted path.
fn apply_set(doc: &mut toml::Table, set: &str) -> Result<String> {
    let Some((path, value)) = set.split_once('=') else {
        bail!("bad --set '{set}': expected section.key=value");
    };
    let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(value.into())),
        Err(_) => toml::Value::String(value.trim().into()),
    };
    let keys: Vec<&str> = path.trim().split('.').collect();
    let mut table = doc;
    for key in &keys[..keys.len() - 1] {
        table = table
            .entry(key.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .with_context(|| format!("bad --set '{set}': '{key}' is not a section"))?;
    }
    table.insert(keys[keys.len() - 1].to_string(), value);
    Ok(path.trim().to_string())
}

/// The profile a document describes, through its text as a file would be read. The outer
/// error is a document that cannot be written, the inner one a wrong key or type.
fn parse_table(doc: &toml::Table) -> Result<Result<Profile, toml::de::Error>> {
    let text = toml::to_string(doc)?;
    Ok(toml::from_str(&text))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load_and_validate() {
        for (name, _) in BUILTIN {
            let p = Profile::load(name).unwrap();
            assert_eq!(&p.name, name);
        }
    }

    #[test]
    fn resolved_profile_round_trips() {
        let p = Profile::load("batch-two").unwrap();
        let again = Profile::from_toml(&p.resolved_toml(), "resolved").unwrap();
        assert_eq!(p, again);
    }

    #[test]
    fn overrides_apply_and_validate() {
        let p = Profile::default();
        let q = p
            .with_overrides(&[
                "controller.estimator.beta=0.2".into(),
                "controller.kind=pid".into(),
            ])
            .unwrap();
        assert_eq!(q.controller.estimator.beta, 0.2);
        assert_eq!(q.controller.kind, crate::control::ControllerKind::Pid);
        let err = p.with_overrides(&["actuator.r_ohm=-1".into()]).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("--set 'actuator.r_ohm=-1': actuator.r_ohm: must be"),
            "{err}"
        );
    }
}

//! Profiles: every setting of an experiment, from TOML, validated, with the paper's defaults.
//!
//! Every section and key is optional: what a file leaves out takes the default shown by
//! `ppybench profile show` (every key with its unit, default and range: [`keys`]) and
//! written into every log header. Unknown keys are
//! errors, so a typo never silently falls back to a default.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

pub use crate::config::Invalid;
use crate::control::ControllerConfig;
use crate::experiment::drying::ObserverConfig;
use crate::experiment::guard::GuardConfig;
use crate::experiment::keys;
use crate::experiment::pacer::Speed;
use crate::experiment::record::LoggingConfig;
use crate::experiment::runner::ExperimentConfig;
use crate::model::{Actuator, ActuatorConfig};
use crate::plant::sim::SimConfig;
use crate::plant::PlantConfig;

/// Profiles built into the binary: `--profile NAME` works from any directory.
pub const BUILTIN: &[(&str, &str)] = &[
    ("typical", include_str!("../../../../profiles/typical.toml")),
    (
        "batch-one",
        include_str!("../../../../profiles/batch-one.toml"),
    ),
    (
        "batch-two",
        include_str!("../../../../profiles/batch-two.toml"),
    ),
    ("non-pe", include_str!("../../../../profiles/non-pe.toml")),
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
    pub observer: ObserverConfig,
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
            observer: ObserverConfig::default(),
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

/// A type error of the TOML reader (`invalid type: map, expected f64`) in the words of the
/// profile: the key, what it takes and what the file gives (`actuator.r_ohm: expected a
/// number, found a date-time (1979-05-27)`). None for any other message.
fn type_error(text: &str, span: std::ops::Range<usize>, message: &str) -> Option<String> {
    let (found, expected) = message
        .trim()
        .strip_prefix("invalid type: ")?
        .rsplit_once(", expected ")?;
    let value = text.get(span.clone())?.trim();
    let found = if value.parse::<toml::value::Datetime>().is_ok() {
        format!("a date-time ({value})")
    } else if let Some(s) = found.strip_prefix("string ") {
        format!("the string {s}")
    } else if let Some(i) = found.strip_prefix("integer ") {
        // serde says `N` as i128 of a number past 64 bits.
        match i.strip_suffix(" as i128") {
            Some(big) => format!("the whole number {}, past 64 bits", big.trim_matches('`')),
            None => format!("the whole number {}", i.trim_matches('`')),
        }
    } else if let Some(x) = found.strip_prefix("floating point ") {
        format!("the number {}", x.trim_matches('`'))
    } else if let Some(b) = found.strip_prefix("boolean ") {
        format!("the boolean {}", b.trim_matches('`'))
    } else {
        match found {
            "map" => "a table".to_string(),
            "sequence" => "an array".to_string(),
            other => other.to_string(),
        }
    };
    let expected = match expected {
        "f64" | "f32" => "a number",
        "u8" | "u16" | "u32" | "u64" | "usize" | "i8" | "i16" | "i32" | "i64" => "a whole number",
        "a boolean" => "true or false",
        "a sequence" => "an array",
        other => other,
    };
    let key = key_at(text, span)
        .map(|k| format!("{k}: "))
        .unwrap_or_default();
    Some(format!("{key}expected {expected}, found {found}"))
}

/// The dotted key (`actuator.r_ohm`, `controller.estimator.theta0[1]`) whose value the TOML
/// `text` has at `span`.
fn key_at(text: &str, span: std::ops::Range<usize>) -> Option<String> {
    use toml::de::{DeTable, DeValue};
    fn walk(table: &DeTable, prefix: &str, span: &std::ops::Range<usize>) -> Option<String> {
        for (k, v) in table.iter() {
            let path = match prefix {
                "" => k.get_ref().to_string(),
                _ => format!("{prefix}.{}", k.get_ref()),
            };
            if v.span() == *span {
                return Some(path);
            }
            match v.get_ref() {
                DeValue::Table(t) => {
                    if let Some(found) = walk(t, &path, span) {
                        return Some(found);
                    }
                }
                DeValue::Array(items) => {
                    if let Some(i) = items.iter().position(|item| item.span() == *span) {
                        return Some(format!("{path}[{i}]"));
                    }
                }
                _ => {}
            }
        }
        None
    }
    let doc = DeTable::parse(text).ok()?;
    walk(doc.get_ref(), "", &span)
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
                let key = text.get(span.clone()).map(str::trim).unwrap_or("");
                if e.message().trim() == "duplicate key" && !key.is_empty() && !key.contains('\n') {
                    anyhow::anyhow!("{origin}:{line}:{col}: duplicate key `{key}`")
                } else if let Some(msg) = type_error(text, span.clone(), e.message()) {
                    anyhow::anyhow!("{origin}:{line}:{col}: {}", shown(&msg))
                } else {
                    anyhow::anyhow!("{origin}:{line}:{col}: {}", shown(e.message()))
                }
            }
            None => anyhow::anyhow!("{origin}: {}", shown(e.message())),
        })?;
        profile
            .check_values()
            .map_err(|e| match field_line(text, &e.field) {
                Some(line) => anyhow::anyhow!("{origin}:{line}: {}", shown(&e.to_string())),
                None => anyhow::anyhow!("{origin}: {}", shown(&e.to_string())),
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
                let guess = crate::config::closest(name_or_path, names.iter().copied())
                    .map(|n| format!(" (did you mean {n}?)"))
                    .unwrap_or_default();
                bail!(
                    "no profile '{name_or_path}'{guess}: built-in profiles are {}; or give a path to a .toml file",
                    names.join(", ")
                );
            }
        }
        let text = crate::config::read_text(name_or_path)
            .with_context(|| format!("cannot read profile {name_or_path}"))?;
        Profile::from_toml(&text, name_or_path)
    }

    /// Every setting, defaults filled in, as TOML (written into log headers), floats in
    /// plain scientific form (`2e-10`).
    pub fn resolved_toml(&self) -> String {
        keys::profile_toml(self, false)
    }

    /// The resolved profile as TOML with every key, each with what it is, its unit, default
    /// and range as comments (`ppybench profile show`); it reads back to the same profile.
    pub fn annotated_toml(&self) -> String {
        keys::profile_toml(self, true)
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
        // Both are shown on screens and in `ls`: a control character there (an escape
        // sequence) would move the cursor or clear the terminal. A description may have lines.
        for (field, text, allowed) in [
            ("name", &self.name, &[][..]),
            ("description", &self.description, &['\n', '\t'][..]),
        ] {
            if let Some(c) = text
                .chars()
                .find(|c| c.is_control() && !allowed.contains(c))
            {
                return Err(crate::config::invalid(
                    field,
                    format!("the control character {c:?} is not allowed"),
                ));
            }
        }
        self.actuator.validate().map_err(|e| e.within("actuator"))?;
        self.plant.validate().map_err(|e| e.within("plant"))?;
        self.sim.validate().map_err(|e| e.within("sim"))?;
        self.controller
            .validate()
            .map_err(|e| e.within("controller"))?;
        self.experiment
            .validate(self.plant.sample_rate_hz)
            .map_err(|e| e.within("experiment"))?;
        self.guard.validate().map_err(|e| e.within("guard"))?;
        self.logging.validate().map_err(|e| e.within("logging"))?;
        self.observer.validate().map_err(|e| e.within("observer"))
    }

    /// Apply `section.key=value` overrides (as `--set` gives them), then validate again.
    /// Errors name the `--set` argument at fault and the key (the document they edit has no
    /// lines a user wrote): an unknown key, a value of the wrong type, a number beyond what an
    /// f64 holds (`1e400`), a control character (a value is one line), a value out of range.
    pub fn with_overrides(&self, sets: &[String]) -> Result<Profile> {
        let typed: Vec<Override> = sets.iter().map(|s| Override::set(s)).collect();
        self.with_typed_overrides(&typed)
    }

    /// [`Profile::with_overrides`] for overrides that each know how the user typed them: an
    /// error names only what the user typed (`--duration 10s`, `--set 'KEY=VALUE'`), never an
    /// override a front end implied (the speed of `--batch`), and, when the value refused is
    /// the profile's own (a check across keys), says what to change.
    pub fn with_typed_overrides(&self, overrides: &[Override]) -> Result<Profile> {
        if overrides.is_empty() {
            return Ok(self.clone());
        }
        let base: toml::Table = toml::from_str(&self.resolved_toml())?;
        let keys = key_template();
        let mut doc = base.clone();
        let mut paths = Vec::with_capacity(overrides.len());
        for o in overrides {
            let (path, value) =
                parse_set(&o.set, &keys).map_err(|msg| anyhow::anyhow!("{}: {msg}", o.shown()))?;
            insert(&mut doc, &path, value.clone());
            paths.push((path, value));
        }
        let alone = |path: &[String], value: &toml::Value| {
            let mut one = base.clone();
            insert(&mut one, path, value.clone());
            one
        };
        let profile = match parse_table(&doc)? {
            Ok(profile) => profile,
            Err(err) => {
                // A wrong value (an unknown variant, a short theta0) is wrong on its own: name
                // the first override that fails alone, and its key.
                for (o, (path, value)) in overrides.iter().zip(&paths) {
                    if let Err(e) = parse_table(&alone(path, value))? {
                        bail!("{}: {}: {}", o.shown(), path.join("."), shown(e.message()));
                    }
                }
                bail!("{}{}", named(overrides.iter()), shown(err.message()));
            }
        };
        profile.check_values().map_err(|e| {
            // The overrides of the refused field (or of its section).
            let f = e.field.as_str();
            // A value echoed in the message (a string with a line break) stays on its line.
            let e = shown(&e.to_string());
            let of_field = |path: &[String]| {
                let p = path.join(".");
                p == f
                    || f.strip_prefix(p.as_str())
                        .is_some_and(|r| r.starts_with('['))
                    || p.strip_prefix(f).is_some_and(|r| r.starts_with('.'))
            };
            let pairs = || overrides.iter().zip(&paths);
            let set_field = pairs().any(|(_, (path, _))| of_field(path));
            if set_field {
                let at_fault = pairs()
                    .filter(|(_, (path, _))| of_field(path))
                    .map(|(o, _)| o);
                return anyhow::anyhow!("{}{e}", named(at_fault));
            }
            // A check across keys refused a value nobody set (the profile's): the overrides
            // that make it fail on their own, else all the user typed together.
            let fails_alone: Vec<&Override> = pairs()
                .filter(|(o, (path, value))| {
                    o.typed.is_some()
                        && parse_table(&alone(path, value))
                            .ok()
                            .and_then(Result::ok)
                            .is_some_and(|p| p.check_values().is_err())
                })
                .map(|(o, _)| o)
                .collect();
            let culprits = if fails_alone.is_empty() {
                named(overrides.iter())
            } else {
                named(fails_alone.into_iter())
            };
            if culprits.is_empty() {
                return anyhow::anyhow!("{e}");
            }
            anyhow::anyhow!(
                "{culprits}{e}; {f} is the profile's own value: change it as well (--set \
                 {f}=VALUE), or change what you set"
            )
        })?;
        Ok(profile)
    }
}

/// One override of a profile key (`section.key=value`) and what the user typed for it, for
/// errors to name: `--set 'KEY=VALUE'` for a `--set`, the option a front end turned into the
/// override (`--duration 10s`), or nothing for one the front end implied (the speed of
/// `--batch`), which errors never name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Override {
    /// `section.key=value`.
    pub set: String,
    /// What the user typed, as an error shows it.
    pub typed: Option<String>,
}

/// The key a `section.key=value` override sets, as [`Profile::with_overrides`] reads it
/// (trimmed; the whole text when it has no `=`).
pub fn set_key(set: &str) -> &str {
    set.split_once('=').map_or(set, |(k, _)| k).trim()
}

impl Override {
    /// A `--set` as typed.
    pub fn set(set: &str) -> Override {
        Override {
            set: set.to_string(),
            typed: Some(format!("--set '{}'", shown(set))),
        }
    }

    /// The override an option makes (`experiment.duration_s=10.0` for `--duration 10s`).
    pub fn option(set: String, typed: String) -> Override {
        Override {
            set,
            typed: Some(shown(&typed)),
        }
    }

    /// An override no one typed (a front end's default).
    pub fn implied(set: String) -> Override {
        Override { set, typed: None }
    }

    /// How an error names it: as typed, or (implied) as the override it is.
    fn shown(&self) -> String {
        self.typed
            .clone()
            .unwrap_or_else(|| format!("the setting {}", shown(&self.set)))
    }
}

/// `text` with control characters escaped (`\n`), so an error is one line and says what was
/// typed.
fn shown(text: &str) -> String {
    crate::config::printable(text).into_owned()
}

/// `--set 'A' --duration 10s: ` for the overrides named in an error (the typed ones only), or
/// nothing when none was typed.
fn named<'a>(overrides: impl Iterator<Item = &'a Override>) -> String {
    let names: Vec<String> = overrides.filter_map(|o| o.typed.clone()).collect();
    if names.is_empty() {
        String::new()
    } else {
        names.join(" ") + ": "
    }
}

/// Every key a profile has, as a table of its default values: the types `--set` values must
/// have, and the names an unknown key is told about (`cm_m_per_c`, unset by default, and the
/// keys left out of a resolved profile at their defaults, `plant.realtime`, too).
fn key_template() -> toml::Table {
    keys::key_defaults()
}

/// Names of a table's keys, for an error: `` `a`, `b`, `c` ``.
/// "Did you mean" for the unknown `parts[at]` of a `--set` path: the one full key that ends
/// with the path as typed (`estimator.beta` → `controller.estimator.beta`, the short form
/// replay takes), or else the nearest name at that level.
fn guess_key(keys: &toml::Table, parts: &[&str], at: usize) -> String {
    let typed = format!(".{}", parts.join("."));
    let ends: Vec<&str> = keys::PROFILE_KEYS
        .iter()
        .map(|k| k.key)
        .filter(|k| k.ends_with(&typed))
        .collect();
    if let [one] = ends[..] {
        return format!(" (did you mean {one}?)");
    }
    let mut table = keys;
    for p in &parts[..at] {
        match table.get(*p) {
            Some(toml::Value::Table(t)) => table = t,
            _ => return String::new(),
        }
    }
    crate::config::closest(parts[at], table.keys().map(String::as_str))
        .map(|k| format!(" (did you mean {k}?)"))
        .unwrap_or_default()
}

fn key_names(table: &toml::Table) -> String {
    let names: Vec<String> = table.keys().map(|k| format!("`{k}`")).collect();
    names.join(", ")
}

/// What a TOML value is, for an error: `the string "abc"`, `the boolean true`.
fn describe(value: &toml::Value) -> String {
    match value {
        toml::Value::String(s) => format!("the string {s:?}"),
        toml::Value::Integer(i) => format!("the whole number {i}"),
        toml::Value::Float(x) => format!("the number {x}"),
        toml::Value::Boolean(b) => format!("the boolean {b}"),
        toml::Value::Datetime(d) => format!("the date {d}"),
        toml::Value::Array(_) => "an array".into(),
        toml::Value::Table(_) => "a table".into(),
    }
}

/// One control character, named: `a line break (U+000A)`.
fn control_name(c: char) -> String {
    let what = match c {
        '\n' => "a line break ",
        '\r' => "a carriage return ",
        '\t' => "a tab ",
        _ => "a control character ",
    };
    format!("{what}(U+{:04X})", u32::from(c))
}

/// A number as typed (`1e-9`, `.5`, `1_000`, `-3`), if the text is one: read by Rust's own
/// parser, so that a number beyond an f64 is refused by name instead of becoming a string
/// (`1e400`) or silently 0 (`1e-400`). `Ok(None)`: not a number (a word, an array, `inf`).
fn number(path: &str, text: &str) -> std::result::Result<Option<f64>, String> {
    let t = text.replace('_', "");
    let digits = t.strip_prefix(['+', '-']).unwrap_or(&t);
    let numeric = digits.starts_with(|c: char| c.is_ascii_digit())
        || (digits.starts_with('.') && digits[1..].starts_with(|c: char| c.is_ascii_digit()));
    if !numeric {
        return Ok(None);
    }
    let Ok(x) = t.parse::<f64>() else {
        return Ok(None);
    };
    let mantissa = digits.split(['e', 'E']).next().unwrap_or("");
    if !x.is_finite() {
        Err(format!(
            "{path}: {text} is out of range: a number is at most 1.8e308 in magnitude"
        ))
    } else if x == 0.0 && mantissa.contains(|c: char| ('1'..='9').contains(&c)) {
        Err(format!(
            "{path}: {text} is out of range: a number other than 0 is at least 5e-324 in magnitude"
        ))
    } else {
        Ok(Some(x))
    }
}

/// One `--set` argument: the key's path and its value, of the type the key has. The error is
/// the message to put after the argument's name.
fn parse_set(
    set: &str,
    keys: &toml::Table,
) -> std::result::Result<(Vec<String>, toml::Value), String> {
    let (path, parts, raw) = split_set(set)?;
    let expected = key_in(keys, path, &parts)?;
    let value = value_as(path, raw.trim(), expected)?;
    Ok((parts.iter().map(|k| k.to_string()).collect(), value))
}

/// A `--set`'s key path (as given, and its parts) and its value as typed: one line, an '=',
/// keys of plain words.
fn split_set(set: &str) -> std::result::Result<(&str, Vec<&str>, &str), String> {
    if let Some(c) = set.chars().find(|c| c.is_control()) {
        return Err(format!(
            "contains {}: a --set is one SECTION.KEY=VALUE on one line",
            control_name(c)
        ));
    }
    let Some((_, raw)) = set.split_once('=') else {
        return Err("expected SECTION.KEY=VALUE".into());
    };
    let path = set_key(set);
    let parts: Vec<&str> = path.split('.').collect();
    let plain = |k: &&str| {
        !k.is_empty()
            && k.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    };
    if !parts.iter().all(plain) {
        return Err(format!(
            "'{path}' is not a key: expected SECTION.KEY (letters, digits, '_' and '-', joined by '.')"
        ));
    }
    Ok((path, parts, raw))
}

/// The key `parts` (of `path`) names in the table of keys: its default value, which says the
/// type the key takes. An unknown key, a section or a key used as a section is the error.
fn key_in<'a>(
    keys: &'a toml::Table,
    path: &str,
    parts: &[&str],
) -> std::result::Result<Option<&'a toml::Value>, String> {
    let mut table = keys;
    let mut expected = None;
    for (i, key) in parts.iter().enumerate() {
        let last = i + 1 == parts.len();
        let here = parts[..=i].join(".");
        match table.get(*key) {
            None => {
                let within = if i == 0 {
                    String::new()
                } else {
                    format!(" in [{}]", parts[..i].join("."))
                };
                return Err(format!(
                    "{path}: unknown key `{key}`{within}{}; expected one of {}",
                    guess_key(keys, parts, i),
                    key_names(table)
                ));
            }
            Some(toml::Value::Table(t)) if !last => table = t,
            Some(toml::Value::Table(t)) => {
                return Err(format!(
                    "{path}: is a section, not a key; give {path}.KEY=VALUE with KEY one of {}",
                    key_names(t)
                ))
            }
            Some(_) if !last => return Err(format!("{path}: {here} is a key, not a section")),
            Some(v) => expected = Some(v),
        }
    }
    Ok(expected)
}

/// `raw` as a value of the type of `expected` (a key's default): numbers as `number` reads
/// them, whole numbers >= 0, booleans, arrays of numbers, and strings quoted or as typed.
fn value_as(
    path: &str,
    raw: &str,
    expected: Option<&toml::Value>,
) -> std::result::Result<toml::Value, String> {
    let parsed: Option<toml::Value> = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"));
    let got = || match &parsed {
        Some(v) => describe(v),
        None => format!("the string {raw:?}"),
    };
    Ok(match expected {
        Some(toml::Value::Float(_)) => match (number(path, raw)?, &parsed) {
            (Some(x), _) => toml::Value::Float(x),
            (None, Some(toml::Value::Float(x))) => toml::Value::Float(*x),
            (None, Some(toml::Value::Integer(i))) => toml::Value::Float(*i as f64),
            _ => return Err(format!("{path}: expected a number, got {}", got())),
        },
        Some(toml::Value::Integer(_)) => match (number(path, raw)?, &parsed) {
            (_, Some(toml::Value::Integer(i))) if *i >= 0 => toml::Value::Integer(*i),
            (Some(x), _) if x >= 0.0 && x.fract() == 0.0 && x < 9.223_372_036_854_775e18 => {
                toml::Value::Integer(x as i64)
            }
            (Some(x), _) if x >= 0.0 && x.fract() == 0.0 => {
                return Err(format!(
                    "{path}: {raw} is out of range: a whole number here is at most {}",
                    i64::MAX
                ))
            }
            _ => {
                return Err(format!(
                    "{path}: expected a whole number >= 0, got {}",
                    got()
                ))
            }
        },
        Some(toml::Value::Boolean(_)) => match &parsed {
            Some(toml::Value::Boolean(b)) => toml::Value::Boolean(*b),
            _ => return Err(format!("{path}: expected true or false, got {}", got())),
        },
        Some(toml::Value::Array(_)) => {
            let Some(inner) = raw.strip_prefix('[').and_then(|r| r.strip_suffix(']')) else {
                return Err(format!(
                    "{path}: expected an array of numbers like [4, 2, 1, 3], got {}",
                    got()
                ));
            };
            let mut items: Vec<&str> = inner.split(',').map(str::trim).collect();
            if items.last() == Some(&"") {
                items.pop(); // a trailing comma, as TOML allows
            }
            let mut out = Vec::with_capacity(items.len());
            for (i, item) in items.iter().enumerate() {
                match number(&format!("{path}[{i}]"), item)? {
                    Some(x) => out.push(toml::Value::Float(x)),
                    None => {
                        return Err(format!(
                            "{path}[{i}]: expected a number, got the text {item:?}"
                        ))
                    }
                }
            }
            toml::Value::Array(out)
        }
        // Strings (names, paths, signal SPECs, kinds): a quoted TOML string, or the text as typed.
        _ => match &parsed {
            Some(toml::Value::String(s)) => toml::Value::String(s.clone()),
            _ => toml::Value::String(raw.to_string()),
        },
    })
}

/// Put `value` at `path` into `doc`, making the tables on the way.
fn insert(doc: &mut toml::Table, path: &[String], value: toml::Value) {
    let Some((last, sections)) = path.split_last() else {
        return;
    };
    let mut table = doc;
    for key in sections {
        let entry = table
            .entry(key.clone())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if !entry.is_table() {
            *entry = toml::Value::Table(toml::Table::new());
        }
        let toml::Value::Table(t) = entry else {
            return;
        };
        table = t;
    }
    table.insert(last.clone(), value);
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

    /// A name or description with an escape sequence in it would clear a screen or `ls`.
    #[test]
    fn a_control_character_in_the_name_is_refused() {
        let mut p = Profile {
            description: "two\nlines\tand a tab".into(),
            ..Profile::default()
        };
        assert!(p.check_values().is_ok());
        p.name = "evil\u{1b}[2J".into();
        let err = p.check_values().unwrap_err().to_string();
        assert!(
            err.contains("name: the control character '\\u{1b}'"),
            "{err}"
        );
        p.name = "fine".into();
        p.description = "bell\u{7}".into();
        let err = p.check_values().unwrap_err().to_string();
        assert!(err.contains("description: the control character"), "{err}");
    }
}

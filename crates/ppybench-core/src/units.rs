//! Durations as users type them (`100s`, `30m`, `4h`) and as status lines print them
//! (`4h`, `1:02:03.4`). Below everything that reads or shows a time.

use anyhow::{bail, Result};

/// The forms a duration accepts.
pub const DURATION_FORMS: &str = "a number with a unit: 500ms, 100s, 30m, 4h; the unit also as \
     a word, with or without a space (90 min, 4 hours, 4hr, 20 sec); or plain seconds: 100";

/// Seconds per unit, by every name a unit is typed as (`4h`, `4 hr`, `4 hours`).
const UNITS: [(&str, f64); 17] = [
    ("ms", 1e-3),
    ("msec", 1e-3),
    ("millisecond", 1e-3),
    ("milliseconds", 1e-3),
    ("s", 1.0),
    ("sec", 1.0),
    ("secs", 1.0),
    ("second", 1.0),
    ("seconds", 1.0),
    ("m", 60.0),
    ("min", 60.0),
    ("mins", 60.0),
    ("minute", 60.0),
    ("minutes", 60.0),
    ("h", 3600.0),
    ("hr", 3600.0),
    ("hrs", 3600.0),
];

/// Seconds per unit `unit` (lower case), hours' long names included.
fn unit_scale(unit: &str) -> Option<f64> {
    match unit {
        "" => Some(1.0),
        "hour" | "hours" => Some(3600.0),
        _ => UNITS.iter().find(|(n, _)| *n == unit).map(|&(_, s)| s),
    }
}

/// Whether `word` is a unit on its own (`hours`, `min`): `--duration 4 hours` typed as two
/// arguments is joined by the command line before parsing.
pub fn is_duration_unit(word: &str) -> bool {
    !word.is_empty() && unit_scale(&word.to_ascii_lowercase()).is_some()
}

/// Parse `100s`, `30m`, `4h`, `500ms`, `90 min`, `4 hours` or plain seconds into seconds.
pub fn parse_duration(text: &str) -> Result<f64> {
    let t = text.trim();
    // The unit is the trailing letters (`1e3s`: the `e` is the number's).
    let split = t
        .char_indices()
        .rev()
        .take_while(|(_, c)| c.is_ascii_alphabetic())
        .last()
        .map_or(t.len(), |(i, _)| i);
    let (num, unit) = t.split_at(split);
    let Some(scale) = unit_scale(&unit.to_ascii_lowercase()) else {
        bail!("bad duration '{text}': unknown unit '{unit}'; expected {DURATION_FORMS}")
    };
    match num.trim().parse::<f64>() {
        // The product too: 1e308h overflows to inf, 1e-322ms underflows to 0.
        Ok(x) if x.is_finite() && x > 0.0 && (x * scale).is_finite() && x * scale > 0.0 => {
            Ok(x * scale)
        }
        Ok(x) if x.is_finite() && x > 0.0 => {
            bail!("bad duration '{text}': out of range; expected {DURATION_FORMS}")
        }
        // `1e400` parses, to ∞: a number, only too large for one.
        Ok(x) if x == f64::INFINITY && !num.trim().to_ascii_lowercase().contains("inf") => {
            bail!("bad duration '{text}': beyond what a number holds (about 1.8e308); expected {DURATION_FORMS}")
        }
        _ => bail!("bad duration '{text}': expected a positive number, {DURATION_FORMS}"),
    }
}

/// How a duration is written: every duration the program shows or writes goes through
/// [`format_duration`] in one of these.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DurationStyle {
    /// As typed (`--duration`), the shortest of `4h`, `30m`, `100s`, `0.5s`.
    Typed,
    /// A status line's clock of plant time, to a tenth of a second: `1:02:03.4`, or `2:03.4`
    /// under an hour (below zero: `0:00.0`).
    Clock,
    /// A clock to the second with the hours always: `3:59:40` (a figure's time axis; not
    /// finite: empty).
    ClockSeconds,
    /// A clock to the minute: `0:30` is half an hour (a figure's hours axis; not finite:
    /// empty).
    ClockMinutes,
    /// In words, to the second under a minute and to the minute above: `45 s`, `12 min`,
    /// `2 h 5 min` (a forecast; not finite: `∞`).
    Words,
}

/// `seconds` written in `style` (see [`DurationStyle`] for each shape).
pub fn format_duration(seconds: f64, style: DurationStyle) -> String {
    match style {
        DurationStyle::Typed => typed(seconds),
        DurationStyle::Clock => {
            let tenths = (seconds.max(0.0) * 10.0).round() as u64;
            let (h, m, s) = hms(tenths / 10);
            let t = tenths % 10;
            if h > 0 {
                format!("{h}:{m:02}:{s:02}.{t}")
            } else {
                format!("{m}:{s:02}.{t}")
            }
        }
        _ if !seconds.is_finite() && style != DurationStyle::Words => String::new(),
        DurationStyle::ClockSeconds => {
            let (h, m, s) = hms(seconds.round().max(0.0) as u64);
            format!("{h}:{m:02}:{s:02}")
        }
        DurationStyle::ClockMinutes => {
            let minutes = (seconds / 60.0).round().max(0.0) as u64;
            format!("{}:{:02}", minutes / 60, minutes % 60)
        }
        DurationStyle::Words => words(seconds),
    }
}

/// Whole seconds as hours, minutes and seconds.
fn hms(total: u64) -> (u64, u64, u64) {
    (total / 3600, (total / 60) % 60, total % 60)
}

fn typed(seconds: f64) -> String {
    // As `{}` writes it, but in exponent form where that would be a wall of digits (an
    // error echoing `--duration 1e300s` once printed 297 of them); parse_duration reads both.
    let number = |x: f64| {
        if x == 0.0 || (1e-6..1e15).contains(&x.abs()) {
            format!("{x}")
        } else {
            format!("{x:e}")
        }
    };
    if seconds >= 3600.0 && (seconds / 3600.0).fract() == 0.0 {
        format!("{}h", number(seconds / 3600.0))
    } else if seconds >= 60.0 && (seconds / 60.0).fract() == 0.0 {
        format!("{}m", number(seconds / 60.0))
    } else {
        format!("{}s", number(seconds))
    }
}

fn words(seconds: f64) -> String {
    if !seconds.is_finite() {
        return "∞".into();
    }
    let s = seconds.max(0.0);
    if s < 60.0 {
        return format!("{s:.0} s");
    }
    let m = (s / 60.0).round() as u64;
    if m < 60 {
        format!("{m} min")
    } else {
        format!("{} h {} min", m / 60, m % 60)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_readings() {
        let clock = |s| format_duration(s, DurationStyle::Clock);
        assert_eq!(clock(0.0), "0:00.0");
        assert_eq!(clock(83.46), "1:23.5");
        assert_eq!(clock(59.96), "1:00.0", "a tenth rounds up into the minute");
        assert_eq!(clock(4.0 * 3600.0 + 61.0), "4:01:01.0");
        assert_eq!(clock(-3.0), "0:00.0");
    }

    #[test]
    fn axis_clocks() {
        let secs = |s| format_duration(s, DurationStyle::ClockSeconds);
        let mins = |s| format_duration(s, DurationStyle::ClockMinutes);
        assert_eq!(secs(14380.0), "3:59:40");
        assert_eq!(secs(59.6), "0:01:00");
        assert_eq!(secs(-0.0), "0:00:00");
        assert_eq!(mins(1800.0), "0:30");
        assert_eq!(mins(5.0 * 3600.0 + 89.6), "5:01", "to the nearest minute");
        assert_eq!(mins(-20.0), "0:00");
        for style in [DurationStyle::ClockSeconds, DurationStyle::ClockMinutes] {
            assert_eq!(format_duration(f64::NAN, style), "");
            assert_eq!(format_duration(f64::INFINITY, style), "");
        }
    }

    #[test]
    fn durations_in_words() {
        let words = |s| format_duration(s, DurationStyle::Words);
        assert_eq!(words(44.6), "45 s");
        assert_eq!(words(-5.0), "0 s");
        assert_eq!(words(59.4), "59 s");
        assert_eq!(words(60.0), "1 min");
        assert_eq!(words(3569.0), "59 min");
        assert_eq!(words(3570.0), "1 h 0 min", "rounded to the minute first");
        assert_eq!(words(8040.0), "2 h 14 min");
        assert_eq!(words(f64::INFINITY), "∞");
        assert_eq!(words(f64::NAN), "∞");
    }

    #[test]
    fn durations() {
        assert_eq!(parse_duration("100s").unwrap(), 100.0);
        assert_eq!(parse_duration("30m").unwrap(), 1800.0);
        assert_eq!(parse_duration("4h").unwrap(), 14400.0);
        assert_eq!(parse_duration("250ms").unwrap(), 0.25);
        assert_eq!(parse_duration("12").unwrap(), 12.0);
        // Issue 27: the unit as a word, with or without a space.
        for (text, want) in [
            ("4 h", 14400.0),
            ("4hours", 14400.0),
            ("4 hours", 14400.0),
            ("4hr", 14400.0),
            ("1 Hour", 3600.0),
            ("90 min", 5400.0),
            ("90mins", 5400.0),
            ("20 sec", 20.0),
            ("1e3s", 1000.0),
            ("2 minutes", 120.0),
            ("5 ms", 5e-3),
        ] {
            assert_eq!(parse_duration(text).unwrap(), want, "{text}");
        }
        assert!(is_duration_unit("hours") && is_duration_unit("MIN") && !is_duration_unit(""));
        assert!(!is_duration_unit("compare") && !is_duration_unit("4h"));
        let err = parse_duration("4 weeks").unwrap_err().to_string();
        assert!(
            err.contains("unknown unit 'weeks'") && err.contains("4 hours"),
            "{err}"
        );
        for huge in ["1e400", "1e400s"] {
            let err = parse_duration(huge).unwrap_err().to_string();
            assert!(err.contains("beyond what a number holds"), "{err}");
        }
        for bad in ["", "h", "-1s", "4d", "nan", "inf", "4 h s", "h4"] {
            assert!(parse_duration(bad)
                .unwrap_err()
                .to_string()
                .contains("500ms"));
        }
        let typed = |s| format_duration(s, DurationStyle::Typed);
        assert_eq!(typed(14400.0), "4h");
        assert_eq!(typed(1800.0), "30m");
        assert_eq!(typed(100.0), "100s");
        assert_eq!(typed(90.0), "90s", "not a whole number of minutes");
        assert_eq!(typed(0.5), "0.5s");
        // Past 15 digits or below a millionth: exponent form, which reads back the same.
        for (s, text) in [(1e300, "2.777777777777778e296h"), (1e-300, "1e-300s")] {
            assert_eq!(typed(s), text);
            assert_eq!(parse_duration(text).unwrap(), s);
        }
    }
}

//! Durations as users type them (`100s`, `30m`, `4h`) and as status lines print them
//! (`4h`, `1:02:03.4`). Below everything that reads or shows a time.

use anyhow::{bail, Result};

/// The forms a duration accepts.
pub const DURATION_FORMS: &str =
    "a number with a unit: 500ms, 100s, 30m, 4h (or plain seconds: 100)";

/// Parse `100s`, `30m`, `4h`, `500ms` or plain seconds into seconds.
pub fn parse_duration(text: &str) -> Result<f64> {
    let t = text.trim();
    let (num, scale) = if let Some(n) = t.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = t.strip_suffix('s') {
        (n, 1.0)
    } else if let Some(n) = t.strip_suffix('m') {
        (n, 60.0)
    } else if let Some(n) = t.strip_suffix('h') {
        (n, 3600.0)
    } else {
        (t, 1.0)
    };
    match num.trim().parse::<f64>() {
        // The product too: 1e308h overflows to inf, 1e-322ms underflows to 0.
        Ok(x) if x.is_finite() && x > 0.0 && (x * scale).is_finite() && x * scale > 0.0 => {
            Ok(x * scale)
        }
        Ok(x) if x.is_finite() && x > 0.0 => {
            bail!("bad duration '{text}': out of range; expected {DURATION_FORMS}")
        }
        _ => bail!("bad duration '{text}': expected a positive number, {DURATION_FORMS}"),
    }
}

/// Seconds as the shortest of `4h`, `30m`, `100s`, `0.5s`.
pub fn format_duration(seconds: f64) -> String {
    if seconds >= 3600.0 && (seconds / 3600.0).fract() == 0.0 {
        format!("{}h", seconds / 3600.0)
    } else if seconds >= 60.0 && (seconds / 60.0).fract() == 0.0 {
        format!("{}m", seconds / 60.0)
    } else {
        format!("{seconds}s")
    }
}

/// A clock reading of plant time for status lines: `1:02:03.4` (h:mm:ss.s) or `2:03.4`.
pub fn format_clock(seconds: f64) -> String {
    let tenths = (seconds.max(0.0) * 10.0).round() as u64;
    let (h, rem) = (tenths / 36_000, tenths % 36_000);
    let (m, rem) = (rem / 600, rem % 600);
    let (s, t) = (rem / 10, rem % 10);
    if h > 0 {
        format!("{h}:{m:02}:{s:02}.{t}")
    } else {
        format!("{m}:{s:02}.{t}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_readings() {
        assert_eq!(format_clock(0.0), "0:00.0");
        assert_eq!(format_clock(83.46), "1:23.5");
        assert_eq!(format_clock(4.0 * 3600.0 + 61.0), "4:01:01.0");
    }

    #[test]
    fn durations() {
        assert_eq!(parse_duration("100s").unwrap(), 100.0);
        assert_eq!(parse_duration("30m").unwrap(), 1800.0);
        assert_eq!(parse_duration("4h").unwrap(), 14400.0);
        assert_eq!(parse_duration("250ms").unwrap(), 0.25);
        assert_eq!(parse_duration("12").unwrap(), 12.0);
        for bad in ["", "h", "-1s", "4d", "nan"] {
            assert!(parse_duration(bad)
                .unwrap_err()
                .to_string()
                .contains("500ms"));
        }
        assert_eq!(format_duration(14400.0), "4h");
        assert_eq!(format_duration(1800.0), "30m");
        assert_eq!(format_duration(100.0), "100s");
    }
}

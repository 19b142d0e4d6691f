//! Reference and excitation signals typed by users (`sine:0.5@0.5+step:0.2`) and their
//! sample-by-sample generator. Below everything that uses them: the runner's reference, the
//! identification input and `openloop` all read the same SPEC.

use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

use anyhow::{bail, Result};

/// The forms a signal SPEC accepts, for error messages and `--help`.
pub const SIGNAL_FORMS: &str =
    "step:AMP, sine:AMP@FREQ_HZ, or a sum joined by '+' (e.g. sine:0.3@0.5+sine:0.2@0.1)";

/// One term of a signal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Term {
    /// A constant from t = 0 on.
    Step { amp: f64 },
    /// amp·sin(2π·freq_hz·t).
    Sine { amp: f64, freq_hz: f64 },
}

/// A sum of steps and sines, evaluated at time t (s).
#[derive(Debug, Clone, PartialEq)]
pub struct Signal {
    pub terms: Vec<Term>,
}

impl Signal {
    pub fn at(&self, t: f64) -> f64 {
        self.terms
            .iter()
            .map(|term| match *term {
                Term::Step { amp } => amp,
                Term::Sine { amp, freq_hz } => amp * (2.0 * PI * freq_hz * t).sin(),
            })
            .sum()
    }

    /// Largest |value| the signal can reach (sum of amplitudes).
    pub fn peak(&self) -> f64 {
        self.terms
            .iter()
            .map(|t| match *t {
                Term::Step { amp } | Term::Sine { amp, .. } => amp.abs(),
            })
            .sum()
    }

    /// The highest frequency of its sines, Hz (0 for steps only).
    pub fn max_freq_hz(&self) -> f64 {
        self.terms
            .iter()
            .map(|t| match *t {
                Term::Step { .. } => 0.0,
                Term::Sine { freq_hz, .. } => freq_hz,
            })
            .fold(0.0, f64::max)
    }

    /// A signal within a profile key's range: a peak of at most `max_peak` (in `unit`) and
    /// frequencies of at most `max_freq_hz`; the message says which is exceeded. (Parsed
    /// amplitudes are finite; a sum of them that overflows is ∞, and refused.)
    pub fn check_range(&self, max_peak: f64, unit: &str, max_freq_hz: f64) -> Result<(), String> {
        let short = |x: f64| {
            if x == 0.0 || (1e-3..1e5).contains(&x.abs()) {
                format!("{x}")
            } else {
                format!("{x:e}")
            }
        };
        let peak = self.peak();
        if peak > max_peak {
            return Err(format!(
                "peak {} {unit} (the sum of the amplitudes) exceeds {} {unit}",
                short(peak),
                short(max_peak)
            ));
        }
        let f = self.max_freq_hz();
        if f > max_freq_hz {
            return Err(format!(
                "a frequency of {} Hz exceeds {} Hz",
                short(f),
                short(max_freq_hz)
            ));
        }
        Ok(())
    }
}

/// A signal sampled at t = k·h, k = 0, 1, 2, … without a `sin` per term per sample: each sine
/// is a phasor rotated by ωh every step, re-anchored on the exact value every
/// [`SignalGen::REANCHOR`] steps so rounding cannot drift (the two agree to ~1e-13).
#[derive(Debug, Clone)]
pub struct SignalGen {
    signal: Signal,
    h: f64,
    k: u64,
    constant: f64,
    /// Per sine: amplitude, (cos, sin) of the present phase, (cos, sin) of ωh.
    phasors: Vec<(f64, [f64; 2], [f64; 2])>,
}

impl SignalGen {
    pub const REANCHOR: u64 = 1024;

    pub fn new(signal: &Signal, h: f64) -> SignalGen {
        let mut g = SignalGen {
            signal: signal.clone(),
            h,
            k: 0,
            constant: 0.0,
            phasors: Vec::new(),
        };
        for term in &signal.terms {
            match *term {
                Term::Step { amp } => g.constant += amp,
                Term::Sine { amp, freq_hz } => {
                    let wh = 2.0 * PI * freq_hz * h;
                    g.phasors.push((amp, [1.0, 0.0], [wh.cos(), wh.sin()]));
                }
            }
        }
        g
    }

    /// The value at t = k·h for the present k, then advance k.
    #[inline]
    pub fn next_value(&mut self) -> f64 {
        if self.k.is_multiple_of(Self::REANCHOR) && self.k > 0 {
            self.reanchor();
        }
        let mut value = self.constant;
        for (amp, [c, s], [cr, sr]) in &mut self.phasors {
            value += *amp * *s;
            let (c2, s2) = (*c * *cr - *s * *sr, *s * *cr + *c * *sr);
            *c = c2;
            *s = s2;
        }
        self.k += 1;
        value
    }

    /// Every phasor back on the exact phase of the present k.
    #[cold]
    fn reanchor(&mut self) {
        let t = self.k as f64 * self.h;
        let mut i = 0;
        for term in &self.signal.terms {
            if let Term::Sine { freq_hz, .. } = *term {
                let phase = 2.0 * PI * freq_hz * t;
                self.phasors[i].1 = [phase.cos(), phase.sin()];
                i += 1;
            }
        }
    }
}

fn number(text: &str, what: &str, spec: &str) -> Result<f64> {
    match text.trim().parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => bail!(
            "bad signal '{spec}': {what} '{text}' is not a number; accepted forms: {SIGNAL_FORMS}"
        ),
    }
}

/// The terms of a sum, split at each '+' that is not the sign of a number's exponent
/// (`sine:5e+1@0.5` is one term).
fn split_terms(spec: &str) -> Vec<&str> {
    let bytes = spec.as_bytes();
    let mut parts = Vec::new();
    let mut start = 0;
    for (i, &b) in bytes.iter().enumerate() {
        let exponent_sign = i >= 2
            && matches!(bytes[i - 1], b'e' | b'E')
            && (bytes[i - 2].is_ascii_digit() || bytes[i - 2] == b'.');
        if b == b'+' && !exponent_sign {
            parts.push(&spec[start..i]);
            start = i + 1;
        }
    }
    parts.push(&spec[start..]);
    parts
}

impl FromStr for Signal {
    type Err = anyhow::Error;

    fn from_str(spec: &str) -> Result<Self> {
        let mut terms = Vec::new();
        for part in split_terms(spec) {
            let part = part.trim();
            let Some((kind, args)) = part.split_once(':') else {
                bail!(
                    "bad signal '{spec}': term '{part}' has no ':'; accepted forms: {SIGNAL_FORMS}"
                );
            };
            let term = match kind.trim() {
                "step" => Term::Step {
                    amp: number(args, "amplitude", spec)?,
                },
                "sine" => {
                    let Some((amp, freq)) = args.split_once('@') else {
                        bail!("bad signal '{spec}': sine needs AMP@FREQ_HZ; accepted forms: {SIGNAL_FORMS}");
                    };
                    let freq_hz = number(freq, "frequency", spec)?;
                    if freq_hz <= 0.0 {
                        bail!("bad signal '{spec}': frequency must be > 0 Hz; accepted forms: {SIGNAL_FORMS}");
                    }
                    Term::Sine {
                        amp: number(amp, "amplitude", spec)?,
                        freq_hz,
                    }
                }
                other => bail!(
                    "bad signal '{spec}': unknown term '{other}'; accepted forms: {SIGNAL_FORMS}"
                ),
            };
            terms.push(term);
        }
        Ok(Signal { terms })
    }
}

impl fmt::Display for Signal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, term) in self.terms.iter().enumerate() {
            if i > 0 {
                f.write_str("+")?;
            }
            match term {
                Term::Step { amp } => write!(f, "step:{amp}")?,
                Term::Sine { amp, freq_hz } => write!(f, "sine:{amp}@{freq_hz}")?,
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_sums_of_sines_and_steps() {
        let s: Signal = "sine:0.5@0.5 + sine:0.5@0.1+step:0.2".parse().unwrap();
        assert_eq!(s.terms.len(), 3);
        assert!((s.at(0.5) - (0.5 + 0.5 * (0.1 * PI).sin() + 0.2)).abs() < 1e-12);
        assert_eq!(s.to_string().parse::<Signal>().unwrap(), s);
        assert!((s.peak() - 1.2).abs() < 1e-12);
    }

    #[test]
    fn an_exponents_plus_sign_is_not_a_term_separator() {
        let s: Signal = "sine:5e+1@0.5".parse().unwrap();
        assert_eq!(s, "sine:50@0.5".parse().unwrap());
        let s: Signal = "sine:1.e+0@2E+0+step:1e+1 + step:2".parse().unwrap();
        assert_eq!(s, "sine:1@2+step:10+step:2".parse().unwrap());
        // An exponent without its digits is refused, not split.
        assert!("sine:1@1e+".parse::<Signal>().is_err());
    }

    #[test]
    fn bad_signals_show_the_accepted_forms() {
        for bad in [
            "", "sine:1", "sine:x@1", "ramp:1", "sine:1@0", "step:", "step:inf",
        ] {
            let err = bad.parse::<Signal>().unwrap_err().to_string();
            assert!(err.contains("accepted forms"), "{bad}: {err}");
        }
    }

    #[test]
    fn generator_matches_direct_evaluation() {
        let sig: Signal = "sine:0.5@0.5+sine:0.5@0.1+step:0.2".parse().unwrap();
        let mut g = SignalGen::new(&sig, 1e-3);
        for k in 0..200_000u64 {
            let v = g.next_value();
            let want = sig.at(k as f64 * 1e-3);
            assert!((v - want).abs() < 1e-11, "k = {k}: {v} vs {want}");
        }
    }
}

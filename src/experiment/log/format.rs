//! Number formatting for the CSV log: fixed-point digits (scale, round, `itoa`) into a
//! reused buffer, and a compact 6-significant-digit form for θ̂ and trace(P).
//!
//! Every format has a matching `round_*` function that returns exactly the `f64` the reader
//! parses back from the text (bit for bit), so a live run can feed its metrics with the same
//! numbers a replay will read. Why that holds: the text is the exact decimal `m·10^p` with an
//! integer `|m| < 2^53` and `|p| <= 22`, so a correctly rounded parse gives the `f64` nearest
//! to `m·10^p`; `m as f64 * 10^p` (or `/ 10^-p`) is one correctly rounded IEEE operation on two
//! exact operands and gives that same nearest `f64`.

/// Exact powers of ten as `f64` (10^0 … 10^22 are exactly representable).
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// Largest number of decimals the fixed-point form supports.
pub const MAX_DECIMALS: u32 = 15;
/// Largest number of significant digits the compact form supports.
pub const MAX_SIG_DIGITS: u32 = 15;

/// |m| must stay below this (2^51): exact as an integer, and small enough that formatting a
/// rounded value again gives the same text (the two roundings err by < 0.25 here).
const FIXED_LIMIT: f64 = 2_251_799_813_685_248.0;

/// |x| below this or at/above `SIG_HI` is written in exact shortest form instead of digits.
const SIG_LO: f64 = 1e-15;
const SIG_HI: f64 = 1e16;

/// The integer digits of `x` scaled by 10^decimals, or None when the fixed form cannot be
/// used (non-finite, or too large for an exact integer).
#[inline]
fn fixed_mantissa(x: f64, decimals: u32) -> Option<i64> {
    // f64::round: half away from zero; the cast is exact below 2^53.
    let m = (x * POW10[decimals as usize]).round();
    if m.abs() < FIXED_LIMIT {
        Some(m as i64)
    } else {
        None
    }
}

/// The `f64` that the log's fixed-point text of `x` with `decimals` decimals parses back to.
/// NaN stays NaN, infinities stay, negative zero becomes +0 (the log never writes `-0`), and
/// values too large for fixed point are written exactly, so they come back unchanged.
#[inline]
pub fn round_like_log(x: f64, decimals: u32) -> f64 {
    let decimals = decimals.min(MAX_DECIMALS);
    match fixed_mantissa(x, decimals) {
        // `+ 0.0` turns -0.0 into +0.0, as the text "0.00000" parses.
        Some(m) => m as f64 / POW10[decimals as usize] + 0.0,
        None => x + 0.0,
    }
}

/// Decimal exponent and mantissa of finite nonzero `a > 0` with `sig` significant digits:
/// `a ≈ m · 10^(e10 + 1 - sig)` with `10^(sig-1) <= m < 10^sig`. None outside the compact
/// range (the caller writes those exactly).
#[inline]
fn sig_mantissa(a: f64, sig: u32) -> Option<(u64, i32)> {
    if !(SIG_LO..SIG_HI).contains(&a) {
        return None;
    }
    let lo = POW10[sig as usize - 1];
    let hi = POW10[sig as usize];
    // Estimate floor(log10 a) from the binary exponent, then correct it.
    let e2 = ((a.to_bits() >> 52) & 0x7ff) as i32 - 1023;
    let mut e10 = ((e2 as f64) * std::f64::consts::LOG10_2).floor() as i32;
    for _ in 0..4 {
        let p = e10 + 1 - sig as i32;
        if !(-22..=22).contains(&p) {
            return None;
        }
        let scaled = if p <= 0 {
            a * POW10[(-p) as usize]
        } else {
            a / POW10[p as usize]
        };
        let m = scaled.round();
        if m >= hi {
            e10 += 1;
        } else if m < lo {
            e10 -= 1;
        } else {
            return Some((m as u64, p));
        }
    }
    None
}

/// The `f64` that the log's compact text of `x` with `sig` significant digits parses back to
/// (NaN, infinities and zero as for [`round_like_log`]).
#[inline]
pub fn round_sig_like_log(x: f64, sig: u32) -> f64 {
    let sig = sig.clamp(1, MAX_SIG_DIGITS);
    if x == 0.0 || !x.is_finite() {
        return x + 0.0;
    }
    match sig_mantissa(x.abs(), sig) {
        Some((m, p)) => {
            let v = if p >= 0 {
                m as f64 * POW10[p as usize]
            } else {
                m as f64 / POW10[(-p) as usize]
            };
            if x < 0.0 {
                -v
            } else {
                v
            }
        }
        None => x,
    }
}

/// Appends formatted numbers to a reused byte buffer.
pub struct NumWriter {
    itoa: itoa::Buffer,
}

impl Default for NumWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl NumWriter {
    pub fn new() -> NumWriter {
        NumWriter {
            itoa: itoa::Buffer::new(),
        }
    }

    #[inline]
    pub fn uint(&mut self, out: &mut Vec<u8>, x: u64) {
        out.extend_from_slice(self.itoa.format(x).as_bytes());
    }

    /// Non-finite values: `NaN`, `inf`, `-inf` (read by pandas and by Rust's parser).
    #[inline]
    fn non_finite(out: &mut Vec<u8>, x: f64) {
        out.extend_from_slice(if x.is_nan() {
            b"NaN"
        } else if x > 0.0 {
            b"inf"
        } else {
            b"-inf"
        });
    }

    /// Exact shortest round-trip form (`1e300`), for values the digit forms cannot hold.
    #[cold]
    fn exact(out: &mut Vec<u8>, x: f64) {
        use std::io::Write;
        // Writing into a Vec cannot fail.
        let _ = write!(out, "{:e}", x + 0.0);
    }

    /// `x` with exactly `decimals` decimals (`-12.30000`), never `-0.00000`.
    #[inline]
    pub fn fixed(&mut self, out: &mut Vec<u8>, x: f64, decimals: u32) {
        let decimals = decimals.min(MAX_DECIMALS);
        if !x.is_finite() {
            return Self::non_finite(out, x);
        }
        let Some(m) = fixed_mantissa(x, decimals) else {
            return Self::exact(out, x);
        };
        if m < 0 {
            out.push(b'-');
        }
        let digits = self.itoa.format(m.unsigned_abs()).as_bytes();
        let d = decimals as usize;
        if d == 0 {
            out.extend_from_slice(digits);
        } else if digits.len() > d {
            let (int, frac) = digits.split_at(digits.len() - d);
            out.extend_from_slice(int);
            out.push(b'.');
            out.extend_from_slice(frac);
        } else {
            out.extend_from_slice(b"0.");
            out.extend(std::iter::repeat_n(b'0', d - digits.len()));
            out.extend_from_slice(digits);
        }
    }

    /// `x` with `sig` significant digits, trailing zeros dropped: plain decimals for
    /// 1e-4 <= |x| < 1e6 (`0.00123457`, `12.5`, `4`), else `1.23457e7` / `2.5e-5`.
    #[inline]
    pub fn sig(&mut self, out: &mut Vec<u8>, x: f64, sig: u32) {
        let sig = sig.clamp(1, MAX_SIG_DIGITS);
        if !x.is_finite() {
            return Self::non_finite(out, x);
        }
        if x == 0.0 {
            out.push(b'0');
            return;
        }
        let Some((m, p)) = sig_mantissa(x.abs(), sig) else {
            return Self::exact(out, x);
        };
        if x < 0.0 {
            out.push(b'-');
        }
        let digits = self.itoa.format(m).as_bytes();
        debug_assert_eq!(digits.len(), sig as usize);
        // Significant digits without trailing zeros (the first digit is never 0).
        let keep = digits.iter().rposition(|&c| c != b'0').map_or(1, |i| i + 1);
        let e10 = p + sig as i32 - 1;
        if (-4..6).contains(&e10) {
            let int_len = e10 + 1; // digits before the point (<= 0: none)
            if int_len <= 0 {
                out.extend_from_slice(b"0.");
                out.extend(std::iter::repeat_n(b'0', (-int_len) as usize));
                out.extend_from_slice(&digits[..keep]);
            } else {
                let int_len = int_len as usize;
                if int_len >= keep {
                    out.extend_from_slice(&digits[..keep]);
                    out.extend(std::iter::repeat_n(b'0', int_len - keep));
                } else {
                    out.extend_from_slice(&digits[..int_len]);
                    out.push(b'.');
                    out.extend_from_slice(&digits[int_len..keep]);
                }
            }
        } else {
            out.push(digits[0]);
            if keep > 1 {
                out.push(b'.');
                out.extend_from_slice(&digits[1..keep]);
            }
            out.push(b'e');
            if e10 < 0 {
                out.push(b'-');
            }
            out.extend_from_slice(self.itoa.format(e10.unsigned_abs()).as_bytes());
        }
    }
}

/// Parse a number cell. A fast exact path for the plain decimals the writer produces
/// (`-12.34567`: at most 19 digits, value below 2^53, at most 22 decimals) — one correctly
/// rounded division, so the result equals a correctly rounded parse — and `str::parse`
/// for everything else (exponents, `NaN`, `inf`, long digit strings).
#[inline]
pub fn parse_f64(cell: &[u8]) -> Option<f64> {
    let (neg, body) = match cell.first() {
        Some(b'-') => (true, &cell[1..]),
        _ => (false, cell),
    };
    let mut m: u64 = 0;
    let mut ndigits = 0usize;
    let mut decimals: Option<usize> = None;
    // At most 19 characters: at most 19 digits, so `m` cannot overflow a u64.
    let mut fast = !body.is_empty() && body.len() <= 19;
    if fast {
        for (i, &c) in body.iter().enumerate() {
            match c {
                b'0'..=b'9' => {
                    m = m * 10 + (c - b'0') as u64;
                    ndigits += 1;
                }
                b'.' if decimals.is_none() && i > 0 => decimals = Some(i),
                _ => {
                    fast = false;
                    break;
                }
            }
        }
    }
    if fast && ndigits > 0 && m < (1u64 << 53) {
        let d = decimals.map_or(0, |i| body.len() - i - 1);
        if d <= 22 {
            let v = m as f64 / POW10[d];
            return Some(if neg { -v } else { v });
        }
    }
    std::str::from_utf8(cell).ok()?.parse().ok()
}

/// Parse an unsigned integer cell (the `flags` column).
#[inline]
pub fn parse_u32(cell: &[u8]) -> Option<u32> {
    if cell.is_empty() || cell.len() > 10 {
        return None;
    }
    let mut v: u64 = 0;
    for &c in cell {
        if !c.is_ascii_digit() {
            return None;
        }
        v = v * 10 + (c - b'0') as u64;
    }
    u32::try_from(v).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixed(x: f64, d: u32) -> String {
        let mut out = Vec::new();
        NumWriter::new().fixed(&mut out, x, d);
        String::from_utf8(out).unwrap()
    }

    fn sig(x: f64, s: u32) -> String {
        let mut out = Vec::new();
        NumWriter::new().sig(&mut out, x, s);
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn fixed_forms() {
        assert_eq!(fixed(1.5, 5), "1.50000");
        assert_eq!(fixed(-0.000001, 5), "0.00000");
        assert_eq!(fixed(-0.0, 5), "0.00000");
        assert_eq!(fixed(-0.000006, 5), "-0.00001");
        assert_eq!(fixed(0.999999, 5), "1.00000");
        assert_eq!(fixed(-9.999996, 5), "-10.00000");
        assert_eq!(fixed(0.00042, 5), "0.00042");
        assert_eq!(fixed(14399.999, 6), "14399.999000");
        assert_eq!(fixed(f64::NAN, 5), "NaN");
        assert_eq!(fixed(f64::INFINITY, 5), "inf");
        assert_eq!(fixed(f64::NEG_INFINITY, 5), "-inf");
        assert_eq!(fixed(1e300, 5), "1e300");
        assert_eq!(fixed(-2.5e12, 5), "-2.5e12");
        assert_eq!(fixed(7.0, 0), "7");
    }

    #[test]
    fn sig_forms() {
        assert_eq!(sig(4.0, 6), "4");
        assert_eq!(sig(0.001, 6), "0.001");
        assert_eq!(sig(0.0012345678, 6), "0.00123457");
        assert_eq!(sig(12.5, 6), "12.5");
        assert_eq!(sig(10000.0, 6), "10000");
        assert_eq!(sig(123456.7, 6), "123457");
        assert_eq!(sig(999999.7, 6), "1e6");
        assert_eq!(sig(9.999999, 6), "10");
        assert_eq!(sig(0.0001, 6), "0.0001");
        assert_eq!(sig(0.00001234, 6), "1.234e-5");
        assert_eq!(sig(-3.25e7, 6), "-3.25e7");
        assert_eq!(sig(0.0, 6), "0");
        assert_eq!(sig(-0.0, 6), "0");
        assert_eq!(sig(f64::NAN, 6), "NaN");
        assert_eq!(sig(1e-300, 6), "1e-300");
        assert_eq!(sig(3e20, 6), "3e20");
    }

    /// xorshift: a dependency-free deterministic stream for property checks.
    fn rng(state: &mut u64) -> u64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *state
    }

    fn sample_values(n: usize) -> Vec<f64> {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut v = vec![
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.5,
            1e-5,
            5e-6,
            -5e-6,
            4.999995e-6,
            1e4,
            9999.999995,
            1e-3,
            0.0009999995,
            1e15,
            1e-15,
            1e16,
            4.5e10,
            4.6e10,
        ];
        for _ in 0..n {
            let r = rng(&mut s);
            let mant = (r >> 11) as f64 / (1u64 << 53) as f64;
            let exp = ((r & 0x3f) as i32) - 24; // 1e-24 … 1e39
            let sign = if r & 0x40 != 0 { -1.0 } else { 1.0 };
            v.push(sign * mant * 10f64.powi(exp));
            // Values near the physics' ranges, and exact ties of the rounding.
            v.push(sign * ((r % 2_000_000) as f64 * 1e-5 + 5e-6));
            v.push(f64::from_bits(r));
        }
        v
    }

    #[test]
    fn parse_of_text_equals_round_functions_bit_for_bit() {
        for x in sample_values(20_000) {
            for d in [0, 3, 5, 6] {
                let text = fixed(x, d);
                let back = parse_f64(text.as_bytes()).unwrap();
                let want = round_like_log(x, d);
                assert!(
                    back.to_bits() == want.to_bits() || (back.is_nan() && want.is_nan()),
                    "fixed {x:e} d={d}: '{text}' -> {back:e}, round_like_log {want:e}"
                );
                // Also equals std's correctly rounded parse (the fast path is exact).
                let std_back: f64 = text.parse().unwrap();
                assert!(std_back.to_bits() == back.to_bits() || back.is_nan());
                // Idempotent: the rounded value formats to the same text.
                assert_eq!(fixed(want, d), text, "fixed not idempotent for {x:e}");
            }
            for s in [1, 3, 6, 10] {
                let text = sig(x, s);
                let back = parse_f64(text.as_bytes()).unwrap();
                let want = round_sig_like_log(x, s);
                assert!(
                    back.to_bits() == want.to_bits() || (back.is_nan() && want.is_nan()),
                    "sig {x:e} s={s}: '{text}' -> {back:e}, round_sig_like_log {want:e}"
                );
                assert_eq!(sig(want, s), text, "sig not idempotent for {x:e}");
            }
        }
    }

    #[test]
    fn sig_keeps_six_digits() {
        for x in sample_values(5_000) {
            let r = round_sig_like_log(x, 6);
            if x.is_finite() && x != 0.0 && (1e-15..1e16).contains(&x.abs()) {
                assert!(((r - x) / x).abs() <= 5.0001e-6, "{x:e} -> {r:e}");
            }
        }
    }

    #[test]
    fn parse_cells() {
        assert_eq!(parse_f64(b"1.25"), Some(1.25));
        assert_eq!(parse_f64(b"-0.00001"), Some(-0.00001));
        assert_eq!(parse_f64(b"12"), Some(12.0));
        assert_eq!(parse_f64(b"1.5e3"), Some(1500.0));
        assert!(parse_f64(b"NaN").unwrap().is_nan());
        assert_eq!(parse_f64(b"-inf"), Some(f64::NEG_INFINITY));
        assert_eq!(
            parse_f64(b"12345678901234567890.5"),
            Some(12345678901234567890.5)
        );
        assert_eq!(parse_f64(b""), None);
        assert_eq!(parse_f64(b"-"), None);
        assert_eq!(parse_f64(b"."), None);
        assert_eq!(parse_f64(b"1.2.3"), None);
        assert_eq!(parse_f64(b"abc"), None);
        assert_eq!(parse_f64(b"1,2"), None);
        assert_eq!(parse_u32(b"17"), Some(17));
        assert_eq!(parse_u32(b"4294967295"), Some(u32::MAX));
        assert_eq!(parse_u32(b"4294967296"), None);
        assert_eq!(parse_u32(b"-1"), None);
        assert_eq!(parse_u32(b""), None);
    }
}

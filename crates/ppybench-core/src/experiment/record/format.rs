//! Number formatting for the CSV log: fixed-point digits (scale, round, integer digits) into
//! a reused buffer, and a compact 6-significant-digit form for θ̂ and trace(P).
//!
//! Every format has a matching `round_*` function that returns exactly the `f64` the reader
//! parses back from the text (bit for bit), so a live run can feed its metrics with the same
//! numbers a replay will read. Why that holds: the text is the exact decimal `m·10^p` with an
//! integer `|m| < 2^53` and `|p| <= 22`, so a correctly rounded parse gives the `f64` nearest
//! to `m·10^p`; `m as f64 * 10^p` (or `/ 10^-p`) is one correctly rounded IEEE operation on two
//! exact operands and gives that same nearest `f64`.
//!
//! Hand-written rather than `itoa` + `ryu`: formatting a run's rows measured 3.1× faster than
//! `itoa` + `ryu` with the same rounding (2.9–4.3×, median 3.6×, in eight later runs on a
//! shared 2-core machine; `ryu` alone 3.9–6.2×), and the reader built on the parser here
//! 1.8–2.4× faster than the `csv` crate (see the reader). Both alternatives are in
//! `benches/log.rs` (`cargo bench --bench log`). With the row's numbers in AVX2 lanes
//! ([`super::lanes`]) the log's writer formats 14.4 M rows in 1.22–1.26 s against `itoa` +
//! `ryu`'s 5.6–6.0 s (4.6–4.7×), and in 1.95 s on this file's scalar path alone
//! (`PPYBENCH_NO_AVX=1`; 3.0×).

use crate::numeric::round_even_small;

/// Exact powers of ten as `f64` (10^0 … 10^22 are exactly representable).
pub(super) const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// Largest number of decimals the fixed-point form supports.
pub const MAX_DECIMALS: u32 = 15;
/// Largest number of significant digits the compact form supports.
pub const MAX_SIG_DIGITS: u32 = 15;

/// |x|·10^decimals must stay below this (2^51 − 1/2): it rounds exactly there, to a mantissa
/// below 2^51 that is exact as an integer, and formatting a rounded value again gives the same
/// text (the two roundings err by < 0.25 here).
const FIXED_LIMIT: f64 = 2_251_799_813_685_247.5;

/// |x| below this or at/above `SIG_HI` is written in exact shortest form instead of digits.
pub(super) const SIG_LO: f64 = 1e-15;
pub(super) const SIG_HI: f64 = 1e16;

/// Room for one number on the fast paths: at most 21 characters (a sign, 16 digits and the
/// point; "-0.000" and 15 digits; a 20-digit integer), plus the junk of an 8-byte store.
pub const NUM_MAX: usize = 32;

/// round(a) half away from zero for 0 <= a < 2^62 (exact below 2^52), without a libm call (x86-64's baseline
/// has no rounding instruction): the fraction a − trunc(a) is exact in this range.
#[inline(always)]
fn round_pos(a: f64) -> u64 {
    // Through i64: x86-64 converts signed integers in one instruction, unsigned in several.
    let t = a as i64;
    (t + ((a - t as f64) >= 0.5) as i64) as u64
}

/// (negative, m) with |x|·10^decimals rounded to m (ties to even), or None when the fixed form
/// cannot be used (non-finite, or too large).
#[inline(always)]
fn fixed_mantissa(x: f64, decimals: u32) -> Option<(bool, u64)> {
    let scaled = x * POW10[decimals as usize];
    let a = scaled.abs();
    if a.is_nan() || a >= FIXED_LIMIT {
        return None;
    }
    let m = round_even_small(a);
    // `&`, not `&&`: the sign is random from row to row, a branch would mispredict.
    Some(((scaled < 0.0) & (m != 0.0), m as i64 as u64))
}

/// The `f64` that the log's fixed-point text of `x` with `decimals` decimals parses back to.
/// NaN stays NaN, infinities stay, negative zero becomes +0 (the log never writes `-0`), and
/// values too large for fixed point are written exactly, so they come back unchanged.
#[inline]
pub fn round_like_log(x: f64, decimals: u32) -> f64 {
    let p = POW10[decimals.min(MAX_DECIMALS) as usize];
    let scaled = x * p;
    if scaled.abs() < FIXED_LIMIT {
        // The same mantissa as `fixed_mantissa`, with its sign (zero as +0).
        round_even_small(scaled) / p
    } else {
        // `+ 0.0` turns -0.0 into +0.0, as the text "0" parses.
        x + 0.0
    }
}

/// Mantissa and decimal exponent of finite `a > 0` with `sig` significant digits:
/// `a ≈ m · 10^p` with `10^(sig-1) <= m < 10^sig` and |p| <= 22. None outside the compact
/// range (the caller writes those exactly).
#[inline(always)]
fn sig_mantissa(a: f64, sig: u32) -> Option<(u64, i32)> {
    if !(SIG_LO..SIG_HI).contains(&a) {
        return None;
    }
    let lo = POW10[sig as usize - 1];
    let hi = POW10[sig as usize];
    // floor(e2 · log10 2) by integer arithmetic: the estimate of floor(log10 a) is exact or
    // one too low; the loop corrects it.
    let e2 = ((a.to_bits() >> 52) & 0x7ff) as i32 - 1023;
    let mut e10 = (e2 * 78_913) >> 18;
    for _ in 0..3 {
        let p = e10 + 1 - sig as i32;
        if !(-22..=22).contains(&p) {
            return None;
        }
        let scaled = if p <= 0 {
            a * POW10[(-p) as usize]
        } else {
            a / POW10[p as usize]
        };
        let m = round_pos(scaled) as i64 as f64;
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
                m as i64 as f64 * POW10[p as usize]
            } else {
                m as i64 as f64 / POW10[(-p) as usize]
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

/// Powers of ten as integers, for splitting a fixed-point mantissa.
pub(super) const POW10_U64: [u64; 17] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
    10_000_000_000,
    100_000_000_000,
    1_000_000_000_000,
    10_000_000_000_000,
    100_000_000_000_000,
    1_000_000_000_000_000,
    10_000_000_000_000_000,
];

pub(super) const ONES: u64 = 0x0101_0101_0101_0101;

#[inline(always)]
pub(super) fn ndigits(m: u64) -> usize {
    if m < 10 {
        1
    } else {
        m.ilog10() as usize + 1
    }
}

/// The 8 decimal digits of `n < 10^8`, zero-padded, as byte values 0…9 with the first digit
/// in the lowest byte: a few multiplications instead of a chain of divisions (the lanes of
/// the word are split by 100, then by 10, all at once; no lane carries into another).
#[inline(always)]
pub(super) fn eight_digits(n: u64) -> u64 {
    let merged = (n / 10_000) | ((n % 10_000) << 32);
    let top = ((merged * 10_486) >> 20) & ((0x7F << 32) | 0x7F);
    let hundreds = ((merged - 100 * top) << 16) | top;
    let tens = ((hundreds * 103) >> 10) & (0x000F_000F_000F_000F);
    let ones = hundreds - 10 * tens;
    (ones << 8) | tens
}

/// Store the last `n` (1..=8) of the 8 digits of `m < 10^8` so that they end at `end`, as
/// one 8-byte store: up to 8 − n bytes past `end` get junk, which later writes replace.
#[inline(always)]
fn put_last(buf: &mut [u8], end: usize, m: u64, n: usize) {
    put_last_raw(buf, end, eight_digits(m), n);
}

/// [`put_last`] from the digits `raw` = `eight_digits(m)`, worked out already (four at a
/// time in the row writer's lanes, [`super::lanes`]).
#[inline(always)]
pub(super) fn put_last_raw(buf: &mut [u8], end: usize, raw: u64, n: usize) {
    let w = (raw >> (8 * (8 - n))) + 0x30 * ONES;
    buf[end - n..end - n + 8].copy_from_slice(&w.to_le_bytes());
}

/// The fixed form of a mantissa of at most two integer digits, `m < 10^(d + 2)`, with `d`
/// decimals (`two_int`: `m >= 10^(d + 1)`), from its digits `raw` = `eight_digits(m)`: the
/// digits with the point put in, one 8-byte store (needs `d + 3 <= 8` with two integer
/// digits, `d + 2 <= 8` with one; junk as for [`put_last`]). The sign as in [`put_fixed`].
#[inline(always)]
pub(super) fn put_fixed_short(
    buf: &mut [u8],
    pos: usize,
    neg: bool,
    raw: u64,
    two_int: bool,
    d: usize,
) -> usize {
    buf[pos] = b'-';
    let start = pos + neg as usize;
    let k = 1 + two_int as usize;
    // The k + d digits from byte 0, as ASCII.
    let a = (raw >> (8 * (8 - k - d))) + 0x30 * ONES;
    let int = a & ((1 << (8 * k)) - 1);
    let w = int | (u64::from(b'.') << (8 * k)) | ((a >> (8 * k)) << (8 * (k + 1)));
    buf[start..start + 8].copy_from_slice(&w.to_le_bytes());
    start + k + 1 + d
}

/// Store exactly `n` (1..=16) digits of `m < 10^n` (zero-padded) ending at `end`; junk as
/// for [`put_last`].
#[inline(always)]
fn put_digits(buf: &mut [u8], end: usize, m: u64, n: usize) {
    if n == 1 {
        // The common integer part ("0.", "4.") and flags ("0").
        buf[end - 1] = b'0' + m as u8;
    } else if n <= 8 {
        put_last(buf, end, m, n);
    } else {
        // The high part first: its junk falls where the low part goes.
        put_last(buf, end - 8, m / 100_000_000, n - 8);
        put_last(buf, end, m % 100_000_000, 8);
    }
}

/// Digits of any u64 by repeated division (for the rare long numbers).
#[cold]
fn put_digits_slow(buf: &mut [u8], end: usize, mut m: u64, n: usize) {
    for i in (end - n..end).rev() {
        buf[i] = b'0' + (m % 10) as u8;
        m /= 10;
    }
}

#[inline(always)]
pub(super) fn put_non_finite(buf: &mut [u8], pos: usize, x: f64) -> usize {
    let text: &[u8] = if x.is_nan() {
        b"NaN"
    } else if x > 0.0 {
        b"inf"
    } else {
        b"-inf"
    };
    buf[pos..pos + text.len()].copy_from_slice(text);
    pos + text.len()
}

/// Fixed form of `x` at `buf[pos..]` (needs NUM_MAX bytes of room); None: needs the exact
/// form.
#[inline(always)]
fn put_fixed(buf: &mut [u8], pos: usize, x: f64, decimals: u32) -> Option<usize> {
    if !x.is_finite() {
        return Some(put_non_finite(buf, pos, x));
    }
    let d = decimals.min(MAX_DECIMALS) as usize;
    let (neg, m) = fixed_mantissa(x, d as u32)?;
    // The common case (|x| < 100 at 5 decimals): one word of digits with the point put in.
    if (1..=6).contains(&d) && m < POW10_U64[(d + 2).min(7)] {
        let two_int = m >= POW10_U64[d + 1];
        return Some(put_fixed_short(buf, pos, neg, eight_digits(m), two_int, d));
    }
    let int = m / POW10_U64[d];
    let int_len = ndigits(int);
    // Without a sign the first digit overwrites the '-'.
    buf[pos] = b'-';
    let start = pos + neg as usize;
    put_digits(buf, start + int_len, int, int_len);
    if d == 0 {
        return Some(start + int_len);
    }
    buf[start + int_len] = b'.';
    let end = start + int_len + 1 + d;
    put_digits(buf, end, m % POW10_U64[d], d);
    Some(end)
}

/// Compact form of `x` with `sig` significant digits at `buf[pos..]`; None: needs the exact
/// form.
#[inline(always)]
fn put_sig(buf: &mut [u8], pos: usize, x: f64, sig: u32) -> Option<usize> {
    if !x.is_finite() {
        return Some(put_non_finite(buf, pos, x));
    }
    if x == 0.0 {
        buf[pos] = b'0';
        return Some(pos + 1);
    }
    let sig = sig.clamp(1, MAX_SIG_DIGITS) as usize;
    let (m, p) = sig_mantissa(x.abs(), sig as u32)?;
    if sig > 8 {
        return Some(put_sig_long(buf, pos, x < 0.0, m, p, sig));
    }
    Some(put_sig_raw(buf, pos, x < 0.0, eight_digits(m), p, sig))
}

/// The compact form of `m · 10^p` (`m` of `sig <= 8` digits, a mantissa of [`sig_mantissa`])
/// from its digits `raw` = `eight_digits(m)`, and its sign.
#[inline(always)]
pub(super) fn put_sig_raw(
    buf: &mut [u8],
    pos: usize,
    neg: bool,
    raw: u64,
    p: i32,
    sig: usize,
) -> usize {
    buf[pos] = b'-';
    let pos = pos + neg as usize;
    // m has sig digits, so raw is nonzero; its top zero bytes are m's trailing zeros.
    let keep = sig - (raw.leading_zeros() / 8) as usize;
    // m's digits from byte 0, as ASCII (bytes past `sig` become '0').
    let ascii = (raw >> (8 * (8 - sig))) + 0x30 * ONES;
    let e10 = p + sig as i32 - 1;
    if (-4..6).contains(&e10) {
        let int_len = e10 + 1; // digits before the point (<= 0: none)
        if int_len <= 0 {
            // 0.000ddd
            let z = (-int_len) as usize;
            buf[pos..pos + 8].copy_from_slice(b"0.000000");
            buf[pos + 2 + z..pos + 10 + z].copy_from_slice(&ascii.to_le_bytes());
            pos + 2 + z + keep
        } else {
            let int_len = int_len as usize;
            buf[pos..pos + 8].copy_from_slice(&ascii.to_le_bytes());
            if int_len >= keep {
                // ddd000: the word already holds the zeros.
                pos + int_len
            } else {
                // dd.ddd
                buf[pos + int_len] = b'.';
                let rest = ascii >> (8 * int_len);
                buf[pos + int_len + 1..pos + int_len + 9].copy_from_slice(&rest.to_le_bytes());
                pos + keep + 1
            }
        }
    } else {
        // d.ddde-x
        buf[pos..pos + 8].copy_from_slice(&ascii.to_le_bytes());
        let mut i = pos + 1;
        if keep > 1 {
            buf[pos + 1] = b'.';
            buf[pos + 2..pos + 10].copy_from_slice(&(ascii >> 8).to_le_bytes());
            i = pos + 1 + keep;
        }
        buf[i] = b'e';
        buf[i + 1] = b'-';
        i += 1 + (e10 < 0) as usize;
        let e = e10.unsigned_abs() as u64;
        let n = ndigits(e);
        put_digits(buf, i + n, e, n);
        i + n
    }
}

/// [`put_sig`] for more than 8 significant digits, digit by digit.
#[cold]
fn put_sig_long(buf: &mut [u8], pos: usize, neg: bool, mut m: u64, p: i32, sig: usize) -> usize {
    let mut pos = pos;
    if neg {
        buf[pos] = b'-';
        pos += 1;
    }
    let mut keep = sig;
    while keep > 1 && m.is_multiple_of(10) {
        m /= 10;
        keep -= 1;
    }
    let e10 = p + sig as i32 - 1;
    if (-4..6).contains(&e10) {
        let int_len = e10 + 1;
        if int_len <= 0 {
            let z = (-int_len) as usize;
            buf[pos] = b'0';
            buf[pos + 1] = b'.';
            buf[pos + 2..pos + 2 + z].fill(b'0');
            put_digits_slow(buf, pos + 2 + z + keep, m, keep);
            pos + 2 + z + keep
        } else {
            let int_len = int_len as usize;
            if int_len >= keep {
                put_digits_slow(buf, pos + keep, m, keep);
                buf[pos + keep..pos + int_len].fill(b'0');
                pos + int_len
            } else {
                let frac = keep - int_len;
                put_digits_slow(buf, pos + keep + 1, m % POW10_U64[frac], frac);
                buf[pos + int_len] = b'.';
                put_digits_slow(buf, pos + int_len, m / POW10_U64[frac], int_len);
                pos + keep + 1
            }
        }
    } else {
        put_digits_slow(buf, pos + keep + 1, m, keep);
        // Move the first digit in front of the point.
        buf[pos] = buf[pos + 1];
        let mut i = pos + 1;
        if keep > 1 {
            buf[pos + 1] = b'.';
            i = pos + keep + 1;
        }
        buf[i] = b'e';
        i += 1;
        if e10 < 0 {
            buf[i] = b'-';
            i += 1;
        }
        let e = e10.unsigned_abs() as u64;
        let n = ndigits(e);
        put_digits_slow(buf, i + n, e, n);
        i + n
    }
}

#[inline(always)]
fn put_uint(buf: &mut [u8], pos: usize, x: u64) -> usize {
    let n = ndigits(x);
    if n <= 16 {
        put_digits(buf, pos + n, x, n);
    } else {
        put_digits_slow(buf, pos + n, x, n);
    }
    pos + n
}

/// Writes numbers one after another into a byte slice with room, or remembers that one of
/// them needs the exact (slow) form.
pub struct Cursor<'a> {
    pub buf: &'a mut [u8],
    pub pos: usize,
    pub ok: bool,
}

impl Cursor<'_> {
    #[inline(always)]
    pub fn byte(&mut self, b: u8) {
        self.buf[self.pos] = b;
        self.pos += 1;
    }

    #[inline(always)]
    pub fn fixed(&mut self, x: f64, decimals: u32) {
        match put_fixed(self.buf, self.pos, x, decimals) {
            Some(p) => self.pos = p,
            None => self.ok = false,
        }
    }

    #[inline(always)]
    pub fn sig(&mut self, x: f64, sig: u32) {
        match put_sig(self.buf, self.pos, x, sig) {
            Some(p) => self.pos = p,
            None => self.ok = false,
        }
    }

    #[inline(always)]
    pub fn uint(&mut self, x: u64) {
        self.pos = put_uint(self.buf, self.pos, x);
    }
}

/// Appends single formatted numbers to a byte buffer (rows use the faster
/// [`crate::experiment::record::Record::write_row`]).
#[derive(Debug, Default, Clone, Copy)]
pub struct NumWriter;

impl NumWriter {
    pub fn new() -> NumWriter {
        NumWriter
    }

    /// Exact shortest round-trip form (`1e300`), for values the digit forms cannot hold.
    #[cold]
    fn exact(out: &mut Vec<u8>, x: f64) {
        use std::io::Write;
        // Writing into a Vec cannot fail.
        let _ = write!(out, "{:e}", x + 0.0);
    }

    pub fn uint(&mut self, out: &mut Vec<u8>, x: u64) {
        let mut buf = [0u8; NUM_MAX];
        let n = put_uint(&mut buf, 0, x);
        out.extend_from_slice(&buf[..n]);
    }

    /// `x` with exactly `decimals` decimals (`-12.30000`), never `-0.00000`; `NaN`, `inf`,
    /// `-inf`; the exact shortest form (`1e300`) when too large for fixed point.
    pub fn fixed(&mut self, out: &mut Vec<u8>, x: f64, decimals: u32) {
        let mut buf = [0u8; NUM_MAX];
        match put_fixed(&mut buf, 0, x, decimals) {
            Some(n) => out.extend_from_slice(&buf[..n]),
            None => Self::exact(out, x),
        }
    }

    /// `x` with `sig` significant digits, trailing zeros dropped: plain decimals for
    /// 1e-4 <= |x| < 1e6 (`0.00123457`, `12.5`, `4`), else `1.23457e7` / `2.5e-5`; exact
    /// shortest form outside 1e-15 … 1e16.
    pub fn sig(&mut self, out: &mut Vec<u8>, x: f64, sig: u32) {
        let mut buf = [0u8; NUM_MAX];
        match put_sig(&mut buf, 0, x, sig) {
            Some(n) => out.extend_from_slice(&buf[..n]),
            None => Self::exact(out, x),
        }
    }
}

/// The 8 bytes at `line[i..]` as a little-endian word (first byte lowest), zero-padded past
/// the end of the line (0 is not a digit). `PADDED`: the caller guarantees 8 readable bytes
/// past the logical end, so there is no tail case.
#[inline(always)]
fn load8<const PADDED: bool>(line: &[u8], i: usize) -> u64 {
    if PADDED || i + 8 <= line.len() {
        let mut b = [0u8; 8];
        b.copy_from_slice(&line[i..i + 8]);
        u64::from_le_bytes(b)
    } else {
        // Near the end of the line: assemble in a register (a memcpy into a buffer and a
        // wide load of it would stall on store forwarding).
        let mut w = 0u64;
        for (k, &c) in line[i.min(line.len())..].iter().enumerate() {
            w |= (c as u64) << (8 * k);
        }
        w
    }
}

/// How many of the 8 bytes of `w`, from the first, are ASCII digits (branch-free: a cell's
/// variable length would otherwise mispredict a loop exit per cell).
#[inline(always)]
fn leading_digits(w: u64) -> usize {
    // A digit has high nibble 3, and still 3 after adding 6 (0x3A..0x3F become 0x40..).
    // A byte >= 0xFA carries into the next one, but it is not a digit, so the count stops
    // there anyway.
    let t1 = w & (0xF0 * ONES);
    let t2 = w.wrapping_add(0x06 * ONES) & (0xF0 * ONES);
    let d = (t1 ^ (0x30 * ONES)) | (t2 ^ (0x30 * ONES));
    // High bit of each byte: set iff that byte of d is nonzero (not a digit).
    let nz = ((d & (0x7F * ONES)).wrapping_add(0x7F * ONES) | d) & (0x80 * ONES);
    (nz.trailing_zeros() / 8) as usize
}

/// The value of the first `n` (1..=8) digits of `w`: the digits are moved to the top of the
/// word behind leading zeros, then combined pairwise by multiplication (as simdjson does).
#[inline(always)]
fn digits_value(w: u64, n: usize) -> u64 {
    // The first n bytes are digits: subtracting '0' borrows nothing from them.
    let x = w.wrapping_sub(0x30 * ONES) << (8 * (8 - n));
    let x = x.wrapping_mul(10).wrapping_add(x >> 8);
    let mask = 0x0000_00FF_0000_00FF;
    let mul1 = 100 + (1_000_000 << 32);
    let mul2 = 1 + (10_000 << 32);
    ((x & mask)
        .wrapping_mul(mul1)
        .wrapping_add(((x >> 16) & mask).wrapping_mul(mul2)))
        >> 32
}

/// Parse the number cell starting at `line[start]` and ending at the next ',' or the end of
/// the line. Returns the value (None: not a number) and the cell's end.
///
/// A fast exact path for the plain decimals the writer produces (`-12.34567`: up to 7 integer
/// digits, up to 15 decimals, at most 19 digits, value below 2^53): one correctly rounded
/// division of exact operands, so the result equals a correctly rounded parse. Anything else
/// (exponents, `NaN`, `inf`, long digit strings) goes to `str::parse`.
#[inline]
pub fn scan_f64(line: &[u8], start: usize) -> (Option<f64>, usize) {
    scan_f64_in::<false>(line, start, line.len())
}

/// [`scan_f64`] on `buf[..len]` where `buf` has at least 8 zero bytes after `len`.
#[inline(always)]
pub fn scan_f64_padded(buf: &[u8], start: usize, len: usize) -> (Option<f64>, usize) {
    scan_f64_in::<true>(buf, start, len)
}

#[inline(always)]
fn scan_f64_in<const PADDED: bool>(buf: &[u8], start: usize, len: usize) -> (Option<f64>, usize) {
    let line = &buf[..if PADDED { buf.len() } else { len }];
    // Padded, line[len] is a readable 0.
    let neg = (PADDED || start < len) && line[start] == b'-';
    let mut i = start + neg as usize;
    let w = load8::<PADDED>(line, i);
    let n_int = leading_digits(w);
    if (1..8).contains(&n_int) {
        // Most cells have one integer digit ("0.00312", "-1.20000", "4.00093"); measured
        // 4 % faster than always converting, though it mispredicts about once a row.
        let mut m = if n_int == 1 {
            w & 0x0f
        } else {
            digits_value(w, n_int)
        };
        i += n_int;
        let mut n_frac = 0;
        if i < len && line[i] == b'.' {
            i += 1;
            let w = load8::<PADDED>(line, i);
            n_frac = leading_digits(w);
            if n_frac > 0 {
                m = m * POW10_U64[n_frac] + digits_value(w, n_frac);
            }
            i += n_frac;
            if n_frac == 8 {
                let w = load8::<PADDED>(line, i);
                let more = leading_digits(w).min(7);
                if more > 0 {
                    if n_int + 8 + more > 19 {
                        return scan_slow(&line[..len], start, i);
                    }
                    m = m * POW10_U64[more] + digits_value(w, more);
                }
                i += more;
                n_frac += more;
            }
        }
        // In a padded buffer the digits stop at len (zeros follow), so i <= len.
        if (i == len || line[i] == b',') && m < (1u64 << 53) {
            // m < 2^53: the signed conversion is exact (and one instruction).
            let v = m as i64 as f64 / POW10[n_frac];
            // The sign without a branch (it is random from row to row).
            return (Some(f64::from_bits(v.to_bits() | (neg as u64) << 63)), i);
        }
    }
    scan_slow(&line[..len], start, i)
}

/// `str::parse` on the cell from `start` to the next ',' at or after `from`.
#[cold]
fn scan_slow(line: &[u8], start: usize, from: usize) -> (Option<f64>, usize) {
    let from = from.min(line.len());
    let end = line[from..]
        .iter()
        .position(|&b| b == b',')
        .map_or(line.len(), |p| from + p);
    let value = std::str::from_utf8(&line[start..end])
        .ok()
        .and_then(|s| s.parse().ok());
    (value, end)
}

/// Parse a whole cell as a number (see `scan_f64`).
#[inline]
pub fn parse_f64(cell: &[u8]) -> Option<f64> {
    match scan_f64(cell, 0) {
        (v, end) if end == cell.len() => v,
        _ => None,
    }
}

/// Parse the unsigned integer cell at `line[start]` up to the next ',' or the end (the
/// `flags` column). Returns the value (None: not a u32) and the cell's end.
#[inline(always)]
pub fn scan_u32(line: &[u8], start: usize) -> (Option<u32>, usize) {
    let len = line.len();
    let mut i = start;
    let mut v: u64 = 0;
    while i < len && i - start <= 10 {
        let d = line[i].wrapping_sub(b'0');
        if d > 9 {
            break;
        }
        v = v * 10 + d as u64;
        i += 1;
    }
    if i > start && (i == len || line[i] == b',') {
        return (u32::try_from(v).ok(), i);
    }
    let end = line[i.min(len)..]
        .iter()
        .position(|&b| b == b',')
        .map_or(len, |p| i + p);
    (None, end)
}

/// Parse a whole cell as an unsigned integer.
#[inline]
pub fn parse_u32(cell: &[u8]) -> Option<u32> {
    match scan_u32(cell, 0) {
        (v, end) if end == cell.len() => v,
        _ => None,
    }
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
            for s in [1, 3, 6, 10, 15] {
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

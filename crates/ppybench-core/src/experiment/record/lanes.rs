//! The log's row writer with its numbers four at a time in AVX2 lanes: the same text as the
//! scalar writer ([`super::put_row_scalar`]), byte for byte, for the rows a run writes.
//!
//! A row is eleven numbers. The scalar writer spends its ~1,320 instructions a row on each
//! number's own mantissa (a scaling and a rounding), digit split (`eight_digits`, 12 a row) and
//! layout. Here the mantissas and the digit splits go four numbers to a register: the six
//! fixed-point numbers (`t_s`, the four displacements, `v_V`) and θ̂'s four significant-digit
//! forms in three registers, the digits of eleven numbers in three more; what is left per
//! number is its layout, one or two 8-byte stores. `trace_p` and the flags take the scalar
//! path. The same IEEE operations give the same bits in a lane as in a scalar register (no
//! fused multiply-add), and the integer steps are the scalar ones on 16-, 32- and 64-bit lanes.
//! Measured: 830 instructions a row against 1,324, 14.4 M rows formatted in 1.22–1.26 s
//! against 1.95 s (`cargo bench --bench log`; docs/performance.md).
//!
//! A row with a number outside the lanes' range (a NaN or an infinity in a fixed-point column,
//! a displacement or voltage of 100 or more, a θ̂ that is infinite, outside 10⁻¹⁵ … 10¹⁶ or
//! rounds up to the next power of ten) gives None, and the caller writes it with the scalar
//! writer. A NaN or a zero θ̂ (a PID run's) stays on the lanes.

use std::arch::x86_64::*;

use super::format::{
    ndigits, put_fixed_short, put_last_raw, put_non_finite, put_sig_raw, Cursor, POW10, POW10_U64,
    SIG_HI, SIG_LO,
};
use super::{
    columns::{N_COLUMNS, ROW_MAX},
    Record, EST_SIG_DIGITS, MM_DECIMALS, T_DECIMALS, V_DECIMALS,
};
use crate::numeric::{use_avx2, MAGIC};

// The layout below is these columns' and formats': a new column goes into `row` too.
const _: () = assert!(
    N_COLUMNS == 12,
    "lanes::row writes the twelve columns of log_record_fields! by name: add the new one"
);
const _: () = assert!(T_DECIMALS == 6 && MM_DECIMALS == 5 && V_DECIMALS == 5);
const _: () = assert!(EST_SIG_DIGITS == 6);

/// Mantissas of the displacements and the voltage below this have at most two integer digits.
const SHORT: i64 = 10_000_000;
/// `t_s` below 10⁸ s: an integer part of at most 8 digits.
const T_LIMIT: i64 = 100_000_000_000_000;

/// [`super::put_row_scalar`]'s row, or None: a number outside the lanes' range, or a CPU
/// without AVX2 (or `PPYBENCH_NO_AVX` set), or less than [`ROW_MAX`] bytes of room.
#[inline]
#[allow(unsafe_code)] // the AVX2 dispatch below
pub fn put_row(buf: &mut [u8], pos: usize, rec: &Record) -> Option<usize> {
    if !use_avx2() || buf.len().saturating_sub(pos) < ROW_MAX {
        return None;
    }
    // SAFETY: `use_avx2` is true only on a CPU with AVX2, the only requirement of `row`.
    unsafe { row(buf, pos, rec) }
}

/// The integers of `x`'s lanes (integer-valued, `0 <= x < 2^51`), or of `|x|` rounded ties to
/// even ([`crate::numeric::round_even_small`]): adding 1.5·2^52 leaves the integer in the
/// low bits. Larger, infinite and NaN lanes come out above 2^51.
#[target_feature(enable = "avx2")]
#[inline]
fn to_int(x: __m256d) -> __m256i {
    let magic = _mm256_set1_pd(MAGIC);
    _mm256_sub_epi64(
        _mm256_castpd_si256(_mm256_add_pd(x, magic)),
        _mm256_castpd_si256(magic),
    )
}

/// [`eight_digits`] of four numbers `n < 10^8` in 64-bit lanes: the scalar steps, each on the
/// lanes it works on (n / 10⁴ and n % 10⁴ in 64 bits, then by 100 in 32, by 10 in 16).
#[target_feature(enable = "avx2")]
#[inline]
fn eight_digits_x4(n: __m256i) -> __m256i {
    // n / 10^4 as (n · ⌈2^40 / 10^4⌉) >> 40: exact for n < 10^8 (a test checks it).
    let q = _mm256_srli_epi64(_mm256_mul_epu32(n, _mm256_set1_epi64x(109_951_163)), 40);
    let r = _mm256_sub_epi64(n, _mm256_mul_epu32(q, _mm256_set1_epi64x(10_000)));
    let merged = _mm256_or_si256(q, _mm256_slli_epi64(r, 32));
    let top = _mm256_srli_epi32(_mm256_mullo_epi32(merged, _mm256_set1_epi32(10_486)), 20);
    let hundreds = _mm256_or_si256(
        _mm256_slli_epi32(
            _mm256_sub_epi32(merged, _mm256_mullo_epi32(top, _mm256_set1_epi32(100))),
            16,
        ),
        top,
    );
    let tens = _mm256_srli_epi16(_mm256_mullo_epi16(hundreds, _mm256_set1_epi16(103)), 10);
    let ones = _mm256_sub_epi16(hundreds, _mm256_mullo_epi16(tens, _mm256_set1_epi16(10)));
    _mm256_or_si256(_mm256_slli_epi16(ones, 8), tens)
}

/// A register's four 64-bit lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn lanes(v: __m256i) -> [u64; 4] {
    let lo = _mm256_castsi256_si128(v);
    let hi = _mm256_extracti128_si256(v, 1);
    [
        _mm_cvtsi128_si64(lo) as u64,
        _mm_extract_epi64(lo, 1) as u64,
        _mm_cvtsi128_si64(hi) as u64,
        _mm_extract_epi64(hi, 1) as u64,
    ]
}

/// The significant-digit mantissas of four `a > 0` with six digits, as
/// [`super::format`]'s `sig_mantissa` finds them: the first guess of the exponent (exact or
/// one too low), and the next, chosen as its loop would. (m as f64, p, whether it is the
/// scalar's answer); a lane it is not for goes to the scalar writer.
#[target_feature(enable = "avx2")]
#[inline]
fn sig_mantissas(a: __m256d) -> (__m256d, __m128i, __m256d) {
    let sig = EST_SIG_DIGITS as i32;
    let e2 = _mm256_srli_epi64(_mm256_castpd_si256(a), 52);
    // The low 32 bits of each lane, packed into four.
    let e2 = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(
        e2,
        _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6),
    ));
    let e2 = _mm_sub_epi32(e2, _mm_set1_epi32(1023));
    let e10 = _mm_srai_epi32(_mm_mullo_epi32(e2, _mm_set1_epi32(78_913)), 18);
    let p1 = _mm_add_epi32(e10, _mm_set1_epi32(1 - sig));
    let p2 = _mm_add_epi32(p1, _mm_set1_epi32(1));
    let (m1, p) = (mantissa(a, p1), p1);
    let (lo, hi) = (
        _mm256_set1_pd(POW10[sig as usize - 1]),
        _mm256_set1_pd(POW10[sig as usize]),
    );
    let m2 = mantissa(a, p2);
    // The scalar loop: a first mantissa of seven digits takes the next exponent.
    let next = _mm256_cmp_pd(m1, hi, _CMP_GE_OQ);
    let m = _mm256_blendv_pd(m1, m2, next);
    let p = _mm_blendv_epi8(p, p2, packed_mask(next));
    let ok = _mm256_and_pd(
        _mm256_and_pd(
            _mm256_cmp_pd(a, _mm256_set1_pd(SIG_LO), _CMP_GE_OQ),
            _mm256_cmp_pd(a, _mm256_set1_pd(SIG_HI), _CMP_LT_OQ),
        ),
        _mm256_and_pd(
            _mm256_cmp_pd(m, lo, _CMP_GE_OQ),
            _mm256_cmp_pd(m, hi, _CMP_LT_OQ),
        ),
    );
    (m, p, ok)
}

/// A 64-bit lane mask as four 32-bit lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn packed_mask(mask: __m256d) -> __m128i {
    _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(
        _mm256_castpd_si256(mask),
        _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6),
    ))
}

/// round(a / 10^p) half away from zero (`sig_mantissa`'s scaling: a product by 10^-p for
/// p <= 0, else a quotient, each one correctly rounded operation), as an `f64`.
#[target_feature(enable = "avx2")]
#[inline]
fn mantissa(a: __m256d, p: __m128i) -> __m256d {
    // |p| <= 22 for the lanes that count; the others read a power in the table all the same.
    let idx = _mm_min_epi32(_mm_abs_epi32(p), _mm_set1_epi32(22));
    // SAFETY (of the gather): every index is in 0..=22, inside POW10.
    #[allow(unsafe_code)]
    let pw = unsafe { _mm256_i32gather_pd::<8>(POW10.as_ptr(), idx) };
    let divide = _mm256_castsi256_pd(_mm256_cvtepi32_epi64(_mm_cmpgt_epi32(
        p,
        _mm_setzero_si128(),
    )));
    let scaled = _mm256_blendv_pd(_mm256_mul_pd(a, pw), _mm256_div_pd(a, pw), divide);
    let t = _mm256_round_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(scaled);
    let up = _mm256_cmp_pd(_mm256_sub_pd(scaled, t), _mm256_set1_pd(0.5), _CMP_GE_OQ);
    _mm256_add_pd(t, _mm256_and_pd(up, _mm256_set1_pd(1.0)))
}

/// The row, or None for the scalar writer.
///
/// `buf` must have [`ROW_MAX`] bytes of room from `pos` (else it panics, as the scalar
/// writer does).
#[target_feature(enable = "avx2")]
fn row(buf: &mut [u8], pos: usize, rec: &Record) -> Option<usize> {
    let sign = _mm256_set1_pd(-0.0);
    // Fixed point: [r, ym, y, yraw] · 10^5 and [v · 10^5, t · 10^6, -, -].
    let mm = _mm256_mul_pd(
        _mm256_setr_pd(rec.r_mm, rec.ym_mm, rec.y_mm, rec.yraw_mm),
        _mm256_set1_pd(POW10[MM_DECIMALS as usize]),
    );
    let vt = _mm256_mul_pd(
        _mm256_setr_pd(rec.v_V, rec.t_s, 0.0, 0.0),
        _mm256_setr_pd(
            POW10[V_DECIMALS as usize],
            POW10[T_DECIMALS as usize],
            0.0,
            0.0,
        ),
    );
    let mm_int = to_int(_mm256_andnot_pd(sign, mm));
    let vt_int = to_int(_mm256_andnot_pd(sign, vt));
    let short = _mm256_set1_epi64x(SHORT);
    let too_long = _mm256_or_si256(
        _mm256_cmpgt_epi64(mm_int, _mm256_sub_epi64(short, _mm256_set1_epi64x(1))),
        _mm256_cmpgt_epi64(vt_int, _mm256_setr_epi64x(SHORT - 1, T_LIMIT - 1, 0, 0)),
    );
    if _mm256_testz_si256(too_long, too_long) == 0 {
        return None;
    }
    let mm_neg = _mm256_movemask_pd(mm) as u32;
    let vt_neg = _mm256_movemask_pd(vt) as u32;
    let [m_v, m_t, _, _] = lanes(vt_int);
    let (t_int, t_frac) = (m_t / POW10_U64[6], m_t % POW10_U64[6]);

    // θ̂'s significant digits.
    let [a1, a2, b1, b2] = rec.theta;
    let theta = _mm256_setr_pd(a1, a2, b1, b2);
    let (m_sig, p_sig, sig_ok) = sig_mantissas(_mm256_andnot_pd(sign, theta));
    let sig_ok = _mm256_movemask_pd(sig_ok) as u32;
    let theta_neg = _mm256_movemask_pd(theta) as u32;
    let p = [
        _mm_extract_epi32(p_sig, 0),
        _mm_extract_epi32(p_sig, 1),
        _mm_extract_epi32(p_sig, 2),
        _mm_extract_epi32(p_sig, 3),
    ];

    let d_mm = lanes(eight_digits_x4(mm_int));
    let d_vt = lanes(eight_digits_x4(_mm256_setr_epi64x(
        m_v as i64,
        t_int as i64,
        t_frac as i64,
        0,
    )));
    let d_sig = lanes(eight_digits_x4(to_int(m_sig)));

    // The text, column by column.
    buf[pos] = b'-';
    let pos = pos + ((vt_neg >> 1) & 1 != 0 && m_t != 0) as usize;
    let n = ndigits(t_int);
    put_last_raw(buf, pos + n, d_vt[1], n);
    buf[pos + n] = b'.';
    put_last_raw(buf, pos + n + 7, d_vt[2], 6);
    let mut at = pos + n + 7;
    buf[at] = b',';
    at += 1;
    let m_mm = lanes(mm_int);
    for i in 0..4 {
        let neg = (mm_neg >> i) & 1 != 0 && m_mm[i] != 0;
        let two_int = m_mm[i] >= POW10_U64[6];
        at = put_fixed_short(buf, at, neg, d_mm[i], two_int, MM_DECIMALS as usize);
        buf[at] = b',';
        at += 1;
    }
    let two_int = m_v >= POW10_U64[6];
    at = put_fixed_short(buf, at, vt_neg & 1 != 0 && m_v != 0, d_vt[0], two_int, 5);
    buf[at] = b',';
    at += 1;
    for i in 0..4 {
        at = if (sig_ok >> i) & 1 != 0 {
            put_sig_raw(buf, at, (theta_neg >> i) & 1 != 0, d_sig[i], p[i], 6)
        } else if rec.theta[i].is_nan() {
            put_non_finite(buf, at, rec.theta[i])
        } else if rec.theta[i] == 0.0 {
            buf[at] = b'0';
            at + 1
        } else {
            return None;
        };
        buf[at] = b',';
        at += 1;
    }
    let mut c = Cursor {
        buf,
        pos: at,
        ok: true,
    };
    c.sig(rec.trace_p, EST_SIG_DIGITS);
    c.byte(b',');
    c.uint(u64::from(rec.flags));
    c.byte(b'\n');
    c.ok.then_some(c.pos)
}

#[cfg(test)]
mod tests {
    use super::super::format::eight_digits;
    use super::*;

    #[test]
    #[allow(unsafe_code)] // calls the AVX2 digits where the CPU has them
    fn the_lanes_digits_are_the_scalar_digits() {
        if !use_avx2() {
            return;
        }
        #[target_feature(enable = "avx2")]
        fn four(n: [u64; 4]) -> [u64; 4] {
            lanes(eight_digits_x4(_mm256_setr_epi64x(
                n[0] as i64,
                n[1] as i64,
                n[2] as i64,
                n[3] as i64,
            )))
        }
        // Every n below 10^6, then every 97th up to 10^8 and the ends of each 10^4 block.
        let mut n: Vec<u64> = (0..1_000_000).collect();
        n.extend((1_000_000..100_000_000).step_by(97));
        n.extend((1..10_000).flat_map(|k| [k * 10_000 - 1, k * 10_000]));
        n.push(99_999_999);
        for chunk in n.chunks(4) {
            let mut q = [0u64; 4];
            q[..chunk.len()].copy_from_slice(chunk);
            // SAFETY: use_avx2 said the CPU has AVX2.
            let got = unsafe { four(q) };
            for (k, &x) in q.iter().enumerate() {
                assert_eq!(got[k], eight_digits(x), "{x}");
            }
        }
    }

    /// xorshift: a dependency-free deterministic stream.
    fn next(s: &mut u64) -> u64 {
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        *s
    }

    /// A value near the edges of the lanes' range and of the digit forms: a run's, ties of
    /// the rounding, just below and above powers of ten (where the exponent guess is one too
    /// low, or rounding carries into a new digit), tiny and huge, zeros, non-finite.
    fn edgy(s: &mut u64) -> f64 {
        let r = next(s);
        let sign = if r & 1 != 0 { -1.0 } else { 1.0 };
        let unit = (next(s) >> 11) as f64 / (1u64 << 53) as f64;
        let k = ((r >> 8) % 33) as i32 - 16; // 10^-16 … 10^16
        let pow = 10f64.powi(k);
        match (r >> 1) % 16 {
            0..=4 => sign * unit * 3.0,
            5 => sign * ((r >> 8) % 20_000_000) as f64 * 1e-5 + sign * 5e-6,
            6 => sign * pow * (1.0 - unit * 1e-6),
            7 => sign * pow * (1.0 + unit * 1e-6),
            8 => sign * pow * (1.0 - 5e-7),
            9 => sign * pow * (10.0 - unit * 1e-4),
            10 => sign * unit * pow,
            11 => sign * (99.99999 + unit * 1e-5),
            12 => [f64::NAN, f64::INFINITY, 0.0, -0.0, 1e300][(r >> 8) as usize % 5],
            13 => sign * unit * 15_000.0,
            14 => f64::from_bits(next(s)),
            _ => sign * ((r >> 8) % 1000) as f64 * 0.1,
        }
    }

    /// The lanes write the scalar writer's text, byte for byte, for every row they take; they
    /// take a run's rows, and leave the rest to it.
    #[test]
    fn the_lanes_write_the_scalar_rows() {
        if !use_avx2() {
            return;
        }
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        // Each number an edge case one time in four, else a run's.
        let x = |s: &mut u64| {
            if next(s).is_multiple_of(4) {
                edgy(s)
            } else {
                ((next(s) >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 6.0
            }
        };
        let mut records: Vec<Record> = (0..400_000)
            .map(|_| {
                let mut rec = Record {
                    t_s: (next(&mut s) % 20_000_000_000) as f64 * 1e-6,
                    r_mm: x(&mut s),
                    ym_mm: x(&mut s),
                    y_mm: x(&mut s),
                    yraw_mm: x(&mut s),
                    v_V: x(&mut s),
                    theta: [x(&mut s), x(&mut s), x(&mut s), x(&mut s)],
                    trace_p: x(&mut s),
                    flags: (next(&mut s) % 300) as u32,
                };
                match next(&mut s) % 8 {
                    0 => rec.t_s = edgy(&mut s),
                    1 => rec.t_s = 1e8 - (next(&mut s) % 3) as f64 * 5e-7,
                    _ => {}
                }
                rec
            })
            .collect();
        records.extend(super::super::columns::awkward_records(50_000));
        let (mut lanes_rows, mut scalar_rows) = (0, 0);
        for rec in &records {
            let (mut a, mut b) = ([0u8; ROW_MAX], [0u8; ROW_MAX]);
            let want = super::super::put_row_scalar(&mut b, 0, rec);
            match put_row(&mut a, 0, rec) {
                Some(n) => {
                    let m = want.expect("the lanes took a row the scalar writer cannot write");
                    assert_eq!(
                        String::from_utf8_lossy(&a[..n]),
                        String::from_utf8_lossy(&b[..m]),
                        "{rec:?}"
                    );
                    lanes_rows += 1;
                }
                None => scalar_rows += 1,
            }
        }
        // Both kinds were met, the lanes' the more.
        assert!(
            lanes_rows > 100_000 && scalar_rows > 20_000,
            "{lanes_rows} / {scalar_rows}"
        );
    }
}

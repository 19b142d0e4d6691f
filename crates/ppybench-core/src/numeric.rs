//! Rounding without a libm call: on baseline x86-64 (no SSE4.1) `f64::round_ties_even` is a
//! function call, and the hot paths round several numbers per sample.

/// 2^51: below it in magnitude, [`round_even_small`] is exact.
pub const ROUND_EXACT_BELOW: f64 = 2_251_799_813_685_248.0;

/// 1.5·2^52: adding it puts any |x| < 2^51 where the spacing of `f64` is exactly 1.
pub(crate) const MAGIC: f64 = 6_755_399_441_055_744.0;

/// x rounded to the nearest integer, ties to even, for |x| < 2^51 (two FPU operations). Ties
/// to even is symmetric in sign, and -0 comes out as +0.
#[inline(always)]
pub fn round_even_small(x: f64) -> f64 {
    (x + MAGIC) - MAGIC
}

/// x rounded to the nearest integer, ties to even, for any x.
#[inline]
pub fn round_even(x: f64) -> f64 {
    if x.abs() < ROUND_EXACT_BELOW {
        round_even_small(x)
    } else {
        x.round_ties_even()
    }
}

/// Whether the hot loops take their AVX paths: when the CPU has AVX, unless the environment
/// sets `PPYBENCH_NO_AVX` (to compare against the baseline path: the results are the same
/// bits either way, as AVX brings no fused multiply-add). Read once.
#[inline]
pub fn use_avx() -> bool {
    static AVX: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AVX.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        let has = std::arch::is_x86_feature_detected!("avx");
        #[cfg(not(target_arch = "x86_64"))]
        let has = false;
        has && std::env::var_os("PPYBENCH_NO_AVX").is_none()
    })
}

/// Whether the log's row writer takes its AVX2 lanes: [`use_avx`]'s rule for AVX2 (the CPU
/// has it, `PPYBENCH_NO_AVX` is unset). Read once.
#[inline]
pub fn use_avx2() -> bool {
    static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AVX2.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        let has = std::arch::is_x86_feature_detected!("avx2");
        #[cfg(not(target_arch = "x86_64"))]
        let has = false;
        has && use_avx()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agrees_with_std() {
        let cases = [
            0.0,
            -0.0,
            0.5,
            1.5,
            2.5,
            -0.5,
            -1.5,
            -2.5,
            0.49999999999999994,
            1e15 + 0.5,
            -3.7,
            123456.5,
            2.0f64.powi(51) - 0.5,
            2.0f64.powi(52) + 1.0,
            1e300,
            -1e300,
        ];
        for x in cases {
            let want = x.round_ties_even();
            let got = round_even(x);
            assert_eq!(got, want, "{x}");
            assert!(got != 0.0 || got.is_sign_positive() || x.abs() >= ROUND_EXACT_BELOW);
        }
        assert!(round_even(f64::NAN).is_nan());
        assert_eq!(round_even(f64::INFINITY), f64::INFINITY);
    }
}

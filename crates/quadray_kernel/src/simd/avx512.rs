//! AVX-512 backend, 16 lanes with `__mmask16` masks. Used only inside
//! `#[target_feature(enable = "avx512f")]` entry points.

use std::arch::x86_64::*;

use super::{LaneBits, Lanes};

/// Sixteen lanes in an `__m512`.
#[derive(Clone, Copy)]
pub(crate) struct Avx512;

// SAFETY: every method is `#[inline(always)]` and only called from the AVX-512 entry points
// in `dispatch`, which run after `is_x86_feature_detected!("avx512f")`.
unsafe impl Lanes for Avx512 {
    const N: usize = 16;
    type F = __m512;
    type M = __mmask16;
    #[inline(always)]
    fn splat(x: f32) -> __m512 {
        unsafe { _mm512_set1_ps(x) }
    }
    #[inline(always)]
    fn load(p: &[f32]) -> __m512 {
        assert!(p.len() >= 16);
        // SAFETY: sixteen readable floats, checked above.
        unsafe { _mm512_loadu_ps(p.as_ptr()) }
    }
    #[inline(always)]
    fn store(v: __m512, p: &mut [f32]) {
        assert!(p.len() >= 16);
        // SAFETY: sixteen writable floats, checked above.
        unsafe { _mm512_storeu_ps(p.as_mut_ptr(), v) }
    }
    #[inline(always)]
    fn add(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_add_ps(a, b) }
    }
    #[inline(always)]
    fn sub(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_sub_ps(a, b) }
    }
    #[inline(always)]
    fn mul(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_mul_ps(a, b) }
    }
    #[inline(always)]
    fn div(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_div_ps(a, b) }
    }
    #[inline(always)]
    fn min(a: __m512, b: __m512) -> __m512 {
        // Not _mm512_min_ps: keep SSE's exact `a < b ? a : b` rule for every input.
        unsafe { _mm512_mask_blend_ps(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, b), b, a) }
    }
    #[inline(always)]
    fn max(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_mask_blend_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(a, b), b, a) }
    }
    #[inline(always)]
    fn lt(a: __m512, b: __m512) -> __mmask16 {
        unsafe { _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, b) }
    }
    #[inline(always)]
    fn le(a: __m512, b: __m512) -> __mmask16 {
        unsafe { _mm512_cmp_ps_mask::<_CMP_LE_OQ>(a, b) }
    }
    #[inline(always)]
    fn gt(a: __m512, b: __m512) -> __mmask16 {
        unsafe { _mm512_cmp_ps_mask::<_CMP_GT_OQ>(a, b) }
    }
    #[inline(always)]
    fn ge(a: __m512, b: __m512) -> __mmask16 {
        unsafe { _mm512_cmp_ps_mask::<_CMP_GE_OQ>(a, b) }
    }
    #[inline(always)]
    fn and(a: __mmask16, b: __mmask16) -> __mmask16 {
        a & b
    }
    #[inline(always)]
    fn or(a: __mmask16, b: __mmask16) -> __mmask16 {
        a | b
    }
    #[inline(always)]
    fn andnot(a: __mmask16, b: __mmask16) -> __mmask16 {
        a & !b
    }
    #[inline(always)]
    fn bits(m: __mmask16) -> LaneBits {
        LaneBits::from(m)
    }
    #[inline(always)]
    fn sign_bits(v: __m512) -> LaneBits {
        unsafe {
            _mm512_test_epi32_mask(_mm512_castps_si512(v), _mm512_set1_epi32(i32::MIN)) as LaneBits
        }
    }
    #[inline(always)]
    fn select(m: __mmask16, a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_mask_blend_ps(m, b, a) }
    }
    #[inline(always)]
    fn all_lanes() -> __mmask16 {
        0xffff
    }
}

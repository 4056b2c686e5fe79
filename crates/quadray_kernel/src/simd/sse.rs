//! SSE backend, 4 lanes (x86_64 baseline: SSE2 is always present).

use std::arch::x86_64::*;

use super::{LaneBits, Lanes};

/// Four lanes in an `__m128`.
#[derive(Clone, Copy)]
pub(crate) struct Sse;

// SAFETY: SSE2 is part of the x86_64 baseline, so these intrinsics are always available.
unsafe impl Lanes for Sse {
    const N: usize = 4;
    type F = __m128;
    type M = __m128;
    #[inline(always)]
    fn splat(x: f32) -> __m128 {
        unsafe { _mm_set1_ps(x) }
    }
    #[inline(always)]
    fn load(p: &[f32]) -> __m128 {
        assert!(p.len() >= 4);
        // SAFETY: four readable floats, checked above.
        unsafe { _mm_loadu_ps(p.as_ptr()) }
    }
    #[inline(always)]
    fn store(v: __m128, p: &mut [f32]) {
        assert!(p.len() >= 4);
        // SAFETY: four writable floats, checked above.
        unsafe { _mm_storeu_ps(p.as_mut_ptr(), v) }
    }
    #[inline(always)]
    fn add(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_add_ps(a, b) }
    }
    #[inline(always)]
    fn sub(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_sub_ps(a, b) }
    }
    #[inline(always)]
    fn mul(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_mul_ps(a, b) }
    }
    #[inline(always)]
    fn div(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_div_ps(a, b) }
    }
    #[inline(always)]
    fn min(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_min_ps(a, b) }
    }
    #[inline(always)]
    fn max(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_max_ps(a, b) }
    }
    #[inline(always)]
    fn lt(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_cmplt_ps(a, b) }
    }
    #[inline(always)]
    fn le(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_cmple_ps(a, b) }
    }
    #[inline(always)]
    fn gt(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_cmpgt_ps(a, b) }
    }
    #[inline(always)]
    fn ge(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_cmpge_ps(a, b) }
    }
    #[inline(always)]
    fn and(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_and_ps(a, b) }
    }
    #[inline(always)]
    fn or(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_or_ps(a, b) }
    }
    #[inline(always)]
    fn andnot(a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_andnot_ps(b, a) }
    }
    #[inline(always)]
    fn bits(m: __m128) -> LaneBits {
        unsafe { _mm_movemask_ps(m) as u32 as LaneBits }
    }
    #[inline(always)]
    fn sign_bits(v: __m128) -> LaneBits {
        unsafe { _mm_movemask_ps(v) as u32 as LaneBits }
    }
    #[inline(always)]
    fn select(m: __m128, a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_or_ps(_mm_and_ps(m, a), _mm_andnot_ps(m, b)) }
    }
    #[inline(always)]
    fn all_lanes() -> __m128 {
        unsafe { _mm_castsi128_ps(_mm_set1_epi32(-1)) }
    }
}

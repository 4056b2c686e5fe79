//! AVX-512 backend, 32 lanes in two `__m512` with a pair of `__mmask16` masks: the 8x4-ray
//! packets. Used only inside `#[target_feature(enable = "avx512f")]` entry points.
//!
//! A kd-tree step costs a packet about the same whatever its width (the node load, the
//! compare and the branch are one chain), and coherent packets of 32 rays visit few more
//! nodes than packets of 16 (measured: 44 and 46 steps per packet on sibenik), so the
//! second register rides along nearly free.

use std::arch::x86_64::*;

use super::{LaneBits, Lanes};

/// Thirty-two lanes: lanes 0-15 in the first register, 16-31 in the second.
#[derive(Clone, Copy)]
pub(crate) struct Avx512x2;

#[inline(always)]
fn cmp<const P: i32>(a: [__m512; 2], b: [__m512; 2]) -> (__mmask16, __mmask16) {
    unsafe {
        (
            _mm512_cmp_ps_mask::<P>(a[0], b[0]),
            _mm512_cmp_ps_mask::<P>(a[1], b[1]),
        )
    }
}

// SAFETY: every method is `#[inline(always)]` and only called from the AVX-512 entry points
// in `dispatch`, which run after `is_x86_feature_detected!("avx512f")`. No closures: they
// would not inherit the entry points' target feature, and their intrinsics not inline.
unsafe impl Lanes for Avx512x2 {
    const N: usize = 32;
    type F = [__m512; 2];
    type M = (__mmask16, __mmask16);
    #[inline(always)]
    fn splat(x: f32) -> [__m512; 2] {
        unsafe { [_mm512_set1_ps(x); 2] }
    }
    #[inline(always)]
    fn load(p: &[f32]) -> [__m512; 2] {
        assert!(p.len() >= 32);
        // SAFETY: thirty-two readable floats, checked above.
        unsafe {
            [
                _mm512_loadu_ps(p.as_ptr()),
                _mm512_loadu_ps(p.as_ptr().add(16)),
            ]
        }
    }
    #[inline(always)]
    fn store(v: [__m512; 2], p: &mut [f32]) {
        assert!(p.len() >= 32);
        // SAFETY: thirty-two writable floats, checked above.
        unsafe {
            _mm512_storeu_ps(p.as_mut_ptr(), v[0]);
            _mm512_storeu_ps(p.as_mut_ptr().add(16), v[1]);
        }
    }
    #[inline(always)]
    fn add(a: [__m512; 2], b: [__m512; 2]) -> [__m512; 2] {
        unsafe { [_mm512_add_ps(a[0], b[0]), _mm512_add_ps(a[1], b[1])] }
    }
    #[inline(always)]
    fn sub(a: [__m512; 2], b: [__m512; 2]) -> [__m512; 2] {
        unsafe { [_mm512_sub_ps(a[0], b[0]), _mm512_sub_ps(a[1], b[1])] }
    }
    #[inline(always)]
    fn mul(a: [__m512; 2], b: [__m512; 2]) -> [__m512; 2] {
        unsafe { [_mm512_mul_ps(a[0], b[0]), _mm512_mul_ps(a[1], b[1])] }
    }
    #[inline(always)]
    fn div(a: [__m512; 2], b: [__m512; 2]) -> [__m512; 2] {
        unsafe { [_mm512_div_ps(a[0], b[0]), _mm512_div_ps(a[1], b[1])] }
    }
    #[inline(always)]
    fn min(a: [__m512; 2], b: [__m512; 2]) -> [__m512; 2] {
        // SSE's exact `a < b ? a : b` rule, as the 16-lane backend.
        Self::select(Self::lt(a, b), a, b)
    }
    #[inline(always)]
    fn max(a: [__m512; 2], b: [__m512; 2]) -> [__m512; 2] {
        Self::select(Self::gt(a, b), a, b)
    }
    #[inline(always)]
    fn lt(a: [__m512; 2], b: [__m512; 2]) -> (__mmask16, __mmask16) {
        cmp::<_CMP_LT_OQ>(a, b)
    }
    #[inline(always)]
    fn le(a: [__m512; 2], b: [__m512; 2]) -> (__mmask16, __mmask16) {
        cmp::<_CMP_LE_OQ>(a, b)
    }
    #[inline(always)]
    fn gt(a: [__m512; 2], b: [__m512; 2]) -> (__mmask16, __mmask16) {
        cmp::<_CMP_GT_OQ>(a, b)
    }
    #[inline(always)]
    fn ge(a: [__m512; 2], b: [__m512; 2]) -> (__mmask16, __mmask16) {
        cmp::<_CMP_GE_OQ>(a, b)
    }
    #[inline(always)]
    fn and(a: (__mmask16, __mmask16), b: (__mmask16, __mmask16)) -> (__mmask16, __mmask16) {
        (a.0 & b.0, a.1 & b.1)
    }
    #[inline(always)]
    fn or(a: (__mmask16, __mmask16), b: (__mmask16, __mmask16)) -> (__mmask16, __mmask16) {
        (a.0 | b.0, a.1 | b.1)
    }
    #[inline(always)]
    fn andnot(a: (__mmask16, __mmask16), b: (__mmask16, __mmask16)) -> (__mmask16, __mmask16) {
        (a.0 & !b.0, a.1 & !b.1)
    }
    #[inline(always)]
    fn bits(m: (__mmask16, __mmask16)) -> LaneBits {
        LaneBits::from(m.0) | LaneBits::from(m.1) << 16
    }
    #[inline(always)]
    fn sign_bits(v: [__m512; 2]) -> LaneBits {
        unsafe {
            let sign = _mm512_set1_epi32(i32::MIN);
            let lo = _mm512_test_epi32_mask(_mm512_castps_si512(v[0]), sign);
            let hi = _mm512_test_epi32_mask(_mm512_castps_si512(v[1]), sign);
            LaneBits::from(lo) | LaneBits::from(hi) << 16
        }
    }
    #[inline(always)]
    fn select(m: (__mmask16, __mmask16), a: [__m512; 2], b: [__m512; 2]) -> [__m512; 2] {
        unsafe {
            [
                _mm512_mask_blend_ps(m.0, b[0], a[0]),
                _mm512_mask_blend_ps(m.1, b[1], a[1]),
            ]
        }
    }
    #[inline(always)]
    fn all_lanes() -> (__mmask16, __mmask16) {
        (0xffff, 0xffff)
    }
}

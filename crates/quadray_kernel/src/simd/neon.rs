//! NEON backend, 4 lanes (aarch64 baseline).

use std::arch::aarch64::*;

use super::{LaneBits, Lanes};

/// Four lanes in a `float32x4_t`.
#[derive(Clone, Copy)]
pub(crate) struct Neon;

const LANE_BITS: [u32; 4] = [1, 2, 4, 8];

// SAFETY: NEON is part of the aarch64 baseline, so these intrinsics are always available.
unsafe impl Lanes for Neon {
    const N: usize = 4;
    type F = float32x4_t;
    type M = uint32x4_t;
    #[inline(always)]
    fn splat(x: f32) -> float32x4_t {
        unsafe { vdupq_n_f32(x) }
    }
    #[inline(always)]
    fn load(p: &[f32]) -> float32x4_t {
        assert!(p.len() >= 4);
        // SAFETY: four readable floats, checked above.
        unsafe { vld1q_f32(p.as_ptr()) }
    }
    #[inline(always)]
    fn store(v: float32x4_t, p: &mut [f32]) {
        assert!(p.len() >= 4);
        // SAFETY: four writable floats, checked above.
        unsafe { vst1q_f32(p.as_mut_ptr(), v) }
    }
    #[inline(always)]
    fn add(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vaddq_f32(a, b) }
    }
    #[inline(always)]
    fn sub(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vsubq_f32(a, b) }
    }
    #[inline(always)]
    fn mul(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vmulq_f32(a, b) }
    }
    #[inline(always)]
    fn div(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vdivq_f32(a, b) }
    }
    #[inline(always)]
    fn min(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        // Not vminq_f32 (NaN-propagating): keep SSE's `a < b ? a : b`.
        unsafe { vbslq_f32(vcltq_f32(a, b), a, b) }
    }
    #[inline(always)]
    fn max(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vbslq_f32(vcgtq_f32(a, b), a, b) }
    }
    #[inline(always)]
    fn lt(a: float32x4_t, b: float32x4_t) -> uint32x4_t {
        unsafe { vcltq_f32(a, b) }
    }
    #[inline(always)]
    fn le(a: float32x4_t, b: float32x4_t) -> uint32x4_t {
        unsafe { vcleq_f32(a, b) }
    }
    #[inline(always)]
    fn gt(a: float32x4_t, b: float32x4_t) -> uint32x4_t {
        unsafe { vcgtq_f32(a, b) }
    }
    #[inline(always)]
    fn ge(a: float32x4_t, b: float32x4_t) -> uint32x4_t {
        unsafe { vcgeq_f32(a, b) }
    }
    #[inline(always)]
    fn and(a: uint32x4_t, b: uint32x4_t) -> uint32x4_t {
        unsafe { vandq_u32(a, b) }
    }
    #[inline(always)]
    fn or(a: uint32x4_t, b: uint32x4_t) -> uint32x4_t {
        unsafe { vorrq_u32(a, b) }
    }
    #[inline(always)]
    fn andnot(a: uint32x4_t, b: uint32x4_t) -> uint32x4_t {
        unsafe { vbicq_u32(a, b) }
    }
    #[inline(always)]
    fn bits(m: uint32x4_t) -> LaneBits {
        LaneBits::from(unsafe { vaddvq_u32(vandq_u32(m, vld1q_u32(LANE_BITS.as_ptr()))) })
    }
    #[inline(always)]
    fn sign_bits(v: float32x4_t) -> LaneBits {
        LaneBits::from(unsafe {
            vaddvq_u32(vmulq_u32(
                vshrq_n_u32::<31>(vreinterpretq_u32_f32(v)),
                vld1q_u32(LANE_BITS.as_ptr()),
            ))
        })
    }
    #[inline(always)]
    fn select(m: uint32x4_t, a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vbslq_f32(m, a, b) }
    }
    #[inline(always)]
    fn all_lanes() -> uint32x4_t {
        unsafe { vdupq_n_u32(u32::MAX) }
    }
}

//! Portable backend: plain arrays of `N` lanes, on every target. The reference the SIMD
//! backends are tested against, and the `force-scalar` path.

use super::Lanes;

/// `N` lanes in a plain array.
#[derive(Clone, Copy)]
pub(crate) struct Portable<const N: usize>;

// SAFETY: no intrinsics; every method is plain Rust.
unsafe impl<const N: usize> Lanes for Portable<N> {
    const N: usize = N;
    type F = [f32; N];
    type M = [bool; N];
    #[inline(always)]
    fn splat(x: f32) -> [f32; N] {
        [x; N]
    }
    #[inline(always)]
    fn load(p: &[f32]) -> [f32; N] {
        let mut v = [0.0; N];
        v.copy_from_slice(&p[..N]);
        v
    }
    #[inline(always)]
    fn store(v: [f32; N], p: &mut [f32]) {
        p[..N].copy_from_slice(&v);
    }
    #[inline(always)]
    fn add(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| a[i] + b[i])
    }
    #[inline(always)]
    fn sub(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| a[i] - b[i])
    }
    #[inline(always)]
    fn mul(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| a[i] * b[i])
    }
    #[inline(always)]
    fn div(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| a[i] / b[i])
    }
    #[inline(always)]
    fn min(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| if a[i] < b[i] { a[i] } else { b[i] })
    }
    #[inline(always)]
    fn max(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| if a[i] > b[i] { a[i] } else { b[i] })
    }
    #[inline(always)]
    fn lt(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] < b[i])
    }
    #[inline(always)]
    fn le(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] <= b[i])
    }
    #[inline(always)]
    fn gt(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] > b[i])
    }
    #[inline(always)]
    fn ge(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] >= b[i])
    }
    #[inline(always)]
    fn and(a: [bool; N], b: [bool; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] & b[i])
    }
    #[inline(always)]
    fn or(a: [bool; N], b: [bool; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] | b[i])
    }
    #[inline(always)]
    fn andnot(a: [bool; N], b: [bool; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] & !b[i])
    }
    #[inline(always)]
    fn bits(m: [bool; N]) -> u32 {
        let mut b = 0;
        for (i, &x) in m.iter().enumerate() {
            b |= (x as u32) << i;
        }
        b
    }
    #[inline(always)]
    fn sign_bits(v: [f32; N]) -> u32 {
        let mut b = 0;
        for (i, x) in v.iter().enumerate() {
            b |= (x.to_bits() >> 31) << i;
        }
        b
    }
    #[inline(always)]
    fn select(m: [bool; N], a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| if m[i] { a[i] } else { b[i] })
    }
    #[inline(always)]
    fn all_lanes() -> [bool; N] {
        [true; N]
    }
}

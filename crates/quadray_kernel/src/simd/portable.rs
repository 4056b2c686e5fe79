//! Portable backend: plain arrays of `N` lanes, on every target. The reference the SIMD
//! backends are tested against, and the `force-scalar` path.

use super::{LaneBits, Lanes};

/// `N` lanes in a plain array.
#[derive(Clone, Copy)]
pub(crate) struct Portable<const N: usize>;

// SAFETY: no intrinsics; every method is plain Rust.
// `#[inline]`, not the `#[inline(always)]` the SIMD backends need for their target
// features: forced into the kernel bodies, the 8- to 32-lane array ops ran slower (packet32
// on this backend, sibenik: 1.2-1.7 against 2.7-3.1 Mrays/s primary) and took longer to
// compile (this crate from scratch: 88-101 s against 64-88 s).
unsafe impl<const N: usize> Lanes for Portable<N> {
    const N: usize = N;
    type F = [f32; N];
    type M = [bool; N];
    #[inline]
    fn splat(x: f32) -> [f32; N] {
        [x; N]
    }
    #[inline]
    fn load(p: &[f32]) -> [f32; N] {
        let mut v = [0.0; N];
        v.copy_from_slice(&p[..N]);
        v
    }
    #[inline]
    fn store(v: [f32; N], p: &mut [f32]) {
        p[..N].copy_from_slice(&v);
    }
    #[inline]
    fn add(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| a[i] + b[i])
    }
    #[inline]
    fn sub(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| a[i] - b[i])
    }
    #[inline]
    fn mul(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| a[i] * b[i])
    }
    #[inline]
    fn div(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| a[i] / b[i])
    }
    #[inline]
    fn min(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| if a[i] < b[i] { a[i] } else { b[i] })
    }
    #[inline]
    fn max(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| if a[i] > b[i] { a[i] } else { b[i] })
    }
    #[inline]
    fn lt(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] < b[i])
    }
    #[inline]
    fn le(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] <= b[i])
    }
    #[inline]
    fn gt(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] > b[i])
    }
    #[inline]
    fn ge(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] >= b[i])
    }
    #[inline]
    fn and(a: [bool; N], b: [bool; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] & b[i])
    }
    #[inline]
    fn or(a: [bool; N], b: [bool; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] | b[i])
    }
    #[inline]
    fn andnot(a: [bool; N], b: [bool; N]) -> [bool; N] {
        std::array::from_fn(|i| a[i] & !b[i])
    }
    #[inline]
    fn bits(m: [bool; N]) -> LaneBits {
        let mut b = 0;
        for (i, &x) in m.iter().enumerate() {
            b |= LaneBits::from(x) << i;
        }
        b
    }
    #[inline]
    fn sign_bits(v: [f32; N]) -> LaneBits {
        let mut b = 0;
        for (i, x) in v.iter().enumerate() {
            b |= LaneBits::from(x.to_bits() >> 31) << i;
        }
        b
    }
    #[inline]
    fn select(m: [bool; N], a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|i| if m[i] { a[i] } else { b[i] })
    }
    #[inline]
    fn all_lanes() -> [bool; N] {
        [true; N]
    }
}

//! Two registers of any backend as one packet of twice the width: `Pair<Avx2>` gives the
//! 4x4-ray packets and `Pair<Pair<Avx2>>` the 8x4-ray packets on CPUs without AVX-512;
//! `Pair<Neon>` and `Pair<Pair<Neon>>` the 4x2 and 4x4 packets on aarch64.
//!
//! A kd-tree step costs a packet the node load, one compare per register and a branch, so
//! a wider packet spreads that cost over more rays; the lanes of both halves come from
//! the same backend, so results stay bit-identical to it.

use std::marker::PhantomData;

use super::{LaneBits, Lanes};

/// Lanes `0..L::N` in the first register, `L::N..2 * L::N` in the second.
#[derive(Clone, Copy)]
pub(crate) struct Pair<L>(PhantomData<L>);

// SAFETY: every method only calls `L`'s methods, so it is safe wherever `L`'s are: inside
// the entry points `dispatch` enters after detecting `L`'s features. `#[inline(always)]`
// keeps them inside those functions. No closures: they would not inherit the target feature.
unsafe impl<L: Lanes> Lanes for Pair<L> {
    const N: usize = 2 * L::N;
    type F = [L::F; 2];
    type M = [L::M; 2];
    #[inline(always)]
    fn splat(x: f32) -> [L::F; 2] {
        [L::splat(x); 2]
    }
    #[inline(always)]
    fn load(p: &[f32]) -> [L::F; 2] {
        [L::load(p), L::load(&p[L::N..])]
    }
    #[inline(always)]
    fn store(v: [L::F; 2], p: &mut [f32]) {
        L::store(v[0], p);
        L::store(v[1], &mut p[L::N..]);
    }
    #[inline(always)]
    fn add(a: [L::F; 2], b: [L::F; 2]) -> [L::F; 2] {
        [L::add(a[0], b[0]), L::add(a[1], b[1])]
    }
    #[inline(always)]
    fn sub(a: [L::F; 2], b: [L::F; 2]) -> [L::F; 2] {
        [L::sub(a[0], b[0]), L::sub(a[1], b[1])]
    }
    #[inline(always)]
    fn mul(a: [L::F; 2], b: [L::F; 2]) -> [L::F; 2] {
        [L::mul(a[0], b[0]), L::mul(a[1], b[1])]
    }
    #[inline(always)]
    fn div(a: [L::F; 2], b: [L::F; 2]) -> [L::F; 2] {
        [L::div(a[0], b[0]), L::div(a[1], b[1])]
    }
    #[inline(always)]
    fn min(a: [L::F; 2], b: [L::F; 2]) -> [L::F; 2] {
        [L::min(a[0], b[0]), L::min(a[1], b[1])]
    }
    #[inline(always)]
    fn max(a: [L::F; 2], b: [L::F; 2]) -> [L::F; 2] {
        [L::max(a[0], b[0]), L::max(a[1], b[1])]
    }
    #[inline(always)]
    fn lt(a: [L::F; 2], b: [L::F; 2]) -> [L::M; 2] {
        [L::lt(a[0], b[0]), L::lt(a[1], b[1])]
    }
    #[inline(always)]
    fn le(a: [L::F; 2], b: [L::F; 2]) -> [L::M; 2] {
        [L::le(a[0], b[0]), L::le(a[1], b[1])]
    }
    #[inline(always)]
    fn gt(a: [L::F; 2], b: [L::F; 2]) -> [L::M; 2] {
        [L::gt(a[0], b[0]), L::gt(a[1], b[1])]
    }
    #[inline(always)]
    fn ge(a: [L::F; 2], b: [L::F; 2]) -> [L::M; 2] {
        [L::ge(a[0], b[0]), L::ge(a[1], b[1])]
    }
    #[inline(always)]
    fn and(a: [L::M; 2], b: [L::M; 2]) -> [L::M; 2] {
        [L::and(a[0], b[0]), L::and(a[1], b[1])]
    }
    #[inline(always)]
    fn or(a: [L::M; 2], b: [L::M; 2]) -> [L::M; 2] {
        [L::or(a[0], b[0]), L::or(a[1], b[1])]
    }
    #[inline(always)]
    fn andnot(a: [L::M; 2], b: [L::M; 2]) -> [L::M; 2] {
        [L::andnot(a[0], b[0]), L::andnot(a[1], b[1])]
    }
    #[inline(always)]
    fn bits(m: [L::M; 2]) -> LaneBits {
        L::bits(m[0]) | L::bits(m[1]) << L::N
    }
    #[inline(always)]
    fn sign_bits(v: [L::F; 2]) -> LaneBits {
        L::sign_bits(v[0]) | L::sign_bits(v[1]) << L::N
    }
    #[inline(always)]
    fn select(m: [L::M; 2], a: [L::F; 2], b: [L::F; 2]) -> [L::F; 2] {
        [L::select(m[0], a[0], b[0]), L::select(m[1], a[1], b[1])]
    }
    #[inline(always)]
    fn all_lanes() -> [L::M; 2] {
        [L::all_lanes(); 2]
    }
}

#[cfg(test)]
mod tests {
    use super::super::portable::Portable;
    use super::*;

    type Two = Pair<Portable<4>>;
    type Eight = Portable<8>;

    fn bits_of(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// Every operation of a pair of 4-lane registers equals the 8-lane backend's, lane for
    /// lane and bit for bit, including the lane order of masks and sign bits.
    #[test]
    fn a_pair_of_four_lanes_is_eight_lanes() {
        let specials = [
            0.0,
            -0.0,
            1.0,
            -2.5,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            3e-39,
        ];
        let mut seed = 0x9e37_79b9_u32;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            if seed.is_multiple_of(4) {
                specials[(seed >> 8) as usize % specials.len()]
            } else {
                (seed >> 8) as f32 / (1 << 20) as f32 - 8.0
            }
        };
        for _ in 0..500 {
            let a: Vec<f32> = (0..8).map(|_| next()).collect();
            let b: Vec<f32> = (0..8).map(|_| next()).collect();
            let (pa, pb) = (Two::load(&a), Two::load(&b));
            let (ea, eb) = (Eight::load(&a), Eight::load(&b));
            let same = |p: [[f32; 4]; 2], e: [f32; 8], what: &str| {
                let mut out = [0.0f32; 8];
                Two::store(p, &mut out);
                assert_eq!(bits_of(&out), bits_of(&e), "{what} of {a:?} and {b:?}");
            };
            same(Two::add(pa, pb), Eight::add(ea, eb), "add");
            same(Two::sub(pa, pb), Eight::sub(ea, eb), "sub");
            same(Two::mul(pa, pb), Eight::mul(ea, eb), "mul");
            same(Two::div(pa, pb), Eight::div(ea, eb), "div");
            same(Two::min(pa, pb), Eight::min(ea, eb), "min");
            same(Two::max(pa, pb), Eight::max(ea, eb), "max");
            same(Two::splat(a[3]), Eight::splat(a[3]), "splat");
            let masks = [
                (Two::lt(pa, pb), Eight::lt(ea, eb)),
                (Two::le(pa, pb), Eight::le(ea, eb)),
                (Two::gt(pa, pb), Eight::gt(ea, eb)),
                (Two::ge(pa, pb), Eight::ge(ea, eb)),
            ];
            for (pm, em) in masks {
                assert_eq!(Two::bits(pm), Eight::bits(em));
                same(Two::select(pm, pa, pb), Eight::select(em, ea, eb), "select");
            }
            let (pm, em) = (Two::lt(pa, pb), Eight::lt(ea, eb));
            let (pn, en) = (Two::ge(pa, pb), Eight::ge(ea, eb));
            assert_eq!(Two::bits(Two::and(pm, pn)), Eight::bits(Eight::and(em, en)));
            assert_eq!(Two::bits(Two::or(pm, pn)), Eight::bits(Eight::or(em, en)));
            assert_eq!(
                Two::bits(Two::andnot(pm, pn)),
                Eight::bits(Eight::andnot(em, en))
            );
            assert_eq!(Two::sign_bits(pa), Eight::sign_bits(ea));
            assert_eq!(Two::bits(Two::all_lanes()), Eight::bits(Eight::all_lanes()));
        }
    }
}

//! Two registers of any backend as one packet of twice the width: `Pair<Avx2>` gives the
//! 4x4-ray packets and `Pair<Pair<Avx2>>` the 8x4-ray packets on CPUs without AVX-512;
//! `Pair<Neon>` and `Pair<Pair<Neon>>` the 4x2 and 4x4 packets on aarch64.
//!
//! A kd-tree step costs a packet the node load, one compare per register and a branch, so
//! a wider packet spreads that cost over more rays; the lanes of both halves come from
//! the same backend, so results stay bit-identical to it.

use std::marker::PhantomData;

use super::Lanes;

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
    fn bits(m: [L::M; 2]) -> u32 {
        L::bits(m[0]) | L::bits(m[1]) << L::N
    }
    #[inline(always)]
    fn sign_bits(v: [L::F; 2]) -> u32 {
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

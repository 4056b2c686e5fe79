//! Lane backends: one small trait, one file per width.
//!
//! The packet kernel is written once over [`Lanes`]; each backend implements it and nothing
//! else. Intrinsics appear only in these files. Every backend gives bit-identical results
//! for the same inputs: there is no fused multiply-add, division is exact, and `min`/`max`
//! are defined as `a < b ? a : b` and `a > b ? a : b` (SSE's rule) everywhere.

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512x2;
#[cfg(target_arch = "aarch64")]
pub(crate) mod neon;
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64", test))]
pub(crate) mod pair;
pub(crate) mod portable;
#[cfg(target_arch = "x86_64")]
pub(crate) mod sse;

/// One bit per lane of a packet, lane `i` as bit `i`: 64 bits hold the widest packet.
pub(crate) type LaneBits = u64;

/// A SIMD register of `N` f32 lanes and its comparison mask.
///
/// # Safety
/// Implementations may use intrinsics of CPU features beyond the target's baseline. Their
/// methods must only run inside a `#[target_feature]` function for those features, entered
/// after runtime detection (see `dispatch`), where they are inlined.
pub(crate) unsafe trait Lanes: Copy + 'static {
    /// Number of lanes.
    const N: usize;
    /// Lane vector.
    type F: Copy;
    /// Lane mask.
    type M: Copy;
    fn splat(x: f32) -> Self::F;
    /// Loads `N` values from the front of `p` (`p.len() >= N`).
    fn load(p: &[f32]) -> Self::F;
    /// Stores `N` values to the front of `p` (`p.len() >= N`).
    fn store(v: Self::F, p: &mut [f32]);
    fn add(a: Self::F, b: Self::F) -> Self::F;
    fn sub(a: Self::F, b: Self::F) -> Self::F;
    fn mul(a: Self::F, b: Self::F) -> Self::F;
    fn div(a: Self::F, b: Self::F) -> Self::F;
    /// `a < b ? a : b` per lane.
    fn min(a: Self::F, b: Self::F) -> Self::F;
    /// `a > b ? a : b` per lane.
    fn max(a: Self::F, b: Self::F) -> Self::F;
    fn lt(a: Self::F, b: Self::F) -> Self::M;
    fn le(a: Self::F, b: Self::F) -> Self::M;
    fn gt(a: Self::F, b: Self::F) -> Self::M;
    fn ge(a: Self::F, b: Self::F) -> Self::M;
    fn and(a: Self::M, b: Self::M) -> Self::M;
    fn or(a: Self::M, b: Self::M) -> Self::M;
    /// `a & !b`.
    fn andnot(a: Self::M, b: Self::M) -> Self::M;
    /// Lane `i` of the mask as bit `i`.
    fn bits(m: Self::M) -> LaneBits;
    /// The sign bit of lane `i` as bit `i` (movemask).
    fn sign_bits(v: Self::F) -> LaneBits;
    /// `a` where the mask is set, else `b`.
    fn select(m: Self::M, a: Self::F, b: Self::F) -> Self::F;
    /// Mask with every lane set.
    fn all_lanes() -> Self::M;
}

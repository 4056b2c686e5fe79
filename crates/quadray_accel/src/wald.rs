//! Per-triangle data for Wald's projection test (Wald 2004, as in the seed article).
//!
//! The triangle is projected onto the plane perpendicular to its dominant normal axis `k`;
//! the remaining axes are `u = (k+1) % 3` and `v = (k+2) % 3`. With `b = C - A`, `c = B - A`
//! and `N = b x c`, a hit point `P = A + beta (B - A) + gamma (C - A)` is found with one
//! division and a few multiply-adds. The kernels in `quadray_kernel` evaluate it in exactly
//! the same operation order in every SIMD width, so all widths return bit-identical `t`.

use glam::Vec3;

/// Wald's precomputed triangle: 40 bytes, 10 words, stored contiguously per tree.
///
/// `k` is the dominant axis (0, 1 or 2). A degenerate triangle (zero area, or non-finite
/// corners) is never referenced by a tree; its record is all zero with `k = 3`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C)]
pub struct WaldTriangle {
    /// Dominant axis of the normal; 3 marks a degenerate triangle.
    pub k: u32,
    /// `N[u] / N[k]`.
    pub nu: f32,
    /// `N[v] / N[k]`.
    pub nv: f32,
    /// `dot(N, A) / N[k]`.
    pub nd: f32,
    /// `b[u] / det`.
    pub bnu: f32,
    /// `-b[v] / det`.
    pub bnv: f32,
    /// `c[v] / det`.
    pub cnu: f32,
    /// `-c[u] / det`.
    pub cnv: f32,
    /// `A[u]`.
    pub au: f32,
    /// `A[v]`.
    pub av: f32,
}

// Layout-critical: the kernels stream these records.
const _: () = assert!(std::mem::size_of::<WaldTriangle>() == 40);

impl WaldTriangle {
    /// The record of a degenerate triangle.
    pub const DEGENERATE: WaldTriangle = WaldTriangle {
        k: 3,
        nu: 0.0,
        nv: 0.0,
        nd: 0.0,
        bnu: 0.0,
        bnv: 0.0,
        cnu: 0.0,
        cnv: 0.0,
        au: 0.0,
        av: 0.0,
    };

    /// Precomputes the test for triangle `(a, b, c)`; `None` when it has zero area or a
    /// non-finite corner, so it cannot be hit.
    ///
    /// The edges are first scaled by a power of two that brings their largest component
    /// near one. Unscaled, the normal is a product of two edges and `dot(N, A)` of three,
    /// so triangles of edges under about 1e-13 lost the plane's offset to underflow (hits
    /// on the wrong plane) and those of edges over about 1e19 overflowed (never hit).
    /// A power of two changes no rounding, so wherever the unscaled products stayed in
    /// range the record is bit for bit what they gave.
    pub fn new(a: Vec3, b_vert: Vec3, c_vert: Vec3) -> Option<WaldTriangle> {
        if !(a.is_finite() && b_vert.is_finite() && c_vert.is_finite()) {
            return None;
        }
        let (c, b) = (b_vert - a, c_vert - a);
        // Edges of infinite length (corners at opposite ends of f32) or all below the
        // smallest normal float: no plane to test against.
        let down = power_of_two_scale(b.abs().max(c.abs()).max_element())?;
        let (c, b) = (c * down, b * down);
        let n = b.cross(c);
        let k = if n.x.abs() > n.y.abs() {
            if n.x.abs() > n.z.abs() { 0 } else { 2 }
        } else if n.y.abs() > n.z.abs() {
            1
        } else {
            2
        };
        let u = (k + 1) % 3;
        let v = (k + 2) % 3;
        let nk = n[k];
        let det = b[u] * c[v] - b[v] * c[u];
        if nk == 0.0 || det == 0.0 || !nk.is_finite() || !det.is_finite() {
            return None;
        }
        // `b / det` of the scaled edges is the unscaled value over `down`.
        let rec = WaldTriangle {
            k: k as u32,
            nu: n[u] / nk,
            nv: n[v] / nk,
            nd: n.dot(a) / nk,
            bnu: b[u] / det * down,
            bnv: -b[v] / det * down,
            cnu: c[v] / det * down,
            cnv: -c[u] / det * down,
            au: a[u],
            av: a[v],
        };
        let all = [
            rec.nu, rec.nv, rec.nd, rec.bnu, rec.bnv, rec.cnu, rec.cnv, rec.au, rec.av,
        ];
        if all.iter().all(|x| x.is_finite()) {
            Some(rec)
        } else {
            None
        }
    }

    /// True for the record of a triangle that can never be hit.
    pub fn is_degenerate(&self) -> bool {
        self.k > 2
    }
}

/// The power of two that brings `largest` (a magnitude) into `[1, 4)`; `None` unless it
/// is finite and at least `f32::MIN_POSITIVE`. Multiplying by a power of two rounds
/// nothing, so a computation on values scaled by it gives the unscaled results exactly
/// wherever those stayed in range, and stays in range where they would not have.
pub fn power_of_two_scale(largest: f32) -> Option<f32> {
    if !(largest.is_finite() && largest >= f32::MIN_POSITIVE) {
        return None;
    }
    // The exponent of `largest`, kept to where its reciprocal is a normal float too.
    let e = (((largest.to_bits() >> 23) & 0xff) as i32 - 127).clamp(-126, 126);
    Some(f32::from_bits(((127 - e) as u32) << 23))
}

//! The mono-ray kernel: one ray through one kd-tree with a fixed stack (the seed's pseudo
//! code), and the brute-force reference.

use std::mem::MaybeUninit;

use quadray_accel::{Aabb, KdTree, WaldTriangle};

use crate::Hit;
use crate::work;

// Unchecked reads of a tree's arrays. The builder establishes, and `KdTree::validate`
// checks in the tests, that child, leaf and triangle indices are in range; `KdTree` has no
// public constructor other than the builder.
#[inline(always)]
pub(crate) fn node_at(nodes: &[quadray_accel::KdNode], i: usize) -> quadray_accel::KdNode {
    debug_assert!(i < nodes.len());
    // SAFETY: see above; i is a child index written by the builder.
    unsafe { *nodes.get_unchecked(i) }
}
/// Direction signs as bits (bit `a` set: negative along axis `a`), so that a kd step finds
/// its near child by a shift of a register rather than a load from a sign array, which sat
/// on the path from one node's load to the next (one worker, four alternated runs: mono's
/// primary rays 5-9% faster on sibenik and bathroom, packet4's 3-5%, packet32's 0-3%).
#[inline(always)]
pub(crate) fn neg_bits(neg: [usize; 3]) -> usize {
    neg[0] | (neg[1] << 1) | (neg[2] << 2)
}
/// The near and far children of inner node `n`, which splits axis `a`, for a walk whose
/// direction signs are `neg_bits` (see [`neg_bits`]).
#[inline(always)]
pub(crate) fn near_far(n: &quadray_accel::KdNode, a: usize, neg_bits: usize) -> (usize, usize) {
    let near_side = (neg_bits >> a) & 1;
    (
        n.first_child() + near_side,
        n.first_child() + (1 - near_side),
    )
}
/// Asks for the cache line at `p` ahead of use.
#[inline(always)]
fn prefetch_line(p: *const i8) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint; it never faults, whatever the address.
    unsafe {
        core::arch::x86_64::_mm_prefetch::<{ core::arch::x86_64::_MM_HINT_T0 }>(p);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}
/// Asks for the cache line of node `i`'s children ahead of use (for a far child pushed on
/// the stack: its subtree is visited after the near one, by when the line has arrived);
/// for a leaf, the line of its triangle ids.
#[inline(always)]
pub(crate) fn prefetch_children(nodes: &[quadray_accel::KdNode], ids: &[u32], i: usize) {
    let n = node_at(nodes, i);
    prefetch_line(if n.is_leaf() {
        ids.as_ptr().wrapping_add(n.leaf_offset()) as *const i8
    } else {
        nodes.as_ptr().wrapping_add(n.first_child()) as *const i8
    });
}
/// Asks for the records of a leaf's triangles before the first is tested, so that their
/// cache misses overlap instead of following one another.
#[inline(always)]
pub(crate) fn prefetch_tris(tris: &[WaldTriangle], ids: &[u32]) {
    for &i in ids.iter().skip(1) {
        // Both lines a 40-byte record may span.
        let p = tris.as_ptr().wrapping_add(i as usize) as *const i8;
        prefetch_line(p);
        prefetch_line(p.wrapping_add(std::mem::size_of::<WaldTriangle>() - 1));
    }
}
#[inline(always)]
pub(crate) fn leaf_ids(ids: &[u32], off: usize, cnt: usize) -> &[u32] {
    debug_assert!(off + cnt <= ids.len());
    // SAFETY: leaf ranges are written by the builder inside the id list.
    unsafe { ids.get_unchecked(off..off + cnt) }
}
#[inline(always)]
pub(crate) fn corner_at(c: &[[glam::Vec3; 3]], i: u32) -> &[glam::Vec3; 3] {
    debug_assert!((i as usize) < c.len());
    // SAFETY: a watertight tree keeps corners for every mesh triangle.
    unsafe { c.get_unchecked(i as usize) }
}
#[inline(always)]
pub(crate) fn tri_at(tris: &[WaldTriangle], i: u32) -> &WaldTriangle {
    debug_assert!((i as usize) < tris.len());
    // SAFETY: leaf ids are triangle indices of the mesh the tree was built over.
    unsafe { tris.get_unchecked(i as usize) }
}

/// `[x, y, z, x, y]`: the axes after `k` at `k + 1` and `k + 2`. Read through a table
/// (`MOD3[k + 1]`), they cost Wald's test two loads and two bounds checks a triangle; on
/// kitchen, without them, callgrind counts 5.4% fewer instructions in packet4's closest
/// hits and 7.5% fewer in mono's.
#[inline(always)]
pub(crate) fn cyclic<F: Copy>(v: [F; 3]) -> [F; 5] {
    [v[0], v[1], v[2], v[0], v[1]]
}

/// A ray prepared for one tree: origin, direction and reciprocal direction as arrays.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MonoRay {
    /// Origin and direction by axis, x, y and z, then x and y again ([`cyclic`]).
    pub o: [f32; 5],
    pub d: [f32; 5],
    pub rcp: [f32; 3],
    pub tmin: f32,
}

impl MonoRay {
    /// The origin's three components.
    #[inline(always)]
    pub fn origin(&self) -> [f32; 3] {
        [self.o[0], self.o[1], self.o[2]]
    }
    /// The direction's three components.
    #[inline(always)]
    pub fn direction(&self) -> [f32; 3] {
        [self.d[0], self.d[1], self.d[2]]
    }
    #[inline(always)]
    pub fn new(o: [f32; 3], d: [f32; 3], tmin: f32) -> MonoRay {
        MonoRay {
            o: cyclic(o),
            d: cyclic(d),
            rcp: [
                crate::safe_rcp(d[0]),
                crate::safe_rcp(d[1]),
                crate::safe_rcp(d[2]),
            ],
            tmin,
        }
    }
}

/// True for a ray lying in the split plane and parallel to it: `(split - o) * rcp` is then
/// 0 times the large stand-in reciprocal, which says nothing about the side.
#[inline(always)]
fn on_plane(r: &MonoRay, a: usize, split: f32) -> bool {
    split == r.o[a] && (r.rcp[a] == crate::ray::RCP_BIG || r.rcp[a] == -crate::ray::RCP_BIG)
}

/// Wald's test of one ray against one record, in the exact operation order of the packet
/// kernel, so both give bit-identical `t`, `u` and `v`. Returns a hit in `(tmin, tbest)`.
#[inline(always)]
pub(crate) fn wald_test(
    rec: &WaldTriangle,
    o: &[f32; 5],
    d: &[f32; 5],
    tmin: f32,
    tbest: f32,
) -> Option<(f32, f32, f32)> {
    let k = rec.k as usize;
    if k > 2 {
        return None;
    }
    let (ku, kv) = (k + 1, k + 2);
    let den = (rec.nu * d[ku] + rec.nv * d[kv]) + d[k];
    let num = ((rec.nd - o[k]) - o[ku] * rec.nu) - o[kv] * rec.nv;
    let t = num / den;
    if !(tbest > t && t > tmin) {
        return None;
    }
    let hu = (o[ku] + t * d[ku]) - rec.au;
    let hv = (o[kv] + t * d[kv]) - rec.av;
    let u = hv * rec.bnu + hu * rec.bnv;
    let v = hu * rec.cnu + hv * rec.cnv;
    if u >= 0.0 && v >= 0.0 && (u + v) <= 1.0 {
        Some((t, u, v))
    } else {
        None
    }
}

/// The per-ray shear of the watertight test (Woop, Benthin and Wald 2013): axis `kz` is
/// where the ray runs, `kx` and `ky` the other two (swapped for a negative `kz` so the
/// winding is kept); `s` maps the ray onto the +z axis.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Shear {
    pub kx: usize,
    pub ky: usize,
    pub kz: usize,
    pub sx: f32,
    pub sy: f32,
    pub sz: f32,
}

impl Shear {
    /// The shear for direction `d` along axis `kz` (normally its dominant axis).
    #[inline(always)]
    pub fn along(d: &[f32; 3], kz: usize) -> Shear {
        let (kx, ky) = Shear::axes(kz, d[kz] < 0.0);
        Shear {
            kx,
            ky,
            kz,
            sx: d[kx] / d[kz],
            sy: d[ky] / d[kz],
            sz: 1.0 / d[kz],
        }
    }
    /// The two axes across `kz`, in winding order: the next two, swapped when the ray
    /// runs toward negative `kz` (shared by the packets' shear, so both pick the same).
    #[inline(always)]
    pub fn axes(kz: usize, negative: bool) -> (usize, usize) {
        let (kx, ky) = ((kz + 1) % 3, (kz + 2) % 3);
        if negative { (ky, kx) } else { (kx, ky) }
    }
    /// The shear along the dominant axis of `d`.
    #[inline(always)]
    pub fn of(d: &[f32; 3]) -> Shear {
        let a = [d[0].abs(), d[1].abs(), d[2].abs()];
        let kz = if a[0] > a[1] {
            if a[0] > a[2] { 0 } else { 2 }
        } else if a[1] > a[2] {
            1
        } else {
            2
        };
        Shear::along(d, kz)
    }
}

/// The watertight ray-triangle test (Woop, Benthin and Wald 2013): edge functions in the
/// ray's sheared space, recomputed in f64 when one is exactly zero, so a ray through a
/// shared edge or vertex hits at least one of the triangles there. Returns a hit in
/// `(tmin, tbest)` with the barycentric weights of the second and third corners.
#[inline(always)]
pub(crate) fn woop_test(
    v: &[glam::Vec3; 3],
    o: &[f32; 3],
    sh: &Shear,
    tmin: f32,
    tbest: f32,
) -> Option<(f32, f32, f32)> {
    let rel = |p: glam::Vec3| [p.x - o[0], p.y - o[1], p.z - o[2]];
    let (a, b, c) = (rel(v[0]), rel(v[1]), rel(v[2]));
    let (ax, ay) = (a[sh.kx] - sh.sx * a[sh.kz], a[sh.ky] - sh.sy * a[sh.kz]);
    let (bx, by) = (b[sh.kx] - sh.sx * b[sh.kz], b[sh.ky] - sh.sy * b[sh.kz]);
    let (cx, cy) = (c[sh.kx] - sh.sx * c[sh.kz], c[sh.ky] - sh.sy * c[sh.kz]);
    let mut u = cx * by - cy * bx;
    let mut w = bx * ay - by * ax;
    let mut vv = ax * cy - ay * cx;
    if u == 0.0 || vv == 0.0 || w == 0.0 {
        // Exactly on an edge in f32: decide in f64 so neighbours agree.
        u = (cx as f64 * by as f64 - cy as f64 * bx as f64) as f32;
        vv = (ax as f64 * cy as f64 - ay as f64 * cx as f64) as f32;
        w = (bx as f64 * ay as f64 - by as f64 * ax as f64) as f32;
    }
    if (u < 0.0 || vv < 0.0 || w < 0.0) && (u > 0.0 || vv > 0.0 || w > 0.0) {
        return None;
    }
    let det = u + vv + w;
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let (az, bz, cz) = (sh.sz * a[sh.kz], sh.sz * b[sh.kz], sh.sz * c[sh.kz]);
    let t = (u * az + vv * bz + w * cz) / det;
    if !(t > tmin && t < tbest) {
        return None;
    }
    Some((t, vv / det, w / det))
}

/// Entry and exit of the ray with a box (slab test), clipped to `(tmin, tmax)`; the box
/// is missed when entry > exit. `b` must not be empty.
#[inline(always)]
pub(crate) fn slab(b: &Aabb, r: &MonoRay, tmax: f32) -> (f32, f32) {
    let (mut tn, mut tf) = (r.tmin, tmax);
    for a in 0..3 {
        let t0 = (b.min[a] - r.o[a]) * r.rcp[a];
        let t1 = (b.max[a] - r.o[a]) * r.rcp[a];
        let (lo, hi) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
        tn = if lo > tn { lo } else { tn };
        tf = if hi < tf { hi } else { tf };
    }
    (tn, tf)
}

/// Entry and exit of the ray with the tree's box, clipped to `(tmin, tmax)`.
#[inline(always)]
fn clip_root(tree: &KdTree, r: &MonoRay, tmax: f32) -> Option<(f32, f32)> {
    let b = tree.clip_bounds();
    if b.is_empty() {
        return None;
    }
    let (tn, tf) = slab(&b, r, tmax);
    if tn <= tf { Some((tn, tf)) } else { None }
}

/// Closest hit in `(r.tmin, best.t)`; updates `best` (with instance id `inst`) and returns
/// true when it found a closer hit.
pub(crate) fn intersect_tree(tree: &KdTree, r: &MonoRay, best: &mut Hit, inst: u32) -> bool {
    let Some((mut tn, mut tf)) = clip_root(tree, r, best.t) else {
        return false;
    };
    work::count!(work::count_walk());
    let nodes = tree.nodes();
    let leaf_tris = tree.leaf_triangles();
    let tris = tree.triangles();
    let corners = tree.corners();
    let shear = tree.watertight().then(|| Shear::of(&r.direction()));
    let o3 = r.origin();
    let neg = [
        (r.rcp[0] < 0.0) as usize,
        (r.rcp[1] < 0.0) as usize,
        (r.rcp[2] < 0.0) as usize,
    ];
    let neg_bits = neg_bits(neg);
    // Uninitialised: zeroing the entries cost a `memset` per ray (63 of kitchen's ~1,960
    // instructions a ray). Entries below `sp` are always written.
    let mut stack = [const { MaybeUninit::<(u32, f32, f32)>::uninit() };
        quadray_accel::MAX_TREE_DEPTH as usize + 4];
    let mut sp = 0usize;
    let mut node = 0usize;
    let mut found = false;
    loop {
        // Descend to a leaf, pushing far children the ray also crosses.
        let mut n = node_at(nodes, node);
        while !n.is_leaf() {
            work::count!(work::count_step());
            let a = n.axis();
            let d = (n.split() - r.o[a]) * r.rcp[a];
            let (near, far) = near_far(&n, a, neg_bits);
            if on_plane(r, a, n.split()) {
                // In the plane and parallel to it: both sides, whole interval.
                stack[sp].write((far as u32, tn, tf));
                sp += 1;
                node = near;
            } else if d <= tn {
                node = far;
            } else if d >= tf {
                node = near;
            } else {
                stack[sp].write((far as u32, d, tf));
                sp += 1;
                node = near;
                tf = d;
            }
            n = node_at(nodes, node);
        }
        // Test the leaf's triangles.
        work::count!(work::count_leaf());
        let (off, cnt) = (n.leaf_offset(), n.leaf_count());
        for &ti in leaf_ids(leaf_tris, off, cnt) {
            work::count!(work::count_test(1));
            let h = match &shear {
                None => wald_test(tri_at(tris, ti), &r.o, &r.d, r.tmin, best.t),
                Some(sh) => woop_test(corner_at(corners, ti), &o3, sh, r.tmin, best.t),
            };
            if let Some((t, u, v)) = h {
                *best = Hit {
                    t,
                    u,
                    v,
                    prim: ti,
                    inst,
                };
                found = true;
            }
        }
        if best.t <= tf {
            return found;
        }
        // Resume at the nearest pushed node the hit so far does not rule out.
        loop {
            if sp == 0 {
                return found;
            }
            sp -= 1;
            // SAFETY: entries below the old `sp` were written by pushes.
            let (nn, ntn, ntf) = unsafe { stack[sp].assume_init() };
            if ntn < best.t {
                node = nn as usize;
                tn = ntn;
                tf = ntf;
                break;
            }
        }
    }
}

/// Any hit in `(r.tmin, tmax)`.
pub(crate) fn occluded_tree(tree: &KdTree, r: &MonoRay, tmax: f32) -> bool {
    let Some((mut tn, mut tf)) = clip_root(tree, r, tmax) else {
        return false;
    };
    let nodes = tree.nodes();
    let leaf_tris = tree.leaf_triangles();
    let tris = tree.triangles();
    let corners = tree.corners();
    let shear = tree.watertight().then(|| Shear::of(&r.direction()));
    let o3 = r.origin();
    let neg = [
        (r.rcp[0] < 0.0) as usize,
        (r.rcp[1] < 0.0) as usize,
        (r.rcp[2] < 0.0) as usize,
    ];
    let neg_bits = neg_bits(neg);
    // Uninitialised, as in `intersect_tree`.
    let mut stack = [const { MaybeUninit::<(u32, f32, f32)>::uninit() };
        quadray_accel::MAX_TREE_DEPTH as usize + 4];
    let mut sp = 0usize;
    let mut node = 0usize;
    loop {
        let mut n = node_at(nodes, node);
        while !n.is_leaf() {
            let a = n.axis();
            let d = (n.split() - r.o[a]) * r.rcp[a];
            let (near, far) = near_far(&n, a, neg_bits);
            if on_plane(r, a, n.split()) {
                // In the plane and parallel to it: both sides, whole interval.
                stack[sp].write((near as u32, tn, tf));
                sp += 1;
                node = far;
            } else if d <= tn {
                node = far;
            } else if d >= tf {
                node = near;
            } else {
                // Far side first, as the packet kernel does (see its `occluded_tree`).
                stack[sp].write((near as u32, tn, d));
                sp += 1;
                node = far;
                tn = d;
            }
            n = node_at(nodes, node);
        }
        let (off, cnt) = (n.leaf_offset(), n.leaf_count());
        for &ti in leaf_ids(leaf_tris, off, cnt) {
            let h = match &shear {
                None => wald_test(tri_at(tris, ti), &r.o, &r.d, r.tmin, tmax),
                Some(sh) => woop_test(corner_at(corners, ti), &o3, sh, r.tmin, tmax),
            };
            if h.is_some() {
                return true;
            }
        }
        if sp == 0 {
            return false;
        }
        sp -= 1;
        // SAFETY: entries below the old `sp` were written by pushes.
        let (nn, ntn, ntf) = unsafe { stack[sp].assume_init() };
        node = nn as usize;
        tn = ntn;
        tf = ntf;
    }
}

/// Brute force: every record of the tree, no traversal. The reference for tests.
pub(crate) fn intersect_brute(tree: &KdTree, r: &MonoRay, best: &mut Hit, inst: u32) -> bool {
    let mut found = false;
    let shear = tree.watertight().then(|| Shear::of(&r.direction()));
    let o3 = r.origin();
    for (i, rec) in tree.triangles().iter().enumerate() {
        let h = match &shear {
            Some(sh) if !rec.is_degenerate() => {
                woop_test(&tree.corners()[i], &o3, sh, r.tmin, best.t)
            }
            _ => wald_test(rec, &r.o, &r.d, r.tmin, best.t),
        };
        if let Some((t, u, v)) = h {
            *best = Hit {
                t,
                u,
                v,
                prim: i as u32,
                inst,
            };
            found = true;
        }
    }
    found
}

/// Brute-force any hit.
pub(crate) fn occluded_brute(tree: &KdTree, r: &MonoRay, tmax: f32) -> bool {
    let shear = tree.watertight().then(|| Shear::of(&r.direction()));
    let o3 = r.origin();
    tree.triangles()
        .iter()
        .enumerate()
        .any(|(i, rec)| match &shear {
            Some(sh) if !rec.is_degenerate() => {
                woop_test(&tree.corners()[i], &o3, sh, r.tmin, tmax).is_some()
            }
            _ => wald_test(rec, &r.o, &r.d, r.tmin, tmax).is_some(),
        })
}

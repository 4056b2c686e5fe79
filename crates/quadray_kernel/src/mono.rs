//! The mono-ray kernel: one ray through one kd-tree with a fixed stack (the seed's pseudo
//! code), and the brute-force reference.

use quadray_accel::{KdTree, WaldTriangle};

use crate::Hit;

const MOD3: [usize; 5] = [0, 1, 2, 0, 1];

// Unchecked reads of a tree's arrays. The builder establishes, and `KdTree::validate`
// checks in the tests, that child, leaf and triangle indices are in range; `KdTree` has no
// public constructor other than the builder.
#[inline(always)]
pub(crate) fn node_at(nodes: &[quadray_accel::KdNode], i: usize) -> quadray_accel::KdNode {
    debug_assert!(i < nodes.len());
    // SAFETY: see above; i is a child index written by the builder.
    unsafe { *nodes.get_unchecked(i) }
}
#[inline(always)]
pub(crate) fn leaf_ids(ids: &[u32], off: usize, cnt: usize) -> &[u32] {
    debug_assert!(off + cnt <= ids.len());
    // SAFETY: leaf ranges are written by the builder inside the id list.
    unsafe { ids.get_unchecked(off..off + cnt) }
}
#[inline(always)]
pub(crate) fn tri_at(tris: &[WaldTriangle], i: u32) -> &WaldTriangle {
    debug_assert!((i as usize) < tris.len());
    // SAFETY: leaf ids are triangle indices of the mesh the tree was built over.
    unsafe { tris.get_unchecked(i as usize) }
}

/// A ray prepared for one tree: origin, direction and reciprocal direction as arrays.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MonoRay {
    pub o: [f32; 3],
    pub d: [f32; 3],
    pub rcp: [f32; 3],
    pub tmin: f32,
}

impl MonoRay {
    #[inline(always)]
    pub fn new(o: [f32; 3], d: [f32; 3], tmin: f32) -> MonoRay {
        MonoRay { o, d, rcp: [crate::safe_rcp(d[0]), crate::safe_rcp(d[1]), crate::safe_rcp(d[2])], tmin }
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
pub(crate) fn wald_test(rec: &WaldTriangle, o: &[f32; 3], d: &[f32; 3], tmin: f32, tbest: f32) -> Option<(f32, f32, f32)> {
    let k = rec.k as usize;
    if k > 2 {
        return None;
    }
    let (ku, kv) = (MOD3[k + 1], MOD3[k + 2]);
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
    if u >= 0.0 && v >= 0.0 && (u + v) <= 1.0 { Some((t, u, v)) } else { None }
}

/// Entry and exit of the ray with the tree's box, clipped to `(tmin, tmax)`.
#[inline(always)]
fn clip_root(tree: &KdTree, r: &MonoRay, tmax: f32) -> Option<(f32, f32)> {
    let b = tree.clip_bounds();
    if b.is_empty() {
        return None;
    }
    let (mut tn, mut tf) = (r.tmin, tmax);
    for a in 0..3 {
        let t0 = (b.min[a] - r.o[a]) * r.rcp[a];
        let t1 = (b.max[a] - r.o[a]) * r.rcp[a];
        let (lo, hi) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
        tn = if lo > tn { lo } else { tn };
        tf = if hi < tf { hi } else { tf };
    }
    if tn <= tf { Some((tn, tf)) } else { None }
}

/// Closest hit in `(r.tmin, best.t)`; updates `best` (with instance id `inst`) and returns
/// true when it found a closer hit.
pub(crate) fn intersect_tree(tree: &KdTree, r: &MonoRay, best: &mut Hit, inst: u32) -> bool {
    let Some((mut tn, mut tf)) = clip_root(tree, r, best.t) else { return false };
    let nodes = tree.nodes();
    let leaf_tris = tree.leaf_triangles();
    let tris = tree.triangles();
    let neg = [(r.rcp[0] < 0.0) as usize, (r.rcp[1] < 0.0) as usize, (r.rcp[2] < 0.0) as usize];
    let mut stack = [(0u32, 0.0f32, 0.0f32); quadray_accel::MAX_TREE_DEPTH as usize + 4];
    let mut sp = 0usize;
    let mut node = 0usize;
    let mut found = false;
    loop {
        // Descend to a leaf, pushing far children the ray also crosses.
        let mut n = node_at(nodes, node);
        while !n.is_leaf() {
            let a = n.axis();
            let d = (n.split() - r.o[a]) * r.rcp[a];
            let near = n.first_child() + neg[a];
            let far = n.first_child() + (1 - neg[a]);
            if on_plane(&r, a, n.split()) {
                // In the plane and parallel to it: both sides, whole interval.
                stack[sp] = (far as u32, tn, tf);
                sp += 1;
                node = near;
            } else if d <= tn {
                node = far;
            } else if d >= tf {
                node = near;
            } else {
                stack[sp] = (far as u32, d, tf);
                sp += 1;
                node = near;
                tf = d;
            }
            n = node_at(nodes, node);
        }
        // Test the leaf's triangles.
        let (off, cnt) = (n.leaf_offset(), n.leaf_count());
        for &ti in leaf_ids(leaf_tris, off, cnt) {
            if let Some((t, u, v)) = wald_test(tri_at(tris, ti), &r.o, &r.d, r.tmin, best.t) {
                *best = Hit { t, u, v, prim: ti, inst };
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
            let (nn, ntn, ntf) = stack[sp];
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
    let Some((mut tn, mut tf)) = clip_root(tree, r, tmax) else { return false };
    let nodes = tree.nodes();
    let leaf_tris = tree.leaf_triangles();
    let tris = tree.triangles();
    let neg = [(r.rcp[0] < 0.0) as usize, (r.rcp[1] < 0.0) as usize, (r.rcp[2] < 0.0) as usize];
    let mut stack = [(0u32, 0.0f32, 0.0f32); quadray_accel::MAX_TREE_DEPTH as usize + 4];
    let mut sp = 0usize;
    let mut node = 0usize;
    loop {
        let mut n = node_at(nodes, node);
        while !n.is_leaf() {
            let a = n.axis();
            let d = (n.split() - r.o[a]) * r.rcp[a];
            let near = n.first_child() + neg[a];
            let far = n.first_child() + (1 - neg[a]);
            if on_plane(&r, a, n.split()) {
                // In the plane and parallel to it: both sides, whole interval.
                stack[sp] = (far as u32, tn, tf);
                sp += 1;
                node = near;
            } else if d <= tn {
                node = far;
            } else if d >= tf {
                node = near;
            } else {
                stack[sp] = (far as u32, d, tf);
                sp += 1;
                node = near;
                tf = d;
            }
            n = node_at(nodes, node);
        }
        let (off, cnt) = (n.leaf_offset(), n.leaf_count());
        for &ti in leaf_ids(leaf_tris, off, cnt) {
            if wald_test(tri_at(tris, ti), &r.o, &r.d, r.tmin, tmax).is_some() {
                return true;
            }
        }
        if sp == 0 {
            return false;
        }
        sp -= 1;
        let (nn, ntn, ntf) = stack[sp];
        node = nn as usize;
        tn = ntn;
        tf = ntf;
    }
}

/// Brute force: every record of the tree, no traversal. The reference for tests.
pub(crate) fn intersect_brute(tree: &KdTree, r: &MonoRay, best: &mut Hit, inst: u32) -> bool {
    let mut found = false;
    for (i, rec) in tree.triangles().iter().enumerate() {
        if let Some((t, u, v)) = wald_test(rec, &r.o, &r.d, r.tmin, best.t) {
            *best = Hit { t, u, v, prim: i as u32, inst };
            found = true;
        }
    }
    found
}

/// Brute-force any hit.
pub(crate) fn occluded_brute(tree: &KdTree, r: &MonoRay, tmax: f32) -> bool {
    tree.triangles().iter().any(|rec| wald_test(rec, &r.o, &r.d, r.tmin, tmax).is_some())
}

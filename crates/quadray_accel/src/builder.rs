//! SAH kd-tree construction in O(N log N).
//!
//! Large nodes choose their split from binned counts (one pass over the references for
//! all three axes, then a sweep over the bin boundaries); nodes of at most
//! `exact_below` references sort their split events and sweep every candidate plane, as
//! Wald and Havran (2006, "On building fast kd-trees for ray tracing") do for the whole
//! tree. Each level touches every reference a constant number of times, so the build is
//! O(N log N). References that straddle a split have their bounds clipped to each side's box.

use std::time::Instant;

use glam::Vec3;

use crate::tree::{BuildStats, KdNode, KdTree, MAX_TREE_DEPTH, split_box};
use crate::{Aabb, Mesh, WaldTriangle};

/// Settings of the SAH builder. The costs are relative: only their ratio matters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KdSettings {
    /// Cost of visiting one inner node.
    pub traversal_cost: f32,
    /// Cost of one ray-triangle test.
    pub intersection_cost: f32,
    /// Fraction taken off a split's cost when one side is empty (0..1): cutting off empty
    /// space early lets rays skip it in one step.
    pub empty_bonus: f32,
    /// Deepest leaf allowed; 0 means `8 + 1.3 log2(N)`. Never more than [`MAX_TREE_DEPTH`].
    pub max_depth: u32,
    /// Nodes with at most this many triangles become leaves without trying a split.
    pub leaf_size: u32,
    /// Bins per axis for nodes too large for the exact sweep (2..=256).
    pub bins: u32,
    /// Nodes with at most this many references use the exact event sweep.
    pub exact_below: u32,
    /// Keep the triangles' corners for the watertight test (Woop, Benthin and Wald 2013)
    /// and have every kernel use it on this tree, instead of Wald's projection test.
    pub watertight: bool,
}

impl KdSettings {
    /// The default: binned SAH with 32 bins at every level, traversal cost twice the
    /// intersection cost (packets pay less per triangle than per node). Measured against
    /// `exact_below: 256, traversal 1, intersection 1.5` (bench, packet16, one thread): build
    /// 2.0 s instead of 3.2 s on bathroom, tracing within the machine's noise.
    pub const BALANCED: KdSettings = KdSettings {
        traversal_cost: 2.0,
        intersection_cost: 1.0,
        empty_bonus: 0.2,
        max_depth: 0,
        leaf_size: 1,
        bins: 32,
        exact_below: 0,
        watertight: false,
    };
    /// Quicker builds for meshes rebuilt every frame: fewer bins, larger leaves.
    pub const FAST: KdSettings = KdSettings {
        bins: 16,
        leaf_size: 2,
        traversal_cost: 3.0,
        ..Self::BALANCED
    };
    /// Builds for meshes rebuilt every frame (deforming characters, cloth): high traversal
    /// cost and leaves of up to 8 triangles give shallow trees. Measured on sibenik (one
    /// core): 70 ms (0.96 µs per triangle) against FAST's 136 ms, at twice the SAH cost.
    pub const REBUILD: KdSettings = KdSettings {
        bins: 16,
        leaf_size: 8,
        traversal_cost: 8.0,
        ..Self::BALANCED
    };
    /// Slower builds: the exact event sweep for nodes of up to 256 references.
    pub const QUALITY: KdSettings = KdSettings {
        bins: 64,
        exact_below: 256,
        ..Self::BALANCED
    };

    /// The depth limit for a mesh of `n` triangles.
    pub fn depth_limit(&self, n: usize) -> u32 {
        let auto = (8.0 + 1.3 * (n.max(1) as f32).log2()).round() as u32;
        let d = if self.max_depth == 0 {
            auto
        } else {
            self.max_depth
        };
        d.min(MAX_TREE_DEPTH)
    }
}

impl Default for KdSettings {
    fn default() -> Self {
        Self::BALANCED
    }
}

/// A triangle reference with its bounds clipped to the current node.
#[derive(Clone, Copy)]
struct Ref {
    tri: u32,
    lo: [f32; 3],
    hi: [f32; 3],
}

struct Split {
    axis: usize,
    pos: f32,
    cost: f32,
}

struct Builder<'a> {
    s: &'a KdSettings,
    mesh: &'a Mesh,
    nodes: Vec<KdNode>,
    leaf_tris: Vec<u32>,
    max_depth_seen: u32,
    leaves: usize,
    empty_leaves: usize,
    depth_limit: u32,
    events: Vec<(f32, u8)>,
    counts: Vec<u32>,
    /// Scale of the whole mesh, for the thinnest cell allowed.
    scale: f32,
}

/// Cells thinner than this, relative to the coordinate and mesh size, are never made: rays
/// crossing a sliver cell get entry and exit distances that rounding can swap, and the
/// traversal would skip it (measured: one leaking pixel per legocar frame without this).
const MIN_CELL: f32 = 1e-6;

impl KdTree {
    /// Builds a tree over `mesh` with the default settings.
    pub fn build(mesh: &Mesh) -> KdTree {
        Self::build_with(mesh, &KdSettings::default())
    }

    /// Builds a tree over `mesh`.
    ///
    /// Triangles with zero area or a NaN or infinite corner are dropped and counted in
    /// [`BuildStats::dropped_triangles`]; they are never traversed. An empty mesh gives a tree
    /// of one empty leaf. Invalid settings are clamped into range.
    pub fn build_with(mesh: &Mesh, settings: &KdSettings) -> KdTree {
        let start = Instant::now();
        let mut s = *settings;
        s.bins = s.bins.clamp(2, 256);
        s.traversal_cost = if s.traversal_cost.is_finite() && s.traversal_cost > 0.0 {
            s.traversal_cost
        } else {
            1.0
        };
        s.intersection_cost = if s.intersection_cost.is_finite() && s.intersection_cost > 0.0 {
            s.intersection_cost
        } else {
            1.5
        };
        s.empty_bonus = if s.empty_bonus.is_finite() {
            s.empty_bonus.clamp(0.0, 0.99)
        } else {
            0.0
        };

        // Step 1: precompute the Wald records; keep the triangles that can be hit.
        let n = mesh.triangle_count();
        let mut tris = Vec::with_capacity(n);
        let mut refs = Vec::with_capacity(n);
        let mut bounds = Aabb::EMPTY;
        let mut non_finite = 0;
        for i in 0..n {
            let [a, b, c] = mesh.triangle(i);
            match WaldTriangle::new(a, b, c) {
                Some(rec) => {
                    tris.push(rec);
                    let lo = a.min(b).min(c);
                    let hi = a.max(b).max(c);
                    bounds.grow(lo);
                    bounds.grow(hi);
                    refs.push(Ref {
                        tri: i as u32,
                        lo: lo.to_array(),
                        hi: hi.to_array(),
                    });
                }
                None => {
                    if !(a.is_finite() && b.is_finite() && c.is_finite()) {
                        non_finite += 1;
                    }
                    tris.push(WaldTriangle::DEGENERATE);
                }
            }
        }
        let kept = refs.len();

        // Step 2: recursive SAH subdivision.
        let mut bld = Builder {
            s: &s,
            mesh,
            nodes: vec![KdNode::leaf(0, 0)],
            leaf_tris: Vec::with_capacity(kept * 2),
            max_depth_seen: 0,
            leaves: 0,
            empty_leaves: 0,
            depth_limit: s.depth_limit(n),
            events: Vec::new(),
            counts: Vec::new(),
            scale: bounds.diagonal(),
        };
        if kept == 0 {
            bld.leaves = 1;
            bld.empty_leaves = 1;
        } else {
            bld.subdivide(0, bounds, refs, 0);
        }

        let Builder {
            nodes,
            leaf_tris,
            max_depth_seen,
            leaves,
            empty_leaves,
            ..
        } = bld;
        let bytes = nodes.len() * 8
            + leaf_tris.len() * 4
            + tris.len() * std::mem::size_of::<WaldTriangle>();
        let mut tree = KdTree {
            stats: BuildStats {
                triangles: n,
                dropped_triangles: n - kept,
                non_finite_triangles: non_finite,
                nodes: nodes.len(),
                leaves,
                empty_leaves,
                max_depth: max_depth_seen,
                refs_per_triangle: if kept == 0 {
                    0.0
                } else {
                    leaf_tris.len() as f32 / kept as f32
                },
                sah_cost: 0.0,
                bytes,
                build_ms: 0.0,
            },
            nodes,
            leaf_tris,
            verts: if s.watertight {
                (0..n).map(|i| mesh.triangle(i)).collect()
            } else {
                Vec::new()
            },
            tris,
            bounds: if kept == 0 { Aabb::EMPTY } else { bounds },
            clip_bounds: if kept == 0 {
                Aabb::EMPTY
            } else {
                crate::tree::padded(&bounds)
            },
            settings: s,
        };
        tree.stats.build_ms = start.elapsed().as_secs_f64() * 1e3;
        tree.stats.sah_cost = tree.compute_sah();
        tree
    }
}

impl Builder<'_> {
    fn make_leaf(&mut self, node: usize, refs: &[Ref], depth: u32) {
        let off = self.leaf_tris.len() as u32;
        self.leaf_tris.extend(refs.iter().map(|r| r.tri));
        self.nodes[node] = KdNode::leaf(off, refs.len() as u32);
        self.leaves += 1;
        if refs.is_empty() {
            self.empty_leaves += 1;
        }
        self.max_depth_seen = self.max_depth_seen.max(depth);
    }

    fn subdivide(&mut self, node: usize, bounds: Aabb, refs: Vec<Ref>, depth: u32) {
        let n = refs.len();
        if n <= self.s.leaf_size as usize || depth >= self.depth_limit {
            self.make_leaf(node, &refs, depth);
            return;
        }
        let split = if n <= self.s.exact_below as usize {
            self.exact_split(&refs, &bounds)
        } else {
            self.binned_split(&refs, &bounds)
        };
        let leaf_cost = self.s.intersection_cost * n as f32;
        let Some(split) = split.filter(|sp| sp.cost < leaf_cost) else {
            self.make_leaf(node, &refs, depth);
            return;
        };

        // Partition: a reference goes to each side its clipped bounds reach; one lying in the
        // plane goes to both, so no ray along the plane can miss it.
        let (a, pos) = (split.axis, split.pos);
        // Room for everything on both sides: growing a vector mid-partition cost more
        // than the untouched capacity. Tried: compacting the left side into the parent's
        // vector (one allocation per split): bathroom FAST 0.84 s became 1.06 s; not kept.
        let mut left = Vec::with_capacity(n + 8);
        let mut right = Vec::with_capacity(n + 8);
        let (lb, rb) = split_box(&bounds, a, pos);
        for r in refs {
            let planar = r.lo[a] == pos && r.hi[a] == pos;
            if r.lo[a] < pos && r.hi[a] > pos {
                // Straddles: clip the triangle itself to each side ("perfect splits",
                // Havran; Wald and Havran 2006), which keeps far fewer references than
                // clamping its box.
                if let Some(l) = self.clip_ref(&r, &lb, a) {
                    left.push(l);
                }
                if let Some(rr) = self.clip_ref(&r, &rb, a) {
                    right.push(rr);
                }
                continue;
            }
            // Tried: sending references that only touch the plane to both sides too. It
            // closed a rare corner leak but raised legocar from 6.5 to 42 references per
            // triangle, so it is not done; see the packet test for how leaks are counted.
            if r.lo[a] < pos || planar {
                let mut l = r;
                l.hi[a] = l.hi[a].min(pos);
                left.push(l);
            }
            if r.hi[a] > pos || planar {
                let mut rr = r;
                rr.lo[a] = rr.lo[a].max(pos);
                right.push(rr);
            }
        }
        let child = self.nodes.len();
        self.nodes.push(KdNode::leaf(0, 0));
        self.nodes.push(KdNode::leaf(0, 0));
        self.nodes[node] = KdNode::inner(a, pos, child as u32);
        self.subdivide(child, lb, left, depth + 1);
        self.subdivide(child + 1, rb, right, depth + 1);
    }

    /// The bounds of triangle `r` clipped to `b`, intersected with its current bounds;
    /// `None` when nothing of it is left inside. Falls back to clamping the box when
    /// rounding empties the polygon of a triangle that touches `b`.
    fn clip_ref(&self, r: &Ref, b: &Aabb, split_axis: usize) -> Option<Ref> {
        let clamp = || {
            let mut c = *r;
            for k in 0..3 {
                c.lo[k] = c.lo[k].max(b.min[k]);
                c.hi[k] = c.hi[k].min(b.max[k]);
            }
            (c.lo[0] <= c.hi[0] && c.lo[1] <= c.hi[1] && c.lo[2] <= c.hi[2]).then_some(c)
        };
        let tri = self.mesh.triangle(r.tri as usize);
        let mut poly: [Vec3; 9] = [Vec3::ZERO; 9];
        let mut tmp: [Vec3; 9] = [Vec3::ZERO; 9];
        poly[..3].copy_from_slice(&tri);
        let mut n = 3;
        // Clipping against the split axis's slab only, then intersecting with the
        // reference's current bounds, keeps most of the tightness of clipping to the whole
        // box at a third of the cost (the other planes were applied to the bounds before).
        for k in [split_axis] {
            for (side, plane) in [(1.0f32, b.min[k]), (-1.0, b.max[k])] {
                // Keep the part where side * (p[k] - plane) >= 0.
                let mut m = 0;
                for i in 0..n {
                    let p = poly[i];
                    let q = poly[(i + 1) % n];
                    let dp = side * (p[k] - plane);
                    let dq = side * (q[k] - plane);
                    if dp >= 0.0 {
                        tmp[m] = p;
                        m += 1;
                    }
                    if (dp >= 0.0) != (dq >= 0.0) && m < 9 {
                        let t = dp / (dp - dq);
                        let mut x = p + (q - p) * t;
                        x[k] = plane;
                        tmp[m] = x;
                        m += 1;
                    }
                }
                n = m.min(9);
                poly[..n].copy_from_slice(&tmp[..n]);
                if n == 0 {
                    return clamp();
                }
            }
        }
        let mut c = *r;
        let (mut lo, mut hi) = (poly[0], poly[0]);
        for p in &poly[1..n] {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        for k in 0..3 {
            c.lo[k] = lo[k].max(r.lo[k]).max(b.min[k]);
            c.hi[k] = hi[k].min(r.hi[k]).min(b.max[k]);
            if c.lo[k] > c.hi[k] {
                return clamp();
            }
        }
        Some(c)
    }

    /// True when both cells of a cut at `pos` are thicker than [`MIN_CELL`].
    #[inline]
    fn thick_enough(&self, b: &Aabb, axis: usize, pos: f32) -> bool {
        let delta = MIN_CELL * (pos.abs() + self.scale);
        pos - b.min[axis] > delta && b.max[axis] - pos > delta
    }

    /// SAH cost of cutting `b` at `pos` on `axis` with `nl` and `nr` triangles on each side.
    #[inline]
    fn cost(&self, b: &Aabb, inv_sa: f32, axis: usize, pos: f32, nl: usize, nr: usize) -> f32 {
        let e = b.max - b.min;
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let cross = e[u] * e[v];
        let perim = e[u] + e[v];
        let wl = pos - b.min[axis];
        let wr = b.max[axis] - pos;
        let sal = 2.0 * (cross + wl * perim);
        let sar = 2.0 * (cross + wr * perim);
        let mut c = self.s.traversal_cost
            + self.s.intersection_cost * (sal * nl as f32 + sar * nr as f32) * inv_sa;
        if nl == 0 || nr == 0 {
            c *= 1.0 - self.s.empty_bonus;
        }
        c
    }

    fn binned_split(&mut self, refs: &[Ref], b: &Aabb) -> Option<Split> {
        let sa = b.surface_area();
        if !(sa > 0.0) {
            return None;
        }
        let inv_sa = 1.0 / sa;
        let bins = self.s.bins as usize;
        // Counters live in one reused buffer and only `3 * bins` of them are cleared per node:
        // zeroing two fixed 3x256 tables per node was a third of the build time.
        let mut counts = std::mem::take(&mut self.counts);
        counts.clear();
        counts.resize(6 * bins, 0);
        let (start, end) = counts.split_at_mut(3 * bins);
        let e = b.max - b.min;
        let scale = Vec3::new(
            if e.x > 0.0 { bins as f32 / e.x } else { 0.0 },
            if e.y > 0.0 { bins as f32 / e.y } else { 0.0 },
            if e.z > 0.0 { bins as f32 / e.z } else { 0.0 },
        );
        let top = bins - 1;
        let top = top as i32;
        for r in refs {
            for a in 0..3 {
                // Truncation toward zero then a clamp: refs are clipped to the node, so the
                // float is in [0, bins] up to rounding.
                let i0 = (((r.lo[a] - b.min[a]) * scale[a]) as i32).clamp(0, top) as usize;
                let i1 = (((r.hi[a] - b.min[a]) * scale[a]) as i32).clamp(0, top) as usize;
                debug_assert!(a * bins + i0.max(i1) < start.len());
                // SAFETY: i0, i1 < bins after the clamp, and each table has 3 * bins entries.
                unsafe {
                    *start.get_unchecked_mut(a * bins + i0) += 1;
                    *end.get_unchecked_mut(a * bins + i1) += 1;
                }
            }
        }
        let n = refs.len();
        let mut best: Option<Split> = None;
        for a in 0..3 {
            if !(e[a] > 0.0) {
                continue;
            }
            let (mut nl, mut ne) = (0usize, 0usize);
            for i in 1..bins {
                nl += start[a * bins + i - 1] as usize;
                ne += end[a * bins + i - 1] as usize;
                let pos = b.min[a] + e[a] * (i as f32 / bins as f32);
                if !self.thick_enough(b, a, pos) {
                    continue;
                }
                let c = self.cost(b, inv_sa, a, pos, nl, n - ne);
                if best.as_ref().is_none_or(|s| c < s.cost) {
                    best = Some(Split {
                        axis: a,
                        pos,
                        cost: c,
                    });
                }
            }
        }
        self.counts = counts;
        best
    }

    /// The exact sweep over sorted split events (Wald and Havran 2006, per node).
    fn exact_split(&mut self, refs: &[Ref], b: &Aabb) -> Option<Split> {
        let sa = b.surface_area();
        if !(sa > 0.0) {
            return None;
        }
        let inv_sa = 1.0 / sa;
        let n = refs.len();
        let mut best: Option<Split> = None;
        let mut ev = std::mem::take(&mut self.events);
        for a in 0..3 {
            if !(b.max[a] > b.min[a]) {
                continue;
            }
            // Event kinds sort as end (0) < planar (1) < start (2) at equal positions.
            ev.clear();
            for r in refs {
                if r.lo[a] == r.hi[a] {
                    ev.push((r.lo[a], 1));
                } else {
                    ev.push((r.lo[a], 2));
                    ev.push((r.hi[a], 0));
                }
            }
            ev.sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            let (mut nl, mut nr) = (0usize, n);
            let mut i = 0;
            while i < ev.len() {
                let p = ev[i].0;
                let (mut pe, mut pp, mut ps) = (0, 0, 0);
                while i < ev.len() && ev[i].0 == p && ev[i].1 == 0 {
                    pe += 1;
                    i += 1;
                }
                while i < ev.len() && ev[i].0 == p && ev[i].1 == 1 {
                    pp += 1;
                    i += 1;
                }
                while i < ev.len() && ev[i].0 == p && ev[i].1 == 2 {
                    ps += 1;
                    i += 1;
                }
                nr -= pp + pe;
                if self.thick_enough(b, a, p) {
                    // Planar references go to both sides (see the partition).
                    let c = self.cost(b, inv_sa, a, p, nl + pp, nr + pp);
                    if best.as_ref().is_none_or(|s| c < s.cost) {
                        best = Some(Split {
                            axis: a,
                            pos: p,
                            cost: c,
                        });
                    }
                }
                nl += ps + pp;
            }
        }
        self.events = ev;
        best
    }
}

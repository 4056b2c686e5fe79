//! The packet kernel, written once over [`Lanes`]: the seed's masked kd-tree traversal of a
//! whole packet and its SIMD Wald test, plus the two-level scene loop.
//!
//! A node is visited when any active lane needs it; lanes are masked; near and far children
//! come from the packet's shared direction signs; the stack holds (node, tnear, tfar, mask).
//! A packet whose signs differ is traced by the mono kernel, lane by lane, and counted.
//! Every step uses the mono kernel's operation order, so each lane's `t`, `u`, `v` and
//! triangle id equal the mono kernel's (exact ties aside).

// The lane tuples (mask, t, u, v; node, tnear, tfar, mask) read better spelled out than
// behind aliases, and the lane loops index bit masks and arrays with one counter.
#![allow(clippy::type_complexity, clippy::needless_range_loop)]

use std::mem::MaybeUninit;

use quadray_accel::{KdTree, MAX_TREE_DEPTH};

use crate::mono::{
    Shear, corner_at, cyclic, leaf_ids, near_far, neg_bits, node_at, prefetch_children,
    prefetch_tris, tri_at, woop_test,
};

use crate::mono::{self, MonoRay};
use crate::ray::{RCP_BIG, RCP_TINY};
use crate::scene::{InstanceData, Scene, Xform};
use crate::simd::{LaneBits, Lanes};
use crate::work;
use crate::{HitBatch, RayBatch, TraceStats};

const STACK: usize = MAX_TREE_DEPTH as usize + 4;
const NO_ID: u32 = u32::MAX;
/// The widest packet (one bit per lane in [`LaneBits`]).
const MAX_LANES: usize = 64;

#[derive(Clone, Copy)]
struct Packet<L: Lanes> {
    /// Origins and directions by axis, x, y and z, then x and y again ([`cyclic`]), so
    /// that Wald's test finds the two axes after its `k` at `k + 1` and `k + 2`.
    o: [L::F; 5],
    d: [L::F; 5],
    rcp: [L::F; 3],
    tmin: L::F,
    /// Per axis, lanes whose reciprocal is the large stand-in (direction parallel to it).
    flat_mask: [L::M; 3],
    /// Bit `a` set when any lane is parallel to axis `a`.
    flat: u32,
}

#[inline(always)]
fn flat_axis<L: Lanes>(r: L::F) -> L::M {
    L::or(L::ge(r, L::splat(RCP_BIG)), L::le(r, L::splat(-RCP_BIG)))
}

#[inline(always)]
fn flat_lanes<L: Lanes>(rcp: &[L::F; 3]) -> ([L::M; 3], u32) {
    let m = [
        flat_axis::<L>(rcp[0]),
        flat_axis::<L>(rcp[1]),
        flat_axis::<L>(rcp[2]),
    ];
    let bits = (L::bits(m[0]) != 0) as u32
        | ((L::bits(m[1]) != 0) as u32) << 1
        | ((L::bits(m[2]) != 0) as u32) << 2;
    (m, bits)
}

#[derive(Clone, Copy)]
struct PacketHit<L: Lanes> {
    t: L::F,
    u: L::F,
    v: L::F,
    prim: L::F,
    inst: L::F,
}

#[inline(always)]
fn rcp_lanes<L: Lanes>(d: L::F) -> L::F {
    let tiny = L::and(L::lt(d, L::splat(RCP_TINY)), L::gt(d, L::splat(-RCP_TINY)));
    let big = L::select(
        L::lt(d, L::splat(0.0)),
        L::splat(-RCP_BIG),
        L::splat(RCP_BIG),
    );
    L::select(tiny, big, L::div(L::splat(1.0), d))
}

/// Lanes whose six components are all finite: `x - x` is +0 for a finite `x` and NaN for
/// an infinite or NaN one, so their sum is zero exactly when every component is finite
/// (14 operations against 24 for a range test of each).
#[inline(always)]
fn all_finite<L: Lanes>(o: &[L::F; 3], d: &[L::F; 3]) -> L::M {
    let mut z = L::sub(o[0], o[0]);
    for v in [o[1], o[2], d[0], d[1], d[2]] {
        z = L::add(z, L::sub(v, v));
    }
    is_zero::<L>(z)
}

/// Negative-direction flags per axis if every live lane agrees (the seed's movemask test).
#[inline(always)]
fn coherent_signs<L: Lanes>(rcp: &[L::F; 3], live: LaneBits) -> Option<[usize; 3]> {
    let mut neg = [0usize; 3];
    for a in 0..3 {
        let s = L::sign_bits(rcp[a]) & live;
        if s != 0 && s != live {
            return None;
        }
        neg[a] = (s != 0) as usize;
    }
    Some(neg)
}

/// Per-lane slab test of a box over `(tmin, tmax)`: the lanes that touch it, with entry and
/// exit distances (the mono kernel's `clip_root`, lane-wise).
#[inline(always)]
fn clip_box<L: Lanes>(
    b: &quadray_accel::Aabb,
    p: &Packet<L>,
    tmax: L::F,
    active: L::M,
) -> (L::M, L::F, L::F) {
    let (mut tn, mut tf) = (p.tmin, tmax);
    for a in 0..3 {
        let t0 = L::mul(L::sub(L::splat(b.min[a]), p.o[a]), p.rcp[a]);
        let t1 = L::mul(L::sub(L::splat(b.max[a]), p.o[a]), p.rcp[a]);
        tn = L::max(L::min(t0, t1), tn);
        tf = L::min(L::max(t0, t1), tf);
    }
    (L::and(active, L::le(tn, tf)), tn, tf)
}

/// SIMD Wald test of every lane against one record; returns the lanes hit in
/// `(tmin, hit.t)` with their `t`, `u`, `v`. `None` when no lane's distance is in range,
/// and past 32 lanes also when no lane is hit; up to 32 lanes the mask returned may be
/// empty, and the callers blend or merge it rather than branch on it.
#[inline(always)]
fn wald_lanes<L: Lanes>(
    rec: &quadray_accel::WaldTriangle,
    p: &Packet<L>,
    tbest: L::F,
) -> Option<(L::M, L::F, L::F, L::F)> {
    let k = rec.k as usize;
    if k > 2 {
        return None;
    }
    let (ku, kv) = (k + 1, k + 2);
    let (nu, nv) = (L::splat(rec.nu), L::splat(rec.nv));
    let den = L::add(
        L::add(L::mul(L::splat(rec.nu), p.d[ku]), L::mul(nv, p.d[kv])),
        p.d[k],
    );
    let num = L::sub(
        L::sub(L::sub(L::splat(rec.nd), p.o[k]), L::mul(p.o[ku], nu)),
        L::mul(p.o[kv], nv),
    );
    let t = L::div(num, den);
    let m = L::and(L::gt(tbest, t), L::gt(t, p.tmin));
    if L::bits(m) == 0 {
        return None;
    }
    let hu = L::sub(L::add(p.o[ku], L::mul(t, p.d[ku])), L::splat(rec.au));
    let hv = L::sub(L::add(p.o[kv], L::mul(t, p.d[kv])), L::splat(rec.av));
    let u = L::add(L::mul(hv, L::splat(rec.bnu)), L::mul(hu, L::splat(rec.bnv)));
    let v = L::add(L::mul(hu, L::splat(rec.cnu)), L::mul(hv, L::splat(rec.cnv)));
    let zero = L::splat(0.0);
    let m = L::and(m, L::and(L::ge(u, zero), L::ge(v, zero)));
    let m = L::and(m, L::le(L::add(u, v), L::splat(1.0)));
    // Whether any lane hit is a coin toss the branch predictor loses; blending the hits
    // under an empty mask costs less up to two registers a value (stop 43, in one process
    // against the branch: primary rays packet4 1.00-1.06x, packet16 1.03-1.17x, packet32
    // 1.01-1.15x on the shared scenes; packet64, four registers a value, 0.76-1.04x).
    if L::N > 32 && L::bits(m) == 0 {
        None
    } else {
        Some((m, t, u, v))
    }
}

/// The watertight test's shear for a whole packet: the axes come from the first live
/// lane's direction and are shared, the scales are per lane. `None` when some live lane's
/// dominant axis or its sign differs from the first's (the packet then goes lane by lane).
#[derive(Clone, Copy)]
struct PacketShear<L: Lanes> {
    kx: usize,
    ky: usize,
    kz: usize,
    sx: L::F,
    sy: L::F,
    sz: L::F,
    /// The lanes it was made for. Only they take its hits: another octant's lane, riding
    /// along in the registers, runs along other axes.
    lanes: L::M,
}

/// `|x|` per lane, exactly (`0 - x` is `-x` for every finite `x`).
#[inline(always)]
fn abs_lanes<L: Lanes>(x: L::F) -> L::F {
    L::max(x, L::sub(L::splat(0.0), x))
}

/// True when the mask is set in the lane whose bit is `lane`.
#[inline(always)]
fn in_lane<L: Lanes>(m: L::M, lane: LaneBits) -> bool {
    L::bits(m) & lane != 0
}

#[inline(always)]
fn packet_shear<L: Lanes>(p: &Packet<L>, live: LaneBits) -> Option<PacketShear<L>> {
    // Lane-wise, without spilling the packet: spilled, this took 64 more instructions of
    // every packet4 packet on zuk, where LLVM ran it ahead of the `watertight` test
    // (callgrind).
    let a = [
        abs_lanes::<L>(p.d[0]),
        abs_lanes::<L>(p.d[1]),
        abs_lanes::<L>(p.d[2]),
    ];
    let first = live & live.wrapping_neg();
    // Each lane's dominant axis as `Shear::of` picks it (ties included), as lane bits.
    let g01 = L::bits(L::gt(a[0], a[1]));
    let g02 = L::bits(L::gt(a[0], a[2]));
    let g12 = L::bits(L::gt(a[1], a[2]));
    let along = [g01 & g02, !g01 & g12, (g01 & !g02) | (!g01 & !g12)];
    let kz = if along[0] & first != 0 {
        0
    } else if along[1] & first != 0 {
        1
    } else {
        2
    };
    let zero = L::splat(0.0);
    let neg = L::lt(p.d[kz], zero);
    let first_neg = in_lane::<L>(neg, first);
    // Every live lane runs along the first's axis with its sign, so each lane's shear is
    // the one `Shear::of` gives its ray, and its hit is mono's bit for bit. (Accepting
    // lanes merely steep along that axis let t round apart from mono's by up to 5e-6.)
    let same = if first_neg { neg } else { L::ge(p.d[kz], zero) };
    if along[kz] & L::bits(same) & live != live {
        return None;
    }
    let (kx, ky) = Shear::axes(kz, first_neg);
    Some(PacketShear {
        kx,
        ky,
        kz,
        sx: L::div(p.d[kx], p.d[kz]),
        sy: L::div(p.d[ky], p.d[kz]),
        sz: L::div(L::splat(1.0), p.d[kz]),
        lanes: mask_from_bits::<L>(live),
    })
}

#[inline(always)]
fn sheared<L: Lanes>(q: glam::Vec3, p: &Packet<L>, sh: &PacketShear<L>) -> (L::F, L::F, L::F) {
    let z = L::sub(L::splat(q[sh.kz]), p.o[sh.kz]);
    let x = L::sub(L::sub(L::splat(q[sh.kx]), p.o[sh.kx]), L::mul(sh.sx, z));
    let y = L::sub(L::sub(L::splat(q[sh.ky]), p.o[sh.ky]), L::mul(sh.sy, z));
    (x, y, z)
}

#[inline(always)]
fn is_zero<L: Lanes>(x: L::F) -> L::M {
    L::and(L::le(x, L::splat(0.0)), L::ge(x, L::splat(0.0)))
}

/// The watertight test for every lane, in the operation order of `mono::woop_test`.
#[inline(always)]
fn woop_lanes<L: Lanes>(
    v: &[glam::Vec3; 3],
    p: &Packet<L>,
    sh: &PacketShear<L>,
    tbest: L::F,
) -> Option<(L::M, L::F, L::F, L::F)> {
    // Plain functions, not closures: closures do not inherit `inline(always)`, and an
    // intrinsic called outside the target-feature entry point is not inlined (measured: 5x).
    let (ax, ay, az) = sheared::<L>(v[0], p, sh);
    let (bx, by, bz) = sheared::<L>(v[1], p, sh);
    let (cx, cy, cz) = sheared::<L>(v[2], p, sh);
    let u = L::sub(L::mul(cx, by), L::mul(cy, bx));
    let w = L::sub(L::mul(bx, ay), L::mul(by, ax));
    let vv = L::sub(L::mul(ax, cy), L::mul(ay, cx));
    let zero = L::splat(0.0);
    if L::bits(L::or(
        L::or(is_zero::<L>(u), is_zero::<L>(vv)),
        is_zero::<L>(w),
    )) != 0
    {
        return woop_lanes_exact::<L>(v, p, sh, tbest);
    }
    let neg = L::or(L::or(L::lt(u, zero), L::lt(vv, zero)), L::lt(w, zero));
    let pos = L::or(L::or(L::gt(u, zero), L::gt(vv, zero)), L::gt(w, zero));
    let det = L::add(L::add(u, vv), w);
    let ok = L::andnot(
        L::andnot(L::all_lanes(), L::and(neg, pos)),
        is_zero::<L>(det),
    );
    let t = L::div(
        L::add(
            L::add(L::mul(u, L::mul(sh.sz, az)), L::mul(vv, L::mul(sh.sz, bz))),
            L::mul(w, L::mul(sh.sz, cz)),
        ),
        det,
    );
    let m = L::and(
        L::and(ok, sh.lanes),
        L::and(L::gt(t, p.tmin), L::lt(t, tbest)),
    );
    if L::bits(m) == 0 {
        return None;
    }
    Some((m, t, L::div(vv, det), L::div(w, det)))
}

/// Lane by lane with the mono test (its f64 edge fallback), for a triangle some lane
/// meets exactly on an edge.
#[inline(never)]
fn woop_lanes_exact<L: Lanes>(
    v: &[glam::Vec3; 3],
    p: &Packet<L>,
    sh: &PacketShear<L>,
    tbest: L::F,
) -> Option<(L::M, L::F, L::F, L::F)> {
    let s = spill(p);
    let mut sx = [0.0f32; MAX_LANES];
    let mut sy = [0.0f32; MAX_LANES];
    let mut sz = [0.0f32; MAX_LANES];
    let mut tb = [0.0f32; MAX_LANES];
    L::store(sh.sx, &mut sx);
    L::store(sh.sy, &mut sy);
    L::store(sh.sz, &mut sz);
    L::store(tbest, &mut tb);
    let (mut t, mut u, mut w, mut hit) = (
        [0.0f32; MAX_LANES],
        [0.0f32; MAX_LANES],
        [0.0f32; MAX_LANES],
        [0.0f32; MAX_LANES],
    );
    let lanes = L::bits(sh.lanes);
    for i in 0..L::N {
        if lanes & (1 << i) == 0 {
            continue;
        }
        let o = [s.o[0][i], s.o[1][i], s.o[2][i]];
        let lane = Shear {
            kx: sh.kx,
            ky: sh.ky,
            kz: sh.kz,
            sx: sx[i],
            sy: sy[i],
            sz: sz[i],
        };
        if let Some((ti, ui, wi)) = woop_test(v, &o, &lane, s.tmin[i], tb[i]) {
            (t[i], u[i], w[i], hit[i]) = (ti, ui, wi, 1.0);
        }
    }
    let m = L::gt(L::load(&hit), L::splat(0.5));
    if L::bits(m) == 0 {
        None
    } else {
        Some((m, L::load(&t), L::load(&u), L::load(&w)))
    }
}

/// The triangles a packet has recently tested in one tree, direct-mapped by id. A
/// triangle straddling several leaves is referenced by each; its test covers every lane
/// whatever the leaf (a hit anywhere along a lane is a real hit), so testing it again
/// can change nothing and is skipped.
struct Mailbox([u32; 32]);

impl Mailbox {
    #[inline(always)]
    fn new() -> Mailbox {
        Mailbox([u32::MAX; 32])
    }
    /// True the first time `id` is seen (as far as the box remembers), recording it.
    #[inline(always)]
    fn first_time(&mut self, id: u32) -> bool {
        let slot = &mut self.0[id as usize % 32];
        let new = *slot != id;
        *slot = id;
        new
    }
}

/// Closest hits of a coherent packet in one tree; lanes outside `active` do no work.
#[inline(always)]
fn intersect_tree<L: Lanes>(
    tree: &KdTree,
    p: &Packet<L>,
    neg: [usize; 3],
    active: L::M,
    out: &mut PacketHit<L>,
    inst: u32,
) {
    let (mut active, mut tn, mut tf) = clip_box(&tree.clip_bounds(), p, out.t, active);
    let live = L::bits(active);
    if live == 0 || tree.bounds().is_empty() {
        return;
    }
    work::count!(work::count_walk());
    let nodes = tree.nodes();
    let leaf_tris = tree.leaf_triangles();
    let tris = tree.triangles();
    let inst_bits = L::splat(f32::from_bits(inst));
    let corners = tree.corners();
    let shear = if tree.watertight() {
        match packet_shear::<L>(p, live) {
            Some(sh) => Some(sh),
            None => {
                instance_fallback::<L>(tree, p, live, out, inst);
                return;
            }
        }
    } else {
        None
    };
    // Uninitialised: filling 64 entries of four vectors per packet cost more than the
    // traversal of small scenes.
    let mut stack: [MaybeUninit<(u32, L::F, L::F, L::M)>; STACK] =
        [const { MaybeUninit::uninit() }; STACK];
    let mut sp = 0usize;
    let mut tested = Mailbox::new();
    let mut done = L::andnot(active, L::all_lanes());
    let mut node = 0usize;
    // The hits live in registers (a value, not behind `out`) until the walk ends: updated
    // in place through `out`, LLVM turned the masked updates into masked stores
    // (`vmaskmovps`), which take dozens of micro-ops each on AMD's Zen.
    let mut hit = *out;
    let neg_bits = neg_bits(neg);
    'walk: loop {
        // Descend: a child is visited when any active lane needs it. (The same descent is
        // written out in `occluded_tree`. Tried: one shared `#[inline(always)]` function
        // with `&mut` state: packet4 primary +31%, occluded +40% in the criterion
        // benches of `quadray_bench`; not kept.)
        let mut n = node_at(nodes, node);
        while !n.is_leaf() {
            work::count!(work::count_step());
            let a = n.axis();
            let d = L::mul(L::sub(L::splat(n.split()), p.o[a]), p.rcp[a]);
            let (near, far) = near_far(&n, a, neg_bits);
            if p.flat & (1 << a) != 0 {
                // Some lane is parallel to this axis: lanes lying in the plane take both sides.
                let split = L::splat(n.split());
                let on = L::and(
                    L::and(p.flat_mask[a], active),
                    L::and(L::le(split, p.o[a]), L::ge(split, p.o[a])),
                );
                if L::bits(on) != 0 {
                    let tn_far = L::select(on, tn, L::max(d, tn));
                    stack[sp].write((far as u32, tn_far, tf, L::and(active, L::le(tn_far, tf))));
                    sp += 1;
                    tf = L::select(on, tf, L::min(d, tf));
                    active = L::and(active, L::le(tn, tf));
                    node = near;
                    n = node_at(nodes, node);
                    continue;
                }
            }
            if L::bits(L::and(active, L::gt(d, tn))) == 0 {
                node = far;
            } else if L::bits(L::and(active, L::lt(d, tf))) == 0 {
                node = near;
            } else {
                let tn_far = L::max(d, tn);
                stack[sp].write((far as u32, tn_far, tf, L::and(active, L::le(tn_far, tf))));
                sp += 1;
                prefetch_children(nodes, leaf_tris, far);
                tf = L::min(d, tf);
                active = L::and(active, L::le(tn, tf));
                node = near;
            }
            n = node_at(nodes, node);
        }
        // Leaf: masked updates of t, u, v and ids.
        work::count!(work::count_leaf());
        let (off, cnt) = (n.leaf_offset(), n.leaf_count());
        if shear.is_none() {
            prefetch_tris(tris, leaf_ids(leaf_tris, off, cnt));
        }
        for &ti in leaf_ids(leaf_tris, off, cnt) {
            if !tested.first_time(ti) {
                continue;
            }
            work::count!(work::count_test(L::bits(active).count_ones()));
            let h = match &shear {
                None => wald_lanes::<L>(tri_at(tris, ti), p, hit.t),
                Some(sh) => woop_lanes::<L>(corner_at(corners, ti), p, sh, hit.t),
            };
            if let Some((m, t, u, v)) = h {
                hit.t = L::select(m, t, hit.t);
                hit.u = L::select(m, u, hit.u);
                hit.v = L::select(m, v, hit.v);
                hit.prim = L::select(m, L::splat(f32::from_bits(ti)), hit.prim);
                hit.inst = L::select(m, inst_bits, hit.inst);
            }
        }
        done = L::or(done, L::and(active, L::le(hit.t, tf)));
        if L::bits(done) & live == live {
            break 'walk;
        }
        // Pop the nearest far node that some unfinished lane still needs.
        loop {
            if sp == 0 {
                break 'walk;
            }
            sp -= 1;
            // SAFETY: entries below the push count were written.
            let (nn, ntn, ntf, m) = unsafe { stack[sp].assume_init() };
            active = L::andnot(L::and(m, L::lt(ntn, hit.t)), done);
            if L::bits(active) != 0 {
                node = nn as usize;
                tn = ntn;
                tf = ntf;
                break;
            }
        }
    }
    *out = hit;
}

/// Any hit of a coherent packet in one tree over `(tmin, tmax)`; sets lanes of `occ`.
///
/// Walks each segment from its far end back: any hit answers, so the order is free, and a
/// shadow ray's blocker is more often near the light than near the surface it leaves, whose
/// dense cells it must cross last (counted on the shared scenes: 2-6% fewer node steps and
/// 5-15% fewer triangle tests per packet, the same answers).
#[inline(always)]
fn occluded_tree<L: Lanes>(
    tree: &KdTree,
    p: &Packet<L>,
    neg: [usize; 3],
    active: L::M,
    tmax: L::F,
    occ: &mut L::M,
    blocker: &mut u32,
) {
    let (mut active, mut tn, mut tf) =
        clip_box(&tree.clip_bounds(), p, tmax, L::andnot(active, *occ));
    // A hit of any lane that started is a real blocker, whichever leaf it is found in:
    // this is what lets the mailbox skip a triangle's second test.
    let started = active;
    let live = L::bits(active);
    if live == 0 || tree.bounds().is_empty() {
        return;
    }
    let nodes = tree.nodes();
    let leaf_tris = tree.leaf_triangles();
    let tris = tree.triangles();
    let corners = tree.corners();
    let shear = if tree.watertight() {
        match packet_shear::<L>(p, live) {
            Some(sh) => Some(sh),
            None => {
                let mut bits = L::bits(*occ);
                instance_fallback_occluded::<L>(tree, p, live, tmax, &mut bits);
                *occ = L::or(*occ, mask_from_bits::<L>(bits));
                return;
            }
        }
    } else {
        None
    };
    // Uninitialised: filling 64 entries of four vectors per packet cost more than the
    // traversal of small scenes.
    let mut stack: [MaybeUninit<(u32, L::F, L::F, L::M)>; STACK] =
        [const { MaybeUninit::uninit() }; STACK];
    let mut sp = 0usize;
    let mut tested = Mailbox::new();
    let mut node = 0usize;
    let neg_bits = neg_bits(neg);
    loop {
        let mut n = node_at(nodes, node);
        while !n.is_leaf() {
            let a = n.axis();
            let d = L::mul(L::sub(L::splat(n.split()), p.o[a]), p.rcp[a]);
            let (near, far) = near_far(&n, a, neg_bits);
            if p.flat & (1 << a) != 0 {
                // Some lane is parallel to this axis: lanes lying in the plane take both sides.
                let split = L::splat(n.split());
                let on = L::and(
                    L::and(p.flat_mask[a], active),
                    L::and(L::le(split, p.o[a]), L::ge(split, p.o[a])),
                );
                if L::bits(on) != 0 {
                    let tf_near = L::select(on, tf, L::min(d, tf));
                    stack[sp].write((near as u32, tn, tf_near, L::and(active, L::le(tn, tf_near))));
                    sp += 1;
                    tn = L::select(on, tn, L::max(d, tn));
                    active = L::and(active, L::le(tn, tf));
                    node = far;
                    n = node_at(nodes, node);
                    continue;
                }
            }
            if L::bits(L::and(active, L::gt(d, tn))) == 0 {
                node = far;
            } else if L::bits(L::and(active, L::lt(d, tf))) == 0 {
                node = near;
            } else {
                let tf_near = L::min(d, tf);
                stack[sp].write((near as u32, tn, tf_near, L::and(active, L::le(tn, tf_near))));
                sp += 1;
                prefetch_children(nodes, leaf_tris, near);
                tn = L::max(d, tn);
                active = L::and(active, L::le(tn, tf));
                node = far;
            }
            n = node_at(nodes, node);
        }
        let (off, cnt) = (n.leaf_offset(), n.leaf_count());
        if shear.is_none() {
            prefetch_tris(tris, leaf_ids(leaf_tris, off, cnt));
        }
        for &ti in leaf_ids(leaf_tris, off, cnt) {
            if !tested.first_time(ti) {
                continue;
            }
            let h = match &shear {
                None => wald_lanes::<L>(tri_at(tris, ti), p, tmax),
                Some(sh) => woop_lanes::<L>(corner_at(corners, ti), p, sh, tmax),
            };
            if let Some((m, _, _, _)) = h {
                // No branch on whether a lane was hit (see `wald_lanes`): the blocker by a
                // conditional move, and one branch, taken once, on every lane blocked.
                *blocker = if L::bits(m) != 0 { ti } else { *blocker };
                *occ = L::or(*occ, L::and(m, started));
                // Stop as soon as every lane that started is blocked.
                if L::bits(*occ) & live == live {
                    return;
                }
            }
        }
        loop {
            if sp == 0 {
                return;
            }
            sp -= 1;
            // SAFETY: entries below the push count were written.
            let (nn, ntn, ntf, m) = unsafe { stack[sp].assume_init() };
            active = L::andnot(m, *occ);
            if L::bits(active) != 0 {
                node = nn as usize;
                tn = ntn;
                tf = ntf;
                break;
            }
        }
    }
}

/// A batch's eight ray arrays, each cut once to one length `n`, so that a packet's loads
/// take one bounds check. Checked array by array against their own lengths, with the
/// stores, they took 61 more of packet4's ~1,000 instructions a packet on zuk (callgrind).
pub(crate) struct RayArrays<'a> {
    o: [&'a [f32]; 3],
    d: [&'a [f32]; 3],
    tmin: &'a [f32],
    tmax: &'a [f32],
    /// The length of every array above.
    n: usize,
}

impl<'a> RayArrays<'a> {
    /// The arrays of the first `n` rays (panics beyond the batch).
    pub(crate) fn first(rays: &'a RayBatch, n: usize) -> RayArrays<'a> {
        RayArrays {
            o: [&rays.ox[..n], &rays.oy[..n], &rays.oz[..n]],
            d: [&rays.dx[..n], &rays.dy[..n], &rays.dz[..n]],
            tmin: &rays.tmin[..n],
            tmax: &rays.tmax[..n],
            n,
        }
    }
    /// Ray `i`, with one bounds check (panics beyond the arrays).
    #[inline(always)]
    pub(crate) fn ray(&self, i: usize) -> crate::Ray {
        assert!(i < self.n);
        // SAFETY: every array is `n` long.
        let at = |a: &[f32]| unsafe { *a.get_unchecked(i) };
        crate::Ray {
            origin: glam::Vec3::new(at(self.o[0]), at(self.o[1]), at(self.o[2])),
            dir: glam::Vec3::new(at(self.d[0]), at(self.d[1]), at(self.d[2])),
            tmin: at(self.tmin),
            tmax: at(self.tmax),
        }
    }
}

/// The batch's hit arrays, cut once to one length (as [`RayArrays`]).
pub(crate) struct HitArrays<'a> {
    t: &'a mut [f32],
    u: &'a mut [f32],
    v: &'a mut [f32],
    prim: &'a mut [u32],
    inst: &'a mut [u32],
    /// The length of every array above.
    n: usize,
}

impl<'a> HitArrays<'a> {
    /// The arrays of the first `n` hits (panics beyond the batch).
    pub(crate) fn first(hits: &'a mut HitBatch, n: usize) -> HitArrays<'a> {
        HitArrays {
            t: &mut hits.t[..n],
            u: &mut hits.u[..n],
            v: &mut hits.v[..n],
            prim: &mut hits.prim[..n],
            inst: &mut hits.inst[..n],
            n,
        }
    }
    /// Stores hit `h` at `i`, with one bounds check (panics beyond the arrays).
    #[inline(always)]
    pub(crate) fn set(&mut self, i: usize, h: &crate::Hit) {
        assert!(i < self.n);
        // SAFETY: every array is `n` long.
        unsafe {
            *self.t.get_unchecked_mut(i) = h.t;
            *self.u.get_unchecked_mut(i) = h.u;
            *self.v.get_unchecked_mut(i) = h.v;
            *self.prim.get_unchecked_mut(i) = h.prim;
            *self.inst.get_unchecked_mut(i) = h.inst;
        }
    }
}

/// The `L::N` values at `base` of an array at least `base + L::N` long.
///
/// # Safety
/// `base + L::N <= a.len()`.
#[inline(always)]
unsafe fn lanes_of<L: Lanes>(a: &[f32], base: usize) -> &[f32] {
    debug_assert!(base + L::N <= a.len());
    // SAFETY: in bounds, by the caller's promise.
    unsafe { a.get_unchecked(base..base + L::N) }
}

/// As [`lanes_of`], for writing.
///
/// # Safety
/// `base + L::N <= a.len()`.
#[inline(always)]
unsafe fn lanes_of_mut<L: Lanes, T>(a: &mut [T], base: usize) -> &mut [T] {
    debug_assert!(base + L::N <= a.len());
    // SAFETY: in bounds, by the caller's promise.
    unsafe { a.get_unchecked_mut(base..base + L::N) }
}

/// Loads the packet at `base`; returns it with its traceable lanes and their tmax.
#[inline(always)]
fn load_packet<L: Lanes>(rays: &RayArrays, base: usize) -> (Packet<L>, L::M, L::F) {
    assert!(base + L::N <= rays.n);
    // SAFETY: every array of `rays` is `rays.n` long, checked above.
    let (o, d, tmin, tmax) = unsafe {
        (
            [
                L::load(lanes_of::<L>(rays.o[0], base)),
                L::load(lanes_of::<L>(rays.o[1], base)),
                L::load(lanes_of::<L>(rays.o[2], base)),
            ],
            [
                L::load(lanes_of::<L>(rays.d[0], base)),
                L::load(lanes_of::<L>(rays.d[1], base)),
                L::load(lanes_of::<L>(rays.d[2], base)),
            ],
            L::load(lanes_of::<L>(rays.tmin, base)),
            L::load(lanes_of::<L>(rays.tmax, base)),
        )
    };
    // Traceable: finite components and `tmin <= tmax`.
    let ok = L::and(L::le(tmin, tmax), all_finite::<L>(&o, &d));
    let rcp = [
        rcp_lanes::<L>(d[0]),
        rcp_lanes::<L>(d[1]),
        rcp_lanes::<L>(d[2]),
    ];
    let (flat_mask, flat) = flat_lanes::<L>(&rcp);
    (
        Packet {
            o: cyclic(o),
            d: cyclic(d),
            rcp,
            tmin,
            flat_mask,
            flat,
        },
        ok,
        tmax,
    )
}

/// The packet taken into an instance's object space (same operation order as the mono
/// kernel's `xform_point` and `xform_vector`).
#[inline(always)]
fn to_object<L: Lanes>(p: &Packet<L>, m: &Xform) -> Packet<L> {
    let mut o = [p.o[0], p.o[1], p.o[2]];
    let mut d = [p.d[0], p.d[1], p.d[2]];
    for r in 0..3 {
        let (m0, m1, m2, t) = (
            L::splat(m[r]),
            L::splat(m[3 + r]),
            L::splat(m[6 + r]),
            L::splat(m[9 + r]),
        );
        o[r] = L::add(
            L::add(
                L::add(L::mul(m0, p.o[0]), L::mul(m1, p.o[1])),
                L::mul(m2, p.o[2]),
            ),
            t,
        );
        d[r] = L::add(
            L::add(L::mul(m0, p.d[0]), L::mul(m1, p.d[1])),
            L::mul(m2, p.d[2]),
        );
    }
    let rcp = [
        rcp_lanes::<L>(d[0]),
        rcp_lanes::<L>(d[1]),
        rcp_lanes::<L>(d[2]),
    ];
    let (flat_mask, flat) = flat_lanes::<L>(&rcp);
    Packet {
        o: cyclic(o),
        d: cyclic(d),
        rcp,
        tmin: p.tmin,
        flat_mask,
        flat,
    }
}

struct Spilled {
    o: [[f32; MAX_LANES]; 3],
    d: [[f32; MAX_LANES]; 3],
    tmin: [f32; MAX_LANES],
}

#[inline(always)]
fn spill<L: Lanes>(p: &Packet<L>) -> Spilled {
    let mut s = Spilled {
        o: [[0.0; MAX_LANES]; 3],
        d: [[0.0; MAX_LANES]; 3],
        tmin: [0.0; MAX_LANES],
    };
    for a in 0..3 {
        L::store(p.o[a], &mut s.o[a]);
        L::store(p.d[a], &mut s.d[a]);
    }
    L::store(p.tmin, &mut s.tmin);
    s
}

/// Mono traversal of the live lanes of a packet that lost coherence in object space.
#[inline(never)]
fn instance_fallback<L: Lanes>(
    tree: &KdTree,
    p: &Packet<L>,
    live: LaneBits,
    hit: &mut PacketHit<L>,
    inst: u32,
) {
    let s = spill(p);
    let mut t = [0.0f32; MAX_LANES];
    let mut u = [0.0f32; MAX_LANES];
    let mut v = [0.0f32; MAX_LANES];
    let mut prim = [0.0f32; MAX_LANES];
    let mut ins = [0.0f32; MAX_LANES];
    L::store(hit.t, &mut t);
    L::store(hit.u, &mut u);
    L::store(hit.v, &mut v);
    L::store(hit.prim, &mut prim);
    L::store(hit.inst, &mut ins);
    for i in 0..L::N {
        if live & (1 << i) == 0 {
            continue;
        }
        let r = MonoRay::new(
            [s.o[0][i], s.o[1][i], s.o[2][i]],
            [s.d[0][i], s.d[1][i], s.d[2][i]],
            s.tmin[i],
        );
        let mut best = crate::Hit {
            t: t[i],
            u: u[i],
            v: v[i],
            prim: prim[i].to_bits(),
            inst: ins[i].to_bits(),
        };
        if mono::intersect_tree(tree, &r, &mut best, inst) {
            t[i] = best.t;
            u[i] = best.u;
            v[i] = best.v;
            prim[i] = f32::from_bits(best.prim);
            ins[i] = f32::from_bits(best.inst);
        }
    }
    *hit = PacketHit {
        t: L::load(&t),
        u: L::load(&u),
        v: L::load(&v),
        prim: L::load(&prim),
        inst: L::load(&ins),
    };
}

#[inline(never)]
fn instance_fallback_occluded<L: Lanes>(
    tree: &KdTree,
    p: &Packet<L>,
    live: LaneBits,
    tmax: L::F,
    occ: &mut LaneBits,
) {
    let s = spill(p);
    let mut tm = [0.0f32; MAX_LANES];
    L::store(tmax, &mut tm);
    for i in 0..L::N {
        if live & (1 << i) == 0 || *occ & (1 << i) != 0 {
            continue;
        }
        let r = MonoRay::new(
            [s.o[0][i], s.o[1][i], s.o[2][i]],
            [s.d[0][i], s.d[1][i], s.d[2][i]],
            s.tmin[i],
        );
        if mono::occluded_tree(tree, &r, tm[i]) {
            *occ |= 1 << i;
        }
    }
}

#[inline(always)]
fn instance_tree<'a>(scene: &'a Scene, inst: &InstanceData) -> &'a KdTree {
    &scene.trees[inst.mesh as usize]
}

/// Closest hits of the lanes in `ok`, whose direction signs are `neg`, over every
/// instance (through the top-level BVH), into `hit`.
#[inline(always)]
fn intersect_lanes<L: Lanes>(
    scene: &Scene,
    p: &Packet<L>,
    neg: [usize; 3],
    ok: L::M,
    hit: &mut PacketHit<L>,
) {
    // Uninitialised but for the root: zeroing it cost ~20 instructions of every packet4
    // packet (callgrind, zuk).
    let mut stack = [MaybeUninit::<u32>::uninit(); 64];
    stack[0].write(0);
    let mut sp = scene.top.len().min(1);
    while sp > 0 {
        sp -= 1;
        // SAFETY: entries below the push count were written.
        let node = &scene.top[unsafe { stack[sp].assume_init() } as usize];
        let (act, _, _) = clip_box(&node.bounds, p, hit.t, ok);
        if L::bits(act) == 0 {
            continue;
        }
        if node.count == 0 {
            // Near child last on the stack, so it is visited first.
            let (l, r) = (node.first, node.first + 1);
            let (first, second) = if neg[node.axis as usize] == 0 {
                (l, r)
            } else {
                (r, l)
            };
            stack[sp].write(second);
            stack[sp + 1].write(first);
            sp += 2;
            continue;
        }
        for k in node.first..node.first + node.count {
            let idx = scene.top_order[k as usize] as usize;
            let inst = &scene.instances[idx];
            let tree = instance_tree(scene, inst);
            if inst.identity {
                // The tree clips against its own bounds, which are this instance's.
                intersect_tree::<L>(tree, p, neg, act, hit, idx as u32);
                continue;
            }
            let (iact, _, _) = clip_box(&inst.bounds, p, hit.t, act);
            let act_bits = L::bits(iact);
            if act_bits == 0 {
                continue;
            }
            let q = to_object::<L>(p, &inst.object_from_world);
            match coherent_signs::<L>(&q.rcp, act_bits) {
                Some(qneg) => intersect_tree::<L>(tree, &q, qneg, iact, hit, idx as u32),
                None => instance_fallback::<L>(tree, &q, act_bits, hit, idx as u32),
            }
        }
    }
}

/// How the `live` lanes are traced: one group when their direction signs agree (the
/// seed's coherent packet); for wide packets whose signs differ, one masked group per
/// direction octant present (usually two), instead of every lane alone; `None` for the
/// seed's 4-lane packets whose signs differ, which take the mono fallback. Each group is
/// its octant (see [`octant_signs`]) and its lanes. Counts the packet as coherent or
/// fallen back.
#[inline(always)]
fn sign_groups<L: Lanes>(
    rcp: &[L::F; 3],
    live: LaneBits,
    stats: &mut TraceStats,
) -> Option<SignGroups> {
    let groups = SignGroups {
        signs: [
            L::sign_bits(rcp[0]) & live,
            L::sign_bits(rcp[1]) & live,
            L::sign_bits(rcp[2]) & live,
        ],
        left: live,
    };
    if groups.signs.iter().all(|&s| s == 0 || s == live) {
        stats.packets += 1;
    } else {
        stats.fallback_packets += 1;
        if L::N <= 4 {
            return None;
        }
    }
    Some(groups)
}

/// The octant groups of a packet's lanes, each found from its lowest lane. Bits, not an
/// array of eight groups cleared and returned for every packet, whose signs nearly always
/// agree: the array cost packet4's closest hits on bathroom 1.6% more instructions
/// (callgrind).
struct SignGroups {
    /// Per axis, the lanes whose direction runs toward negative coordinates.
    signs: [LaneBits; 3],
    /// Lanes not yet in a group.
    left: LaneBits,
}

impl Iterator for SignGroups {
    type Item = (u32, LaneBits);
    #[inline(always)]
    fn next(&mut self) -> Option<(u32, LaneBits)> {
        if self.left == 0 {
            return None;
        }
        // The lowest lane's sign per axis, and the lanes whose three signs all match it.
        let lane = self.left.trailing_zeros();
        let [x, y, z] = self.signs.map(|s| s >> lane & 1);
        let [mx, my, mz] = [x, y, z].map(LaneBits::wrapping_neg);
        let differ = (self.signs[0] ^ mx) | (self.signs[1] ^ my) | (self.signs[2] ^ mz);
        let (octant, lanes) = ((x | y << 1 | z << 2) as u32, self.left & !differ);
        self.left &= !lanes;
        Some((octant, lanes))
    }
}

/// The direction signs of octant `o`: per axis, 1 where the lanes run toward negative
/// coordinates (bit `a` of `o`).
#[inline(always)]
fn octant_signs(o: u32) -> [usize; 3] {
    [
        (o & 1) as usize,
        (o >> 1 & 1) as usize,
        (o >> 2 & 1) as usize,
    ]
}

/// Closest hits of the packet at `base` of `rays`, written to `hits` at the same slots.
#[inline(always)]
pub(crate) fn intersect_packet<L: Lanes>(
    scene: &Scene,
    rays: &RayArrays,
    base: usize,
    hits: &mut HitArrays,
    stats: &mut TraceStats,
) {
    let (p, ok, tmax) = load_packet::<L>(rays, base);
    let live = L::bits(ok);
    stats.rays += live.count_ones() as u64;
    if live == 0 {
        for i in base..base + L::N {
            hits.set(i, &crate::Hit::MISS);
        }
        return;
    }
    let none = L::splat(f32::from_bits(NO_ID));
    let mut hit = PacketHit::<L> {
        t: tmax,
        u: L::splat(0.0),
        v: L::splat(0.0),
        prim: none,
        inst: none,
    };
    let Some(groups) = sign_groups::<L>(&p.rcp, live, stats) else {
        // The seed's fallback: signs differ, so trace each lane alone.
        for i in 0..L::N {
            let h = if live & (1 << i) != 0 {
                scene.intersect(&rays.ray(base + i))
            } else {
                crate::Hit::MISS
            };
            hits.set(base + i, &h);
        }
        return;
    };
    // One call site: the traversal is inlined into each backend's entry point once.
    for (octant, lanes) in groups {
        let m = if lanes == live {
            ok
        } else {
            mask_from_bits::<L>(lanes)
        };
        intersect_lanes::<L>(scene, &p, octant_signs(octant), m, &mut hit);
    }
    // Store; misses get the canonical miss record (a lane hit iff its t dropped below tmax).
    let got = L::lt(hit.t, tmax);
    let zero = L::splat(0.0);
    assert!(base + L::N <= hits.n);
    // SAFETY: every array of `hits` is `hits.n` long, checked above.
    unsafe {
        L::store(
            L::select(got, hit.t, L::splat(f32::INFINITY)),
            lanes_of_mut::<L, f32>(hits.t, base),
        );
        L::store(
            L::select(got, hit.u, zero),
            lanes_of_mut::<L, f32>(hits.u, base),
        );
        L::store(
            L::select(got, hit.v, zero),
            lanes_of_mut::<L, f32>(hits.v, base),
        );
        store_bits::<L>(
            L::select(got, hit.prim, none),
            lanes_of_mut::<L, u32>(hits.prim, base),
        );
        store_bits::<L>(
            L::select(got, hit.inst, none),
            lanes_of_mut::<L, u32>(hits.inst, base),
        );
    }
}

/// Stores lanes holding u32 bit patterns into a u32 slice of at least `L::N`.
#[inline(always)]
fn store_bits<L: Lanes>(v: L::F, out: &mut [u32]) {
    // SAFETY: f32 and u32 have one size and alignment, and every bit pattern is valid
    // for both, so the slice may be written as floats.
    let as_f32 =
        unsafe { std::slice::from_raw_parts_mut(out.as_mut_ptr().cast::<f32>(), out.len()) };
    L::store(v, as_f32);
}

/// Any hits of the lanes in `ok`, whose direction signs are `neg`, over every instance
/// (through the top-level BVH); sets lanes of `occ`.
#[inline(always)]
fn occluded_lanes<L: Lanes>(
    scene: &Scene,
    p: &Packet<L>,
    neg: [usize; 3],
    ok: L::M,
    tmax: L::F,
    occ: &mut L::M,
    cache: &mut ShadowCache,
) {
    let live = L::bits(ok);
    // Uninitialised but for the root: zeroing it cost ~20 instructions of every packet4
    // packet (callgrind, zuk).
    let mut stack = [MaybeUninit::<u32>::uninit(); 64];
    stack[0].write(0);
    let mut sp = scene.top.len().min(1);
    while sp > 0 {
        sp -= 1;
        // SAFETY: entries below the push count were written.
        let node = &scene.top[unsafe { stack[sp].assume_init() } as usize];
        let (act, _, _) = clip_box(&node.bounds, p, tmax, L::andnot(ok, *occ));
        if L::bits(act) == 0 {
            continue;
        }
        if node.count == 0 {
            stack[sp].write(node.first);
            stack[sp + 1].write(node.first + 1);
            sp += 2;
            continue;
        }
        for k in node.first..node.first + node.count {
            let idx = scene.top_order[k as usize];
            let inst = &scene.instances[idx as usize];
            let tree = instance_tree(scene, inst);
            if inst.identity {
                let mut blocker = NO_ID;
                occluded_tree::<L>(tree, p, neg, L::andnot(act, *occ), tmax, occ, &mut blocker);
                if blocker != NO_ID {
                    cache.remember(idx, blocker);
                }
            } else {
                let (iact, _, _) = clip_box(&inst.bounds, p, tmax, L::andnot(act, *occ));
                let act_bits = L::bits(iact);
                if act_bits != 0 {
                    let q = to_object::<L>(p, &inst.object_from_world);
                    match coherent_signs::<L>(&q.rcp, act_bits) {
                        Some(qneg) => {
                            let mut unused = NO_ID;
                            occluded_tree::<L>(tree, &q, qneg, iact, tmax, occ, &mut unused)
                        }
                        None => {
                            let mut bits = L::bits(*occ);
                            instance_fallback_occluded::<L>(tree, &q, act_bits, tmax, &mut bits);
                            // Lanes newly blocked are folded back in through a compare on a
                            // lane index.
                            *occ = L::or(*occ, mask_from_bits::<L>(bits));
                        }
                    }
                }
            }
            if L::bits(*occ) & live == live {
                return;
            }
        }
    }
}

/// The triangles that last blocked a shadow packet (of identity instances, tested with
/// Wald's records), most recent first: Haines and Greenberg's shadow cache, per batch.
pub(crate) struct ShadowCache {
    /// (instance, triangle) pairs; `NO_ID` marks an empty entry.
    entries: [(u32, u32); 2],
}

impl ShadowCache {
    pub(crate) fn new() -> ShadowCache {
        ShadowCache {
            entries: [(NO_ID, NO_ID); 2],
        }
    }
    #[inline(always)]
    fn remember(&mut self, inst: u32, tri: u32) {
        if self.entries[0] != (inst, tri) {
            self.entries[1] = self.entries[0];
            self.entries[0] = (inst, tri);
        }
    }
    /// The lanes of `ok` that a remembered triangle blocks in `(tmin, tmax)`.
    #[inline(always)]
    fn test<L: Lanes>(&self, scene: &Scene, p: &Packet<L>, tmax: L::F, ok: L::M) -> L::M {
        let mut occ = L::andnot(ok, ok);
        for &(inst, tri) in &self.entries {
            let Some(data) = scene.instances.get(inst as usize) else {
                continue;
            };
            let tree = instance_tree(scene, data);
            if !data.identity || tree.watertight() || tri as usize >= tree.triangles().len() {
                continue;
            }
            if let Some((m, _, _, _)) = wald_lanes::<L>(tri_at(tree.triangles(), tri), p, tmax) {
                occ = L::or(occ, L::and(m, ok));
            }
        }
        occ
    }
}

/// Occlusion of the packet at `base` of `rays`; `out[i]` is true when ray `base + i` is
/// blocked.
#[inline(always)]
pub(crate) fn occluded_packet<L: Lanes>(
    scene: &Scene,
    rays: &RayArrays,
    base: usize,
    out: &mut [bool],
    stats: &mut TraceStats,
    cache: &mut ShadowCache,
) {
    let out = &mut out[base..base + L::N];
    let (p, ok, tmax) = load_packet::<L>(rays, base);
    let live = L::bits(ok);
    stats.rays += live.count_ones() as u64;
    if live == 0 {
        out.fill(false);
        return;
    }
    // Neighbouring shadow rays are mostly blocked by the same triangles: test the last
    // blockers first, and skip the traversal when they block every lane.
    let cached = cache.test::<L>(scene, &p, tmax, ok);
    let ok = L::andnot(ok, cached);
    let live_left = L::bits(ok);
    if live_left == 0 {
        stats.packets += 1;
        out.iter_mut()
            .enumerate()
            .for_each(|(i, o)| *o = live & (1 << i) != 0);
        return;
    }
    let (live, whole) = (live_left, live);
    let Some(groups) = sign_groups::<L>(&p.rcp, live, stats) else {
        let blocked = L::bits(cached);
        for i in 0..L::N {
            out[i] = blocked & (1 << i) != 0
                || live & (1 << i) != 0 && scene.occluded(&rays.ray(base + i));
        }
        return;
    };
    let mut occ = cached;
    for (octant, lanes) in groups {
        let m = if lanes == live {
            ok
        } else {
            mask_from_bits::<L>(lanes)
        };
        occluded_lanes::<L>(scene, &p, octant_signs(octant), m, tmax, &mut occ, cache);
    }
    let bits = L::bits(occ) & whole;
    for (i, o) in out.iter_mut().enumerate() {
        *o = bits & (1 << i) != 0;
    }
}

/// A lane mask from a bit pattern (rare path: instance fallback).
#[inline(always)]
fn mask_from_bits<L: Lanes>(bits: LaneBits) -> L::M {
    let mut v = [0.0f32; MAX_LANES];
    for (i, x) in v.iter_mut().enumerate() {
        *x = if bits & (1 << i) != 0 { 1.0 } else { 0.0 };
    }
    L::gt(L::load(&v), L::splat(0.5))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::portable::Portable;

    /// The packet shear's rule written per lane with `Shear::of`: the first live lane's
    /// axes, and `None` when a live lane's own shear (axis or sign) differs from them.
    fn scalar_shear(dirs: &[[f32; 3]], live: LaneBits) -> Option<(usize, usize, usize)> {
        let first = live.trailing_zeros() as usize;
        let sh = Shear::of(&dirs[first]);
        for (i, d) in dirs.iter().enumerate() {
            if live & (1 << i) == 0 {
                continue;
            }
            let own = Shear::of(d);
            if (own.kx, own.ky, own.kz) != (sh.kx, sh.ky, sh.kz) {
                return None;
            }
        }
        Some((sh.kx, sh.ky, sh.kz))
    }

    fn check<L: Lanes>(dirs: &[[f32; 3]], live: LaneBits) {
        let mut rays = RayBatch::new(L::N);
        for (i, d) in dirs.iter().enumerate() {
            rays.set(
                i,
                &crate::Ray {
                    origin: glam::Vec3::ZERO,
                    dir: glam::Vec3::from_array(*d),
                    tmin: 0.0,
                    tmax: 1.0,
                },
            );
        }
        let (p, _, _) = load_packet::<L>(&RayArrays::first(&rays, L::N), 0);
        let got = packet_shear::<L>(&p, live).map(|s| (s.kx, s.ky, s.kz));
        assert_eq!(got, scalar_shear(dirs, live), "{dirs:?} live {live:#b}");
    }

    #[test]
    fn sign_groups_split_the_live_lanes_by_octant() {
        let mut seed = 0x2545_f491_9e37_79b9u64;
        for round in 0..5000 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            // Every lane live, then random live sets of 64 and of 32 lanes.
            let live = match round % 3 {
                0 => LaneBits::MAX,
                1 => seed | 1,
                _ => (seed | 1) & 0xffff_ffff,
            };
            let signs = [
                seed.rotate_left(7),
                seed.rotate_left(19),
                seed.rotate_left(42),
            ]
            .map(|s| s & live);
            let mut seen: LaneBits = 0;
            let mut octants = 0u32;
            for (octant, lanes) in (SignGroups { signs, left: live }) {
                assert!(
                    lanes != 0 && lanes & seen == 0,
                    "groups overlap or are empty"
                );
                assert!(octants & (1 << octant) == 0, "octant {octant} split in two");
                octants |= 1 << octant;
                for i in (0..64).filter(|i| lanes & (1 << i) != 0) {
                    let own = (0..3).map(|a| (signs[a] >> i & 1) << a).sum::<LaneBits>();
                    assert_eq!(own, LaneBits::from(octant), "lane {i} in the wrong group");
                }
                seen |= lanes;
            }
            assert_eq!(seen, live, "every live lane in a group");
        }
    }

    #[test]
    fn packet_shear_follows_the_scalar_rule() {
        // Ties between axes, the 0.25 boundary, signed zeros and sign changes, then a
        // seeded spread of directions; every live-lane pattern of each group of four.
        let special = [
            0.0f32, -0.0, 1.0, -1.0, 0.25, -0.25, 0.2499999, 0.2500001, 3.0, -2.0,
        ];
        let mut dirs = Vec::new();
        for &x in &special {
            for &y in &special {
                for &z in &special {
                    if x != 0.0 || y != 0.0 || z != 0.0 {
                        dirs.push([x, y, z]);
                    }
                }
            }
        }
        let mut seed = 0x9e37_79b9u32;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            (seed as f32 / u32::MAX as f32) * 2.0 - 1.0
        };
        for _ in 0..2000 {
            dirs.push([next(), next(), next()]);
        }
        for group in dirs.chunks_exact(4) {
            for live in 1..16 {
                check::<Portable<4>>(group, live);
            }
        }
        // Groups of near-parallel directions, which mostly keep one shear.
        for group in dirs.chunks_exact(8) {
            let base = group[0];
            let near: Vec<[f32; 3]> = group
                .iter()
                .map(|d| {
                    [
                        base[0] + 0.1 * d[0],
                        base[1] + 0.1 * d[1],
                        base[2] + 0.1 * d[2],
                    ]
                })
                .collect();
            check::<Portable<8>>(&near, 0xff);
            check::<Portable<8>>(&near, 0b1010_0110);
        }
    }
}

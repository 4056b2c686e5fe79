//! SAH kd-tree construction in O(N log N).
//!
//! Large nodes choose their split from binned counts (one pass over the references for
//! all three axes, then a sweep over the bin boundaries), and those of at most
//! `refine_below` references then look for a cheaper cut among the split events within
//! a bin of the cheapest boundary (one more pass, on that axis); nodes of at most
//! `exact_below` references sort their split events and sweep every candidate plane, as
//! Wald and Havran (2006, "On building fast kd-trees for ray tracing") do for the whole
//! tree; nodes of at most [`SMALL_NODE`] references count every candidate directly. Each
//! level touches every reference a constant number of times, so the build is O(N log N).
//! References that straddle a split have their bounds clipped to each side's box.
//!
//! References of the nodes on the current path live on one stack, each node's on top, so
//! a build allocates no vector per node.
//!
//! [`KdTree::build_parallel`] hands the right subtree of a node to a second thread when a
//! core is free and both sides are large, and splices the subtree's nodes in where the
//! one-thread build would have put them: the tree is the same whatever the thread count.

use std::sync::atomic::{AtomicIsize, Ordering};
use std::time::Instant;

use glam::Vec3;

use crate::huge::huge_page_copy;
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
    /// Deepest leaf allowed; 0 means `8 + 0.9 log2(N)` (see [`DEPTH_PER_DOUBLING`]). Never
    /// more than [`MAX_TREE_DEPTH`].
    pub max_depth: u32,
    /// Nodes with at most this many triangles become leaves without trying a split.
    pub leaf_size: u32,
    /// Bins per axis for nodes too large for the exact sweep (2..=256).
    pub bins: u32,
    /// Nodes with at most this many references use the exact event sweep.
    pub exact_below: u32,
    /// Binned nodes with at most this many references refine their cheapest bin boundary:
    /// an exact sweep over the split events within one bin of it, on its axis, takes the
    /// cheapest event there when that costs less. 0 keeps the bin boundaries.
    pub refine_below: u32,
    /// Subtrees of at most this many references are collapsed into one leaf when, built,
    /// they cost at least as much as that leaf by the SAH without the empty-space bonus.
    /// Each cut was chosen on its own, with the bonus, against its sides taken as leaves;
    /// in small nodes the bonus buys cuts of empty space that the plain cost says do not
    /// pay. 0 keeps every subtree. BALANCED's 16 took 10-13% of the interiors' nodes off
    /// (15-24% of the small scenes'), and its trees traced about as the uncollapsed ones
    /// did: packets 1-2% faster and mono 1% slower (medians, both trees in one process;
    /// docs/measurements.md, stop 46). 256 collapsed little more and traced the same.
    pub collapse_below: u32,
    /// Keep the triangles' corners for the watertight test (Woop, Benthin and Wald 2013)
    /// and have every kernel use it on this tree, instead of Wald's projection test.
    pub watertight: bool,
    /// Binned nodes look for a cut across their longest axis only, which bins a third of
    /// the bounds: builds about a quarter faster. The trees of smooth meshes cost about
    /// the same; those of architecture trace up to a third slower (see [`Self::REBUILD`]).
    /// Small nodes still try all three axes.
    pub longest_axis_only: bool,
    /// Nodes of at least this many references clip a triangle that straddles their split
    /// to each side ("perfect splits"); smaller nodes clamp its bounds to each side's box,
    /// which is far cheaper but leaves looser bounds deep in the tree. 0 clips everywhere.
    pub clip_from: u32,
    /// Binned nodes of at least twice this many references bin an evenly strided sample
    /// (every `n / bin_sample`-th reference, rounded down: between this many and twice
    /// as many) and scale its counts to the node's, which reads a fraction of the large
    /// nodes' references; the partition still moves all of them. 0 bins every reference.
    pub bin_sample: u32,
    /// Trees of at least this many nodes store their child pairs in treelets: each block
    /// of [`TREELET_PAIRS`] pairs (128 bytes) holds a pair and the pairs below it breadth
    /// first, so that a walk down the tree loads several levels per block where the
    /// builder's depth-first order put a pair's second child's children after its whole
    /// first subtree. The same tree, node for node. `usize::MAX` keeps the depth-first
    /// order everywhere.
    pub treelet_min_nodes: usize,
}

/// Child pairs per treelet block: 128 bytes, two cache lines (the blocks are not aligned
/// to line boundaries). On the 2-vCPU Zen 4 EPYC of stop 23 (one worker, 16 frame-by-frame
/// pairs per kernel, treelet over depth-first time, medians, primary / shadow): kitchen
/// packet32 0.917 / 0.914, packet4 0.958 / 0.973, mono 1.019 / 1.015; bathroom packet32
/// 0.963 / 0.959. Blocks of 4 pairs gained less on kitchen (packet32 0.963 / 0.924),
/// blocks of 16 about as much (0.936 / 0.924).
pub const TREELET_PAIRS: usize = 8;

/// Levels of depth limit per doubling of the mesh, over a base of 8. pbrt's 1.3 let
/// kitchen's tree (1.4M triangles) reach depth 35 with 4.8M nodes; at 26 it has 0.98M and
/// 2.45 references per triangle instead of 4.57, for a SAH cost 0.6% higher (78.1 against
/// 77.6). Below depth 26 the tree's splits close in on vertices that many triangles share,
/// where no cut separates them, and each level saves rays little. Both trees in one
/// process, one worker, every kernel interleaved (`bench --versus max-depth=35`, two
/// rounds on the Zen 5 EPYC), primary rays through the new tree over the old: kitchen
/// packet4 to packet16 1.07-1.11x, packet32 1.01-1.06x, mono 0.96x; bathroom packet8 to
/// packet32 1.04-1.05x, packet4 1.00-1.01x, mono 0.98-0.99x; sibenik, zuk and legocar
/// packets 1.00-1.03x, mono 0.98-0.99x. See docs/measurements.md, stop 33.
pub const DEPTH_PER_DOUBLING: f32 = 0.9;

impl KdSettings {
    /// The default: binned SAH with 32 bins at every level, cuts refined near the best
    /// boundary, small subtrees that do not pay collapsed, traversal cost twice the
    /// intersection cost (packets pay less per triangle than per node).
    pub const BALANCED: KdSettings = KdSettings {
        traversal_cost: 2.0,
        intersection_cost: 1.0,
        empty_bonus: 0.2,
        max_depth: 0,
        leaf_size: 1,
        bins: 32,
        exact_below: 0,
        // Refined cuts lower the SAH cost as the exact sweep does, for a fraction of its
        // time: see docs/measurements.md, stop 45.
        refine_below: 4096,
        collapse_below: 16,
        watertight: false,
        longest_axis_only: false,
        clip_from: 0,
        bin_sample: 0,
        // 2 MB of nodes and more, twice a core's L2 on the machines measured. Both layouts
        // of one tree in one process, every kernel interleaved (`bench --versus
        // treelet-min-nodes=1`, one worker, three rounds on the Zen 5 EPYC, stop 34),
        // treelets over depth first, primary rays: kitchen (0.98M nodes) packets
        // 1.02-1.07x, mono 0.99-1.01x; bathroom (0.43M) packets 0.99-1.05x, mono 1.00-1.01x;
        // sibenik (0.15M), zuk and legocar 0.98-1.02x. (Stop 33 had found 0.95x and 0.99x
        // for bathroom and kitchen with one process per layout, which drift overwhelmed.)
        treelet_min_nodes: 1 << 18,
    };
    /// Builds at under 1 µs per triangle on one core for trees that trace about as well:
    /// 16 bins, leaves of up to 2, traversal cost 4. Measured (one core): bathroom 0.34 s
    /// against BALANCED's 0.65 s, kitchen 1.21 s against 2.3 s; packet16 rays through its
    /// trees within the machine's noise of BALANCED's (interleaved best-of-5 runs went
    /// either way, by up to 8%). The ECS rebuilds meshes with it.
    pub const FAST: KdSettings = KdSettings {
        bins: 16,
        leaf_size: 2,
        traversal_cost: 4.0,
        refine_below: 0,
        collapse_below: 0,
        ..Self::BALANCED
    };
    /// Builds for meshes rebuilt every frame (deforming characters, cloth): high traversal
    /// cost and leaves of up to 8 triangles give shallow trees, and binned nodes cut only
    /// their longest axis, as Wald (2007, "On fast construction of SAH-based bounding
    /// volume hierarchies") bins. Measured on Zen 1, one core: the 100k-triangle deforming
    /// mesh of the `dynamic` example rebuilds in 56-58 ms (median of 30 frames) against
    /// 81-83 ms when all three axes are binned, and its frames trace as fast. Not for
    /// architecture: bathroom builds in 0.33 s against 0.45 s, but packet16 rays through its
    /// tree run about a third slower (zuk a fifth), so static meshes keep [`Self::FAST`].
    ///
    /// Nodes under 256 references clamp straddling triangles instead of clipping them
    /// (see [`Self::clip_from`]): on a 2 GHz Xeon, one core, that mesh then builds in
    /// 0.82-0.84x the time (two runs, medians of 12 alternated builds) and its 800x600
    /// primary rays take 1.03-1.08x as long. Nodes of 256 references and more bin a sample
    /// of about 128 (see [`Self::bin_sample`]): 0.87-0.92x the build time again (medians of
    /// 16 alternated builds, five runs), primary rays 1.00-1.02x as long, and a SAH cost
    /// 0.1% higher. 64 saved a little more (0.82-0.91x), but its rays took up to 1.03x.
    pub const REBUILD: KdSettings = KdSettings {
        bins: 16,
        leaf_size: 8,
        traversal_cost: 8.0,
        longest_axis_only: true,
        clip_from: 256,
        bin_sample: 128,
        refine_below: 0,
        collapse_below: 0,
        ..Self::BALANCED
    };
    /// Slower builds for static scenes: every binned node refines its cut, not only those of
    /// up to 4096 references. Lower SAH costs than BALANCED's (bathroom 76.1 against 76.8,
    /// kitchen 74.4 against 74.7) for a fifth more nodes, but its rays are BALANCED's
    /// within the host's noise: both trees in one process at stop 45 (`bench --preset
    /// quality --versus refine=4096`, interleaved, one and two threads), QUALITY over
    /// BALANCED 0.97-1.11x, median 1.00x. Until stop 44 this preset ran the exact event
    /// sweep on nodes of up to 256 references, with 64 bins above; the refined cuts give a
    /// lower cost than that did (bathroom 78.1, kitchen 75.6), and with them the exact
    /// sweep lowers it no further. The ECS builds it in the background for meshes that stay
    /// unchanged (`AccelSettings::refine`).
    pub const QUALITY: KdSettings = KdSettings {
        refine_below: u32::MAX,
        ..Self::BALANCED
    };

    /// The presets by the names command lines give them.
    pub const PRESETS: [(&'static str, KdSettings); 4] = [
        ("fast", Self::FAST),
        ("balanced", Self::BALANCED),
        ("quality", Self::QUALITY),
        ("rebuild", Self::REBUILD),
    ];

    /// The preset named `name` (`fast`, `balanced`, `quality` or `rebuild`), if any.
    pub fn preset(name: &str) -> Option<KdSettings> {
        Self::PRESETS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|&(_, s)| s)
    }

    /// The depth limit for a mesh of `n` triangles.
    pub fn depth_limit(&self, n: usize) -> u32 {
        let auto = (8.0 + DEPTH_PER_DOUBLING * (n.max(1) as f32).log2()).round() as u32;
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
///
/// 32 bytes, laid out so that `lo` and `hi` each load as one 4-lane vector for binning.
#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct Ref {
    lo: [f32; 3],
    tri: u32,
    hi: [f32; 3],
    _pad: u32,
}

impl Ref {
    const ZERO: Ref = Ref {
        lo: [0.0; 3],
        tri: 0,
        hi: [0.0; 3],
        _pad: 0,
    };
}

/// The builder's reference buffers, kept between builds on each thread up to
/// [`WorkBuffers::KEEP_BYTES`]: a mesh rebuilt every frame then writes into memory it has
/// touched before instead of faulting in fresh pages each time.
#[derive(Default)]
struct WorkBuffers {
    stack: Vec<Ref>,
    left: Vec<Ref>,
    strad: Vec<Ref>,
}

thread_local! {
    static WORK_BUFFERS: std::cell::Cell<Option<WorkBuffers>> = const { std::cell::Cell::new(None) };
}

/// Buffers of the subtree threads of parallel builds, which are started per build and so
/// keep nothing themselves: the next build's subtree threads take them from here.
static SUBTREE_BUFFERS: std::sync::Mutex<Vec<WorkBuffers>> = std::sync::Mutex::new(Vec::new());

impl WorkBuffers {
    /// Buffers larger than this together are freed after the build (a large static scene
    /// is built once; its buffers would only hold memory).
    const KEEP_BYTES: usize = 32 << 20;

    fn take() -> WorkBuffers {
        WORK_BUFFERS.with(|w| w.take()).unwrap_or_default()
    }

    fn keep(mut self) {
        if self.bytes() <= Self::KEEP_BYTES {
            self.stack.clear();
            WORK_BUFFERS.with(|w| w.set(Some(self)));
        }
    }

    fn bytes(&self) -> usize {
        (self.stack.capacity() + self.left.capacity() + self.strad.capacity())
            * std::mem::size_of::<Ref>()
    }

    /// [`Self::take`] for a subtree thread.
    fn take_subtree() -> WorkBuffers {
        let mut spare = SUBTREE_BUFFERS.lock().unwrap_or_else(|p| p.into_inner());
        spare.pop().unwrap_or_default()
    }

    /// [`Self::keep`] for a subtree thread: up to [`Self::KEEP_BYTES`] in all are kept.
    fn keep_subtree(mut self) {
        let mut spare = SUBTREE_BUFFERS.lock().unwrap_or_else(|p| p.into_inner());
        let held: usize = spare.iter().map(WorkBuffers::bytes).sum();
        if held + self.bytes() <= Self::KEEP_BYTES {
            self.stack.clear();
            spare.push(self);
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Split {
    axis: usize,
    pos: f32,
    cost: f32,
}

/// The SAH cost of cuts across one axis of one node, with what does not depend on the
/// cut's place worked out once; every split search (binned, small, exact) prices cuts
/// with it.
#[derive(Clone, Copy)]
struct AxisCost {
    min: f32,
    max: f32,
    /// Area of the node's face across the axis.
    cross: f32,
    /// Half the perimeter of that face.
    perim: f32,
    traversal: f32,
    intersection: f32,
    inv_sa: f32,
    /// Factor for a cut with one empty side.
    bonus: f32,
}

impl AxisCost {
    /// `inv_sa` is one over the node's area at `unit` ([`Aabb::scaled_surface_area`]);
    /// the face's area and perimeter are taken at the same unit.
    fn new(s: &KdSettings, b: &Aabb, axis: usize, inv_sa: f32, unit: f32) -> AxisCost {
        let e = b.max - b.min;
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        AxisCost {
            min: b.min[axis],
            max: b.max[axis],
            cross: (e[u] * unit) * (e[v] * unit),
            // Times a length in world units in `at`, so scaled by the unit twice.
            perim: ((e[u] + e[v]) * unit) * unit,
            traversal: s.traversal_cost,
            intersection: s.intersection_cost,
            inv_sa,
            bonus: 1.0 - s.empty_bonus,
        }
    }

    /// Cost of a cut at `pos` with `nl` and `nr` references on each side; branch-free, so
    /// the sweeps over many cuts vectorise.
    #[inline(always)]
    fn at(&self, pos: f32, nl: f32, nr: f32) -> f32 {
        let sal = 2.0 * (self.cross + (pos - self.min) * self.perim);
        let sar = 2.0 * (self.cross + (self.max - pos) * self.perim);
        let m = if nl == 0.0 || nr == 0.0 {
            self.bonus
        } else {
            1.0
        };
        (self.traversal + self.intersection * (sal * nl + sar * nr) * self.inv_sa) * m
    }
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
    /// The exact sweep's start and end events of one axis, as [`order_key`]s.
    starts: Vec<u32>,
    ends: Vec<u32>,
    counts: Vec<u32>,
    /// `fractions[i] = i / bins`: the place of bin boundary `i` in a node, from a table so
    /// that the sweep has no int-to-float conversion and vectorises.
    fractions: Vec<f32>,
    /// Per-bin costs of one axis and the counts left and right of each bin boundary,
    /// reused across nodes.
    costs: Vec<f32>,
    /// References of the nodes on the current path, as a stack: a node's references are
    /// always the top of it. Tried: a vector per node (bathroom BALANCED 1.4 s).
    stack: Vec<Ref>,
    /// Where the left child's references are gathered during a partition.
    scratch: Vec<Ref>,
    /// Where a partition sets straddling references aside for clipping.
    straddlers: Vec<Ref>,
    /// The triangle ids of the nodes being built that may be collapsed, as a stack.
    collapsible: Vec<u32>,
    /// Scale of the whole mesh, for the thinnest cell allowed.
    scale: f32,
    /// The power of two areas are taken at ([`Aabb::scaled_surface_area`]), from `scale`.
    unit: f32,
    /// The tree's SAH cost so far, times the root's surface area: summed as nodes are
    /// made, which saved a walk over the finished tree.
    sah: f64,
    /// Cores of a parallel build not running a subtree now (may dip below zero while a
    /// thread that waited on a subtree resumes); `None` for a one-thread build.
    idle_cores: Option<&'a AtomicIsize>,
    /// Subtrees this builder and its helpers handed to other threads.
    parallel_subtrees: usize,
}

/// Cells thinner than this, relative to the coordinate and mesh size, are never made: rays
/// crossing a sliver cell get entry and exit distances that rounding can swap, and the
/// traversal would skip it (measured: one leaking pixel per legocar frame without this).
const MIN_CELL: f32 = 1e-6;

/// The power of two at which the builder takes areas for a mesh of size `scale`: one
/// that brings the size near one ([`crate::power_of_two_scale`]; 1 for a size of none).
pub(crate) fn area_unit(scale: f32) -> f32 {
    crate::power_of_two_scale(scale).unwrap_or(1.0)
}

/// A node's right subtree goes to another thread only when both of its children hold at
/// least this many references: smaller subtrees build in well under the cost of a thread.
const PARALLEL_MIN_REFS: usize = 4096;

/// Meshes of at least this many triangles prepare their Wald records and first
/// references on every thread of a parallel build.
const PARALLEL_PREPARE_MIN: usize = 32_768;

/// Nodes of at most this many references take the exact split by direct counting
/// ([`Builder::small_split`]) whatever the preset.
const SMALL_NODE: usize = 12;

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
    ///
    /// Panics when a triangle names a vertex past `positions`: a mesh whose public fields
    /// were edited is checked first with [`Mesh::check`] (the ECS systems do).
    ///
    /// The thread keeps the build's work buffers for its next build when they total at most
    /// 32 MB (a mesh of up to about 200k triangles), so that rebuilding a mesh every frame
    /// does not fault in fresh memory each time.
    pub fn build_with(mesh: &Mesh, settings: &KdSettings) -> KdTree {
        Self::build_parallel(mesh, settings, 1)
    }

    /// [`KdTree::build_with`] on up to `threads` threads (0 counts as 1): a node whose two
    /// children are both large has its right subtree built on another thread while a
    /// core is free. The tree is identical to the one-thread build's, node for node; only
    /// [`BuildStats::sah_cost`] may differ in its last bits (the cost is summed in another
    /// order). Threads are started per build (scoped), so nothing outlives the call but
    /// their work buffers, kept for the next parallel build (up to 32 MB in all, as a
    /// thread keeps its own).
    pub fn build_parallel(mesh: &Mesh, settings: &KdSettings, threads: usize) -> KdTree {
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
        // A collapsed subtree is cut off the ends of this thread's arrays, so it must never
        // have been built on two threads.
        s.collapse_below = s.collapse_below.min(2 * PARALLEL_MIN_REFS as u32 - 1);

        // Step 1: precompute the Wald records; keep the triangles that can be hit. Large
        // meshes take this in one slice of triangles per thread.
        let n = mesh.triangle_count();
        let mut work = WorkBuffers::take();
        let mut tris = Vec::with_capacity(n);
        let mut refs = std::mem::take(&mut work.stack);
        refs.clear();
        refs.reserve(n);
        let slices = if n >= PARALLEL_PREPARE_MIN {
            threads.max(1)
        } else {
            1
        };
        let per_slice = n.div_ceil(slices).max(1);
        let (tri_slots, ref_slots) = (
            &mut tris.spare_capacity_mut()[..n],
            &mut refs.spare_capacity_mut()[..n],
        );
        let parts: Vec<Prepared> = std::thread::scope(|scope| {
            let mut slices = tri_slots
                .chunks_mut(per_slice)
                .zip(ref_slots.chunks_mut(per_slice))
                .enumerate()
                .map(|(i, (t, r))| (i * per_slice, t, r));
            let first = slices.next();
            let helpers: Vec<_> = slices
                .map(|(at, t, r)| scope.spawn(move || prepare_triangles(mesh, at, t, r)))
                .collect();
            let mut parts: Vec<Prepared> = first
                .map(|(at, t, r)| prepare_triangles(mesh, at, t, r))
                .into_iter()
                .collect();
            parts.extend(helpers.into_iter().map(|h| {
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            }));
            parts
        });
        // Each slice left its kept references at its front: close the gaps.
        let (mut kept, mut bounds, mut non_finite) = (0, Aabb::EMPTY, 0);
        for (i, part) in parts.iter().enumerate() {
            let at = i * per_slice;
            ref_slots.copy_within(at..at + part.kept, kept);
            kept += part.kept;
            bounds = bounds.union(&part.bounds);
            non_finite += part.non_finite;
        }
        // SAFETY: `prepare_triangles` wrote every record of its slice, and the slices
        // cover `0..n`; the first `kept` reference slots hold the slices' kept references.
        unsafe {
            tris.set_len(n);
            refs.set_len(kept);
        }

        // Step 2: recursive SAH subdivision.
        let idle = AtomicIsize::new(threads.saturating_sub(1).min(isize::MAX as usize) as isize);
        work.stack = refs;
        let mut bld = Builder::start(
            &s,
            mesh,
            s.depth_limit(n),
            bounds.diagonal(),
            // The root, then one padding node: child pairs then start at even indices, so
            // a pair (16 bytes) never straddles two cache lines.
            vec![KdNode::leaf(0, 0), KdNode::leaf(0, 0)],
            work,
            (threads > 1).then_some(&idle),
        );
        bld.leaf_tris.reserve(kept * 2);
        if kept == 0 {
            bld.leaves = 1;
            bld.empty_leaves = 1;
        } else {
            bld.subdivide(0, bounds, 0, 0);
        }

        let Builder {
            nodes,
            leaf_tris,
            max_depth_seen,
            leaves,
            empty_leaves,
            sah,
            stack,
            scratch,
            straddlers,
            parallel_subtrees,
            unit,
            ..
        } = bld;
        WorkBuffers {
            stack,
            left: scratch,
            strad: straddlers,
        }
        .keep();
        let nodes = if nodes.len() >= s.treelet_min_nodes {
            crate::layout::treelets(&nodes, TREELET_PAIRS)
        } else {
            nodes
        };
        let root_sa = bounds.scaled_surface_area(unit);
        let bytes = nodes.len() * 8
            + leaf_tris.len() * 4
            + tris.len() * std::mem::size_of::<WaldTriangle>();
        let mut tree = KdTree {
            stats: BuildStats {
                triangles: n,
                dropped_triangles: n - kept,
                non_finite_triangles: non_finite,
                nodes: nodes.len() - 1,
                leaves,
                empty_leaves,
                max_depth: max_depth_seen,
                refs_per_triangle: if kept == 0 {
                    0.0
                } else {
                    leaf_tris.len() as f32 / kept as f32
                },
                sah_cost: if kept > 0 && root_sa > 0.0 {
                    (sah / root_sa as f64) as f32
                } else {
                    s.intersection_cost * leaf_tris.len() as f32
                },
                bytes,
                build_ms: 0.0,
                parallel_subtrees,
            },
            nodes: huge_page_copy(nodes),
            leaf_tris: huge_page_copy(leaf_tris),
            verts: if s.watertight {
                huge_page_copy((0..n).map(|i| mesh.triangle(i)).collect())
            } else {
                Vec::new()
            },
            tris: huge_page_copy(tris),
            bounds: if kept == 0 { Aabb::EMPTY } else { bounds },
            clip_bounds: if kept == 0 {
                Aabb::EMPTY
            } else {
                crate::tree::padded(&bounds)
            },
            settings: s,
        };
        tree.stats.build_ms = start.elapsed().as_secs_f64() * 1e3;
        tree
    }
}

impl<'a> Builder<'a> {
    /// A builder that has made no node yet: `nodes` holds its root (and any padding), and
    /// `work.stack` the references it is to build over.
    fn start(
        s: &'a KdSettings,
        mesh: &'a Mesh,
        depth_limit: u32,
        scale: f32,
        nodes: Vec<KdNode>,
        work: WorkBuffers,
        idle_cores: Option<&'a AtomicIsize>,
    ) -> Builder<'a> {
        Builder {
            s,
            mesh,
            nodes,
            leaf_tris: Vec::new(),
            max_depth_seen: 0,
            leaves: 0,
            empty_leaves: 0,
            depth_limit,
            starts: Vec::new(),
            ends: Vec::new(),
            counts: Vec::new(),
            costs: Vec::new(),
            fractions: (0..s.bins).map(|i| i as f32 / s.bins as f32).collect(),
            stack: work.stack,
            scratch: work.left,
            straddlers: work.strad,
            collapsible: Vec::new(),
            scale,
            unit: area_unit(scale),
            sah: 0.0,
            idle_cores,
            parallel_subtrees: 0,
        }
    }

    /// The SAH cost of a leaf of `n` references in `bounds`, times the root's area: what
    /// [`Self::make_leaf`] adds to the tree's cost, and what a subtree is held against to
    /// be collapsed.
    fn leaf_cost(&self, bounds: &Aabb, n: usize) -> f64 {
        (bounds.scaled_surface_area(self.unit) * self.s.intersection_cost) as f64 * n as f64
    }

    /// Makes `node` a leaf of the references from `start` to the top of the stack, and pops
    /// them.
    fn make_leaf(&mut self, node: usize, bounds: &Aabb, start: usize, depth: u32) {
        let off = self.leaf_tris.len() as u32;
        self.sah += self.leaf_cost(bounds, self.stack.len() - start);
        let refs = &self.stack[start..];
        self.leaf_tris.extend(refs.iter().map(|r| r.tri));
        self.nodes[node] = KdNode::leaf(off, refs.len() as u32);
        self.leaves += 1;
        if refs.is_empty() {
            self.empty_leaves += 1;
        }
        self.max_depth_seen = self.max_depth_seen.max(depth);
        self.stack.truncate(start);
    }

    /// Subdivides `node`, whose references are `self.stack[start..]`; pops them.
    fn subdivide(&mut self, node: usize, bounds: Aabb, start: usize, depth: u32) {
        let n = self.stack.len() - start;
        if n <= self.s.leaf_size as usize || depth >= self.depth_limit {
            self.make_leaf(node, &bounds, start, depth);
            return;
        }
        let stack = std::mem::take(&mut self.stack);
        let refs = &stack[start..];
        let split = if n <= SMALL_NODE {
            self.small_split(refs, &bounds)
        } else if n <= self.s.exact_below as usize {
            self.exact_split(refs, &bounds)
        } else {
            let binned = self.binned_split(refs, &bounds);
            match binned {
                Some(cut) if n <= self.s.refine_below as usize => {
                    Some(self.refine_split(refs, &bounds, cut))
                }
                _ => binned,
            }
        };
        self.stack = stack;
        let leaf_cost = self.s.intersection_cost * n as f32;
        let Some(split) = split.filter(|sp| sp.cost < leaf_cost) else {
            self.make_leaf(node, &bounds, start, depth);
            return;
        };
        if n <= self.s.collapse_below as usize {
            self.split_or_collapse(node, bounds, start, depth, split);
        } else {
            self.split_node(node, bounds, start, depth, split);
        }
    }

    /// Splits `node` and builds both sides, then makes it one leaf instead if the subtree
    /// costs at least as much as that leaf (see [`KdSettings::collapse_below`]).
    fn split_or_collapse(
        &mut self,
        node: usize,
        bounds: Aabb,
        start: usize,
        depth: u32,
        split: Split,
    ) {
        let ids = self.collapsible.len();
        self.collapsible
            .extend(self.stack[start..].iter().map(|r| r.tri));
        let n = self.collapsible.len() - ids;
        let (nodes, tris, sah) = (self.nodes.len(), self.leaf_tris.len(), self.sah);
        let (leaves, empty, deepest) = (self.leaves, self.empty_leaves, self.max_depth_seen);
        self.split_node(node, bounds, start, depth, split);
        let leaf_sah = self.leaf_cost(&bounds, n);
        if self.sah - sah >= leaf_sah {
            // Everything the subtree added is at the ends of the arrays (it was built here,
            // on this thread: such small nodes never split across threads).
            self.nodes.truncate(nodes);
            self.leaf_tris.truncate(tris);
            self.nodes[node] = KdNode::leaf(tris as u32, n as u32);
            self.leaf_tris.extend_from_slice(&self.collapsible[ids..]);
            self.sah = sah + leaf_sah;
            self.leaves = leaves + 1;
            self.empty_leaves = empty;
            self.max_depth_seen = deepest.max(depth);
        }
        self.collapsible.truncate(ids);
    }

    /// Cuts `node` by `split`, partitions its references and builds both sides.
    fn split_node(&mut self, node: usize, bounds: Aabb, start: usize, depth: u32, split: Split) {
        let n = self.stack.len() - start;

        // Partition: a reference goes to each side its clipped bounds reach; one lying in the
        // plane goes to both, so no ray along the plane can miss it. Each reference gives at
        // most one reference per side, so the right side is written over the node's own
        // references in place and the left side is gathered aside, then pushed on top.
        let (a, pos) = (split.axis, split.pos);
        let (lb, rb) = split_box(&bounds, a, pos);
        let mut stack = std::mem::take(&mut self.stack);
        let mut left = std::mem::take(&mut self.scratch);
        let mut strad = std::mem::take(&mut self.straddlers);
        if left.len() < n {
            left.resize(n, Ref::ZERO);
            strad.resize(n, Ref::ZERO);
        }
        let part = match a {
            0 => partition::<0>,
            1 => partition::<1>,
            _ => partition::<2>,
        };
        let (mut lw, sw, mut w) = part(&mut stack[start..start + n], pos, &mut left, &mut strad);
        w += start;
        // Straddlers: clip the triangle itself to each side ("perfect splits", Havran;
        // Wald and Havran 2006), which keeps far fewer references than clamping its box.
        // Each side still gets at most one reference per original one.
        let clip = n >= self.s.clip_from as usize;
        for r in &strad[..sw] {
            let (l, rr) = if clip {
                self.clip_straddler(r, a, &lb, &rb)
            } else {
                // The reference reaches both sides (it straddles), so neither half is empty.
                let (mut l, mut rr) = (*r, *r);
                l.hi[a] = pos;
                rr.lo[a] = pos;
                (Some(l), Some(rr))
            };
            if let Some(l) = l {
                left[lw] = l;
                lw += 1;
            }
            if let Some(rr) = rr {
                stack[w] = rr;
                w += 1;
            }
        }
        stack.truncate(w);
        stack.extend_from_slice(&left[..lw]);
        self.stack = stack;
        self.scratch = left;
        self.straddlers = strad;

        let child = self.nodes.len();
        self.nodes.push(KdNode::leaf(0, 0));
        self.nodes.push(KdNode::leaf(0, 0));
        self.nodes[node] = KdNode::inner(a, pos, child as u32);
        self.sah += (bounds.scaled_surface_area(self.unit) * self.s.traversal_cost) as f64;
        // The left side is on top: it goes first, then the right side is the top.
        let (right_n, left_n) = (w - start, self.stack.len() - w);
        if let Some(idle) = self.idle_cores
            && right_n.min(left_n) >= PARALLEL_MIN_REFS
            && take_core(idle)
        {
            self.subdivide_beside(child, lb, rb, start, w, depth, idle);
            return;
        }
        self.subdivide(child, lb, w, depth + 1);
        self.subdivide(child + 1, rb, start, depth + 1);
    }

    /// The two children of a split, the left on this thread and the right on another
    /// (whose core the caller has taken), then the right subtree spliced in after the
    /// left one: the nodes and leaf lists come out as [`Self::subdivide`] makes them.
    #[allow(clippy::too_many_arguments)]
    fn subdivide_beside(
        &mut self,
        child: usize,
        lb: Aabb,
        rb: Aabb,
        start: usize,
        w: usize,
        depth: u32,
        idle: &AtomicIsize,
    ) {
        let mut work = WorkBuffers::take_subtree();
        work.stack.extend_from_slice(&self.stack[start..w]);
        let mut right = Builder::start(
            self.s,
            self.mesh,
            self.depth_limit,
            self.scale,
            // The subtree's root, then its pairs from index 1 (spliced to even indices).
            vec![KdNode::leaf(0, 0)],
            work,
            self.idle_cores,
        );
        let right = std::thread::scope(|scope| {
            let job = scope.spawn(move || {
                right.subdivide(0, rb, 0, depth + 1);
                idle.fetch_add(1, Ordering::AcqRel);
                right
            });
            self.subdivide(child, lb, w, depth + 1);
            // Waiting here frees this core for another subtree of the right side.
            idle.fetch_add(1, Ordering::AcqRel);
            let right = job.join();
            idle.fetch_sub(1, Ordering::AcqRel);
            right.unwrap_or_else(|panic| std::panic::resume_unwind(panic))
        });
        // The right refs were left under the left side's on the stack, as the one-thread
        // build leaves them; it pops them when its right subtree is done.
        self.stack.truncate(start);
        // The subtree's root is the child this node made; the rest, from its index 1, goes
        // on the end (at index `self.nodes.len()`, even, as the pairs need).
        let (nodes, leaf_ids) = (self.nodes.len() - 1, self.leaf_tris.len());
        self.nodes[child + 1] = right.nodes[0].moved(nodes, leaf_ids);
        self.nodes
            .extend(right.nodes[1..].iter().map(|n| n.moved(nodes, leaf_ids)));
        self.leaf_tris.extend_from_slice(&right.leaf_tris);
        self.leaves += right.leaves;
        self.empty_leaves += right.empty_leaves;
        self.max_depth_seen = self.max_depth_seen.max(right.max_depth_seen);
        self.sah += right.sah;
        self.parallel_subtrees += 1 + right.parallel_subtrees;
        WorkBuffers {
            stack: right.stack,
            left: right.scratch,
            strad: right.straddlers,
        }
        .keep_subtree();
    }

    /// The bounds of the parts of triangle `r` in the children `lb` and `rb` of a cut on
    /// `axis`, each intersected with `r`'s current bounds and the child's box; `None` for a
    /// side nothing of it reaches.
    ///
    /// The part of a triangle inside a slab is a convex polygon whose corners are the
    /// triangle's corners inside the slab and the points where its edges cross the slab's
    /// planes, so its bounds come from those points without building the polygon; the
    /// split plane's crossings serve both sides. (Tried first: clipping a polygon per side,
    /// Sutherland-Hodgman; about 3x the time for the same bounds.) A side whose points
    /// rounding empties keeps `r`'s bounds clamped to the child's box.
    fn clip_straddler(
        &self,
        r: &Ref,
        axis: usize,
        lb: &Aabb,
        rb: &Aabb,
    ) -> (Option<Ref>, Option<Ref>) {
        let tri = self.mesh.triangle(r.tri as usize);
        let (s0, pos, s1) = (lb.min[axis], lb.max[axis], rb.max[axis]);
        let mut l = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        let mut rt = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        let grow = |b: &mut (Vec3, Vec3), p: Vec3| {
            b.0 = b.0.min(p);
            b.1 = b.1.max(p);
        };
        for i in 0..3 {
            let p = tri[i];
            let q = tri[if i == 2 { 0 } else { i + 1 }];
            let k = p[axis];
            if k >= s0 && k <= pos {
                grow(&mut l, p);
            }
            if k >= pos && k <= s1 {
                grow(&mut rt, p);
            }
            for (plane, to_left, to_right) in
                [(s0, true, false), (pos, true, true), (s1, false, true)]
            {
                let dp = p[axis] - plane;
                let dq = q[axis] - plane;
                if (dp >= 0.0) != (dq >= 0.0) {
                    let mut x = p + (q - p) * (dp / (dp - dq));
                    x[axis] = plane;
                    if to_left {
                        grow(&mut l, x);
                    }
                    if to_right {
                        grow(&mut rt, x);
                    }
                }
            }
        }
        (self.fit_ref(r, l, lb), self.fit_ref(r, rt, rb))
    }

    /// `r` with its bounds narrowed to `part` (the bounds of its triangle's piece in a
    /// child) and to the child's box `b`; when rounding leaves nothing, `r`'s bounds
    /// clamped to `b`, or `None` when even those are empty.
    fn fit_ref(&self, r: &Ref, part: (Vec3, Vec3), b: &Aabb) -> Option<Ref> {
        let mut c = *r;
        let mut ok = true;
        for k in 0..3 {
            c.lo[k] = part.0[k].max(r.lo[k]).max(b.min[k]);
            c.hi[k] = part.1[k].min(r.hi[k]).min(b.max[k]);
            ok &= c.lo[k] <= c.hi[k];
        }
        if ok {
            return Some(c);
        }
        let mut c = *r;
        for k in 0..3 {
            c.lo[k] = c.lo[k].max(b.min[k]);
            c.hi[k] = c.hi[k].min(b.max[k]);
        }
        (c.lo[0] <= c.hi[0] && c.lo[1] <= c.hi[1] && c.lo[2] <= c.hi[2]).then_some(c)
    }

    /// A plane position just past `p` (a corner coordinate) in direction `side` (+1 or -1),
    /// by twice [`MIN_CELL`] of the scale. Exact candidates taken at corners put vertices in
    /// split planes, where a triangle that only touches the plane lies on one side and a
    /// ray through the corner of two such planes can pass between cells whose triangles do
    /// not report the shared vertex (measured: 477 of 664k rays through a sphere's vertices
    /// leaked with the watertight test); moved off, every corner is inside its cell. Twice
    /// the thinnest cell, so that a corner on the node's face gives a cut that
    /// [`Self::thick_enough`] takes: moved by exactly one, rounding rejected about half of
    /// them, and with them the cuts that set apart triangles lying in a face (bathroom's
    /// tiles; its QUALITY tree's SAH cost was 84.9 with one, 78.1 with two).
    #[inline]
    fn clear_of(&self, p: f32, side: f32) -> f32 {
        p + side * (2.0 * self.min_cell(p))
    }

    /// `r`'s bounds across `axis` moved off its corners, outwards ([`Self::clear_of`]):
    /// the start and end events of the exact and refining sweeps, so that no reference is
    /// ever planar.
    #[inline]
    fn moved_bounds(&self, r: &Ref, axis: usize) -> (f32, f32) {
        (
            self.clear_of(r.lo[axis], -1.0),
            self.clear_of(r.hi[axis], 1.0),
        )
    }

    /// The thinnest cell allowed at coordinate `p` ([`MIN_CELL`] of its size and the mesh's).
    #[inline]
    fn min_cell(&self, p: f32) -> f32 {
        MIN_CELL * (p.abs() + self.scale)
    }

    /// True when both cells of a cut at `pos` are thicker than [`MIN_CELL`].
    #[inline]
    fn thick_enough(&self, b: &Aabb, axis: usize, pos: f32) -> bool {
        let delta = self.min_cell(pos);
        pos - b.min[axis] > delta && b.max[axis] - pos > delta
    }

    #[inline(never)]
    fn binned_split(&mut self, refs: &[Ref], b: &Aabb) -> Option<Split> {
        let sa = b.scaled_surface_area(self.unit);
        if !(sa > 0.0) {
            return None;
        }
        let inv_sa = 1.0 / sa;
        let bins = self.s.bins as usize;
        // Counters live in one reused buffer and only `3 * bins` of them are cleared per node:
        // zeroing two fixed 3x256 tables per node was a third of the build time.
        let mut counts = std::mem::take(&mut self.counts);
        counts.clear();
        counts.resize(12 * bins, 0);
        let (start, end) = counts.split_at_mut(6 * bins);
        let e = b.max - b.min;
        let scale = Vec3::new(
            if e.x > 0.0 { bins as f32 / e.x } else { 0.0 },
            if e.y > 0.0 { bins as f32 / e.y } else { 0.0 },
            if e.z > 0.0 { bins as f32 / e.z } else { 0.0 },
        );
        let n = refs.len();
        let sample = self.s.bin_sample as usize;
        let step = if sample > 0 && n >= 2 * sample {
            n / sample
        } else {
            1
        };
        let axes = if self.s.longest_axis_only {
            let longest = if e.x >= e.y && e.x >= e.z {
                0
            } else if e.y >= e.z {
                1
            } else {
                2
            };
            longest..longest + 1
        } else {
            0..3
        };
        if step > 1 {
            bin_strided(refs, step, axes.clone(), b.min, scale, bins, start, end);
        } else if self.s.longest_axis_only {
            let a = axes.start;
            bin_refs_on_axis(refs, a, b.min[a], scale[a], bins, start, end);
        } else {
            bin_refs(refs, b.min, scale, bins, start, end);
        }
        let (start, end) = (&start[..3 * bins], &end[..3 * bins]);
        // A sample's counts, scaled to the node's references.
        let weight = n as f32 / n.div_ceil(step) as f32;
        let mut best: Option<Split> = None;
        let mut cost_buf = std::mem::take(&mut self.costs);
        let costs = &mut cost_buf;
        costs.clear();
        // One buffer for the per-boundary costs and the left and right counts: two fixed
        // 256-entry arrays cost a 2 KB memset per node.
        costs.resize(3 * bins, f32::INFINITY);
        let (costs, rest) = costs.split_at_mut(bins);
        let (left, right) = rest.split_at_mut(bins);
        for a in axes {
            if !(e[a] > 0.0) {
                continue;
            }
            let sah = AxisCost::new(self.s, b, a, inv_sa, self.unit);
            // Prefix sums first, then a branch-free cost per boundary that the compiler
            // vectorises: the sweep over 3 x 31 boundaries was most of the build's time.
            let (mut nl, mut ne) = (0u32, 0u32);
            for i in 1..bins {
                nl += start[a * bins + i - 1];
                ne += end[a * bins + i - 1];
                if step > 1 {
                    left[i] = nl as f32 * weight;
                    right[i] = (n as f32 - ne as f32 * weight).max(0.0);
                } else {
                    left[i] = nl as f32;
                    right[i] = (n as u32 - ne) as f32;
                }
            }
            let (ea, bmin) = (e[a], b.min[a]);
            for (((c, &l), &r), &f) in costs[1..bins]
                .iter_mut()
                .zip(&left[1..bins])
                .zip(&right[1..bins])
                .zip(&self.fractions[1..bins])
            {
                *c = sah.at(bmin + ea * f, l, r);
            }
            let mut best_i = 0;
            let mut best_c = best.as_ref().map_or(f32::INFINITY, |s| s.cost);
            for (i, &c) in costs.iter().enumerate().skip(1) {
                if c < best_c {
                    let pos = b.min[a] + e[a] * self.fractions[i];
                    if self.thick_enough(b, a, pos) {
                        best_c = c;
                        best_i = i;
                    }
                }
            }
            if best_i > 0 {
                best = Some(Split {
                    axis: a,
                    pos: b.min[a] + e[a] * self.fractions[best_i],
                    cost: best_c,
                });
            }
        }
        self.costs = cost_buf;
        self.counts = counts;
        best
    }

    /// The exact split of a small node: every reference bound is a candidate, counted
    /// directly. The same candidates and costs as [`Self::exact_split`], without sorting;
    /// cheaper than binning below [`SMALL_NODE`] references, and exact.
    #[inline(never)]
    fn small_split(&self, refs: &[Ref], b: &Aabb) -> Option<Split> {
        // Two sizes of candidate arrays: most small nodes are tiny.
        if refs.len() <= 4 {
            self.small_split_n::<8>(refs, b)
        } else {
            self.small_split_n::<{ 2 * SMALL_NODE }>(refs, b)
        }
    }

    fn small_split_n<const C: usize>(&self, refs: &[Ref], b: &Aabb) -> Option<Split> {
        debug_assert!(2 * refs.len() <= C);
        let sa = b.scaled_surface_area(self.unit);
        if !(sa > 0.0) {
            return None;
        }
        let inv_sa = 1.0 / sa;
        let e = b.max - b.min;
        let mut best: Option<Split> = None;
        for a in 0..3 {
            if !(e[a] > 0.0) {
                continue;
            }
            // Candidates are the references' bounds on this axis, padded with NaN (which
            // counts nowhere and costs NaN, so it never wins); every loop below runs over
            // fixed-size arrays and vectorises.
            let mut cand = [f32::NAN; C];
            for (i, r) in refs.iter().enumerate() {
                cand[2 * i] = self.clear_of(r.lo[a], -1.0);
                cand[2 * i + 1] = self.clear_of(r.hi[a], 1.0);
            }
            let mut nl = [0.0f32; C];
            let mut nr = [0.0f32; C];
            for r in refs {
                let (l, h) = (r.lo[a], r.hi[a]);
                for ((p, cl), cr) in cand.iter().zip(&mut nl).zip(&mut nr) {
                    // Planar references go to both sides (see the partition).
                    let planar = l == *p && h == *p;
                    *cl += ((l < *p) | planar) as u32 as f32;
                    *cr += ((h > *p) | planar) as u32 as f32;
                }
            }
            let sah = AxisCost::new(self.s, b, a, inv_sa, self.unit);
            let mut cost = [0.0f32; C];
            for (((c, &p), &l), &r) in cost.iter_mut().zip(&cand).zip(&nl).zip(&nr) {
                *c = sah.at(p, l, r);
            }
            best = self.cheapest(b, a, best, cand.iter().copied().zip(cost.iter().copied()));
        }
        best
    }

    /// The cheaper of `best` and the first cheapest of `cuts` (position, cost) across
    /// `axis` that leaves both cells thick enough.
    #[inline(always)]
    fn cheapest(
        &self,
        b: &Aabb,
        axis: usize,
        best: Option<Split>,
        cuts: impl Iterator<Item = (f32, f32)>,
    ) -> Option<Split> {
        let mut best_c = best.as_ref().map_or(f32::INFINITY, |s| s.cost);
        let mut best_p = None;
        for (p, c) in cuts {
            if c < best_c && self.thick_enough(b, axis, p) {
                best_c = c;
                best_p = Some(p);
            }
        }
        best_p
            .map(|pos| Split {
                axis,
                pos,
                cost: best_c,
            })
            .or(best)
    }

    /// The exact sweep over sorted split events (Wald and Havran 2006, per node). Starts
    /// and ends are sorted apart, as integer keys: a plain integer sort, where one sort of
    /// (position, kind) pairs through a comparator took two fifths of a QUALITY build.
    fn exact_split(&mut self, refs: &[Ref], b: &Aabb) -> Option<Split> {
        let sa = b.scaled_surface_area(self.unit);
        if !(sa > 0.0) {
            return None;
        }
        let inv_sa = 1.0 / sa;
        let n = refs.len();
        let mut best: Option<Split> = None;
        let (mut starts, mut ends) = (
            std::mem::take(&mut self.starts),
            std::mem::take(&mut self.ends),
        );
        for a in 0..3 {
            if !(b.max[a] > b.min[a]) {
                continue;
            }
            let sah = AxisCost::new(self.s, b, a, inv_sa, self.unit);
            // Each reference's bounds, moved off its corners (see `clear_of`), so no
            // reference is ever planar.
            starts.clear();
            ends.clear();
            for r in refs {
                let (lo, hi) = self.moved_bounds(r, a);
                starts.push(order_key(lo));
                ends.push(order_key(hi));
            }
            starts.sort_unstable();
            ends.sort_unstable();
            best = self.sweep(b, a, best, &sah, &mut starts, &mut ends, (0, 0), n);
        }
        self.starts = starts;
        self.ends = ends;
        best
    }

    /// `cut` (a binned node's cheapest bin boundary), or the cheapest split event within
    /// one bin of it on its axis where that costs less: the exact sweep over the events of
    /// a window, with the references starting and ending below the window counted in the
    /// same pass that gathers the window's events. Binned cuts sit at fixed fractions of
    /// the node; the events are where the references' bounds are, which is where empty
    /// space and sliver cells are cut off.
    fn refine_split(&mut self, refs: &[Ref], b: &Aabb, cut: Split) -> Split {
        let a = cut.axis;
        let sa = b.scaled_surface_area(self.unit);
        let half = (b.max[a] - b.min[a]) / self.s.bins as f32;
        let (k0, k1) = (order_key(cut.pos - half), order_key(cut.pos + half));
        let span = k1.wrapping_sub(k0);
        let (mut starts, mut ends) = (
            std::mem::take(&mut self.starts),
            std::mem::take(&mut self.ends),
        );
        let n = refs.len();
        starts.resize(n + 1, 0);
        ends.resize(n + 1, 0);
        let (mut starts_below, mut ends_below, mut ns, mut ne) = (0, 0, 0, 0);
        for r in refs {
            let (lo, hi) = self.moved_bounds(r, a);
            let (s_key, e_key) = (order_key(lo), order_key(hi));
            starts_below += (s_key < k0) as usize;
            ends_below += (e_key < k0) as usize;
            // Written every time and kept when inside the window, without a branch: which
            // references fall in it is close to a coin toss.
            starts[ns] = s_key;
            ends[ne] = e_key;
            ns += (s_key.wrapping_sub(k0) <= span) as usize;
            ne += (e_key.wrapping_sub(k0) <= span) as usize;
        }
        starts.truncate(ns);
        ends.truncate(ne);
        starts.sort_unstable();
        ends.sort_unstable();
        let sah = AxisCost::new(self.s, b, a, 1.0 / sa, self.unit);
        let below = (starts_below, ends_below);
        let best = self.sweep(b, a, Some(cut), &sah, &mut starts, &mut ends, below, n);
        self.starts = starts;
        self.ends = ends;
        best.unwrap_or(cut)
    }

    /// The cheaper of `best` and the cheapest of the events of sorted `starts` and `ends`
    /// (as [`order_key`]s) across `axis`, with `below` (starts, ends) of the node's `n`
    /// references below the first of them. Appends a sentinel to each list.
    #[allow(clippy::too_many_arguments)]
    fn sweep(
        &self,
        b: &Aabb,
        axis: usize,
        best: Option<Split>,
        sah: &AxisCost,
        starts: &mut Vec<u32>,
        ends: &mut Vec<u32>,
        below: (usize, usize),
        n: usize,
    ) -> Option<Split> {
        let events = starts.len() + ends.len();
        // Past the last key of either list, so the merge needs no bounds test.
        starts.push(u32::MAX);
        ends.push(u32::MAX);
        // One pass over the events merged, ends before starts at equal keys. An end is
        // priced once counted, a start before: so the last end and the first start at a
        // position see the exact counts (left, the references starting below it; right,
        // those not ending at or below it), and the other events there see more
        // references, which never costs less. The cheapest event is then the first
        // position of the cheapest cut, as a sweep position by position finds it, with no
        // branch on which list an event comes from.
        let (mut i, mut j) = (0usize, 0usize);
        let (left0, right0) = (below.0, n - below.1);
        let priced = (0..events).map(|_| {
            // i and j never pass the lists' lengths, where the sentinels sit.
            let (s_key, e_key) = (starts[i], ends[j]);
            let take_end = e_key <= s_key;
            j += take_end as usize;
            let pos = from_order_key(if take_end { e_key } else { s_key });
            let c = sah.at(pos, (left0 + i) as f32, (right0 - j) as f32);
            i += !take_end as usize;
            (pos, c)
        });
        self.cheapest(b, axis, best, priced)
    }
}

/// `x`'s bits as an integer in `f32::total_cmp`'s order.
#[inline(always)]
fn order_key(x: f32) -> u32 {
    // One key for both zeros: they are one plane.
    let b = (x + 0.0).to_bits();
    if b >> 31 == 1 { !b } else { b | 1 << 31 }
}

/// The `f32` of an [`order_key`].
#[inline(always)]
fn from_order_key(k: u32) -> f32 {
    f32::from_bits(if k >> 31 == 1 { k & !(1 << 31) } else { !k })
}

/// The first pass of a partition across `AXIS` at `pos`: each reference of `refs` is
/// written to the left buffer, the straddler buffer and its own right slot in `refs`, and
/// kept where it belongs by moving that side's count; returns the left, straddler and
/// right counts. Branch-free: the straddle test mispredicted on a tenth of the references.
/// The axis is a constant so that its bounds load at fixed offsets.
fn partition<const AXIS: usize>(
    refs: &mut [Ref],
    pos: f32,
    left: &mut [Ref],
    strad: &mut [Ref],
) -> (usize, usize, usize) {
    let n = refs.len();
    assert!(left.len() >= n && strad.len() >= n);
    let (mut lw, mut sw, mut w) = (0usize, 0usize, 0usize);
    let (rp, lp, sp) = (refs.as_mut_ptr(), left.as_mut_ptr(), strad.as_mut_ptr());
    for i in 0..n {
        // SAFETY: `i < n = refs.len()`. Each count grows by at most one per reference, so
        // before reference `i` all three are at most `i < n`, within `refs`, `left` and
        // `strad` (asserted); the right slot `w <= i` is written after `i` is read.
        unsafe {
            let r = rp.add(i);
            let (lo, hi) = ((*r).lo[AXIS], (*r).hi[AXIS]);
            let straddles = lo < pos && hi > pos;
            // Tried: sending references that only touch the plane to both sides too. It
            // closed a rare corner leak but raised legocar from 6.5 to 42 references per
            // triangle, so it is not done; see the packet test for how leaks are counted.
            // A reference that does not straddle lies within its side already, so it is
            // copied unchanged (no narrowing to do).
            let planar = lo == pos && hi == pos;
            copy_ref(r, [lp.add(lw), sp.add(sw), rp.add(w)]);
            lw += (!straddles && (lo < pos || planar)) as usize;
            sw += straddles as usize;
            w += (!straddles && (hi > pos || planar)) as usize;
        }
    }
    (lw, sw, w)
}

/// Copies `*src` to each of `dst`, as two 16-byte vectors: a plain struct copy was
/// compiled to six scalar moves per destination, reloading the source after each store
/// (the right slot may alias it).
///
/// # Safety
/// `src` and every `dst` must be valid, aligned `Ref`s.
#[inline(always)]
unsafe fn copy_ref(src: *const Ref, dst: [*mut Ref; 3]) {
    #[cfg(target_arch = "x86_64")]
    unsafe {
        use std::arch::x86_64::*;
        let (a, b) = (
            _mm_load_ps(src as *const f32),
            _mm_load_ps((src as *const f32).add(4)),
        );
        for d in dst {
            _mm_store_ps(d as *mut f32, a);
            _mm_store_ps((d as *mut f32).add(4), b);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    unsafe {
        let r = *src;
        for d in dst {
            *d = r;
        }
    }
}

/// What [`prepare_triangles`] found in its slice of the mesh.
struct Prepared {
    kept: usize,
    bounds: Aabb,
    non_finite: usize,
}

/// Step 1 of a build for the triangles from `first` on: the Wald record of each into
/// `tris` (every slot written; [`WaldTriangle::DEGENERATE`] for a triangle that cannot be
/// hit) and a reference for each kept one at the front of `refs`, in triangle order.
fn prepare_triangles(
    mesh: &Mesh,
    first: usize,
    tris: &mut [std::mem::MaybeUninit<WaldTriangle>],
    refs: &mut [std::mem::MaybeUninit<Ref>],
) -> Prepared {
    let mut p = Prepared {
        kept: 0,
        bounds: Aabb::EMPTY,
        non_finite: 0,
    };
    for (k, slot) in tris.iter_mut().enumerate() {
        let i = first + k;
        let [a, b, c] = mesh.triangle(i);
        match WaldTriangle::new(a, b, c) {
            Some(rec) => {
                slot.write(rec);
                let lo = a.min(b).min(c);
                let hi = a.max(b).max(c);
                p.bounds.grow(lo);
                p.bounds.grow(hi);
                refs[p.kept].write(Ref {
                    tri: i as u32,
                    lo: lo.to_array(),
                    hi: hi.to_array(),
                    _pad: 0,
                });
                p.kept += 1;
            }
            None => {
                if !(a.is_finite() && b.is_finite() && c.is_finite()) {
                    p.non_finite += 1;
                }
                slot.write(WaldTriangle::DEGENERATE);
            }
        }
    }
    p
}

/// Takes one idle core of a parallel build, if there is one.
fn take_core(idle: &AtomicIsize) -> bool {
    idle.fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
        (n > 0).then_some(n - 1)
    })
    .is_ok()
}

/// The bin of coordinate `x` on an axis starting at `min`, `scale` bins per unit, bins
/// `0..=top`; the float clamp maps NaN to 0 (`max` ignores a NaN operand).
#[inline(always)]
fn bin_of(x: f32, min: f32, scale: f32, top: f32) -> usize {
    let f = ((x - min) * scale).max(0.0).min(top);
    // SAFETY: `f` is finite and in `0..=top` (NaN became 0 above), so it fits a u32; the
    // saturating `as` conversion cost five more instructions per bin.
    unsafe { f.to_int_unchecked::<u32>() as usize }
}

/// [`bin_refs`] over every `step`-th reference, on the axes `axes` only: the sampled
/// binning of large nodes (see [`KdSettings::bin_sample`]). Scalar: it reads a few
/// hundred references a node, so the dense passes' SIMD was not written for it.
#[allow(clippy::too_many_arguments)]
fn bin_strided(
    refs: &[Ref],
    step: usize,
    axes: std::ops::Range<usize>,
    min: Vec3,
    scale: Vec3,
    bins: usize,
    start: &mut [u32],
    end: &mut [u32],
) {
    let top = (bins - 1) as f32;
    let (start, start2) = start.split_at_mut(3 * bins);
    let (end, end2) = end.split_at_mut(3 * bins);
    let mut count = |r: &Ref, copy: bool| {
        let (s, e) = if copy {
            (&mut *start2, &mut *end2)
        } else {
            (&mut *start, &mut *end)
        };
        for a in axes.clone() {
            s[a * bins + bin_of(r.lo[a], min[a], scale[a], top)] += 1;
            e[a * bins + bin_of(r.hi[a], min[a], scale[a], top)] += 1;
        }
    };
    // Alternate references count into the two copies, as in `bin_refs`.
    for (k, r) in refs.iter().step_by(step).enumerate() {
        count(r, k & 1 == 1);
    }
    for i in 0..3 * bins {
        start[i] += start2[i];
        end[i] += end2[i];
    }
}

/// [`bin_refs`] for one axis: its counters go where `bin_refs` puts that axis'.
fn bin_refs_on_axis(
    refs: &[Ref],
    axis: usize,
    min: f32,
    scale: f32,
    bins: usize,
    start: &mut [u32],
    end: &mut [u32],
) {
    let top = (bins - 1) as f32;
    let (start, start2) = start[axis * bins..].split_at_mut(3 * bins);
    let (end, end2) = end[axis * bins..].split_at_mut(3 * bins);
    assert!(start.len() >= bins && end.len() >= bins && start2.len() >= bins);
    assert!(end2.len() >= bins);
    let bin = |x: f32| bin_of(x, min, scale, top);
    // Two copies of the counters, as in `bin_refs`. SAFETY: `bin_of` returns at most
    // `top = bins - 1`, and each of the four tables holds at least `bins` counters
    // (asserted above). The bounds checks and the saturating float conversion (see
    // `bin_of`) were about half the loop's instructions.
    let mut pairs = refs.chunks_exact(2);
    unsafe {
        for p in &mut pairs {
            *start.get_unchecked_mut(bin(p[0].lo[axis])) += 1;
            *end.get_unchecked_mut(bin(p[0].hi[axis])) += 1;
            *start2.get_unchecked_mut(bin(p[1].lo[axis])) += 1;
            *end2.get_unchecked_mut(bin(p[1].hi[axis])) += 1;
        }
    }
    for r in pairs.remainder() {
        start[bin(r.lo[axis])] += 1;
        end[bin(r.hi[axis])] += 1;
    }
    for i in 0..bins {
        start[i] += start2[i];
        end[i] += end2[i];
    }
}

/// Counts, per axis, the references whose lower bound falls in each bin (`start`) and
/// those whose upper bound does (`end`), into the first `3 * bins` counters of each
/// table; each table holds `6 * bins` counters, the second half zero on entry and used as
/// scratch.
fn bin_refs(refs: &[Ref], min: Vec3, scale: Vec3, bins: usize, start: &mut [u32], end: &mut [u32]) {
    assert!(start.len() >= 6 * bins && end.len() >= 6 * bins);
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is part of x86_64. The loads read the 16 bytes of `lo` + `tri` and
        // of `hi` + `_pad` inside one 32-byte `Ref`. Indices are clamped into 0..bins in
        // float (NaN becomes 0: `max_ps` returns its second operand), then offset by the
        // axis' table and copy, so every write is inside the 6 * bins counters asserted above.
        unsafe {
            let minv = _mm_setr_ps(min.x, min.y, min.z, 0.0);
            let sc = _mm_setr_ps(scale.x, scale.y, scale.z, 0.0);
            let zero = _mm_setzero_ps();
            let top = _mm_set1_ps((bins - 1) as f32);
            // Neighbouring references mostly fall in the same bins, and increments of one
            // counter in a row wait on each other through memory; every other reference
            // counts into the second half of the tables, folded in at the end.
            let copy = 3 * bins as i32;
            let bases = [
                _mm_setr_epi32(0, bins as i32, 2 * bins as i32, 0),
                _mm_setr_epi32(copy, copy + bins as i32, copy + 2 * bins as i32, 0),
            ];
            let (sp, ep) = (start.as_mut_ptr(), end.as_mut_ptr());
            for (k, r) in refs.iter().enumerate() {
                let base = bases[k & 1];
                let p = r as *const Ref as *const f32;
                let lo = _mm_loadu_ps(p);
                let hi = _mm_loadu_ps(p.add(4));
                let f0 = _mm_min_ps(_mm_max_ps(_mm_mul_ps(_mm_sub_ps(lo, minv), sc), zero), top);
                let f1 = _mm_min_ps(_mm_max_ps(_mm_mul_ps(_mm_sub_ps(hi, minv), sc), zero), top);
                let i0 = _mm_add_epi32(_mm_cvttps_epi32(f0), base);
                let i1 = _mm_add_epi32(_mm_cvttps_epi32(f1), base);
                let mut a = [0i32; 4];
                let mut b = [0i32; 4];
                _mm_storeu_si128(a.as_mut_ptr() as *mut __m128i, i0);
                _mm_storeu_si128(b.as_mut_ptr() as *mut __m128i, i1);
                *sp.add(a[0] as usize) += 1;
                *sp.add(a[1] as usize) += 1;
                *sp.add(a[2] as usize) += 1;
                *ep.add(b[0] as usize) += 1;
                *ep.add(b[1] as usize) += 1;
                *ep.add(b[2] as usize) += 1;
            }
        }
        let n = 3 * bins;
        for i in 0..n {
            start[i] += start[n + i];
            end[i] += end[n + i];
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let top = (bins - 1) as f32;
        for r in refs {
            for a in 0..3 {
                let i0 = bin_of(r.lo[a], min[a], scale[a], top);
                let i1 = bin_of(r.hi[a], min[a], scale[a], top);
                start[a * bins + i0] += 1;
                end[a * bins + i1] += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seeded uniform numbers in `0..1` (a linear congruential generator).
    fn uniform(mut seed: u32) -> impl FnMut() -> f32 {
        move || {
            seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
            (seed >> 8) as f32 / (1u32 << 24) as f32
        }
    }

    /// A grid of `n x n` quads, each as two triangles, lifted by `lift` along a wave.
    fn wavy_grid(n: u32, lift: f32) -> Mesh {
        let mut pos = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f32 / n as f32, j as f32 / n as f32);
                pos.push(Vec3::new(x, y, lift * (9.0 * x).sin() * (7.0 * y).cos()));
            }
        }
        let mut idx = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let a = j * (n + 1) + i;
                idx.push([a, a + 1, a + n + 1]);
                idx.push([a + 1, a + n + 2, a + n + 1]);
            }
        }
        Mesh::try_new(pos, idx, None, None, vec![]).expect("valid grid")
    }

    #[test]
    fn buffers_kept_from_an_earlier_build_do_not_change_the_next_tree() {
        let (big, small) = (wavy_grid(120, 0.3), wavy_grid(40, 0.1));
        for s in [KdSettings::REBUILD, KdSettings::BALANCED] {
            // A thread of its own has no kept buffers: the reference tree.
            let fresh = std::thread::scope(|sc| {
                sc.spawn(|| KdTree::build_with(&small, &s))
                    .join()
                    .expect("build thread")
            });
            KdTree::build_with(&big, &s);
            let reused = KdTree::build_with(&small, &s);
            assert_eq!(reused.nodes(), fresh.nodes());
            assert_eq!(reused.leaf_tris, fresh.leaf_tris);
            reused.validate(&small).expect("valid tree");
        }
    }

    /// Walks two trees side by side from their roots and checks they are the same node
    /// for node (splits, axes, leaf ranges), whatever their indices.
    fn same_tree(a: &KdTree, b: &KdTree) {
        let mut todo = vec![(0usize, 0usize)];
        let mut visited = 0;
        while let Some((i, j)) = todo.pop() {
            let (m, n) = (a.nodes()[i], b.nodes()[j]);
            visited += 1;
            assert_eq!(m.is_leaf(), n.is_leaf(), "nodes {i} and {j}");
            if m.is_leaf() {
                assert_eq!(
                    (m.leaf_offset(), m.leaf_count()),
                    (n.leaf_offset(), n.leaf_count())
                );
            } else {
                assert_eq!(
                    (m.axis(), m.split().to_bits()),
                    (n.axis(), n.split().to_bits())
                );
                todo.push((m.first_child(), n.first_child()));
                todo.push((m.first_child() + 1, n.first_child() + 1));
            }
        }
        assert_eq!(visited, a.stats().nodes);
    }

    #[test]
    fn treelets_renumber_the_depth_first_tree() {
        let grid = wavy_grid(120, 0.3);
        let depth_first = KdSettings {
            treelet_min_nodes: usize::MAX,
            ..KdSettings::BALANCED
        };
        let treelet = KdSettings {
            treelet_min_nodes: 0,
            ..KdSettings::BALANCED
        };
        let a = KdTree::build_with(&grid, &depth_first);
        let b = KdTree::build_with(&grid, &treelet);
        let c = KdTree::build_parallel(&grid, &treelet, 2);
        for t in [&a, &b, &c] {
            t.validate(&grid).expect("valid tree");
        }
        assert!(a.stats().nodes > 1000, "{} nodes", a.stats().nodes);
        assert_ne!(a.nodes(), b.nodes(), "treelets left the order as it was");
        same_tree(&a, &b);
        same_tree(&a, &c);
        // The first block holds the root's children and the pairs below them, breadth
        // first: its second pair is the first child's children.
        let (first, n) = (b.nodes()[0].first_child(), b.nodes());
        assert_eq!(first, 2);
        if !n[2].is_leaf() {
            assert_eq!(n[2].first_child(), 4);
        }
        // Triangles are found as before: the same leaves under every cell.
        let (mut la, mut lb) = (Vec::new(), Vec::new());
        a.for_each_leaf(|n, b, _| la.push((n.leaf_offset(), n.leaf_count(), b.min, b.max)));
        b.for_each_leaf(|n, b, _| lb.push((n.leaf_offset(), n.leaf_count(), b.min, b.max)));
        assert_eq!(la, lb);
    }

    #[test]
    fn a_parallel_build_makes_the_one_thread_tree() {
        // 2 x 150^2 = 45k triangles: several nodes with both sides past the threshold, and
        // enough to prepare the records in slices, whose dropped triangles leave gaps.
        let grid = wavy_grid(150, 0.3);
        let mut soup: Vec<[Vec3; 3]> = (0..grid.triangle_count())
            .map(|i| grid.triangle(i))
            .collect();
        for (i, t) in soup.iter_mut().enumerate() {
            if i % 97 == 0 {
                t[2] = t[0];
            } else if i % 101 == 0 {
                t[1].y = f32::NAN;
            }
        }
        let grid = Mesh::from_soup(&soup);
        assert!(grid.triangle_count() >= PARALLEL_PREPARE_MIN);
        for s in [KdSettings::REBUILD, KdSettings::FAST, KdSettings::QUALITY] {
            let one = KdTree::build_with(&grid, &s);
            assert_eq!(one.stats().parallel_subtrees, 0);
            for threads in [2, 3, 8] {
                let par = KdTree::build_parallel(&grid, &s, threads);
                assert!(
                    par.stats().parallel_subtrees > 0,
                    "{threads} threads: no subtree left this thread, nothing was compared"
                );
                assert_eq!(par.nodes(), one.nodes(), "{threads} threads");
                assert_eq!(par.leaf_tris, one.leaf_tris, "{threads} threads");
                assert_eq!(par.tris, one.tris);
                assert_eq!(par.bounds(), one.bounds());
                let (a, b) = (one.stats(), par.stats());
                assert!(a.dropped_triangles > 0 && a.non_finite_triangles > 0);
                assert_eq!(
                    (
                        a.dropped_triangles,
                        a.non_finite_triangles,
                        a.leaves,
                        a.empty_leaves,
                        a.max_depth,
                        a.refs_per_triangle,
                        a.bytes
                    ),
                    (
                        b.dropped_triangles,
                        b.non_finite_triangles,
                        b.leaves,
                        b.empty_leaves,
                        b.max_depth,
                        b.refs_per_triangle,
                        b.bytes
                    )
                );
                // Summed in another order: equal up to rounding.
                assert!((a.sah_cost - b.sah_cost).abs() <= 1e-5 * a.sah_cost);
                par.validate(&grid).expect("valid tree");
            }
        }
        // Subtree threads reuse the buffers earlier builds' subtree threads left, larger and
        // holding stale references: the tree of a smaller mesh must not change.
        let small = wavy_grid(100, 0.2);
        let (one, par) = (
            KdTree::build_with(&small, &KdSettings::REBUILD),
            KdTree::build_parallel(&small, &KdSettings::REBUILD, 2),
        );
        assert!(par.stats().parallel_subtrees > 0);
        assert_eq!(par.nodes(), one.nodes());
        assert_eq!(par.leaf_tris, one.leaf_tris);
        // No thread to spare, and fewer than one: the one-thread build.
        for threads in [0, 1] {
            let t = KdTree::build_parallel(&grid, &KdSettings::REBUILD, threads);
            assert_eq!(t.stats().parallel_subtrees, 0);
        }
    }

    /// Small scattered triangles, some long thin ones, and a planar cluster.
    fn scattered(seed: u32) -> Mesh {
        let mut f = uniform(seed);
        let mut pos = Vec::new();
        let mut idx = Vec::new();
        for i in 0..3000u32 {
            let c = Vec3::new(f(), f(), f()) * 10.0;
            let s = if i % 10 == 0 { 4.0 } else { 0.2 };
            let mut p = [
                c,
                c + Vec3::new(f(), f(), f()) * s,
                c + Vec3::new(f(), f(), f()) * s,
            ];
            if i % 7 == 0 {
                p.iter_mut().for_each(|q| q.z = 5.0);
            }
            pos.extend(p);
            idx.push([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        Mesh::try_new(pos, idx, None, None, vec![]).expect("valid mesh")
    }

    #[test]
    fn the_cost_summed_during_the_build_is_the_cost_of_the_finished_tree() {
        let mesh = scattered(7);
        for s in [
            KdSettings::BALANCED,
            KdSettings::FAST,
            KdSettings::REBUILD,
            KdSettings::QUALITY,
        ] {
            let t = KdTree::build_with(&mesh, &s);
            let (summed, walked) = (t.stats().sah_cost, t.compute_sah());
            assert!(summed > 0.0 && t.stats().leaves > 100);
            assert!(
                (summed - walked).abs() <= 1e-5 * walked,
                "{s:?}: {summed} against {walked}"
            );
        }
        let empty = KdTree::build(&Mesh::default());
        assert_eq!(empty.stats().sah_cost, empty.compute_sah());
    }

    /// The plain SAH cost (times the root's area) of the subtree at node `i` with box `b`,
    /// and the triangles its leaves hold; every inner node holding at most `small` of them
    /// pushes its cost and the cost of one leaf of them onto `out`.
    fn subtree_costs(
        t: &KdTree,
        i: usize,
        b: Aabb,
        small: usize,
        out: &mut Vec<(f64, f64)>,
    ) -> (f64, std::collections::BTreeSet<u32>) {
        let unit = area_unit(t.bounds.diagonal());
        let (n, area) = (t.nodes[i], b.scaled_surface_area(unit) as f64);
        let s = &t.settings;
        if n.is_leaf() {
            let ids = &t.leaf_tris[n.leaf_offset()..n.leaf_offset() + n.leaf_count()];
            return (
                area * s.intersection_cost as f64 * ids.len() as f64,
                ids.iter().copied().collect(),
            );
        }
        let (lb, rb) = split_box(&b, n.axis(), n.split());
        let (lc, mut ids) = subtree_costs(t, n.first_child(), lb, small, out);
        let (rc, right) = subtree_costs(t, n.first_child() + 1, rb, small, out);
        ids.extend(right);
        let cost = area * s.traversal_cost as f64 + lc + rc;
        if ids.len() <= small {
            out.push((cost, area * s.intersection_cost as f64 * ids.len() as f64));
        }
        (cost, ids)
    }

    #[test]
    fn no_small_subtree_left_costs_as_much_as_one_leaf_of_its_triangles() {
        let mesh = scattered(11);
        let small = KdSettings::BALANCED.collapse_below as usize;
        let kept = KdTree::build_with(
            &mesh,
            &KdSettings {
                collapse_below: 0,
                ..KdSettings::BALANCED
            },
        );
        let collapsed = KdTree::build(&mesh);
        collapsed.validate(&mesh).expect("a valid tree");
        let mut costs = Vec::new();
        subtree_costs(&kept, 0, kept.bounds, small, &mut costs);
        let dear = costs.iter().filter(|(sub, leaf)| sub >= leaf).count();
        // The check below can fail: the greedy build leaves such subtrees.
        assert!(dear > 10, "{dear} of {} small subtrees", costs.len());
        costs.clear();
        subtree_costs(&collapsed, 0, collapsed.bounds, small, &mut costs);
        assert!(costs.len() > 100);
        for (sub, leaf) in &costs {
            assert!(
                sub < leaf,
                "a subtree costing {sub} against a leaf's {leaf}"
            );
        }
        assert!(collapsed.stats().sah_cost < kept.stats().sah_cost);
        assert!(collapsed.stats().nodes < kept.stats().nodes);
    }

    /// A builder over `mesh` for calling its split searches directly.
    fn builder_for<'a>(s: &'a KdSettings, mesh: &'a Mesh, scale: f32) -> Builder<'a> {
        Builder::start(s, mesh, 30, scale, vec![], WorkBuffers::default(), None)
    }

    #[test]
    fn a_corner_on_the_node_face_gives_a_cut_thick_enough_to_take() {
        let mesh = wavy_grid(2, 0.0);
        let mut u = uniform(7);
        for scale in [0.01f32, 1.0, 5.0, 300.0] {
            let bld = builder_for(&KdSettings::QUALITY, &mesh, scale);
            for _ in 0..2000 {
                // Faces at coordinates up to 100 times the scale, either sign.
                let lo = (u() * 2.0 - 1.0) * scale * 10f32.powi((u() * 4.0) as i32 - 1);
                let b = Aabb {
                    min: Vec3::splat(lo),
                    max: Vec3::splat(lo + scale),
                };
                let up = bld.clear_of(b.min.x, 1.0);
                let down = bld.clear_of(b.max.x, -1.0);
                assert!(bld.thick_enough(&b, 0, up), "{lo} + {scale}: {up}");
                assert!(bld.thick_enough(&b, 0, down), "{lo} + {scale}: {down}");
            }
        }
    }

    #[test]
    fn exact_sweeps_cut_off_triangles_lying_in_the_node_face() {
        // References lying flat in the node's bottom face, and four in its upper half: the
        // cheapest cut sets the flat ones apart just above the face (SAH about 11.3, where
        // cutting at the upper ones costs 15.3). Binning finds a cut like it a bin up;
        // both exact searches must find it too, wherever the face lies.
        let mesh = wavy_grid(2, 0.0);
        let s = KdSettings::QUALITY;
        let mut u = uniform(11);
        for _ in 0..500 {
            let z0 = (u() * 2.0 - 1.0) * 100.0;
            let b = Aabb {
                min: Vec3::new(0.0, 0.0, z0),
                max: Vec3::new(1.0, 1.0, z0 + 1.0),
            };
            let flat = |i: u32| Ref {
                lo: [(i % 4) as f32 / 4.0, (i / 4) as f32 / 4.0, z0],
                tri: i,
                hi: [(i % 4) as f32 / 4.0 + 0.25, (i / 4) as f32 / 4.0 + 0.25, z0],
                _pad: 0,
            };
            let upper = |i: u32| Ref {
                lo: [0.5 * (i % 2) as f32, 0.5 * (i / 2) as f32, z0 + 0.5],
                tri: 16 + i,
                hi: [
                    0.5 * (i % 2) as f32 + 0.5,
                    0.5 * (i / 2) as f32 + 0.5,
                    z0 + 1.0,
                ],
                _pad: 0,
            };
            let mut bld = builder_for(&s, &mesh, 105.0);
            let many: Vec<Ref> = (0..16).map(flat).chain((0..4).map(upper)).collect();
            let few: Vec<Ref> = (0..8).map(flat).chain((0..4).map(upper)).collect();
            let found = [
                (
                    "exact",
                    bld.exact_split(&many, &b),
                    bld.binned_split(&many, &b),
                ),
                (
                    "small",
                    bld.small_split(&few, &b),
                    bld.binned_split(&few, &b),
                ),
            ];
            for (search, cut, binned) in found {
                let (cut, binned) = (cut.expect("a cut"), binned.expect("a cut"));
                assert!(
                    cut.cost <= binned.cost,
                    "{search} at {z0}: {cut:?} against {binned:?}"
                );
            }
        }
    }

    /// Rounding to a grid of `1 / coarse` in even rounds, so that many events share a
    /// position, and of `1 / 4096` in odd ones.
    fn on_grid(round: usize, coarse: f32) -> impl Fn(f32) -> f32 {
        let grid = if round.is_multiple_of(2) {
            coarse
        } else {
            4096.0
        };
        move |x| (x * grid).round() / grid
    }

    /// `n` references, each with the bounds `bounds(axis)` gives on each axis.
    fn refs_from(n: usize, mut bounds: impl FnMut(usize) -> (f32, f32)) -> Vec<Ref> {
        (0..n as u32)
            .map(|tri| {
                let (mut lo, mut hi) = ([0.0f32; 3], [0.0f32; 3]);
                for a in 0..3 {
                    (lo[a], hi[a]) = bounds(a);
                }
                Ref {
                    lo,
                    tri,
                    hi,
                    _pad: 0,
                }
            })
            .collect()
    }

    /// Every split event across `axis` that leaves both cells thick enough, with its cost
    /// counted directly: left, the references whose moved bounds start below it; right,
    /// those ending above it.
    fn counted_events(bld: &Builder, b: &Aabb, axis: usize, refs: &[Ref]) -> Vec<(f32, f32)> {
        let inv_sa = 1.0 / b.scaled_surface_area(bld.unit);
        let sah = AxisCost::new(bld.s, b, axis, inv_sa, bld.unit);
        let moved: Vec<(f32, f32)> = refs.iter().map(|r| bld.moved_bounds(r, axis)).collect();
        let events = moved.iter().flat_map(|&(l, h)| [l, h]);
        events
            .filter(|&p| bld.thick_enough(b, axis, p))
            .map(|p| {
                let nl = moved.iter().filter(|m| m.0 < p).count();
                let nr = moved.iter().filter(|m| m.1 > p).count();
                (p, sah.at(p, nl as f32, nr as f32))
            })
            .collect()
    }

    #[test]
    fn the_exact_sweep_finds_the_cheapest_cut_over_every_event() {
        // Against a count of every candidate directly: on each axis, each reference's
        // moved bounds; left, the references starting below the cut; right, those ending
        // above it. Coordinates on a coarse grid make many events share a position.
        let mesh = wavy_grid(2, 0.0);
        let s = KdSettings::QUALITY;
        let mut u = uniform(5);
        let mut bld = builder_for(&s, &mesh, 8.0);
        for round in 0..300 {
            let n = 13 + (u() * 280.0) as usize;
            let snap = on_grid(round, 8.0);
            let b = Aabb {
                min: Vec3::splat(-4.0),
                max: Vec3::splat(4.0),
            };
            let refs = refs_from(n, |_| {
                let (x, y) = (snap(u() * 8.0 - 4.0), snap(u() * 8.0 - 4.0));
                (x.min(y), x.max(y))
            });
            let cut = bld.exact_split(&refs, &b).expect("a cut");
            let mut cheapest = f32::INFINITY;
            for a in 0..3 {
                for (p, c) in counted_events(&bld, &b, a, &refs) {
                    cheapest = cheapest.min(c);
                    if a == cut.axis && p == cut.pos {
                        assert_eq!(c, cut.cost, "round {round}: the cut's own cost");
                    }
                }
            }
            assert_eq!(cut.cost, cheapest, "round {round}, {n} references");
        }
    }

    #[test]
    fn a_refined_cut_is_the_cheapest_event_within_a_bin_of_the_binned_cut() {
        // Against a direct count of every event within one bin of the binned cut on its
        // axis, as in the exact sweep's test; the refined cut is also never costlier than
        // the binned one.
        let mesh = wavy_grid(2, 0.0);
        let s = KdSettings::BALANCED;
        let mut u = uniform(9);
        let mut bld = builder_for(&s, &mesh, 8.0);
        for round in 0..300 {
            let b = Aabb {
                min: Vec3::new(-4.0, -2.0, -1.0),
                max: Vec3::new(4.0, 2.0, 1.0),
            };
            let snap = on_grid(round, 16.0);
            // Small references, so that the cut has events near it.
            let refs = refs_from(13 + (u() * 600.0) as usize, |a| {
                let (m, e) = (b.min[a], b.max[a] - b.min[a]);
                let x = snap(m + u() * e);
                let y = snap((x + (u() - 0.5) * e * 0.1).clamp(m, m + e));
                (x.min(y), x.max(y))
            });
            let n = refs.len();
            let binned = bld.binned_split(&refs, &b).expect("a binned cut");
            let refined = bld.refine_split(&refs, &b, binned);
            assert!(refined.cost <= binned.cost, "round {round}");
            let a = binned.axis;
            assert_eq!(refined.axis, a, "round {round}: the binned cut's axis");
            let half = (b.max[a] - b.min[a]) / s.bins as f32;
            let window = binned.pos - half..=binned.pos + half;
            let mut cheapest = binned.cost;
            for (p, c) in counted_events(&bld, &b, a, &refs) {
                if !window.contains(&p) {
                    continue;
                }
                cheapest = cheapest.min(c);
                if p == refined.pos {
                    assert_eq!(c, refined.cost, "round {round}: the cut's own cost");
                }
            }
            assert_eq!(refined.cost, cheapest, "round {round}, {n} references");
        }
    }

    #[test]
    fn one_axis_binning_counts_what_three_axis_binning_counts_on_that_axis() {
        let mut u = uniform(1);
        let mut f = || u() * 3.0 - 1.0;
        // Bounds inside, outside and on the edges of the node, and NaN.
        let mut refs: Vec<Ref> = (0..101)
            .map(|i| {
                let (a, b) = ([f(), f(), f()], [f(), f(), f()]);
                let lo = [a[0].min(b[0]), a[1].min(b[1]), a[2].min(b[2])];
                let hi = [a[0].max(b[0]), a[1].max(b[1]), a[2].max(b[2])];
                Ref {
                    lo,
                    tri: i,
                    hi,
                    _pad: 0,
                }
            })
            .collect();
        refs[7].lo[1] = f32::NAN;
        refs[8].hi = [1.0; 3];
        refs[9].lo = [0.0; 3];
        let (min, max) = (Vec3::ZERO, Vec3::ONE);
        for bins in [2, 7, 16, 32] {
            let scale = Vec3::splat(bins as f32) / (max - min);
            let mut start = vec![0; 6 * bins];
            let mut end = vec![0; 6 * bins];
            bin_refs(&refs, min, scale, bins, &mut start, &mut end);
            for axis in 0..3 {
                let mut s1 = vec![0; 6 * bins];
                let mut e1 = vec![0; 6 * bins];
                bin_refs_on_axis(&refs, axis, min[axis], scale[axis], bins, &mut s1, &mut e1);
                let at = axis * bins..(axis + 1) * bins;
                assert_eq!(
                    s1[at.clone()],
                    start[at.clone()],
                    "start, {bins} bins, axis {axis}"
                );
                assert_eq!(
                    e1[at.clone()],
                    end[at.clone()],
                    "end, {bins} bins, axis {axis}"
                );
                // Every reference counted once, the NaN one included.
                assert_eq!(s1[at].iter().sum::<u32>(), refs.len() as u32);
            }
            // The strided sample counts exactly what dense binning counts over the sampled
            // references, on all three axes and on one.
            for step in [1, 2, 3, 10] {
                let sampled: Vec<Ref> = refs.iter().step_by(step).copied().collect();
                let mut s3 = vec![0; 6 * bins];
                let mut e3 = vec![0; 6 * bins];
                bin_refs(&sampled, min, scale, bins, &mut s3, &mut e3);
                let mut s2 = vec![0; 6 * bins];
                let mut e2 = vec![0; 6 * bins];
                bin_strided(&refs, step, 0..3, min, scale, bins, &mut s2, &mut e2);
                assert_eq!(s2[..3 * bins], s3[..3 * bins], "start, step {step}");
                assert_eq!(e2[..3 * bins], e3[..3 * bins], "end, step {step}");
                for axis in 0..3 {
                    let mut s1 = vec![0; 6 * bins];
                    let mut e1 = vec![0; 6 * bins];
                    let axes = axis..axis + 1;
                    bin_strided(&refs, step, axes, min, scale, bins, &mut s1, &mut e1);
                    let at = axis * bins..(axis + 1) * bins;
                    assert_eq!(s1[at.clone()], s3[at.clone()], "start, step {step}");
                    assert_eq!(e1[at.clone()], e3[at], "end, step {step}");
                }
            }
        }
    }

    #[test]
    fn sampled_binning_builds_a_tree_as_good_from_a_fraction_of_the_reads() {
        // 20k triangles: the top nodes hold thousands of references.
        let mesh = wavy_grid(100, 0.3);
        let dense = KdTree::build_with(
            &mesh,
            &KdSettings {
                bin_sample: 0,
                ..KdSettings::REBUILD
            },
        );
        let sampled = KdTree::build_with(
            &mesh,
            &KdSettings {
                bin_sample: 64,
                ..KdSettings::REBUILD
            },
        );
        // The setting takes effect (the trees differ) without costing the tree its quality.
        assert_ne!(dense.nodes(), sampled.nodes());
        let (d, s) = (dense.stats().sah_cost, sampled.stats().sah_cost);
        assert!(s < 1.05 * d, "sampled SAH {s} against dense {d}");
    }

    #[test]
    fn presets_are_found_by_name_and_only_by_name() {
        assert_eq!(KdSettings::preset("fast"), Some(KdSettings::FAST));
        assert_eq!(KdSettings::preset("balanced"), Some(KdSettings::BALANCED));
        assert_eq!(KdSettings::preset("quality"), Some(KdSettings::QUALITY));
        assert_eq!(KdSettings::preset("rebuild"), Some(KdSettings::REBUILD));
        for name in ["", "Quality", "best", "fast "] {
            assert_eq!(KdSettings::preset(name), None, "{name:?}");
        }
    }
}

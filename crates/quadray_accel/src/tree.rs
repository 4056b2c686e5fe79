//! The flat kd-tree: nodes, leaf lists, statistics and validation.

use crate::{Aabb, KdSettings, Mesh, WaldTriangle};

/// Deepest tree the kernels' fixed traversal stacks can hold.
pub const MAX_TREE_DEPTH: u32 = 60;

/// One kd-tree node, 8 bytes (as pbrt's and the seed's).
///
/// Inner node: `a` is the split position's bits; `b = (first_child << 2) | axis`, and the two
/// children sit side by side at `first_child` (below the split) and `first_child + 1`.
/// Leaf: `a` is the offset of its triangle ids in [`KdTree::leaf_triangles`];
/// `b = (count << 2) | 3`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(C)]
pub struct KdNode {
    a: u32,
    b: u32,
}

const _: () = assert!(std::mem::size_of::<KdNode>() == 8);

impl KdNode {
    pub(crate) fn inner(axis: usize, split: f32, first_child: u32) -> Self {
        debug_assert!(axis < 3 && first_child < (1 << 30));
        KdNode {
            a: split.to_bits(),
            b: (first_child << 2) | axis as u32,
        }
    }
    pub(crate) fn leaf(offset: u32, count: u32) -> Self {
        debug_assert!(count < (1 << 30));
        KdNode {
            a: offset,
            b: (count << 2) | 3,
        }
    }
    /// This node with its child index moved up by `nodes` (an inner node) or its id-list
    /// offset by `leaf_ids` (a leaf): where it lands when its subtree's arrays are
    /// appended to a larger tree's.
    pub(crate) fn moved(&self, nodes: usize, leaf_ids: usize) -> Self {
        if self.is_leaf() {
            KdNode::leaf(
                (self.leaf_offset() + leaf_ids) as u32,
                self.leaf_count() as u32,
            )
        } else {
            KdNode::inner(
                self.axis(),
                self.split(),
                (self.first_child() + nodes) as u32,
            )
        }
    }
    /// True for a leaf.
    #[inline(always)]
    pub fn is_leaf(&self) -> bool {
        self.b & 3 == 3
    }
    /// Split axis of an inner node (0 = x, 1 = y, 2 = z).
    #[inline(always)]
    pub fn axis(&self) -> usize {
        (self.b & 3) as usize
    }
    /// Split position of an inner node.
    #[inline(always)]
    pub fn split(&self) -> f32 {
        f32::from_bits(self.a)
    }
    /// Index of the child below the split; the other child is the next node.
    #[inline(always)]
    pub fn first_child(&self) -> usize {
        (self.b >> 2) as usize
    }
    /// Offset of a leaf's triangle ids.
    #[inline(always)]
    pub fn leaf_offset(&self) -> usize {
        self.a as usize
    }
    /// Number of triangles in a leaf.
    #[inline(always)]
    pub fn leaf_count(&self) -> usize {
        (self.b >> 2) as usize
    }
}

/// Figures from one build.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BuildStats {
    /// Triangles in the mesh.
    pub triangles: usize,
    /// Triangles dropped: zero area or a non-finite corner (never traversed).
    pub dropped_triangles: usize,
    /// Of those, triangles with a NaN or infinite corner.
    pub non_finite_triangles: usize,
    /// All nodes, inner and leaf.
    pub nodes: usize,
    /// Leaves, empty ones included.
    pub leaves: usize,
    /// Empty leaves.
    pub empty_leaves: usize,
    /// Deepest leaf (root = 0).
    pub max_depth: u32,
    /// Leaf references over kept triangles.
    pub refs_per_triangle: f32,
    /// Expected cost of a random ray by the SAH, in units of the traversal and intersection
    /// costs of the settings.
    pub sah_cost: f32,
    /// Bytes of nodes, leaf lists and triangle records.
    pub bytes: usize,
    /// Wall time of the build, in milliseconds.
    pub build_ms: f64,
    /// Subtrees built on a thread of their own ([`KdTree::build_parallel`]; 0 on one).
    pub parallel_subtrees: usize,
}

/// A broken tree invariant found by [`KdTree::validate`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ValidateError(pub String);

impl std::fmt::Display for ValidateError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "invalid kd-tree: {}", self.0)
    }
}
impl std::error::Error for ValidateError {}

/// A kd-tree over one mesh, flattened for traversal.
///
/// Node 0 is the root. Triangle ids in the leaves are the mesh's triangle indices, and
/// [`KdTree::triangles`] holds the Wald record of every mesh triangle at its own index.
#[derive(Clone, Debug)]
pub struct KdTree {
    pub(crate) nodes: Vec<KdNode>,
    pub(crate) leaf_tris: Vec<u32>,
    pub(crate) tris: Vec<WaldTriangle>,
    /// Corners per triangle, kept only for the watertight test.
    pub(crate) verts: Vec<[glam::Vec3; 3]>,
    pub(crate) bounds: Aabb,
    pub(crate) clip_bounds: Aabb,
    pub(crate) settings: KdSettings,
    pub(crate) stats: BuildStats,
}

impl KdTree {
    /// The flat nodes; node 0 is the root.
    pub fn nodes(&self) -> &[KdNode] {
        &self.nodes
    }
    /// The triangle ids the leaves point into.
    pub fn leaf_triangles(&self) -> &[u32] {
        &self.leaf_tris
    }
    /// Wald records, one per mesh triangle.
    pub fn triangles(&self) -> &[WaldTriangle] {
        &self.tris
    }
    /// Corners of every mesh triangle when built with `watertight`, else empty.
    pub fn corners(&self) -> &[[glam::Vec3; 3]] {
        &self.verts
    }
    /// True when the kernels use the watertight test on this tree.
    pub fn watertight(&self) -> bool {
        !self.verts.is_empty()
    }
    /// Bounds of the kept triangles (empty for a tree with none).
    pub fn bounds(&self) -> Aabb {
        self.bounds
    }
    /// [`KdTree::bounds`] grown by a hair (`1e-6` of the size and coordinates): rays are
    /// clipped against this, so a ray lying exactly in a face of the box, whose reciprocal
    /// direction is the large finite stand-in for infinity, is not clipped away.
    pub fn clip_bounds(&self) -> Aabb {
        self.clip_bounds
    }
    /// Settings it was built with.
    pub fn settings(&self) -> &KdSettings {
        &self.settings
    }
    /// Build figures.
    pub fn stats(&self) -> &BuildStats {
        &self.stats
    }
    /// The SAH cost of the tree (see [`BuildStats::sah_cost`]).
    pub fn sah_cost(&self) -> f32 {
        self.stats.sah_cost
    }

    /// Leaves with their boxes and depths, in depth-first order.
    pub fn for_each_leaf(&self, mut f: impl FnMut(&KdNode, &Aabb, u32)) {
        if self.nodes.is_empty() {
            return;
        }
        let mut stack = vec![(0usize, self.bounds, 0u32)];
        while let Some((i, b, depth)) = stack.pop() {
            let n = &self.nodes[i];
            if n.is_leaf() {
                f(n, &b, depth);
            } else {
                let (l, r) = split_box(&b, n.axis(), n.split());
                stack.push((n.first_child() + 1, r, depth + 1));
                stack.push((n.first_child(), l, depth + 1));
            }
        }
    }

    /// The SAH cost by a walk over the finished tree; the builder sums the same as it goes.
    #[cfg(test)]
    pub(crate) fn compute_sah(&self) -> f32 {
        let unit = crate::builder::area_unit(self.bounds.diagonal());
        let root_sa = self.bounds.scaled_surface_area(unit);
        if self.nodes.is_empty() || root_sa <= 0.0 {
            return self.settings.intersection_cost * self.leaf_tris.len() as f32;
        }
        let mut cost = 0.0f64;
        let mut stack = vec![(0usize, self.bounds)];
        while let Some((i, b)) = stack.pop() {
            let n = &self.nodes[i];
            let p = (b.scaled_surface_area(unit) / root_sa) as f64;
            if n.is_leaf() {
                cost += p * self.settings.intersection_cost as f64 * n.leaf_count() as f64;
            } else {
                cost += p * self.settings.traversal_cost as f64;
                let (l, r) = split_box(&b, n.axis(), n.split());
                stack.push((n.first_child(), l));
                stack.push((n.first_child() + 1, r));
            }
        }
        cost as f32
    }

    /// Checks every invariant the kernels rely on: child and leaf ranges in bounds, splits
    /// inside their node's box, depth within [`MAX_TREE_DEPTH`] and the settings' maximum,
    /// only non-degenerate triangles referenced, each by a leaf its bounds touch, and every
    /// kept triangle reachable.
    ///
    /// # Errors
    /// [`ValidateError`] describing the first broken invariant.
    pub fn validate(&self, mesh: &Mesh) -> Result<(), ValidateError> {
        let err = |s: String| Err(ValidateError(s));
        if self.tris.len() != mesh.triangle_count() {
            return err(format!(
                "{} triangle records for {} triangles",
                self.tris.len(),
                mesh.triangle_count()
            ));
        }
        if self.nodes.is_empty() {
            return err("no root node".into());
        }
        let mut seen = vec![false; self.tris.len()];
        let mut visits = vec![0u8; self.nodes.len()];
        if let Some(pad) = visits.get_mut(1) {
            // Node 1 pads child pairs to even indices; nothing points at it.
            *pad = 1;
        }
        let max_depth = self
            .settings
            .depth_limit(mesh.triangle_count())
            .min(MAX_TREE_DEPTH);
        let mut stack = vec![(0usize, self.bounds, 0u32)];
        while let Some((i, b, depth)) = stack.pop() {
            if i >= self.nodes.len() {
                return err(format!("node index {i} past {} nodes", self.nodes.len()));
            }
            visits[i] += 1;
            if visits[i] > 1 {
                return err(format!("node {i} reached twice"));
            }
            if depth > max_depth {
                return err(format!(
                    "node {i} at depth {depth} beyond the limit {max_depth}"
                ));
            }
            let n = self.nodes[i];
            if n.is_leaf() {
                let (o, c) = (n.leaf_offset(), n.leaf_count());
                if o + c > self.leaf_tris.len() {
                    return err(format!(
                        "leaf {i} range {o}+{c} past {} ids",
                        self.leaf_tris.len()
                    ));
                }
                for &t in &self.leaf_tris[o..o + c] {
                    let t = t as usize;
                    if t >= self.tris.len() {
                        return err(format!(
                            "leaf {i} names triangle {t} of {}",
                            self.tris.len()
                        ));
                    }
                    if self.tris[t].is_degenerate() {
                        return err(format!("leaf {i} holds degenerate triangle {t}"));
                    }
                    let mut tb = Aabb::EMPTY;
                    for p in mesh.triangle(t) {
                        tb.grow(p);
                    }
                    // Tolerance: clipped boxes are compared in f32.
                    let slack = glam::Vec3::splat(1e-5 * (1.0 + self.bounds.diagonal()));
                    let grown = Aabb::new(b.min - slack, b.max + slack);
                    if !tb.overlaps(&grown) {
                        return err(format!(
                            "leaf {i} holds triangle {t} whose bounds miss the leaf"
                        ));
                    }
                    seen[t] = true;
                }
            } else {
                let (axis, s, c) = (n.axis(), n.split(), n.first_child());
                if !(s >= b.min[axis] && s <= b.max[axis]) {
                    return err(format!(
                        "node {i} splits axis {axis} at {s} outside [{}, {}]",
                        b.min[axis], b.max[axis]
                    ));
                }
                if c % 2 != 0 || c == 0 {
                    return err(format!(
                        "node {i} children at {c}, not an even index past the root"
                    ));
                }
                if c + 1 >= self.nodes.len() {
                    return err(format!(
                        "node {i} children {c} past {} nodes",
                        self.nodes.len()
                    ));
                }
                let (l, r) = split_box(&b, axis, s);
                stack.push((c, l, depth + 1));
                stack.push((c + 1, r, depth + 1));
            }
        }
        if let Some(i) = visits.iter().position(|&v| v == 0) {
            return err(format!("node {i} unreachable"));
        }
        for (t, rec) in self.tris.iter().enumerate() {
            if !rec.is_degenerate() && !seen[t] {
                return err(format!("triangle {t} is in no leaf"));
            }
        }
        Ok(())
    }
}

/// The boxes below and above a split plane.
/// `b` grown by `1e-6` of its diagonal plus `1e-6` of its coordinates' magnitude per axis.
pub fn padded(b: &Aabb) -> Aabb {
    if b.is_empty() {
        return *b;
    }
    let d = b.diagonal();
    let mag = b.min.abs().max(b.max.abs());
    let e = (glam::Vec3::splat(d) + mag) * 1e-6 + glam::Vec3::splat(f32::MIN_POSITIVE);
    Aabb::new(b.min - e, b.max + e)
}

pub(crate) fn split_box(b: &Aabb, axis: usize, pos: f32) -> (Aabb, Aabb) {
    let mut l = *b;
    let mut r = *b;
    l.max[axis] = pos;
    r.min[axis] = pos;
    (l, r)
}

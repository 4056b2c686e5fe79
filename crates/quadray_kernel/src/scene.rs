//! The two-level scene: kd-trees (one per mesh, shared) and instances placing them in the
//! world. Rays are taken into each instance's object space; `t` is unchanged by the affine
//! map because directions are not renormalized.

use std::sync::Arc;

use glam::{Affine3A, Mat3A};
use quadray_accel::{Aabb, KdTree, MeshError};

use crate::mono::{self, MonoRay};
use crate::{Hit, Ray};

/// Why a scene was refused.
#[derive(Clone, Debug, PartialEq)]
pub enum SceneError {
    /// An instance names a mesh that does not exist.
    MeshOutOfRange {
        /// Instance number.
        instance: usize,
        /// The bad mesh index.
        mesh: usize,
        /// Number of meshes.
        meshes: usize,
    },
    /// An instance's transform is not finite or not invertible.
    BadTransform {
        /// Instance number.
        instance: usize,
    },
    /// A mesh fails [`quadray_accel::Mesh::check`] (scene data edited after loading).
    BadMesh {
        /// Mesh number.
        mesh: usize,
        /// Why.
        error: MeshError,
    },
}

impl std::fmt::Display for SceneError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SceneError::MeshOutOfRange {
                instance,
                mesh,
                meshes,
            } => {
                write!(
                    f,
                    "instance {instance} uses mesh {mesh}, but there are {meshes} meshes"
                )
            }
            SceneError::BadTransform { instance } => {
                write!(
                    f,
                    "instance {instance} has a transform that is not finite or not invertible"
                )
            }
            SceneError::BadMesh { mesh, error } => write!(f, "mesh {mesh}: {error}"),
        }
    }
}
impl std::error::Error for SceneError {}

/// One placement of a mesh's tree in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Instance {
    /// Index of the mesh (its tree) in the scene.
    pub mesh: usize,
    /// Object to world.
    pub world_from_object: Affine3A,
}

impl Instance {
    /// The placement's inverse, when the kernels can place a mesh by it: the transform
    /// finite, its determinant finite and not zero, and the inverse finite. A scale of
    /// 1e20 (whose determinant overflows) or of 1e-39 on one axis (whose inverse does)
    /// gives `None`.
    pub fn object_from_world(&self) -> Option<Affine3A> {
        let w = self.world_from_object;
        let det = w.matrix3.determinant();
        if !(w.is_finite() && det != 0.0 && det.is_finite()) {
            return None;
        }
        let inv = w.inverse();
        inv.is_finite().then_some(inv)
    }
}

/// Column-major 3x4 matrix, applied in one fixed operation order by every kernel.
pub(crate) type Xform = [f32; 12];

#[inline(always)]
pub(crate) fn xform_point(m: &Xform, p: [f32; 3]) -> [f32; 3] {
    [
        ((m[0] * p[0] + m[3] * p[1]) + m[6] * p[2]) + m[9],
        ((m[1] * p[0] + m[4] * p[1]) + m[7] * p[2]) + m[10],
        ((m[2] * p[0] + m[5] * p[1]) + m[8] * p[2]) + m[11],
    ]
}
#[inline(always)]
pub(crate) fn xform_vector(m: &Xform, p: [f32; 3]) -> [f32; 3] {
    [
        (m[0] * p[0] + m[3] * p[1]) + m[6] * p[2],
        (m[1] * p[0] + m[4] * p[1]) + m[7] * p[2],
        (m[2] * p[0] + m[5] * p[1]) + m[8] * p[2],
    ]
}

fn to_xform(a: &Affine3A) -> Xform {
    let m = a.matrix3;
    let t = a.translation;
    [
        m.x_axis.x, m.x_axis.y, m.x_axis.z, m.y_axis.x, m.y_axis.y, m.y_axis.z, m.z_axis.x,
        m.z_axis.y, m.z_axis.z, t.x, t.y, t.z,
    ]
}

#[derive(Clone, Debug)]
pub(crate) struct InstanceData {
    pub mesh: u32,
    pub identity: bool,
    pub object_from_world: Xform,
    pub world_from_object: Affine3A,
    /// Inverse transpose of the linear part: takes object normals to world normals.
    pub normal_from_object: Mat3A,
    pub bounds: Aabb,
}

/// A node of the top-level BVH over instance boxes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TopNode {
    pub bounds: Aabb,
    /// Leaf: the first of its `count` instances in [`Scene::top_order`]. Inner: the left
    /// child's index; the right child follows it.
    pub first: u32,
    /// Instances in a leaf; 0 for an inner node.
    pub count: u32,
    /// Inner node: the axis its children were split on (the near child comes first for
    /// rays going up that axis).
    pub axis: u32,
}

/// Scenes of at most this many instances get a top level of one leaf: testing a few boxes
/// in a row costs less than walking nodes.
const FLAT_TOP_LEVEL: usize = 4;

/// Instances in one top-level leaf at most.
const TOP_LEAF: usize = 2;

/// Trees and their instances: what the kernels trace.
///
/// The top level is a BVH over the instances' world boxes (median splits of their centres
/// on the widest axis, O(n log n)), rebuilt with the scene, so moving instances costs a
/// rebuild of this small structure and never of a mesh's tree. Scenes of a few instances
/// get one leaf: their boxes are tested in a row.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    pub(crate) trees: Vec<Arc<KdTree>>,
    pub(crate) instances: Vec<InstanceData>,
    pub(crate) top: Vec<TopNode>,
    pub(crate) top_order: Vec<u32>,
    bounds: Aabb,
}

impl Scene {
    /// A scene of one tree at the world origin (its triangles are already in world space).
    pub fn from_tree(tree: Arc<KdTree>) -> Scene {
        Scene::new(
            vec![tree],
            &[Instance {
                mesh: 0,
                world_from_object: Affine3A::IDENTITY,
            }],
        )
        .unwrap_or_default()
    }

    /// Places `trees` by `instances`.
    ///
    /// # Errors
    /// [`SceneError`] for an instance naming a missing mesh or with a non-invertible or
    /// non-finite transform.
    pub fn new(trees: Vec<Arc<KdTree>>, instances: &[Instance]) -> Result<Scene, SceneError> {
        let mut out = Vec::with_capacity(instances.len());
        let mut bounds = Aabb::EMPTY;
        for (i, inst) in instances.iter().enumerate() {
            if inst.mesh >= trees.len() {
                return Err(SceneError::MeshOutOfRange {
                    instance: i,
                    mesh: inst.mesh,
                    meshes: trees.len(),
                });
            }
            let w = inst.world_from_object;
            let inv = inst
                .object_from_world()
                .ok_or(SceneError::BadTransform { instance: i })?;
            let b = quadray_accel::padded(&trees[inst.mesh].bounds().transformed(&w));
            bounds = bounds.union(&b);
            out.push(InstanceData {
                mesh: inst.mesh as u32,
                identity: w == Affine3A::IDENTITY,
                object_from_world: to_xform(&inv),
                world_from_object: w,
                normal_from_object: inv.matrix3.transpose(),
                bounds: b,
            });
        }
        let (top, top_order) = build_top(&out);
        Ok(Scene {
            trees,
            instances: out,
            top,
            top_order,
            bounds,
        })
    }

    /// Nodes of the top-level BVH (one leaf when the scene has a few instances).
    pub fn top_level_nodes(&self) -> usize {
        self.top.len()
    }

    /// World bounds of every instance.
    pub fn bounds(&self) -> Aabb {
        self.bounds
    }
    /// The trees, by mesh index.
    pub fn trees(&self) -> &[Arc<KdTree>] {
        &self.trees
    }
    /// Number of instances.
    pub fn instance_count(&self) -> usize {
        self.instances.len()
    }
    /// Mesh index of instance `i`.
    pub fn instance_mesh(&self, i: usize) -> usize {
        self.instances[i].mesh as usize
    }
    /// Object-to-world transform of instance `i`.
    pub fn instance_transform(&self, i: usize) -> Affine3A {
        self.instances[i].world_from_object
    }
    /// Takes object-space normals of instance `i` to world space (the inverse transpose of
    /// its linear part, kept so shading does not invert a matrix per hit).
    pub fn instance_normal_matrix(&self, i: usize) -> Mat3A {
        self.instances[i].normal_from_object
    }

    /// Closest hit of one ray (the mono kernel).
    pub fn intersect(&self, ray: &Ray) -> Hit {
        if ray.is_traceable() {
            self.intersect_traceable(ray)
        } else {
            Hit::MISS
        }
    }

    /// [`Scene::intersect`] of a ray the caller found traceable.
    #[inline]
    pub(crate) fn intersect_traceable(&self, ray: &Ray) -> Hit {
        let mut best = Hit {
            t: ray.tmax,
            ..Hit::MISS
        };
        self.intersect_into(ray, &mut best, false);
        if best.prim == u32::MAX {
            Hit::MISS
        } else {
            best
        }
    }

    /// True when anything lies in `(tmin, tmax)` along the ray (the mono kernel).
    pub fn occluded(&self, ray: &Ray) -> bool {
        ray.is_traceable() && self.occluded_traceable(ray)
    }

    /// [`Scene::occluded`] of a ray the caller found traceable.
    #[inline]
    pub(crate) fn occluded_traceable(&self, ray: &Ray) -> bool {
        self.occluded_impl(ray, false)
    }

    /// Closest hit by testing every triangle of every instance: the reference for tests.
    pub fn intersect_brute(&self, ray: &Ray) -> Hit {
        let mut best = Hit {
            t: ray.tmax,
            ..Hit::MISS
        };
        if ray.is_traceable() {
            self.intersect_into(ray, &mut best, true);
        }
        if best.prim == u32::MAX {
            Hit::MISS
        } else {
            best
        }
    }

    /// Any hit by testing every triangle: the reference for tests.
    pub fn occluded_brute(&self, ray: &Ray) -> bool {
        ray.is_traceable() && self.occluded_impl(ray, true)
    }

    /// Mono closest hit into `best` (whose `t` bounds the search).
    pub(crate) fn intersect_into(&self, ray: &Ray, best: &mut Hit, brute: bool) {
        let o = ray.origin.to_array();
        let d = ray.dir.to_array();
        let world = MonoRay::new(o, d, ray.tmin);
        if brute {
            for i in 0..self.instances.len() {
                self.intersect_instance(i, ray, &world, best, brute);
            }
            return;
        }
        // Uninitialised but for the root: zeroing all 64 entries cost a `memset` per ray.
        let mut stack = [std::mem::MaybeUninit::<u32>::uninit(); 64];
        stack[0].write(0);
        let mut sp = self.top.len().min(1);
        while sp > 0 {
            sp -= 1;
            // SAFETY: entries below the old `sp` were written (the root above, pushes below).
            let node = &self.top[unsafe { stack[sp].assume_init() } as usize];
            if !box_hit(&node.bounds, &world, best.t) {
                continue;
            }
            if node.count > 0 {
                for k in node.first..node.first + node.count {
                    let i = self.top_order[k as usize] as usize;
                    self.intersect_instance(i, ray, &world, best, false);
                }
            } else {
                // Near child last on the stack, so it is visited first.
                let near_left = d[node.axis as usize] >= 0.0;
                let (l, r) = (node.first, node.first + 1);
                let (first, second) = if near_left { (l, r) } else { (r, l) };
                stack[sp].write(second);
                stack[sp + 1].write(first);
                sp += 2;
            }
        }
    }

    /// Instance `i`'s closest hit into `best`.
    #[inline]
    fn intersect_instance(
        &self,
        i: usize,
        ray: &Ray,
        world: &MonoRay,
        best: &mut Hit,
        brute: bool,
    ) {
        let inst = &self.instances[i];
        if !brute && !box_hit(&inst.bounds, world, best.t) {
            return;
        }
        let tree = &self.trees[inst.mesh as usize];
        let r = object_ray(inst, ray, world);
        if brute {
            mono::intersect_brute(tree, &r, best, i as u32);
        } else {
            mono::intersect_tree(tree, &r, best, i as u32);
        }
    }

    fn occluded_impl(&self, ray: &Ray, brute: bool) -> bool {
        let o = ray.origin.to_array();
        let d = ray.dir.to_array();
        let world = MonoRay::new(o, d, ray.tmin);
        if brute {
            return (0..self.instances.len())
                .any(|i| self.occluded_instance(i, ray, &world, brute));
        }
        let mut stack = [std::mem::MaybeUninit::<u32>::uninit(); 64];
        stack[0].write(0);
        let mut sp = self.top.len().min(1);
        while sp > 0 {
            sp -= 1;
            // SAFETY: entries below the old `sp` were written (the root above, pushes below).
            let node = &self.top[unsafe { stack[sp].assume_init() } as usize];
            if !box_hit(&node.bounds, &world, ray.tmax) {
                continue;
            }
            if node.count > 0 {
                for k in node.first..node.first + node.count {
                    let i = self.top_order[k as usize] as usize;
                    if self.occluded_instance(i, ray, &world, false) {
                        return true;
                    }
                }
            } else {
                stack[sp].write(node.first);
                stack[sp + 1].write(node.first + 1);
                sp += 2;
            }
        }
        false
    }

    /// Whether instance `i` blocks the ray.
    #[inline]
    fn occluded_instance(&self, i: usize, ray: &Ray, world: &MonoRay, brute: bool) -> bool {
        let inst = &self.instances[i];
        if !brute && !box_hit(&inst.bounds, world, ray.tmax) {
            return false;
        }
        let tree = &self.trees[inst.mesh as usize];
        let r = object_ray(inst, ray, world);
        if brute {
            mono::occluded_brute(tree, &r, ray.tmax)
        } else {
            mono::occluded_tree(tree, &r, ray.tmax)
        }
    }
}

/// `ray` in `inst`'s object space (`world` is the ray prepared in world space).
#[inline]
fn object_ray(inst: &InstanceData, ray: &Ray, world: &MonoRay) -> MonoRay {
    if inst.identity {
        return *world;
    }
    let (o, d) = (ray.origin.to_array(), ray.dir.to_array());
    MonoRay::new(
        xform_point(&inst.object_from_world, o),
        xform_vector(&inst.object_from_world, d),
        ray.tmin,
    )
}

/// The top-level BVH over `instances`: median splits of the box centres on the widest axis
/// of the centres' bounds, leaves of up to [`TOP_LEAF`] instances. Its depth is at most
/// `log2(n) + 1`, far inside the traversal stacks' 64 entries. No instances: no nodes.
fn build_top(instances: &[InstanceData]) -> (Vec<TopNode>, Vec<u32>) {
    let mut order: Vec<u32> = (0..instances.len() as u32).collect();
    if instances.is_empty() {
        return (Vec::new(), order);
    }
    let mut nodes = vec![TopNode {
        bounds: Aabb::EMPTY,
        first: 0,
        count: 0,
        axis: 0,
    }];
    // (node, start, end) ranges of `order` still to place.
    let mut todo = vec![(0usize, 0usize, order.len())];
    while let Some((node, start, end)) = todo.pop() {
        let ids = &mut order[start..end];
        let mut bounds = Aabb::EMPTY;
        let mut centres = Aabb::EMPTY;
        for &i in ids.iter() {
            let b = &instances[i as usize].bounds;
            bounds = bounds.union(b);
            centres.grow(b.center());
        }
        nodes[node].bounds = bounds;
        if ids.len() <= TOP_LEAF || (node == 0 && ids.len() <= FLAT_TOP_LEVEL) {
            nodes[node].first = start as u32;
            nodes[node].count = ids.len() as u32;
            continue;
        }
        let e = centres.max - centres.min;
        let axis = if e.x >= e.y && e.x >= e.z {
            0
        } else if e.y >= e.z {
            1
        } else {
            2
        };
        let mid = ids.len() / 2;
        ids.select_nth_unstable_by(mid, |a, b| {
            let ca = instances[*a as usize].bounds.center()[axis];
            let cb = instances[*b as usize].bounds.center()[axis];
            ca.total_cmp(&cb)
        });
        let left = nodes.len();
        let empty = TopNode {
            bounds: Aabb::EMPTY,
            first: 0,
            count: 0,
            axis: 0,
        };
        nodes.push(empty);
        nodes.push(empty);
        nodes[node].first = left as u32;
        nodes[node].axis = axis as u32;
        todo.push((left, start, start + mid));
        todo.push((left + 1, start + mid, end));
    }
    (nodes, order)
}

/// Slab test of a world box against a ray over `(tmin, tmax)`, touching counts.
#[inline(always)]
fn box_hit(b: &Aabb, r: &MonoRay, tmax: f32) -> bool {
    if b.is_empty() {
        return false;
    }
    let (tn, tf) = mono::slab(b, r, tmax);
    tn <= tf
}

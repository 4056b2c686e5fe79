//! quadray's acceleration structure.
//!
//! Owns: the triangle [`Mesh`] a tree is built over, the SAH kd-tree builder
//! ([`KdTree::build`]), its flat 8-byte nodes ([`KdNode`]), the per-triangle data of Wald's
//! projection test ([`WaldTriangle`]), [`KdTree::validate`] and [`BuildStats`].
//!
//! Leaves to other crates: traversal and ray types (`quadray_kernel`), shading
//! (`quadray_shade`), and ECS systems (the umbrella crate's plugins).

mod aabb;
mod builder;
mod huge;
mod layout;
mod mesh;
#[cfg(feature = "plugin")]
pub mod plugin;
mod tree;
mod wald;

pub use aabb::Aabb;
pub use builder::{DEPTH_PER_DOUBLING, KdSettings, TREELET_PAIRS};
pub use mesh::{Mesh, MeshError, tangent_handedness, uv_gradients};
pub use tree::{BuildStats, KdNode, KdTree, MAX_TREE_DEPTH, ValidateError, padded};
pub use wald::{WaldTriangle, power_of_two_scale};

/// The types most users need.
pub mod prelude {
    pub use crate::{Aabb, KdSettings, KdTree, Mesh};
}

//! quadray's ray kernels.
//!
//! Owns: [`Ray`] and [`Hit`], the camera's primary rays ([`Camera`]), the two-level
//! [`Scene`] of kd-trees and instances, the mono kernel ([`Scene::intersect`],
//! [`Scene::occluded`]), the brute-force reference, and the SIMD packet kernels behind
//! [`intersect_batch`] and [`occluded_batch`], chosen by a [`Kernel`] value.
//! With the `counters` feature, the closest-hit walks count their node steps, leaf
//! visits and triangle tests ([`take_work_counts`]).
//!
//! Leaves to other crates: building trees (`quadray_accel`), shading (`quadray_shade`),
//! tiles and threads (`quadray_sched`).
//!
//! NaN policy: a ray with a NaN or infinite component, or `tmin > tmax`, hits nothing.
//! Triangles with zero area or non-finite corners are never in a tree. A ray parallel to a
//! split plane uses a large finite reciprocal, so no kernel makes a NaN.

mod camera;
mod dispatch;
mod frustum;
mod mono;
mod packet;
#[cfg(feature = "plugin")]
pub mod plugin;
mod ray;
mod scene;
mod simd;
mod work;

pub use camera::{Camera, CameraError, PrimaryRays};
pub use dispatch::{
    Backend, CpuFeatures, Kernel, KernelSelection, cpu_features, intersect_batch, occluded_batch,
    occluded_batch_first, scalar_forced,
};
pub use frustum::RayFrustum;
pub use ray::{Hit, HitBatch, Ray, RayBatch, TraceStats, safe_rcp};
pub use scene::{Instance, Scene, SceneError};
pub use work::{WorkCounts, take_work_counts};

/// The types most users need.
pub mod prelude {
    pub use crate::{Camera, Hit, Kernel, KernelSelection, Ray, Scene};
}

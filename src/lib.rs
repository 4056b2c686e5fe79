//! quadray: a real-time packet kd-tree CPU ray tracer, as a Bevy-compatible ECS plugin.
//!
//! This umbrella crate re-exports the parts (each usable without the ECS):
//!
//! - [`accel`]: the SAH kd-tree (`quadray_accel`);
//! - [`kernel`]: rays, hits, mono and SIMD packet traversal (`quadray_kernel`);
//! - [`shade`]: materials, textures, lights and Whitted shading (`quadray_shade`);
//! - [`sched`]: tiles, the worker pool and frames (`quadray_sched`);
//! - [`gltf`]: the glTF loader (`quadray_gltf`);
//!
//! and owns [`prepare`] (loaded data to traceable scenes), the built-in
//! [`default_scene`], and the ECS plugins ([`plugin`], [`QuadrayPlugins`]).

pub use quadray_accel as accel;
pub use quadray_gltf as gltf;
pub use quadray_kernel as kernel;
pub use quadray_sched as sched;
pub use quadray_shade as shade;

pub mod default_scene;
pub mod plugin;
mod prepare;

pub use plugin::QuadrayPlugins;
pub use prepare::{Layout, PreparedScene, framing_camera, prepare, scene_light};

/// The types most users need.
pub mod prelude {
    pub use crate::accel::prelude::*;
    pub use crate::kernel::prelude::*;
    pub use crate::plugin::{
        MeshInstance, QuadraySettings, QuadraySystems, RenderedImage, TraceCamera, TraceKernel,
        TraceLight, TraceMaterial, TraceMesh,
    };
    pub use crate::sched::prelude::*;
    pub use crate::shade::prelude::*;
    pub use crate::{Layout, PreparedScene, QuadrayPlugins, prepare};
}

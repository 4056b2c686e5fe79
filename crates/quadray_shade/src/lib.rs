//! quadray's shading.
//!
//! Owns: [`Material`], [`Light`], [`Texture`] with its [`Sampler`] (glTF wrap modes,
//! bilinear and nearest filtering, in linear light), the [`ShadingScene`] that pairs them
//! with meshes, and Whitted shading of ray batches ([`shade_batch`]): direct light with
//! shadow rays from every light, mirror reflection, Fresnel refraction and alpha masks;
//! and how the result is shown ([`DisplayMapping`]: exposure and tone curve).
//!
//! Leaves to other crates: tracing (`quadray_kernel`), tiles and threads
//! (`quadray_sched`), loading files (`quadray_gltf`).

mod display;
mod material;
#[cfg(feature = "plugin")]
pub mod plugin;
mod shade;
mod simd4;
mod texture;

pub use display::{DisplayMapping, ToneMap};
pub use material::{AlphaMode, Light, LightError, LightKind, Material};
pub use shade::{
    SECONDARY_PER_PRIMARY, ShadeScratch, ShadeSettings, ShadeStats, ShadingScene, SurfacePoint,
    refract, shade_batch,
};
pub use texture::{
    Filter, Image, MAX_TEXTURE_SIDE, Sampler, Srgb8Table, Texture, TextureError, UvTransform, Wrap,
    linear_to_srgb, linear_to_srgb8, srgb_to_linear, srgb8_table,
};

/// The types most users need.
pub mod prelude {
    pub use crate::{Light, Material, ShadingScene, Texture};
}

//! quadray's frame scheduler.
//!
//! Owns: cutting images into [`Tile`]s and their rays into packet order
//! ([`packet_order`]), the persistent [`WorkerPool`], the throughput passes of
//! CONVENTIONS.md ([`trace_primary`], [`trace_shadows`]), shaded frames
//! ([`render_frame`]) and writing them out (PNG, PFM).
//!
//! Leaves to other crates: the kernels (`quadray_kernel`) and shading (`quadray_shade`).

#[cfg(feature = "plugin")]
pub mod plugin;
mod frame;
mod output;
mod pool;
mod tiles;

pub use frame::{render_frame, render_frame_with_progress, tile_count, shadow_ray, trace_primary, trace_primary_into, trace_shadows, trace_shadows_into, Frame, PrimaryPass, RenderSettings, ShadowBuffers, ShadowPass, TileHits};
pub use output::{decode_pfm, encode_pfm, write_pfm, write_png, OutputError};
pub use pool::{PoolError, WorkerPool};
pub use tiles::{fill_primary, packet_order, tiles, Tile, DEFAULT_TILE};

/// The types most users need.
pub mod prelude {
    pub use crate::{render_frame, Frame, RenderSettings, WorkerPool};
}

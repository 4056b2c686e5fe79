//! quadray's frame scheduler.
//!
//! Owns: cutting images into [`Tile`]s and their rays into packet order
//! ([`packet_order`]), the persistent [`WorkerPool`], the throughput passes of
//! CONVENTIONS.md ([`trace_primary`], [`trace_shadows`]), shaded frames
//! ([`render_frame`]) and writing them out (PNG, PFM).
//!
//! Leaves to other crates: the kernels (`quadray_kernel`) and shading (`quadray_shade`).

mod frame;
mod output;
#[cfg(feature = "plugin")]
pub mod plugin;
mod pool;
mod tiles;

pub use frame::{
    Frame, PrimaryPass, RenderSettings, ShadowBuffers, ShadowPass, TileHits, WorkerTime,
    render_frame, render_frame_into, render_frame_with_progress, shadow_ray, tile_count,
    trace_primary, trace_primary_into, trace_shadows, trace_shadows_into,
};
pub use output::{OutputError, decode_pfm, encode_pfm, write_pfm, write_png};
pub use pool::{PoolError, WorkerPool};
pub use tiles::{
    DEFAULT_TILE, THROUGHPUT_TILE, Tile, fill_primary, fill_primary_packets, for_each_packet_row,
    for_each_packet_slot, packet_order, packet_slots, tiles,
};

/// The types most users need.
pub mod prelude {
    pub use crate::{Frame, RenderSettings, WorkerPool, render_frame};
}

//! quadray: a real-time packet kd-tree CPU ray tracer, as a Bevy-compatible ECS plugin.
pub use quadray_accel as accel;

//! quadray: a real-time packet kd-tree CPU ray tracer, as a Bevy-compatible ECS plugin.
pub use quadray_accel as accel;
pub use quadray_gltf as gltf;
pub use quadray_kernel as kernel;
pub use quadray_shade as shade;
pub use quadray_sched as sched;

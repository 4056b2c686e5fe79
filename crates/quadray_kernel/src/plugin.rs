//! The kernel's ECS glue: the [`TraceKernel`] component a camera renders with. Behind the
//! default `plugin` feature.

use bevy_app::{App, Plugin};
use bevy_ecs::prelude::*;

use crate::{CpuFeatures, Kernel, cpu_features};

/// The kernel a camera renders with; change it at any frame.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TraceKernel(pub Kernel);

/// The SIMD features found on this CPU, for apps that show or choose kernels.
#[derive(Resource, Clone, Copy, Debug)]
pub struct KernelCapabilities(pub CpuFeatures);

/// Detects the CPU once and publishes [`KernelCapabilities`].
#[derive(Default)]
pub struct KernelPlugin;

impl Plugin for KernelPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(KernelCapabilities(cpu_features()));
    }
}

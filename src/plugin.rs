//! The plugin group and glTF spawning. The ECS glue itself lives in each crate's `plugin`
//! module; this re-exports it in one place.
//!
//! Order (all in `PostUpdate`, after transform propagation): [`QuadraySystems::Rebuild`]
//! then [`QuadraySystems::Render`].

use std::sync::Arc;

use bevy_app::{PluginGroup, PluginGroupBuilder};
use bevy_ecs::prelude::*;

pub use quadray_accel::plugin::{
    AccelPlugin, AccelSettings, Deforming, MeshInstance, QuadraySystems, TraceMesh, TreeCache,
    drop_removed_trees, rebuild_dirty_trees,
};
pub use quadray_kernel::plugin::{KernelCapabilities, KernelPlugin, TraceKernel};
pub use quadray_sched::plugin::{
    FrameError, QuadraySettings, RenderPool, RenderStatus, RenderedImage, SchedPlugin, Skipped,
    TraceCamera, resize_pool, trace_frames,
};
pub use quadray_shade::plugin::{ShadeEnvironment, ShadePlugin, TraceLight, TraceMaterials};

/// Everything quadray adds to an app: one plugin per crate with ECS work.
pub struct QuadrayPlugins;

impl PluginGroup for QuadrayPlugins {
    fn build(self) -> PluginGroupBuilder {
        PluginGroupBuilder::start::<Self>()
            .add(AccelPlugin)
            .add(KernelPlugin)
            .add(ShadePlugin)
            .add(SchedPlugin)
    }
}

/// Spawns a loaded glTF scene: one entity per mesh, one per instance, one per light and one
/// per camera (each with the given image size), named as the file names them; materials
/// go into [`TraceMaterials`]. Only the first camera renders: a [`TraceCamera`] renders
/// while it has a [`RenderedImage`], so the others are there to switch to (insert one).
/// Returns the entities spawned: meshes, instances, lights, then cameras in file order.
pub fn spawn_gltf(
    world: &mut World,
    data: quadray_gltf::GltfScene,
    width: u32,
    height: u32,
) -> Vec<Entity> {
    let mesh_entities: Vec<Entity> = data
        .meshes
        .into_iter()
        .map(|m| world.spawn(TraceMesh(Arc::new(m))).id())
        .collect();
    let mut out = mesh_entities.clone();
    for inst in &data.instances {
        let t = bevy_transform::components::Transform::from_matrix(glam::Mat4::from(
            inst.world_from_object,
        ));
        let mut e = world.spawn((MeshInstance(mesh_entities[inst.mesh]), t));
        if let Some(name) = &inst.name {
            e.insert(Name::new(name.clone()));
        }
        out.push(e.id());
    }
    for l in data.lights {
        out.push(world.spawn(TraceLight(l)).id());
    }
    for (i, c) in data.cameras.iter().enumerate() {
        let t = bevy_transform::components::Transform::from_translation(c.camera.eye)
            .looking_at(c.camera.target, c.camera.up);
        let mut e = world.spawn((
            TraceCamera {
                vfov_deg: c.camera.vfov_deg,
                width,
                height,
            },
            TraceKernel::default(),
            t,
        ));
        if i == 0 {
            e.insert(RenderedImage::default());
        }
        if let Some(name) = &c.name {
            e.insert(Name::new(name.clone()));
        }
        out.push(e.id());
    }
    let mut mats = world.get_resource_or_insert_with(TraceMaterials::default);
    mats.materials = data.materials;
    mats.textures = data.textures;
    out
}

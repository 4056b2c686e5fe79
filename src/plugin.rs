//! The plugin group and glTF spawning. The ECS glue itself lives in each crate's `plugin`
//! module; this re-exports it in one place.
//!
//! Order (all in `PostUpdate`, after transform propagation): [`QuadraySystems::Rebuild`]
//! then [`QuadraySystems::Render`].

use std::sync::Arc;

use bevy_app::{PluginGroup, PluginGroupBuilder};
use bevy_ecs::prelude::*;
use quadray_kernel::SceneError;

use crate::Layout;

pub use quadray_accel::plugin::{
    AccelPlugin, AccelSettings, Deforming, MeshInstance, QuadraySystems, Refiner, TraceMesh,
    TreeCache, drop_removed_trees, rebuild_dirty_trees, refine_static_trees,
};
pub use quadray_kernel::plugin::{KernelCapabilities, KernelPlugin, TraceKernel};
pub use quadray_sched::plugin::{
    FrameError, QuadraySettings, RenderPool, RenderStatus, RenderedImage, SchedPlugin, Skipped,
    TraceCamera, resize_pool, trace_frames,
};
pub use quadray_shade::plugin::{
    ShadeEnvironment, ShadePlugin, TraceLight, TraceMaterial, TraceMaterials, sync_materials,
};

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

/// Spawns a loaded glTF scene: one entity per mesh, one per instance, one per light, one
/// per camera (each with the given image size) and one per material ([`TraceMaterial`]),
/// named as the file names them.
///
/// The file's materials and textures are appended to [`TraceMaterials`], and its meshes'
/// material ids and its materials' texture indices are moved past what was there, so a
/// second file (or materials the app set itself) keeps its own: nothing already in the
/// table changes. Each material entity names its slot there; editing it changes the
/// slot. Entries stay in the table when the file's entities are despawned.
///
/// A [`TraceCamera`] renders while it has a [`RenderedImage`]. The file's first camera is
/// given one when no camera of the world renders yet; the others are there to switch to
/// (insert one). Returns the entities spawned: meshes, instances, lights, cameras, then
/// materials, in file order.
///
/// `layout` is [`Layout::Instanced`] for one tree per mesh, placed by one entity per node
/// (what an app that moves parts of the file needs), or [`Layout::Flatten`] for the whole
/// file baked into one world-space mesh at one unnamed instance (static batching: one tree
/// to walk instead of the top level and every overlapping instance's, so a static scene of
/// several meshes traces faster, as `render` and `bench` trace it).
///
/// # Errors
/// What [`quadray_gltf::GltfScene::check`] finds: a mesh that fails `Mesh::check` or an
/// instance of a mesh the file does not have (data edited after loading; the loader never
/// gives either). Nothing is spawned then.
pub fn spawn_gltf(
    world: &mut World,
    mut data: quadray_gltf::GltfScene,
    width: u32,
    height: u32,
    layout: Layout,
) -> Result<Vec<Entity>, SceneError> {
    data.check()?;
    if layout == Layout::Flatten {
        data.meshes = vec![data.flatten()];
        data.instances = vec![quadray_gltf::MeshInstance {
            mesh: 0,
            world_from_object: glam::Affine3A::IDENTITY,
            name: None,
        }];
    }
    let mut table = world.get_resource_or_insert_with(TraceMaterials::default);
    let (material_base, texture_base) = (table.materials.len(), table.textures.len());
    let materials: Vec<_> = data
        .materials
        .into_iter()
        .map(|mut m| {
            for t in m.texture_slots_mut() {
                *t = t.map(|i| i + texture_base);
            }
            m
        })
        .collect();
    // The slots are taken now, so that a second file spawned before the next frame starts
    // after them; the entities are what the app edits.
    table.materials.extend(materials.iter().cloned());
    table.textures.extend(data.textures);
    let renders_already = world
        .query_filtered::<(), (With<TraceCamera>, With<RenderedImage>)>()
        .iter(world)
        .next()
        .is_some();
    let mesh_entities: Vec<Entity> = data
        .meshes
        .into_iter()
        .map(|m| {
            world
                .spawn(TraceMesh(Arc::new(after_materials(m, material_base))))
                .id()
        })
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
        if i == 0 && !renders_already {
            e.insert(RenderedImage::default());
        }
        if let Some(name) = &c.name {
            e.insert(Name::new(name.clone()));
        }
        out.push(e.id());
    }
    for (k, material) in materials.into_iter().enumerate() {
        let name = (!material.name.is_empty()).then(|| Name::new(material.name.clone()));
        let mut e = world.spawn(TraceMaterial {
            slot: material_base + k,
            material,
        });
        if let Some(name) = name {
            e.insert(name);
        }
        out.push(e.id());
    }
    Ok(out)
}

/// `mesh` with its material ids moved `base` places on, into a table where its file's
/// materials start at `base`. (A mesh without ids has material 0 of its file throughout.)
fn after_materials(mut mesh: quadray_accel::Mesh, base: usize) -> quadray_accel::Mesh {
    if base == 0 {
        return mesh;
    }
    // Past u32's range the ids saturate, and the render status names them as out of range.
    let base = u32::try_from(base).unwrap_or(u32::MAX);
    if mesh.material_ids.is_empty() {
        mesh.material_ids = vec![base; mesh.triangle_count()];
    } else {
        for id in &mut mesh.material_ids {
            *id = id.saturating_add(base);
        }
    }
    mesh
}

//! Shading's ECS glue: lights, materials and the environment. Behind the default `plugin`
//! feature.

use bevy_app::{App, Plugin, PostUpdate};
use bevy_ecs::prelude::*;
use glam::Vec3;
use quadray_accel::plugin::QuadraySystems;

use crate::{Light, Material, Texture};

/// A light. Point and spot lights take their position from the entity's
/// `GlobalTransform` when it has one.
#[derive(Component, Clone, Copy, Debug)]
pub struct TraceLight(pub Light);

/// A material as an entity: what the app edits to change a surface at run time. Entry
/// `slot` of [`TraceMaterials`] (the id meshes name) takes this material whenever the
/// component changes, in [`QuadraySystems::Rebuild`]. Despawning the entity leaves the
/// entry as it was (meshes may still name it).
#[derive(Component, Clone, Debug)]
pub struct TraceMaterial {
    /// Index in [`TraceMaterials::materials`].
    pub slot: usize,
    /// The material.
    pub material: Material,
}

/// Copies each changed [`TraceMaterial`] into its slot of [`TraceMaterials`], growing the
/// table with default materials when the slot is past its end.
pub fn sync_materials(
    changed: Query<&TraceMaterial, Changed<TraceMaterial>>,
    mut table: ResMut<TraceMaterials>,
) {
    for m in &changed {
        if m.slot >= table.materials.len() {
            table.materials.resize(m.slot + 1, Material::default());
        }
        table.materials[m.slot] = m.material.clone();
    }
}

/// Materials and textures that meshes' material ids index.
#[derive(Resource, Clone, Debug, Default)]
pub struct TraceMaterials {
    /// Materials.
    pub materials: Vec<Material>,
    /// Textures.
    pub textures: Vec<Texture>,
}

/// Ambient and background radiance.
#[derive(Resource, Clone, Copy, Debug)]
pub struct ShadeEnvironment {
    /// Ambient radiance added to every surface, times its albedo.
    pub ambient: Vec3,
    /// Radiance of rays that leave the scene.
    pub background: Vec3,
}

impl Default for ShadeEnvironment {
    fn default() -> Self {
        ShadeEnvironment {
            ambient: Vec3::splat(0.06),
            background: Vec3::new(0.55, 0.65, 0.8),
        }
    }
}

/// [`TraceMaterials`], [`ShadeEnvironment`] and the [`sync_materials`] system.
#[derive(Default)]
pub struct ShadePlugin;

impl Plugin for ShadePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<TraceMaterials>()
            .init_resource::<ShadeEnvironment>();
        app.add_systems(PostUpdate, sync_materials.in_set(QuadraySystems::Rebuild));
    }
}

//! Shading's ECS glue: lights, materials and the environment. Behind the default `plugin`
//! feature.

use bevy_app::{App, Plugin};
use bevy_ecs::prelude::*;
use glam::Vec3;

use crate::{Light, Material, Texture};

/// A light. Point and spot lights take their position from the entity's
/// `GlobalTransform` when it has one.
#[derive(Component, Clone, Copy, Debug)]
pub struct TraceLight(pub Light);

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

/// [`TraceMaterials`] and [`ShadeEnvironment`].
#[derive(Default)]
pub struct ShadePlugin;

impl Plugin for ShadePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<TraceMaterials>()
            .init_resource::<ShadeEnvironment>();
    }
}

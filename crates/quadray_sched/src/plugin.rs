//! The frame scheduler's ECS glue: cameras, rendered images, the persistent worker pool
//! and the render system. Behind the default `plugin` feature.

use std::collections::HashMap;
use std::time::Instant;

use bevy_app::{App, Plugin, PostUpdate};
use bevy_ecs::prelude::*;
use bevy_transform::components::GlobalTransform;
use quadray_accel::MeshError;
use quadray_accel::plugin::{MeshInstance, QuadraySystems, TraceMesh, TreeCache};
use quadray_kernel::plugin::TraceKernel;
use quadray_kernel::{Camera, CameraError, Instance, KernelSelection, Scene, SceneError};
use quadray_shade::plugin::{ShadeEnvironment, TraceLight, TraceMaterials};
use quadray_shade::{Light, LightError, LightKind, ShadingScene};

use crate::{Frame, PoolError, RenderSettings, WorkerPool, WorkerTime, render_frame_into};

/// A camera: looks down its `GlobalTransform`'s -Z with +Y up.
#[derive(Component, Clone, Copy, Debug)]
pub struct TraceCamera {
    /// Full vertical field of view, degrees.
    pub vfov_deg: f32,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

/// The last frame of a camera.
#[derive(Component, Clone, Debug, Default)]
pub struct RenderedImage {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// sRGB RGBA8 rows from the top.
    pub rgba8: Vec<u8>,
    /// Primary depth, rows from the top, when [`QuadraySettings::depth`] is set.
    pub depth: Option<Vec<f32>>,
    /// Frame time, seconds.
    pub seconds: f64,
    /// Rays traced for the frame: primary, shadow and secondary (tiles filled with the
    /// background untraced add none).
    pub rays_traced: u64,
}

/// Frame settings.
#[derive(Resource, Clone, Debug)]
pub struct QuadraySettings {
    /// Threads that trace a frame's tiles (2 by default): the render system's own thread
    /// and `workers - 1` helpers. The pool is restarted when this changes.
    pub workers: usize,
    /// Frame settings.
    pub render: RenderSettings,
    /// Keep depth images.
    pub depth: bool,
}

impl Default for QuadraySettings {
    fn default() -> Self {
        QuadraySettings {
            workers: 2,
            render: RenderSettings::default(),
            depth: false,
        }
    }
}

/// The persistent worker pool.
#[derive(Resource)]
pub struct RenderPool(pub WorkerPool);

/// Why the last frame, or one camera's image in it, was not rendered.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameError {
    /// The pool could not start, or a tile job panicked (that camera keeps its last image).
    Pool(PoolError),
    /// The top level was refused.
    Scene(SceneError),
    /// A camera's image size, field of view or transform cannot make rays (it keeps its
    /// last image).
    Camera {
        /// The camera's entity.
        camera: Entity,
        /// Why.
        error: CameraError,
    },
    /// Kd-tree builds panicked (a bug in the builder); each such mesh has no tree until it
    /// changes again.
    TreeBuildPanicked {
        /// How many meshes' builds panicked.
        meshes: usize,
        /// The first of them.
        first: Entity,
        /// Its panic's message.
        message: String,
    },
}

impl std::fmt::Display for FrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameError::Pool(e) => e.fmt(f),
            FrameError::Scene(e) => e.fmt(f),
            FrameError::Camera { camera, error } => write!(f, "camera {camera}: {error}"),
            FrameError::TreeBuildPanicked {
                meshes,
                first,
                message,
            } => write!(
                f,
                "the kd-tree build of {meshes} mesh(es) panicked (mesh {first}: {message}); each has no tree until it changes again"
            ),
        }
    }
}
impl std::error::Error for FrameError {}

/// An entity the last frame left out, and why; the frame itself rendered.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Skipped {
    /// A [`MeshInstance`] whose mesh entity has no [`TraceMesh`] (despawned, or never one)
    /// or no tree (its last build panicked).
    InstanceWithoutTree {
        /// The instance.
        instance: Entity,
        /// The entity it names as its mesh.
        mesh: Entity,
    },
    /// A [`MeshInstance`] whose mesh fails [`quadray_accel::Mesh::check`]
    /// ([`TreeCache::invalid_meshes`]): it has no tree until it changes into a valid mesh.
    InvalidMesh {
        /// The instance.
        instance: Entity,
        /// Its mesh entity.
        mesh: Entity,
        /// Why the mesh was refused.
        error: MeshError,
    },
    /// A [`MeshInstance`] whose `GlobalTransform` is not finite or not invertible.
    InstanceTransform(Entity),
    /// A [`TraceLight`] that cannot light anything (see [`Light::check`]).
    Light {
        /// The light.
        light: Entity,
        /// Why.
        error: LightError,
    },
    /// A drawn mesh names a material past the end of a non-empty [`TraceMaterials`]; its
    /// triangles of that id are shaded with the default material. (With no materials at
    /// all, the default material is every mesh's, as documented, and nothing is named.)
    MaterialOutOfRange {
        /// The mesh entity.
        mesh: Entity,
        /// Its largest material id.
        material: u32,
        /// Materials in [`TraceMaterials`].
        materials: usize,
    },
    /// A material names a texture past the end of [`TraceMaterials::textures`]; it is
    /// shaded without that texture.
    TextureOutOfRange {
        /// Index of the material.
        material: usize,
        /// The texture index it names.
        texture: usize,
        /// Textures in [`TraceMaterials`].
        textures: usize,
    },
}

impl std::fmt::Display for Skipped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Skipped::InstanceWithoutTree { instance, mesh } => {
                write!(f, "instance {instance} left out: mesh {mesh} has no tree")
            }
            Skipped::InvalidMesh {
                instance,
                mesh,
                error,
            } => write!(
                f,
                "instance {instance} left out: mesh {mesh} is invalid: {error}"
            ),
            Skipped::InstanceTransform(instance) => write!(
                f,
                "instance {instance} left out: its transform is not finite or not invertible"
            ),
            Skipped::Light { light, error } => write!(f, "light {light} left out: {error}"),
            Skipped::MaterialOutOfRange {
                mesh,
                material,
                materials,
            } => write!(
                f,
                "mesh {mesh} names material {material} of {materials}: those triangles have the default material"
            ),
            Skipped::TextureOutOfRange {
                material,
                texture,
                textures,
            } => write!(
                f,
                "material {material} names texture {texture} of {textures}: shaded without it"
            ),
        }
    }
}

/// The last frame's outcome (a failed job ends the frame; the app sees it here).
#[derive(Resource, Default, Debug)]
pub struct RenderStatus {
    /// Error of the last frame.
    pub error: Option<FrameError>,
    /// Entities the last frame left out, in query order.
    pub skipped: Vec<Skipped>,
    /// Frames rendered.
    pub frames: u64,
    /// Time to gather the top level (instances, lights, shading data) last frame, ms.
    pub top_level_ms: f64,
    /// Time tracing and shading every camera last frame, ms.
    pub render_ms: f64,
    /// How the workers spent `render_ms`, seconds summed over workers and cameras.
    pub worker_time: WorkerTime,
}

/// Restarts the pool when the worker count changed.
pub fn resize_pool(
    settings: Res<QuadraySettings>,
    pool: Option<ResMut<RenderPool>>,
    mut commands: Commands,
    mut status: ResMut<RenderStatus>,
) {
    let want = settings.workers;
    if pool.as_ref().is_some_and(|p| p.0.workers() == want) {
        return;
    }
    match WorkerPool::new(want) {
        Ok(p) => commands.insert_resource(RenderPool(p)),
        Err(e) => status.error = Some(FrameError::Pool(e)),
    }
}

/// Builds the top level from instances and renders every camera.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
pub fn trace_frames(
    meshes: Query<Ref<TraceMesh>>,
    instances: Query<(Entity, &MeshInstance, &GlobalTransform)>,
    lights: Query<(Entity, &TraceLight, Option<&GlobalTransform>)>,
    mut cameras: Query<(
        Entity,
        &TraceCamera,
        &GlobalTransform,
        Option<&TraceKernel>,
        &mut RenderedImage,
    )>,
    cache: Res<TreeCache>,
    materials: Res<TraceMaterials>,
    settings: Res<QuadraySettings>,
    env: Res<ShadeEnvironment>,
    pool: Option<Res<RenderPool>>,
    mut status: ResMut<RenderStatus>,
    // Frames whose buffers the next renders reuse: each camera's image and one spare,
    // so a frame that fails leaves the last image as it was.
    mut spares: Local<Vec<Frame>>,
    // The largest material id of each drawn mesh, found again only when the mesh changes.
    mut largest_material: Local<HashMap<Entity, u32>>,
) {
    let Some(pool) = pool else { return };
    let t0 = Instant::now();
    let mut skipped = Vec::new();
    // Top level: one instance per entity whose mesh has a tree.
    let mut index: HashMap<Entity, usize> = HashMap::new();
    let mut trees = Vec::new();
    let mut mesh_data = Vec::new();
    let mut drawn = Vec::new();
    let mut placed = Vec::new();
    for (entity, inst, xf) in &instances {
        let (Some(tree), Ok(mesh)) = (cache.trees.get(&inst.0), meshes.get(inst.0)) else {
            skipped.push(match cache.invalid_meshes.get(&inst.0) {
                Some(&error) => Skipped::InvalidMesh {
                    instance: entity,
                    mesh: inst.0,
                    error,
                },
                None => Skipped::InstanceWithoutTree {
                    instance: entity,
                    mesh: inst.0,
                },
            });
            continue;
        };
        let m = *index.entry(inst.0).or_insert_with(|| {
            trees.push(tree.clone());
            mesh_data.push(mesh.0.clone());
            drawn.push(inst.0);
            if mesh.is_changed() || !largest_material.contains_key(&inst.0) {
                let top = mesh.0.material_ids.iter().copied().max().unwrap_or(0);
                largest_material.insert(inst.0, top);
            }
            trees.len() - 1
        });
        let placement = Instance {
            mesh: m,
            world_from_object: xf.affine(),
        };
        // Left out alone, named, rather than failing the frame in `Scene::new`.
        if placement.object_from_world().is_some() {
            placed.push(placement);
        } else {
            skipped.push(Skipped::InstanceTransform(entity));
        }
    }
    largest_material.retain(|e, _| index.contains_key(e));
    skipped.extend(missing_references(&drawn, &largest_material, &materials));
    let scene = match Scene::new(trees, &placed) {
        Ok(s) => s,
        Err(e) => {
            status.error = Some(FrameError::Scene(e));
            status.skipped = skipped;
            return;
        }
    };
    let lights: Vec<Light> = lights
        .iter()
        .filter_map(|(entity, l, xf)| {
            let mut l = l.0;
            if let Some(xf) = xf {
                let p = xf.translation();
                match &mut l.kind {
                    LightKind::Point { position } | LightKind::Spot { position, .. } => {
                        *position = p
                    }
                    LightKind::Directional { .. } => {}
                }
            }
            match l.check() {
                Ok(()) => Some(l),
                Err(error) => {
                    skipped.push(Skipped::Light {
                        light: entity,
                        error,
                    });
                    None
                }
            }
        })
        .collect();
    status.skipped = skipped;
    let shading = ShadingScene {
        meshes: mesh_data,
        materials: materials.materials.clone(),
        textures: materials.textures.clone(),
        lights,
        ambient: env.ambient,
        background: env.background,
    };
    let mut render = settings.render;
    render.depth = settings.depth;
    render.shade.scene_diagonal = scene.bounds().diagonal();
    status.error =
        cache
            .failed_builds
            .first()
            .map(|(first, message)| FrameError::TreeBuildPanicked {
                meshes: cache.failed_builds.len(),
                first: *first,
                message: message.clone(),
            });
    status.top_level_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    status.worker_time = WorkerTime::default();
    for (entity, cam, xf, kernel, mut image) in &mut cameras {
        let eye = xf.translation();
        // The target a step along the view that grows with the eye's distance from the
        // origin (a power of two near it), so the view direction keeps f32's precision
        // and scales with the scene: a step of one unit took the eye's rounding, up to a
        // fifth of a degree at 1e5 from the origin, and at 1e8 left no direction at all.
        let step =
            quadray_accel::power_of_two_scale(eye.abs().max_element()).map_or(1.0, |s| 1.0 / s);
        let camera = Camera {
            eye,
            target: eye + xf.forward().as_vec3() * step,
            up: xf.up().as_vec3(),
            vfov_deg: cam.vfov_deg,
        };
        let rays = match camera.primary_rays(cam.width, cam.height) {
            Ok(r) => r,
            Err(error) => {
                status.error = Some(FrameError::Camera {
                    camera: entity,
                    error,
                });
                continue;
            }
        };
        let k = kernel.map(|k| k.0).unwrap_or_default();
        let sel = KernelSelection::new(k).unwrap_or_else(|| KernelSelection::portable(k));
        let mut f = spares.pop().unwrap_or_default();
        match render_frame_into(&pool.0, sel, &scene, &shading, &rays, &render, &mut f) {
            Ok(()) => {
                status.worker_time += f.worker_time;
                let last = std::mem::replace(
                    &mut *image,
                    RenderedImage {
                        width: f.width,
                        height: f.height,
                        rgba8: std::mem::take(&mut f.rgba8),
                        depth: f.depth.take(),
                        seconds: f.seconds,
                        rays_traced: f.stats.rays,
                    },
                );
                f.rgba8 = last.rgba8;
                f.depth = last.depth;
            }
            Err(e) => status.error = Some(FrameError::Pool(e)),
        }
        spares.push(f);
    }
    // The spares of cameras that are gone are freed.
    spares.truncate(cameras.iter().count());
    status.render_ms = t1.elapsed().as_secs_f64() * 1e3;
    status.frames += 1;
}

/// The materials the `drawn` meshes name past the end of `materials` (in `drawn`'s order),
/// then the textures materials name past the end of its textures.
fn missing_references<'a>(
    drawn: &'a [Entity],
    largest_material: &'a HashMap<Entity, u32>,
    materials: &'a TraceMaterials,
) -> impl Iterator<Item = Skipped> + 'a {
    let count = materials.materials.len();
    let meshes = drawn.iter().filter_map(move |mesh| {
        let top = *largest_material.get(mesh)?;
        (count > 0 && top as usize >= count).then_some(Skipped::MaterialOutOfRange {
            mesh: *mesh,
            material: top,
            materials: count,
        })
    });
    let textures = materials.textures.len();
    let maps = materials
        .materials
        .iter()
        .enumerate()
        .flat_map(move |(i, m)| {
            m.texture_slots()
                .into_iter()
                .flatten()
                .filter(move |t| *t >= textures)
                .map(move |t| Skipped::TextureOutOfRange {
                    material: i,
                    texture: t,
                    textures,
                })
        });
    meshes.chain(maps)
}

/// Cameras, images, the pool and the [`QuadraySystems::Render`] systems.
#[derive(Default)]
pub struct SchedPlugin;

impl Plugin for SchedPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<QuadraySettings>()
            .init_resource::<RenderStatus>();
        app.add_systems(
            PostUpdate,
            (resize_pool, trace_frames)
                .chain()
                .in_set(QuadraySystems::Render),
        );
    }
}

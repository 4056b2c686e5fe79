//! The ECS glue: components, resources, system sets and plugins. Thin by design: every
//! system calls the plain-data APIs of the crates.
//!
//! Order (all in `PostUpdate`, after transform propagation, so `GlobalTransform`s are
//! current): [`QuadraySystems::Rebuild`] then [`QuadraySystems::Render`].

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use bevy_app::{App, Plugin, PluginGroup, PluginGroupBuilder, PostUpdate};
use bevy_ecs::prelude::*;
use bevy_transform::components::GlobalTransform;
use bevy_transform::{TransformPlugin, TransformSystems};
use glam::Vec3;
use quadray_accel::{KdSettings, KdTree, Mesh};
use quadray_kernel::{Camera, Instance, Kernel, KernelSelection, Scene};
use quadray_sched::{render_frame, RenderSettings, WorkerPool};
use quadray_shade::{Light, LightKind, Material, ShadingScene, Texture};

/// System sets, in the order they run.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum QuadraySystems {
    /// After this: every [`TraceMesh`] has an up-to-date tree in [`TreeCache`]; trees of
    /// removed meshes are gone.
    Rebuild,
    /// After this: every [`TraceCamera`] holds this frame's [`RenderedImage`].
    Render,
}

/// Mesh geometry, shared by every [`MeshInstance`] that points at this entity. Changing it
/// rebuilds its tree (change detection); moving instances never does.
#[derive(Component, Clone, Debug)]
pub struct TraceMesh(pub Arc<Mesh>);

/// Places the [`TraceMesh`] of another entity with this entity's `GlobalTransform`.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq)]
pub struct MeshInstance(pub Entity);

/// A light. Point and spot lights take their position from the entity's
/// `GlobalTransform` when it has one.
#[derive(Component, Clone, Copy, Debug)]
pub struct TraceLight(pub Light);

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

/// The kernel a camera renders with; change it at any frame.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TraceKernel(pub Kernel);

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
}

/// Materials and textures that meshes' material ids index.
#[derive(Resource, Clone, Debug, Default)]
pub struct TraceMaterials {
    /// Materials.
    pub materials: Vec<Material>,
    /// Textures.
    pub textures: Vec<Texture>,
}

/// Render settings.
#[derive(Resource, Clone, Debug)]
pub struct QuadraySettings {
    /// Worker threads (2 by default); the pool is restarted when this changes.
    pub workers: usize,
    /// Frame settings.
    pub render: RenderSettings,
    /// Tree build settings.
    pub build: KdSettings,
    /// Keep depth images.
    pub depth: bool,
    /// Ambient radiance.
    pub ambient: Vec3,
    /// Background radiance.
    pub background: Vec3,
}

impl Default for QuadraySettings {
    fn default() -> Self {
        QuadraySettings {
            workers: 2,
            render: RenderSettings::default(),
            build: KdSettings::FAST,
            depth: false,
            ambient: Vec3::splat(0.06),
            background: Vec3::new(0.55, 0.65, 0.8),
        }
    }
}

/// Trees by mesh entity, with counters tests and apps can read.
#[derive(Resource, Default)]
pub struct TreeCache {
    /// Tree per mesh entity.
    pub trees: HashMap<Entity, Arc<KdTree>>,
    /// Trees built since start.
    pub rebuilds: u64,
    /// Build time of the last frame's rebuilds, milliseconds.
    pub last_rebuild_ms: f64,
}

/// The persistent worker pool.
#[derive(Resource)]
pub struct RenderPool(pub WorkerPool);

/// The last frame's error, if any (a failed job ends the frame; the app sees it here).
#[derive(Resource, Default, Debug)]
pub struct RenderStatus {
    /// Error of the last frame.
    pub error: Option<String>,
    /// Frames rendered.
    pub frames: u64,
    /// Time to gather the top level (instances, lights, shading data) last frame, ms.
    pub top_level_ms: f64,
    /// Time tracing and shading every camera last frame, ms.
    pub render_ms: f64,
}

/// Frees the trees of removed meshes. Runs before rebuilds, so re-adding in the same
/// frame works.
pub fn drop_removed_trees(mut removed: RemovedComponents<TraceMesh>, mut cache: ResMut<TreeCache>) {
    for e in removed.read() {
        cache.trees.remove(&e);
    }
}

/// Rebuilds the tree of every mesh whose geometry changed, several in parallel.
pub fn rebuild_dirty_trees(meshes: Query<(Entity, &TraceMesh), Changed<TraceMesh>>, settings: Res<QuadraySettings>, mut cache: ResMut<TreeCache>) {
    let dirty: Vec<(Entity, Arc<Mesh>)> = meshes.iter().map(|(e, m)| (e, m.0.clone())).collect();
    if dirty.is_empty() {
        cache.last_rebuild_ms = 0.0;
        return;
    }
    let start = Instant::now();
    let build = settings.build;
    let threads = settings.workers.max(1).min(dirty.len());
    let built: Vec<(Entity, Arc<KdTree>)> = std::thread::scope(|s| {
        let chunks: Vec<_> = dirty.chunks(dirty.len().div_ceil(threads)).collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|c| s.spawn(move || c.iter().map(|(e, m)| (*e, Arc::new(KdTree::build_with(m, &build)))).collect::<Vec<_>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().unwrap_or_default()).collect()
    });
    cache.rebuilds += built.len() as u64;
    for (e, t) in built {
        cache.trees.insert(e, t);
    }
    cache.last_rebuild_ms = start.elapsed().as_secs_f64() * 1e3;
}

/// Restarts the pool when the worker count changed.
pub fn resize_pool(settings: Res<QuadraySettings>, pool: Option<ResMut<RenderPool>>, mut commands: Commands, mut status: ResMut<RenderStatus>) {
    let want = settings.workers;
    if pool.as_ref().is_some_and(|p| p.0.workers() == want) {
        return;
    }
    match WorkerPool::new(want) {
        Ok(p) => commands.insert_resource(RenderPool(p)),
        Err(e) => status.error = Some(e.to_string()),
    }
}

/// Builds the top level from instances and renders every camera.
#[allow(clippy::type_complexity)]
pub fn trace_frames(
    meshes: Query<&TraceMesh>,
    instances: Query<(&MeshInstance, &GlobalTransform)>,
    lights: Query<(&TraceLight, Option<&GlobalTransform>)>,
    mut cameras: Query<(&TraceCamera, &GlobalTransform, Option<&TraceKernel>, &mut RenderedImage)>,
    cache: Res<TreeCache>,
    materials: Res<TraceMaterials>,
    settings: Res<QuadraySettings>,
    pool: Option<Res<RenderPool>>,
    mut status: ResMut<RenderStatus>,
) {
    let Some(pool) = pool else { return };
    let t0 = Instant::now();
    // Top level: one instance per entity whose mesh has a tree.
    let mut index: HashMap<Entity, usize> = HashMap::new();
    let mut trees = Vec::new();
    let mut mesh_data = Vec::new();
    let mut placed = Vec::new();
    for (inst, xf) in &instances {
        let (Some(tree), Ok(mesh)) = (cache.trees.get(&inst.0), meshes.get(inst.0)) else { continue };
        let m = *index.entry(inst.0).or_insert_with(|| {
            trees.push(tree.clone());
            mesh_data.push(mesh.0.clone());
            trees.len() - 1
        });
        let w = xf.affine();
        if w.matrix3.determinant() != 0.0 && w.is_finite() {
            placed.push(Instance { mesh: m, world_from_object: w });
        }
    }
    let scene = match Scene::new(trees, &placed) {
        Ok(s) => s,
        Err(e) => {
            status.error = Some(e.to_string());
            return;
        }
    };
    let lights: Vec<Light> = lights
        .iter()
        .map(|(l, xf)| {
            let mut l = l.0;
            if let Some(xf) = xf {
                let p = xf.translation();
                match &mut l.kind {
                    LightKind::Point { position } | LightKind::Spot { position, .. } => *position = p,
                    LightKind::Directional { .. } => {}
                }
            }
            l
        })
        .collect();
    let shading = ShadingScene {
        meshes: mesh_data,
        materials: materials.materials.clone(),
        textures: materials.textures.clone(),
        lights,
        ambient: settings.ambient,
        background: settings.background,
    };
    let mut render = settings.render;
    render.depth = settings.depth;
    render.shade.scene_diagonal = scene.bounds().diagonal().max(1e-3);
    status.error = None;
    status.top_level_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    for (cam, xf, kernel, mut image) in &mut cameras {
        let eye = xf.translation();
        let camera = Camera { eye, target: eye + xf.forward().as_vec3(), up: xf.up().as_vec3(), vfov_deg: cam.vfov_deg };
        let rays = match camera.primary_rays(cam.width, cam.height) {
            Ok(r) => r,
            Err(e) => {
                status.error = Some(e.to_string());
                continue;
            }
        };
        let k = kernel.map(|k| k.0).unwrap_or_default();
        let sel = KernelSelection::new(k).unwrap_or_else(|| KernelSelection::portable(k));
        match render_frame(&pool.0, sel, &scene, &shading, &rays, &render) {
            Ok(f) => {
                *image = RenderedImage { width: f.width, height: f.height, rgba8: f.rgba8, depth: f.depth, seconds: f.seconds };
            }
            Err(e) => status.error = Some(e.to_string()),
        }
    }
    status.render_ms = t1.elapsed().as_secs_f64() * 1e3;
    status.frames += 1;
}

/// Acceleration structures: the tree cache and its rebuild systems.
#[derive(Default)]
pub struct AccelPlugin;
impl Plugin for AccelPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<TreeCache>();
        if !app.is_plugin_added::<TransformPlugin>() {
            app.add_plugins(TransformPlugin);
        }
        // Rebuild after transforms propagate; render after rebuilds (SchedPlugin).
        app.configure_sets(PostUpdate, (QuadraySystems::Rebuild, QuadraySystems::Render).chain().after(TransformSystems::Propagate));
        app.add_systems(PostUpdate, (drop_removed_trees, rebuild_dirty_trees).chain().in_set(QuadraySystems::Rebuild));
    }
}

/// Shading data: materials and textures.
#[derive(Default)]
pub struct ShadePlugin;
impl Plugin for ShadePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<TraceMaterials>();
    }
}

/// Frame scheduling: settings, the worker pool and the render system.
#[derive(Default)]
pub struct SchedPlugin;
impl Plugin for SchedPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<QuadraySettings>().init_resource::<RenderStatus>();
        app.add_systems(PostUpdate, (resize_pool, trace_frames).chain().in_set(QuadraySystems::Render));
    }
}

/// Everything quadray adds to an app.
pub struct QuadrayPlugins;
impl PluginGroup for QuadrayPlugins {
    fn build(self) -> PluginGroupBuilder {
        PluginGroupBuilder::start::<Self>().add(AccelPlugin).add(ShadePlugin).add(SchedPlugin)
    }
}

/// Spawns a loaded glTF scene: one entity per mesh, one per instance, lights and the first
/// camera (if any, with the given image size); materials go into [`TraceMaterials`].
pub fn spawn_gltf(world: &mut World, data: quadray_gltf::GltfScene, width: u32, height: u32) -> Vec<Entity> {
    let mesh_entities: Vec<Entity> = data.meshes.into_iter().map(|m| world.spawn(TraceMesh(Arc::new(m))).id()).collect();
    let mut out = mesh_entities.clone();
    for inst in &data.instances {
        let t = bevy_transform::components::Transform::from_matrix(glam::Mat4::from(inst.world_from_object));
        out.push(world.spawn((MeshInstance(mesh_entities[inst.mesh]), t)).id());
    }
    for l in data.lights {
        out.push(world.spawn(TraceLight(l)).id());
    }
    if let Some(c) = data.cameras.first() {
        let t = bevy_transform::components::Transform::from_translation(c.camera.eye).looking_at(c.camera.target, c.camera.up);
        out.push(world.spawn((TraceCamera { vfov_deg: c.camera.vfov_deg, width, height }, TraceKernel::default(), RenderedImage::default(), t)).id());
    }
    let mut mats = world.get_resource_or_insert_with(TraceMaterials::default);
    mats.materials = data.materials;
    mats.textures = data.textures;
    out
}

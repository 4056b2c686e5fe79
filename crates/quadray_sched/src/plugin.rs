//! The frame scheduler's ECS glue: cameras, rendered images, the persistent worker pool
//! and the render system. Behind the default `plugin` feature.

use std::collections::HashMap;
use std::time::Instant;

use bevy_app::{App, Plugin, PostUpdate};
use bevy_ecs::prelude::*;
use bevy_transform::components::GlobalTransform;
use quadray_accel::plugin::{MeshInstance, QuadraySystems, TraceMesh, TreeCache};
use quadray_kernel::plugin::TraceKernel;
use quadray_kernel::{Camera, Instance, KernelSelection, Scene};
use quadray_shade::plugin::{ShadeEnvironment, TraceLight, TraceMaterials};
use quadray_shade::{Light, LightKind, ShadingScene};

use crate::{Frame, RenderSettings, WorkerPool, WorkerTime, render_frame_into};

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
    /// Worker threads (2 by default); the pool is restarted when this changes.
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

/// The last frame's outcome (a failed job ends the frame; the app sees it here).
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
        Err(e) => status.error = Some(e.to_string()),
    }
}

/// Builds the top level from instances and renders every camera.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
pub fn trace_frames(
    meshes: Query<&TraceMesh>,
    instances: Query<(&MeshInstance, &GlobalTransform)>,
    lights: Query<(&TraceLight, Option<&GlobalTransform>)>,
    mut cameras: Query<(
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
) {
    let Some(pool) = pool else { return };
    let t0 = Instant::now();
    // Top level: one instance per entity whose mesh has a tree.
    let mut index: HashMap<Entity, usize> = HashMap::new();
    let mut trees = Vec::new();
    let mut mesh_data = Vec::new();
    let mut placed = Vec::new();
    for (inst, xf) in &instances {
        let (Some(tree), Ok(mesh)) = (cache.trees.get(&inst.0), meshes.get(inst.0)) else {
            continue;
        };
        let m = *index.entry(inst.0).or_insert_with(|| {
            trees.push(tree.clone());
            mesh_data.push(mesh.0.clone());
            trees.len() - 1
        });
        let w = xf.affine();
        if w.matrix3.determinant() != 0.0 && w.is_finite() {
            placed.push(Instance {
                mesh: m,
                world_from_object: w,
            });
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
                    LightKind::Point { position } | LightKind::Spot { position, .. } => {
                        *position = p
                    }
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
        ambient: env.ambient,
        background: env.background,
    };
    let mut render = settings.render;
    render.depth = settings.depth;
    render.shade.scene_diagonal = scene.bounds().diagonal().max(1e-3);
    status.error = cache.failed_builds.first().map(|(e, msg)| {
        format!(
            "the kd-tree build of {} mesh(es) panicked (mesh {e}: {msg}); each keeps its previous tree, if it had one",
            cache.failed_builds.len()
        )
    });
    status.top_level_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    status.worker_time = WorkerTime::default();
    for (cam, xf, kernel, mut image) in &mut cameras {
        let eye = xf.translation();
        let camera = Camera {
            eye,
            target: eye + xf.forward().as_vec3(),
            up: xf.up().as_vec3(),
            vfov_deg: cam.vfov_deg,
        };
        let rays = match camera.primary_rays(cam.width, cam.height) {
            Ok(r) => r,
            Err(e) => {
                status.error = Some(e.to_string());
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
            Err(e) => status.error = Some(e.to_string()),
        }
        spares.push(f);
    }
    // The spares of cameras that are gone are freed.
    spares.truncate(cameras.iter().count());
    status.render_ms = t1.elapsed().as_secs_f64() * 1e3;
    status.frames += 1;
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

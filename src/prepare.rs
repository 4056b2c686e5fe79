//! From loaded scene data to what the kernels and shading take: trees built, instances
//! placed, shading data gathered. Plain functions, no ECS.

use std::sync::Arc;
use std::time::Instant;

use glam::Vec3;
use quadray_accel::{Aabb, BuildStats, KdSettings, KdTree, Mesh};
use quadray_gltf::GltfScene;
use quadray_kernel::{Camera, Instance, Scene, SceneError};
use quadray_shade::{Light, ShadingScene};

/// How instances become trees.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Every instance baked into one world-space mesh and one tree (fastest to trace; what
    /// the benchmarks use, as Embree's driver does with its triangle soup).
    Flatten,
    /// One tree per mesh, placed by instances (what the ECS does).
    Instanced,
}

/// A scene ready to trace and shade.
#[derive(Clone, Debug)]
pub struct PreparedScene {
    /// Trees and instances.
    pub scene: Scene,
    /// Meshes, materials, textures, lights.
    pub shading: ShadingScene,
    /// World bounds.
    pub bounds: Aabb,
    /// Build figures of each tree.
    pub build_stats: Vec<BuildStats>,
    /// Wall time of all builds, milliseconds.
    pub build_ms: f64,
    /// The file's first camera, if any.
    pub camera: Option<Camera>,
}

/// Builds the trees of `data`, on every core, and gathers its shading data.
///
/// # Errors
/// [`SceneError`] if an instance has a transform that is not invertible or names a mesh
/// that does not exist, or a mesh fails [`Mesh::check`] (the loader gives neither; data
/// edited after loading can).
pub fn prepare(
    data: GltfScene,
    layout: Layout,
    settings: &KdSettings,
) -> Result<PreparedScene, SceneError> {
    let start = Instant::now();
    data.check()?;
    let bounds = data.bounds();
    let camera = data.cameras.first().map(|c| c.camera);
    let (meshes, instances): (Vec<Mesh>, Vec<Instance>) = match layout {
        Layout::Flatten => (
            vec![data.flatten()],
            vec![Instance {
                mesh: 0,
                world_from_object: glam::Affine3A::IDENTITY,
            }],
        ),
        Layout::Instanced => (
            data.meshes.clone(),
            data.instances
                .iter()
                .map(|i| Instance {
                    mesh: i.mesh,
                    world_from_object: i.world_from_object,
                })
                .collect(),
        ),
    };
    // Loading is a one-off wait: every core builds (the trees do not depend on it).
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let trees: Vec<Arc<KdTree>> = meshes
        .iter()
        .map(|m| Arc::new(KdTree::build_parallel(m, settings, threads)))
        .collect();
    let build_stats = trees.iter().map(|t| t.stats().clone()).collect();
    let build_ms = start.elapsed().as_secs_f64() * 1e3;
    let scene = Scene::new(trees, &instances)?;
    let shading = ShadingScene {
        meshes: meshes.into_iter().map(Arc::new).collect(),
        materials: data.materials,
        textures: data.textures,
        lights: data.lights,
        ambient: Vec3::splat(0.06),
        background: Vec3::new(0.55, 0.65, 0.8),
    };
    Ok(PreparedScene {
        scene,
        shading,
        bounds,
        build_stats,
        build_ms,
        camera,
    })
}

/// A camera that frames `bounds` from the front, above and to the right.
pub fn framing_camera(bounds: &Aabb, vfov_deg: f32) -> Camera {
    let c = if bounds.is_empty() {
        Vec3::ZERO
    } else {
        bounds.center()
    };
    // A fixed size only for a box of none (empty, or a single point): a floor would
    // frame a scene much smaller than it as a speck.
    let r = bounds.diagonal() * 0.5;
    let r = if r > 0.0 { r } else { 1e-3 };
    let dist = r / (vfov_deg.to_radians() * 0.5).tan().max(1e-3) * 1.1;
    let dir = Vec3::new(0.55, 0.4, 0.75).normalize();
    Camera {
        eye: c + dir * dist,
        target: c,
        up: Vec3::Y,
        vfov_deg,
    }
}

/// A white point light at `position` whose irradiance is about pi (so a white Lambert
/// surface facing it shows about 1) at the centre of `bounds`.
pub fn scene_light(position: Vec3, bounds: &Aabb) -> Light {
    // A light at the centre is given the irradiance there of one half the scene's
    // diagonal away (of one unit for a box of no size).
    let d2 = (position - bounds.center()).length_squared();
    let half = bounds.diagonal() * 0.5;
    let d2 = if d2 > 0.0 {
        d2
    } else if half > 0.0 {
        half * half
    } else {
        1.0
    };
    Light::point(position, std::f32::consts::PI * d2)
}

//! The acceleration structure's ECS glue: mesh components, the tree cache, and the
//! systems that keep it current by change detection. Behind the default `plugin` feature.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use bevy_app::{App, Plugin, PostUpdate};
use bevy_ecs::prelude::*;
use bevy_transform::{TransformPlugin, TransformSystems};

use crate::{KdSettings, KdTree, Mesh, MeshError};

/// System sets of all quadray plugins, in the order they run (all in `PostUpdate`, after
/// transform propagation, so `GlobalTransform`s are current).
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum QuadraySystems {
    /// After this: every [`TraceMesh`] has an up-to-date tree in [`TreeCache`]; trees of
    /// removed meshes are gone.
    Rebuild,
    /// After this: every camera holds this frame's image (see `quadray_sched`).
    Render,
}

/// Mesh geometry, shared by every [`MeshInstance`] that points at this entity. Changing it
/// rebuilds its tree (change detection); moving instances never does.
#[derive(Component, Clone, Debug)]
pub struct TraceMesh(pub Arc<Mesh>);

/// Places the [`TraceMesh`] of another entity with this entity's `GlobalTransform`.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq)]
pub struct MeshInstance(pub Entity);

/// Marks a [`TraceMesh`] whose geometry changes most frames: its tree is built with
/// [`AccelSettings::rebuild`] (quick builds, shallower trees) instead of
/// [`AccelSettings::build`].
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Deforming;

/// How trees are built.
#[derive(Resource, Clone, Copy, Debug)]
pub struct AccelSettings {
    /// Builder settings for meshes (FAST by default), in the frame they appear or change.
    pub build: KdSettings,
    /// Builder settings for [`Deforming`] meshes (REBUILD by default).
    pub rebuild: KdSettings,
    /// Threads for rebuilds: several changed meshes are built at once, and when fewer
    /// meshes than threads changed, each is built on its share of them
    /// ([`KdTree::build_parallel`]). 1 builds everything on the schedule's thread.
    pub threads: usize,
    /// Builder settings for the second tree of a mesh that stays unchanged (QUALITY by
    /// default; `None` keeps the first tree): built on a background thread, one batch of
    /// meshes at a time ([`REFINE_BATCH_TRIANGLES`]), and swapped in when done, so that a
    /// static scene traces through its best trees without waiting for them. Not for
    /// [`Deforming`] meshes.
    pub refine: Option<KdSettings>,
    /// Frames a mesh stays unchanged before its refined tree is started, so that a mesh
    /// edited every few frames does not keep a background build busy.
    pub refine_after: u32,
}

impl Default for AccelSettings {
    fn default() -> Self {
        AccelSettings {
            build: KdSettings::FAST,
            rebuild: KdSettings::REBUILD,
            threads: 2,
            refine: Some(KdSettings::QUALITY),
            refine_after: 30,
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
    /// Meshes whose build panicked in the last frame's rebuilds, with the panic's message:
    /// a bug in the builder. Each has no tree (and is not drawn) until it changes again.
    pub failed_builds: Vec<(Entity, String)>,
    /// Meshes that fail [`Mesh::check`] (a [`TraceMesh`] whose public fields were edited
    /// into an index past the vertices, or attributes of the wrong length), with why. Each
    /// has no tree and is not drawn until it changes into a valid mesh or is removed.
    pub invalid_meshes: HashMap<Entity, MeshError>,
    /// Trees replaced by their mesh's refined tree ([`AccelSettings::refine`]) since start.
    pub refinements: u64,
    /// Meshes still waiting for their refined tree, the one being built among them.
    /// Zero when every unchanged mesh has its refined tree (or refining is off).
    pub unrefined: usize,
    /// Meshes whose refined build panicked (a bug in the builder), with the panic's
    /// message. Each keeps the tree it had.
    pub failed_refinements: Vec<(Entity, String)>,
}

/// The background build of refined trees, and how long each unrefined mesh has gone
/// unchanged. Each rebuild gives its mesh a new generation, and a refined tree is taken
/// only for the generation it was built from.
#[derive(Resource, Default)]
pub struct Refiner {
    /// Per mesh whose tree may still be refined: its generation and frames unchanged.
    waiting: HashMap<Entity, (u64, u32)>,
    next_generation: u64,
    job: Option<RefineJob>,
}

/// A refined build in flight: its meshes with their generations, and the thread that
/// returns their trees in that order.
struct RefineJob {
    meshes: Vec<(Entity, u64)>,
    thread: std::thread::JoinHandle<Vec<Result<KdTree, String>>>,
}

/// Frees the trees of removed meshes. Runs before rebuilds, so re-adding in the same
/// frame works.
pub fn drop_removed_trees(
    mut removed: RemovedComponents<TraceMesh>,
    mut cache: ResMut<TreeCache>,
    mut refiner: ResMut<Refiner>,
) {
    for e in removed.read() {
        cache.trees.remove(&e);
        cache.invalid_meshes.remove(&e);
        refiner.waiting.remove(&e);
    }
}

/// Rebuilds the tree of every mesh whose geometry changed, several in parallel.
pub fn rebuild_dirty_trees(
    meshes: Query<(Entity, &TraceMesh, Has<Deforming>), Changed<TraceMesh>>,
    settings: Res<AccelSettings>,
    mut cache: ResMut<TreeCache>,
    mut refiner: ResMut<Refiner>,
) {
    let mut dirty: Vec<(Entity, Arc<Mesh>, KdSettings)> = Vec::new();
    for (e, m, d) in &meshes {
        // A tree is only ever paired with the mesh it was built over: the old tree of a
        // mesh that changed goes whether or not the new one builds.
        cache.trees.remove(&e);
        // A new generation: a refined build still running for the old geometry is stale.
        refiner.next_generation += 1;
        if d {
            refiner.waiting.remove(&e);
        } else {
            let generation = refiner.next_generation;
            refiner.waiting.insert(e, (generation, 0));
        }
        match m.0.check() {
            Ok(()) => {
                cache.invalid_meshes.remove(&e);
                let preset = if d { settings.rebuild } else { settings.build };
                dirty.push((e, m.0.clone(), preset));
            }
            Err(error) => {
                cache.invalid_meshes.insert(e, error);
            }
        }
    }
    cache.failed_builds.clear();
    if dirty.is_empty() {
        cache.last_rebuild_ms = 0.0;
        return;
    }
    let start = Instant::now();
    let threads = settings.threads.max(1).min(dirty.len());
    // One changed mesh (a deforming character) still gets every thread.
    let per_mesh = (settings.threads.max(1) / dirty.len()).max(1);
    // A panic is caught per mesh, so that one bad build loses no other tree.
    let build_all = |c: &[(Entity, Arc<Mesh>, KdSettings)]| {
        c.iter()
            .map(|(e, m, b)| {
                let tree = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    KdTree::build_parallel(m, b, per_mesh)
                }));
                (*e, tree.map(Arc::new).map_err(panic_message))
            })
            .collect::<Vec<_>>()
    };
    let built = std::thread::scope(|s| {
        let mut chunks = dirty.chunks(dirty.len().div_ceil(threads));
        let first = chunks.next().unwrap_or_default();
        let handles: Vec<_> = chunks.map(|c| s.spawn(move || build_all(c))).collect();
        // The first share is built on this thread, which keeps the builder's buffers from
        // frame to frame (a thread spawned per frame would fault in fresh ones each time).
        let mut out = build_all(first);
        out.extend(handles.into_iter().flat_map(|h| {
            h.join()
                .unwrap_or_else(|p| vec![(Entity::PLACEHOLDER, Err(panic_message(p)))])
        }));
        out
    });
    for (e, tree) in built {
        match tree {
            Ok(t) => {
                cache.rebuilds += 1;
                cache.trees.insert(e, t);
            }
            Err(msg) => cache.failed_builds.push((e, msg)),
        }
    }
    cache.last_rebuild_ms = start.elapsed().as_secs_f64() * 1e3;
}

/// Triangles a refined build takes on at once: the meshes that have waited longest, up to
/// this many triangles (and at least one mesh), are built one after another on one
/// thread, so that a file of hundreds of small meshes is not refined one mesh a frame.
pub const REFINE_BATCH_TRIANGLES: usize = 1 << 17;

/// Swaps in finished refined trees, ages the meshes waiting for theirs and starts the next
/// refined build on its own thread: the meshes that have waited longest (the smallest
/// entities among equals, so that runs repeat), up to [`REFINE_BATCH_TRIANGLES`].
pub fn refine_static_trees(
    meshes: Query<&TraceMesh, Without<Deforming>>,
    settings: Res<AccelSettings>,
    mut cache: ResMut<TreeCache>,
    mut refiner: ResMut<Refiner>,
) {
    let refiner = &mut *refiner;
    cache.failed_refinements.clear();
    if refiner.job.as_ref().is_some_and(|j| j.thread.is_finished()) {
        let job = refiner.job.take().expect("checked above");
        let built = job.thread.join().unwrap_or_else(|p| {
            // The thread catches each build's panic; this is a panic outside them.
            let msg = panic_message(p);
            job.meshes.iter().map(|_| Err(msg.clone())).collect()
        });
        for (&(mesh, generation), tree) in job.meshes.iter().zip(built) {
            // Taken only for the geometry it was built over, and only where a tree still
            // stands (a mesh that failed its check has none).
            let current = refiner.waiting.get(&mesh).map(|w| w.0) == Some(generation);
            if !current || !cache.trees.contains_key(&mesh) {
                continue;
            }
            refiner.waiting.remove(&mesh);
            match tree {
                Ok(tree) => {
                    cache.trees.insert(mesh, Arc::new(tree));
                    cache.refinements += 1;
                }
                Err(msg) => cache.failed_refinements.push((mesh, msg)),
            }
        }
    }
    let Some(preset) = settings.refine else {
        refiner.waiting.clear();
        cache.unrefined = 0;
        return;
    };
    // Meshes without a tree (invalid ones) wait until they change.
    refiner
        .waiting
        .retain(|e, _| cache.trees.contains_key(e) && meshes.contains(*e));
    cache.unrefined = refiner.waiting.len();
    let mut ready: Vec<(Entity, u64, u32)> = if refiner.job.is_none() {
        refiner
            .waiting
            .iter()
            .filter(|(_, w)| w.1 >= settings.refine_after)
            .map(|(e, w)| (*e, w.0, w.1))
            .collect()
    } else {
        Vec::new()
    };
    for w in refiner.waiting.values_mut() {
        w.1 = w.1.saturating_add(1);
    }
    ready.sort_by_key(|&(e, _, frames)| (std::cmp::Reverse(frames), e));
    let mut batch = Vec::new();
    let mut triangles = 0;
    for (e, generation, _) in ready {
        if triangles >= REFINE_BATCH_TRIANGLES {
            break;
        }
        let Ok(m) = meshes.get(e) else { continue };
        triangles += m.0.triangle_count();
        batch.push((e, generation, m.0.clone()));
    }
    if batch.is_empty() {
        return;
    }
    let job_meshes: Vec<(Entity, u64)> = batch.iter().map(|b| (b.0, b.1)).collect();
    let spawned = std::thread::Builder::new()
        .name("quadray-refine".into())
        .spawn(move || {
            batch
                .iter()
                .map(|(_, _, m)| {
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        KdTree::build_parallel(m, &preset, 1)
                    }))
                    .map_err(panic_message)
                })
                .collect()
        });
    match spawned {
        Ok(thread) => {
            refiner.job = Some(RefineJob {
                meshes: job_meshes,
                thread,
            })
        }
        // No thread to be had: these meshes keep their first trees and are not tried again.
        Err(e) => {
            for (mesh, _) in job_meshes {
                refiner.waiting.remove(&mesh);
                cache
                    .failed_refinements
                    .push((mesh, format!("no thread for the refined build: {e}")));
            }
        }
    }
}

/// The message of a caught panic.
fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// Trees for meshes: [`TreeCache`], [`AccelSettings`] and the [`QuadraySystems::Rebuild`]
/// systems. Adds bevy's `TransformPlugin` when the app has none.
#[derive(Default)]
pub struct AccelPlugin;

impl Plugin for AccelPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<TreeCache>()
            .init_resource::<AccelSettings>()
            .init_resource::<Refiner>();
        if !app.is_plugin_added::<TransformPlugin>() {
            app.add_plugins(TransformPlugin);
        }
        // Rebuild after transforms propagate; render after rebuilds.
        app.configure_sets(
            PostUpdate,
            (QuadraySystems::Rebuild, QuadraySystems::Render)
                .chain()
                .after(TransformSystems::Propagate),
        );
        app.add_systems(
            PostUpdate,
            (drop_removed_trees, rebuild_dirty_trees, refine_static_trees)
                .chain()
                .in_set(QuadraySystems::Rebuild),
        );
    }
}

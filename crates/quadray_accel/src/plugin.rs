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
    /// Builder settings for meshes (FAST by default).
    pub build: KdSettings,
    /// Builder settings for [`Deforming`] meshes (REBUILD by default).
    pub rebuild: KdSettings,
    /// Threads for rebuilds: several changed meshes are built at once, and when fewer
    /// meshes than threads changed, each is built on its share of them
    /// ([`KdTree::build_parallel`]). 1 builds everything on the schedule's thread.
    pub threads: usize,
}

impl Default for AccelSettings {
    fn default() -> Self {
        AccelSettings {
            build: KdSettings::FAST,
            rebuild: KdSettings::REBUILD,
            threads: 2,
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
}

/// Frees the trees of removed meshes. Runs before rebuilds, so re-adding in the same
/// frame works.
pub fn drop_removed_trees(mut removed: RemovedComponents<TraceMesh>, mut cache: ResMut<TreeCache>) {
    for e in removed.read() {
        cache.trees.remove(&e);
        cache.invalid_meshes.remove(&e);
    }
}

/// Rebuilds the tree of every mesh whose geometry changed, several in parallel.
pub fn rebuild_dirty_trees(
    meshes: Query<(Entity, &TraceMesh, Has<Deforming>), Changed<TraceMesh>>,
    settings: Res<AccelSettings>,
    mut cache: ResMut<TreeCache>,
) {
    let mut dirty: Vec<(Entity, Arc<Mesh>, KdSettings)> = Vec::new();
    for (e, m, d) in &meshes {
        // A tree is only ever paired with the mesh it was built over: the old tree of a
        // mesh that changed goes whether or not the new one builds.
        cache.trees.remove(&e);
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
            .init_resource::<AccelSettings>();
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
            (drop_removed_trees, rebuild_dirty_trees)
                .chain()
                .in_set(QuadraySystems::Rebuild),
        );
    }
}

//! A shorter soak than `examples/dynamic.rs --no-output --frames 10000`: moving instances,
//! a deforming mesh rebuilt every frame, moving lights and kernel swaps, with resident
//! memory checked for growth. Its own test binary, so no other test shares the process.

use std::sync::Arc;

use bevy_app::App;
use bevy_ecs::prelude::*;
use bevy_transform::components::Transform;
use glam::Vec3;
use quadray::accel::Mesh;
use quadray::plugin::{MeshInstance, RenderStatus, TreeCache, spawn_gltf};
use quadray::prelude::*;

fn resident_kib() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map(|p| p * 4)
        .unwrap_or(0)
}

fn wobble(t: f32) -> Mesh {
    let mut tris = Vec::new();
    for i in 0..40 {
        for j in 0..20 {
            let p = |a: f32, b: f32| Vec3::new(a * 0.1, 1.5 + 0.2 * (a + b + t).sin(), b * 0.1);
            let (a, b) = (i as f32, j as f32);
            tris.push([p(a, b), p(a + 1.0, b), p(a, b + 1.0)]);
            tris.push([p(a + 1.0, b), p(a + 1.0, b + 1.0), p(a, b + 1.0)]);
        }
    }
    Mesh::from_soup(&tris)
}

#[test]
fn frames_run_without_error_and_memory_stays_flat() {
    let mut app = App::new();
    app.add_plugins(QuadrayPlugins);
    let data =
        quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    spawn_gltf(app.world_mut(), data, 64, 48, quadray::Layout::Instanced).unwrap();
    let blob = app
        .world_mut()
        .spawn((TraceMesh(Arc::new(wobble(0.0))), quadray::plugin::Deforming))
        .id();
    app.world_mut()
        .spawn((MeshInstance(blob), Transform::default()));
    let (frames, warm) = (600u32, 200u32);
    let mut at_warm = 0;
    for f in 0..frames {
        let t = f as f32 * 0.05;
        let world = app.world_mut();
        let mut q = world.query_filtered::<&mut Transform, With<MeshInstance>>();
        for mut tr in q.iter_mut(world) {
            tr.rotate_y(0.01);
        }
        if let Some(mut m) = world.get_mut::<TraceMesh>(blob) {
            m.0 = Arc::new(wobble(t));
        }
        let mut q = world.query::<&mut TraceLight>();
        for mut l in q.iter_mut(world) {
            if let quadray::shade::LightKind::Point { position } = &mut l.0.kind {
                *position = Vec3::new(3.0 * t.cos(), 5.0, 3.0 * t.sin());
            }
        }
        if f % 25 == 0 {
            let mut q = world.query::<&mut TraceKernel>();
            for mut k in q.iter_mut(world) {
                k.0 = k.0.next();
            }
        }
        app.update();
        assert_eq!(
            app.world().resource::<RenderStatus>().error,
            None,
            "frame {f}"
        );
        if f == warm {
            at_warm = resident_kib();
        }
    }
    let end = resident_kib();
    let rebuilds = app.world().resource::<TreeCache>().rebuilds;
    println!(
        "resident {at_warm} KiB at frame {warm}, {end} KiB at frame {frames}; {rebuilds} tree builds"
    );
    assert!(
        rebuilds >= frames as u64,
        "the deforming mesh was not rebuilt every frame"
    );
    assert!(
        (end as f64) < at_warm as f64 * 1.05 + 1024.0,
        "resident memory grew from {at_warm} to {end} KiB"
    );
}

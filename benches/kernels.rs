//! Criterion benches of the kernels and the builder on the built-in default scene (no outside
//! files): each checks its answer against mono or brute force before timing.
//!
//! `cargo bench -p quadray_bench` (add `-- --save-baseline NAME` / `--baseline NAME` to
//! compare runs).

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;
use quadray::accel::{KdSettings, KdTree, Mesh};
use quadray::default_scene::deforming_blob;
use quadray::kernel::{
    HitBatch, Kernel, KernelSelection, RayBatch, Scene, intersect_batch, occluded_batch,
};
use quadray::sched::{fill_primary, packet_order, tiles};

fn scene() -> (quadray::PreparedScene, quadray::kernel::PrimaryRays) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/default.glb");
    let p = quadray::prepare(
        quadray::gltf::load(path).expect("default scene"),
        quadray::Layout::Flatten,
        &KdSettings::default(),
    )
    .expect("prepare");
    let rays = p
        .camera
        .expect("camera")
        .primary_rays(256, 256)
        .expect("rays");
    (p, rays)
}

/// All primary rays of the image in packet order for `sel`, as one batch per tile.
fn batches(sel: KernelSelection, rays: &quadray::kernel::PrimaryRays) -> Vec<RayBatch> {
    tiles(rays.width(), rays.height(), 32)
        .iter()
        .map(|t| {
            let order = packet_order(t, sel.footprint());
            let mut b = RayBatch::default();
            fill_primary(&mut b, rays, t, &order);
            b
        })
        .collect()
}

fn bench_kernels(c: &mut Criterion) {
    let (p, rays) = scene();
    let mono = KernelSelection::new(Kernel::Mono).expect("mono");
    let mut g = c.benchmark_group("primary 256x256, default scene");
    for k in std::iter::once(Kernel::Mono).chain(Kernel::PACKETS) {
        let Some(sel) = KernelSelection::new(k) else {
            eprintln!("not run: {} (this CPU lacks the width)", k.name());
            continue;
        };
        let bs = batches(sel, &rays);
        let mut hits = HitBatch::default();
        // Check before timing: every ray's t equals mono's.
        let mut ref_hits = HitBatch::default();
        for b in &bs {
            intersect_batch(sel, &p.scene, b, &mut hits);
            intersect_batch(mono, &p.scene, b, &mut ref_hits);
            assert_eq!(hits.t, ref_hits.t, "{} disagrees with mono", k.name());
        }
        g.bench_function(k.name(), |bench| {
            bench.iter(|| {
                for b in &bs {
                    intersect_batch(sel, black_box(&p.scene), black_box(b), &mut hits);
                }
            })
        });
        let mut occ = Vec::new();
        g.bench_function(format!("{} occluded", k.name()), |bench| {
            bench.iter(|| {
                for b in &bs {
                    occluded_batch(sel, black_box(&p.scene), black_box(b), &mut occ);
                }
            })
        });
    }
    g.finish();
}

fn bench_build(c: &mut Criterion) {
    let (p, _) = scene();
    let mesh = p.shading.meshes[0].clone();
    for (name, s) in [
        ("fast", KdSettings::FAST),
        ("balanced", KdSettings::BALANCED),
        ("quality", KdSettings::QUALITY),
    ] {
        let t = KdTree::build_with(&mesh, &s);
        t.validate(&mesh).expect("valid tree");
        let scene = Scene::from_tree(Arc::new(t));
        assert!(scene.bounds().diagonal() > 0.0);
        c.bench_function(
            &format!("build {name}, {} triangles", mesh.triangle_count()),
            |b| b.iter(|| KdTree::build_with(black_box(&mesh), &s)),
        );
    }
}

/// The deforming mesh of `dynamic` rebuilt with REBUILD, as the ECS does every frame, on one
/// thread (the target: 100k triangles in at most 100 ms) and on two (the ECS
/// default). Each iteration builds the next of 8 phases, so no two builds in a row see the
/// same vertices.
fn bench_rebuild(c: &mut Criterion) {
    let mut g = c.benchmark_group("rebuild");
    g.sample_size(20);
    for triangles in [10_000, 100_000] {
        let phases: Vec<Mesh> = (0..8)
            .map(|i| deforming_blob(triangles, i as f32 * 0.4, Vec3::ZERO, 1.0))
            .collect();
        for m in &phases {
            let one = KdTree::build_with(m, &KdSettings::REBUILD);
            one.validate(m).expect("valid tree");
            let two = KdTree::build_parallel(m, &KdSettings::REBUILD, 2);
            assert_eq!(one.nodes(), two.nodes(), "two threads built another tree");
        }
        for threads in [1, 2] {
            let mut next = 0;
            g.bench_function(format!("{triangles} triangles, {threads} thread(s)"), |b| {
                b.iter(|| {
                    next = (next + 1) % phases.len();
                    KdTree::build_parallel(black_box(&phases[next]), &KdSettings::REBUILD, threads)
                })
            });
        }
    }
    g.finish();
}

/// 1,000 placed copies of one mesh of the default scene (a 10x10x10 grid of rotated,
/// scaled instances), seen from a corner: the top-level structure over instances at work.
fn bench_instances(c: &mut Criterion) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/default.glb");
    let data = quadray::gltf::load(path).expect("default scene");
    let tree = Arc::new(KdTree::build(&data.meshes[1]));
    let size = tree.bounds().diagonal();
    let mut instances = Vec::new();
    for i in 0..1000 {
        let at = glam::Vec3::new((i % 10) as f32, (i / 10 % 10) as f32, (i / 100) as f32);
        instances.push(quadray::kernel::Instance {
            mesh: 0,
            world_from_object: glam::Affine3A::from_scale_rotation_translation(
                glam::Vec3::splat(0.6 + 0.04 * (i % 7) as f32),
                glam::Quat::from_rotation_y(i as f32 * 0.7),
                at * size * 1.2,
            ),
        });
    }
    let scene = Scene::new(vec![tree], &instances).expect("scene");
    let b = scene.bounds();
    let rays = quadray::kernel::Camera {
        eye: b.max + (b.max - b.min) * 0.2,
        target: b.center(),
        up: glam::Vec3::Y,
        vfov_deg: 50.0,
    }
    .primary_rays(256, 256)
    .expect("rays");
    let mono = KernelSelection::new(Kernel::Mono).expect("mono");
    let mut g = c.benchmark_group("primary 256x256, 1000 instances");
    for k in [Kernel::Mono, Kernel::Packet16] {
        let Some(sel) = KernelSelection::new(k) else {
            eprintln!("not run: {} (this CPU lacks the width)", k.name());
            continue;
        };
        let bs = batches(sel, &rays);
        let (mut hits, mut ref_hits) = (HitBatch::default(), HitBatch::default());
        for b in &bs {
            intersect_batch(sel, &scene, b, &mut hits);
            intersect_batch(mono, &scene, b, &mut ref_hits);
            assert_eq!(hits.t, ref_hits.t, "{} disagrees with mono", k.name());
        }
        g.bench_function(k.name(), |bench| {
            bench.iter(|| {
                for b in &bs {
                    intersect_batch(sel, black_box(&scene), black_box(b), &mut hits);
                }
            })
        });
    }
    g.finish();
    c.bench_function("scene of 1000 instances (top-level build)", |bench| {
        bench.iter(|| Scene::new(vec![scene.trees()[0].clone()], black_box(&instances)))
    });
}

criterion_group!(
    benches,
    bench_kernels,
    bench_build,
    bench_rebuild,
    bench_instances
);
criterion_main!(benches);

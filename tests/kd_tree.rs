//! The kd-tree against brute force on the shared scenes (closest hits, and the shadow rays
//! of CONVENTIONS.md for any-hit), `validate()` on degenerate
//! inputs for every preset, and the default scene's depth image against brute force.

mod common;

use std::sync::Arc;

use glam::Vec3;
use quadray::accel::{KdSettings, KdTree, Mesh};
use quadray::kernel::{
    HitBatch, Kernel, KernelSelection, Ray, RayBatch, Scene, intersect_batch, occluded_batch,
};
use quadray::sched::{RenderSettings, WorkerPool, render_frame};
use quadray::{Layout, prepare};

const PRESETS: [KdSettings; 4] = [
    KdSettings::FAST,
    KdSettings::BALANCED,
    KdSettings::QUALITY,
    KdSettings::REBUILD,
];

#[test]
fn kd_tree_matches_brute_force_on_every_shared_scene_from_its_camera() {
    let mut rng = common::Rng(11);
    for s in common::shared_scenes() {
        let data = quadray::gltf::load(&s.file).unwrap();
        let p = prepare(data, Layout::Flatten, &KdSettings::default()).unwrap();
        p.scene.trees()[0].validate(&p.shading.meshes[0]).unwrap();
        let rays = s.camera.primary_rays(800, 600).unwrap();
        let n = if s.triangles > 100_000 { 300 } else { 2000 };
        let diag = p.bounds.diagonal();
        let (mut hits, mut ties, mut blocked) = (0, 0, 0);
        for i in 0..n {
            let (x, y) = ((rng.f() * 800.0) as u32, (rng.f() * 600.0) as u32);
            let r = rays.ray(x, y);
            let kd = p.scene.intersect(&r);
            let bf = p.scene.intersect_brute(&r);
            assert_eq!(
                kd.is_hit(),
                bf.is_hit(),
                "{} ray {i} pixel ({x},{y}): kd {kd:?} brute {bf:?}",
                s.name
            );
            if kd.is_hit() {
                hits += 1;
                assert_eq!(
                    kd.t, bf.t,
                    "{} ray {i} pixel ({x},{y}): kd {kd:?} brute {bf:?}",
                    s.name
                );
                ties += (kd.prim != bf.prim) as usize;
                // Any-hit agrees with closest hit.
                assert!(
                    p.scene
                        .occluded(&Ray::new(r.origin, r.dir, 0.0, kd.t * 1.0001)),
                    "{} ray {i}",
                    s.name
                );
                assert!(
                    !p.scene
                        .occluded(&Ray::new(r.origin, r.dir, 0.0, kd.t * 0.9999))
                        || ties > 0,
                    "{} ray {i}",
                    s.name
                );
                // The shadow ray toward the manifest's light: the tree's any-hit walk (which
                // goes from the segment's far end) against every triangle.
                let sr = quadray::sched::shadow_ray(&r, kd.t, s.light, diag);
                let occ = p.scene.occluded(&sr);
                assert_eq!(
                    occ,
                    p.scene.occluded_brute(&sr),
                    "{} shadow ray of pixel ({x},{y}): {sr:?}",
                    s.name
                );
                blocked += occ as usize;
            } else {
                assert!(!p.scene.occluded(&r), "{} ray {i}", s.name);
            }
        }
        assert!(hits > n / 10, "{}: only {hits} of {n} rays hit", s.name);
        assert!(
            blocked > 0 && blocked < hits,
            "{}: {blocked} of {hits} shadow rays blocked: both answers should occur",
            s.name
        );
        println!(
            "{}: {hits} hits of {n} rays agree with brute force ({ties} exact ties), and so do their shadow rays ({blocked} blocked)",
            s.name
        );
    }
}

#[test]
fn clamped_straddlers_find_what_clipped_ones_find() {
    // REBUILD clips straddling triangles only in nodes of 256 references or more; the
    // clamped bounds of smaller nodes are looser but must lose no hit.
    let mut rng = common::Rng(29);
    for s in common::shared_scenes()
        .iter()
        .filter(|s| s.triangles < 200_000)
    {
        let data = quadray::gltf::load(&s.file).unwrap();
        let mesh = data.flatten();
        let rays = s.camera.primary_rays(800, 600).unwrap();
        let pixels: Vec<(u32, u32)> = (0..1500)
            .map(|_| ((rng.f() * 800.0) as u32, (rng.f() * 600.0) as u32))
            .collect();
        let mut leaf_refs = Vec::new();
        for clip_from in [0, 256, u32::MAX] {
            let settings = KdSettings {
                clip_from,
                ..KdSettings::REBUILD
            };
            let tree = KdTree::build_with(&mesh, &settings);
            tree.validate(&mesh).unwrap();
            leaf_refs.push(tree.leaf_triangles().len());
            let scene = Scene::from_tree(Arc::new(tree));
            let mut hits = 0;
            for &(x, y) in &pixels {
                let r = rays.ray(x, y);
                let (kd, bf) = (scene.intersect(&r), scene.intersect_brute(&r));
                assert_eq!(
                    kd.t, bf.t,
                    "{} clip_from {clip_from} pixel ({x},{y})",
                    s.name
                );
                hits += kd.is_hit() as usize;
                if kd.is_hit() {
                    let shadow = Ray::new(r.origin, r.dir, 0.0, kd.t * 1.0001);
                    assert!(scene.occluded(&shadow), "{} pixel ({x},{y})", s.name);
                }
            }
            assert!(hits > pixels.len() / 10, "{}: {hits} hits", s.name);
        }
        // The setting is in force: clamped bounds reach more leaves.
        assert!(
            leaf_refs[0] < leaf_refs[2],
            "{}: leaf references {leaf_refs:?}",
            s.name
        );
        println!(
            "{}: leaf references clipping everywhere, from 256, nowhere: {leaf_refs:?}",
            s.name
        );
    }
}

fn check(mesh: &Mesh, what: &str) -> Vec<KdTree> {
    PRESETS
        .iter()
        .map(|s| {
            let t = KdTree::build_with(mesh, s);
            t.validate(mesh).unwrap_or_else(|e| panic!("{what}: {e}"));
            t
        })
        .collect()
}

#[test]
fn validate_holds_on_degenerate_inputs_for_every_preset() {
    // Empty.
    for t in check(&Mesh::default(), "empty") {
        assert_eq!(t.stats().leaves, 1);
        let scene = Scene::from_tree(Arc::new(t));
        assert!(
            !scene
                .intersect(&Ray::new(Vec3::ZERO, Vec3::X, 0.0, f32::INFINITY))
                .is_hit()
        );
    }
    // One triangle.
    let one = Mesh::from_soup(&[[Vec3::ZERO, Vec3::X, Vec3::Y]]);
    for t in check(&one, "one") {
        let scene = Scene::from_tree(Arc::new(t));
        let h = scene.intersect(&Ray::new(
            Vec3::new(0.2, 0.2, 1.0),
            Vec3::NEG_Z,
            0.0,
            f32::INFINITY,
        ));
        assert!(h.is_hit() && (h.t - 1.0).abs() < 1e-6);
    }
    // All coplanar (a grid in z = 0.5), including rays along the plane.
    let mut tris = Vec::new();
    for i in 0..20 {
        for j in 0..20 {
            let o = Vec3::new(i as f32, j as f32, 0.5);
            tris.push([o, o + Vec3::X, o + Vec3::Y]);
            tris.push([o + Vec3::X, o + Vec3::X + Vec3::Y, o + Vec3::Y]);
        }
    }
    let grid = Mesh::from_soup(&tris);
    for t in check(&grid, "coplanar") {
        let scene = Scene::from_tree(Arc::new(t));
        let h = scene.intersect(&Ray::new(
            Vec3::new(3.3, 4.6, 2.0),
            Vec3::NEG_Z,
            0.0,
            f32::INFINITY,
        ));
        assert!(h.is_hit() && (h.t - 1.5).abs() < 1e-5);
        // Parallel to the plane, in it: defined, no NaN, no panic.
        let along = scene.intersect(&Ray::new(
            Vec3::new(-1.0, 3.5, 0.5),
            Vec3::X,
            0.0,
            f32::INFINITY,
        ));
        assert!(!along.t.is_nan());
    }
    // Duplicates.
    let dup = Mesh::from_soup(&vec![[Vec3::ZERO, Vec3::X, Vec3::Y]; 100]);
    for t in check(&dup, "duplicates") {
        let scene = Scene::from_tree(Arc::new(t));
        assert!(
            scene
                .intersect(&Ray::new(
                    Vec3::new(0.1, 0.1, 1.0),
                    Vec3::NEG_Z,
                    0.0,
                    f32::INFINITY
                ))
                .is_hit()
        );
    }
    // Huge and tiny coordinates.
    for scale in [1e-20f32, 1e-6, 1e6, 1e18] {
        let mut rng = common::Rng(3);
        let tris: Vec<[Vec3; 3]> = (0..300)
            .map(|_| {
                let c = Vec3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                );
                [
                    c * scale,
                    (c + Vec3::new(0.1, 0.0, 0.02)) * scale,
                    (c + Vec3::new(0.0, 0.1, -0.03)) * scale,
                ]
            })
            .collect();
        let mesh = Mesh::from_soup(&tris);
        for t in check(&mesh, &format!("scale {scale}")) {
            let scene = Scene::from_tree(Arc::new(t));
            for _ in 0..200 {
                let o = Vec3::new(rng.range(-1.5, 1.5), rng.range(-1.5, 1.5), 3.0) * scale;
                let r = Ray::new(
                    o,
                    Vec3::new(rng.range(-0.3, 0.3), rng.range(-0.3, 0.3), -1.0).normalize(),
                    0.0,
                    f32::INFINITY,
                );
                let (a, b) = (scene.intersect(&r), scene.intersect_brute(&r));
                assert_eq!(a.is_hit(), b.is_hit(), "scale {scale}: {r:?}");
                if a.is_hit() {
                    assert_eq!(a.t, b.t, "scale {scale}");
                }
            }
        }
    }
    // NaN and infinite vertices and zero-area triangles: dropped, counted, never hit.
    let bad = Mesh::from_soup(&[
        [Vec3::ZERO, Vec3::X, Vec3::Y],
        [Vec3::splat(f32::NAN), Vec3::X, Vec3::Y],
        [Vec3::new(f32::INFINITY, 0.0, 0.0), Vec3::X, Vec3::Y],
        [Vec3::ZERO, Vec3::X, Vec3::X * 2.0],
        [Vec3::ONE, Vec3::ONE, Vec3::ONE],
    ]);
    for t in check(&bad, "nan") {
        assert_eq!(t.stats().dropped_triangles, 4);
        assert_eq!(t.stats().non_finite_triangles, 2);
        let scene = Scene::from_tree(Arc::new(t));
        let h = scene.intersect(&Ray::new(
            Vec3::new(0.2, 0.2, 1.0),
            Vec3::NEG_Z,
            0.0,
            f32::INFINITY,
        ));
        assert_eq!(h.prim, 0);
    }
}

#[test]
fn rays_with_nan_or_inverted_intervals_hit_nothing() {
    let mesh = Mesh::from_soup(&[[
        Vec3::new(-1.0, -1.0, 0.0),
        Vec3::new(1.0, -1.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    ]]);
    let scene = Scene::from_tree(Arc::new(KdTree::build(&mesh)));
    let o = Vec3::new(0.0, 0.0, 1.0);
    for r in [
        Ray::new(Vec3::splat(f32::NAN), Vec3::NEG_Z, 0.0, f32::INFINITY),
        Ray::new(o, Vec3::new(f32::NAN, 0.0, -1.0), 0.0, f32::INFINITY),
        Ray::new(o, Vec3::NEG_Z, 2.0, 1.0),
        Ray::new(o, Vec3::ZERO, 0.0, f32::INFINITY),
        Ray::new(
            Vec3::new(f32::INFINITY, 0.0, 1.0),
            Vec3::NEG_Z,
            0.0,
            f32::INFINITY,
        ),
    ] {
        assert!(!scene.intersect(&r).is_hit(), "{r:?}");
        assert!(!scene.occluded(&r), "{r:?}");
    }
    // Every batch kernel, mono's loop and each packet width: each bad ray in every lane of
    // a packet whose other lanes hit, so that the lanes are told apart inside one packet,
    // not by the packet's fallback, and only the traceable rays are counted.
    let good = Ray::new(o, Vec3::NEG_Z, 0.0, f32::INFINITY);
    let bad = [
        Ray::new(Vec3::splat(f32::NAN), Vec3::NEG_Z, 0.0, f32::INFINITY),
        Ray::new(o, Vec3::new(0.0, f32::NAN, -1.0), 0.0, f32::INFINITY),
        Ray::new(
            o,
            Vec3::new(0.0, 0.0, f32::NEG_INFINITY),
            0.0,
            f32::INFINITY,
        ),
        Ray::new(
            Vec3::new(0.0, f32::INFINITY, 1.0),
            Vec3::NEG_Z,
            0.0,
            f32::INFINITY,
        ),
        Ray::new(o, Vec3::NEG_Z, 2.0, 1.0),
        Ray::new(o, Vec3::NEG_Z, f32::NAN, f32::INFINITY),
    ];
    let n = RayBatch::ALIGN;
    let (mut hits, mut occ) = (HitBatch::default(), Vec::new());
    for r in &bad {
        for lane in 0..n {
            let mut batch = RayBatch::new(n);
            for i in 0..n {
                batch.set(i, if i == lane { r } else { &good });
            }
            for k in std::iter::once(Kernel::Mono).chain(Kernel::PACKETS) {
                for sel in KernelSelection::every_backend(k) {
                    let closest = intersect_batch(sel, &scene, &batch, &mut hits);
                    let any = occluded_batch(sel, &scene, &batch, &mut occ);
                    assert_eq!(closest.rays, n as u64 - 1, "{k:?} {r:?} lane {lane}");
                    assert_eq!(any.rays, n as u64 - 1, "{k:?} {r:?} lane {lane} occluded");
                    for (i, &blocked) in occ.iter().enumerate().take(n) {
                        let want = i != lane;
                        assert_eq!(hits.get(i).is_hit(), want, "{k:?} {r:?} lane {i}");
                        assert_eq!(blocked, want, "{k:?} {r:?} lane {i} occluded");
                    }
                }
            }
        }
    }
}

#[test]
fn default_scene_depth_image_matches_brute_force_on_every_pixel() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb");
    let p = prepare(
        quadray::gltf::load(path).unwrap(),
        Layout::Flatten,
        &KdSettings::default(),
    )
    .unwrap();
    let cam = p.camera.unwrap();
    let (w, h) = (400, 300);
    let rays = cam.primary_rays(w, h).unwrap();
    let pool = WorkerPool::new(2).unwrap();
    let settings = RenderSettings {
        depth: true,
        ..Default::default()
    };
    let frame = render_frame(
        &pool,
        KernelSelection::auto(),
        &p.scene,
        &p.shading,
        &rays,
        &settings,
    )
    .unwrap();
    let depth = frame.depth.unwrap();
    let d = p.bounds.diagonal();
    let mut hits = 0;
    for y in 0..h {
        for x in 0..w {
            let bf = p.scene.intersect_brute(&rays.ray(x, y));
            let t = depth[(y * w + x) as usize];
            if bf.is_hit() {
                hits += 1;
                assert!(
                    (t - bf.t).abs() <= 1e-4 * d,
                    "pixel ({x},{y}): {t} vs brute {}",
                    bf.t
                );
            } else {
                assert!(t.is_infinite(), "pixel ({x},{y}): {t} vs brute miss");
            }
        }
    }
    assert!(hits > (w * h / 3) as usize);
    let _ = Kernel::Mono;
}

#[test]
fn shipped_default_scene_is_what_the_generator_makes() {
    let shipped =
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    assert!(
        shipped == quadray::default_scene::default_scene_glb(),
        "assets/default.glb is stale: run cargo run --example make_default_scene"
    );
}

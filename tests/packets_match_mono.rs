//! Every packet width returns the mono kernel's hits and shadow answers, pixel for pixel,
//! on every shared scene's camera and on seeded random cameras, at sizes that leave partly
//! filled packets at the image edges.

mod common;

use std::sync::Arc;

use quadray::accel::KdTree;
use quadray::kernel::{Backend, Camera, Kernel, KernelSelection, Scene};
use quadray::sched::{PrimaryPass, WorkerPool, trace_primary, trace_shadows};
use quadray::{Layout, prepare};

fn widths() -> Vec<(String, KernelSelection)> {
    let mut out = Vec::new();
    for k in Kernel::PACKETS {
        if KernelSelection::new(k).is_none() {
            println!("NOT RUN: {} (this CPU lacks the SIMD width)", k.name());
        }
        // Every backend that runs this width here (SSE in SSE, VEX and, with AVX-512VL,
        // EVEX encodings; AVX2 pairs on AVX-512 machines too), then the portable one.
        for sel in KernelSelection::every_backend(k) {
            out.push((format!("{}/{}", k.name(), sel.backend().name()), sel));
        }
    }
    // CI reruns this file with the run-time override: make sure it took hold, so that the
    // rerun really checks the portable backend alone rather than the native ones again.
    if std::env::var("QUADRAY_FORCE_SCALAR").is_ok_and(|v| v == "1") {
        assert!(
            quadray::kernel::scalar_forced(),
            "QUADRAY_FORCE_SCALAR=1 was ignored"
        );
    }
    if quadray::kernel::scalar_forced() {
        for (name, sel) in &out {
            assert_eq!(sel.backend(), Backend::Portable, "{name}: scalar forced");
        }
    } else {
        let f = quadray::kernel::cpu_features();
        if f.avx512f && f.avx512vl {
            assert!(
                out.iter().any(|(_, s)| s.backend() == Backend::SseEvex),
                "packet4's EVEX build is missing from the checked backends"
            );
        }
    }
    out
}

/// Compares a pass with mono's: same misses, same triangle unless t ties, t within 1e-6
/// relative. Returns the number of exact-tie pixels.
fn compare(
    name: &str,
    what: &str,
    mono: &PrimaryPass,
    other: &PrimaryPass,
    scene: &Scene,
    rays: &quadray::kernel::PrimaryRays,
) -> usize {
    let (dm, dp) = (mono.depth(), other.depth());
    let (im, ip) = (mono.ids(), other.ids());
    let mut ties = 0;
    let mut leaks = 0;
    for i in 0..dm.len() {
        let (x, y) = (i as u32 % mono.width, i as u32 / mono.width);
        if dp[i] < dm[i] {
            // The packet found a closer hit than mono. Allowed only where brute force agrees
            // with the packet: mono's ray slipped past a cell corner (a known kd-tree leak;
            // the packet visited the cell for a neighbouring lane). Counted and bounded.
            let bf = scene.intersect_brute(&rays.ray(x, y));
            assert_eq!(
                bf.t, dp[i],
                "{name} {what}: pixel ({x},{y}) packet t {} < mono {} but brute force says {}",
                dp[i], dm[i], bf.t
            );
            leaks += 1;
            continue;
        }
        assert_eq!(
            im[i].0 == u32::MAX,
            ip[i].0 == u32::MAX,
            "{name} {what}: pixel ({x},{y}) hit/miss differs: mono {} vs {}",
            dm[i],
            dp[i]
        );
        if im[i].0 == u32::MAX {
            continue;
        }
        let rel = (dm[i] - dp[i]).abs() / dm[i].abs().max(1e-30);
        assert!(
            rel <= 1e-6,
            "{name} {what}: pixel ({x},{y}) t {} vs mono {} (tri {:?} vs {:?})",
            dp[i],
            dm[i],
            ip[i],
            im[i]
        );
        if im[i] != ip[i] {
            ties += 1;
        }
    }
    if leaks > 0 {
        println!(
            "{name} {what}: {leaks} pixels where mono leaked and the packet found the brute-force hit"
        );
    }
    assert!(
        leaks <= dm.len() / 10_000 + 1,
        "{name} {what}: {leaks} mono leaks"
    );
    ties + leaks
}

#[allow(clippy::too_many_arguments)]
fn check_camera(
    name: &str,
    scene: &Scene,
    camera: &Camera,
    light: glam::Vec3,
    diag: f32,
    w: u32,
    h: u32,
    pool: &WorkerPool,
) {
    let rays = camera.primary_rays(w, h).unwrap();
    let mono = KernelSelection::new(Kernel::Mono).unwrap();
    let m = trace_primary(pool, mono, scene, &rays, 16).unwrap();
    let (_, m_shadow) = trace_shadows(pool, mono, scene, &m, light, diag).unwrap();
    let hits = m.depth().iter().filter(|t| t.is_finite()).count();
    for (label, sel) in widths() {
        let p = trace_primary(pool, sel, scene, &rays, 16).unwrap();
        let ties = compare(name, &label, &m, &p, scene, &rays);
        assert!(
            ties <= hits / 1000 + 2,
            "{name} {label}: {ties} pixels differ in triangle at equal t"
        );
        // Shadow answers, pixel by pixel (slot orders differ between widths).
        let (_, p_shadow) = trace_shadows(pool, sel, scene, &p, light, diag).unwrap();
        // Misses count as unblocked: hit and miss differences are the depth check's.
        let blocked = |pass: &PrimaryPass, occ: &Vec<Vec<bool>>| -> Vec<bool> {
            let answers = pass.shadow_answers(occ);
            answers.iter().map(|a| a.unwrap_or(false)).collect()
        };
        let (bm, bp) = (blocked(&m, &m_shadow), blocked(&p, &p_shadow));
        let differ = bm.iter().zip(&bp).filter(|(a, b)| a != b).count();
        assert!(
            differ <= ties,
            "{name} {label}: {differ} shadow answers differ from mono"
        );
    }
}

#[test]
fn every_packet_width_matches_mono_on_every_shared_scene() {
    let pool = WorkerPool::new(2).unwrap();
    let mut rng = common::Rng(7);
    for s in common::shared_scenes() {
        let data = quadray::gltf::load(&s.file).unwrap();
        let prepared = prepare(data, Layout::Flatten, &Default::default()).unwrap();
        let diag = prepared.bounds.diagonal();
        // The scene's own camera at an odd size: partial packets on the right and bottom.
        check_camera(
            &s.name,
            &prepared.scene,
            &s.camera,
            s.light,
            diag,
            803,
            601,
            &pool,
        );
        // Seeded random cameras inside the bounds looking at random points.
        for _ in 0..2 {
            let b = prepared.bounds;
            let p = |rng: &mut common::Rng| {
                glam::Vec3::new(
                    rng.range(b.min.x, b.max.x),
                    rng.range(b.min.y, b.max.y),
                    rng.range(b.min.z, b.max.z),
                )
            };
            let cam = Camera {
                eye: p(&mut rng),
                target: p(&mut rng),
                up: glam::Vec3::Y,
                vfov_deg: rng.range(30.0, 90.0),
            };
            if cam.primary_rays(8, 8).is_err() {
                continue;
            }
            check_camera(
                &s.name,
                &prepared.scene,
                &cam,
                s.light,
                diag,
                203,
                151,
                &pool,
            );
        }
    }
}

#[test]
fn instanced_packets_match_mono_through_transforms() {
    // The default scene, one tree per mesh placed by instances, against itself flattened.
    let pool = WorkerPool::new(2).unwrap();
    let data =
        quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    let inst = prepare(data.clone(), Layout::Instanced, &Default::default()).unwrap();
    let cam = inst.camera.unwrap();
    let diag = inst.bounds.diagonal();
    check_camera(
        "default-instanced",
        &inst.scene,
        &cam,
        glam::Vec3::new(2.5, 5.0, 3.0),
        diag,
        321,
        243,
        &pool,
    );
    // A rotated, scaled copy of one mesh, so rays really are transformed.
    let mesh = &data.meshes[1];
    let tree = Arc::new(KdTree::build(mesh));
    let xf = glam::Affine3A::from_scale_rotation_translation(
        glam::Vec3::new(1.5, 0.7, 1.0),
        glam::Quat::from_rotation_y(0.7),
        glam::Vec3::new(0.3, 0.2, -0.1),
    );
    let scene = Scene::new(
        vec![tree],
        &[quadray::kernel::Instance {
            mesh: 0,
            world_from_object: xf,
        }],
    )
    .unwrap();
    let cam = Camera {
        eye: glam::Vec3::new(3.0, 2.0, 4.0),
        target: glam::Vec3::ZERO,
        up: glam::Vec3::Y,
        vfov_deg: 40.0,
    };
    check_camera(
        "transformed",
        &scene,
        &cam,
        glam::Vec3::new(2.0, 4.0, 1.0),
        4.0,
        157,
        99,
        &pool,
    );
}

#[test]
fn packets_whose_direction_signs_differ_match_mono_lane_by_lane() {
    // A 170-degree view in scan-line order: most packets of 4, 8 or 16 consecutive pixels
    // near the centre lines mix direction signs, so the 4-lane kernel falls back to mono
    // and the wider ones trace octant by octant.
    let glb = quadray::default_scene::default_scene_glb();
    let data = quadray::gltf::load_from_slice(
        &glb,
        None,
        std::path::Path::new("default.glb"),
        &Default::default(),
    )
    .unwrap();
    // Flattened: the packet's own signs steer the traversal (instances recompute theirs).
    let prepared = prepare(data, Layout::Flatten, &Default::default()).unwrap();
    let b = prepared.bounds;
    let cam = Camera {
        eye: b.center() + glam::Vec3::new(0.1, 0.05, 0.02) * b.diagonal(),
        target: b.center() + glam::Vec3::new(0.0, -0.2, -1.0) * b.diagonal(),
        up: glam::Vec3::Y,
        vfov_deg: 170.0,
    };
    let (w, h) = (160, 96);
    let rays = cam.primary_rays(w, h).unwrap();
    let mut batch = quadray::kernel::RayBatch::default();
    batch.resize((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            batch.set((y * w + x) as usize, &rays.ray(x, y));
        }
    }
    let mono = KernelSelection::new(Kernel::Mono).unwrap();
    let mut want = quadray::kernel::HitBatch::default();
    quadray::kernel::intersect_batch(mono, &prepared.scene, &batch, &mut want);
    for (label, sel) in widths() {
        let mut got = quadray::kernel::HitBatch::default();
        let st = quadray::kernel::intersect_batch(sel, &prepared.scene, &batch, &mut got);
        assert!(
            st.fallback_packets > 0,
            "{label}: no packet mixed signs; the test does not test"
        );
        for i in 0..(w * h) as usize {
            assert_eq!(got.prim[i], want.prim[i], "{label}: ray {i} triangle");
            assert_eq!(got.inst[i], want.inst[i], "{label}: ray {i} instance");
            assert!(
                got.t[i] == want.t[i] || (got.t[i] - want.t[i]).abs() <= 1e-6 * want.t[i].abs(),
                "{label}: ray {i} t {} vs mono {}",
                got.t[i],
                want.t[i]
            );
        }
        let mut occ_want = Vec::new();
        let mut occ_got = Vec::new();
        quadray::kernel::occluded_batch(mono, &prepared.scene, &batch, &mut occ_want);
        quadray::kernel::occluded_batch(sel, &prepared.scene, &batch, &mut occ_got);
        assert_eq!(occ_got, occ_want, "{label}: occlusion differs from mono");
    }
}

#[test]
fn hundreds_of_instances_through_the_top_level_bvh_match_brute_force() {
    // 343 rotated, scaled copies of one mesh on a jittered grid: the top level is a BVH of
    // many levels, and every kernel must find what testing every instance finds.
    let pool = WorkerPool::new(2).unwrap();
    let data =
        quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    let mesh = &data.meshes[1];
    let tree = Arc::new(KdTree::build(mesh));
    let size = tree.bounds().diagonal();
    let mut rng = common::Rng(99);
    let mut instances = Vec::new();
    for i in 0..7 {
        for j in 0..7 {
            for k in 0..7 {
                let at = glam::Vec3::new(i as f32, j as f32, k as f32) * size * 1.1
                    + glam::Vec3::new(
                        rng.range(0.0, 0.3),
                        rng.range(0.0, 0.3),
                        rng.range(0.0, 0.3),
                    ) * size;
                instances.push(quadray::kernel::Instance {
                    mesh: 0,
                    world_from_object: glam::Affine3A::from_scale_rotation_translation(
                        glam::Vec3::splat(rng.range(0.5, 1.0)),
                        glam::Quat::from_rotation_y(rng.range(0.0, 6.0)),
                        at,
                    ),
                });
            }
        }
    }
    let scene = Scene::new(vec![tree], &instances).unwrap();
    assert!(
        scene.top_level_nodes() > 100,
        "{} nodes",
        scene.top_level_nodes()
    );
    let b = scene.bounds();
    let cam = Camera {
        eye: b.max + (b.max - b.min) * 0.3,
        target: b.center(),
        up: glam::Vec3::Y,
        vfov_deg: 50.0,
    };
    let (w, h) = (160, 120);
    let rays = cam.primary_rays(w, h).unwrap();
    let mono = KernelSelection::new(Kernel::Mono).unwrap();
    let m = trace_primary(&pool, mono, &scene, &rays, 16).unwrap();
    let mut hits = 0;
    // Brute force tests every triangle of every instance: every 9th pixel keeps it quick.
    for (i, t) in m.depth().iter().enumerate().step_by(9) {
        let (x, y) = (i as u32 % w, i as u32 / w);
        let bf = scene.intersect_brute(&rays.ray(x, y));
        assert!(
            *t == bf.t || (t.is_finite() && (t - bf.t).abs() <= 1e-6 * bf.t),
            "mono pixel ({x},{y}): t {t} vs brute force {}",
            bf.t
        );
        hits += t.is_finite() as usize;
    }
    let tested = ((w * h) as usize).div_ceil(9);
    assert!(
        hits > tested / 5,
        "only {hits} of the {tested} pixels tested hit an instance"
    );
    check_camera(
        "343 instances",
        &scene,
        &cam,
        b.max * 2.0,
        b.diagonal(),
        w,
        h,
        &pool,
    );
}

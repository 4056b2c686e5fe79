//! Whole-tile culling: every tile the scheduler would fill with the background is one whose
//! every ray misses (mono kernel on each pixel and sub-pixel corner, brute force on a
//! sample), and culling never changes a frame, depth included.

mod common;

use glam::Vec3;
use quadray::accel::KdSettings;
use quadray::kernel::{Camera, KernelSelection, Ray};
use quadray::sched::{RenderSettings, WorkerPool, render_frame};
use quadray::{Layout, PreparedScene, framing_camera, prepare};

const TILE: u32 = 16;

fn scenes() -> Vec<(String, PreparedScene)> {
    let mut out = Vec::new();
    let default =
        quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    for layout in [Layout::Flatten, Layout::Instanced] {
        out.push((
            format!("default {layout:?}"),
            prepare(default.clone(), layout, &KdSettings::default()).unwrap(),
        ));
    }
    for s in common::shared_scenes()
        .into_iter()
        .filter(|s| s.name == "legocar" || s.name == "zuk")
    {
        let data = quadray::gltf::load(&s.file).unwrap();
        out.push((
            format!("{} instanced", s.name),
            prepare(data, Layout::Instanced, &KdSettings::default()).unwrap(),
        ));
    }
    out
}

/// Cameras around the scene: from outside looking in, and close up, so that the object
/// fills some tiles and not others.
fn cameras(p: &PreparedScene, rng: &mut common::Rng) -> Vec<Camera> {
    let (c, d) = (p.bounds.center(), p.bounds.diagonal());
    let mut out = vec![framing_camera(&p.bounds, 45.0)];
    while out.len() < 6 {
        let dir = Vec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        );
        if dir.length() < 0.2 {
            continue;
        }
        out.push(Camera {
            eye: c + dir.normalize() * d * rng.range(0.4, 1.6),
            target: c + Vec3::new(rng.f() - 0.5, rng.f() - 0.5, rng.f() - 0.5) * d * 0.6,
            up: Vec3::Y,
            vfov_deg: rng.range(20.0, 90.0),
        });
    }
    out
}

#[test]
fn every_ray_of_a_culled_tile_misses_the_scene() {
    let (w, h) = (160u32, 120u32);
    let mut rng = common::Rng(41);
    for (name, p) in scenes() {
        let (mut culled, mut kept) = (0, 0);
        for cam in cameras(&p, &mut rng) {
            let rays = cam.primary_rays(w, h).unwrap();
            for y0 in (0..h).step_by(TILE as usize) {
                for x0 in (0..w).step_by(TILE as usize) {
                    let (x1, y1) = ((x0 + TILE).min(w), (y0 + TILE).min(h));
                    if p.scene.may_hit_frustum(&rays.tile_frustum(x0, y0, x1, y1)) {
                        kept += 1;
                        continue;
                    }
                    culled += 1;
                    for y in y0..y1 {
                        for x in x0..x1 {
                            let r = rays.ray(x, y);
                            assert!(
                                !p.scene.intersect(&r).is_hit(),
                                "{name} {cam:?}: pixel ({x},{y}) of a culled tile hits"
                            );
                            if (x + y) % 5 == 0 {
                                assert!(!p.scene.intersect_brute(&r).is_hit(), "{name} ({x},{y})");
                            }
                            // The corners of the pixel's sample area (jittered, n x n samples).
                            for (jx, jy) in [(0.0, 0.0), (0.999, 0.0), (0.0, 0.999), (0.999, 0.999)]
                            {
                                let d = rays.dir_at(x as f32 + jx, y as f32 + jy);
                                let r = Ray::new(cam.eye, d, 0.0, f32::INFINITY);
                                assert!(
                                    !p.scene.intersect(&r).is_hit(),
                                    "{name} {cam:?}: sample ({x}+{jx},{y}+{jy}) of a culled tile hits"
                                );
                            }
                        }
                    }
                }
            }
        }
        // Both answers must occur, or the test proves nothing.
        assert!(
            culled > 20 && kept > 20,
            "{name}: {culled} culled, {kept} kept"
        );
    }
}

#[test]
fn culling_leaves_every_frame_unchanged() {
    let pool = WorkerPool::new(2).unwrap();
    let sel = KernelSelection::auto();
    let mut rng = common::Rng(43);
    for (name, p) in scenes() {
        for cam in cameras(&p, &mut rng).into_iter().take(3) {
            let rays = cam.primary_rays(160, 120).unwrap();
            for (spp, jitter) in [(1, (0.0, 0.0)), (2, (0.3, -0.4))] {
                let mut s = RenderSettings {
                    tile: TILE,
                    samples_axis: spp,
                    jitter,
                    depth: true,
                    ..Default::default()
                };
                s.shade.scene_diagonal = p.bounds.diagonal();
                let on = render_frame(&pool, sel, &p.scene, &p.shading, &rays, &s).unwrap();
                s.cull_empty_tiles = false;
                let off = render_frame(&pool, sel, &p.scene, &p.shading, &rays, &s).unwrap();
                assert_eq!(off.background_tiles, 0);
                for f in [&on, &off] {
                    // The split of the workers' time: the kernels ran when rays were
                    // traced, and the parts add up to no more than the two workers had.
                    let t = f.worker_time;
                    assert!(t.shade >= 0.0 && t.other >= 0.0, "{t:?}");
                    assert_eq!(t.trace > 0.0, f.stats.rays > 0, "{t:?}");
                    assert!(
                        t.trace + t.shade + t.other <= 2.0 * f.seconds + 1e-3,
                        "{t:?}"
                    );
                }
                assert!(
                    on.rgba8 == off.rgba8,
                    "{name} {cam:?} spp {spp}: images differ"
                );
                let (d_on, d_off) = (on.depth.unwrap(), off.depth.unwrap());
                assert!(
                    d_on.iter()
                        .zip(&d_off)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{name} {cam:?} spp {spp}: depth differs"
                );
            }
        }
    }
}

#[test]
fn a_view_away_from_the_scene_is_all_background_tiles() {
    let p = &scenes()[0].1;
    let c = p.bounds.center();
    let d = p.bounds.diagonal();
    let cam = Camera {
        eye: c + Vec3::new(0.0, 0.0, 2.0 * d),
        target: c + Vec3::new(0.0, 0.0, 3.0 * d),
        up: Vec3::Y,
        vfov_deg: 60.0,
    };
    let rays = cam.primary_rays(96, 64).unwrap();
    let s = RenderSettings {
        tile: TILE,
        ..Default::default()
    };
    let f = render_frame(
        &WorkerPool::new(1).unwrap(),
        KernelSelection::auto(),
        &p.scene,
        &p.shading,
        &rays,
        &s,
    )
    .unwrap();
    assert_eq!(f.background_tiles, 6 * 4);
    assert_eq!(
        f.stats.rays, 0,
        "no ray of an all-background frame is traced"
    );
    assert_eq!(f.worker_time.trace, 0.0);
}

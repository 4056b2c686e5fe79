//! The built-in scene scaled by a power of two, from 2^-90 to 2^100 (its 10-unit size
//! becomes 1e-26 to 1e31), builds the same trees, traces the same hits at distances
//! scaled exactly, and shades the same bytes, through the plain API and through the
//! plugin. A power of two rounds nothing, so any difference is a product that left f32's
//! range: the Wald records' `dot(N, A)` (a cube of the size), the builder's areas, the
//! camera's squared lengths, the box diagonal, the geometric normal and the texture
//! footprint each did before they were taken on scaled values.

use std::sync::Arc;

use glam::Vec3;
use quadray::accel::{Aabb, KdSettings, KdTree, Mesh};
use quadray::gltf::GltfScene;
use quadray::kernel::{
    Camera, HitBatch, Kernel, KernelSelection, Ray, RayBatch, Scene, intersect_batch,
    occluded_batch,
};
use quadray::sched::{RenderSettings, WorkerPool, render_frame};
use quadray::shade::{Filter, Image, Light, LightKind, Sampler, Texture, Wrap};
use quadray::{Layout, prepare};

/// The exponents checked, 0 (the reference) first.
const EXPONENTS: [i32; 11] = [0, -90, -60, -40, -20, -8, 8, 20, 40, 60, 100];

fn default_glb() -> GltfScene {
    quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap()
}

/// The built-in scene with every position, placement, camera and light scaled by `f`
/// (a power of two), point and spot intensities by `f^2` so that the light arriving
/// stays the same.
fn scaled(mut data: GltfScene, f: f32) -> GltfScene {
    for m in &mut data.meshes {
        for p in &mut m.positions {
            *p *= f;
        }
    }
    for i in &mut data.instances {
        i.world_from_object.translation *= f;
    }
    for c in &mut data.cameras {
        c.camera.eye *= f;
        c.camera.target *= f;
    }
    for l in &mut data.lights {
        scale_light(l, f);
    }
    data
}

fn scale_light(l: &mut Light, f: f32) {
    match &mut l.kind {
        LightKind::Point { position } | LightKind::Spot { position, .. } => {
            *position *= f;
            l.intensity *= f * f;
            l.range = l.range.map(|r| r * f);
        }
        LightKind::Directional { .. } => {}
    }
}

/// `data` with a bumpy normal map on every material and no vertex tangents, so that the
/// tangent frames come from each triangle's edges and UVs.
fn normal_mapped(mut data: GltfScene) -> GltfScene {
    let bumps: Vec<u8> = (0..8 * 8)
        .flat_map(|i| {
            let (x, y) = ((i % 8) as f32, (i / 8) as f32);
            let n = Vec3::new((x * 0.8).sin() * 0.6, (y * 1.1).cos() * 0.6, 1.0).normalize();
            let q = |c: f32| ((c * 0.5 + 0.5) * 255.0).round() as u8;
            [q(n.x), q(n.y), q(n.z), 255]
        })
        .collect();
    data.textures.push(Texture {
        image: Arc::new(Image::from_unorm8(8, 8, &bumps).unwrap()),
        sampler: Sampler {
            wrap_u: Wrap::Repeat,
            wrap_v: Wrap::Repeat,
            filter: Filter::Linear,
        },
        uv_transform: None,
    });
    let slot = data.textures.len() - 1;
    for m in &mut data.materials {
        m.normal_texture = Some(slot);
        m.normal_scale = 1.0;
    }
    for m in &mut data.meshes {
        m.tangents = None;
    }
    data
}

/// A directional light, and with `inverse_square` a point and a spot light placed around
/// the unscaled scene's `centre`, all scaled by `f` (intensities of `f^2` overflow f32
/// past 2^60 or so: larger scales are lit by the directional light alone).
fn lights_for(f: f32, centre: Vec3, inverse_square: bool) -> Vec<Light> {
    let mut lights = vec![Light {
        kind: LightKind::Directional {
            direction: Vec3::new(-0.3, -1.0, -0.5).normalize(),
        },
        color: Vec3::ONE,
        intensity: 3.0,
        range: None,
    }];
    if inverse_square {
        let mut point = Light::point(centre + Vec3::new(1.0, 4.0, 2.0), 20.0);
        point.range = Some(30.0);
        let spot = Light {
            kind: LightKind::Spot {
                position: centre + Vec3::new(-2.0, 5.0, 1.0),
                direction: Vec3::new(0.3, -1.0, -0.1).normalize(),
                inner_cone: 0.3,
                outer_cone: 0.6,
            },
            color: Vec3::new(1.0, 0.8, 0.6),
            intensity: 40.0,
            range: None,
        };
        lights.extend([point, spot]);
    }
    for l in &mut lights {
        scale_light(l, f);
    }
    lights
}

/// The scene's camera's rays at `w x h`, as a batch.
fn primary_batch(cam: &Camera, w: u32, h: u32) -> RayBatch {
    let rays = cam.primary_rays(w, h).unwrap();
    let mut batch = RayBatch::new((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            batch.set((y * w + x) as usize, &rays.ray(x, y));
        }
    }
    batch
}

#[test]
fn trees_of_a_scaled_mesh_have_the_same_shape() {
    let base = prepare(default_glb(), Layout::Flatten, &KdSettings::default()).unwrap();
    let mesh = &base.shading.meshes[0];
    for preset in [KdSettings::FAST, KdSettings::QUALITY, KdSettings::REBUILD] {
        let reference = KdTree::build_with(mesh, &preset).stats().clone();
        for k in EXPONENTS {
            let f = 2f32.powi(k);
            let mut m: Mesh = (**mesh).clone();
            for p in &mut m.positions {
                *p *= f;
            }
            let tree = KdTree::build_with(&m, &preset);
            tree.validate(&m).unwrap();
            let s = tree.stats();
            assert_eq!(
                (
                    s.nodes,
                    s.leaves,
                    s.max_depth,
                    s.refs_per_triangle,
                    s.sah_cost
                ),
                (
                    reference.nodes,
                    reference.leaves,
                    reference.max_depth,
                    reference.refs_per_triangle,
                    reference.sah_cost
                ),
                "2^{k}, {preset:?}"
            );
        }
    }
}

#[test]
fn hits_of_a_scaled_scene_scale_with_it_in_every_kernel() {
    let (w, h) = (48, 36);
    let mut kernels = vec![KernelSelection::new(Kernel::Mono).unwrap()];
    for k in Kernel::PACKETS {
        kernels.extend(KernelSelection::every_backend(k));
    }
    let mut reference: Vec<(HitBatch, Vec<bool>)> = Vec::new();
    for k in EXPONENTS {
        let f = 2f32.powi(k);
        // Instanced: the top level, and rays taken into each instance's space, scale too.
        let p = prepare(
            scaled(default_glb(), f),
            Layout::Instanced,
            &KdSettings::default(),
        )
        .unwrap();
        let primary = primary_batch(&p.camera.unwrap(), w, h);
        // Shadow rays toward a point above the scene, ending just short of it.
        let light = (p.bounds.center() + Vec3::new(1.0, 4.0, 2.0) * f).to_array();
        let mut first = HitBatch::default();
        intersect_batch(kernels[0], &p.scene, &primary, &mut first);
        let mut shadow = RayBatch::new(primary.len());
        for i in 0..primary.len() {
            let r = primary.get(i);
            let hit = first.get(i);
            let o = if hit.is_hit() {
                r.at(hit.t * 0.999)
            } else {
                r.origin
            };
            // Normalised at the unscaled size, where the squared length cannot overflow.
            let to = (Vec3::from(light) - o) / f;
            shadow.set(
                i,
                &Ray::new(o, to.normalize(), 0.0, to.length() * f * 0.999),
            );
        }
        for (n, &sel) in kernels.iter().enumerate() {
            let mut hits = HitBatch::default();
            let mut occluded = Vec::new();
            intersect_batch(sel, &p.scene, &primary, &mut hits);
            occluded_batch(sel, &p.scene, &shadow, &mut occluded);
            occluded.truncate(primary.len());
            if k == 0 {
                reference.push((hits, occluded));
                continue;
            }
            let (ref_hits, ref_occluded) = &reference[n];
            let mut hit_count = 0;
            for i in 0..primary.len() {
                let (a, b) = (ref_hits.get(i), hits.get(i));
                assert_eq!(
                    a.is_hit(),
                    b.is_hit(),
                    "2^{k} {sel:?} ray {i}: {a:?} vs {b:?}"
                );
                if a.is_hit() {
                    hit_count += 1;
                    assert_eq!(
                        (a.t * f, a.u, a.v, a.prim, a.inst),
                        (b.t, b.u, b.v, b.prim, b.inst),
                        "2^{k} {sel:?} ray {i}"
                    );
                }
            }
            assert!(hit_count > primary.len() / 2, "the camera sees the scene");
            // The shadow rays are the reference's scaled exactly.
            assert_eq!(&occluded, ref_occluded, "2^{k} {sel:?} shadow answers");
        }
    }
}

#[test]
fn a_scaled_scene_renders_the_same_bytes() {
    let pool = WorkerPool::new(2).unwrap();
    // Frames at 2^0 as shipped and normal-mapped, with and without the inverse-square
    // lights, per kernel and shading.
    let mut reference: Vec<Vec<u8>> = Vec::new();
    for k in EXPONENTS {
        let f = 2f32.powi(k);
        let mut n = 0;
        for bumpy in [false, true] {
            let data = if bumpy {
                normal_mapped(default_glb())
            } else {
                default_glb()
            };
            let mut p = prepare(scaled(data, f), Layout::Flatten, &KdSettings::default()).unwrap();
            let centre = p.bounds.center() / f;
            let rays = p.camera.unwrap().primary_rays(96, 72).unwrap();
            for inverse_square in [true, false] {
                p.shading.lights = lights_for(f, centre, inverse_square);
                for kernel in [Kernel::Mono, Kernel::Auto] {
                    for simd in [true, false] {
                        let this = n;
                        n += 1;
                        if inverse_square && k.abs() > 60 {
                            continue;
                        }
                        let mut settings = RenderSettings::default();
                        settings.shade.scene_diagonal = p.bounds.diagonal();
                        settings.shade.pixel_spread = rays.pixel_spread();
                        settings.shade.simd = simd;
                        let sel = KernelSelection::new(kernel).unwrap();
                        let frame =
                            render_frame(&pool, sel, &p.scene, &p.shading, &rays, &settings)
                                .unwrap()
                                .rgba8;
                        if k == 0 {
                            reference.push(frame);
                            continue;
                        }
                        let differ = frame.iter().zip(&reference[this]).filter(|(a, b)| a != b);
                        assert_eq!(
                            differ.count(),
                            0,
                            "2^{k}, {kernel:?}, SIMD shading {simd}, point and spot \
                             {inverse_square}, normal-mapped {bumpy}"
                        );
                    }
                }
            }
        }
    }
    // The normal map is read: its frames differ from the shipped scene's.
    assert!(reference[0] != reference[8]);
}

#[test]
fn a_scaled_scene_renders_the_same_bytes_through_the_plugin() {
    use quadray::plugin::{QuadrayPlugins, RenderedImage, TraceCamera};
    let mut reference = None;
    for k in [0, -60, -20, 20, 60] {
        let f = 2f32.powi(k);
        let mut app = bevy_app::App::new();
        app.add_plugins(QuadrayPlugins);
        quadray::plugin::spawn_gltf(
            app.world_mut(),
            scaled(default_glb(), f),
            80,
            60,
            Layout::Instanced,
        )
        .unwrap();
        app.update();
        let world = app.world_mut();
        let mut q = world.query::<(&TraceCamera, &RenderedImage)>();
        let images: Vec<Vec<u8>> = q.iter(world).map(|(_, i)| i.rgba8.clone()).collect();
        assert_eq!(images.len(), 1);
        assert!(images[0].iter().any(|&b| b != 0));
        match &reference {
            None => reference = Some(images[0].clone()),
            Some(r) => assert!(r == &images[0], "2^{k}: the plugin's frame changed"),
        }
    }
}

#[test]
fn cameras_far_from_or_close_to_their_target_make_the_same_rays() {
    let cam = Camera {
        eye: Vec3::new(3.0, 2.0, 6.0),
        target: Vec3::new(0.5, 0.25, -1.0),
        up: Vec3::Y,
        vfov_deg: 50.0,
    };
    let reference = cam.primary_rays(8, 6).unwrap();
    for k in [-126, -100, -64, -20, 20, 64, 100, 120] {
        let f = 2f32.powi(k);
        // Eye and target scaled together (the view is the same), or the up hint alone.
        for scaled in [
            Camera {
                eye: cam.eye * f,
                target: cam.target * f,
                ..cam
            },
            Camera {
                up: cam.up * f,
                ..cam
            },
        ] {
            let rays = scaled
                .primary_rays(8, 6)
                .unwrap_or_else(|e| panic!("2^{k}: {e}"));
            for (x, y) in [(0, 0), (7, 0), (3, 2), (7, 5)] {
                let (a, b) = (reference.ray(x, y), rays.ray(x, y));
                assert_eq!(a.dir, b.dir, "2^{k} pixel ({x},{y})");
                assert_eq!(b.origin, scaled.eye);
            }
        }
    }
}

#[test]
fn box_diagonals_scale_exactly() {
    for k in -120..=120 {
        let f = 2f32.powi(k);
        let b = Aabb::new(Vec3::new(-1.0, 2.0, 0.0) * f, Vec3::new(2.0, 6.0, 12.0) * f);
        assert_eq!(b.diagonal(), 13.0 * f, "2^{k}");
    }
    // Boxes of no size, or wider than f32 holds, keep the plain length's answer.
    assert_eq!(Aabb::new(Vec3::ONE, Vec3::ONE).diagonal(), 0.0);
    assert_eq!(Aabb::EMPTY.diagonal(), 0.0);
    assert_eq!(
        Aabb::new(Vec3::splat(-f32::MAX), Vec3::splat(f32::MAX)).diagonal(),
        f32::INFINITY
    );
}

#[test]
fn one_triangle_keeps_its_plane_at_any_size() {
    // The ray of a fuzz case at 1e-18: it runs in the plane of one edge and crosses that
    // edge's line outside the triangle. The record's `dot(N, A)`, a cube of the size,
    // underflowed to zero, which moved the plane through the origin and made a hit.
    for k in -120..=60 {
        let f = 2f32.powi(k);
        let tri = [
            Vec3::new(0.0, 0.0, 1.0) * f,
            Vec3::new(0.0, -1.6306025, 0.0) * f,
            Vec3::new(1.8668988, 0.0, 0.0) * f,
        ];
        let scene = Scene::from_tree(Arc::new(KdTree::build(&Mesh::from_soup(&[tri]))));
        let miss = Ray::new(
            Vec3::new(-2.6556141, 0.0, -3.0193782) * f,
            Vec3::new(0.8753256, 0.0, 0.48353395),
            0.0,
            f32::INFINITY,
        );
        assert!(!scene.intersect_brute(&miss).is_hit(), "2^{k}");
        assert!(!scene.intersect(&miss).is_hit(), "2^{k}");
        // And a ray through its middle hits it, at the scaled distance.
        let centre = (tri[0] + tri[1] + tri[2]) / 3.0;
        let dir = Vec3::new(0.2, 0.3, 1.0).normalize();
        let through = Ray::new(centre - dir * (4.0 * f), dir, 0.0, f32::INFINITY);
        let hit = scene.intersect(&through);
        assert!(hit.is_hit(), "2^{k}");
        assert!(
            (hit.t / f - 4.0).abs() < 1e-5,
            "2^{k}: t {} at 4 * 2^{k}",
            hit.t
        );
    }
}

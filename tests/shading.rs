//! Shading against analytic scenes whose answers are known.

mod common;

use std::sync::Arc;

use glam::{Vec2, Vec3, Vec4};
use quadray::accel::{KdTree, Mesh};
use quadray::kernel::{Camera, KernelSelection, Ray, Scene};
use quadray::sched::{Frame, RenderSettings, WorkerPool, render_frame, render_frame_into};
use quadray::shade::{
    AlphaMode, Filter, Image, Light, Material, Sampler, ShadingScene, Texture, Wrap,
    linear_to_srgb8, refract, srgb_to_linear,
};

fn sphere(r: f32, seg: u32, rings: u32) -> Mesh {
    let (mut pos, mut nrm, mut idx) = (vec![], vec![], vec![]);
    for j in 0..=rings {
        let th = j as f32 / rings as f32 * std::f32::consts::PI;
        for i in 0..=seg {
            let ph = i as f32 / seg as f32 * std::f32::consts::TAU;
            let n = Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin());
            pos.push(n * r);
            nrm.push(n);
        }
    }
    for j in 0..rings {
        for i in 0..seg {
            let a = j * (seg + 1) + i;
            let b = a + seg + 1;
            idx.push([a, a + 1, b]);
            idx.push([a + 1, b + 1, b]);
        }
    }
    Mesh::try_new(pos, idx, Some(nrm), None, vec![]).unwrap()
}

/// A quad in the plane y = `y`, x and z in [-h, h], facing +y, UVs over [0, 1].
fn quad_y(y: f32, h: f32, material: u32) -> Mesh {
    let pos = vec![
        Vec3::new(-h, y, -h),
        Vec3::new(h, y, -h),
        Vec3::new(h, y, h),
        Vec3::new(-h, y, h),
    ];
    let uv = vec![
        Vec2::new(0.0, 0.0),
        Vec2::new(1.0, 0.0),
        Vec2::new(1.0, 1.0),
        Vec2::new(0.0, 1.0),
    ];
    Mesh::try_new(
        pos,
        vec![[0, 2, 1], [0, 3, 2]],
        Some(vec![Vec3::Y; 4]),
        Some(uv),
        vec![material; 2],
    )
    .unwrap()
}

struct Setup {
    scene: Scene,
    shading: ShadingScene,
}

fn setup(
    meshes: Vec<Mesh>,
    materials: Vec<Material>,
    textures: Vec<Texture>,
    lights: Vec<Light>,
    background: Vec3,
) -> Setup {
    let mut all = Mesh::default();
    for m in &meshes {
        all.append_transformed(m, &glam::Affine3A::IDENTITY, 0);
    }
    let scene = Scene::from_tree(Arc::new(KdTree::build(&all)));
    let shading = ShadingScene {
        meshes: vec![Arc::new(all)],
        materials,
        textures,
        lights,
        ambient: Vec3::ZERO,
        background,
    };
    Setup { scene, shading }
}

fn render(s: &Setup, cam: &Camera, w: u32, h: u32) -> Vec<u8> {
    render_with(s, cam, w, h, RenderSettings::default())
}

/// [`render`] with `settings` (the scene diagonal is set from the scene).
fn render_with(s: &Setup, cam: &Camera, w: u32, h: u32, settings: RenderSettings) -> Vec<u8> {
    frame_with(s, cam, w, h, settings).rgba8
}

/// [`render_with`]'s whole frame.
fn frame_with(s: &Setup, cam: &Camera, w: u32, h: u32, mut settings: RenderSettings) -> Frame {
    let pool = WorkerPool::new(2).unwrap();
    settings.shade.scene_diagonal = s.scene.bounds().diagonal();
    let rays = cam.primary_rays(w, h).unwrap();
    render_frame(
        &pool,
        KernelSelection::auto(),
        &s.scene,
        &s.shading,
        &rays,
        &settings,
    )
    .unwrap()
}

/// [`render`] with SIMD shading of coherent groups on or off (one by one).
fn render_simd(s: &Setup, cam: &Camera, w: u32, h: u32, simd: bool) -> Vec<u8> {
    let mut settings = RenderSettings::default();
    settings.shade.simd = simd;
    render_with(s, cam, w, h, settings)
}

/// A camera at height `y` over the origin, looking straight down (+z up the image), 40
/// degrees: the quads of `quad_y` fill its view.
fn looking_down_from(y: f32) -> Camera {
    Camera {
        eye: Vec3::new(0.0, y, 0.0),
        target: Vec3::ZERO,
        up: Vec3::Z,
        vfov_deg: 40.0,
    }
}

fn px(img: &[u8], w: u32, x: u32, y: u32) -> [u8; 3] {
    let i = ((y * w + x) * 4) as usize;
    [img[i], img[i + 1], img[i + 2]]
}

fn enc(c: f32) -> u8 {
    linear_to_srgb8(c)
}

#[test]
fn lambert_sphere_matches_the_formula() {
    let albedo = 0.5;
    let light = Vec3::new(2.0, 3.0, 10.0);
    let intensity = 400.0;
    let mat = Material {
        base_color: Vec4::new(albedo, albedo, albedo, 1.0),
        ..Default::default()
    };
    let s = setup(
        vec![sphere(1.0, 256, 128)],
        vec![mat],
        vec![],
        vec![Light::point(light, intensity)],
        Vec3::ZERO,
    );
    let cam = Camera {
        eye: Vec3::new(0.0, 0.0, 5.0),
        target: Vec3::ZERO,
        up: Vec3::Y,
        vfov_deg: 30.0,
    };
    let (w, h) = (101, 101);
    let img = render(&s, &cam, w, h);
    let rays = cam.primary_rays(w, h).unwrap();
    let mut checked = 0;
    for y in (5..h).step_by(9) {
        for x in (5..w).step_by(9) {
            let r = rays.ray(x, y);
            // Analytic hit of the unit sphere.
            let b = r.origin.dot(r.dir);
            let c = r.origin.length_squared() - 1.0;
            let disc = b * b - c;
            if disc < 0.05 {
                continue;
            }
            let p = r.origin + r.dir * (-b - disc.sqrt());
            let n = p.normalize();
            let l = light - p;
            let e = intensity / l.length_squared() * n.dot(l.normalize()).max(0.0);
            let expect = enc(albedo * e / std::f32::consts::PI);
            let got = px(&img, w, x, y)[0];
            assert!(
                (got as i32 - expect as i32).abs() <= 3,
                "pixel ({x},{y}): {got} vs formula {expect}"
            );
            checked += 1;
        }
    }
    assert!(checked > 30, "{checked}");
}

#[test]
fn a_mirror_shows_the_background_colour() {
    let bg = Vec3::new(0.2, 0.5, 0.8);
    let mirror = Material {
        metallic: 1.0,
        roughness: 0.0,
        ..Default::default()
    };
    let s = setup(vec![quad_y(0.0, 5.0, 0)], vec![mirror], vec![], vec![], bg);
    let cam = looking_down_from(3.0);
    let img = render(&s, &cam, 32, 32);
    assert_eq!(px(&img, 32, 16, 16), [enc(bg.x), enc(bg.y), enc(bg.z)]);
}

#[test]
fn refraction_follows_snell_and_total_internal_reflection_starts_at_the_critical_angle() {
    let n = Vec3::Y;
    for deg in [0.0f32, 15.0, 30.0, 60.0, 80.0] {
        let th = deg.to_radians();
        let dir = Vec3::new(th.sin(), -th.cos(), 0.0);
        let (t, f) = refract(dir, n, 1.0, 1.5).unwrap();
        let sin_t = t.x;
        assert!((sin_t - th.sin() / 1.5).abs() < 1e-5, "{deg}: sin {sin_t}");
        assert!(t.y < 0.0 && (0.0..=1.0).contains(&f));
    }
    // Inside glass (1.5 to 1.0): critical angle asin(1/1.5) = 41.81 degrees.
    let crit = (1.0f32 / 1.5).asin().to_degrees();
    for (deg, tir) in [(crit - 0.5, false), (crit + 0.5, true), (60.0, true)] {
        let th = deg.to_radians();
        let dir = Vec3::new(th.sin(), -th.cos(), 0.0);
        assert_eq!(refract(dir, n, 1.5, 1.0).is_none(), tir, "{deg} degrees");
    }
}

#[test]
fn a_glass_slab_offsets_a_ray_by_the_textbook_amount() {
    // Slab between y = 0 and y = -t, traced with the kernel and refracted by shading's rule.
    let t = 0.5;
    let mut slab = Mesh::default();
    for y in [0.0, -t] {
        slab.append_transformed(&quad_y(y, 10.0, 0), &glam::Affine3A::IDENTITY, 0);
    }
    let scene = Scene::from_tree(Arc::new(KdTree::build(&slab)));
    let th = 35f32.to_radians();
    let dir = Vec3::new(th.sin(), -th.cos(), 0.0);
    let r0 = Ray::new(
        Vec3::new(0.0, 1.0, 0.0) - dir * 0.0,
        dir,
        0.0,
        f32::INFINITY,
    );
    let h1 = scene.intersect(&r0);
    let p1 = r0.at(h1.t);
    let (d1, _) = refract(dir, Vec3::Y, 1.0, 1.5).unwrap();
    let r1 = Ray::new(p1, d1, 1e-4, f32::INFINITY);
    let h2 = scene.intersect(&r1);
    let p2 = r1.at(h2.t);
    let (d2, _) = refract(d1, Vec3::Y, 1.5, 1.0).unwrap();
    assert!(
        (d2 - dir).length() < 1e-5,
        "exit direction {d2} vs entry {dir}"
    );
    // Lateral offset: t sin(th - th_t) / cos(th_t).
    let th_t = (th.sin() / 1.5).asin();
    let expect = t * (th - th_t).sin() / th_t.cos();
    let undeviated = p1 + dir * ((p2.y - p1.y) / dir.y);
    let offset = (undeviated - p2).length() * (th.cos());
    assert!(
        (offset - expect).abs() < 1e-4,
        "offset {offset} vs {expect}"
    );
}

fn checker_2x2() -> Arc<Image> {
    // Texels: (0,0) black, (1,0) white, (0,1) white, (1,1) black; sRGB 0 and 255.
    let p = [
        0, 0, 0, 255, 255, 255, 255, 255, 255, 255, 255, 255, 0, 0, 0, 255,
    ];
    Arc::new(Image::from_srgb8(2, 2, &p).unwrap())
}

#[test]
fn checker_texture_samples_bilinearly_with_each_wrap_mode() {
    let tex = |wrap, filter| Texture {
        image: checker_2x2(),
        sampler: Sampler {
            wrap_u: wrap,
            wrap_v: wrap,
            filter,
        },
        uv_transform: None,
    };
    let lin = tex(Wrap::Repeat, Filter::Linear);
    // Texel centres read the texel; the image centre averages all four.
    assert_eq!(lin.sample(Vec2::new(0.25, 0.25)).x, 0.0);
    assert_eq!(lin.sample(Vec2::new(0.75, 0.25)).x, 1.0);
    assert!((lin.sample(Vec2::new(0.5, 0.5)).x - 0.5).abs() < 1e-6);
    // Halfway between texel centres along x on row 0: half black, half white.
    assert!((lin.sample(Vec2::new(0.5, 0.25)).x - 0.5).abs() < 1e-6);
    // Repeat: u = 1.25 is u = 0.25.
    assert_eq!(lin.sample(Vec2::new(1.25, 0.25)).x, 0.0);
    // Mirrored repeat: u = 1.25 mirrors to 0.75.
    assert_eq!(
        tex(Wrap::MirroredRepeat, Filter::Linear)
            .sample(Vec2::new(1.25, 0.25))
            .x,
        1.0
    );
    // Clamp to edge: far outside reads the edge texel.
    assert_eq!(
        tex(Wrap::ClampToEdge, Filter::Linear)
            .sample(Vec2::new(7.0, 0.25))
            .x,
        1.0
    );
    assert_eq!(
        tex(Wrap::ClampToEdge, Filter::Linear)
            .sample(Vec2::new(-7.0, 0.25))
            .x,
        0.0
    );
    // At u = 0 with repeat, bilinear blends the wrapped neighbour: half and half.
    assert!((lin.sample(Vec2::new(0.0, 0.25)).x - 0.5).abs() < 1e-6);
    // With clamp, the same point is the edge texel alone.
    assert_eq!(
        tex(Wrap::ClampToEdge, Filter::Linear)
            .sample(Vec2::new(0.0, 0.25))
            .x,
        0.0
    );
    // Nearest: no blending.
    assert_eq!(
        tex(Wrap::Repeat, Filter::Nearest)
            .sample(Vec2::new(0.49, 0.49))
            .x,
        0.0
    );
    assert_eq!(
        tex(Wrap::Repeat, Filter::Nearest)
            .sample(Vec2::new(0.51, 0.49))
            .x,
        1.0
    );
    // sRGB decoding: mid grey 188 is about 0.5 linear.
    assert!((srgb_to_linear(188.0 / 255.0) - 0.5).abs() < 0.01);
}

#[test]
fn an_alpha_masked_quad_casts_shadow_only_where_it_is_opaque() {
    // Left half of the mask texture transparent, right half opaque.
    let mut p = Vec::new();
    for _y in 0..4 {
        for x in 0..4 {
            p.extend_from_slice(&[200, 200, 200, if x < 2 { 0 } else { 255 }]);
        }
    }
    let img = Arc::new(Image::from_srgb8(4, 4, &p).unwrap());
    let mask_tex = Texture {
        image: img,
        sampler: Sampler {
            wrap_u: Wrap::ClampToEdge,
            wrap_v: Wrap::ClampToEdge,
            filter: Filter::Nearest,
        },
        uv_transform: None,
    };
    let ground = Material {
        base_color: Vec4::splat(0.8),
        ..Default::default()
    };
    let leaf = Material {
        base_color_texture: Some(0),
        alpha_mode: AlphaMode::Mask(0.5),
        ..Default::default()
    };
    let s = setup(
        vec![quad_y(0.0, 4.0, 0), quad_y(1.0, 1.0, 1)],
        vec![ground, leaf],
        vec![mask_tex],
        vec![Light {
            kind: quadray::shade::LightKind::Directional {
                direction: Vec3::NEG_Y,
            },
            color: Vec3::ONE,
            intensity: 3.0,
            range: None,
        }],
        Vec3::ZERO,
    );
    // Look at the ground from below the quad's height at a slant, so the ground under the
    // quad is visible beside it: sample ground points directly by rays from below.
    let cam = Camera {
        eye: Vec3::new(0.0, 0.5, 3.5),
        target: Vec3::new(0.0, 0.0, 0.0),
        up: Vec3::Y,
        vfov_deg: 60.0,
    };
    let (w, h) = (200, 150);
    let img = render(&s, &cam, w, h);
    let rays = cam.primary_rays(w, h).unwrap();
    let (mut lit, mut dark) = (0, 0);
    for y in 0..h {
        for x in 0..w {
            let r = rays.ray(x, y);
            let hit = s.scene.intersect(&r);
            if !hit.is_hit() {
                continue;
            }
            let p = r.at(hit.t);
            if p.y.abs() > 1e-3 || p.x.abs() > 0.9 || p.z.abs() > 0.9 || p.x.abs() < 0.1 {
                continue; // only ground points well inside the quad's footprint
            }
            let v = px(&img, w, x, y)[0];
            if p.x < 0.0 {
                // Under the transparent half: lit.
                assert!(v > 100, "ground at {p} under a hole is dark ({v})");
                lit += 1;
            } else {
                assert!(v < 10, "ground at {p} under the opaque half is lit ({v})");
                dark += 1;
            }
        }
    }
    assert!(lit > 20 && dark > 20, "lit {lit} dark {dark}");
}

/// The built-in scene, flattened, with the default tree settings.
fn default_scene() -> quadray::PreparedScene {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb");
    quadray::prepare(
        quadray::gltf::load(path).unwrap(),
        quadray::Layout::Flatten,
        &Default::default(),
    )
    .unwrap()
}

/// The largest difference between two images' bytes, channel by channel.
fn largest_channel_difference(a: &[u8], b: &[u8]) -> i32 {
    assert_eq!(a.len(), b.len(), "images of different sizes");
    a.iter()
        .zip(b)
        .map(|(a, b)| (*a as i32 - *b as i32).abs())
        .max()
        .unwrap()
}

/// Every packet width against mono at a size no packet footprint divides, so that edge
/// packets overhang their tiles: the same image, and the same work, since padding lanes
/// are neither shaded nor cast shadow rays.
#[test]
fn packet_shading_matches_mono_shading_on_the_default_scene() {
    use quadray::kernel::Kernel;
    let p = default_scene();
    let cam = p.camera.unwrap();
    let rays = cam.primary_rays(321, 241).unwrap();
    let pool = WorkerPool::new(2).unwrap();
    let mut settings = RenderSettings::default();
    settings.shade.scene_diagonal = p.bounds.diagonal();
    let render = |sel: KernelSelection| {
        render_frame(&pool, sel, &p.scene, &p.shading, &rays, &settings).unwrap()
    };
    let mono = render(KernelSelection::new(Kernel::Mono).unwrap());
    // Mono has no padding: one slot per pixel (and per secondary ray).
    assert!(mono.shaded_slots >= 321 * 241, "{}", mono.shaded_slots);
    for kernel in Kernel::PACKETS {
        // A width this CPU lacks runs on the portable backend: shading is what is tested.
        let sel = KernelSelection::new(kernel).unwrap_or(KernelSelection::portable(kernel));
        let packet = render(sel);
        let worst = largest_channel_difference(&mono.rgba8, &packet.rgba8);
        assert!(worst <= 1, "{kernel:?}: largest channel difference {worst}");
        assert_eq!(
            (
                packet.shaded_slots,
                packet.shadow_rays,
                packet.secondary_rays
            ),
            (mono.shaded_slots, mono.shadow_rays, mono.secondary_rays),
            "{kernel:?}: shaded slots, shadow rays and secondary rays"
        );
    }
}

#[test]
fn a_reused_frame_renders_what_a_fresh_one_does_through_size_and_depth_changes() {
    let p = default_scene();
    let cam = p.camera.unwrap();
    let pool = WorkerPool::new(2).unwrap();
    // Buffers full of values no render writes, larger and smaller than needed.
    let mut kept = Frame {
        rgba8: vec![7; 1_000_000],
        depth: Some(vec![-1.0; 10]),
        ..Default::default()
    };
    for (w, h, depth) in [
        (321, 241, true),
        (160, 120, false),
        (803, 601, true),
        (17, 9, true),
    ] {
        let rays = cam.primary_rays(w, h).unwrap();
        let mut settings = RenderSettings {
            depth,
            ..Default::default()
        };
        settings.shade.scene_diagonal = p.bounds.diagonal();
        let sel = KernelSelection::auto();
        let fresh = render_frame(&pool, sel, &p.scene, &p.shading, &rays, &settings).unwrap();
        render_frame_into(
            &pool, sel, &p.scene, &p.shading, &rays, &settings, &mut kept,
        )
        .unwrap();
        assert_eq!((kept.width, kept.height), (w, h));
        assert!(kept.rgba8 == fresh.rgba8, "{w}x{h}: the pixels differ");
        let bits = |d: &Option<Vec<f32>>| {
            d.as_ref()
                .map(|d| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        };
        assert_eq!(
            bits(&kept.depth),
            bits(&fresh.depth),
            "{w}x{h}: the depth differs"
        );
        assert_eq!(kept.depth.is_some(), depth);
        assert_eq!(kept.stats, fresh.stats, "{w}x{h}");
        assert_eq!(
            (kept.shadow_rays, kept.background_tiles, kept.simd_slots),
            (fresh.shadow_rays, fresh.background_tiles, fresh.simd_slots)
        );
    }
}

#[test]
fn simd_shading_of_coherent_groups_matches_one_by_one_shading_on_every_scene() {
    let pool = WorkerPool::new(2).unwrap();
    let mut scenes: Vec<(String, std::path::PathBuf, Option<Camera>, Option<Vec3>)> = vec![(
        "default".into(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb").into(),
        None,
        None,
    )];
    for s in common::shared_scenes() {
        scenes.push((
            s.name.clone(),
            s.file.clone(),
            Some(s.camera),
            Some(s.light),
        ));
    }
    for (name, file, camera, light) in scenes {
        let mut p = quadray::prepare(
            quadray::gltf::load(&file).unwrap(),
            quadray::Layout::Flatten,
            &Default::default(),
        )
        .unwrap();
        if let Some(l) = light {
            p.shading.lights = vec![quadray::scene_light(l, &p.bounds)];
        }
        let cam = camera.or(p.camera).unwrap();
        let rays = cam.primary_rays(240, 180).unwrap();
        // One frame with the best kernel under each shading setting compared.
        let render = |adjust: fn(&mut RenderSettings)| {
            let mut settings = RenderSettings::default();
            settings.shade.scene_diagonal = p.bounds.diagonal();
            adjust(&mut settings);
            render_frame(
                &pool,
                KernelSelection::auto(),
                &p.scene,
                &p.shading,
                &rays,
                &settings,
            )
            .unwrap()
        };
        let simd = render(|_| {});
        // The AVX2 build of the shading code gives the baseline build's bits.
        if !quadray::kernel::cpu_features().avx2 || quadray::kernel::scalar_forced() {
            println!("{name}: no AVX2 shading here; the baseline build is compared with itself");
        }
        let baseline = render(|s| s.shade.vex = false);
        assert!(
            baseline.rgba8 == simd.rgba8,
            "{name}: the AVX2 build of shading differs"
        );
        assert_eq!(
            (
                baseline.shadow_rays,
                baseline.secondary_rays,
                baseline.simd_slots
            ),
            (simd.shadow_rays, simd.secondary_rays, simd.simd_slots),
            "{name}"
        );
        let scalar = render(|s| s.shade.simd = false);
        assert_eq!(scalar.simd_slots, 0);
        // Both paths shade the same slots; the SIMD ones are a part of them.
        assert_eq!(simd.shaded_slots, scalar.shaded_slots, "{name}");
        assert!(simd.simd_slots <= simd.shaded_slots, "{name}");
        assert!(
            simd.simd_slots > 240 * 180 / 20,
            "{name}: only {} slots took the SIMD path",
            simd.simd_slots
        );
        let worst = largest_channel_difference(&simd.rgba8, &scalar.rgba8);
        println!(
            "{name}: {} of {} shaded slots shaded in SIMD, largest channel difference {worst}",
            simd.simd_slots, simd.shaded_slots
        );
        assert!(
            worst <= 1,
            "{name}: SIMD and one-by-one shading differ by {worst}/255"
        );
    }
}

#[test]
fn packet_shading_matches_mono_shading_on_every_shared_scene() {
    let pool = WorkerPool::new(2).unwrap();
    for s in common::shared_scenes() {
        let mut p = quadray::prepare(
            quadray::gltf::load(&s.file).unwrap(),
            quadray::Layout::Flatten,
            &Default::default(),
        )
        .unwrap();
        p.shading.lights = vec![quadray::scene_light(s.light, &p.bounds)];
        let rays = s.camera.primary_rays(240, 180).unwrap();
        let mut settings = RenderSettings::default();
        settings.shade.scene_diagonal = p.bounds.diagonal();
        let mono = render_frame(
            &pool,
            KernelSelection::new(quadray::kernel::Kernel::Mono).unwrap(),
            &p.scene,
            &p.shading,
            &rays,
            &settings,
        )
        .unwrap();
        let packet = render_frame(
            &pool,
            KernelSelection::auto(),
            &p.scene,
            &p.shading,
            &rays,
            &settings,
        )
        .unwrap();
        let diffs: Vec<i32> = mono
            .rgba8
            .chunks(4)
            .zip(packet.rgba8.chunks(4))
            .map(|(a, b)| {
                (0..3)
                    .map(|c| (a[c] as i32 - b[c] as i32).abs())
                    .max()
                    .unwrap()
            })
            .collect();
        let off = diffs.iter().filter(|d| **d > 1).count();
        println!(
            "{}: {off} of {} pixels differ by more than 1/255 between packet and mono shading",
            s.name,
            diffs.len()
        );
        assert_eq!(off, 0, "{}: {off} pixels differ by more than 1/255", s.name);
    }
}

/// A 256x256 checker of single texels, black and white.
fn fine_checker() -> Arc<Image> {
    let mut p = Vec::with_capacity(256 * 256 * 4);
    for y in 0..256u32 {
        for x in 0..256u32 {
            let c = if (x + y) % 2 == 0 { 0 } else { 255 };
            p.extend_from_slice(&[c, c, c, 255]);
        }
    }
    Arc::new(Image::from_srgb8(256, 256, &p).unwrap())
}

#[test]
fn mip_levels_average_in_linear_light_down_to_one_texel() {
    let img = fine_checker();
    assert_eq!(img.levels(), 9);
    for l in 1..9 {
        let m = img.level(l);
        assert_eq!((m.width(), m.height()), (256 >> l, 256 >> l));
        // Every texel below level 0 covers as many black texels as white ones: 0.5
        // in linear light (stored as sRGB 188, which decodes to 0.5029).
        let t = m.texel(0, 0);
        assert!((t.x - 0.5).abs() < 0.005, "level {l}: {t}");
    }
    // Odd sizes fold the last row and column in; no level is ever empty.
    let odd = Image::from_srgb8(5, 3, &[255; 5 * 3 * 4]).unwrap();
    assert_eq!(odd.levels(), 3);
    assert_eq!((odd.level(2).width(), odd.level(2).height()), (1, 1));
    assert_eq!(odd.level(9).width(), 1);
}

#[test]
fn a_minified_texture_is_read_at_the_mip_level_of_each_ray_cone() {
    // A 2x2 quad holding the 256-texel checker, seen from above so one pixel covers about
    // seven texels a side (the step not a whole number of texels, so full-resolution
    // reads alias): level 3, where every texel is 0.5.
    let tex = Texture {
        image: fine_checker(),
        sampler: Sampler::default(),
        uv_transform: None,
    };
    let mat = Material {
        base_color_texture: Some(0),
        ..Material::default()
    };
    let mut s = setup(
        vec![quad_y(0.0, 1.0, 0)],
        vec![mat],
        vec![tex],
        vec![],
        Vec3::ZERO,
    );
    s.shading.ambient = Vec3::ONE;
    let cam = Camera {
        eye: Vec3::new(0.0, 3.0, 0.0),
        target: Vec3::ZERO,
        up: Vec3::Z,
        vfov_deg: 60.0,
    };
    let (w, h) = (64, 64);
    let render_lod = |lod: bool| {
        let settings = RenderSettings {
            texture_lod: lod,
            ..RenderSettings::default()
        };
        render_with(&s, &cam, w, h, settings)
    };
    let centre = |img: &[u8]| -> Vec<u8> {
        (24..40)
            .flat_map(|y| (24..40).map(move |x| (x, y)))
            .map(|(x, y)| px(img, w, x, y)[0])
            .collect()
    };
    let mipped = centre(&render_lod(true));
    let mid = enc(0.5);
    for v in &mipped {
        assert!(
            v.abs_diff(mid) <= 2,
            "mipped pixel {v}, expected about {mid}"
        );
    }
    // At full resolution the same pixels alias between black and white.
    let full = centre(&render_lod(false));
    let (lo, hi) = (full.iter().min().unwrap(), full.iter().max().unwrap());
    assert!(hi - lo > 100, "full-resolution pixels span only {lo}..{hi}");
}

#[test]
fn srgb8_encoding_clamps_every_input_and_tracks_the_exact_curve() {
    assert_eq!(linear_to_srgb8(f32::NAN), 0);
    assert_eq!(linear_to_srgb8(-1.0), 0);
    assert_eq!(linear_to_srgb8(f32::NEG_INFINITY), 0);
    assert_eq!(linear_to_srgb8(0.0), 0);
    assert_eq!(linear_to_srgb8(1.0), 255);
    assert_eq!(linear_to_srgb8(7.5), 255);
    assert_eq!(linear_to_srgb8(f32::INFINITY), 255);
    let mut last = 0;
    for i in 0..=10_000 {
        let c = i as f32 / 10_000.0;
        let got = linear_to_srgb8(c);
        let exact = quadray::shade::linear_to_srgb(c) * 255.0;
        assert!(
            (got as f32 - exact).abs() <= 1.0,
            "{c}: {got} against {exact}"
        );
        assert!(got >= last, "not monotonic at {c}");
        last = got;
    }
}

#[test]
fn rgb_encoding_matches_the_channel_encoding_on_every_kind_of_input() {
    let lut = quadray::shade::srgb8_table();
    let special = [
        f32::NAN,
        f32::NEG_INFINITY,
        -1.0,
        -0.0,
        0.0,
        1e-7,
        0.0031308,
        0.5,
        0.99999,
        1.0,
        7.5,
        f32::MAX,
        f32::INFINITY,
    ];
    let mut values: Vec<f32> = special.to_vec();
    values.extend((0..=4096).map(|i| i as f32 / 4096.0));
    for (k, &r) in values.iter().enumerate() {
        let (g, b) = (
            values[(k * 7 + 3) % values.len()],
            values[(k * 13 + 5) % values.len()],
        );
        let got = lut.encode_rgb(Vec3::new(r, g, b));
        assert_eq!(
            got,
            [lut.encode(r), lut.encode(g), lut.encode(b), 255],
            "{r} {g} {b}"
        );
    }
}

/// A texture scaled by its KHR_texture_transform tiles the surface as UVs scaled by the
/// same factor do, pixel for pixel, under SIMD and one-by-one shading: the mapping and the
/// mip level both follow the transform.
#[test]
fn a_uv_transform_tiles_a_texture_as_scaled_uvs_do() {
    // An 8x8 checker shows where texels land; the 256x256 one, which mip levels turn grey,
    // shows which level is read.
    let coarse = {
        let p: Vec<u8> = (0..64u32)
            .flat_map(|i| {
                let c = if (i % 8 + i / 8) % 2 == 0 { 20 } else { 235 };
                [c, c, c, 255]
            })
            .collect();
        Arc::new(Image::from_srgb8(8, 8, &p).unwrap())
    };
    for image in [coarse, fine_checker()] {
        uv_transform_case(image);
    }
}

fn uv_transform_case(image: Arc<Image>) {
    let checker = |uv_transform| Texture {
        image: image.clone(),
        sampler: Sampler::default(),
        uv_transform,
    };
    let mat = Material {
        base_color_texture: Some(0),
        ..Material::default()
    };
    let twice =
        quadray::shade::UvTransform::from_offset_rotation_scale(Vec2::ZERO, 0.0, Vec2::splat(2.0));
    let scene = |uv_scale: f32, tex: Texture| {
        let mut quad = quad_y(0.0, 1.0, 0);
        for uv in quad.uvs.as_mut().unwrap() {
            *uv *= uv_scale;
        }
        let mut s = setup(vec![quad], vec![mat.clone()], vec![tex], vec![], Vec3::ZERO);
        s.shading.ambient = Vec3::ONE;
        s
    };
    let cam = Camera {
        // Close enough that texels cover several pixels (the fine checker is a flat grey
        // at the levels a far view reads), tilted so that the levels vary over the image.
        eye: Vec3::new(0.1, 0.5, 0.4),
        target: Vec3::new(-0.2, 0.0, -0.3),
        up: Vec3::Z,
        vfov_deg: 60.0,
    };
    let (w, h) = (96, 72);
    for simd in [true, false] {
        let img = |s: &Setup| render_simd(s, &cam, w, h, simd);
        let transformed = img(&scene(1.0, checker(Some(twice))));
        let scaled_uvs = img(&scene(2.0, checker(None)));
        let plain = img(&scene(1.0, checker(None)));
        assert!(
            transformed == scaled_uvs,
            "simd {simd}: the transform is not the scaled UVs"
        );
        assert!(
            transformed != plain,
            "simd {simd}: the transform changed nothing"
        );
    }
}

/// Vertex colours multiply the base colour, interpolated over each triangle, and the SIMD
/// surfaces give the one-by-one surfaces' pixels exactly.
#[test]
fn vertex_colours_tint_the_surface_alike_in_simd_and_one_by_one() {
    let red = Vec4::new(1.0, 0.05, 0.05, 1.0);
    let blue = Vec4::new(0.05, 0.05, 1.0, 1.0);
    // Corners in quad_y's order: (-h, -h), (h, -h), (h, h), (-h, h) in x and z.
    let quad = quad_y(0.0, 1.0, 0)
        .with_colors(vec![red, blue, blue, blue])
        .unwrap();
    let mut s = setup(
        vec![quad],
        vec![Material::default()],
        vec![],
        vec![],
        Vec3::ZERO,
    );
    s.shading.ambient = Vec3::ONE;
    let cam = Camera {
        eye: Vec3::new(0.0, 2.0, 0.0),
        target: Vec3::ZERO,
        up: Vec3::Z,
        vfov_deg: 50.0,
    };
    let (w, h) = (64, 64);
    let img = |simd: bool| render_simd(&s, &cam, w, h, simd);
    let (simd, scalar) = (img(true), img(false));
    assert!(simd == scalar, "SIMD and one-by-one vertex colours differ");
    // Which image corner shows the red vertex depends on the camera's axes; one corner is
    // red, the opposite one blue.
    let corners = [(4, 4), (w - 5, 4), (4, h - 5), (w - 5, h - 5)].map(|(x, y)| px(&simd, w, x, y));
    let reddest = corners.iter().filter(|p| p[0] > 200 && p[2] < 120).count();
    let bluest = corners.iter().filter(|p| p[2] > 200 && p[0] < 120).count();
    assert_eq!((reddest, bluest), (1, 3), "corners {corners:?}");
}

/// A normal map tilts the shading normal as vertex normals tilted by the same amount do,
/// in glTF's tangent frame (+X along increasing U, +Y toward the image's top, which is
/// decreasing V), with the mesh's tangents and with the triangle's own from its UVs, for
/// mirrored UVs too; SIMD and one-by-one shading give the same pixels.
#[test]
fn a_normal_map_tilts_the_surface_as_tilted_vertex_normals_do() {
    // quad_y faces +y with U along +x and V along +z: the tangent is +x and the image's
    // top is -z. Mirrored (U along -x), the tangent is -x with handedness -1.
    let light = Light::point(Vec3::new(1.5, 1.2, -0.8), 6.0);
    let cam = Camera {
        eye: Vec3::new(0.0, 2.0, 0.0),
        target: Vec3::ZERO,
        up: Vec3::Z,
        vfov_deg: 50.0,
    };
    let (w, h) = (48, 48);
    let img = |s: &Setup, simd: bool| render_simd(s, &cam, w, h, simd);
    // Texels (bytes) of tangent-space normals tilted along X, along Y, and both.
    for (texel, scale) in [
        ([200u8, 128, 230], 1.0),
        ([128, 60, 240], 1.0),
        ([90, 170, 220], 0.5),
    ] {
        let tn = Vec3::from_array(texel.map(|b| 2.0 * (b as f32 / 255.0) - 1.0))
            * Vec3::new(scale, scale, 1.0);
        let image = Arc::new(
            Image::from_unorm8(2, 2, &[texel[0], texel[1], texel[2], 255].repeat(4)).unwrap(),
        );
        let map = Texture {
            image,
            sampler: Sampler::default(),
            uv_transform: None,
        };
        let mapped = Material {
            normal_texture: Some(0),
            normal_scale: scale,
            ..Material::default()
        };
        for mirrored in [false, true] {
            let mut quad = quad_y(0.0, 1.0, 0);
            if mirrored {
                for uv in quad.uvs.as_mut().unwrap() {
                    uv.x = 1.0 - uv.x;
                }
            }
            let (t, sign) = if mirrored {
                (-Vec3::X, -1.0)
            } else {
                (Vec3::X, 1.0)
            };
            let b = Vec3::Y.cross(t) * sign;
            let tilted = (t * tn.x + b * tn.y + Vec3::Y * tn.z).normalize();
            let mut reference = quad.clone();
            reference.normals = Some(vec![tilted; 4]);
            let expected = render(
                &setup(
                    vec![reference],
                    vec![Material::default()],
                    vec![],
                    vec![light],
                    Vec3::ZERO,
                ),
                &cam,
                w,
                h,
            );
            let with_tangents = quad.clone().with_tangents(vec![t.extend(sign); 4]).unwrap();
            let mut generated = quad.clone();
            assert_eq!(generated.generate_tangents(), 4);
            for (what, mesh) in [
                ("mesh tangents", with_tangents),
                ("generated tangents", generated),
                ("UV tangents", quad.clone()),
            ] {
                let s = setup(
                    vec![mesh],
                    vec![mapped.clone()],
                    vec![map.clone()],
                    vec![light],
                    Vec3::ZERO,
                );
                let (simd, scalar) = (img(&s, true), img(&s, false));
                assert!(
                    simd == scalar,
                    "{texel:?} mirrored {mirrored}, {what}: SIMD and one-by-one differ"
                );
                let worst = largest_channel_difference(&simd, &expected);
                assert!(
                    worst <= 1,
                    "{texel:?} mirrored {mirrored}, {what}: {worst} levels from tilted normals"
                );
            }
            // The map changes the picture at all (the test would otherwise pass unmapped).
            let flat = render(
                &setup(
                    vec![quad],
                    vec![Material::default()],
                    vec![],
                    vec![light],
                    Vec3::ZERO,
                ),
                &cam,
                w,
                h,
            );
            assert!(
                largest_channel_difference(&flat, &expected) > 10,
                "{texel:?}: the tilt is too small to test"
            );
        }
    }
}

/// An occlusion map scales the ambient light by `1 + strength (r - 1)`, its red channel
/// read as data, and only the ambient light: SIMD and one-by-one shading give the same
/// pixels, and a strength of 0 is no map at all.
#[test]
fn an_occlusion_map_dims_the_ambient_light_by_its_strength() {
    let cam = looking_down_from(2.0);
    let (w, h) = (32, 32);
    let red = 77u8;
    let image = Arc::new(Image::from_unorm8(2, 2, &[red, 200, 10, 255].repeat(4)).unwrap());
    let map = Texture {
        image,
        sampler: Sampler::default(),
        uv_transform: None,
    };
    let grey = Vec4::new(0.5, 0.5, 0.5, 1.0);
    let centre = |strength: Option<f32>, light: Option<Light>| {
        let mat = Material {
            base_color: grey,
            occlusion_texture: strength.map(|_| 0),
            occlusion_strength: strength.unwrap_or(1.0),
            ..Material::default()
        };
        let mut s = setup(
            vec![quad_y(0.0, 1.0, 0)],
            vec![mat],
            vec![map.clone()],
            light.into_iter().collect(),
            Vec3::ZERO,
        );
        s.shading.ambient = Vec3::splat(0.8);
        let img = |simd: bool| render_simd(&s, &cam, w, h, simd);
        let (simd, scalar) = (img(true), img(false));
        assert!(
            simd == scalar,
            "strength {strength:?}: SIMD and one-by-one differ"
        );
        px(&simd, w, w / 2, h / 2)
    };
    let r = red as f32 / 255.0;
    for strength in [1.0f32, 0.5] {
        let reach = 1.0 + strength * (r - 1.0);
        let expected = enc(0.5 * 0.8 * reach);
        assert_eq!(
            centre(Some(strength), None),
            [expected; 3],
            "strength {strength}"
        );
    }
    assert_eq!(centre(Some(0.0), None), centre(None, None));
    assert_eq!(centre(None, None), [enc(0.5 * 0.8); 3]);
    // Direct light is not dimmed: with a light, the map takes away the ambient part only.
    let light = Light::point(Vec3::new(0.0, 1.0, 0.0), 0.25);
    let lit = |strength| {
        let [c, _, _] = centre(strength, Some(light));
        srgb_to_linear(c as f32 / 255.0)
    };
    let (mapped, unmapped) = (lit(Some(1.0)), lit(None));
    let ambient_loss = 0.5 * 0.8 * (1.0 - r);
    assert!(
        (unmapped - mapped - ambient_loss).abs() < 0.01,
        "lit {mapped} against {unmapped}: lost {} of the ambient's {ambient_loss}",
        unmapped - mapped
    );
}

/// A metallic-roughness map decides Whitted's metal lobe texel by texel: blue scales the
/// metalness factor and green the roughness factor, and a point mirrors the background
/// (tinted by its base colour, weighted by its metalness) only where its roughness is
/// under 0.5. A map on a material whose metalness factor is 0 changes nothing. SIMD and
/// one-by-one shading give the same bytes, also under a light (which lights the diffuse
/// share that the metal lobe leaves) and with a sphere in the mirror.
#[test]
fn a_metallic_roughness_map_mirrors_where_it_is_smooth_metal() {
    let cam = looking_down_from(2.0);
    let (w, h) = (32, 32);
    let bg = Vec3::new(0.2, 0.5, 0.8);
    let grey = 0.5;
    let ambient = 0.8;
    // The frame under a one-texel map of green `g` and blue `b` (None: no map) on a
    // material of metalness factor `metal` and roughness factor 1; with `lit`, a point
    // light above and a sphere over the quad.
    let frame = |texel: Option<(u8, u8)>, metal: f32, lit: bool| {
        let map = texel.map(|(g, b)| Texture {
            image: Arc::new(Image::from_unorm8(1, 1, &[0, g, b, 255]).unwrap()),
            sampler: Sampler::default(),
            uv_transform: None,
        });
        let mat = Material {
            base_color: Vec4::new(grey, grey, grey, 1.0),
            metallic: metal,
            roughness: 1.0,
            metallic_roughness_texture: map.as_ref().map(|_| 0),
            ..Material::default()
        };
        let mut meshes = vec![quad_y(0.0, 1.0, 0)];
        let mut lights = vec![];
        if lit {
            let mut ball = sphere(0.3, 16, 8);
            for p in &mut ball.positions {
                *p += Vec3::new(0.4, 0.9, 0.3);
            }
            meshes.push(ball);
            lights.push(Light::point(Vec3::new(-0.5, 1.5, -0.5), 2.0));
        }
        let mut s = setup(meshes, vec![mat], map.into_iter().collect(), lights, bg);
        s.shading.ambient = Vec3::splat(ambient);
        let img = |simd: bool| render_simd(&s, &cam, w, h, simd);
        let (simd, scalar) = (img(true), img(false));
        assert!(
            simd == scalar,
            "{texel:?}, {metal}, lit {lit}: SIMD and one-by-one differ"
        );
        simd
    };
    let centre = |texel, metal| px(&frame(texel, metal, false), w, w / 2, h / 2);
    // Ambient light on the base colour, plus the mirrored background at `metalness`.
    let expected = |metalness: f32| (grey * ambient + grey * metalness * bg).to_array().map(enc);
    let diffuse = [enc(grey * ambient); 3];
    assert_eq!(centre(None, 1.0), diffuse, "roughness 1 never mirrors");
    assert_eq!(centre(Some((255, 255)), 1.0), diffuse, "rough texel");
    assert_eq!(centre(Some((0, 0)), 1.0), diffuse, "smooth, not metal");
    let close = |a: [u8; 3], b: [u8; 3]| a.iter().zip(&b).all(|(x, y)| x.abs_diff(*y) <= 1);
    for (g, b, metal) in [
        (0u8, 255u8, 1.0f32),
        (100, 255, 1.0),
        (0, 128, 1.0),
        (0, 255, 0.5),
    ] {
        let metalness = metal * (b as f32 / 255.0);
        let got = centre(Some((g, b)), metal);
        assert!(
            close(got, expected(metalness)),
            "green {g}, blue {b}, factor {metal}: {got:?}, not {:?}",
            expected(metalness)
        );
        assert_ne!(got, diffuse);
    }
    // Green 128 is roughness 0.502: just rough enough not to mirror.
    assert_eq!(centre(Some((128, 255)), 1.0), diffuse);
    assert_eq!(
        centre(Some((0, 255)), 0.0),
        diffuse,
        "a metalness factor of 0"
    );
    // Under the light the metal lobe takes its share from the diffuse light.
    let matte = frame(Some((255, 255)), 1.0, true);
    assert_ne!(matte, frame(Some((0, 128)), 1.0, true));
    assert_ne!(matte, frame(Some((0, 255)), 1.0, true));
}

/// Exposure scales the shaded radiance by a power of two ahead of the encode, exactly: a
/// scene lit and backed 8 times brighter shown 3 stops down gives the same bytes. Tone
/// curves map each pixel by their formula: misses (traced, or in tiles culled untraced) to
/// the curve of the background exactly, hits to within 2 levels of the curve of their
/// unclipped radiance. Under `Clamp` the bright background clips to white.
#[test]
fn exposure_and_tone_curves_map_the_shaded_radiance() {
    use quadray::shade::{DisplayMapping, ToneMap};
    let bg = Vec3::new(0.05, 0.2, 0.6);
    let scene = |scale: f32| {
        setup(
            vec![quad_y(0.0, 0.5, 0)],
            vec![Material {
                base_color: Vec4::new(0.8, 0.6, 0.3, 1.0),
                ..Default::default()
            }],
            vec![],
            vec![Light::point(Vec3::new(1.0, 3.0, 1.0), 10.0 * scale)],
            bg * scale,
        )
    };
    let cam = Camera {
        eye: Vec3::new(0.0, 4.0, 0.0),
        target: Vec3::ZERO,
        up: Vec3::Z,
        vfov_deg: 40.0,
    };
    let (w, h) = (96, 72);
    let frame = |s: &Setup, exposure: f32, tone_map: ToneMap, cull: bool| {
        let settings = RenderSettings {
            depth: true,
            cull_empty_tiles: cull,
            display: DisplayMapping { exposure, tone_map },
            ..RenderSettings::default()
        };
        frame_with(s, &cam, w, h, settings)
    };
    let (plain, bright) = (scene(1.0), scene(8.0));
    let shown = frame(&plain, 0.0, ToneMap::Clamp, true);
    assert!(
        frame(&bright, -3.0, ToneMap::Clamp, true).rgba8 == shown.rgba8,
        "8 times the light at -3 stops differs from the plain scene"
    );
    let depth = shown.depth.as_ref().unwrap();
    let hits = depth.iter().filter(|t| t.is_finite()).count();
    assert!(hits > 500 && hits < (w * h) as usize - 500, "{hits} hits");
    assert!(shown.background_tiles > 0, "no tile was culled");
    for tone_map in [ToneMap::Reinhard, ToneMap::Aces] {
        let mapped = frame(&bright, 0.0, tone_map, true);
        assert!(
            frame(&bright, 0.0, tone_map, false).rgba8 == mapped.rgba8,
            "{tone_map:?}: culled tiles differ from traced ones"
        );
        for (i, t) in depth.iter().enumerate() {
            for c in 0..3 {
                let got = mapped.rgba8[4 * i + c];
                if t.is_finite() {
                    let radiance = 8.0 * srgb_to_linear(shown.rgba8[4 * i + c] as f32 / 255.0);
                    let want = enc(tone_map.apply(radiance));
                    assert!(
                        got.abs_diff(want) <= 2,
                        "{tone_map:?} pixel {i} channel {c}: {got}, the curve of {radiance} is {want}"
                    );
                } else {
                    let want = enc(tone_map.apply(8.0 * bg[c]));
                    assert_eq!(got, want, "{tone_map:?}: background pixel {i} channel {c}");
                }
            }
        }
    }
    let clipped = frame(&bright, 0.0, ToneMap::Clamp, true);
    let corner = px(&clipped.rgba8, w, 0, 0);
    assert_eq!(corner, [enc(0.4), 255, 255]);
}

/// Glass facing glass splits every ray in two at each bounce; at a depth of 40 that would
/// be 2^40 rays a pixel. The batch's budget of secondary rays bounds the work: the frame
/// finishes with at most `SECONDARY_PER_PRIMARY` secondary rays per pixel, and at the
/// default depth (3) nothing is dropped, so its image is the one it always was.
#[test]
fn facing_glass_at_any_depth_casts_a_bounded_number_of_rays() {
    let glass = Material {
        transmission: 1.0,
        ior: 1.5,
        ..Default::default()
    };
    let s = setup(
        vec![quad_y(0.0, 4.0, 0), quad_y(0.5, 4.0, 0)],
        vec![glass],
        vec![],
        vec![Light::point(Vec3::new(0.0, 3.0, 0.0), 5.0)],
        Vec3::new(0.3, 0.5, 0.7),
    );
    let cam = Camera {
        eye: Vec3::new(0.0, 2.0, 0.3),
        target: Vec3::new(0.0, 0.0, 0.0),
        up: Vec3::Z,
        vfov_deg: 40.0,
    };
    let (w, h) = (24, 18);
    let depth = |max_depth: u32| {
        let mut settings = RenderSettings::default();
        settings.shade.max_depth = max_depth;
        frame_with(&s, &cam, w, h, settings)
    };
    let shallow = depth(3);
    // Every pixel sees glass: 2 + 4 + 8 splits at most, all within the budget.
    assert!(
        shallow.secondary_rays > (w * h) as u64,
        "{}",
        shallow.secondary_rays
    );
    assert!(shallow.secondary_rays <= 14 * (w * h) as u64);
    let deep = depth(40);
    let budget = quadray::shade::SECONDARY_PER_PRIMARY * (w * h) as u64;
    assert!(
        deep.secondary_rays > shallow.secondary_rays && deep.secondary_rays <= budget,
        "{} secondary rays at depth 40, budget {budget}",
        deep.secondary_rays
    );
}

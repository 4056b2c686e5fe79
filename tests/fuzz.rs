//! Bounded fuzzing on stable Rust with proptest: the glTF loader on mutated files and on
//! edited JSON; kd-tree build plus traversal on random triangles and rays against brute
//! force; shaded frames of surfaces, materials, textures and lights made of hostile
//! numbers; and the plugin's caches after random edits of its world, against a fresh
//! world's frame. A longer run: `QUADRAY_FUZZ_SEED=random PROPTEST_CASES=100000 cargo test
//! --test fuzz`. Every failure proptest finds is kept in `tests/fuzz.proptest-regressions`
//! and replayed first.

use std::path::Path;
use std::sync::Arc;

use bevy_app::App;
use bevy_ecs::prelude::Entity;

use glam::{Vec2, Vec3, Vec4};
use proptest::prelude::*;
use quadray::accel::{KdSettings, KdTree, Mesh};
use quadray::gltf::{LoadOptions, load_from_slice};
use quadray::kernel::{
    Camera, HitBatch, Instance, Kernel, KernelSelection, Ray, RayBatch, Scene, SceneError,
    intersect_batch, occluded_batch,
};
use quadray::plugin::{
    MeshInstance, QuadraySettings, RenderStatus, RenderedImage, ShadeEnvironment, TraceCamera,
    TraceKernel, TraceLight, TraceMaterial, TraceMaterials, TraceMesh,
};
use quadray::sched::{RenderSettings, WorkerPool, render_frame};
use quadray::shade::{
    AlphaMode, DisplayMapping, Filter, Image, Light, LightKind, Material, Sampler, ShadingScene,
    Texture, ToneMap, UvTransform, Wrap,
};

/// `PROPTEST_CASES` overrides the bounded default.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A fixed seed, so the suite is the same run every time; `QUADRAY_FUZZ_SEED=random` (or a
/// number) explores further.
fn seed() -> proptest::test_runner::RngSeed {
    match std::env::var("QUADRAY_FUZZ_SEED").ok().as_deref() {
        Some("random") => proptest::test_runner::RngSeed::Random,
        Some(n) => n
            .parse()
            .map(proptest::test_runner::RngSeed::Fixed)
            .unwrap_or(proptest::test_runner::RngSeed::Fixed(0x5eed)),
        None => proptest::test_runner::RngSeed::Fixed(0x5eed),
    }
}

fn default_glb() -> &'static [u8] {
    static B: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    B.get_or_init(quadray::default_scene::default_scene_glb)
}

#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Truncate(usize),
    Insert(usize, Vec<u8>),
    Overwrite(usize, u32),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
        any::<usize>().prop_map(Edit::Truncate),
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 1..16)
        )
            .prop_map(|(i, v)| Edit::Insert(i, v)),
        (
            any::<usize>(),
            prop_oneof![Just(0u32), Just(u32::MAX), Just(0x7fff_ffff), any::<u32>()]
        )
            .prop_map(|(i, v)| Edit::Overwrite(i, v)),
    ]
}

fn apply(mut b: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        if b.is_empty() {
            break;
        }
        match e {
            Edit::Flip(i, x) => {
                let n = b.len();
                b[i % n] ^= x | 1;
            }
            Edit::Truncate(i) => {
                let n = b.len();
                b.truncate(i % n);
            }
            Edit::Insert(i, v) => {
                let n = b.len();
                b.splice(i % n..i % n, v.iter().copied());
            }
            Edit::Overwrite(i, v) => {
                let n = b.len();
                let at = i % n;
                for (k, byte) in v.to_le_bytes().iter().enumerate() {
                    if at + k < n {
                        b[at + k] = *byte;
                    }
                }
            }
        }
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(300), rng_seed: seed(), failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::WithSource("proptest-regressions"))), ..ProptestConfig::default() })]

    /// A mutated file loads or fails with an error naming it; it never panics, and what
    /// loads can be prepared and traced.
    #[test]
    fn loader_never_panics_on_mutated_files(edits in proptest::collection::vec(edit(), 1..6)) {
        let bytes = apply(default_glb().to_vec(), &edits);
        match load_from_slice(&bytes, None, Path::new("fuzz.glb"), &LoadOptions::default()) {
            Ok(scene) => {
                if let Ok(p) = quadray::prepare(scene, quadray::Layout::Instanced, &KdSettings::FAST) {
                    let r = Ray::new(Vec3::new(5.0, 3.0, 6.0), Vec3::new(-0.6, -0.3, -0.7).normalize(), 0.0, f32::INFINITY);
                    let _ = p.scene.intersect(&r);
                }
            }
            Err(e) => prop_assert!(e.to_string().starts_with("fuzz.glb: ")),
        }
    }
}

/// Builder settings as a careless caller might set them: every field from its edges.
fn kd_settings() -> impl Strategy<Value = KdSettings> {
    let cost = || {
        prop_oneof![
            Just(0.0f32),
            Just(-1.0),
            Just(f32::NAN),
            Just(f32::INFINITY),
            Just(1e-30),
            Just(1e30),
            0.1f32..10.0
        ]
    };
    let count = || {
        prop_oneof![
            Just(0u32),
            Just(1),
            Just(2),
            Just(3),
            Just(8),
            Just(256),
            Just(u32::MAX)
        ]
    };
    (
        (cost(), cost(), cost()),
        (
            prop_oneof![
                Just(0u32),
                Just(1),
                Just(2),
                Just(5),
                Just(64),
                Just(1000),
                Just(u32::MAX)
            ],
            count(),
            count(),
            (count(), count(), count()),
        ),
        (
            any::<bool>(),
            any::<bool>(),
            count(),
            count(),
            prop_oneof![Just(0usize), Just(1), Just(64), Just(usize::MAX)],
        ),
    )
        .prop_map(
            |(
                (traversal_cost, intersection_cost, empty_bonus),
                (max_depth, leaf_size, bins, (exact_below, refine_below, collapse_below)),
                (watertight, longest_axis_only, clip_from, bin_sample, treelet_min_nodes),
            )| KdSettings {
                traversal_cost,
                intersection_cost,
                empty_bonus,
                max_depth,
                leaf_size,
                bins,
                exact_below,
                refine_below,
                collapse_below,
                watertight,
                longest_axis_only,
                clip_from,
                bin_sample,
                treelet_min_nodes,
            },
        )
}

fn coord() -> impl Strategy<Value = f32> {
    prop_oneof![8 => -2.0f32..2.0, 1 => Just(0.0f32), 1 => Just(1.0f32), 1 => Just(-1.0f32)]
}
fn point() -> impl Strategy<Value = Vec3> {
    (coord(), coord(), coord()).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(64), rng_seed: seed(), ..ProptestConfig::default() })]

    /// Random (often degenerate, axis-aligned, shared-vertex) triangles and rays, at sizes
    /// from 2^-100 to 2^100: every preset's tree, and the tree of settings drawn from every field's edges, validates,
    /// and mono, every packet width and brute force agree.
    #[test]
    fn kd_tree_and_packets_agree_with_brute_force(
        tris in proptest::collection::vec((point(), point(), point()), 1..120),
        rays in proptest::collection::vec((point(), point()), 32..33),
        custom in kd_settings(),
        exponent in prop_oneof![3 => Just(0i32), 1 => -100i32..=100],
    ) {
        // Scenes of every size: a power of two scales triangles and ray origins alike.
        let f = 2f32.powi(exponent);
        let soup: Vec<[Vec3; 3]> = tris.iter().map(|(a, b, c)| [*a * f, *b * f, *c * f]).collect();
        let mesh = Mesh::from_soup(&soup);
        for preset in [KdSettings::FAST, KdSettings::BALANCED, KdSettings::QUALITY, KdSettings::REBUILD, custom] {
            let tree = KdTree::build_with(&mesh, &preset);
            prop_assert!(tree.validate(&mesh).is_ok(), "{:?}", tree.validate(&mesh));
            let scene = Scene::from_tree(Arc::new(tree));
            let mut batch = RayBatch::new(rays.len());
            for (i, (o, t)) in rays.iter().enumerate() {
                let o = *o * 2.0;
                let d = (*t - o).normalize_or_zero();
                let o = o * f;
                batch.set(i, &Ray::new(o, d, 0.0, f32::INFINITY));
            }
            let mut hits = HitBatch::default();
            let mut occ = Vec::new();
            for k in Kernel::PACKETS {
                for sel in KernelSelection::every_backend(k) {
                    intersect_batch(sel, &scene, &batch, &mut hits);
                    occluded_batch(sel, &scene, &batch, &mut occ);
                    prop_assert!(occ.len() >= rays.len());
                    for (i, &occluded) in occ.iter().enumerate().take(rays.len()) {
                        let r = batch.get(i);
                        let bf = scene.intersect_brute(&r);
                        let mono = scene.intersect(&r);
                        let h = hits.get(i);
                        // Packets never miss what brute force finds closer than mono's answer.
                        prop_assert_eq!(h.is_hit(), bf.is_hit(), "{:?} {:?}: {:?} vs brute {:?}", k, sel.backend(), r, bf);
                        if bf.is_hit() {
                            prop_assert!(h.t == bf.t || h.t == mono.t, "{:?} {:?}: {:?}: t {} brute {} mono {} (triangles {} {} {}, lane {})", k, sel.backend(), r, h.t, bf.t, mono.t, h.prim, bf.prim, mono.prim, i);
                        }
                        prop_assert_eq!(occluded, scene.occluded_brute(&r), "occlusion of {:?}", r);
                    }
                }
            }
        }
    }
}

/// Mostly ordinary numbers, often the ones that break arithmetic: zero, NaN, infinities,
/// and magnitudes at the ends of f32's range.
fn wild() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -2.0f32..2.0,
        1 => Just(0.0f32),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(f32::MAX),
        1 => Just(-1e30f32),
        1 => Just(1e-30f32),
        1 => -1e6f32..1e6,
    ]
}
fn wild2() -> impl Strategy<Value = Vec2> {
    (wild(), wild()).prop_map(|(x, y)| Vec2::new(x, y))
}
fn wild3() -> impl Strategy<Value = Vec3> {
    (wild(), wild(), wild()).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}
fn wild4() -> impl Strategy<Value = Vec4> {
    (wild(), wild(), wild(), wild()).prop_map(|(x, y, z, w)| Vec4::new(x, y, z, w))
}

fn wrap() -> impl Strategy<Value = Wrap> {
    prop_oneof![
        Just(Wrap::Repeat),
        Just(Wrap::MirroredRepeat),
        Just(Wrap::ClampToEdge)
    ]
}

/// A small image under a random sampler and, sometimes, a random UV transform.
fn texture() -> impl Strategy<Value = Texture> {
    (
        1u32..7,
        1u32..7,
        any::<u64>(),
        wrap(),
        wrap(),
        any::<bool>(),
        proptest::option::of((wild2(), wild(), wild2())),
    )
        .prop_map(|(w, h, seed, wrap_u, wrap_v, linear, transform)| {
            let bytes: Vec<u8> = (0..w * h * 4)
                .map(|i| (seed.rotate_left(i) & 0xff) as u8)
                .collect();
            let image = if seed % 2 == 0 {
                Image::from_srgb8(w, h, &bytes)
            } else {
                Image::from_unorm8(w, h, &bytes)
            };
            Texture {
                image: Arc::new(image.unwrap()),
                sampler: Sampler {
                    wrap_u,
                    wrap_v,
                    filter: if linear {
                        Filter::Linear
                    } else {
                        Filter::Nearest
                    },
                },
                uv_transform: transform
                    .map(|(o, r, s)| UvTransform::from_offset_rotation_scale(o, r, s)),
            }
        })
}

/// A texture slot: none, one of the two textures, or one past them.
fn slot() -> impl Strategy<Value = Option<usize>> {
    proptest::option::of(0usize..3)
}

fn material() -> impl Strategy<Value = Material> {
    (
        (wild4(), slot(), wild(), wild3(), slot()),
        (slot(), wild(), slot(), wild(), slot()),
        (0u8..3, wild(), wild(), wild(), any::<bool>(), wild()),
    )
        .prop_map(
            |(
                (base_color, base_tex, metallic, emissive, emissive_tex),
                (normal_tex, normal_scale, occ_tex, occ_strength, metal_rough_tex),
                (alpha, cutoff, transmission, ior, double_sided, roughness),
            )| Material {
                base_color,
                base_color_texture: base_tex,
                metallic,
                roughness,
                emissive,
                emissive_texture: emissive_tex,
                normal_texture: normal_tex,
                normal_scale,
                occlusion_texture: occ_tex,
                occlusion_strength: occ_strength,
                metallic_roughness_texture: metal_rough_tex,
                alpha_mode: [AlphaMode::Opaque, AlphaMode::Mask(cutoff), AlphaMode::Blend]
                    [alpha as usize],
                transmission,
                ior,
                double_sided,
                ..Material::default()
            },
        )
}

/// Render settings as a careless caller might set them: tiles of any side, any sample
/// count, jitter, bounce depth, cone spread, scene size and display mapping.
fn render_settings() -> impl Strategy<Value = (RenderSettings, Option<f32>)> {
    let side = prop_oneof![
        Just(0u32),
        Just(1),
        Just(3),
        Just(4),
        Just(5),
        Just(17),
        Just(32),
        Just(1000),
        Just(u32::MAX - 2),
        Just(u32::MAX)
    ];
    let spp = prop_oneof![
        Just(0u32),
        Just(1),
        Just(2),
        Just(3),
        Just(16),
        Just(17),
        Just(u32::MAX)
    ];
    let depth = prop_oneof![Just(0u32), Just(1), Just(3), Just(8), Just(64)];
    (
        (side, spp, (wild(), wild()), depth),
        (any::<bool>(), any::<bool>(), any::<bool>(), any::<bool>()),
        (wild(), proptest::option::of(wild()), wild(), 0usize..3),
    )
        .prop_map(
            |(
                (tile, samples_axis, jitter, max_depth),
                (texture_lod, cull_empty_tiles, shadows, depth_image),
                (pixel_spread, diagonal, exposure, tone),
            )| {
                let mut s = RenderSettings {
                    tile,
                    samples_axis,
                    jitter,
                    depth: depth_image,
                    texture_lod,
                    cull_empty_tiles,
                    display: DisplayMapping {
                        exposure,
                        tone_map: ToneMap::ALL[tone],
                    },
                    ..RenderSettings::default()
                };
                s.shade.max_depth = max_depth;
                s.shade.shadows = shadows;
                s.shade.pixel_spread = pixel_spread;
                (s, diagonal)
            },
        )
}

fn light() -> impl Strategy<Value = Light> {
    (
        0u8..3,
        wild3(),
        wild3(),
        wild(),
        wild(),
        wild3(),
        wild(),
        proptest::option::of(wild()),
    )
        .prop_map(
            |(kind, position, direction, inner_cone, outer_cone, color, intensity, range)| Light {
                kind: match kind {
                    0 => LightKind::Point { position },
                    1 => LightKind::Spot {
                        position,
                        direction,
                        inner_cone,
                        outer_cone,
                    },
                    _ => LightKind::Directional { direction },
                },
                color,
                intensity,
                range,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(64), rng_seed: seed(), ..ProptestConfig::default() })]

    /// A grid facing the camera, its vertex normals, UVs, colours and tangents and its
    /// materials, textures, lights, placements and eye drawn from numbers that break
    /// arithmetic, renders at
    /// an odd size with packets and mono, with SIMD and one-by-one shading: never a
    /// panic (tests build with overflow checks), always a whole image.
    #[test]
    fn shading_never_panics_on_wild_surfaces(
        normals in proptest::option::of(proptest::collection::vec(wild3(), 16)),
        uvs in proptest::option::of(proptest::collection::vec(wild2(), 16)),
        colors in proptest::option::of(proptest::collection::vec(wild4(), 16)),
        tangents in proptest::option::of(proptest::collection::vec(wild4(), 16)),
        material_ids in proptest::collection::vec(0u32..4, 18),
        stray in proptest::option::of([wild3(), wild3(), wild3()]),
        materials in proptest::collection::vec(material(), 3),
        textures in proptest::collection::vec(texture(), 2),
        lights in proptest::collection::vec(light(), 0..3),
        placements in proptest::collection::vec((prop_oneof![3 => Just(Vec3::ONE), 1 => wild3()], wild3(), prop_oneof![3 => -4.0f32..4.0, 1 => wild()], prop_oneof![3 => Just(Vec3::ZERO), 1 => wild3()]), 1..3),
        eye in prop_oneof![3 => Just(Vec3::new(0.3, 0.2, 3.0)), 1 => wild3()],
        ambient in wild3(),
        background in wild3(),
        settings in prop_oneof![3 => Just((RenderSettings::default(), None)), 1 => render_settings()],
    ) {
        // A 4x4 grid of vertices over [-1, 1]^2 at z = 0, in 18 triangles.
        // With `stray`, vertices 12 to 14 move to wild places (NaN, infinite, huge), so the
        // top row's triangles are ones the tree must drop or bound.
        let mut positions: Vec<Vec3> = (0..16).map(|i| Vec3::new((i % 4) as f32 / 1.5 - 1.0, (i / 4) as f32 / 1.5 - 1.0, 0.0)).collect();
        let indices: Vec<[u32; 3]> = (0..9u32).flat_map(|c| {
            let (x, y) = (c % 3, c / 3);
            let a = y * 4 + x;
            [[a, a + 1, a + 5], [a, a + 5, a + 4]]
        }).collect();
        if let Some(corners) = stray {
            positions[12..15].copy_from_slice(&corners);
        }
        let mut mesh = Mesh::try_new(positions, indices, normals, uvs, material_ids).unwrap();
        if let Some(c) = colors {
            mesh = mesh.with_colors(c).unwrap();
        }
        if let Some(t) = tangents {
            mesh = mesh.with_tangents(t).unwrap();
        }
        mesh.generate_tangents();
        // Instances at placements of any scale, rotation and offset; what `Scene::new`
        // refuses is a typed error, and the rest must render.
        let instances: Vec<Instance> = placements.iter().map(|&(scale, axis, angle, offset)| Instance {
            mesh: 0,
            world_from_object: glam::Affine3A::from_scale_rotation_translation(
                scale,
                glam::Quat::from_axis_angle(axis.normalize_or(Vec3::Y), angle),
                offset,
            ),
        }).collect();
        let scene = match Scene::new(vec![Arc::new(KdTree::build(&mesh))], &instances) {
            Ok(scene) => scene,
            Err(e) => {
                prop_assert!(matches!(e, SceneError::BadTransform { .. }), "{e}");
                return Ok(());
            }
        };
        let shading = ShadingScene { meshes: vec![Arc::new(mesh)], materials, textures, lights, ambient, background };
        let cam = Camera { eye, target: Vec3::ZERO, up: Vec3::Y, vfov_deg: 50.0 };
        let (w, h) = (13, 9);
        let Ok(rays) = cam.primary_rays(w, h) else {
            // A camera `primary_rays` refuses (tested in `api_misuse`) has nothing to render.
            return Ok(());
        };
        let pool = WorkerPool::new(1).unwrap();
        for kernel in [Kernel::Auto, Kernel::Mono] {
            for simd in [true, false] {
                let (mut settings, diagonal) = settings;
                settings.shade.simd = simd;
                settings.shade.scene_diagonal = diagonal.unwrap_or(scene.bounds().diagonal());
                let frame = render_frame(&pool, KernelSelection::new(kernel).unwrap(), &scene, &shading, &rays, &settings).unwrap();
                prop_assert_eq!(frame.rgba8.len(), (w * h * 4) as usize);
                prop_assert_eq!(frame.depth.map(|d| d.len()), settings.depth.then_some((w * h) as usize));
            }
        }
    }
}

/// One step a game might take between frames.
#[derive(Clone, Debug)]
enum WorldOp {
    SpawnMesh(u8),
    EditMesh(usize, u8),
    DespawnMesh(usize),
    SpawnInstance(usize, Placement),
    MoveInstance(usize, Placement),
    DespawnInstance(usize),
    SpawnLight(Vec3),
    MoveLight(usize, Vec3),
    DespawnLight(usize),
    Recolour(usize, Vec3),
    /// A `TraceMaterial` entity for a slot (0 to 2 are the meshes', 3 and 4 grow the
    /// table): spawned, or edited if the slot has one.
    MaterialEntity(usize, Vec3, bool),
    DespawnMaterialEntity(usize),
    Kernel(usize),
    Resize(u32, u32),
    Workers(usize),
    Frame,
}

/// Translation, rotation about y and uniform scale.
#[derive(Clone, Copy, Debug)]
struct Placement(Vec3, f32, f32);

impl Placement {
    fn transform(self) -> bevy_transform::components::Transform {
        bevy_transform::components::Transform::from_translation(self.0)
            .with_rotation(glam::Quat::from_rotation_y(self.1))
            .with_scale(Vec3::splat(self.2))
    }
}

fn placement() -> impl Strategy<Value = Placement> {
    (
        (-2.0f32..2.0, -1.5f32..1.5, -1.0f32..1.0),
        -3.0f32..3.0,
        0.5f32..1.5,
    )
        .prop_map(|((x, y, z), angle, scale)| Placement(Vec3::new(x, y, z), angle, scale))
}

fn light_position() -> impl Strategy<Value = Vec3> {
    (-4.0f32..4.0, 1.0f32..5.0, 1.0f32..6.0).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

fn world_op() -> impl Strategy<Value = WorldOp> {
    let i = || 0usize..8;
    prop_oneof![
        2 => (0u8..3).prop_map(WorldOp::SpawnMesh),
        1 => (i(), 0u8..3).prop_map(|(m, s)| WorldOp::EditMesh(m, s)),
        1 => i().prop_map(WorldOp::DespawnMesh),
        3 => (i(), placement()).prop_map(|(m, p)| WorldOp::SpawnInstance(m, p)),
        2 => (i(), placement()).prop_map(|(k, p)| WorldOp::MoveInstance(k, p)),
        1 => i().prop_map(WorldOp::DespawnInstance),
        1 => light_position().prop_map(WorldOp::SpawnLight),
        1 => (i(), light_position()).prop_map(|(k, p)| WorldOp::MoveLight(k, p)),
        1 => i().prop_map(WorldOp::DespawnLight),
        1 => (0usize..3, (0.0f32..1.0, 0.0f32..1.0, 0.0f32..1.0)).prop_map(|(m, (r, g, b))| WorldOp::Recolour(m, Vec3::new(r, g, b))),
        1 => (0usize..5, (0.0f32..1.0, 0.0f32..1.0, 0.0f32..1.0), any::<bool>()).prop_map(|(m, (r, g, b), mirror)| WorldOp::MaterialEntity(m, Vec3::new(r, g, b), mirror)),
        1 => i().prop_map(WorldOp::DespawnMaterialEntity),
        1 => (0usize..Kernel::ALL.len()).prop_map(WorldOp::Kernel),
        1 => (1u32..40, 1u32..30).prop_map(|(w, h)| WorldOp::Resize(w, h)),
        1 => (1usize..4).prop_map(WorldOp::Workers),
        3 => Just(WorldOp::Frame),
    ]
}

/// Three small meshes of materials 0, 1 and 2: a quad, a tetrahedron, and a bumpy
/// UV-mapped grid.
fn fuzz_mesh(shape: u8) -> Mesh {
    match shape {
        0 => Mesh::try_new(
            vec![
                Vec3::new(-1.0, -1.0, 0.0),
                Vec3::new(1.0, -1.0, 0.0),
                Vec3::new(1.0, 1.0, 0.0),
                Vec3::new(-1.0, 1.0, 0.0),
            ],
            vec![[0, 1, 2], [0, 2, 3]],
            Some(vec![Vec3::Z; 4]),
            None,
            vec![0, 0],
        ),
        1 => Mesh::try_new(
            vec![
                Vec3::new(0.0, 1.0, 0.0),
                Vec3::new(-0.8, -0.5, 0.6),
                Vec3::new(0.8, -0.5, 0.6),
                Vec3::new(0.0, -0.5, -0.9),
            ],
            vec![[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]],
            None,
            None,
            vec![1; 4],
        ),
        _ => {
            let positions = (0..25)
                .map(|i| {
                    Vec3::new(
                        (i % 5) as f32 * 0.4 - 0.8,
                        (i / 5) as f32 * 0.4 - 0.8,
                        0.15 * ((i * 7 % 5) as f32 - 2.0) / 2.0,
                    )
                })
                .collect();
            let uvs = (0..25)
                .map(|i| Vec2::new((i % 5) as f32 * 0.5, (i / 5) as f32 * 0.5))
                .collect();
            let indices: Vec<[u32; 3]> = (0..16u32)
                .flat_map(|c| {
                    let a = (c / 4) * 5 + c % 4;
                    [[a, a + 1, a + 6], [a, a + 6, a + 5]]
                })
                .collect();
            let n = indices.len();
            Mesh::try_new(positions, indices, None, Some(uvs), vec![2; n])
        }
    }
    .unwrap()
}

/// A red diffuse surface, a mirror and a textured one.
fn fuzz_materials() -> TraceMaterials {
    let bytes: Vec<u8> = (0..8 * 8 * 4).map(|i| ((i * 37) % 256) as u8).collect();
    TraceMaterials {
        materials: vec![
            Material {
                base_color: Vec4::new(0.8, 0.2, 0.1, 1.0),
                ..Material::default()
            },
            Material {
                base_color: Vec4::new(0.9, 0.9, 0.9, 1.0),
                metallic: 1.0,
                roughness: 0.0,
                ..Material::default()
            },
            Material {
                base_color_texture: Some(0),
                ..Material::default()
            },
        ],
        textures: vec![Texture {
            image: Arc::new(Image::from_srgb8(8, 8, &bytes).unwrap()),
            sampler: Sampler::default(),
            uv_transform: None,
        }],
    }
}

fn fuzz_app(
    width: u32,
    height: u32,
    kernel: Kernel,
    workers: usize,
    materials: TraceMaterials,
) -> (App, Entity) {
    let mut app = App::new();
    app.add_plugins(quadray::QuadrayPlugins);
    app.world_mut().resource_mut::<QuadraySettings>().workers = workers;
    *app.world_mut().resource_mut::<TraceMaterials>() = materials;
    // Ambient light, so that an unlit world still shows its surfaces.
    *app.world_mut().resource_mut::<ShadeEnvironment>() = ShadeEnvironment {
        ambient: Vec3::splat(0.3),
        background: Vec3::new(0.1, 0.2, 0.4),
    };
    let camera = app
        .world_mut()
        .spawn((
            TraceCamera {
                vfov_deg: 50.0,
                width,
                height,
            },
            TraceKernel(kernel),
            RenderedImage::default(),
            bevy_transform::components::Transform::from_xyz(0.3, 0.4, 6.0)
                .looking_at(Vec3::ZERO, Vec3::Y),
        ))
        .id();
    (app, camera)
}

fn fuzz_image(app: &App, camera: Entity) -> Vec<u8> {
    app.world()
        .get::<RenderedImage>(camera)
        .unwrap()
        .rgba8
        .clone()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(200), rng_seed: seed(), ..ProptestConfig::default() })]

    /// Random sequences of what a game does between frames (meshes spawned, edited and
    /// despawned, instances placed, moved and removed, lights moved, materials recoloured
    /// in the table or through `TraceMaterial` entities, kernels swapped, the image
    /// resized, the pool resized) leave the material table as the edits made it, and the
    /// plugin's caches (trees, image buffers, pool) as a fresh app given the final world
    /// would have them: the last frame equals a fresh app's first, within one level per
    /// channel for the order in which lights are summed, and no frame fails.
    #[test]
    fn plugin_state_after_any_edits_renders_as_a_fresh_world(ops in proptest::collection::vec(world_op(), 1..24)) {
        let (mut app, camera) = fuzz_app(24, 18, Kernel::Auto, 2, fuzz_materials());
        // The model of the world: live meshes (entity, shape), instances (entity, mesh
        // entity, placement) and lights (entity, position).
        let mut meshes: Vec<(Entity, u8)> = Vec::new();
        let mut instances: Vec<(Entity, Entity, Placement)> = Vec::new();
        let mut lights: Vec<(Entity, Vec3)> = Vec::new();
        let (mut width, mut height, mut kernel, mut workers) = (24u32, 18u32, Kernel::Auto, 2usize);
        let mut colours = fuzz_materials();
        // Material entities (entity, slot), one per slot, and the writes they owe the
        // table at the next frame (`sync_materials` copies changed ones then).
        let mut material_entities: Vec<(Entity, usize)> = Vec::new();
        let mut owed: std::collections::BTreeMap<usize, Material> = Default::default();
        let settle = |colours: &mut TraceMaterials, owed: &mut std::collections::BTreeMap<usize, Material>| {
            for (slot, m) in std::mem::take(owed) {
                if slot >= colours.materials.len() {
                    colours.materials.resize(slot + 1, Material::default());
                }
                colours.materials[slot] = m;
            }
        };
        for op in &ops {
            match *op {
                WorldOp::SpawnMesh(s) => {
                    let e = app.world_mut().spawn(TraceMesh(Arc::new(fuzz_mesh(s)))).id();
                    meshes.push((e, s));
                }
                WorldOp::EditMesh(k, s) if !meshes.is_empty() => {
                    let k = k % meshes.len();
                    app.world_mut().entity_mut(meshes[k].0).insert(TraceMesh(Arc::new(fuzz_mesh(s))));
                    meshes[k].1 = s;
                }
                WorldOp::DespawnMesh(k) if !meshes.is_empty() => {
                    // Its instances stay, naming a mesh that is gone: they draw nothing.
                    let (e, _) = meshes.remove(k % meshes.len());
                    app.world_mut().despawn(e);
                }
                WorldOp::SpawnInstance(k, p) if !meshes.is_empty() => {
                    let m = meshes[k % meshes.len()].0;
                    let e = app.world_mut().spawn((MeshInstance(m), p.transform())).id();
                    instances.push((e, m, p));
                }
                WorldOp::MoveInstance(k, p) if !instances.is_empty() => {
                    let k = k % instances.len();
                    *app.world_mut().get_mut::<bevy_transform::components::Transform>(instances[k].0).unwrap() = p.transform();
                    instances[k].2 = p;
                }
                WorldOp::DespawnInstance(k) if !instances.is_empty() => {
                    let (e, _, _) = instances.remove(k % instances.len());
                    app.world_mut().despawn(e);
                }
                WorldOp::SpawnLight(p) => {
                    let e = app.world_mut().spawn(TraceLight(Light::point(p, 30.0))).id();
                    lights.push((e, p));
                }
                WorldOp::MoveLight(k, p) if !lights.is_empty() => {
                    let k = k % lights.len();
                    app.world_mut().get_mut::<TraceLight>(lights[k].0).unwrap().0 = Light::point(p, 30.0);
                    lights[k].1 = p;
                }
                WorldOp::DespawnLight(k) if !lights.is_empty() => {
                    let (e, _) = lights.remove(k % lights.len());
                    app.world_mut().despawn(e);
                }
                WorldOp::Recolour(m, c) => {
                    let colour = c.extend(1.0);
                    app.world_mut().resource_mut::<TraceMaterials>().materials[m].base_color = colour;
                    colours.materials[m].base_color = colour;
                }
                WorldOp::Kernel(k) => {
                    kernel = Kernel::ALL[k];
                    app.world_mut().get_mut::<TraceKernel>(camera).unwrap().0 = kernel;
                }
                WorldOp::Resize(w, h) => {
                    (width, height) = (w, h);
                    let mut cam = app.world_mut().get_mut::<TraceCamera>(camera).unwrap();
                    (cam.width, cam.height) = (w, h);
                }
                WorldOp::Workers(n) => {
                    workers = n;
                    app.world_mut().resource_mut::<QuadraySettings>().workers = n;
                }
                WorldOp::MaterialEntity(slot, c, mirror) => {
                    let material = Material {
                        base_color: c.extend(1.0),
                        metallic: if mirror { 1.0 } else { 0.0 },
                        roughness: if mirror { 0.0 } else { 1.0 },
                        ..Material::default()
                    };
                    let component = TraceMaterial { slot, material: material.clone() };
                    match material_entities.iter().find(|&&(_, s)| s == slot) {
                        Some(&(e, _)) => {
                            app.world_mut().entity_mut(e).insert(component);
                        }
                        None => {
                            let e = app.world_mut().spawn(component).id();
                            material_entities.push((e, slot));
                        }
                    }
                    owed.insert(slot, material);
                }
                WorldOp::DespawnMaterialEntity(k) if !material_entities.is_empty() => {
                    // The table keeps what the entity last wrote; a write it still owed
                    // is never made.
                    let (e, slot) = material_entities.remove(k % material_entities.len());
                    app.world_mut().despawn(e);
                    owed.remove(&slot);
                }
                WorldOp::Frame => {
                    app.update();
                    settle(&mut colours, &mut owed);
                    prop_assert_eq!(&app.world().resource::<RenderStatus>().error, &None);
                }
                _ => {}
            }
        }
        app.update();
        settle(&mut colours, &mut owed);
        prop_assert_eq!(&app.world().resource::<RenderStatus>().error, &None);
        let edited = fuzz_image(&app, camera);
        let table = &app.world().resource::<TraceMaterials>().materials;
        prop_assert_eq!(table.len(), colours.materials.len());
        for (slot, (got, want)) in table.iter().zip(&colours.materials).enumerate() {
            prop_assert!(got.base_color == want.base_color && got.metallic == want.metallic, "material {} is {:?}, the edits made it {:?}", slot, got.base_color, want.base_color);
        }
        // The same final world, built at once in a fresh app.
        let (mut fresh, fresh_camera) = fuzz_app(width, height, kernel, workers, colours);
        let mut fresh_meshes = std::collections::HashMap::new();
        for &(e, s) in &meshes {
            fresh_meshes.insert(e, fresh.world_mut().spawn(TraceMesh(Arc::new(fuzz_mesh(s)))).id());
        }
        for &(_, m, p) in &instances {
            if let Some(&m) = fresh_meshes.get(&m) {
                fresh.world_mut().spawn((MeshInstance(m), p.transform()));
            }
        }
        for &(_, p) in &lights {
            fresh.world_mut().spawn(TraceLight(Light::point(p, 30.0)));
        }
        fresh.update();
        prop_assert_eq!(&fresh.world().resource::<RenderStatus>().error, &None);
        let expected = fuzz_image(&fresh, fresh_camera);
        prop_assert_eq!(edited.len(), (width * height * 4) as usize);
        prop_assert_eq!(expected.len(), edited.len());
        let worst = edited.iter().zip(&expected).map(|(&a, &b)| a.abs_diff(b)).max().unwrap_or(0);
        prop_assert!(worst <= 1, "the edited world differs from a fresh one by {} levels after {:?}", worst, ops);
    }
}

/// An edit of the default scene's glTF JSON: what a broken exporter or a hand edit does.
#[derive(Clone, Debug)]
enum JsonEdit {
    /// Set the `n`-th value (in document order) to this number.
    Number(usize, f64),
    /// Remove it from its object or array.
    Remove(usize),
    /// Replace it by a string, an empty array or an empty object.
    Retype(usize, u8),
    /// Repeat it in its array, or copy it over its object's other keys' values.
    Duplicate(usize),
}

fn json_edit() -> impl Strategy<Value = JsonEdit> {
    let n = || any::<usize>();
    let number = prop_oneof![
        Just(0.0),
        Just(-1.0),
        Just(1.0),
        Just(2.0),
        Just(3.0),
        Just(5.0),
        Just(255.0),
        Just(65535.0),
        Just(2147483647.0),
        Just(4294967296.0),
        Just(9007199254740992.0),
        Just(-2147483648.0),
        Just(1e30),
        Just(-1e30),
        Just(0.5),
        Just(1e-40),
        Just(5121.0),
        Just(5123.0),
        Just(5125.0),
        Just(5126.0),
        Just(33071.0),
        Just(10497.0),
        -4.0f64..4.0,
    ];
    prop_oneof![
        4 => (n(), number).prop_map(|(i, x)| JsonEdit::Number(i, x)),
        2 => n().prop_map(JsonEdit::Remove),
        1 => (n(), 0u8..3).prop_map(|(i, k)| JsonEdit::Retype(i, k)),
        1 => n().prop_map(JsonEdit::Duplicate),
    ]
}

/// Every value of `v` in document order, as a path of keys and indices.
fn json_paths(
    v: &serde_json::Value,
    at: &mut Vec<serde_json::Value>,
    out: &mut Vec<Vec<serde_json::Value>>,
) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                at.push(serde_json::Value::String(k.clone()));
                out.push(at.clone());
                json_paths(x, at, out);
                at.pop();
            }
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                at.push(serde_json::Value::from(i));
                out.push(at.clone());
                json_paths(x, at, out);
                at.pop();
            }
        }
        _ => {}
    }
}

/// The parent of `path` and the last step to its value.
fn json_parent<'a>(
    root: &'a mut serde_json::Value,
    path: &[serde_json::Value],
) -> Option<&'a mut serde_json::Value> {
    let mut v = root;
    for step in &path[..path.len() - 1] {
        v = json_child(v, step)?;
    }
    Some(v)
}

fn json_child<'a>(
    parent: &'a mut serde_json::Value,
    step: &serde_json::Value,
) -> Option<&'a mut serde_json::Value> {
    match step {
        serde_json::Value::String(k) => parent.get_mut(k.as_str()),
        serde_json::Value::Number(i) => parent.get_mut(i.as_u64()? as usize),
        _ => None,
    }
}

fn apply_json(root: &mut serde_json::Value, e: &JsonEdit) {
    let mut paths = Vec::new();
    json_paths(root, &mut Vec::new(), &mut paths);
    // Numbers are set where numbers were: replacing an accessor or a node by a number
    // only ever fails in the JSON parser.
    if let JsonEdit::Number(..) = e {
        paths.retain(|p| {
            json_parent(root, p)
                .and_then(|parent| json_child(parent, p.last().unwrap()))
                .is_some_and(|v| v.is_number())
        });
        if paths.is_empty() {
            return;
        }
    }
    let (JsonEdit::Number(i, _)
    | JsonEdit::Remove(i)
    | JsonEdit::Retype(i, _)
    | JsonEdit::Duplicate(i)) = *e;
    let path = &paths[i % paths.len()];
    let Some(parent) = json_parent(root, path) else {
        return;
    };
    let last = path.last().unwrap();
    let slot = json_child(parent, last);
    match *e {
        JsonEdit::Number(_, x) => {
            if let Some(slot) = slot {
                *slot = if x.fract() == 0.0 && x.abs() < 1e19 {
                    if x < 0.0 {
                        serde_json::Value::from(x as i64)
                    } else {
                        serde_json::Value::from(x as u64)
                    }
                } else {
                    serde_json::Value::from(x)
                };
            }
        }
        JsonEdit::Remove(_) => match (parent, last) {
            (serde_json::Value::Object(m), serde_json::Value::String(k)) => {
                m.remove(k);
            }
            (serde_json::Value::Array(a), serde_json::Value::Number(i)) => {
                a.remove(i.as_u64().unwrap() as usize);
            }
            _ => {}
        },
        JsonEdit::Retype(_, k) => {
            if let Some(slot) = slot {
                *slot = match k {
                    0 => serde_json::Value::from("x"),
                    1 => serde_json::Value::Array(vec![]),
                    _ => serde_json::Value::Object(Default::default()),
                };
            }
        }
        JsonEdit::Duplicate(_) => match (parent, last) {
            (serde_json::Value::Array(a), serde_json::Value::Number(i)) => {
                let x = a[i.as_u64().unwrap() as usize].clone();
                a.push(x);
            }
            (serde_json::Value::Object(m), serde_json::Value::String(k)) => {
                let x = m[k].clone();
                for (_, v) in m.iter_mut() {
                    if v.is_number() == x.is_number() {
                        *v = x.clone();
                    }
                }
            }
            _ => {}
        },
    }
}

/// The default GLB with its JSON chunk replaced by `json` (padded with spaces, as GLB
/// asks) and its binary chunk kept.
fn glb_with_json(json: &serde_json::Value) -> Vec<u8> {
    let glb = default_glb();
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let bin = &glb[20 + json_len..];
    let mut text = serde_json::to_vec(json).unwrap();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let mut out = Vec::new();
    out.extend_from_slice(&glb[..8]);
    out.extend_from_slice(&((12 + 8 + text.len() + bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(bin);
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(300), rng_seed: seed(), ..ProptestConfig::default() })]

    /// The default scene's JSON edited as a broken exporter might (numbers set to
    /// extremes or to other enum values, keys removed, values retyped or repeated) loads
    /// or fails with an error naming the file, never a panic; what loads is prepared and
    /// rendered in both layouts, and spawned into an app that renders a frame.
    #[test]
    fn loader_never_panics_on_edited_json(edits in proptest::collection::vec(json_edit(), 1..5)) {
        let glb = default_glb();
        let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
        let mut json: serde_json::Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
        for e in &edits {
            apply_json(&mut json, e);
        }
        let bytes = glb_with_json(&json);
        match load_from_slice(&bytes, None, Path::new("fuzz.glb"), &LoadOptions::default()) {
            Ok(scene) => {
                for layout in [quadray::Layout::Instanced, quadray::Layout::Flatten] {
                    let Ok(p) = quadray::prepare(scene.clone(), layout, &KdSettings::FAST) else {
                        continue;
                    };
                    let cam = p.camera.unwrap_or(Camera { eye: Vec3::new(5.0, 3.0, 6.0), target: Vec3::ZERO, up: Vec3::Y, vfov_deg: 50.0 });
                    if let Ok(rays) = cam.primary_rays(12, 9) {
                        let pool = WorkerPool::new(1).unwrap();
                        let mut settings = RenderSettings::default();
                        settings.shade.scene_diagonal = p.bounds.diagonal();
                        let frame = render_frame(&pool, KernelSelection::auto(), &p.scene, &p.shading, &rays, &settings).unwrap();
                        prop_assert_eq!(frame.rgba8.len(), 12 * 9 * 4);
                    }
                    // Through the plugin as well: what spawns renders a frame, or names
                    // what it could not draw, without a panic.
                    let mut app = App::new();
                    app.add_plugins(quadray::QuadrayPlugins);
                    app.world_mut().resource_mut::<QuadraySettings>().workers = 1;
                    if quadray::plugin::spawn_gltf(app.world_mut(), scene.clone(), 12, 9, layout).is_ok() {
                        app.update();
                        if let Some(e) = &app.world().resource::<RenderStatus>().error {
                            prop_assert!(!e.to_string().is_empty());
                        }
                    }
                }
            }
            Err(e) => prop_assert!(e.to_string().starts_with("fuzz.glb: "), "{}", e),
        }
    }
}

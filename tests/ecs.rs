//! The plugin in a real bevy_app App and schedule.

use std::sync::Arc;

use bevy_app::App;
use bevy_ecs::prelude::*;
use bevy_transform::components::Transform;
use quadray::kernel::Kernel;
use quadray::plugin::{
    AccelSettings, Deforming, MeshInstance, QuadraySettings, RenderStatus, TraceMaterials,
    TreeCache, spawn_gltf,
};
use quadray::prelude::*;

fn app() -> App {
    let mut app = App::new();
    app.add_plugins(QuadrayPlugins);
    app.world_mut().resource_mut::<QuadraySettings>().workers = 2;
    let data =
        quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    spawn_gltf(app.world_mut(), data, 160, 120, Layout::Instanced).unwrap();
    app
}

fn image(app: &mut App) -> Vec<u8> {
    let mut q = app.world_mut().query::<&RenderedImage>();
    q.single(app.world()).unwrap().rgba8.clone()
}

fn rebuilds(app: &App) -> u64 {
    app.world().resource::<TreeCache>().rebuilds
}

#[test]
fn frames_render_and_kernel_swaps_give_identical_images() {
    let mut app = app();
    app.update();
    assert_eq!(app.world().resource::<RenderStatus>().error, None);
    let first = image(&mut app);
    assert_eq!(first.len(), 160 * 120 * 4);
    assert!(first.chunks(4).any(|p| p[0] != first[0]), "image is flat");
    let mut images = Vec::new();
    for k in Kernel::ALL {
        let mut q = app.world_mut().query::<&mut TraceKernel>();
        q.single_mut(app.world_mut()).unwrap().0 = k;
        app.update();
        images.push((k, image(&mut app)));
    }
    for (k, img) in &images {
        assert!(
            img == &images[0].1,
            "{} image differs from mono's",
            k.name()
        );
    }
}

/// Pixels that shadow rays darken: the frame with shadows against the same frame without.
fn shadowed(app: &mut App) -> Vec<bool> {
    let frame = |app: &mut App, shadows: bool| {
        let mut settings = app.world_mut().resource_mut::<QuadraySettings>();
        settings.render.shade.shadows = shadows;
        app.update();
        image(app)
    };
    let (lit, with_shadows) = (frame(app, false), frame(app, true));
    lit.chunks(4)
        .zip(with_shadows.chunks(4))
        .map(|(a, b)| {
            let sum = |p: &[u8]| p[..3].iter().map(|&c| c as i32).sum::<i32>();
            sum(a) - sum(b) > 24
        })
        .collect()
}

#[test]
fn moving_the_light_moves_the_shadow() {
    let mut app = app();
    let before = shadowed(&mut app);
    let mut q = app.world_mut().query::<&mut TraceLight>();
    for mut l in q.iter_mut(app.world_mut()) {
        if let quadray::shade::LightKind::Point { position } = &mut l.0.kind {
            // Mirrored from (2.5, 5, 3): the shadows swing to the other side.
            *position = glam::Vec3::new(-2.5, 5.0, 3.0);
        }
    }
    let after = shadowed(&mut app);
    let count = |f: &dyn Fn(bool, bool) -> bool| {
        before
            .iter()
            .zip(&after)
            .filter(|&(&b, &a)| f(b, a))
            .count()
    };
    let (left, entered) = (count(&|b, a| b && !a), count(&|b, a| !b && a));
    // 160 x 120 = 19200 pixels: the shadow must leave some and fall on others.
    assert!(
        left > 100 && entered > 100,
        "{left} pixels left the shadow and {entered} entered it"
    );
    println!("{left} pixels left the shadow and {entered} entered it");
    assert_eq!(app.world().resource::<RenderStatus>().error, None);
}

#[test]
fn moving_an_instance_rebuilds_nothing_and_editing_a_mesh_rebuilds_only_it() {
    let mut app = app();
    app.update();
    let base = rebuilds(&app);
    assert_eq!(base, 5, "one tree per mesh of the default scene");
    // Move every instance.
    let mut q = app
        .world_mut()
        .query_filtered::<&mut Transform, With<MeshInstance>>();
    for mut t in q.iter_mut(app.world_mut()) {
        t.translation.x += 0.3;
        t.rotate_y(0.2);
    }
    app.update();
    assert_eq!(rebuilds(&app), base, "moving instances rebuilt a tree");
    // Deform one mesh.
    let mut q = app.world_mut().query::<(Entity, &mut TraceMesh)>();
    let (target, mut m) = q.iter_mut(app.world_mut()).nth(1).unwrap();
    let mut mesh = (*m.0).clone();
    for p in &mut mesh.positions {
        *p *= 1.1;
    }
    m.0 = Arc::new(mesh);
    let old = app.world().resource::<TreeCache>().trees[&target].clone();
    app.update();
    assert_eq!(rebuilds(&app), base + 1, "exactly one tree rebuilt");
    assert!(!Arc::ptr_eq(
        &old,
        &app.world().resource::<TreeCache>().trees[&target]
    ));
    // Despawn it: its tree is freed.
    app.world_mut().despawn(target);
    app.update();
    assert!(
        !app.world()
            .resource::<TreeCache>()
            .trees
            .contains_key(&target)
    );
    assert_eq!(app.world().resource::<TreeCache>().trees.len(), 4);
    assert_eq!(app.world().resource::<RenderStatus>().error, None);
}

/// Cameras render into buffers the render system reuses frame to frame: each camera keeps
/// its own image through frames, a second camera of another size changes nothing of the
/// first's, and despawning it leaves the first's frames as they were.
#[test]
fn two_cameras_keep_their_own_images_across_frames_and_a_despawn() {
    let mut app = app();
    app.update();
    let alone = image(&mut app);
    let mut cameras = app
        .world_mut()
        .query_filtered::<Entity, With<RenderedImage>>();
    let first = cameras.single(app.world()).unwrap();
    let view = Transform::from_xyz(0.0, 3.0, 6.0).looking_at(glam::Vec3::ZERO, glam::Vec3::Y);
    let second = app
        .world_mut()
        .spawn((
            TraceCamera {
                vfov_deg: 50.0,
                width: 64,
                height: 48,
            },
            TraceKernel::default(),
            RenderedImage::default(),
            view,
        ))
        .id();
    let mut seen = Vec::new();
    for _ in 0..3 {
        app.update();
        assert_eq!(app.world().resource::<RenderStatus>().error, None);
        let img = app.world().get::<RenderedImage>(second).unwrap();
        assert_eq!(
            (img.width, img.height, img.rgba8.len()),
            (64, 48, 64 * 48 * 4)
        );
        seen.push(img.rgba8.clone());
        let kept = app.world().get::<RenderedImage>(first).unwrap();
        assert!(kept.rgba8 == alone, "the first camera's image changed");
    }
    assert!(
        seen.iter().all(|s| s == &seen[0]),
        "a still scene rendered differently"
    );
    assert!(
        seen[0].chunks(4).any(|p| p != &seen[0][..4]),
        "image is flat"
    );
    app.world_mut().despawn(second);
    for _ in 0..2 {
        app.update();
        assert_eq!(app.world().resource::<RenderStatus>().error, None);
        assert!(image(&mut app) == alone);
    }
}

/// Every camera of a file is spawned, named; only the first renders until the app gives
/// another a `RenderedImage`.
#[test]
fn every_gltf_camera_is_spawned_and_the_first_renders() {
    let mut data =
        quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    assert_eq!(data.cameras.len(), 1, "the default scene's own camera");
    let mut side = data.cameras[0].clone();
    side.camera.eye = side.camera.target + glam::Vec3::new(6.0, 2.0, 0.0);
    side.name = Some("side".into());
    data.cameras.push(side);
    let mut app = App::new();
    app.add_plugins(QuadrayPlugins);
    let spawned = spawn_gltf(app.world_mut(), data, 96, 72, Layout::Instanced).unwrap();
    let cameras: Vec<Entity> = spawned
        .iter()
        .copied()
        .filter(|&e| app.world().get::<TraceCamera>(e).is_some())
        .collect();
    assert_eq!(cameras.len(), 2);
    assert_eq!(
        app.world().get::<Name>(cameras[1]).map(|n| n.as_str()),
        Some("side")
    );
    assert!(app.world().get::<RenderedImage>(cameras[1]).is_none());
    app.update();
    assert_eq!(app.world().resource::<RenderStatus>().error, None);
    let front = app
        .world()
        .get::<RenderedImage>(cameras[0])
        .unwrap()
        .rgba8
        .clone();
    assert_eq!(front.len(), 96 * 72 * 4);
    // Switching the side camera on renders its own view.
    app.world_mut()
        .entity_mut(cameras[1])
        .insert(RenderedImage::default());
    app.update();
    let side = &app.world().get::<RenderedImage>(cameras[1]).unwrap().rgba8;
    assert_eq!(side.len(), 96 * 72 * 4);
    assert_ne!(*side, front);
    assert_eq!(
        app.world().get::<RenderedImage>(cameras[0]).unwrap().rgba8,
        front
    );
}

/// A second file's materials and textures are added to the first's, not put in their
/// place: each file's meshes keep their own look, and the second file's camera waits while
/// the first's renders.
#[test]
fn a_second_gltf_file_keeps_the_materials_of_the_first() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb");
    let load = |red: bool| {
        let mut data = quadray::gltf::load(path).unwrap();
        if red {
            // Red materials, and a green texture in front of the file's own, so that a
            // texture index read in the wrong file's table shows.
            let green = quadray::shade::Image::from_srgb8(1, 1, &[0, 255, 0, 255]).unwrap();
            data.textures.insert(
                0,
                quadray::shade::Texture {
                    image: Arc::new(green),
                    sampler: Default::default(),
                    uv_transform: None,
                },
            );
            for m in &mut data.materials {
                m.base_color = glam::Vec4::new(0.9, 0.1, 0.1, 1.0);
                for t in [&mut m.base_color_texture, &mut m.emissive_texture] {
                    *t = t.map(|i| i + 1);
                }
            }
        }
        data
    };
    let textured = load(false).materials.iter().any(|m| m.textured());
    assert!(textured, "the default scene has a texture to offset");
    let camera_of = |app: &App, spawned: &[Entity]| {
        spawned
            .iter()
            .copied()
            .find(|&e| app.world().get::<TraceCamera>(e).is_some())
            .unwrap()
    };
    let alone = |red: bool| {
        let mut app = App::new();
        app.add_plugins(QuadrayPlugins);
        spawn_gltf(app.world_mut(), load(red), 96, 72, Layout::Instanced).unwrap();
        app.update();
        assert_eq!(app.world().resource::<RenderStatus>().error, None);
        image(&mut app)
    };
    let (plain, red) = (alone(false), alone(true));
    assert_ne!(plain, red);
    // Both files in one world, then one file's entities despawned: the other's image is
    // the one it gives alone.
    for keep_first in [true, false] {
        let mut app = App::new();
        app.add_plugins(QuadrayPlugins);
        let first = spawn_gltf(app.world_mut(), load(false), 96, 72, Layout::Instanced).unwrap();
        let second = spawn_gltf(app.world_mut(), load(true), 96, 72, Layout::Instanced).unwrap();
        let materials = app.world().resource::<TraceMaterials>().materials.len();
        assert_eq!(materials, 2 * load(false).materials.len());
        let second_camera = camera_of(&app, &second);
        assert!(
            app.world().get::<RenderedImage>(second_camera).is_none(),
            "a camera of the first file renders already"
        );
        for e in if keep_first { second } else { first } {
            app.world_mut().despawn(e);
        }
        if !keep_first {
            app.world_mut()
                .entity_mut(second_camera)
                .insert(RenderedImage::default());
        }
        app.update();
        let status = app.world().resource::<RenderStatus>();
        assert_eq!(status.error, None);
        assert!(status.skipped.is_empty(), "{:?}", status.skipped);
        let img = image(&mut app);
        assert!(
            img == if keep_first {
                plain.clone()
            } else {
                red.clone()
            },
            "keeping {} file: its image differs from its image alone",
            if keep_first {
                "the first"
            } else {
                "the second"
            }
        );
    }
}

/// `Layout::Flatten` bakes a file into one static mesh at one instance, drawn as the
/// instanced file is; a file whose instance names a missing mesh, or whose mesh is
/// broken, spawns nothing.
#[test]
fn a_flattened_file_is_one_mesh_drawn_as_the_instanced_one() {
    let load =
        || quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    let meshes = load().meshes.len();
    assert!(
        meshes > 1,
        "the default scene has several meshes to flatten"
    );
    let mut images = Vec::new();
    for layout in [Layout::Instanced, Layout::Flatten] {
        let mut app = App::new();
        app.add_plugins(QuadrayPlugins);
        spawn_gltf(app.world_mut(), load(), 160, 120, layout).unwrap();
        let count = |app: &mut App, meshes: bool| {
            if meshes {
                app.world_mut()
                    .query::<&TraceMesh>()
                    .iter(app.world())
                    .count()
            } else {
                app.world_mut()
                    .query::<&MeshInstance>()
                    .iter(app.world())
                    .count()
            }
        };
        let (m, i) = (count(&mut app, true), count(&mut app, false));
        match layout {
            Layout::Flatten => assert_eq!((m, i), (1, 1)),
            Layout::Instanced => assert_eq!(m, meshes),
        }
        app.update();
        assert_eq!(app.world().resource::<RenderStatus>().error, None);
        images.push(image(&mut app));
    }
    // World-space vertices round differently from object-space ones taken through the
    // instance transforms, so a few edge pixels may change; the picture may not.
    let differ = images[0]
        .chunks(4)
        .zip(images[1].chunks(4))
        .filter(|(a, b)| a.iter().zip(b.iter()).any(|(x, y)| x.abs_diff(*y) > 2))
        .count();
    assert!(
        differ * 200 < 160 * 120,
        "{differ} pixels differ between the layouts"
    );
    let mut missing_mesh = load();
    missing_mesh.instances[0].mesh = meshes;
    let mut broken_mesh = load();
    broken_mesh.meshes[0].indices[0][0] = u32::MAX;
    let mut app = App::new();
    app.add_plugins(QuadrayPlugins);
    let before = app.world().entities().len();
    for layout in [Layout::Instanced, Layout::Flatten] {
        assert!(matches!(
            spawn_gltf(app.world_mut(), missing_mesh.clone(), 16, 16, layout),
            Err(quadray::kernel::SceneError::MeshOutOfRange { instance: 0, .. })
        ));
        assert!(matches!(
            spawn_gltf(app.world_mut(), broken_mesh.clone(), 16, 16, layout),
            Err(quadray::kernel::SceneError::BadMesh { mesh: 0, .. })
        ));
    }
    assert_eq!(
        app.world().entities().len(),
        before,
        "something was spawned"
    );
    assert!(
        app.world()
            .resource::<TraceMaterials>()
            .materials
            .is_empty()
    );
}

/// Every material of a file is an entity, named as the file names it, holding its slot of
/// `TraceMaterials`: editing it changes the surfaces that name the slot; despawning it
/// leaves the slot as it was.
#[test]
fn gltf_materials_are_entities_that_edit_their_slot() {
    let data =
        quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    let names: Vec<String> = data.materials.iter().map(|m| m.name.clone()).collect();
    let used = data.meshes[0].material_of(0) as usize;
    let mut app = App::new();
    app.add_plugins(QuadrayPlugins);
    let spawned = spawn_gltf(app.world_mut(), data, 96, 72, Layout::Instanced).unwrap();
    let materials: Vec<Entity> = spawned
        .iter()
        .copied()
        .filter(|&e| app.world().get::<TraceMaterial>(e).is_some())
        .collect();
    assert_eq!(materials.len(), names.len());
    for (k, &e) in materials.iter().enumerate() {
        assert_eq!(app.world().get::<TraceMaterial>(e).unwrap().slot, k);
        let name = app.world().get::<Name>(e).map(|n| n.as_str().to_string());
        assert_eq!(name, (!names[k].is_empty()).then(|| names[k].clone()));
    }
    app.update();
    let before = image(&mut app);
    let green = glam::Vec4::new(0.1, 0.9, 0.1, 1.0);
    app.world_mut()
        .get_mut::<TraceMaterial>(materials[used])
        .unwrap()
        .material
        .base_color = green;
    app.update();
    let after = image(&mut app);
    assert!(before != after, "editing a used material changed nothing");
    let table = app.world().resource::<TraceMaterials>();
    assert_eq!(table.materials[used].base_color, green);
    assert_eq!(table.materials.len(), names.len());
    app.world_mut().despawn(materials[used]);
    app.update();
    assert!(
        image(&mut app) == after,
        "despawning the material changed its slot"
    );
}

/// Updates until no mesh waits for its refined tree; fails after a minute.
fn until_refined(app: &mut App) {
    let start = std::time::Instant::now();
    loop {
        app.update();
        if app.world().resource::<TreeCache>().unrefined == 0 {
            return;
        }
        assert!(
            start.elapsed().as_secs() < 60,
            "refined trees did not arrive within a minute"
        );
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

fn tree_of(app: &App, mesh: Entity) -> Arc<quadray::accel::KdTree> {
    app.world().resource::<TreeCache>().trees[&mesh].clone()
}

#[test]
fn unchanged_meshes_get_refined_trees_that_draw_the_same_picture() {
    let mut app = app();
    app.world_mut().resource_mut::<AccelSettings>().refine_after = 3;
    app.update();
    let first = image(&mut app);
    let cache = app.world().resource::<TreeCache>();
    let meshes = cache.trees.len();
    let before = cache.trees.clone();
    assert!(meshes > 1);
    assert_eq!((cache.refinements, cache.unrefined), (0, meshes));
    // Frames 2 and 3 wait; the first refined build starts in frame 4.
    app.update();
    app.update();
    let cache = app.world().resource::<TreeCache>();
    assert_eq!((cache.refinements, cache.unrefined), (0, meshes));
    until_refined(&mut app);
    let cache = app.world().resource::<TreeCache>();
    assert_eq!(cache.refinements, meshes as u64);
    assert!(cache.failed_refinements.is_empty());
    for (e, tree) in &cache.trees {
        assert!(!Arc::ptr_eq(tree, &before[e]), "{e:?} kept its first tree");
    }
    assert_eq!(rebuilds(&app), meshes as u64, "refining is not rebuilding");
    // The same triangles in another tree: the same hits, so the same picture, but for
    // exact ties between triangles sharing an edge.
    let now = image(&mut app);
    let differ = first
        .chunks(4)
        .zip(now.chunks(4))
        .filter(|(a, b)| a != b)
        .count();
    assert!(differ * 1000 < 160 * 120, "{differ} pixels changed");
}

/// A grid of `n` by `n` cells, two triangles each, at height `y`.
fn grid(n: usize, y: f32) -> quadray::accel::Mesh {
    let mut tris = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let p = |a: usize, b: usize| glam::Vec3::new(a as f32, y, b as f32);
            tris.push([p(i, j), p(i + 1, j), p(i, j + 1)]);
            tris.push([p(i + 1, j), p(i + 1, j + 1), p(i, j + 1)]);
        }
    }
    quadray::accel::Mesh::from_soup(&tris)
}

#[test]
fn a_mesh_edited_while_its_refined_tree_builds_gets_one_of_its_new_triangles() {
    let mut app = App::new();
    app.add_plugins(QuadrayPlugins);
    app.world_mut().resource_mut::<AccelSettings>().refine_after = 0;
    let mesh = app
        .world_mut()
        .spawn(TraceMesh(Arc::new(grid(150, 0.0))))
        .id();
    app.world_mut()
        .spawn((MeshInstance(mesh), Transform::default()));
    // Frame 1 builds the first tree and starts the refined build of those triangles.
    app.update();
    assert_eq!(tree_of(&app, mesh).stats().triangles, 2 * 150 * 150);
    app.world_mut().get_mut::<TraceMesh>(mesh).unwrap().0 = Arc::new(grid(20, 1.0));
    until_refined(&mut app);
    let cache = app.world().resource::<TreeCache>();
    assert_eq!(
        cache.refinements, 1,
        "one refined tree, of the new triangles"
    );
    assert_eq!(tree_of(&app, mesh).stats().triangles, 2 * 20 * 20);
}

#[test]
fn deforming_meshes_and_refining_off_keep_their_first_trees() {
    for deforming in [true, false] {
        let mut app = App::new();
        app.add_plugins(QuadrayPlugins);
        {
            let mut s = app.world_mut().resource_mut::<AccelSettings>();
            s.refine_after = 0;
            if !deforming {
                s.refine = None;
            }
        }
        let mut e = app.world_mut().spawn(TraceMesh(Arc::new(grid(30, 0.0))));
        if deforming {
            e.insert(Deforming);
        }
        let mesh = e.id();
        app.world_mut()
            .spawn((MeshInstance(mesh), Transform::default()));
        app.update();
        let first = tree_of(&app, mesh);
        for _ in 0..10 {
            std::thread::sleep(std::time::Duration::from_millis(20));
            app.update();
        }
        let cache = app.world().resource::<TreeCache>();
        assert_eq!(
            (cache.refinements, cache.unrefined),
            (0, 0),
            "deforming: {deforming}"
        );
        assert!(Arc::ptr_eq(&first, &tree_of(&app, mesh)));
    }
}

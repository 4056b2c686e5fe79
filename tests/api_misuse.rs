//! Misuse of the API gives a clear error or a documented behaviour, never a panic.

use std::sync::Arc;

use bevy_app::App;
use bevy_ecs::prelude::{Entity, With};
use glam::Vec3;
use quadray::accel::{KdTree, Mesh, MeshError};
use quadray::kernel::{Camera, CameraError, Instance, Scene, SceneError};
use quadray::plugin::{
    FrameError, MeshInstance, QuadraySettings, RenderStatus, Skipped, TreeCache,
};
use quadray::prelude::*;
use quadray::sched::{PoolError, WorkerPool};
use quadray::shade::LightError;

fn cam() -> Camera {
    Camera {
        eye: Vec3::new(0.0, 0.0, 5.0),
        target: Vec3::ZERO,
        up: Vec3::Y,
        vfov_deg: 45.0,
    }
}

#[test]
fn bad_cameras_and_image_sizes_are_errors() {
    assert!(matches!(
        cam().primary_rays(0, 10),
        Err(CameraError::BadImageSize { .. })
    ));
    assert!(matches!(
        cam().primary_rays(10, 0),
        Err(CameraError::BadImageSize { .. })
    ));
    for vfov in [0.0, 180.0, 200.0, -5.0, f32::NAN] {
        assert!(
            matches!(
                Camera {
                    vfov_deg: vfov,
                    ..cam()
                }
                .primary_rays(10, 10),
                Err(CameraError::BadFieldOfView(_))
            ),
            "{vfov}"
        );
    }
    assert_eq!(
        Camera {
            up: Vec3::Z,
            ..cam()
        }
        .primary_rays(10, 10)
        .err(),
        Some(CameraError::UpParallelToView)
    );
    assert_eq!(
        Camera {
            up: Vec3::ZERO,
            ..cam()
        }
        .primary_rays(10, 10)
        .err(),
        Some(CameraError::UpParallelToView)
    );
    assert_eq!(
        Camera {
            target: cam().eye,
            ..cam()
        }
        .primary_rays(10, 10)
        .err(),
        Some(CameraError::BadViewDirection)
    );
}

#[test]
fn zero_workers_and_bad_meshes_and_transforms_are_errors() {
    assert_eq!(WorkerPool::new(0).err(), Some(PoolError::NoWorkers));
    assert!(matches!(
        Mesh::from_triangles(vec![Vec3::ZERO], vec![[0, 0, 3]]),
        Err(MeshError::IndexOutOfRange { index: 3, .. })
    ));
    // Normals and UVs must give one entry per vertex; each is named in its error.
    let tri = || (vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]]);
    let (pos, idx) = tri();
    assert!(matches!(
        Mesh::try_new(pos, idx, Some(vec![Vec3::Z; 2]), None, vec![]),
        Err(MeshError::AttributeLength {
            attribute: "normals",
            len: 2,
            vertices: 3
        })
    ));
    let (pos, idx) = tri();
    assert!(matches!(
        Mesh::try_new(pos, idx, None, Some(vec![glam::Vec2::ZERO; 4]), vec![]),
        Err(MeshError::AttributeLength {
            attribute: "uvs",
            len: 4,
            vertices: 3
        })
    ));
    let (pos, idx) = tri();
    assert!(
        Mesh::try_new(
            pos,
            idx,
            Some(vec![Vec3::Z; 3]),
            Some(vec![glam::Vec2::ZERO; 3]),
            vec![]
        )
        .is_ok()
    );
    let tree = Arc::new(KdTree::build(&Mesh::default()));
    let zero = glam::Affine3A::from_scale(Vec3::new(1.0, 0.0, 1.0));
    assert_eq!(
        Scene::new(
            vec![tree.clone()],
            &[Instance {
                mesh: 0,
                world_from_object: zero
            }]
        )
        .err(),
        Some(SceneError::BadTransform { instance: 0 })
    );
    assert!(matches!(
        Scene::new(
            vec![tree],
            &[Instance {
                mesh: 3,
                world_from_object: glam::Affine3A::IDENTITY
            }]
        ),
        Err(SceneError::MeshOutOfRange { .. })
    ));
}

fn app_with_camera(w: u32, h: u32) -> App {
    let mut app = App::new();
    app.add_plugins(QuadrayPlugins);
    let t = bevy_transform::components::Transform::from_xyz(0.0, 0.0, 5.0)
        .looking_at(Vec3::ZERO, Vec3::Y);
    app.world_mut().spawn((
        TraceCamera {
            vfov_deg: 45.0,
            width: w,
            height: h,
        },
        TraceKernel::default(),
        RenderedImage::default(),
        t,
    ));
    app
}

#[test]
fn the_plugin_reports_misuse_in_render_status() {
    // Zero-size image: an error in RenderStatus, the app goes on.
    let mut app = app_with_camera(0, 10);
    app.update();
    let error = app.world().resource::<RenderStatus>().error.clone();
    assert!(
        matches!(
            error,
            Some(FrameError::Camera {
                error: CameraError::BadImageSize {
                    width: 0,
                    height: 10
                },
                ..
            })
        ),
        "{error:?}"
    );
    assert!(error.unwrap().to_string().contains("image size 0x10"));
    // Zero workers: an error, no panic, no hang.
    let mut app = app_with_camera(16, 16);
    app.world_mut().resource_mut::<QuadraySettings>().workers = 0;
    app.update();
    assert_eq!(
        app.world().resource::<RenderStatus>().error,
        Some(FrameError::Pool(PoolError::NoWorkers))
    );
    // An empty scene and a mesh with no triangles render the background.
    let mut app = app_with_camera(16, 16);
    let m = app
        .world_mut()
        .spawn(TraceMesh(Arc::new(Mesh::default())))
        .id();
    app.world_mut().spawn((
        MeshInstance(m),
        bevy_transform::components::Transform::default(),
    ));
    app.update();
    assert_eq!(app.world().resource::<RenderStatus>().error, None);
    let mut q = app.world_mut().query::<&RenderedImage>();
    let img = q.single(app.world()).unwrap().rgba8.clone();
    assert!(
        img.chunks(4).all(|p| p == &img[..4]),
        "empty scene is not uniform background"
    );
    assert_eq!(app.world().resource::<RenderStatus>().skipped, []);
    // An instance whose mesh entity is despawned is skipped, and said to be.
    let first = app
        .world_mut()
        .query_filtered::<Entity, With<MeshInstance>>()
        .single(app.world())
        .unwrap();
    app.world_mut().despawn(m);
    app.update();
    assert_eq!(app.world().resource::<RenderStatus>().error, None);
    assert!(app.world().resource::<TreeCache>().trees.is_empty());
    assert_eq!(
        app.world().resource::<RenderStatus>().skipped,
        [Skipped::InstanceWithoutTree {
            instance: first,
            mesh: m
        }]
    );
    // An instance pointing at an entity that never was a mesh is skipped too.
    app.world_mut().despawn(first);
    let not_mesh = app.world_mut().spawn_empty().id();
    let second = app
        .world_mut()
        .spawn((
            MeshInstance(not_mesh),
            bevy_transform::components::Transform::default(),
        ))
        .id();
    app.update();
    assert_eq!(app.world().resource::<RenderStatus>().error, None);
    assert_eq!(
        app.world().resource::<RenderStatus>().skipped,
        [Skipped::InstanceWithoutTree {
            instance: second,
            mesh: not_mesh
        }]
    );
}

#[test]
fn lights_and_instances_that_cannot_be_drawn_are_named_in_render_status() {
    let mut app = app_with_camera(24, 24);
    let mesh = Mesh::from_triangles(
        vec![
            Vec3::new(-1.0, -1.0, 0.0),
            Vec3::new(1.0, -1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
        ],
        vec![[0, 1, 2]],
    )
    .unwrap();
    let m = app.world_mut().spawn(TraceMesh(Arc::new(mesh))).id();
    app.world_mut().spawn((
        MeshInstance(m),
        bevy_transform::components::Transform::default(),
    ));
    let lit = |app: &mut App| {
        app.update();
        let mut q = app.world_mut().query::<&RenderedImage>();
        q.single(app.world()).unwrap().rgba8.clone()
    };
    let unlit = lit(&mut app);
    assert_eq!(app.world().resource::<RenderStatus>().skipped, []);
    // A good light changes the image; one whose transform puts it at infinity is left
    // out and named, and the image is as if it were not there.
    let good = app
        .world_mut()
        .spawn((
            TraceLight(Light::point(Vec3::ZERO, 40.0)),
            bevy_transform::components::Transform::from_xyz(0.0, 0.0, 3.0),
        ))
        .id();
    let with_good = lit(&mut app);
    assert_ne!(with_good, unlit);
    let far = app
        .world_mut()
        .spawn((
            TraceLight(Light::point(Vec3::ZERO, 40.0)),
            bevy_transform::components::Transform::from_xyz(f32::INFINITY, 0.0, 3.0),
        ))
        .id();
    let dark = app
        .world_mut()
        .spawn(TraceLight(Light {
            intensity: f32::NAN,
            ..Light::point(Vec3::new(0.0, 0.0, 3.0), 1.0)
        }))
        .id();
    assert_eq!(lit(&mut app), with_good);
    let status = app.world().resource::<RenderStatus>();
    assert_eq!(status.error, None);
    assert_eq!(status.skipped.len(), 2, "{:?}", status.skipped);
    for named in [
        Skipped::Light {
            light: far,
            error: LightError::NonFinitePosition,
        },
        Skipped::Light {
            light: dark,
            error: LightError::NonFiniteRadiance,
        },
    ] {
        assert!(status.skipped.contains(&named), "{:?}", status.skipped);
    }
    let said = Skipped::Light {
        light: far,
        error: LightError::NonFinitePosition,
    }
    .to_string();
    assert_eq!(
        said,
        format!("light {far} left out: its position is not finite")
    );
    assert_ne!(good, far);
    // An instance scaled to nothing is left out and named; the frame still renders.
    let flat = app
        .world_mut()
        .spawn((
            MeshInstance(m),
            bevy_transform::components::Transform::from_scale(Vec3::ZERO),
        ))
        .id();
    assert_eq!(lit(&mut app), with_good);
    let status = app.world().resource::<RenderStatus>();
    assert!(
        status.skipped.contains(&Skipped::InstanceTransform(flat)),
        "{:?}",
        status.skipped
    );
    assert_eq!(status.skipped.len(), 3);
    // So are instances whose determinant or inverse overflows f32.
    let huge = app
        .world_mut()
        .spawn((
            MeshInstance(m),
            bevy_transform::components::Transform::from_scale(Vec3::splat(1e20)),
        ))
        .id();
    let thin = app
        .world_mut()
        .spawn((
            MeshInstance(m),
            bevy_transform::components::Transform::from_scale(Vec3::new(1e-39, 1.0, 1.0)),
        ))
        .id();
    assert_eq!(lit(&mut app), with_good);
    let status = app.world().resource::<RenderStatus>();
    assert_eq!(status.error, None);
    for e in [huge, thin] {
        assert!(
            status.skipped.contains(&Skipped::InstanceTransform(e)),
            "{e}: {:?}",
            status.skipped
        );
    }
    assert_eq!(status.skipped.len(), 5);
}

#[test]
fn materials_and_textures_named_past_the_end_are_reported() {
    use quadray::plugin::TraceMaterials;
    let mut app = app_with_camera(16, 16);
    let tri = |material: u32| {
        Mesh::try_new(
            vec![
                Vec3::new(-1.0, -1.0, 0.0),
                Vec3::new(1.0, -1.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
            ],
            vec![[0, 1, 2]],
            None,
            None,
            vec![material],
        )
        .unwrap()
    };
    let m = app.world_mut().spawn(TraceMesh(Arc::new(tri(3)))).id();
    app.world_mut().spawn((
        MeshInstance(m),
        bevy_transform::components::Transform::default(),
    ));
    // No materials at all: every mesh has the default material, as documented.
    app.update();
    assert_eq!(app.world().resource::<RenderStatus>().skipped, []);
    // One material, whose texture is missing: both references are named.
    app.world_mut().resource_mut::<TraceMaterials>().materials = vec![Material {
        base_color_texture: Some(5),
        ..Material::default()
    }];
    app.update();
    let status = app.world().resource::<RenderStatus>();
    assert_eq!(status.error, None);
    assert_eq!(
        status.skipped,
        [
            Skipped::MaterialOutOfRange {
                mesh: m,
                material: 3,
                materials: 1
            },
            Skipped::TextureOutOfRange {
                material: 0,
                texture: 5,
                textures: 0
            }
        ]
    );
    assert!(status.skipped[1].to_string().contains("texture 5 of 0"));
    // The mesh changed to material 0: the largest id is found again.
    app.world_mut()
        .entity_mut(m)
        .insert(TraceMesh(Arc::new(tri(0))));
    app.world_mut().resource_mut::<TraceMaterials>().materials[0].base_color_texture = None;
    app.update();
    assert_eq!(app.world().resource::<RenderStatus>().skipped, []);
}

/// A `TraceMesh` edited through its public fields into a broken mesh is named with its
/// `MeshError` and left out, with neither a panic nor a tree of the mesh it was before;
/// made valid again, it is drawn again.
#[test]
fn a_mesh_edited_into_an_invalid_one_is_named_and_left_out() {
    let mut app = app_with_camera(32, 32);
    let good = Mesh::from_triangles(
        vec![
            Vec3::new(-1.0, -1.0, 0.0),
            Vec3::new(1.0, -1.0, 0.0),
            Vec3::Y,
        ],
        vec![[0, 1, 2]],
    )
    .unwrap();
    let m = app
        .world_mut()
        .spawn(TraceMesh(Arc::new(good.clone())))
        .id();
    let inst = app
        .world_mut()
        .spawn((
            MeshInstance(m),
            bevy_transform::components::Transform::default(),
        ))
        .id();
    let image = |app: &mut App| {
        let mut q = app.world_mut().query::<&RenderedImage>();
        q.single(app.world()).unwrap().rgba8.clone()
    };
    app.update();
    let drawn = image(&mut app);
    assert!(
        drawn.chunks(4).any(|p| p != &drawn[..4]),
        "the triangle is not drawn"
    );
    type Edit = fn(&mut Mesh);
    let broken: [(Edit, MeshError); 3] = [
        (
            |m| m.indices[0][2] = 7,
            MeshError::IndexOutOfRange {
                triangle: 0,
                index: 7,
                vertices: 3,
            },
        ),
        (
            |m| m.normals = Some(vec![Vec3::Z]),
            MeshError::AttributeLength {
                attribute: "normals",
                len: 1,
                vertices: 3,
            },
        ),
        (
            |m| m.material_ids = vec![0, 0],
            MeshError::MaterialIdsLength {
                len: 2,
                triangles: 1,
            },
        ),
    ];
    for (edit, error) in broken {
        let mut mesh = good.clone();
        edit(&mut mesh);
        app.world_mut().get_mut::<TraceMesh>(m).unwrap().0 = Arc::new(mesh);
        app.update();
        let status = app.world().resource::<RenderStatus>();
        assert_eq!(status.error, None);
        assert_eq!(
            status.skipped,
            [Skipped::InvalidMesh {
                instance: inst,
                mesh: m,
                error
            }]
        );
        let cache = app.world().resource::<TreeCache>();
        assert!(
            !cache.trees.contains_key(&m),
            "the tree of the valid mesh is kept"
        );
        assert_eq!(cache.invalid_meshes.get(&m), Some(&error));
        let img = image(&mut app);
        assert!(
            img.chunks(4).all(|p| p == &img[..4]),
            "a broken mesh is drawn"
        );
        // Made valid again, it is drawn as before.
        app.world_mut().get_mut::<TraceMesh>(m).unwrap().0 = Arc::new(good.clone());
        app.update();
        assert_eq!(app.world().resource::<RenderStatus>().skipped, []);
        assert!(
            app.world()
                .resource::<TreeCache>()
                .invalid_meshes
                .is_empty()
        );
        assert!(
            image(&mut app) == drawn,
            "the mesh made valid again draws another image"
        );
    }
    // A despawned invalid mesh is forgotten.
    let mut mesh = good.clone();
    mesh.indices[0][0] = 9;
    app.world_mut().get_mut::<TraceMesh>(m).unwrap().0 = Arc::new(mesh);
    app.update();
    app.world_mut().despawn(m);
    app.update();
    assert!(
        app.world()
            .resource::<TreeCache>()
            .invalid_meshes
            .is_empty()
    );
}

/// `prepare` refuses scene data edited after loading into a broken mesh or an instance of a
/// mesh that does not exist, with the mesh or instance named, instead of panicking in the
/// build or the flattening.
#[test]
fn prepare_names_broken_meshes_and_instances() {
    let load =
        || quadray::gltf::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/default.glb")).unwrap();
    for layout in [quadray::Layout::Flatten, quadray::Layout::Instanced] {
        let mut data = load();
        let last = data.meshes.len() - 1;
        let vertices = data.meshes[last].positions.len();
        data.meshes[last].indices[0][1] = vertices as u32;
        assert_eq!(
            quadray::prepare(data, layout, &Default::default()).err(),
            Some(SceneError::BadMesh {
                mesh: last,
                error: MeshError::IndexOutOfRange {
                    triangle: 0,
                    index: vertices as u32,
                    vertices
                }
            })
        );
        let mut data = load();
        let meshes = data.meshes.len();
        data.instances[0].mesh = meshes;
        assert_eq!(
            quadray::prepare(data, layout, &Default::default()).err(),
            Some(SceneError::MeshOutOfRange {
                instance: 0,
                mesh: meshes,
                meshes
            })
        );
    }
}

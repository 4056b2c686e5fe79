//! The loader on the shared scenes: counts, bounds, and materials.

mod common;

#[test]
fn every_shared_scene_loads_with_its_manifest_triangle_count() {
    for s in common::shared_scenes() {
        let scene = quadray::gltf::load(&s.file).unwrap_or_else(|e| panic!("{}: {e}", s.name));
        assert_eq!(scene.triangle_count(), s.triangles, "{}", s.name);
        let b = scene.bounds();
        let tol = 1e-3 * (s.bbox_max - s.bbox_min).length();
        assert!(
            (b.min - s.bbox_min).abs().max_element() < tol,
            "{}: min {:?} vs {:?}",
            s.name,
            b.min,
            s.bbox_min
        );
        assert!(
            (b.max - s.bbox_max).abs().max_element() < tol,
            "{}: max {:?} vs {:?}",
            s.name,
            b.max,
            s.bbox_max
        );
        assert!(!scene.materials.is_empty());
        println!(
            "{}: {} triangles, {} meshes, {} instances, {} materials, {} textures",
            s.name,
            s.triangles,
            scene.meshes.len(),
            scene.instances.len(),
            scene.materials.len(),
            scene.textures.len()
        );
    }
}

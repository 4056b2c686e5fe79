//! The kd-tree kernels against brute force on seeded random rays and triangle soups.

mod common;

use std::sync::Arc;

use common::{Rng, soup};
use quadray_accel::{KdSettings, KdTree, Mesh};
use quadray_kernel::{Ray, Scene};

fn check_scene(scene: &Scene, rng: &mut Rng, rays: usize, seed: u64) {
    let mut hits = 0;
    for i in 0..rays {
        let o = rng.vec(-1.5, 1.5);
        let d = rng.unit();
        let ray = Ray::new(o, d, 0.0, f32::INFINITY);
        let kd = scene.intersect(&ray);
        let bf = scene.intersect_brute(&ray);
        assert_eq!(
            kd.is_hit(),
            bf.is_hit(),
            "seed {seed} ray {i}: {ray:?}: kd {kd:?} brute {bf:?}"
        );
        if kd.is_hit() {
            hits += 1;
            assert_eq!(
                kd.t, bf.t,
                "seed {seed} ray {i}: {ray:?}: kd {kd:?} brute {bf:?}"
            );
            if kd.prim != bf.prim {
                // An exact tie: two triangles at the same distance.
                assert_eq!(kd.t, bf.t);
            }
        }
        // Any-hit agrees with closest hit, on a segment ending before and after the hit.
        assert_eq!(scene.occluded(&ray), kd.is_hit(), "seed {seed} ray {i}");
        if kd.is_hit() {
            let short = Ray::new(o, d, 0.0, kd.t * 0.999);
            assert_eq!(
                scene.occluded(&short),
                scene.occluded_brute(&short),
                "seed {seed} ray {i} short"
            );
        }
    }
    assert!(hits > rays / 20, "too few hits ({hits}) to test anything");
}

#[test]
fn kd_tree_matches_brute_force_on_random_soups() {
    for (seed, n, size) in [
        (1u64, 200, 0.3),
        (2, 2000, 0.1),
        (3, 5000, 0.05),
        (4, 50, 1.0),
    ] {
        let mut rng = Rng(seed);
        let mesh = Mesh::from_soup(&soup(&mut rng, n, size));
        for settings in [KdSettings::BALANCED, KdSettings::FAST, KdSettings::QUALITY] {
            let tree = KdTree::build_with(&mesh, &settings);
            tree.validate(&mesh).unwrap();
            let scene = Scene::from_tree(Arc::new(tree));
            check_scene(&scene, &mut rng, 3000, seed);
        }
    }
}

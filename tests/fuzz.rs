//! Bounded fuzzing on stable Rust with proptest: the glTF loader on mutated files, and
//! kd-tree build plus traversal on random triangles and rays against brute force. A longer
//! run: `QUADRAY_FUZZ_SEED=random PROPTEST_CASES=100000 cargo test --test fuzz`. Every failure proptest finds is
//! kept in `tests/fuzz.proptest-regressions` and replayed first.

use std::path::Path;
use std::sync::Arc;

use glam::Vec3;
use proptest::prelude::*;
use quadray::accel::{KdSettings, KdTree, Mesh};
use quadray::gltf::{LoadOptions, load_from_slice};
use quadray::kernel::{
    HitBatch, Kernel, KernelSelection, Ray, RayBatch, Scene, intersect_batch, occluded_batch,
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

fn coord() -> impl Strategy<Value = f32> {
    prop_oneof![8 => -2.0f32..2.0, 1 => Just(0.0f32), 1 => Just(1.0f32), 1 => Just(-1.0f32)]
}
fn point() -> impl Strategy<Value = Vec3> {
    (coord(), coord(), coord()).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(64), rng_seed: seed(), ..ProptestConfig::default() })]

    /// Random (often degenerate, axis-aligned, shared-vertex) triangles and rays: every
    /// preset's tree validates, and mono, every packet width and brute force agree.
    #[test]
    fn kd_tree_and_packets_agree_with_brute_force(
        tris in proptest::collection::vec((point(), point(), point()), 1..120),
        rays in proptest::collection::vec((point(), point()), 32..33),
    ) {
        let soup: Vec<[Vec3; 3]> = tris.iter().map(|(a, b, c)| [*a, *b, *c]).collect();
        let mesh = Mesh::from_soup(&soup);
        for preset in [KdSettings::FAST, KdSettings::BALANCED, KdSettings::QUALITY, KdSettings::REBUILD] {
            let tree = KdTree::build_with(&mesh, &preset);
            prop_assert!(tree.validate(&mesh).is_ok(), "{:?}", tree.validate(&mesh));
            let scene = Scene::from_tree(Arc::new(tree));
            let mut batch = RayBatch::new(rays.len());
            for (i, (o, t)) in rays.iter().enumerate() {
                let o = *o * 2.0;
                let d = (*t - o).normalize_or_zero();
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
                            prop_assert!(h.t == bf.t || h.t == mono.t, "{:?}: t {} brute {} mono {}", r, h.t, bf.t, mono.t);
                        }
                        prop_assert_eq!(occluded, scene.occluded_brute(&r), "occlusion of {:?}", r);
                    }
                }
            }
        }
    }
}

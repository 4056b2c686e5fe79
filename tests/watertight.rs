//! Rays from inside closed tessellated meshes, aimed exactly at their shared vertices and
//! edges, must all hit. With Wald's projection test some slip through the cracks; with the
//! watertight test (Woop, Benthin and Wald 2013, `KdSettings::watertight`) none may, in
//! the mono kernel and in every packet width.

use std::sync::Arc;

use glam::Vec3;
use quadray::accel::{KdSettings, KdTree, Mesh};
use quadray::kernel::{HitBatch, Kernel, KernelSelection, Ray, RayBatch, Scene, intersect_batch};

fn sphere(seg: u32, rings: u32) -> Mesh {
    let mut pos = Vec::new();
    for j in 0..=rings {
        let th = j as f32 / rings as f32 * std::f32::consts::PI;
        for i in 0..seg {
            let ph = i as f32 / seg as f32 * std::f32::consts::TAU;
            pos.push(Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin()) * 1.3);
        }
    }
    let mut idx = Vec::new();
    for j in 0..rings {
        for i in 0..seg {
            let (a, b) = (j * seg + i, j * seg + (i + 1) % seg);
            let (c, d) = (a + seg, b + seg);
            idx.push([a, b, c]);
            idx.push([b, d, c]);
        }
    }
    Mesh::from_triangles(pos, idx).unwrap()
}

/// A cube of side 2 with each face cut into n x n quads, vertices shared along edges.
fn cube(n: u32) -> Mesh {
    let mut pos = Vec::new();
    let mut map = std::collections::HashMap::new();
    let mut idx = Vec::new();
    let mut vid = |p: Vec3, pos: &mut Vec<Vec3>| -> u32 {
        let key = (p * 1000.0).round().as_ivec3();
        *map.entry((key.x, key.y, key.z)).or_insert_with(|| {
            pos.push(p);
            pos.len() as u32 - 1
        })
    };
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for i in 0..n {
                for j in 0..n {
                    let corner = |di: u32, dj: u32| {
                        let mut p = Vec3::ZERO;
                        p[axis] = sign;
                        p[u] = -1.0 + 2.0 * (i + di) as f32 / n as f32;
                        p[v] = -1.0 + 2.0 * (j + dj) as f32 / n as f32;
                        p
                    };
                    let q = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)]
                        .map(|p| vid(p, &mut pos));
                    idx.push([q[0], q[1], q[2]]);
                    idx.push([q[0], q[2], q[3]]);
                }
            }
        }
    }
    Mesh::from_triangles(pos, idx).unwrap()
}

/// Targets: every vertex and the midpoint of every edge.
fn targets(m: &Mesh) -> Vec<Vec3> {
    let mut t: Vec<Vec3> = m.positions.clone();
    for tri in &m.indices {
        for k in 0..3 {
            t.push((m.positions[tri[k] as usize] + m.positions[tri[(k + 1) % 3] as usize]) * 0.5);
        }
    }
    t
}

/// Leaks of `sel` over `rounds` sweeps: each target gets a packet of 16 rays from 16
/// nearby interior points (coherent, so packets stay packets).
fn leaks(scene: &Scene, sel: KernelSelection, targets: &[Vec3], rounds: u32) -> (u64, u64) {
    let mut rays = RayBatch::new(targets.len() * 16);
    let mut hits = HitBatch::default();
    let (mut shot, mut missed) = (0u64, 0u64);
    let mut seed = 0x9e37_79b9u32;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        seed as f32 / u32::MAX as f32 - 0.5
    };
    for _ in 0..rounds {
        let base = Vec3::new(rnd(), rnd(), rnd()) * 0.6;
        for (k, t) in targets.iter().enumerate() {
            for l in 0..16 {
                let o = base + Vec3::new(rnd(), rnd(), rnd()) * 0.02;
                rays.set(
                    k * 16 + l,
                    &Ray::new(o, (*t - o).normalize(), 0.0, f32::INFINITY),
                );
            }
        }
        intersect_batch(sel, scene, &rays, &mut hits);
        shot += (targets.len() * 16) as u64;
        missed += (0..targets.len() * 16)
            .filter(|&i| hits.prim[i] == u32::MAX)
            .count() as u64;
    }
    (shot, missed)
}

#[test]
fn the_watertight_test_lets_no_ray_through_shared_edges_and_vertices() {
    let mut selections = vec![KernelSelection::new(Kernel::Mono).unwrap()];
    for k in Kernel::PACKETS {
        if KernelSelection::new(k).is_none() {
            println!("NOT RUN: {} natively (this CPU lacks the width)", k.name());
        }
        selections.extend(KernelSelection::every_backend(k));
    }
    for (name, mesh) in [("sphere", sphere(97, 61)), ("cube", cube(13))] {
        let t = targets(&mesh);
        let rounds = (1_000_000 / (t.len() * 16)).max(1) as u32;
        let plain = Scene::from_tree(Arc::new(KdTree::build_with(&mesh, &KdSettings::BALANCED)));
        let tight = Scene::from_tree(Arc::new(KdTree::build_with(
            &mesh,
            &KdSettings {
                watertight: true,
                ..KdSettings::BALANCED
            },
        )));
        for sel in &selections {
            let (shot, wald_leaks) = leaks(&plain, *sel, &t, rounds);
            let (_, woop_leaks) = leaks(&tight, *sel, &t, rounds);
            println!(
                "{name} {}/{}: {shot} rays, {wald_leaks} leak with Wald's test, {woop_leaks} with the watertight test",
                sel.kernel().name(),
                sel.backend().name()
            );
            assert_eq!(
                woop_leaks,
                0,
                "{name} {:?}: {woop_leaks} of {shot} rays slipped through the watertight mesh",
                sel.kernel()
            );
        }
    }
}

#[test]
fn watertight_trees_agree_with_brute_force() {
    let mesh = sphere(31, 17);
    let scene = Scene::from_tree(Arc::new(KdTree::build_with(
        &mesh,
        &KdSettings {
            watertight: true,
            ..KdSettings::BALANCED
        },
    )));
    let mut seed = 7u32;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        seed as f32 / u32::MAX as f32 - 0.5
    };
    for _ in 0..5000 {
        let o = Vec3::new(rnd(), rnd(), rnd()) * 5.0;
        let d = Vec3::new(rnd(), rnd(), rnd()).normalize();
        let r = Ray::new(o, d, 0.0, f32::INFINITY);
        let (a, b) = (scene.intersect(&r), scene.intersect_brute(&r));
        assert_eq!(a.is_hit(), b.is_hit(), "{r:?}");
        if a.is_hit() {
            assert_eq!(a.t, b.t);
        }
    }
}

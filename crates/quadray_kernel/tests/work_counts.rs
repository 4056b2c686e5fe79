//! The work counters (`counters` feature): a coherent packet visits a node when any of its
//! rays would alone, so its node steps and leaf visits lie between the most one of its rays
//! makes alone and their sum, and its tests cover no more lanes than its rays test alone.
//! Without the feature there are no counts.
//!
//! One test in this binary: the counters are global, and tests run on parallel threads.
//! CI runs it both ways: plain `cargo test`, then
//! `cargo test --features quadray_kernel/counters --test work_counts`.

mod common;

use std::sync::Arc;

use common::{Rng, soup};
use glam::Vec3;
use quadray_accel::{KdSettings, KdTree, Mesh};
use quadray_kernel::{
    HitBatch, Kernel, KernelSelection, Ray, RayBatch, Scene, WorkCounts, intersect_batch,
    take_work_counts,
};

/// `lanes` rays from one eye through a small patch of directions in the positive octant,
/// so that the packet is coherent (one sign group, no fallback).
fn coherent_rays(rng: &mut Rng, lanes: usize) -> Vec<Ray> {
    let eye = rng.vec(-1.6, -1.2);
    let aim = (rng.vec(-0.6, 0.6) - eye).normalize();
    (0..lanes)
        .map(|_| {
            let d = (aim + rng.vec(-0.02, 0.02)).abs().max(Vec3::splat(1e-3));
            Ray::new(eye, d.normalize(), 0.0, f32::INFINITY)
        })
        .collect()
}

/// Checks one packet's counts against its rays' alone; returns the packet's node steps and
/// the sum of its rays' alone.
fn check_packet(scene: &Scene, sel: KernelSelection, rays: &[Ray], what: &str) -> (u64, u64) {
    take_work_counts();
    let solo: Vec<WorkCounts> = rays
        .iter()
        .map(|r| {
            scene.intersect(r);
            take_work_counts().expect("counters feature on")
        })
        .collect();
    let mut batch = RayBatch::new(rays.len());
    for (i, r) in rays.iter().enumerate() {
        batch.set(i, r);
    }
    let mut hits = HitBatch::new(rays.len());
    let stats = intersect_batch(sel, scene, &batch, &mut hits);
    let packet = take_work_counts().expect("counters feature on");
    assert_eq!(
        stats.fallback_packets, 0,
        "{what}: the packet was meant to be coherent"
    );
    let max = |f: fn(&WorkCounts) -> u64| solo.iter().map(f).max().unwrap();
    let sum = |f: fn(&WorkCounts) -> u64| solo.iter().map(f).sum::<u64>();
    let walks = sum(|c| c.walks);
    assert_eq!(packet.walks, u64::from(walks > 0), "{what}: {packet:?}");
    for (name, f) in [
        (
            "node steps",
            (|c: &WorkCounts| c.node_steps) as fn(&WorkCounts) -> u64,
        ),
        ("leaf visits", |c: &WorkCounts| c.leaf_visits),
    ] {
        assert!(
            max(f) <= f(&packet) && f(&packet) <= sum(f),
            "{what}: {name}: packet {} against the rays alone {:?}",
            f(&packet),
            solo.iter().map(f).collect::<Vec<_>>()
        );
    }
    assert!(
        packet.lanes_tested <= sum(|c| c.triangle_tests),
        "{what}: {packet:?} against the rays alone {solo:?}"
    );
    assert!(
        packet.triangle_tests <= packet.lanes_tested
            && packet.lanes_tested <= rays.len() as u64 * packet.triangle_tests,
        "{what}: {packet:?}"
    );
    for c in &solo {
        assert_eq!(
            c.lanes_tested, c.triangle_tests,
            "{what}: mono tests one lane"
        );
    }
    (packet.node_steps, sum(|c| c.node_steps))
}

#[test]
fn counts_bound_a_packets_work_by_its_rays_alone() {
    let mut rng = Rng(36);
    let mesh = Mesh::from_soup(&soup(&mut rng, 3000, 0.08));
    let scene = Scene::from_tree(Arc::new(KdTree::build_with(&mesh, &KdSettings::BALANCED)));
    let ray = Ray::new(Vec3::splat(-1.5), Vec3::ONE.normalize(), 0.0, f32::INFINITY);
    take_work_counts();
    scene.intersect(&ray);
    let counted = take_work_counts();
    assert_eq!(
        counted.is_some(),
        cfg!(feature = "counters"),
        "counts exist exactly when the feature is on"
    );
    let Some(one) = counted else {
        return;
    };
    assert_eq!(one.walks, 1, "{one:?}");
    assert!(one.leaf_visits >= 1 && one.triangle_tests >= 1, "{one:?}");
    assert_eq!(
        take_work_counts(),
        Some(WorkCounts::default()),
        "take starts again from zero"
    );

    for kernel in Kernel::PACKETS {
        let mut sels = vec![KernelSelection::portable(kernel)];
        sels.extend(KernelSelection::new(kernel));
        for sel in sels {
            let (mut packet_steps, mut solo_steps) = (0, 0);
            for i in 0..200 {
                let rays = coherent_rays(&mut rng, sel.lanes());
                let what = format!("{} on {} packet {i}", kernel.name(), sel.backend().name());
                let (p, s) = check_packet(&scene, sel, &rays, &what);
                packet_steps += p;
                solo_steps += s;
            }
            // Rays this close share most of their walk: a packet that walked lane by lane
            // would do the sum.
            assert!(
                packet_steps * 2 < solo_steps,
                "{} on {}: {packet_steps} node steps in packets, {solo_steps} alone",
                kernel.name(),
                sel.backend().name()
            );
        }
    }
}

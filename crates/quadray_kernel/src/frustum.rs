//! Whole-tile culling: the rays through a rectangle of the image form a pyramid with its
//! apex at the eye, and a tile whose pyramid holds no triangle of the scene sees only the
//! background. Testing that costs a few box tests per tile instead of a traversal per ray
//! (around a single object most tiles are sky).

use glam::{DVec3, Vec3};
use quadray_accel::{Aabb, KdTree};

use crate::PrimaryRays;
use crate::scene::Scene;

/// The four planes through the eye that bound every primary ray through a rectangle of the
/// image. Computed in f64 from a rectangle grown by a pixel on each side, so the rounding
/// of the rays themselves (about 1e-7 of an angle, against a pixel's 1e-3) stays inside.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayFrustum {
    eye: DVec3,
    /// Inward normals: a point `x` is inside when `n . (x - eye) >= 0` for all four.
    normals: [DVec3; 4],
}

impl PrimaryRays {
    /// The pyramid of the rays through the pixels `x0..x1` by `y0..y1` (pixel units, `x`
    /// from the left, `y` from the top; sub-pixel samples anywhere in those pixels included).
    pub fn tile_frustum(&self, x0: u32, y0: u32, x1: u32, y1: u32) -> RayFrustum {
        let (f, r, u) = self.basis();
        let (f, r, u) = (f.as_dvec3(), r.as_dvec3(), u.as_dvec3());
        let (w, h) = (f64::from(self.width()), f64::from(self.height()));
        let (half_h, aspect) = (f64::from(self.half_height()), w / h);
        // One pixel of margin on each side.
        let (px0, px1) = (f64::from(x0) - 1.0, f64::from(x1) + 1.0);
        let (py0, py1) = (f64::from(y0) - 1.0, f64::from(y1) + 1.0);
        let dir = |px: f64, py: f64| {
            let sx = (2.0 * px / w - 1.0) * half_h * aspect;
            let sy = (1.0 - 2.0 * py / h) * half_h;
            f + sx * r + sy * u
        };
        // Corners in order around the rectangle; each plane holds two neighbours.
        let c = [dir(px0, py0), dir(px1, py0), dir(px1, py1), dir(px0, py1)];
        let centre = c[0] + c[1] + c[2] + c[3];
        let normals = std::array::from_fn(|i| {
            let n = c[i].cross(c[(i + 1) % 4]);
            if n.dot(centre) < 0.0 { -n } else { n }
        });
        RayFrustum {
            eye: self.eye().as_dvec3(),
            normals,
        }
    }
}

impl RayFrustum {
    /// True when the box lies wholly outside one of the planes, so that no ray of the
    /// frustum can meet it. Conservative: a box outside the pyramid but across every one
    /// of its planes is kept.
    pub fn excludes(&self, b: &Aabb) -> bool {
        self.excludes_in(&self.object_planes(None), b)
    }

    /// The planes as `(normal, offset)` in an instance's object space: a point `y` there is
    /// inside when `normal . y + offset >= 0`. With `None`, world space.
    fn object_planes(&self, world_from_object: Option<&glam::Affine3A>) -> [(DVec3, f64); 4] {
        std::array::from_fn(|i| {
            let n = self.normals[i];
            match world_from_object {
                None => (n, -n.dot(self.eye)),
                Some(m) => {
                    // n . (M y + t - eye) = (M^T n) . y + n . (t - eye)
                    let cols = [m.matrix3.x_axis, m.matrix3.y_axis, m.matrix3.z_axis];
                    let mt_n = DVec3::new(
                        cols[0].as_dvec3().dot(n),
                        cols[1].as_dvec3().dot(n),
                        cols[2].as_dvec3().dot(n),
                    );
                    (mt_n, n.dot(Vec3::from(m.translation).as_dvec3() - self.eye))
                }
            }
        })
    }

    fn excludes_in(&self, planes: &[(DVec3, f64); 4], b: &Aabb) -> bool {
        if b.is_empty() {
            return true;
        }
        let lo = b.min.as_dvec3();
        let hi = b.max.as_dvec3();
        // A hair of slack for the f32 corners and cell splits: far below a pixel.
        let centre = (lo + hi) * 0.5;
        let half = (hi - lo) * 0.5 + (centre.abs() + (hi - lo)) * 1e-6;
        planes
            .iter()
            .any(|(n, off)| n.dot(centre) + n.abs().dot(half) + off < 0.0)
    }
}

/// Most kd-tree nodes one frustum's walk may split, over all instances, before it gives up
/// and answers "may hit" (a tile's pixels cost far more than this many box tests).
const NODE_BUDGET: usize = 512;

impl Scene {
    /// True when some triangle of the scene may lie inside the frustum; false only when
    /// none can, so every ray of the frustum misses. Walks the top level, then each
    /// touched instance's kd-tree, splitting cells, until a non-empty leaf cell meets the
    /// frustum (the empty cells of a kd-tree hug the surface more tightly than its box).
    pub fn may_hit_frustum(&self, frustum: &RayFrustum) -> bool {
        let world = frustum.object_planes(None);
        if self.top.is_empty() || frustum.excludes_in(&world, &self.bounds()) {
            return false;
        }
        let mut todo = vec![0usize];
        let mut budget = NODE_BUDGET;
        while let Some(i) = todo.pop() {
            let node = &self.top[i];
            if frustum.excludes_in(&world, &node.bounds) {
                continue;
            }
            if node.count == 0 {
                todo.push(node.first as usize);
                todo.push(node.first as usize + 1);
                continue;
            }
            let first = node.first as usize;
            for &k in &self.top_order[first..first + node.count as usize] {
                let inst = &self.instances[k as usize];
                if frustum.excludes_in(&world, &inst.bounds) {
                    continue;
                }
                let planes = if inst.identity {
                    world
                } else {
                    frustum.object_planes(Some(&inst.world_from_object))
                };
                if tree_may_hit(
                    &self.trees[inst.mesh as usize],
                    frustum,
                    &planes,
                    &mut budget,
                ) {
                    return true;
                }
            }
        }
        false
    }
}

/// The kd-tree walk of [`Scene::may_hit_frustum`] for one instance, in its object space;
/// answers true when `budget` inner nodes have been split.
fn tree_may_hit(
    tree: &KdTree,
    frustum: &RayFrustum,
    planes: &[(DVec3, f64); 4],
    budget: &mut usize,
) -> bool {
    let nodes = tree.nodes();
    if nodes.is_empty() {
        return false;
    }
    let mut todo: Vec<(usize, Aabb)> = vec![(0, tree.clip_bounds())];
    while let Some((i, cell)) = todo.pop() {
        if frustum.excludes_in(planes, &cell) {
            continue;
        }
        let n = nodes[i];
        if n.is_leaf() {
            if n.leaf_count() > 0 {
                return true;
            }
            continue;
        }
        if *budget == 0 {
            return true;
        }
        *budget -= 1;
        let (a, s) = (n.axis(), n.split());
        let (mut below, mut above) = (cell, cell);
        below.max[a] = below.max[a].min(s);
        above.min[a] = above.min[a].max(s);
        todo.push((n.first_child() + 1, above));
        todo.push((n.first_child(), below));
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Camera;

    fn slab_hit(o: Vec3, d: Vec3, b: &Aabb) -> bool {
        let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
        for a in 0..3 {
            let inv = 1.0 / d[a];
            let (n, f) = ((b.min[a] - o[a]) * inv, (b.max[a] - o[a]) * inv);
            t0 = t0.max(n.min(f));
            t1 = t1.min(n.max(f));
        }
        t0 <= t1
    }

    /// Boxes a frustum excludes are missed by every ray of its tile, sub-pixel samples
    /// included; boxes straight ahead are kept.
    #[test]
    fn an_excluded_box_is_missed_by_every_ray_of_the_tile() {
        let mut seed = 0x2545_f491_u64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let (mut excluded, mut kept) = (0, 0);
        for _ in 0..60 {
            let cam = Camera {
                eye: Vec3::new(rnd() * 4.0 - 2.0, rnd() * 4.0 - 2.0, rnd() * 4.0 - 2.0),
                target: Vec3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5),
                up: Vec3::Y,
                vfov_deg: 20.0 + 100.0 * rnd(),
            };
            let Ok(rays) = cam.primary_rays(64, 48) else {
                continue;
            };
            let (x0, y0) = ((rnd() * 48.0) as u32, (rnd() * 32.0) as u32);
            let (x1, y1) = (x0 + 16, y0 + 16);
            let f = rays.tile_frustum(x0, y0, x1, y1);
            // Ahead of the tile's centre: never excluded.
            let ahead = cam.eye + 3.0 * rays.dir_at((x0 + x1) as f32 / 2.0, (y0 + y1) as f32 / 2.0);
            assert!(!f.excludes(&Aabb::new(ahead - 0.01, ahead + 0.01)));
            for _ in 0..40 {
                let c = Vec3::new(rnd() * 6.0 - 3.0, rnd() * 6.0 - 3.0, rnd() * 6.0 - 3.0);
                let b = Aabb::new(c - rnd() * 0.3, c + rnd() * 0.3);
                if !f.excludes(&b) {
                    kept += 1;
                    continue;
                }
                excluded += 1;
                // Every pixel, at its centre and at the corners of its sample area.
                for y in y0..y1 {
                    for x in x0..x1 {
                        for (jx, jy) in [
                            (0.5, 0.5),
                            (0.0, 0.0),
                            (0.999, 0.0),
                            (0.0, 0.999),
                            (0.999, 0.999),
                        ] {
                            let d = rays.dir_at(x as f32 + jx, y as f32 + jy);
                            assert!(
                                !slab_hit(cam.eye, d, &b),
                                "ray ({x}+{jx}, {y}+{jy}) meets an excluded box {b:?}"
                            );
                        }
                    }
                }
            }
        }
        assert!(
            excluded > 100 && kept > 100,
            "{excluded} excluded, {kept} kept"
        );
    }

    /// The empty box and a box behind the eye are excluded.
    #[test]
    fn behind_the_eye_and_empty_are_excluded() {
        let cam = Camera {
            eye: Vec3::ZERO,
            target: Vec3::Z,
            up: Vec3::Y,
            vfov_deg: 90.0,
        };
        let rays = cam.primary_rays(800, 600).unwrap();
        let f = rays.tile_frustum(0, 0, 800, 600);
        assert!(f.excludes(&Aabb::EMPTY));
        assert!(f.excludes(&Aabb::new(
            Vec3::new(-1.0, -1.0, -3.0),
            Vec3::new(1.0, 1.0, -2.0)
        )));
        assert!(!f.excludes(&Aabb::new(
            Vec3::new(-1.0, -1.0, 2.0),
            Vec3::new(1.0, 1.0, 3.0)
        )));
        // A box around the eye is never excluded.
        assert!(!f.excludes(&Aabb::new(Vec3::splat(-0.1), Vec3::splat(0.1))));
    }
}

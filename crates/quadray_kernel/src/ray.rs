//! Rays, hits and ray batches.

use glam::Vec3;

/// Directions closer to zero than this use a large finite reciprocal instead of infinity,
/// so `(split - origin) * rcp` never makes `0 * inf = NaN` for a ray parallel to a plane.
pub(crate) const RCP_TINY: f32 = 1e-30;
pub(crate) const RCP_BIG: f32 = 1e30;

/// The reciprocal used by every kernel: exact `1 / x`, except that `|x| < 1e-30` (zero
/// included) gives `+-1e30` by the sign of `x < 0`. Every width computes the same value.
#[inline(always)]
pub fn safe_rcp(x: f32) -> f32 {
    if x < RCP_TINY && x > -RCP_TINY {
        if x < 0.0 { -RCP_BIG } else { RCP_BIG }
    } else {
        1.0 / x
    }
}

/// A ray segment: points `origin + t * dir` for `t` in the open interval `(tmin, tmax)`.
///
/// `dir` need not be unit length; `t` is measured in units of `dir`. A ray with a NaN or
/// infinite component, or with `tmin > tmax`, hits nothing (the NaN policy).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Start point.
    pub origin: Vec3,
    /// Direction.
    pub dir: Vec3,
    /// Hits at `t <= tmin` are ignored.
    pub tmin: f32,
    /// Hits at `t >= tmax` are ignored.
    pub tmax: f32,
}

impl Ray {
    /// A ray from `origin` along `dir` over `(tmin, tmax)`.
    pub fn new(origin: Vec3, dir: Vec3, tmin: f32, tmax: f32) -> Ray {
        Ray {
            origin,
            dir,
            tmin,
            tmax,
        }
    }

    /// True when every component is finite and `tmin <= tmax`: only such rays are traced.
    pub fn is_traceable(&self) -> bool {
        self.origin.is_finite()
            && self.dir.is_finite()
            && self.tmin <= self.tmax
            && !self.tmin.is_nan()
    }

    /// The point at parameter `t`.
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }
}

/// The closest hit of a ray: a compact record; shading rebuilds the rest from it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit; `+inf` for a miss.
    pub t: f32,
    /// Barycentric weight of the triangle's second vertex.
    pub u: f32,
    /// Barycentric weight of the triangle's third vertex.
    pub v: f32,
    /// Triangle index within its mesh; `u32::MAX` for a miss.
    pub prim: u32,
    /// Instance index within the [`crate::Scene`]; `u32::MAX` for a miss.
    pub inst: u32,
}

impl Hit {
    /// No hit.
    pub const MISS: Hit = Hit {
        t: f32::INFINITY,
        u: 0.0,
        v: 0.0,
        prim: u32::MAX,
        inst: u32::MAX,
    };

    /// True when something was hit.
    pub fn is_hit(&self) -> bool {
        self.prim != u32::MAX
    }
}

/// Rays in structure-of-arrays form, the input of the batch kernels.
///
/// Packet kernels take consecutive groups of their lane count as one packet, so callers put
/// rays that travel together (a 2x2, 4x2 or 4x4 block of pixels) next to each other. The
/// length is always a multiple of [`RayBatch::ALIGN`]; padding lanes are untraceable.
#[derive(Clone, Debug, Default)]
pub struct RayBatch {
    /// Origin x.
    pub ox: Vec<f32>,
    /// Origin y.
    pub oy: Vec<f32>,
    /// Origin z.
    pub oz: Vec<f32>,
    /// Direction x.
    pub dx: Vec<f32>,
    /// Direction y.
    pub dy: Vec<f32>,
    /// Direction z.
    pub dz: Vec<f32>,
    /// Interval start.
    pub tmin: Vec<f32>,
    /// Interval end.
    pub tmax: Vec<f32>,
}

impl RayBatch {
    /// Batch lengths are multiples of this (the widest packet).
    pub const ALIGN: usize = 64;

    /// A batch holding at least `n` rays, all untraceable until set.
    pub fn new(n: usize) -> RayBatch {
        let mut b = RayBatch::default();
        b.resize(n);
        b
    }

    /// Resizes to hold at least `n` rays; every ray becomes untraceable.
    pub fn resize(&mut self, n: usize) {
        let len = n.div_ceil(Self::ALIGN) * Self::ALIGN;
        for v in [
            &mut self.ox,
            &mut self.oy,
            &mut self.oz,
            &mut self.dx,
            &mut self.dy,
            &mut self.dz,
        ] {
            v.clear();
            v.resize(len, 0.0);
        }
        self.tmin.clear();
        self.tmin.resize(len, 1.0);
        self.tmax.clear();
        self.tmax.resize(len, -1.0);
    }

    /// Number of slots (a multiple of [`RayBatch::ALIGN`]).
    pub fn len(&self) -> usize {
        self.ox.len()
    }

    /// True for a batch with no slots.
    pub fn is_empty(&self) -> bool {
        self.ox.is_empty()
    }

    /// Stores ray `r` at slot `i`.
    pub fn set(&mut self, i: usize, r: &Ray) {
        self.ox[i] = r.origin.x;
        self.oy[i] = r.origin.y;
        self.oz[i] = r.origin.z;
        self.dx[i] = r.dir.x;
        self.dy[i] = r.dir.y;
        self.dz[i] = r.dir.z;
        self.tmin[i] = r.tmin;
        self.tmax[i] = r.tmax;
    }

    /// Makes slot `i` untraceable (a lane that does no work).
    pub fn clear_slot(&mut self, i: usize) {
        self.tmin[i] = 1.0;
        self.tmax[i] = -1.0;
    }

    /// [`Ray::is_traceable`] of every slot into `out` (resized to match), in one pass over
    /// the arrays that the compiler vectorises; shading reads it instead of rebuilding each
    /// ray to test it.
    pub fn traceable_into(&self, out: &mut Vec<bool>) {
        let n = self.len();
        out.clear();
        out.resize(n, false);
        // `|x| < inf` is false for infinities and NaN, and `tmin <= tmax` when either is NaN.
        let fin = |x: f32| x.abs() < f32::INFINITY;
        // Sliced to one length so that the loop has no bounds checks and vectorises.
        let (ox, oy, oz) = (&self.ox[..n], &self.oy[..n], &self.oz[..n]);
        let (dx, dy, dz) = (&self.dx[..n], &self.dy[..n], &self.dz[..n]);
        let (tmin, tmax) = (&self.tmin[..n], &self.tmax[..n]);
        for (i, t) in out.iter_mut().enumerate() {
            *t = fin(ox[i])
                & fin(oy[i])
                & fin(oz[i])
                & fin(dx[i])
                & fin(dy[i])
                & fin(dz[i])
                & (tmin[i] <= tmax[i]);
        }
    }

    /// The ray at slot `i`.
    pub fn get(&self, i: usize) -> Ray {
        Ray {
            origin: Vec3::new(self.ox[i], self.oy[i], self.oz[i]),
            dir: Vec3::new(self.dx[i], self.dy[i], self.dz[i]),
            tmin: self.tmin[i],
            tmax: self.tmax[i],
        }
    }
}

/// Hits in structure-of-arrays form, the output of [`crate::intersect_batch`].
#[derive(Clone, Debug, Default)]
pub struct HitBatch {
    /// Hit distance (`+inf` for a miss).
    pub t: Vec<f32>,
    /// Barycentric u.
    pub u: Vec<f32>,
    /// Barycentric v.
    pub v: Vec<f32>,
    /// Triangle id (`u32::MAX` for a miss).
    pub prim: Vec<u32>,
    /// Instance id (`u32::MAX` for a miss).
    pub inst: Vec<u32>,
}

impl HitBatch {
    /// Room for `n` hits.
    pub fn new(n: usize) -> HitBatch {
        let mut h = HitBatch::default();
        h.resize(n);
        h
    }
    /// Resizes to `n` hits (all misses).
    pub fn resize(&mut self, n: usize) {
        self.t.clear();
        self.t.resize(n, f32::INFINITY);
        self.u.clear();
        self.u.resize(n, 0.0);
        self.v.clear();
        self.v.resize(n, 0.0);
        self.prim.clear();
        self.prim.resize(n, u32::MAX);
        self.inst.clear();
        self.inst.resize(n, u32::MAX);
    }
    /// Number of hits.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// Hit `i`.
    pub fn get(&self, i: usize) -> Hit {
        Hit {
            t: self.t[i],
            u: self.u[i],
            v: self.v[i],
            prim: self.prim[i],
            inst: self.inst[i],
        }
    }
    /// Stores hit `h` at `i`.
    pub fn set(&mut self, i: usize, h: &Hit) {
        self.t[i] = h.t;
        self.u[i] = h.u;
        self.v[i] = h.v;
        self.prim[i] = h.prim;
        self.inst[i] = h.inst;
    }
}

/// Counters of one batch call, added into a per-tile total.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TraceStats {
    /// Traceable rays submitted.
    pub rays: u64,
    /// Packets traced as packets.
    pub packets: u64,
    /// Packets whose direction signs differed: traced ray by ray by the 4-lane kernel (the
    /// seed's fallback), octant by octant (masked sub-packets) by the 8- and 16-lane ones.
    pub fallback_packets: u64,
}

impl std::ops::AddAssign for TraceStats {
    fn add_assign(&mut self, o: TraceStats) {
        self.rays += o.rays;
        self.packets += o.packets;
        self.fallback_packets += o.fallback_packets;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batch_traceability_is_each_rays_own() {
        let odd = [
            0.0,
            -2.5,
            1e30,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MAX,
        ];
        let mut b = RayBatch::new(70);
        let mut k = 0usize;
        let mut pick = || {
            k = (k * 7 + 3) % 1009;
            odd[k % odd.len()]
        };
        let mut rays = Vec::new();
        for i in 0..70 {
            // Mostly ordinary rays, each with one component or bound taken from `odd`.
            let mut c = [0.5, 1.0, -1.0, 0.3, -0.2, 0.9, 0.0, 10.0];
            c[i % 8] = pick();
            let r = Ray {
                origin: Vec3::new(c[0], c[1], c[2]),
                dir: Vec3::new(c[3], c[4], c[5]),
                tmin: c[6],
                tmax: c[7],
            };
            b.set(i, &r);
            rays.push(r);
        }
        let mut live = Vec::new();
        b.traceable_into(&mut live);
        assert_eq!(live.len(), b.len());
        for (i, r) in rays.iter().enumerate() {
            assert_eq!(live[i], r.is_traceable(), "slot {i}: {r:?}");
        }
        // Slots never set are untraceable.
        assert!(live[70..].iter().all(|&l| !l));
        assert!(live.iter().any(|&l| l) && live[..70].iter().any(|&l| !l));
    }
}

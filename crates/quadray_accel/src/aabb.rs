//! Axis-aligned bounding boxes.

use glam::Vec3;

/// An axis-aligned box. The empty box has `min = +inf`, `max = -inf`, so that
/// [`Aabb::grow`] of any point gives that point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Default for Aabb {
    fn default() -> Self {
        Self::EMPTY
    }
}

impl Aabb {
    /// The box containing nothing.
    pub const EMPTY: Aabb = Aabb {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };

    /// A box from two corners (not reordered).
    pub fn new(min: Vec3, max: Vec3) -> Self {
        Self { min, max }
    }

    /// Grows the box to contain `p`.
    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// The smallest box holding both.
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.min(o.min),
            max: self.max.max(o.max),
        }
    }

    /// True when the box holds no point.
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    /// Edge lengths (zero for an empty box).
    pub fn extent(&self) -> Vec3 {
        if self.is_empty() {
            Vec3::ZERO
        } else {
            self.max - self.min
        }
    }

    /// Length of the diagonal, the scene size `D` of CONVENTIONS.md. Taken on the extent
    /// scaled by a power of two, so that its square neither overflows for boxes wider than
    /// about 1e19 nor underflows for those narrower than about 1e-19 (the result is the
    /// plain length's, bit for bit, where that did neither).
    pub fn diagonal(&self) -> f32 {
        let e = self.extent();
        match crate::power_of_two_scale(e.abs().max_element()) {
            Some(s) => (e * s).length() / s,
            // Zero, below the smallest normal float, infinite or NaN.
            None => e.length(),
        }
    }

    /// Centre point.
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    /// Surface area (zero for an empty box).
    pub fn surface_area(&self) -> f32 {
        let e = self.extent();
        2.0 * (e.x * e.y + e.y * e.z + e.z * e.x)
    }

    /// [`Aabb::surface_area`] of the box's extent scaled by `unit`, a power of two: the
    /// area times `unit^2`, exact wherever the plain area stays in range. Ratios of areas
    /// (the SAH's) then survive boxes whose squared sizes leave f32, beyond about 1e19 or
    /// under 1e-19.
    pub fn scaled_surface_area(&self, unit: f32) -> f32 {
        let e = self.extent() * unit;
        2.0 * (e.x * e.y + e.y * e.z + e.z * e.x)
    }

    /// True when the boxes share at least one point (touching counts).
    pub fn overlaps(&self, o: &Aabb) -> bool {
        self.min.cmple(o.max).all() && o.min.cmple(self.max).all()
    }

    /// The box transformed by an affine matrix (the box of its eight transformed corners).
    pub fn transformed(&self, m: &glam::Affine3A) -> Aabb {
        if self.is_empty() {
            return *self;
        }
        let mut out = Aabb::EMPTY;
        for i in 0..8 {
            let c = Vec3::new(
                if i & 1 == 0 { self.min.x } else { self.max.x },
                if i & 2 == 0 { self.min.y } else { self.max.y },
                if i & 4 == 0 { self.min.z } else { self.max.z },
            );
            out.grow(m.transform_point3(c));
        }
        out
    }
}

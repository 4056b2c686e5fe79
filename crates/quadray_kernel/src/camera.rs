//! The pinhole camera of CONVENTIONS.md and its primary rays.

use glam::Vec3;

/// Why a camera or image size was refused.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraError {
    /// Width or height is zero, or the image has more than 2^28 pixels.
    BadImageSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The vertical field of view is not in (0, 180) degrees.
    BadFieldOfView(f32),
    /// Eye and target coincide (closer than `f32::MIN_POSITIVE` on every axis), lie
    /// farther apart than f32 holds, or a component is not finite.
    BadViewDirection,
    /// The up vector is zero or parallel to the view direction.
    UpParallelToView,
}

impl std::fmt::Display for CameraError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CameraError::BadImageSize { width, height } => {
                write!(f, "image size {width}x{height} is not drawable")
            }
            CameraError::BadFieldOfView(v) => {
                write!(f, "vertical field of view {v} degrees is not in (0, 180)")
            }
            CameraError::BadViewDirection => write!(f, "eye and target coincide or are not finite"),
            CameraError::UpParallelToView => {
                write!(f, "the up vector is zero or parallel to the view direction")
            }
        }
    }
}
impl std::error::Error for CameraError {}

/// A pinhole camera: `eye` looks at `target`, `up` roughly up, `vfov_deg` the full vertical
/// field of view in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Eye position (world space).
    pub eye: Vec3,
    /// Point looked at.
    pub target: Vec3,
    /// Up hint.
    pub up: Vec3,
    /// Full vertical field of view in degrees, in (0, 180).
    pub vfov_deg: f32,
}

/// A camera prepared for one image size: the basis and scales of CONVENTIONS.md.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrimaryRays {
    eye: Vec3,
    f: Vec3,
    r: Vec3,
    u: Vec3,
    h: f32,
    a: f32,
    width: u32,
    height: u32,
}

impl Camera {
    /// Prepares primary-ray generation for a `width x height` image.
    ///
    /// # Errors
    /// [`CameraError`] for a zero-size image, a field of view outside (0, 180), eye equal to
    /// target, or up parallel to the view.
    pub fn primary_rays(&self, width: u32, height: u32) -> Result<PrimaryRays, CameraError> {
        if width == 0 || height == 0 || (width as u64) * (height as u64) > (1 << 28) {
            return Err(CameraError::BadImageSize { width, height });
        }
        if !(self.vfov_deg > 0.0 && self.vfov_deg < 180.0) {
            return Err(CameraError::BadFieldOfView(self.vfov_deg));
        }
        if !(self.eye.is_finite() && self.target.is_finite() && self.up.is_finite()) {
            return Err(CameraError::BadViewDirection);
        }
        // Both vectors are scaled by a power of two before they are squared, which rounds
        // nothing, so an eye 1e-20 from its target, 1e20 from it, or an up of length 1e30
        // are not taken for a zero view or a parallel up when their squares leave f32.
        let fwd = self.target - self.eye;
        let Some(fwd_scale) = quadray_accel::power_of_two_scale(fwd.abs().max_element()) else {
            return Err(CameraError::BadViewDirection);
        };
        let Some(up_scale) = quadray_accel::power_of_two_scale(self.up.abs().max_element()) else {
            return Err(CameraError::UpParallelToView);
        };
        let f = (fwd * fwd_scale).normalize();
        let up = self.up * up_scale;
        let c = f.cross(up);
        if !(c.length_squared() > 1e-12 * up.length_squared()) || c.length_squared() == 0.0 {
            return Err(CameraError::UpParallelToView);
        }
        let r = c.normalize();
        let u = r.cross(f);
        let h = (self.vfov_deg.to_radians() / 2.0).tan();
        Ok(PrimaryRays {
            eye: self.eye,
            f,
            r,
            u,
            h,
            a: width as f32 / height as f32,
            width,
            height,
        })
    }
}

impl PrimaryRays {
    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Angle one pixel spans at the image centre, radians: the spread of a ray cone through
    /// a pixel (texture level of detail, Akenine-Moller et al. 2019).
    pub fn pixel_spread(&self) -> f32 {
        (2.0 * self.h / self.height as f32).atan()
    }
    /// Half the image plane's height at unit distance: `tan(vfov / 2)`.
    pub(crate) fn half_height(&self) -> f32 {
        self.h
    }
    /// The eye.
    pub fn eye(&self) -> Vec3 {
        self.eye
    }
    /// Unit direction through pixel `(x, y)` (x from the left, y from the top row).
    #[inline]
    pub fn dir(&self, x: u32, y: u32) -> Vec3 {
        self.dir_from(self.screen_x(x), self.screen_y(y))
    }
    /// The screen coordinate `sx` of column `x` (CONVENTIONS.md), for callers that reuse it
    /// along a row; [`PrimaryRays::dir_from`] of it equals [`PrimaryRays::dir`] bit for bit.
    #[inline]
    pub fn screen_x(&self, x: u32) -> f32 {
        (2.0 * (x as f32 + 0.5) / self.width as f32 - 1.0) * self.h * self.a
    }
    /// The screen coordinate `sy` of row `y`.
    #[inline]
    pub fn screen_y(&self, y: u32) -> f32 {
        (1.0 - 2.0 * (y as f32 + 0.5) / self.height as f32) * self.h
    }
    /// Unit direction through screen coordinates `(sx, sy)`.
    #[inline]
    pub fn dir_from(&self, sx: f32, sy: f32) -> Vec3 {
        // Written out (rather than glam's normalize) so batch generators can repeat the
        // exact operation order in plain loops that vectorize.
        let x = (self.f.x + sx * self.r.x) + sy * self.u.x;
        let y = (self.f.y + sx * self.r.y) + sy * self.u.y;
        let z = (self.f.z + sx * self.r.z) + sy * self.u.z;
        let inv = 1.0 / ((x * x + y * y) + z * z).sqrt();
        Vec3::new(x * inv, y * inv, z * inv)
    }
    /// The camera basis `(forward, right, up)` (unit vectors).
    pub fn basis(&self) -> (Vec3, Vec3, Vec3) {
        (self.f, self.r, self.u)
    }
    /// Unit direction through the image point `(px, py)` in pixel units (sub-pixel samples).
    #[inline]
    pub fn dir_at(&self, px: f32, py: f32) -> Vec3 {
        let sx = (2.0 * px / self.width as f32 - 1.0) * self.h * self.a;
        let sy = (1.0 - 2.0 * py / self.height as f32) * self.h;
        (self.f + sx * self.r + sy * self.u).normalize()
    }
    /// The primary ray of pixel `(x, y)`: `t > 0`, unbounded.
    #[inline]
    pub fn ray(&self, x: u32, y: u32) -> crate::Ray {
        crate::Ray::new(self.eye, self.dir(x, y), 0.0, f32::INFINITY)
    }
}

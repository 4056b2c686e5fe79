//! Materials and lights: the plain data glTF scenes carry.

use glam::{Vec3, Vec4};

/// How a material's alpha is used (glTF `alphaMode`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum AlphaMode {
    /// Alpha ignored.
    #[default]
    Opaque,
    /// Texels with alpha below the cutoff are holes; rays pass through them.
    Mask(f32),
    /// Alpha blending; traced as partly transparent coverage of `alpha`.
    Blend,
}

/// A surface material (a subset of glTF's metallic-roughness model with the transmission
/// and IOR extensions).
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// Name from the file, if any.
    pub name: String,
    /// Linear RGBA base colour factor.
    pub base_color: Vec4,
    /// Index into the scene's textures of the base colour texture, if any.
    pub base_color_texture: Option<usize>,
    /// Metalness 0..1: 1 is a mirror tinted by the base colour.
    pub metallic: f32,
    /// Roughness 0..1 (a Whitted tracer treats below 0.5 as shiny).
    pub roughness: f32,
    /// Emitted linear RGB radiance (times the emissive texture, if any).
    pub emissive: Vec3,
    /// Index into the scene's textures of the emissive texture, if any.
    pub emissive_texture: Option<usize>,
    /// Alpha use.
    pub alpha_mode: AlphaMode,
    /// Fraction of light transmitted (KHR_materials_transmission), 0..1.
    pub transmission: f32,
    /// Index of refraction (KHR_materials_ior), 1.5 by default.
    pub ior: f32,
    /// Both faces are front faces.
    pub double_sided: bool,
}

impl Material {
    /// True when the material reads a texture (base colour or emission), so shading needs
    /// the ray cone's footprint.
    pub fn textured(&self) -> bool {
        self.base_color_texture.is_some() || self.emissive_texture.is_some()
    }
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: String::new(),
            base_color: Vec4::ONE,
            base_color_texture: None,
            metallic: 0.0,
            roughness: 1.0,
            emissive: Vec3::ZERO,
            emissive_texture: None,
            alpha_mode: AlphaMode::Opaque,
            transmission: 0.0,
            ior: 1.5,
            double_sided: true,
        }
    }
}

/// The kind and placement of a light, in world space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightKind {
    /// Emits in all directions from a point.
    Point {
        /// Position.
        position: Vec3,
    },
    /// A point light restricted to a cone (glTF spot).
    Spot {
        /// Position.
        position: Vec3,
        /// Unit axis of the cone.
        direction: Vec3,
        /// Angle from the axis of full intensity, radians.
        inner_cone: f32,
        /// Angle from the axis beyond which it is dark, radians.
        outer_cone: f32,
    },
    /// Parallel light from infinitely far away.
    Directional {
        /// Unit direction the light travels.
        direction: Vec3,
    },
}

/// A punctual light with glTF's units: point and spot intensity in candela (W/sr here,
/// linear RGB), directional in lux; falloff is inverse square, windowed by `range`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Kind and placement.
    pub kind: LightKind,
    /// Linear RGB colour.
    pub color: Vec3,
    /// Intensity (see the type docs).
    pub intensity: f32,
    /// Distance beyond which the light has no effect (glTF `range`), if any.
    pub range: Option<f32>,
}

impl Light {
    /// A white point light.
    pub fn point(position: Vec3, intensity: f32) -> Light {
        Light {
            kind: LightKind::Point { position },
            color: Vec3::ONE,
            intensity,
            range: None,
        }
    }

    /// Direction from `p` toward the light (unit), the distance to it (`inf` for
    /// directional) and the incident radiance scale, or `None` when `p` gets nothing.
    pub fn incident(&self, p: Vec3) -> Option<(Vec3, f32, Vec3)> {
        match self.kind {
            LightKind::Directional { direction } => {
                let l = -direction.normalize_or_zero();
                if l == Vec3::ZERO {
                    return None;
                }
                Some((l, f32::INFINITY, self.color * self.intensity))
            }
            LightKind::Point { position } | LightKind::Spot { position, .. } => {
                let v = position - p;
                let d2 = v.length_squared();
                if !(d2 > 0.0) || !d2.is_finite() {
                    return None;
                }
                let d = d2.sqrt();
                let l = v / d;
                let mut atten = 1.0 / d2;
                if let Some(r) = self.range {
                    // glTF's recommended window: (1 - (d/r)^4)^2, clamped.
                    let x = (d / r).powi(4);
                    atten *= (1.0 - x).clamp(0.0, 1.0).powi(2);
                }
                if let LightKind::Spot {
                    direction,
                    inner_cone,
                    outer_cone,
                    ..
                } = self.kind
                {
                    let cos_o = outer_cone.cos();
                    let cos_i = inner_cone.cos();
                    let cd = (-l).dot(direction.normalize_or_zero());
                    let s = ((cd - cos_o) / (cos_i - cos_o).max(1e-4)).clamp(0.0, 1.0);
                    atten *= s * s;
                }
                if atten <= 0.0 {
                    return None;
                }
                Some((l, d, self.color * (self.intensity * atten)))
            }
        }
    }
}

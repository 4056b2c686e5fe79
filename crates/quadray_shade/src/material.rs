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
    /// Index into the scene's textures of the metallic-roughness map (glTF
    /// `metallicRoughnessTexture`: blue is metalness and green roughness, each multiplying
    /// its factor above; read as data like a normal map), if any.
    pub metallic_roughness_texture: Option<usize>,
    /// Emitted linear RGB radiance (times the emissive texture, if any).
    pub emissive: Vec3,
    /// Index into the scene's textures of the emissive texture, if any.
    pub emissive_texture: Option<usize>,
    /// Index into the scene's textures of the tangent-space normal map (glTF
    /// `normalTexture`: RGB holds the normal as `(n + 1) / 2`, read as data, not colour;
    /// the texture's image comes from [`crate::Image::from_unorm8`]), if any.
    pub normal_texture: Option<usize>,
    /// How far the normal map tilts the normal: its X and Y are multiplied by this (glTF
    /// `normalTexture.scale`, 1 by default).
    pub normal_scale: f32,
    /// Index into the scene's textures of the ambient-occlusion map (glTF
    /// `occlusionTexture`: its red channel is the fraction of ambient light that reaches
    /// the surface, read as data like a normal map), if any.
    pub occlusion_texture: Option<usize>,
    /// How much the occlusion map darkens: ambient light is scaled by
    /// `1 + strength (occlusion - 1)` (glTF `occlusionTexture.strength`, 1 by default).
    pub occlusion_strength: f32,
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
    /// True when the material reads a texture (base colour, emission, normals, occlusion
    /// or metallic-roughness), so shading needs the ray cone's footprint.
    pub fn textured(&self) -> bool {
        self.texture_slots().iter().any(Option::is_some)
    }

    /// The texture indices the material names: base colour, emission, normals, occlusion,
    /// metallic-roughness.
    pub fn texture_slots(&self) -> [Option<usize>; 5] {
        [
            self.base_color_texture,
            self.emissive_texture,
            self.normal_texture,
            self.occlusion_texture,
            self.metallic_roughness_texture,
        ]
    }

    /// [`Material::texture_slots`], to edit (to move the indices when the material joins
    /// a larger texture table).
    pub fn texture_slots_mut(&mut self) -> [&mut Option<usize>; 5] {
        [
            &mut self.base_color_texture,
            &mut self.emissive_texture,
            &mut self.normal_texture,
            &mut self.occlusion_texture,
            &mut self.metallic_roughness_texture,
        ]
    }

    /// The fraction of ambient light that reaches a point whose occlusion texel is
    /// `texel`: `1 + strength (texel.r - 1)` (both shading paths take these steps).
    #[inline(always)]
    pub fn ambient_reach(&self, texel: Vec4) -> f32 {
        1.0 + self.occlusion_strength * (texel.x - 1.0)
    }

    /// Metalness and roughness at a point whose metallic-roughness texel is `texel`: the
    /// factors times its blue and green channels (both shading paths take these steps).
    /// The channels are held to 0..1 (NaN to 0), which images decoded from a file always
    /// are, so that a texture can only scale its factors down.
    #[inline(always)]
    pub fn metal_rough_at(&self, texel: Vec4) -> (f32, f32) {
        let unit = |c: f32| if c > 0.0 { c.min(1.0) } else { 0.0 };
        (
            self.metallic * unit(texel.z),
            self.roughness * unit(texel.y),
        )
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
            metallic_roughness_texture: None,
            emissive: Vec3::ZERO,
            emissive_texture: None,
            normal_texture: None,
            normal_scale: 1.0,
            occlusion_texture: None,
            occlusion_strength: 1.0,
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

/// Why a [`Light`] cannot light anything: [`Light::check`]'s answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LightError {
    /// A point or spot light's position has a component that is not finite.
    NonFinitePosition,
    /// A spot or directional light's direction is zero or not finite.
    BadDirection,
    /// A spot light's cone angle is not finite.
    NonFiniteCone,
    /// The colour or the intensity has a component that is not finite.
    NonFiniteRadiance,
    /// The range is zero, negative or NaN (glTF requires it positive).
    BadRange,
}

impl std::fmt::Display for LightError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LightError::NonFinitePosition => "its position is not finite",
            LightError::BadDirection => "its direction is zero or not finite",
            LightError::NonFiniteCone => "its cone angle is not finite",
            LightError::NonFiniteRadiance => "its colour or intensity is not finite",
            LightError::BadRange => "its range is not positive",
        })
    }
}
impl std::error::Error for LightError {}

impl Light {
    /// Checks that the light can light something: shading a light that fails gives no
    /// light at all (or NaN radiance), which the ECS glue reports instead of drawing.
    ///
    /// # Errors
    /// The first [`LightError`] found.
    pub fn check(&self) -> Result<(), LightError> {
        let usable_direction = |d: Vec3| d.is_finite() && d != Vec3::ZERO;
        match self.kind {
            LightKind::Point { position } if !position.is_finite() => {
                return Err(LightError::NonFinitePosition);
            }
            LightKind::Spot {
                position,
                direction,
                inner_cone,
                outer_cone,
            } => {
                if !position.is_finite() {
                    return Err(LightError::NonFinitePosition);
                }
                if !usable_direction(direction) {
                    return Err(LightError::BadDirection);
                }
                if !(inner_cone.is_finite() && outer_cone.is_finite()) {
                    return Err(LightError::NonFiniteCone);
                }
            }
            LightKind::Directional { direction } if !usable_direction(direction) => {
                return Err(LightError::BadDirection);
            }
            _ => {}
        }
        if !(self.color.is_finite() && self.intensity.is_finite()) {
            return Err(LightError::NonFiniteRadiance);
        }
        if self.range.is_some_and(|r| !(r > 0.0)) {
            return Err(LightError::BadRange);
        }
        Ok(())
    }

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_names_what_makes_a_light_unusable() {
        let spot = Light {
            kind: LightKind::Spot {
                position: Vec3::ONE,
                direction: Vec3::NEG_Y,
                inner_cone: 0.2,
                outer_cone: 0.5,
            },
            range: Some(10.0),
            ..Light::point(Vec3::ZERO, 5.0)
        };
        let sun = Light {
            kind: LightKind::Directional {
                direction: Vec3::new(0.0, -1.0, 0.5),
            },
            ..Light::point(Vec3::ZERO, 1.0)
        };
        for ok in [Light::point(Vec3::new(1.0, 2.0, 3.0), 0.0), spot, sun] {
            assert_eq!(ok.check(), Ok(()), "{ok:?}");
        }
        let with_kind = |kind| Light { kind, ..spot };
        let spot_kind = |position, direction, outer_cone| LightKind::Spot {
            position,
            direction,
            inner_cone: 0.2,
            outer_cone,
        };
        let cases = [
            (
                Light::point(Vec3::new(f32::INFINITY, 0.0, 0.0), 1.0),
                LightError::NonFinitePosition,
            ),
            (
                with_kind(spot_kind(Vec3::NAN, Vec3::Y, 0.5)),
                LightError::NonFinitePosition,
            ),
            (
                with_kind(spot_kind(Vec3::ONE, Vec3::ZERO, 0.5)),
                LightError::BadDirection,
            ),
            (
                with_kind(spot_kind(Vec3::ONE, Vec3::Y, f32::NAN)),
                LightError::NonFiniteCone,
            ),
            (
                with_kind(LightKind::Directional {
                    direction: Vec3::new(0.0, f32::NAN, 1.0),
                }),
                LightError::BadDirection,
            ),
            (
                Light::point(Vec3::ZERO, f32::INFINITY),
                LightError::NonFiniteRadiance,
            ),
            (
                Light {
                    color: Vec3::new(1.0, f32::NAN, 1.0),
                    ..spot
                },
                LightError::NonFiniteRadiance,
            ),
            (
                Light {
                    range: Some(0.0),
                    ..spot
                },
                LightError::BadRange,
            ),
            (
                Light {
                    range: Some(f32::NAN),
                    ..spot
                },
                LightError::BadRange,
            ),
        ];
        for (light, want) in cases {
            assert_eq!(light.check(), Err(want), "{light:?}");
        }
    }
}

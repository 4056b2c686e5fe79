//! Whitted shading of traced batches: surface reconstruction from the compact hit, direct
//! light from every light with one shadow ray each (traced as packets, in the primary
//! rays' slot order so they stay coherent), mirror reflection and Fresnel refraction
//! traced as further batches, alpha-mask holes passed through.

use std::sync::Arc;

use glam::{Affine3A, Mat3A, Vec2, Vec3, Vec4};
use quadray_accel::Mesh;
use quadray_kernel::{
    Hit, HitBatch, KernelSelection, Ray, RayBatch, Scene, TraceStats, intersect_batch,
    occluded_batch_first,
};

use crate::{AlphaMode, Light, Material, Texture};

/// Everything shading needs besides the trees: meshes by the scene's mesh index, their
/// materials and textures, lights, and the ambient and background radiance.
#[derive(Clone, Debug, Default)]
pub struct ShadingScene {
    /// Meshes, indexed like the trees of the [`Scene`].
    pub meshes: Vec<Arc<Mesh>>,
    /// Materials; a mesh's material ids index here (out of range uses the default).
    pub materials: Vec<Material>,
    /// Textures that materials name.
    pub textures: Vec<Texture>,
    /// Lights, world space.
    pub lights: Vec<Light>,
    /// Ambient radiance added to every surface, times its albedo.
    pub ambient: Vec3,
    /// Radiance of rays that leave the scene.
    pub background: Vec3,
}

/// Shading settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShadeSettings {
    /// Reflection and refraction bounces after the primary hit (0 = direct light only).
    pub max_depth: u32,
    /// Scene size `D` (bounding-box diagonal): shadow and secondary rays start `1e-4 D`
    /// off the surface, as CONVENTIONS.md sets for shadow rays.
    pub scene_diagonal: f32,
    /// Cast shadow rays.
    pub shadows: bool,
    /// Shade groups of four slots that hit one instance and material in 4-lane SIMD (the
    /// seed's coherent-packet shading); off: every slot one by one.
    pub simd: bool,
    /// Angle a pixel spans, radians ([`quadray_kernel::PrimaryRays::pixel_spread`]): rays
    /// are cones of this spread and textures are read at the mip level of their
    /// footprint. 0 reads every texture at full resolution.
    pub pixel_spread: f32,
}

impl Default for ShadeSettings {
    fn default() -> Self {
        ShadeSettings {
            max_depth: 3,
            scene_diagonal: 1.0,
            shadows: true,
            simd: true,
            pixel_spread: 0.0,
        }
    }
}

/// A hit turned into what shading needs.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    /// World position.
    pub p: Vec3,
    /// Shading normal, unit, facing the incoming ray.
    pub n: Vec3,
    /// Geometric normal, unit, facing the incoming ray.
    pub ng: Vec3,
    /// True when the ray hit the front face (against the geometric normal).
    pub front: bool,
    /// Texture coordinates.
    pub uv: Vec2,
    /// Material id.
    pub material: u32,
    /// Base colour times texture (linear RGBA).
    pub albedo: Vec4,
    /// Emitted radiance: the material's emissive factor times its emissive texture.
    pub emissive: Vec3,
}

static DEFAULT_MATERIAL: std::sync::LazyLock<Material> =
    std::sync::LazyLock::new(Material::default);

impl ShadingScene {
    /// The material of id `m` (the default material when out of range).
    pub fn material(&self, m: u32) -> &Material {
        self.materials.get(m as usize).unwrap_or(&DEFAULT_MATERIAL)
    }

    /// True when some material is alpha-masked, so shadow rays must look through holes.
    pub fn has_cutouts(&self) -> bool {
        self.materials
            .iter()
            .any(|m| matches!(m.alpha_mode, AlphaMode::Mask(_)))
    }

    /// Whether `ray` meets an opaque surface, stepping through alpha-mask holes (closest
    /// hits, at most 64 holes).
    pub fn blocked_through_cutouts(&self, scene: &Scene, ray: &Ray, eps: f32) -> bool {
        let mut r = *ray;
        for _ in 0..64 {
            let hit = scene.intersect(&r);
            if !hit.is_hit() {
                return false;
            }
            let Some(s) = self.surface(scene, &r, &hit) else {
                return true;
            };
            match self.material(s.material).alpha_mode {
                AlphaMode::Mask(cut) if s.albedo.w < cut => {
                    r.tmin = hit.t + eps;
                    if r.tmin >= r.tmax {
                        return false;
                    }
                }
                _ => return true,
            }
        }
        true
    }

    /// Rebuilds the surface at a hit of `ray`; `None` for a miss or a hit the scene
    /// does not describe (a mesh index past `meshes`). Textures are read at full
    /// resolution.
    pub fn surface(&self, scene: &Scene, ray: &Ray, hit: &Hit) -> Option<SurfacePoint> {
        self.surface_cone(scene, ray, hit, 0.0)
    }

    /// [`ShadingScene::surface`] for a ray cone of width `cone` at the hit (world units):
    /// textures are read at the mip level of the cone's footprint.
    pub fn surface_cone(
        &self,
        scene: &Scene,
        ray: &Ray,
        hit: &Hit,
        cone: f32,
    ) -> Option<SurfacePoint> {
        if !hit.is_hit() || hit.inst as usize >= scene.instance_count() {
            return None;
        }
        let mesh = self.meshes.get(scene.instance_mesh(hit.inst as usize))?;
        let tri = *mesh.indices.get(hit.prim as usize)?;
        let w: Affine3A = scene.instance_transform(hit.inst as usize);
        let normal_from_object: Mat3A = w.matrix3.inverse().transpose();
        let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
        let (u, v) = (hit.u, hit.v);
        let wa = 1.0 - u - v;
        let p = ray.at(hit.t);
        let ng_obj = (b - a).cross(c - a);
        let mut ng = (normal_from_object * ng_obj).normalize_or_zero();
        if ng == Vec3::ZERO {
            ng = -ray.dir.normalize_or_zero();
        }
        let mut n = ng;
        if let Some(ns) = &mesh.normals {
            let [na, nb, nc] = tri.map(|i| ns[i as usize]);
            let interp = na * wa + nb * u + nc * v;
            let interp = (normal_from_object * interp).normalize_or_zero();
            if interp != Vec3::ZERO && interp.is_finite() {
                n = interp;
            }
        }
        let uv = match &mesh.uvs {
            Some(uvs) => {
                let [ta, tb, tc] = tri.map(|i| uvs[i as usize]);
                ta * wa + tb * u + tc * v
            }
            None => Vec2::ZERO,
        };
        let material = mesh.material_of(hit.prim as usize);
        let mat = self.material(material);
        let footprint = if mat.textured() {
            uv_footprint(mesh, tri, &w.matrix3, ray.dir, cone)
        } else {
            0.0
        };
        let mut albedo = mat.base_color;
        if let Some(t) = mat.base_color_texture.and_then(|i| self.textures.get(i)) {
            albedo *= t.sample_footprint(uv, footprint);
        }
        let mut emissive = mat.emissive;
        if emissive != Vec3::ZERO {
            if let Some(t) = mat.emissive_texture.and_then(|i| self.textures.get(i)) {
                emissive *= t.sample_footprint(uv, footprint).truncate();
            }
        }
        // Face both normals toward the viewer; remember which side was hit.
        let front = ng.dot(ray.dir) < 0.0;
        if !front {
            ng = -ng;
        }
        if n.dot(ng) < 0.0 {
            n = -n;
        }
        Some(SurfacePoint {
            p,
            n,
            ng,
            front,
            uv,
            material,
            albedo,
            emissive,
        })
    }
}

/// The area of a ray cone's footprint in texture space (UV units squared) on triangle
/// `tri` of `mesh` placed by `m`, for a cone of width `cone` along `dir` (ray cones,
/// Akenine-Moller et al. 2019: the cone's width over the cosine of incidence, scaled by
/// the triangle's texture-to-world area ratio); 0 without UVs or a cone. Computed lane by
/// lane by the SIMD path too, so both read the same level.
pub(crate) fn uv_footprint(mesh: &Mesh, tri: [u32; 3], m: &Mat3A, dir: Vec3, cone: f32) -> f32 {
    let Some(uvs) = &mesh.uvs else {
        return 0.0;
    };
    if !(cone > 0.0) {
        return 0.0;
    }
    let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
    let cross = (*m * (b - a)).cross(*m * (c - a));
    let [ta, tb, tc] = tri.map(|i| uvs[i as usize]);
    let uv2 = (tb - ta).perp_dot(tc - ta).abs();
    // (uv area / world area) * (cone / cos)^2 with cos = |cross . dir| / (|cross| |dir|).
    let cd = cross.dot(dir);
    let x = uv2 * cross.length() * cone * cone * dir.length_squared() / (cd * cd);
    if x.is_finite() { x } else { 0.0 }
}

/// Refraction of unit direction `dir` at a surface with unit normal `n` facing against
/// `dir`, from index `n1` into `n2` (Snell's law), with Schlick's Fresnel reflectance
/// (taken on the denser side). `None` for total internal reflection.
pub fn refract(dir: Vec3, n: Vec3, n1: f32, n2: f32) -> Option<(Vec3, f32)> {
    let cos_i = (-dir).dot(n).clamp(0.0, 1.0);
    let eta = n1 / n2;
    let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
    if k < 0.0 {
        return None;
    }
    let cos_t = k.sqrt();
    let r0 = ((n1 - n2) / (n1 + n2)).powi(2);
    let c = if n1 > n2 { cos_t } else { cos_i };
    let f = r0 + (1.0 - r0) * (1.0 - c).powi(5);
    let t = (eta * dir + (eta * cos_i - cos_t) * n).normalize_or_zero();
    Some((t, f))
}

/// Reusable buffers of one worker.
#[derive(Default)]
pub struct ShadeScratch {
    hits: HitBatch,
    shadow: RayBatch,
    occluded: Vec<bool>,
    lit: Vec<(u32, Vec3)>,
}

/// Statistics of one shading call.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ShadeStats {
    /// Counters of every trace: primary, shadow and secondary.
    pub trace: TraceStats,
    /// Shadow rays cast.
    pub shadow_rays: u64,
    /// Secondary rays cast (reflection, refraction, mask pass-through).
    pub secondary_rays: u64,
    /// Slots whose surface was rebuilt four at a time in SIMD.
    pub simd_slots: u64,
}

struct Level<'a> {
    /// The first level borrows the caller's rays; later levels own theirs.
    rays: std::borrow::Cow<'a, RayBatch>,
    /// Throughput of each slot (zero: inactive).
    weight: Vec<Vec3>,
    /// Length of each slot's path before this level's ray (the ray cone's width grows
    /// with it); empty for the primary level.
    dist: Vec<f32>,
    depth: u32,
    /// Surfaces passed through (alpha holes, blending), bounded by `MAX_PASSES`.
    passes: u32,
}

impl Level<'_> {
    /// A level whose buffers are allocated only when a first ray is written to it (most
    /// tiles spawn no secondary rays at all).
    fn lazy(depth: u32, passes: u32) -> Level<'static> {
        Level {
            rays: std::borrow::Cow::Owned(RayBatch::default()),
            weight: Vec::new(),
            dist: Vec::new(),
            depth,
            passes,
        }
    }
    fn ensure(&mut self, n: usize) {
        if self.weight.is_empty() {
            self.rays.to_mut().resize(n);
            self.weight = vec![Vec3::ZERO; n];
            self.dist = vec![0.0; n];
        }
    }
    fn add_weight(&mut self, n: usize, i: usize, w: Vec3) {
        self.ensure(n);
        self.weight[i] += w;
    }
    fn weight_at(&self, i: usize) -> Vec3 {
        self.weight.get(i).copied().unwrap_or(Vec3::ZERO)
    }
    /// Sets slot `i`'s ray, which starts `dist` along the slot's path.
    fn set_ray(&mut self, n: usize, i: usize, r: &Ray, dist: f32) {
        self.ensure(n);
        self.rays.to_mut().set(i, r);
        self.dist[i] = dist;
    }
    fn dist_at(&self, i: usize) -> f32 {
        self.dist.get(i).copied().unwrap_or(0.0)
    }
}

/// Most transparent layers a ray passes through before it stops.
const MAX_PASSES: u32 = 16;

/// Traces `rays` (primary rays, in packet order) and adds their shaded radiance into
/// `out` (one entry per slot). `hits_out`, when given, receives the first hits (for depth
/// images and picking).
pub fn shade_batch(
    sel: KernelSelection,
    scene: &Scene,
    shading: &ShadingScene,
    settings: &ShadeSettings,
    rays: &RayBatch,
    out: &mut [Vec3],
    mut hits_out: Option<&mut HitBatch>,
    scratch: &mut ShadeScratch,
) -> ShadeStats {
    let mut stats = ShadeStats::default();
    let eps = 1e-4 * settings.scene_diagonal.max(1e-6);
    let n = rays.len();
    if out.len() < n {
        // `out` must cover every slot of the batch (lengths are multiples of 16).
        debug_assert!(
            false,
            "shade_batch: out has {} slots for {} rays",
            out.len(),
            n
        );
        return stats;
    }
    let mut pending = vec![Level {
        rays: std::borrow::Cow::Borrowed(rays),
        weight: vec![Vec3::ONE; n],
        dist: Vec::new(),
        depth: 0,
        passes: 0,
    }];
    let mut first = true;
    while let Some(level) = pending.pop() {
        stats.trace += intersect_batch(sel, scene, &level.rays, &mut scratch.hits);
        if first {
            if let Some(h) = hits_out.as_deref_mut() {
                *h = scratch.hits.clone();
            }
            first = false;
        }
        if scratch.hits.prim[..n].iter().all(|&p| p == u32::MAX) {
            // Nothing hit (sky around a single object): background only, no surfaces.
            for i in 0..n {
                if level.weight[i] != Vec3::ZERO && level.rays.get(i).is_traceable() {
                    out[i] += level.weight[i] * shading.background;
                }
            }
            continue;
        }
        let mut reflect = Level::lazy(level.depth + 1, level.passes);
        let mut refracted = Level::lazy(level.depth + 1, level.passes);
        let mut pass = Level::lazy(level.depth, level.passes + 1);
        let mut surf: Vec<Option<SurfacePoint>> = vec![None; n];
        let mut diffuse_w = vec![Vec3::ZERO; n];
        // Coherent groups of four: surfaces rebuilt in SIMD.
        let pre = &mut surf;
        if settings.simd {
            for base in (0..n).step_by(4) {
                if (0..4).all(|k| level.weight[base + k] != Vec3::ZERO) {
                    let cones = std::array::from_fn(|k| {
                        settings.pixel_spread * (level.dist_at(base + k) + scratch.hits.t[base + k])
                    });
                    if crate::simd4::surfaces4(
                        shading,
                        scene,
                        &level.rays,
                        &scratch.hits,
                        base,
                        cones,
                        pre,
                    )
                    .is_some()
                    {
                        stats.simd_slots += 4;
                    }
                }
            }
        }
        for i in 0..n {
            let w = level.weight[i];
            if w == Vec3::ZERO {
                continue;
            }
            let ray = level.rays.get(i);
            if !ray.is_traceable() {
                continue;
            }
            if scratch.hits.prim[i] == u32::MAX {
                // A miss: the background, without building a surface (most of a frame
                // around a single object).
                out[i] += w * shading.background;
                continue;
            }
            let hit = scratch.hits.get(i);
            let path = level.dist_at(i) + hit.t;
            // Surfaces stay in `surf` (rebuilt here unless the SIMD pass did) and are read in
            // place: copying them out and back was a tenth of this loop.
            if surf[i].is_none() {
                surf[i] = shading.surface_cone(scene, &ray, &hit, settings.pixel_spread * path);
            }
            let Some(s) = &surf[i] else {
                out[i] += w * shading.background;
                continue;
            };
            let mat = shading.material(s.material);
            let dir = ray.dir.normalize_or_zero();
            // Coverage: masked holes and blended transparency continue the ray.
            let coverage = match mat.alpha_mode {
                AlphaMode::Opaque => 1.0,
                AlphaMode::Mask(cut) => {
                    if s.albedo.w < cut {
                        0.0
                    } else {
                        1.0
                    }
                }
                AlphaMode::Blend => s.albedo.w.clamp(0.0, 1.0),
            };
            if coverage < 1.0 && level.passes < MAX_PASSES {
                pass.set_ray(n, i, &Ray::new(s.p, dir, eps, f32::INFINITY), path);
                pass.add_weight(n, i, w * (1.0 - coverage));
                stats.secondary_rays += 1;
            }
            if coverage <= 0.0 {
                continue;
            }
            let w = w * coverage;
            let albedo = s.albedo.truncate();
            out[i] += w * (s.emissive + albedo * shading.ambient);
            // Whitted has no glossy lobe: only smooth metal (roughness below 0.5) mirrors;
            // rough metal is shaded as diffuse with its base colour.
            let metallic = if mat.roughness < 0.5 {
                mat.metallic.clamp(0.0, 1.0)
            } else {
                0.0
            };
            let transmission = mat.transmission.clamp(0.0, 1.0) * (1.0 - metallic);
            diffuse_w[i] = w * albedo * ((1.0 - metallic) * (1.0 - transmission));
            if level.depth < settings.max_depth {
                let refl_dir = dir - 2.0 * dir.dot(s.n) * s.n;
                if metallic > 0.0 {
                    reflect.add_weight(n, i, w * albedo * metallic);
                }
                if transmission > 0.0 {
                    let (n1, n2) = if s.front {
                        (1.0, mat.ior.max(1.0))
                    } else {
                        (mat.ior.max(1.0), 1.0)
                    };
                    match refract(dir, s.n, n1, n2) {
                        None => {
                            // Total internal reflection.
                            reflect.add_weight(n, i, w * transmission);
                        }
                        Some((t_dir, f)) => {
                            reflect.add_weight(n, i, w * transmission * f);
                            refracted.set_ray(
                                n,
                                i,
                                &Ray::new(s.p, t_dir, eps, f32::INFINITY),
                                path,
                            );
                            refracted.add_weight(n, i, w * albedo * transmission * (1.0 - f));
                            stats.secondary_rays += 1;
                        }
                    }
                }
                if reflect.weight_at(i) != Vec3::ZERO {
                    reflect.set_ray(n, i, &Ray::new(s.p, refl_dir, eps, f32::INFINITY), path);
                    stats.secondary_rays += 1;
                }
            }
        }
        // Direct light: one shadow ray per light and lit slot. Lanes are compacted (only
        // lit slots, in slot order) so shadow packets are full and stay coherent.
        for light in &shading.lights {
            scratch.lit.clear();
            if scratch.shadow.len() < n {
                scratch.shadow.resize(n);
            }
            let mut group: [Option<(Vec3, f32, Vec3)>; 4] = [None; 4];
            let mut group_of = usize::MAX;
            for i in 0..n {
                let Some(s) = &surf[i] else { continue };
                if diffuse_w[i] == Vec3::ZERO {
                    continue;
                }
                // Four lanes at once where a whole group is lit diffusely.
                if settings.simd
                    && i % 4 == 0
                    && i + 4 <= n
                    && (0..4).all(|k| surf[i + k].is_some() && diffuse_w[i + k] != Vec3::ZERO)
                {
                    let ps =
                        std::array::from_fn(|k| surf[i + k].as_ref().map_or(Vec3::ZERO, |s| s.p));
                    group = crate::simd4::incident4(light, ps);
                    group_of = i;
                }
                let inc = if group_of != usize::MAX && i / 4 == group_of / 4 {
                    group[i % 4]
                } else {
                    light.incident(s.p)
                };
                let Some((l, dist, radiance)) = inc else {
                    continue;
                };
                let cos = s.n.dot(l);
                if cos <= 0.0 || s.ng.dot(l) <= 0.0 {
                    continue;
                }
                let contrib = diffuse_w[i] * radiance * (cos * std::f32::consts::FRAC_1_PI);
                let tmax = if dist.is_finite() {
                    dist * (1.0 - 1e-4)
                } else {
                    1e3 * settings.scene_diagonal.max(1.0)
                };
                let k = scratch.lit.len();
                scratch.shadow.set(k, &Ray::new(s.p, l, eps, tmax));
                scratch.lit.push((i as u32, contrib));
            }
            let cast = scratch.lit.len();
            if cast == 0 {
                continue;
            }
            if settings.shadows {
                let padded =
                    (cast.div_ceil(RayBatch::ALIGN) * RayBatch::ALIGN).min(scratch.shadow.len());
                for k in cast..padded {
                    scratch.shadow.clear_slot(k);
                }
                let st = occluded_batch_first(
                    sel,
                    scene,
                    &scratch.shadow,
                    padded,
                    &mut scratch.occluded,
                );
                stats.shadow_rays += st.rays;
                stats.trace += st;
                let masks = shading.has_cutouts();
                for (k, &(i, c)) in scratch.lit.iter().enumerate() {
                    // A blocked ray may only have met alpha-mask holes: walk it (rare path).
                    let blocked = scratch.occluded[k]
                        && (!masks
                            || shading.blocked_through_cutouts(scene, &scratch.shadow.get(k), eps));
                    if !blocked {
                        out[i as usize] += c;
                    }
                }
            } else {
                for &(i, c) in &scratch.lit {
                    out[i as usize] += c;
                }
            }
        }
        for next in [reflect, refracted, pass] {
            if next.weight.iter().any(|w| *w != Vec3::ZERO) {
                pending.push(next);
            }
        }
    }
    stats
}

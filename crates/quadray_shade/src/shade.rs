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
    /// On x86_64 CPUs with AVX2, shade in the copy of the shading code compiled for AVX2
    /// (the same operations in VEX encoding, bit-identical results); off: the baseline
    /// SSE2 build (A/B timing). Ignored on other CPUs and when the portable path is forced
    /// ([`quadray_kernel::scalar_forced`]).
    pub vex: bool,
}

impl Default for ShadeSettings {
    fn default() -> Self {
        ShadeSettings {
            max_depth: 3,
            scene_diagonal: 1.0,
            shadows: true,
            simd: true,
            pixel_spread: 0.0,
            vex: true,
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
    /// The fraction of the ambient light that reaches the point: 1, or what the
    /// material's occlusion map says ([`Material::ambient_reach`]).
    pub occlusion: f32,
    /// Metalness here: the material's factor, or what its metallic-roughness map makes of
    /// it ([`Material::metal_rough_at`]).
    pub metallic: f32,
    /// Roughness here, likewise.
    pub roughness: f32,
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
        let normal_from_object: Mat3A = scene.instance_normal_matrix(hit.inst as usize);
        let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
        let (u, v) = (hit.u, hit.v);
        let wa = 1.0 - u - v;
        let p = ray.at(hit.t);
        let s = edge_scale(b - a, c - a);
        let ng_obj = ((b - a) * s).cross((c - a) * s);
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
        if let Some(t) = mat.normal_texture.and_then(|i| self.textures.get(i)) {
            let texel = t.sample_footprint(uv, footprint);
            n = mapped_normal(
                mesh,
                tri,
                [wa, u, v],
                n,
                &w.matrix3,
                texel,
                mat.normal_scale,
            );
        }
        let occlusion = match mat.occlusion_texture.and_then(|i| self.textures.get(i)) {
            Some(t) => mat.ambient_reach(t.sample_footprint(uv, footprint)),
            None => 1.0,
        };
        let (metallic, roughness) = match mat
            .metallic_roughness_texture
            .and_then(|i| self.textures.get(i))
        {
            Some(t) => mat.metal_rough_at(t.sample_footprint(uv, footprint)),
            None => (mat.metallic, mat.roughness),
        };
        let mut albedo = mat.base_color;
        if let Some(t) = mat.base_color_texture.and_then(|i| self.textures.get(i)) {
            albedo *= t.sample_footprint(uv, footprint);
        }
        if let Some(cs) = &mesh.colors {
            albedo *= vertex_lerp4(cs, tri, wa, u, v);
        }
        let mut emissive = mat.emissive;
        if emissive != Vec3::ZERO
            && let Some(t) = mat.emissive_texture.and_then(|i| self.textures.get(i))
        {
            emissive *= t.sample_footprint(uv, footprint).truncate();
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
            occlusion,
            metallic,
            roughness,
        })
    }
}

/// The power of two that scales a triangle's edges `e1`, `e2` to a largest component near
/// one (1 for edges with none), for the products of edges: unscaled, the squared length
/// of a cross product (a fourth power of the size) left f32's range on triangles under
/// about 1e-10 or over 1e9 units, and a power of two changes no rounding where it did not.
#[inline(always)]
pub(crate) fn edge_scale(e1: Vec3, e2: Vec3) -> f32 {
    quadray_accel::power_of_two_scale(e1.abs().max(e2.abs()).max_element()).unwrap_or(1.0)
}

/// A per-vertex attribute (colours, tangents) at barycentrics `(wa, u, v)` of triangle
/// `tri`, as `(a wa + b u) + c v` (the four-lane surfaces take the same steps).
#[inline(always)]
pub(crate) fn vertex_lerp4(values: &[Vec4], tri: [u32; 3], wa: f32, u: f32, v: f32) -> Vec4 {
    let [a, b, c] = tri.map(|i| values[i as usize]);
    a * wa + b * u + c * v
}

/// The shading normal `n` (world space, unit, as interpolated) tilted by the normal-map
/// `texel` read at barycentrics `bary` = `(wa, u, v)` of triangle `tri` of `mesh`, placed
/// by `world` (glTF's tangent space: `n' = normalize(x T + y B + z n)` with `(x, y, z) =
/// (2 texel - 1) * (scale, scale, 1)` and `B = w (n x T)`). The tangent is the vertices'
/// where the mesh has them (the glTF loader makes them with [`Mesh::generate_tangents`]
/// for a normal-mapped mesh without TANGENT), else the triangle's own from its UVs. `n`
/// as it is where no tangent frame exists (no UVs, a degenerate mapping, a tangent along
/// `n`). `simd4::mapped_normal4` takes the same steps on four lanes.
#[inline(always)]
pub(crate) fn mapped_normal(
    mesh: &Mesh,
    tri: [u32; 3],
    bary: [f32; 3],
    n: Vec3,
    world: &Mat3A,
    texel: Vec4,
    scale: f32,
) -> Vec3 {
    let [wa, u, v] = bary;
    let vertex = mesh
        .tangents
        .as_ref()
        .map(|ts| vertex_lerp4(ts, tri, wa, u, v));
    let (t, sign) = match vertex {
        Some(t) if t.truncate() != Vec3::ZERO && t.is_finite() => {
            // A mirroring placement flips the handedness: the bitangent is taken from the
            // normal, which the normal matrix keeps pointing out of the surface.
            let mirrored = world.determinant() < 0.0;
            let w = if (t.w < 0.0) != mirrored { -1.0 } else { 1.0 };
            (*world * t.truncate(), w)
        }
        _ => {
            let Some(uvs) = &mesh.uvs else {
                return n;
            };
            let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
            let [ta, tb, tc] = tri.map(|i| uvs[i as usize]);
            // dP/du, and dP/dv (toward the image's bottom: glTF's v runs down), from the
            // edges at their `edge_scale` (only directions and a sign are used).
            let s = edge_scale(b - a, c - a);
            let (du, dv, r) =
                quadray_accel::uv_gradients((b - a) * s, (c - a) * s, tb - ta, tc - ta);
            let (du, dv) = (*world * du / r, *world * dv / r);
            (du, quadray_accel::tangent_handedness(n, du, dv))
        }
    };
    let t = (t - n * n.dot(t)).normalize_or_zero();
    if t == Vec3::ZERO || !t.is_finite() {
        return n;
    }
    let bt = n.cross(t) * sign;
    let x = (texel.x * 2.0 - 1.0) * scale;
    let y = (texel.y * 2.0 - 1.0) * scale;
    let z = texel.z * 2.0 - 1.0;
    let tilted = ((t * x + bt * y) + n * z).normalize_or_zero();
    if tilted == Vec3::ZERO || !tilted.is_finite() {
        n
    } else {
        tilted
    }
}

/// The area of a ray cone's footprint in texture space (UV units squared) on triangle
/// `tri` of `mesh` placed by `m`, for a cone of width `cone` along `dir` (ray cones,
/// Akenine-Moller et al. 2019: the cone's width over the cosine of incidence, scaled by
/// the triangle's texture-to-world area ratio); 0 without UVs or a cone. Written out
/// component by component in the operation order of the four-lane twin in `simd4.rs`, so
/// that both read the same mip level.
pub(crate) fn uv_footprint(mesh: &Mesh, tri: [u32; 3], m: &Mat3A, dir: Vec3, cone: f32) -> f32 {
    let Some(uvs) = &mesh.uvs else {
        return 0.0;
    };
    if !(cone > 0.0) {
        return 0.0;
    }
    let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
    let [ta, tb, tc] = tri.map(|i| uvs[i as usize]);
    // Edges and cone scaled alike, which leaves the footprint as it was.
    let s = edge_scale(b - a, c - a);
    let cone = cone * s;
    let world = |e: Vec3| {
        Vec3::new(
            (m.x_axis.x * e.x + m.y_axis.x * e.y) + m.z_axis.x * e.z,
            (m.x_axis.y * e.x + m.y_axis.y * e.y) + m.z_axis.y * e.z,
            (m.x_axis.z * e.x + m.y_axis.z * e.y) + m.z_axis.z * e.z,
        )
    };
    let (e1, e2) = (world((b - a) * s), world((c - a) * s));
    let cross = Vec3::new(
        e1.y * e2.z - e1.z * e2.y,
        e1.z * e2.x - e1.x * e2.z,
        e1.x * e2.y - e1.y * e2.x,
    );
    footprint_of(
        cross,
        ((tb.x - ta.x) * (tc.y - ta.y) - (tb.y - ta.y) * (tc.x - ta.x)).abs(),
        dir,
        cone,
    )
}

/// (uv area / world area) * (cone / cos)^2 with cos = |cross . dir| / (|cross| |dir|),
/// from the world-space edge cross product and twice the UV area; 0 when not finite.
fn footprint_of(cross: Vec3, uv2: f32, dir: Vec3, cone: f32) -> f32 {
    let len = ((cross.x * cross.x + cross.y * cross.y) + cross.z * cross.z).sqrt();
    let cd = (cross.x * dir.x + cross.y * dir.y) + cross.z * dir.z;
    let dl2 = (dir.x * dir.x + dir.y * dir.y) + dir.z * dir.z;
    let x = uv2 * len * cone * cone * dl2 / (cd * cd);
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
    slots: LitSlots,
    shadow: RayBatch,
    occluded: Vec<bool>,
    cast: Vec<(u32, Vec3)>,
    /// Slots of the level being shaded that carry weight and a traceable ray.
    live: Vec<bool>,
    /// Weight one for every slot: the first level's, never written.
    ones: Vec<Vec3>,
}

/// What the light pass reads of each slot of a level, structure-of-arrays so that it runs
/// four slots a step: the point, both normals (facing the viewer) and the weight of
/// diffuse light. A slot of zero weight is not lit, and its other entries are stale.
#[derive(Default)]
pub(crate) struct LitSlots {
    pub(crate) p: [Vec<f32>; 3],
    pub(crate) n: [Vec<f32>; 3],
    pub(crate) ng: [Vec<f32>; 3],
    pub(crate) diffuse: [Vec<f32>; 3],
}

impl LitSlots {
    fn reset(&mut self, n: usize) {
        for v in self.p.iter_mut().chain(&mut self.n).chain(&mut self.ng) {
            v.resize(n, 0.0);
        }
        for v in &mut self.diffuse {
            v.clear();
            v.resize(n, 0.0);
        }
    }
    fn set(&mut self, i: usize, s: &SurfacePoint, diffuse: Vec3) {
        for k in 0..3 {
            self.p[k][i] = s.p[k];
            self.n[k][i] = s.n[k];
            self.ng[k][i] = s.ng[k];
            self.diffuse[k][i] = diffuse[k];
        }
    }
    fn diffuse(&self, i: usize) -> Vec3 {
        Vec3::new(self.diffuse[0][i], self.diffuse[1][i], self.diffuse[2][i])
    }
    fn get(v: &[Vec<f32>; 3], i: usize) -> Vec3 {
        Vec3::new(v[0][i], v[1][i], v[2][i])
    }
}

/// What shading one level writes besides radiance: the light pass's inputs and the rays
/// of the next levels.
struct LevelSink<'a> {
    slots: &'a mut LitSlots,
    reflect: Level<'static>,
    refracted: Level<'static>,
    pass: Level<'static>,
    secondary_rays: u64,
    /// Secondary rays the batch may still cast ([`SECONDARY_PER_PRIMARY`]).
    budget: &'a mut u64,
}

impl LevelSink<'_> {
    /// True when one more secondary ray fits the batch's budget, which it then takes and
    /// counts.
    fn afford(&mut self) -> bool {
        if *self.budget == 0 {
            return false;
        }
        *self.budget -= 1;
        self.secondary_rays += 1;
        true
    }
}

/// Secondary rays (reflection, refraction, passes through transparency) a batch may cast
/// per primary slot, on average: glass facing glass splits every ray in two at each
/// bounce, so a deep `max_depth` would otherwise cast 2^depth rays a pixel. The default
/// depth of 3 casts at most 14 a pixel, and the shared scenes 0.04 a pixel on average.
pub const SECONDARY_PER_PRIMARY: u64 = 32;

/// The mirror and transmission weights Whitted shading gives a point of metalness
/// `metallic` and roughness `roughness` (see [`SurfacePoint`]) and a material transmitting
/// `transmission`. It has no glossy lobe: only smooth metal (roughness below 0.5) mirrors;
/// rough metal is shaded as diffuse with its base colour.
fn whitted_lobes(metallic: f32, roughness: f32, transmission: f32) -> (f32, f32) {
    let metallic = if roughness < 0.5 {
        metallic.clamp(0.0, 1.0)
    } else {
        0.0
    };
    (metallic, transmission.clamp(0.0, 1.0) * (1.0 - metallic))
}

/// True when a material needs nothing but its surface, emission and diffuse light at every
/// point: opaque, no transmission, and no mirror. With a metallic-roughness map that takes
/// a finite metalness factor of at most 0, which no texel (0..1) can raise above 0.
pub(crate) fn plain(mat: &Material) -> bool {
    let no_mirror = match mat.metallic_roughness_texture {
        None => whitted_lobes(mat.metallic, mat.roughness, mat.transmission) == (0.0, 0.0),
        Some(_) => {
            (-f32::MAX..=0.0).contains(&mat.metallic)
                && whitted_lobes(0.0, 1.0, mat.transmission) == (0.0, 0.0)
        }
    };
    mat.alpha_mode == AlphaMode::Opaque && no_mirror
}

/// Shades slot `i` of `level` at surface `s` one by one: emission and ambient into `out`,
/// the diffuse weight into the light pass's slots, and the reflected, refracted and
/// passed-through rays into the next levels. `path` is the slot's path length to `s`.
#[allow(clippy::too_many_arguments)]
fn shade_point(
    shading: &ShadingScene,
    settings: &ShadeSettings,
    eps: f32,
    level: &Level,
    i: usize,
    ray: &Ray,
    s: &SurfacePoint,
    path: f32,
    out: &mut Vec3,
    sink: &mut LevelSink,
) {
    let slot = level.out_slot(i);
    let w = level.weight[i];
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
    if coverage < 1.0 && level.passes < MAX_PASSES && sink.afford() {
        sink.pass.push(
            slot,
            &Ray::new(s.p, dir, eps, f32::INFINITY),
            path,
            w * (1.0 - coverage),
        );
    }
    if coverage <= 0.0 {
        return;
    }
    let w = w * coverage;
    let albedo = s.albedo.truncate();
    *out += w * (s.emissive + albedo * (shading.ambient * s.occlusion));
    let (metallic, transmission) = whitted_lobes(s.metallic, s.roughness, mat.transmission);
    sink.slots
        .set(i, s, w * albedo * diffuse_share(metallic, transmission));
    if level.depth >= settings.max_depth {
        return;
    }
    // The mirror weight gathers the metal lobe and the glass's reflected share.
    let mut reflect = metal_reflection(w, albedo, metallic);
    if transmission > 0.0 {
        let (n1, n2) = if s.front {
            (1.0, mat.ior.max(1.0))
        } else {
            (mat.ior.max(1.0), 1.0)
        };
        match refract(dir, s.n, n1, n2) {
            None => {
                // Total internal reflection.
                reflect += w * transmission;
            }
            Some((t_dir, f)) => {
                reflect += w * transmission * f;
                // Over budget, the refracted share is dropped; the reflected one is still
                // cast below, if it fits.
                if sink.afford() {
                    sink.refracted.push(
                        slot,
                        &Ray::new(s.p, t_dir, eps, f32::INFINITY),
                        path,
                        w * albedo * transmission * (1.0 - f),
                    );
                }
            }
        }
    }
    push_reflection(eps, slot, dir, s, path, reflect, sink);
}

/// The share of a point's light left to its diffuse lobe by its metal and transmission
/// lobes (the fast path and [`shade_point`] take the same steps).
#[inline(always)]
fn diffuse_share(metallic: f32, transmission: f32) -> f32 {
    (1.0 - metallic) * (1.0 - transmission)
}

/// The mirror weight of a point's metal lobe: `w * albedo * metallic`.
#[inline(always)]
fn metal_reflection(w: Vec3, albedo: Vec3, metallic: f32) -> Vec3 {
    let mut reflect = Vec3::ZERO;
    if metallic > 0.0 {
        reflect += w * albedo * metallic;
    }
    reflect
}

/// Casts the mirror ray of output slot `slot` at `s`, arriving along unit `dir`, with
/// weight `reflect` (none for a zero weight, or over the batch's budget).
#[inline(always)]
fn push_reflection(
    eps: f32,
    slot: u32,
    dir: Vec3,
    s: &SurfacePoint,
    path: f32,
    reflect: Vec3,
    sink: &mut LevelSink,
) {
    if reflect != Vec3::ZERO && sink.afford() {
        let refl_dir = dir - 2.0 * dir.dot(s.n) * s.n;
        sink.reflect.push(
            slot,
            &Ray::new(s.p, refl_dir, eps, f32::INFINITY),
            path,
            reflect,
        );
    }
}

/// The metal lobes of a group of four that every lane hit with one opaque material `mat`
/// (not [`plain`]), when that is all the group needs beyond its diffuse light: no lane
/// transmits, and every lane's metal lobe is a number of 0 to 1. Such groups are shaded
/// four lanes at once, with their mirror rays cast lane by lane.
#[inline(always)]
fn metal_lanes(mat: &Material, s4: &crate::simd4::Surface4) -> Option<[f32; 4]> {
    if mat.alpha_mode != AlphaMode::Opaque {
        return None;
    }
    let mut lobes = [0.0f32; 4];
    for (k, lobe) in lobes.iter_mut().enumerate() {
        let (metallic, roughness) = s4.metal_rough(k);
        let (m, t) = whitted_lobes(metallic, roughness, mat.transmission);
        if t != 0.0 || !(0.0..=1.0).contains(&m) {
            return None;
        }
        *lobe = m;
    }
    Some(lobes)
}

/// The light pass one slot at a time (the reference for [`crate::simd4::light_pass4`]).
fn light_pass(
    light: &Light,
    slots: &LitSlots,
    n: usize,
    eps: f32,
    far: f32,
    shadow: &mut RayBatch,
    cast: &mut Vec<(u32, Vec3)>,
) {
    for i in 0..n {
        let dw = slots.diffuse(i);
        if dw == Vec3::ZERO {
            continue;
        }
        let p = LitSlots::get(&slots.p, i);
        let Some((l, dist, radiance)) = light.incident(p) else {
            continue;
        };
        let cos = LitSlots::get(&slots.n, i).dot(l);
        if cos <= 0.0 || LitSlots::get(&slots.ng, i).dot(l) <= 0.0 {
            continue;
        }
        let tmax = if dist.is_finite() {
            dist * (1.0 - 1e-4)
        } else {
            far
        };
        shadow.set(cast.len(), &Ray::new(p, l, eps, tmax));
        cast.push((
            i as u32,
            dw * radiance * (cos * std::f32::consts::FRAC_1_PI),
        ));
    }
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
    /// Slots shaded at all, over every level: those with weight and a traceable ray (a
    /// primary slot per sample of each pixel traced, a slot per secondary ray).
    pub shaded_slots: u64,
    /// Time inside the ray kernels (primary, shadow and secondary traces), nanoseconds of
    /// the calling thread: the rest of the call is shading.
    pub trace_ns: u64,
}

/// One level of a batch's ray tree: the primary rays, or the reflected, refracted or
/// passed-through rays the level before spawned.
///
/// Later levels are compact: they hold only the slots that spawned a ray, in slot order,
/// each with the output slot it adds to. Laid out over the whole tile instead, a level of
/// a few mirror pixels was traced, tested and shaded over every slot, and its groups of
/// four were broken up by the empty slots between neighbouring rays.
struct Level<'a> {
    /// The first level borrows the caller's rays; later levels own theirs.
    rays: std::borrow::Cow<'a, RayBatch>,
    /// Throughput of each entry (zero: inactive). The first level borrows a run of ones
    /// kept in the scratch, so tiles do not fill one each.
    weight: std::borrow::Cow<'a, [Vec3]>,
    /// Length of each entry's path before this level's ray (the ray cone's width grows
    /// with it); empty for the primary level.
    dist: Vec<f32>,
    /// The output slot of each entry; empty for the primary level, whose entry `i` is
    /// slot `i`.
    slot: Vec<u32>,
    /// Rays pushed so far, laid into `rays` by [`Level::seal`].
    pushed: Vec<Ray>,
    depth: u32,
    /// Surfaces passed through (alpha holes, blending), bounded by `MAX_PASSES`.
    passes: u32,
}

impl Level<'_> {
    /// An empty level, filled by [`Level::push`] (most tiles spawn no secondary rays at
    /// all, and then nothing is allocated).
    fn lazy(depth: u32, passes: u32) -> Level<'static> {
        Level {
            rays: std::borrow::Cow::Owned(RayBatch::default()),
            weight: std::borrow::Cow::Owned(Vec::new()),
            dist: Vec::new(),
            slot: Vec::new(),
            pushed: Vec::new(),
            depth,
            passes,
        }
    }
    /// Appends a ray for output slot `slot`, starting `dist` along its path, of weight `w`
    /// (none when `w` is zero).
    fn push(&mut self, slot: u32, r: &Ray, dist: f32, w: Vec3) {
        if w == Vec3::ZERO {
            // Black glass, say: nothing to carry.
            return;
        }
        self.pushed.push(*r);
        self.dist.push(dist);
        self.slot.push(slot);
        self.weight.to_mut().push(w);
    }
    /// Lays the pushed rays into the batch, padded with cleared slots of zero weight to
    /// whole packets; `false` when nothing was pushed.
    fn seal(&mut self) -> bool {
        let n = self.pushed.len();
        if n == 0 {
            return false;
        }
        let rays = self.rays.to_mut();
        rays.resize(n);
        for (i, r) in self.pushed.iter().enumerate() {
            rays.set(i, r);
        }
        let len = rays.len();
        self.weight.to_mut().resize(len, Vec3::ZERO);
        self.dist.resize(len, 0.0);
        // Padding entries have no weight, so nothing reads their slot.
        self.slot.resize(len, 0);
        true
    }
    /// The output slot entry `i` adds to.
    fn out_slot(&self, i: usize) -> u32 {
        self.slot.get(i).copied().unwrap_or(i as u32)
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
#[allow(clippy::too_many_arguments)]
pub fn shade_batch(
    sel: KernelSelection,
    scene: &Scene,
    shading: &ShadingScene,
    settings: &ShadeSettings,
    rays: &RayBatch,
    out: &mut [Vec3],
    hits_out: Option<&mut HitBatch>,
    scratch: &mut ShadeScratch,
) -> ShadeStats {
    #[cfg(target_arch = "x86_64")]
    if settings.vex && vex_shading() {
        // SAFETY: `vex_shading` found AVX2 on this CPU.
        return unsafe {
            shade_batch_vex(sel, scene, shading, settings, rays, out, hits_out, scratch)
        };
    }
    shade_batch_body(sel, scene, shading, settings, rays, out, hits_out, scratch)
}

/// True when shading runs in its VEX-encoded copy: on CPUs with AVX2, unless the portable
/// path is forced ([`quadray_kernel::scalar_forced`]).
#[cfg(target_arch = "x86_64")]
fn vex_shading() -> bool {
    quadray_kernel::cpu_features().avx2 && !quadray_kernel::scalar_forced()
}

/// [`shade_batch_body`] compiled for AVX2: the same SSE operations (glam's and ours) in
/// VEX's three-operand form, which spares the register copies of SSE's two-operand form.
/// No operation changes, so the results are bit-identical; FMA is not enabled, so no
/// multiply and add are fused.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn shade_batch_vex(
    sel: KernelSelection,
    scene: &Scene,
    shading: &ShadingScene,
    settings: &ShadeSettings,
    rays: &RayBatch,
    out: &mut [Vec3],
    hits_out: Option<&mut HitBatch>,
    scratch: &mut ShadeScratch,
) -> ShadeStats {
    shade_batch_body(sel, scene, shading, settings, rays, out, hits_out, scratch)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn shade_batch_body(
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
    let eps = 1e-4 * settings.scene_diagonal.max(f32::MIN_POSITIVE);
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
    let mut ones = std::mem::take(&mut scratch.ones);
    if ones.len() < n {
        ones = vec![Vec3::ONE; n];
    }
    let mut pending = vec![Level {
        rays: std::borrow::Cow::Borrowed(rays),
        weight: std::borrow::Cow::Borrowed(&ones[..n]),
        dist: Vec::new(),
        slot: Vec::new(),
        pushed: Vec::new(),
        depth: 0,
        passes: 0,
    }];
    let mut first = true;
    let mut budget = 0;
    // Once per batch, not per level and light: it walks every material.
    let cutouts = shading.has_cutouts();
    while let Some(level) = pending.pop() {
        // The primary level spans the batch; a later one holds just its rays.
        let n = level.rays.len();
        let traced = std::time::Instant::now();
        stats.trace += intersect_batch(sel, scene, &level.rays, &mut scratch.hits);
        stats.trace_ns += traced.elapsed().as_nanos() as u64;
        if first {
            if let Some(h) = hits_out.as_deref_mut() {
                *h = scratch.hits.clone();
            }
            first = false;
        }
        level.rays.traceable_into(&mut scratch.live);
        if let std::borrow::Cow::Owned(weight) = &level.weight {
            // A later level's padding has no weight; the primary level's weights are all
            // one, so its slots need no test.
            for (l, w) in scratch.live.iter_mut().zip(weight) {
                *l &= *w != Vec3::ZERO;
            }
        }
        let live = &scratch.live;
        let live_count = live.iter().filter(|&&l| l).count() as u64;
        stats.shaded_slots += live_count;
        if let std::borrow::Cow::Borrowed(_) = &level.weight {
            // The primary level: the budget counts its traceable rays, not its padding.
            budget = SECONDARY_PER_PRIMARY * live_count;
        }
        if scratch.hits.prim[..n].iter().all(|&p| p == u32::MAX) {
            // Nothing hit (sky around a single object): background only, no surfaces.
            for i in 0..n {
                if live[i] {
                    out[level.out_slot(i) as usize] += level.weight[i] * shading.background;
                }
            }
            continue;
        }
        let mut sink = LevelSink {
            slots: &mut scratch.slots,
            reflect: Level::lazy(level.depth + 1, level.passes),
            refracted: Level::lazy(level.depth + 1, level.passes),
            pass: Level::lazy(level.depth, level.passes + 1),
            secondary_rays: 0,
            budget: &mut budget,
        };
        sink.slots.reset(n);
        let hits = &scratch.hits;
        for base in (0..n).step_by(4) {
            // Coherent groups of four: surfaces rebuilt in SIMD, plain materials shaded in
            // place without a per-slot surface.
            // One borrow of the level's weights per group: indexing the `Cow` tests which
            // it is at every read.
            let weights: &[Vec3; 4] = level.weight[base..base + 4].try_into().unwrap();
            if settings.simd && weights.iter().all(|w| *w != Vec3::ZERO) {
                let cones = std::array::from_fn(|k| {
                    settings.pixel_spread * (level.dist_at(base + k) + hits.t[base + k])
                });
                if let Some(s4) =
                    crate::simd4::surfaces4(shading, scene, &level.rays, hits, base, cones)
                {
                    stats.simd_slots += u64::from(s4.hit.count_ones());
                    match s4.one_material().map(|m| shading.material(m)) {
                        Some(mat) if plain(mat) => {
                            let lit = s4.plain_light(weights, shading.ambient, sink.slots, base);
                            for (k, c) in lit.into_iter().enumerate() {
                                out[level.out_slot(base + k) as usize] += c;
                            }
                        }
                        Some(mat) if let Some(lobes) = metal_lanes(mat, &s4) => {
                            // Smooth metal: the diffuse and ambient light four lanes at
                            // once, then each mirroring lane's ray, in slot order as the
                            // lanes one by one would cast them.
                            let share = lobes.map(|m| diffuse_share(m, 0.0));
                            let lit =
                                s4.metal_light(weights, share, shading.ambient, sink.slots, base);
                            for (k, c) in lit.into_iter().enumerate() {
                                out[level.out_slot(base + k) as usize] += c;
                            }
                            if level.depth < settings.max_depth {
                                // A lane without a metal lobe casts nothing.
                                for (k, &m) in lobes.iter().enumerate().filter(|(_, m)| **m > 0.0) {
                                    let i = base + k;
                                    let s = s4.point(k);
                                    let reflect =
                                        metal_reflection(weights[k], s.albedo.truncate(), m);
                                    let dir = level.rays.get(i).dir.normalize_or_zero();
                                    let path = level.dist_at(i) + hits.t[i];
                                    push_reflection(
                                        eps,
                                        level.out_slot(i),
                                        dir,
                                        &s,
                                        path,
                                        reflect,
                                        &mut sink,
                                    );
                                }
                            }
                        }
                        _ => {
                            // Mixed materials, a lane that missed, or a material with more
                            // than diffuse light: lane by lane from the SIMD surfaces.
                            for (k, w) in weights.iter().enumerate() {
                                let i = base + k;
                                if s4.hit & (1 << k) == 0 {
                                    if live[i] {
                                        out[level.out_slot(i) as usize] += *w * shading.background;
                                    }
                                    continue;
                                }
                                let path = level.dist_at(i) + hits.t[i];
                                let ray = level.rays.get(i);
                                let s = s4.point(k);
                                shade_point(
                                    shading,
                                    settings,
                                    eps,
                                    &level,
                                    i,
                                    &ray,
                                    &s,
                                    path,
                                    &mut out[level.out_slot(i) as usize],
                                    &mut sink,
                                );
                            }
                        }
                    }
                    continue;
                }
            }
            // `i` indexes the level's rays, hits, weights and slots alike.
            #[allow(clippy::needless_range_loop)]
            for i in base..base + 4 {
                if !live[i] {
                    continue;
                }
                let w = level.weight[i];
                let o = level.out_slot(i) as usize;
                if hits.prim[i] == u32::MAX {
                    // A miss: the background, without building a surface (most of a
                    // frame around a single object).
                    out[o] += w * shading.background;
                    continue;
                }
                let ray = level.rays.get(i);
                let hit = hits.get(i);
                let path = level.dist_at(i) + hit.t;
                match shading.surface_cone(scene, &ray, &hit, settings.pixel_spread * path) {
                    Some(s) => shade_point(
                        shading,
                        settings,
                        eps,
                        &level,
                        i,
                        &ray,
                        &s,
                        path,
                        &mut out[o],
                        &mut sink,
                    ),
                    None => out[o] += w * shading.background,
                }
            }
        }
        stats.secondary_rays += sink.secondary_rays;
        let LevelSink {
            reflect,
            refracted,
            pass,
            ..
        } = sink;
        // Direct light: one shadow ray per light and lit slot. Lanes are compacted (only
        // lit slots, in slot order) so shadow packets are full and stay coherent.
        let far = 1e3 * settings.scene_diagonal.max(1.0);
        for light in &shading.lights {
            scratch.cast.clear();
            if scratch.shadow.len() < n {
                scratch.shadow.resize(n);
            }
            if settings.simd {
                crate::simd4::light_pass4(
                    light,
                    &scratch.slots,
                    n,
                    eps,
                    far,
                    &mut scratch.shadow,
                    &mut scratch.cast,
                );
            } else {
                light_pass(
                    light,
                    &scratch.slots,
                    n,
                    eps,
                    far,
                    &mut scratch.shadow,
                    &mut scratch.cast,
                );
            }
            let cast = scratch.cast.len();
            if cast == 0 {
                continue;
            }
            if settings.shadows {
                let padded =
                    (cast.div_ceil(RayBatch::ALIGN) * RayBatch::ALIGN).min(scratch.shadow.len());
                for k in cast..padded {
                    scratch.shadow.clear_slot(k);
                }
                let traced = std::time::Instant::now();
                let st = occluded_batch_first(
                    sel,
                    scene,
                    &scratch.shadow,
                    padded,
                    &mut scratch.occluded,
                );
                stats.trace_ns += traced.elapsed().as_nanos() as u64;
                stats.shadow_rays += st.rays;
                stats.trace += st;
                for (k, &(i, c)) in scratch.cast.iter().enumerate() {
                    // A blocked ray may only have met alpha-mask holes: walk it (rare path).
                    let blocked = scratch.occluded[k]
                        && (!cutouts
                            || shading.blocked_through_cutouts(scene, &scratch.shadow.get(k), eps));
                    if !blocked {
                        out[level.out_slot(i as usize) as usize] += c;
                    }
                }
            } else {
                for &(i, c) in &scratch.cast {
                    out[level.out_slot(i as usize) as usize] += c;
                }
            }
        }
        for mut next in [reflect, refracted, pass] {
            if next.seal() {
                pending.push(next);
            }
        }
    }
    drop(pending);
    scratch.ones = ones;
    stats
}

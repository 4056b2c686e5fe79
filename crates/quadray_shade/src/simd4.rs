//! Four pixels shaded at once, as the seed does for coherent packets: when those of four
//! neighbouring slots that hit something all hit one instance, their surfaces
//! (interpolated normals, UVs, the bilinear texture fetch, once per distinct material) are
//! rebuilt in 4-lane vectors (`glam::Vec4`, SSE or NEON), and direct light is evaluated
//! four lanes at a time. Anything else goes one by one through [`ShadingScene::surface`]
//! and [`Light::incident`]. Both give the same image within 1/255 per channel (tested).

use glam::{BVec4A, Vec2, Vec3, Vec4};
use quadray_kernel::{HitBatch, RayBatch, Scene};

use crate::shade::LitSlots;
use crate::texture::wrap_index;
use crate::{Filter, Light, LightKind, ShadingScene, SurfacePoint, Texture};

/// Three 4-lane vectors: x, y and z of four points or directions.
#[derive(Clone, Copy)]
struct V3x4 {
    x: Vec4,
    y: Vec4,
    z: Vec4,
}

impl V3x4 {
    #[inline(always)]
    fn gather(v: [Vec3; 4]) -> V3x4 {
        V3x4 {
            x: Vec4::new(v[0].x, v[1].x, v[2].x, v[3].x),
            y: Vec4::new(v[0].y, v[1].y, v[2].y, v[3].y),
            z: Vec4::new(v[0].z, v[1].z, v[2].z, v[3].z),
        }
    }
    #[inline(always)]
    fn splat(v: Vec3) -> V3x4 {
        V3x4 {
            x: Vec4::splat(v.x),
            y: Vec4::splat(v.y),
            z: Vec4::splat(v.z),
        }
    }
    /// Corner `k` of each lane's triangle, read from `values`; with `one_tri` (the four
    /// lanes hit one triangle) read once and broadcast, which gives the same lanes.
    #[inline(always)]
    fn corners(values: &[Vec3], tris: &[[u32; 3]; 4], k: usize, one_tri: bool) -> V3x4 {
        if one_tri {
            V3x4::splat(values[tris[0][k] as usize])
        } else {
            // Indexed in place: a closure here stayed an out-of-line call per corner.
            V3x4::gather([
                values[tris[0][k] as usize],
                values[tris[1][k] as usize],
                values[tris[2][k] as usize],
                values[tris[3][k] as usize],
            ])
        }
    }
    #[inline(always)]
    fn lane(&self, i: usize) -> Vec3 {
        // Arrays, not `Vec4` indexing: glam's `Index` is a `match` that compiles to a jump
        // table, and a lane index that varies mispredicts it.
        Vec3::new(
            self.x.to_array()[i],
            self.y.to_array()[i],
            self.z.to_array()[i],
        )
    }
    #[inline(always)]
    fn arrays(&self) -> [[f32; 4]; 3] {
        [self.x.to_array(), self.y.to_array(), self.z.to_array()]
    }
    #[inline(always)]
    fn dot(&self, o: &V3x4) -> Vec4 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    fn scaled(&self, s: Vec4) -> V3x4 {
        V3x4 {
            x: self.x * s,
            y: self.y * s,
            z: self.z * s,
        }
    }
    #[inline(always)]
    fn lerp3(a: &V3x4, b: &V3x4, c: &V3x4, wa: Vec4, u: Vec4, v: Vec4) -> V3x4 {
        V3x4 {
            x: a.x * wa + b.x * u + c.x * v,
            y: a.y * wa + b.y * u + c.y * v,
            z: a.z * wa + b.z * u + c.z * v,
        }
    }
    #[inline(always)]
    fn normalized(&self) -> (V3x4, Vec4) {
        let len2 = self.dot(self);
        let ok = len2.cmpgt(Vec4::ZERO);
        let inv = Vec4::select(ok, Vec4::ONE / len2.sqrt(), Vec4::ZERO);
        (
            V3x4 {
                x: self.x * inv,
                y: self.y * inv,
                z: self.z * inv,
            },
            len2,
        )
    }
    #[inline(always)]
    fn select(m: BVec4A, a: &V3x4, b: &V3x4) -> V3x4 {
        V3x4 {
            x: Vec4::select(m, a.x, b.x),
            y: Vec4::select(m, a.y, b.y),
            z: Vec4::select(m, a.z, b.z),
        }
    }
    #[inline(always)]
    fn neg(&self) -> V3x4 {
        V3x4 {
            x: -self.x,
            y: -self.y,
            z: -self.z,
        }
    }
}

/// Bilinear (or nearest) fetch of four UVs at once, each lane at its mip level: weights
/// and texel coordinates in vectors, the sixteen texels gathered. With `rgb_only`, a lane
/// whose texels lie in a black block ([`crate::Image::black_at`]) is zero without a fetch:
/// its RGB is what the blend of four black texels gives, its alpha is not read.
#[inline(always)]
fn sample4(t: &Texture, u: Vec4, v: Vec4, level: [u32; 4], rgb_only: bool) -> [Vec4; 4] {
    // Most groups read one level: looked up once.
    let imgs = if level[1] == level[0] && level[2] == level[0] && level[3] == level[0] {
        [t.image.level(level[0]); 4]
    } else {
        level.map(|l| t.image.level(l))
    };
    let w = Vec4::from_array(imgs.map(|i| i.width() as f32));
    let h = Vec4::from_array(imgs.map(|i| i.height() as f32));
    // As `Texture::sample_level`: the transform first, in the same steps per lane.
    let (u, v) = match &t.uv_transform {
        Some(m) => {
            let [r0, r1] = m.rows;
            (
                (Vec4::splat(r0[0]) * u + Vec4::splat(r0[1]) * v) + Vec4::splat(r0[2]),
                (Vec4::splat(r1[0]) * u + Vec4::splat(r1[1]) * v) + Vec4::splat(r1[2]),
            )
        }
        None => (u, v),
    };
    // A non-finite UV, or one past f32's range once scaled (the one-by-one path scales in
    // f64), reads as 0 would: its weight would be `inf - inf` or NaN.
    let fin = |x: Vec4| Vec4::select(x.is_finite_mask(), x, Vec4::ZERO);
    let x = fin(u * w);
    let y = fin(v * h);
    let mut out = [Vec4::ZERO; 4];
    match t.sampler.filter {
        Filter::Nearest => {
            let (xf, yf) = (x.floor().to_array(), y.floor().to_array());
            for i in 0..4 {
                let img = imgs[i];
                let ix = wrap_index(xf[i] as i64, img.width(), t.sampler.wrap_u);
                let iy = wrap_index(yf[i] as i64, img.height(), t.sampler.wrap_v);
                if rgb_only && ix + 1 < img.width() && iy + 1 < img.height() && img.black_at(ix, iy)
                {
                    continue;
                }
                out[i] = img.texel(ix, iy);
            }
        }
        Filter::Linear => {
            let (fx, fy) = (x - Vec4::splat(0.5), y - Vec4::splat(0.5));
            let (x0, y0) = (fx.floor(), fy.floor());
            let (tx, ty) = ((fx - x0).to_array(), (fy - y0).to_array());
            // Lanes whose four texels lie inside their image, where every wrap mode reads
            // the texels themselves (also those of the block of `black_at`). Tested on the
            // floats: `x0` is integral (or infinite, and then outside as its `i64` would be).
            let one = Vec4::ONE;
            let interior = (x0.cmpge(Vec4::ZERO)
                & x0.cmplt(w - one)
                & y0.cmpge(Vec4::ZERO)
                & y0.cmplt(h - one))
            .bitmask();
            // Lanes read from arrays (see `V3x4::lane`).
            let (x0, y0) = (x0.to_array(), y0.to_array());
            // Each lane's four texels blend as RGBA vectors: the same per-channel arithmetic
            // as a channel-major blend, without transposing sixteen texels.
            for i in 0..4 {
                let img = imgs[i];
                let (xa, xb, ya, yb) = if interior & (1 << i) != 0 {
                    // SAFETY: an interior lane's `x0` and `y0` are integral and inside
                    // `0..width - 1` and `0..height - 1`, so they convert exactly. (The
                    // saturating `as` took seven instructions per lane.)
                    let (xa, ya) = unsafe {
                        (
                            x0[i].to_int_unchecked::<u32>(),
                            y0[i].to_int_unchecked::<u32>(),
                        )
                    };
                    if rgb_only && img.black_at(xa, ya) {
                        continue;
                    }
                    (xa, xa + 1, ya, ya + 1)
                } else {
                    let (iw, ih) = (img.width(), img.height());
                    let (xi, yi) = (x0[i] as i64, y0[i] as i64);
                    (
                        wrap_index(xi, iw, t.sampler.wrap_u),
                        wrap_index(xi.saturating_add(1), iw, t.sampler.wrap_u),
                        wrap_index(yi, ih, t.sampler.wrap_v),
                        wrap_index(yi.saturating_add(1), ih, t.sampler.wrap_v),
                    )
                };
                let [c0, c1, c2, c3] = img.texel_quad(xa, xb, ya, yb);
                let (sx, sy) = (Vec4::splat(tx[i]), Vec4::splat(ty[i]));
                let top = c0 + (c1 - c0) * sx;
                let bottom = c2 + (c3 - c2) * sx;
                out[i] = top + (bottom - top) * sy;
            }
        }
    }
    out
}

/// The mip level of each lane's footprint, written out: `[f32; 4]::map` here stayed an
/// out-of-line call per group.
#[inline(always)]
fn levels_for(tex: &Texture, footprint: &[f32; 4]) -> [u32; 4] {
    [
        tex.level_for(footprint[0]),
        tex.level_for(footprint[1]),
        tex.level_for(footprint[2]),
        tex.level_for(footprint[3]),
    ]
}

/// [`crate::shade::uv_footprint`] of four lanes, from the object-space edges `e1`, `e2`,
/// twice the UV areas and the ray directions, in the same operation order.
#[inline(always)]
fn footprint4(
    m: &glam::Mat3A,
    e1: &V3x4,
    e2: &V3x4,
    uv2: Vec4,
    dir: &V3x4,
    cone: Vec4,
) -> [f32; 4] {
    let world = |e: &V3x4| V3x4 {
        x: (e.x * m.x_axis.x + e.y * m.y_axis.x) + e.z * m.z_axis.x,
        y: (e.x * m.x_axis.y + e.y * m.y_axis.y) + e.z * m.z_axis.y,
        z: (e.x * m.x_axis.z + e.y * m.y_axis.z) + e.z * m.z_axis.z,
    };
    let (w1, w2) = (world(e1), world(e2));
    let cross = V3x4 {
        x: w1.y * w2.z - w1.z * w2.y,
        y: w1.z * w2.x - w1.x * w2.z,
        z: w1.x * w2.y - w1.y * w2.x,
    };
    let len = ((cross.x * cross.x + cross.y * cross.y) + cross.z * cross.z).sqrt();
    let cd = (cross.x * dir.x + cross.y * dir.y) + cross.z * dir.z;
    let dl2 = (dir.x * dir.x + dir.y * dir.y) + dir.z * dir.z;
    let x = uv2 * len * cone * cone * dl2 / (cd * cd);
    let ok = x.is_finite_mask() & cone.cmpgt(Vec4::ZERO);
    Vec4::select(ok, x, Vec4::ZERO).to_array()
}

/// [`crate::shade::edge_scale`] of each lane's edges, by the same rule in lanes: the power
/// of two is read off the largest component's exponent bits (`2^-e` has the biased
/// exponent `254 - E`), which costs a few instructions a group where four scalar calls
/// cost 70 a pixel.
#[inline(always)]
fn edge_scale4(e1: &V3x4, e2: &V3x4) -> Vec4 {
    let big =
        e1.x.abs()
            .max(e1.y.abs())
            .max(e1.z.abs())
            .max(e2.x.abs())
            .max(e2.y.abs())
            .max(e2.z.abs());
    let ok = big.cmpge(Vec4::splat(f32::MIN_POSITIVE)) & big.is_finite_mask();
    // Biased exponents 1..=253, as `power_of_two_scale` clamps them.
    let top = f32::from_bits((253 << 23) | 0x7f_ffff);
    let clamped = big.clamp(Vec4::splat(f32::MIN_POSITIVE), Vec4::splat(top));
    let scale = Vec4::from_array(
        clamped
            .to_array()
            .map(|x| f32::from_bits(0x7f00_0000 - (x.to_bits() & 0x7f80_0000))),
    );
    Vec4::select(ok, scale, Vec4::ONE)
}

/// Four surfaces rebuilt together: lanes of points and normals, per-lane texture results.
pub(crate) struct Surface4 {
    p: V3x4,
    n: V3x4,
    ng: V3x4,
    /// Bit `i`: lane `i` hit a front face.
    front: u32,
    tu: Vec4,
    tv: Vec4,
    /// Bit `i`: lane `i` hit. A lane that missed was rebuilt on a hit lane's triangle,
    /// and its entries mean nothing.
    pub(crate) hit: u32,
    /// Each lane's material id.
    pub(crate) materials: [u32; 4],
    pub(crate) albedo: [Vec4; 4],
    pub(crate) emissive: [Vec3; 4],
    /// Each lane's [`SurfacePoint::occlusion`].
    occlusion: [f32; 4],
    /// Each lane's [`SurfacePoint::metallic`] and [`SurfacePoint::roughness`].
    metallic: [f32; 4],
    roughness: [f32; 4],
}

impl Surface4 {
    /// Lane `i` as a [`SurfacePoint`], for the one-by-one shading of materials the fast
    /// path does not cover.
    #[inline(always)]
    pub(crate) fn point(&self, i: usize) -> SurfacePoint {
        SurfacePoint {
            p: self.p.lane(i),
            n: self.n.lane(i),
            ng: self.ng.lane(i),
            front: self.front & (1 << i) != 0,
            uv: Vec2::new(self.tu.to_array()[i], self.tv.to_array()[i]),
            material: self.materials[i],
            albedo: self.albedo[i],
            emissive: self.emissive[i],
            occlusion: self.occlusion[i],
            metallic: self.metallic[i],
            roughness: self.roughness[i],
        }
    }

    /// The material of all four lanes when every lane hit and they share one.
    #[inline(always)]
    pub(crate) fn one_material(&self) -> Option<u32> {
        let m = self.materials[0];
        (self.hit == 0b1111 && self.materials.iter().all(|&k| k == m)).then_some(m)
    }

    /// A plain material's light at the four lanes (every lane hit, one material, see
    /// [`crate::shade::plain`]): stores their points, normals and diffuse weights
    /// `w * albedo` at `base..base + 4` of `slots` for the light pass, and returns their
    /// emission and ambient light `w * (emissive + albedo * (ambient * occlusion))`,
    /// channel by channel in the one-by-one path's operations. Four lanes per vector: slot
    /// by slot, with a bounds check per store, this took 45 instructions a slot.
    #[inline(always)]
    pub(crate) fn plain_light(
        &self,
        weights: &[Vec3; 4],
        ambient: Vec3,
        slots: &mut LitSlots,
        base: usize,
    ) -> [Vec3; 4] {
        self.lit_lanes(weights, None, ambient, slots, base)
    }

    /// [`Self::plain_light`] for lanes that also mirror: each lane's diffuse weight is
    /// `w * albedo * share[k]`, its share of the light left after the metal lobe (the
    /// caller casts the mirror rays).
    #[inline(always)]
    pub(crate) fn metal_light(
        &self,
        weights: &[Vec3; 4],
        share: [f32; 4],
        ambient: Vec3,
        slots: &mut LitSlots,
        base: usize,
    ) -> [Vec3; 4] {
        self.lit_lanes(weights, Some(Vec4::from_array(share)), ambient, slots, base)
    }

    #[inline(always)]
    fn lit_lanes(
        &self,
        weights: &[Vec3; 4],
        share: Option<Vec4>,
        ambient: Vec3,
        slots: &mut LitSlots,
        base: usize,
    ) -> [Vec3; 4] {
        self.store_geometry(slots, base);
        let w = V3x4::gather(*weights);
        let a = V3x4::gather(self.albedo.map(|c| c.truncate()));
        let e = V3x4::gather(self.emissive);
        let mut diffuse = V3x4 {
            x: w.x * a.x,
            y: w.y * a.y,
            z: w.z * a.z,
        };
        if let Some(k) = share {
            diffuse = diffuse.scaled(k);
        }
        store_lanes(&diffuse, &mut slots.diffuse, base);
        let occ = Vec4::from_array(self.occlusion);
        let lit = V3x4 {
            x: w.x * (e.x + a.x * (Vec4::splat(ambient.x) * occ)),
            y: w.y * (e.y + a.y * (Vec4::splat(ambient.y) * occ)),
            z: w.z * (e.z + a.z * (Vec4::splat(ambient.z) * occ)),
        };
        [lit.lane(0), lit.lane(1), lit.lane(2), lit.lane(3)]
    }

    /// Lane `i`'s metalness and roughness.
    #[inline(always)]
    pub(crate) fn metal_rough(&self, i: usize) -> (f32, f32) {
        (self.metallic[i], self.roughness[i])
    }

    /// Stores the points and normals of the four lanes at `base..base + 4` of `slots`.
    #[inline(always)]
    pub(crate) fn store_geometry(&self, slots: &mut LitSlots, base: usize) {
        store_lanes(&self.p, &mut slots.p, base);
        store_lanes(&self.n, &mut slots.n, base);
        store_lanes(&self.ng, &mut slots.ng, base);
    }
}

/// The surfaces of slots `base..base + 4` rebuilt together, or `None` when no lane hit,
/// or the lanes that hit do not share one instance (the caller then goes one by one).
/// Lanes may differ in material: each gets its own albedo and emission, read from each
/// distinct material's textures in turn.
#[inline(always)]
pub(crate) fn surfaces4(
    shading: &ShadingScene,
    scene: &Scene,
    rays: &RayBatch,
    hits: &HitBatch,
    base: usize,
    cones: [f32; 4],
) -> Option<Surface4> {
    let hit = (0..4).fold(0u32, |b, k| {
        b | (((hits.prim[base + k] != u32::MAX) as u32) << k)
    });
    if hit == 0 {
        return None;
    }
    let first = base + hit.trailing_zeros() as usize;
    let inst = hits.inst[first];
    if (0..4).any(|k| hit & (1 << k) != 0 && hits.inst[base + k] != inst)
        || inst as usize >= scene.instance_count()
    {
        return None;
    }
    let mesh = shading.meshes.get(scene.instance_mesh(inst as usize))?;
    // A lane that missed takes the first hit lane's triangle, so that it reads valid
    // vertices; its results are never used.
    let prims: [u32; 4] = if hit == 0b1111 {
        [
            hits.prim[base],
            hits.prim[base + 1],
            hits.prim[base + 2],
            hits.prim[base + 3],
        ]
    } else {
        std::array::from_fn(|k| hits.prim[if hit & (1 << k) != 0 { base + k } else { first }])
    };
    // Half the groups of the shared scenes' frames hit a single triangle: its indices,
    // material and corners are then read once.
    let one_tri = prims[1] == prims[0] && prims[2] == prims[0] && prims[3] == prims[0];
    let mut tris = [*mesh.indices.get(prims[0] as usize)?; 4];
    let mut materials = [mesh.material_of(prims[0] as usize); 4];
    if !one_tri {
        for k in 1..4 {
            tris[k] = *mesh.indices.get(prims[k] as usize)?;
            materials[k] = mesh.material_of(prims[k] as usize);
        }
    }
    let uniform = materials[1..].iter().all(|&m| m == materials[0]);
    let mat0 = shading.material(materials[0]);
    // What any lane's material reads: textures (then UVs and footprints), or UVs for the
    // one-by-one shading of a material the fast path does not cover.
    let (textured, reads_uv) = if uniform {
        (mat0.textured(), !crate::shade::plain(mat0))
    } else {
        let mats = materials.map(|m| shading.material(m));
        (
            mats.iter().any(|m| m.textured()),
            mats.iter().any(|m| !crate::shade::plain(m)),
        )
    };
    // Every lane that hit had a traceable ray; whatever a missed lane computes is unused.
    // Vertex positions, hit points, barycentrics.
    let corner = |k: usize| V3x4::corners(&mesh.positions, &tris, k, one_tri);
    let (a, b, c) = (corner(0), corner(1), corner(2));
    let ld = |s: &[f32]| Vec4::from_slice(&s[base..base + 4]);
    let (u, v, t) = (ld(&hits.u), ld(&hits.v), ld(&hits.t));
    let wa = Vec4::ONE - u - v;
    let dir = V3x4 {
        x: ld(&rays.dx),
        y: ld(&rays.dy),
        z: ld(&rays.dz),
    };
    let p = V3x4 {
        x: ld(&rays.ox) + t * dir.x,
        y: ld(&rays.oy) + t * dir.y,
        z: ld(&rays.oz) + t * dir.z,
    };
    // Geometric normal: (b - a) x (c - a), through the instance's normal matrix, from the
    // edges scaled by each lane's `edge_scale`.
    let (e1, e2) = (
        V3x4 {
            x: b.x - a.x,
            y: b.y - a.y,
            z: b.z - a.z,
        },
        V3x4 {
            x: c.x - a.x,
            y: c.y - a.y,
            z: c.z - a.z,
        },
    );
    let scale = edge_scale4(&e1, &e2);
    let (e1, e2) = (e1.scaled(scale), e2.scaled(scale));
    let cross = V3x4 {
        x: e1.y * e2.z - e1.z * e2.y,
        y: e1.z * e2.x - e1.x * e2.z,
        z: e1.x * e2.y - e1.y * e2.x,
    };
    let m = scene.instance_normal_matrix(inst as usize);
    let xf = |q: &V3x4| V3x4 {
        x: q.x * m.x_axis.x + q.y * m.y_axis.x + q.z * m.z_axis.x,
        y: q.x * m.x_axis.y + q.y * m.y_axis.y + q.z * m.z_axis.y,
        z: q.x * m.x_axis.z + q.y * m.y_axis.z + q.z * m.z_axis.z,
    };
    let (mut ng, ng_len2) = xf(&cross).normalized();
    let has_area = ng_len2.cmpgt(Vec4::ZERO);
    if !has_area.all() {
        // A degenerate lane faces the ray (rare: the tree drops zero-area triangles).
        let (back, _) = dir.normalized();
        ng = V3x4::select(has_area, &ng, &back.neg());
    }
    // Shading normal: interpolated vertex normals where the mesh has them.
    let mut n = ng;
    if let Some(ns) = &mesh.normals {
        let nc = |k: usize| V3x4::corners(ns, &tris, k, one_tri);
        let (interp, len2) = xf(&V3x4::lerp3(&nc(0), &nc(1), &nc(2), wa, u, v)).normalized();
        n = V3x4::select(len2.cmpgt(Vec4::ZERO) & len2.is_finite_mask(), &interp, &ng);
    }
    // UVs and the texture fetch. Only a texture or the one-by-one shading of a material
    // the fast path does not cover (`Surface4::point`) reads UVs: sibenik's materials are
    // all untextured over UV-mapped meshes, where interpolating them anyway cost 1.2% of
    // its shaded batches' instructions (callgrind, kernels included).
    let (mut tu, mut tv) = (Vec4::ZERO, Vec4::ZERO);
    let mut uv_area2 = None;
    let uvs = mesh.uvs.as_ref().filter(|_| textured || reads_uv);
    if let Some(uvs) = uvs {
        let g = |k: usize| uv_corners(uvs, &tris, k, one_tri);
        let ((u0, v0), (u1, v1), (u2, v2)) = (g(0), g(1), g(2));
        tu = u0 * wa + u1 * u + u2 * v;
        tv = v0 * wa + v1 * u + v2 * v;
        uv_area2 = Some(((u1 - u0) * (v2 - v0) - (v1 - v0) * (u2 - u0)).abs());
    }
    let footprint = match uv_area2 {
        Some(uv2) if textured => footprint4(
            &scene.instance_transform(inst as usize).matrix3,
            &e1,
            &e2,
            uv2,
            &dir,
            Vec4::from_array(cones) * scale,
        ),
        _ => [0.0; 4],
    };
    // The lanes' distinct materials, each with its lanes' bits (a missed lane rides along
    // with a hit lane's material).
    let (groups, group_count) = material_groups(&materials);
    let groups = &groups[..group_count];
    // Normal maps: each distinct material's texels read four lanes at a time and the
    // four lanes tilted together, in the one-by-one surface's steps.
    if groups
        .iter()
        .any(|&(id, _)| shading.material(id).normal_texture.is_some())
    {
        let world = scene.instance_transform(inst as usize).matrix3;
        let geometry = LaneTriangles {
            mesh,
            tris: &tris,
            one_tri,
            bary: [wa, u, v],
            edge_scale: scale,
        };
        let untilted = n;
        for &(id, group) in groups {
            let mat = shading.material(id);
            let Some(tex) = mat.normal_texture.and_then(|i| shading.textures.get(i)) else {
                continue;
            };
            let texels = sample4(tex, tu, tv, levels_for(tex, &footprint), false);
            let tilted = mapped_normal4(&geometry, &untilted, &world, &texels, mat.normal_scale);
            n = V3x4::select(lane_mask(group), &tilted, &n);
        }
    }
    // Occlusion and metallic-roughness maps: each distinct material's texels four lanes at
    // a time, each lane's values by the one-by-one formulas (without a map, the factors).
    let mut occlusion = [1.0f32; 4];
    let mut metallic = [0.0f32; 4];
    let mut roughness = [0.0f32; 4];
    for &(id, group) in groups {
        let mat = shading.material(id);
        let texels = |slot: Option<usize>| {
            let tex = shading.textures.get(slot?)?;
            Some(sample4(tex, tu, tv, levels_for(tex, &footprint), false))
        };
        let occluded = texels(mat.occlusion_texture);
        let metal_rough = texels(mat.metallic_roughness_texture);
        for k in (0..4).filter(|k| group & (1 << k) != 0) {
            if let Some(t) = &occluded {
                occlusion[k] = mat.ambient_reach(t[k]);
            }
            (metallic[k], roughness[k]) = match &metal_rough {
                Some(t) => mat.metal_rough_at(t[k]),
                None => (mat.metallic, mat.roughness),
            };
        }
    }
    let (albedo, emissive) = if uniform {
        material_lanes(shading, mat0, tu, tv, &footprint)
    } else {
        // One pass per distinct material.
        let mut albedo = [Vec4::ZERO; 4];
        let mut emissive = [Vec3::ZERO; 4];
        for &(id, group) in groups {
            let (a, e) = material_lanes(shading, shading.material(id), tu, tv, &footprint);
            for k in 0..4 {
                if group & (1 << k) != 0 {
                    (albedo[k], emissive[k]) = (a[k], e[k]);
                }
            }
        }
        (albedo, emissive)
    };
    // Vertex colours multiply the base colour, lane by lane as the one-by-one surface does.
    let mut albedo = albedo;
    if let Some(cs) = &mesh.colors {
        let (wa, u, v) = (wa.to_array(), u.to_array(), v.to_array());
        for k in 0..4 {
            albedo[k] *= crate::shade::vertex_lerp4(cs, tris[k], wa[k], u[k], v[k]);
        }
    }
    // Face both normals toward the viewer.
    let front = ng.dot(&dir).cmplt(Vec4::ZERO);
    ng = V3x4::select(front, &ng, &ng.neg());
    let flip = n.dot(&ng).cmplt(Vec4::ZERO);
    n = V3x4::select(flip, &n.neg(), &n);
    Some(Surface4 {
        p,
        n,
        ng,
        front: front.bitmask(),
        tu,
        tv,
        hit,
        materials,
        albedo,
        emissive,
        occlusion,
        metallic,
        roughness,
    })
}

/// The UVs of corner `k` of each lane's triangle as lanes of U and of V; with `one_tri` (the
/// four lanes hit one triangle) read once and broadcast, which gives the same lanes.
#[inline(always)]
fn uv_corners(uvs: &[Vec2], tris: &[[u32; 3]; 4], k: usize, one_tri: bool) -> (Vec4, Vec4) {
    if one_tri {
        let q = uvs[tris[0][k] as usize];
        return (Vec4::splat(q.x), Vec4::splat(q.y));
    }
    // Indexed in place, as `V3x4::corners` is.
    let q = [
        uvs[tris[0][k] as usize],
        uvs[tris[1][k] as usize],
        uvs[tris[2][k] as usize],
        uvs[tris[3][k] as usize],
    ];
    (
        Vec4::new(q[0].x, q[1].x, q[2].x, q[3].x),
        Vec4::new(q[0].y, q[1].y, q[2].y, q[3].y),
    )
}

/// The distinct material ids of four lanes, in lane order, each with the bits of the
/// lanes that have it, and how many there are.
#[inline(always)]
fn material_groups(materials: &[u32; 4]) -> ([(u32, u32); 4], usize) {
    let mut groups = [(0, 0); 4];
    let mut count = 0;
    let mut left = 0b1111u32;
    while left != 0 {
        let id = materials[left.trailing_zeros() as usize];
        let bits = (0..4).fold(0u32, |g, k| g | (((materials[k] == id) as u32) << k));
        left &= !bits;
        groups[count] = (id, bits);
        count += 1;
    }
    (groups, count)
}

/// Each lane's triangle of a mesh and barycentrics `(wa, u, v)` on it.
struct LaneTriangles<'a> {
    mesh: &'a quadray_accel::Mesh,
    tris: &'a [[u32; 3]; 4],
    /// The four lanes share one triangle (its corners are read once).
    one_tri: bool,
    bary: [Vec4; 3],
    /// Each lane's [`edge_scale4`], for the products of its edges.
    edge_scale: Vec4,
}

/// The lanes whose bits are set in `bits`.
#[inline(always)]
fn lane_mask(bits: u32) -> BVec4A {
    BVec4A::new(bits & 1 != 0, bits & 2 != 0, bits & 4 != 0, bits & 8 != 0)
}

/// glam's `normalize_or_zero` of four lanes: `v / |v|` where `1 / |v|` is finite and
/// positive, else zero.
#[inline(always)]
fn normalize_or_zero4(v: &V3x4) -> V3x4 {
    let rcp = Vec4::ONE / v.dot(v).sqrt();
    let ok = rcp.is_finite_mask() & rcp.cmpgt(Vec4::ZERO);
    V3x4::select(
        ok,
        &V3x4 {
            x: v.x * rcp,
            y: v.y * rcp,
            z: v.z * rcp,
        },
        &V3x4::splat(Vec3::ZERO),
    )
}

/// glam's `a.cross(b)` of four lanes.
#[inline(always)]
fn cross4(a: &V3x4, b: &V3x4) -> V3x4 {
    V3x4 {
        x: a.y * b.z - b.y * a.z,
        y: a.z * b.x - b.z * a.x,
        z: a.x * b.y - b.x * a.y,
    }
}

/// [`crate::shade::mapped_normal`] of four lanes with normals `n`, placed by `world`, read
/// `texels` of a normal map of strength `scale`: the same steps per lane, so the same
/// normals bit for bit (lane by lane, that function took over a quarter of zuk's shading).
#[inline(always)]
fn mapped_normal4(
    g: &LaneTriangles,
    n: &V3x4,
    world: &glam::Mat3A,
    texels: &[Vec4; 4],
    scale: f32,
) -> V3x4 {
    let [wa, u, v] = g.bary;
    // `Mat3A * Vec3` of each lane: `(x_axis q.x + y_axis q.y) + z_axis q.z`.
    let xf = |q: &V3x4| V3x4 {
        x: (q.x * world.x_axis.x + q.y * world.y_axis.x) + q.z * world.z_axis.x,
        y: (q.x * world.x_axis.y + q.y * world.y_axis.y) + q.z * world.z_axis.y,
        z: (q.x * world.x_axis.z + q.y * world.y_axis.z) + q.z * world.z_axis.z,
    };
    let zero = Vec4::ZERO;
    let mut t = V3x4::splat(Vec3::ZERO);
    let mut sign = Vec4::ONE;
    let mut have = BVec4A::FALSE;
    if let Some(ts) = &g.mesh.tangents {
        let corner = |k: usize| -> [Vec4; 4] {
            if g.one_tri {
                let q = ts[g.tris[0][k] as usize];
                [
                    Vec4::splat(q.x),
                    Vec4::splat(q.y),
                    Vec4::splat(q.z),
                    Vec4::splat(q.w),
                ]
            } else {
                // Four tangents as the columns of a matrix, transposed in registers
                // (element by element, the gather took 16 inserts a corner).
                let q = glam::Mat4::from_cols(
                    ts[g.tris[0][k] as usize],
                    ts[g.tris[1][k] as usize],
                    ts[g.tris[2][k] as usize],
                    ts[g.tris[3][k] as usize],
                )
                .transpose();
                [q.x_axis, q.y_axis, q.z_axis, q.w_axis]
            }
        };
        let (a, b, c) = (corner(0), corner(1), corner(2));
        let lerp = |i: usize| a[i] * wa + b[i] * u + c[i] * v;
        let (tx, ty, tz, tw) = (lerp(0), lerp(1), lerp(2), lerp(3));
        let nonzero = tx.cmpne(zero) | ty.cmpne(zero) | tz.cmpne(zero);
        let finite =
            tx.is_finite_mask() & ty.is_finite_mask() & tz.is_finite_mask() & tw.is_finite_mask();
        have = nonzero & finite;
        let flip = if world.determinant() < 0.0 {
            BVec4A::TRUE
        } else {
            BVec4A::FALSE
        };
        sign = Vec4::select(tw.cmplt(zero) ^ flip, -Vec4::ONE, Vec4::ONE);
        t = xf(&V3x4 {
            x: tx,
            y: ty,
            z: tz,
        });
    }
    let mut framed = have;
    if !have.all()
        && let Some(uvs) = &g.mesh.uvs
    {
        // The triangle's own tangent, for the lanes without a vertex one.
        let corner = |k: usize| V3x4::corners(&g.mesh.positions, g.tris, k, g.one_tri);
        let (pa, pb, pc) = (corner(0), corner(1), corner(2));
        let sub = |p: &V3x4, q: &V3x4| V3x4 {
            x: p.x - q.x,
            y: p.y - q.y,
            z: p.z - q.z,
        };
        let (e1, e2) = (
            sub(&pb, &pa).scaled(g.edge_scale),
            sub(&pc, &pa).scaled(g.edge_scale),
        );
        let uv = |k: usize| uv_corners(uvs, g.tris, k, g.one_tri);
        let ((u0, v0), (u1, v1), (u2, v2)) = (uv(0), uv(1), uv(2));
        let (d1x, d1y, d2x, d2y) = (u1 - u0, v1 - v0, u2 - u0, v2 - v0);
        let r = d1x * d2y - d2x * d1y;
        let comb = |p: &V3x4, a: Vec4, q: &V3x4, b: Vec4| V3x4 {
            x: p.x * a - q.x * b,
            y: p.y * a - q.y * b,
            z: p.z * a - q.z * b,
        };
        let (du, dv) = (xf(&comb(&e1, d2y, &e2, d1y)), xf(&comb(&e2, d1x, &e1, d2x)));
        let over_r = |p: &V3x4| V3x4 {
            x: p.x / r,
            y: p.y / r,
            z: p.z / r,
        };
        let (du, dv) = (over_r(&du), over_r(&dv));
        let w = Vec4::select(cross4(n, &du).dot(&dv).cmpgt(zero), -Vec4::ONE, Vec4::ONE);
        t = V3x4::select(have, &t, &du);
        sign = Vec4::select(have, sign, w);
        framed = BVec4A::TRUE;
    }
    let nt = n.dot(&t);
    let t = normalize_or_zero4(&V3x4 {
        x: t.x - n.x * nt,
        y: t.y - n.y * nt,
        z: t.z - n.z * nt,
    });
    let t_ok = (t.x.cmpne(zero) | t.y.cmpne(zero) | t.z.cmpne(zero))
        & t.x.is_finite_mask()
        & t.y.is_finite_mask()
        & t.z.is_finite_mask();
    let c = cross4(n, &t);
    let bt = V3x4 {
        x: c.x * sign,
        y: c.y * sign,
        z: c.z * sign,
    };
    let tex = |i: usize| Vec4::new(texels[0][i], texels[1][i], texels[2][i], texels[3][i]);
    let s = Vec4::splat(scale);
    let two = Vec4::splat(2.0);
    let x = (tex(0) * two - Vec4::ONE) * s;
    let y = (tex(1) * two - Vec4::ONE) * s;
    let z = tex(2) * two - Vec4::ONE;
    let tilted = normalize_or_zero4(&V3x4 {
        x: (t.x * x + bt.x * y) + n.x * z,
        y: (t.y * x + bt.y * y) + n.y * z,
        z: (t.z * x + bt.z * y) + n.z * z,
    });
    let tilted_ok = (tilted.x.cmpne(zero) | tilted.y.cmpne(zero) | tilted.z.cmpne(zero))
        & tilted.x.is_finite_mask()
        & tilted.y.is_finite_mask()
        & tilted.z.is_finite_mask();
    V3x4::select(framed & t_ok & tilted_ok, &tilted, n)
}

/// The albedo and emission `mat` gives four lanes at texture coordinates `tu`, `tv` and
/// footprints `footprint`.
#[inline(always)]
fn material_lanes(
    shading: &ShadingScene,
    mat: &crate::Material,
    tu: Vec4,
    tv: Vec4,
    footprint: &[f32; 4],
) -> ([Vec4; 4], [Vec3; 4]) {
    let mut albedo = [mat.base_color; 4];
    let mut emissive = [mat.emissive; 4];
    if mat.textured() {
        if let Some(tex) = mat.base_color_texture.and_then(|i| shading.textures.get(i)) {
            let level = levels_for(tex, footprint);
            let s = sample4(tex, tu, tv, level, false);
            for i in 0..4 {
                albedo[i] *= s[i];
            }
        }
        if mat.emissive != Vec3::ZERO
            && let Some(tex) = mat.emissive_texture.and_then(|i| shading.textures.get(i))
        {
            let level = levels_for(tex, footprint);
            let s = sample4(tex, tu, tv, level, true);
            for i in 0..4 {
                emissive[i] *= s[i].truncate();
            }
        }
    }
    (albedo, emissive)
}

/// [`Light::incident`] for four points at once: unit directions to the light, distances,
/// the radiance scale (`intensity` times attenuation) and which lanes are lit at all.
#[inline(always)]
fn incident4(light: &Light, q: &V3x4) -> (V3x4, Vec4, Vec4, BVec4A) {
    match light.kind {
        LightKind::Directional { direction } => {
            let l = -direction.normalize_or_zero();
            let lit = if l == Vec3::ZERO {
                BVec4A::FALSE
            } else {
                BVec4A::TRUE
            };
            (
                V3x4 {
                    x: Vec4::splat(l.x),
                    y: Vec4::splat(l.y),
                    z: Vec4::splat(l.z),
                },
                Vec4::INFINITY,
                Vec4::splat(light.intensity),
                lit,
            )
        }
        LightKind::Point { position } | LightKind::Spot { position, .. } => {
            let to = V3x4 {
                x: Vec4::splat(position.x) - q.x,
                y: Vec4::splat(position.y) - q.y,
                z: Vec4::splat(position.z) - q.z,
            };
            let d2 = to.dot(&to);
            let ok = d2.cmpgt(Vec4::ZERO) & d2.is_finite_mask();
            let d = d2.sqrt();
            let inv = Vec4::ONE / d;
            let l = V3x4 {
                x: to.x * inv,
                y: to.y * inv,
                z: to.z * inv,
            };
            let mut atten = Vec4::ONE / d2;
            if let Some(r) = light.range {
                let x = d / r;
                let x4 = (x * x) * (x * x);
                let win = (Vec4::ONE - x4).clamp(Vec4::ZERO, Vec4::ONE);
                atten *= win * win;
            }
            if let LightKind::Spot {
                direction,
                inner_cone,
                outer_cone,
                ..
            } = light.kind
            {
                let axis = direction.normalize_or_zero();
                let (cos_o, cos_i) = (outer_cone.cos(), inner_cone.cos());
                let cd = -(l.x * axis.x + l.y * axis.y + l.z * axis.z);
                let s = ((cd - Vec4::splat(cos_o)) / Vec4::splat((cos_i - cos_o).max(1e-4)))
                    .clamp(Vec4::ZERO, Vec4::ONE);
                atten *= s * s;
            }
            let lit = ok & atten.cmpgt(Vec4::ZERO);
            (l, d, Vec4::splat(light.intensity) * atten, lit)
        }
    }
}

/// Writes the four lanes of `v` to `base..base + 4` of the x, y and z arrays `dst`, with
/// one check for the twelve stores (sliced ranges took two per store).
#[inline(always)]
fn store_lanes(v: &V3x4, dst: &mut [Vec<f32>; 3], base: usize) {
    let [x, y, z] = dst;
    assert!(base + 4 <= x.len().min(y.len()).min(z.len()));
    // SAFETY: checked above.
    unsafe {
        store4(v.x, x, base);
        store4(v.y, y, base);
        store4(v.z, z, base);
    }
}

/// Lanes `base..base + 4` of `v`, without a bounds check.
///
/// # Safety
/// `base + 4 <= v.len()`.
#[inline(always)]
unsafe fn load4(v: &[f32], base: usize) -> Vec4 {
    debug_assert!(base + 4 <= v.len());
    // SAFETY: the caller keeps the four floats inside `v`; `read_unaligned` needs no
    // alignment.
    Vec4::from_array(unsafe { v.as_ptr().add(base).cast::<[f32; 4]>().read_unaligned() })
}

/// Writes `x` to lanes `base..base + 4` of `v`, without a bounds check.
///
/// # Safety
/// `base + 4 <= v.len()`.
#[inline(always)]
unsafe fn store4(x: Vec4, v: &mut [f32], base: usize) {
    debug_assert!(base + 4 <= v.len());
    // SAFETY: as in `load4`.
    unsafe {
        v.as_mut_ptr()
            .add(base)
            .cast::<[f32; 4]>()
            .write_unaligned(x.to_array())
    }
}

/// The light pass four slots a step: for every slot of `slots` with diffuse weight that
/// faces `light`, appends a shadow ray to `shadow` (from index 0, in slot order) and the
/// slot with the radiance it receives if unblocked to `cast`. Same rule as the one-by-one
/// pass in `shade.rs`.
#[inline(always)]
pub(crate) fn light_pass4(
    light: &Light,
    slots: &LitSlots,
    n: usize,
    eps: f32,
    far: f32,
    shadow: &mut RayBatch,
    cast: &mut Vec<(u32, Vec3)>,
) {
    // Every array the loop reads or writes covers the steps' slots, checked once here:
    // ranges sliced per step cost two compares each, 40% of this pass's instructions
    // (callgrind, sibenik).
    let padded = n.next_multiple_of(4);
    let read = [&slots.p, &slots.n, &slots.ng, &slots.diffuse];
    assert!(read.iter().all(|v| v.iter().all(|c| c.len() >= padded)));
    let written = [
        &shadow.ox,
        &shadow.oy,
        &shadow.oz,
        &shadow.dx,
        &shadow.dy,
        &shadow.dz,
        &shadow.tmin,
        &shadow.tmax,
    ];
    assert!(written.iter().all(|v| v.len() >= padded));
    let ld3 = |v: &[Vec<f32>; 3], base: usize| V3x4 {
        // SAFETY: `base + 4 <= padded`, and each array holds `padded` (asserted above).
        x: unsafe { load4(&v[0], base) },
        y: unsafe { load4(&v[1], base) },
        z: unsafe { load4(&v[2], base) },
    };
    let shadow_end = Vec4::splat(1.0 - 1e-4);
    cast.reserve(n);
    for base in (0..n).step_by(4) {
        let w = ld3(&slots.diffuse, base);
        let active = w.x.cmpne(Vec4::ZERO) | w.y.cmpne(Vec4::ZERO) | w.z.cmpne(Vec4::ZERO);
        if !active.any() {
            continue;
        }
        let p = ld3(&slots.p, base);
        let (l, d, scale, lit) = incident4(light, &p);
        let cos = ld3(&slots.n, base).dot(&l);
        let facing = ld3(&slots.ng, base).dot(&l).cmpgt(Vec4::ZERO);
        let mut mask = (active & lit & facing & cos.cmpgt(Vec4::ZERO)).bitmask();
        if mask == 0 {
            continue;
        }
        let s = scale * cos * Vec4::splat(std::f32::consts::FRAC_1_PI);
        let (cr, cg, cb) = (
            w.x * s * Vec4::splat(light.color.x),
            w.y * s * Vec4::splat(light.color.y),
            w.z * s * Vec4::splat(light.color.z),
        );
        let tmax = Vec4::select(d.is_finite_mask(), d * shadow_end, Vec4::splat(far));
        let k = cast.len();
        if mask == 0xF {
            // All four lit (most of a frame): whole-vector stores.
            // SAFETY: `k <= base`, and the batch holds `padded` rays (asserted), so `k + 4`
            // fits.
            let put = |v: Vec4, dst: &mut Vec<f32>| unsafe { store4(v, dst, k) };
            put(p.x, &mut shadow.ox);
            put(p.y, &mut shadow.oy);
            put(p.z, &mut shadow.oz);
            put(l.x, &mut shadow.dx);
            put(l.y, &mut shadow.dy);
            put(l.z, &mut shadow.dz);
            put(Vec4::splat(eps), &mut shadow.tmin);
            put(tmax, &mut shadow.tmax);
            let (cr, cg, cb) = (cr.to_array(), cg.to_array(), cb.to_array());
            cast.extend((0..4).map(|i| ((base + i) as u32, Vec3::new(cr[i], cg[i], cb[i]))));
            continue;
        }
        // Lanes read from arrays (see `V3x4::lane`).
        let (p, l, tmax) = (p.arrays(), l.arrays(), tmax.to_array());
        let (cr, cg, cb) = (cr.to_array(), cg.to_array(), cb.to_array());
        while mask != 0 {
            let i = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let k = cast.len();
            shadow.ox[k] = p[0][i];
            shadow.oy[k] = p[1][i];
            shadow.oz[k] = p[2][i];
            shadow.dx[k] = l[0][i];
            shadow.dy[k] = l[1][i];
            shadow.dz[k] = l[2][i];
            shadow.tmin[k] = eps;
            shadow.tmax[k] = tmax[i];
            cast.push(((base + i) as u32, Vec3::new(cr[i], cg[i], cb[i])));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Filter, Image, Sampler, Wrap};
    use std::sync::Arc;

    #[test]
    fn lanes_scale_edges_as_one_triangle_does() {
        // Components from zero through subnormals, every exponent and the largest
        // floats to infinity and NaN, in random mixes across lanes and axes.
        let mut bits = 0x1234_5678u32;
        let mut next = || {
            bits ^= bits << 13;
            bits ^= bits >> 17;
            bits ^= bits << 5;
            let special = [
                0.0,
                -0.0,
                1e-45,
                1e-39,
                f32::MIN_POSITIVE,
                1.0,
                f32::MAX,
                -f32::MAX,
                f32::INFINITY,
                f32::NAN,
            ];
            if bits.is_multiple_of(5) {
                special[(bits >> 8) as usize % special.len()]
            } else {
                f32::from_bits(bits)
            }
        };
        for _ in 0..20_000 {
            let mut v = || V3x4 {
                x: Vec4::new(next(), next(), next(), next()),
                y: Vec4::new(next(), next(), next(), next()),
                z: Vec4::new(next(), next(), next(), next()),
            };
            let (e1, e2) = (v(), v());
            let lanes = edge_scale4(&e1, &e2).to_array();
            for (k, lane) in lanes.into_iter().enumerate() {
                let a = Vec3::new(e1.x[k], e1.y[k], e1.z[k]);
                let b = Vec3::new(e2.x[k], e2.y[k], e2.z[k]);
                if !(a.is_finite() && b.is_finite()) {
                    // Such edges make no surface in either path; only the finite agree.
                    continue;
                }
                assert_eq!(lane, crate::shade::edge_scale(a, b), "{a} {b}");
            }
        }
    }

    /// Seeded numbers in `0..=1` (xorshift).
    fn uniform(mut seed: u32) -> impl FnMut() -> f32 {
        move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed as f32 / u32::MAX as f32
        }
    }

    /// The four-lane normal-map tilt gives the one-by-one function's normals bit for bit:
    /// random triangles, barycentrics, normals, texels and placements (mirroring ones
    /// too), with vertex tangents, some of them zero, none at all, or no UVs either, on
    /// four triangles or one.
    #[test]
    fn four_lanes_tilt_normals_as_one_by_one_does() {
        let mut r = uniform(0x9e37_79b9);
        // Uniform in [-1, 1].
        fn s(r: &mut impl FnMut() -> f32) -> f32 {
            r() * 2.0 - 1.0
        }
        for case in 0..400 {
            let verts = 12;
            // Sizes from 2^-100 to 2^100 in a third of the cases.
            let size = if case % 3 == 2 {
                2f32.powi((r() * 200.0) as i32 - 100)
            } else {
                1.0
            };
            let positions: Vec<Vec3> = (0..verts)
                .map(|_| Vec3::new(s(&mut r), s(&mut r), s(&mut r)) * size)
                .collect();
            let mut tangents: Vec<Vec4> = (0..verts)
                .map(|_| {
                    Vec4::new(
                        s(&mut r),
                        s(&mut r),
                        s(&mut r),
                        if s(&mut r) < 0.0 { -1.0 } else { 1.0 },
                    )
                })
                .collect();
            // Every third case has zero tangents on some vertices ("none here").
            if case % 3 == 1 {
                for t in tangents.iter_mut().step_by(2) {
                    *t = Vec4::ZERO;
                }
            }
            let mut uvs: Vec<Vec2> = (0..verts)
                .map(|_| Vec2::new(s(&mut r), s(&mut r)))
                .collect();
            // Some cases map a triangle onto a line of UV space (no tangent frame).
            if case % 7 == 3 {
                uvs[1] = uvs[0];
                uvs[2] = uvs[0] * 2.0 - uvs[3];
            }
            let tris: [[u32; 3]; 4] = std::array::from_fn(|k| {
                let b = 3 * k as u32;
                [b, b + 1, b + 2]
            });
            let one_tri = case % 5 == 0;
            let tris = if one_tri { [tris[0]; 4] } else { tris };
            let mut mesh = quadray_accel::Mesh::from_triangles(positions, tris.to_vec()).unwrap();
            match case % 4 {
                0 => mesh.uvs = Some(uvs),
                1 | 2 => {
                    mesh.uvs = Some(uvs);
                    mesh.tangents = Some(tangents);
                }
                _ => {}
            }
            let bary: [[f32; 3]; 4] = std::array::from_fn(|_| {
                let (u, v) = (r(), r());
                let (u, v) = if u + v > 1.0 {
                    (1.0 - u, 1.0 - v)
                } else {
                    (u, v)
                };
                [1.0 - u - v, u, v]
            });
            let normals: [Vec3; 4] = std::array::from_fn(|_| {
                Vec3::new(s(&mut r), s(&mut r), s(&mut r)).normalize_or_zero()
            });
            let texels: [Vec4; 4] = std::array::from_fn(|_| Vec4::new(r(), r(), r(), 1.0));
            let mut world = glam::Mat3A::from_cols(
                glam::Vec3A::new(s(&mut r), s(&mut r), s(&mut r)),
                glam::Vec3A::new(s(&mut r), s(&mut r), s(&mut r)),
                glam::Vec3A::new(s(&mut r), s(&mut r), s(&mut r)),
            );
            if case % 2 == 0 {
                world = glam::Mat3A::from_quat(glam::Quat::from_rotation_y(s(&mut r) * 3.0));
            }
            let scale = 0.25 + r() * 1.5;
            let corner = |k: usize| V3x4::corners(&mesh.positions, &tris, k, one_tri);
            let (pa, pb, pc) = (corner(0), corner(1), corner(2));
            let edge = |p: &V3x4| V3x4 {
                x: p.x - pa.x,
                y: p.y - pa.y,
                z: p.z - pa.z,
            };
            let lanes = LaneTriangles {
                mesh: &mesh,
                tris: &tris,
                one_tri,
                bary: [0, 1, 2].map(|i| Vec4::from_array(bary.map(|b| b[i]))),
                edge_scale: edge_scale4(&edge(&pb), &edge(&pc)),
            };
            let four = mapped_normal4(&lanes, &V3x4::gather(normals), &world, &texels, scale);
            for k in 0..4 {
                let one = crate::shade::mapped_normal(
                    &mesh, tris[k], bary[k], normals[k], &world, texels[k], scale,
                );
                assert_eq!(
                    four.lane(k).to_array().map(f32::to_bits),
                    one.to_array().map(f32::to_bits),
                    "case {case} lane {k}: {:?} against {one:?}",
                    four.lane(k)
                );
            }
        }
    }

    /// `image` under every filter and wrap mode.
    fn every_sampler(image: &Arc<Image>) -> impl Iterator<Item = Texture> + '_ {
        [Filter::Linear, Filter::Nearest]
            .into_iter()
            .flat_map(move |filter| {
                [Wrap::Repeat, Wrap::MirroredRepeat, Wrap::ClampToEdge]
                    .into_iter()
                    .map(move |wrap| Texture {
                        image: image.clone(),
                        sampler: Sampler {
                            wrap_u: wrap,
                            wrap_v: wrap,
                            filter,
                        },
                        uv_transform: None,
                    })
            })
    }

    /// Each lane of a four-lane fetch reads what the one-by-one `Texture::sample_level`
    /// reads, at its own level or all at one, for every filter and wrap mode, inside the
    /// image, on its edge texels and tiles away from it. Coordinates stay clear of the texel
    /// boundaries, where the one-by-one path's f64 and the lanes' f32 may round apart.
    #[test]
    fn four_lanes_read_what_one_by_one_reads() {
        let (w, h) = (37u32, 29u32);
        let mut unit = uniform(0x2545_f491);
        let rgba: Vec<u8> = (0..w * h * 4).map(|_| (unit() * 255.0) as u8).collect();
        let image = Arc::new(Image::from_srgb8(w, h, &rgba).unwrap());
        let mut edge_lanes = 0;
        for t in every_sampler(&image) {
            let (filter, wrap) = (t.sampler.filter, t.sampler.wrap_u);
            for k in 0..3000 {
                let shared = (unit() * 4.0) as u32;
                let level: [u32; 4] = std::array::from_fn(|_| {
                    if k % 2 == 0 {
                        shared
                    } else {
                        (unit() * 6.0) as u32
                    }
                });
                // A texel index from a tile before the image to one after it, and a
                // fraction away from where either filter changes texels.
                let mut coord = |side: u32| {
                    let side = side as i64;
                    let i = match k % 3 {
                        0 => (unit() * side as f32) as i64,
                        1 => [-1, 0, side - 2, side - 1][(unit() * 4.0) as usize % 4],
                        _ => (unit() * 3.0 * side as f32) as i64 - side,
                    };
                    let f = 0.05 + 0.4 * unit() + if unit() < 0.5 { 0.0 } else { 0.5 };
                    let shift = if filter == Filter::Linear { 0.5 } else { 0.0 };
                    (i as f32 + shift + f) / side as f32
                };
                let mut u = [0.0f32; 4];
                let mut v = [0.0f32; 4];
                for i in 0..4 {
                    let img = t.image.level(level[i]);
                    u[i] = coord(img.width());
                    v[i] = coord(img.height());
                    let x = u[i] * img.width() as f32;
                    edge_lanes += (x < 1.0 || x > img.width() as f32 - 1.0) as u32;
                }
                let lanes = sample4(&t, Vec4::from_array(u), Vec4::from_array(v), level, false);
                for i in 0..4 {
                    let one = t.sample_level(Vec2::new(u[i], v[i]), level[i]);
                    assert!(
                        (lanes[i] - one).abs().max_element() < 1e-4,
                        "{filter:?} {wrap:?} lane {i}: uv ({}, {}) level {}: {} against {}",
                        u[i],
                        v[i],
                        level[i],
                        lanes[i],
                        one
                    );
                }
            }
        }
        assert!(edge_lanes > 1000, "only {edge_lanes} lanes read at an edge");
    }

    /// Coordinates far outside the image, up to the largest floats, read a texel of it in
    /// both paths under every filter and wrap mode: the texel index past the last `i64`
    /// saturates instead of overflowing (a panic in a build with overflow checks).
    #[test]
    fn the_largest_coordinates_read_a_texel_of_the_image() {
        let (w, h) = (37u32, 29u32);
        let rgba: Vec<u8> = (0..w * h * 4).map(|i| (i % 251) as u8).collect();
        let image = Arc::new(Image::from_srgb8(w, h, &rgba).unwrap());
        let far = [f32::MAX, -f32::MAX, 1e30, -1e30, 3.0e9, -3.0e9];
        for t in every_sampler(&image) {
            for (k, &u) in far.iter().enumerate() {
                let v = far[(k + 1) % far.len()];
                let one = t.sample_level(Vec2::new(u, v), 0);
                let lanes = sample4(&t, Vec4::splat(u), Vec4::splat(v), [0, 1, 2, 0], false);
                for texel in lanes.into_iter().chain([one]) {
                    assert!(
                        texel.is_finite() && texel.cmpge(Vec4::ZERO).all(),
                        "{:?}: uv ({u}, {v}) read {texel}",
                        t.sampler
                    );
                }
            }
        }
    }

    /// A four-lane read through a texture's UV transform is the read of the mapped
    /// coordinates without it, bit for bit: the lanes map them in the steps of
    /// `UvTransform::apply`.
    #[test]
    fn four_lanes_map_coordinates_as_one_by_one_does() {
        let image = Arc::new(crate::texture::tests::sparse_image(37, 29));
        let map = crate::UvTransform::from_offset_rotation_scale(
            Vec2::new(0.3, -1.2),
            0.7,
            Vec2::new(1.7, -2.4),
        );
        let mut unit = uniform(0x1234_5678);
        for plain in every_sampler(&image) {
            let moved = Texture {
                uv_transform: Some(map),
                ..plain.clone()
            };
            for _ in 0..500 {
                let uv: [Vec2; 4] =
                    std::array::from_fn(|_| Vec2::new(unit() * 3.0 - 1.0, unit() * 3.0 - 1.0));
                let level = std::array::from_fn(|_| (unit() * 4.0) as u32);
                let mapped = uv.map(|q| map.apply(q));
                let lanes = |t: &Texture, q: &[Vec2; 4]| {
                    let (u, v) = (q.map(|q| q.x), q.map(|q| q.y));
                    sample4(t, Vec4::from_array(u), Vec4::from_array(v), level, false)
                };
                assert_eq!(lanes(&moved, &uv), lanes(&plain, &mapped));
            }
        }
    }

    /// Skipping black blocks changes no RGB a read would give, at any level, wrap mode,
    /// filter or coordinate (outside [0, 1], on edges, NaN).
    #[test]
    fn black_block_skips_read_what_the_texels_hold() {
        let image = Arc::new(crate::texture::tests::sparse_image(37, 29));
        let mut rnd = uniform(0x9e37_79b9);
        let mut skipped_some = false;
        for t in every_sampler(&image) {
            let (filter, wrap) = (t.sampler.filter, t.sampler.wrap_u);
            for k in 0..2000 {
                let coord = |r: f32| match k % 7 {
                    0 => r * 3.0 - 1.0,
                    1 if r < 0.1 => f32::NAN,
                    // Near the edges, where a bilinear read wraps.
                    2 | 3 => [0.001, 0.01, 0.99, 0.999, 0.0][(r * 5.0) as usize % 5],
                    _ => r,
                };
                let u = Vec4::from_array(std::array::from_fn(|_| coord(rnd())));
                let v = Vec4::from_array(std::array::from_fn(|_| coord(rnd())));
                let level = std::array::from_fn(|_| (rnd() * 7.0) as u32 % 4);
                let full = sample4(&t, u, v, level, false);
                let rgb = sample4(&t, u, v, level, true);
                for i in 0..4 {
                    assert_eq!(
                        full[i].truncate().to_array().map(f32::to_bits),
                        rgb[i].truncate().to_array().map(f32::to_bits),
                        "{filter:?} {wrap:?} lane {i}: u {} v {} level {}",
                        u[i],
                        v[i],
                        level[i]
                    );
                    skipped_some |= full[i].w != 0.0 && rgb[i].w == 0.0;
                }
            }
        }
        assert!(skipped_some, "no read was answered by the black blocks");
    }

    /// A group whose lanes hit two materials (one textured, one plain) and the sky gets,
    /// lane by lane, the surface the one-by-one `surface_cone` builds for each hit lane, and
    /// the lane that missed is marked; a group of four misses is left to the caller.
    #[test]
    fn mixed_groups_rebuild_each_lane_as_one_by_one_does() {
        use glam::Vec2;
        use quadray_accel::{KdTree, Mesh};
        use quadray_kernel::{Hit, KernelSelection, Ray, Scene, intersect_batch};
        // Two triangles side by side in z = 0, facing +z, with tilted vertex normals: the
        // left one (x <= 0) of material 0 (textured), the right one of material 1 (plain).
        let mesh = Mesh::try_new(
            vec![
                Vec3::new(-1.0, -1.0, 0.0),
                Vec3::new(0.0, -1.0, 0.0),
                Vec3::new(-1.0, 1.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
                Vec3::new(1.0, -1.0, 0.0),
            ],
            vec![[0, 1, 2], [1, 4, 3]],
            Some(vec![
                Vec3::new(0.3, 0.0, 1.0),
                Vec3::new(0.0, 0.2, 1.0),
                Vec3::new(-0.1, 0.4, 1.0),
                Vec3::Z,
                Vec3::new(0.5, 0.5, 1.0),
            ]),
            Some(vec![
                Vec2::new(0.0, 0.0),
                Vec2::new(0.5, 0.0),
                Vec2::new(0.0, 1.0),
                Vec2::new(0.5, 1.0),
                Vec2::new(1.0, 0.0),
            ]),
            vec![0, 1],
        )
        .unwrap();
        let tree = Arc::new(KdTree::build(&mesh));
        let scene = Scene::from_tree(tree);
        let mut unit = uniform(0x9e37_79b9);
        let rgba: Vec<u8> = (0..16 * 16 * 4).map(|_| (unit() * 255.0) as u8).collect();
        let image = Arc::new(Image::from_srgb8(16, 16, &rgba).unwrap());
        let textured = crate::Material {
            base_color: Vec4::new(0.9, 0.8, 0.7, 1.0),
            base_color_texture: Some(0),
            ..Default::default()
        };
        let plain = crate::Material {
            base_color: Vec4::new(0.2, 0.5, 0.3, 1.0),
            emissive: Vec3::new(0.1, 0.0, 0.0),
            ..Default::default()
        };
        let shading = ShadingScene {
            meshes: vec![Arc::new(mesh)],
            materials: vec![textured, plain],
            textures: every_sampler(&image).take(1).collect(),
            ..Default::default()
        };
        let eye = Vec3::new(0.05, 0.1, 3.0);
        let aim = |x: f32, y: f32| Ray::new(eye, Vec3::new(x, y, 0.0) - eye, 0.0, f32::INFINITY);
        let check = |targets: [(f32, f32); 4], expect_hit: u32| {
            let mut rays = RayBatch::new(4);
            for (k, &(x, y)) in targets.iter().enumerate() {
                rays.set(k, &aim(x, y));
            }
            let mut hits = HitBatch::new(4);
            intersect_batch(
                KernelSelection::new(quadray_kernel::Kernel::Mono).unwrap(),
                &scene,
                &rays,
                &mut hits,
            );
            let cones = [0.01, 0.02, 0.0, 0.03];
            let Some(s4) = surfaces4(&shading, &scene, &rays, &hits, 0, cones) else {
                assert_eq!(expect_hit, 0, "no surfaces for a group with hits");
                return;
            };
            assert_eq!(s4.hit, expect_hit);
            for (k, &cone) in cones.iter().enumerate() {
                let hit: Hit = hits.get(k);
                if expect_hit & (1 << k) == 0 {
                    assert!(!hit.is_hit());
                    continue;
                }
                let one = shading
                    .surface_cone(&scene, &rays.get(k), &hit, cone)
                    .unwrap();
                let lane = s4.point(k);
                assert_eq!(lane.material, one.material, "lane {k}");
                assert_eq!(lane.front, one.front, "lane {k}");
                let near = |a: Vec4, b: Vec4| (a - b).abs().max_element() < 1e-5;
                let v3 = |v: Vec3| v.extend(0.0);
                assert!(
                    near(v3(lane.p), v3(one.p)),
                    "lane {k}: {} {}",
                    lane.p,
                    one.p
                );
                assert!(
                    near(v3(lane.n), v3(one.n)),
                    "lane {k}: {} {}",
                    lane.n,
                    one.n
                );
                assert!(near(v3(lane.ng), v3(one.ng)), "lane {k}");
                assert!(
                    near(lane.albedo, one.albedo),
                    "lane {k}: {} {}",
                    lane.albedo,
                    one.albedo
                );
                assert!(near(v3(lane.emissive), v3(one.emissive)), "lane {k}");
                // Plain materials never read UVs, and the lanes leave them out.
                if shading.material(lane.material).textured() {
                    assert!((lane.uv - one.uv).abs().max_element() < 1e-5, "lane {k}");
                }
            }
        };
        // Two textured lanes, one plain lane, one past the right edge.
        check([(-0.7, -0.5), (-0.8, 0.2), (0.3, -0.4), (1.5, 0.0)], 0b0111);
        // The miss first, then the plain material ahead of the textured one.
        check([(1.5, 2.0), (0.2, 0.3), (-0.5, -0.8), (0.3, -0.2)], 0b1110);
        // One material, one triangle: the broadcast path.
        check([(0.5, -0.6), (0.6, -0.6), (0.5, -0.5), (0.6, -0.5)], 0b1111);
        // Four misses: nothing to rebuild.
        check([(2.0, 2.0), (-2.0, 2.0), (2.0, -2.0), (-3.0, 0.0)], 0);
    }
}

//! The triangle mesh a tree is built over.
//!
//! A mesh carries its shading attributes (normals, UVs, material per triangle) along so one
//! value travels from the loader to shading; the builder reads only positions and indices.

use glam::{Vec2, Vec3, Vec4};

/// Why a mesh was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshError {
    /// A triangle names a vertex that does not exist.
    IndexOutOfRange {
        /// Triangle number.
        triangle: usize,
        /// The bad index.
        index: u32,
        /// Number of vertices.
        vertices: usize,
    },
    /// A per-vertex attribute has a different length from the positions.
    AttributeLength {
        /// `"normals"`, `"uvs"`, `"colors"` or `"tangents"`.
        attribute: &'static str,
        /// Its length.
        len: usize,
        /// Number of vertices.
        vertices: usize,
    },
    /// `material_ids` is neither empty nor one per triangle.
    MaterialIdsLength {
        /// Its length.
        len: usize,
        /// Number of triangles.
        triangles: usize,
    },
    /// More than 2^30 triangles (the node format's limit).
    TooManyTriangles(usize),
}

impl std::fmt::Display for MeshError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MeshError::IndexOutOfRange {
                triangle,
                index,
                vertices,
            } => {
                write!(
                    f,
                    "triangle {triangle} uses vertex {index}, but the mesh has {vertices} vertices"
                )
            }
            MeshError::AttributeLength {
                attribute,
                len,
                vertices,
            } => {
                write!(f, "{attribute} has {len} entries for {vertices} vertices")
            }
            MeshError::MaterialIdsLength { len, triangles } => {
                write!(
                    f,
                    "material_ids has {len} entries for {triangles} triangles"
                )
            }
            MeshError::TooManyTriangles(n) => {
                write!(f, "{n} triangles is more than the 2^30 a tree holds")
            }
        }
    }
}

impl std::error::Error for MeshError {}

/// An indexed triangle mesh in its own (object) space.
///
/// Invariant (checked by [`Mesh::try_new`]): every index is below `positions.len()`, the
/// attributes are per vertex, `material_ids` is empty or one per triangle. Positions may hold
/// NaN or infinity; the builder drops such triangles and counts them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Triangles as three vertex indices, counter-clockwise when front-facing.
    pub indices: Vec<[u32; 3]>,
    /// Per-vertex normals, if the source had them (shading falls back to flat normals).
    pub normals: Option<Vec<Vec3>>,
    /// Per-vertex texture coordinates (glTF convention: v down), if any.
    pub uvs: Option<Vec<Vec2>>,
    /// Material index per triangle; empty means material 0 everywhere.
    pub material_ids: Vec<u32>,
    /// Per-vertex linear RGBA colours that multiply the material's base colour (glTF
    /// COLOR_0), if any.
    pub colors: Option<Vec<Vec4>>,
    /// Per-vertex tangents for normal maps (glTF TANGENT): XYZ along increasing U, W the
    /// handedness (+1 or -1) that gives the bitangent as `W (normal x tangent)`, if any.
    /// A zero tangent means "none here": shading then takes the triangle's own tangent
    /// from its UVs, as it does for a mesh without tangents; [`Mesh::generate_tangents`]
    /// fills them in from the UVs.
    pub tangents: Option<Vec<Vec4>>,
}

impl Mesh {
    /// Checks the invariants and makes the mesh.
    ///
    /// # Errors
    /// [`MeshError`] when an index, attribute length or material list does not fit.
    pub fn try_new(
        positions: Vec<Vec3>,
        indices: Vec<[u32; 3]>,
        normals: Option<Vec<Vec3>>,
        uvs: Option<Vec<Vec2>>,
        material_ids: Vec<u32>,
    ) -> Result<Mesh, MeshError> {
        let mesh = Mesh {
            positions,
            indices,
            normals,
            uvs,
            material_ids,
            colors: None,
            tangents: None,
        };
        mesh.check()?;
        Ok(mesh)
    }

    /// The mesh with per-vertex colours.
    ///
    /// # Errors
    /// [`MeshError::AttributeLength`] when there is not one colour per vertex.
    pub fn with_colors(mut self, colors: Vec<Vec4>) -> Result<Mesh, MeshError> {
        self.colors = Some(colors);
        self.check()?;
        Ok(self)
    }

    /// The mesh with per-vertex tangents.
    ///
    /// # Errors
    /// [`MeshError::AttributeLength`] when there is not one tangent per vertex.
    pub fn with_tangents(mut self, tangents: Vec<Vec4>) -> Result<Mesh, MeshError> {
        self.tangents = Some(tangents);
        self.check()?;
        Ok(self)
    }

    /// A mesh with positions and triangles only.
    ///
    /// # Errors
    /// [`MeshError::IndexOutOfRange`] for a bad index.
    pub fn from_triangles(positions: Vec<Vec3>, indices: Vec<[u32; 3]>) -> Result<Mesh, MeshError> {
        Self::try_new(positions, indices, None, None, Vec::new())
    }

    /// A mesh of unshared triangles (a "soup"), three positions each.
    pub fn from_soup(triangles: &[[Vec3; 3]]) -> Mesh {
        let positions: Vec<Vec3> = triangles.iter().flatten().copied().collect();
        let indices = (0..triangles.len() as u32)
            .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
            .collect();
        Mesh {
            positions,
            indices,
            ..Default::default()
        }
    }

    /// Re-checks the invariants (after editing the public fields).
    ///
    /// # Errors
    /// The first broken invariant.
    pub fn check(&self) -> Result<(), MeshError> {
        let n = self.positions.len();
        if self.indices.len() >= (1 << 30) {
            return Err(MeshError::TooManyTriangles(self.indices.len()));
        }
        for (t, tri) in self.indices.iter().enumerate() {
            for &i in tri {
                if i as usize >= n {
                    return Err(MeshError::IndexOutOfRange {
                        triangle: t,
                        index: i,
                        vertices: n,
                    });
                }
            }
        }
        for (attribute, len) in [
            ("normals", self.normals.as_ref().map(Vec::len)),
            ("uvs", self.uvs.as_ref().map(Vec::len)),
            ("colors", self.colors.as_ref().map(Vec::len)),
            ("tangents", self.tangents.as_ref().map(Vec::len)),
        ] {
            if let Some(len) = len
                && len != n
            {
                return Err(MeshError::AttributeLength {
                    attribute,
                    len,
                    vertices: n,
                });
            }
        }
        if !self.material_ids.is_empty() && self.material_ids.len() != self.indices.len() {
            return Err(MeshError::MaterialIdsLength {
                len: self.material_ids.len(),
                triangles: self.indices.len(),
            });
        }
        Ok(())
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    /// The three corners of triangle `i`.
    ///
    /// Panics if `i` is out of range (an invariant, not user data).
    pub fn triangle(&self, i: usize) -> [Vec3; 3] {
        let [a, b, c] = self.indices[i];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Material of triangle `i` (0 when the mesh has none).
    pub fn material_of(&self, i: usize) -> u32 {
        self.material_ids.get(i).copied().unwrap_or(0)
    }

    /// Bounds of the finite vertices that triangles use.
    pub fn bounds(&self) -> crate::Aabb {
        let mut b = crate::Aabb::EMPTY;
        for tri in &self.indices {
            for &i in tri {
                let p = self.positions[i as usize];
                if p.is_finite() {
                    b.grow(p);
                }
            }
        }
        b
    }

    /// Fills in the tangents of vertices that have none (no `tangents`, or a zero one) from
    /// the UVs, for normal maps: each vertex sums the `dP/du` and `dP/dv` of its triangles
    /// (Lengyel's method), takes the sum of `dP/du` made perpendicular to its normal, and
    /// the handedness that puts `W (normal x tangent)` along `-dP/dv` (glTF's V runs down the
    /// image), as the shading's per-triangle tangent does. MikkTSpace's splitting of
    /// vertices is not done: a vertex whose sums cancel (mirrored UVs meeting at it) keeps a
    /// zero tangent, which shading replaces by each triangle's own. Without UVs, nothing
    /// changes. Returns the number of vertices filled.
    pub fn generate_tangents(&mut self) -> usize {
        let Some(uvs) = &self.uvs else {
            return 0;
        };
        let n = self.positions.len();
        // A mesh whose attributes do not fit its vertices (see `check`) is left as it is.
        let fits = |len: Option<usize>| len.is_none_or(|l| l == n);
        if uvs.len() != n
            || !fits(self.normals.as_ref().map(Vec::len))
            || !fits(self.tangents.as_ref().map(Vec::len))
        {
            return 0;
        }
        // A mesh whose every vertex has a tangent (zuk's, read from the file) costs no pass.
        if let Some(ts) = &self.tangents
            && ts.iter().all(|t| t.truncate() != Vec3::ZERO)
        {
            return 0;
        }
        let (mut du_sum, mut dv_sum, mut face_n) = (
            vec![Vec3::ZERO; n],
            vec![Vec3::ZERO; n],
            vec![Vec3::ZERO; n],
        );
        // Edges at a power of two near the mesh's size, so that the face normals (squares
        // of it) and their squared lengths stay in f32's range at any size, and are
        // bit for bit the unscaled ones where those did.
        // (Over every finite position: the indices are not checked yet.)
        let mut bounds = crate::Aabb::EMPTY;
        for p in self.positions.iter().filter(|p| p.is_finite()) {
            bounds.grow(*p);
        }
        let unit = crate::power_of_two_scale(bounds.extent().max_element()).unwrap_or(1.0);
        for tri in &self.indices {
            let [a, b, c] = tri.map(|i| i as usize);
            if a >= n || b >= n || c >= n {
                continue;
            }
            let (e1, e2) = (
                (self.positions[b] - self.positions[a]) * unit,
                (self.positions[c] - self.positions[a]) * unit,
            );
            let (du, dv, r) = uv_gradients(e1, e2, uvs[b] - uvs[a], uvs[c] - uvs[a]);
            let (du, dv) = (du / r, dv / r);
            if !(du.is_finite() && dv.is_finite()) {
                continue;
            }
            let ng = e1.cross(e2);
            for v in [a, b, c] {
                du_sum[v] += du;
                dv_sum[v] += dv;
                face_n[v] += ng;
            }
        }
        let tangents = self.tangents.get_or_insert_with(|| vec![Vec4::ZERO; n]);
        let mut filled = 0;
        for v in 0..n {
            if tangents[v].truncate() != Vec3::ZERO {
                continue;
            }
            let vertex_normal = self
                .normals
                .as_ref()
                .map_or(Vec3::ZERO, |ns| ns[v].normalize_or_zero());
            let normal = if vertex_normal != Vec3::ZERO && vertex_normal.is_finite() {
                vertex_normal
            } else {
                face_n[v].normalize_or_zero()
            };
            let t = (du_sum[v] - normal * normal.dot(du_sum[v])).normalize_or_zero();
            if t == Vec3::ZERO || normal == Vec3::ZERO {
                continue;
            }
            tangents[v] = t.extend(tangent_handedness(normal, t, dv_sum[v]));
            filled += 1;
        }
        filled
    }

    /// Appends `other`, transformed by `world_from_object`, with its material ids offset by
    /// `material_offset` (used to flatten a scene into one world-space mesh).
    pub fn append_transformed(
        &mut self,
        other: &Mesh,
        world_from_object: &glam::Affine3A,
        material_offset: u32,
    ) {
        let base = self.positions.len() as u32;
        let had_tris = self.indices.len();
        let had_verts = self.positions.len();
        self.positions.extend(
            other
                .positions
                .iter()
                .map(|p| world_from_object.transform_point3(*p)),
        );
        self.indices.extend(
            other
                .indices
                .iter()
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
        // Normals: use the inverse transpose so non-uniform scale keeps them perpendicular.
        let normal_from_object = world_from_object.matrix3.inverse().transpose();
        let added = other.positions.len();
        append_attribute(
            &mut self.normals,
            &other.normals,
            had_verts,
            added,
            Vec3::ZERO,
            |n| (normal_from_object * n).normalize_or_zero(),
        );
        append_attribute(
            &mut self.uvs,
            &other.uvs,
            had_verts,
            added,
            Vec2::ZERO,
            |t| t,
        );
        // A mesh without colours is white: the base colour as it is.
        append_attribute(
            &mut self.colors,
            &other.colors,
            had_verts,
            added,
            Vec4::ONE,
            |c| c,
        );
        // Tangents are surface directions: they take the transform itself, and a mirroring
        // one flips the handedness (the bitangent comes from the transformed normal).
        let flip = if world_from_object.matrix3.determinant() < 0.0 {
            -1.0
        } else {
            1.0
        };
        append_attribute(
            &mut self.tangents,
            &other.tangents,
            had_verts,
            added,
            Vec4::ZERO,
            |t| {
                let dir = (world_from_object.matrix3 * t.truncate()).normalize_or_zero();
                dir.extend(t.w * flip)
            },
        );
        if !other.material_ids.is_empty() || material_offset != 0 || !self.material_ids.is_empty() {
            if self.material_ids.is_empty() {
                self.material_ids = vec![0; had_tris];
            }
            for i in 0..other.indices.len() {
                self.material_ids
                    .push(other.material_of(i) + material_offset);
            }
        }
    }
}

/// A triangle's gradients in texture space, from its edges `e1 = b - a`, `e2 = c - a` and
/// their UV differences `d1`, `d2`: `(r dP/du, r dP/dv, r)`, with `r` the UV edges'
/// determinant, left for the caller to divide by (after any transform of the two). Where
/// the UVs are degenerate, `r` is zero.
#[inline(always)]
pub fn uv_gradients(e1: Vec3, e2: Vec3, d1: Vec2, d2: Vec2) -> (Vec3, Vec3, f32) {
    let r = d1.x * d2.y - d2.x * d1.y;
    (e1 * d2.y - e2 * d1.y, e2 * d1.x - e1 * d2.x, r)
}

/// The handedness glTF gives tangent `t` at normal `n` where `dP/dv` is `dv`: the `w` that
/// puts the bitangent `w (n x t)` along `-dP/dv`, the normal map's +Y (glTF's V runs down
/// the image).
#[inline(always)]
pub fn tangent_handedness(n: Vec3, t: Vec3, dv: Vec3) -> f32 {
    if n.cross(t).dot(dv) > 0.0 { -1.0 } else { 1.0 }
}

/// Appends `src` (each value through `map`) to the per-vertex attribute `dst` of a mesh that
/// had `had` vertices and gains `added`; a side without the attribute counts as `fill`.
fn append_attribute<T: Copy>(
    dst: &mut Option<Vec<T>>,
    src: &Option<Vec<T>>,
    had: usize,
    added: usize,
    fill: T,
    map: impl Fn(T) -> T,
) {
    match (dst.as_mut(), src) {
        (Some(d), Some(s)) => d.extend(s.iter().map(|&x| map(x))),
        (Some(d), None) => d.extend(std::iter::repeat_n(fill, added)),
        (None, Some(s)) => {
            let mut v = vec![fill; had];
            v.extend(s.iter().map(|&x| map(x)));
            *dst = Some(v);
        }
        (None, None) => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn triangle() -> Mesh {
        Mesh::from_triangles(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]]).unwrap()
    }

    /// Colours must give one entry per vertex, and a mesh appended without colours to one
    /// with them (or the other way round) is white where it had none.
    #[test]
    fn colours_are_per_vertex_and_white_where_a_part_had_none() {
        assert_eq!(
            triangle().with_colors(vec![Vec4::ONE; 2]),
            Err(MeshError::AttributeLength {
                attribute: "colors",
                len: 2,
                vertices: 3
            })
        );
        let red = Vec4::new(1.0, 0.0, 0.0, 1.0);
        let coloured = triangle().with_colors(vec![red; 3]).unwrap();
        let mut a = triangle();
        a.append_transformed(&coloured, &glam::Affine3A::IDENTITY, 0);
        assert_eq!(
            a.colors,
            Some(vec![Vec4::ONE, Vec4::ONE, Vec4::ONE, red, red, red])
        );
        let mut b = coloured.clone();
        b.append_transformed(&triangle(), &glam::Affine3A::IDENTITY, 0);
        assert_eq!(
            b.colors,
            Some(vec![red, red, red, Vec4::ONE, Vec4::ONE, Vec4::ONE])
        );
        assert!(a.check().is_ok() && b.check().is_ok());
    }

    /// Tangents are one per vertex; appended through a placement they turn with it, and
    /// a mirroring placement flips their handedness; a part without them gets zero ("none
    /// here").
    #[test]
    fn tangents_turn_with_their_placement_and_mirrors_flip_their_handedness() {
        assert_eq!(
            triangle().with_tangents(vec![Vec4::X; 4]),
            Err(MeshError::AttributeLength {
                attribute: "tangents",
                len: 4,
                vertices: 3
            })
        );
        let t = Vec4::new(1.0, 0.0, 0.0, 1.0);
        let tangent = triangle().with_tangents(vec![t; 3]).unwrap();
        let turn = glam::Affine3A::from_rotation_z(std::f32::consts::FRAC_PI_2);
        let mirror = glam::Affine3A::from_scale(Vec3::new(-2.0, 1.0, 1.0));
        let mut m = triangle();
        m.append_transformed(&tangent, &turn, 0);
        m.append_transformed(&tangent, &mirror, 0);
        let got = m.tangents.clone().unwrap();
        assert_eq!(&got[..3], &[Vec4::ZERO; 3]);
        for g in &got[3..6] {
            assert!((*g - Vec4::new(0.0, 1.0, 0.0, 1.0)).length() < 1e-6, "{g}");
        }
        assert_eq!(&got[6..], &[Vec4::new(-1.0, 0.0, 0.0, -1.0); 3]);
        assert!(m.check().is_ok());
    }

    /// Generated tangents follow a UV sphere's `dP/du` (longitude) at every vertex off the
    /// poles, perpendicular to the normals, with the handedness that puts `w (n x t)`
    /// toward the image's top (north, decreasing V); tangents a mesh has are kept, a
    /// mirrored mapping flips the handedness, and a mesh without UVs is left alone.
    #[test]
    fn generated_tangents_follow_the_uv_mapping() {
        let (seg, rings) = (24u32, 12u32);
        let (mut pos, mut nrm, mut uv, mut idx) = (vec![], vec![], vec![], vec![]);
        for j in 0..=rings {
            let th = j as f32 / rings as f32 * std::f32::consts::PI;
            for i in 0..=seg {
                let ph = i as f32 / seg as f32 * std::f32::consts::TAU;
                let p = Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin());
                pos.push(p);
                nrm.push(p);
                uv.push(glam::Vec2::new(
                    i as f32 / seg as f32,
                    j as f32 / rings as f32,
                ));
            }
        }
        for j in 0..rings {
            for i in 0..seg {
                let a = j * (seg + 1) + i;
                let b = a + seg + 1;
                idx.push([a, b, a + 1]);
                idx.push([a + 1, b, b + 1]);
            }
        }
        // The same bits at any size, with the vertex normals and with the faces' normals.
        for normals in [Some(nrm.clone()), None] {
            let at = |k: i32| {
                let f = 2f32.powi(k);
                let p = pos.iter().map(|p| *p * f).collect();
                let mut m =
                    Mesh::try_new(p, idx.clone(), normals.clone(), Some(uv.clone()), vec![])
                        .unwrap();
                m.generate_tangents();
                m.tangents.unwrap()
            };
            let reference = at(0);
            for k in [-100, -60, -20, 20, 60, 100, 120] {
                assert!(
                    at(k) == reference,
                    "2^{k}, vertex normals {}",
                    normals.is_some()
                );
            }
        }
        let mut sphere = Mesh::try_new(pos, idx, Some(nrm), Some(uv), vec![]).unwrap();
        let filled = sphere.generate_tangents();
        assert!(sphere.check().is_ok());
        let ts = sphere.tangents.clone().unwrap();
        for j in 1..rings {
            for i in 0..=seg {
                let v = (j * (seg + 1) + i) as usize;
                let ph = i as f32 / seg as f32 * std::f32::consts::TAU;
                let expected = Vec3::new(-ph.sin(), 0.0, ph.cos());
                let t = ts[v].truncate();
                // A seam vertex has triangles on one side only (its tangent is that side's
                // chord, half a segment, 7.5 degrees, off), and the rings next to the poles
                // share lopsided pole triangles.
                let rough = i == 0 || i == seg || j == 1 || j == rings - 1;
                let tolerance = if rough { 0.15 } else { 0.02 };
                assert!(
                    (t - expected).length() < tolerance,
                    "vertex {v}: {t} against {expected}"
                );
                assert!(t.dot(sphere.normals.as_ref().unwrap()[v]).abs() < 1e-5);
                // n x t = dP/dtheta, south: the image's top is north, so w = -1.
                assert_eq!(ts[v].w, -1.0, "vertex {v}");
            }
        }
        assert!(filled >= ((rings - 1) * (seg + 1)) as usize);

        // A quad in z = 0 facing +z, U along +x and V along -y: w = +1; U mirrored: -1.
        let quad = |mirror: bool| {
            let u = |x: f32| if mirror { 1.0 - x } else { x };
            Mesh::try_new(
                vec![Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y],
                vec![[0, 1, 2], [0, 2, 3]],
                Some(vec![Vec3::Z; 4]),
                Some(vec![
                    glam::Vec2::new(u(0.0), 1.0),
                    glam::Vec2::new(u(1.0), 1.0),
                    glam::Vec2::new(u(1.0), 0.0),
                    glam::Vec2::new(u(0.0), 0.0),
                ]),
                vec![],
            )
            .unwrap()
        };
        for (mirror, t) in [
            (false, Vec4::new(1.0, 0.0, 0.0, 1.0)),
            (true, Vec4::new(-1.0, 0.0, 0.0, -1.0)),
        ] {
            let mut q = quad(mirror);
            assert_eq!(q.generate_tangents(), 4);
            for g in q.tangents.unwrap() {
                assert!((g - t).length() < 1e-6, "mirror {mirror}: {g}");
            }
        }
        // Tangents the mesh has stay; only the zero one is filled.
        let mut q = quad(false);
        let given = Vec4::new(0.0, 1.0, 0.0, -1.0);
        q.tangents = Some(vec![given, given, given, Vec4::ZERO]);
        assert_eq!(q.generate_tangents(), 1);
        assert_eq!(&q.tangents.as_ref().unwrap()[..3], &[given; 3]);
        let mut bare = triangle();
        assert_eq!(bare.generate_tangents(), 0);
        assert_eq!(bare.tangents, None);
    }
}

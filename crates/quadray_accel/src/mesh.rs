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
    /// from its UVs, as it does for a mesh without tangents.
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
}

//! Reading a glTF document into plain scene data.

use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use base64::Engine;
use glam::{Affine3A, Mat4, Vec2, Vec3, Vec4};
use gltf::accessor::{DataType, Dimensions};
use quadray_accel::{Aabb, Mesh};
use quadray_kernel::{Camera, SceneError};
use quadray_shade::{
    AlphaMode, Filter, Image, Light, LightError, LightKind, MAX_TEXTURE_SIDE, Material, Sampler,
    Texture, UvTransform, Wrap,
};

use crate::{GltfError, GltfErrorKind as K};

/// Extensions quadray reads: a file may require them and still load. Others a file only
/// uses are ignored with a warning.
const SUPPORTED_REQUIRED: &[&str] = &[
    "KHR_lights_punctual",
    "KHR_materials_transmission",
    "KHR_materials_ior",
    "KHR_materials_emissive_strength",
    "KHR_texture_transform",
    "KHR_mesh_quantization",
    "KHR_materials_unlit",
];

/// Deepest node hierarchy accepted; deeper (or cyclic) graphs are refused.
const MAX_NODE_DEPTH: usize = 128;

/// Loader settings.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadOptions {
    /// Follow URIs that leave the file's folder (`../x.bin`, absolute paths). Off by
    /// default: a downloaded scene must not read the rest of the disk.
    pub allow_outside_uris: bool,
    /// Largest buffer accepted, in bytes.
    pub max_buffer_bytes: u64,
    /// Largest texture side accepted, in texels.
    pub max_texture_side: u32,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            allow_outside_uris: false,
            max_buffer_bytes: 4 << 30,
            max_texture_side: MAX_TEXTURE_SIDE,
        }
    }
}

/// One placement of a mesh, from a node of the default scene.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshInstance {
    /// Index into [`GltfScene::meshes`].
    pub mesh: usize,
    /// The node's world transform (composed down the hierarchy).
    pub world_from_object: Affine3A,
    /// Node name, if any.
    pub name: Option<String>,
}

/// A camera from the file.
#[derive(Clone, Debug, PartialEq)]
pub struct GltfCamera {
    /// The pinhole camera (orthographic cameras are skipped).
    pub camera: Camera,
    /// The file's aspect ratio, if it gives one.
    pub aspect: Option<f32>,
    /// Camera name, if any.
    pub name: Option<String>,
}

/// A loaded scene: plain data, no trees yet.
#[derive(Clone, Debug, Default)]
pub struct GltfScene {
    /// Meshes in object space, one per glTF mesh (its primitives merged; material ids
    /// index [`GltfScene::materials`]).
    pub meshes: Vec<Mesh>,
    /// Placements of meshes by the default scene's nodes.
    pub instances: Vec<MeshInstance>,
    /// Materials; the last one is the default for primitives without a material.
    pub materials: Vec<Material>,
    /// Textures.
    pub textures: Vec<Texture>,
    /// Lights in world space.
    pub lights: Vec<Light>,
    /// Perspective cameras in world space.
    pub cameras: Vec<GltfCamera>,
    /// Things skipped while loading (points and lines, orthographic cameras, ...).
    pub warnings: Vec<String>,
}

impl GltfScene {
    /// Checks what the loader guarantees and edits of the public fields can break: every
    /// mesh passes [`Mesh::check`] and every instance names a mesh of the scene. The
    /// other methods assume both (they index meshes by instance).
    ///
    /// # Errors
    /// [`SceneError::BadMesh`] or [`SceneError::MeshOutOfRange`], the first found.
    pub fn check(&self) -> Result<(), SceneError> {
        for (mesh, m) in self.meshes.iter().enumerate() {
            m.check()
                .map_err(|error| SceneError::BadMesh { mesh, error })?;
        }
        let meshes = self.meshes.len();
        match self.instances.iter().position(|i| i.mesh >= meshes) {
            Some(instance) => Err(SceneError::MeshOutOfRange {
                instance,
                mesh: self.instances[instance].mesh,
                meshes,
            }),
            None => Ok(()),
        }
    }

    /// Triangles of every instance.
    pub fn triangle_count(&self) -> usize {
        self.instances
            .iter()
            .map(|i| self.meshes[i.mesh].triangle_count())
            .sum()
    }

    /// World-space bounds of every instance.
    pub fn bounds(&self) -> Aabb {
        let mut b = Aabb::EMPTY;
        for i in &self.instances {
            b = b.union(
                &self.meshes[i.mesh]
                    .bounds()
                    .transformed(&i.world_from_object),
            );
        }
        b
    }

    /// All instances as one world-space mesh (for a single-level tree).
    pub fn flatten(&self) -> Mesh {
        let mut m = Mesh::default();
        for i in &self.instances {
            m.append_transformed(&self.meshes[i.mesh], &i.world_from_object, 0);
        }
        if m.material_ids.is_empty() && m.triangle_count() > 0 {
            m.material_ids = vec![0; m.triangle_count()];
        }
        m
    }
}

/// Loads a `.gltf` or `.glb` file with default options.
///
/// # Errors
/// [`GltfError`] naming the file and the problem: unreadable, malformed, an unsupported
/// required extension, out-of-bounds data, a refused URI, an undecodable texture.
pub fn load(path: impl AsRef<Path>) -> Result<GltfScene, GltfError> {
    load_with(path.as_ref(), &LoadOptions::default())
}

/// Loads a file with the given options.
///
/// # Errors
/// As [`load`].
pub fn load_with(path: &Path, opts: &LoadOptions) -> Result<GltfScene, GltfError> {
    let bytes = std::fs::read(path).map_err(|e| GltfError {
        path: path.to_path_buf(),
        kind: K::Io(e),
    })?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    load_from_slice(&bytes, Some(&base), path, opts)
}

/// Loads a document held in memory. `base` is the folder its relative URIs resolve in
/// (`None`: only embedded data and `data:` URIs are allowed); `name` names it in errors.
///
/// # Errors
/// As [`load`].
pub fn load_from_slice(
    bytes: &[u8],
    base: Option<&Path>,
    name: &Path,
    opts: &LoadOptions,
) -> Result<GltfScene, GltfError> {
    let err = |kind| GltfError {
        path: name.to_path_buf(),
        kind,
    };
    // Last line of defence: a panic inside the third-party parser on input nobody
    // anticipated becomes an error for this file, never a crash of the host app.
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        Loader {
            base,
            opts,
            warnings: Vec::new(),
            quantized: false,
            data_textures: HashMap::new(),
        }
        .run(bytes)
    })) {
        Ok(r) => r.map_err(err),
        Err(p) => {
            let m = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            Err(err(K::Malformed(format!("the parser panicked: {m}"))))
        }
    }
}

use gltf::json::extensions::texture::TextureTransform as TextureTransformJson;

/// A texture reference's KHR_texture_transform, as the extension spells it.
struct UvRef {
    offset: [f32; 2],
    rotation: f32,
    scale: [f32; 2],
    tex_coord: Option<u32>,
}

struct Loader<'a> {
    base: Option<&'a Path>,
    opts: &'a LoadOptions,
    warnings: Vec<String>,
    /// The file uses KHR_mesh_quantization: vertex attributes may be integers.
    quantized: bool,
    /// For a texture that is both a colour map and a data (normal, occlusion or
    /// metallic-roughness) map, the
    /// entry of `textures` that reads its image as data.
    data_textures: HashMap<usize, usize>,
}

fn malformed(e: gltf::Error) -> K {
    match e {
        gltf::Error::Io(e) => K::Io(e),
        e => K::Malformed(e.to_string()),
    }
}

impl Loader<'_> {
    fn run(mut self, bytes: &[u8]) -> Result<GltfScene, K> {
        // Step 1: parse, check required extensions before the validator rejects them
        // with a less specific message, then validate.
        let unchecked = gltf::Gltf::from_slice_without_validation(bytes).map_err(malformed)?;
        for ext in unchecked.extensions_required() {
            if !SUPPORTED_REQUIRED.contains(&ext) {
                return Err(K::UnsupportedExtension(ext.to_string()));
            }
        }
        // KHR_mesh_quantization has no JSON of its own for gltf-json to parse, which
        // refuses it as required: it is checked above and taken off the list validated.
        let gltf::Gltf { document, blob } = unchecked;
        let mut json = document.into_json();
        json.extensions_required
            .retain(|e| e != "KHR_mesh_quantization");
        check_what_the_validator_indexes(&json)?;
        let gltf = gltf::Gltf {
            document: gltf::Document::from_json(json).map_err(malformed)?,
            blob,
        };
        let doc = &gltf.document;
        self.quantized = doc.extensions_used().any(|e| e == "KHR_mesh_quantization");
        // An extension the file uses but does not require loads without it: say so, since
        // the scene then looks other than its author meant.
        for ext in doc.extensions_used() {
            if !SUPPORTED_REQUIRED.contains(&ext) {
                self.warnings
                    .push(format!("extension {ext} is used by the file but ignored"));
            }
        }
        check_what_the_parser_unwraps(doc.as_json())?;

        // Step 2: buffers.
        let mut buffers = Vec::new();
        for b in doc.buffers() {
            let declared = b.length() as u64;
            if declared > self.opts.max_buffer_bytes {
                return Err(K::BufferSize(format!(
                    "buffer {} declares {declared} bytes, over the limit",
                    b.index()
                )));
            }
            let data = match b.source() {
                gltf::buffer::Source::Bin => {
                    let blob = gltf.blob.as_deref().ok_or_else(|| {
                        K::Malformed(format!(
                            "buffer {} names a missing GLB BIN chunk",
                            b.index()
                        ))
                    })?;
                    blob.to_vec()
                }
                gltf::buffer::Source::Uri(uri) => self.read_uri(uri, declared)?,
            };
            if (data.len() as u64) < declared {
                return Err(K::BufferSize(format!(
                    "buffer {} declares {declared} bytes but holds {}",
                    b.index(),
                    data.len()
                )));
            }
            buffers.push(data);
        }

        // Step 3: textures and materials. Each image a texture uses is decoded once per
        // way it is read: as colour (sRGB), or as data for a normal, occlusion or
        // metallic-roughness map.
        let data_maps: Vec<usize> = doc
            .materials()
            .flat_map(|m| {
                [
                    m.normal_texture().map(|n| n.texture().index()),
                    m.occlusion_texture().map(|o| o.texture().index()),
                    m.pbr_metallic_roughness()
                        .metallic_roughness_texture()
                        .map(|i| i.texture().index()),
                ]
            })
            .flatten()
            .collect();
        let colour_maps: Vec<usize> = doc
            .materials()
            .flat_map(|m| {
                let pbr = m.pbr_metallic_roughness();
                [
                    pbr.base_color_texture().map(|i| i.texture().index()),
                    m.emissive_texture().map(|i| i.texture().index()),
                ]
            })
            .flatten()
            .collect();
        // A texture is read as data when data is all it is used as; one used both ways is
        // read both ways.
        let as_data =
            |t: &gltf::Texture| data_maps.contains(&t.index()) && !colour_maps.contains(&t.index());
        let both_ways =
            |t: &gltf::Texture| data_maps.contains(&t.index()) && colour_maps.contains(&t.index());
        let mut used: Vec<(gltf::Image, bool)> = Vec::new();
        for t in doc.textures() {
            let reads: &[bool] = if both_ways(&t) {
                &[false, true]
            } else {
                &[as_data(&t)]
            };
            for &data in reads {
                if !used
                    .iter()
                    .any(|(i, d)| i.index() == t.source().index() && *d == data)
                {
                    used.push((t.source(), data));
                }
            }
        }
        // `used` is in the order the textures first name them, so the first error in it
        // is the one that the first failing texture would meet.
        let mut images: HashMap<(usize, bool), Arc<Image>> = HashMap::new();
        for ((img, data), decoded) in used.iter().zip(self.decode_images(&used, &buffers)) {
            images.insert((img.index(), *data), decoded?);
        }
        let mut textures = Vec::new();
        // Textures read both ways get their data copy after the file's own entries.
        let mut data_copies: Vec<(usize, Arc<Image>)> = Vec::new();
        for t in doc.textures() {
            let Some(image) = images.get(&(t.source().index(), as_data(&t))).cloned() else {
                unreachable!("every texture's image is in `used`");
            };
            if both_ways(&t) {
                let Some(data) = images.get(&(t.source().index(), true)).cloned() else {
                    unreachable!("a data map's image is in `used`");
                };
                data_copies.push((t.index(), data));
            }
            let s = t.sampler();
            let wrap = |w: gltf::texture::WrappingMode| match w {
                gltf::texture::WrappingMode::ClampToEdge => Wrap::ClampToEdge,
                gltf::texture::WrappingMode::MirroredRepeat => Wrap::MirroredRepeat,
                gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
            };
            let filter = match s.mag_filter() {
                Some(gltf::texture::MagFilter::Nearest) => Filter::Nearest,
                _ => Filter::Linear,
            };
            textures.push(Texture {
                image,
                sampler: Sampler {
                    wrap_u: wrap(s.wrap_s()),
                    wrap_v: wrap(s.wrap_t()),
                    filter,
                },
                uv_transform: None,
            });
        }
        for (index, image) in data_copies {
            let copy = Texture {
                image,
                ..textures[index].clone()
            };
            self.data_textures.insert(index, textures.len());
            textures.push(copy);
        }
        // A texture read through a KHR_texture_transform is an entry of its own (the image
        // shared), one per texture and transform.
        let mut transformed = HashMap::new();
        let mut materials: Vec<Material> = doc
            .materials()
            .map(|m| self.material(&m, &mut textures, &mut transformed))
            .collect();
        let default_material = materials.len() as u32;
        materials.push(Material {
            name: "default".into(),
            ..Default::default()
        });

        // Step 4: meshes, primitives merged. A normal-mapped mesh without (some) tangents
        // gets them from its UVs, as glTF asks of a loader.
        let mut meshes = Vec::new();
        for m in doc.meshes() {
            let mut mesh = self.mesh(&m, &buffers, default_material)?;
            let mapped = |id: &u32| {
                materials
                    .get(*id as usize)
                    .is_some_and(|m| m.normal_texture.is_some())
            };
            if mesh.material_ids.iter().any(mapped) {
                mesh.generate_tangents();
            }
            meshes.push(mesh);
        }

        // Step 5: walk the default scene's node graph.
        let mut scene = GltfScene {
            meshes,
            materials,
            textures,
            ..Default::default()
        };
        let root_scene = doc.default_scene().or_else(|| doc.scenes().next());
        if let Some(s) = root_scene {
            let mut stack: Vec<(gltf::Node, Mat4, usize)> =
                s.nodes().map(|n| (n, Mat4::IDENTITY, 0)).collect();
            while let Some((node, parent, depth)) = stack.pop() {
                if depth > MAX_NODE_DEPTH {
                    return Err(K::NodeGraph(format!(
                        "node {} is deeper than {MAX_NODE_DEPTH} levels (a cycle?)",
                        node.index()
                    )));
                }
                let local = Mat4::from_cols_array_2d(&node.transform().matrix());
                let world = parent * local;
                if !world.is_finite() {
                    return Err(K::NodeGraph(format!(
                        "node {} has a non-finite transform",
                        node.index()
                    )));
                }
                let affine = Affine3A::from_mat4(world);
                if let Some(m) = node.mesh() {
                    if affine.matrix3.determinant() == 0.0 {
                        self.warnings.push(format!(
                            "node {}: zero-scale transform, mesh skipped",
                            node.index()
                        ));
                    } else {
                        scene.instances.push(MeshInstance {
                            mesh: m.index(),
                            world_from_object: affine,
                            name: node.name().map(String::from),
                        });
                    }
                }
                if let Some(l) = node.light() {
                    let placed = light(&l, &affine);
                    match placed.check() {
                        Ok(()) => scene.lights.push(placed),
                        // A zero-scale node leaves no direction: skipped, as its meshes are.
                        Err(LightError::BadDirection) => self.warnings.push(format!(
                            "node {}: zero-scale transform, light {} skipped",
                            node.index(),
                            l.index()
                        )),
                        Err(error) => {
                            return Err(K::BadLight {
                                light: l.index(),
                                error,
                            });
                        }
                    }
                }
                if let Some(c) = node.camera() {
                    match c.projection() {
                        gltf::camera::Projection::Perspective(p) => {
                            let eye = affine.transform_point3(Vec3::ZERO);
                            let fwd = affine.transform_vector3(Vec3::NEG_Z).normalize_or_zero();
                            let up = affine.transform_vector3(Vec3::Y).normalize_or_zero();
                            let vfov_deg = p.yfov().to_degrees();
                            if fwd != Vec3::ZERO
                                && up != Vec3::ZERO
                                && vfov_deg > 0.0
                                && vfov_deg < 180.0
                            {
                                scene.cameras.push(GltfCamera {
                                    camera: Camera {
                                        eye,
                                        target: eye + fwd,
                                        up,
                                        vfov_deg,
                                    },
                                    aspect: p.aspect_ratio(),
                                    name: c.name().map(String::from),
                                });
                            } else {
                                self.warnings
                                    .push(format!("camera {}: degenerate, skipped", c.index()));
                            }
                        }
                        gltf::camera::Projection::Orthographic(_) => {
                            self.warnings
                                .push(format!("camera {}: orthographic, skipped", c.index()));
                        }
                    }
                }
                for child in node.children() {
                    stack.push((child, world, depth + 1));
                }
            }
        }
        scene.warnings = self.warnings;
        Ok(scene)
    }

    fn read_uri(&self, uri: &str, declared: u64) -> Result<Vec<u8>, K> {
        if let Some(rest) = uri.strip_prefix("data:") {
            let Some((_, payload)) = rest.split_once(";base64,") else {
                return Err(K::RefusedUri("data: URI without base64 payload".into()));
            };
            // Bound the decode by what was declared (base64 is 4/3 the size).
            if payload.len() as u64 / 4 * 3 > self.opts.max_buffer_bytes.max(declared) + 3 {
                return Err(K::BufferSize("data: URI larger than the limit".into()));
            }
            return base64::engine::general_purpose::STANDARD
                .decode(payload)
                .map_err(|e| K::Malformed(format!("bad base64 in data: URI: {e}")));
        }
        let path = self.resolve(uri)?;
        let meta = std::fs::metadata(&path).map_err(K::Io)?;
        if meta.len() > self.opts.max_buffer_bytes {
            return Err(K::BufferSize(format!(
                "{} is {} bytes, over the limit",
                path.display(),
                meta.len()
            )));
        }
        std::fs::read(&path).map_err(K::Io)
    }

    /// A relative URI inside the base folder; anything else is refused unless allowed.
    fn resolve(&self, uri: &str) -> Result<PathBuf, K> {
        let decoded = percent_decode(uri)
            .ok_or_else(|| K::RefusedUri(format!("{uri}: bad percent-encoding")))?;
        if decoded.contains("://") || decoded.starts_with("file:") {
            return Err(K::RefusedUri(format!(
                "{uri}: only relative paths and data: URIs are read"
            )));
        }
        let rel = Path::new(&decoded);
        let Some(base) = self.base else {
            return Err(K::RefusedUri(format!("{uri}: no folder to resolve it in")));
        };
        let escapes = rel.is_absolute()
            || rel.components().any(|c| {
                matches!(
                    c,
                    Component::ParentDir | Component::RootDir | Component::Prefix(_)
                )
            });
        if escapes && !self.opts.allow_outside_uris {
            return Err(K::RefusedUri(format!(
                "{uri}: points outside the scene's folder"
            )));
        }
        let path = base.join(rel);
        if !self.opts.allow_outside_uris {
            // Symbolic links must not lead out either.
            if let (Ok(b), Ok(p)) = (base.canonicalize(), path.canonicalize())
                && !p.starts_with(&b)
            {
                return Err(K::RefusedUri(format!(
                    "{uri}: resolves outside the scene's folder"
                )));
            }
        }
        Ok(path)
    }

    /// [`Self::decode_image`] of each of `images`, in order, on as many threads as the
    /// machine has: decoding and the mip chains are most of a textured scene's load.
    fn decode_images(
        &self,
        images: &[(gltf::Image, bool)],
        buffers: &[Vec<u8>],
    ) -> Vec<Result<Arc<Image>, K>> {
        let decode = |(img, data): &(gltf::Image, bool)| {
            self.decode_image(img, *data, buffers).map(Arc::new)
        };
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(images.len());
        let next = std::sync::atomic::AtomicUsize::new(0);
        let work = || {
            let mut mine = Vec::new();
            loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(img) = images.get(k) else { break mine };
                mine.push((k, decode(img)));
            }
        };
        let mut decoded: Vec<(usize, Result<Arc<Image>, K>)> = std::thread::scope(|s| {
            // This thread decodes too (alone on one core or for one image); a helper the
            // system cannot start leaves its share to the others.
            let helpers: Vec<_> = (1..threads)
                .filter_map(|_| std::thread::Builder::new().spawn_scoped(s, work).ok())
                .collect();
            let mut all = work();
            for h in helpers {
                // A decoder's panic goes on in this thread, where `load_from_slice`'s
                // catch turns it into an error for this file.
                all.extend(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
            }
            all
        });
        decoded.sort_by_key(|(k, _)| *k);
        decoded.into_iter().map(|(_, r)| r).collect()
    }

    /// Image `img` decoded as colour, or with `data` as the raw values of a normal map.
    fn decode_image(&self, img: &gltf::Image, data: bool, buffers: &[Vec<u8>]) -> Result<Image, K> {
        let owned;
        let bytes: &[u8] = match img.source() {
            gltf::image::Source::View { view, .. } => view_bytes(&view, buffers)?,
            gltf::image::Source::Uri { uri, .. } => {
                owned = self.read_uri(uri, 0).map_err(|e| match e {
                    K::Io(io) => K::Image(format!("image {} ({uri}): {io}", img.index())),
                    other => other,
                })?;
                &owned
            }
        };
        let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| K::Image(format!("image {}: {e}", img.index())))?;
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(self.opts.max_texture_side);
        limits.max_image_height = Some(self.opts.max_texture_side);
        limits.max_alloc = Some(1 << 30);
        reader.limits(limits);
        let decoded = reader
            .decode()
            .map_err(|e| K::Image(format!("image {}: {e}", img.index())))?;
        let rgba = decoded.to_rgba8();
        let make = if data {
            Image::from_unorm8
        } else {
            Image::from_srgb8
        };
        make(rgba.width(), rgba.height(), rgba.as_raw())
            .map_err(|e| K::Image(format!("image {}: {e}", img.index())))
    }

    fn material(
        &mut self,
        m: &gltf::Material,
        textures: &mut Vec<Texture>,
        transformed: &mut HashMap<(usize, [u32; 6]), usize>,
    ) -> Material {
        let pbr = m.pbr_metallic_roughness();
        let base_color_texture = pbr
            .base_color_texture()
            .map(|info| self.texture_ref(m, &info, false, textures, transformed));
        let emissive_texture = m
            .emissive_texture()
            .map(|info| self.texture_ref(m, &info, false, textures, transformed));
        let metallic_roughness_texture = pbr
            .metallic_roughness_texture()
            .map(|info| self.texture_ref(m, &info, true, textures, transformed));
        // The two data maps whose references `gltf` gives types of their own: each as
        // (texture, UV set, KHR_texture_transform JSON).
        let (normal, occlusion) = (m.normal_texture(), m.occlusion_texture());
        const TRANSFORM: &str = "KHR_texture_transform";
        let [normal_texture, occlusion_texture] = [
            normal.as_ref().map(|n| {
                (
                    n.texture().index(),
                    n.tex_coord(),
                    n.extension_value(TRANSFORM),
                )
            }),
            occlusion.as_ref().map(|o| {
                (
                    o.texture().index(),
                    o.tex_coord(),
                    o.extension_value(TRANSFORM),
                )
            }),
        ]
        .map(|map| {
            map.map(|(index, tex_coord, transform)| {
                self.data_entry(m, index, tex_coord, transform, textures, transformed)
            })
        });
        let alpha_mode = match m.alpha_mode() {
            gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
            gltf::material::AlphaMode::Mask => AlphaMode::Mask(m.alpha_cutoff().unwrap_or(0.5)),
            gltf::material::AlphaMode::Blend => AlphaMode::Blend,
        };
        let material = Material {
            name: m.name().unwrap_or_default().to_string(),
            base_color: Vec4::from_array(pbr.base_color_factor()),
            base_color_texture,
            metallic: pbr.metallic_factor(),
            roughness: pbr.roughness_factor(),
            metallic_roughness_texture,
            emissive: Vec3::from_array(m.emissive_factor()) * m.emissive_strength().unwrap_or(1.0),
            emissive_texture,
            normal_texture,
            normal_scale: normal.as_ref().map_or(1.0, |n| n.scale()),
            occlusion_texture,
            occlusion_strength: occlusion.as_ref().map_or(1.0, |o| o.strength()),
            alpha_mode,
            transmission: m
                .transmission()
                .map(|t| t.transmission_factor())
                .unwrap_or(0.0),
            ior: m.ior().unwrap_or(1.5),
            double_sided: m.double_sided(),
        };
        if m.unlit() { unlit(material) } else { material }
    }

    /// The index in `textures` of what `info` reads: its texture (its data copy when
    /// `data` asks for one and the texture is also a colour map), or a copy of that with
    /// the KHR_texture_transform of `info` (made once per texture and transform).
    fn texture_ref(
        &mut self,
        m: &gltf::Material,
        info: &gltf::texture::Info,
        data: bool,
        textures: &mut Vec<Texture>,
        transformed: &mut HashMap<(usize, [u32; 6]), usize>,
    ) -> usize {
        let index = info.texture().index();
        let entry = if data { self.data_copy(index) } else { index };
        let transform = info.texture_transform().map(|t| {
            Ok(UvRef {
                offset: t.offset(),
                rotation: t.rotation(),
                scale: t.scale(),
                tex_coord: t.tex_coord(),
            })
        });
        self.texture_entry(m, entry, info.tex_coord(), transform, textures, transformed)
    }

    /// The entry of `textures` that reads texture `index` as data: its data copy when the
    /// texture is also a colour map, else the texture itself.
    fn data_copy(&self, index: usize) -> usize {
        self.data_textures.get(&index).copied().unwrap_or(index)
    }

    /// [`Self::texture_entry`] for a normal or occlusion map of texture `index`: its data
    /// copy when the texture is also a colour map, and the KHR_texture_transform JSON,
    /// which `gltf` reads on neither, parsed here.
    fn data_entry(
        &mut self,
        m: &gltf::Material,
        index: usize,
        tex_coord: u32,
        transform: Option<&gltf::json::Value>,
        textures: &mut Vec<Texture>,
        transformed: &mut HashMap<(usize, [u32; 6]), usize>,
    ) -> usize {
        let entry = self.data_copy(index);
        let transform = transform.map(|v| {
            gltf::json::deserialize::from_value::<TextureTransformJson>(v.clone())
                .map(|t| UvRef {
                    offset: t.offset.0,
                    rotation: t.rotation.0,
                    scale: t.scale.0,
                    tex_coord: t.tex_coord,
                })
                .map_err(|e| e.to_string())
        });
        self.texture_entry(m, entry, tex_coord, transform, textures, transformed)
    }

    /// [`Self::texture_ref`] for entry `index` of `textures`, read through `tex_coord`
    /// and `transform` (a normal map's reference is a type of its own in `gltf`).
    fn texture_entry(
        &mut self,
        m: &gltf::Material,
        index: usize,
        tex_coord: u32,
        transform: Option<Result<UvRef, String>>,
        textures: &mut Vec<Texture>,
        transformed: &mut HashMap<(usize, [u32; 6]), usize>,
    ) -> usize {
        let transform = match transform {
            Some(Err(e)) => {
                self.warnings.push(format!(
                    "material {:?}: texture {index} has an unreadable KHR_texture_transform ({e}), ignored",
                    m.name()
                ));
                None
            }
            Some(Ok(t)) => Some(t),
            None => None,
        };
        let tex_coord = transform
            .as_ref()
            .and_then(|t| t.tex_coord)
            .unwrap_or(tex_coord);
        if tex_coord != 0 {
            self.warnings.push(format!(
                "material {:?}: texture uses TEXCOORD_{tex_coord}, read as TEXCOORD_0",
                m.name()
            ));
        }
        let Some(t) = transform else {
            return index;
        };
        let uv = UvTransform::from_offset_rotation_scale(
            Vec2::from_array(t.offset),
            t.rotation,
            Vec2::from_array(t.scale),
        );
        if !uv.rows.iter().flatten().all(|x| x.is_finite()) {
            self.warnings.push(format!(
                "material {:?}: texture {index} has a non-finite KHR_texture_transform, ignored",
                m.name()
            ));
            return index;
        }
        let Some(mut copy) = textures.get(index).cloned() else {
            return index;
        };
        let [r0, r1] = uv.rows;
        let key = (
            index,
            [r0[0], r0[1], r0[2], r1[0], r1[1], r1[2]].map(f32::to_bits),
        );
        *transformed.entry(key).or_insert_with(|| {
            copy.uv_transform = Some(uv);
            textures.push(copy);
            textures.len() - 1
        })
    }

    fn mesh(
        &mut self,
        m: &gltf::Mesh,
        buffers: &[Vec<u8>],
        default_material: u32,
    ) -> Result<Mesh, K> {
        let mesh_name = m
            .name()
            .map(String::from)
            .unwrap_or_else(|| m.index().to_string());
        let mut out = Mesh::default();
        let mut normals: Vec<Vec3> = Vec::new();
        let mut uvs: Vec<Vec2> = Vec::new();
        let mut colors: Vec<Vec4> = Vec::new();
        let mut tangents: Vec<Vec4> = Vec::new();
        let (mut any_normals, mut any_uvs, mut any_colors) = (false, false, false);
        let mut any_tangents = false;
        for p in m.primitives() {
            let mode = p.mode();
            if !matches!(
                mode,
                gltf::mesh::Mode::Triangles
                    | gltf::mesh::Mode::TriangleStrip
                    | gltf::mesh::Mode::TriangleFan
            ) {
                self.warnings.push(format!(
                    "mesh {mesh_name}: primitive of mode {mode:?} skipped"
                ));
                continue;
            }
            let Some(pos_acc) = p.get(&gltf::Semantic::Positions) else {
                self.warnings.push(format!(
                    "mesh {mesh_name}: primitive without POSITION skipped"
                ));
                continue;
            };
            let positions = read_vec3(&pos_acc, buffers, "POSITION", self.quantized)?;
            let nv = positions.len();
            let prim_normals = match p.get(&gltf::Semantic::Normals) {
                Some(a) => Some(read_vec3(&a, buffers, "NORMAL", self.quantized)?),
                None => None,
            };
            let prim_uvs = match p.get(&gltf::Semantic::TexCoords(0)) {
                Some(a) => Some(read_vec2(&a, buffers, self.quantized)?),
                None => None,
            };
            let prim_colors = match p.get(&gltf::Semantic::Colors(0)) {
                Some(a) => Some(read_color(&a, buffers)?),
                None => None,
            };
            let prim_tangents = match p.get(&gltf::Semantic::Tangents) {
                Some(a) => Some(read_tangent(&a, buffers, self.quantized)?),
                None => None,
            };
            for (attr, len) in [
                ("NORMAL", prim_normals.as_ref().map(Vec::len)),
                ("TEXCOORD_0", prim_uvs.as_ref().map(Vec::len)),
                ("COLOR_0", prim_colors.as_ref().map(Vec::len)),
                ("TANGENT", prim_tangents.as_ref().map(Vec::len)),
            ] {
                if let Some(len) = len
                    && len != nv
                {
                    return Err(K::Malformed(format!(
                        "mesh {mesh_name}: {attr} has {len} entries for {nv} positions"
                    )));
                }
            }
            let list: Vec<u32> = match p.indices() {
                Some(a) => read_indices(&a, buffers)?,
                None => (0..nv as u32).collect(),
            };
            let tris = assemble(&list, mode);
            let base = out.positions.len() as u32;
            for t in &tris {
                for &i in t {
                    if i as usize >= nv {
                        return Err(K::IndexOutOfRange {
                            mesh: mesh_name.clone(),
                            index: i,
                            vertices: nv,
                        });
                    }
                }
            }
            let material = p
                .material()
                .index()
                .map(|i| i as u32)
                .unwrap_or(default_material);
            out.positions.extend_from_slice(&positions);
            out.indices
                .extend(tris.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
            out.material_ids
                .extend(std::iter::repeat_n(material, tris.len()));
            any_normals |= prim_normals.is_some();
            any_uvs |= prim_uvs.is_some();
            any_colors |= prim_colors.is_some();
            normals.extend(prim_normals.unwrap_or_else(|| vec![Vec3::ZERO; nv]));
            uvs.extend(prim_uvs.unwrap_or_else(|| vec![Vec2::ZERO; nv]));
            // A primitive without colours is white: its base colour as it is.
            colors.extend(prim_colors.unwrap_or_else(|| vec![Vec4::ONE; nv]));
            // A zero tangent means "none here": shading takes the triangle's from its UVs.
            any_tangents |= prim_tangents.is_some();
            tangents.extend(prim_tangents.unwrap_or_else(|| vec![Vec4::ZERO; nv]));
        }
        // A zero normal means "none here": shading uses the flat normal.
        out.normals = any_normals.then_some(normals);
        out.uvs = any_uvs.then_some(uvs);
        out.colors = any_colors.then_some(colors);
        out.tangents = any_tangents.then_some(tangents);
        out.check()
            .map_err(|e| K::Malformed(format!("mesh {mesh_name}: {e}")))?;
        Ok(out)
    }
}

/// A KHR_materials_unlit material as quadray's shading draws it: the base colour (times
/// its texture) emitted, and no light reflected, refracted or scattered. The base colour
/// keeps its alpha, so alpha modes still apply. Vertex colours, which multiply the
/// reflected colour, do not tint it.
fn unlit(m: Material) -> Material {
    Material {
        emissive: m.base_color.truncate(),
        emissive_texture: m.base_color_texture,
        base_color: Vec4::new(0.0, 0.0, 0.0, m.base_color.w),
        metallic: 0.0,
        roughness: 1.0,
        transmission: 0.0,
        // No light is reflected, so there is nothing for a normal map to tilt, no ambient
        // light for an occlusion map to dim, and no mirror for a metallic-roughness map.
        normal_texture: None,
        occlusion_texture: None,
        metallic_roughness_texture: None,
        ..m
    }
}

/// The `gltf` crate's accessors unwrap fields its validator does not check; refuse such
/// files here, before any accessor runs (found by the fuzz test).
/// `gltf-json`'s validator reads every primitive's POSITION accessor, for its `min` and
/// `max`, without a bounds check: an index past the accessors panics inside it, which
/// `load_from_slice` could only report as "the parser panicked".
fn check_what_the_validator_indexes(root: &gltf::json::Root) -> Result<(), K> {
    use gltf::json::mesh::Semantic;
    use gltf::json::validation::Checked;
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            if let Some(a) = prim.attributes.get(&Checked::Valid(Semantic::Positions))
                && a.value() >= root.accessors.len()
            {
                return Err(K::Malformed(format!(
                    "mesh {m} primitive {p}: POSITION names accessor {}, but the file has {}",
                    a.value(),
                    root.accessors.len()
                )));
            }
        }
    }
    Ok(())
}

fn check_what_the_parser_unwraps(root: &gltf::json::Root) -> Result<(), K> {
    use gltf::json::validation::Checked;
    for (i, img) in root.images.iter().enumerate() {
        match (&img.buffer_view, &img.uri, &img.mime_type) {
            (Some(_), _, None) => {
                return Err(K::Malformed(format!(
                    "image {i} has a bufferView but no mimeType"
                )));
            }
            (None, None, _) => {
                return Err(K::Malformed(format!(
                    "image {i} has neither uri nor bufferView"
                )));
            }
            _ => {}
        }
    }
    for (i, c) in root.cameras.iter().enumerate() {
        let ok = match c.type_ {
            Checked::Valid(gltf::json::camera::Type::Perspective) => c.perspective.is_some(),
            Checked::Valid(gltf::json::camera::Type::Orthographic) => c.orthographic.is_some(),
            Checked::Invalid => false,
        };
        if !ok {
            return Err(K::Malformed(format!(
                "camera {i} lacks the projection its type names"
            )));
        }
    }
    if let Some(ext) = root
        .extensions
        .as_ref()
        .and_then(|e| e.khr_lights_punctual.as_ref())
    {
        for (i, l) in ext.lights.iter().enumerate() {
            use gltf::json::extensions::scene::khr_lights_punctual::Type;
            let ok = match l.type_ {
                Checked::Valid(Type::Spot) => l.spot.is_some(),
                Checked::Valid(_) => true,
                Checked::Invalid => false,
            };
            if !ok {
                return Err(K::Malformed(format!("light {i} is malformed")));
            }
        }
    }
    Ok(())
}

fn light(l: &gltf::khr_lights_punctual::Light, world: &Affine3A) -> Light {
    let position = world.transform_point3(Vec3::ZERO);
    let direction = world.transform_vector3(Vec3::NEG_Z).normalize_or_zero();
    let kind = match l.kind() {
        gltf::khr_lights_punctual::Kind::Directional => LightKind::Directional { direction },
        gltf::khr_lights_punctual::Kind::Point => LightKind::Point { position },
        gltf::khr_lights_punctual::Kind::Spot {
            inner_cone_angle,
            outer_cone_angle,
        } => LightKind::Spot {
            position,
            direction,
            inner_cone: inner_cone_angle,
            outer_cone: outer_cone_angle,
        },
    };
    Light {
        kind,
        color: Vec3::from_array(l.color()),
        intensity: l.intensity(),
        range: l.range(),
    }
}

/// Triangles from an index list in the primitive's mode (strips and fans converted).
fn assemble(list: &[u32], mode: gltf::mesh::Mode) -> Vec<[u32; 3]> {
    match mode {
        gltf::mesh::Mode::TriangleStrip => (2..list.len())
            .map(|i| {
                if i % 2 == 0 {
                    [list[i - 2], list[i - 1], list[i]]
                } else {
                    [list[i - 1], list[i - 2], list[i]]
                }
            })
            .collect(),
        gltf::mesh::Mode::TriangleFan => (2..list.len())
            .map(|i| [list[0], list[i - 1], list[i]])
            .collect(),
        _ => list.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
    }
}

fn view_bytes<'b>(view: &gltf::buffer::View, buffers: &'b [Vec<u8>]) -> Result<&'b [u8], K> {
    let buf = buffers
        .get(view.buffer().index())
        .ok_or_else(|| K::OutOfBounds(format!("view {} names a missing buffer", view.index())))?;
    let (off, len) = (view.offset(), view.length());
    off.checked_add(len)
        .filter(|&end| end <= buf.len())
        .map(|end| &buf[off..end])
        .ok_or_else(|| {
            K::OutOfBounds(format!(
                "buffer view {} ({off}+{len}) past buffer of {} bytes",
                view.index(),
                buf.len()
            ))
        })
}

/// Largest accessor without a buffer view (all zeros but for its sparse values) that is
/// allocated, in bytes: a count in the file costs nothing to write.
const MAX_ZERO_FILLED_BYTES: usize = 1 << 28;

/// Every element of accessor `a`, each read by `element` from a byte slice at an offset:
/// its buffer view's elements (`zero` everywhere without a view, as glTF says), then its
/// sparse substitutions. Every byte read is checked to lie inside its view.
fn elements<T: Clone>(
    a: &gltf::Accessor,
    buffers: &[Vec<u8>],
    zero: T,
    element: impl Fn(&[u8], usize) -> T,
) -> Result<Vec<T>, K> {
    let count = a.count();
    let elem = a.size();
    let mut out = match a.view() {
        Some(view) => {
            let bytes = view_bytes(&view, buffers)?;
            let stride = view.stride().unwrap_or(elem).max(elem);
            check_span(a.index(), "", count, elem, stride, a.offset(), bytes.len())?;
            (0..count)
                .map(|i| element(bytes, a.offset() + i * stride))
                .collect()
        }
        None => {
            if count.saturating_mul(elem) > MAX_ZERO_FILLED_BYTES {
                return Err(K::OutOfBounds(format!(
                    "accessor {} has no buffer view and {count} elements of {elem} bytes",
                    a.index()
                )));
            }
            vec![zero; count]
        }
    };
    if let Some(sparse) = a.sparse() {
        let n = sparse.count();
        if n > count {
            return Err(K::Malformed(format!(
                "accessor {} has {n} sparse values for {count} elements",
                a.index()
            )));
        }
        let (iv, vv) = (sparse.indices(), sparse.values());
        let index_bytes = view_bytes(&iv.view(), buffers)?;
        let isize = iv.index_type().size();
        let Some(read_index) = unsigned_reader(isize) else {
            unreachable!("sparse indices are 1, 2 or 4 bytes");
        };
        check_span(
            a.index(),
            "sparse indices of ",
            n,
            isize,
            isize,
            iv.offset(),
            index_bytes.len(),
        )?;
        let value_bytes = view_bytes(&vv.view(), buffers)?;
        check_span(
            a.index(),
            "sparse values of ",
            n,
            elem,
            elem,
            vv.offset(),
            value_bytes.len(),
        )?;
        for i in 0..n {
            let at = read_index(index_bytes, iv.offset() + i * isize) as usize;
            let Some(slot) = out.get_mut(at) else {
                return Err(K::OutOfBounds(format!(
                    "accessor {}: sparse index {at} is past its {count} elements",
                    a.index()
                )));
            };
            *slot = element(value_bytes, vv.offset() + i * elem);
        }
    }
    Ok(out)
}

/// Checks that `count` elements of `elem` bytes, `stride` apart from `offset`, lie inside
/// a view of `len` bytes (`what` names the part of accessor `index` read).
fn check_span(
    index: usize,
    what: &str,
    count: usize,
    elem: usize,
    stride: usize,
    offset: usize,
    len: usize,
) -> Result<(), K> {
    if count == 0 {
        return Ok(());
    }
    let last = (count - 1)
        .checked_mul(stride)
        .and_then(|x| x.checked_add(offset))
        .and_then(|x| x.checked_add(elem));
    if last.is_none_or(|end| end > len) {
        return Err(K::OutOfBounds(format!(
            "{what}accessor {index} ({count} elements of {elem} bytes, stride {stride}, offset {offset}) past its view of {len} bytes"
        )));
    }
    Ok(())
}

fn f32_at(b: &[u8], o: usize) -> f32 {
    f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

/// How to read one component of an attribute accessor as f32, or `None` for a component
/// type the attribute may not have. Floats always, and for UVs unsigned bytes and shorts
/// read as normalized (core glTF's only integer UVs). With KHR_mesh_quantization
/// (`quantized`), every attribute may also be a signed or unsigned 8- or 16-bit integer:
/// normalized ones map as the spec says (unsigned `c / MAX`, signed `max(c / MAX, -1)`),
/// others convert as they are (the node's transform scales them).
fn component_reader(
    a: &gltf::Accessor,
    quantized: bool,
    uv: bool,
) -> Option<fn(&[u8], usize) -> f32> {
    let t = a.data_type();
    if t == DataType::F32 {
        return Some(f32_at);
    }
    let core_uv = uv && matches!(t, DataType::U8 | DataType::U16);
    if !quantized && !core_uv {
        return None;
    }
    integer_reader(t, a.normalized() || (core_uv && !quantized))
}

/// How to read an 8- or 16-bit integer component as f32: `normalized` as glTF maps it
/// (unsigned `c / MAX`, signed `max(c / MAX, -1)`), else as it is; `None` for other types.
fn integer_reader(t: DataType, normalized: bool) -> Option<fn(&[u8], usize) -> f32> {
    Some(match (t, normalized) {
        (DataType::U8, true) => |b, o| b[o] as f32 / 255.0,
        (DataType::U16, true) => |b, o| u16_at(b, o) as f32 / 65535.0,
        (DataType::I8, true) => |b, o| (b[o] as i8 as f32 / 127.0).max(-1.0),
        (DataType::I16, true) => |b, o| (u16_at(b, o) as i16 as f32 / 32767.0).max(-1.0),
        (DataType::U8, false) => |b, o| b[o] as f32,
        (DataType::U16, false) => |b, o| u16_at(b, o) as f32,
        (DataType::I8, false) => |b, o| b[o] as i8 as f32,
        (DataType::I16, false) => |b, o| u16_at(b, o) as i16 as f32,
        _ => return None,
    })
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}

/// How to read a little-endian unsigned integer of `bytes` bytes (1, 2 or 4: the index
/// types of triangle lists and sparse accessors); `None` for other sizes.
fn unsigned_reader(bytes: usize) -> Option<fn(&[u8], usize) -> u32> {
    Some(match bytes {
        1 => |b, o| b[o] as u32,
        2 => |b, o| u16_at(b, o) as u32,
        4 => |b, o| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]),
        _ => return None,
    })
}

fn read_vec3(
    a: &gltf::Accessor,
    buffers: &[Vec<u8>],
    what: &str,
    quantized: bool,
) -> Result<Vec<Vec3>, K> {
    let read = component_reader(a, quantized, false).filter(|_| a.dimensions() == Dimensions::Vec3);
    let Some(read) = read else {
        return Err(K::Unsupported(format!(
            "{what} accessor {} is {:?} {:?}{}, not float VEC3{}",
            a.index(),
            a.data_type(),
            a.dimensions(),
            if a.normalized() { " normalized" } else { "" },
            if quantized {
                " or 8- or 16-bit integer VEC3"
            } else {
                " (integers need KHR_mesh_quantization)"
            }
        )));
    };
    read_each(a, buffers, read, |c| Vec3::new(c(0), c(1), c(2)))
}

fn read_vec2(a: &gltf::Accessor, buffers: &[Vec<u8>], quantized: bool) -> Result<Vec<Vec2>, K> {
    if a.dimensions() != Dimensions::Vec2 {
        return Err(K::Unsupported(format!(
            "TEXCOORD_0 accessor {} is {:?}, not VEC2",
            a.index(),
            a.dimensions()
        )));
    }
    let Some(read) = component_reader(a, quantized, true) else {
        return Err(K::Unsupported(format!(
            "TEXCOORD_0 accessor {} has component type {:?}{}",
            a.index(),
            a.data_type(),
            if a.normalized() { " normalized" } else { "" }
        )));
    };
    read_each(a, buffers, read, |c| Vec2::new(c(0), c(1)))
}

/// COLOR_0 as linear RGBA: VEC3 (alpha 1) or VEC4, float or normalized unsigned byte or
/// short, the types core glTF allows it.
fn read_color(a: &gltf::Accessor, buffers: &[Vec<u8>]) -> Result<Vec<Vec4>, K> {
    let read = match a.data_type() {
        DataType::F32 => Some(f32_at as fn(&[u8], usize) -> f32),
        t @ (DataType::U8 | DataType::U16) if a.normalized() => integer_reader(t, true),
        _ => None,
    };
    let n = match a.dimensions() {
        Dimensions::Vec3 => 3,
        Dimensions::Vec4 => 4,
        _ => 0,
    };
    let (Some(read), 3..) = (read, n) else {
        return Err(K::Unsupported(format!(
            "COLOR_0 accessor {} is {:?} {:?}{}, not VEC3 or VEC4 of floats or normalized unsigned bytes or shorts",
            a.index(),
            a.data_type(),
            a.dimensions(),
            if a.normalized() { " normalized" } else { "" }
        )));
    };
    read_each(a, buffers, read, |c| {
        Vec4::new(c(0), c(1), c(2), if n == 4 { c(3) } else { 1.0 })
    })
}

/// TANGENT: VEC4 of floats, or with KHR_mesh_quantization of normalized signed bytes or
/// shorts, the types glTF allows it.
fn read_tangent(a: &gltf::Accessor, buffers: &[Vec<u8>], quantized: bool) -> Result<Vec<Vec4>, K> {
    let read = match a.data_type() {
        DataType::F32 => Some(f32_at as fn(&[u8], usize) -> f32),
        t @ (DataType::I8 | DataType::I16) if quantized && a.normalized() => {
            integer_reader(t, true)
        }
        _ => None,
    };
    let (Some(read), Dimensions::Vec4) = (read, a.dimensions()) else {
        return Err(K::Unsupported(format!(
            "TANGENT accessor {} is {:?} {:?}{}, not float VEC4{}",
            a.index(),
            a.data_type(),
            a.dimensions(),
            if a.normalized() { " normalized" } else { "" },
            if quantized {
                " or normalized 8- or 16-bit signed VEC4"
            } else {
                ""
            }
        )));
    };
    read_each(a, buffers, read, |c| Vec4::new(c(0), c(1), c(2), c(3)))
}

/// Each element of attribute accessor `a`, made by `make` from its components (component
/// `k` read by `read` at its offset).
fn read_each<T: Clone>(
    a: &gltf::Accessor,
    buffers: &[Vec<u8>],
    read: fn(&[u8], usize) -> f32,
    make: impl Fn(&dyn Fn(usize) -> f32) -> T,
) -> Result<Vec<T>, K> {
    let cs = a.data_type().size();
    let zero = make(&|_| 0.0);
    elements(a, buffers, zero, |b, o| make(&|k| read(b, o + k * cs)))
}

fn read_indices(a: &gltf::Accessor, buffers: &[Vec<u8>]) -> Result<Vec<u32>, K> {
    if a.dimensions() != Dimensions::Scalar {
        return Err(K::Unsupported(format!(
            "index accessor {} is {:?}, not SCALAR",
            a.index(),
            a.dimensions()
        )));
    }
    let t = a.data_type();
    let read = matches!(t, DataType::U8 | DataType::U16 | DataType::U32)
        .then(|| unsigned_reader(t.size()))
        .flatten();
    let Some(read) = read else {
        return Err(K::Unsupported(format!(
            "index accessor {} has component type {t:?}",
            a.index()
        )));
    };
    elements(a, buffers, 0, read)
}

fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

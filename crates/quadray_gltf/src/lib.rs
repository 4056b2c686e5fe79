//! quadray's glTF 2.0 loader.
//!
//! Owns: reading `.gltf` and `.glb` files into a [`GltfScene`] of plain data: meshes in
//! object space with their instances (node transforms composed down the hierarchy),
//! materials (with KHR_materials_transmission, _ior, _emissive_strength and _unlit),
//! textures (with KHR_texture_transform), vertex attributes (COLOR_0 colours, and
//! KHR_mesh_quantization's integers), KHR_lights_punctual lights and cameras, and
//! [`GltfError`] for everything that can be wrong with a file.
//!
//! Leaves to other crates: building trees, tracing and shading. It reads only the file and
//! the files its URIs name inside the file's folder; it never follows a URI outside it.

mod error;
mod load;

pub use error::{GltfError, GltfErrorKind};
pub use load::{
    GltfCamera, GltfScene, LoadOptions, MeshInstance, load, load_from_slice, load_with,
};

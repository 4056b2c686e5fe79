//! The loader's error type.

use std::path::PathBuf;

/// What went wrong, without the file name.
#[derive(Debug)]
#[non_exhaustive]
pub enum GltfErrorKind {
    /// The file (or a file it names) could not be read.
    Io(std::io::Error),
    /// Not glTF: bad GLB header, chunk layout or JSON (the parser's message).
    Malformed(String),
    /// The file requires an extension quadray does not implement (Draco, meshopt, ...).
    UnsupportedExtension(String),
    /// A feature of the file quadray does not implement (an accessor type where another
    /// is needed, a primitive mode, ...).
    Unsupported(String),
    /// An accessor or buffer view reaches past the data it reads from.
    OutOfBounds(String),
    /// A triangle names a vertex past the vertex count.
    IndexOutOfRange {
        /// Mesh name or index.
        mesh: String,
        /// The bad index.
        index: u32,
        /// Vertices in the primitive.
        vertices: usize,
    },
    /// A buffer's declared size does not match its data, or exceeds the size limit.
    BufferSize(String),
    /// A buffer or image URI is refused: outside the scene's folder, absolute, or malformed.
    RefusedUri(String),
    /// A texture image could not be decoded or is too large.
    Image(String),
    /// The node hierarchy has a cycle or is deeper than the limit.
    NodeGraph(String),
    /// A punctual light cannot light anything: an intensity or colour that overflows to
    /// infinity, or a range that is not positive.
    BadLight {
        /// Index of the light in `KHR_lights_punctual`.
        light: usize,
        /// What is wrong with it.
        error: quadray_shade::LightError,
    },
}

/// A glTF file could not be loaded: which file, and why.
#[derive(Debug)]
pub struct GltfError {
    /// The file being loaded.
    pub path: PathBuf,
    /// The reason.
    pub kind: GltfErrorKind,
}

impl std::fmt::Display for GltfError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = self.path.display();
        match &self.kind {
            GltfErrorKind::Io(e) => write!(f, "{p}: cannot read: {e}"),
            GltfErrorKind::Malformed(s) => write!(f, "{p}: malformed glTF: {s}"),
            GltfErrorKind::UnsupportedExtension(s) => {
                write!(f, "{p}: requires unsupported extension {s}")
            }
            GltfErrorKind::Unsupported(s) => write!(f, "{p}: unsupported: {s}"),
            GltfErrorKind::OutOfBounds(s) => write!(f, "{p}: out of bounds: {s}"),
            GltfErrorKind::IndexOutOfRange {
                mesh,
                index,
                vertices,
            } => {
                write!(f, "{p}: mesh {mesh} uses vertex {index} of {vertices}")
            }
            GltfErrorKind::BufferSize(s) => write!(f, "{p}: bad buffer size: {s}"),
            GltfErrorKind::RefusedUri(s) => write!(f, "{p}: refused uri: {s}"),
            GltfErrorKind::Image(s) => write!(f, "{p}: bad image: {s}"),
            GltfErrorKind::NodeGraph(s) => write!(f, "{p}: bad node graph: {s}"),
            GltfErrorKind::BadLight { light, error } => write!(f, "{p}: light {light}: {error}"),
        }
    }
}

impl std::error::Error for GltfError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.kind {
            GltfErrorKind::Io(e) => Some(e),
            _ => None,
        }
    }
}

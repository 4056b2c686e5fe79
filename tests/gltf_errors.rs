//! Malformed and hostile glTF input gives typed errors naming the file, never a panic.

use base64::Engine;
use quadray::gltf::{load, load_from_slice, GltfErrorKind, LoadOptions};
use std::path::Path;

fn default_glb() -> Vec<u8> {
    quadray::default_scene::default_scene_glb()
}

fn from_bytes(b: &[u8]) -> Result<quadray::gltf::GltfScene, quadray::gltf::GltfError> {
    load_from_slice(b, None, Path::new("test.glb"), &LoadOptions::default())
}

/// A tiny .gltf with one triangle whose indices are given, buffer in a data: URI.
fn triangle_gltf(indices: [u16; 3], extra: &str) -> String {
    let mut bin = Vec::new();
    for v in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for c in v {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    for i in indices {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    bin.extend_from_slice(&[0, 0]);
    let b64 = base64::engine::general_purpose::STANDARD.encode(&bin);
    format!(
        r#"{{"asset":{{"version":"2.0"}},{extra}"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                     {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}}],
        "buffers":[{{"byteLength":44,"uri":"data:application/octet-stream;base64,{b64}"}}]}}"#
    )
}

#[test]
fn a_valid_triangle_loads() {
    let s = from_bytes(triangle_gltf([0, 1, 2], "").as_bytes()).unwrap();
    assert_eq!(s.triangle_count(), 1);
}

#[test]
fn truncated_glb_gives_an_error_at_every_offset() {
    let glb = default_glb();
    let mut step = 1;
    let mut n = 0;
    while n < glb.len() {
        let r = from_bytes(&glb[..n]);
        assert!(r.is_err(), "truncated at {n} loaded");
        let msg = r.unwrap_err().to_string();
        assert!(msg.starts_with("test.glb: "), "{msg}");
        n += step;
        step = (step * 2).min(997);
    }
}

#[test]
fn bad_magic_and_version_are_malformed() {
    let mut glb = default_glb();
    glb[0] = b'X';
    assert!(matches!(from_bytes(&glb).unwrap_err().kind, GltfErrorKind::Malformed(_)));
    let mut glb = default_glb();
    glb[4] = 7;
    assert!(matches!(from_bytes(&glb).unwrap_err().kind, GltfErrorKind::Malformed(_)));
    assert!(matches!(from_bytes(b"{ not json").unwrap_err().kind, GltfErrorKind::Malformed(_)));
}

#[test]
fn index_out_of_range_is_reported() {
    let e = from_bytes(triangle_gltf([0, 1, 5], "").as_bytes()).unwrap_err();
    assert!(matches!(e.kind, GltfErrorKind::IndexOutOfRange { index: 5, vertices: 3, .. }), "{e}");
}

#[test]
fn required_draco_is_an_unsupported_extension() {
    let extra = r#""extensionsUsed":["KHR_draco_mesh_compression"],"extensionsRequired":["KHR_draco_mesh_compression"],"#;
    let e = from_bytes(triangle_gltf([0, 1, 2], extra).as_bytes()).unwrap_err();
    assert!(matches!(&e.kind, GltfErrorKind::UnsupportedExtension(x) if x == "KHR_draco_mesh_compression"), "{e}");
    let extra = r#""extensionsUsed":["EXT_meshopt_compression"],"extensionsRequired":["EXT_meshopt_compression"],"#;
    assert!(matches!(from_bytes(triangle_gltf([0, 1, 2], extra).as_bytes()).unwrap_err().kind, GltfErrorKind::UnsupportedExtension(_)));
}

fn with_buffer_uri(uri: &str, len: usize) -> String {
    triangle_gltf([0, 1, 2], "").replace(
        &triangle_gltf([0, 1, 2], "")[triangle_gltf([0, 1, 2], "").find("\"buffers\"").unwrap()..],
        &format!(r#""buffers":[{{"byteLength":{len},"uri":"{uri}"}}]}}"#),
    )
}

#[test]
fn missing_buffer_file_names_the_file() {
    let dir = std::env::temp_dir().join(format!("quadray-missing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("scene.gltf");
    std::fs::write(&path, with_buffer_uri("missing.bin", 44)).unwrap();
    let e = load(&path).unwrap_err();
    assert!(matches!(e.kind, GltfErrorKind::Io(_)), "{e}");
    assert!(e.to_string().contains("scene.gltf"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn uris_outside_the_scene_folder_are_refused() {
    let dir = std::env::temp_dir().join(format!("quadray-uri-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("scene.gltf");
    for uri in ["../../etc/passwd", "/etc/passwd", "file:///etc/passwd", "..%2F..%2Fetc%2Fpasswd"] {
        std::fs::write(&path, with_buffer_uri(uri, 44)).unwrap();
        let e = load(&path).unwrap_err();
        assert!(matches!(e.kind, GltfErrorKind::RefusedUri(_)), "{uri}: {e}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_buffer_declaring_100_gb_is_refused_before_reading() {
    let text = triangle_gltf([0, 1, 2], "").replace("\"byteLength\":44", "\"byteLength\":100000000000");
    assert!(matches!(from_bytes(text.as_bytes()).unwrap_err().kind, GltfErrorKind::BufferSize(_)));
}

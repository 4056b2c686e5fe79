//! Malformed and hostile glTF input gives typed errors naming the file, never a panic.

use base64::Engine;
use quadray::gltf::{GltfErrorKind, LoadOptions, load, load_from_slice};
use std::path::Path;
use std::sync::Arc;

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
    assert!(matches!(
        from_bytes(&glb).unwrap_err().kind,
        GltfErrorKind::Malformed(_)
    ));
    let mut glb = default_glb();
    glb[4] = 7;
    assert!(matches!(
        from_bytes(&glb).unwrap_err().kind,
        GltfErrorKind::Malformed(_)
    ));
    assert!(matches!(
        from_bytes(b"{ not json").unwrap_err().kind,
        GltfErrorKind::Malformed(_)
    ));
}

#[test]
fn index_out_of_range_is_reported() {
    let e = from_bytes(triangle_gltf([0, 1, 5], "").as_bytes()).unwrap_err();
    assert!(
        matches!(
            e.kind,
            GltfErrorKind::IndexOutOfRange {
                index: 5,
                vertices: 3,
                ..
            }
        ),
        "{e}"
    );
}

/// A POSITION naming an accessor past the file's is a typed error naming the mesh and the
/// index (gltf-json's validator indexes it unchecked, which panicked inside the parser).
#[test]
fn a_position_past_the_accessors_is_named() {
    let file = triangle_gltf([0, 1, 2], "").replace(r#""POSITION":0"#, r#""POSITION":5123"#);
    let e = from_bytes(file.as_bytes()).unwrap_err();
    let said = e.to_string();
    assert!(
        said.contains("mesh 0 primitive 0: POSITION names accessor 5123, but the file has 2"),
        "{said}"
    );
    assert!(!said.contains("panicked"), "{said}");
}

#[test]
fn required_draco_is_an_unsupported_extension() {
    let extra = r#""extensionsUsed":["KHR_draco_mesh_compression"],"extensionsRequired":["KHR_draco_mesh_compression"],"#;
    let e = from_bytes(triangle_gltf([0, 1, 2], extra).as_bytes()).unwrap_err();
    assert!(
        matches!(&e.kind, GltfErrorKind::UnsupportedExtension(x) if x == "KHR_draco_mesh_compression"),
        "{e}"
    );
    let extra = r#""extensionsUsed":["EXT_meshopt_compression"],"extensionsRequired":["EXT_meshopt_compression"],"#;
    assert!(matches!(
        from_bytes(triangle_gltf([0, 1, 2], extra).as_bytes())
            .unwrap_err()
            .kind,
        GltfErrorKind::UnsupportedExtension(_)
    ));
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
    for uri in [
        "../../etc/passwd",
        "/etc/passwd",
        "file:///etc/passwd",
        "..%2F..%2Fetc%2Fpasswd",
    ] {
        std::fs::write(&path, with_buffer_uri(uri, 44)).unwrap();
        let e = load(&path).unwrap_err();
        assert!(matches!(e.kind, GltfErrorKind::RefusedUri(_)), "{uri}: {e}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_buffer_declaring_100_gb_is_refused_before_reading() {
    let text =
        triangle_gltf([0, 1, 2], "").replace("\"byteLength\":44", "\"byteLength\":100000000000");
    assert!(matches!(
        from_bytes(text.as_bytes()).unwrap_err().kind,
        GltfErrorKind::BufferSize(_)
    ));
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A 1x1 PNG whose header then claims `w x h` (CRC fixed up), for size-limit cases.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut png = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut png);
    image::ImageEncoder::write_image(
        enc,
        &[255, 0, 0, 255],
        1,
        1,
        image::ExtendedColorType::Rgba8,
    )
    .unwrap();
    // IHDR data starts at byte 16 (8 signature + 4 length + 4 type).
    png[16..20].copy_from_slice(&w.to_be_bytes());
    png[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    png
}

/// The buffer start of the triangle documents below: three float positions (bytes
/// 0..36), then the indices 0, 1, 2 and two bytes of padding (36..44).
fn triangle_bin() -> Vec<u8> {
    let mut bin = Vec::new();
    for v in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for c in v {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    for i in [0u16, 1, 2, 0] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    bin
}

/// The triangle document with a textured material whose image is `png`.
fn with_image(png: &[u8]) -> String {
    with_images(&[png], &[0])
}

/// The triangle document with one image per entry of `pngs` and one texture per entry of
/// `sources` (the image it reads); its material uses the first texture.
fn with_images(pngs: &[&[u8]], sources: &[usize]) -> String {
    let mut bin = triangle_bin();
    let (mut views, mut images) = (Vec::new(), Vec::new());
    for (i, png) in pngs.iter().enumerate() {
        views.push(format!(
            r#"{{"buffer":0,"byteOffset":{},"byteLength":{}}}"#,
            bin.len(),
            png.len()
        ));
        images.push(format!(
            r#"{{"bufferView":{},"mimeType":"image/png"}}"#,
            i + 2
        ));
        bin.extend_from_slice(png);
    }
    let textures: Vec<String> = sources
        .iter()
        .map(|s| format!(r#"{{"source":{s}}}"#))
        .collect();
    let b64 = base64::engine::general_purpose::STANDARD.encode(&bin);
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1,"material":0}}]}}],
        "materials":[{{"pbrMetallicRoughness":{{"baseColorTexture":{{"index":0}}}}}}],
        "textures":[{}],"images":[{}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                     {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}},{}],
        "buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{b64}"}}]}}"#,
        textures.join(","),
        images.join(","),
        views.join(","),
        bin.len()
    )
}

#[test]
fn images_decoded_side_by_side_fail_as_the_first_texture_in_order_meets_them() {
    let good = png_claiming(1, 1);
    let (bad, worse) = (png_claiming(0, 5), GIF_1X1);
    // Three textures over two good images, sharing one: each image is decoded once.
    let scene = from_bytes(with_images(&[&good, &good], &[0, 1, 0]).as_bytes()).unwrap();
    assert_eq!(scene.textures.len(), 3);
    assert!(Arc::ptr_eq(
        &scene.textures[0].image,
        &scene.textures[2].image
    ));
    assert!(!Arc::ptr_eq(
        &scene.textures[0].image,
        &scene.textures[1].image
    ));
    // Textures 1 and 2 read images 2 and 1, both undecodable: the error is texture 1's.
    let e = from_bytes(with_images(&[&good, &bad, worse], &[0, 2, 1]).as_bytes()).unwrap_err();
    assert!(matches!(e.kind, GltfErrorKind::Image(_)), "{e}");
    assert!(e.to_string().contains("image 2"), "{e}");
    let e = from_bytes(with_images(&[&good, &bad, worse], &[0, 1, 2]).as_bytes()).unwrap_err();
    assert!(e.to_string().contains("image 1"), "{e}");
}

#[test]
fn images_of_zero_size_and_decompression_bombs_are_refused_without_allocating() {
    assert_eq!(
        from_bytes(with_image(&png_claiming(1, 1)).as_bytes())
            .unwrap()
            .textures
            .len(),
        1
    );
    for (w, h) in [(0, 0), (0, 5), (100_000, 100_000), (16385, 1)] {
        let e = from_bytes(with_image(&png_claiming(w, h)).as_bytes()).unwrap_err();
        assert!(matches!(e.kind, GltfErrorKind::Image(_)), "{w}x{h}: {e}");
    }
}

/// The smallest GIF: 1x1, one colour (GIF89a header, screen descriptor, a two-entry
/// palette, an image block and the trailer).
const GIF_1X1: &[u8] = b"GIF89a\x01\x00\x01\x00\x80\x00\x00\xff\xff\xff\x00\x00\x00\
    ,\x00\x00\x00\x00\x01\x00\x01\x00\x00\x02\x02D\x01\x00;";

#[test]
fn an_image_in_a_format_gltf_does_not_allow_is_a_typed_error() {
    // glTF 2.0 allows PNG and JPEG; quadray decodes nothing else, whatever the mimeType says.
    let e = from_bytes(with_image(GIF_1X1).as_bytes()).unwrap_err();
    assert!(matches!(e.kind, GltfErrorKind::Image(_)), "{e}");
    assert!(e.to_string().to_lowercase().contains("gif"), "{e}");
}

#[test]
fn accessors_past_their_views_and_absurd_counts_are_refused() {
    let base = triangle_gltf([0, 1, 2], "");
    for (from, to) in [
        (r#""count":3,"type":"VEC3""#, r#""count":4,"type":"VEC3""#),
        (
            r#""count":3,"type":"VEC3""#,
            r#""count":4000000000,"type":"VEC3""#,
        ),
        (
            r#""count":3,"type":"SCALAR""#,
            r#""count":18446744073709551615,"type":"SCALAR""#,
        ),
        (
            r#""byteOffset":36,"byteLength":6"#,
            r#""byteOffset":36,"byteLength":600"#,
        ),
        (
            r#""byteOffset":0,"byteLength":36"#,
            r#""byteOffset":4294967295,"byteLength":36"#,
        ),
    ] {
        let doc = base.replace(from, to);
        assert_ne!(doc, base);
        assert!(from_bytes(doc.as_bytes()).is_err(), "{to} loaded");
    }
    // Negative counts are not JSON glTF accepts.
    let doc = base.replace(r#""count":3,"type":"VEC3""#, r#""count":-3,"type":"VEC3""#);
    assert!(matches!(
        from_bytes(doc.as_bytes()).unwrap_err().kind,
        GltfErrorKind::Malformed(_)
    ));
}

#[test]
fn node_cycles_non_finite_matrices_and_zero_scale_are_handled() {
    let base = triangle_gltf([0, 1, 2], "");
    // A cycle: node 0 is its own grandchild.
    let cyclic = base.replace(
        r#""nodes":[{"mesh":0}]"#,
        r#""nodes":[{"mesh":0,"children":[1]},{"children":[0]}]"#,
    );
    assert_ne!(cyclic, base);
    assert!(from_bytes(cyclic.as_bytes()).is_err());
    // A matrix entry that overflows f32 to infinity.
    let inf = base.replace(
        r#""nodes":[{"mesh":0}]"#,
        r#""nodes":[{"mesh":0,"matrix":[1e39,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]}]"#,
    );
    assert!(matches!(
        from_bytes(inf.as_bytes()).unwrap_err().kind,
        GltfErrorKind::NodeGraph(_)
    ));
    // Zero scale: documented recovery, the instance is skipped with a warning.
    let zero = base.replace(
        r#""nodes":[{"mesh":0}]"#,
        r#""nodes":[{"mesh":0,"scale":[0,0,0]}]"#,
    );
    let s = from_bytes(zero.as_bytes()).unwrap();
    assert!(s.instances.is_empty() && s.warnings.iter().any(|w| w.contains("zero-scale")));
}

#[test]
fn nan_and_infinite_positions_load_and_are_dropped_from_the_tree() {
    // Documented recovery: such triangles load, then the builder drops and counts them.
    let mut bin = Vec::new();
    for v in [
        [0.0f32, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [f32::NAN, 0.0, 0.0],
        [f32::INFINITY, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ] {
        for c in v {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    for i in [0u16, 1, 2, 3, 4, 5] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    let b64 = base64::engine::general_purpose::STANDARD.encode(&bin);
    let doc = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":6,"type":"VEC3","min":[0,0,0],"max":[1,1,1]}},
                     {{"bufferView":1,"componentType":5123,"count":6,"type":"SCALAR"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":72}},{{"buffer":0,"byteOffset":72,"byteLength":12}}],
        "buffers":[{{"byteLength":84,"uri":"data:application/octet-stream;base64,{b64}"}}]}}"#
    );
    let s = from_bytes(doc.as_bytes()).unwrap();
    assert_eq!(s.triangle_count(), 2);
    let p = quadray::prepare(s, quadray::Layout::Flatten, &Default::default()).unwrap();
    assert_eq!(p.build_stats[0].dropped_triangles, 1);
    assert_eq!(p.build_stats[0].non_finite_triangles, 1);
    assert!(p.bounds.min.is_finite() && p.bounds.max.is_finite());
}

/// The triangle file with one punctual light (JSON `light`) on a second node whose
/// own JSON fields are `node`.
fn triangle_with_light(light: &str, node: &str) -> String {
    let extra = format!(
        r#""extensionsUsed":["KHR_lights_punctual"],"extensions":{{"KHR_lights_punctual":{{"lights":[{light}]}}}},"#
    );
    let s = triangle_gltf([0, 1, 2], &extra)
        .replace(
            r#""nodes":[{"mesh":0}]"#,
            &format!(
                r#""nodes":[{{"mesh":0}},{{{node}"extensions":{{"KHR_lights_punctual":{{"light":0}}}}}}]"#
            ),
        )
        .replace(r#""scenes":[{"nodes":[0]}]"#, r#""scenes":[{"nodes":[0,1]}]"#);
    assert!(s.contains(r#""nodes":[0,1]"#) && s.contains(r#""light":0"#));
    s
}

#[test]
fn lights_that_cannot_light_are_typed_errors_or_skipped_with_a_warning() {
    let s = from_bytes(triangle_with_light(r#"{"type":"point","intensity":3}"#, "").as_bytes())
        .unwrap();
    assert_eq!(s.lights.len(), 1);
    // An intensity past f32's range and a range that is not positive are refused.
    for (light, want) in [
        (
            r#"{"type":"point","intensity":1e39}"#,
            quadray::shade::LightError::NonFiniteRadiance,
        ),
        (
            r#"{"type":"spot","spot":{},"color":[1,1e39,1]}"#,
            quadray::shade::LightError::NonFiniteRadiance,
        ),
        (
            r#"{"type":"point","range":0}"#,
            quadray::shade::LightError::BadRange,
        ),
    ] {
        let e = from_bytes(triangle_with_light(light, "").as_bytes()).unwrap_err();
        match e.kind {
            GltfErrorKind::BadLight { light: 0, error } => assert_eq!(error, want, "{light}"),
            other => panic!("{light}: {other:?}"),
        }
        assert!(e.to_string().contains("light 0"), "{e}");
    }
    // A directional light on a zero-scale node has no direction: skipped with a warning,
    // as a mesh there is; a point light there still has a position and loads.
    let zero = r#""scale":[0,0,0],"#;
    let s = from_bytes(triangle_with_light(r#"{"type":"directional"}"#, zero).as_bytes()).unwrap();
    assert!(s.lights.is_empty());
    assert!(
        s.warnings.iter().any(|w| w.contains("light 0 skipped")),
        "{:?}",
        s.warnings
    );
    let s = from_bytes(triangle_with_light(r#"{"type":"point"}"#, zero).as_bytes()).unwrap();
    assert_eq!(s.lights.len(), 1);
}

/// KHR_texture_transform (required here) is applied: each texture read through a
/// transform is a texture of its own sharing the image, made once per transform, and a
/// reference without one reads the texture as it is.
#[test]
fn texture_transforms_load_as_textures_of_their_own() {
    let png = png_claiming(1, 1);
    let doc = with_images(&[&png], &[0]);
    let xf = |offset: &str, rotation: f32, scale: &str| {
        format!(
            r#""extensions":{{"KHR_texture_transform":{{"offset":{offset},"rotation":{rotation},"scale":{scale}}}}}"#
        )
    };
    let tiled = xf("[0.5,0]", std::f32::consts::FRAC_PI_2, "[2,1]");
    let other = xf("[0,0]", 0.0, "[3,3]");
    let materials = format!(
        r#""materials":[{{"pbrMetallicRoughness":{{"baseColorTexture":{{"index":0,{tiled}}}}}}},
            {{"pbrMetallicRoughness":{{"baseColorTexture":{{"index":0,{tiled}}}}}}},
            {{"pbrMetallicRoughness":{{"baseColorTexture":{{"index":0,{other}}}}},
              "emissiveFactor":[1,1,1],"emissiveTexture":{{"index":0}}}}],"#
    );
    let old = r#""materials":[{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}],"#;
    assert!(doc.contains(old));
    let doc = doc.replace(old, &materials).replace(
        r#"{"asset":{"version":"2.0"},"#,
        r#"{"asset":{"version":"2.0"},"extensionsUsed":["KHR_texture_transform"],"extensionsRequired":["KHR_texture_transform"],"#,
    );
    let s = from_bytes(doc.as_bytes()).unwrap();
    assert_eq!(
        s.textures.len(),
        3,
        "the texture and one copy per transform"
    );
    assert_eq!(s.materials[0].base_color_texture, Some(1));
    assert_eq!(s.materials[1].base_color_texture, Some(1));
    assert_eq!(s.materials[2].base_color_texture, Some(2));
    assert_eq!(s.materials[2].emissive_texture, Some(0));
    assert_eq!(s.textures[0].uv_transform, None);
    let expected = quadray::shade::UvTransform::from_offset_rotation_scale(
        glam::Vec2::new(0.5, 0.0),
        std::f32::consts::FRAC_PI_2,
        glam::Vec2::new(2.0, 1.0),
    );
    assert_eq!(s.textures[1].uv_transform, Some(expected));
    assert!(Arc::ptr_eq(&s.textures[1].image, &s.textures[0].image));
    assert_eq!(s.textures[1].sampler, s.textures[0].sampler);
    let scale3 = s.textures[2].uv_transform.unwrap();
    assert_eq!(scale3.area_scale(), 9.0);
}

/// A triangle whose POSITION is non-normalized i16 (stride 8), NORMAL normalized i8 (stride
/// 4) and TEXCOORD_0 non-normalized u16, with `extensions` (the JSON members naming them).
fn quantized_triangle(extensions: &str) -> String {
    let mut bin = Vec::new();
    for p in [[0i16, 0, 0], [100, 0, 0], [0, -200, 50]] {
        for c in p {
            bin.extend_from_slice(&c.to_le_bytes());
        }
        bin.extend_from_slice(&[0, 0]);
    }
    for n in [[0i8, 0, 127], [0, 127, 0], [-128, 0, 0]] {
        bin.extend(n.map(|c| c as u8));
        bin.push(0);
    }
    for t in [[0u16, 0], [3, 0], [0, 7]] {
        for c in t {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    for i in [0u16, 1, 2, 0] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    let b64 = base64::engine::general_purpose::STANDARD.encode(&bin);
    format!(
        r#"{{"asset":{{"version":"2.0"}},{extensions}"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"NORMAL":1,"TEXCOORD_0":2}},"indices":3}}]}}],
        "accessors":[{{"bufferView":0,"componentType":5122,"count":3,"type":"VEC3","min":[0,-200,0],"max":[100,0,50]}},
                     {{"bufferView":1,"componentType":5120,"normalized":true,"count":3,"type":"VEC3"}},
                     {{"bufferView":2,"componentType":5123,"count":3,"type":"VEC2"}},
                     {{"bufferView":3,"componentType":5123,"count":3,"type":"SCALAR"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":24,"byteStride":8}},
                       {{"buffer":0,"byteOffset":24,"byteLength":12,"byteStride":4}},
                       {{"buffer":0,"byteOffset":36,"byteLength":12}},
                       {{"buffer":0,"byteOffset":48,"byteLength":6}}],
        "buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{b64}"}}]}}"#,
        bin.len()
    )
}

/// KHR_mesh_quantization's integer attributes load as the spec maps them; without the
/// extension the same integers are a typed error naming the accessor.
#[test]
fn quantized_attributes_load_and_need_their_extension() {
    use glam::{Vec2, Vec3};
    let ext = r#""extensionsUsed":["KHR_mesh_quantization"],"extensionsRequired":["KHR_mesh_quantization"],"#;
    let s = from_bytes(quantized_triangle(ext).as_bytes()).unwrap();
    let m = &s.meshes[0];
    assert_eq!(
        m.positions,
        [
            Vec3::ZERO,
            Vec3::new(100.0, 0.0, 0.0),
            Vec3::new(0.0, -200.0, 50.0)
        ]
    );
    assert_eq!(
        m.normals.as_deref(),
        Some(&[Vec3::Z, Vec3::Y, -Vec3::X][..])
    );
    assert_eq!(
        m.uvs.as_deref(),
        Some(&[Vec2::ZERO, Vec2::new(3.0, 0.0), Vec2::new(0.0, 7.0)][..])
    );
    let e = from_bytes(quantized_triangle("").as_bytes()).unwrap_err();
    assert!(
        matches!(e.kind, GltfErrorKind::Unsupported(ref m) if m.contains("POSITION accessor 0") && m.contains("KHR_mesh_quantization")),
        "{e}"
    );
}

/// An extension a file uses without requiring it, and that quadray does not read, loads
/// with a warning naming it; one quadray reads gives none.
#[test]
fn used_extensions_that_are_ignored_are_named_in_a_warning() {
    let doc = triangle_gltf(
        [0, 1, 2],
        r#""extensionsUsed":["KHR_materials_volume","KHR_texture_transform"],"#,
    );
    let s = from_bytes(doc.as_bytes()).unwrap();
    let named: Vec<&String> = s
        .warnings
        .iter()
        .filter(|w| w.contains("extension"))
        .collect();
    assert_eq!(
        named,
        ["extension KHR_materials_volume is used by the file but ignored"]
    );
}

/// The triangle with a COLOR_0 accessor of `component_type` (5121 unsigned byte, 5126
/// float), `normalized` or not, VEC4, three vertices: red, green, half-transparent blue.
fn coloured_triangle(component_type: u32, normalized: bool) -> String {
    let mut bin = triangle_bin();
    let colors = [
        [1.0f32, 0.0, 0.0, 1.0],
        [0.0, 1.0, 0.0, 1.0],
        [0.0, 0.0, 1.0, 0.5],
    ];
    let start = bin.len();
    for c in colors {
        for x in c {
            if component_type == 5126 {
                bin.extend_from_slice(&x.to_le_bytes());
            } else {
                bin.push((x * 255.0).round() as u8);
            }
        }
    }
    let len = bin.len() - start;
    let b64 = base64::engine::general_purpose::STANDARD.encode(&bin);
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"COLOR_0":2}},"indices":1}}]}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                     {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}},
                     {{"bufferView":2,"componentType":{component_type},"normalized":{normalized},"count":3,"type":"VEC4"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}},
                       {{"buffer":0,"byteOffset":{start},"byteLength":{len}}}],
        "buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{b64}"}}]}}"#,
        bin.len()
    )
}

/// COLOR_0 loads as linear RGBA from floats and from normalized bytes; bytes that are not
/// normalized, which glTF does not allow there, are a typed error.
#[test]
fn vertex_colours_load_from_floats_and_normalized_bytes() {
    use glam::Vec4;
    let expected = [
        Vec4::new(1.0, 0.0, 0.0, 1.0),
        Vec4::new(0.0, 1.0, 0.0, 1.0),
        Vec4::new(0.0, 0.0, 1.0, 0.5),
    ];
    let floats = from_bytes(coloured_triangle(5126, false).as_bytes()).unwrap();
    assert_eq!(floats.meshes[0].colors.as_deref(), Some(&expected[..]));
    let bytes = from_bytes(coloured_triangle(5121, true).as_bytes()).unwrap();
    let got = bytes.meshes[0].colors.clone().unwrap();
    for (g, e) in got.iter().zip(expected) {
        assert!(
            (*g - e).abs().max_element() <= 0.5 / 255.0 + 1e-6,
            "{g} against {e}"
        );
    }
    let e = from_bytes(coloured_triangle(5121, false).as_bytes()).unwrap_err();
    assert!(
        matches!(e.kind, GltfErrorKind::Unsupported(ref m) if m.contains("COLOR_0 accessor 2")),
        "{e}"
    );
    // A triangle without colours has none.
    let plain = from_bytes(triangle_gltf([0, 1, 2], "").as_bytes()).unwrap();
    assert_eq!(plain.meshes[0].colors, None);
}

/// A KHR_materials_unlit material emits its base colour (times its texture) and reflects
/// nothing: with no light and no ambient light it still shows that colour, where the lit
/// material would be black.
#[test]
fn unlit_materials_show_their_base_colour_without_light() {
    let png = png_claiming(1, 1); // one red texel
    let old = r#""materials":[{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}],"#;
    let doc = with_image(&png);
    assert!(doc.contains(old));
    let doc = doc
        .replace(
            old,
            r#""materials":[{"pbrMetallicRoughness":{"baseColorFactor":[1,0.5,1,0.8],"baseColorTexture":{"index":0}},"extensions":{"KHR_materials_unlit":{}}}],"#,
        )
        .replace(
            r#"{"asset":{"version":"2.0"},"#,
            r#"{"asset":{"version":"2.0"},"extensionsUsed":["KHR_materials_unlit"],"#,
        );
    let s = from_bytes(doc.as_bytes()).unwrap();
    assert!(
        s.warnings.iter().all(|w| !w.contains("unlit")),
        "{:?}",
        s.warnings
    );
    let m = &s.materials[0];
    assert_eq!(m.emissive, glam::Vec3::new(1.0, 0.5, 1.0));
    assert_eq!(m.emissive_texture, Some(0));
    assert_eq!(m.base_color, glam::Vec4::new(0.0, 0.0, 0.0, 0.8));
    assert_eq!((m.metallic, m.transmission), (0.0, 0.0));
    let mut p = quadray::prepare(s, quadray::Layout::Flatten, &Default::default()).unwrap();
    p.shading.lights.clear();
    p.shading.ambient = glam::Vec3::ZERO;
    let cam = quadray::kernel::Camera {
        eye: glam::Vec3::new(0.25, 0.25, 2.0),
        target: glam::Vec3::new(0.25, 0.25, 0.0),
        up: glam::Vec3::Y,
        vfov_deg: 20.0,
    };
    let pool = quadray::sched::WorkerPool::new(2).unwrap();
    let mut settings = quadray::sched::RenderSettings::default();
    settings.shade.scene_diagonal = p.bounds.diagonal();
    let frame = quadray::sched::render_frame(
        &pool,
        quadray::kernel::KernelSelection::auto(),
        &p.scene,
        &p.shading,
        &cam.primary_rays(16, 16).unwrap(),
        &settings,
    )
    .unwrap();
    let centre = &frame.rgba8[(8 * 16 + 8) * 4..][..3];
    assert_eq!(centre, [255, 0, 0], "the base colour times the red texel");
}

/// A 1x1 RGBA PNG of `texel`.
fn png_1x1(texel: [u8; 4]) -> Vec<u8> {
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &texel,
        1,
        1,
        image::ExtendedColorType::Rgba8,
    )
    .unwrap();
    png
}

/// A file of two textures of one 1x1 PNG, `materials` (a JSON list) in place of its one
/// material, and KHR_texture_transform among the extensions it uses.
fn two_textures_with_materials(png: &[u8], materials: &str) -> String {
    let doc = with_images(&[png], &[0, 0]);
    let old = r#""materials":[{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}],"#;
    assert!(doc.contains(old));
    doc.replace(old, &format!(r#""materials":{materials},"#))
        .replace(
            r#"{"asset":{"version":"2.0"},"#,
            r#"{"asset":{"version":"2.0"},"extensionsUsed":["KHR_texture_transform"],"#,
        )
}

/// A metallic-roughness map's image is read as data, like a normal map's: a texture that is
/// also a colour map gets a data copy of its own, and the map's KHR_texture_transform and
/// the material's factors are kept.
#[test]
fn metallic_roughness_maps_load_as_data_with_their_factors() {
    let png = png_1x1([128, 64, 200, 255]);
    // Texture 0: material 0's base colour and material 1's metallic-roughness map.
    // Texture 1: only material 2's, through a transform.
    let doc = two_textures_with_materials(
        &png,
        r#"[
        {"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}},
        {"pbrMetallicRoughness":{"metallicFactor":0.25,"roughnessFactor":0.75,
          "metallicRoughnessTexture":{"index":0}}},
        {"pbrMetallicRoughness":{"metallicRoughnessTexture":{"index":1,
          "extensions":{"KHR_texture_transform":{"scale":[2,2]}}}}}]"#,
    );
    let s = from_bytes(doc.as_bytes()).unwrap();
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    // The file's two textures, texture 0's data copy, texture 1's transformed copy.
    assert_eq!(s.textures.len(), 4);
    let texel = |t: usize| s.textures[t].image.texel(0, 0).to_array();
    let data = [128.0 / 255.0, 64.0 / 255.0, 200.0 / 255.0, 1.0];
    assert_eq!(texel(0)[0], quadray::shade::srgb_to_linear(128.0 / 255.0));
    assert_eq!(s.materials[0].metallic_roughness_texture, None);
    let m1 = &s.materials[1];
    assert_eq!((m1.metallic, m1.roughness), (0.25, 0.75));
    assert_eq!(m1.metallic_roughness_texture, Some(2));
    assert_eq!(texel(2), data, "the colour map's data copy");
    let m2 = &s.materials[2];
    assert_eq!(
        (m2.metallic, m2.roughness),
        (1.0, 1.0),
        "glTF's default factors"
    );
    assert_eq!(m2.metallic_roughness_texture, Some(3));
    assert_eq!(texel(3), data);
    assert!(Arc::ptr_eq(&s.textures[3].image, &s.textures[1].image));
    assert_eq!(
        s.textures[3].uv_transform.map(|t| t.area_scale()),
        Some(4.0)
    );
    // Blue is metalness and green roughness, each times its factor.
    assert_eq!(
        m1.metal_rough_at(s.textures[2].image.texel(0, 0)),
        (0.25 * (200.0 / 255.0), 0.75 * (64.0 / 255.0))
    );
}

/// A normal map's image is read as data (bytes over 255, no sRGB decode), as is an
/// occlusion map's, and a texture that is both a colour map and a normal map gets a data
/// copy of its own; the maps' scale, strength and KHR_texture_transform are kept. TANGENT
/// loads as the file has it, and a type glTF does not allow there is a typed error.
#[test]
fn normal_maps_load_as_data_and_tangents_load_as_given() {
    let png = png_1x1([128, 64, 255, 255]);
    // Texture 0: material 0's base colour and material 1's normal map. Texture 1: only
    // material 0's normal map, through a transform.
    let doc = two_textures_with_materials(
        &png,
        r#"[
        {"pbrMetallicRoughness":{"baseColorTexture":{"index":0}},
         "normalTexture":{"index":1,"extensions":{"KHR_texture_transform":{"scale":[2,2]}}}},
        {"normalTexture":{"index":0,"scale":0.5}},
        {"occlusionTexture":{"index":1,"strength":0.25}}]"#,
    );
    let s = from_bytes(doc.as_bytes()).unwrap();
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    // The file's two textures, texture 0's data copy, texture 1's transformed copy.
    assert_eq!(s.textures.len(), 4);
    let texel = |t: usize| s.textures[t].image.texel(0, 0);
    let srgb = quadray::shade::srgb_to_linear(128.0 / 255.0);
    assert_eq!(texel(0).x, srgb, "a colour map is decoded from sRGB");
    for t in [1, 2, 3] {
        assert_eq!(
            texel(t).to_array(),
            [128.0 / 255.0, 64.0 / 255.0, 1.0, 1.0],
            "texture {t}"
        );
    }
    assert_eq!(s.materials[0].base_color_texture, Some(0));
    assert_eq!(s.materials[0].normal_texture, Some(3));
    assert_eq!(s.materials[0].normal_scale, 1.0);
    assert!(Arc::ptr_eq(&s.textures[3].image, &s.textures[1].image));
    assert_eq!(
        s.textures[3].uv_transform.map(|t| t.area_scale()),
        Some(4.0)
    );
    assert_eq!(s.materials[1].normal_texture, Some(2));
    assert_eq!(s.materials[1].normal_scale, 0.5);
    assert_eq!(s.textures[2].uv_transform, None);
    // An occlusion map is data too: texture 1 as it is, its strength kept.
    assert_eq!(s.materials[2].occlusion_texture, Some(1));
    assert_eq!(s.materials[2].occlusion_strength, 0.25);
    assert_eq!(s.materials[0].occlusion_texture, None);

    let tangents = coloured_triangle(5126, false).replace("COLOR_0", "TANGENT");
    let t = from_bytes(tangents.as_bytes()).unwrap();
    assert_eq!(
        t.meshes[0].tangents.as_deref(),
        Some(
            &[
                glam::Vec4::new(1.0, 0.0, 0.0, 1.0),
                glam::Vec4::new(0.0, 1.0, 0.0, 1.0),
                glam::Vec4::new(0.0, 0.0, 1.0, 0.5),
            ][..]
        )
    );
    assert_eq!(
        from_bytes(triangle_gltf([0, 1, 2], "").as_bytes())
            .unwrap()
            .meshes[0]
            .tangents,
        None
    );
    let bytes = coloured_triangle(5121, true).replace("COLOR_0", "TANGENT");
    let err = from_bytes(bytes.as_bytes()).unwrap_err();
    assert!(
        matches!(err.kind, GltfErrorKind::Unsupported(ref m) if m.contains("TANGENT")),
        "{err}"
    );
}

/// The triangle with POSITION made sparse: `sparse` is the accessor's "sparse" member and
/// `view` says whether it keeps its buffer view. The buffer holds, after the triangle,
/// the u16 sparse indices `indices` (bytes 44..48) and two float positions (48..72).
fn sparse_triangle(view: bool, sparse: &str, indices: [u16; 2]) -> String {
    let mut bin = triangle_bin();
    for i in indices {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    for v in [[0.0f32, 2.0, 0.0], [0.5, 0.5, 1.0]] {
        for c in v {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    let b64 = base64::engine::general_purpose::STANDARD.encode(&bin);
    let view = if view { r#""bufferView":0,"# } else { "" };
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
        "accessors":[{{{view}"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,2,1]{sparse}}},
                     {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}},
                       {{"buffer":0,"byteOffset":44,"byteLength":4}},{{"buffer":0,"byteOffset":48,"byteLength":24}}],
        "buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{b64}"}}]}}"#,
        bin.len()
    )
}

/// Sparse accessors substitute their values over the buffer view's, or over zeros for an
/// accessor without a view; a sparse index past the elements, more sparse values than
/// elements, and sparse data past its view are typed errors.
#[test]
fn sparse_accessors_substitute_their_values() {
    use glam::Vec3;
    let sparse = |count: usize, index_type: u32, values_offset: usize| {
        format!(
            r#","sparse":{{"count":{count},"indices":{{"bufferView":2,"componentType":{index_type}}},"values":{{"bufferView":3,"byteOffset":{values_offset}}}}}"#
        )
    };
    let sparse_triangle_at = |view, sparse: &str| sparse_triangle(view, sparse, [2, 0]);
    let positions = |doc: &str| from_bytes(doc.as_bytes()).map(|s| s.meshes[0].positions.clone());
    // Indices [2, 0]: vertex 2 becomes (0, 2, 0), vertex 0 (0.5, 0.5, 1).
    assert_eq!(
        positions(&sparse_triangle_at(true, &sparse(2, 5123, 0))).unwrap(),
        [Vec3::new(0.5, 0.5, 1.0), Vec3::X, Vec3::new(0.0, 2.0, 0.0)]
    );
    // One value only, over zeros.
    assert_eq!(
        positions(&sparse_triangle_at(false, &sparse(1, 5123, 0))).unwrap(),
        [Vec3::ZERO, Vec3::ZERO, Vec3::new(0.0, 2.0, 0.0)]
    );
    // Read as u8 indices, bytes 2, 0, 0, 0 name vertex 2 and then vertex 0.
    assert_eq!(
        positions(&sparse_triangle_at(true, &sparse(2, 5121, 0))).unwrap(),
        [Vec3::new(0.5, 0.5, 1.0), Vec3::X, Vec3::new(0.0, 2.0, 0.0)]
    );
    // As u32, the two u16 indices read as one index, 2, and one value.
    assert_eq!(
        positions(&sparse_triangle_at(true, &sparse(1, 5125, 0))).unwrap(),
        [Vec3::ZERO, Vec3::X, Vec3::new(0.0, 2.0, 0.0)]
    );
    let kind = |doc: String| from_bytes(doc.as_bytes()).unwrap_err().kind;
    // Two u32 indices need 8 bytes of a 4-byte view; values from offset 12 run past theirs.
    assert!(matches!(
        kind(sparse_triangle_at(true, &sparse(2, 5125, 0))),
        GltfErrorKind::OutOfBounds(_)
    ));
    assert!(matches!(
        kind(sparse_triangle_at(true, &sparse(2, 5123, 12))),
        GltfErrorKind::OutOfBounds(_)
    ));
    // More sparse values than elements.
    let too_many = sparse_triangle_at(true, &sparse(4, 5121, 0));
    assert!(matches!(kind(too_many), GltfErrorKind::Malformed(_)));
    // An index past the three elements.
    let past = kind(sparse_triangle(true, &sparse(2, 5123, 0), [2, 9]));
    assert!(
        matches!(&past, GltfErrorKind::OutOfBounds(m) if m.contains("sparse index 9")),
        "{past:?}"
    );
}

/// A normal-mapped triangle with UVs and no TANGENT gets its tangents from the UVs at load
/// (glTF asks loaders to make them); the same triangle with an unmapped material gets none.
#[test]
fn normal_mapped_meshes_without_tangents_get_them_from_their_uvs() {
    let png = png_1x1([128, 128, 255, 255]);
    let mut bin = triangle_bin();
    let uv_start = bin.len();
    // U along +x, V along -y (glTF's V runs down the image): the tangent is +x, w = +1.
    for uv in [[0.0f32, 1.0], [1.0, 1.0], [0.0, 0.0]] {
        for c in uv {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    let png_start = bin.len();
    bin.extend_from_slice(&png);
    let b64 = base64::engine::general_purpose::STANDARD.encode(&bin);
    let doc = |material: &str| {
        format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
            "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"TEXCOORD_0":2}},"indices":1,"material":0}}]}}],
            "materials":[{material}],"textures":[{{"source":0}}],
            "images":[{{"bufferView":3,"mimeType":"image/png"}}],
            "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                         {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}},
                         {{"bufferView":2,"componentType":5126,"count":3,"type":"VEC2"}}],
            "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}},
                           {{"buffer":0,"byteOffset":{uv_start},"byteLength":24}},
                           {{"buffer":0,"byteOffset":{png_start},"byteLength":{}}}],
            "buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{b64}"}}]}}"#,
            png.len(),
            bin.len()
        )
    };
    let mapped = from_bytes(doc(r#"{"normalTexture":{"index":0}}"#).as_bytes()).unwrap();
    let tangents = mapped.meshes[0].tangents.clone().expect("tangents made");
    for t in tangents {
        assert!(
            (t - glam::Vec4::new(1.0, 0.0, 0.0, 1.0)).length() < 1e-6,
            "{t}"
        );
    }
    let plain =
        from_bytes(doc(r#"{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}"#).as_bytes())
            .unwrap();
    assert_eq!(plain.meshes[0].tangents, None);
}

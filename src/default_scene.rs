//! The built-in default scene, generated in code and shipped as `assets/default.glb`, so a
//! fresh clone renders a picture with no outside files: a checkered ground, a diffuse
//! sphere, a box, a mirror sphere and a glass sphere under one point light. Also the
//! deforming mesh that `dynamic` rebuilds every frame and the `kernels` bench times.

use glam::{Vec2, Vec3};

use crate::accel::Mesh;

/// A sphere of about `triangles` triangles (at least 32), displaced by a wave travelling
/// with `phase`: the mesh of the rebuild figures (`dynamic --deform-triangles`, the
/// `rebuild` rows of `cargo bench -p quadray_bench`). A new phase gives the same topology
/// with every vertex moved.
pub fn deforming_blob(triangles: u32, phase: f32, center: Vec3, radius: f32) -> Mesh {
    let rings = ((triangles as f32 / 2.0).sqrt() / 1.414).max(4.0) as u32;
    let seg = (triangles / (2 * rings)).max(4);
    let mut pos = Vec::new();
    for j in 0..=rings {
        let th = j as f32 / rings as f32 * std::f32::consts::PI;
        for i in 0..=seg {
            let ph = i as f32 / seg as f32 * std::f32::consts::TAU;
            let d = Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin());
            let wave = 1.0 + 0.15 * (4.0 * d.y + 3.0 * d.x + phase).sin();
            pos.push(center + d * radius * wave);
        }
    }
    Mesh::try_new(pos, sphere_triangles(rings, seg), None, None, vec![]).unwrap_or_default()
}

/// The triangles of a latitude-longitude sphere whose `(rings + 1) x (seg + 1)` vertices
/// are stored ring by ring: two per grid cell.
fn sphere_triangles(rings: u32, seg: u32) -> Vec<[u32; 3]> {
    let mut idx = Vec::with_capacity((2 * rings * seg) as usize);
    for j in 0..rings {
        for i in 0..seg {
            let a = j * (seg + 1) + i;
            let b = a + seg + 1;
            idx.push([a, a + 1, b]);
            idx.push([a + 1, b + 1, b]);
        }
    }
    idx
}

/// Path of the shipped scene, relative to the workspace root.
pub const DEFAULT_SCENE_PATH: &str = "assets/default.glb";

struct Geo {
    pos: Vec<Vec3>,
    nrm: Vec<Vec3>,
    uv: Vec<Vec2>,
    idx: Vec<u32>,
}

fn sphere(r: f32, seg: u32, rings: u32) -> Geo {
    let mut g = Geo {
        pos: vec![],
        nrm: vec![],
        uv: vec![],
        idx: vec![],
    };
    for j in 0..=rings {
        let v = j as f32 / rings as f32;
        let th = v * std::f32::consts::PI;
        for i in 0..=seg {
            let u = i as f32 / seg as f32;
            let ph = u * std::f32::consts::TAU;
            let n = Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin());
            g.pos.push(n * r);
            g.nrm.push(n);
            g.uv.push(Vec2::new(u, v));
        }
    }
    g.idx = sphere_triangles(rings, seg).into_iter().flatten().collect();
    g
}

fn cube(h: f32) -> Geo {
    let mut g = Geo {
        pos: vec![],
        nrm: vec![],
        uv: vec![],
        idx: vec![],
    };
    let axes = [
        Vec3::X,
        Vec3::NEG_X,
        Vec3::Y,
        Vec3::NEG_Y,
        Vec3::Z,
        Vec3::NEG_Z,
    ];
    for n in axes {
        let t = if n.y.abs() > 0.5 { Vec3::X } else { Vec3::Y };
        let b = n.cross(t);
        let base = g.pos.len() as u32;
        for (du, dv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            g.pos.push((n + t * du + b * dv) * h);
            g.nrm.push(n);
            g.uv.push(Vec2::new((du + 1.0) / 2.0, (dv + 1.0) / 2.0));
        }
        // Counter-clockwise seen from outside.
        g.idx
            .extend_from_slice(&[base, base + 2, base + 1, base, base + 3, base + 2]);
    }
    g
}

fn ground(half: f32, repeats: f32) -> Geo {
    let pos = vec![
        Vec3::new(-half, 0.0, -half),
        Vec3::new(half, 0.0, -half),
        Vec3::new(half, 0.0, half),
        Vec3::new(-half, 0.0, half),
    ];
    let uv = vec![
        Vec2::new(0.0, 0.0),
        Vec2::new(repeats, 0.0),
        Vec2::new(repeats, repeats),
        Vec2::new(0.0, repeats),
    ];
    Geo {
        pos,
        nrm: vec![Vec3::Y; 4],
        uv,
        idx: vec![0, 2, 1, 0, 3, 2],
    }
}

fn checker_png() -> Vec<u8> {
    let n = 64u32;
    let mut px = Vec::with_capacity((n * n * 4) as usize);
    for y in 0..n {
        for x in 0..n {
            let on = ((x / 8) + (y / 8)) % 2 == 0;
            let c: [u8; 4] = if on {
                [225, 215, 190, 255]
            } else {
                [70, 90, 110, 255]
            };
            px.extend_from_slice(&c);
        }
    }
    let mut out = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(enc, &px, n, n, image::ExtendedColorType::Rgba8)
        .expect("encoding a fixed in-memory PNG");
    out
}

/// The default scene as GLB bytes (deterministic: the same bytes every time).
pub fn default_scene_glb() -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut push_view = |bin: &mut Vec<u8>, bytes: &[u8], target: Option<u32>| -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let off = bin.len();
        bin.extend_from_slice(bytes);
        let t = target
            .map(|t| format!(",\"target\":{t}"))
            .unwrap_or_default();
        views.push(format!(
            "{{\"buffer\":0,\"byteOffset\":{off},\"byteLength\":{}{t}}}",
            bytes.len()
        ));
        views.len() - 1
    };
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let geos = [
        ("ground", ground(6.0, 6.0), Vec3::ZERO, 0),
        (
            "diffuse_sphere",
            sphere(0.8, 48, 24),
            Vec3::new(-1.6, 0.8, 0.2),
            1,
        ),
        ("box", cube(0.6), Vec3::new(0.2, 0.6, -1.4), 2),
        (
            "mirror_sphere",
            sphere(0.7, 48, 24),
            Vec3::new(1.5, 0.7, -0.3),
            3,
        ),
        (
            "glass_sphere",
            sphere(0.5, 48, 24),
            Vec3::new(0.1, 0.5, 1.1),
            4,
        ),
    ];
    let mut meshes = Vec::new();
    let mut nodes = Vec::new();
    for (i, (name, g, at, mat)) in geos.iter().enumerate() {
        let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
        for p in &g.pos {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        let pv = push_view(
            &mut bin,
            &f32s(&g.pos.iter().flat_map(|p| p.to_array()).collect::<Vec<_>>()),
            Some(34962),
        );
        let nv = push_view(
            &mut bin,
            &f32s(&g.nrm.iter().flat_map(|p| p.to_array()).collect::<Vec<_>>()),
            Some(34962),
        );
        let tv = push_view(
            &mut bin,
            &f32s(&g.uv.iter().flat_map(|p| p.to_array()).collect::<Vec<_>>()),
            Some(34962),
        );
        let iv = push_view(
            &mut bin,
            &g.idx
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect::<Vec<_>>(),
            Some(34963),
        );
        let n = g.pos.len();
        let a0 = accessors.len();
        accessors.push(format!(
            "{{\"bufferView\":{pv},\"componentType\":5126,\"count\":{n},\"type\":\"VEC3\",\"min\":[{},{},{}],\"max\":[{},{},{}]}}",
            lo.x, lo.y, lo.z, hi.x, hi.y, hi.z
        ));
        accessors.push(format!(
            "{{\"bufferView\":{nv},\"componentType\":5126,\"count\":{n},\"type\":\"VEC3\"}}"
        ));
        accessors.push(format!(
            "{{\"bufferView\":{tv},\"componentType\":5126,\"count\":{n},\"type\":\"VEC2\"}}"
        ));
        accessors.push(format!(
            "{{\"bufferView\":{iv},\"componentType\":5125,\"count\":{},\"type\":\"SCALAR\"}}",
            g.idx.len()
        ));
        meshes.push(format!(
            "{{\"name\":\"{name}\",\"primitives\":[{{\"attributes\":{{\"POSITION\":{a0},\"NORMAL\":{},\"TEXCOORD_0\":{}}},\"indices\":{},\"material\":{mat}}}]}}",
            a0 + 1,
            a0 + 2,
            a0 + 3
        ));
        nodes.push(format!(
            "{{\"name\":\"{name}\",\"mesh\":{i},\"translation\":[{},{},{}]}}",
            at.x, at.y, at.z
        ));
    }
    let img_view = push_view(&mut bin, &checker_png(), None);
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let n_mesh_nodes = nodes.len();
    nodes.push("{\"name\":\"light\",\"translation\":[2.5,5.0,3.0],\"extensions\":{\"KHR_lights_punctual\":{\"light\":0}}}".into());
    // Camera at (5.2, 3.1, 6.4) looking at (0, 0.5, 0): quaternion of that view.
    let eye = Vec3::new(5.2, 3.1, 6.4);
    let target = Vec3::new(0.0, 0.5, 0.0);
    let f = (target - eye).normalize();
    let r = f.cross(Vec3::Y).normalize();
    let u = r.cross(f);
    let q = glam::Quat::from_mat3(&glam::Mat3::from_cols(r, u, -f));
    nodes.push(format!(
        "{{\"name\":\"camera\",\"camera\":0,\"translation\":[{},{},{}],\"rotation\":[{},{},{},{}]}}",
        eye.x, eye.y, eye.z, q.x, q.y, q.z, q.w
    ));
    let scene_nodes: Vec<String> = (0..nodes.len()).map(|i| i.to_string()).collect();
    let _ = n_mesh_nodes;
    let json = format!(
        concat!(
            "{{\"asset\":{{\"version\":\"2.0\",\"generator\":\"quadray default_scene\"}},",
            "\"extensionsUsed\":[\"KHR_lights_punctual\",\"KHR_materials_transmission\",\"KHR_materials_ior\"],",
            "\"extensions\":{{\"KHR_lights_punctual\":{{\"lights\":[{{\"type\":\"point\",\"color\":[1,0.95,0.9],\"intensity\":120}}]}}}},",
            "\"scene\":0,\"scenes\":[{{\"nodes\":[{}]}}],\"nodes\":[{}],\"meshes\":[{}],",
            "\"materials\":[",
            "{{\"name\":\"checker\",\"pbrMetallicRoughness\":{{\"baseColorTexture\":{{\"index\":0}},\"metallicFactor\":0,\"roughnessFactor\":1}}}},",
            "{{\"name\":\"red\",\"pbrMetallicRoughness\":{{\"baseColorFactor\":[0.8,0.12,0.1,1],\"metallicFactor\":0,\"roughnessFactor\":0.9}}}},",
            "{{\"name\":\"blue\",\"pbrMetallicRoughness\":{{\"baseColorFactor\":[0.15,0.3,0.8,1],\"metallicFactor\":0,\"roughnessFactor\":0.9}}}},",
            "{{\"name\":\"mirror\",\"pbrMetallicRoughness\":{{\"baseColorFactor\":[0.95,0.95,0.95,1],\"metallicFactor\":1,\"roughnessFactor\":0}}}},",
            "{{\"name\":\"glass\",\"pbrMetallicRoughness\":{{\"baseColorFactor\":[1,1,1,1],\"metallicFactor\":0,\"roughnessFactor\":0}},",
            "\"extensions\":{{\"KHR_materials_transmission\":{{\"transmissionFactor\":1}},\"KHR_materials_ior\":{{\"ior\":1.5}}}}}}",
            "],",
            "\"textures\":[{{\"source\":0,\"sampler\":0}}],\"samplers\":[{{\"wrapS\":10497,\"wrapT\":10497,\"magFilter\":9729}}],",
            "\"images\":[{{\"bufferView\":{},\"mimeType\":\"image/png\"}}],",
            "\"cameras\":[{{\"type\":\"perspective\",\"perspective\":{{\"yfov\":0.7,\"znear\":0.05,\"aspectRatio\":1.3333}}}}],",
            "\"accessors\":[{}],\"bufferViews\":[{}],\"buffers\":[{{\"byteLength\":{}}}]}}"
        ),
        scene_nodes.join(","),
        nodes.join(","),
        meshes.join(","),
        img_view,
        accessors.join(","),
        views.join(","),
        bin.len()
    );
    let mut json = json.into_bytes();
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

//! Command-line pieces shared by the examples.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use glam::Vec3;
use quadray::kernel::Camera;

/// Parses `x,y,z`.
pub fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>().map_err(|e| format!("{s:?}: {e}")))
        .collect::<Result<_, _>>()?;
    if v.len() != 3 {
        return Err(format!("{s:?}: expected x,y,z"));
    }
    Ok(Vec3::new(v[0], v[1], v[2]))
}

/// Parses `ex,ey,ez:tx,ty,tz:ux,uy,uz:vfov`.
pub fn parse_camera(s: &str) -> Result<Camera, String> {
    let p: Vec<&str> = s.split(':').collect();
    if p.len() != 4 {
        return Err(format!("{s:?}: expected eye:target:up:vfov"));
    }
    Ok(Camera {
        eye: parse_vec3(p[0])?,
        target: parse_vec3(p[1])?,
        up: parse_vec3(p[2])?,
        vfov_deg: p[3].parse().map_err(|e| format!("{s:?}: vfov: {e}"))?,
    })
}

/// Parses `WxH`.
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("{s:?}: expected WxH"))?;
    let w: u32 = w.parse().map_err(|e| format!("{s:?}: {e}"))?;
    let h: u32 = h.parse().map_err(|e| format!("{s:?}: {e}"))?;
    if w == 0 || h == 0 {
        return Err(format!("{s:?}: width and height must be at least 1"));
    }
    Ok((w, h))
}

/// The scene to load: the one given, else the shipped default scene.
pub fn scene_path(arg: Option<&Path>) -> PathBuf {
    match arg {
        Some(p) => p.to_path_buf(),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join(quadray::default_scene::DEFAULT_SCENE_PATH),
    }
}

/// Prints `error: ...` and ends the example (examples are programs; the library never exits).
pub fn die(msg: impl std::fmt::Display) -> ! {
    eprintln!("error: {msg}");
    std::process::exit(1);
}

/// Loads a glTF file or ends with its error.
pub fn load_or_exit(path: &Path) -> quadray::gltf::GltfScene {
    quadray::gltf::load(path).unwrap_or_else(|e| die(e))
}

/// Creates the frame folder of a headless run, if one was given.
pub fn create_out_dir(dir: Option<&Path>) {
    if let Some(dir) = dir {
        if let Err(e) = std::fs::create_dir_all(dir) {
            die(format!("{}: {e}", dir.display()));
        }
    }
}

/// Opens a `w x h` window, or ends saying how to run headless (`hint`).
pub fn window_or_exit(title: &str, w: u32, h: u32, hint: &str) -> minifb::Window {
    minifb::Window::new(
        title,
        w as usize,
        h as usize,
        minifb::WindowOptions::default(),
    )
    .unwrap_or_else(|e| die(format!("cannot open a window ({e}); {hint}")))
}

/// Writes frame `f` of a headless run to `dir/frameNNNN.png`.
pub fn write_frame(dir: &Path, f: u32, img: &quadray::plugin::RenderedImage) {
    let p = dir.join(format!("frame{f:04}.png"));
    if let Err(e) = quadray::sched::write_png(&p, img.width, img.height, &img.rgba8) {
        die(format!("{}: {e}", p.display()));
    }
}

/// RGBA8 rows to minifb's 0RGB words.
pub fn to_window_pixels(buf: &mut [u32], rgba8: &[u8]) {
    for (d, p) in buf.iter_mut().zip(rgba8.chunks_exact(4)) {
        *d = (p[0] as u32) << 16 | (p[1] as u32) << 8 | p[2] as u32;
    }
}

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

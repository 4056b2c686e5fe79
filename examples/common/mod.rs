//! Command-line pieces shared by the examples.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use glam::Vec3;
use quadray::kernel::Camera;

/// An app with the quadray plugins and a scene spawned, for the ECS examples.
pub struct SceneApp {
    pub app: bevy_app::App,
    /// World bounds of the scene.
    pub bounds: quadray::accel::Aabb,
    /// A view framing the bounds (the camera spawned when the file has none).
    pub framing: Camera,
    /// Whether the file brought lights of its own.
    pub had_lights: bool,
}

/// Loads the scene at `scene` (default: the built-in one; exits on an error), adds
/// `QuadrayPlugins` (with `workers` workers when given), spawns the scene's entities in
/// `layout` and, when the file has no camera, a `w` x `h` camera framing it.
pub fn scene_app(
    scene: Option<&Path>,
    w: u32,
    h: u32,
    workers: Option<usize>,
    layout: quadray::Layout,
) -> SceneApp {
    use quadray::prelude::*;
    let data = load_or_exit(&scene_path(scene));
    let bounds = data.bounds();
    let mut app = bevy_app::App::new();
    app.add_plugins(QuadrayPlugins);
    if let Some(n) = workers {
        app.world_mut()
            .resource_mut::<quadray::plugin::QuadraySettings>()
            .workers = n.max(1);
    }
    let had_camera = !data.cameras.is_empty();
    let had_lights = !data.lights.is_empty();
    if let Err(e) = quadray::plugin::spawn_gltf(app.world_mut(), data, w, h, layout) {
        die(e);
    }
    let framing = quadray::framing_camera(&bounds, 45.0);
    if !had_camera {
        spawn_camera(app.world_mut(), &framing, w, h);
    }
    SceneApp {
        app,
        bounds,
        framing,
        had_lights,
    }
}

/// Spawns a rendering `w` x `h` camera (default kernel) placed and aimed as `c`.
pub fn spawn_camera(world: &mut bevy_ecs::world::World, c: &Camera, w: u32, h: u32) {
    use quadray::prelude::*;
    world.spawn((
        TraceCamera {
            vfov_deg: c.vfov_deg,
            width: w,
            height: h,
        },
        TraceKernel::default(),
        RenderedImage::default(),
        bevy_transform::components::Transform::from_translation(c.eye).looking_at(c.target, c.up),
    ));
}

/// Parses `x,y,z`.
pub fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>().map_err(|e| format!("{s:?}: {e}")))
        .collect::<Result<_, _>>()?;
    if v.len() != 3 {
        return Err(format!("{s:?}: expected x,y,z"));
    }
    if !v.iter().all(|x| x.is_finite()) {
        // "inf" and "nan" parse as floats, but no position or direction is there.
        return Err(format!("{s:?}: every component must be finite"));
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

/// Parses `instanced` or `flatten` (how `spawn_gltf` lays a file out).
pub fn parse_layout(s: &str) -> Result<quadray::Layout, String> {
    [quadray::Layout::Instanced, quadray::Layout::Flatten]
        .into_iter()
        .find(|&l| layout_name(l) == s)
        .ok_or_else(|| format!("{s:?}: expected instanced or flatten"))
}

/// The name `parse_layout` reads.
pub fn layout_name(l: quadray::Layout) -> &'static str {
    match l {
        quadray::Layout::Instanced => "instanced",
        quadray::Layout::Flatten => "flatten",
    }
}

/// Parses a tone curve's name: `clamp`, `reinhard` or `aces`.
pub fn parse_tone_map(s: &str) -> Result<quadray::shade::ToneMap, String> {
    quadray::shade::ToneMap::from_name(s)
        .ok_or_else(|| format!("{s:?}: expected clamp, reinhard or aces"))
}

/// Parses an exposure in stops, -20 to 20.
pub fn parse_exposure(s: &str) -> Result<f32, String> {
    let ev: f32 = s.parse().map_err(|e| format!("{s:?}: {e}"))?;
    if !(-20.0..=20.0).contains(&ev) {
        return Err(format!("{s:?}: expected stops from -20 to 20"));
    }
    Ok(ev)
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

/// Ends the run with the error of frame `f`, if it had one; else prints what it left out
/// (`RenderStatus::skipped`) when that differs from the frame before, so that a warning
/// shows once rather than every frame.
pub fn check_frame(
    status: &quadray::plugin::RenderStatus,
    f: impl std::fmt::Display,
    last_skipped: &mut Vec<quadray::plugin::Skipped>,
) {
    if let Some(e) = &status.error {
        die(format!("frame {f}: {e}"));
    }
    if status.skipped != *last_skipped {
        for s in &status.skipped {
            eprintln!("warning: {s}");
        }
        last_skipped.clone_from(&status.skipped);
    }
}

/// Loads a glTF file or ends with its error.
pub fn load_or_exit(path: &Path) -> quadray::gltf::GltfScene {
    quadray::gltf::load(path).unwrap_or_else(|e| die(e))
}

/// The file frame `f` of a headless run goes to.
fn frame_path(dir: &Path, f: u32) -> PathBuf {
    dir.join(format!("frame{f:04}.png"))
}

/// Creates the frame folder of a headless run, if one was given, and ends the run before
/// it starts if one of its `frames` files is already there: a run never replaces files.
pub fn create_out_dir(dir: Option<&Path>, frames: u32) {
    let Some(dir) = dir else { return };
    if let Err(e) = std::fs::create_dir_all(dir) {
        die(format!("{}: {e}", dir.display()));
    }
    if let Some(p) = (0..frames).map(|f| frame_path(dir, f)).find(|p| p.exists()) {
        die(format!(
            "{} exists; frames never replace files: empty the folder or pick another --out",
            p.display()
        ));
    }
}

/// `stem-N.png` in the working folder with the lowest `N` from `next` on that names no
/// file yet, and the `N` after it (screenshots of one session never replace another's).
pub fn unused_shot_path(stem: &str, next: u32) -> (PathBuf, u32) {
    let mut n = next;
    loop {
        let p = PathBuf::from(format!("{stem}-{n}.png"));
        if !p.exists() {
            return (p, n + 1);
        }
        n += 1;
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
    let p = frame_path(dir, f);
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

/// A scene of `../shared/scenes/scenes.json` (CONVENTIONS.md): its file, camera and light.
pub struct ManifestScene {
    pub name: String,
    pub file: PathBuf,
    pub camera: Camera,
    pub light: Vec3,
}

/// The scenes of the manifest at `path` (only the one named `only`, when given), files
/// resolved beside it.
pub fn manifest_scenes(path: &Path, only: Option<&str>) -> Result<Vec<ManifestScene>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let v3 = |v: &serde_json::Value| -> Result<Vec3, String> {
        let a = v
            .as_array()
            .filter(|a| a.len() == 3)
            .ok_or("bad vector in manifest")?;
        let f = |i: usize| {
            a[i].as_f64()
                .map(|x| x as f32)
                .ok_or("bad number in manifest")
        };
        Ok(Vec3::new(f(0)?, f(1)?, f(2)?))
    };
    let mut scenes = Vec::new();
    for s in json.as_array().ok_or("manifest is not a list")? {
        let name = s["name"].as_str().ok_or("scene without name")?.to_string();
        if only.is_some_and(|o| o != name) {
            continue;
        }
        let c = &s["camera"];
        scenes.push(ManifestScene {
            file: dir.join(s["file"].as_str().ok_or("scene without file")?),
            camera: Camera {
                eye: v3(&c["eye"])?,
                target: v3(&c["target"])?,
                up: v3(&c["up"])?,
                vfov_deg: c["vfov_deg"].as_f64().ok_or("no vfov")? as f32,
            },
            light: v3(&s["light"]["position"])?,
            name,
        });
    }
    if scenes.is_empty() {
        return Err("no scene selected".into());
    }
    Ok(scenes)
}

/// A kd-tree preset by name (`KdSettings::PRESETS`), for `--preset`.
pub fn parse_preset(s: &str) -> Result<quadray::accel::KdSettings, String> {
    quadray::accel::KdSettings::preset(s).ok_or_else(|| {
        let names: Vec<_> = quadray::accel::KdSettings::PRESETS
            .iter()
            .map(|p| p.0)
            .collect();
        format!("{s:?}: not a preset ({})", names.join(", "))
    })
}

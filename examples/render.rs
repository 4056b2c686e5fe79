//! Renders one shaded frame headless to a PNG (and optionally a depth PFM).
//!
//! `cargo run --release --example render -- [--scene FILE] [--camera ex,ey,ez:tx,ty,tz:ux,uy,uz:vfov]
//!  [--light x,y,z] [--size 800x600] [--threads N] [--kernel auto] [--preset balanced]
//!  [--out frame.png] [--depth depth.pfm]`

mod common;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use quadray::kernel::{Kernel, KernelSelection};
use quadray::sched::{
    Frame, RenderSettings, WorkerPool, render_frame_into, render_frame_with_progress, tile_count,
    write_pfm, write_png,
};
use quadray::{Layout, prepare};

#[derive(Parser)]
#[command(about = "Render one frame of a glTF scene (default: the built-in scene) to PNG")]
struct Args {
    /// glTF or GLB scene (default: assets/default.glb)
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Camera as ex,ey,ez:tx,ty,tz:ux,uy,uz:vfov (default: the file's camera, else a framing view)
    #[arg(long, value_parser = common::parse_camera, allow_hyphen_values = true)]
    camera: Option<quadray::kernel::Camera>,
    /// Point light position (default: the file's lights, else one above the camera)
    #[arg(long, value_parser = common::parse_vec3, allow_hyphen_values = true)]
    light: Option<glam::Vec3>,
    /// Image size WxH
    #[arg(long, default_value = "800x600", value_parser = common::parse_size)]
    size: (u32, u32),
    /// Threads tracing tiles (this one and N - 1 helpers)
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Kernel: mono, packet4, packet8, packet16, packet32, packet64 or auto
    #[arg(long, default_value = "auto")]
    kernel: String,
    /// kd-tree preset: fast, balanced or quality (refines every node's cut, where
    /// balanced refines those of up to 4096 triangles: more build time for about the same
    /// rays), or rebuild
    #[arg(long, default_value = "balanced", value_parser = common::parse_preset)]
    preset: quadray::accel::KdSettings,
    /// Samples per pixel along each axis (n x n stratified), 1 to 16
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=16))]
    spp: u32,
    /// Reflection and refraction depth
    #[arg(long, default_value_t = 3)]
    max_depth: u32,
    /// Output PNG (an existing file is replaced only when named here)
    #[arg(long)]
    out: Option<PathBuf>,
    /// Shade every pixel one by one instead of coherent groups of four in SIMD (A/B timing)
    #[arg(long)]
    no_simd_shading: bool,
    /// Shade in the baseline SSE2 build instead of its AVX2 (VEX-encoded) copy (A/B timing)
    #[arg(long)]
    no_vex_shading: bool,
    /// Read every texture at full resolution instead of the mip level of each ray cone's
    /// footprint (A/B timing and comparison)
    #[arg(long)]
    no_texture_lod: bool,
    /// Trace every tile, even one whose rays' frustum holds no geometry (A/B timing)
    #[arg(long)]
    no_tile_cull: bool,
    /// Tile side in pixels, a multiple of 4 (default: the scheduler's measured default)
    #[arg(long, value_parser = parse_tile)]
    tile: Option<u32>,
    /// Render this many extra frames and report the median frame time as fps
    #[arg(long, default_value_t = 0)]
    repeat: usize,
    /// Also write the primary-ray depth as PFM (CONVENTIONS.md)
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Exposure in stops (+1 doubles the radiance shown)
    #[arg(long, default_value_t = 0.0, value_parser = common::parse_exposure, allow_hyphen_values = true)]
    exposure: f32,
    /// Tone curve after the exposure: clamp (clip above white), reinhard or aces
    #[arg(long, default_value = "clamp", value_parser = common::parse_tone_map)]
    tonemap: quadray::shade::ToneMap,
}

/// A tile side as the scheduler takes it: a positive multiple of 4 (it would round any
/// other value up, and the timing would not be of the side asked for).
fn parse_tile(s: &str) -> Result<u32, String> {
    let side: u32 = s.parse().map_err(|e| format!("{s:?}: {e}"))?;
    if side == 0 || !side.is_multiple_of(4) {
        return Err(format!(
            "{side}: the tile side must be a positive multiple of 4"
        ));
    }
    Ok(side)
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<(), String> {
    let out = match &args.out {
        Some(p) => p.clone(),
        None => {
            let p = PathBuf::from("frame.png");
            if p.exists() {
                return Err("frame.png exists; name it with --out frame.png to replace it, or pick another --out".into());
            }
            p
        }
    };
    let kernel = Kernel::from_name(&args.kernel)
        .ok_or_else(|| format!("unknown kernel {:?}", args.kernel))?;
    let sel = KernelSelection::new(kernel)
        .ok_or_else(|| format!("this CPU cannot run {} natively", kernel.name()))?;
    let path = common::scene_path(args.scene.as_deref());
    let data = quadray::gltf::load(&path).map_err(|e| e.to_string())?;
    for w in &data.warnings {
        eprintln!("warning: {w}");
    }
    let has_lights = !data.lights.is_empty();
    let mut prepared = prepare(data, Layout::Flatten, &args.preset).map_err(|e| e.to_string())?;
    let camera = args
        .camera
        .or(prepared.camera)
        .unwrap_or_else(|| quadray::framing_camera(&prepared.bounds, 45.0));
    if let Some(l) = args.light {
        prepared.shading.lights = vec![quadray::scene_light(l, &prepared.bounds)];
    } else if !has_lights {
        let above =
            camera.eye + camera.up.normalize_or_zero() * (0.25 * prepared.bounds.diagonal());
        prepared.shading.lights = vec![quadray::scene_light(above, &prepared.bounds)];
    }
    let rays = camera
        .primary_rays(args.size.0, args.size.1)
        .map_err(|e| e.to_string())?;
    let pool = WorkerPool::new(args.threads).map_err(|e| e.to_string())?;
    let mut settings = RenderSettings {
        samples_axis: args.spp,
        depth: args.depth.is_some(),
        ..Default::default()
    };
    settings.shade.max_depth = args.max_depth;
    settings.shade.simd = !args.no_simd_shading;
    settings.shade.vex = !args.no_vex_shading;
    settings.texture_lod = !args.no_texture_lod;
    settings.cull_empty_tiles = !args.no_tile_cull;
    settings.display = quadray::shade::DisplayMapping {
        exposure: args.exposure,
        tone_map: args.tonemap,
    };
    if let Some(t) = args.tile {
        settings.tile = t;
    }
    settings.shade.scene_diagonal = prepared.bounds.diagonal();
    let total = tile_count(args.size.0, args.size.1, settings.tile);
    let done = AtomicUsize::new(0);
    let finished = AtomicBool::new(false);
    let start = Instant::now();
    let frame = std::thread::scope(|s| {
        s.spawn(|| {
            // Progress on stderr once a render takes longer than a second.
            let mut shown = false;
            while !finished.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(100));
                if start.elapsed() > Duration::from_secs(1) && !finished.load(Ordering::Relaxed) {
                    eprint!(
                        "\rrendering: {:>3}% of {total} tiles",
                        done.load(Ordering::Relaxed) * 100 / total.max(1)
                    );
                    shown = true;
                }
            }
            if shown {
                eprintln!("\rrendering: 100% of {total} tiles");
            }
        });
        let f = render_frame_with_progress(
            &pool,
            sel,
            &prepared.scene,
            &prepared.shading,
            &rays,
            &settings,
            &done,
        );
        finished.store(true, Ordering::Relaxed);
        f
    })
    .map_err(|e| e.to_string())?;
    // Where the workers' time went: in the first frame, or the median one of --repeat.
    let mut breakdown = ("the first frame", frame.worker_time);
    if args.repeat > 0 {
        let mut times = Vec::new();
        // One frame's buffers reused, as an app rendering every frame would.
        let mut f = Frame::default();
        for _ in 0..args.repeat {
            render_frame_into(
                &pool,
                sel,
                &prepared.scene,
                &prepared.shading,
                &rays,
                &settings,
                &mut f,
            )
            .map_err(|e| e.to_string())?;
            times.push((f.seconds, f.worker_time));
        }
        times.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (med, med_time) = times[times.len() / 2];
        breakdown = ("the median frame", med_time);
        println!(
            "{{\"scene\":\"{}\",\"kernel\":\"{}\",\"threads\":{},\"width\":{},\"height\":{},\"frames\":{},\"frame_ms\":{:.2},\"fps\":{:.2}}}",
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            sel.kernel().name(),
            pool.workers(),
            args.size.0,
            args.size.1,
            args.repeat,
            med * 1e3,
            1.0 / med
        );
    }
    write_png(&out, frame.width, frame.height, &frame.rgba8)
        .map_err(|e| format!("{}: {e}", out.display()))?;
    if let (Some(p), Some(d)) = (&args.depth, &frame.depth) {
        write_pfm(p, frame.width, frame.height, d).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    eprintln!(
        "{}: {} triangles, {}x{} with {} ({}) on {} threads: build {:.0} ms, frame {:.1} ms, wrote {}",
        path.display(),
        prepared
            .build_stats
            .iter()
            .map(|s| s.triangles)
            .sum::<usize>(),
        frame.width,
        frame.height,
        sel.kernel().name(),
        sel.backend().name(),
        pool.workers(),
        prepared.build_ms,
        frame.seconds * 1e3,
        out.display()
    );
    let primary =
        u64::from(frame.width) * u64::from(frame.height) * u64::from(settings.samples_axis.pow(2));
    eprintln!(
        "rays: {primary} primary, {} shadow, {} secondary; {:.1}% of shaded slots four at a time; {} of {} tiles background only",
        frame.shadow_rays,
        frame.secondary_rays,
        100.0 * frame.simd_slots as f64 / frame.shaded_slots.max(1) as f64,
        frame.background_tiles,
        tile_count(frame.width, frame.height, settings.tile),
    );
    let (which, w) = breakdown;
    eprintln!(
        "worker time of {which}, summed over workers: tracing {:.1} ms, shading {:.1} ms, ray generation, culling and encode {:.1} ms",
        w.trace * 1e3,
        w.shade * 1e3,
        w.other * 1e3
    );
    Ok(())
}

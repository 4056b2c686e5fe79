//! Shaded frames through the ECS plugin, as an app gets them: each scene spawned with
//! `spawn_gltf` (in each layout asked for: one tree per mesh under the top level, or the
//! file flattened into one tree as `render` and `bench` trace it), its file's cameras and
//! lights replaced by the manifest's camera and light, then `App::update` timed for each
//! kernel and worker count.
//!
//! `cargo run --release --example plugin_fps -- --manifest ../shared/scenes/scenes.json
//!  [--only NAME] [--kernel auto,mono] [--workers 1,2] [--layout instanced,flatten]
//!  [--frames 15] [--size 800x600] [--trees refined|first]`
//!
//! One JSON line per (scene, layout, kernel, workers): the median frame's wall time and fps, and the
//! median of each part of it from `RenderStatus` and `TreeCache`: tree rebuilds, the top
//! level, and the workers' time in tracing, shading and the rest (summed over workers).
//! With `--trees refined` (the default) frames are timed once every mesh has its refined
//! tree (`AccelSettings::refine`), and `refine_s` is how long after the first frame that
//! took; `--trees first` turns refining off and times the trees built in the first frame.

mod common;

use std::path::PathBuf;
use std::time::Instant;

use bevy_app::App;
use bevy_ecs::prelude::*;
use clap::Parser;
use quadray::kernel::Kernel;
use quadray::plugin::{AccelSettings, QuadraySettings, RenderStatus, TreeCache, spawn_gltf};
use quadray::prelude::*;

#[derive(Parser)]
struct Args {
    /// Scene manifest (CONVENTIONS.md), e.g. ../shared/scenes/scenes.json
    #[arg(long)]
    manifest: PathBuf,
    /// Only this scene of the manifest
    #[arg(long)]
    only: Option<String>,
    /// Kernels, comma-separated (mono, packet4, packet8, packet16, packet32, packet64, auto)
    #[arg(long, default_value = "auto,mono", value_delimiter = ',', value_parser = parse_kernel)]
    kernel: Vec<Kernel>,
    /// Worker counts, comma-separated
    #[arg(long, default_value = "1,2", value_delimiter = ',', value_parser = clap::value_parser!(u16).range(1..))]
    workers: Vec<u16>,
    /// Timed frames per kernel and worker count (after two untimed ones)
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u32).range(1..))]
    frames: u32,
    #[arg(long, default_value = "800x600", value_parser = common::parse_size)]
    size: (u32, u32),
    /// How spawn_gltf lays each file out, comma-separated: instanced (one tree per mesh
    /// under the top level), flatten (one static mesh)
    #[arg(long, default_value = "instanced,flatten", value_delimiter = ',', value_parser = common::parse_layout)]
    layout: Vec<quadray::Layout>,
    /// Which trees frames are timed through: refined (wait for every mesh's refined tree)
    /// or first (refining off)
    #[arg(long, default_value = "refined", value_parser = ["refined", "first"])]
    trees: String,
}

fn parse_kernel(s: &str) -> Result<Kernel, String> {
    Kernel::from_name(s).ok_or_else(|| format!("{s:?}: not a kernel"))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let args = Args::parse();
    let scenes = common::manifest_scenes(&args.manifest, args.only.as_deref())
        .unwrap_or_else(|e| common::die(e));
    let (w, h) = args.size;
    for (scene, &layout) in scenes
        .iter()
        .flat_map(|s| args.layout.iter().map(move |l| (s, l)))
    {
        let mut data = common::load_or_exit(&scene.file);
        let bounds = data.bounds();
        data.cameras.clear();
        data.lights.clear();
        let mut app = App::new();
        app.add_plugins(QuadrayPlugins);
        let refine = args.trees == "refined";
        if !refine {
            app.world_mut().resource_mut::<AccelSettings>().refine = None;
        }
        if let Err(e) = spawn_gltf(app.world_mut(), data, w, h, layout) {
            common::die(format!("{}: {e}", scene.file.display()));
        }
        common::spawn_camera(app.world_mut(), &scene.camera, w, h);
        app.world_mut()
            .spawn(TraceLight(quadray::scene_light(scene.light, &bounds)));
        let instances = app
            .world_mut()
            .query::<&MeshInstance>()
            .iter(app.world())
            .count();
        let mut skipped = Vec::new();
        // Frames render while the refined trees build, as in an app; the time until the
        // last one is in is reported, and the timed frames come after it.
        let start = Instant::now();
        let mut f = 0;
        loop {
            app.update();
            common::check_frame(app.world().resource::<RenderStatus>(), f, &mut skipped);
            f += 1;
            let cache = app.world().resource::<TreeCache>();
            if let Some((e, msg)) = cache.failed_refinements.first() {
                common::die(format!(
                    "{}: refined build of {e:?} failed: {msg}",
                    scene.name
                ));
            }
            if cache.unrefined == 0 {
                break;
            }
        }
        let refine_s = if refine {
            Some((start.elapsed().as_secs_f64() * 100.0).round() / 100.0)
        } else {
            None
        };
        let refined = app.world().resource::<TreeCache>().refinements;
        for &kernel in &args.kernel {
            for &workers in &args.workers {
                app.world_mut().resource_mut::<QuadraySettings>().workers = workers as usize;
                let mut q = app.world_mut().query::<&mut TraceKernel>();
                q.single_mut(app.world_mut()).unwrap().0 = kernel;
                let mut parts: [Vec<f64>; 6] = Default::default();
                // The first frame builds every tree; the first two start the pool's workers.
                for f in 0..args.frames + 2 {
                    let t = Instant::now();
                    app.update();
                    let wall = t.elapsed().as_secs_f64() * 1e3;
                    let status = app.world().resource::<RenderStatus>();
                    common::check_frame(status, f, &mut skipped);
                    if f < 2 {
                        continue;
                    }
                    let wt = status.worker_time;
                    let rebuild = app.world().resource::<TreeCache>().last_rebuild_ms;
                    let values = [
                        wall,
                        rebuild,
                        status.top_level_ms,
                        wt.trace * 1e3,
                        wt.shade * 1e3,
                        wt.other * 1e3,
                    ];
                    for (p, v) in parts.iter_mut().zip(values) {
                        p.push(v);
                    }
                }
                let [frame, rebuild, top, trace, shade, other] = parts.map(median);
                let round = |x: f64| (x * 100.0).round() / 100.0;
                println!(
                    "{}",
                    serde_json::json!({
                        "scene": scene.name,
                        "layout": common::layout_name(layout),
                        "instances": instances,
                        "kernel": kernel.name(),
                        "workers": workers,
                        "width": w,
                        "height": h,
                        "frames": args.frames,
                        "trees": args.trees,
                        "refined_trees": refined,
                        "refine_s": refine_s,
                        "frame_ms": round(frame),
                        "fps": round(1e3 / frame),
                        "rebuild_ms": round(rebuild),
                        "top_level_ms": round(top),
                        "worker_trace_ms": round(trace),
                        "worker_shade_ms": round(shade),
                        "worker_other_ms": round(other),
                    })
                );
            }
        }
    }
}

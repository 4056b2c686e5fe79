//! Instances move and spin every frame without rebuilding their trees; one generated mesh
//! deforms every frame and has its tree rebuilt (the rebuild time is shown). Lights orbit
//! and the kernel cycles every 50 frames. Headless with `--out DIR` or `--no-output`; both
//! print a frame-time breakdown and resident memory, so it doubles as the soak test.
//!
//! `cargo run --release --example dynamic -- [--scene FILE] [--deform-triangles 10000] [--frames N]
//!  [--out DIR | --no-output] [--size 800x600] [--report-every 100] [--rebuild-threads 1]`

mod common;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use bevy_ecs::prelude::*;
use bevy_transform::components::Transform;
use clap::Parser;
use glam::Vec3;
use quadray::default_scene::deforming_blob;
use quadray::kernel::Kernel;
use quadray::plugin::{MeshInstance, RenderStatus, TreeCache};
use quadray::prelude::*;

#[derive(Parser)]
struct Args {
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Triangles of the deforming mesh
    #[arg(long, default_value_t = 10_000)]
    deform_triangles: u32,
    #[arg(long, default_value_t = 120)]
    frames: u32,
    /// Write each frame to DIR as PNG
    #[arg(long)]
    out: Option<PathBuf>,
    /// Headless without writing frames (soak runs)
    #[arg(long)]
    no_output: bool,
    #[arg(long, default_value = "800x600", value_parser = common::parse_size)]
    size: (u32, u32),
    /// Print timings and memory every K frames
    #[arg(long, default_value_t = 20)]
    report_every: u32,
    /// Threads that rebuild the deforming mesh's tree (default: AccelSettings', 2); 1
    /// times the rebuild on one core
    #[arg(long)]
    rebuild_threads: Option<usize>,
}

fn resident_kib() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| {
            s.split_whitespace()
                .nth(1)
                .and_then(|p| p.parse::<u64>().ok())
        })
        .map(|p| p * 4)
        .unwrap_or(0)
}

fn main() {
    let args = Args::parse();
    let (w, h) = args.size;
    let common::SceneApp {
        mut app, bounds, ..
    } = common::scene_app(
        args.scene.as_deref(),
        w,
        h,
        None,
        quadray::Layout::Instanced,
    );
    if let Some(n) = args.rebuild_threads {
        app.world_mut()
            .resource_mut::<quadray::plugin::AccelSettings>()
            .threads = n.max(1);
    }
    let c = bounds.center();
    let r = bounds.diagonal() * 0.12;
    let blob_center = c + Vec3::new(0.0, r * 1.5, 0.0);
    let blob_mesh = app
        .world_mut()
        .spawn((
            TraceMesh(Arc::new(deforming_blob(
                args.deform_triangles,
                0.0,
                blob_center,
                r,
            ))),
            quadray::plugin::Deforming,
        ))
        .id();
    app.world_mut()
        .spawn((MeshInstance(blob_mesh), Transform::default()));
    let light = app
        .world_mut()
        .spawn((
            TraceLight(quadray::scene_light(
                c + Vec3::new(0.0, r * 8.0, 0.0),
                &bounds,
            )),
            Transform::default(),
        ))
        .id();
    let start_instances: Vec<(Entity, Transform)> = {
        let world = app.world_mut();
        let mut q = world.query_filtered::<(Entity, &Transform), With<MeshInstance>>();
        q.iter(world).map(|(e, t)| (e, *t)).collect()
    };
    common::create_out_dir(args.out.as_deref(), args.frames);
    let headless = args.out.is_some() || args.no_output;
    let mut window = if headless {
        None
    } else {
        Some(common::window_or_exit(
            "quadray: dynamic",
            w,
            h,
            "use --out DIR or --no-output",
        ))
    };
    let mut buf = vec![0u32; (w * h) as usize];
    let base_rebuilds = app.world().resource::<TreeCache>().rebuilds;
    let mut skipped = Vec::new();
    for f in 0..args.frames {
        let t = f as f32 * 0.05;
        let frame_start = Instant::now();
        {
            let world = app.world_mut();
            // Move and spin every glTF instance (never a rebuild).
            for (i, (e, t0)) in start_instances.iter().enumerate() {
                if let Some(mut tr) = world.get_mut::<Transform>(*e) {
                    let mut n = *t0;
                    n.translation +=
                        Vec3::new((t + i as f32).sin(), 0.0, (t * 0.7 + i as f32).cos()) * r * 0.2;
                    n.rotate_around(
                        t0.translation,
                        glam::Quat::from_rotation_y(0.1 * (t + i as f32).sin()),
                    );
                    *tr = n;
                }
            }
            // Deform the blob: its geometry changes, so its tree is rebuilt.
            if let Some(mut m) = world.get_mut::<TraceMesh>(blob_mesh) {
                m.0 = Arc::new(deforming_blob(
                    args.deform_triangles,
                    t * 4.0,
                    blob_center,
                    r,
                ));
            }
            if let Some(mut lt) = world.get_mut::<Transform>(light) {
                lt.translation = c + Vec3::new(r * 6.0 * t.cos(), r * 8.0, r * 6.0 * t.sin());
            }
            if f % 50 == 49 {
                let mut q = world.query::<&mut TraceKernel>();
                for mut k in q.iter_mut(world) {
                    k.0 = k.0.next_runnable();
                }
            }
        }
        app.update();
        let total_ms = frame_start.elapsed().as_secs_f64() * 1e3;
        common::check_frame(app.world().resource::<RenderStatus>(), f, &mut skipped);
        let world = app.world_mut();
        let (img, kernel) = world
            .query::<(&RenderedImage, &TraceKernel)>()
            .single(world)
            .map(|(i, k)| (i.clone(), k.0))
            .unwrap_or((RenderedImage::default(), Kernel::Auto));
        let rebuild_ms = app.world().resource::<TreeCache>().last_rebuild_ms;
        let st = app.world().resource::<RenderStatus>();
        if f % args.report_every.max(1) == 0 || f + 1 == args.frames {
            println!(
                "frame {f}: total {total_ms:.1} ms = rebuild {rebuild_ms:.1} ms ({} triangles) + top level {:.2} ms + trace and shade {:.1} ms ({}; worker time: tracing {:.1} ms, shading {:.1} ms, ray generation and encode {:.1} ms); rebuilds {}; resident {} KiB",
                args.deform_triangles,
                st.top_level_ms,
                st.render_ms,
                kernel.name(),
                st.worker_time.trace * 1e3,
                st.worker_time.shade * 1e3,
                st.worker_time.other * 1e3,
                app.world().resource::<TreeCache>().rebuilds - base_rebuilds,
                resident_kib()
            );
        }
        if let Some(dir) = &args.out {
            common::write_frame(dir, f, &img);
        } else if let Some(win) = window.as_mut() {
            if !win.is_open() || win.is_key_down(minifb::Key::Escape) {
                break;
            }
            common::to_window_pixels(&mut buf, &img.rgba8);
            win.set_title(&format!(
                "quadray: dynamic | {total_ms:.1} ms | rebuild {rebuild_ms:.1} ms | {}",
                kernel.name()
            ));
            let _ = win.update_with_buffer(&buf, w as usize, h as usize);
        }
    }
}

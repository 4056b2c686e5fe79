//! Lights orbit the scene and the shadows follow, through the ECS plugin.
//!
//! `cargo run --release --example moving_lights -- [--scene FILE] [--frames N --out DIR]`
//! Without `--out` it opens a window (Esc quits).

mod common;

use std::path::PathBuf;

use clap::Parser;
use quadray::plugin::RenderStatus;
use quadray::prelude::*;

#[derive(Parser)]
struct Args {
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Frames to render (headless with --out)
    #[arg(long, default_value_t = 120)]
    frames: u32,
    /// Write each frame to DIR as PNG instead of opening a window
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long, default_value = "800x600", value_parser = common::parse_size)]
    size: (u32, u32),
    /// instanced: one tree per mesh, one entity per node; flatten: the file baked into one
    /// static mesh (one tree, faster to trace; its parts cannot move)
    #[arg(long, default_value = "instanced", value_parser = common::parse_layout)]
    layout: quadray::Layout,
}

fn main() {
    let args = Args::parse();
    let (w, h) = args.size;
    let common::SceneApp {
        mut app, bounds, ..
    } = common::scene_app(args.scene.as_deref(), w, h, None, args.layout);
    // Two orbiting lights replace the file's.
    let lights: Vec<_> = app
        .world_mut()
        .query_filtered::<bevy_ecs::entity::Entity, bevy_ecs::query::With<TraceLight>>()
        .iter(app.world())
        .collect();
    for e in lights {
        app.world_mut().despawn(e);
    }
    let c = bounds.center();
    let r = bounds.diagonal() * 0.6;
    for i in 0..2 {
        let l = quadray::scene_light(c + glam::Vec3::new(r, r * 0.8, 0.0), &bounds);
        let mut light = l;
        light.intensity *= 0.6;
        light.color = if i == 0 {
            glam::Vec3::new(1.0, 0.85, 0.7)
        } else {
            glam::Vec3::new(0.7, 0.8, 1.0)
        };
        app.world_mut().spawn((
            TraceLight(light),
            bevy_transform::components::Transform::default(),
        ));
    }
    common::create_out_dir(args.out.as_deref(), args.frames);
    let mut window = if args.out.is_none() {
        Some(common::window_or_exit(
            "quadray: moving lights",
            w,
            h,
            "use --out DIR for headless frames",
        ))
    } else {
        None
    };
    let mut buf = vec![0u32; (w * h) as usize];
    let mut skipped = Vec::new();
    for f in 0..args.frames {
        let a = f as f32 * 0.05;
        let mut q = app.world_mut().query_filtered::<&mut bevy_transform::components::Transform, bevy_ecs::query::With<TraceLight>>();
        for (i, mut t) in q.iter_mut(app.world_mut()).enumerate() {
            let ph = a + i as f32 * std::f32::consts::PI;
            t.translation = c + glam::Vec3::new(r * ph.cos(), r * 0.8, r * ph.sin());
        }
        app.update();
        common::check_frame(app.world().resource::<RenderStatus>(), f, &mut skipped);
        let img = app
            .world_mut()
            .query::<&RenderedImage>()
            .single(app.world())
            .cloned()
            .unwrap_or_default();
        if let Some(dir) = &args.out {
            common::write_frame(dir, f, &img);
        } else if let Some(win) = window.as_mut() {
            if !win.is_open() || win.is_key_down(minifb::Key::Escape) {
                break;
            }
            common::to_window_pixels(&mut buf, &img.rgba8);
            win.set_title(&format!(
                "quadray: moving lights, {:.1} ms/frame",
                img.seconds * 1e3
            ));
            let _ = win.update_with_buffer(&buf, w as usize, h as usize);
        }
    }
}

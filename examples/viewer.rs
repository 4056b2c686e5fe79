//! An interactive viewer: WASD/QE fly, arrow keys turn, K cycles the kernels this CPU
//! runs, - and = change the exposure by half a stop, T cycles the tone curve, F12 saves a
//! PNG. The title shows fps, Mrays/s traced (primary, shadow and secondary), the kernel,
//! the worker count and the exposure and tone curve, and how many meshes still wait for
//! their refined trees.
//! While the camera rests, frames with jittered sub-pixel samples accumulate
//! into a smoother image.
//!
//! `cargo run --release --example viewer -- [--scene FILE] [--workers 2] [--frames N --out DIR]`

mod common;

use std::path::PathBuf;

use bevy_ecs::query::With;
use bevy_transform::components::Transform;
use clap::Parser;
use quadray::plugin::{QuadraySettings, RenderStatus, TreeCache};
use quadray::prelude::*;

#[derive(Parser)]
struct Args {
    #[arg(long)]
    scene: Option<PathBuf>,
    #[arg(long, default_value_t = 2)]
    workers: usize,
    #[arg(long, default_value = "800x600", value_parser = common::parse_size)]
    size: (u32, u32),
    /// instanced: one tree per mesh, one entity per node; flatten: the file baked into one
    /// static mesh (one tree, faster to trace; its parts cannot move)
    #[arg(long, default_value = "instanced", value_parser = common::parse_layout)]
    layout: quadray::Layout,
    /// Headless: render this many frames (the camera circles) and write them to --out
    #[arg(long, default_value_t = 0)]
    frames: u32,
    #[arg(long)]
    out: Option<PathBuf>,
    /// Exposure in stops at the start (- and = change it)
    #[arg(long, default_value_t = 0.0, value_parser = common::parse_exposure, allow_hyphen_values = true)]
    exposure: f32,
    /// Tone curve at the start: clamp, reinhard or aces (T cycles them)
    #[arg(long, default_value = "clamp", value_parser = common::parse_tone_map)]
    tonemap: quadray::shade::ToneMap,
}

fn main() {
    let args = Args::parse();
    let (w, h) = args.size;
    let common::SceneApp {
        mut app,
        bounds,
        framing: c,
        had_lights,
    } = common::scene_app(args.scene.as_deref(), w, h, Some(args.workers), args.layout);
    if !had_lights {
        app.world_mut().spawn(TraceLight(quadray::scene_light(
            c.eye + glam::Vec3::Y * bounds.diagonal() * 0.3,
            &bounds,
        )));
    }
    app.world_mut()
        .resource_mut::<QuadraySettings>()
        .render
        .display = quadray::shade::DisplayMapping {
        exposure: args.exposure,
        tone_map: args.tonemap,
    };
    let speed = bounds.diagonal() * 0.01;
    let headless = args.out.is_some();
    common::create_out_dir(args.out.as_deref(), args.frames.max(1));
    let mut window = if headless {
        None
    } else {
        Some(common::window_or_exit(
            "quadray viewer",
            w,
            h,
            "use --frames N --out DIR for headless frames",
        ))
    };
    let mut buf = vec![0u32; (w * h) as usize];
    // Progressive accumulation: linear sums of frames since the camera last moved.
    let mut accum = vec![glam::Vec3::ZERO; (w * h) as usize];
    let mut accumulated = 0u32;
    let mut present_ms = 0.0f64;
    let mut last_view = Transform::IDENTITY;
    let mut last_display = quadray::shade::DisplayMapping::IDENTITY;
    let decode: Vec<f32> = (0..256)
        .map(|i| quadray::shade::srgb_to_linear(i as f32 / 255.0))
        .collect();
    let mut f = 0u32;
    let mut skipped = Vec::new();
    let mut saved = 0;
    loop {
        if headless && f >= args.frames.max(1) {
            break;
        }
        // Input moves the camera entity; the kernel component cycles on K.
        {
            let world = app.world_mut();
            // The camera that renders: the one with an image (spawn_gltf gives only the
            // file's first camera one).
            let mut q =
                world.query_filtered::<(&mut Transform, &mut TraceKernel), With<RenderedImage>>();
            if let Ok((mut t, mut k)) = q.single_mut(world) {
                if let Some(win) = window.as_ref() {
                    use minifb::Key;
                    let fwd = t.forward().as_vec3();
                    let right = t.right().as_vec3();
                    for (key, d) in [
                        (Key::W, fwd),
                        (Key::S, -fwd),
                        (Key::D, right),
                        (Key::A, -right),
                        (Key::E, glam::Vec3::Y),
                        (Key::Q, -glam::Vec3::Y),
                    ] {
                        if win.is_key_down(key) {
                            t.translation += d * speed;
                        }
                    }
                    if win.is_key_down(Key::Left) {
                        t.rotate_y(0.03);
                    }
                    if win.is_key_down(Key::Right) {
                        t.rotate_y(-0.03);
                    }
                    if win.is_key_down(Key::Up) {
                        t.rotate_local_x(0.03);
                    }
                    if win.is_key_down(Key::Down) {
                        t.rotate_local_x(-0.03);
                    }
                    if win.is_key_pressed(Key::K, minifb::KeyRepeat::No) {
                        k.0 = k.0.next_runnable();
                    }
                } else {
                    // Headless: orbit the centre.
                    let a = f as f32 * 0.1;
                    let r = (c.eye - c.target).length();
                    let p =
                        c.target + glam::Vec3::new(r * a.cos(), (c.eye - c.target).y, r * a.sin());
                    *t = Transform::from_translation(p).looking_at(c.target, glam::Vec3::Y);
                    k.0 = quadray::kernel::Kernel::ALL
                        [f as usize % quadray::kernel::Kernel::ALL.len()];
                }
            }
        }
        // Exposure and tone curve: half a stop per - or =, T to the next curve.
        if let Some(win) = window.as_ref() {
            use minifb::{Key, KeyRepeat};
            let mut settings = app.world_mut().resource_mut::<QuadraySettings>();
            let display = &mut settings.render.display;
            if win.is_key_pressed(Key::Minus, KeyRepeat::Yes) {
                display.exposure = (display.exposure - 0.5).max(-20.0);
            }
            if win.is_key_pressed(Key::Equal, KeyRepeat::Yes) {
                display.exposure = (display.exposure + 0.5).min(20.0);
            }
            if win.is_key_pressed(Key::T, KeyRepeat::No) {
                let all = quadray::shade::ToneMap::ALL;
                let at = all.iter().position(|&m| m == display.tone_map).unwrap_or(0);
                display.tone_map = all[(at + 1) % all.len()];
            }
        }
        let display = app.world().resource::<QuadraySettings>().render.display;
        // Jitter the next frame's samples while the view rests (R2 sequence offsets).
        let view = {
            let world = app.world_mut();
            world
                .query_filtered::<&Transform, (With<TraceCamera>, With<RenderedImage>)>()
                .single(world)
                .copied()
                .unwrap_or_default()
        };
        // The accumulation sums what was shown: a new view or a new exposure starts over.
        if view != last_view || display != last_display {
            accumulated = 0;
            (last_view, last_display) = (view, display);
        }
        {
            let k = accumulated as f32;
            let jitter = if accumulated == 0 {
                (0.0, 0.0)
            } else {
                (
                    (0.5 + k * 0.754_877_7).fract() - 0.5,
                    (0.5 + k * 0.569_840_3).fract() - 0.5,
                )
            };
            app.world_mut()
                .resource_mut::<QuadraySettings>()
                .render
                .jitter = jitter;
        }
        app.update();
        common::check_frame(app.world().resource::<RenderStatus>(), f, &mut skipped);
        let world = app.world_mut();
        let (mut img, kernel) = world
            .query::<(&RenderedImage, &TraceKernel)>()
            .single(world)
            .map(|(i, k)| (i.clone(), k.0))
            .unwrap_or_default();
        if !headless && img.rgba8.len() == accum.len() * 4 {
            if accumulated == 0 {
                accum.iter_mut().for_each(|a| *a = glam::Vec3::ZERO);
            }
            accumulated += 1;
            let inv = 1.0 / accumulated as f32;
            for (a, p) in accum.iter_mut().zip(img.rgba8.chunks_exact_mut(4)) {
                *a += glam::Vec3::new(
                    decode[p[0] as usize],
                    decode[p[1] as usize],
                    decode[p[2] as usize],
                );
                p[0] = quadray::shade::linear_to_srgb8(a.x * inv);
                p[1] = quadray::shade::linear_to_srgb8(a.y * inv);
                p[2] = quadray::shade::linear_to_srgb8(a.z * inv);
            }
        }
        let workers = app.world().resource::<QuadraySettings>().workers;
        if let Some(dir) = &args.out {
            common::write_frame(dir, f, &img);
        } else if let Some(win) = window.as_mut() {
            if !win.is_open() || win.is_key_down(minifb::Key::Escape) {
                break;
            }
            common::to_window_pixels(&mut buf, &img.rgba8);
            if win.is_key_pressed(minifb::Key::F12, minifb::KeyRepeat::No) {
                let (p, next) = common::unused_shot_path("quadray-shot", saved);
                saved = next;
                match quadray::sched::write_png(&p, img.width, img.height, &img.rgba8) {
                    Ok(()) => eprintln!("saved {}", p.display()),
                    Err(e) => eprintln!("error: {}: {e}", p.display()),
                }
            }
            let fps = 1.0 / img.seconds.max(1e-9);
            let st = app.world().resource::<RenderStatus>();
            // Meshes whose QUALITY trees are still building in the background.
            let unrefined = app.world().resource::<TreeCache>().unrefined;
            let refining = if unrefined > 0 {
                format!(" | refining {unrefined} trees")
            } else {
                String::new()
            };
            win.set_title(&format!(
                "quadray | {fps:.1} fps | {:.1} Mrays/s traced | {} | {workers} workers | {accumulated} samples | EV {:+.1} {} | trace+shade {:.1} ms, present {present_ms:.1} ms{refining}",
                img.rays_traced as f64 * fps / 1e6,
                kernel.name(),
                display.exposure,
                display.tone_map.name(),
                st.render_ms
            ));
            let t = std::time::Instant::now();
            let _ = win.update_with_buffer(&buf, w as usize, h as usize);
            present_ms = t.elapsed().as_secs_f64() * 1e3;
        }
        f += 1;
    }
}

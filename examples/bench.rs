//! The ray-throughput benchmark of CONVENTIONS.md: primary then shadow rays per frame,
//! median over frames, one JSON line per (scene, kernel, threads).
//!
//! `cargo run --release --example bench -- --scene FILE --camera ex,ey,ez:tx,ty,tz:ux,uy,uz:vfov --light x,y,z
//!  [--size 800x600] [--kernel all|mono,packet16,...] [--threads 1,2] [--frames 10] [--min-time 1] [--depth out.pfm]`
//! or `--manifest ../shared/scenes/scenes.json [--only NAME]`.

mod common;

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Parser;
use quadray::accel::KdSettings;
use quadray::kernel::{
    Camera, HitBatch, Kernel, KernelSelection, PrimaryRays, RayBatch, WorkCounts, intersect_batch,
    take_work_counts,
};
use quadray::sched::{
    PrimaryPass, ShadowBuffers, ShadowPass, THROUGHPUT_TILE, WorkerPool, decode_pfm, fill_primary,
    packet_order, trace_primary, trace_primary_into, trace_shadows_into, write_pfm,
};
use quadray::{Layout, prepare};

#[derive(Parser)]
#[command(about = "Primary and shadow ray throughput (CONVENTIONS.md)")]
struct Args {
    /// glTF or GLB scene
    #[arg(long)]
    scene: Option<PathBuf>,
    /// ex,ey,ez:tx,ty,tz:ux,uy,uz:vfov
    #[arg(long, value_parser = common::parse_camera, allow_hyphen_values = true)]
    camera: Option<Camera>,
    /// Point light x,y,z
    #[arg(long, value_parser = common::parse_vec3, allow_hyphen_values = true)]
    light: Option<glam::Vec3>,
    /// scenes.json: run every scene there with its camera and light
    #[arg(long)]
    manifest: Option<PathBuf>,
    /// With --manifest: only this scene
    #[arg(long)]
    only: Option<String>,
    #[arg(long, default_value = "800x600", value_parser = common::parse_size)]
    size: (u32, u32),
    /// Kernels, comma separated: mono, packet4, packet8, packet16, packet32, packet64, auto,
    /// or all (mono and every packet width)
    #[arg(long, default_value = "all")]
    kernel: String,
    /// Thread counts, comma separated
    #[arg(long, default_value = "1,2", value_delimiter = ',', value_parser = clap::value_parser!(u16).range(1..))]
    threads: Vec<u16>,
    /// Timed frames at least (median reported)
    #[arg(long, default_value_t = 10)]
    frames: usize,
    /// Time frames for at least this many seconds (embree-bench's rule, so short frames of
    /// small scenes are not a blip)
    #[arg(long, default_value_t = 1.0)]
    min_time: f64,
    /// Measure a kernel again, up to this many times, when other processes took more than
    /// --noisy-pct of the CPUs; the least disturbed attempt is printed (embree-bench's rule)
    #[arg(long, default_value_t = 2)]
    retries: usize,
    /// Share of all CPUs other processes may take before a measurement is redone
    #[arg(long, default_value_t = 5.0)]
    noisy_pct: f64,
    /// Warm-up frames
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// Time every kernel and thread count of a scene in one loop, one frame of each in
    /// turn, instead of one after another: the machine's drift then falls on all of them
    /// alike, so the ratios between kernels and between thread counts are measured at the
    /// same moments (each keeps the frame and time minimums)
    #[arg(long)]
    interleave: bool,
    /// Tile sides in pixels, comma separated (each a run of its own, as thread counts are;
    /// with --interleave, all in one loop, for A/B timing of tile sizes); the default is
    /// the scheduler's tile side for throughput passes
    #[arg(long, default_values_t = [THROUGHPUT_TILE], value_delimiter = ',', value_parser = clap::value_parser!(u32).range(1..))]
    tile: Vec<u32>,
    /// Run every packet width on the portable backend (A/B against SIMD)
    #[arg(long)]
    portable: bool,
    /// kd-tree preset: fast, balanced, quality or rebuild
    #[arg(long, default_value = "balanced", value_parser = common::parse_preset)]
    preset: KdSettings,
    /// Override the preset's traversal cost
    #[arg(long)]
    ct: Option<f32>,
    /// Override the preset's intersection cost
    #[arg(long)]
    ci: Option<f32>,
    /// Override the preset's leaf size
    #[arg(long)]
    leaf: Option<u32>,
    /// Override the preset's bins per axis
    #[arg(long)]
    bins: Option<u32>,
    /// Override the preset's exact-sweep threshold
    #[arg(long)]
    exact: Option<u32>,
    /// Override the preset's refinement threshold: binned nodes of at most this many
    /// references move their cut to the cheapest split event within a bin of it (0: none)
    #[arg(long)]
    refine: Option<u32>,
    /// Use the watertight triangle test (Woop, Benthin and Wald 2013)
    #[arg(long)]
    watertight: bool,
    /// Override the preset's axes: cut binned nodes across their longest axis only (true)
    /// or try all three (false)
    #[arg(long)]
    longest_axis_only: Option<bool>,
    /// Override the preset's clipping threshold: nodes of at least this many references
    /// clip straddling triangles, smaller ones clamp their bounds (0: clip everywhere)
    #[arg(long)]
    clip_from: Option<u32>,
    /// Override the preset's binning sample: binned nodes of at least twice this many
    /// references bin about this many of them (0: every reference)
    #[arg(long)]
    bin_sample: Option<u32>,
    /// Override the preset's collapse threshold: subtrees of at most this many references
    /// that cost at least a leaf by the plain SAH become that leaf (0: none)
    #[arg(long)]
    collapse: Option<u32>,
    /// Override the preset's deepest leaf (0: `8 + 0.9 log2(N)`)
    #[arg(long)]
    max_depth: Option<u32>,
    /// Override the preset's empty-space bonus (0..1)
    #[arg(long)]
    empty_bonus: Option<f32>,
    /// Override the preset's treelet threshold: trees of at least this many nodes store
    /// their child pairs in 128-byte treelets (a huge number keeps depth-first order)
    #[arg(long)]
    treelet_min_nodes: Option<usize>,
    /// Presets that --build-only times (comma separated; "custom" is --preset with overrides)
    #[arg(long, default_value = "fast,balanced,quality,rebuild,custom")]
    build_presets: String,
    /// Only build trees: one JSON line per preset with its build figures
    #[arg(long)]
    build_only: bool,
    /// Write mono's depth image as PFM (single-scene runs)
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Another tracer's answers on the same rays, to count the pixels where each kernel
    /// differs: a folder with depth.pfm and shadow.bin (one byte a pixel, rows from the top:
    /// 0 lit, 1 blocked, 255 no hit), or with --manifest a folder of such folders named by
    /// scene, as embree-bench's run.sh writes them in its out/
    #[arg(long)]
    reference: Option<PathBuf>,
    /// A second tree for A/B timing: the same settings with these overrides, written as the
    /// flags above without their dashes (`max-depth=30,empty-bonus=0.1`). Every kernel and
    /// thread count runs on both trees (with --interleave, all in one loop, so that the
    /// host's drift falls on both alike); each line says its tree, "a" or "b", and both
    /// trees' kernels are checked against mono's depth image on tree a
    #[arg(long)]
    versus: Option<String>,
    /// Instead of the timed passes: how much of each kernel's one-thread time on a scene is
    /// waiting for the memory its tiles first touch. Every tile's primary rays are traced
    /// as a throughput pass meets them ("cold"), at once again ("again": the tile's data in
    /// cache and its branches just taken) and, in a second sweep, right after mono traced
    /// the same tile ("after_mono": the data in cache, not the kernel's branches); the
    /// median over --frames sweeps of each, with the after-mono pass's hits checked against
    /// mono's. One thread, primary rays, tree a and the first --tile only
    #[arg(long)]
    cache_probe: bool,
}

/// The kernels of a comma-separated `--kernel` list, in its order and each once; `all` is
/// mono and every packet width.
fn parse_kernels(list: &str) -> Result<Vec<Kernel>, String> {
    let mut kernels = Vec::new();
    for name in list.split(',').map(str::trim) {
        let named: Vec<Kernel> = if name == "all" {
            std::iter::once(Kernel::Mono)
                .chain(Kernel::PACKETS)
                .collect()
        } else {
            vec![Kernel::from_name(name).ok_or_else(|| format!("unknown kernel {name:?}"))?]
        };
        for k in named {
            if !kernels.contains(&k) {
                kernels.push(k);
            }
        }
    }
    Ok(kernels)
}

/// Sets the tree setting named `key` (an override flag's name without its dashes, as
/// `--versus` writes it) to `value`.
fn set_setting(kd: &mut KdSettings, key: &str, value: &str) -> Result<(), String> {
    let bad = |e: &dyn std::fmt::Display| format!("{key}: {e}");
    match key {
        "ct" => kd.traversal_cost = value.parse().map_err(|e| bad(&e))?,
        "ci" => kd.intersection_cost = value.parse().map_err(|e| bad(&e))?,
        "leaf" => kd.leaf_size = value.parse().map_err(|e| bad(&e))?,
        "bins" => kd.bins = value.parse().map_err(|e| bad(&e))?,
        "exact" => kd.exact_below = value.parse().map_err(|e| bad(&e))?,
        "refine" => kd.refine_below = value.parse().map_err(|e| bad(&e))?,
        "collapse" => kd.collapse_below = value.parse().map_err(|e| bad(&e))?,
        "longest-axis-only" => kd.longest_axis_only = value.parse().map_err(|e| bad(&e))?,
        "clip-from" => kd.clip_from = value.parse().map_err(|e| bad(&e))?,
        "bin-sample" => kd.bin_sample = value.parse().map_err(|e| bad(&e))?,
        "max-depth" => kd.max_depth = value.parse().map_err(|e| bad(&e))?,
        "empty-bonus" => kd.empty_bonus = value.parse().map_err(|e| bad(&e))?,
        "treelet-min-nodes" => kd.treelet_min_nodes = value.parse().map_err(|e| bad(&e))?,
        other => return Err(format!("unknown setting {other:?}")),
    }
    Ok(())
}

/// One kernel at one thread count, tree and tile side, with its buffers, reused frame after
/// frame.
struct Run {
    kernel: Kernel,
    sel: KernelSelection,
    /// Index of its tree (0 for a, 1 for `--versus`'s b).
    tree: usize,
    /// Index of its pool (its thread count).
    pool: usize,
    /// Its tile side.
    tile: u32,
    /// Its depth image, checked before timing, and how many pixels differ from mono's.
    depth: Vec<f32>,
    differ: usize,
    /// What its check pass's closest-hit walks did (`counters` feature only).
    work: Option<WorkCounts>,
    primary: PrimaryPass,
    shadows: ShadowBuffers,
    last: ShadowPass,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// Timed frames stop here even if --min-time is not reached.
const MAX_FRAMES: usize = 1000;

/// The CPU counters of Linux's /proc at one moment: all CPUs' busy and steal time, and this
/// process's own CPU time, in USER_HZ ticks (100 per second on every Linux target).
struct CpuSnap {
    busy: u64,
    steal: u64,
    own: u64,
    at: Instant,
}

impl CpuSnap {
    fn now() -> Option<CpuSnap> {
        let at = Instant::now();
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        let cpu: Vec<u64> = stat
            .lines()
            .next()?
            .split_whitespace()
            .skip(1)
            .take(8)
            .map(|x| x.parse().ok())
            .collect::<Option<_>>()?;
        let own = std::fs::read_to_string("/proc/self/stat").ok()?;
        // After the command name (in parentheses, and it may hold spaces) come the state,
        // then fields 4 to 13; utime and stime are fields 14 and 15.
        let rest: Vec<&str> = own[own.rfind(')')? + 1..].split_whitespace().collect();
        let tick = |i: usize| rest.get(i).and_then(|x| x.parse::<u64>().ok());
        Some(CpuSnap {
            busy: cpu.first()? + cpu.get(1)? + cpu.get(2)? + cpu.get(5)? + cpu.get(6)?,
            steal: *cpu.get(7)?,
            own: tick(11)? + tick(12)?,
            at,
        })
    }

    /// Percent of all CPUs that other processes, and the hypervisor's steal, took since
    /// `self`; `None` off Linux or over a window too short for 10 ms ticks.
    fn noise_since(&self) -> Option<(f64, f64)> {
        let now = CpuSnap::now()?;
        let secs = now.at.duration_since(self.at).as_secs_f64();
        if secs < 0.25 {
            return None;
        }
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
        let cap = secs * cpus * 100.0;
        let others =
            now.busy.saturating_sub(self.busy) as f64 - now.own.saturating_sub(self.own) as f64;
        let steal = now.steal.saturating_sub(self.steal) as f64;
        Some((100.0 * others.max(0.0) / cap, 100.0 * steal / cap))
    }
}

/// One timed run of a kernel: medians of the frame parts and how disturbed it was.
struct Timing {
    primary_s: f64,
    shadow_s: f64,
    frame_s: f64,
    frames: usize,
    others_pct: Option<f64>,
    steal_pct: Option<f64>,
}

/// Another tracer's depth image and shadow answers for one scene.
struct Reference {
    depth: Vec<f32>,
    shadow: Vec<u8>,
}

fn load_reference(dir: &Path, w: u32, h: u32) -> Result<Reference, String> {
    let read = |name: &str| {
        let p = dir.join(name);
        std::fs::read(&p).map_err(|e| format!("reference {}: {e}", p.display()))
    };
    let (rw, rh, depth) = decode_pfm(&read("depth.pfm")?)
        .ok_or_else(|| format!("reference {}: not a PFM depth image", dir.display()))?;
    let shadow = read("shadow.bin")?;
    let pixels = w as usize * h as usize;
    if (rw, rh) != (w, h) || shadow.len() != pixels {
        return Err(format!(
            "reference {}: made at {rw}x{rh} with {} shadow answers, not {w}x{h}",
            dir.display(),
            shadow.len()
        ));
    }
    Ok(Reference { depth, shadow })
}

/// Pixels whose depth differs beyond the benchmark's tolerance (both missing is agreement).
fn depth_differences(a: &[f32], b: &[f32], diag: f32) -> usize {
    a.iter()
        .zip(b)
        .filter(|(a, b)| {
            !((a.is_infinite() && b.is_infinite()) || (**a - **b).abs() <= 1e-4 * diag)
        })
        .count()
}

/// Times `runs` by embree-bench's rules: `frame(run)` traces one frame of a run and returns
/// its primary, shadow and whole seconds. After each run's --warmup frames, one frame of
/// every run a round, always in the same order, until every run has at least --frames
/// frames and --min-time seconds of them; all redone up to --retries times while other
/// processes take more than --noisy-pct of the CPUs, and the least disturbed attempt
/// returned. The disturbance is
/// measured over the whole loop and given to every run. One run at a time is the
/// sequential benchmark; all of a scene's runs at once, `--interleave`.
fn time_runs<R>(
    args: &Args,
    runs: &mut [R],
    mut frame: impl FnMut(&mut R) -> Result<[f64; 3], String>,
) -> Result<Vec<Timing>, String> {
    let mut best: Option<Vec<Timing>> = None;
    for _attempt in 0..=args.retries {
        for r in runs.iter_mut() {
            for _ in 0..args.warmup {
                frame(r)?;
            }
        }
        let snap = CpuSnap::now();
        let mut parts: Vec<[Vec<f64>; 3]> = runs.iter().map(|_| Default::default()).collect();
        let mut spent = vec![0.0f64; runs.len()];
        while parts.iter().zip(&spent).any(|(p, &s)| {
            p[0].len() < args.frames.max(1) || (s < args.min_time && p[0].len() < MAX_FRAMES)
        }) {
            // The same order every round, so that no run follows itself: a run's frame
            // found its own buffers and tree still in cache after one of its own, and the
            // order reversed every other round (until stop 33) gave the first and last runs
            // that twice a round: the same bathroom tree timed as two runs, packet32
            // last, made 1.11x the rays per second of its first copy.
            for i in 0..runs.len() {
                let t = frame(&mut runs[i])?;
                spent[i] += t[2];
                for (v, x) in parts[i].iter_mut().zip(t) {
                    v.push(x);
                }
            }
        }
        let noise = snap.and_then(|s| s.noise_since());
        let timings: Vec<Timing> = parts
            .into_iter()
            .map(|[mut prim, mut shad, mut whole]| Timing {
                primary_s: median(&mut prim),
                shadow_s: median(&mut shad),
                frame_s: median(&mut whole),
                frames: prim.len(),
                others_pct: noise.map(|n| n.0),
                steal_pct: noise.map(|n| n.1),
            })
            .collect();
        let others = noise.map(|n| n.0);
        let quiet = others.is_none_or(|o| o <= args.noisy_pct);
        let quieter = best.as_ref().is_none_or(|b| {
            others.unwrap_or(0.0) < b.first().and_then(|t| t.others_pct).unwrap_or(0.0)
        });
        if quieter {
            best = Some(timings);
        }
        if quiet {
            break;
        }
    }
    best.ok_or_else(|| "no measurement was made".to_string())
}

/// The status of a kernel's line when this CPU lacks its SIMD width.
const NOT_RUN: &str = "not run: this CPU lacks the SIMD width";

/// `--cache-probe` (see its flag): one JSON line per kernel with the three passes' primary
/// rays per second, on the calling thread.
fn cache_probe(
    name: &str,
    scene: &quadray::kernel::Scene,
    camera: &PrimaryRays,
    kernels: &[Kernel],
    side: u32,
    sweeps: usize,
) -> Result<(), String> {
    let mono = KernelSelection::new(Kernel::Mono).ok_or("no mono kernel")?;
    let tiles = quadray::sched::tiles(camera.width(), camera.height(), side);
    let pixels: usize = tiles.iter().map(|t| (t.w * t.h) as usize).sum();
    let (mut rays, mut mono_rays) = (RayBatch::new(0), RayBatch::new(0));
    let (mut hits, mut mono_hits) = (HitBatch::new(0), HitBatch::new(0));
    let mono_orders: Vec<_> = tiles.iter().map(|t| packet_order(t, (1, 1))).collect();
    for &k in kernels {
        let Some(sel) = KernelSelection::new(k) else {
            println!(
                "{}",
                serde_json::json!({"scene": name, "kernel": k.name(), "probe": "cache", "status": NOT_RUN})
            );
            continue;
        };
        let orders: Vec<_> = tiles
            .iter()
            .map(|t| packet_order(t, sel.footprint()))
            .collect();
        // Seconds of each sweep's cold, again and after-mono passes; hits unlike mono's.
        let mut secs: [Vec<f64>; 3] = Default::default();
        let mut differing = 0usize;
        for _ in 0..sweeps {
            let mut sweep = [0.0f64; 3];
            for (t, order) in tiles.iter().zip(&orders) {
                fill_primary(&mut rays, camera, t, order);
                for pass in sweep.iter_mut().take(2) {
                    let t0 = Instant::now();
                    intersect_batch(sel, scene, &rays, &mut hits);
                    *pass += t0.elapsed().as_secs_f64();
                }
            }
            // Mono after mono would be "again"; its line leaves after_mono out.
            let after_mono = tiles.iter().zip(orders.iter().zip(&mono_orders));
            for (t, (order, mono_order)) in after_mono.filter(|_| k != Kernel::Mono) {
                fill_primary(&mut rays, camera, t, order);
                fill_primary(&mut mono_rays, camera, t, mono_order);
                intersect_batch(mono, scene, &mono_rays, &mut mono_hits);
                let t0 = Instant::now();
                intersect_batch(sel, scene, &rays, &mut hits);
                sweep[2] += t0.elapsed().as_secs_f64();
                // Mono's order is the tile's pixels row by row.
                for (i, px) in order.iter().enumerate() {
                    let Some((x, y)) = *px else { continue };
                    let j = ((y - t.y0) * t.w + (x - t.x0)) as usize;
                    let (a, b) = (hits.get(i), mono_hits.get(j));
                    if a.is_hit() != b.is_hit()
                        || (a.is_hit() && (a.t - b.t).abs() > 1e-6 * b.t.abs())
                    {
                        differing += 1;
                    }
                }
            }
            for (v, s) in secs.iter_mut().zip(sweep) {
                v.push(s);
            }
        }
        let mrays = |v: &mut Vec<f64>| pixels as f64 / median(v) / 1e6;
        let (cold, again, after) = (
            mrays(&mut secs[0]),
            mrays(&mut secs[1]),
            (k != Kernel::Mono).then(|| mrays(&mut secs[2])),
        );
        let r2 = |x: f64| (x * 100.0).round() / 100.0;
        println!(
            "{}",
            serde_json::json!({
                "scene": name, "kernel": k.name(), "backend": sel.backend().name(), "probe": "cache",
                "threads": 1, "tile": side, "sweeps": sweeps,
                "cold_mrays": r2(cold), "again_mrays": r2(again), "after_mono_mrays": after.map(r2),
                "again_over_cold": r2(again / cold), "after_mono_over_cold": after.map(|a| r2(a / cold)),
                "pixels_differing_from_mono": differing,
            })
        );
    }
    Ok(())
}

/// "a" for the tree of the flags, "b" for `--versus`'s.
fn tree_name(i: usize) -> &'static str {
    if i == 0 { "a" } else { "b" }
}

/// A run's work counts as JSON: the totals of its check pass, and per primary ray (a
/// packet's walk, step or test counts once for all its lanes).
fn work_json(c: &WorkCounts, rays: f64) -> serde_json::Value {
    let round3 = |x: f64| (x * 1000.0).round() / 1000.0;
    let per_ray = |n: u64| round3(n as f64 / rays);
    serde_json::json!({
        "walks": c.walks,
        "node_steps": c.node_steps,
        "leaf_visits": c.leaf_visits,
        "triangle_tests": c.triangle_tests,
        "lanes_tested": c.lanes_tested,
        "node_steps_per_ray": per_ray(c.node_steps),
        "leaf_visits_per_ray": per_ray(c.leaf_visits),
        "triangle_tests_per_ray": per_ray(c.triangle_tests),
        "lanes_per_test": round3(c.lanes_tested as f64 / c.triangle_tests.max(1) as f64),
    })
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn run(args: Args) -> Result<(), String> {
    let jobs = if let Some(m) = &args.manifest {
        common::manifest_scenes(m, args.only.as_deref())?
    } else {
        let file = args
            .scene
            .clone()
            .ok_or("give --scene FILE --camera ... --light ..., or --manifest")?;
        let camera = args.camera.ok_or("--camera is required with --scene")?;
        let light = args.light.ok_or("--light is required with --scene")?;
        vec![common::ManifestScene {
            name: file
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            file,
            camera,
            light,
        }]
    };
    let kernels = parse_kernels(&args.kernel)?;
    let threads: Vec<usize> = args.threads.iter().map(|&n| usize::from(n)).collect();
    let tiles = &args.tile;
    let (w, h) = args.size;
    let cpu = cpu_model();
    let mut kd = args.preset;
    kd.watertight = args.watertight;
    // The override flags go through the one map of setting names that --versus uses.
    for (key, value) in [
        ("ct", args.ct.map(|v| v.to_string())),
        ("ci", args.ci.map(|v| v.to_string())),
        ("leaf", args.leaf.map(|v| v.to_string())),
        ("bins", args.bins.map(|v| v.to_string())),
        ("exact", args.exact.map(|v| v.to_string())),
        ("refine", args.refine.map(|v| v.to_string())),
        ("collapse", args.collapse.map(|v| v.to_string())),
        ("clip-from", args.clip_from.map(|v| v.to_string())),
        ("bin-sample", args.bin_sample.map(|v| v.to_string())),
        (
            "longest-axis-only",
            args.longest_axis_only.map(|v| v.to_string()),
        ),
        ("max-depth", args.max_depth.map(|v| v.to_string())),
        ("empty-bonus", args.empty_bonus.map(|v| v.to_string())),
        (
            "treelet-min-nodes",
            args.treelet_min_nodes.map(|v| v.to_string()),
        ),
    ] {
        if let Some(value) = value {
            set_setting(&mut kd, key, &value)?;
        }
    }
    let mut trees = vec![kd];
    if let Some(spec) = &args.versus {
        let mut b = kd;
        for part in spec.split(',').filter(|p| !p.trim().is_empty()) {
            let (key, value) = part
                .split_once('=')
                .ok_or_else(|| format!("--versus: {part:?} is not key=value"))?;
            set_setting(&mut b, key.trim(), value).map_err(|e| format!("--versus: {e}"))?;
        }
        trees.push(b);
    }
    for job in &jobs {
        let mut data = quadray::gltf::load(&job.file).map_err(|e| e.to_string())?;
        let tris = data.triangle_count();
        if args.build_only {
            let mesh = data.flatten();
            for (name, preset) in KdSettings::PRESETS.into_iter().chain([("custom", kd)]) {
                if !args.build_presets.split(',').any(|p| p.trim() == name) {
                    continue;
                }
                let mut ms = Vec::new();
                let mut last = None;
                for _ in 0..3 {
                    let t = quadray::accel::KdTree::build_with(&mesh, &preset);
                    ms.push(t.stats().build_ms);
                    last = Some(t);
                }
                let st = last.map(|t| t.stats().clone()).unwrap_or_default();
                println!(
                    "{}",
                    serde_json::json!({
                        "scene": job.name, "triangles": tris, "preset": name, "build_ms": (median(&mut ms) * 10.0).round() / 10.0,
                        "us_per_triangle": (median(&mut ms) * 1e3 / tris.max(1) as f64 * 100.0).round() / 100.0,
                        "nodes": st.nodes, "leaves": st.leaves, "max_depth": st.max_depth,
                        "refs_per_triangle": (st.refs_per_triangle * 100.0).round() / 100.0, "sah_cost": (st.sah_cost * 10.0).round() / 10.0,
                        "mbytes": (st.bytes as f64 / 1e5).round() / 10.0, "dropped": st.dropped_triangles,
                    })
                );
            }
            continue;
        }
        // Each tree built once on one core, timed alone.
        let mut built = Vec::with_capacity(trees.len());
        for (ti, settings) in trees.iter().enumerate() {
            let t0 = Instant::now();
            // The last tree takes the scene; those before it build from copies.
            let data = if ti + 1 == trees.len() {
                std::mem::take(&mut data)
            } else {
                data.clone()
            };
            let prepared = prepare(data, Layout::Flatten, settings).map_err(|e| e.to_string())?;
            let build_ms = t0.elapsed().as_secs_f64() * 1e3;
            let st = &prepared.build_stats[0];
            eprintln!(
                "{} (tree {}): {tris} triangles, build {build_ms:.0} ms, {} nodes, {:.2} refs/tri, SAH {:.1}, depth {}, {:.1} MB",
                job.name,
                tree_name(ti),
                st.nodes,
                st.refs_per_triangle,
                st.sah_cost,
                st.max_depth,
                st.bytes as f64 / 1e6
            );
            built.push((prepared, build_ms));
        }
        let prepared = &built[0].0;
        let diag = prepared.bounds.diagonal();
        let rays = job.camera.primary_rays(w, h).map_err(|e| e.to_string())?;
        if args.cache_probe {
            let scene = &prepared.scene;
            cache_probe(
                &job.name,
                scene,
                &rays,
                &kernels,
                tiles[0],
                args.frames.max(1),
            )?;
            continue;
        }
        // Mono's depth image is the reference every kernel is checked against.
        let ref_pool = WorkerPool::new(2).map_err(|e| e.to_string())?;
        let mono = KernelSelection::new(Kernel::Mono).ok_or("no mono kernel")?;
        let reference = trace_primary(&ref_pool, mono, &prepared.scene, &rays, tiles[0])
            .map_err(|e| e.to_string())?;
        let ref_depth = reference.depth();
        if let Some(p) = &args.depth {
            write_pfm(p, w, h, &ref_depth).map_err(|e| e.to_string())?;
        }
        drop(ref_pool);
        let other = match &args.reference {
            Some(dir) if args.manifest.is_some() => {
                Some(load_reference(&dir.join(&job.name), w, h)?)
            }
            Some(dir) => Some(load_reference(dir, w, h)?),
            None => None,
        };
        // One pool per thread count, alive for the whole scene (an interleaved run takes
        // turns between them).
        let pools: Vec<WorkerPool> = threads
            .iter()
            .map(|&n| WorkerPool::new(n).map_err(|e| e.to_string()))
            .collect::<Result<_, _>>()?;
        let mut runs = Vec::new();
        let combos = (0..built.len())
            .flat_map(|t| (0..threads.len()).map(move |p| (t, p)))
            .flat_map(|(t, p)| tiles.iter().map(move |&side| (t, p, side)));
        for (tree, pi, tile) in combos {
            let (scene, n) = (&built[tree].0.scene, threads[pi]);
            for &k in &kernels {
                let sel = if args.portable {
                    Some(KernelSelection::portable(k))
                } else {
                    KernelSelection::new(k)
                };
                let Some(sel) = sel else {
                    println!(
                        "{}",
                        serde_json::json!({"scene": job.name, "kernel": k.name(), "threads": n, "status": NOT_RUN})
                    );
                    continue;
                };
                // Check before timing; with the `counters` feature this pass's work is
                // the run's count (the timed frames would count the warm-up too).
                take_work_counts();
                let check = trace_primary(&pools[pi], sel, scene, &rays, tile)
                    .map_err(|e| e.to_string())?;
                let work = take_work_counts();
                let depth = check.depth();
                runs.push(Run {
                    kernel: k,
                    sel,
                    tree,
                    pool: pi,
                    tile,
                    differ: depth_differences(&depth, &ref_depth, diag),
                    depth,
                    work,
                    primary: PrimaryPass::new(w, h, tile, sel.footprint()),
                    shadows: ShadowBuffers::default(),
                    last: ShadowPass::default(),
                });
            }
        }
        let mut frame = |r: &mut Run| -> Result<[f64; 3], String> {
            let t = Instant::now();
            let pool = &pools[r.pool];
            let scene = &built[r.tree].0.scene;
            trace_primary_into(pool, r.sel, scene, &rays, &mut r.primary)
                .map_err(|e| e.to_string())?;
            r.last = trace_shadows_into(
                pool,
                r.sel,
                scene,
                &r.primary,
                job.light,
                diag,
                &mut r.shadows,
            )
            .map_err(|e| e.to_string())?;
            Ok([r.primary.seconds, r.last.seconds, t.elapsed().as_secs_f64()])
        };
        let timings = if args.interleave {
            time_runs(&args, &mut runs, &mut frame)?
        } else {
            let mut timings = Vec::with_capacity(runs.len());
            for r in &mut runs {
                timings.extend(time_runs(&args, std::slice::from_mut(r), &mut frame)?);
            }
            timings
        };
        for (r, timing) in runs.iter().zip(&timings) {
            let (sel, last) = (r.sel, &r.last);
            let shadow_rays = last.rays;
            let blocked_pct = 100.0 * last.blocked as f64 / last.rays.max(1) as f64;
            let ps = r.primary.stats();
            let fallback_pct = 100.0 * ps.fallback_packets as f64
                / (ps.packets + ps.fallback_packets).max(1) as f64;
            let shadow_fallback_pct = 100.0 * last.stats.fallback_packets as f64
                / (last.stats.packets + last.stats.fallback_packets).max(1) as f64;
            let primary = (w * h) as f64;
            let mut line = serde_json::json!({
                "scene": job.name,
                "triangles": tris,
                "kernel": r.kernel.name(),
                "backend": sel.backend().name(),
                "threads": pools[r.pool].workers(),
                "tile": r.tile,
                "width": w,
                "height": h,
                "frames": timing.frames,
                "interleaved": args.interleave,
                "build_ms": (built[r.tree].1 * 10.0).round() / 10.0,
                "primary_mrays": (primary / timing.primary_s / 1e6 * 100.0).round() / 100.0,
                "shadow_mrays": (shadow_rays as f64 / timing.shadow_s / 1e6 * 100.0).round() / 100.0,
                "combined_mrays": ((primary + shadow_rays as f64) / timing.frame_s / 1e6 * 100.0).round() / 100.0,
                "shadow_rays": shadow_rays,
                "fallback_pct": (fallback_pct * 100.0).round() / 100.0,
                "shadow_fallback_pct": (shadow_fallback_pct * 100.0).round() / 100.0,
                "shadow_blocked_pct": (blocked_pct * 10.0).round() / 10.0,
                "depth_pixels_differing_from_mono": r.differ,
                "others_cpu_pct": timing.others_pct.map(|x| (x * 10.0).round() / 10.0),
                "steal_pct": timing.steal_pct.map(|x| (x * 10.0).round() / 10.0),
                "cpu": format!("{cpu} ({})", sel.backend().name()),
            });
            if args.versus.is_some() {
                line["tree"] = tree_name(r.tree).into();
            }
            if let Some(c) = &r.work {
                line["work"] = work_json(c, primary);
            }
            if let Some(o) = &other {
                // Coded as embree-bench's shadow.bin: 0 lit, 1 blocked, 255 no hit.
                let shadows: Vec<u8> = r
                    .primary
                    .shadow_answers(&r.shadows.blocked)
                    .iter()
                    .map(|a| a.map_or(255, u8::from))
                    .collect();
                line["depth_pixels_differing_from_reference"] =
                    depth_differences(&r.depth, &o.depth, diag).into();
                line["shadow_answers_differing_from_reference"] = shadows
                    .iter()
                    .zip(&o.shadow)
                    .filter(|(a, b)| a != b)
                    .count()
                    .into();
            }
            println!("{line}");
        }
    }
    Ok(())
}

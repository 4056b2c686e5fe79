//! Frames: the throughput passes of CONVENTIONS.md and the shaded render.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use glam::Vec3;
use quadray_kernel::{
    HitBatch, KernelSelection, PrimaryRays, Ray, RayBatch, Scene, TraceStats, intersect_batch,
    occluded_batch_first,
};
use quadray_shade::{
    DisplayMapping, ShadeScratch, ShadeSettings, ShadingScene, shade_batch, srgb8_table,
};

use crate::tiles::{
    Tile, fill_primary_packets, for_each_packet_row, packet_order, packet_slots, tiles,
};
use crate::{PoolError, WorkerPool};

/// The primary hits of one tile, in packet order.
#[derive(Clone, Debug)]
pub struct TileHits {
    /// The tile.
    pub tile: Tile,
    /// Pixel of each slot (`None`: padding).
    pub order: Vec<Option<(u32, u32)>>,
    /// Each slot's primary hit point `origin + t dir` (x, y and z arrays; written only
    /// when `any_hit`, and meaningless where the ray missed), from which the shadow pass
    /// casts. The rays themselves are made and traced in a per-worker scratch batch that
    /// stays in cache: kept here, 36 bytes a ray over the whole frame, writing them cost
    /// legocar's packet4 primary pass 6% of its time and zuk's 8% (packet32 14%).
    pub points: [Vec<f32>; 3],
    /// Their hits.
    pub hits: HitBatch,
    /// Some slot hit something (found by the worker that traced the tile, so the shadow
    /// pass need not scan every tile's hits on the calling thread).
    pub any_hit: bool,
    /// Counters.
    pub stats: TraceStats,
}

/// All primary hits of a frame.
#[derive(Clone, Debug)]
pub struct PrimaryPass {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Per tile.
    pub tiles: Vec<TileHits>,
    /// Wall time of the pass, seconds.
    pub seconds: f64,
    tile_side: u32,
    footprint: (u32, u32),
}

/// Counters and time of a shadow pass.
#[derive(Clone, Copy, Debug, Default)]
pub struct ShadowPass {
    /// Shadow rays cast (one per primary hit).
    pub rays: u64,
    /// Rays blocked.
    pub blocked: u64,
    /// Trace counters.
    pub stats: TraceStats,
    /// Wall time, seconds.
    pub seconds: f64,
}

impl PrimaryPass {
    /// Empty buffers for a `width x height` image in tiles of `tile_side`, in the packet
    /// order of `footprint`. Reused across frames by [`trace_primary_into`], so a frame
    /// allocates nothing.
    pub fn new(width: u32, height: u32, tile_side: u32, footprint: (u32, u32)) -> PrimaryPass {
        let tiles = tiles(width, height, tile_side)
            .into_iter()
            .map(|tile| {
                let order = packet_order(&tile, footprint);
                let n = order.len();
                let slots = RayBatch::new(n).len();
                TileHits {
                    tile,
                    order,
                    points: std::array::from_fn(|_| vec![0.0; slots]),
                    hits: HitBatch::new(slots),
                    any_hit: false,
                    stats: TraceStats::default(),
                }
            })
            .collect();
        PrimaryPass {
            width,
            height,
            tiles,
            seconds: 0.0,
            tile_side,
            footprint,
        }
    }

    /// Summed counters.
    pub fn stats(&self) -> TraceStats {
        let mut s = TraceStats::default();
        for t in &self.tiles {
            s += t.stats;
        }
        s
    }

    /// Depth image, rows from the top: `t` per pixel, `+inf` for a miss.
    pub fn depth(&self) -> Vec<f32> {
        self.per_pixel(f32::INFINITY, |_, t, i| t.hits.t[i])
    }

    /// Triangle and instance id per pixel (`u32::MAX` for a miss), rows from the top.
    pub fn ids(&self) -> Vec<(u32, u32)> {
        self.per_pixel((u32::MAX, u32::MAX), |_, t, i| {
            (t.hits.prim[i], t.hits.inst[i])
        })
    }

    /// The shadow answer per pixel, rows from the top, of `blocked` (per tile and slot, as
    /// [`trace_shadows`] returns it for this pass): `None` where the primary ray missed.
    pub fn shadow_answers(&self, blocked: &[Vec<bool>]) -> Vec<Option<bool>> {
        self.per_pixel(None, |tile, t, i| {
            if t.hits.prim[i] == u32::MAX {
                return None;
            }
            blocked.get(tile).and_then(|b| b.get(i)).copied()
        })
    }

    /// An image of `value(tile index, tile, slot)` at every slot's pixel, `empty` elsewhere.
    fn per_pixel<T: Copy>(&self, empty: T, value: impl Fn(usize, &TileHits, usize) -> T) -> Vec<T> {
        let mut d = vec![empty; self.width as usize * self.height as usize];
        for (k, t) in self.tiles.iter().enumerate() {
            for (i, p) in t.order.iter().enumerate() {
                if let Some((x, y)) = p {
                    d[(*y * self.width + *x) as usize] = value(k, t, i);
                }
            }
        }
        d
    }
}

/// Traces every primary ray of `camera` in tiles of `tile_side` on the pool.
///
/// # Errors
/// [`PoolError`] if a tile job failed.
pub fn trace_primary(
    pool: &WorkerPool,
    sel: KernelSelection,
    scene: &Scene,
    camera: &PrimaryRays,
    tile_side: u32,
) -> Result<PrimaryPass, PoolError> {
    let mut pass = PrimaryPass::new(camera.width(), camera.height(), tile_side, sel.footprint());
    trace_primary_into(pool, sel, scene, camera, &mut pass)?;
    Ok(pass)
}

/// [`trace_primary`] into reused buffers (re-laid out if the size or packet shape changed).
///
/// # Errors
/// [`PoolError`] if a tile job failed.
pub fn trace_primary_into(
    pool: &WorkerPool,
    sel: KernelSelection,
    scene: &Scene,
    camera: &PrimaryRays,
    pass: &mut PrimaryPass,
) -> Result<(), PoolError> {
    if pass.width != camera.width()
        || pass.height != camera.height()
        || pass.footprint != sel.footprint()
    {
        *pass = PrimaryPass::new(
            camera.width(),
            camera.height(),
            pass.tile_side,
            sel.footprint(),
        );
    }
    let footprint = pass.footprint;
    let start = Instant::now();
    {
        // One uncontended lock per tile hands each job its own buffers.
        let cells: Vec<Mutex<&mut TileHits>> = pass.tiles.iter_mut().map(Mutex::new).collect();
        pool.map(cells.len(), |i| {
            let mut guard = cells[i].lock().unwrap_or_else(|p| p.into_inner());
            let t: &mut TileHits = &mut guard;
            PRIMARY_RAYS.with_borrow_mut(|rays| {
                fill_primary_packets(rays, camera, &t.tile, footprint);
                t.stats = intersect_batch(sel, scene, rays, &mut t.hits);
                // An AND over the ids (a miss is all ones) vectorizes; `any` stops early
                // and does not.
                t.any_hit = t.hits.prim.iter().fold(u32::MAX, |a, &p| a & p) != u32::MAX;
                // The shadow pass skips tiles that hit nothing, so their points are
                // never read.
                if t.any_hit {
                    hit_points_into(&mut t.points, rays, &t.hits.t);
                }
            });
        })?;
    }
    pass.seconds = start.elapsed().as_secs_f64();
    Ok(())
}

thread_local! {
    /// The primary rays of the tile a worker is tracing (see [`TileHits::points`]).
    static PRIMARY_RAYS: std::cell::RefCell<RayBatch> = std::cell::RefCell::new(RayBatch::default());
}

/// `points = origin + t dir` for the first `t.len()` slots of `rays`, in [`shadow_ray`]'s
/// operations, so that the shadow rays cast from them are its rays bit for bit.
fn hit_points_into(points: &mut [Vec<f32>; 3], rays: &RayBatch, t: &[f32]) {
    let n = t.len();
    let [x, y, z] = points;
    for (p, (o, d)) in [
        (x, (&rays.ox, &rays.dx)),
        (y, (&rays.oy, &rays.dy)),
        (z, (&rays.oz, &rays.dz)),
    ] {
        p.resize(n, 0.0);
        // Every slice cut to `n`: one bounds check, and the loop vectorizes.
        let (p, o, d) = (&mut p[..n], &o[..n], &d[..n]);
        for i in 0..n {
            p[i] = o[i] + t[i] * d[i];
        }
    }
}

/// The shadow ray of CONVENTIONS.md from a primary hit toward the point light `light`.
///
/// The direction is `to * (1 / |to|)`, as embree-bench writes it: from the same hit point,
/// both tracers aim the same direction bit for bit. The shadow pass makes these rays in
/// batches.
#[inline]
pub fn shadow_ray(primary: &Ray, t: f32, light: Vec3, scene_diagonal: f32) -> Ray {
    let p = primary.origin + t * primary.dir;
    let to = light - p;
    let dist = to.length();
    let inv = 1.0 / dist;
    Ray::new(p, to * inv, 1e-4 * scene_diagonal, dist * (1.0 - 1e-4))
}

/// Writes the shadow rays of the primary slots `slots` (with hit points `points`, as
/// [`hit_points_into`] makes them) to the first `slots.len()` slots of `out`: the rays of
/// [`shadow_ray`], bit for bit. Crate private: the shadow pass sizes `out` and takes
/// `slots` from the tile it made, which the indexing here relies on.
///
/// The square root and division of each ray, one by one, were about a fifth of the
/// shadow pass on a Zen 1 core, where both are slow; gathered into one straight loop they
/// run 8 wide on AVX2 (4 wide on any other x86_64 or aarch64).
pub(crate) fn shadow_rays_into(
    out: &mut RayBatch,
    points: &[Vec<f32>; 3],
    slots: &[u32],
    light: Vec3,
    scene_diagonal: f32,
) {
    assert!(out.len() >= slots.len(), "shadow batch too small");
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { shadow_rays_avx2(out, points, slots, light, scene_diagonal) };
    }
    shadow_rays_impl(out, points, slots, light, scene_diagonal)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn shadow_rays_avx2(
    out: &mut RayBatch,
    points: &[Vec<f32>; 3],
    slots: &[u32],
    light: Vec3,
    scene_diagonal: f32,
) {
    shadow_rays_impl(out, points, slots, light, scene_diagonal)
}

#[inline(always)]
fn shadow_rays_impl(
    out: &mut RayBatch,
    points: &[Vec<f32>; 3],
    slots: &[u32],
    light: Vec3,
    scene_diagonal: f32,
) {
    let n = slots.len();
    // Gather the hit points (scalar: the slots are scattered). Every array cut to one
    // length, so that one bounds check covers all three loads.
    let m = points[0].len();
    let (px, py, pz) = (&points[0][..m], &points[1][..m], &points[2][..m]);
    let (ox, oy, oz) = (&mut out.ox[..n], &mut out.oy[..n], &mut out.oz[..n]);
    for (k, &s) in slots.iter().enumerate() {
        let s = s as usize;
        ox[k] = px[s];
        oy[k] = py[s];
        oz[k] = pz[s];
    }
    // Then the rest in one loop over contiguous slices, which vectorizes. The operations
    // are `shadow_ray`'s in its order, none fused, so the bits are the same.
    let tmin = 1e-4 * scene_diagonal;
    let (ox, oy, oz) = (&out.ox[..n], &out.oy[..n], &out.oz[..n]);
    let (dx, dy, dz) = (&mut out.dx[..n], &mut out.dy[..n], &mut out.dz[..n]);
    let (t0, t1) = (&mut out.tmin[..n], &mut out.tmax[..n]);
    for k in 0..n {
        let (lx, ly, lz) = (light.x - ox[k], light.y - oy[k], light.z - oz[k]);
        let dist = ((lx * lx + ly * ly) + lz * lz).sqrt();
        let inv = 1.0 / dist;
        dx[k] = lx * inv;
        dy[k] = ly * inv;
        dz[k] = lz * inv;
        t0[k] = tmin;
        t1[k] = dist * (1.0 - 1e-4);
    }
}

/// Per-tile shadow answers, reused across frames. (The shadow rays themselves live in a
/// per-worker scratch, as the primary rays do: see [`TileHits::points`].)
#[derive(Clone, Debug, Default)]
pub struct ShadowBuffers {
    /// Blocked flags per tile and slot.
    pub blocked: Vec<Vec<bool>>,
}

/// What the shadow pass makes for the tile a worker is on: its shadow rays, the lit
/// slots they start from and their answers.
#[derive(Default)]
struct ShadowScratch {
    rays: RayBatch,
    slots: Vec<u32>,
    answers: Vec<bool>,
}

thread_local! {
    static SHADOW_SCRATCH: std::cell::RefCell<ShadowScratch> = Default::default();
}

/// Casts one shadow ray per primary hit toward `light`, in the primary slot order so
/// packets stay coherent; returns the counts and, per tile, which slots are blocked.
///
/// # Errors
/// [`PoolError`] if a tile job failed.
pub fn trace_shadows(
    pool: &WorkerPool,
    sel: KernelSelection,
    scene: &Scene,
    primary: &PrimaryPass,
    light: Vec3,
    scene_diagonal: f32,
) -> Result<(ShadowPass, Vec<Vec<bool>>), PoolError> {
    let mut buf = ShadowBuffers::default();
    let pass = trace_shadows_into(pool, sel, scene, primary, light, scene_diagonal, &mut buf)?;
    Ok((pass, buf.blocked))
}

/// [`trace_shadows`] into reused buffers.
///
/// # Errors
/// [`PoolError`] if a tile job failed.
pub fn trace_shadows_into(
    pool: &WorkerPool,
    sel: KernelSelection,
    scene: &Scene,
    primary: &PrimaryPass,
    light: Vec3,
    scene_diagonal: f32,
    buf: &mut ShadowBuffers,
) -> Result<ShadowPass, PoolError> {
    let n = primary.tiles.len();
    buf.blocked.resize_with(n, Vec::new);
    let start = Instant::now();
    // Only tiles with a primary hit become jobs: around a single object most tiles are
    // sky, and a job costs a hand-over to a worker.
    let mut busy = Vec::with_capacity(n);
    for (i, (t, occ)) in primary.tiles.iter().zip(buf.blocked.iter_mut()).enumerate() {
        if t.any_hit {
            busy.push(i);
        } else {
            occ.clear();
            occ.resize(t.hits.t.len(), false);
        }
    }
    let cells: Vec<Mutex<&mut Vec<bool>>> = buf.blocked.iter_mut().map(Mutex::new).collect();
    let out = pool.map(busy.len(), |j| {
        let i = busy[j];
        let th = &primary.tiles[i];
        let mut guard = cells[i].lock().unwrap_or_else(|p| p.into_inner());
        let occ: &mut Vec<bool> = &mut guard;
        SHADOW_SCRATCH.with_borrow_mut(
            |ShadowScratch {
                 rays,
                 slots,
                 answers,
             }| {
                // Compacted: only slots whose primary ray hit get a lane, in slot order, so
                // packets are full and stay spatially coherent (measured on legocar, where 80%
                // of the pixels miss: see docs/measurements.md). Answers are scattered back to
                // slots.
                let total = th.order.len();
                if rays.len() < th.hits.t.len() {
                    rays.resize(th.hits.t.len());
                }
                // The lit slots first, without a branch per slot (hits and misses alternate
                // unpredictably at silhouettes), then their rays.
                slots.clear();
                slots.resize(total, 0);
                let mut cast = 0usize;
                for (s, (slot, prim)) in th.order.iter().zip(&th.hits.prim).enumerate() {
                    slots[cast] = s as u32;
                    cast += (slot.is_some() & (*prim != u32::MAX)) as usize;
                }
                slots.truncate(cast);
                shadow_rays_into(rays, &th.points, slots, light, scene_diagonal);
                let padded = cast.div_ceil(RayBatch::ALIGN) * RayBatch::ALIGN;
                for k in cast..padded {
                    rays.clear_slot(k);
                }
                let stats = occluded_batch_first(sel, scene, rays, padded, answers);
                occ.clear();
                occ.resize(th.hits.t.len(), false);
                let mut blocked = 0u64;
                for k in 0..cast {
                    if answers[k] {
                        occ[slots[k] as usize] = true;
                        blocked += 1;
                    }
                }
                (cast as u64, blocked, stats)
            },
        )
    })?;
    let mut pass = ShadowPass {
        seconds: start.elapsed().as_secs_f64(),
        ..Default::default()
    };
    for (cast, blocked, stats) in out {
        pass.rays += cast;
        pass.blocked += blocked;
        pass.stats += stats;
    }
    Ok(pass)
}

/// A shaded frame.
#[derive(Clone, Debug, Default)]
pub struct Frame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// sRGB RGBA8 pixels, rows from the top.
    pub rgba8: Vec<u8>,
    /// Primary `t` per pixel (`+inf` for a miss), rows from the top, when asked for.
    pub depth: Option<Vec<f32>>,
    /// Counters of every ray traced.
    pub stats: TraceStats,
    /// Shadow rays cast.
    pub shadow_rays: u64,
    /// Secondary rays cast.
    pub secondary_rays: u64,
    /// Slots shaded four at a time in SIMD.
    pub simd_slots: u64,
    /// Slots shaded at all, SIMD or one by one ([`quadray_shade::ShadeStats::shaded_slots`]).
    pub shaded_slots: u64,
    /// Tiles whose rays' frustum held no geometry, filled with the background without
    /// tracing their rays (not counted in `stats`).
    pub background_tiles: u64,
    /// Where the workers' time went, summed over tiles and workers (so up to the worker
    /// count times `seconds`).
    pub worker_time: WorkerTime,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// A frame's worker time by kind of work, seconds summed over tiles and workers.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WorkerTime {
    /// Inside the ray kernels: primary, shadow and secondary traces.
    pub trace: f64,
    /// Shading, outside the kernels.
    pub shade: f64,
    /// The rest of each tile: primary-ray generation, the culling test, the sRGB encode.
    pub other: f64,
}

impl std::ops::AddAssign for WorkerTime {
    fn add_assign(&mut self, o: WorkerTime) {
        self.trace += o.trace;
        self.shade += o.shade;
        self.other += o.other;
    }
}

/// Settings of a shaded render.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    /// Tile side in pixels, rounded up to a multiple of 4 (within 4 and 2^28).
    pub tile: u32,
    /// Shading settings.
    pub shade: ShadeSettings,
    /// Samples per pixel along each axis (1: one ray through the centre; n: n x n
    /// stratified sub-pixel positions), taken within 1..=16.
    pub samples_axis: u32,
    /// Sub-pixel offset of every sample, in pixels within [-0.5, 0.5) (scaled to each
    /// stratum); (0, 0) samples the centres. Progressive accumulation varies it per frame.
    pub jitter: (f32, f32),
    /// Keep the depth image.
    pub depth: bool,
    /// Read textures at the mip level of each ray cone's footprint, the cone's spread
    /// taken from the camera (unless `shade.pixel_spread` is set); off: full resolution.
    pub texture_lod: bool,
    /// Fill a tile with the background, untraced, when the pyramid of its rays holds no
    /// triangle ([`Scene::may_hit_frustum`]); the image is the same either way.
    pub cull_empty_tiles: bool,
    /// Exposure and tone curve between the shaded radiance and the sRGB bytes; the
    /// identity (the default) keeps every byte as it was without one.
    pub display: DisplayMapping,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            tile: crate::DEFAULT_TILE,
            shade: ShadeSettings::default(),
            samples_axis: 1,
            jitter: (0.0, 0.0),
            depth: false,
            texture_lod: true,
            cull_empty_tiles: true,
            display: DisplayMapping::IDENTITY,
        }
    }
}

/// Renders a shaded frame: tiles on the pool, each traced and shaded in packet order.
///
/// # Errors
/// [`PoolError`] if a tile job failed.
pub fn render_frame(
    pool: &WorkerPool,
    sel: KernelSelection,
    scene: &Scene,
    shading: &ShadingScene,
    camera: &PrimaryRays,
    settings: &RenderSettings,
) -> Result<Frame, PoolError> {
    render_frame_with_progress(
        pool,
        sel,
        scene,
        shading,
        camera,
        settings,
        &AtomicUsize::new(0),
    )
}

/// [`render_frame`] into `frame`, reusing the memory of its pixel and depth buffers: a
/// fresh 800x600 frame costs its page faults and the zeroing of 1.9 MB every frame.
/// Everything in `frame` is replaced.
///
/// # Errors
/// [`PoolError`] if a tile job failed; the pixels of `frame` are then unspecified.
pub fn render_frame_into(
    pool: &WorkerPool,
    sel: KernelSelection,
    scene: &Scene,
    shading: &ShadingScene,
    camera: &PrimaryRays,
    settings: &RenderSettings,
    frame: &mut Frame,
) -> Result<(), PoolError> {
    render_into(
        pool,
        sel,
        scene,
        shading,
        camera,
        settings,
        &AtomicUsize::new(0),
        frame,
    )
}

/// Number of tiles [`render_frame`] cuts a `width x height` image into.
pub fn tile_count(width: u32, height: u32, tile_side: u32) -> usize {
    tiles(width, height, tile_side).len()
}

/// [`render_frame`], counting finished tiles in `tiles_done` (for progress display).
///
/// # Errors
/// [`PoolError`] if a tile job failed.
pub fn render_frame_with_progress(
    pool: &WorkerPool,
    sel: KernelSelection,
    scene: &Scene,
    shading: &ShadingScene,
    camera: &PrimaryRays,
    settings: &RenderSettings,
    tiles_done: &AtomicUsize,
) -> Result<Frame, PoolError> {
    let mut frame = Frame::default();
    render_into(
        pool, sel, scene, shading, camera, settings, tiles_done, &mut frame,
    )?;
    Ok(frame)
}

#[allow(clippy::too_many_arguments)]
fn render_into(
    pool: &WorkerPool,
    sel: KernelSelection,
    scene: &Scene,
    shading: &ShadingScene,
    camera: &PrimaryRays,
    settings: &RenderSettings,
    tiles_done: &AtomicUsize,
    frame: &mut Frame,
) -> Result<(), PoolError> {
    let start = Instant::now();
    let (w, h) = (camera.width(), camera.height());
    let list = tiles(w, h, settings.tile);
    let spp = settings.samples_axis.clamp(1, 16);
    let mut settings = *settings;
    if settings.texture_lod && settings.shade.pixel_spread == 0.0 {
        // Each of the n x n samples of a pixel covers 1/n of its side.
        settings.shade.pixel_spread = camera.pixel_spread() / spp as f32;
    }
    let settings = &settings;
    // Every pixel is written by its tile, so the kept buffers need no clearing.
    let pixels = w as usize * h as usize;
    let mut rgba8 = std::mem::take(&mut frame.rgba8);
    rgba8.resize(pixels * 4, 0);
    let mut depth = frame.depth.take().filter(|_| settings.depth);
    if settings.depth {
        depth.get_or_insert_default().resize(pixels, f32::INFINITY);
    }
    let out = {
        // Workers write their tiles straight into the frame: copying them in on the
        // calling thread was serial time (1.2-1.6 ms of a 25 ms legocar frame), and
        // handing each tile its rows as slices cost 0.3-0.4 ms a frame.
        let rgba = SharedRows::new(&mut rgba8, w as usize * 4);
        let depth_rows = depth.as_mut().map(|d| SharedRows::new(d, w as usize));
        pool.map(list.len(), |i| {
            let image = TileImage {
                rgba: &rgba,
                depth: depth_rows.as_ref(),
            };
            // Per-worker buffers, reused from tile to tile and frame to frame.
            WORKER_SCRATCH.with_borrow_mut(|(rays, scratch)| {
                render_tile(
                    list[i], sel, scene, shading, camera, settings, spp, rays, scratch, tiles_done,
                    image,
                )
            })
        })?
    };
    *frame = Frame {
        width: w,
        height: h,
        rgba8,
        depth,
        ..Default::default()
    };
    for t in out {
        frame.stats += t.stats.trace;
        frame.shadow_rays += t.stats.shadow_rays;
        frame.secondary_rays += t.stats.secondary_rays;
        frame.simd_slots += t.stats.simd_slots;
        frame.shaded_slots += t.stats.shaded_slots;
        frame.background_tiles += u64::from(t.background);
        frame.worker_time += t.time;
    }
    frame.seconds = start.elapsed().as_secs_f64();
    Ok(())
}

/// An image buffer that the tile jobs of one frame write at once, each its own tile.
struct SharedRows<'a, T> {
    ptr: *mut T,
    len: usize,
    /// Values per image row.
    row_len: usize,
    _buf: std::marker::PhantomData<&'a mut [T]>,
}

// SAFETY: shared, it only hands out spans under `span`'s contract, which keeps the spans
// alive at one time disjoint, so each thread has its values to itself (as with
// `chunks_mut` sent to threads).
unsafe impl<T: Send> Sync for SharedRows<'_, T> {}

impl<'a, T> SharedRows<'a, T> {
    fn new(buf: &'a mut [T], row_len: usize) -> Self {
        SharedRows {
            ptr: buf.as_mut_ptr(),
            len: buf.len(),
            row_len,
            _buf: std::marker::PhantomData,
        }
    }

    /// Values `x..x + len` of row `y`.
    ///
    /// # Safety
    /// No other span that overlaps this one may be alive meanwhile, on any thread. Tile
    /// jobs keep to it: [`tiles`] cuts the image into disjoint tiles, the pool runs each
    /// job once, and a job holds one span of its tile at a time.
    #[allow(clippy::mut_from_ref)]
    unsafe fn span(&self, y: u32, x: u32, len: u32) -> &mut [T] {
        let (x, len) = (x as usize, len as usize);
        let start = y as usize * self.row_len + x;
        assert!(
            x + len <= self.row_len && start + len <= self.len,
            "a tile span outside the image"
        );
        // SAFETY: in the buffer (asserted just above), which outlives `'a`; no other live
        // span overlaps it (the caller's contract).
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }
}

thread_local! {
    static WORKER_SCRATCH: std::cell::RefCell<(RayBatch, ShadeScratch)> = std::cell::RefCell::new((RayBatch::default(), ShadeScratch::default()));
}

/// The frame's buffers a tile job writes its tile into: RGBA8 and, when asked for, depth.
#[derive(Clone, Copy)]
struct TileImage<'a, 'b> {
    rgba: &'a SharedRows<'b, u8>,
    depth: Option<&'a SharedRows<'b, f32>>,
}

/// What a finished tile reports to the frame (its pixels are already in it).
struct TileOut {
    stats: quadray_shade::ShadeStats,
    /// Filled with the background untraced.
    background: bool,
    time: WorkerTime,
}

/// A tile no ray of which can meet the scene: the background, in the colour the shading
/// path would make (the same sums, scale and display mapping), and an infinite depth.
fn background_tile(
    tile: Tile,
    shading: &ShadingScene,
    spp: u32,
    display: &DisplayMapping,
    image: TileImage,
) -> TileOut {
    let mut c = Vec3::ZERO;
    for _ in 0..spp * spp {
        c += Vec3::ONE * shading.background;
    }
    if spp > 1 {
        c *= 1.0 / (spp * spp) as f32;
    }
    let px = srgb8_table().encode_rgb(display.apply(c));
    for y in tile.y0..tile.y0 + tile.h {
        // SAFETY: a row of this job's own tile, dropped before the next (`SharedRows::span`).
        let row = unsafe { image.rgba.span(y, 4 * tile.x0, 4 * tile.w) };
        row.as_chunks_mut::<4>().0.fill(px);
        if let Some(d) = image.depth {
            // SAFETY: as above.
            unsafe { d.span(y, tile.x0, tile.w) }.fill(f32::INFINITY);
        }
    }
    TileOut {
        stats: quadray_shade::ShadeStats::default(),
        background: true,
        time: WorkerTime::default(),
    }
}

#[allow(clippy::too_many_arguments)]
fn render_tile(
    tile: Tile,
    sel: KernelSelection,
    scene: &Scene,
    shading: &ShadingScene,
    camera: &PrimaryRays,
    settings: &RenderSettings,
    spp: u32,
    rays: &mut RayBatch,
    scratch: &mut ShadeScratch,
    tiles_done: &AtomicUsize,
    image: TileImage,
) -> TileOut {
    let started = Instant::now();
    if settings.cull_empty_tiles {
        let frustum = camera.tile_frustum(tile.x0, tile.y0, tile.x0 + tile.w, tile.y0 + tile.h);
        if !scene.may_hit_frustum(&frustum) {
            tiles_done.fetch_add(1, Ordering::Relaxed);
            let mut out = background_tile(tile, shading, spp, &settings.display, image);
            out.time.other = started.elapsed().as_secs_f64();
            return out;
        }
    }
    {
        let mut shade_seconds = 0.0;
        let footprint = sel.footprint();
        let slots = packet_slots(&tile, footprint);
        let mut color = vec![Vec3::ZERO; slots.div_ceil(RayBatch::ALIGN) * RayBatch::ALIGN];
        let mut hits = HitBatch::default();
        let mut stats = quadray_shade::ShadeStats::default();
        for sy in 0..spp {
            for sx in 0..spp {
                if spp == 1 && settings.jitter == (0.0, 0.0) {
                    fill_primary_packets(rays, camera, &tile, footprint);
                } else {
                    // Stratified: one sample in each cell of an spp x spp grid.
                    let order = packet_order(&tile, footprint);
                    rays.resize(order.len());
                    for (s, slot) in order.iter().enumerate() {
                        let (x, y) = slot.unwrap_or((tile.x0, tile.y0));
                        let (jx, jy) = (
                            settings.jitter.0.clamp(-0.5, 0.49),
                            settings.jitter.1.clamp(-0.5, 0.49),
                        );
                        let px = x as f32 + (sx as f32 + 0.5 + jx) / spp as f32;
                        let py = y as f32 + (sy as f32 + 0.5 + jy) / spp as f32;
                        rays.set(
                            s,
                            &Ray::new(camera.eye(), camera.dir_at(px, py), 0.0, f32::INFINITY),
                        );
                        if slot.is_none() {
                            // Padding past the tile's edge: a direction inside the tile
                            // keeps the packet coherent; cleared, nothing traces or shades it.
                            rays.clear_slot(s);
                        }
                    }
                }
                let first = sx == 0 && sy == 0 && settings.depth;
                let shading_started = Instant::now();
                let st = shade_batch(
                    sel,
                    scene,
                    shading,
                    &settings.shade,
                    rays,
                    &mut color,
                    if first { Some(&mut hits) } else { None },
                    scratch,
                );
                shade_seconds += shading_started.elapsed().as_secs_f64();
                stats.trace += st.trace;
                stats.shadow_rays += st.shadow_rays;
                stats.secondary_rays += st.secondary_rays;
                stats.simd_slots += st.simd_slots;
                stats.shaded_slots += st.shaded_slots;
                stats.trace_ns += st.trace_ns;
            }
        }
        if spp > 1 {
            let inv = 1.0 / (spp * spp) as f32;
            for c in &mut color {
                *c *= inv;
            }
        }
        settings.display.apply_run(&mut color);
        // Encode straight into the frame. A packet row's pixels are contiguous in both
        // the slots and the image row, so they are encoded as one run.
        let lut = srgb8_table();
        for_each_packet_row(&tile, footprint, |s, x, y, len| {
            let (x, y) = (tile.x0 + x, tile.y0 + y);
            // SAFETY: a packet row of this job's own tile, dropped before the next
            // (`SharedRows::span`).
            let row = unsafe { image.rgba.span(y, 4 * x, 4 * len) };
            lut.encode_rgb_run(&color[s..s + len as usize], row.as_chunks_mut::<4>().0);
            if let Some(d) = image.depth {
                // `hits` holds the first sample's primary hits whenever depth is asked for.
                // SAFETY: as above.
                let row = unsafe { d.span(y, x, len) };
                row.copy_from_slice(&hits.t[s..s + len as usize]);
            }
        });
        tiles_done.fetch_add(1, Ordering::Relaxed);
        let trace = stats.trace_ns as f64 * 1e-9;
        let time = WorkerTime {
            trace,
            shade: (shade_seconds - trace).max(0.0),
            other: (started.elapsed().as_secs_f64() - shade_seconds).max(0.0),
        };
        TileOut {
            stats,
            background: false,
            time,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Primary rays from a few origins in many directions, hits at assorted distances, and
    /// slots taken out of order (as a tile's lit slots are).
    fn primaries() -> (RayBatch, Vec<f32>, Vec<u32>) {
        let n = 301;
        let mut rays = RayBatch::new(n);
        let mut t = vec![0.0; n];
        let mut x = 0x9e37_79b9u32;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as f32 / u32::MAX as f32 * 2.0 - 1.0
        };
        for (i, ti) in t.iter_mut().enumerate() {
            let o = Vec3::new(next() * 5.0, next() * 5.0, next() * 5.0);
            let d = Vec3::new(next(), next(), next()).normalize_or(Vec3::X);
            rays.set(i, &Ray::new(o, d, 0.0, f32::INFINITY));
            *ti = (next() + 1.0) * 40.0;
        }
        let slots = (0..n as u32)
            .rev()
            .step_by(2)
            .chain((0..n as u32).step_by(7))
            .collect();
        (rays, t, slots)
    }

    #[test]
    fn batched_shadow_rays_are_shadow_ray_bit_for_bit() {
        let (primary, t, slots) = primaries();
        let light = Vec3::new(1.5, 30.0, -2.25);
        let diag = 17.3;
        let mut dispatched = RayBatch::new(slots.len());
        let mut plain = RayBatch::new(slots.len());
        let mut points = Default::default();
        hit_points_into(&mut points, &primary, &t);
        shadow_rays_into(&mut dispatched, &points, &slots, light, diag);
        shadow_rays_impl(&mut plain, &points, &slots, light, diag);
        let bits = |r: &Ray| {
            [r.origin.to_array(), r.dir.to_array(), [r.tmin, r.tmax, 0.0]]
                .map(|a| a.map(f32::to_bits))
        };
        for (k, &s) in slots.iter().enumerate() {
            let one = shadow_ray(&primary.get(s as usize), t[s as usize], light, diag);
            assert_eq!(bits(&dispatched.get(k)), bits(&one), "slot {s}, lane {k}");
            assert_eq!(bits(&plain.get(k)), bits(&one), "slot {s}, lane {k}");
            // And it is a shadow ray: unit length, ending just short of the light.
            assert!((one.dir.length() - 1.0).abs() < 1e-5);
            assert!((one.at(one.tmax) - light).length() <= 1e-3 * (light - one.origin).length());
        }
    }
}

//! Tiles and the packet order of their rays.

use quadray_kernel::{PrimaryRays, RayBatch};

/// A rectangle of pixels: `x0..x0+w`, `y0..y0+h`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tile {
    /// Left column.
    pub x0: u32,
    /// Top row.
    pub y0: u32,
    /// Width.
    pub w: u32,
    /// Height.
    pub h: u32,
}

/// Default tile side, chosen by measurement (bench `--tile`, packet16, 2 threads): 32x32
/// traced legocar at 75-102 Mrays/s where 16x16 gave 53-69 (per-tile costs dominate small
/// tiles). 64 traced a few percent faster in the throughput passes (`bench --tile 32,64
/// --interleave`, Zen 5, stop 34: packets 1.00-1.06x at one thread) but not in shaded
/// frames (`render --tile 64`: 0.96-1.17x on legocar, 0.97-0.98x on kitchen), and at two
/// threads cost zuk's and legocar's shadow rays 1-5%.
pub const DEFAULT_TILE: u32 = 32;

/// Tile side for the ray-throughput passes ([`crate::trace_primary`] and
/// [`crate::trace_shadows`], which trace without shading): bench's default. Three
/// interleaved rounds of `bench --tile 32,64 --threads 1,2` on Zen 5 (stop 37), 64 over 32:
/// primary rays 0.99-1.07x at one thread and 1.00-1.13x at two, shadow rays 1.00-1.08x
/// and 0.96-1.12x. Shaded frames stay at [`DEFAULT_TILE`]: with `render --tile 64` they
/// took 0.89-1.25x the time, the interiors' longer in seven of nine pairs.
pub const THROUGHPUT_TILE: u32 = 64;

/// Cuts a `width x height` image into tiles of `side` (rounded up to a multiple of 4,
/// within 4 and 2^28, the most pixels an image has), row by row; edge tiles are smaller.
pub fn tiles(width: u32, height: u32, side: u32) -> Vec<Tile> {
    // Clamped first: rounding `u32::MAX` up would overflow.
    let side = side.clamp(4, 1 << 28).div_ceil(4) * 4;
    let mut out = Vec::new();
    let mut y = 0;
    while y < height {
        let mut x = 0;
        while x < width {
            out.push(Tile {
                x0: x,
                y0: y,
                w: side.min(width - x),
                h: side.min(height - y),
            });
            x += side;
        }
        y += side;
    }
    out
}

/// The slots of a tile in packet order: packets of `fw x fh` pixels row by row, lanes row
/// by row inside each. Slot `i` maps to a pixel, or to `None` for a lane past the image edge
/// (such a lane repeats the nearest real pixel's ray, so the packet stays coherent).
pub fn packet_order(tile: &Tile, footprint: (u32, u32)) -> Vec<Option<(u32, u32)>> {
    let mut out = vec![None; packet_slots(tile, footprint)];
    for_each_packet_slot(tile, footprint, |s, x, y| {
        out[s] = Some((tile.x0 + x, tile.y0 + y));
    });
    out
}

/// Slots of a tile in packets of `fw x fh`, padding lanes included.
pub fn packet_slots(tile: &Tile, (fw, fh): (u32, u32)) -> usize {
    (tile.w.div_ceil(fw) * fw * tile.h.div_ceil(fh) * fh) as usize
}

/// Fills `rays` with the primary rays of `order`; padding lanes repeat a real neighbour's
/// direction (the packet stays coherent) and are cleared, so nothing traces or shades them.
pub fn fill_primary(
    rays: &mut RayBatch,
    camera: &PrimaryRays,
    tile: &Tile,
    order: &[Option<(u32, u32)>],
) {
    if rays.len() != order.len().div_ceil(RayBatch::ALIGN) * RayBatch::ALIGN {
        rays.resize(order.len());
    }
    // Screen coordinates once per column and row of the tile (the same arithmetic as
    // `PrimaryRays::dir`, so every kernel sees bit-identical rays).
    let mut sx = [0.0f32; 256];
    let mut sy = [0.0f32; 256];
    let small = tile.w <= 256 && tile.h <= 256;
    if small {
        for i in 0..tile.w {
            sx[i as usize] = camera.screen_x(tile.x0 + i);
        }
        for j in 0..tile.h {
            sy[j as usize] = camera.screen_y(tile.y0 + j);
        }
    }
    for (i, slot) in order.iter().enumerate() {
        let (x, y) = match slot {
            Some(p) => *p,
            // Repeat the nearest pixel inside the tile: same packet, same signs.
            None => pixel_of_padding(i, order, tile),
        };
        let (a, b) = if small {
            (sx[(x - tile.x0) as usize], sy[(y - tile.y0) as usize])
        } else {
            (camera.screen_x(x), camera.screen_y(y))
        };
        rays.dx[i] = a;
        rays.dy[i] = b;
    }
    finish_primary(rays, camera, order.len());
    for (i, slot) in order.iter().enumerate() {
        if slot.is_none() {
            rays.clear_slot(i);
        }
    }
}

/// Turns the screen coordinates left in `dx`, `dy` of the first `n` slots into unit
/// directions from the eye, and clears the slots past `n`.
fn finish_primary(rays: &mut RayBatch, camera: &PrimaryRays, n: usize) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { finish_primary_avx2(rays, camera, n) };
    }
    finish_primary_impl(rays, camera, n)
}

/// [`finish_primary`] vectorized 8 wide. Square roots and divisions round the same at
/// any width and no multiply-adds are fused, so the rays are the same bit for bit; this
/// loop is a tenth of a small scene's primary-ray time at 4 wide.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn finish_primary_avx2(rays: &mut RayBatch, camera: &PrimaryRays, n: usize) {
    finish_primary_impl(rays, camera, n)
}

#[inline(always)]
fn finish_primary_impl(rays: &mut RayBatch, camera: &PrimaryRays, n: usize) {
    let eye = camera.eye();
    let (f, r, u) = camera.basis();
    // `PrimaryRays::dir_from`, written out as a branch-free loop that vectorizes.
    let (dx, rest) = (&mut rays.dx[..n], (&mut rays.dy[..n], &mut rays.dz[..n]));
    let (dy, dz) = rest;
    for ((x, y), z) in dx.iter_mut().zip(dy.iter_mut()).zip(dz.iter_mut()) {
        let (a, b) = (*x, *y);
        let vx = (f.x + a * r.x) + b * u.x;
        let vy = (f.y + a * r.y) + b * u.y;
        let vz = (f.z + a * r.z) + b * u.z;
        let inv = 1.0 / ((vx * vx + vy * vy) + vz * vz).sqrt();
        *x = vx * inv;
        *y = vy * inv;
        *z = vz * inv;
    }
    rays.ox[..n].fill(eye.x);
    rays.oy[..n].fill(eye.y);
    rays.oz[..n].fill(eye.z);
    rays.tmin[..n].fill(0.0);
    rays.tmax[..n].fill(f32::INFINITY);
    for i in n..rays.len() {
        rays.clear_slot(i);
    }
}

/// The pixel (tile-relative) behind slot `(lx, ly)` of packet `(px, py)` of a `w x h` tile
/// in packets of `fw x fh`: the slot's own pixel, or for a lane past the edge the pixel
/// [`fill_primary`] repeats there (the packet's last real lane before it).
#[inline(always)]
fn packet_pixel(
    px: u32,
    py: u32,
    lx: u32,
    ly: u32,
    (fw, fh): (u32, u32),
    w: u32,
    h: u32,
) -> (u32, u32) {
    let (x, y) = (px * fw + lx, py * fh + ly);
    if y < h {
        (x.min(w - 1), y)
    } else {
        ((px * fw + fw - 1).min(w - 1), h - 1)
    }
}

/// [`fill_primary`] with the order of [`packet_order`] computed as it goes, not read from a
/// list: the same rays, bit for bit.
pub fn fill_primary_packets(
    rays: &mut RayBatch,
    camera: &PrimaryRays,
    tile: &Tile,
    footprint: (u32, u32),
) {
    // The kernels' footprints get their own copies of the loop, with the row length a
    // constant: a run of two or four columns is then a few moves, not a `memcpy` call
    // (which `perf` showed at 6% of packet4's primary time on zuk).
    match footprint {
        (1, 1) => fill_packets::<1, 1>(rays, camera, tile, footprint),
        (2, 2) => fill_packets::<2, 2>(rays, camera, tile, footprint),
        (4, 2) => fill_packets::<4, 2>(rays, camera, tile, footprint),
        (4, 4) => fill_packets::<4, 4>(rays, camera, tile, footprint),
        (8, 4) => fill_packets::<8, 4>(rays, camera, tile, footprint),
        (8, 8) => fill_packets::<8, 8>(rays, camera, tile, footprint),
        _ => fill_packets::<0, 0>(rays, camera, tile, footprint),
    }
}

/// [`fill_primary_packets`] for a footprint of `FW x FH`, or of `footprint` when `FW` is 0.
#[inline(always)]
fn fill_packets<const FW: u32, const FH: u32>(
    rays: &mut RayBatch,
    camera: &PrimaryRays,
    tile: &Tile,
    footprint: (u32, u32),
) {
    let (fw, fh) = if FW == 0 { footprint } else { (FW, FH) };
    let (pw, ph) = (tile.w.div_ceil(fw), tile.h.div_ceil(fh));
    let n = packet_slots(tile, footprint);
    if rays.len() != n.div_ceil(RayBatch::ALIGN) * RayBatch::ALIGN {
        rays.resize(n);
    }
    let sx: Vec<f32> = (0..tile.w).map(|i| camera.screen_x(tile.x0 + i)).collect();
    let sy: Vec<f32> = (0..tile.h).map(|j| camera.screen_y(tile.y0 + j)).collect();
    // Slices taken once: through `rays`, each store made LLVM reload the other array's
    // pointer, since it could not rule out that the store changed it.
    let (dx, dy) = (&mut rays.dx[..], &mut rays.dy[..]);
    let mut k = 0;
    let (w, per) = (fw as usize, (fw * fh) as usize);
    for py in 0..ph {
        for px in 0..pw {
            let inside = (px + 1) * fw <= tile.w && (py + 1) * fh <= tile.h;
            if inside {
                // Each row of lanes is one run of the column coordinates. The packet's
                // slots, columns and rows taken as slices first, whose lengths are
                // constants for a fixed footprint: the copies then need no bounds checks
                // (they were a sixth of this function's time on legocar).
                let (x, y) = ((px * fw) as usize, (py * fh) as usize);
                let (cols, rows) = (&sx[x..x + w], &sy[y..y + fh as usize]);
                let (px_x, px_y) = (&mut dx[k..k + per], &mut dy[k..k + per]);
                for (ly, &row) in rows.iter().enumerate() {
                    px_x[ly * w..(ly + 1) * w].copy_from_slice(cols);
                    px_y[ly * w..(ly + 1) * w].fill(row);
                }
                k += per;
                continue;
            }
            for ly in 0..fh {
                for lx in 0..fw {
                    let (x, y) = packet_pixel(px, py, lx, ly, footprint, tile.w, tile.h);
                    dx[k] = sx[x as usize];
                    dy[k] = sy[y as usize];
                    k += 1;
                }
            }
        }
    }
    finish_primary(rays, camera, n);
    if !tile.w.is_multiple_of(fw) || !tile.h.is_multiple_of(fh) {
        clear_padding(rays, tile, (fw, fh));
    }
}

/// Clears the lanes of packets that overhang `tile`. They keep the direction they were
/// given, so the packet's signs stay those of its real lanes, but are no longer traceable:
/// without this an edge packet's padding was shaded and cast shadow rays like a pixel.
fn clear_padding(rays: &mut RayBatch, tile: &Tile, (fw, fh): (u32, u32)) {
    let mut k = 0;
    for py in 0..tile.h.div_ceil(fh) {
        for px in 0..tile.w.div_ceil(fw) {
            for ly in 0..fh {
                for lx in 0..fw {
                    if px * fw + lx >= tile.w || py * fh + ly >= tile.h {
                        rays.clear_slot(k);
                    }
                    k += 1;
                }
            }
        }
    }
}

/// [`for_each_packet_slot`] a packet row at a time: `f(slot, x, y, len)` for each row of
/// lanes of each packet, whose `len` real pixels are `x..x + len` of tile row `y` and lie
/// in slots `slot..slot + len`; rows wholly past the tile's edge are left out.
pub fn for_each_packet_row(
    tile: &Tile,
    footprint: (u32, u32),
    mut f: impl FnMut(usize, u32, u32, u32),
) {
    let (fw, fh) = footprint;
    let (pw, ph) = (tile.w.div_ceil(fw), tile.h.div_ceil(fh));
    let mut k = 0;
    for py in 0..ph {
        for px in 0..pw {
            let x = px * fw;
            let len = fw.min(tile.w - x);
            for ly in 0..fh {
                let y = py * fh + ly;
                if y < tile.h {
                    f(k, x, y, len);
                }
                k += fw as usize;
            }
        }
    }
}

/// The slots of [`packet_order`] with their tile-relative pixels, padding left out, in
/// slot order, without building the list: [`for_each_packet_row`], pixel by pixel.
pub fn for_each_packet_slot(
    tile: &Tile,
    footprint: (u32, u32),
    mut f: impl FnMut(usize, u32, u32),
) {
    for_each_packet_row(tile, footprint, |s, x, y, len| {
        for j in 0..len {
            f(s + j as usize, x + j, y);
        }
    });
}

fn pixel_of_padding(i: usize, order: &[Option<(u32, u32)>], tile: &Tile) -> (u32, u32) {
    // Walk back to the nearest real slot of the same packet (lane 0 is always real).
    let mut j = i;
    while j > 0 {
        j -= 1;
        if let Some(p) = order[j] {
            return p;
        }
    }
    (tile.x0, tile.y0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use quadray_kernel::Camera;

    /// Any side a caller sets cuts the image: 0 to 3 act as 4, and sides past the
    /// largest image (up to `u32::MAX`, which would overflow the rounding) as one tile.
    #[test]
    fn every_side_cuts_the_image() {
        for side in [0, 1, 3, 4, 5, 31, 32, 1 << 28, u32::MAX - 2, u32::MAX] {
            let t = tiles(37, 21, side);
            let want = side.clamp(4, 64).div_ceil(4) * 4;
            assert_eq!(t[0].w, want.min(37), "side {side}");
            let area: u32 = t.iter().map(|t| t.w * t.h).sum();
            assert_eq!(area, 37 * 21, "side {side}");
        }
    }

    /// The frame's tile jobs write into one buffer at once, which is sound only because
    /// the tiles are disjoint and inside the image.
    #[test]
    fn tiles_cover_every_pixel_exactly_once() {
        for (w, h, side) in [
            (803, 601, 32),
            (800, 600, 32),
            (5, 3, 4),
            (1, 1, 32),
            (97, 13, 6),
        ] {
            let mut owners = vec![0u32; (w * h) as usize];
            for t in tiles(w, h, side) {
                assert!(
                    t.w > 0 && t.h > 0 && t.x0 + t.w <= w && t.y0 + t.h <= h,
                    "{t:?}"
                );
                for y in t.y0..t.y0 + t.h {
                    for x in t.x0..t.x0 + t.w {
                        owners[(y * w + x) as usize] += 1;
                    }
                }
            }
            assert!(owners.iter().all(|&n| n == 1), "{w}x{h}, side {side}");
        }
    }

    #[test]
    fn packet_fill_and_slot_walk_match_the_order_list() {
        let cam = Camera {
            eye: Vec3::new(0.3, 0.2, 4.0),
            target: Vec3::ZERO,
            up: Vec3::Y,
            vfov_deg: 50.0,
        };
        let (w, h) = (803, 601);
        let primary = cam.primary_rays(w, h).unwrap();
        // The kernels' footprints, and (3, 2) for the loop with a run-time footprint.
        for footprint in [(1, 1), (2, 2), (4, 2), (4, 4), (8, 4), (3, 2)] {
            for side in [4, 12, 32] {
                for tile in tiles(w, h, side) {
                    let order = packet_order(&tile, footprint);
                    let (mut a, mut b) = (RayBatch::default(), RayBatch::default());
                    fill_primary(&mut a, &primary, &tile, &order);
                    fill_primary_packets(&mut b, &primary, &tile, footprint);
                    assert_eq!(a.len(), b.len());
                    for i in 0..a.len() {
                        let (ra, rb) = (a.get(i), b.get(i));
                        assert_eq!(
                            (
                                ra.origin,
                                ra.dir.to_array().map(f32::to_bits),
                                ra.tmin,
                                ra.tmax
                            ),
                            (
                                rb.origin,
                                rb.dir.to_array().map(f32::to_bits),
                                rb.tmin,
                                rb.tmax
                            ),
                            "tile {tile:?}, footprint {footprint:?}, slot {i}"
                        );
                        // Only the tile's own pixels are traced; padding is cleared.
                        assert_eq!(
                            rb.is_traceable(),
                            order.get(i).is_some_and(Option::is_some),
                            "tile {tile:?}, footprint {footprint:?}, slot {i}"
                        );
                    }
                    // The layout itself: packets row by row, lanes row by row in each,
                    // every pixel of the tile exactly once.
                    let (fw, fh) = footprint;
                    let pw = tile.w.div_ceil(fw);
                    let mut seen = vec![0u32; (tile.w * tile.h) as usize];
                    for_each_packet_slot(&tile, footprint, |s, x, y| {
                        let (p, l) = (s as u32 / (fw * fh), s as u32 % (fw * fh));
                        let expect = ((p % pw) * fw + l % fw, (p / pw) * fh + l / fw);
                        assert_eq!((x, y), expect, "tile {tile:?}, footprint {footprint:?}");
                        seen[(y * tile.w + x) as usize] += 1;
                    });
                    assert!(seen.iter().all(|&c| c == 1), "tile {tile:?}, {footprint:?}");
                    // The row walk visits the same slots and pixels, in the same order.
                    let mut by_slot = Vec::new();
                    for_each_packet_slot(&tile, footprint, |s, x, y| by_slot.push((s, x, y)));
                    let mut by_row = Vec::new();
                    for_each_packet_row(&tile, footprint, |s, x, y, len| {
                        assert!(len >= 1 && len <= fw, "tile {tile:?}, {footprint:?}");
                        by_row.extend((0..len).map(|j| (s + j as usize, x + j, y)));
                    });
                    assert_eq!(by_row, by_slot, "tile {tile:?}, footprint {footprint:?}");
                    assert_eq!(order.len(), packet_slots(&tile, footprint));
                }
            }
        }
    }

    #[test]
    fn the_dispatched_direction_pass_matches_the_portable_one_bit_for_bit() {
        let cam = Camera {
            eye: Vec3::new(-3.0, 1.5, 2.0),
            target: Vec3::new(0.2, 0.1, -0.3),
            up: Vec3::Y,
            vfov_deg: 75.0,
        };
        let primary = cam.primary_rays(803, 601).unwrap();
        for tile in tiles(803, 601, 32) {
            let mut a = RayBatch::default();
            fill_primary_packets(&mut a, &primary, &tile, (8, 4));
            let n = a.len();
            // Screen coordinates again, then both direction passes over copies.
            for (i, slot) in packet_order(&tile, (8, 4)).iter().enumerate() {
                let (x, y) = slot.unwrap_or((tile.x0, tile.y0));
                a.dx[i] = primary.screen_x(x);
                a.dy[i] = primary.screen_y(y);
            }
            let mut b = a.clone();
            finish_primary(&mut a, &primary, n);
            finish_primary_impl(&mut b, &primary, n);
            for i in 0..n {
                let bits = |r: &RayBatch| [r.dx[i], r.dy[i], r.dz[i]].map(f32::to_bits);
                assert_eq!(bits(&a), bits(&b), "tile {tile:?}, slot {i}");
            }
        }
    }
}

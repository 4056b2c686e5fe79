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
/// tiles); 64 was within noise of 32 and balances worse across threads.
pub const DEFAULT_TILE: u32 = 32;

/// Cuts a `width x height` image into tiles of `side` (rounded up to a multiple of 4),
/// row by row; edge tiles are smaller.
pub fn tiles(width: u32, height: u32, side: u32) -> Vec<Tile> {
    let side = side.max(4).div_ceil(4) * 4;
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
    let (fw, fh) = footprint;
    let pw = tile.w.div_ceil(fw);
    let ph = tile.h.div_ceil(fh);
    let mut out = Vec::with_capacity((pw * ph * fw * fh) as usize);
    for py in 0..ph {
        for px in 0..pw {
            for ly in 0..fh {
                for lx in 0..fw {
                    let (x, y) = (px * fw + lx, py * fh + ly);
                    out.push(if x < tile.w && y < tile.h {
                        Some((tile.x0 + x, tile.y0 + y))
                    } else {
                        None
                    });
                }
            }
        }
    }
    out
}

/// Fills `rays` with the primary rays of `order`; padding lanes repeat a real neighbour.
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
    let eye = camera.eye();
    let (f, r, u) = camera.basis();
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
    // `PrimaryRays::dir_from`, written out as a branch-free loop that vectorizes.
    let n = order.len();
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
    for i in order.len()..rays.len() {
        rays.clear_slot(i);
    }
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

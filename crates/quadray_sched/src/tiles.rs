//! Tiles and the packet order of their rays.

use quadray_kernel::{PrimaryRays, Ray, RayBatch};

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

/// Default tile side: 16x16 pixels is 16 packets of 4x4 and keeps a tile's rays in L1.
pub const DEFAULT_TILE: u32 = 16;

/// Cuts a `width x height` image into tiles of `side` (rounded up to a multiple of 4),
/// row by row; edge tiles are smaller.
pub fn tiles(width: u32, height: u32, side: u32) -> Vec<Tile> {
    let side = side.max(4).div_ceil(4) * 4;
    let mut out = Vec::new();
    let mut y = 0;
    while y < height {
        let mut x = 0;
        while x < width {
            out.push(Tile { x0: x, y0: y, w: side.min(width - x), h: side.min(height - y) });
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
                    out.push(if x < tile.w && y < tile.h { Some((tile.x0 + x, tile.y0 + y)) } else { None });
                }
            }
        }
    }
    out
}

/// Fills `rays` with the primary rays of `order`; padding lanes repeat a real neighbour.
pub fn fill_primary(rays: &mut RayBatch, camera: &PrimaryRays, tile: &Tile, order: &[Option<(u32, u32)>]) {
    rays.resize(order.len());
    for (i, slot) in order.iter().enumerate() {
        let (x, y) = match slot {
            Some(p) => *p,
            None => {
                // Repeat the nearest pixel inside the tile: same packet, same signs.
                let (x, y) = pixel_of_padding(i, order, tile);
                (x, y)
            }
        };
        let r: Ray = camera.ray(x, y);
        rays.set(i, &r);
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

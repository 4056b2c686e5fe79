//! Textures: decoded images in linear light, samplers with glTF's wrap modes and filters.

use std::sync::Arc;

use glam::{Vec2, Vec3, Vec4};

/// Largest texture side accepted (a guard against decompression bombs).
pub const MAX_TEXTURE_SIDE: u32 = 16384;

/// Why an image was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TextureError {
    /// Zero width or height.
    Empty,
    /// A side beyond [`MAX_TEXTURE_SIDE`].
    TooLarge {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The pixel data is not `width * height * 4` bytes.
    WrongLength {
        /// Bytes given.
        len: usize,
        /// Bytes expected.
        expected: usize,
    },
}

impl std::fmt::Display for TextureError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TextureError::Empty => write!(f, "image has zero width or height"),
            TextureError::TooLarge { width, height } => {
                write!(
                    f,
                    "image of {width}x{height} pixels is larger than {MAX_TEXTURE_SIDE} on a side"
                )
            }
            TextureError::WrongLength { len, expected } => {
                write!(f, "image data is {len} bytes, expected {expected}")
            }
        }
    }
}
impl std::error::Error for TextureError {}

/// An RGBA image read in linear light (colour channels decoded from sRGB; alpha linear).
///
/// 8-bit images stay 8-bit in memory and are decoded per fetch through a 256-entry table:
/// four bytes a texel instead of sixteen (measured: texture fetches were a third of a
/// shaded zuk frame with f32 texels).
///
/// Each image carries its mip chain (box-filtered halvings, in linear light, down to 1x1),
/// built once: sampling a minified texture reads the level whose texels match the pixel's
/// footprint, which is both the correct filter and cache-friendly (measured: texel fetches
/// were most of the shading time of the large interiors when every read hit level 0).
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    width: u32,
    height: u32,
    texels: Texels,
    /// Levels 1, 2, ... down to 1x1 (empty on the levels themselves), side by side so
    /// that reading level `l` is one index.
    smaller: Vec<Image>,
    /// Per block of `BLACK_BLOCK` x `BLACK_BLOCK` texels, rows first: true when every
    /// texel a bilinear read starting in the block can touch (the block and the row and
    /// column after it) has zero RGB, so such a read is black without fetching (the dark
    /// expanse of an emissive map).
    black: Vec<bool>,
}

/// Side of the blocks of [`Image::black_at`], in texels.
const BLACK_BLOCK: u32 = 8;

#[derive(Clone, Debug, PartialEq)]
enum Texels {
    Srgb8(Vec<[u8; 4]>),
    /// 8-bit data read as `byte / 255` in every channel: normal maps, which hold
    /// directions, not colours, and must not be decoded from sRGB.
    Unorm8(Vec<[u8; 4]>),
    Linear(Vec<Vec4>),
}

#[inline(always)]
fn srgb_decode_table() -> &'static [f32; 256] {
    static T: std::sync::LazyLock<[f32; 256]> =
        std::sync::LazyLock::new(|| std::array::from_fn(|i| srgb_to_linear(i as f32 / 255.0)));
    &T
}

#[inline(always)]
fn unorm_decode_table() -> &'static [f32; 256] {
    static T: std::sync::LazyLock<[f32; 256]> =
        std::sync::LazyLock::new(|| std::array::from_fn(|i| i as f32 / 255.0));
    &T
}

/// sRGB transfer function, decode (0..1 to linear).
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear to 8-bit sRGB through a 4096-entry table (within one step of the exact
/// [`linear_to_srgb`]); shading writes every pixel through this.
pub fn linear_to_srgb8(c: f32) -> u8 {
    srgb8_table().encode(c)
}

/// The table behind [`linear_to_srgb8`]; fetch it once for a loop over many pixels.
pub fn srgb8_table() -> &'static Srgb8Table {
    static LUT: std::sync::LazyLock<Srgb8Table> = std::sync::LazyLock::new(|| {
        Srgb8Table(std::array::from_fn(|i| {
            (linear_to_srgb(i as f32 / 4095.0) * 255.0 + 0.5) as u8
        }))
    });
    &LUT
}

/// 4096 steps of linear light to 8-bit sRGB.
pub struct Srgb8Table([u8; 4096]);

impl Srgb8Table {
    /// Encodes `c` (clamped to 0..1; NaN is 0).
    #[inline]
    pub fn encode(&self, c: f32) -> u8 {
        self.0[table_index(c) as usize]
    }

    /// An RGB colour as opaque RGBA8: [`Srgb8Table::encode`] of each channel, with the
    /// three channels scaled and clamped in one vector.
    #[inline]
    pub fn encode_rgb(&self, c: Vec3) -> [u8; 4] {
        let x = Vec4::new(c.x, c.y, c.z, 0.0) * 4095.0 + Vec4::splat(0.5);
        // As `encode`: NaN fails the compare and becomes 0, then the top is clamped.
        let x = Vec4::select(x.cmpgt(Vec4::ZERO), x, Vec4::ZERO).min(Vec4::splat(4095.0));
        let [r, g, b, _] = x.to_array();
        // SAFETY: each lane is finite and in 0..=4095 here.
        let i = |v: f32| unsafe { v.to_int_unchecked::<u32>() } as usize;
        [self.0[i(r)], self.0[i(g)], self.0[i(b)], 255]
    }

    /// [`Srgb8Table::encode_rgb`] of each of `colors` into `out` (as many as the shorter
    /// holds), four pixels a step: their twelve channels are scaled and clamped as three
    /// 4-lane vectors, with no lane spent on alpha.
    pub fn encode_rgb_run(&self, colors: &[Vec3], out: &mut [[u8; 4]]) {
        const { assert!(std::mem::size_of::<Vec3>() == 12) };
        let n = colors.len().min(out.len());
        let (colors, out) = (&colors[..n], &mut out[..n]);
        let mut quads = colors.chunks_exact(4);
        let mut outs = out.chunks_exact_mut(4);
        for (c, o) in (&mut quads).zip(&mut outs) {
            let idx = quad_indices(c);
            for (k, px) in o.iter_mut().enumerate() {
                // The mask keeps the index in the table without changing it (at most 4095).
                let lut = |j: usize| self.0[(idx[3 * k + j] & 4095) as usize];
                *px = [lut(0), lut(1), lut(2), 255];
            }
        }
        for (c, o) in quads.remainder().iter().zip(outs.into_remainder()) {
            *o = self.encode_rgb(*c);
        }
    }
}

/// The table indices of the twelve channels of four colours: [`table_index`] of each,
/// three 4-lane vectors at a time on x86_64.
#[inline(always)]
fn quad_indices(c: &[Vec3]) -> [u32; 12] {
    debug_assert_eq!(c.len(), 4);
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        let mut idx = [0u32; 12];
        // SAFETY: SSE2 is part of x86_64. `c` holds four `Vec3`s of three f32 each
        // (asserted 12 bytes, no padding), so the three unaligned loads read its 48 bytes
        // and the stores write `idx`'s.
        unsafe {
            let p = c.as_ptr() as *const f32;
            let (scale, half) = (_mm_set1_ps(4095.0), _mm_set1_ps(0.5));
            let (zero, top) = (_mm_setzero_ps(), _mm_set1_ps(4095.0));
            for q in 0..3 {
                let x = _mm_add_ps(_mm_mul_ps(_mm_loadu_ps(p.add(4 * q)), scale), half);
                // As `encode`: NaN fails the compare and becomes 0, then the top is clamped.
                let x = _mm_min_ps(_mm_and_ps(x, _mm_cmpgt_ps(x, zero)), top);
                _mm_storeu_si128(
                    idx.as_mut_ptr().add(4 * q) as *mut __m128i,
                    _mm_cvttps_epi32(x),
                );
            }
        }
        idx
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::array::from_fn(|j| table_index(c[j / 3][j % 3]))
    }
}

/// The table index of channel `c`: clamped first (a NaN fails `> 0` and becomes 0), so the
/// conversion needs no saturation checks, since this runs three times per pixel.
#[inline(always)]
fn table_index(c: f32) -> u32 {
    let x = c * 4095.0 + 0.5;
    let x = if x > 0.0 { x.min(4095.0) } else { 0.0 };
    // SAFETY: `x` is finite and in 0..=4095 here.
    unsafe { x.to_int_unchecked::<u32>() }
}

/// sRGB transfer function, encode (linear to 0..1), clamped.
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = if c.is_nan() { 0.0 } else { c.clamp(0.0, 1.0) };
    if c <= 0.0031308 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

impl Image {
    /// An image from 8-bit sRGB-encoded RGBA rows, top row first.
    ///
    /// # Errors
    /// [`TextureError`] for a zero or oversized image or data of the wrong length.
    pub fn from_srgb8(width: u32, height: u32, rgba: &[u8]) -> Result<Image, TextureError> {
        let texels = Self::rgba8_texels(width, height, rgba)?;
        Ok(Image::with_mips(width, height, Texels::Srgb8(texels)))
    }

    /// Checked 8-bit RGBA rows as texels.
    fn rgba8_texels(width: u32, height: u32, rgba: &[u8]) -> Result<Vec<[u8; 4]>, TextureError> {
        Self::check(width, height)?;
        let expected = width as usize * height as usize * 4;
        if rgba.len() != expected {
            return Err(TextureError::WrongLength {
                len: rgba.len(),
                expected,
            });
        }
        Ok(rgba
            .chunks_exact(4)
            .map(|p| [p[0], p[1], p[2], p[3]])
            .collect())
    }

    /// An image from 8-bit RGBA rows of data, not colour (a normal map), top row first:
    /// each channel reads as `byte / 255`, and the mip levels average those values.
    ///
    /// # Errors
    /// As [`Image::from_srgb8`].
    pub fn from_unorm8(width: u32, height: u32, rgba: &[u8]) -> Result<Image, TextureError> {
        let texels = Self::rgba8_texels(width, height, rgba)?;
        Ok(Image::with_mips(width, height, Texels::Unorm8(texels)))
    }

    /// An image from linear texels, top row first.
    ///
    /// # Errors
    /// As [`Image::from_srgb8`].
    pub fn from_linear(width: u32, height: u32, texels: Vec<Vec4>) -> Result<Image, TextureError> {
        Self::check(width, height)?;
        let expected = width as usize * height as usize;
        if texels.len() != expected {
            return Err(TextureError::WrongLength {
                len: texels.len() * 16,
                expected: expected * 16,
            });
        }
        Ok(Image::with_mips(width, height, Texels::Linear(texels)))
    }

    /// Level 0 `texels` and the chain below it.
    fn with_mips(width: u32, height: u32, texels: Texels) -> Image {
        let mut top = Image {
            width,
            height,
            texels,
            smaller: Vec::new(),
            black: Vec::new(),
        }
        .with_black_blocks();
        let mut cur = top.half();
        while let Some(level) = cur {
            cur = level.half();
            top.smaller.push(level);
        }
        top
    }

    /// This level halved (2x2 box filter in linear light; an odd last row or column is
    /// folded into its neighbour), or `None` at 1x1.
    fn half(&self) -> Option<Image> {
        if self.width == 1 && self.height == 1 {
            return None;
        }
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let texels = match &self.texels {
            Texels::Srgb8(t) => {
                let lut = srgb_decode_table();
                let means = box_halve(self.width, self.height, |i| decode_with(lut, t[i]));
                Texels::Srgb8(means.into_iter().map(encode_srgb8).collect())
            }
            Texels::Unorm8(t) => {
                let lut = unorm_decode_table();
                let means = box_halve(self.width, self.height, |i| decode_with(lut, t[i]));
                Texels::Unorm8(means.into_iter().map(encode_unorm8).collect())
            }
            Texels::Linear(t) => Texels::Linear(box_halve(self.width, self.height, |i| t[i])),
        };
        Some(
            Image {
                width: w,
                height: h,
                texels,
                smaller: Vec::new(),
                black: Vec::new(),
            }
            .with_black_blocks(),
        )
    }

    /// This level with [`Image::black`] filled in.
    fn with_black_blocks(mut self) -> Image {
        // Zero RGB, read off the stored texel (an sRGB byte decodes to zero only when zero).
        self.black = match &self.texels {
            Texels::Srgb8(t) | Texels::Unorm8(t) => black_blocks(self.width, self.height, |i| {
                t[i][0] | t[i][1] | t[i][2] != 0
            }),
            Texels::Linear(t) => {
                black_blocks(self.width, self.height, |i| t[i].truncate() != Vec3::ZERO)
            }
        };
        self
    }

    /// True when the texels `(x, y)`, `(x + 1, y)`, `(x, y + 1)` and `(x + 1, y + 1)` all
    /// have zero RGB, read off the block flags (`x + 1` and `y + 1` in range).
    #[inline]
    pub fn black_at(&self, x: u32, y: u32) -> bool {
        debug_assert!(x + 1 < self.width && y + 1 < self.height);
        let bw = self.width.div_ceil(BLACK_BLOCK);
        self.black[((y / BLACK_BLOCK) * bw + x / BLACK_BLOCK) as usize]
    }

    /// Mip level `level` (0 is this image), clamped to the smallest.
    pub fn level(&self, level: u32) -> &Image {
        match (level as usize).checked_sub(1) {
            None => self,
            Some(i) => self.smaller.get(i).or(self.smaller.last()).unwrap_or(self),
        }
    }

    /// Number of mip levels, this one included.
    pub fn levels(&self) -> u32 {
        1 + self.smaller.len() as u32
    }

    fn check(width: u32, height: u32) -> Result<(), TextureError> {
        if width == 0 || height == 0 {
            return Err(TextureError::Empty);
        }
        if width > MAX_TEXTURE_SIDE || height > MAX_TEXTURE_SIDE {
            return Err(TextureError::TooLarge { width, height });
        }
        Ok(())
    }

    /// How this level's bytes decode: sRGB colour or `byte / 255` data (unused for
    /// float texels).
    #[inline(always)]
    fn byte_table(&self) -> &'static [f32; 256] {
        match self.texels {
            Texels::Unorm8(_) => unorm_decode_table(),
            _ => srgb_decode_table(),
        }
    }

    /// Width in texels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height in texels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Texel `(x, y)`, both in range.
    #[inline]
    pub fn texel(&self, x: u32, y: u32) -> Vec4 {
        let i = (y * self.width + x) as usize;
        match &self.texels {
            Texels::Srgb8(t) | Texels::Unorm8(t) => decode_with(self.byte_table(), t[i]),
            Texels::Linear(t) => t[i],
        }
    }

    /// The texels `(xa, ya)`, `(xb, ya)`, `(xa, yb)` and `(xb, yb)` of a bilinear read, all
    /// in range: [`Image::texel`] of each, with the storage matched once. Always inlined,
    /// so that it is compiled into the AVX2 copy of the shading.
    #[inline(always)]
    pub fn texel_quad(&self, xa: u32, xb: u32, ya: u32, yb: u32) -> [Vec4; 4] {
        let (ra, rb) = ((ya * self.width) as usize, (yb * self.width) as usize);
        let idx = [
            ra + xa as usize,
            ra + xb as usize,
            rb + xa as usize,
            rb + xb as usize,
        ];
        // Written out, not `idx.map`: the map stayed an out-of-line call per read, and
        // each decode would look the table up again.
        match &self.texels {
            Texels::Srgb8(t) | Texels::Unorm8(t) => {
                let lut = self.byte_table();
                [
                    decode_with(lut, t[idx[0]]),
                    decode_with(lut, t[idx[1]]),
                    decode_with(lut, t[idx[2]]),
                    decode_with(lut, t[idx[3]]),
                ]
            }
            Texels::Linear(t) => [t[idx[0]], t[idx[1]], t[idx[2]], t[idx[3]]],
        }
    }
}

/// An 8-bit texel through a decode table (sRGB colour or data; alpha is linear either way).
#[inline(always)]
fn decode_with(lut: &[f32; 256], p: [u8; 4]) -> Vec4 {
    Vec4::new(
        lut[p[0] as usize],
        lut[p[1] as usize],
        lut[p[2] as usize],
        p[3] as f32 * (1.0 / 255.0),
    )
}

/// A mean of data texels stored back as bytes, rounded to nearest.
fn encode_unorm8(c: Vec4) -> [u8; 4] {
    c.to_array()
        .map(|x| (x.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
}

/// A mean in linear light stored as an 8-bit sRGB texel (alpha stays linear).
fn encode_srgb8(c: Vec4) -> [u8; 4] {
    let table = srgb8_exact_table();
    [
        table.encode(c.x),
        table.encode(c.y),
        table.encode(c.z),
        (c.w.clamp(0.0, 1.0) * 255.0 + 0.5) as u8,
    ]
}

/// The byte a mip level stores for a linear channel: [`linear_to_srgb`] rounded to 8 bits.
/// [`Srgb8Exact`] gives the same byte without the `powf`.
fn srgb8_by_powf(c: f32) -> u8 {
    (linear_to_srgb(c) * 255.0 + 0.5) as u8
}

/// [`srgb8_by_powf`] from thresholds: the byte of `c` is the number of bytes `k > 0` whose
/// least input `thresholds[k]` is at most `c`, since the byte never falls as `c` grows.
/// Callgrind, zuk's mip chains: the encode took 1,059M of their 1,929M instructions with
/// `powf`, 420M like this.
struct Srgb8Exact {
    /// `thresholds[k]`: the least `c` in 0..=1 whose byte is `k` or more (`[0]` is 0; `[256]`
    /// is infinite, so the climb in `encode` stops without a bound check).
    thresholds: [f32; 257],
    /// `floor_byte[i]`: the byte of `i / 4096`, where `encode` starts to climb for inputs
    /// in `[i / 4096, (i + 1) / 4096)`; the steepest part of the curve moves by under one
    /// byte in such a step (12.92 * 255 / 4096), so the climb is one compare or two.
    floor_byte: [u8; 4097],
}

fn srgb8_exact_table() -> &'static Srgb8Exact {
    static T: std::sync::LazyLock<Srgb8Exact> = std::sync::LazyLock::new(Srgb8Exact::new);
    &T
}

impl Srgb8Exact {
    fn new() -> Srgb8Exact {
        let mut thresholds = [f32::INFINITY; 257];
        thresholds[0] = 0.0;
        let top = 1.0f32.to_bits();
        // Bytes above that of 1.0 are never reached and keep their infinite threshold.
        let top_byte = srgb8_by_powf(1.0) as usize;
        for (k, t) in thresholds[..=top_byte].iter_mut().enumerate().skip(1) {
            // Non-negative floats order as their bits: bisect the bits of 0..=1.
            let (mut lo, mut hi) = (0u32, top);
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if srgb8_by_powf(f32::from_bits(mid)) as usize >= k {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            *t = f32::from_bits(lo);
        }
        // `i / 4096` is exact in f32, and `c * 4096` below is exact too (a power of two).
        let floor_byte = std::array::from_fn(|i| srgb8_by_powf(i as f32 / 4096.0));
        Srgb8Exact {
            thresholds,
            floor_byte,
        }
    }

    /// [`srgb8_by_powf`] of `c` (clamped to 0..1; NaN is 0).
    #[inline]
    fn encode(&self, c: f32) -> u8 {
        let c = if c > 0.0 { c.min(1.0) } else { 0.0 };
        // SAFETY: `c * 4096` is finite and in 0..=4096 here.
        let i = unsafe { (c * 4096.0).to_int_unchecked::<u32>() } as usize;
        let mut k = self.floor_byte[i] as usize;
        while c >= self.thresholds[k + 1] {
            k += 1;
        }
        k as u8
    }
}

/// The 2x2 box filter of a `width x height` level: `max(width / 2, 1)` by
/// `max(height / 2, 1)` means, rows first, each of the block of texels over it, the last
/// row and column also taking in an odd row or column left over. Each sum adds its texels
/// row by row, left to right: the order of a scan of the whole level that adds every texel
/// into the mean under it, which this replaced (with the same means, bit for bit, and 8%
/// fewer instructions for zuk's mip chains, callgrind). Blocks of 2x2 texels, all but an
/// odd edge's, add theirs written out: the filter's instructions in zuk's chains went
/// from 794M to 616M.
fn box_halve(width: u32, height: u32, texel: impl Fn(usize) -> Vec4) -> Vec<Vec4> {
    let (w, h) = ((width / 2).max(1), (height / 2).max(1));
    // The texels under mean `o` of `n` along an axis `full` long.
    let span = |o: u32, n: u32, full: u32| 2 * o..if o + 1 == n { full } else { 2 * o + 2 };
    let mut out = Vec::with_capacity(w as usize * h as usize);
    for oy in 0..h {
        let rows = span(oy, h, height);
        for ox in 0..w {
            let cols = span(ox, w, width);
            if rows.len() == 2 && cols.len() == 2 {
                // Almost every mean: the same four additions in the same order, written
                // out, and `* 0.25`, which rounds exactly as `/ 4.0` does.
                let top = (rows.start * width + cols.start) as usize;
                let next = top + width as usize;
                let sum = Vec4::ZERO + texel(top) + texel(top + 1) + texel(next) + texel(next + 1);
                out.push(sum * 0.25);
                continue;
            }
            let mut sum = Vec4::ZERO;
            for y in rows.clone() {
                let row = (y * width) as usize;
                for x in cols.clone() {
                    sum += texel(row + x as usize);
                }
            }
            out.push(sum / (rows.len() * cols.len()) as f32);
        }
    }
    out
}

/// [`Image::black`] of a `width x height` level whose texel `i` (rows first) has some
/// RGB when `lit(i)`: a block is black when no texel it covers is lit, and it covers its
/// own texels and the first row and column of the blocks after it (a read from its last
/// texel reaches one on). Each block stops at its first lit texel, so a lit image costs a
/// read or so a block instead of every texel clearing the blocks around it.
fn black_blocks(width: u32, height: u32, lit: impl Fn(usize) -> bool) -> Vec<bool> {
    let (bw, bh) = (width.div_ceil(BLACK_BLOCK), height.div_ceil(BLACK_BLOCK));
    let covered = |b: u32, n: u32| b * BLACK_BLOCK..((b + 1) * BLACK_BLOCK + 1).min(n);
    let mut black = Vec::with_capacity(bw as usize * bh as usize);
    for by in 0..bh {
        let rows = covered(by, height);
        for bx in 0..bw {
            let cols = covered(bx, width);
            let any_lit = rows.clone().any(|y| {
                let row = (y * width) as usize;
                cols.clone().any(|x| lit(row + x as usize))
            });
            black.push(!any_lit);
        }
    }
    black
}

/// How coordinates outside [0, 1] map back in (glTF sampler wrap modes).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Wrap {
    /// Tile.
    #[default]
    Repeat,
    /// Tile, flipping every other copy.
    MirroredRepeat,
    /// Hold the edge texel.
    ClampToEdge,
}

/// Magnification filter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Filter {
    /// Bilinear between the four nearest texels.
    #[default]
    Linear,
    /// The nearest texel.
    Nearest,
}

/// Wrap modes and filter of a texture.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sampler {
    /// Horizontal wrap.
    pub wrap_u: Wrap,
    /// Vertical wrap.
    pub wrap_v: Wrap,
    /// Filter.
    pub filter: Filter,
}

/// An image with its sampler.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    /// Texels (shared between textures that use the same image).
    pub image: Arc<Image>,
    /// How to read them.
    pub sampler: Sampler,
    /// Where texture coordinates are taken before the image is read (glTF's
    /// KHR_texture_transform); `None` reads them as they are.
    pub uv_transform: Option<UvTransform>,
}

/// An affine map of texture coordinates, `uv' = M (u, v, 1)`: KHR_texture_transform's
/// translation times rotation times scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvTransform {
    /// The two rows of `M`.
    pub rows: [[f32; 3]; 2],
}

impl UvTransform {
    /// KHR_texture_transform's map: `offset`, then `rotation` (radians, counter-clockwise
    /// in UV space), then `scale`, in the order the extension composes them.
    pub fn from_offset_rotation_scale(offset: Vec2, rotation: f32, scale: Vec2) -> UvTransform {
        let (sin, cos) = rotation.sin_cos();
        UvTransform {
            rows: [
                [cos * scale.x, sin * scale.y, offset.x],
                [-sin * scale.x, cos * scale.y, offset.y],
            ],
        }
    }

    /// `uv` mapped, each component as `(a u + b v) + c` (the four-lane reads in
    /// `simd4.rs` take the same steps, so both read the same texels).
    #[inline(always)]
    pub fn apply(&self, uv: Vec2) -> Vec2 {
        let [r0, r1] = self.rows;
        Vec2::new(
            (r0[0] * uv.x + r0[1] * uv.y) + r0[2],
            (r1[0] * uv.x + r1[1] * uv.y) + r1[2],
        )
    }

    /// How much the map scales areas, `|det M|`: a footprint of `a` UV units squared
    /// covers `a |det M|` of the image's.
    #[inline]
    pub fn area_scale(&self) -> f32 {
        let [r0, r1] = self.rows;
        (r0[0] * r1[1] - r0[1] * r1[0]).abs()
    }
}

#[inline]
pub(crate) fn wrap_index(i: i64, n: u32, mode: Wrap) -> u32 {
    if (i as u64) < n as u64 {
        // Inside the image every mode reads the texel itself; skips the 64-bit remainder.
        return i as u32;
    }
    let n = n as i64;
    match mode {
        Wrap::Repeat => i.rem_euclid(n) as u32,
        Wrap::ClampToEdge => i.clamp(0, n - 1) as u32,
        Wrap::MirroredRepeat => {
            let p = i.rem_euclid(2 * n);
            (if p < n { p } else { 2 * n - 1 - p }) as u32
        }
    }
}

impl Texture {
    /// The filtered texel at `uv` (glTF convention: (0, 0) is the top-left of the image,
    /// texel centres at half-integers) of level 0, after [`Texture::uv_transform`]. A
    /// non-finite `uv` reads texel (0, 0).
    pub fn sample(&self, uv: Vec2) -> Vec4 {
        self.sample_level(uv, 0)
    }

    /// The mip level for a ray cone's footprint of `footprint` UV units squared on a
    /// surface: the level whose texel side is nearest the
    /// footprint's in log2, `round(0.5 log2(texels covered))`, read off the float's
    /// exponent: `floor(log2(2 y) / 2)`.
    #[inline]
    pub fn level_for(&self, footprint: f32) -> u32 {
        // The footprint is in the mesh's UV units; the image is read in transformed ones.
        let footprint = match &self.uv_transform {
            Some(t) => footprint * t.area_scale(),
            None => footprint,
        };
        let y = 2.0 * footprint * (self.image.width() as f32 * self.image.height() as f32);
        if !(y >= 4.0) {
            return 0;
        }
        let e = ((y.to_bits() >> 23) & 0xff) as i32 - 127;
        (e / 2) as u32
    }

    /// [`Texture::sample`] at the mip level of a footprint (see [`Texture::level_for`]).
    pub fn sample_footprint(&self, uv: Vec2, footprint: f32) -> Vec4 {
        self.sample_level(uv, self.level_for(footprint))
    }

    /// [`Texture::sample`] at mip level `level` (clamped to the smallest).
    pub fn sample_level(&self, uv: Vec2, level: u32) -> Vec4 {
        let img = self.image.level(level);
        let uv = match &self.uv_transform {
            Some(t) => t.apply(uv),
            None => uv,
        };
        let uv = if uv.is_finite() { uv } else { Vec2::ZERO };
        let x = uv.x as f64 * img.width as f64;
        let y = uv.y as f64 * img.height as f64;
        match self.sampler.filter {
            Filter::Nearest => {
                let ix = wrap_index(x.floor() as i64, img.width, self.sampler.wrap_u);
                let iy = wrap_index(y.floor() as i64, img.height, self.sampler.wrap_v);
                img.texel(ix, iy)
            }
            Filter::Linear => {
                let (fx, fy) = (x - 0.5, y - 0.5);
                let (x0, y0) = (fx.floor(), fy.floor());
                let (tx, ty) = ((fx - x0) as f32, (fy - y0) as f32);
                let (x0, y0) = (x0 as i64, y0 as i64);
                let xa = wrap_index(x0, img.width, self.sampler.wrap_u);
                let xb = wrap_index(x0.saturating_add(1), img.width, self.sampler.wrap_u);
                let ya = wrap_index(y0, img.height, self.sampler.wrap_v);
                let yb = wrap_index(y0.saturating_add(1), img.height, self.sampler.wrap_v);
                let [c0, c1, c2, c3] = img.texel_quad(xa, xb, ya, yb);
                c0.lerp(c1, tx).lerp(c2.lerp(c3, tx), ty)
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn a_run_encodes_as_each_pixel_does() {
        let lut = srgb8_table();
        let odd = [
            0.0,
            1.0,
            0.5,
            -0.25,
            1.75,
            1e-7,
            f32::NAN,
            f32::INFINITY,
            0.002,
        ];
        let colors: Vec<Vec3> = (0..23)
            .map(|i| Vec3::new(odd[i % 9], odd[(i * 4 + 1) % 9], odd[(i * 7 + 2) % 9]))
            .collect();
        // Every length, so the four-pixel steps and the remainder are both covered.
        for n in 0..colors.len() {
            let mut out = vec![[0u8; 4]; n];
            lut.encode_rgb_run(&colors[..n], &mut out);
            for (i, px) in out.iter().enumerate() {
                assert_eq!(
                    *px,
                    lut.encode_rgb(colors[i]),
                    "pixel {i} of {n}: {:?}",
                    colors[i]
                );
            }
        }
        // A shorter output takes only what it holds.
        let mut two = [[7u8; 4]; 2];
        lut.encode_rgb_run(&colors, &mut two);
        assert_eq!(two, [lut.encode_rgb(colors[0]), lut.encode_rgb(colors[1])]);
    }

    /// KHR_texture_transform's matrix: translation times rotation times scale, with the
    /// extension's sense of rotation; a read through it is the plain read of the mapped
    /// coordinates, and the mip level follows the scale of areas.
    #[test]
    fn a_uv_transform_maps_as_the_extension_composes_it() {
        use std::f32::consts::FRAC_PI_2;
        let t = UvTransform::from_offset_rotation_scale(
            Vec2::new(0.5, 0.0),
            FRAC_PI_2,
            Vec2::new(2.0, 1.0),
        );
        // Scale (2, 1), then a quarter turn: (u, v) to (v, -2u); then the offset.
        let q = t.apply(Vec2::new(0.25, 0.1));
        assert!((q - Vec2::new(0.6, -0.5)).abs().max_element() < 1e-6, "{q}");
        assert!((t.area_scale() - 2.0).abs() < 1e-6);
        let image = Arc::new(sparse_image(37, 29));
        let plain = Texture {
            image: image.clone(),
            sampler: Sampler::default(),
            uv_transform: None,
        };
        let moved = Texture {
            uv_transform: Some(t),
            ..plain.clone()
        };
        let mut rnd = lcg(7);
        for _ in 0..500 {
            let uv = Vec2::new(rnd() as f32 / 16_777_216.0, rnd() as f32 / 16_777_216.0);
            let level = rnd() % 4;
            assert_eq!(
                moved.sample_level(uv, level),
                plain.sample_level(t.apply(uv), level)
            );
        }
        // Four times the area a texel: one level further down the chain.
        let big = Texture {
            uv_transform: Some(UvTransform::from_offset_rotation_scale(
                Vec2::ZERO,
                0.0,
                Vec2::splat(2.0),
            )),
            ..plain.clone()
        };
        let footprint = 64.0 / (37.0 * 29.0);
        assert_eq!(big.level_for(footprint), plain.level_for(footprint) + 1);
        assert_eq!(big.level_for(footprint / 4.0), plain.level_for(footprint));
    }

    /// A small linear congruential generator's top 24 bits, for test images.
    fn lcg(mut seed: u32) -> impl FnMut() -> u32 {
        move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            seed >> 8
        }
    }

    #[test]
    fn thresholds_give_the_bytes_of_powf() {
        let table = srgb8_exact_table();
        let check = |c: f32| {
            assert_eq!(
                table.encode(c),
                srgb8_by_powf(c),
                "{c:e} ({:#x})",
                c.to_bits()
            );
        };
        // Every float of 0..=1 (a billion; 7 s on Zen 3), then the clamped and odd inputs.
        for bits in 0..=1.0f32.to_bits() {
            check(f32::from_bits(bits));
        }
        for c in [
            0.0,
            -0.0,
            1.0,
            0.0031308,
            0.5,
            -1e-30,
            -2.0,
            1.0000001,
            7.5,
            f32::MIN_POSITIVE,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::from_bits(1),
        ] {
            check(c);
        }
        // Every byte is reached, and at its threshold first.
        for k in 1..=255usize {
            let t = table.thresholds[k];
            assert_eq!(srgb8_by_powf(t) as usize, k, "byte {k}");
            assert!(
                (srgb8_by_powf(f32::from_bits(t.to_bits() - 1)) as usize) < k,
                "byte {k}"
            );
        }
    }

    #[test]
    fn each_mip_level_holds_the_means_a_scan_of_the_level_above_adds_up() {
        // Odd, thin and even sizes; bytes and floats from an LCG.
        let mut next = lcg(7);
        for (w, h) in [
            (1, 1),
            (1, 7),
            (7, 1),
            (2, 2),
            (5, 3),
            (37, 29),
            (64, 48),
            (3, 130),
        ] {
            let n = (w * h) as usize;
            let bytes: Vec<u8> = (0..n * 4).map(|_| next() as u8).collect();
            let floats = (0..n)
                .map(|_| Vec4::from_array(std::array::from_fn(|_| next() as f32 / 4e6 - 1.0)))
                .collect();
            let srgb = Image::from_srgb8(w, h, &bytes).unwrap();
            let linear = Image::from_linear(w, h, floats).unwrap();
            let unorm = Image::from_unorm8(w, h, &bytes).unwrap();
            for top in [&srgb, &linear, &unorm] {
                for l in 1..top.levels() {
                    let (above, level) = (top.level(l - 1), top.level(l));
                    let (lw, lh) = ((above.width / 2).max(1), (above.height / 2).max(1));
                    assert_eq!((level.width, level.height), (lw, lh));
                    // Every texel of the level above added, in scan order, into the mean
                    // under it (an odd last row or column into the last).
                    let mut sum = vec![Vec4::ZERO; (lw * lh) as usize];
                    let mut count = vec![0.0f32; (lw * lh) as usize];
                    for y in 0..above.height {
                        for x in 0..above.width {
                            let i = ((y / 2).min(lh - 1) * lw + (x / 2).min(lw - 1)) as usize;
                            sum[i] += above.texel(x, y);
                            count[i] += 1.0;
                        }
                    }
                    for (i, (s, c)) in sum.iter().zip(&count).enumerate() {
                        let mean = *s / *c;
                        match &level.texels {
                            Texels::Srgb8(t) => {
                                assert_eq!(t[i], encode_srgb8(mean), "{w}x{h} level {l} texel {i}")
                            }
                            Texels::Unorm8(t) => {
                                assert_eq!(t[i], encode_unorm8(mean), "{w}x{h} level {l} texel {i}")
                            }
                            Texels::Linear(t) => assert_eq!(
                                t[i].to_array().map(f32::to_bits),
                                mean.to_array().map(f32::to_bits),
                                "{w}x{h} level {l} texel {i}"
                            ),
                        }
                    }
                }
            }
        }
    }

    /// A sparse image: black but for a few texels, some on block borders and edges.
    pub(crate) fn sparse_image(w: u32, h: u32) -> Image {
        // Opaque: alpha alone does not make a texel lit.
        let mut rgba: Vec<u8> = (0..w * h * 4)
            .map(|i| if i % 4 == 3 { 255 } else { 0 })
            .collect();
        for (x, y, c) in [
            (16, 20, 0),
            (0, 0, 1),
            (w - 1, h - 1, 2),
            (17, 16, 0),
            (5, h - 1, 1),
        ] {
            rgba[((y * w + x) * 4 + c) as usize] = 200;
        }
        Image::from_srgb8(w, h, &rgba).unwrap()
    }

    #[test]
    fn a_quad_reads_the_texels_one_by_one() {
        let srgb = sparse_image(37, 29);
        let linear = Image::from_linear(
            5,
            3,
            (0..15)
                .map(|i| Vec4::new(i as f32, -0.5, 1e-3 * i as f32, 0.25))
                .collect(),
        )
        .unwrap();
        for top in [&srgb, &linear] {
            for l in 0..top.levels() {
                let img = top.level(l);
                let (w, h) = (img.width(), img.height());
                for (xa, ya) in [(0, 0), (w - 1, h - 1), (w / 2, h / 3), (1 % w, h - 1)] {
                    // Wrapped neighbours too: `xb` and `yb` need not follow `xa` and `ya`.
                    let (xb, yb) = ((xa + 1) % w, (ya + 1) % h);
                    assert_eq!(
                        img.texel_quad(xa, xb, ya, yb),
                        [
                            img.texel(xa, ya),
                            img.texel(xb, ya),
                            img.texel(xa, yb),
                            img.texel(xb, yb)
                        ],
                        "level {l} ({xa},{ya})"
                    );
                }
            }
        }
    }

    #[test]
    fn a_black_block_holds_only_black_texels() {
        let srgb = sparse_image(37, 29);
        // The same texels stored linear (a lit channel 0.5, the rest 0 or -0).
        let linear = Image::from_linear(
            37,
            29,
            (0..37 * 29)
                .map(|i| {
                    let t = srgb.texel(i % 37, i / 37);
                    let c = |v: f32| if v > 0.0 { 0.5 } else { -0.0 };
                    Vec4::new(c(t.x), c(t.y), c(t.z), 1.0)
                })
                .collect(),
        )
        .unwrap();
        for top in [&srgb, &linear] {
            check_black_blocks(top);
        }
    }

    /// Every level's flags are those of the rule: a lit texel clears its own block and,
    /// on a block's first row or column, the block before it.
    fn black_flags_follow_the_rule(top: &Image) {
        for l in 0..top.levels() {
            let img = top.level(l);
            let bw = img.width().div_ceil(BLACK_BLOCK);
            let bh = img.height().div_ceil(BLACK_BLOCK);
            let mut expect = vec![true; (bw * bh) as usize];
            let reach = |c: u32| {
                let b = c / BLACK_BLOCK;
                [
                    b,
                    if c.is_multiple_of(BLACK_BLOCK) {
                        b.saturating_sub(1)
                    } else {
                        b
                    },
                ]
            };
            for y in 0..img.height() {
                for x in 0..img.width() {
                    if img.texel(x, y).truncate() != Vec3::ZERO {
                        for by in reach(y) {
                            for bx in reach(x) {
                                expect[(by * bw + bx) as usize] = false;
                            }
                        }
                    }
                }
            }
            assert_eq!(img.black, expect, "level {l}");
        }
    }

    #[test]
    fn black_flags_follow_the_rule_on_patchy_images() {
        let mut next = lcg(11);
        for (w, h) in [
            (1, 1),
            (9, 1),
            (1, 17),
            (8, 8),
            (17, 9),
            (64, 40),
            (37, 29),
            (200, 130),
        ] {
            let n = (w * h) as usize;
            // About one texel in 150 lit, in one channel: most blocks black, some only
            // through a lit texel on the first row or column of the block after them.
            let bytes: Vec<u8> = (0..n)
                .flat_map(|_| {
                    let r = next();
                    let mut px = [0, 0, 0, 255];
                    if r.is_multiple_of(150) {
                        px[(r / 150 % 3) as usize] = 1 + (r >> 4) as u8 % 255;
                    }
                    px
                })
                .collect();
            let srgb = Image::from_srgb8(w, h, &bytes).unwrap();
            let linear = Image::from_linear(
                w,
                h,
                (0..n)
                    .map(|i| Vec4::from_array(std::array::from_fn(|c| f32::from(bytes[4 * i + c]))))
                    .collect(),
            )
            .unwrap();
            black_flags_follow_the_rule(&srgb);
            black_flags_follow_the_rule(&linear);
        }
    }

    fn check_black_blocks(top: &Image) {
        let (mut black, mut reads) = (0, 0);
        for l in 0..top.levels() {
            let img = top.level(l);
            let lit = |x: u32, y: u32| img.texel(x, y).truncate() != Vec3::ZERO;
            for y in 0..img.height().saturating_sub(1) {
                for x in 0..img.width().saturating_sub(1) {
                    reads += 1;
                    if img.black_at(x, y) {
                        black += 1;
                        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            assert!(!lit(x + dx, y + dy), "level {l}: ({x},{y}) + ({dx},{dy})");
                        }
                    }
                }
            }
        }
        black_flags_follow_the_rule(top);
        // The flags are of use: most reads of the sparse image are answered by them.
        assert!(black * 2 > reads, "{black} of {reads} reads black");
        // A read from the block before a lit texel on a block's first column or row reaches
        // it; the blocks around it are black.
        let img = top.level(0);
        assert!(!img.black_at(15, 20) && !img.black_at(16, 20) && !img.black_at(17, 15));
        assert!(img.black_at(8, 8) && img.black_at(24, 8));
    }
}

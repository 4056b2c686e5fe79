//! Writing images: PNG for colour, PFM for depth (CONVENTIONS.md).

use std::io::Write;
use std::path::Path;

/// Why an image could not be written.
#[derive(Debug)]
pub enum OutputError {
    /// The file system refused.
    Io(std::io::Error),
    /// The encoder refused.
    Encode(String),
    /// The pixel buffer does not match the size.
    Size,
}

impl std::fmt::Display for OutputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OutputError::Io(e) => write!(f, "cannot write image: {e}"),
            OutputError::Encode(e) => write!(f, "cannot encode image: {e}"),
            OutputError::Size => write!(f, "pixel buffer does not match the image size"),
        }
    }
}
impl std::error::Error for OutputError {}

/// Writes RGBA8 rows (top first) as PNG.
///
/// # Errors
/// [`OutputError`] on a size mismatch or a write failure.
pub fn write_png(path: &Path, width: u32, height: u32, rgba8: &[u8]) -> Result<(), OutputError> {
    if rgba8.len() != width as usize * height as usize * 4 {
        return Err(OutputError::Size);
    }
    image::save_buffer(path, rgba8, width, height, image::ColorType::Rgba8).map_err(|e| match e {
        image::ImageError::IoError(io) => OutputError::Io(io),
        e => OutputError::Encode(e.to_string()),
    })
}

/// Encodes a depth image (rows from the top, as rendered) as PFM: header
/// `Pf\n<W> <H>\n-1.0\n`, then little-endian f32 rows from the bottom up.
pub fn encode_pfm(width: u32, height: u32, depth: &[f32]) -> Vec<u8> {
    let mut out = format!("Pf\n{width} {height}\n-1.0\n").into_bytes();
    for y in (0..height as usize).rev() {
        for x in 0..width as usize {
            out.extend_from_slice(&depth[y * width as usize + x].to_le_bytes());
        }
    }
    out
}

/// Writes [`encode_pfm`] to `path`.
///
/// # Errors
/// [`OutputError`] on a size mismatch or a write failure.
pub fn write_pfm(path: &Path, width: u32, height: u32, depth: &[f32]) -> Result<(), OutputError> {
    if depth.len() != width as usize * height as usize {
        return Err(OutputError::Size);
    }
    let mut f = std::fs::File::create(path).map_err(OutputError::Io)?;
    f.write_all(&encode_pfm(width, height, depth))
        .map_err(OutputError::Io)
}

/// Decodes a little-endian greyscale PFM (as [`encode_pfm`] and embree-bench write them)
/// back to rows from the top; `None` for anything else or a truncated file.
pub fn decode_pfm(bytes: &[u8]) -> Option<(u32, u32, Vec<f32>)> {
    let mut parts = Vec::new();
    let mut pos = 0;
    while parts.len() < 3 {
        let end = pos + bytes[pos..].iter().position(|&b| b == b'\n')?;
        parts.push(std::str::from_utf8(&bytes[pos..end]).ok()?.to_string());
        pos = end + 1;
    }
    // A negative scale means little-endian samples; big-endian files are not read.
    if parts[0] != "Pf" || !parts[2].trim().parse::<f32>().is_ok_and(|s| s < 0.0) {
        return None;
    }
    let mut wh = parts[1].split_whitespace();
    let w: u32 = wh.next()?.parse().ok()?;
    let h: u32 = wh.next()?.parse().ok()?;
    let data = &bytes[pos..];
    // Checked: the header's size comes from a file and may be anything.
    let pixels = (w as usize).checked_mul(h as usize)?;
    if data.len() != pixels.checked_mul(4)? {
        return None;
    }
    let mut out = vec![0.0; pixels];
    for (i, c) in data.chunks_exact(4).enumerate() {
        let (row_from_bottom, x) = (i / w as usize, i % w as usize);
        let y = h as usize - 1 - row_from_bottom;
        out[y * w as usize + x] = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    Some((w, h, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_round_trips_with_rows_from_the_bottom() {
        let depth = [1.0, 2.0, 3.0, f32::INFINITY, 5.0, 6.5];
        let bytes = encode_pfm(3, 2, &depth);
        assert!(bytes.starts_with(b"Pf\n3 2\n-1.0\n"));
        // The file's first row is the image's bottom row.
        let first = &bytes[b"Pf\n3 2\n-1.0\n".len()..][..4];
        assert_eq!(f32::from_le_bytes(first.try_into().unwrap()), f32::INFINITY);
        assert_eq!(decode_pfm(&bytes), Some((3, 2, depth.to_vec())));
    }

    #[test]
    fn bad_pfm_is_refused_without_panicking() {
        let good = encode_pfm(2, 2, &[1.0; 4]);
        assert_eq!(decode_pfm(&good[..good.len() - 1]), None, "truncated");
        assert_eq!(decode_pfm(b"PF\n1 1\n-1.0\n\0\0\0\0"), None, "colour PFM");
        assert_eq!(decode_pfm(b"Pf\n1 1\n1.0\n\0\0\0\0"), None, "big-endian");
        assert_eq!(
            decode_pfm(b"Pf\n4294967295 4294967295\n-1.0\n"),
            None,
            "huge header"
        );
        assert_eq!(decode_pfm(b"Pf\n1 x\n-1.0\n"), None, "bad size");
        assert_eq!(decode_pfm(b"Pf"), None, "no header end");
        assert_eq!(decode_pfm(b""), None, "empty");
    }
}

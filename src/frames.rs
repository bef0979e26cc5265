//! Camera frames from image files: RGB (PNG or JPEG) and depth as a 16-bit grayscale PNG of
//! millimetres (the ROS / RealSense convention, 0 = no reading). Decoding is bounded
//! ([`MAX_SIDE`], [`MAX_DECODE_BYTES`]) so a corrupt or hostile file is an error, not an
//! out-of-memory abort, and a depth file in other units (8-bit, RGB, float) is refused rather
//! than silently rescaled.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageReader, Limits};

use crate::error::{Error, Result};

/// The largest image side decoded (pixels).
pub const MAX_SIDE: u32 = 16_384;
/// The most memory one decode may allocate (bytes).
pub const MAX_DECODE_BYTES: u64 = 1 << 30;

fn decode(bytes: &[u8], what: &str) -> Result<DynamicImage> {
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    let mut reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::InvalidInput {
            what: "image",
            reason: format!("{what}: {e}"),
        })?;
    reader.limits(limits);
    Ok(reader.decode()?)
}

/// Decodes an RGB image (any colour type is converted to 8-bit RGB): `(H × W × 3 u8, W, H)`.
pub fn decode_rgb(bytes: &[u8]) -> Result<(Vec<u8>, u32, u32)> {
    let img = decode(bytes, "rgb")?.to_rgb8();
    let (w, h) = img.dimensions();
    Ok((img.into_raw(), w, h))
}

/// Decodes a depth PNG: 16-bit single channel, `scale` metres per unit (0.001 for millimetres);
/// 0 stays 0 (invalid). Returns `(H × W metres, W, H)`.
pub fn decode_depth(bytes: &[u8], scale: f32) -> Result<(Vec<f32>, u32, u32)> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::config(
            "depth scale",
            format!("must be finite and > 0 (m per unit), got {scale}"),
        ));
    }
    match decode(bytes, "depth")? {
        DynamicImage::ImageLuma16(img) => {
            let (w, h) = img.dimensions();
            let d = img.as_raw().iter().map(|&v| v as f32 * scale).collect();
            Ok((d, w, h))
        }
        other => Err(Error::InvalidInput {
            what: "depth image",
            reason: format!(
                "must be a 16-bit grayscale PNG ({scale} m per unit), got {:?}",
                other.color()
            ),
        }),
    }
}

fn read(path: &Path) -> Result<Vec<u8>> {
    crate::error::read_regular(path)
}

/// [`decode_rgb`] of a file.
pub fn load_rgb(path: impl AsRef<Path>) -> Result<(Vec<u8>, u32, u32)> {
    decode_rgb(&read(path.as_ref())?)
}

/// [`decode_depth`] of a file.
pub fn load_depth(path: impl AsRef<Path>, scale: f32) -> Result<(Vec<f32>, u32, u32)> {
    decode_depth(&read(path.as_ref())?, scale)
}

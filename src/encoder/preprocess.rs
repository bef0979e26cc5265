//! Image preprocessing: u8 RGB (any size) → resize to the encoder input → ImageNet normalisation,
//! producing `3 × H × W` f32 (channel-major, like PyTorch's `pixel_values`).
//!
//! Interpolation: **antialiased bilinear**, exactly PyTorch's `F.interpolate(mode="bilinear",
//! antialias=True, align_corners=False)` (PIL's triangle filter): when shrinking by `s > 1` the
//! triangle is widened to `s` source pixels, so a 640→224 resize averages instead of aliasing.
//! Weights are normalised per output pixel; the window is clamped to the image.

use crate::error::{Error, Result};
use crate::gpu::GpuStruct;

/// ImageNet mean (RGB).
pub const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet std (RGB).
pub const STD: [f32; 3] = [0.229, 0.224, 0.225];

crate::gpu_struct! {
    /// Source and destination sizes for `preprocess.wgsl`.
    pub struct PreprocessParams {
        pub src_w: u32,
        pub src_h: u32,
        pub dst_w: u32,
        pub dst_h: u32,
        pub scale_x: f32,
        pub scale_y: f32,
        pub support_x: f32,
        pub support_y: f32,
    }
}

impl PreprocessParams {
    /// Parameters for a resize from `src` to `dst` (width, height).
    pub fn new(src: (usize, usize), dst: (usize, usize)) -> Self {
        let sx = src.0 as f32 / dst.0 as f32;
        let sy = src.1 as f32 / dst.1 as f32;
        Self {
            src_w: src.0 as u32,
            src_h: src.1 as u32,
            dst_w: dst.0 as u32,
            dst_h: dst.1 as u32,
            scale_x: sx,
            scale_y: sy,
            support_x: sx.max(1.0),
            support_y: sy.max(1.0),
            ..Default::default()
        }
    }
}

/// Shader source.
pub const SHADER: crate::gpu::Shader = crate::gpu::Shader {
    name: "preprocess",
    source: include_str!("../../shaders/preprocess.wgsl"),
    prelude: &[PreprocessParams::WGSL],
    specialise: &[],
    f16: false,
};

/// Taps of output index `o` along one axis: first source index and normalised weights.
pub fn taps(o: usize, n_in: usize, scale: f32, support: f32) -> (usize, Vec<f32>) {
    let center = scale * (o as f32 + 0.5);
    let inv = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    let xmin = ((center - support + 0.5) as i64).max(0) as usize;
    let xmax = (((center + support + 0.5) as i64).min(n_in as i64) as usize).max(xmin);
    let mut w: Vec<f32> = (xmin..xmax)
        .map(|j| {
            let x = (j as f32 - center + 0.5) * inv;
            (1.0 - x.abs()).max(0.0)
        })
        .collect();
    let s: f32 = w.iter().sum();
    if s > 0.0 {
        w.iter_mut().for_each(|v| *v /= s);
    }
    (xmin, w)
}

/// Checks an RGB buffer's length against its size.
pub fn check_rgb(rgb: &[u8], width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 || rgb.len() != width * height * 3 {
        return Err(Error::Shape {
            what: "RGB image",
            expected: format!("{width}×{height}×3 = {} bytes", width * height * 3),
            got: format!("{} bytes", rgb.len()),
        });
    }
    Ok(())
}

/// CPU reference of `preprocess.wgsl`: `rgb` is `height × width × 3` u8; returns `3 × dh × dw`.
pub fn preprocess_cpu(
    rgb: &[u8],
    width: usize,
    height: usize,
    dw: usize,
    dh: usize,
) -> Result<Vec<f32>> {
    check_rgb(rgb, width, height)?;
    if dw == 0 || dh == 0 {
        return Err(Error::InvalidInput {
            what: "resize target",
            reason: "zero size".into(),
        });
    }
    let p = PreprocessParams::new((width, height), (dw, dh));
    let xt: Vec<_> = (0..dw)
        .map(|o| taps(o, width, p.scale_x, p.support_x))
        .collect();
    let yt: Vec<_> = (0..dh)
        .map(|o| taps(o, height, p.scale_y, p.support_y))
        .collect();
    // Separable: each source row filtered horizontally once (`tmp`, pixel-major), then the
    // columns vertically — the same sums in the same order as the 2-D window (row sums over kx,
    // then over ky), so the same bits, with each source row's horizontal pass done once instead
    // of once per output row that reads it.
    use rayon::prelude::*;
    let mut tmp = vec![0.0f32; height * dw * 3];
    tmp.par_chunks_mut(dw * 3)
        .enumerate()
        .for_each(|(y, trow)| {
            let src = &rgb[y * width * 3..(y + 1) * width * 3];
            for (t, (x0, wx)) in trow.chunks_exact_mut(3).zip(&xt) {
                let mut row = [0.0f32; 3];
                for (kx, &vx) in wx.iter().enumerate() {
                    let i = (x0 + kx) * 3;
                    for c in 0..3 {
                        row[c] += src[i + c] as f32 * vx;
                    }
                }
                t.copy_from_slice(&row);
            }
        });
    let mut rows = vec![0.0f32; dh * dw * 3];
    rows.par_chunks_mut(dw * 3)
        .zip(&yt)
        .for_each(|(orow, (y0, wy))| {
            for (ky, &vy) in wy.iter().enumerate() {
                let trow = &tmp[(y0 + ky) * dw * 3..(y0 + ky + 1) * dw * 3];
                for (a, &t) in orow.iter_mut().zip(trow) {
                    *a += t * vy;
                }
            }
        });
    let mut out = vec![0.0f32; 3 * dw * dh];
    for (i, px) in rows.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * dw * dh + i] = (px[c] / 255.0 - MEAN[c]) / STD[c];
        }
    }
    Ok(out)
}

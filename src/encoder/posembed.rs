//! Position-embedding interpolation: PyTorch's `F.interpolate(mode="bicubic",
//! align_corners=False, antialias=False)` (cubic convolution with A = −0.75, indices clamped at the
//! border), with the source coordinate `(dst + 0.5)·scale − 0.5` where `scale` is
//! `G/(n + 0.1)` for [`PosEmbedRecipe::Dinov2Offset`] and `G/n` for [`PosEmbedRecipe::ExactSize`].
//! Done once per input size on the CPU and shared by both backends.

use crate::encoder::PosEmbedRecipe;

fn cubic_weights(t: f32) -> [f32; 4] {
    const A: f32 = -0.75;
    let w1 = |x: f32| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0; // |x| ≤ 1
    let w2 = |x: f32| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A; // 1 < |x| < 2
    [w2(t + 1.0), w1(t), w1(1.0 - t), w2(2.0 - t)]
}

fn axis(n_out: usize, n_in: usize, recipe: PosEmbedRecipe) -> Vec<([usize; 4], [f32; 4])> {
    let scale = match recipe {
        PosEmbedRecipe::Dinov2Offset => n_in as f32 / (n_out as f32 + 0.1),
        PosEmbedRecipe::ExactSize => n_in as f32 / n_out as f32,
    };
    (0..n_out)
        .map(|o| {
            let src = (o as f32 + 0.5) * scale - 0.5;
            let i0 = src.floor();
            let w = cubic_weights(src - i0);
            let idx = [-1i64, 0, 1, 2].map(|d| (i0 as i64 + d).clamp(0, n_in as i64 - 1) as usize);
            (idx, w)
        })
        .collect()
}

/// Interpolated position embeddings for a `gh × gw` patch grid: `(1 + gh·gw) × dim`, the CLS
/// position first. `pos` is `(1 + g·g) × dim` for the pretrained `g × g` grid. When the grid is
/// already `g × g` the table is returned unchanged (both recipes skip the resize then).
pub fn interpolate(
    pos: &[f32],
    g: usize,
    dim: usize,
    gh: usize,
    gw: usize,
    recipe: PosEmbedRecipe,
) -> Vec<f32> {
    if gh == g && gw == g {
        return pos[..(1 + g * g) * dim].to_vec();
    }
    let mut out = vec![0.0f32; (1 + gh * gw) * dim];
    out[..dim].copy_from_slice(&pos[..dim]);
    let grid = &pos[dim..];
    let ys = axis(gh, g, recipe);
    let xs = axis(gw, g, recipe);
    // Separable like PyTorch's kernel: for each output, sum over 4×4 taps (x inner, then y).
    for (oy, (yi, yw)) in ys.iter().enumerate() {
        for (ox, (xi, xw)) in xs.iter().enumerate() {
            let o = &mut out[(1 + oy * gw + ox) * dim..(2 + oy * gw + ox) * dim];
            for c in 0..dim {
                let mut acc = 0.0f32;
                for (ky, &iy) in yi.iter().enumerate() {
                    let mut row = 0.0f32;
                    for (kx, &ix) in xi.iter().enumerate() {
                        row += grid[(iy * g + ix) * dim + c] * xw[kx];
                    }
                    acc += row * yw[ky];
                }
                o[c] = acc;
            }
        }
    }
    out
}

//! LayerNorm over the last dimension (two-pass mean/variance, biased variance, eps inside the root,
//! as PyTorch).

use crate::gpu::GpuStruct;

crate::gpu_struct! {
    /// Rows, width, eps and row offsets/strides (elements) for `layernorm.wgsl`.
    pub struct LayerNormParams {
        pub rows: u32,
        pub dim: u32,
        pub eps: f32,
        pub in_off: u32,
        pub in_stride: u32,
        pub out_off: u32,
        pub out_stride: u32,
    }
}

/// Shader source.
pub const SHADER: crate::gpu::Shader = crate::gpu::Shader {
    name: "layernorm",
    source: include_str!("../../shaders/layernorm.wgsl"),
    prelude: &[LayerNormParams::WGSL],
    specialise: &[],
    f16: false,
};

/// CPU LayerNorm of `rows` rows of `dim` values.
pub fn layernorm_cpu(x: &[f32], w: &[f32], b: &[f32], dim: usize, eps: f32, out: &mut [f32]) {
    // Rows in blocks of 16: per-row tasks cost more in scheduling than a 384-wide row takes.
    // (On the bf16 encoder's team when called inside it, else on rayon.)
    let rows = (x.len() / dim).min(out.len() / dim);
    crate::nn::team::par_chunks(&mut out[..rows * dim], dim * 16, |i, o| {
        let r = &x[i * dim * 16..];
        for (o, r) in o.chunks_mut(dim).zip(r.chunks(dim)) {
            layernorm_row(r, w, b, eps, o)
        }
    });
}

/// One row.
pub fn layernorm_row(r: &[f32], w: &[f32], b: &[f32], eps: f32, o: &mut [f32]) {
    let n = r.len() as f32;
    let mean = r.iter().sum::<f32>() / n;
    let var = r.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inv = 1.0 / (var + eps).sqrt();
    for (((o, &v), &w), &b) in o.iter_mut().zip(r).zip(w).zip(b) {
        *o = (v - mean) * inv * w + b;
    }
}

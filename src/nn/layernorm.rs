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

/// One row. The mean and variance sums run in 16 lanes (a scalar sum keeps its order, so it
/// stayed serial and latency-bound), compiled for AVX-512 or AVX2+FMA where the CPU has them
/// (runtime detection); the same result on every path.
pub fn layernorm_row(r: &[f32], w: &[f32], b: &[f32], eps: f32, o: &mut [f32]) {
    dispatch_wide!(layernorm_lanes(r: &[f32], w: &[f32], b: &[f32], eps: f32, o: &mut [f32]))
}

/// [`layernorm_row`]'s arithmetic (Rust does not contract `a·b + c` into an FMA, so every
/// compilation gives the same values).
#[inline(always)]
fn layernorm_lanes(r: &[f32], w: &[f32], b: &[f32], eps: f32, o: &mut [f32]) {
    #[inline(always)]
    fn lanes(v: &[f32], f: impl Fn(f32) -> f32) -> f32 {
        let mut acc = [0f32; 16];
        let chunks = v.chunks_exact(16);
        let tail: f32 = chunks.remainder().iter().map(|&x| f(x)).sum();
        for c in chunks {
            for (a, &x) in acc.iter_mut().zip(c) {
                *a += f(x);
            }
        }
        acc.iter().sum::<f32>() + tail
    }
    let n = r.len() as f32;
    let mean = lanes(r, |x| x) / n;
    let var = lanes(r, |x| (x - mean) * (x - mean)) / n;
    let inv = 1.0 / (var + eps).sqrt();
    for (((o, &v), &w), &b) in o.iter_mut().zip(r).zip(w).zip(b) {
        *o = (v - mean) * inv * w + b;
    }
}

#[cfg(test)]
mod tests {
    /// The lane sums against an f64 LayerNorm on odd widths (1e-5 relative).
    #[test]
    fn layernorm_row_matches_f64() {
        let mut seed = 0x9e37_79b9u32;
        let mut r = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 4.0 - 1.5
        };
        for n in [1usize, 7, 16, 33, 384, 1001] {
            let x: Vec<f32> = (0..n).map(|_| r()).collect();
            let (w, b): (Vec<f32>, Vec<f32>) = (0..n).map(|_| (r(), r())).unzip();
            let mut got = vec![f32::NAN; n];
            super::layernorm_row(&x, &w, &b, 1e-6, &mut got);
            let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
            let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n as f64;
            for i in 0..n {
                let want = (x[i] as f64 - mean) / (var + 1e-6).sqrt() * w[i] as f64 + b[i] as f64;
                assert!(
                    (got[i] as f64 - want).abs() <= 1e-5 * (1.0 + want.abs()),
                    "n {n}, {i}: {} vs {want}",
                    got[i]
                );
            }
        }
    }
}

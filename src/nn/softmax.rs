//! Row softmax (max-subtracted), one workgroup per row on the GPU.

use crate::gpu::GpuStruct;

crate::gpu_struct! {
    /// Rows, row length and row stride (elements) for `softmax.wgsl`.
    pub struct SoftmaxParams {
        pub rows: u32,
        pub len: u32,
        pub stride: u32,
    }
}

/// Shader source.
pub const SHADER: crate::gpu::Shader = crate::gpu::Shader {
    name: "softmax",
    source: include_str!("../../shaders/softmax.wgsl"),
    prelude: &[SoftmaxParams::WGSL],
    specialise: &[],
    f16: false,
};

/// In-place softmax of one row on the CPU (with [`super::fast_exp`]). The max and the sum run
/// in 16 lanes (a scalar sum keeps its order, so the loop stayed scalar: 15 % of the f32
/// encoder frame at 224×224), compiled for AVX-512 or AVX2+FMA where the CPU has them (runtime
/// detection).
pub fn softmax_row(r: &mut [f32]) {
    dispatch_wide!(softmax_lanes(r: &mut [f32]))
}

/// [`softmax_row`]'s arithmetic: per-lane max and sum over 16-value chunks, then the lanes
/// combined (the same result on every path: Rust does not contract `a·b + c` into an FMA).
#[inline(always)]
fn softmax_lanes(r: &mut [f32]) {
    const L: usize = 16;
    let mut mx = [f32::NEG_INFINITY; L];
    for c in r.chunks(L) {
        for (m, &v) in mx.iter_mut().zip(c) {
            *m = m.max(v);
        }
    }
    let m = mx.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = [0.0f32; L];
    for c in r.chunks_mut(L) {
        for (s, v) in sum.iter_mut().zip(c) {
            *v = super::fast_exp(*v - m);
            *s += *v;
        }
    }
    let inv = 1.0 / sum.iter().sum::<f32>();
    for v in r.iter_mut() {
        *v *= inv;
    }
}

#[cfg(test)]
mod tests {
    /// The lane-parallel softmax against an f64 softmax on odd lengths (sums to 1, each value
    /// within 1e-6 relative).
    #[test]
    fn softmax_row_matches_f64() {
        let mut seed = 0x2545_f491u32;
        for n in [1usize, 3, 15, 16, 17, 145, 257, 1000] {
            let x: Vec<f32> = (0..n)
                .map(|_| {
                    seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (seed >> 8) as f32 / (1u32 << 24) as f32 * 20.0 - 10.0
                })
                .collect();
            let m = x.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b as f64));
            let e: Vec<f64> = x.iter().map(|&v| (v as f64 - m).exp()).collect();
            let z: f64 = e.iter().sum();
            let mut got = x.clone();
            super::softmax_row(&mut got);
            for (g, w) in got.iter().zip(&e) {
                let w = w / z;
                assert!(
                    (*g as f64 - w).abs() <= 1e-6 * w + 1e-12,
                    "n {n}: {g} vs {w}"
                );
            }
        }
    }
}

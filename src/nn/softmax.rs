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

/// In-place softmax of one row on the CPU (with [`super::fast_exp`]).
pub fn softmax_row(r: &mut [f32]) {
    let m = r.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut s = 0.0;
    for v in r.iter_mut() {
        *v = super::fast_exp(*v - m);
        s += *v;
    }
    let inv = 1.0 / s;
    for v in r.iter_mut() {
        *v *= inv;
    }
}

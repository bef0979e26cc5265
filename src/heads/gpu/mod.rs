//! GPU versions of the heads, recorded on the kernel graph (the navigator's frame graph, or a
//! graph of their own for tests and benches). Checked against the CPU twins in [`crate::heads`].
//!
//! Navigation predictor layout trick: the recurrent state lives in one tensor
//! `zz = [f (w ch) | h (w ch) | out (3 ch)]` at the refinement resolution, so the refinement conv
//! reads `[f, h, prev]` as its first `2w + 1` channels without any concatenation, and the 1×1 head
//! conv writes `[prev, heading]` straight into place; `ref_b` adds into `h` (residual epilogue).
//!
//! One file per head: `navpred.rs`, `generator.rs` (with the DDPM sampler), `egress.rs`; the glue
//! kernels of `heads.wgsl` are declared here.

mod egress;
mod generator;
mod navpred;

pub use egress::{EgressGpu, EgressIo};
pub use generator::{GeneratorGpu, GeneratorIo, SamplerUniforms, SidePosteriors};
pub use navpred::{NavPredIo, NavPredictorGpu};

crate::gpu_struct! {
    /// Sizes for `heads.wgsl` (tokens, channels).
    pub struct HeadsGlueParams {
        pub n: u32,
        pub w: u32,
    }
}

/// `heads.wgsl`.
pub const SHADER: crate::gpu::Shader = crate::gpu::Shader {
    name: "heads",
    source: include_str!("../../../shaders/heads.wgsl"),
    prelude: &[
        <HeadsGlueParams as crate::gpu::GpuStruct>::WGSL,
        crate::gpu::GELU_WGSL,
    ],
    specialise: &[],
    f16: false,
};

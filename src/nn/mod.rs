//! Tensor ops shared by the learned stages (encoder now, heads later): each op a module with its
//! CPU reference and its WGSL kernel (`shaders/<op>.wgsl`).

pub mod layernorm;
pub mod matmul;
pub mod softmax;

/// Exact GELU, `x·Φ(x) = x/2·(1 + erf(x/√2))` (what DINOv2 uses), on the CPU.
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + libm::erff(x * std::f32::consts::FRAC_1_SQRT_2))
}

//! The frozen image encoder Φ: Depth Anything V2 "vits" = DINOv2 ViT-S/14 (see `shared/ENCODER.md`).
//!
//! - [`weights`]: loads the public checkpoint layouts (Hugging Face `backbone.*`, bare
//!   `Dinov2Model`, original `pretrained.*` with fused qkv) in f32/f16/bf16, every tensor checked;
//!   writes stand-in weights in the same layouts.
//! - [`preprocess`]: u8 RGB of any size → antialiased bilinear resize → ImageNet normalisation.
//! - [`posembed`]: bicubic position-embedding interpolation, computed once per input size.
//! - [`cpu`]: the CPU reference, also a practical backend (gemm + rayon).
//! - [`gpu`]: the WGSL encoder over the buffer pool.

pub mod cpu;
pub mod gpu;
pub mod posembed;
pub mod preprocess;
pub mod weights;

use crate::error::{Error, Result};

/// How the pretrained position grid is resized to the input's patch grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PosEmbedRecipe {
    /// DINOv2 / Depth Anything V2: bicubic with `scale_factor = (H/14 + 0.1)/G`, the default.
    #[default]
    Dinov2Offset,
    /// Newer transformers: bicubic with `size = (H/14, W/14)`, no offset (slightly different values).
    ExactSize,
}

/// Storage precision of the encoder's matmul weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// Everything f32.
    #[default]
    F32,
    /// GPU backend: matmul weights in f16 (half the memory and weight bandwidth), activations and
    /// accumulation in f32. Needs `SHADER_F16` (lavapipe has it).
    F16Weights,
    /// CPU backend: the linear layers' weights in bf16 on the CPU's matrix units (AMX tiles or
    /// AVX-512 BF16, [`crate::nn::bf16`]), activations rounded to bf16 per product, f32
    /// accumulation and f32 between ops. Where the CPU has no such unit the f32 GEMM runs ([`cpu_tier`] says which).
    Bf16Weights,
}

/// The one place that decides what a CPU encoder of `precision` runs on: the bf16 tier for
/// [`Precision::Bf16Weights`] where the CPU has one, else f32. `F16Weights` is a GPU option.
pub fn cpu_tier(precision: Precision) -> Result<crate::nn::bf16::CpuTier> {
    use crate::nn::bf16::{CpuTier, tier};
    match precision {
        Precision::F32 => Ok(CpuTier::F32),
        Precision::Bf16Weights => Ok(tier()),
        Precision::F16Weights => Err(Error::config(
            "encoder precision",
            "F16Weights is a GPU-backend option; the CPU backend offers Bf16Weights",
        )),
    }
}

/// Architecture of the encoder.
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderConfig {
    /// Token width (384 for ViT-S).
    pub dim: usize,
    /// Number of blocks.
    pub depth: usize,
    /// Attention heads.
    pub heads: usize,
    /// MLP hidden width (4·dim).
    pub mlp_hidden: usize,
    /// Patch side in pixels.
    pub patch: usize,
    /// Side of the pretrained position grid (37 for the 518-pixel training size).
    pub pos_grid: usize,
    /// LayerNorm epsilon.
    pub eps: f32,
    /// Blocks (0-based) whose outputs are also returned, final norm applied (DPT taps).
    pub taps: Vec<usize>,
    /// Position-embedding interpolation recipe.
    pub pos_recipe: PosEmbedRecipe,
}

impl EncoderConfig {
    /// DINOv2 ViT-S/14 as in Depth Anything V2 Small.
    pub fn vits() -> Self {
        Self {
            dim: 384,
            depth: 12,
            heads: 6,
            mlp_hidden: 1536,
            patch: 14,
            pos_grid: 37,
            eps: 1e-6,
            taps: vec![2, 5, 8, 11],
            pos_recipe: PosEmbedRecipe::Dinov2Offset,
        }
    }

    /// Width of one attention head.
    pub fn head_dim(&self) -> usize {
        self.dim / self.heads.max(1)
    }

    /// Checks the shape parameters.
    pub fn validate(&self) -> Result<()> {
        if self.dim == 0 || self.heads == 0 || !self.dim.is_multiple_of(self.heads) {
            return Err(Error::config(
                "encoder.heads",
                "dim must be a positive multiple of heads",
            ));
        }
        if self.depth == 0 || self.mlp_hidden == 0 || self.patch == 0 || self.pos_grid == 0 {
            return Err(Error::config(
                "encoder",
                "depth, mlp_hidden, patch, pos_grid must be > 0",
            ));
        }
        if let Some(t) = self.taps.iter().find(|&&t| t >= self.depth) {
            return Err(Error::config(
                "encoder.taps",
                format!("tap {t} ≥ depth {}", self.depth),
            ));
        }
        Ok(())
    }

    /// Number of parameters.
    pub fn parameter_count(&self) -> usize {
        let (d, h, p) = (self.dim, self.mlp_hidden, self.patch);
        let block = 4 * d + (3 * d * d + 3 * d) + (d * d + d) + 2 * d + (h * d + h) + (d * h + d);
        d + (1 + self.pos_grid * self.pos_grid) * d
            + d * 3 * p * p
            + d
            + self.depth * block
            + 2 * d
            + d
    }
}

/// The most patch tokens an encoder input may have: a 128×128 patch grid (1792×1792 pixels at
/// patch 14, 12× the 518×518 the encoder was trained at). The limit comes from memory and time:
/// at the cap the CPU backend holds ≈ 0.3 GB of ViT-S activations (attention runs by blocks of
/// query rows) and takes about a minute per frame on two cores; the GPU backend's score buffer
/// (`heads × tokens²` floats, 6 GiB) exceeds most adapters' buffer limit well before it, which it
/// reports as [`Error::Limit`]. Attention is quadratic in the tokens, so beyond this an input is
/// a mistake (an unscaled camera image), not a workload.
pub const MAX_TOKENS: usize = 16_384;

/// Encoder input size in pixels (multiples of the patch size).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct InputSize {
    /// Height (pixels).
    pub height: usize,
    /// Width (pixels).
    pub width: usize,
}

impl InputSize {
    /// Keeps the aspect ratio: long side `long_side`, each side rounded to the nearest multiple of
    /// `patch` (at least one patch). 640×360 → 224×126 (a 16×9 grid).
    pub fn for_image(width: usize, height: usize, long_side: usize, patch: usize) -> Result<Self> {
        if width == 0 || height == 0 || patch == 0 || long_side < patch {
            return Err(Error::InvalidInput {
                what: "image size",
                reason: format!("{width}×{height} with long side {long_side}, patch {patch}"),
            });
        }
        let round = |v: f64| (((v / patch as f64).round() as usize).max(1)) * patch;
        let s = long_side as f64 / width.max(height) as f64;
        Ok(Self {
            height: round(height as f64 * s),
            width: round(width as f64 * s),
        })
    }

    /// Patch grid (rows, cols).
    pub fn grid(&self, patch: usize) -> (usize, usize) {
        (self.height / patch, self.width / patch)
    }

    /// Checks the size is a positive multiple of `patch`.
    pub fn validate(&self, patch: usize) -> Result<()> {
        if self.height == 0
            || self.width == 0
            || !self.height.is_multiple_of(patch)
            || !self.width.is_multiple_of(patch)
        {
            return Err(Error::InvalidInput {
                what: "encoder input size",
                reason: format!(
                    "{}×{} is not a positive multiple of {patch}",
                    self.width, self.height
                ),
            });
        }
        if self.height > 8192 || self.width > 8192 {
            return Err(Error::InvalidInput {
                what: "encoder input size",
                reason: "larger than 8192 pixels".into(),
            });
        }
        let (gh, gw) = self.grid(patch);
        if gh * gw > MAX_TOKENS {
            return Err(Error::InvalidInput {
                what: "encoder input size",
                reason: format!(
                    "{}×{} is a {gh}×{gw} patch grid, {} tokens: more than the {MAX_TOKENS} an \
                     encoder input may have (1792×1792 pixels at patch 14)",
                    self.width,
                    self.height,
                    gh * gw
                ),
            });
        }
        Ok(())
    }
}

/// Encoder output: final-norm patch tokens (CLS dropped), row-major over the patch grid.
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderOutput {
    /// Patch grid (rows, cols).
    pub grid: (usize, usize),
    /// `grid.0·grid.1 × dim` tokens.
    pub tokens: Vec<f32>,
    /// One `grid.0·grid.1 × dim` array per configured tap.
    pub taps: Vec<Vec<f32>>,
}

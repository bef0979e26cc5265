//! CPU encoder: the reference for the WGSL kernels and a usable backend (dataset generation,
//! evaluation on machines without a GPU). Matmuls run on the `gemm` crate (f32) or the bf16
//! matrix units (`nn::bf16`); every parallel region of a frame goes to one spinning team of
//! threads (`nn::team`).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::encoder::preprocess::preprocess_cpu;
use crate::encoder::weights::{BlockWeights, EncoderWeights};
use crate::encoder::{EncoderOutput, InputSize, posembed};
use crate::encoder::{Precision, cpu_tier};
use crate::error::{Error, Result};
use crate::nn::bf16::{
    Bf16Rows, CpuTier, Epilogue, HeadPacks, PackedBf16, Sink, attention_bf16_packed,
    attention_bf16_rows, layernorm_bf16, linear_bf16, linear_bf16_rows,
};
use crate::nn::layernorm::layernorm_cpu;
use crate::nn::matmul::{gemm_strided, linear_cpu, transpose};
use crate::nn::{gelu_slice, softmax::softmax_row};

/// Interpolated position tables by patch grid.
type PosCache = HashMap<(usize, usize), Arc<Vec<f32>>>;

/// The CPU encoder. Linear weights are kept transposed (`in × out`, what gemm runs fastest on),
/// or packed in bf16 for the matrix units ([`Precision::Bf16Weights`]); interpolated position
/// embeddings are cached per patch grid.
pub struct CpuEncoder {
    w: Arc<EncoderWeights>,
    lin: Linears,
    pos: Mutex<PosCache>,
    scratch: Mutex<Box<Scratch>>,
}

/// A frame's activations, kept between frames: allocated afresh (several MB), they were page
/// faults and zeroing every frame. Every buffer is written in full before it is read.
#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    xn: Vec<f32>,
    qkv: Vec<f32>,
    attn: Vec<f32>,
    proj: Vec<f32>,
    hbuf: Vec<f32>,
    xa: Bf16Rows,
    ha: Bf16Rows,
    heads: HeadPacks,
}

/// A linear layer's weight in the form its product runs on.
enum Lin {
    /// `in × out` f32 for the f32 GEMM.
    F32(Vec<f32>),
    /// bf16, packed for the bf16 units (AMX tiles or AVX-512 BF16).
    Bf16(PackedBf16),
}

impl Lin {
    fn new(w: &[f32], out: usize, inp: usize, tier: CpuTier) -> Self {
        let wt = transpose(w, out, inp);
        match tier {
            CpuTier::AmxBf16 | CpuTier::Avx512Bf16 => Lin::Bf16(PackedBf16::new(&wt, inp, out)),
            CpuTier::F32 => Lin::F32(wt),
        }
    }

    /// `y[m × out] = x[m × in] · W + b`.
    fn run(&self, x: &[f32], b: &[f32], m: usize, n: usize, k: usize, y: &mut [f32]) {
        match self {
            Lin::F32(wt) => linear_cpu(x, wt, Some(b), m, n, k, y),
            Lin::Bf16(p) => linear_bf16(x, p, Some(b), m, y),
        }
    }
}

/// Every linear layer: per block (qkv, proj, fc1, fc2), and the patch embedding.
struct Linears {
    blocks: Vec<[Lin; 4]>,
    patch: Lin,
    tier: CpuTier,
}

/// `3·P·P` values of patch `(py, px)` in PyTorch conv-weight order `(c, ky, kx)`.
pub fn patchify(pixels: &[f32], size: InputSize, patch: usize) -> Vec<f32> {
    let (gh, gw) = size.grid(patch);
    let (h, w) = (size.height, size.width);
    let k = 3 * patch * patch;
    let mut out = vec![0.0f32; gh * gw * k];
    crate::nn::team::par_chunks(&mut out, k, |i, o| {
        let (py, px) = (i / gw, i % gw);
        for c in 0..3 {
            for ky in 0..patch {
                let src = c * h * w + (py * patch + ky) * w + px * patch;
                let dst = (c * patch + ky) * patch;
                o[dst..dst + patch].copy_from_slice(&pixels[src..src + patch]);
            }
        }
    });
    out
}

impl CpuEncoder {
    /// An f32 encoder over loaded weights; refuses weights that fail [`EncoderWeights::validate`].
    pub fn new(w: Arc<EncoderWeights>) -> Result<Self> {
        Self::with_precision(w, Precision::F32)
    }

    /// An encoder whose linear layers run at `precision` ([`Precision::Bf16Weights`]: on the
    /// CPU's bf16 matrix units where it has them, see [`crate::encoder::cpu_tier`]); weights are
    /// converted once here.
    pub fn with_precision(w: Arc<EncoderWeights>, precision: Precision) -> Result<Self> {
        w.validate()?;
        let tier = cpu_tier(precision)?;
        let c = &w.config;
        let (d, h) = (c.dim, c.mlp_hidden);
        let blocks = w
            .blocks
            .iter()
            .map(|b| {
                [
                    Lin::new(&b.qkv_w, 3 * d, d, tier),
                    Lin::new(&b.proj_w, d, d, tier),
                    Lin::new(&b.fc1_w, h, d, tier),
                    Lin::new(&b.fc2_w, d, h, tier),
                ]
            })
            .collect();
        let patch = Lin::new(&w.patch_w, d, 3 * c.patch * c.patch, tier);
        Ok(Self {
            w,
            lin: Linears {
                blocks,
                patch,
                tier,
            },
            pos: Mutex::new(HashMap::new()),
            scratch: Mutex::new(Box::default()),
        })
    }

    /// What the linear layers run on ("cpu f32", "cpu amx-bf16", "cpu avx512-bf16").
    pub fn backend(&self) -> String {
        format!("cpu {}", self.lin.tier.name())
    }

    /// The tier of the linear layers.
    pub fn tier(&self) -> CpuTier {
        self.lin.tier
    }

    /// The weights.
    pub fn weights(&self) -> &EncoderWeights {
        &self.w
    }

    /// Position embeddings for a grid (computed once).
    pub fn pos_embed(&self, gh: usize, gw: usize) -> Arc<Vec<f32>> {
        let c = &self.w.config;
        let mut m = self.pos.lock().unwrap_or_else(|p| p.into_inner());
        m.entry((gh, gw))
            .or_insert_with(|| {
                Arc::new(posembed::interpolate(
                    &self.w.pos,
                    c.pos_grid,
                    c.dim,
                    gh,
                    gw,
                    c.pos_recipe,
                ))
            })
            .clone()
    }

    /// Preprocesses `rgb` (`height × width × 3` u8) to `size` and encodes it.
    ///
    /// ```
    /// use std::sync::Arc;
    /// use tinynav::encoder::cpu::CpuEncoder;
    /// use tinynav::encoder::weights::EncoderWeights;
    /// use tinynav::encoder::{EncoderConfig, InputSize};
    ///
    /// // The seeded stand-in ViT-S/14 (the public checkpoint loads the same way from a file).
    /// let w = EncoderWeights::standin(&EncoderConfig::vits(), 0)?;
    /// let enc = CpuEncoder::new(Arc::new(w))?;
    /// let size = InputSize { height: 70, width: 98 }; // 5 × 7 patches of 14
    /// let out = enc.encode_rgb(&vec![128u8; 160 * 120 * 3], 160, 120, size)?;
    /// assert_eq!(out.grid, (5, 7));
    /// assert_eq!(out.tokens.len(), 5 * 7 * 384);
    /// assert!(enc.encode_rgb(&[0u8; 10], 160, 120, size).is_err()); // a typed error, no panic
    /// # Ok::<(), tinynav::Error>(())
    /// ```
    pub fn encode_rgb(
        &self,
        rgb: &[u8],
        width: usize,
        height: usize,
        size: InputSize,
    ) -> Result<EncoderOutput> {
        size.validate(self.w.config.patch)?;
        let px = preprocess_cpu(rgb, width, height, size.width, size.height)?;
        self.encode_pixels(&px, size)
    }

    /// Encodes preprocessed pixels (`3 × H × W`, normalised).
    pub fn encode_pixels(&self, pixels: &[f32], size: InputSize) -> Result<EncoderOutput> {
        // Every op hands out its parallel regions through one spinning team (nn::team).
        crate::nn::team::with_team(|| self.encode_body(pixels, size))
    }

    fn encode_body(&self, pixels: &[f32], size: InputSize) -> Result<EncoderOutput> {
        let c = &self.w.config;
        size.validate(c.patch)?;
        if pixels.len() != 3 * size.height * size.width {
            return Err(Error::Shape {
                what: "encoder pixels",
                expected: format!("3×{}×{}", size.height, size.width),
                got: format!("{} values", pixels.len()),
            });
        }
        let (gh, gw) = size.grid(c.patch);
        let bf16 = self.lin.tier.has_bf16();
        let (d, hid, hd, nh) = (c.dim, c.mlp_hidden, c.head_dim(), c.heads);
        let dims = BlockDims {
            t: gh * gw + 1,
            d,
            hid,
            nh,
            hd,
            eps: c.eps,
            scale: 1.0 / (hd as f32).sqrt(),
            // The bf16 qkv product writes each head's attention operands itself where the
            // widths allow (ViT-S: 6 heads of 64), else the attention packs them from an f32 qkv.
            packed: bf16 && d == nh * hd && HeadPacks::fits(nh, hd),
        };
        // This encoder's scratch, or a fresh one while another frame holds it.
        let (mut guard, mut own);
        let sc: &mut Scratch = match self.scratch.try_lock() {
            Ok(g) => {
                guard = g;
                &mut guard
            }
            Err(_) => {
                own = Scratch::default();
                &mut own
            }
        };
        sc.size(&dims, bf16);
        self.embed(pixels, size, &mut sc.x);
        let w = &self.w;
        let mut taps = Vec::new();
        for (bi, (b, lins)) in w.blocks.iter().zip(&self.lin.blocks).enumerate() {
            match lins {
                [
                    Lin::Bf16(qkv),
                    Lin::Bf16(proj),
                    Lin::Bf16(fc1),
                    Lin::Bf16(fc2),
                ] => block_bf16(b, [qkv, proj, fc1, fc2], sc, &dims),
                [Lin::F32(qkv), Lin::F32(proj), Lin::F32(fc1), Lin::F32(fc2)] => {
                    block_f32(b, [qkv, proj, fc1, fc2].map(Vec::as_slice), sc, &dims)
                }
                _ => unreachable!("Linears::new packs every layer for the same tier"),
            }
            if c.taps.contains(&bi) {
                layernorm_cpu(&sc.x, &w.norm_w, &w.norm_b, d, c.eps, &mut sc.xn);
                taps.push(sc.xn[d..].to_vec());
            }
        }
        layernorm_cpu(&sc.x, &w.norm_w, &w.norm_b, d, c.eps, &mut sc.xn);
        Ok(EncoderOutput {
            grid: (gh, gw),
            tokens: sc.xn[d..].to_vec(),
            taps,
        })
    }

    /// The tokens before the first block: `x[0] = cls + pos[0]`, `x[1+p] = patch_p · Wpᵀ + b +
    /// pos[1+p]`.
    fn embed(&self, pixels: &[f32], size: InputSize, x: &mut [f32]) {
        let c = &self.w.config;
        let (d, (gh, gw)) = (c.dim, size.grid(c.patch));
        let patches = patchify(pixels, size, c.patch);
        let np = gh * gw;
        let pos = self.pos_embed(gh, gw);
        self.lin.patch.run(
            &patches,
            &self.w.patch_b,
            np,
            d,
            3 * c.patch * c.patch,
            &mut x[d..],
        );
        x[..d].copy_from_slice(&self.w.cls[..d]);
        for (v, p) in x.iter_mut().zip(pos.iter()) {
            *v += p;
        }
    }
}

/// The sizes one encoder block runs at.
struct BlockDims {
    /// Tokens (patches + the class token).
    t: usize,
    d: usize,
    hid: usize,
    nh: usize,
    hd: usize,
    eps: f32,
    /// Attention's `1/√hd`.
    scale: f32,
    /// The qkv product writes the attention's per-head packs itself (bf16 tier).
    packed: bool,
}

impl Scratch {
    /// Sizes the buffers this frame's tier writes (the others keep what they hold).
    fn size(&mut self, dims: &BlockDims, bf16: bool) {
        let (t, d) = (dims.t, dims.d);
        let sized = |v: &mut Vec<f32>, n: usize| v.resize(n, 0.0);
        sized(&mut self.x, t * d);
        sized(&mut self.xn, t * d);
        if !dims.packed {
            sized(&mut self.qkv, t * 3 * d);
        }
        if !bf16 {
            sized(&mut self.attn, t * d);
            sized(&mut self.proj, t * d);
            sized(&mut self.hbuf, t * dims.hid);
        }
        if dims.packed {
            self.heads.reset(t, dims.nh, dims.hd);
        }
    }
}

/// One block on the bf16 tier: the products' A operands are written in bf16 by their producers
/// (LayerNorm, attention, the GELU of the first MLP layer), so no product converts or allocates.
fn block_bf16(
    b: &BlockWeights,
    [qkv_p, proj_p, fc1_p, fc2_p]: [&PackedBf16; 4],
    sc: &mut Scratch,
    k: &BlockDims,
) {
    let Scratch {
        x,
        qkv,
        xa,
        ha,
        heads,
        ..
    } = sc;
    let (t, d) = (k.t, k.d);
    layernorm_bf16(x, &b.norm1_w, &b.norm1_b, d, k.eps, xa);
    if k.packed {
        linear_bf16_rows(xa, qkv_p, Some(&b.qkv_b), Sink::Heads(heads));
        attention_bf16_packed(heads, ha, k.scale);
    } else {
        let qkv_out = Sink::F32(qkv, Epilogue::Store);
        linear_bf16_rows(xa, qkv_p, Some(&b.qkv_b), qkv_out);
        attention_bf16_rows(qkv, ha, t, d, k.nh, k.hd, k.scale);
    }
    linear_bf16_rows(
        ha,
        proj_p,
        Some(&b.proj_b),
        Sink::F32(x, Epilogue::Residual(&b.ls1)),
    );
    layernorm_bf16(x, &b.norm2_w, &b.norm2_b, d, k.eps, xa);
    linear_bf16_rows(xa, fc1_p, Some(&b.fc1_b), Sink::GeluBf16(ha));
    linear_bf16_rows(
        ha,
        fc2_p,
        Some(&b.fc2_b),
        Sink::F32(x, Epilogue::Residual(&b.ls2)),
    );
}

/// One block in f32 on the GEMM crate (the reference the GPU kernels are checked against).
fn block_f32(
    b: &BlockWeights,
    [qkv_w, proj_w, fc1_w, fc2_w]: [&[f32]; 4],
    sc: &mut Scratch,
    k: &BlockDims,
) {
    let Scratch {
        x,
        xn,
        qkv,
        attn,
        proj,
        hbuf,
        ..
    } = sc;
    let (t, d, hid) = (k.t, k.d, k.hid);
    layernorm_cpu(x, &b.norm1_w, &b.norm1_b, d, k.eps, xn);
    linear_cpu(xn, qkv_w, Some(&b.qkv_b), t, 3 * d, d, qkv);
    attention(qkv, attn, t, d, k.nh, k.hd, k.scale);
    linear_cpu(attn, proj_w, Some(&b.proj_b), t, d, d, proj);
    residual(x, proj, &b.ls1, d);
    layernorm_cpu(x, &b.norm2_w, &b.norm2_b, d, k.eps, xn);
    linear_cpu(xn, fc1_w, Some(&b.fc1_b), t, hid, d, hbuf);
    crate::nn::team::par_chunks(hbuf, 8192, |_, c| gelu_slice(c));
    linear_cpu(hbuf, fc2_w, Some(&b.fc2_b), t, d, hid, proj);
    residual(x, proj, &b.ls2, d);
}

/// `x += γ ⊙ y` row-wise.
fn residual(x: &mut [f32], y: &[f32], gamma: &[f32], d: usize) {
    // 16 rows a task: a 384-wide row is too little work to hand out alone.
    crate::nn::team::par_chunks(x, 16 * d, |i, xs| {
        for (xr, yr) in xs.chunks_mut(d).zip(y[i * 16 * d..].chunks(d)) {
            for ((a, &b), &g) in xr.iter_mut().zip(yr).zip(gamma) {
                *a += g * b;
            }
        }
    });
}

/// Query rows per attention task: the scores of one task are `ATTN_ROWS × t`, so memory grows
/// linearly with the token count instead of quadratically (at the 16 384-token cap a task holds
/// 16 MiB of scores, not the 1 GiB per head that a whole score matrix would take).
const ATTN_ROWS: usize = 64;

/// Multi-head attention over `qkv` (`t × 3d`: q, k, v per head side by side) into `attn`
/// (`t × d`): per (row block, head), `softmax(scale · q kᵀ) v`, written straight into the
/// block's rows and the head's columns.
fn attention(qkv: &[f32], attn: &mut [f32], t: usize, d: usize, nh: usize, hd: usize, scale: f32) {
    let ld = (3 * d) as isize;
    let blocks = t.div_ceil(ATTN_ROWS);
    struct Out(*mut f32);
    // SAFETY: each task writes its own (row block, head columns) part of `attn`.
    unsafe impl Sync for Out {}
    let o = Out(attn.as_mut_ptr());
    assert!(qkv.len() >= t * 3 * d && attn.len() >= t * d);
    crate::nn::team::par_tasks(blocks * nh, |task| {
        let o = &o;
        let (blk, h) = (task / nh, task % nh);
        let r0 = blk * ATTN_ROWS;
        let rows = ATTN_ROWS.min(t - r0);
        let mut s = vec![0.0f32; rows * t];
        let q = qkv[r0 * 3 * d + h * hd..].as_ptr();
        let k = qkv[d + h * hd..].as_ptr();
        let v = qkv[2 * d + h * hd..].as_ptr();
        // SAFETY: q reads rows r0..r0+rows and k, v rows 0..t of qkv (t rows of 3d, head
        // columns h·hd..(h+1)·hd of each third); s is rows × t; the output is rows r0.. of
        // `attn` (t × d, asserted above) in the head's columns, which no other task writes.
        unsafe {
            gemm_strided(
                rows,
                t,
                hd,
                s.as_mut_ptr(),
                t as isize,
                1,
                false,
                q,
                ld,
                1,
                k,
                1,
                ld,
                scale,
                false,
            );
        }
        s.chunks_exact_mut(t).for_each(softmax_row);
        // SAFETY: as above.
        unsafe {
            gemm_strided(
                rows,
                hd,
                t,
                o.0.add(r0 * d + h * hd),
                d as isize,
                1,
                false,
                s.as_ptr(),
                t as isize,
                1,
                v,
                ld,
                1,
                1.0,
                false,
            );
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Blocked attention = the textbook formula, on a token count that spans several row blocks
    /// and ends in a partial one.
    #[test]
    fn blocked_attention_matches_naive() {
        let (t, nh, hd) = (ATTN_ROWS * 2 + 19, 3, 8);
        let d = nh * hd;
        let mut seed = 0x1234_5678u32;
        let qkv: Vec<f32> = (0..t * 3 * d)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (seed >> 8) as f32 / (1u32 << 24) as f32 * 4.0 - 2.0
            })
            .collect();
        let scale = 1.0 / (hd as f32).sqrt();
        let mut got = vec![f32::NAN; t * d];
        attention(&qkv, &mut got, t, d, nh, hd, scale);
        let mut worst = 0.0f64;
        for h in 0..nh {
            for i in 0..t {
                let s: Vec<f64> = (0..t)
                    .map(|j| {
                        (0..hd)
                            .map(|c| {
                                qkv[i * 3 * d + h * hd + c] as f64
                                    * qkv[j * 3 * d + d + h * hd + c] as f64
                            })
                            .sum::<f64>()
                            * scale as f64
                    })
                    .collect();
                let m = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = s.iter().map(|v| (v - m).exp()).collect();
                let z: f64 = e.iter().sum();
                for c in 0..hd {
                    let want: f64 = (0..t)
                        .map(|j| e[j] / z * qkv[j * 3 * d + 2 * d + h * hd + c] as f64)
                        .sum();
                    worst = worst.max((got[i * d + h * hd + c] as f64 - want).abs());
                }
            }
        }
        assert!(worst < 1e-4, "max abs error {worst}");
    }
}

//! GPU encoder: the whole ViT as one list of dispatches over the buffer pool, recorded in one
//! submission per frame (preprocess → patchify → patch matmul → embed → 12 × [LN, qkv, Kᵀ, scores,
//! softmax, P·V, proj + LayerScale residual, LN, fc1 + GELU, fc2 + LayerScale residual] → final LN).
//!
//! Construction builds the op list once for a fixed input size: weights (Linear weights transposed
//! to `in × out` so the matmul reads them along its output columns) and the interpolated position
//! embeddings are persistent pool tensors; every op gets its own uniform slot and bind group.
//! Per frame: one upload (RGB bytes or pixels), one submission, one read-back.

use std::sync::Arc;

use crate::encoder::preprocess::{PreprocessParams, SHADER as PRE_SHADER, check_rgb};
use crate::encoder::weights::EncoderWeights;
use crate::encoder::{EncoderConfig, EncoderOutput, InputSize, Precision, posembed};
use crate::error::{Error, Result};
use crate::gpu::{
    Dispatch, GpuContext, GpuStruct, GpuTimer, GpuTimerDecl, Pool, PoolBuilder, Shader, TensorId,
    UniformId, groups, pool::FOREVER, submit_and_read,
};
use crate::nn::layernorm::{LayerNormParams, SHADER as LN_SHADER};
use crate::nn::matmul::{Epilogue, MatmulOperands, MatmulParams, transpose};
use crate::nn::softmax::{SHADER as SM_SHADER, SoftmaxParams};

crate::gpu_struct! {
    /// Sizes for the glue kernels in `encoder.wgsl`.
    pub struct EncoderParams {
        pub patch_size: u32,
        pub height: u32,
        pub width: u32,
        pub grid_w: u32,
        pub n_patches: u32,
        pub tokens: u32,
        pub dim: u32,
    }
}

/// `encoder.wgsl`.
pub const SHADER: Shader = Shader {
    name: "encoder",
    source: include_str!("../../shaders/encoder.wgsl"),
    prelude: &[EncoderParams::WGSL],
    specialise: &[],
    f16: false,
};

enum Op {
    Pre {
        u: UniformId,
        p: PreprocessParams,
        rgb: TensorId,
        out: TensorId,
    },
    Glue {
        entry: &'static str,
        u: UniformId,
        p: EncoderParams,
        n: u32,
        io: [TensorId; 4],
    },
    Mm {
        u: UniformId,
        p: MatmulParams,
        batches: u32,
        a: TensorId,
        b: TensorId,
        c: TensorId,
        bias: TensorId,
        gamma: TensorId,
        half: bool,
    },
    Ln {
        u: UniformId,
        p: LayerNormParams,
        x: TensorId,
        y: TensorId,
        w: TensorId,
        b: TensorId,
    },
    Sm {
        u: UniformId,
        p: SoftmaxParams,
        x: TensorId,
    },
}

/// Options of [`GpuEncoder::new`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuEncoderOptions {
    /// `Some((w, h))`: frames are u8 RGB of that size, preprocessed on the GPU; `None`: frames are
    /// preprocessed pixels.
    pub src: Option<(usize, usize)>,
    /// Weight precision.
    pub precision: Precision,
    /// Per-dispatch timestamps where the adapter has them.
    pub profile: bool,
}

/// The GPU encoder for one input size, with its own pool.
pub struct GpuEncoder {
    ctx: Arc<GpuContext>,
    cfg: EncoderConfig,
    size: InputSize,
    src: Option<(usize, usize)>,
    pool: Pool,
    stage: EncoderStage,
    timer: Option<GpuTimer>,
}

/// The encoder declared on a [`PoolBuilder`] (see [`GpuEncoder::declare`]), not yet bound.
pub struct EncoderDecl {
    /// Patch grid (rows, columns).
    pub grid: (usize, usize),
    /// The u8 RGB input (host-written), when declared for a source image size.
    pub rgb: Option<TensorId>,
    /// The preprocessed pixels (`3 × H × W`).
    pub pixels: TensorId,
    /// Output patch tokens (`grid_h·grid_w × dim`), alive to the end of the frame.
    pub tokens: TensorId,
    /// Intermediate-layer taps, alive to the end of the frame.
    pub taps: Vec<TensorId>,
    pixel_start: usize,
    persist: Vec<(TensorId, Vec<u8>)>,
    ops: Vec<Op>,
}

/// The encoder bound to a pool: its dispatches in recording order.
pub struct EncoderStage {
    /// Patch grid (rows, columns).
    pub grid: (usize, usize),
    /// See [`EncoderDecl::rgb`].
    pub rgb: Option<TensorId>,
    /// See [`EncoderDecl::pixels`].
    pub pixels: TensorId,
    /// See [`EncoderDecl::tokens`].
    pub tokens: TensorId,
    /// See [`EncoderDecl::taps`].
    pub taps: Vec<TensorId>,
    /// All dispatches (preprocessing first when declared for RGB).
    pub dispatches: Vec<Dispatch>,
    /// Index of the first dispatch after preprocessing.
    pub pixel_start: usize,
}

impl EncoderDecl {
    /// Writes the weights and uniforms into `pool` and creates the dispatches.
    pub fn bind(self, ctx: &GpuContext, pool: &Pool) -> Result<EncoderStage> {
        for (id, data) in &self.persist {
            pool.write(ctx, *id, data)?;
        }
        let dispatches = self
            .ops
            .iter()
            .map(|op| to_dispatch(ctx, pool, op))
            .collect::<Result<Vec<_>>>()?;
        Ok(EncoderStage {
            grid: self.grid,
            rgb: self.rgb,
            pixels: self.pixels,
            tokens: self.tokens,
            taps: self.taps,
            dispatches,
            pixel_start: self.pixel_start,
        })
    }
}

impl GpuEncoder {
    /// Builds the encoder for `size`. With `src = Some((w, h))` frames are u8 RGB of that size,
    /// preprocessed on the GPU; with `None` frames are preprocessed pixels. `profile` enables
    /// per-dispatch timestamps where the adapter has them.
    pub fn new(
        ctx: Arc<GpuContext>,
        w: &EncoderWeights,
        size: InputSize,
        opts: GpuEncoderOptions,
    ) -> Result<Self> {
        let mut pb = PoolBuilder::new();
        let decl = Self::declare(&ctx, &mut pb, w, size, opts.src, opts.precision)?;
        let timer = if opts.profile {
            GpuTimerDecl::declare(&ctx, &mut pb, decl.ops.len() as u32)
        } else {
            None
        };
        let np = (decl.grid.0 * decl.grid.1) as u64;
        let outs = 1 + decl.taps.len() as u64;
        pb.readback(
            np * w.config.dim as u64 * 4 * outs + 256 * (1 + outs) + 16 * decl.ops.len() as u64,
        );
        let pool = pb.build(&ctx)?;
        let stage = decl.bind(&ctx, &pool)?;
        let timer = timer.map(|t| t.build(&ctx)).transpose()?;
        Ok(Self {
            ctx,
            cfg: w.config.clone(),
            size,
            src: opts.src,
            pool,
            stage,
            timer,
        })
    }

    /// Declares the encoder's tensors (weights, position table, activations) and uniforms on a
    /// shared pool builder, for frames of `src` u8 RGB (preprocessed on the GPU) or, with `None`,
    /// preprocessed pixels. The host-written input is alive from step 0; outputs live to the end.
    pub fn declare(
        ctx: &GpuContext,
        pb: &mut PoolBuilder,
        w: &EncoderWeights,
        size: InputSize,
        src: Option<(usize, usize)>,
        precision: Precision,
    ) -> Result<EncoderDecl> {
        check_declare(ctx, w, size, src, precision)?;
        let c = w.config.clone();
        let (d, hid, p) = (c.dim, c.mlp_hidden, c.patch);
        let (gh, gw) = size.grid(p);
        let np = gh * gw;
        let t = np + 1;
        let kp = 3 * p * p;
        let f = |n: usize| (n * 4) as u64;
        let wts = WeightIds::declare(pb, w, (gh, gw), precision == Precision::F16Weights);

        // Activations. Steps: preprocess, patchify, patch matmul, then one per block; the block
        // tensors live until the last block.
        let s_pre = pb.step();
        let s_patch = pb.step();
        let s_mm = pb.step();
        let s_blocks: Vec<u32> = w.blocks.iter().map(|_| pb.step()).collect();
        let (s_first, s_last) = (
            s_blocks.first().copied().unwrap_or(s_mm),
            s_blocks.last().copied().unwrap_or(s_mm),
        );
        let rgb = src
            .map(|(sw, sh)| pb.input("encoder.rgb", ((sw * sh * 3).div_ceil(4) * 4) as u64, s_pre));
        let pixels = pb.input("encoder.pixels", f(3 * size.height * size.width), s_patch);
        let patches = pb.activation("encoder.patches", f(np * kp), s_patch, s_mm);
        let x = pb.activation("encoder.x", f(t * d), s_mm, s_last);
        let block = BlockActs {
            xn: pb.activation("encoder.xn", f(t * d), s_first, s_last),
            qkv: pb.activation("encoder.qkv", f(t * 3 * d), s_first, s_last),
            kt: pb.activation("encoder.kT", f(t * d), s_first, s_last),
            scores: pb.activation("encoder.scores", f(c.heads * t * t), s_first, s_last),
            attn: pb.activation("encoder.attn", f(t * d), s_first, s_last),
            mlp: pb.activation("encoder.mlp", f(t * hid), s_first, s_last),
        };
        let out = pb.activation("encoder.tokens", f(np * d), s_first, FOREVER);
        let taps: Vec<TensorId> = c
            .taps
            .iter()
            .map(|i| pb.activation(format!("encoder.tap{i}"), f(np * d), s_first, FOREVER))
            .collect();

        let mut ops = OpList {
            pb,
            ep: EncoderParams {
                patch_size: p as u32,
                height: size.height as u32,
                width: size.width as u32,
                grid_w: gw as u32,
                n_patches: np as u32,
                tokens: t as u32,
                dim: d as u32,
                ..Default::default()
            },
            dim: d,
            eps: c.eps,
            half_ids: &wts.half_ids,
            ops: Vec::new(),
        };
        if let (Some(rgb), Some(srcsz)) = (rgb, src) {
            let pp = PreprocessParams::new(srcsz, (size.width, size.height));
            let u = ops.pb.uniform::<PreprocessParams>("pre");
            ops.ops.push(Op::Pre {
                u,
                p: pp,
                rgb,
                out: pixels,
            });
        }
        let pixel_start = ops.ops.len();
        ops.glue("patchify", np * kp, [pixels, patches, patches, patches]);
        ops.mm(
            MatmulParams {
                off_c: d as u32,
                ..dense(np, d, kp)
            },
            1,
            [patches, wts.patch_w, x],
            Some(wts.patch_b),
            None,
        );
        ops.glue("embed", t * d, [x, x, wts.pos, wts.cls]);
        for (bi, bw) in wts.blocks.iter().enumerate() {
            ops.block(&c, t, x, bw, &block);
            if let Some(ti) = c.taps.iter().position(|&k| k == bi) {
                ops.ln(np, 1, x, taps[ti], wts.norm_w, wts.norm_b);
            }
        }
        ops.ln(np, 1, x, out, wts.norm_w, wts.norm_b);
        let ops = ops.ops;
        Ok(EncoderDecl {
            grid: (gh, gw),
            rgb,
            pixels,
            tokens: out,
            taps,
            pixel_start,
            persist: wts.persist,
            ops,
        })
    }

    /// The pool (memory report).
    pub fn pool(&self) -> &Pool {
        &self.pool
    }

    /// Dispatches per frame.
    pub fn dispatches(&self) -> &[Dispatch] {
        &self.stage.dispatches
    }

    /// Encodes a u8 RGB frame of the size given at construction.
    pub fn encode_rgb(&self, rgb: &[u8]) -> Result<(EncoderOutput, Vec<f64>)> {
        let (Some(id), Some((w, h))) = (self.stage.rgb, self.src) else {
            return Err(Error::InvalidInput {
                what: "rgb",
                reason: "encoder was built for preprocessed pixels".into(),
            });
        };
        check_rgb(rgb, w, h)?;
        // Uploads are in 4-byte words: only an odd-sized image needs a padded copy.
        if rgb.len().is_multiple_of(4) {
            self.pool.write(&self.ctx, id, rgb)?;
        } else {
            let mut padded = rgb.to_vec();
            padded.resize(rgb.len().div_ceil(4) * 4, 0);
            self.pool.write(&self.ctx, id, &padded)?;
        }
        self.run(&self.stage.dispatches)
    }

    /// Encodes preprocessed pixels (`3 × H × W`).
    pub fn encode_pixels(&self, pixels: &[f32]) -> Result<(EncoderOutput, Vec<f64>)> {
        let n = 3 * self.size.height * self.size.width;
        if pixels.len() != n {
            return Err(Error::Shape {
                what: "encoder pixels",
                expected: format!("{n} values"),
                got: format!("{}", pixels.len()),
            });
        }
        self.pool.write(&self.ctx, self.stage.pixels, pixels)?;
        self.run(&self.stage.dispatches[self.stage.pixel_start..])
    }

    fn run(&self, dispatches: &[Dispatch]) -> Result<(EncoderOutput, Vec<f64>)> {
        let mut ids = vec![self.stage.tokens];
        ids.extend(&self.stage.taps);
        let timer = self
            .timer
            .as_ref()
            .filter(|_| dispatches.len() == self.stage.dispatches.len());
        let r = submit_and_read(&self.ctx, &self.pool, |_| {}, dispatches, timer, &ids)?;
        let mut outs = r
            .outputs
            .into_iter()
            .map(|b| bytemuck::cast_slice::<u8, f32>(&b).to_vec());
        let tokens = outs.next().unwrap_or_default();
        Ok((
            EncoderOutput {
                grid: self.size.grid(self.cfg.patch),
                tokens,
                taps: outs.collect(),
            },
            r.pass_ms,
        ))
    }
}

/// Refuses a precision, weights, input size or source image the GPU encoder cannot run.
fn check_declare(
    ctx: &GpuContext,
    w: &EncoderWeights,
    size: InputSize,
    src: Option<(usize, usize)>,
    precision: Precision,
) -> Result<()> {
    if precision == Precision::Bf16Weights {
        return Err(Error::config(
            "encoder precision",
            "Bf16Weights is a CPU-backend option; the GPU backend offers F16Weights",
        ));
    }
    if precision == Precision::F16Weights && !ctx.has_f16() {
        return Err(Error::config(
            "encoder precision",
            format!(
                "f16 weights need SHADER_F16, which {} lacks",
                ctx.describe()
            ),
        ));
    }
    w.validate()?;
    size.validate(w.config.patch)?;
    if let Some((sw, sh)) = src
        && (sw == 0 || sh == 0 || sw > 16384 || sh > 16384)
    {
        return Err(Error::InvalidInput {
            what: "source image size",
            reason: format!("{sw}×{sh}"),
        });
    }
    Ok(())
}

/// Dense row-major `m×k · k×n` matmul parameters.
fn dense(m: usize, n: usize, k: usize) -> MatmulParams {
    MatmulParams::dense(m as u32, n as u32, k as u32)
}

/// One block's weights in the pool.
struct BlockWeights {
    n1w: TensorId,
    n1b: TensorId,
    qkv_w: TensorId,
    qkv_b: TensorId,
    proj_w: TensorId,
    proj_b: TensorId,
    ls1: TensorId,
    n2w: TensorId,
    n2b: TensorId,
    fc1_w: TensorId,
    fc1_b: TensorId,
    fc2_w: TensorId,
    fc2_b: TensorId,
    ls2: TensorId,
}

/// The encoder's persistent tensors (transposed Linear weights, the position table for this
/// grid), the bytes each is written with, and which are f16.
struct WeightIds {
    pos: TensorId,
    cls: TensorId,
    patch_w: TensorId,
    patch_b: TensorId,
    blocks: Vec<BlockWeights>,
    norm_w: TensorId,
    norm_b: TensorId,
    persist: Vec<(TensorId, Vec<u8>)>,
    half_ids: Vec<TensorId>,
}

impl WeightIds {
    /// Matmul weights (`.wT`) are stored in f16 with `half`; the small vectors (biases, norms,
    /// LayerScale, position table) stay f32.
    fn declare(
        pb: &mut PoolBuilder,
        w: &EncoderWeights,
        (gh, gw): (usize, usize),
        half: bool,
    ) -> Self {
        let c = &w.config;
        let (d, hid, p) = (c.dim, c.mlp_hidden, c.patch);
        let mut persist: Vec<(TensorId, Vec<u8>)> = Vec::new();
        let mut half_ids: Vec<TensorId> = Vec::new();
        let mut wt = |pb: &mut PoolBuilder, name: String, data: Vec<f32>| {
            let as_f16 = half && name.ends_with(".wT");
            let mut bytes: Vec<u8> = if as_f16 {
                data.iter()
                    .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
                    .collect()
            } else {
                bytemuck::cast_slice(&data).to_vec()
            };
            bytes.resize(bytes.len().div_ceil(4) * 4, 0);
            let id = pb.persistent(name, bytes.len() as u64);
            if as_f16 {
                half_ids.push(id);
            }
            persist.push((id, bytes));
            id
        };
        let pos = posembed::interpolate(&w.pos, c.pos_grid, d, gh, gw, c.pos_recipe);
        let pos = wt(pb, "encoder.pos".into(), pos);
        let cls = wt(pb, "encoder.cls".into(), w.cls.clone());
        let kp = 3 * p * p;
        let patch_w = wt(pb, "encoder.patch.wT".into(), transpose(&w.patch_w, d, kp));
        let patch_b = wt(pb, "encoder.patch.b".into(), w.patch_b.clone());
        let mut blocks = Vec::new();
        for (i, b) in w.blocks.iter().enumerate() {
            let n = |s: &str| format!("encoder.block{i}.{s}");
            blocks.push(BlockWeights {
                n1w: wt(pb, n("norm1.w"), b.norm1_w.clone()),
                n1b: wt(pb, n("norm1.b"), b.norm1_b.clone()),
                qkv_w: wt(pb, n("qkv.wT"), transpose(&b.qkv_w, 3 * d, d)),
                qkv_b: wt(pb, n("qkv.b"), b.qkv_b.clone()),
                proj_w: wt(pb, n("proj.wT"), transpose(&b.proj_w, d, d)),
                proj_b: wt(pb, n("proj.b"), b.proj_b.clone()),
                ls1: wt(pb, n("ls1"), b.ls1.clone()),
                n2w: wt(pb, n("norm2.w"), b.norm2_w.clone()),
                n2b: wt(pb, n("norm2.b"), b.norm2_b.clone()),
                fc1_w: wt(pb, n("fc1.wT"), transpose(&b.fc1_w, hid, d)),
                fc1_b: wt(pb, n("fc1.b"), b.fc1_b.clone()),
                fc2_w: wt(pb, n("fc2.wT"), transpose(&b.fc2_w, d, hid)),
                fc2_b: wt(pb, n("fc2.b"), b.fc2_b.clone()),
                ls2: wt(pb, n("ls2"), b.ls2.clone()),
            });
        }
        let norm_w = wt(pb, "encoder.norm.w".into(), w.norm_w.clone());
        let norm_b = wt(pb, "encoder.norm.b".into(), w.norm_b.clone());
        Self {
            pos,
            cls,
            patch_w,
            patch_b,
            blocks,
            norm_w,
            norm_b,
            persist,
            half_ids,
        }
    }
}

/// The activations every block reuses (the residual stream `x` aside).
struct BlockActs {
    xn: TensorId,
    qkv: TensorId,
    kt: TensorId,
    scores: TensorId,
    attn: TensorId,
    mlp: TensorId,
}

/// The encoder's op list as it is declared: each op takes its uniform slot from the builder.
struct OpList<'a> {
    pb: &'a mut PoolBuilder,
    ep: EncoderParams,
    dim: usize,
    eps: f32,
    half_ids: &'a [TensorId],
    ops: Vec<Op>,
}

impl OpList<'_> {
    /// An `encoder.wgsl` entry over `n` items on `io` (src, dst, aux, aux2).
    fn glue(&mut self, entry: &'static str, n: usize, io: [TensorId; 4]) {
        let u = self.pb.uniform::<EncoderParams>(entry);
        self.ops.push(Op::Glue {
            entry,
            u,
            p: self.ep,
            n: n as u32,
            io,
        });
    }

    /// `c = epilogue(a·b)` with an optional bias and LayerScale `gamma`.
    fn mm(
        &mut self,
        p: MatmulParams,
        batches: usize,
        [a, b, c]: [TensorId; 3],
        bias: Option<TensorId>,
        gamma: Option<TensorId>,
    ) {
        let u = self.pb.uniform::<MatmulParams>("matmul");
        self.ops.push(Op::Mm {
            u,
            p: MatmulParams {
                has_bias: bias.is_some() as u32,
                ..p
            },
            batches: batches as u32,
            a,
            b,
            c,
            bias: bias.unwrap_or(b),
            gamma: gamma.unwrap_or(b),
            half: self.half_ids.contains(&b),
        });
    }

    /// LayerNorm of `rows` rows of `x` from row `skip` into `y`.
    fn ln(&mut self, rows: usize, skip: usize, x: TensorId, y: TensorId, w: TensorId, b: TensorId) {
        let d = self.dim;
        let u = self.pb.uniform::<LayerNormParams>("layernorm");
        self.ops.push(Op::Ln {
            u,
            p: LayerNormParams {
                rows: rows as u32,
                dim: d as u32,
                eps: self.eps,
                in_off: (skip * d) as u32,
                in_stride: d as u32,
                out_off: 0,
                out_stride: d as u32,
                ..Default::default()
            },
            x,
            y,
            w,
            b,
        });
    }

    /// One transformer block on the residual stream `x` (`t` tokens): attention (QKV, K
    /// transposed, scores, softmax, P·V, projection with LayerScale into `x`), then the MLP.
    fn block(
        &mut self,
        c: &crate::encoder::EncoderConfig,
        t: usize,
        x: TensorId,
        bw: &BlockWeights,
        a: &BlockActs,
    ) {
        let (d, hid, hd, nh) = (c.dim, c.mlp_hidden, c.head_dim(), c.heads);
        self.ln(t, 0, x, a.xn, bw.n1w, bw.n1b);
        self.mm(
            dense(t, 3 * d, d),
            1,
            [a.xn, bw.qkv_w, a.qkv],
            Some(bw.qkv_b),
            None,
        );
        self.glue("transpose_k", t * d, [a.qkv, a.kt, a.kt, a.kt]);
        let scores = MatmulParams {
            lda: (3 * d) as u32,
            batch_a: hd as u32,
            batch_b: (hd * t) as u32,
            batch_c: (t * t) as u32,
            alpha: 1.0 / (hd as f32).sqrt(),
            ..dense(t, t, hd)
        };
        self.mm(scores, nh, [a.qkv, a.kt, a.scores], None, None);
        let u = self.pb.uniform::<SoftmaxParams>("softmax");
        self.ops.push(Op::Sm {
            u,
            p: SoftmaxParams {
                rows: (nh * t) as u32,
                len: t as u32,
                stride: t as u32,
                ..Default::default()
            },
            x: a.scores,
        });
        let pv = MatmulParams {
            ldb: (3 * d) as u32,
            ldc: d as u32,
            off_b: (2 * d) as u32,
            batch_a: (t * t) as u32,
            batch_b: hd as u32,
            batch_c: hd as u32,
            ..dense(t, hd, t)
        };
        self.mm(pv, nh, [a.scores, a.qkv, a.attn], None, None);
        let res = MatmulParams {
            epilogue: Epilogue::ScaledResidual as u32,
            ..dense(t, d, d)
        };
        self.mm(
            res,
            1,
            [a.attn, bw.proj_w, x],
            Some(bw.proj_b),
            Some(bw.ls1),
        );
        self.ln(t, 0, x, a.xn, bw.n2w, bw.n2b);
        let fc1 = MatmulParams {
            epilogue: Epilogue::Gelu as u32,
            ..dense(t, hid, d)
        };
        self.mm(fc1, 1, [a.xn, bw.fc1_w, a.mlp], Some(bw.fc1_b), None);
        let fc2 = MatmulParams {
            epilogue: Epilogue::ScaledResidual as u32,
            ..dense(t, d, hid)
        };
        self.mm(fc2, 1, [a.mlp, bw.fc2_w, x], Some(bw.fc2_b), Some(bw.ls2));
    }
}

fn to_dispatch(ctx: &GpuContext, pool: &Pool, op: &Op) -> Result<Dispatch> {
    let u = |id: UniformId| pool.uniform_binding(id);
    let b = |id: TensorId| pool.binding(id);
    Ok(match op {
        Op::Pre {
            u: uid,
            p,
            rgb,
            out,
        } => {
            pool.write_uniform(ctx, *uid, p);
            ctx.kernel(&PRE_SHADER, "preprocess")?
                .dispatch(ctx)
                .uniform("p", u(*uid))
                .storage("rgb", b(*rgb))
                .storage("out", b(*out))
                .build([groups(p.dst_w, 8), groups(p.dst_h, 8), 1])?
        }
        Op::Glue {
            entry,
            u: uid,
            p,
            n,
            io,
        } => {
            pool.write_uniform(ctx, *uid, p);
            // Each glue entry binds the operands it uses (`io` in the WGSL's order).
            let k = ctx.kernel(&SHADER, entry)?;
            let mut d = k.dispatch(ctx).uniform("p", u(*uid));
            for (name, t) in ["src", "dst", "aux", "aux2"].into_iter().zip(io) {
                if k.uses(name) {
                    d = d.storage(name, b(*t));
                }
            }
            d.build(crate::gpu::flat_groups(*n))?
        }
        Op::Mm {
            u: uid,
            p,
            batches,
            a,
            b: bb,
            c,
            bias,
            gamma,
            half,
        } => {
            pool.write_uniform(ctx, *uid, p);
            crate::nn::matmul::dispatch(
                ctx,
                pool,
                "matmul",
                *uid,
                p,
                *batches,
                MatmulOperands {
                    a: b(*a),
                    b: b(*bb),
                    c: b(*c),
                    bias: b(*bias),
                    gamma: b(*gamma),
                    half_b: *half,
                },
            )?
        }
        Op::Ln {
            u: uid,
            p,
            x,
            y,
            w,
            b: bias,
        } => {
            pool.write_uniform(ctx, *uid, p);
            ctx.kernel(&LN_SHADER, "layernorm")?
                .dispatch(ctx)
                .uniform("p", u(*uid))
                .storage("x", b(*x))
                .storage("y", b(*y))
                .storage("w", b(*w))
                .storage("b", b(*bias))
                .build([p.rows.min(65535), p.rows.div_ceil(65535), 1])?
        }
        Op::Sm { u: uid, p, x } => {
            pool.write_uniform(ctx, *uid, p);
            ctx.kernel(&SM_SHADER, "softmax")?
                .dispatch(ctx)
                .uniform("p", u(*uid))
                .storage("x", b(*x))
                .build([p.rows.min(65535), p.rows.div_ceil(65535), 1])?
        }
    })
}

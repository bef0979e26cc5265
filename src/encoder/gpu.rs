//! GPU encoder: the whole ViT as one list of dispatches over the buffer pool, recorded in one
//! submission per frame (preprocess → patchify → patch matmul → embed → 12 × [LN, qkv, Kᵀ, scores,
//! softmax, P·V, proj + LayerScale residual, LN, fc1 + GELU, fc2 + LayerScale residual] → final LN).
//!
//! Construction records the ops once for a fixed input size on the kernel graph: weights (Linear
//! weights transposed to `in × out` so the matmul reads them along its output columns) and the
//! interpolated position embeddings are graph tables; every op has its own uniform; the
//! activations' lifetimes come from their uses. Per frame: one upload (RGB bytes or pixels), one
//! submission, one read-back.

use std::sync::Arc;

use crate::encoder::preprocess::{PreprocessParams, SHADER as PRE_SHADER, check_rgb};
use crate::encoder::weights::EncoderWeights;
use crate::encoder::{EncoderConfig, EncoderOutput, InputSize, Precision, posembed};
use crate::error::{Error, Result};
use crate::gpu::{
    Built, Dispatch, GpuContext, GpuStruct, GpuTimer, GpuTimerDecl, Graph, OpId, Pool, Shader,
    TensorId, groups, submit_and_read,
};
use crate::nn::layernorm::{LayerNormParams, SHADER as LN_SHADER};
use crate::nn::matmul::{Epilogue, MatmulArgs, MatmulOp, MatmulParams, transpose};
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

/// The GPU encoder for one input size, over a graph of its own.
pub struct GpuEncoder {
    ctx: Arc<GpuContext>,
    cfg: EncoderConfig,
    size: InputSize,
    src: Option<(usize, usize)>,
    built: Built,
    io: EncoderIo,
    timer: Option<GpuTimer>,
}

/// The encoder recorded on a graph (see [`GpuEncoder::declare`]): its tensors and ops.
#[derive(Clone, Debug)]
pub struct EncoderIo {
    /// Patch grid (rows, columns).
    pub grid: (usize, usize),
    /// The u8 RGB input (host-written), when declared for a source image size.
    pub rgb: Option<TensorId>,
    /// The preprocessed pixels (`3 × H × W`): the preprocessing's output, or host-written.
    pub pixels: TensorId,
    /// Output patch tokens (`grid_h·grid_w × dim`), alive to the end of the frame.
    pub tokens: TensorId,
    /// Intermediate-layer taps, alive to the end of the frame.
    pub taps: Vec<TensorId>,
    /// The encoder's ops in recording order (preprocessing first when declared for RGB).
    pub ops: std::ops::Range<OpId>,
    /// The first op after preprocessing (where a frame of preprocessed pixels starts).
    pub pixel_start: OpId,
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
        let mut g = Graph::new();
        let io = Self::declare(&ctx, &mut g, w, size, opts.src, opts.precision)?;
        let n_ops = (io.ops.end.0 - io.ops.start.0) as u64;
        let timer = if opts.profile {
            GpuTimerDecl::declare(&ctx, &mut g, n_ops as u32)
        } else {
            None
        };
        let outputs: Vec<TensorId> = std::iter::once(io.tokens)
            .chain(io.taps.iter().copied())
            .collect();
        g.read_back(&outputs);
        let built = g.build(&ctx)?;
        let timer = timer.map(|t| t.build(&ctx)).transpose()?;
        Ok(Self {
            ctx,
            cfg: w.config.clone(),
            size,
            src: opts.src,
            built,
            io,
            timer,
        })
    }

    /// Records the encoder on a graph — weights and the position table as tables, activations,
    /// uniforms, ops — for frames of `src` u8 RGB (preprocessed on the GPU) or, with `None`,
    /// preprocessed pixels (host-written). The tokens and taps are outputs.
    pub fn declare(
        ctx: &GpuContext,
        g: &mut Graph,
        w: &EncoderWeights,
        size: InputSize,
        src: Option<(usize, usize)>,
        precision: Precision,
    ) -> Result<EncoderIo> {
        check_declare(ctx, w, size, src, precision)?;
        let c = w.config.clone();
        let (d, hid, p) = (c.dim, c.mlp_hidden, c.patch);
        let (gh, gw) = size.grid(p);
        let np = gh * gw;
        let t = np + 1;
        let kp = 3 * p * p;
        let f = |n: usize| (n * 4) as u64;
        let first = OpId(g.op_count());
        let wts = WeightIds::declare(g, w, (gh, gw), precision == Precision::F16Weights)?;
        let rgb = src
            .map(|(sw, sh)| g.input("encoder.rgb", ((sw * sh * 3).div_ceil(4) * 4) as u64))
            .transpose()?;
        let pixel_bytes = f(3 * size.height * size.width);
        let pixels = match rgb {
            Some(_) => g.tensor("encoder.pixels", pixel_bytes)?,
            None => g.input("encoder.pixels", pixel_bytes)?,
        };
        let patches = g.tensor("encoder.patches", f(np * kp))?;
        let x = g.tensor("encoder.x", f(t * d))?;
        let block = BlockActs {
            xn: g.tensor("encoder.xn", f(t * d))?,
            qkv: g.tensor("encoder.qkv", f(t * 3 * d))?,
            kt: g.tensor("encoder.kT", f(t * d))?,
            scores: g.tensor("encoder.scores", f(c.heads * t * t))?,
            attn: g.tensor("encoder.attn", f(t * d))?,
            mlp: g.tensor("encoder.mlp", f(t * hid))?,
        };
        let out = g.output("encoder.tokens", f(np * d))?;
        let taps: Vec<TensorId> = c
            .taps
            .iter()
            .map(|i| g.output(&format!("encoder.tap{i}"), f(np * d)))
            .collect::<Result<_>>()?;
        let mut ops = OpList {
            g,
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
        };
        if let (Some(rgb), Some(srcsz)) = (rgb, src) {
            let pp = PreprocessParams::new(srcsz, (size.width, size.height));
            let u = ops.g.uniform("encoder.preprocess", &pp);
            ops.g
                .op(&PRE_SHADER, "preprocess")
                .uniform("p", u)
                .bind("rgb", rgb)
                .bind("out", pixels)
                .dispatch([groups(pp.dst_w, 8), groups(pp.dst_h, 8), 1])?;
        }
        let pixel_start = OpId(ops.g.op_count());
        ops.glue("patchify", np * kp, [pixels, patches, patches, patches])?;
        ops.mm(
            MatmulParams {
                off_c: d as u32,
                ..dense(np, d, kp)
            },
            1,
            [patches, wts.patch_w, x],
            Some(wts.patch_b),
            None,
        )?;
        ops.glue("embed", t * d, [x, x, wts.pos, wts.cls])?;
        for (bi, bw) in wts.blocks.iter().enumerate() {
            ops.block(&c, t, x, bw, &block)?;
            if let Some(ti) = c.taps.iter().position(|&k| k == bi) {
                ops.ln(np, 1, x, taps[ti], wts.norm_w, wts.norm_b)?;
            }
        }
        ops.ln(np, 1, x, out, wts.norm_w, wts.norm_b)?;
        Ok(EncoderIo {
            grid: (gh, gw),
            rgb,
            pixels,
            tokens: out,
            taps,
            ops: first..OpId(g.op_count()),
            pixel_start,
        })
    }

    /// The pool (memory report).
    pub fn pool(&self) -> &Pool {
        &self.built.pool
    }

    /// Dispatches per frame.
    pub fn dispatches(&self) -> &[Dispatch] {
        &self.built.dispatches
    }

    /// Encodes a u8 RGB frame of the size given at construction.
    pub fn encode_rgb(&self, rgb: &[u8]) -> Result<(EncoderOutput, Vec<f64>)> {
        let (Some(id), Some((w, h))) = (self.io.rgb, self.src) else {
            return Err(Error::InvalidInput {
                what: "rgb",
                reason: "encoder was built for preprocessed pixels".into(),
            });
        };
        check_rgb(rgb, w, h)?;
        // Uploads are in 4-byte words: only an odd-sized image needs a padded copy.
        if rgb.len().is_multiple_of(4) {
            self.pool().write(&self.ctx, id, rgb)?;
        } else {
            let mut padded = rgb.to_vec();
            padded.resize(rgb.len().div_ceil(4) * 4, 0);
            self.pool().write(&self.ctx, id, &padded)?;
        }
        self.run(&self.built.dispatches)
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
        self.pool().write(&self.ctx, self.io.pixels, pixels)?;
        self.run(self.built.ops(self.io.pixel_start..self.io.ops.end))
    }

    fn run(&self, dispatches: &[Dispatch]) -> Result<(EncoderOutput, Vec<f64>)> {
        let mut ids = vec![self.io.tokens];
        ids.extend(&self.io.taps);
        let timer = self
            .timer
            .as_ref()
            .filter(|_| dispatches.len() == self.built.dispatches.len());
        let r = submit_and_read(&self.ctx, self.pool(), |_| {}, dispatches, timer, &ids)?;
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

/// The encoder's tables (transposed Linear weights, the position table for this grid), and
/// which are f16.
struct WeightIds {
    pos: TensorId,
    cls: TensorId,
    patch_w: TensorId,
    patch_b: TensorId,
    blocks: Vec<BlockWeights>,
    norm_w: TensorId,
    norm_b: TensorId,
    half_ids: Vec<TensorId>,
}

impl WeightIds {
    /// Matmul weights (`.wT`) are stored in f16 with `half`; the small vectors (biases, norms,
    /// LayerScale, position table) stay f32.
    fn declare(
        g: &mut Graph,
        w: &EncoderWeights,
        (gh, gw): (usize, usize),
        half: bool,
    ) -> Result<Self> {
        let c = &w.config;
        let (d, hid, p) = (c.dim, c.mlp_hidden, c.patch);
        let mut half_ids: Vec<TensorId> = Vec::new();
        let mut wt = |g: &mut Graph, name: String, data: Vec<f32>| -> Result<TensorId> {
            let as_f16 = half && name.ends_with(".wT");
            let mut bytes: Vec<u8> = if as_f16 {
                data.iter()
                    .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
                    .collect()
            } else {
                bytemuck::cast_slice(&data).to_vec()
            };
            bytes.resize(bytes.len().div_ceil(4) * 4, 0);
            let id = g.persistent(&name, &bytes)?;
            if as_f16 {
                half_ids.push(id);
            }
            Ok(id)
        };
        let pos = posembed::interpolate(&w.pos, c.pos_grid, d, gh, gw, c.pos_recipe);
        let pos = wt(g, "encoder.pos".into(), pos)?;
        let cls = wt(g, "encoder.cls".into(), w.cls.clone())?;
        let kp = 3 * p * p;
        let patch_w = wt(g, "encoder.patch.wT".into(), transpose(&w.patch_w, d, kp))?;
        let patch_b = wt(g, "encoder.patch.b".into(), w.patch_b.clone())?;
        let mut blocks = Vec::new();
        for (i, b) in w.blocks.iter().enumerate() {
            let n = |s: &str| format!("encoder.block{i}.{s}");
            blocks.push(BlockWeights {
                n1w: wt(g, n("norm1.w"), b.norm1_w.clone())?,
                n1b: wt(g, n("norm1.b"), b.norm1_b.clone())?,
                qkv_w: wt(g, n("qkv.wT"), transpose(&b.qkv_w, 3 * d, d))?,
                qkv_b: wt(g, n("qkv.b"), b.qkv_b.clone())?,
                proj_w: wt(g, n("proj.wT"), transpose(&b.proj_w, d, d))?,
                proj_b: wt(g, n("proj.b"), b.proj_b.clone())?,
                ls1: wt(g, n("ls1"), b.ls1.clone())?,
                n2w: wt(g, n("norm2.w"), b.norm2_w.clone())?,
                n2b: wt(g, n("norm2.b"), b.norm2_b.clone())?,
                fc1_w: wt(g, n("fc1.wT"), transpose(&b.fc1_w, hid, d))?,
                fc1_b: wt(g, n("fc1.b"), b.fc1_b.clone())?,
                fc2_w: wt(g, n("fc2.wT"), transpose(&b.fc2_w, d, hid))?,
                fc2_b: wt(g, n("fc2.b"), b.fc2_b.clone())?,
                ls2: wt(g, n("ls2"), b.ls2.clone())?,
            });
        }
        let norm_w = wt(g, "encoder.norm.w".into(), w.norm_w.clone())?;
        let norm_b = wt(g, "encoder.norm.b".into(), w.norm_b.clone())?;
        Ok(Self {
            pos,
            cls,
            patch_w,
            patch_b,
            blocks,
            norm_w,
            norm_b,
            half_ids,
        })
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

/// Records the encoder's ops on the graph, each with its uniform.
struct OpList<'a> {
    g: &'a mut Graph,
    ep: EncoderParams,
    dim: usize,
    eps: f32,
    half_ids: &'a [TensorId],
}

impl OpList<'_> {
    /// An `encoder.wgsl` entry over `n` items on `io` (src, dst, aux, aux2): it binds those of
    /// them its code uses.
    fn glue(&mut self, entry: &'static str, n: usize, io: [TensorId; 4]) -> Result<()> {
        let used = crate::gpu::entry_bindings(&SHADER, entry)?;
        let u = self.g.uniform(entry, &self.ep);
        let mut op = self.g.op(&SHADER, entry).uniform("p", u);
        for (name, t) in ["src", "dst", "aux", "aux2"].into_iter().zip(io) {
            if used.iter().any(|b| b.name == name) {
                op = op.bind(name, t);
            }
        }
        op.dispatch(crate::gpu::flat_groups(n as u32))?;
        Ok(())
    }

    /// `c = epilogue(a·b)` with an optional bias and LayerScale `gamma`.
    fn mm(
        &mut self,
        p: MatmulParams,
        batches: usize,
        [a, b, c]: [TensorId; 3],
        bias: Option<TensorId>,
        gamma: Option<TensorId>,
    ) -> Result<()> {
        let p = MatmulParams {
            has_bias: bias.is_some() as u32,
            ..p
        };
        let t = MatmulArgs {
            a: a.into(),
            b: b.into(),
            c: c.into(),
            bias: bias.unwrap_or(b).into(),
            gamma: gamma.unwrap_or(b).into(),
            half_b: self.half_ids.contains(&b),
        };
        MatmulOp::new(self.g, "matmul", p, batches as u32).record(self.g, t)?;
        Ok(())
    }

    /// LayerNorm of `rows` rows of `x` from row `skip` into `y`.
    fn ln(
        &mut self,
        rows: usize,
        skip: usize,
        x: TensorId,
        y: TensorId,
        w: TensorId,
        b: TensorId,
    ) -> Result<()> {
        let d = self.dim;
        let p = LayerNormParams {
            rows: rows as u32,
            dim: d as u32,
            eps: self.eps,
            in_off: (skip * d) as u32,
            in_stride: d as u32,
            out_off: 0,
            out_stride: d as u32,
            ..Default::default()
        };
        let u = self.g.uniform("layernorm", &p);
        self.g
            .op(&LN_SHADER, "layernorm")
            .uniform("p", u)
            .bind("x", x)
            .bind("y", y)
            .bind("w", w)
            .bind("b", b)
            .dispatch([p.rows.min(65535), p.rows.div_ceil(65535), 1])?;
        Ok(())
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
    ) -> Result<()> {
        let (d, hid, hd, nh) = (c.dim, c.mlp_hidden, c.head_dim(), c.heads);
        self.ln(t, 0, x, a.xn, bw.n1w, bw.n1b)?;
        self.mm(
            dense(t, 3 * d, d),
            1,
            [a.xn, bw.qkv_w, a.qkv],
            Some(bw.qkv_b),
            None,
        )?;
        self.glue("transpose_k", t * d, [a.qkv, a.kt, a.kt, a.kt])?;
        let scores = MatmulParams {
            lda: (3 * d) as u32,
            batch_a: hd as u32,
            batch_b: (hd * t) as u32,
            batch_c: (t * t) as u32,
            alpha: 1.0 / (hd as f32).sqrt(),
            ..dense(t, t, hd)
        };
        self.mm(scores, nh, [a.qkv, a.kt, a.scores], None, None)?;
        let sm = SoftmaxParams {
            rows: (nh * t) as u32,
            len: t as u32,
            stride: t as u32,
            ..Default::default()
        };
        let u = self.g.uniform("softmax", &sm);
        self.g
            .op(&SM_SHADER, "softmax")
            .uniform("p", u)
            .bind("x", a.scores)
            .dispatch([sm.rows.min(65535), sm.rows.div_ceil(65535), 1])?;
        let pv = MatmulParams {
            ldb: (3 * d) as u32,
            ldc: d as u32,
            off_b: (2 * d) as u32,
            batch_a: (t * t) as u32,
            batch_b: hd as u32,
            batch_c: hd as u32,
            ..dense(t, hd, t)
        };
        self.mm(pv, nh, [a.scores, a.qkv, a.attn], None, None)?;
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
        )?;
        self.ln(t, 0, x, a.xn, bw.n2w, bw.n2b)?;
        let fc1 = MatmulParams {
            epilogue: Epilogue::Gelu as u32,
            ..dense(t, hid, d)
        };
        self.mm(fc1, 1, [a.xn, bw.fc1_w, a.mlp], Some(bw.fc1_b), None)?;
        let fc2 = MatmulParams {
            epilogue: Epilogue::ScaledResidual as u32,
            ..dense(t, d, hid)
        };
        self.mm(fc2, 1, [a.mlp, bw.fc2_w, x], Some(bw.fc2_b), Some(bw.ls2))?;
        Ok(())
    }
}

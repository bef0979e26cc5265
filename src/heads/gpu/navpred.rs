//! The navigation predictor on the GPU.

use crate::error::{Error, Result};
use crate::gpu::{
    Bound, Declared, Dispatch, GpuContext, Pool, PoolBuilder, TensorId, UniformId, pool::FOREVER,
    submit_and_read,
};
use crate::heads::HeadsWeights;
use crate::nn::conv2d::{Conv2dParams, SHADER as CONV, UpsampleParams};
use crate::nn::matmul::{MatmulOperands, MatmulParams, dispatch as mm_dispatch};

/// The navigation predictor on the GPU. Each 3×3 convolution is `im2col_t` + the tiled matmul
/// (`W · cols`, per-row bias, GELU or residual epilogue), the 1×1 head a plain matmul on `h`.
pub struct NavPredictorGpu {
    pool: Pool,
    stage: Bound<NavPredIo>,
    n: usize,
}

/// The navigation predictor's tensors in a pool.
#[derive(Clone, Debug)]
pub struct NavPredIo {
    /// Input `5 × n × n`: occupied, observed-free, goal heat-map, the two coordinate channels.
    pub input: TensorId,
    /// The recurrent state `[f | h | out]` at the refinement resolution.
    pub zz: TensorId,
    /// (offset, bytes) of `h` and the head output inside `zz`: cleared before each frame.
    pub state_range: (u64, u64),
    /// Per refinement step `3 × n × n` (route logits, heading cos/sin).
    pub outs: Vec<TensorId>,
}

impl NavPredictorGpu {
    /// Uploads the weights and records the dispatches over a pool of its own.
    pub fn new(ctx: &GpuContext, heads: &HeadsWeights) -> Result<Self> {
        let c = &heads.config;
        let n = c.bev_size;
        let mut pb = PoolBuilder::new();
        let decl = Self::declare(&mut pb, heads)?;
        pb.readback(c.np_steps as u64 * (3 * (n * n) as u64 * 4 + 256) + 256);
        let pool = pb.build(ctx)?;
        let stage = decl.bind(ctx, &pool)?;
        Ok(Self { pool, stage, n })
    }

    /// Declares the predictor on a shared pool builder (its input is written by the host or by
    /// an earlier dispatch; every tensor lives for the whole frame).
    pub fn declare(pb: &mut PoolBuilder, heads: &HeadsWeights) -> Result<Declared<NavPredIo>> {
        use crate::nn::matmul::Epilogue;
        let c = &heads.config;
        let (n, w) = (c.bev_size as u32, c.np_width as u32);
        if !n.is_multiple_of(32) {
            return Err(Error::config(
                "heads.bev_size",
                "the GPU navigation predictor needs a multiple of 32",
            ));
        }
        let (n1, n2) = (n / 2, n / 4);
        let cells2 = (n2 * n2) as u64;
        let chan = cells2 * 4; // bytes per channel at the refinement resolution (256-aligned)
        let mut weights: Vec<(TensorId, Vec<f32>)> = Vec::new();
        let mut wt = |pb: &mut PoolBuilder, name: &str| {
            let wn = format!("navpred.{name}.weight");
            let bn = format!("navpred.{name}.bias");
            let (w_, b_) = (heads.tensor(&wn), heads.tensor(&bn));
            let wi = pb.persistent(wn, w_.len() as u64 * 4);
            let bi = pb.persistent(bn, b_.len() as u64 * 4);
            weights.push((wi, w_.to_vec()));
            weights.push((bi, b_.to_vec()));
            (wi, bi)
        };
        let conv1 = wt(pb, "conv1");
        let conv2 = wt(pb, "conv2");
        let ref_a = wt(pb, "ref_a");
        let ref_b = wt(pb, "ref_b");
        let out = wt(pb, "out");
        let ones_len = (n * n) as usize;
        let ones = pb.persistent("navpred.ones", ones_len as u64 * 4);
        let input = pb.input("navpred.input", 5 * (n * n) as u64 * 4, FOREVER);
        let f1 = pb.activation("navpred.f1", 32 * (n1 * n1) as u64 * 4, 0, FOREVER);
        let zz = pb.activation("navpred.zz", (2 * w as u64 + 3) * chan, 0, FOREVER);
        let a = pb.activation("navpred.a", w as u64 * chan, 0, FOREVER);
        let p1 = Conv2dParams::new(5, 32, n, n, 3, 2, 1, true)?;
        let p2 = Conv2dParams::new(32, w, n1, n1, 3, 2, 1, true)?;
        let pa = Conv2dParams::new(2 * w + 1, w, n2, n2, 3, 1, 1, true)?;
        let pbp = Conv2dParams::new(w, w, n2, n2, 3, 1, 1, false)?;
        let cols_len = [&p1, &p2, &pa, &pbp]
            .iter()
            .map(|p| kk(p) * npx(p))
            .max()
            .unwrap_or(1);
        let cols = pb.activation("navpred.cols", cols_len as u64 * 4, 0, FOREVER);
        let outs: Vec<TensorId> = (0..c.np_steps)
            .map(|k| {
                pb.activation(
                    format!("navpred.out{k}"),
                    3 * (n * n) as u64 * 4,
                    0,
                    FOREVER,
                )
            })
            .collect();
        let mm_of = |p: &Conv2dParams, epi: Epilogue| MatmulParams {
            has_bias: 2,
            epilogue: epi as u32,
            ..MatmulParams::dense(p.cout, npx(p), kk(p))
        };
        let convs = [
            (p1, mm_of(&p1, Epilogue::Gelu)),
            (p2, mm_of(&p2, Epilogue::Gelu)),
            (pa, mm_of(&pa, Epilogue::Gelu)),
            (pbp, mm_of(&pbp, Epilogue::ScaledResidual)),
        ];
        let uconv: Vec<(UniformId, UniformId)> = convs
            .iter()
            .map(|_| {
                (
                    pb.uniform::<Conv2dParams>("navpred.im2col"),
                    pb.uniform::<MatmulParams>("navpred.mm"),
                )
            })
            .collect();
        // 1×1 head: out[3 × cells] = W_out (3 × w) · h (w × cells).
        let mm_out = MatmulParams {
            has_bias: 2,
            ..MatmulParams::dense(3, cells2 as u32, w)
        };
        let u_out = pb.uniform::<MatmulParams>("navpred.out");
        let uu = pb.uniform::<UpsampleParams>("navpred.up");
        let (wb, cw) = (w as u64, chan);
        let io = NavPredIo {
            input,
            zz,
            state_range: (wb * cw, (wb + 3) * cw),
            outs: outs.clone(),
        };
        let plan = NavPredPlan {
            weights,
            ones,
            ones_len,
            input,
            f1,
            zz,
            a,
            cols,
            outs,
            layers: [conv1, conv2, ref_a, ref_b],
            out,
            convs,
            uconv,
            mm_out,
            u_out,
            uu,
            n,
            n2,
            chan,
            wb,
        };
        Ok(Declared::new(
            io,
            Box::new(move |ctx: &GpuContext, pool: &Pool| plan.bind(ctx, pool)),
        ))
    }

    /// Runs on `bev` (`3 × n × n`); returns K (route logits, heading) like
    /// [`HeadsWeights::navpred`].
    pub fn run(&self, ctx: &GpuContext, bev: &[f32]) -> Result<Vec<(Vec<f32>, Vec<f32>)>> {
        let n = self.n;
        let x = crate::heads::navpred_input(bev, n)?;
        let io = &self.stage.io;
        self.pool.write(ctx, io.input, &x)?;
        let (off, len) = io.state_range;
        let r = submit_and_read(
            ctx,
            &self.pool,
            |enc| self.pool.clear_range(enc, io.zz, off, len),
            &self.stage.dispatches,
            None,
            &io.outs,
        )?;
        Ok(r.outputs
            .iter()
            .map(|b| {
                let v: &[f32] = bytemuck::cast_slice(b);
                (v[..n * n].to_vec(), v[n * n..].to_vec())
            })
            .collect())
    }
}

/// The navigation predictor as declared: its weights (uploaded at bind), tensors and uniforms.
struct NavPredPlan {
    weights: Vec<(TensorId, Vec<f32>)>,
    ones: TensorId,
    ones_len: usize,
    input: TensorId,
    f1: TensorId,
    zz: TensorId,
    a: TensorId,
    cols: TensorId,
    outs: Vec<TensorId>,
    /// (weight, bias) of conv1, conv2, ref_a, ref_b.
    layers: [(TensorId, TensorId); 4],
    out: (TensorId, TensorId),
    convs: [(Conv2dParams, MatmulParams); 4],
    uconv: Vec<(UniformId, UniformId)>,
    mm_out: MatmulParams,
    u_out: UniformId,
    uu: UniformId,
    n: u32,
    n2: u32,
    /// Bytes per channel at the refinement resolution, and the width as u64.
    chan: u64,
    wb: u64,
}

/// Rows of `im2col_t`'s output for a convolution (`cin·k·k`).
fn kk(p: &Conv2dParams) -> u32 {
    p.cin * p.k * p.k
}

/// Output pixels of a convolution.
fn npx(p: &Conv2dParams) -> u32 {
    p.ho * p.wo
}

impl NavPredPlan {
    /// Writes the weights, the row of ones and the uniforms.
    fn upload(&self, ctx: &GpuContext, pool: &Pool) -> Result<()> {
        for (id, data) in &self.weights {
            pool.write(ctx, *id, data)?;
        }
        pool.write(ctx, self.ones, &vec![1.0f32; self.ones_len])?;
        for ((cp, mp), (uc, um)) in self.convs.iter().zip(&self.uconv) {
            pool.write_uniform(ctx, *uc, cp);
            pool.write_uniform(ctx, *um, mp);
        }
        pool.write_uniform(ctx, self.u_out, &self.mm_out);
        let up = UpsampleParams {
            c: 3,
            h: self.n2,
            w: self.n2,
            ho: self.n,
            wo: self.n,
            ..Default::default()
        };
        pool.write_uniform(ctx, self.uu, &up);
        Ok(())
    }

    /// Uploads (see `upload`) and records the dispatches: the two strided
    /// convolutions, then per refinement step the two refinement convolutions, the 1×1 head and
    /// the upsampling into that step's output.
    fn bind(self, ctx: &GpuContext, pool: &Pool) -> Result<Vec<Dispatch>> {
        self.upload(ctx, pool)?;
        let [conv1, conv2, ref_a, ref_b] = self.layers;
        let (zz, n, cw, wb) = (self.zz, self.n, self.chan, self.wb);
        let im_k = ctx.kernel(&CONV, "im2col_t")?;
        let up_k = ctx.kernel(&CONV, "upsample")?;
        let ones_b = || pool.binding(self.ones);
        let conv = |i: usize,
                    x: wgpu::BindingResource<'_>,
                    (wi, bi): (TensorId, TensorId),
                    y: wgpu::BindingResource<'_>|
         -> Result<[Dispatch; 2]> {
            let (cp, mp) = &self.convs[i];
            let (uc, um) = self.uconv[i];
            let im = im_k
                .dispatch(ctx)
                .label("navpred_im2col")
                .uniform("p", pool.uniform_binding(uc))
                .storage("x", x)
                .storage("y", pool.binding(self.cols))
                .build(crate::gpu::flat_groups(kk(cp) * npx(cp)))?;
            // W (cout × k·k·cin) · cols (k·k·cin × pixels), per-row bias.
            let mm = mm_dispatch(
                ctx,
                pool,
                "navpred_matmul",
                um,
                mp,
                1,
                MatmulOperands {
                    a: pool.binding(wi),
                    b: pool.binding(self.cols),
                    c: y,
                    bias: pool.binding(bi),
                    gamma: ones_b(),
                    half_b: false,
                },
            )?;
            Ok([im, mm])
        };
        let mut d = Vec::new();
        d.extend(conv(
            0,
            pool.binding(self.input),
            conv1,
            pool.binding(self.f1),
        )?);
        d.extend(conv(
            1,
            pool.binding(self.f1),
            conv2,
            pool.binding_range(zz, 0, wb * cw)?,
        )?);
        for &o in &self.outs {
            d.extend(conv(
                2,
                pool.binding_range(zz, 0, (2 * wb + 1) * cw)?,
                ref_a,
                pool.binding(self.a),
            )?);
            d.extend(conv(
                3,
                pool.binding(self.a),
                ref_b,
                pool.binding_range(zz, wb * cw, wb * cw)?,
            )?);
            // 1×1 head: W_out (3 × w) · h (w × cells) → the head slice of `zz`.
            d.push(mm_dispatch(
                ctx,
                pool,
                "navpred_out",
                self.u_out,
                &self.mm_out,
                1,
                MatmulOperands {
                    a: pool.binding(self.out.0),
                    b: pool.binding_range(zz, wb * cw, wb * cw)?,
                    c: pool.binding_range(zz, 2 * wb * cw, 3 * cw)?,
                    bias: pool.binding(self.out.1),
                    gamma: ones_b(),
                    half_b: false,
                },
            )?);
            d.push(
                up_k.dispatch(ctx)
                    .label("navpred_upsample")
                    .uniform("up", pool.uniform_binding(self.uu))
                    .storage("x", pool.binding_range(zz, 2 * wb * cw, 3 * cw)?)
                    .storage("y", pool.binding(o))
                    .build(crate::gpu::flat_groups(3 * n * n))?,
            );
        }
        Ok(d)
    }
}

//! GPU versions of the heads, over a pool (standalone for now; the single-submission navigator
//! will declare them on its own pool). Checked against the CPU twins in [`crate::heads`].
//!
//! Navigation predictor layout trick: the recurrent state lives in one tensor
//! `zz = [f (w ch) | h (w ch) | out (3 ch)]` at the refinement resolution, so the refinement conv
//! reads `[f, h, prev]` as its first `2w + 1` channels without any concatenation, and the 1×1 head
//! conv writes `[prev, heading]` straight into place; `ref_b` adds into `h` (residual epilogue).

use crate::error::{Error, Result};
use crate::gpu::{
    Bound, Declared, Dispatch, GpuContext, Pool, PoolBuilder, TensorId, UniformId, pool::FOREVER,
    submit_and_read,
};
use crate::heads::HeadsWeights;
use crate::nn::conv2d::{Conv2dParams, SHADER as CONV, UpsampleParams};
use crate::nn::matmul::{MatmulOperands, dispatch as mm_dispatch};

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
        use crate::nn::matmul::{Epilogue, MatmulParams};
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
        let kk = |p: &Conv2dParams| p.cin * p.k * p.k;
        let npx = |p: &Conv2dParams| p.ho * p.wo;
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
        let bind = move |ctx: &GpuContext, pool: &Pool| -> Result<Vec<Dispatch>> {
            for (id, data) in &weights {
                pool.write(ctx, *id, data)?;
            }
            pool.write(ctx, ones, &vec![1.0f32; ones_len])?;
            for ((cp, mp), (uc, um)) in convs.iter().zip(&uconv) {
                pool.write_uniform(ctx, *uc, cp);
                pool.write_uniform(ctx, *um, mp);
            }
            pool.write_uniform(ctx, u_out, &mm_out);
            let up = UpsampleParams {
                c: 3,
                h: n2,
                w: n2,
                ho: n,
                wo: n,
                ..Default::default()
            };
            pool.write_uniform(ctx, uu, &up);
            let im_pl = ctx.pipeline(&CONV, "im2col_t")?;
            let up_pl = ctx.pipeline(&CONV, "upsample")?;
            let ones_b = || pool.binding(ones);
            let conv = |i: usize,
                        x: wgpu::BindingResource<'_>,
                        (wi, bi): (TensorId, TensorId),
                        y: wgpu::BindingResource<'_>|
             -> Result<[Dispatch; 2]> {
                let (cp, mp) = &convs[i];
                let (uc, um) = uconv[i];
                let bg = ctx.bind_group(
                    "navpred im2col",
                    &im_pl,
                    vec![
                        (0, pool.uniform_binding(uc)),
                        (1, x),
                        (4, pool.binding(cols)),
                    ],
                )?;
                let im = Dispatch {
                    label: "navpred_im2col",
                    pipeline: im_pl.clone(),
                    bind_group: bg,
                    workgroups: crate::gpu::flat_groups(kk(cp) * npx(cp)),
                };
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
                        b: pool.binding(cols),
                        c: y,
                        bias: pool.binding(bi),
                        gamma: ones_b(),
                        half_b: false,
                    },
                )?;
                Ok([im, mm])
            };
            let mut d = Vec::new();
            d.extend(conv(0, pool.binding(input), conv1, pool.binding(f1))?);
            d.extend(conv(
                1,
                pool.binding(f1),
                conv2,
                pool.binding_range(zz, 0, wb * cw)?,
            )?);
            for &o in &outs {
                d.extend(conv(
                    2,
                    pool.binding_range(zz, 0, (2 * wb + 1) * cw)?,
                    ref_a,
                    pool.binding(a),
                )?);
                d.extend(conv(
                    3,
                    pool.binding(a),
                    ref_b,
                    pool.binding_range(zz, wb * cw, wb * cw)?,
                )?);
                // 1×1 head: W_out (3 × w) · h (w × cells) → the head slice of `zz`.
                d.push(mm_dispatch(
                    ctx,
                    pool,
                    "navpred_out",
                    u_out,
                    &mm_out,
                    1,
                    MatmulOperands {
                        a: pool.binding(out.0),
                        b: pool.binding_range(zz, wb * cw, wb * cw)?,
                        c: pool.binding_range(zz, 2 * wb * cw, 3 * cw)?,
                        bias: pool.binding(out.1),
                        gamma: ones_b(),
                        half_b: false,
                    },
                )?);
                let bg = ctx.bind_group(
                    "navpred upsample",
                    &up_pl,
                    vec![
                        (1, pool.binding_range(zz, 2 * wb * cw, 3 * cw)?),
                        (4, pool.binding(o)),
                        (5, pool.uniform_binding(uu)),
                    ],
                )?;
                d.push(Dispatch {
                    label: "navpred_upsample",
                    pipeline: up_pl.clone(),
                    bind_group: bg,
                    workgroups: crate::gpu::flat_groups(3 * n * n),
                });
            }
            Ok(d)
        };
        Ok(Declared::new(io, Box::new(bind)))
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

/// The generator and the DDPM sampler on the GPU: posterior encoder, conditioning, and all
/// sampling steps in one submission (initial noise, then per step: context row, fc1 + GELU, fc2 +
/// GELU, fc3 → x0 prediction, DDPM update).
///
/// No concatenation either: `fc1([δ, code, c, s_t]) = δ·W_δ + (code·W_code + c·W_c + b) + s_t·W_s`.
/// The middle term is computed once per frame; `s_t·W_s` depends only on the weights and t, so a
/// table of it is built at construction; `W_*` are row ranges of the transposed `fc1` weight
/// (matmul offsets, no copies). The per-step context row is a K = 1 matmul (`1·table[t] + base`).
pub struct GeneratorGpu {
    pool: Pool,
    stage: Bound<GeneratorIo>,
}

/// The generator's tensors in a pool.
#[derive(Clone, Debug)]
pub struct GeneratorIo {
    /// Posterior P (`n × n`; a larger tensor is fine, the first `n²` values are read).
    pub post: TensorId,
    /// `[g_x/10, g_y/10, v, ω]`.
    pub goal_vel: TensorId,
    /// The sampled residuals (`candidates × delta_dim`).
    pub x: TensorId,
    /// The sampler's per-step uniforms (they carry the noise seed).
    pub sampler: SamplerUniforms,
}

/// Side-conditioned candidates on the GPU ([`crate::navigator::sides`]): the posterior's halves
/// (written by an earlier dispatch) and how many candidates each conditions — the last
/// `2 · per_side` of them (at most half each), after those on the whole posterior.
#[derive(Clone, Copy, Debug)]
pub struct SidePosteriors {
    /// P's left half (or P).
    pub left: TensorId,
    /// P's right half (or P).
    pub right: TensorId,
    /// Candidates per side.
    pub per_side: u32,
}

/// One candidate group's rows and tensors in [`GeneratorGpu::declare`].
struct GroupTensors {
    rows: std::ops::Range<u32>,
    post: TensorId,
    code: TensorId,
    base: TensorId,
    ctxrow: TensorId,
}

/// The DDPM sampler's uniform slots; [`SamplerUniforms::set_seed`] rewrites them.
#[derive(Clone, Debug)]
pub struct SamplerUniforms {
    slots: Vec<UniformId>,
    schedule: crate::diffusion::ddpm::DdpmSchedule,
    total: u32,
    dd: u32,
}

impl SamplerUniforms {
    /// Writes the uniforms for noise `seed` (takes effect at the next submission).
    pub fn set_seed(&self, ctx: &GpuContext, pool: &Pool, seed: u64) {
        pool.write_uniform(
            ctx,
            self.slots[0],
            &self.schedule.params(None, self.total, self.dd, seed),
        );
        for i in 0..self.schedule.steps.len() {
            pool.write_uniform(
                ctx,
                self.slots[i + 1],
                &self.schedule.params(Some(i), self.total, self.dd, seed),
            );
        }
    }
}

impl GeneratorGpu {
    /// Builds the generator for `candidates` per frame with `schedule` and noise `seed`, over a
    /// pool of its own.
    pub fn new(
        ctx: &GpuContext,
        heads: &HeadsWeights,
        schedule: &crate::diffusion::ddpm::DdpmSchedule,
        candidates: u32,
        seed: u64,
    ) -> Result<Self> {
        let mut pb = PoolBuilder::new();
        let decl = Self::declare(&mut pb, heads, schedule, candidates, None, None)?;
        pb.readback((candidates as usize * heads.config.delta_dim()) as u64 * 4 + 256);
        let pool = pb.build(ctx)?;
        let stage = decl.bind(ctx, &pool)?;
        let g = Self { pool, stage };
        g.set_seed(ctx, seed);
        Ok(g)
    }

    /// Declares the generator on a shared pool builder. `inputs` = (posterior, goal/velocity)
    /// tensors written by earlier dispatches, or `None` for host-written inputs; `sides`
    /// conditions some candidates on the posterior's halves instead (one posterior code, one
    /// conditioning row and one fc1 per group; fc2, fc3 and the DDPM step stay whole).
    pub fn declare(
        pb: &mut PoolBuilder,
        heads: &HeadsWeights,
        schedule: &crate::diffusion::ddpm::DdpmSchedule,
        candidates: u32,
        inputs: Option<(TensorId, TensorId)>,
        sides: Option<SidePosteriors>,
    ) -> Result<Declared<GeneratorIo>> {
        use crate::diffusion::ddpm::{DdpmStepParams, SHADER as DDPM};
        use crate::nn::matmul::{Epilogue, MatmulParams};
        let c = &heads.config;
        let n = c.bev_size as u32;
        let dd = c.delta_dim() as u32;
        let (hid, post_w, cond_w) = (c.gen_hidden as u32, c.gen_post as u32, c.gen_cond as u32);
        if candidates == 0 {
            return Err(Error::config("generator", "need at least one candidate"));
        }
        let mut uploads: Vec<(TensorId, Vec<f32>)> = Vec::new();
        let mut put = |pb: &mut PoolBuilder, name: &str, data: Vec<f32>| {
            let id = pb.persistent(name.to_string(), data.len() as u64 * 4);
            uploads.push((id, data));
            id
        };
        // Posterior encoder convs (PyTorch layout) and the Linears (transposed).
        let mut convw = Vec::new();
        for i in 0..4 {
            let w = put(
                pb,
                &format!("generator.post.{i}.weight"),
                heads.tensor(&format!("generator.post.{i}.weight")).to_vec(),
            );
            let b = put(
                pb,
                &format!("generator.post.{i}.bias"),
                heads.tensor(&format!("generator.post.{i}.bias")).to_vec(),
            );
            convw.push((w, b));
        }
        let mut lin = |pb: &mut PoolBuilder, name: &str| {
            let (wt, b, _, _) = heads.linear_t(name);
            (
                put(pb, &format!("{name}.wT"), wt.to_vec()),
                put(pb, &format!("{name}.b"), b.to_vec()),
            )
        };
        let post_fc = lin(pb, "generator.post_fc");
        let cond = lin(pb, "generator.cond");
        let fc1 = lin(pb, "generator.fc1");
        let fc2 = lin(pb, "generator.fc2");
        let fc3 = lin(pb, "generator.fc3");
        // s_t·W_s for every sampling step.
        let (w1t, _, _, _) = heads.linear_t("generator.fc1");
        let s_row0 = (dd + post_w + cond_w) as usize;
        let mut table = Vec::with_capacity(schedule.steps.len() * hid as usize);
        for st in &schedule.steps {
            let s = heads.step_vector(st.t);
            let mut row = vec![0.0f32; hid as usize];
            crate::nn::matmul::linear_cpu(
                &s,
                &w1t[s_row0 * hid as usize..],
                None,
                1,
                hid as usize,
                s.len(),
                &mut row,
            );
            table.extend(row);
        }
        let steps = schedule.steps.len() as u32;
        let table = put(pb, "generator.step_table", table);
        let ones = put(
            pb,
            "generator.ones",
            vec![1.0; hid.max(post_w).max(cond_w) as usize],
        );
        let (post, gv) = match inputs {
            Some(t) => t,
            None => (
                pb.input("generator.posterior", (n * n) as u64 * 4, FOREVER),
                pb.input("generator.goal_vel", 16, FOREVER),
            ),
        };
        let sizes = [n.div_ceil(2), n.div_ceil(4), n.div_ceil(8), n.div_ceil(16)];
        let chans = [16u32, 32, 64, 64];
        let feats: Vec<TensorId> = (0..4)
            .map(|i| {
                pb.activation(
                    format!("generator.post{i}"),
                    (chans[i] * sizes[i] * sizes[i]) as u64 * 4,
                    0,
                    FOREVER,
                )
            })
            .collect();
        // Candidate groups and the posterior each reads: all on P, or P then its two halves.
        let per_side = sides.map_or(0, |s| s.per_side);
        let group_post: Vec<(std::ops::Range<u32>, TensorId)> =
            crate::navigator::sides::groups(candidates, per_side)
                .into_iter()
                .filter(|(r, _)| !r.is_empty())
                .map(|(r, side)| {
                    let t = match (side, sides) {
                        (Some(crate::navigator::sides::Side::Left), Some(s)) => s.left,
                        (Some(crate::navigator::sides::Side::Right), Some(s)) => s.right,
                        _ => post,
                    };
                    (r, t)
                })
                .collect();
        let cvec = pb.activation("generator.cond_vec", cond_w as u64 * 4, 0, FOREVER);
        // Per group: its posterior code, its conditioning row (code·W_code + c·W_c + b) and the
        // step's context row.
        let groups: Vec<GroupTensors> = group_post
            .iter()
            .enumerate()
            .map(|(g, (rows, p))| GroupTensors {
                rows: rows.clone(),
                post: *p,
                code: pb.activation(format!("generator.code{g}"), post_w as u64 * 4, 0, FOREVER),
                base: pb.activation(format!("generator.base{g}"), hid as u64 * 4, 0, FOREVER),
                ctxrow: pb.activation(format!("generator.ctx{g}"), hid as u64 * 4, 0, FOREVER),
            })
            .collect();
        let x = pb.activation("generator.x", (candidates * dd) as u64 * 4, 0, FOREVER);
        let h1 = pb.activation("generator.h1", (candidates * hid) as u64 * 4, 0, FOREVER);
        let h2 = pb.activation("generator.h2", (candidates * hid) as u64 * 4, 0, FOREVER);
        let x0 = pb.activation("generator.x0", (candidates * dd) as u64 * 4, 0, FOREVER);
        // Uniform slots.
        let conv_p: Vec<Conv2dParams> = (0..4)
            .map(|i| {
                let (cin, h) = if i == 0 {
                    (1, n)
                } else {
                    (chans[i - 1], sizes[i - 1])
                };
                Conv2dParams::new(cin, chans[i], h, h, 3, 2, 1, true)
            })
            .collect::<Result<_>>()?;
        let conv_u: Vec<UniformId> = (0..4)
            .map(|_| pb.uniform::<Conv2dParams>("generator.conv"))
            .collect();
        let flat_in = chans[3] * sizes[3] * sizes[3];
        let dense = MatmulParams::dense;
        let mm_post = MatmulParams {
            has_bias: 1,
            ..dense(1, post_w, flat_in)
        };
        let mm_cond = MatmulParams {
            has_bias: 1,
            ..dense(1, cond_w, 4)
        };
        // base = code·W_code + b1, then += c·W_c (residual epilogue with γ = 1).
        let mm_base = MatmulParams {
            has_bias: 1,
            off_b: dd * hid,
            ..dense(1, hid, post_w)
        };
        let mm_base_c = MatmulParams {
            epilogue: Epilogue::ScaledResidual as u32,
            off_b: (dd + post_w) * hid,
            ..dense(1, hid, cond_w)
        };
        // fc1 per group: its rows of x and h1, its context row as the bias.
        let fc1_u: Vec<(MatmulParams, UniformId)> = groups
            .iter()
            .map(|g| {
                (
                    MatmulParams {
                        has_bias: 1,
                        epilogue: Epilogue::Gelu as u32,
                        off_a: g.rows.start * dd,
                        off_c: g.rows.start * hid,
                        ..dense(g.rows.len() as u32, hid, dd)
                    },
                    pb.uniform::<MatmulParams>("generator.fc1"),
                )
            })
            .collect();
        let mm_fc2 = MatmulParams {
            has_bias: 1,
            epilogue: Epilogue::Gelu as u32,
            ..dense(candidates, hid, hid)
        };
        let mm_fc3 = MatmulParams {
            has_bias: 1,
            ..dense(candidates, dd, hid)
        };
        let fixed: Vec<(MatmulParams, UniformId)> =
            [mm_post, mm_cond, mm_base, mm_base_c, mm_fc2, mm_fc3]
                .into_iter()
                .map(|p| (p, pb.uniform::<MatmulParams>("generator.mm")))
                .collect();
        let ctx_u: Vec<(MatmulParams, UniformId)> = (0..steps)
            .map(|i| {
                (
                    MatmulParams {
                        has_bias: 1,
                        off_b: i * hid,
                        ..dense(1, hid, 1)
                    },
                    pb.uniform::<MatmulParams>("generator.ctx"),
                )
            })
            .collect();
        let ddpm_u: Vec<UniformId> = (0..=steps)
            .map(|_| pb.uniform::<DdpmStepParams>("generator.ddpm"))
            .collect();
        let io = GeneratorIo {
            post,
            goal_vel: gv,
            x,
            sampler: SamplerUniforms {
                slots: ddpm_u.clone(),
                schedule: schedule.clone(),
                total: candidates * dd,
                dd,
            },
        };
        let bind = move |ctx: &GpuContext, pool: &Pool| -> Result<Vec<Dispatch>> {
            for (id, d) in &uploads {
                pool.write(ctx, *id, d)?;
            }
            for (p, u) in conv_p.iter().zip(&conv_u) {
                pool.write_uniform(ctx, *u, p);
            }
            for (p, u) in fixed.iter().chain(&ctx_u).chain(&fc1_u) {
                pool.write_uniform(ctx, *u, p);
            }
            let total = candidates * dd;
            let conv_pl = ctx.pipeline(&CONV, "conv2d")?;
            let init_pl = ctx.pipeline(&DDPM, "ddpm_init")?;
            let step_pl = ctx.pipeline(&DDPM, "ddpm_step")?;
            let b = |id: TensorId| pool.binding(id);
            let mm = |(p, u): &(MatmulParams, UniformId),
                      a: TensorId,
                      bm: TensorId,
                      cm: TensorId,
                      bias: TensorId,
                      gamma: TensorId,
                      batches: u32|
             -> Result<Dispatch> {
                let ops = MatmulOperands {
                    a: b(a),
                    b: b(bm),
                    c: b(cm),
                    bias: b(bias),
                    gamma: b(gamma),
                    half_b: false,
                };
                mm_dispatch(ctx, pool, "generator_matmul", *u, p, batches, ops)
            };
            let mut d = Vec::new();
            d.push(mm(&fixed[1], gv, cond.0, cvec, cond.1, ones, 1)?);
            // Each group's posterior through the encoder (the feature maps are reused in turn),
            // then its conditioning row.
            for g in &groups {
                let mut src = g.post;
                for i in 0..4 {
                    let bg = ctx.bind_group(
                        "generator conv",
                        &conv_pl,
                        vec![
                            (0, pool.uniform_binding(conv_u[i])),
                            (1, b(src)),
                            (2, b(convw[i].0)),
                            (3, b(convw[i].1)),
                            (4, b(feats[i])),
                        ],
                    )?;
                    let p = &conv_p[i];
                    d.push(Dispatch {
                        label: "generator_conv",
                        pipeline: conv_pl.clone(),
                        bind_group: bg,
                        workgroups: crate::gpu::flat_groups(p.cout * p.ho * p.wo),
                    });
                    src = feats[i];
                }
                d.push(mm(
                    &fixed[0], feats[3], post_fc.0, g.code, post_fc.1, ones, 1,
                )?);
                d.push(mm(&fixed[2], g.code, fc1.0, g.base, fc1.1, ones, 1)?);
                d.push(mm(&fixed[3], cvec, fc1.0, g.base, fc1.1, ones, 1)?);
            }
            let bg = ctx.bind_group(
                "ddpm_init",
                &init_pl,
                vec![(0, pool.uniform_binding(ddpm_u[0])), (1, b(x))],
            )?;
            d.push(Dispatch {
                label: "ddpm_init",
                pipeline: init_pl,
                bind_group: bg,
                workgroups: crate::gpu::flat_groups(total),
            });
            for i in 0..steps as usize {
                for (g, f) in groups.iter().zip(&fc1_u) {
                    d.push(mm(&ctx_u[i], ones, table, g.ctxrow, g.base, ones, 1)?);
                    d.push(mm(f, x, fc1.0, h1, g.ctxrow, ones, 1)?);
                }
                d.push(mm(&fixed[4], h1, fc2.0, h2, fc2.1, ones, 1)?);
                d.push(mm(&fixed[5], h2, fc3.0, x0, fc3.1, ones, 1)?);
                let bg = ctx.bind_group(
                    "ddpm_step",
                    &step_pl,
                    vec![
                        (0, pool.uniform_binding(ddpm_u[i + 1])),
                        (1, b(x)),
                        (2, b(x0)),
                    ],
                )?;
                d.push(Dispatch {
                    label: "ddpm_step",
                    pipeline: step_pl.clone(),
                    bind_group: bg,
                    workgroups: crate::gpu::flat_groups(total),
                });
            }
            Ok(d)
        };
        Ok(Declared::new(io, Box::new(bind)))
    }

    /// Changes the noise seed (rewrites the sampler's uniforms; takes effect at the next sample).
    pub fn set_seed(&self, ctx: &GpuContext, seed: u64) {
        self.stage.io.sampler.set_seed(ctx, &self.pool, seed);
    }

    /// Samples the residuals (`candidates × delta_dim`) for posterior `p` (`n × n`), goal `g_t`
    /// and velocity.
    pub fn sample(
        &self,
        ctx: &GpuContext,
        p: &[f32],
        goal: [f32; 2],
        vel: [f32; 2],
    ) -> Result<Vec<f32>> {
        let io = &self.stage.io;
        self.pool.write(ctx, io.post, p)?;
        self.pool.write(
            ctx,
            io.goal_vel,
            &[goal[0] / 10.0, goal[1] / 10.0, vel[0], vel[1]],
        )?;
        let r = submit_and_read(
            ctx,
            &self.pool,
            |_| {},
            &self.stage.dispatches,
            None,
            &[io.x],
        )?;
        Ok(bytemuck::cast_slice(&r.outputs[0]).to_vec())
    }
}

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
    source: include_str!("../../shaders/heads.wgsl"),
    prelude: &[
        <HeadsGlueParams as crate::gpu::GpuStruct>::WGSL,
        crate::gpu::GELU_WGSL,
    ],
    specialise: &[],
    f16: false,
};

/// The egress head on the GPU for a `gh × gw` patch grid, over its own pool.
pub struct EgressGpu {
    pool: Pool,
    stage: Bound<EgressIo>,
    n: usize,
}

/// The egress head's tensors in a pool.
#[derive(Clone, Copy, Debug)]
pub struct EgressIo {
    /// Patch tokens (`n × token_dim`): the encoder's output or a host-written input.
    pub tokens: TensorId,
    /// Goal features (host-written).
    pub goal_feat: TensorId,
    /// Per-patch features (host-written).
    pub patch_feat: TensorId,
    /// Logits over the patches.
    pub logits: TensorId,
}

impl EgressGpu {
    /// Uploads the weights and records the dispatches over a pool of its own.
    pub fn new(ctx: &GpuContext, heads: &HeadsWeights, gh: usize, gw: usize) -> Result<Self> {
        let mut pb = PoolBuilder::new();
        let decl = Self::declare(&mut pb, heads, gh, gw, None)?;
        pb.readback((gh * gw) as u64 * 4 + 256);
        let pool = pb.build(ctx)?;
        let stage = decl.bind(ctx, &pool)?;
        Ok(Self {
            pool,
            stage,
            n: gh * gw,
        })
    }

    /// Declares the head on a shared pool builder; `tokens` is an existing tensor of patch tokens
    /// (e.g. the encoder's output) or `None` for a host-written input.
    pub fn declare(
        pb: &mut PoolBuilder,
        heads: &HeadsWeights,
        gh: usize,
        gw: usize,
        tokens: Option<TensorId>,
    ) -> Result<Declared<EgressIo>> {
        use crate::nn::matmul::{Epilogue, MatmulParams};
        let c = &heads.config;
        let n = (gh * gw) as u32;
        let (w, hd) = (c.egress_width as u32, c.egress_hidden as u32);
        if n == 0 {
            return Err(Error::config("egress", "empty patch grid"));
        }
        let mut uploads: Vec<(TensorId, Vec<f32>)> = Vec::new();
        let mut put = |pb: &mut PoolBuilder, name: String, data: Vec<f32>| {
            let id = pb.persistent(name, data.len() as u64 * 4);
            uploads.push((id, data));
            id
        };
        let mut lin = |pb: &mut PoolBuilder, name: &str| {
            let (wt, b, _, _) = heads.linear_t(name);
            (
                put(pb, format!("{name}.wT"), wt.to_vec()),
                put(pb, format!("{name}.b"), b.to_vec()),
            )
        };
        let tp = lin(pb, "egress.token_proj");
        let geo = lin(pb, "egress.geo_proj");
        let f1 = lin(pb, "egress.film1");
        let f2 = lin(pb, "egress.film2");
        let pw = lin(pb, "egress.pw");
        let h1 = lin(pb, "egress.head1");
        let h2 = lin(pb, "egress.head2");
        let dw_w = put(
            pb,
            "egress.dw.weight".into(),
            heads.tensor("egress.dw.weight").to_vec(),
        );
        let dw_b = put(
            pb,
            "egress.dw.bias".into(),
            heads.tensor("egress.dw.bias").to_vec(),
        );
        let ones = put(pb, "egress.ones".into(), vec![1.0; w as usize]);
        let f = |v: u32| v as u64 * 4;
        let tokens =
            tokens.unwrap_or_else(|| pb.input("egress.tokens", f(n * c.token_dim as u32), FOREVER));
        let goal_feat = pb.input("egress.goal_feat", f(c.goal_features as u32), FOREVER);
        let patch_feat = pb.input("egress.patch_feat", f(n * c.patch_features as u32), FOREVER);
        let x = pb.activation("egress.x", f(n * w), 0, FOREVER);
        let xc = pb.activation("egress.xc", f(n * w), 0, FOREVER);
        let dwo = pb.activation("egress.dw_out", f(n * w), 0, FOREVER);
        let fa = pb.activation("egress.film_hidden", f(64), 0, FOREVER);
        let film = pb.activation("egress.film", f(2 * w), 0, FOREVER);
        let y = pb.activation("egress.pw_out", f(n * w), 0, FOREVER);
        let q = pb.activation("egress.hidden", f(n * hd), 0, FOREVER);
        let logits = pb.activation("egress.logits", f(n), 0, FOREVER);
        let dense = MatmulParams::dense;
        let gelu = Epilogue::Gelu as u32;
        let mms = [
            MatmulParams {
                has_bias: 1,
                ..dense(n, w, c.token_dim as u32)
            },
            MatmulParams {
                has_bias: 1,
                epilogue: Epilogue::ScaledResidual as u32,
                ..dense(n, w, c.patch_features as u32)
            },
            MatmulParams {
                has_bias: 1,
                epilogue: gelu,
                ..dense(1, 64, c.goal_features as u32)
            },
            MatmulParams {
                has_bias: 1,
                ..dense(1, 2 * w, 64)
            },
            MatmulParams {
                has_bias: 1,
                epilogue: gelu,
                ..dense(n, w, w)
            },
            MatmulParams {
                has_bias: 1,
                epilogue: gelu,
                ..dense(n, hd, w)
            },
            MatmulParams {
                has_bias: 1,
                ..dense(n, 1, hd)
            },
        ];
        let mm_u: Vec<UniformId> = mms
            .iter()
            .map(|_| pb.uniform::<MatmulParams>("egress.mm"))
            .collect();
        let glue_u = pb.uniform::<HeadsGlueParams>("egress.glue");
        let conv_u = pb.uniform::<Conv2dParams>("egress.dw");
        let dwp = Conv2dParams::new(w, w, gh as u32, gw as u32, 3, 1, w, false)?;
        let io = EgressIo {
            tokens,
            goal_feat,
            patch_feat,
            logits,
        };
        let bind = move |ctx: &GpuContext, pool: &Pool| -> Result<Vec<Dispatch>> {
            for (id, d) in &uploads {
                pool.write(ctx, *id, d)?;
            }
            for (p, u) in mms.iter().zip(&mm_u) {
                pool.write_uniform(ctx, *u, p);
            }
            pool.write_uniform(
                ctx,
                glue_u,
                &HeadsGlueParams {
                    n,
                    w,
                    ..Default::default()
                },
            );
            pool.write_uniform(ctx, conv_u, &dwp);
            let b = |id: TensorId| pool.binding(id);
            let mm = |i: usize,
                      a: TensorId,
                      (wt, bias): (TensorId, TensorId),
                      cm: TensorId|
             -> Result<Dispatch> {
                let ops = MatmulOperands {
                    a: b(a),
                    b: b(wt),
                    c: b(cm),
                    bias: b(bias),
                    gamma: b(ones),
                    half_b: false,
                };
                mm_dispatch(ctx, pool, "egress_matmul", mm_u[i], &mms[i], 1, ops)
            };
            let glue =
                |entry: &'static str, film_t: TensorId, xc_t: TensorId| -> Result<Dispatch> {
                    let pl = ctx.pipeline(&SHADER, entry)?;
                    let mut res = vec![(0, pool.uniform_binding(glue_u)), (1, b(x)), (3, b(xc_t))];
                    if entry == "film_gelu" {
                        res.push((2, b(film_t)));
                    }
                    let bg = ctx.bind_group(entry, &pl, res)?;
                    Ok(Dispatch {
                        label: entry,
                        pipeline: pl,
                        bind_group: bg,
                        workgroups: crate::gpu::flat_groups(n * w),
                    })
                };
            let conv_pl = ctx.pipeline(&CONV, "conv2d")?;
            let dw_bg = ctx.bind_group(
                "egress dw",
                &conv_pl,
                vec![
                    (0, pool.uniform_binding(conv_u)),
                    (1, b(xc)),
                    (2, b(dw_w)),
                    (3, b(dw_b)),
                    (4, b(dwo)),
                ],
            )?;
            Ok(vec![
                mm(0, tokens, tp, x)?,
                mm(1, patch_feat, geo, x)?,
                mm(2, goal_feat, f1, fa)?,
                mm(3, fa, f2, film)?,
                glue("film_gelu", film, xc)?,
                Dispatch {
                    label: "egress_dw",
                    pipeline: conv_pl,
                    bind_group: dw_bg,
                    workgroups: crate::gpu::flat_groups(n * w),
                },
                glue("add_transposed", film, dwo)?,
                mm(4, x, pw, y)?,
                mm(5, y, h1, q)?,
                mm(6, q, h2, logits)?,
            ])
        };
        Ok(Declared::new(io, Box::new(bind)))
    }

    /// Logits over the patch grid (see [`HeadsWeights::egress`]).
    pub fn run(
        &self,
        ctx: &GpuContext,
        tokens: &[f32],
        goal_feat: &[f32],
        patch_feat: &[f32],
    ) -> Result<Vec<f32>> {
        let io = self.stage.io;
        self.pool.write(ctx, io.tokens, tokens)?;
        self.pool.write(ctx, io.goal_feat, goal_feat)?;
        self.pool.write(ctx, io.patch_feat, patch_feat)?;
        let r = submit_and_read(
            ctx,
            &self.pool,
            |_| {},
            &self.stage.dispatches,
            None,
            &[io.logits],
        )?;
        let v: Vec<f32> = bytemuck::cast_slice(&r.outputs[0]).to_vec();
        Ok(v[..self.n].to_vec())
    }
}

//! The generator and the DDPM sampler on the GPU.

use crate::error::{Error, Result};
use crate::gpu::{
    Bound, Declared, Dispatch, GpuContext, Pool, PoolBuilder, TensorId, UniformId, pool::FOREVER,
    submit_and_read,
};
use crate::heads::HeadsWeights;
use crate::nn::conv2d::{Conv2dParams, SHADER as CONV};
use crate::nn::matmul::{Epilogue, MatmulOperands, MatmulParams, dispatch as mm_dispatch};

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
        use crate::diffusion::ddpm::DdpmStepParams;

        let c = &heads.config;
        let n = c.bev_size as u32;
        let dd = c.delta_dim() as u32;
        let (hid, post_w, cond_w) = (c.gen_hidden as u32, c.gen_post as u32, c.gen_cond as u32);
        if candidates == 0 {
            return Err(Error::config("generator", "need at least one candidate"));
        }
        let weights = GeneratorWeights::declare(pb, heads, schedule);
        let steps = schedule.steps.len() as u32;
        let (post, gv) = match inputs {
            Some(t) => t,
            None => (
                pb.input("generator.posterior", (n * n) as u64 * 4, FOREVER),
                pb.input("generator.goal_vel", 16, FOREVER),
            ),
        };
        let sizes = [n.div_ceil(2), n.div_ceil(4), n.div_ceil(8), n.div_ceil(16)];
        let chans = [16u32, 32, 64, 64];
        let feats = declare_features(pb, chans, sizes);
        let cvec = pb.activation("generator.cond_vec", cond_w as u64 * 4, 0, FOREVER);
        let groups = declare_groups(pb, candidates, sides, post, post_w, hid);
        let x = pb.activation("generator.x", (candidates * dd) as u64 * 4, 0, FOREVER);
        let h1 = pb.activation("generator.h1", (candidates * hid) as u64 * 4, 0, FOREVER);
        let h2 = pb.activation("generator.h2", (candidates * hid) as u64 * 4, 0, FOREVER);
        let x0 = pb.activation("generator.x0", (candidates * dd) as u64 * 4, 0, FOREVER);
        // Uniform slots.
        let conv_p = encoder_convs(n, chans, sizes)?;
        let conv_u: Vec<UniformId> = (0..4)
            .map(|_| pb.uniform::<Conv2dParams>("generator.conv"))
            .collect();
        let dense = MatmulParams::dense;
        let [mm_post, mm_cond, mm_base, mm_base_c] =
            conditioning_matmuls(chans[3] * sizes[3] * sizes[3], post_w, cond_w, hid, dd);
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
        let ctx_u = context_matmuls(pb, steps, hid);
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
        let plan = GeneratorPlan {
            weights,
            groups,
            goal_vel: gv,
            feats,
            cvec,
            x,
            h1,
            h2,
            x0,
            conv_p,
            conv_u,
            fixed,
            ctx_u,
            fc1_u,
            ddpm_u,
            candidates,
            dd,
        };
        Ok(Declared::new(
            io,
            Box::new(move |ctx, pool| plan.bind(ctx, pool)),
        ))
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

/// What the generator's dispatches bind, from `declare` to `bind`.
struct GeneratorPlan {
    weights: GeneratorWeights,
    groups: Vec<GroupTensors>,
    goal_vel: TensorId,
    feats: Vec<TensorId>,
    cvec: TensorId,
    x: TensorId,
    h1: TensorId,
    h2: TensorId,
    x0: TensorId,
    conv_p: Vec<Conv2dParams>,
    conv_u: Vec<UniformId>,
    /// post_fc, cond, base, base += c·W_c, fc2, fc3.
    fixed: Vec<(crate::nn::matmul::MatmulParams, UniformId)>,
    ctx_u: Vec<(crate::nn::matmul::MatmulParams, UniformId)>,
    fc1_u: Vec<(crate::nn::matmul::MatmulParams, UniformId)>,
    ddpm_u: Vec<UniformId>,
    candidates: u32,
    dd: u32,
}

impl GeneratorPlan {
    /// Writes the weights and uniforms and records the dispatches: the conditioning, per group
    /// its posterior through the encoder and its conditioning row, then the DDPM steps.
    fn bind(self, ctx: &GpuContext, pool: &Pool) -> Result<Vec<Dispatch>> {
        use crate::diffusion::ddpm::SHADER as DDPM;
        use crate::nn::matmul::MatmulParams;
        let GeneratorPlan {
            weights:
                GeneratorWeights {
                    uploads,
                    convw,
                    post_fc,
                    cond,
                    fc1,
                    fc2,
                    fc3,
                    table,
                    ones,
                },
            groups,
            goal_vel: gv,
            feats,
            cvec,
            x,
            h1,
            h2,
            x0,
            conv_p,
            conv_u,
            fixed,
            ctx_u,
            fc1_u,
            ddpm_u,
            candidates,
            dd,
        } = self;
        let steps = ctx_u.len();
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
        let conv_k = ctx.kernel(&CONV, "conv2d")?;
        let step_k = ctx.kernel(&DDPM, "ddpm_step")?;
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
                let p = &conv_p[i];
                d.push(
                    conv_k
                        .dispatch(ctx)
                        .label("generator_conv")
                        .uniform("p", pool.uniform_binding(conv_u[i]))
                        .storage("x", b(src))
                        .storage("wt", b(convw[i].0))
                        .storage("bias", b(convw[i].1))
                        .storage("y", b(feats[i]))
                        .build(crate::gpu::flat_groups(p.cout * p.ho * p.wo))?,
                );
                src = feats[i];
            }
            d.push(mm(
                &fixed[0], feats[3], post_fc.0, g.code, post_fc.1, ones, 1,
            )?);
            d.push(mm(&fixed[2], g.code, fc1.0, g.base, fc1.1, ones, 1)?);
            d.push(mm(&fixed[3], cvec, fc1.0, g.base, fc1.1, ones, 1)?);
        }
        d.push(
            ctx.kernel(&DDPM, "ddpm_init")?
                .dispatch(ctx)
                .uniform("p", pool.uniform_binding(ddpm_u[0]))
                .storage("x", b(x))
                .build(crate::gpu::flat_groups(total))?,
        );
        for i in 0..steps {
            for (g, f) in groups.iter().zip(&fc1_u) {
                d.push(mm(&ctx_u[i], ones, table, g.ctxrow, g.base, ones, 1)?);
                d.push(mm(f, x, fc1.0, h1, g.ctxrow, ones, 1)?);
            }
            d.push(mm(&fixed[4], h1, fc2.0, h2, fc2.1, ones, 1)?);
            d.push(mm(&fixed[5], h2, fc3.0, x0, fc3.1, ones, 1)?);
            d.push(
                step_k
                    .dispatch(ctx)
                    .uniform("p", pool.uniform_binding(ddpm_u[i + 1]))
                    .storage("x", b(x))
                    .storage("x0", b(x0))
                    .build(crate::gpu::flat_groups(total))?,
            );
        }
        Ok(d)
    }
}

/// The generator's weights in the pool: the posterior encoder's convolutions, the Linears
/// (transposed), the per-step table of `s_t·W_s` and a row of ones; `uploads` writes them.
struct GeneratorWeights {
    uploads: Vec<(TensorId, Vec<f32>)>,
    convw: Vec<(TensorId, TensorId)>,
    post_fc: (TensorId, TensorId),
    cond: (TensorId, TensorId),
    fc1: (TensorId, TensorId),
    fc2: (TensorId, TensorId),
    fc3: (TensorId, TensorId),
    table: TensorId,
    ones: TensorId,
}

impl GeneratorWeights {
    fn declare(
        pb: &mut PoolBuilder,
        heads: &HeadsWeights,
        schedule: &crate::diffusion::ddpm::DdpmSchedule,
    ) -> Self {
        let c = &heads.config;
        let dd = c.delta_dim() as u32;
        let (hid, post_w, cond_w) = (c.gen_hidden as u32, c.gen_post as u32, c.gen_cond as u32);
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
        let table = put(pb, "generator.step_table", table);
        let ones = put(
            pb,
            "generator.ones",
            vec![1.0; hid.max(post_w).max(cond_w) as usize],
        );
        Self {
            uploads,
            convw,
            post_fc,
            cond,
            fc1,
            fc2,
            fc3,
            table,
            ones,
        }
    }
}

/// The candidate groups and the posterior each reads (all on P, or P then its two halves), each
/// with its posterior code, its conditioning row (code·W_code + c·W_c + b) and the step's
/// context row.
fn declare_groups(
    pb: &mut PoolBuilder,
    candidates: u32,
    sides: Option<SidePosteriors>,
    post: TensorId,
    post_w: u32,
    hid: u32,
) -> Vec<GroupTensors> {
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
    group_post
        .iter()
        .enumerate()
        .map(|(g, (rows, p))| GroupTensors {
            rows: rows.clone(),
            post: *p,
            code: pb.activation(format!("generator.code{g}"), post_w as u64 * 4, 0, FOREVER),
            base: pb.activation(format!("generator.base{g}"), hid as u64 * 4, 0, FOREVER),
            ctxrow: pb.activation(format!("generator.ctx{g}"), hid as u64 * 4, 0, FOREVER),
        })
        .collect()
}

/// The conditioning's matmuls: the posterior code (flattened encoder output → code), the
/// (g_t, v) vector, and the base row = code·W_code + b1, then += c·W_c (residual epilogue with
/// γ = 1).
fn conditioning_matmuls(
    flat_in: u32,
    post_w: u32,
    cond_w: u32,
    hid: u32,
    dd: u32,
) -> [MatmulParams; 4] {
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
    [mm_post, mm_cond, mm_base, mm_base_c]
}

/// The posterior encoder's four stride-2 3×3 convolutions (1 → 16 → 32 → 64 → 64 channels).
fn encoder_convs(n: u32, chans: [u32; 4], sizes: [u32; 4]) -> Result<Vec<Conv2dParams>> {
    (0..4)
        .map(|i| {
            let (cin, h) = if i == 0 {
                (1, n)
            } else {
                (chans[i - 1], sizes[i - 1])
            };
            Conv2dParams::new(cin, chans[i], h, h, 3, 2, 1, true)
        })
        .collect()
}

/// The posterior encoder's feature maps (reused by every candidate group in turn).
fn declare_features(pb: &mut PoolBuilder, chans: [u32; 4], sizes: [u32; 4]) -> Vec<TensorId> {
    (0..4)
        .map(|i| {
            pb.activation(
                format!("generator.post{i}"),
                (chans[i] * sizes[i] * sizes[i]) as u64 * 4,
                0,
                FOREVER,
            )
        })
        .collect()
}

/// Per DDPM step the context row's matmul and its uniform slot: `1 · table[i]` (the step's row
/// of the `s_t·W_s` table) with a group's base row as the bias.
fn context_matmuls(pb: &mut PoolBuilder, steps: u32, hid: u32) -> Vec<(MatmulParams, UniformId)> {
    let dense = MatmulParams::dense;
    (0..steps)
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
        .collect()
}

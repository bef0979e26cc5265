//! The generator and the DDPM sampler on the GPU, recorded on the kernel graph.

use crate::diffusion::ddpm::{DdpmSchedule, DdpmStepParams, SHADER as DDPM};
use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Graph, OpId, Pool, Runner, TensorId, UniformId, View};
use crate::heads::HeadsWeights;
use crate::nn::conv2d::{Conv2dParams, SHADER as CONV};
use crate::nn::matmul::{Epilogue, MatmulArgs, MatmulOp, MatmulParams};

/// The generator and the DDPM sampler on the GPU: posterior encoder, conditioning, and all
/// sampling steps in one submission (initial noise, then per step: context row, fc1 + GELU, fc2 +
/// GELU, fc3 → x0 prediction, DDPM update).
///
/// No concatenation either: `fc1([δ, code, c, s_t]) = δ·W_δ + (code·W_code + c·W_c + b) + s_t·W_s`.
/// The middle term is computed once per frame; `s_t·W_s` depends only on the weights and t, so a
/// table of it is built at construction; `W_*` are row ranges of the transposed `fc1` weight
/// (matmul offsets, no copies). The per-step context row is a K = 1 matmul (`1·table[t] + base`).
pub struct GeneratorGpu {
    runner: Runner,
    sampler: SamplerUniforms,
}

/// The generator's tensors on the graph, and its ops.
#[derive(Clone, Debug)]
pub struct GeneratorIo {
    /// Posterior P (`n × n`; a larger tensor is fine, the first `n²` values are read).
    pub post: TensorId,
    /// `[g_x/10, g_y/10, v, ω]`.
    pub goal_vel: TensorId,
    /// The sampled residuals (`candidates × delta_dim`): an output.
    pub x: TensorId,
    /// The sampler's per-step uniforms (they carry the noise seed).
    pub sampler: SamplerUniforms,
    /// The generator's ops, in recording order.
    pub ops: std::ops::Range<OpId>,
}

/// Side-conditioned candidates on the GPU ([`crate::navigator::sides`]): the posterior's halves
/// (written by an earlier op) and how many candidates each conditions — the last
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

/// One candidate group's rows and tensors in [`GeneratorGpu::declare`], and its fc1.
struct GroupTensors {
    post: TensorId,
    code: TensorId,
    base: TensorId,
    ctxrow: TensorId,
    fc1: MatmulOp,
}

/// The DDPM sampler's uniform slots; [`SamplerUniforms::set_seed`] rewrites them.
#[derive(Clone, Debug)]
pub struct SamplerUniforms {
    slots: Vec<UniformId>,
    schedule: DdpmSchedule,
    total: u32,
    dd: u32,
}

impl SamplerUniforms {
    /// Slot `i` holds the parameters of `ddpm_init` (0) or of step `i − 1`, for `seed`.
    fn params(&self, i: usize, seed: u64) -> DdpmStepParams {
        let step = i.checked_sub(1);
        self.schedule.params(step, self.total, self.dd, seed)
    }

    /// Writes the uniforms for noise `seed` (takes effect at the next submission).
    pub fn set_seed(&self, ctx: &GpuContext, pool: &Pool, seed: u64) {
        for (i, u) in self.slots.iter().enumerate() {
            pool.write_uniform(ctx, *u, &self.params(i, seed));
        }
    }
}

impl GeneratorGpu {
    /// Builds the generator for `candidates` per frame with `schedule` and noise `seed`, over a
    /// graph of its own.
    pub fn new(
        ctx: &GpuContext,
        heads: &HeadsWeights,
        schedule: &DdpmSchedule,
        candidates: u32,
        seed: u64,
    ) -> Result<Self> {
        let mut g = Graph::new();
        let io = Self::declare(&mut g, heads, schedule, candidates, None, None)?;
        let gen_ = Self {
            runner: Runner::new(g, ctx, &[io.post, io.goal_vel], &[io.x])?,
            sampler: io.sampler,
        };
        gen_.set_seed(ctx, seed);
        Ok(gen_)
    }

    /// Records the generator on a graph: the conditioning, per candidate group its posterior
    /// through the encoder and its conditioning row, then the DDPM steps. `inputs` =
    /// (posterior, goal/velocity) tensors written by earlier ops, or `None` for host-written
    /// inputs; `sides` conditions some candidates on the posterior's halves instead (one
    /// posterior code, one conditioning row and one fc1 per group; fc2, fc3 and the DDPM step
    /// stay whole).
    pub fn declare(
        g: &mut Graph,
        heads: &HeadsWeights,
        schedule: &DdpmSchedule,
        candidates: u32,
        inputs: Option<(TensorId, TensorId)>,
        sides: Option<SidePosteriors>,
    ) -> Result<GeneratorIo> {
        let c = &heads.config;
        let n = c.bev_size as u32;
        let dd = c.delta_dim() as u32;
        let (hid, post_w, cond_w) = (c.gen_hidden as u32, c.gen_post as u32, c.gen_cond as u32);
        if candidates == 0 {
            return Err(Error::config("generator", "need at least one candidate"));
        }
        let first = OpId(g.op_count());
        let w = GeneratorWeights::declare(g, heads, schedule)?;
        let steps = schedule.steps.len() as u32;
        let (post, gv) = match inputs {
            Some(t) => t,
            None => (
                g.input("generator.posterior", (n * n) as u64 * 4)?,
                g.input("generator.goal_vel", 16)?,
            ),
        };
        let sizes = [n.div_ceil(2), n.div_ceil(4), n.div_ceil(8), n.div_ceil(16)];
        let chans = [16u32, 32, 64, 64];
        let feats = (0..4)
            .map(|i| {
                let bytes = (chans[i] * sizes[i] * sizes[i]) as u64 * 4;
                g.tensor(&format!("generator.post{i}"), bytes)
            })
            .collect::<Result<Vec<_>>>()?;
        let cvec = g.tensor("generator.cond_vec", cond_w as u64 * 4)?;
        let groups = declare_groups(g, candidates, sides, post, [post_w, hid, dd])?;
        let x = g.output("generator.x", (candidates * dd) as u64 * 4)?;
        let h1 = g.tensor("generator.h1", (candidates * hid) as u64 * 4)?;
        let h2 = g.tensor("generator.h2", (candidates * hid) as u64 * 4)?;
        let x0 = g.tensor("generator.x0", (candidates * dd) as u64 * 4)?;
        let convs = encoder_convs(n, chans, sizes)?
            .into_iter()
            .map(|p| (g.uniform("generator.conv", &p), p))
            .collect::<Vec<_>>();
        let flat_in = chans[3] * sizes[3] * sizes[3];
        let mms =
            GeneratorMatmuls::declare(g, [flat_in, post_w, cond_w, hid, dd], candidates, steps);
        let sampler = SamplerUniforms {
            slots: Vec::new(),
            schedule: schedule.clone(),
            total: candidates * dd,
            dd,
        };
        let slots = (0..=steps as usize)
            .map(|i| g.uniform("generator.ddpm", &sampler.params(i, 0)))
            .collect();
        let sampler = SamplerUniforms { slots, ..sampler };
        let ones: View = w.ones.into();
        let mm = |g: &mut Graph,
                  op: &MatmulOp,
                  a: TensorId,
                  (b, bias): (TensorId, TensorId),
                  c: TensorId| {
            let t = MatmulArgs {
                a: a.into(),
                b: b.into(),
                c: c.into(),
                bias: bias.into(),
                gamma: ones,
                half_b: false,
            };
            op.record(g, t)
        };
        mm(g, &mms.cond, gv, w.cond, cvec)?;
        // Each group's posterior through the encoder (the feature maps are reused in turn),
        // then its conditioning row.
        for gr in &groups {
            let mut src = gr.post;
            for (i, (u, p)) in convs.iter().enumerate() {
                g.op(&CONV, "conv2d")
                    .label("generator_conv")
                    .uniform("p", *u)
                    .bind("x", src)
                    .bind("wt", w.convw[i].0)
                    .bind("bias", w.convw[i].1)
                    .bind("y", feats[i])
                    .dispatch(crate::gpu::flat_groups(p.cout * p.ho * p.wo))?;
                src = feats[i];
            }
            mm(g, &mms.post, feats[3], w.post_fc, gr.code)?;
            mm(g, &mms.base, gr.code, w.fc1, gr.base)?;
            mm(g, &mms.base_c, cvec, w.fc1, gr.base)?;
        }
        let total = candidates * dd;
        g.op(&DDPM, "ddpm_init")
            .uniform("p", sampler.slots[0])
            .bind("x", x)
            .dispatch(crate::gpu::flat_groups(total))?;
        for (i, ctx_op) in mms.ctx.iter().enumerate() {
            for gr in &groups {
                mm(g, ctx_op, w.ones, (w.table, gr.base), gr.ctxrow)?;
                mm(g, &gr.fc1, x, (w.fc1.0, gr.ctxrow), h1)?;
            }
            mm(g, &mms.fc2, h1, w.fc2, h2)?;
            mm(g, &mms.fc3, h2, w.fc3, x0)?;
            g.op(&DDPM, "ddpm_step")
                .uniform("p", sampler.slots[i + 1])
                .bind("x", x)
                .bind("x0", x0)
                .dispatch(crate::gpu::flat_groups(total))?;
        }
        Ok(GeneratorIo {
            post,
            goal_vel: gv,
            x,
            sampler,
            ops: first..OpId(g.op_count()),
        })
    }

    /// Changes the noise seed (rewrites the sampler's uniforms; takes effect at the next sample).
    pub fn set_seed(&self, ctx: &GpuContext, seed: u64) {
        self.sampler.set_seed(ctx, self.runner.pool(), seed);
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
        let gv = [goal[0] / 10.0, goal[1] / 10.0, vel[0], vel[1]];
        let r = self
            .runner
            .run(ctx, &[bytemuck::cast_slice(p), bytemuck::cast_slice(&gv)])?;
        Ok(bytemuck::cast_slice(&r.outputs[0]).to_vec())
    }
}

/// The generator's matmul shapes, each declared once with its uniform: the conditioning
/// (posterior code, (g_t, v) vector, base row and its `c·W_c` term), fc2, fc3, and per DDPM step
/// the context row — `1 · table[i]` (the step's row of the `s_t·W_s` table) with a group's base
/// row as the bias.
struct GeneratorMatmuls {
    post: MatmulOp,
    cond: MatmulOp,
    base: MatmulOp,
    base_c: MatmulOp,
    fc2: MatmulOp,
    fc3: MatmulOp,
    ctx: Vec<MatmulOp>,
}

impl GeneratorMatmuls {
    fn declare(
        g: &mut Graph,
        [flat_in, post_w, cond_w, hid, dd]: [u32; 5],
        candidates: u32,
        steps: u32,
    ) -> Self {
        let op = |g: &mut Graph, p: MatmulParams| MatmulOp::new(g, "generator_matmul", p, 1);
        let [post, cond, base, base_c] =
            conditioning_matmuls(flat_in, post_w, cond_w, hid, dd).map(|p| op(g, p));
        let dense = MatmulParams::dense;
        let fc2 = MatmulParams {
            has_bias: 1,
            epilogue: Epilogue::Gelu as u32,
            ..dense(candidates, hid, hid)
        };
        let fc3 = MatmulParams {
            has_bias: 1,
            ..dense(candidates, dd, hid)
        };
        let ctx = (0..steps)
            .map(|i| {
                let p = MatmulParams {
                    has_bias: 1,
                    off_b: i * hid,
                    ..dense(1, hid, 1)
                };
                op(g, p)
            })
            .collect();
        Self {
            post,
            cond,
            base,
            base_c,
            fc2: op(g, fc2),
            fc3: op(g, fc3),
            ctx,
        }
    }
}

/// The generator's weights as graph tables: the posterior encoder's convolutions, the Linears
/// (transposed), the per-step table of `s_t·W_s` and a row of ones.
struct GeneratorWeights {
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
    fn declare(g: &mut Graph, heads: &HeadsWeights, schedule: &DdpmSchedule) -> Result<Self> {
        let c = &heads.config;
        let dd = c.delta_dim() as u32;
        let (hid, post_w, cond_w) = (c.gen_hidden as u32, c.gen_post as u32, c.gen_cond as u32);
        // Posterior encoder convs (PyTorch layout) and the Linears (transposed).
        let convw = (0..4)
            .map(|i| {
                let (wn, bn) = (
                    format!("generator.post.{i}.weight"),
                    format!("generator.post.{i}.bias"),
                );
                Ok((
                    g.persistent(&wn, heads.tensor(&wn))?,
                    g.persistent(&bn, heads.tensor(&bn))?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let lin = |g: &mut Graph, name: &str| -> Result<(TensorId, TensorId)> {
            let (wt, b, _, _) = heads.linear_t(name);
            Ok((
                g.persistent(&format!("{name}.wT"), wt)?,
                g.persistent(&format!("{name}.b"), b)?,
            ))
        };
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
        let ones = vec![1.0f32; hid.max(post_w).max(cond_w) as usize];
        Ok(Self {
            convw,
            post_fc: lin(g, "generator.post_fc")?,
            cond: lin(g, "generator.cond")?,
            fc1: lin(g, "generator.fc1")?,
            fc2: lin(g, "generator.fc2")?,
            fc3: lin(g, "generator.fc3")?,
            table: g.persistent("generator.step_table", &table)?,
            ones: g.persistent("generator.ones", &ones)?,
        })
    }
}

/// The candidate groups and the posterior each reads (all on P, or P then its two halves), each
/// with its posterior code, its conditioning row (code·W_code + c·W_c + b), the step's context
/// row, and its fc1 (its rows of x and h1, its context row as the bias).
fn declare_groups(
    g: &mut Graph,
    candidates: u32,
    sides: Option<SidePosteriors>,
    post: TensorId,
    [post_w, hid, dd]: [u32; 3],
) -> Result<Vec<GroupTensors>> {
    use crate::navigator::sides::{Side, groups};
    let per_side = sides.map_or(0, |s| s.per_side);
    groups(candidates, per_side)
        .into_iter()
        .filter(|(r, _)| !r.is_empty())
        .enumerate()
        .map(|(k, (rows, side))| {
            let post = match (side, sides) {
                (Some(Side::Left), Some(s)) => s.left,
                (Some(Side::Right), Some(s)) => s.right,
                _ => post,
            };
            let fc1 = MatmulParams {
                has_bias: 1,
                epilogue: Epilogue::Gelu as u32,
                off_a: rows.start * dd,
                off_c: rows.start * hid,
                ..MatmulParams::dense(rows.len() as u32, hid, dd)
            };
            Ok(GroupTensors {
                post,
                code: g.tensor(&format!("generator.code{k}"), post_w as u64 * 4)?,
                base: g.tensor(&format!("generator.base{k}"), hid as u64 * 4)?,
                ctxrow: g.tensor(&format!("generator.ctx{k}"), hid as u64 * 4)?,
                fc1: MatmulOp::new(g, "generator_matmul", fc1, 1),
            })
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

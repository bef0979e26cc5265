//! The egress head on the GPU.

use super::{HeadsGlueParams, SHADER};
use crate::error::{Error, Result};
use crate::gpu::{
    Bound, Declared, Dispatch, GpuContext, Pool, PoolBuilder, TensorId, UniformId, pool::FOREVER,
    submit_and_read,
};
use crate::heads::HeadsWeights;
use crate::nn::conv2d::{Conv2dParams, SHADER as CONV};
use crate::nn::matmul::{Epilogue, MatmulOperands, MatmulParams, dispatch as mm_dispatch};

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
        let c = &heads.config;
        let n = (gh * gw) as u32;
        let (w, hd) = (c.egress_width as u32, c.egress_hidden as u32);
        if n == 0 {
            return Err(Error::config("egress", "empty patch grid"));
        }
        let ew = EgressWeights::declare(pb, heads, w);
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
        let mms = egress_matmuls(c, n, w, hd);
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
            for (id, d) in &ew.uploads {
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
                    gamma: b(ew.ones),
                    half_b: false,
                };
                mm_dispatch(ctx, pool, "egress_matmul", mm_u[i], &mms[i], 1, ops)
            };
            let glue =
                |entry: &'static str, film_t: TensorId, xc_t: TensorId| -> Result<Dispatch> {
                    let k = ctx.kernel(&SHADER, entry)?;
                    let mut d = k
                        .dispatch(ctx)
                        .uniform("p", pool.uniform_binding(glue_u))
                        .storage("x", b(x))
                        .storage("xc", b(xc_t));
                    if k.uses("film") {
                        d = d.storage("film", b(film_t));
                    }
                    d.build(crate::gpu::flat_groups(n * w))
                };
            let dw = ctx
                .kernel(&CONV, "conv2d")?
                .dispatch(ctx)
                .label("egress_dw")
                .uniform("p", pool.uniform_binding(conv_u))
                .storage("x", b(xc))
                .storage("wt", b(ew.dw_w))
                .storage("bias", b(ew.dw_b))
                .storage("y", b(dwo))
                .build(crate::gpu::flat_groups(n * w))?;
            Ok(vec![
                mm(0, tokens, ew.tp, x)?,
                mm(1, patch_feat, ew.geo, x)?,
                mm(2, goal_feat, ew.f1, fa)?,
                mm(3, fa, ew.f2, film)?,
                glue("film_gelu", film, xc)?,
                dw,
                glue("add_transposed", film, dwo)?,
                mm(4, x, ew.pw, y)?,
                mm(5, y, ew.h1, q)?,
                mm(6, q, ew.h2, logits)?,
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

/// The head's seven matmuls in recording order: token and geometry projections (the latter
/// added onto the former), the FiLM MLP on the goal features, the pointwise layer and the two
/// head layers.
fn egress_matmuls(c: &crate::heads::HeadsConfig, n: u32, w: u32, hd: u32) -> [MatmulParams; 7] {
    let dense = MatmulParams::dense;
    let gelu = Epilogue::Gelu as u32;
    [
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
    ]
}

/// The head's weights in the pool (Linears transposed, `(weight, bias)`), the depthwise
/// convolution's, a row of ones, and the data `bind` uploads into them.
struct EgressWeights {
    uploads: Vec<(TensorId, Vec<f32>)>,
    tp: (TensorId, TensorId),
    geo: (TensorId, TensorId),
    f1: (TensorId, TensorId),
    f2: (TensorId, TensorId),
    pw: (TensorId, TensorId),
    h1: (TensorId, TensorId),
    h2: (TensorId, TensorId),
    dw_w: TensorId,
    dw_b: TensorId,
    ones: TensorId,
}

impl EgressWeights {
    fn declare(pb: &mut PoolBuilder, heads: &HeadsWeights, w: u32) -> Self {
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
        Self {
            uploads,
            tp,
            geo,
            f1,
            f2,
            pw,
            h1,
            h2,
            dw_w,
            dw_b,
            ones,
        }
    }
}

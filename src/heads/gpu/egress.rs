//! The egress head on the GPU, recorded on the kernel graph.

use super::{HeadsGlueParams, SHADER};
use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Graph, OpId, Runner, TensorId, View};
use crate::heads::HeadsWeights;
use crate::nn::conv2d::{Conv2dParams, SHADER as CONV};
use crate::nn::matmul::{Epilogue, MatmulArgs, MatmulOp, MatmulParams};

/// The egress head on the GPU for a `gh × gw` patch grid, over a graph of its own.
pub struct EgressGpu {
    runner: Runner,
    n: usize,
}

/// The egress head's tensors on the graph, and its ops.
#[derive(Clone, Debug)]
pub struct EgressIo {
    /// Patch tokens (`n × token_dim`): the encoder's output or a host-written input.
    pub tokens: TensorId,
    /// Goal features (host-written).
    pub goal_feat: TensorId,
    /// Per-patch features (host-written).
    pub patch_feat: TensorId,
    /// Logits over the patches (an output: read back or read by a later stage).
    pub logits: TensorId,
    /// The head's ops, in recording order.
    pub ops: std::ops::Range<OpId>,
}

impl EgressGpu {
    /// Uploads the weights and records the ops over a graph of its own.
    pub fn new(ctx: &GpuContext, heads: &HeadsWeights, gh: usize, gw: usize) -> Result<Self> {
        let mut g = Graph::new();
        let io = Self::declare(&mut g, heads, gh, gw, None)?;
        let inputs = [io.tokens, io.goal_feat, io.patch_feat];
        Ok(Self {
            runner: Runner::new(g, ctx, &inputs, &[io.logits])?,
            n: gh * gw,
        })
    }

    /// Records the head on a graph; `tokens` is an existing tensor of patch tokens (e.g. the
    /// encoder's output) or `None` for a host-written input.
    pub fn declare(
        g: &mut Graph,
        heads: &HeadsWeights,
        gh: usize,
        gw: usize,
        tokens: Option<TensorId>,
    ) -> Result<EgressIo> {
        let c = &heads.config;
        let n = (gh * gw) as u32;
        let (w, hd) = (c.egress_width as u32, c.egress_hidden as u32);
        if n == 0 {
            return Err(Error::config("egress", "empty patch grid"));
        }
        let first = OpId(g.op_count());
        let ew = EgressWeights::declare(g, heads, w)?;
        let f = |v: u32| v as u64 * 4;
        let tokens = match tokens {
            Some(t) => t,
            None => g.input("egress.tokens", f(n * c.token_dim as u32))?,
        };
        let goal_feat = g.input("egress.goal_feat", f(c.goal_features as u32))?;
        let patch_feat = g.input("egress.patch_feat", f(n * c.patch_features as u32))?;
        let x = g.tensor("egress.x", f(n * w))?;
        let xc = g.tensor("egress.xc", f(n * w))?;
        let dwo = g.tensor("egress.dw_out", f(n * w))?;
        let fa = g.tensor("egress.film_hidden", f(64))?;
        let film = g.tensor("egress.film", f(2 * w))?;
        let y = g.tensor("egress.pw_out", f(n * w))?;
        let q = g.tensor("egress.hidden", f(n * hd))?;
        let logits = g.output("egress.logits", f(n))?;
        let mms = egress_matmuls(c, n, w, hd).map(|p| MatmulOp::new(g, "egress_matmul", p, 1));
        let glue_u = g.uniform(
            "egress.glue",
            &HeadsGlueParams {
                n,
                w,
                ..Default::default()
            },
        );
        let dwp = Conv2dParams::new(w, w, gh as u32, gw as u32, 3, 1, w, false)?;
        let conv_u = g.uniform("egress.dw", &dwp);
        let ones: View = ew.ones.into();
        let mm = |g: &mut Graph,
                  i: usize,
                  a: TensorId,
                  (wt, bias): (TensorId, TensorId),
                  cm: TensorId|
         -> Result<OpId> {
            let t = MatmulArgs {
                a: a.into(),
                b: wt.into(),
                c: cm.into(),
                bias: bias.into(),
                gamma: ones,
                half_b: false,
            };
            mms[i].record(g, t)
        };
        mm(g, 0, tokens, ew.tp, x)?;
        mm(g, 1, patch_feat, ew.geo, x)?;
        mm(g, 2, goal_feat, ew.f1, fa)?;
        mm(g, 3, fa, ew.f2, film)?;
        let groups = crate::gpu::flat_groups(n * w);
        g.op(&SHADER, "film_gelu")
            .uniform("p", glue_u)
            .bind("x", x)
            .bind("xc", xc)
            .bind("film", film)
            .dispatch(groups)?;
        g.op(&CONV, "conv2d")
            .label("egress_dw")
            .uniform("p", conv_u)
            .bind("x", xc)
            .bind("wt", ew.dw_w)
            .bind("bias", ew.dw_b)
            .bind("y", dwo)
            .dispatch(groups)?;
        g.op(&SHADER, "add_transposed")
            .uniform("p", glue_u)
            .bind("x", x)
            .bind("xc", dwo)
            .dispatch(groups)?;
        mm(g, 4, x, ew.pw, y)?;
        mm(g, 5, y, ew.h1, q)?;
        mm(g, 6, q, ew.h2, logits)?;
        Ok(EgressIo {
            tokens,
            goal_feat,
            patch_feat,
            logits,
            ops: first..OpId(g.op_count()),
        })
    }

    /// Logits over the patch grid (see [`HeadsWeights::egress`]).
    pub fn run(
        &self,
        ctx: &GpuContext,
        tokens: &[f32],
        goal_feat: &[f32],
        patch_feat: &[f32],
    ) -> Result<Vec<f32>> {
        let inputs = [tokens, goal_feat, patch_feat].map(bytemuck::cast_slice);
        let r = self.runner.run(ctx, &inputs)?;
        let v: &[f32] = bytemuck::cast_slice(&r.outputs[0]);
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

/// The head's weights as graph tables (Linears transposed, `(weight, bias)`), the depthwise
/// convolution's, and a row of ones.
struct EgressWeights {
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
    fn declare(g: &mut Graph, heads: &HeadsWeights, w: u32) -> Result<Self> {
        let lin = |g: &mut Graph, name: &str| -> Result<(TensorId, TensorId)> {
            let (wt, b, _, _) = heads.linear_t(name);
            Ok((
                g.persistent(&format!("{name}.wT"), wt)?,
                g.persistent(&format!("{name}.b"), b)?,
            ))
        };
        Ok(Self {
            tp: lin(g, "egress.token_proj")?,
            geo: lin(g, "egress.geo_proj")?,
            f1: lin(g, "egress.film1")?,
            f2: lin(g, "egress.film2")?,
            pw: lin(g, "egress.pw")?,
            h1: lin(g, "egress.head1")?,
            h2: lin(g, "egress.head2")?,
            dw_w: g.persistent("egress.dw.weight", heads.tensor("egress.dw.weight"))?,
            dw_b: g.persistent("egress.dw.bias", heads.tensor("egress.dw.bias"))?,
            ones: g.persistent("egress.ones", &vec![1.0f32; w as usize])?,
        })
    }
}

//! The navigation predictor on the GPU, recorded on the kernel graph.

use crate::error::{Error, Result};
use crate::gpu::UniformId;
use crate::gpu::{Built, GpuContext, Graph, OpId, TensorId, View};
use crate::heads::HeadsWeights;
use crate::nn::conv2d::{Conv2dParams, SHADER as CONV, UpsampleParams};
use crate::nn::matmul::{Epilogue, MatmulArgs, MatmulOp, MatmulParams};

/// The navigation predictor on the GPU. Each 3×3 convolution is `im2col_t` + the tiled matmul
/// (`W · cols`, per-row bias, GELU or residual epilogue), the 1×1 head a plain matmul on `h`.
pub struct NavPredictorGpu {
    built: Built,
    io: NavPredIo,
    n: usize,
}

/// The navigation predictor's tensors on the graph, and its ops.
#[derive(Clone, Debug)]
pub struct NavPredIo {
    /// Input `5 × n × n`: occupied, observed-free, goal heat-map, the two coordinate channels.
    pub input: TensorId,
    /// The recurrent state `[f | h | out]` at the refinement resolution.
    pub zz: TensorId,
    /// (offset, bytes) of `h` and the head output inside `zz`: cleared before each frame.
    pub state_range: (u64, u64),
    /// Per refinement step `3 × n × n` (route logits, heading cos/sin): outputs.
    pub outs: Vec<TensorId>,
    /// The predictor's ops, in recording order.
    pub ops: std::ops::Range<OpId>,
}

/// Rows of `im2col_t`'s output for a convolution (`cin·k·k`).
fn kk(p: &Conv2dParams) -> u32 {
    p.cin * p.k * p.k
}

/// Output pixels of a convolution.
fn npx(p: &Conv2dParams) -> u32 {
    p.ho * p.wo
}

/// One 3×3 convolution as `im2col_t` into `cols` and `W · cols` (per-row bias) into `y`.
struct ConvOp {
    conv: Conv2dParams,
    u: UniformId,
    mm: MatmulOp,
    w: (TensorId, TensorId),
}

impl ConvOp {
    /// `cin → cout` channels on an `n × n` input; the weights `w` (weight, bias).
    fn new(
        g: &mut Graph,
        [cin, cout, n, stride]: [u32; 4],
        epi: Epilogue,
        w: (TensorId, TensorId),
    ) -> Result<Self> {
        let conv = Conv2dParams::new(cin, cout, n, n, 3, stride, 1, true)?;
        let mm = MatmulParams {
            has_bias: 2,
            epilogue: epi as u32,
            ..MatmulParams::dense(conv.cout, npx(&conv), kk(&conv))
        };
        Ok(Self {
            conv,
            u: g.uniform("navpred.im2col", &conv),
            mm: MatmulOp::new(g, "navpred_matmul", mm, 1),
            w,
        })
    }

    fn cols(&self) -> u32 {
        kk(&self.conv) * npx(&self.conv)
    }

    fn record(&self, g: &mut Graph, x: View, cols: TensorId, y: View, ones: View) -> Result<()> {
        g.op(&CONV, "im2col_t")
            .label("navpred_im2col")
            .uniform("p", self.u)
            .bind("x", x)
            .bind("y", cols)
            .dispatch(crate::gpu::flat_groups(self.cols()))?;
        // W (cout × k·k·cin) · cols (k·k·cin × pixels), per-row bias.
        let t = MatmulArgs {
            a: self.w.0.into(),
            b: cols.into(),
            c: y,
            bias: self.w.1.into(),
            gamma: ones,
            half_b: false,
        };
        self.mm.record(g, t)?;
        Ok(())
    }
}

impl NavPredictorGpu {
    /// Uploads the weights and records the ops over a graph of its own.
    pub fn new(ctx: &GpuContext, heads: &HeadsWeights) -> Result<Self> {
        let mut g = Graph::new();
        let io = Self::declare(&mut g, heads, None)?;
        g.read_back(&io.outs);
        Ok(Self {
            built: g.build(ctx)?,
            io,
            n: heads.config.bev_size,
        })
    }

    /// Records the predictor on a graph: the two strided convolutions, then per refinement step
    /// the two refinement convolutions, the 1×1 head and the upsampling into that step's output.
    /// `input` is a tensor an earlier op writes (`5 × n × n`, e.g. the navigator's `bev_input`),
    /// or `None` for a host-written input.
    pub fn declare(
        g: &mut Graph,
        heads: &HeadsWeights,
        input: Option<TensorId>,
    ) -> Result<NavPredIo> {
        let c = &heads.config;
        let (n, w) = (c.bev_size as u32, c.np_width as u32);
        if !n.is_multiple_of(32) {
            return Err(Error::config(
                "heads.bev_size",
                "the GPU navigation predictor needs a multiple of 32",
            ));
        }
        if c.np_steps == 0 {
            return Err(Error::config("heads", "np_steps is 0"));
        }
        let first = OpId(g.op_count());
        let (n1, n2) = (n / 2, n / 4);
        let cells2 = (n2 * n2) as u64;
        let cw = cells2 * 4; // bytes per channel at the refinement resolution (256-aligned)
        let wb = w as u64;
        let wt = |g: &mut Graph, name: &str| -> Result<(TensorId, TensorId)> {
            let wn = format!("navpred.{name}.weight");
            let bn = format!("navpred.{name}.bias");
            Ok((
                g.persistent(&wn, heads.tensor(&wn))?,
                g.persistent(&bn, heads.tensor(&bn))?,
            ))
        };
        let gelu = Epilogue::Gelu;
        let w1 = wt(g, "conv1")?;
        let conv1 = ConvOp::new(g, [5, 32, n, 2], gelu, w1)?;
        let w2 = wt(g, "conv2")?;
        let conv2 = ConvOp::new(g, [32, w, n1, 2], gelu, w2)?;
        let wa = wt(g, "ref_a")?;
        let ref_a = ConvOp::new(g, [2 * w + 1, w, n2, 1], gelu, wa)?;
        let wb_ = wt(g, "ref_b")?;
        let ref_b = ConvOp::new(g, [w, w, n2, 1], Epilogue::ScaledResidual, wb_)?;
        let out = wt(g, "out")?;
        let ones: View = g
            .persistent("navpred.ones", &vec![1.0f32; (n * n) as usize])?
            .into();
        let input = match input {
            Some(t) => t,
            None => g.input("navpred.input", 5 * (n * n) as u64 * 4)?,
        };
        let f1 = g.tensor("navpred.f1", 32 * (n1 * n1) as u64 * 4)?;
        // `h` and the head output are cleared by the host before the frame: an input.
        let zz = g.input("navpred.zz", (2 * wb + 3) * cw)?;
        let a = g.tensor("navpred.a", wb * cw)?;
        let cols_len = [&conv1, &conv2, &ref_a, &ref_b]
            .iter()
            .map(|op| op.cols())
            .max()
            .unwrap_or(1);
        let cols = g.tensor("navpred.cols", cols_len as u64 * 4)?;
        let outs: Vec<TensorId> = (0..c.np_steps)
            .map(|k| g.output(&format!("navpred.out{k}"), 3 * (n * n) as u64 * 4))
            .collect::<Result<_>>()?;
        // 1×1 head: out[3 × cells] = W_out (3 × w) · h (w × cells).
        let mm_out = MatmulParams {
            has_bias: 2,
            ..MatmulParams::dense(3, cells2 as u32, w)
        };
        let mm_out = MatmulOp::new(g, "navpred_out", mm_out, 1);
        let up = UpsampleParams {
            c: 3,
            h: n2,
            w: n2,
            ho: n,
            wo: n,
            ..Default::default()
        };
        let uu = g.uniform("navpred.up", &up);
        let (f, h, head) = (
            zz.view(0, wb * cw),
            zz.view(wb * cw, wb * cw),
            zz.view(2 * wb * cw, 3 * cw),
        );
        conv1.record(g, input.into(), cols, f1.into(), ones)?;
        conv2.record(g, f1.into(), cols, f, ones)?;
        for &o in &outs {
            ref_a.record(g, zz.view(0, (2 * wb + 1) * cw), cols, a.into(), ones)?;
            ref_b.record(g, a.into(), cols, h, ones)?;
            let t = MatmulArgs {
                a: out.0.into(),
                b: h,
                c: head,
                bias: out.1.into(),
                gamma: ones,
                half_b: false,
            };
            mm_out.record(g, t)?;
            g.op(&CONV, "upsample")
                .label("navpred_upsample")
                .uniform("up", uu)
                .bind("x", head)
                .bind("y", o)
                .dispatch(crate::gpu::flat_groups(3 * n * n))?;
        }
        Ok(NavPredIo {
            input,
            zz,
            state_range: (wb * cw, (wb + 3) * cw),
            outs,
            ops: first..OpId(g.op_count()),
        })
    }

    /// Runs on `bev` (`3 × n × n`); returns K (route logits, heading) like
    /// [`HeadsWeights::navpred`].
    pub fn run(&self, ctx: &GpuContext, bev: &[f32]) -> Result<Vec<(Vec<f32>, Vec<f32>)>> {
        let n = self.n;
        let x = crate::heads::navpred_input(bev, n)?;
        let io = &self.io;
        let (off, len) = io.state_range;
        let pool = &self.built.pool;
        let r = self.built.run(
            ctx,
            &[(io.input, bytemuck::cast_slice(&x))],
            |enc| pool.clear_range(enc, io.zz, off, len),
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

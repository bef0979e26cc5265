//! GPU versions of the heads, over a pool (standalone for now; the single-submission navigator
//! will declare them on its own pool). Checked against the CPU twins in [`crate::heads`].
//!
//! Navigation predictor layout trick: the recurrent state lives in one tensor
//! `zz = [f (w ch) | h (w ch) | out (3 ch)]` at the refinement resolution, so the refinement conv
//! reads `[f, h, prev]` as its first `2w + 1` channels without any concatenation, and the 1×1 head
//! conv writes `[prev, heading]` straight into place; `ref_b` adds into `h` (residual epilogue).

use crate::error::{Error, Result};
use crate::gpu::{
    Dispatch, GpuContext, Pool, PoolBuilder, TensorId, UniformId, pool::FOREVER, submit_and_read,
};
use crate::heads::HeadsWeights;
use crate::nn::conv2d::{Conv2dParams, SHADER as CONV, UpsampleParams};

fn flat(n: u32) -> [u32; 3] {
    let g = n.div_ceil(64).max(1);
    if g <= 65535 {
        [g, 1, 1]
    } else {
        [65535, g.div_ceil(65535), 1]
    }
}

/// The navigation predictor on the GPU.
pub struct NavPredictorGpu {
    pool: Pool,
    input: TensorId,
    zz: TensorId,
    outs: Vec<TensorId>,
    /// (offset, bytes) of `h` and the head output inside `zz`, cleared each frame.
    state_range: (u64, u64),
    dispatches: Vec<Dispatch>,
    n: usize,
}

impl NavPredictorGpu {
    /// Uploads the weights and records the dispatches.
    pub fn new(ctx: &GpuContext, heads: &HeadsWeights) -> Result<Self> {
        let c = &heads.config;
        let (n, w) = (c.bev_size as u32, c.np_width as u32);
        if !n.is_multiple_of(4) || n < 8 {
            return Err(Error::config(
                "heads.bev_size",
                "must be a multiple of 4, at least 8",
            ));
        }
        let (n1, n2) = (n.div_ceil(2), n.div_ceil(4));
        let cells2 = (n2 * n2) as u64;
        let chan = cells2 * 4; // bytes per channel at the refinement resolution
        if !chan.is_multiple_of(256) {
            return Err(Error::config(
                "heads.bev_size",
                "refinement channels must be 256-byte aligned (bev_size multiple of 32)",
            ));
        }
        let mut pb = PoolBuilder::new();
        let mut weights: Vec<(TensorId, &[f32])> = Vec::new();
        let mut wt = |pb: &mut PoolBuilder, name: &str| {
            let wn = format!("navpred.{name}.weight");
            let bn = format!("navpred.{name}.bias");
            let (w_, b_) = (heads.tensor(&wn), heads.tensor(&bn));
            let wi = pb.persistent(wn, w_.len() as u64 * 4);
            let bi = pb.persistent(bn, b_.len() as u64 * 4);
            weights.push((wi, w_));
            weights.push((bi, b_));
            (wi, bi)
        };
        let conv1 = wt(&mut pb, "conv1");
        let conv2 = wt(&mut pb, "conv2");
        let ref_a = wt(&mut pb, "ref_a");
        let ref_b = wt(&mut pb, "ref_b");
        let out = wt(&mut pb, "out");
        let input = pb.activation("navpred.input", 5 * (n * n) as u64 * 4, 0, FOREVER);
        let f1 = pb.activation("navpred.f1", 32 * (n1 * n1) as u64 * 4, 0, FOREVER);
        let zz = pb.activation("navpred.zz", (2 * w as u64 + 3) * chan, 0, FOREVER);
        let a = pb.activation("navpred.a", w as u64 * chan, 0, FOREVER);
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
        let mut convs: Vec<(Conv2dParams, UniformId)> = Vec::new();
        let mut uconv = |pb: &mut PoolBuilder, p: Conv2dParams| {
            let u = pb.uniform::<Conv2dParams>("navpred.conv");
            convs.push((p, u));
            u
        };
        let p1 = Conv2dParams::new(5, 32, n, n, 3, 2, 1, true)?;
        let p2 = Conv2dParams::new(32, w, n1, n1, 3, 2, 1, true)?;
        let pa = Conv2dParams::new(2 * w + 1, w, n2, n2, 3, 1, 1, true)?;
        let pbp = Conv2dParams {
            act: 2,
            ..Conv2dParams::new(w, w, n2, n2, 3, 1, 1, false)?
        };
        let po = Conv2dParams::new(w, 3, n2, n2, 1, 1, 1, false)?;
        let u1 = uconv(&mut pb, p1);
        let u2 = uconv(&mut pb, p2);
        let ua = uconv(&mut pb, pa);
        let ub = uconv(&mut pb, pbp);
        let uo = uconv(&mut pb, po);
        let uu = pb.uniform::<UpsampleParams>("navpred.up");
        pb.readback(c.np_steps as u64 * (3 * (n * n) as u64 * 4 + 256) + 256);
        let pool = pb.build(ctx)?;
        for (id, data) in &weights {
            pool.write(ctx, *id, data)?;
        }
        for (p, u) in &convs {
            pool.write_uniform(ctx, *u, p);
        }
        let up = UpsampleParams {
            c: 3,
            h: n2,
            w: n2,
            ho: n,
            wo: n,
            ..Default::default()
        };
        pool.write_uniform(ctx, uu, &up);
        let conv_pl = ctx.pipeline(&CONV, "conv2d")?;
        let up_pl = ctx.pipeline(&CONV, "upsample")?;
        let conv = |u: UniformId,
                    p: &Conv2dParams,
                    x: wgpu::BindingResource<'_>,
                    (wi, bi): (TensorId, TensorId),
                    y: wgpu::BindingResource<'_>|
         -> Result<Dispatch> {
            let bg = ctx.bind_group(
                "navpred conv",
                &conv_pl,
                vec![
                    (0, pool.uniform_binding(u)),
                    (1, x),
                    (2, pool.binding(wi)),
                    (3, pool.binding(bi)),
                    (4, y),
                ],
            )?;
            Ok(Dispatch {
                label: "navpred_conv",
                pipeline: conv_pl.clone(),
                bind_group: bg,
                workgroups: flat(p.cout * p.ho * p.wo),
            })
        };
        let (wb, cw) = (w as u64, chan);
        let mut d = vec![
            conv(u1, &p1, pool.binding(input), conv1, pool.binding(f1))?,
            conv(
                u2,
                &p2,
                pool.binding(f1),
                conv2,
                pool.binding_range(zz, 0, wb * cw)?,
            )?,
        ];
        for &o in &outs {
            d.push(conv(
                ua,
                &pa,
                pool.binding_range(zz, 0, (2 * wb + 1) * cw)?,
                ref_a,
                pool.binding(a),
            )?);
            d.push(conv(
                ub,
                &pbp,
                pool.binding(a),
                ref_b,
                pool.binding_range(zz, wb * cw, wb * cw)?,
            )?);
            d.push(conv(
                uo,
                &po,
                pool.binding_range(zz, wb * cw, wb * cw)?,
                out,
                pool.binding_range(zz, 2 * wb * cw, 3 * cw)?,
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
                workgroups: flat(3 * n * n),
            });
        }
        Ok(Self {
            pool,
            input,
            zz,
            outs,
            state_range: (wb * cw, (wb + 3) * cw),
            dispatches: d,
            n: n as usize,
        })
    }

    /// Runs on `bev` (`3 × n × n`); returns K (route logits, heading) like
    /// [`HeadsWeights::navpred`].
    pub fn run(&self, ctx: &GpuContext, bev: &[f32]) -> Result<Vec<(Vec<f32>, Vec<f32>)>> {
        let n = self.n;
        if bev.len() != 3 * n * n {
            return Err(Error::Shape {
                what: "BEV input",
                expected: format!("3×{n}×{n}"),
                got: format!("{}", bev.len()),
            });
        }
        let mut x = bev.to_vec();
        x.extend(crate::heads::bev_coordinates(n));
        self.pool.write(ctx, self.input, &x)?;
        let (off, len) = self.state_range;
        let zz = self.zz;
        let r = submit_and_read(
            ctx,
            &self.pool,
            |enc| self.pool.clear_range(enc, zz, off, len),
            &self.dispatches,
            None,
            &self.outs,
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

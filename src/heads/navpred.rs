//! The navigation predictor on the CPU: the BEV input → K refinements of route logits and
//! heading, and the grid softmax `P` (`navpred.*`; the WGSL twin is `heads::gpu::navpred`).

use crate::error::{Error, Result};
use crate::nn::conv2d::{UpsampleParams, to_chw, to_hwc, upsample_cpu};
// GELU: `gelu_slice` (the WGSL kernels' erf formula, within 2e-7·(1+|x|) of the exact one; libm's
// scalar `erff` was a tenth of the CPU heads' time).
use crate::nn::{gelu_slice, softmax::softmax_row};

use super::HeadsWeights;
use super::weights::{REF_A_F, REF_A_HP};

impl HeadsWeights {
    /// Navigation predictor: `bev` is `3 × n × n` (occupied, observed-free, goal heat-map); returns
    /// K pairs (route logits `n × n`, heading `2 × n × n`).
    pub fn navpred(&self, bev: &[f32]) -> Result<Vec<(Vec<f32>, Vec<f32>)>> {
        let c = &self.config;
        let n = c.bev_size;
        // Pixel-major from here on (see `ConvHwc`); back to channel-major for the outputs.
        let x = to_hwc(&navpred_input(bev, n)?, 5, n * n);
        let (f1, h1, w1) = self.hwc("navpred.conv1").run(&x, n, n, 2, true)?;
        let (f, h2, w2) = self.hwc("navpred.conv2").run(&f1, h1, w1, 2, true)?;
        let wch = c.np_width;
        let cells = h2 * w2;
        let up = UpsampleParams {
            c: 3,
            h: h2 as u32,
            w: w2 as u32,
            ho: n as u32,
            wo: n as u32,
            ..Default::default()
        };
        // ref_a reads [f, h, prev]; f is the same every step, so its part of the product (and
        // the bias) is computed once and the steps add only the [h, prev] part — zero on the
        // first step, where h and prev are.
        let (base, _, _) = self.hwc(REF_A_F).run(&f, h2, w2, 1, false)?;
        let mut h = vec![0.0f32; cells * wch];
        let mut prev = vec![0.0f32; cells];
        let mut hp = vec![0.0f32; cells * (wch + 1)];
        let mut outs = Vec::with_capacity(c.np_steps);
        for step in 0..c.np_steps {
            let mut a = if step == 0 {
                base.clone()
            } else {
                for ((d, s), &p) in hp
                    .chunks_exact_mut(wch + 1)
                    .zip(h.chunks_exact(wch))
                    .zip(&prev)
                {
                    d[..wch].copy_from_slice(s);
                    d[wch] = p;
                }
                let (mut a, _, _) = self.hwc(REF_A_HP).run(&hp, h2, w2, 1, false)?;
                a.iter_mut().zip(&base).for_each(|(x, b)| *x += b);
                a
            };
            gelu_slice(&mut a);
            let (b, _, _) = self.hwc("navpred.ref_b").run(&a, h2, w2, 1, false)?;
            h.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
            let (o, _, _) = self.hwc("navpred.out").run(&h, h2, w2, 1, false)?;
            let o = to_chw(&o, 3, cells);
            prev.copy_from_slice(&o[..cells]);
            let u = upsample_cpu(&up, &o);
            outs.push((u[..n * n].to_vec(), u[n * n..].to_vec()));
        }
        Ok(outs)
    }

    /// Softmax of route logits over the whole grid (the posterior P).
    pub fn posterior(logits: &[f32]) -> Vec<f32> {
        let mut p = logits.to_vec();
        softmax_row(&mut p);
        p
    }
}

/// The navigation predictor's 5-channel input: `bev` (`3 × n × n`: occupied, observed-free, goal
/// heat-map) followed by [`bev_coordinates`]. Shared by the CPU and GPU versions.
pub fn navpred_input(bev: &[f32], n: usize) -> Result<Vec<f32>> {
    if bev.len() != 3 * n * n {
        return Err(Error::Shape {
            what: "BEV input",
            expected: format!("3×{n}×{n}"),
            got: format!("{}", bev.len()),
        });
    }
    let mut x = Vec::with_capacity(5 * n * n);
    x.extend_from_slice(bev);
    x.extend(bev_coordinates(n));
    Ok(x)
}

/// The navigation predictor's two coordinate channels for an `n × n` BEV: forward (row 0, the far
/// edge, is +1) and left (column 0 is +1), in [−1, 1].
pub fn bev_coordinates(n: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(2 * n * n);
    for ch in 0..2 {
        for r in 0..n {
            for col in 0..n {
                let i = if ch == 0 { r } else { col };
                v.push(1.0 - (i as f32 + 0.5) * 2.0 / n as f32);
            }
        }
    }
    v
}

//! The generator on the CPU: the posterior code from P, the x0 prediction per DDPM step
//! (`generator.*`; the WGSL twin is `heads::gpu::generator`), and the step embedding.

use crate::error::{Error, Result};
use crate::nn::conv2d::to_chw;
use crate::nn::gelu_slice;
use crate::nn::matmul::linear_cpu;

use super::HeadsWeights;

impl HeadsWeights {
    /// The generator's posterior code (`gen_post`) from P (`n × n` probabilities; the `P · cells`
    /// input scale is folded into `generator.post.0` at load).
    pub fn encode_posterior(&self, post: &[f32]) -> Result<Vec<f32>> {
        let n = self.config.bev_size;
        if post.len() != n * n {
            return Err(Error::Shape {
                what: "posterior",
                expected: format!("{n}×{n}"),
                got: format!("{}", post.len()),
            });
        }
        // Pixel-major through the convolutions (one channel in: the same layout), channel-major
        // for post_fc, which reads the flattened `C × H × W` map.
        let (mut x, mut h, mut w, mut c) = (post.to_vec(), n, n, 1usize);
        for i in 0..4 {
            let conv = self.hwc(&format!("generator.post.{i}"));
            (x, h, w) = conv.run(&x, h, w, 2, true)?;
            c = conv.cout();
        }
        Ok(self
            .linear("generator.post_fc")
            .forward(&to_chw(&x, c, h * w), 1))
    }

    /// x0 prediction for `delta` (`N × delta_dim`) at step `t`.
    pub fn generator(
        &self,
        delta: &[f32],
        t: u32,
        code: &[f32],
        goal: [f32; 2],
        vel: [f32; 2],
    ) -> Result<Vec<f32>> {
        let c = &self.config;
        let dd = c.delta_dim();
        if delta.is_empty() || !delta.len().is_multiple_of(dd) || code.len() != c.gen_post {
            return Err(Error::Shape {
                what: "generator inputs",
                expected: format!("N×{dd}"),
                got: format!("{}", delta.len()),
            });
        }
        let cond = self
            .linear("generator.cond")
            .forward(&[goal[0] / 10.0, goal[1] / 10.0, vel[0], vel[1]], 1);
        let s = self.step_vector(t);
        let rows = delta.len() / dd;
        // fc1 reads [delta, code, cond, step] per row; all but delta are the same in every row,
        // so their product (with the bias) is one row, and the rows add only delta's part.
        let fc1 = self.linear("generator.fc1");
        let shared: Vec<f32> = code.iter().chain(&cond).chain(&s).copied().collect();
        if shared.len() + dd != fc1.inp {
            return Err(Error::Shape {
                what: "generator.fc1 input",
                expected: format!("{}", fc1.inp),
                got: format!("{}", shared.len() + dd),
            });
        }
        let mut row_bias = vec![0.0f32; fc1.out];
        linear_cpu(
            &shared,
            &fc1.wt[dd * fc1.out..],
            Some(&fc1.b),
            1,
            fc1.out,
            fc1.inp - dd,
            &mut row_bias,
        );
        let mut h = vec![0.0f32; rows * fc1.out];
        linear_cpu(delta, &fc1.wt, Some(&row_bias), rows, fc1.out, dd, &mut h);
        gelu_slice(&mut h);
        let mut h = self.linear("generator.fc2").forward(&h, rows);
        gelu_slice(&mut h);
        Ok(self.linear("generator.fc3").forward(&h, rows))
    }
}

/// Sinusoidal step features `[sin(t·ω_i), cos(t·ω_i)]`, `ω_i = 1000^(−i/(dim/2))`.
pub fn step_embedding(t: u32, dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let a: Vec<f32> = (0..half)
        .map(|i| t as f32 * (-(1000.0f32).ln() * i as f32 / half as f32).exp())
        .collect();
    a.iter()
        .map(|v| v.sin())
        .chain(a.iter().map(|v| v.cos()))
        .collect()
}

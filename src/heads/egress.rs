//! The egress head on the CPU: patch tokens, goal and per-patch features → logits over the
//! patch grid (`egress.*`; the WGSL twin is `heads::gpu::egress`).

use crate::error::{Error, Result};
// GELU: `gelu_slice` (the WGSL kernels' erf formula, within 2e-7·(1+|x|) of the exact one; libm's
// scalar `erff` was a tenth of the CPU heads' time).
use crate::nn::gelu_slice;

use super::HeadsWeights;

impl HeadsWeights {
    /// Egress logits over the patch grid. `tokens`: `gh·gw × token_dim`; `goal_feat`: 8;
    /// `patch_feat`: `gh·gw × 4`.
    pub fn egress(
        &self,
        tokens: &[f32],
        goal_feat: &[f32],
        patch_feat: &[f32],
        gh: usize,
        gw: usize,
    ) -> Result<Vec<f32>> {
        let c = &self.config;
        let n = gh * gw;
        let w = c.egress_width;
        if tokens.len() != n * c.token_dim
            || goal_feat.len() != c.goal_features
            || patch_feat.len() != n * c.patch_features
        {
            return Err(Error::Shape {
                what: "egress inputs",
                expected: format!("{n}×{} tokens", c.token_dim),
                got: format!("{}", tokens.len()),
            });
        }
        let mut x = self.linear("egress.token_proj").forward(tokens, n);
        let geo = self.linear("egress.geo_proj").forward(patch_feat, n);
        let mut f = self.linear("egress.film1").forward(goal_feat, 1);
        gelu_slice(&mut f);
        let film = self.linear("egress.film2").forward(&f, 1);
        let (gamma, beta) = film.split_at(w);
        for (row, g) in x.chunks_exact_mut(w).zip(geo.chunks_exact(w)) {
            for (((v, &g), &ga), &be) in row.iter_mut().zip(g).zip(gamma).zip(beta) {
                *v = (*v + g) * (1.0 + ga) + be;
            }
        }
        gelu_slice(&mut x);
        // Depthwise 3×3 over the grid (on the pixel-major rows as they are), residual.
        let dw = &self.tensors["egress.dw.weight"];
        let d = crate::nn::conv2d::depthwise_hwc(
            &x,
            (gh, gw, w),
            dw.0[2],
            &dw.1,
            self.t("egress.dw.bias"),
        )?;
        x.iter_mut().zip(&d).for_each(|(a, b)| *a += b);
        let mut x = self.linear("egress.pw").forward(&x, n);
        gelu_slice(&mut x);
        let mut h = self.linear("egress.head1").forward(&x, n);
        gelu_slice(&mut h);
        Ok(self.linear("egress.head2").forward(&h, n))
    }
}

//! The CPU backend's frame: every stage's CPU reference in turn (the twin of `gpu`'s one
//! submission), and the CPU half of the collision and obstacle memories.

use std::time::Instant;

use glam::Vec2;

use super::gpu::{FrameInputs, FrameOut};
use super::{GeneratorInput, GoalSource, Navigator, StageTimings, memory, ms, sides};
use crate::diffusion::ddpm;
use crate::encoder::cpu::CpuEncoder;
use crate::error::{Error, Result};
use crate::geometry::Grid;
use crate::geometry::bspline::{self, BsplineParams};
use crate::geometry::critic::{self, CriticParams};
use crate::geometry::occupancy::{FREE, OCCUPIED};
use crate::geometry::refine::{self, RefineParams};
use crate::geometry::stage::{GeometryOutput, geometry_cpu_marked};
use crate::heads::HeadsWeights;

/// The CPU frame's geometry branch: the filtered depth, the geometry stage's output, the depth's
/// own occupied cells (for the obstacle memory; empty when it is off) and its time (ms).
struct GeometryBranch<'a> {
    depth: std::borrow::Cow<'a, [f32]>,
    geo: GeometryOutput,
    seen_occupied: Vec<u32>,
    ms: f64,
}

impl Navigator {
    /// The CPU backend's frame: every stage's CPU reference in turn, timed per stage.
    pub(super) fn plan_cpu(
        &self,
        encoder: &CpuEncoder,
        inputs: &FrameInputs<'_>,
        timings: &mut StageTimings,
    ) -> Result<FrameOut> {
        // 1–3. Encoder → egress logits beside the geometry.
        let (logits, t_egress, branch) = self.encode_beside_geometry(encoder, inputs, timings)?;
        let GeometryBranch {
            depth,
            geo,
            seen_occupied,
            ..
        } = branch;
        // The local goal g_t from the logits and the filtered depth.
        let t = Instant::now();
        let (gt, best_patch) = self.local_goal_cpu(&logits, &depth, inputs);
        timings.egress = t_egress + ms(t);
        // 4. Navigation predictor (or, for heads trained on the occupancy instead, its map).
        let t = Instant::now();
        let posterior = self.posterior_cpu(&geo, gt)?;
        timings.navpred = ms(t);
        // 5. Generator + DDPM.
        let t = Instant::now();
        let x = self.generate_cpu(&posterior, gt, inputs)?;
        timings.generator = ms(t);
        // 6. Decode, refine, critic.
        let t = Instant::now();
        let (ctrl, samples, cr) = self.decode_and_score_cpu(&x, gt, &geo)?;
        timings.critic = ms(t);
        Ok(FrameOut {
            local_goal: gt,
            best_patch,
            posterior: Some(posterior),
            occupancy: geo.occupancy,
            seen_occupied,
            cost: Some(geo.cost),
            samples,
            ctrl,
            scores: cr.scores,
            best: cr.best,
            stage_ms: None,
        })
    }

    /// Stages 1–3: encoder → egress logits, and beside them the geometry (it reads only the
    /// depth and the contacts). The two branches share the pool, so the geometry fills the cores
    /// the encoder leaves idle in its serial stretches. Each branch times itself, so on the CPU
    /// the encoder, egress and geometry times overlap (their sum can exceed `total`). Returns the
    /// logits, the egress head's time (ms) and the geometry branch.
    fn encode_beside_geometry<'a>(
        &self,
        encoder: &CpuEncoder,
        inputs: &FrameInputs<'a>,
        timings: &mut StageTimings,
    ) -> Result<(Vec<f32>, f64, GeometryBranch<'a>)> {
        let cam = self.cfg.geometry.camera;
        let (iw, ih) = (
            cam.intrinsics.width as usize,
            cam.intrinsics.height as usize,
        );
        let (logits, geo) = rayon::join(
            || -> Result<(Vec<f32>, f64, f64)> {
                let t = Instant::now();
                let enc = encoder.encode_rgb(inputs.rgb, iw, ih, self.size)?;
                let t_enc = ms(t);
                let t = Instant::now();
                let (gh, gw) = enc.grid;
                let logits =
                    self.heads
                        .egress(&enc.tokens, inputs.goal_feat, inputs.patch_feat, gh, gw)?;
                Ok((logits, t_enc, ms(t)))
            },
            || -> Result<GeometryBranch<'a>> {
                let t = Instant::now();
                // The configured depth filter runs once: the depth clamp of g_t and the geometry
                // stage read the same (filtered) depth, as on the GPU.
                let depth = crate::geometry::depth_filter::apply_cpu(
                    self.cfg.geometry.depth_filter,
                    inputs.depth,
                    &cam.params(),
                )?;
                // Memory first (on the depth's own cells), then the contacts.
                let mut seen = Vec::new();
                let geo = geometry_cpu_marked(&self.cfg.geometry, &depth, |occ| {
                    if !inputs.memory.is_empty() {
                        seen = memory::mark_remembered_cpu(occ, inputs.memory);
                    }
                    self.mark_contacts(inputs.contacts, occ);
                })?;
                Ok(GeometryBranch {
                    depth,
                    geo,
                    seen_occupied: seen,
                    ms: ms(t),
                })
            },
        );
        let (logits, t_enc, t_egress) = logits?;
        let geo = geo?;
        timings.encoder = t_enc;
        timings.geometry = geo.ms;
        Ok((logits, t_egress, geo))
    }

    /// The local goal g_t (robot frame) and the egress head's best patch, from the logits and
    /// the filtered depth: the configured goal source, then the fallback goal where g_t is closer
    /// than `min_local_goal`.
    fn local_goal_cpu(
        &self,
        logits: &[f32],
        depth: &[f32],
        inputs: &FrameInputs<'_>,
    ) -> (Vec2, Option<usize>) {
        let soft = match self.cfg.goal_source {
            GoalSource::EgressSample => {
                // A uniform from its own philox stream of the frame's seed (the DDPM noise uses
                // streams from 0 up).
                let seed = inputs.seed;
                let r = crate::diffusion::rng::philox4x32(
                    [0, 0, u32::MAX, 0],
                    [seed as u32, (seed >> 32) as u32],
                );
                let u = (r[0] >> 8) as f32 * (1.0 / 16_777_216.0);
                self.local_goal.sample(logits, u, depth)
            }
            _ => self.local_goal.from_logits(logits, depth),
        };
        let best_patch = soft.map(|(b, _, _)| b);
        let gt = match self.cfg.goal_source {
            GoalSource::Egress | GoalSource::EgressSample => soft.map_or(Vec2::ZERO, |(_, _, g)| g),
            GoalSource::EpisodeGoal => inputs.fallback_goal,
        };
        let gt = if gt.length() < inputs.min_local_goal {
            inputs.fallback_goal
        } else {
            gt
        };
        (gt, best_patch)
    }

    /// Stage 4: the navigation predictor's posterior P over the grid (row-major), or, for heads
    /// trained on the occupancy instead, that map.
    fn posterior_cpu(&self, geo: &GeometryOutput, gt: Vec2) -> Result<Grid<f32>> {
        let grid = self.cfg.geometry.grid;
        let n = grid.cells();
        let cells = match self.heads.inputs.generator {
            GeneratorInput::Posterior => {
                let mut bev = vec![0.0f32; 3 * n];
                let inv2s2 = 1.0 / (2.0 * self.cfg.goal_sigma * self.cfg.goal_sigma);
                for i in 0..n {
                    bev[i] = (geo.occupancy[i] == OCCUPIED) as u32 as f32;
                    bev[n + i] = (geo.occupancy[i] == FREE) as u32 as f32;
                    let p = grid.cell_centre(i as u32 / grid.cols, i as u32 % grid.cols);
                    bev[2 * n + i] = (-(p - gt).length_squared() * inv2s2).exp();
                }
                let outs = self.heads.navpred(&bev)?;
                HeadsWeights::posterior(
                    &outs
                        .last()
                        .ok_or_else(|| Error::config("heads", "np_steps is 0"))?
                        .0,
                )
            }
            // The generator's first convolution is scaled by `cells` at load (it reads P·cells):
            // divide here so it sees the occupancy field itself, as in training.
            GeneratorInput::Occupancy => geo
                .occupancy
                .iter()
                .map(|&s| {
                    let v = match s {
                        OCCUPIED => 1.0,
                        FREE => 0.0,
                        _ => 0.5,
                    };
                    v / n as f32
                })
                .collect(),
        };
        Grid::new("posterior", grid, cells)
    }

    /// Stage 5: the generator's DDPM sampling, `candidates × 12` residuals. Each non-empty
    /// candidate group reads its own posterior code (the whole P, then its halves; a half that
    /// holds no way uses the whole, encoded once and only if some group needs it).
    fn generate_cpu(
        &self,
        posterior: &Grid<f32>,
        gt: Vec2,
        inputs: &FrameInputs<'_>,
    ) -> Result<Vec<f32>> {
        let nc = self.cfg.candidates;
        let side_input = self.heads.inputs.generator == GeneratorInput::Posterior;
        let mut whole: Option<Vec<f32>> = None;
        let mut codes = Vec::with_capacity(3);
        for (range, side) in sides::groups(nc, self.cfg.side_candidates) {
            if range.is_empty() {
                continue;
            }
            let half = side
                .filter(|_| side_input)
                .and_then(|s| sides::side_posterior(posterior, gt, s));
            let code = match half {
                Some(h) => self.heads.encode_posterior(&h)?,
                None => match &whole {
                    Some(w) => w.clone(),
                    None => whole
                        .insert(self.heads.encode_posterior(posterior)?)
                        .clone(),
                },
            };
            codes.push((range, code));
        }
        let seed = inputs.seed;
        let mut x = ddpm::initial_noise(seed, nc, 12);
        let mut x0 = vec![0.0f32; x.len()];
        for st in &self.schedule.steps {
            for (range, code) in &codes {
                let rows = range.start as usize * 12..range.end as usize * 12;
                let out = self.heads.generator(
                    &x[rows.clone()],
                    st.t,
                    code,
                    [gt.x, gt.y],
                    inputs.velocity,
                )?;
                x0[rows].copy_from_slice(&out);
            }
            ddpm::step_cpu(st, self.cfg.ddpm.clip, &x0, &mut x, 12, seed);
        }
        Ok(x)
    }

    /// Stage 6: the residuals decoded into control points about the line to g_t, refined where
    /// configured, sampled along their B-splines and scored by the critic. Returns the control
    /// points, the samples and the critic's output.
    fn decode_and_score_cpu(
        &self,
        x: &[f32],
        gt: Vec2,
        geo: &GeometryOutput,
    ) -> Result<(Vec<f32>, Vec<f32>, critic::CriticResult)> {
        let grid = self.cfg.geometry.grid;
        let nc = self.cfg.candidates;
        let scale = self.heads.config.residual_scale;
        let mut ctrl = Vec::with_capacity(nc as usize * 16);
        for cand in x.chunks_exact(12) {
            for (i, g) in bspline::GREVILLE_8.iter().enumerate() {
                let line = gt * *g;
                let (dx, dy) = if (1..7).contains(&i) {
                    (cand[2 * (i - 1)], cand[2 * (i - 1) + 1])
                } else {
                    (0.0, 0.0)
                };
                ctrl.extend_from_slice(&[line.x + scale * dx, line.y + scale * dy]);
            }
        }
        if self.cfg.refine_clearance > 0.0 && self.cfg.refine_iters > 0 {
            let rp = RefineParams::new(
                nc,
                8,
                self.cfg.samples,
                self.cfg.refine_iters,
                self.cfg.refine_clearance,
            );
            refine::refine_cpu(
                &rp,
                &grid.params(),
                &self.refine_basis,
                &geo.dist,
                &mut ctrl,
            )?;
        }
        let bp = BsplineParams::new(nc, 8, self.cfg.samples);
        let samples = bspline::eval_cpu(&bp, &ctrl)?;
        let cp = CriticParams::new(
            nc,
            self.cfg.samples,
            1.0 / self.cfg.geometry.costmap.lambda_d,
            self.cfg.critic_clearance,
        )
        .with_view_cost(self.cfg.critic_view_cost);
        let cr = critic::critic_cpu_on(
            &cp,
            &grid.params(),
            &samples,
            &geo.dist,
            &geo.occupancy,
            Some(&geo.cost),
        )?;
        Ok((ctrl, samples, cr))
    }

    /// Marks the cells within `collision_radius` of the robot-frame `contacts` occupied (CPU twin
    /// of `mark_contacts` in `navigator.wgsl`).
    fn mark_contacts(&self, contacts: &[Vec2], occupancy: &mut [u32]) {
        let g = self.cfg.geometry.grid;
        let r2 = self.cfg.collision_radius * self.cfg.collision_radius;
        for c in contacts {
            for (i, s) in occupancy.iter_mut().enumerate() {
                let p = g.cell_centre(i as u32 / g.cols, i as u32 % g.cols);
                let d = p - *c;
                if d.x * d.x + d.y * d.y <= r2 {
                    *s = OCCUPIED;
                }
            }
        }
    }
}

//! The CPU backend's frame: the stage list's CPU references (`stages`; the twin of `gpu`'s one
//! submission) and the stages' CPU bodies, with the CPU half of the collision and obstacle
//! memories.

use glam::Vec2;

use super::gpu::{FrameInputs, FrameOut};
use super::stages::{self, CpuFrame, GeometryBranch, take};
use super::{GeneratorInput, GoalSource, Navigator, StageTimings, sides};
use crate::diffusion::ddpm;
use crate::encoder::cpu::CpuEncoder;
use crate::error::{Error, Result};
use crate::geometry::Grid;
use crate::geometry::bspline::{self, BsplineParams};
use crate::geometry::critic::{self, CriticParams};
use crate::geometry::occupancy::{FREE, OCCUPIED};
use crate::geometry::refine::{self, RefineParams};
use crate::geometry::stage::GeometryOutput;
use crate::heads::HeadsWeights;

/// What the CPU stages run with: the navigator (weights, config), its encoder and the frame's
/// host inputs.
pub(crate) struct CpuSetup<'a> {
    pub nav: &'a Navigator,
    pub encoder: &'a CpuEncoder,
    pub inputs: &'a FrameInputs<'a>,
}

impl Navigator {
    /// The CPU backend's frame: [`stages::STAGES`]' CPU references in the order of
    /// [`stages::CPU_SCHEDULE`] (the geometry beside encoder → egress, on one rayon pool), each
    /// timed: on the CPU the encoder, egress and geometry times overlap (their sum can exceed
    /// `total`).
    pub(super) fn plan_cpu(
        &self,
        encoder: &CpuEncoder,
        inputs: &FrameInputs<'_>,
        timings: &mut StageTimings,
    ) -> Result<FrameOut> {
        let s = CpuSetup {
            nav: self,
            encoder,
            inputs,
        };
        let f = CpuFrame::default();
        for group in stages::CPU_SCHEDULE.iter() {
            for (slot, t) in stages::run_chains(group, &s, &f)? {
                slot.add(timings, t);
            }
        }
        let GeometryBranch {
            geo, seen_occupied, ..
        } = take(f.geometry, "the geometry")?;
        let (local_goal, best_patch) = take(f.local_goal, "g_t")?;
        let (ctrl, samples, cr) = take(f.candidates, "the candidates")?;
        Ok(FrameOut {
            local_goal,
            best_patch,
            posterior: Some(take(f.posterior, "the posterior")?),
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

    /// The local goal g_t (robot frame) and the egress head's best patch, from the logits and
    /// the filtered depth: the configured goal source, then the fallback goal where g_t is closer
    /// than `min_local_goal`.
    pub(super) fn local_goal_cpu(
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
    pub(super) fn posterior_cpu(&self, geo: &GeometryOutput, gt: Vec2) -> Result<Grid<f32>> {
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
    pub(super) fn generate_cpu(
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
    pub(super) fn decode_and_score_cpu(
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
    pub(super) fn mark_contacts(&self, contacts: &[Vec2], occupancy: &mut [u32]) {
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

//! The GPU backend of the navigator: every stage declared on **one** pool and recorded as one
//! list of dispatches, submitted once per frame with one read-back.
//!
//! Recording order (= the order of the pool's lifetime steps, so activations are shared only
//! between tensors whose real uses do not overlap): geometry (occupancy points, occupancy cells,
//! `mark_contacts`, EDT columns, EDT rows, costmap) → encoder (preprocess … final LayerNorm) →
//! egress head → `local_goal` (argmax + ray ∩ ground → `g_t`) → `bev_input` → navigation
//! predictor → grid softmax (`P_K`) → generator + DDPM → `control_points` → B-spline → critic.
//! Host-written inputs (RGB, depth, goal and patch features, contacts) are declared alive from
//! step 0; the frame's clears (occupancy, reach, recurrent state) precede the first dispatch.

use std::sync::Arc;

use glam::Vec2;

use crate::diffusion::ddpm::DdpmSchedule;
use crate::encoder::gpu::GpuEncoder;
use crate::encoder::weights::EncoderWeights;
use crate::encoder::{InputSize, Precision};
use crate::error::{Error, Result};
use crate::geometry::bspline::{self, BsplineParams};
use crate::geometry::camera::{CameraParams, GROUND_WGSL};
use crate::geometry::critic::{self, CriticParams, CriticTensors};
use crate::geometry::grid::GridParams;
use crate::geometry::refine::{self, RefineParams, RefineTensors};
use crate::geometry::stage::{GeometryStage, GeometryTensors};
use crate::gpu::{
    COMMON_WGSL, Dispatch, GpuContext, GpuStruct, GpuTimer, GpuTimerDecl, Pool, PoolBuilder,
    Shader, TensorId, UniformId, flat_groups, pool::FOREVER, submit_and_read,
};
use crate::heads::HeadsWeights;
use crate::heads::gpu::{EgressGpu, EgressIo, GeneratorGpu, NavPredIo, NavPredictorGpu};
use crate::heads::gpu::{SamplerUniforms, SidePosteriors};
use crate::navigator::NavigatorConfig;
use crate::navigator::sides::{self, SideTensors};
use crate::nn::softmax::{SHADER as SM_SHADER, SoftmaxParams};

crate::gpu_struct! {
    /// Fixed sizes and constants of `navigator.wgsl`.
    pub struct NavParams {
        pub n_patches: u32,
        pub cells: u32,
        pub n_cand: u32,
        pub grid_w: u32,
        pub max_range: f32,
        pub inv2s2: f32,
        pub residual_scale: f32,
        pub contact_r2: f32,
    }
}

crate::gpu_struct! {
    /// Per-frame values of `navigator.wgsl`.
    pub struct NavFrame {
        pub v: f32,
        pub w: f32,
        pub n_contacts: u32,
        pub min_local_goal: f32,
        pub fallback_goal_x: f32,
        pub fallback_goal_y: f32,
        /// 1 if `nav.memory` holds this frame's remembered cells (the obstacle memory is on).
        pub memory: u32,
    }
}

/// `navigator.wgsl`.
pub const SHADER: Shader = Shader {
    name: "navigator",
    source: include_str!("../../shaders/navigator.wgsl"),
    prelude: &[
        NavParams::WGSL,
        NavFrame::WGSL,
        CameraParams::WGSL,
        GridParams::WGSL,
        COMMON_WGSL,
        GROUND_WGSL,
    ],
    specialise: &[],
    f16: false,
};

/// Stages of the frame, in recording order, for per-stage GPU timings.
const STAGES: usize = 6;

/// Everything a frame produces before it becomes a [`super::Plan`] (both backends).
pub(crate) struct FrameOut {
    pub local_goal: Vec2,
    pub best_patch: Option<usize>,
    pub posterior: Vec<f32>,
    pub occupancy: Vec<u32>,
    /// Per cell, 1 if the depth saw it occupied (before any memory); empty when the obstacle
    /// memory is off.
    pub seen_occupied: Vec<u32>,
    pub cost: Vec<f32>,
    pub samples: Vec<f32>,
    pub ctrl: Vec<f32>,
    pub scores: Vec<f32>,
    pub best: Option<usize>,
    /// Per-stage GPU milliseconds (encoder, egress, geometry, navpred, generator, critic) when
    /// profiling on an adapter with timestamps.
    pub stage_ms: Option<[f64; STAGES]>,
}

/// Per-frame host inputs (both backends: `GpuPipeline::run` and `Navigator::plan_cpu`).
pub(crate) struct FrameInputs<'a> {
    pub rgb: &'a [u8],
    pub depth: &'a [f32],
    pub goal_feat: &'a [f32],
    pub patch_feat: &'a [f32],
    pub velocity: [f32; 2],
    pub contacts: &'a [Vec2],
    /// The obstacle memory's cells (one flag per cell) or empty (off).
    pub memory: &'a [u32],
    pub seed: u64,
    /// `NavigatorConfig::min_local_goal` and the goal clamped into the window that replaces a
    /// closer `g_t`.
    pub min_local_goal: f32,
    pub fallback_goal: Vec2,
    /// Read back the posterior and the costmap too ([`super::NavigatorConfig::plan_detail`]).
    pub detail: bool,
}

/// The single-pool, single-submission GPU pipeline.
pub(crate) struct GpuPipeline {
    ctx: Arc<GpuContext>,
    pool: Pool,
    geometry: GeometryStage,
    rgb: TensorId,
    egress: EgressIo,
    navpred: NavPredIo,
    sampler: SamplerUniforms,
    frame_u: UniformId,
    contacts: TensorId,
    contact_cap: usize,
    memory: TensorId,
    goal: TensorId,
    ctrl: TensorId,
    critic: CriticTensors,
    dispatches: Vec<Dispatch>,
    /// Dispatch index ranges per stage, in [`FrameOut::stage_ms`] order.
    stage_ranges: [std::ops::Range<usize>; STAGES],
    timer: Option<GpuTimer>,
    profile: bool,
    cells: usize,
}

/// What the pipeline needs from the navigator besides the weights.
pub(crate) struct PipelineSpec<'a> {
    pub cfg: &'a NavigatorConfig,
    pub size: InputSize,
    pub patch_pixels: Vec<Vec2>,
    pub schedule: &'a DdpmSchedule,
    pub precision: Precision,
    /// The clearance refinement's basis (the navigator's; empty when it is off).
    pub refine_basis: &'a [f32],
}

impl GpuPipeline {
    pub(crate) fn new(
        ctx: Arc<GpuContext>,
        encoder: &EncoderWeights,
        heads: &HeadsWeights,
        spec: PipelineSpec<'_>,
    ) -> Result<Self> {
        let cfg = spec.cfg;
        let geo_cfg = &cfg.geometry;
        let cam = geo_cfg.camera;
        let grid = geo_cfg.grid;
        let (iw, ih) = (
            cam.intrinsics.width as usize,
            cam.intrinsics.height as usize,
        );
        let cells = grid.cells();
        let n_patches = spec.patch_pixels.len();
        let nc = cfg.candidates;
        let mut pb = PoolBuilder::new();
        // 1. Geometry (steps first: its clears happen at the start of the frame).
        let geometry = GeometryStage::declare(geo_cfg, &mut pb)?;
        // 2. Encoder on the raw RGB.
        let enc = GpuEncoder::declare(
            &ctx,
            &mut pb,
            encoder,
            spec.size,
            Some((iw, ih)),
            spec.precision,
        )?;
        let (gh, gw) = enc.grid;
        if gh * gw != n_patches {
            return Err(Error::config(
                "navigator",
                "patch rays do not match the encoder grid",
            ));
        }
        // 3. Egress on the encoder's tokens.
        let egress = EgressGpu::declare(&mut pb, heads, gh, gw, Some(enc.tokens))?;
        // `local_goal` (the next step) reads the depth along the soft arg-max ray.
        let local_goal_step = pb.step();
        pb.extend_to(geometry.tensors().depth, local_goal_step);
        // 4. Glue tensors.
        let patch_px = pb.persistent("nav.patch_px", n_patches as u64 * 8);
        let goal = pb.activation("nav.goal", 16, 0, FOREVER);
        let goal_vel = pb.activation("nav.goal_vel", 16, 0, FOREVER);
        let contact_cap = cfg.collision_frames.max(1) as usize;
        let contacts = pb.input("nav.contacts", contact_cap as u64 * 8, FOREVER);
        // In: the remembered cells; out (after `mark_contacts`): the depth's own occupied cells.
        let memory = pb.input("nav.memory", cells as u64 * 4, FOREVER);
        let nav_u = pb.uniform::<NavParams>("nav.params");
        let frame_u = pb.uniform::<NavFrame>("nav.frame");
        let cam_u = pb.uniform::<CameraParams>("nav.camera");
        let grid_u = pb.uniform::<GridParams>("nav.grid");
        // 5. Navigation predictor, grid softmax.
        let navpred = NavPredictorGpu::declare(&mut pb, heads)?;
        let post = *navpred
            .io
            .outs
            .last()
            .ok_or_else(|| Error::config("heads", "np_steps is 0"))?;
        let sm_u = pb.uniform::<SoftmaxParams>("nav.softmax");
        // 6. Generator on (P_K, [g_t, v]).
        // Side-conditioned candidates (when on): P's halves, from the `side_posterior` kernel.
        let side_t = (cfg.side_candidates > 0).then(|| SideTensors {
            post,
            goal,
            left: pb.activation("nav.post_left", cells as u64 * 4, 0, FOREVER),
            right: pb.activation("nav.post_right", cells as u64 * 4, 0, FOREVER),
        });
        let generator = GeneratorGpu::declare(
            &mut pb,
            heads,
            spec.schedule,
            nc,
            Some((post, goal_vel)),
            side_t.map(|t| SidePosteriors {
                left: t.left,
                right: t.right,
                per_side: cfg.side_candidates,
            }),
        )?;
        // 7. Control points, B-spline, critic.
        let ctrl = pb.activation("nav.ctrl", nc as u64 * 8 * 8, 0, FOREVER);
        let samples_bytes = (nc * cfg.samples) as u64 * 8;
        let samples = pb.activation("nav.samples", samples_bytes, 0, FOREVER);
        let bs_u = pb.uniform::<BsplineParams>("nav.bspline");
        let crit_grid_u = pb.uniform::<GridParams>("nav.critic_grid");
        let crit_u = pb.uniform::<CriticParams>("nav.critic");
        // The clearance refinement (when on) between the control points and the B-spline.
        let refining = cfg.refine_clearance > 0.0 && cfg.refine_iters > 0;
        let refine_decl = refining.then(|| {
            let basis = pb.input("nav.refine_basis", (cfg.samples * 8 * 4) as u64, FOREVER);
            (basis, pb.uniform::<RefineParams>("nav.refine"))
        });
        let scores = pb.activation("nav.scores", nc as u64 * 4, 0, FOREVER);
        let best = pb.activation("nav.best", 4, 0, FOREVER);
        let timer_decl = if ctx.has_timestamps() {
            // The dispatch count is known only after binding (267 at the defaults); the timer
            // is declared for an upper bound and used only if the frame fits.
            GpuTimerDecl::declare(&ctx, &mut pb, 1024)
        } else {
            None
        };
        let rb = |b: u64| b.div_ceil(256) * 256;
        let f = |n: usize| n as u64 * 4;
        pb.readback(
            rb(16)
                + rb(f(3 * cells))
                + 2 * rb(f(cells))
                + rb(samples_bytes)
                + rb(nc as u64 * 64)
                + rb(f(nc as usize))
                + rb(4)
                + rb(2 * 8 * 1024),
        );
        let pool = pb.build(&ctx)?;

        // Bind.
        let geometry = geometry.bind(&ctx, &pool)?;
        let enc = enc.bind(&ctx, &pool)?;
        let rgb = enc
            .rgb
            .ok_or_else(|| Error::config("navigator", "encoder without RGB"))?;
        let egress = egress.bind(&ctx, &pool)?;
        let navpred = navpred.bind(&ctx, &pool)?;
        let generator = generator.bind(&ctx, &pool)?;
        let pix: Vec<f32> = spec.patch_pixels.iter().flat_map(|p| [p.x, p.y]).collect();
        pool.write(&ctx, patch_px, &pix)?;
        let range = grid.x_max() - cam.position().x;
        pool.write_uniform(
            &ctx,
            nav_u,
            &NavParams {
                n_patches: n_patches as u32,
                cells: cells as u32,
                n_cand: nc,
                grid_w: gw as u32,
                max_range: range,
                inv2s2: 1.0 / (2.0 * cfg.goal_sigma * cfg.goal_sigma),
                residual_scale: heads.config.residual_scale,
                contact_r2: cfg.collision_radius * cfg.collision_radius,
                ..Default::default()
            },
        );
        pool.write_uniform(&ctx, cam_u, &cam.params());
        pool.write_uniform(&ctx, grid_u, &grid.params());
        pool.write_uniform(&ctx, crit_grid_u, &grid.params());
        pool.write_uniform(
            &ctx,
            sm_u,
            &SoftmaxParams {
                rows: 1,
                len: cells as u32,
                stride: cells as u32,
                ..Default::default()
            },
        );
        let bs = BsplineParams::new(nc, 8, cfg.samples);
        pool.write_uniform(&ctx, bs_u, &bs);
        pool.write_uniform(
            &ctx,
            crit_u,
            &CriticParams::new(
                nc,
                cfg.samples,
                1.0 / geo_cfg.costmap.lambda_d,
                cfg.critic_clearance,
            )
            .with_view_cost(cfg.critic_view_cost),
        );
        let gt: &GeometryTensors = geometry.tensors();
        // Every navigator.wgsl entry reads `p`; each call binds the rest by name.
        let glue = |entry: &'static str| -> Result<crate::gpu::KernelDispatch<'_>> {
            Ok(ctx
                .kernel(&SHADER, entry)?
                .dispatch(&ctx)
                .uniform("p", pool.uniform_binding(nav_u)))
        };
        let b = |id: TensorId| pool.binding(id);
        let u = |id: UniformId| pool.uniform_binding(id);
        let mark = glue("mark_contacts")?
            .uniform("fr", u(frame_u))
            .uniform("grid", u(grid_u))
            .storage("state", b(gt.edt.state))
            .storage("contacts", b(contacts))
            .storage("memory", b(memory))
            .build(flat_groups(cells as u32))?;
        // One workgroup: the argmax is a workgroup reduction.
        let local_goal = glue("local_goal")?
            .uniform("fr", u(frame_u))
            .uniform("cam", u(cam_u))
            .uniform("grid", u(grid_u))
            .storage("logits", b(egress.io.logits))
            .storage("patch_px", b(patch_px))
            .storage("goal", b(goal))
            .storage("goal_vel", b(goal_vel))
            .storage("depth", b(gt.depth))
            .build([1, 1, 1])?;
        let bev = glue("bev_input")?
            .uniform("grid", u(grid_u))
            .storage("goal", b(goal))
            .storage("state", b(gt.edt.state))
            .storage("bev", b(navpred.io.input))
            .build(flat_groups(cells as u32))?;
        let softmax = ctx
            .kernel(&SM_SHADER, "softmax")?
            .dispatch(&ctx)
            .label("grid_softmax")
            .uniform("p", u(sm_u))
            .storage("x", b(post))
            .build([1, 1, 1])?;
        let cps = glue("control_points")?
            .storage("goal", b(goal))
            .storage("x", b(generator.io.x))
            .storage("ctrl", b(ctrl))
            .build(flat_groups(nc * 8))?;
        let refine = match refine_decl {
            Some((basis, ru)) => {
                let rp =
                    RefineParams::new(nc, 8, cfg.samples, cfg.refine_iters, cfg.refine_clearance);
                pool.write_uniform(&ctx, ru, &rp);
                pool.write(&ctx, basis, spec.refine_basis)?;
                let t = RefineTensors {
                    basis,
                    dist: gt.edt.dist,
                    ctrl,
                };
                Some(refine::dispatch(&ctx, &pool, crit_grid_u, ru, nc, &t)?)
            }
            None => None,
        };
        let spline = bspline::dispatch(&ctx, &pool, bs_u, &bs, ctrl, samples)?;
        let critic_t = CriticTensors {
            samples,
            dist: gt.edt.dist,
            state: gt.edt.state,
            scores,
            best,
            cost: gt.cost,
        };
        let crit = critic::dispatch(&ctx, &pool, crit_grid_u, crit_u, &critic_t)?;

        let mut d: Vec<Dispatch> = Vec::new();
        let mut ranges: Vec<std::ops::Range<usize>> = Vec::new();
        let mut stage = |d: &mut Vec<Dispatch>, items: Vec<Dispatch>| {
            let s = d.len();
            d.extend(items);
            ranges.push(s..d.len());
        };
        let geo_d = geometry.dispatches().to_vec();
        let mut geo_all = geo_d[..2].to_vec();
        geo_all.push(mark);
        geo_all.extend_from_slice(&geo_d[2..]);
        // Recording order: geometry, encoder, egress (+ local goal), navpred (+ BEV, softmax),
        // generator, decode + critic. Timings are reported in STAGES order below.
        stage(&mut d, geo_all);
        stage(&mut d, enc.dispatches);
        let mut eg = egress.dispatches;
        eg.push(local_goal);
        stage(&mut d, eg);
        let mut np = vec![bev];
        np.extend(navpred.dispatches);
        np.push(softmax);
        stage(&mut d, np);
        let side_d = match &side_t {
            Some(t) => Some(sides::dispatch(&ctx, &pool, grid_u, t)?),
            None => None,
        };
        stage(
            &mut d,
            side_d.into_iter().chain(generator.dispatches).collect(),
        );
        stage(
            &mut d,
            std::iter::once(cps)
                .chain(refine)
                .chain([spline, crit])
                .collect(),
        );
        let [geo_r, enc_r, eg_r, np_r, gen_r, cr_r]: [std::ops::Range<usize>; STAGES] = ranges
            .try_into()
            .map_err(|_| Error::Pool("stage ranges".into()))?;
        let timer = match timer_decl {
            Some(t) if d.len() <= 1024 => Some(t.build(&ctx)?),
            _ => None,
        };
        Ok(Self {
            pool,
            geometry,
            rgb,
            egress: egress.io,
            navpred: navpred.io,
            sampler: generator.io.sampler,
            frame_u,
            contacts,
            contact_cap,
            memory,
            goal,
            ctrl,
            critic: critic_t,
            dispatches: d,
            stage_ranges: [enc_r, eg_r, geo_r, np_r, gen_r, cr_r],
            timer,
            profile: false,
            cells,
            ctx,
        })
    }

    /// Per-stage GPU timestamps from the next frame on (when the adapter has them); returns
    /// whether they are available.
    pub(crate) fn set_profiling(&mut self, on: bool) -> bool {
        self.profile = on && self.timer.is_some();
        self.timer.is_some()
    }

    /// The pool (memory report, counters).
    pub(crate) fn pool(&self) -> &Pool {
        &self.pool
    }

    /// Dispatches per frame.
    pub(crate) fn dispatch_count(&self) -> usize {
        self.dispatches.len()
    }

    /// The adapter, in words.
    pub(crate) fn describe(&self) -> String {
        self.ctx.describe()
    }

    /// Uploads the frame's inputs, submits every stage once, reads the results back once.
    pub(crate) fn run(&self, inp: &FrameInputs<'_>) -> Result<FrameOut> {
        let ctx = &*self.ctx;
        let pool = &self.pool;
        if inp.contacts.len() > self.contact_cap {
            return Err(Error::InvalidInput {
                what: "contacts",
                reason: format!(
                    "{} remembered, capacity {}",
                    inp.contacts.len(),
                    self.contact_cap
                ),
            });
        }
        // Uploads are in 4-byte words: only an odd-sized image needs a padded copy.
        if inp.rgb.len().is_multiple_of(4) {
            pool.write(ctx, self.rgb, inp.rgb)?;
        } else {
            let mut padded = inp.rgb.to_vec();
            padded.resize(inp.rgb.len().div_ceil(4) * 4, 0);
            pool.write(ctx, self.rgb, &padded)?;
        }
        self.geometry.upload_depth(ctx, pool, inp.depth)?;
        pool.write(ctx, self.egress.goal_feat, inp.goal_feat)?;
        pool.write(ctx, self.egress.patch_feat, inp.patch_feat)?;
        if !inp.contacts.is_empty() {
            let c: Vec<f32> = inp.contacts.iter().flat_map(|p| [p.x, p.y]).collect();
            pool.write(ctx, self.contacts, &c)?;
        }
        let memory = !inp.memory.is_empty();
        if memory {
            if inp.memory.len() != self.cells {
                return Err(Error::InvalidInput {
                    what: "obstacle memory",
                    reason: format!("{} cells, the grid has {}", inp.memory.len(), self.cells),
                });
            }
            pool.write(ctx, self.memory, inp.memory)?;
        }
        pool.write_uniform(
            ctx,
            self.frame_u,
            &NavFrame {
                v: inp.velocity[0],
                w: inp.velocity[1],
                n_contacts: inp.contacts.len() as u32,
                min_local_goal: inp.min_local_goal,
                fallback_goal_x: inp.fallback_goal.x,
                fallback_goal_y: inp.fallback_goal.y,
                memory: memory as u32,
                ..Default::default()
            },
        );
        self.sampler.set_seed(ctx, pool, inp.seed);
        let occ = self.geometry.tensors().edt.state;
        let cost = self.geometry.tensors().cost;
        let post = *self.navpred.outs.last().expect("declared with ≥1 step");
        let mut outputs = vec![
            self.goal,
            occ,
            self.critic.samples,
            self.ctrl,
            self.critic.scores,
            self.critic.best,
        ];
        if inp.detail {
            outputs.extend([post, cost]);
        }
        if memory {
            outputs.push(self.memory);
        }
        let (off, len) = self.navpred.state_range;
        let timer = self.timer.as_ref().filter(|_| self.profile);
        let r = submit_and_read(
            ctx,
            pool,
            |enc| {
                self.geometry.record_pre(enc, pool);
                pool.clear_range(enc, self.navpred.zz, off, len);
            },
            &self.dispatches,
            timer,
            &outputs,
        )?;
        let g: Vec<f32> = r.get(self.goal)?;
        let best_patch = g[2].to_bits();
        let cr = critic::parse_result(r.bytes(self.critic.scores)?, r.bytes(self.critic.best)?);
        let stage_ms = (!r.pass_ms.is_empty()).then(|| {
            let mut s = [0.0; STAGES];
            for (k, range) in self.stage_ranges.iter().enumerate() {
                s[k] = r.pass_ms[range.clone()].iter().sum();
            }
            s
        });
        let seen_occupied = if memory {
            let mut m: Vec<u32> = r.get(self.memory)?;
            m.truncate(self.cells);
            m
        } else {
            Vec::new()
        };
        let (posterior, cost) = if inp.detail {
            let mut p: Vec<f32> = r.get(post)?;
            p.truncate(self.cells);
            (p, r.get(cost)?)
        } else {
            (Vec::new(), Vec::new())
        };
        Ok(FrameOut {
            local_goal: Vec2::new(g[0], g[1]),
            best_patch: (best_patch != u32::MAX).then_some(best_patch as usize),
            posterior,
            occupancy: r.get(occ)?,
            seen_occupied,
            cost,
            samples: r.get(self.critic.samples)?,
            ctrl: r.get(self.ctrl)?,
            scores: cr.scores,
            best: cr.best,
            stage_ms,
        })
    }
}

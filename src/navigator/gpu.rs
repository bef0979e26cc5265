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
    COMMON_WGSL, Declared, Dispatch, GpuContext, GpuStruct, GpuTimer, GpuTimerDecl, Graph, OpId,
    Pool, PoolBuilder, Shader, TensorId, UniformId, flat_groups, pool::FOREVER, submit_and_read,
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
    /// Read back the posterior and the costmap too: the plan's detail
    /// ([`super::NavigatorConfig::plan_detail`]) or the route search ([`super::route`]) needs
    /// them. (The CPU frame has them anyway.)
    pub grids: bool,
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

/// The frame's stages' dispatches in recording order, one list, and each stage's index range.
fn in_stage_order(
    stages: [Vec<Dispatch>; STAGES],
) -> (Vec<Dispatch>, [std::ops::Range<usize>; STAGES]) {
    let mut d = Vec::new();
    let ranges = stages.map(|items| {
        let s = d.len();
        d.extend(items);
        s..d.len()
    });
    (d, ranges)
}

/// The read-back buffer's size: the frame's outputs, each 256-byte aligned.
fn readback_bytes(cells: usize, nc: u32, samples: u32) -> u64 {
    let rb = |b: u64| b.div_ceil(256) * 256;
    let f = |n: usize| n as u64 * 4;
    rb(16)
        + rb(f(3 * cells))
        + 2 * rb(f(cells))
        + rb((nc * samples) as u64 * 8)
        + rb(nc as u64 * 64)
        + rb(f(nc as usize))
        + rb(4)
        + rb(2 * 8 * 1024)
}

/// `navigator.wgsl`'s own tensors and uniforms (the glue between the stages).
struct GlueTensors {
    n_patches: u32,
    patch_px: TensorId,
    goal: TensorId,
    goal_vel: TensorId,
    contact_cap: usize,
    contacts: TensorId,
    /// In: the remembered cells; out (after `mark_contacts`): the depth's own occupied cells.
    memory: TensorId,
    nav_u: UniformId,
    frame_u: UniformId,
    cam_u: UniformId,
    grid_u: UniformId,
    sm_u: UniformId,
}

/// The stages' tensors the glue kernels read or write.
struct GlueIo {
    logits: TensorId,
    bev: TensorId,
    post: TensorId,
}

impl GlueTensors {
    fn declare(
        pb: &mut PoolBuilder,
        cfg: &NavigatorConfig,
        cells: usize,
        n_patches: usize,
    ) -> Self {
        let contact_cap = cfg.collision_frames.max(1) as usize;
        Self {
            n_patches: n_patches as u32,
            patch_px: pb.persistent("nav.patch_px", n_patches as u64 * 8),
            goal: pb.activation("nav.goal", 16, 0, FOREVER),
            goal_vel: pb.activation("nav.goal_vel", 16, 0, FOREVER),
            contact_cap,
            contacts: pb.input("nav.contacts", contact_cap as u64 * 8, FOREVER),
            memory: pb.input("nav.memory", cells as u64 * 4, FOREVER),
            nav_u: pb.uniform::<NavParams>("nav.params"),
            frame_u: pb.uniform::<NavFrame>("nav.frame"),
            cam_u: pb.uniform::<CameraParams>("nav.camera"),
            grid_u: pb.uniform::<GridParams>("nav.grid"),
            sm_u: pb.uniform::<SoftmaxParams>("nav.softmax"),
        }
    }

    /// The fixed uniforms: sizes and constants, the camera, the grid, the grid softmax.
    fn write_uniforms(
        &self,
        ctx: &GpuContext,
        pool: &Pool,
        cfg: &NavigatorConfig,
        heads: &HeadsWeights,
        grid_w: usize,
    ) {
        let (cam, grid) = (cfg.geometry.camera, cfg.geometry.grid);
        let cells = grid.cells() as u32;
        pool.write_uniform(
            ctx,
            self.nav_u,
            &NavParams {
                n_patches: self.n_patches,
                cells,
                n_cand: cfg.candidates,
                grid_w: grid_w as u32,
                max_range: grid.x_max() - cam.position().x,
                inv2s2: 1.0 / (2.0 * cfg.goal_sigma * cfg.goal_sigma),
                residual_scale: heads.config.residual_scale,
                contact_r2: cfg.collision_radius * cfg.collision_radius,
                ..Default::default()
            },
        );
        pool.write_uniform(ctx, self.cam_u, &cam.params());
        pool.write_uniform(ctx, self.grid_u, &grid.params());
        pool.write_uniform(
            ctx,
            self.sm_u,
            &SoftmaxParams {
                rows: 1,
                len: cells,
                stride: cells,
                ..Default::default()
            },
        );
    }

    /// The glue dispatches: `mark_contacts`, `local_goal`, `bev_input` and the grid softmax
    /// (`control_points` is the decode stage's first op).
    fn dispatches(
        &self,
        ctx: &GpuContext,
        pool: &Pool,
        gt: &GeometryTensors,
        io: &GlueIo,
        cells: usize,
    ) -> Result<[Dispatch; 4]> {
        // Every navigator.wgsl entry reads `p`; each call binds the rest by name.
        let glue = |entry: &'static str| -> Result<crate::gpu::KernelDispatch<'_>> {
            Ok(ctx
                .kernel(&SHADER, entry)?
                .dispatch(ctx)
                .uniform("p", pool.uniform_binding(self.nav_u)))
        };
        let b = |id: TensorId| pool.binding(id);
        let u = |id: UniformId| pool.uniform_binding(id);
        let mark = glue("mark_contacts")?
            .uniform("fr", u(self.frame_u))
            .uniform("grid", u(self.grid_u))
            .storage("state", b(gt.edt.state))
            .storage("contacts", b(self.contacts))
            .storage("memory", b(self.memory))
            .build(flat_groups(cells as u32))?;
        // One workgroup: the argmax is a workgroup reduction.
        let local_goal = glue("local_goal")?
            .uniform("fr", u(self.frame_u))
            .uniform("cam", u(self.cam_u))
            .uniform("grid", u(self.grid_u))
            .storage("logits", b(io.logits))
            .storage("patch_px", b(self.patch_px))
            .storage("goal", b(self.goal))
            .storage("goal_vel", b(self.goal_vel))
            .storage("depth", b(gt.depth))
            .build([1, 1, 1])?;
        let bev = glue("bev_input")?
            .uniform("grid", u(self.grid_u))
            .storage("goal", b(self.goal))
            .storage("state", b(gt.edt.state))
            .storage("bev", b(io.bev))
            .build(flat_groups(cells as u32))?;
        let softmax = ctx
            .kernel(&SM_SHADER, "softmax")?
            .dispatch(ctx)
            .label("grid_softmax")
            .uniform("p", u(self.sm_u))
            .storage("x", b(io.post))
            .build([1, 1, 1])?;
        Ok([mark, local_goal, bev, softmax])
    }
}

/// The decode stage on the kernel graph: the control points (`control_points` in
/// navigator.wgsl, on the generator's `x`), the refinement when on, the B-spline and the critic,
/// with the tensors read back.
struct DecodeStage {
    ctrl: TensorId,
    critic: CriticTensors,
    ops: std::ops::Range<OpId>,
}

impl DecodeStage {
    fn declare(
        g: &mut Graph,
        cfg: &NavigatorConfig,
        glue: &GlueTensors,
        x: TensorId,
        gt: &GeometryTensors,
        refine_basis: &[f32],
    ) -> Result<Self> {
        let nc = cfg.candidates;
        let first = OpId(g.op_count());
        let ctrl = g.output("nav.ctrl", nc as u64 * 8 * 8)?;
        let samples = g.output("nav.samples", (nc * cfg.samples) as u64 * 8)?;
        let critic = CriticTensors {
            samples,
            dist: gt.edt.dist,
            state: gt.edt.state,
            scores: g.output("nav.scores", nc as u64 * 4)?,
            best: g.output("nav.best", 4)?,
            cost: gt.cost,
        };
        let grid_u = g.uniform("nav.critic_grid", &cfg.geometry.grid.params());
        let critic_params = CriticParams::new(
            nc,
            cfg.samples,
            1.0 / cfg.geometry.costmap.lambda_d,
            cfg.critic_clearance,
        )
        .with_view_cost(cfg.critic_view_cost);
        let crit_u = g.uniform("nav.critic", &critic_params);
        let bs = BsplineParams::new(nc, 8, cfg.samples);
        let bs_u = g.uniform("nav.bspline", &bs);
        g.op(&SHADER, "control_points")
            .uniform("p", glue.nav_u)
            .bind("goal", glue.goal)
            .bind("x", x)
            .bind("ctrl", ctrl)
            .dispatch(flat_groups(nc * 8))?;
        if cfg.refine_clearance > 0.0 && cfg.refine_iters > 0 {
            let rp = RefineParams::new(nc, 8, cfg.samples, cfg.refine_iters, cfg.refine_clearance);
            let t = RefineTensors {
                basis: g.persistent("nav.refine_basis", refine_basis)?,
                dist: gt.edt.dist,
                ctrl,
            };
            let ru = g.uniform("nav.refine", &rp);
            refine::declare(g, grid_u, ru, nc, &t)?;
        }
        bspline::declare(g, bs_u, &bs, ctrl, samples)?;
        critic::declare(g, grid_u, crit_u, &critic)?;
        Ok(Self {
            ctrl,
            critic,
            ops: first..OpId(g.op_count()),
        })
    }
}

/// Every stage of the frame declared on one pool builder, in recording order (the pool's
/// lifetimes follow it), before the pool exists.
struct FrameDecl {
    geometry: crate::geometry::stage::GeometryDecl,
    enc: crate::encoder::gpu::EncoderDecl,
    egress: Declared<EgressIo>,
    glue: GlueTensors,
    navpred: Declared<NavPredIo>,
    post: TensorId,
    /// The side posteriors' tensors and op, when on.
    side_t: Option<(SideTensors, OpId)>,
    generator: Declared<crate::heads::gpu::GeneratorIo>,
    decode: DecodeStage,
    timer_decl: Option<GpuTimerDecl>,
    /// The encoder's patch grid width.
    gw: usize,
}

impl FrameDecl {
    fn declare(
        ctx: &GpuContext,
        g: &mut Graph,
        encoder: &EncoderWeights,
        heads: &HeadsWeights,
        spec: &PipelineSpec<'_>,
    ) -> Result<Self> {
        let cfg = spec.cfg;
        let geo_cfg = &cfg.geometry;
        let cam = geo_cfg.camera;
        let (iw, ih) = (
            cam.intrinsics.width as usize,
            cam.intrinsics.height as usize,
        );
        let cells = geo_cfg.grid.cells();
        let n_patches = spec.patch_pixels.len();
        let nc = cfg.candidates;
        // 1. Geometry (steps first: its clears happen at the start of the frame).
        let geometry = GeometryStage::declare(geo_cfg, g)?;
        // The stages after it still declare their tensors and steps by hand.
        let pb = g.pool_builder();
        // 2. Encoder on the raw RGB.
        let enc = GpuEncoder::declare(ctx, pb, encoder, spec.size, Some((iw, ih)), spec.precision)?;
        let (gh, gw) = enc.grid;
        if gh * gw != n_patches {
            return Err(Error::config(
                "navigator",
                "patch rays do not match the encoder grid",
            ));
        }
        // 3. Egress on the encoder's tokens.
        let egress = EgressGpu::declare(pb, heads, gh, gw, Some(enc.tokens))?;
        // `local_goal` (the next step) reads the depth along the soft arg-max ray.
        let local_goal_step = pb.step();
        pb.extend_to(geometry.tensors().depth, local_goal_step);
        // 4. Glue tensors and uniforms.
        let glue = GlueTensors::declare(pb, cfg, cells, n_patches);
        // 5. Navigation predictor, grid softmax.
        let navpred = NavPredictorGpu::declare(pb, heads)?;
        let post = *navpred
            .io
            .outs
            .last()
            .ok_or_else(|| Error::config("heads", "np_steps is 0"))?;
        // 6. Generator on (P_K, [g_t, v]).
        // Side-conditioned candidates (when on): P's halves, from the `side_posterior` op on the
        // graph; outputs, since the generator (still declared by hand) reads them.
        let side_t = if cfg.side_candidates > 0 {
            let t = SideTensors {
                post,
                goal: glue.goal,
                left: g.output("nav.post_left", cells as u64 * 4)?,
                right: g.output("nav.post_right", cells as u64 * 4)?,
            };
            Some((t, sides::declare(g, glue.grid_u, &t)?))
        } else {
            None
        };
        let pb = g.pool_builder();
        let generator = GeneratorGpu::declare(
            pb,
            heads,
            spec.schedule,
            nc,
            Some((post, glue.goal_vel)),
            side_t.map(|(t, _)| SidePosteriors {
                left: t.left,
                right: t.right,
                per_side: cfg.side_candidates,
            }),
        )?;
        // 7. Control points, (refinement,) B-spline, critic.
        let decode = DecodeStage::declare(
            g,
            cfg,
            &glue,
            generator.io.x,
            geometry.tensors(),
            spec.refine_basis,
        )?;
        let timer_decl = if ctx.has_timestamps() {
            // The dispatch count is known only after binding (267 at the defaults); the timer
            // is declared for an upper bound and used only if the frame fits.
            GpuTimerDecl::declare(ctx, g.pool_builder(), 1024)
        } else {
            None
        };
        Ok(Self {
            geometry,
            enc,
            egress,
            glue,
            navpred,
            post,
            side_t,
            generator,
            decode,
            timer_decl,
            gw,
        })
    }
}

impl GpuPipeline {
    pub(crate) fn new(
        ctx: Arc<GpuContext>,
        encoder: &EncoderWeights,
        heads: &HeadsWeights,
        spec: PipelineSpec<'_>,
    ) -> Result<Self> {
        let cfg = spec.cfg;
        let cells = cfg.geometry.grid.cells();
        let nc = cfg.candidates;
        let mut g = Graph::new();
        let decl = FrameDecl::declare(&ctx, &mut g, encoder, heads, &spec)?;
        let (glue, post, side_t, decode) = (decl.glue, decl.post, decl.side_t, decl.decode);
        g.pool_builder()
            .readback(readback_bytes(cells, nc, cfg.samples));
        let built = g.build(&ctx)?;

        // Bind.
        let geometry = decl.geometry.bind(&built);
        let decode_d = built.ops(decode.ops.clone()).to_vec();
        let pool = built.pool;
        let enc = decl.enc.bind(&ctx, &pool)?;
        let rgb = enc
            .rgb
            .ok_or_else(|| Error::config("navigator", "encoder without RGB"))?;
        let egress = decl.egress.bind(&ctx, &pool)?;
        let navpred = decl.navpred.bind(&ctx, &pool)?;
        let generator = decl.generator.bind(&ctx, &pool)?;
        let pix: Vec<f32> = spec.patch_pixels.iter().flat_map(|p| [p.x, p.y]).collect();
        pool.write(&ctx, glue.patch_px, &pix)?;
        glue.write_uniforms(&ctx, &pool, cfg, heads, decl.gw);
        let gt: &GeometryTensors = geometry.tensors();
        let io = GlueIo {
            logits: egress.io.logits,
            bev: navpred.io.input,
            post,
        };
        let [mark, local_goal, bev, softmax] = glue.dispatches(&ctx, &pool, gt, &io, cells)?;
        let side_d = side_t.map(|(_, op)| built.dispatches[op.0].clone());

        // Recording order: geometry (+ the contacts after the occupancy), encoder, egress
        // (+ local goal), navpred (+ BEV, softmax), generator (after the side posteriors),
        // decode + critic. Timings are reported in STAGES order below.
        let geo_d = geometry.dispatches();
        let mut geo_all = geo_d[..2].to_vec();
        geo_all.push(mark);
        geo_all.extend_from_slice(&geo_d[2..]);
        let mut eg = egress.dispatches;
        eg.push(local_goal);
        let mut np = vec![bev];
        np.extend(navpred.dispatches);
        np.push(softmax);
        let gen_d = side_d.into_iter().chain(generator.dispatches).collect();
        let (d, [geo_r, enc_r, eg_r, np_r, gen_r, cr_r]) =
            in_stage_order([geo_all, enc.dispatches, eg, np, gen_d, decode_d]);
        let timer = match decl.timer_decl {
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
            frame_u: glue.frame_u,
            contacts: glue.contacts,
            contact_cap: glue.contact_cap,
            memory: glue.memory,
            goal: glue.goal,
            ctrl: decode.ctrl,
            critic: decode.critic,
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

    /// Writes the frame's inputs and per-frame uniforms into the pool; returns whether the
    /// obstacle memory is on this frame.
    fn upload(&self, inp: &FrameInputs<'_>) -> Result<bool> {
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
        Ok(memory)
    }

    /// Uploads the frame's inputs, submits every stage once, reads the results back once.
    pub(crate) fn run(&self, inp: &FrameInputs<'_>) -> Result<FrameOut> {
        let ctx = &*self.ctx;
        let pool = &self.pool;
        let memory = self.upload(inp)?;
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
        if inp.grids {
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
        let (posterior, cost) = if inp.grids {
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

//! The GPU backend of the navigator: every stage recorded on **one** kernel graph (one pool, one
//! list of dispatches), submitted once per frame with one read-back.
//!
//! Recording order (= the dispatch order and the order of the pool's lifetime steps, which come
//! from the ops' uses, so activations are shared only between tensors whose uses do not overlap): geometry (occupancy points, occupancy cells,
//! `mark_contacts`, EDT columns, EDT rows, costmap) → encoder (preprocess … final LayerNorm) →
//! egress head → `local_goal` (argmax + ray ∩ ground → `g_t`) → `bev_input` → navigation
//! predictor → grid softmax (`P_K`) → generator + DDPM → `control_points` → B-spline → critic.
//! Host-written inputs (RGB, depth, goal and patch features, contacts) and the tensors the
//! frame's clears touch (occupancy, reach, recurrent state: cleared before the first dispatch)
//! are graph inputs, alive from step 0.

use std::sync::Arc;

use glam::Vec2;

use crate::diffusion::ddpm::DdpmSchedule;
use crate::encoder::weights::EncoderWeights;
use crate::encoder::{InputSize, Precision};
use crate::error::{Error, Result};
use crate::geometry::bspline::{self, BsplineParams};
use crate::geometry::camera::{CameraParams, GROUND_WGSL};
use crate::geometry::critic::{self, CriticParams, CriticTensors};
use crate::geometry::grid::{Grid, GridParams};
use crate::geometry::refine::{self, RefineParams, RefineTensors};
use crate::geometry::stage::{GeometryStage, GeometryTensors};
use crate::gpu::{
    COMMON_WGSL, Dispatch, GpuContext, GpuStruct, GpuTimer, GpuTimerDecl, Graph, OpId, Pool,
    Shader, TensorId, UniformId, flat_groups, submit_and_read,
};
use crate::heads::HeadsWeights;
use crate::heads::gpu::{EgressIo, NavPredIo, SamplerUniforms};
use crate::navigator::NavigatorConfig;
use crate::navigator::stages::{GpuFrame, GpuSetup, TIMINGS, Timing, need};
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

/// Everything a frame produces before it becomes a [`super::Plan`] (both backends).
pub(crate) struct FrameOut {
    pub local_goal: Vec2,
    pub best_patch: Option<usize>,
    /// P over the grid (`None`: the GPU frame did not read it back, `FrameInputs::grids`).
    pub posterior: Option<Grid<f32>>,
    pub occupancy: Grid<u32>,
    /// Per cell, 1 if the depth saw it occupied (before any memory); empty when the obstacle
    /// memory is off.
    pub seen_occupied: Vec<u32>,
    /// The costmap (`None` as for `posterior`).
    pub cost: Option<Grid<f32>>,
    pub samples: Vec<f32>,
    pub ctrl: Vec<f32>,
    pub scores: Vec<f32>,
    pub best: Option<usize>,
    /// Per-stage GPU milliseconds (encoder, egress, geometry, navpred, generator, critic) when
    /// profiling on an adapter with timestamps.
    pub stage_ms: Option<[f64; TIMINGS]>,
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
    /// `P_K` (the predictor's last output after the grid softmax).
    post: TensorId,
    ctrl: TensorId,
    critic: CriticTensors,
    dispatches: Vec<Dispatch>,
    read_back: ReadBack,
    /// Each stage's timing slot and dispatch index range.
    stage_ranges: Vec<(Timing, std::ops::Range<usize>)>,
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

/// `navigator.wgsl`'s own tensors and uniforms (the glue between the stages), on the graph.
pub(crate) struct GlueTensors {
    pub goal: TensorId,
    pub goal_vel: TensorId,
    contact_cap: usize,
    contacts: TensorId,
    /// In: the remembered cells; out (after `mark_contacts`): the depth's own occupied cells.
    pub memory: TensorId,
    patch_px: TensorId,
    nav_u: UniformId,
    frame_u: UniformId,
    cam_u: UniformId,
    pub grid_u: UniformId,
}

impl GlueTensors {
    /// The tensors, the patch rays' pixels, and the uniforms with their values (`nav.frame`'s
    /// are written per frame).
    fn declare(
        g: &mut Graph,
        spec: &PipelineSpec<'_>,
        heads: &HeadsWeights,
        grid_w: usize,
    ) -> Result<Self> {
        let cfg = spec.cfg;
        let (cam, grid) = (cfg.geometry.camera, cfg.geometry.grid);
        let cells = grid.cells();
        let contact_cap = cfg.collision_frames.max(1) as usize;
        let pix: Vec<f32> = spec.patch_pixels.iter().flat_map(|p| [p.x, p.y]).collect();
        let nav = NavParams {
            n_patches: spec.patch_pixels.len() as u32,
            cells: cells as u32,
            n_cand: cfg.candidates,
            grid_w: grid_w as u32,
            max_range: grid.x_max() - cam.position().x,
            inv2s2: 1.0 / (2.0 * cfg.goal_sigma * cfg.goal_sigma),
            residual_scale: heads.config.residual_scale,
            contact_r2: cfg.collision_radius * cfg.collision_radius,
            ..Default::default()
        };
        let memory = g.input("nav.memory", cells as u64 * 4)?;
        g.keep(memory);
        Ok(Self {
            // Read back: an output. (`goal_vel` is read by the generator only.)
            goal: g.output("nav.goal", 16)?,
            goal_vel: g.tensor("nav.goal_vel", 16)?,
            contact_cap,
            contacts: g.input("nav.contacts", contact_cap as u64 * 8)?,
            memory,
            patch_px: g.persistent("nav.patch_px", &pix)?,
            nav_u: g.uniform("nav.params", &nav),
            frame_u: g.uniform("nav.frame", &NavFrame::default()),
            cam_u: g.uniform("nav.camera", &cam.params()),
            grid_u: g.uniform("nav.grid", &grid.params()),
        })
    }

    /// `mark_contacts` (after the occupancy passes): the remembered contacts and cells into the
    /// occupancy grid.
    pub(crate) fn mark_contacts(
        &self,
        g: &mut Graph,
        gt: &GeometryTensors,
        cells: usize,
    ) -> Result<OpId> {
        g.op(&SHADER, "mark_contacts")
            .uniform("p", self.nav_u)
            .uniform("fr", self.frame_u)
            .uniform("grid", self.grid_u)
            .bind("state", gt.edt.state)
            .bind("contacts", self.contacts)
            .bind("memory", self.memory)
            .dispatch(flat_groups(cells as u32))
    }

    /// `local_goal`: the egress arg-max's ray against the ground (or the depth) → `g_t`. One
    /// workgroup: the arg-max is a workgroup reduction.
    pub(crate) fn local_goal(
        &self,
        g: &mut Graph,
        logits: TensorId,
        depth: TensorId,
    ) -> Result<OpId> {
        g.op(&SHADER, "local_goal")
            .uniform("p", self.nav_u)
            .uniform("fr", self.frame_u)
            .uniform("cam", self.cam_u)
            .uniform("grid", self.grid_u)
            .bind("logits", logits)
            .bind("patch_px", self.patch_px)
            .bind("goal", self.goal)
            .bind("goal_vel", self.goal_vel)
            .bind("depth", depth)
            .dispatch([1, 1, 1])
    }

    /// `bev_input`: occupancy and `g_t`'s heat-map into the predictor's input.
    pub(crate) fn bev_input(
        &self,
        g: &mut Graph,
        state: TensorId,
        bev: TensorId,
        cells: usize,
    ) -> Result<OpId> {
        g.op(&SHADER, "bev_input")
            .uniform("p", self.nav_u)
            .uniform("grid", self.grid_u)
            .bind("goal", self.goal)
            .bind("state", state)
            .bind("bev", bev)
            .dispatch(flat_groups(cells as u32))
    }
}

/// The grid softmax on the predictor's last route logits, in place (`P_K`). One workgroup.
pub(crate) fn grid_softmax(g: &mut Graph, post: TensorId, cells: usize) -> Result<OpId> {
    let sm = SoftmaxParams {
        rows: 1,
        len: cells as u32,
        stride: cells as u32,
        ..Default::default()
    };
    let u = g.uniform("nav.softmax", &sm);
    g.op(&SM_SHADER, "softmax")
        .label("grid_softmax")
        .uniform("p", u)
        .bind("x", post)
        .dispatch([1, 1, 1])
}

/// The decode stage on the kernel graph: the control points (`control_points` in
/// navigator.wgsl, on the generator's `x`), the refinement when on, the B-spline and the critic,
/// with the tensors read back.
pub(crate) struct DecodeStage {
    pub ctrl: TensorId,
    pub critic: CriticTensors,
}

impl DecodeStage {
    pub(crate) fn declare(
        g: &mut Graph,
        cfg: &NavigatorConfig,
        glue: &GlueTensors,
        x: TensorId,
        gt: &GeometryTensors,
        refine_basis: &[f32],
    ) -> Result<Self> {
        let nc = cfg.candidates;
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
        Ok(Self { ctrl, critic })
    }
}

/// Every stage of the frame recorded on one graph, in [`stages::STAGES`] order (the pool's
/// lifetimes and the dispatch list follow it), with the timer and the read-back room.
struct FrameDecl {
    frame: GpuFrame,
    timer_decl: Option<GpuTimerDecl>,
    read_back: ReadBack,
}

/// What a frame reads back: the plan's tensors always (`g_t`, occupancy, samples, control points,
/// scores, best), P and the costmap where asked (`FrameInputs::grids`), the depth's own occupied
/// cells with the obstacle memory on. The one list both the read-back room and each frame use.
#[derive(Clone, Copy, Debug)]
struct ReadBack {
    plan: [TensorId; 6],
    grids: [TensorId; 2],
    memory: TensorId,
}

impl ReadBack {
    fn of(&self, grids: bool, memory: bool) -> Vec<TensorId> {
        let mut v = self.plan.to_vec();
        if grids {
            v.extend(self.grids);
        }
        if memory {
            v.push(self.memory);
        }
        v
    }
}

impl FrameDecl {
    fn declare(
        ctx: &GpuContext,
        g: &mut Graph,
        encoder: &EncoderWeights,
        heads: &HeadsWeights,
        spec: &PipelineSpec<'_>,
    ) -> Result<Self> {
        let (gh, gw) = spec.size.grid(encoder.config.patch);
        if gh * gw != spec.patch_pixels.len() {
            return Err(Error::config(
                "navigator",
                "patch rays do not match the encoder grid",
            ));
        }
        let glue = GlueTensors::declare(g, spec, heads, gw)?;
        let setup = GpuSetup {
            ctx,
            encoder,
            heads,
            spec,
        };
        let f = GpuFrame::declare(&setup, g, glue)?;
        let timer_decl = if ctx.has_timestamps() {
            // The dispatch count is known only after binding (267 at the defaults); the timer
            // is declared for an upper bound and used only if the frame fits.
            GpuTimerDecl::declare(ctx, g, 1024)
        } else {
            None
        };
        let gt = need(&f.geometry, "the geometry")?.tensors();
        let decode = need(&f.decode, "the decode stage")?;
        let read_back = ReadBack {
            plan: [
                f.glue.goal,
                gt.edt.state,
                decode.critic.samples,
                decode.ctrl,
                decode.critic.scores,
                decode.critic.best,
            ],
            grids: [*need(&f.post, "the posterior")?, gt.cost],
            memory: f.glue.memory,
        };
        // Room for everything a frame can read back at once.
        g.read_back(&read_back.of(true, true));
        Ok(Self {
            frame: f,
            timer_decl,
            read_back,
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
        let mut g = Graph::new();
        let decl = FrameDecl::declare(&ctx, &mut g, encoder, heads, &spec)?;
        let built = g.build(&ctx)?;
        let f = decl.frame;
        let missing = |what| Error::config("navigator stages", format!("no stage declared {what}"));
        let geometry = f
            .geometry
            .ok_or_else(|| missing("the geometry"))?
            .bind(&built);
        let decode = f.decode.ok_or_else(|| missing("the decode stage"))?;
        let generator = f.generator.ok_or_else(|| missing("the generator"))?;
        let d = built.dispatches;
        let timer = match decl.timer_decl {
            Some(t) if d.len() <= 1024 => Some(t.build(&ctx)?),
            _ => None,
        };
        Ok(Self {
            pool: built.pool,
            geometry,
            rgb: f.rgb.ok_or_else(|| missing("the RGB input"))?,
            egress: f.egress.ok_or_else(|| missing("the egress head"))?,
            navpred: f
                .navpred
                .ok_or_else(|| missing("the navigation predictor"))?,
            sampler: generator.sampler,
            frame_u: f.glue.frame_u,
            contacts: f.glue.contacts,
            contact_cap: f.glue.contact_cap,
            memory: f.glue.memory,
            goal: f.glue.goal,
            post: f.post.ok_or_else(|| missing("the posterior"))?,
            ctrl: decode.ctrl,
            critic: decode.critic,
            dispatches: d,
            read_back: decl.read_back,
            stage_ranges: f
                .stage_ops
                .into_iter()
                .map(|(slot, r)| (slot, r.start.0..r.end.0))
                .collect(),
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
        let post = self.post;
        let outputs = self.read_back.of(inp.grids, memory);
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
            let mut s = [0.0; TIMINGS];
            for (slot, range) in &self.stage_ranges {
                s[*slot as usize] += r.pass_ms[range.clone()].iter().sum::<f64>();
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
        let spec = self.geometry.config().grid;
        let (posterior, cost) = if inp.grids {
            let mut p: Vec<f32> = r.get(post)?;
            p.truncate(self.cells);
            (
                Some(Grid::new("posterior", spec, p)?),
                Some(Grid::new("costmap", spec, r.get(cost)?)?),
            )
        } else {
            (None, None)
        };
        Ok(FrameOut {
            local_goal: Vec2::new(g[0], g[1]),
            best_patch: (best_patch != u32::MAX).then_some(best_patch as usize),
            posterior,
            occupancy: Grid::new("occupancy grid", spec, r.get(occ)?)?,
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

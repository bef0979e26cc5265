//! The per-frame pipeline a robot app calls: `plan(rgb, depth, goal, velocity)` → [`Plan`].
//!
//! Two backends: [`Navigator::new_cpu`] chains every stage's CPU reference; [`Navigator::new_gpu`]
//! runs every stage as WGSL kernels over one buffer pool, one submission and one read-back per
//! frame (module `gpu`), with the glue between stages (argmax, ray ∩ ground, BEV input, grid
//! softmax, control points) as kernels too. A test checks both give the same plan. Stages:
//! 1. encoder Φ on the RGB image → patch tokens;
//! 2. egress head (tokens + goal features + per-patch ray features) → logits → soft arg-max pixel
//!    around the arg-max patch → its ray ∩ ground → `g_t` (clamped along the bearing into the BEV
//!    window, and no farther than the depth seen along the ray: [`local_goal`]);
//! 3. geometry: depth → occupancy → EDT → costmap;
//! 4. navigation predictor on (occupied, observed-free, goal heat-map) → posterior `P_K`;
//! 5. generator: DDPM over the 6×2 residual of N candidates, conditioned on `P_K`, `g_t`, `v_t`;
//! 6. B-spline decoding (origin and `g_t` pinned) → critic → best candidate, or a fallback when
//!    every candidate is rejected ([`recovery`]: back up after a contact ahead, else the
//!    posterior-guided [`route`] search to `g_t` on the footprint-inflated map, else spin; stop
//!    when blind).

use std::sync::Arc;
use std::time::Instant;

use glam::Vec2;

use crate::diffusion::ddpm::DdpmSchedule;
use crate::encoder::InputSize;
use crate::encoder::Precision;
use crate::encoder::cpu::CpuEncoder;
use crate::encoder::weights::EncoderWeights;
use crate::error::{Error, Result};
use crate::geometry::Grid;
use crate::geometry::bspline;
use crate::geometry::occupancy::OCCUPIED;
use crate::gpu::GpuContext;
use crate::heads::{GeneratorInput, HeadsWeights};

pub mod builder;
mod config;
mod cpu;
mod depth;
mod gpu;
pub mod local_goal;
pub mod memory;
pub mod panel;
mod plan;
pub mod recovery;
pub mod route;
pub mod sides;
mod stages;
pub use config::{
    GoalSource, MAX_CANDIDATES, MAX_COLLISION_FRAMES, MAX_GOAL_DISTANCE, MAX_OBSTACLE_FRAMES,
    MAX_REFINE_ITERS, MAX_SAMPLES, MAX_SPEED, NavigatorConfig,
};
pub use depth::{DepthImage, to_millimetres};
use gpu::{FrameInputs, FrameOut, GpuPipeline, PipelineSpec};
pub use gpu::{NavFrame, NavParams, SHADER};
use local_goal::LocalGoal;
pub use plan::{ContactReport, Plan, PlanDetail, Pose2, StageTimings};
use recovery::RecoveryState;
pub use recovery::{Recovery, RecoveryConfig};

/// The navigator: one frame (RGB, depth, goal, velocity) in, one [`Plan`] out, on the CPU or
/// the GPU ([`Navigator::builder`]).
///
/// ```
/// use glam::Vec2;
/// use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
/// use tinynav::{Navigator, NavigatorConfig};
///
/// // The shipped heads and the seeded stand-in encoder they were trained on, CPU, warmed up.
/// let mut nav = Navigator::builder().build()?;
/// let cam = NavigatorConfig::default().geometry.camera; // the 640×360 camera it plans for
/// let (rgb, depth) = (render_rgb(&cam, &demo_scene()), render_depth(&cam, &demo_scene()));
/// let plan = nav.plan(&rgb, &depth, Vec2::new(4.0, 0.0), [0.0, 0.0])?;
/// // A trajectory from the robot (robot frame, metres), or a recovery to carry out.
/// assert!(plan.fallback || plan.trajectory.len() > 1);
/// assert!(plan.fallback || plan.trajectory.last().unwrap().x > 0.0);
/// // Wrong-sized input is a typed error.
/// assert!(nav.plan(&rgb[..100], &depth, Vec2::new(4.0, 0.0), [0.0, 0.0]).is_err());
/// # Ok::<(), tinynav::Error>(())
/// ```
pub struct Navigator {
    cfg: NavigatorConfig,
    engine: Engine,
    /// Encoder input size (fixed by the camera).
    size: InputSize,
    /// Per patch of the encoder grid: its centre in raw-image pixels, normalised grid coordinates
    /// and the bearing of its ray — fixed by the camera, so computed once.
    patches: Vec<PatchRay>,
    /// The encoder's patch size.
    patch: usize,
    heads: HeadsWeights,
    /// Egress logits → `g_t` (soft arg-max, ray ∩ ground, depth clamp).
    local_goal: LocalGoal,
    schedule: DdpmSchedule,
    frame: u64,
    /// Reported contacts: odometry-frame point and the frame they expire at.
    contacts: Vec<(Vec2, u64)>,
    /// Occupied cells of the last frames (odometry frame), see [`memory`].
    obstacles: memory::ObstacleMemory,
    /// This frame's remembered cells (robot frame, one flag per cell), kept so a loop does not
    /// allocate.
    memory_mask: Vec<u32>,
    /// The last contact, the back-ups spent on it and the spin side (see [`recovery`]).
    recovery: RecoveryState,
    /// Depth converted to metres (frames given in counts), kept so a loop does not allocate.
    depth_scratch: Vec<f32>,
    /// The clearance refinement's `[samples][8]` B-spline basis (fixed by the config; empty
    /// when the refinement is off).
    refine_basis: Vec<f32>,
}

/// Geometry of one encoder patch (see [`Navigator`]'s `patches`).
#[derive(Clone, Copy, Debug)]
struct PatchRay {
    pixel: Vec2,
    uv: [f32; 2],
    bearing: f32,
}

/// The patch rays of a camera and encoder input size.
fn patch_rays(cam: &crate::geometry::Camera, size: InputSize, patch: usize) -> Vec<PatchRay> {
    let i = cam.intrinsics;
    let (gh, gw) = size.grid(patch);
    let rot = cam.rotation();
    local_goal::patch_centres(cam, gh, gw)
        .into_iter()
        .enumerate()
        .map(|(k, px)| {
            let (r, c) = (k / gw, k % gw);
            let d = rot * glam::Vec3::new((px.x - i.cx) / i.fx, (px.y - i.cy) / i.fy, 1.0);
            PatchRay {
                pixel: px,
                uv: [
                    (c as f32 + 0.5) / gw as f32 * 2.0 - 1.0,
                    (r as f32 + 0.5) / gh as f32 * 2.0 - 1.0,
                ],
                bearing: d.y.atan2(d.x),
            }
        })
        .collect()
}

/// Where the stages run.
enum Engine {
    Cpu(CpuEncoder),
    Gpu(Box<GpuPipeline>),
}

/// Share of `depth` pixels that are valid: finite and at least `min_depth` (what the occupancy
/// stage unprojects).
pub fn valid_depth_fraction(depth: &[f32], min_depth: f32) -> f32 {
    if depth.is_empty() {
        return 0.0;
    }
    let n = depth
        .iter()
        .filter(|d| d.is_finite() && **d >= min_depth)
        .count();
    n as f32 / depth.len() as f32
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// What both backends derive from the weights and the config before their engine is built
/// (checked first: [`Navigator::check`]).
struct Parts {
    size: InputSize,
    patches: Vec<PatchRay>,
    patch: usize,
    local_goal: LocalGoal,
    schedule: DdpmSchedule,
    refine_basis: Vec<f32>,
}

impl Parts {
    fn new(encoder: &EncoderWeights, heads: &HeadsWeights, cfg: &NavigatorConfig) -> Result<Self> {
        Navigator::check(encoder, heads, cfg)?;
        let schedule = DdpmSchedule::new(cfg.ddpm)?;
        let cam = cfg.geometry.camera;
        let (iw, ih) = (
            cam.intrinsics.width as usize,
            cam.intrinsics.height as usize,
        );
        let patch = encoder.config.patch;
        let size = InputSize::for_image(iw, ih, cfg.encoder_long_side, patch)?;
        size.validate(patch)?;
        let (gh, gw) = size.grid(patch);
        Ok(Self {
            size,
            patches: patch_rays(&cam, size, patch),
            patch,
            local_goal: LocalGoal::new(&cam, cfg.geometry.grid, gh, gw),
            schedule,
            refine_basis: refine_basis(cfg),
        })
    }

    /// The navigator on `engine`, with fresh memories.
    fn into_navigator(
        self,
        engine: Engine,
        heads: HeadsWeights,
        cfg: NavigatorConfig,
    ) -> Navigator {
        Navigator {
            cfg,
            engine,
            size: self.size,
            patches: self.patches,
            patch: self.patch,
            heads,
            local_goal: self.local_goal,
            schedule: self.schedule,
            frame: 0,
            contacts: Vec::new(),
            obstacles: memory::ObstacleMemory::new(),
            memory_mask: Vec::new(),
            recovery: RecoveryState::default(),
            depth_scratch: Vec::new(),
            refine_basis: self.refine_basis,
        }
    }
}

impl Navigator {
    /// Builds a CPU navigator (f32 encoder); checks that the heads fit the encoder and the grid.
    pub fn new_cpu(
        encoder: EncoderWeights,
        heads: HeadsWeights,
        cfg: NavigatorConfig,
    ) -> Result<Self> {
        Self::new_cpu_with_precision(encoder, heads, cfg, Precision::F32)
    }

    /// [`Navigator::new_cpu`] with the encoder's linear layers at `precision`
    /// ([`Precision::Bf16Weights`]: bf16 on the CPU's matrix units where it has them;
    /// [`Navigator::encoder_backend`] says what runs).
    pub fn new_cpu_with_precision(
        encoder: EncoderWeights,
        heads: HeadsWeights,
        cfg: NavigatorConfig,
        precision: Precision,
    ) -> Result<Self> {
        let parts = Parts::new(&encoder, &heads, &cfg)?;
        // The navigation predictor's convolutions follow the encoder onto the bf16 units.
        let mut heads = heads;
        if precision == Precision::Bf16Weights {
            heads.use_bf16();
        }
        let engine = Engine::Cpu(CpuEncoder::with_precision(Arc::new(encoder), precision)?);
        Ok(parts.into_navigator(engine, heads, cfg))
    }

    /// Builds a GPU navigator: every stage runs as WGSL kernels over one pool, one submission
    /// and one read-back per frame. Same plans as [`Navigator::new_cpu`] within float tolerance.
    pub fn new_gpu(
        ctx: Arc<GpuContext>,
        encoder: EncoderWeights,
        heads: HeadsWeights,
        cfg: NavigatorConfig,
        precision: Precision,
    ) -> Result<Self> {
        let parts = Parts::new(&encoder, &heads, &cfg)?;
        if heads.inputs.generator != GeneratorInput::Posterior {
            return Err(Error::config(
                "navigator",
                "heads whose generator reads the occupancy map (an ablation) run on the CPU \
                 backend only",
            ));
        }
        if cfg.goal_source != GoalSource::Egress {
            return Err(Error::config(
                "navigator",
                "goal_source EpisodeGoal / EgressSample (ablations) run on the CPU backend only",
            ));
        }
        let pipeline = GpuPipeline::new(
            ctx,
            &encoder,
            &heads,
            PipelineSpec {
                cfg: &cfg,
                size: parts.size,
                patch_pixels: parts.patches.iter().map(|p| p.pixel).collect(),
                schedule: &parts.schedule,
                precision,
                refine_basis: &parts.refine_basis,
            },
        )?;
        Ok(parts.into_navigator(Engine::Gpu(Box::new(pipeline)), heads, cfg))
    }

    /// GPU backend: per-stage GPU timestamps in [`Plan::timings`] from the next frame on, where
    /// the adapter supports them (each dispatch then gets its own pass). Returns whether they
    /// are available; the CPU backend always times its stages.
    pub fn set_profiling(&mut self, on: bool) -> bool {
        match &mut self.engine {
            Engine::Gpu(g) => g.set_profiling(on),
            Engine::Cpu(_) => true,
        }
    }

    /// GPU backend: the pool's memory report and the number of dispatches per frame.
    pub fn gpu_pool(&self) -> Option<(&crate::gpu::Pool, usize)> {
        match &self.engine {
            Engine::Gpu(g) => Some((g.pool(), g.dispatch_count())),
            Engine::Cpu(_) => None,
        }
    }

    /// What the encoder runs on: "cpu f32", "cpu amx-bf16", or "gpu" and the adapter.
    pub fn encoder_backend(&self) -> String {
        match &self.engine {
            Engine::Cpu(e) => e.backend(),
            Engine::Gpu(g) => format!("gpu: {}", g.describe()),
        }
    }

    /// True for the GPU backend.
    pub fn is_gpu(&self) -> bool {
        matches!(self.engine, Engine::Gpu(_))
    }

    fn check(encoder: &EncoderWeights, heads: &HeadsWeights, cfg: &NavigatorConfig) -> Result<()> {
        cfg.validate()?;
        heads.config.validate()?;
        heads.check_setup(&cfg.geometry.camera, &cfg.geometry.grid, &cfg.ddpm)?;
        let hc = &heads.config;
        if hc.token_dim != encoder.config.dim {
            return Err(Error::config(
                "heads",
                format!(
                    "heads expect {}-wide tokens, the encoder gives {}",
                    hc.token_dim, encoder.config.dim
                ),
            ));
        }
        let g = &cfg.geometry.grid;
        if g.rows as usize != hc.bev_size || g.cols as usize != hc.bev_size {
            return Err(Error::config(
                "heads",
                format!(
                    "heads expect a {0}×{0} BEV, the grid is {1}×{2}",
                    hc.bev_size, g.rows, g.cols
                ),
            ));
        }
        if hc.delta_dim() != 12 || hc.goal_features != 8 || hc.patch_features != 4 {
            return Err(Error::config(
                "heads",
                format!(
                    "the navigator feeds 8 control points, 8 goal features and 4 per-patch \
                     features; the heads have {}, {} and {}",
                    hc.gen_ctrl, hc.goal_features, hc.patch_features
                ),
            ));
        }
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &NavigatorConfig {
        &self.cfg
    }

    /// Plans one frame without odometry (no collision memory). `rgb`: `H × W × 3` u8 and
    /// `depth`: `H × W` — f32 metres (`&[f32]` converts) or u16 counts ([`DepthImage`]) —
    /// both of the camera's size; `goal`: the episode goal in the robot frame (m); `velocity`:
    /// (v, ω).
    pub fn plan<'d>(
        &mut self,
        rgb: &[u8],
        depth: impl Into<DepthImage<'d>>,
        goal: Vec2,
        velocity: [f32; 2],
    ) -> Result<Plan> {
        self.plan_with_odometry(rgb, depth, goal, velocity, None, ContactReport::None)
    }

    /// [`Navigator::plan`] with the robot's odometry pose and what it knows of a contact now
    /// ([`ContactReport`]; a `bool` converts: `true` = direction unknown). A contact is remembered
    /// at `contact_offset` from the robot's centre along its direction (ahead when unknown, behind
    /// when reversing), in the odometry frame, and for `collision_frames` frames the cells within
    /// `collision_radius` of it (re-projected with the current pose) are occupied before the
    /// distance transform.
    ///
    /// A frame that fails (bad input, a GPU error) leaves the navigator as it was: the collision
    /// memory and the fallback side change only once a frame has succeeded, so failing frames
    /// cannot pile contacts up.
    pub fn plan_with_odometry<'d>(
        &mut self,
        rgb: &[u8],
        depth: impl Into<DepthImage<'d>>,
        goal: Vec2,
        velocity: [f32; 2],
        odom: Option<Pose2>,
        contact: impl Into<ContactReport>,
    ) -> Result<Plan> {
        // Depth in counts is converted into a buffer kept across frames.
        let mut scratch = std::mem::take(&mut self.depth_scratch);
        let out = match depth.into().metres(&mut scratch) {
            Ok(metres) => self.plan_frame(rgb, metres, goal, velocity, odom, contact.into()),
            Err(e) => Err(e),
        };
        self.depth_scratch = scratch;
        out
    }

    /// [`Navigator::plan_with_odometry`] on depth in metres.
    fn plan_frame(
        &mut self,
        rgb: &[u8],
        depth: &[f32],
        goal: Vec2,
        velocity: [f32; 2],
        odom: Option<Pose2>,
        contact: ContactReport,
    ) -> Result<Plan> {
        let t_all = Instant::now();
        let cam = self.cfg.geometry.camera;
        let (iw, ih) = (
            cam.intrinsics.width as usize,
            cam.intrinsics.height as usize,
        );
        crate::encoder::preprocess::check_rgb(rgb, iw, ih)?;
        crate::geometry::occupancy::check_depth_shape(depth, &cam.params())?;
        check_frame_inputs(goal, velocity, odom, contact)?;
        let memory = self.next_contacts(odom, contact, velocity[0]);
        let (memory_mask, contacts) = self.remembered_in_frame(odom, memory.as_deref());
        let (gf, pf) = self.egress_features(goal);
        // Heads trained without velocity conditioning get zeros (the collision memory above
        // still used the real command).
        let velocity = if self.heads.inputs.velocity {
            velocity
        } else {
            [0.0; 2]
        };
        let seed = self.cfg.seed ^ self.frame.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mut timings = StageTimings::default();
        let inputs = FrameInputs {
            rgb,
            depth,
            goal_feat: &gf,
            patch_feat: &pf,
            velocity,
            contacts: &contacts,
            memory: &memory_mask,
            seed,
            min_local_goal: self.cfg.min_local_goal,
            fallback_goal: local_goal::clamp_into_window(&self.cfg.geometry.grid, goal),
            grids: self.cfg.plan_detail || self.cfg.recovery.route.enabled(),
        };
        let out = self.run_engine(&inputs, &mut timings);
        self.memory_mask = memory_mask;
        let out = out?;
        let best_patch = out.best_patch.ok_or_else(|| Error::InvalidInput {
            what: "egress head output",
            reason: "no finite logit: the heads overflowed on this frame (weights or inputs far \
                     outside what they were trained on)"
                .into(),
        })?;
        let gw = self.size.grid(self.patch).1;
        let pts = |s: &[f32]| {
            s.chunks_exact(2)
                .map(|q| Vec2::new(q[0], q[1]))
                .collect::<Vec<_>>()
        };
        let per = self.cfg.samples as usize * 2;
        // Too little valid depth: every cell is unknown, so no candidate means anything — stop.
        let depth_valid_fraction =
            valid_depth_fraction(depth, self.cfg.geometry.occupancy.min_depth);
        let blind = depth_valid_fraction < self.cfg.min_valid_depth;
        let best = if blind { None } else { out.best };
        let (trajectory, control_points) = match best {
            Some(b) => (
                pts(&out.samples[b * per..(b + 1) * per]),
                pts(&out.ctrl[b * 16..(b + 1) * 16]),
            ),
            None => (Vec::new(), Vec::new()),
        };
        let fallback = best.is_none();
        let (recovery, recovery_state) = self.recovery.next(
            &self.cfg.recovery,
            contact,
            velocity[0],
            !fallback,
            blind,
            || turn_side(&out.occupancy, goal),
        );
        let (recovery, trajectory) = self.route_instead_of_spin(recovery, trajectory, &out)?;
        let turn = match recovery {
            Recovery::Spin(side) => side,
            _ => 0.0,
        };
        // The frame succeeded: commit its collision memory and recovery state.
        self.commit_memories(memory, odom, &out.seen_occupied);
        self.recovery = recovery_state;
        self.frame += 1;
        timings.total = ms(t_all);
        let detail = self.cfg.plan_detail.then(|| PlanDetail {
            candidates: out.samples.chunks_exact(per).map(pts).collect(),
            posterior: out.posterior.map(Grid::into_cells).unwrap_or_default(),
            occupancy: out.occupancy.into_cells(),
            cost: out.cost.map(Grid::into_cells).unwrap_or_default(),
        });
        Ok(Plan {
            turn,
            recovery,
            trajectory,
            control_points,
            scores: out.scores,
            best,
            egress_cell: (best_patch / gw, best_patch % gw),
            local_goal: out.local_goal,
            fallback,
            depth_valid_fraction,
            timings,
            detail,
        })
    }

    /// A spin replaced by the route search's way to `g_t` when it is on and finds one
    /// ([`route`]); anything else unchanged.
    fn route_instead_of_spin(
        &self,
        recovery: Recovery,
        trajectory: Vec<Vec2>,
        out: &FrameOut,
    ) -> Result<(Recovery, Vec<Vec2>)> {
        let cfg = &self.cfg.recovery.route;
        if !matches!(recovery, Recovery::Spin(_)) || !cfg.enabled() {
            return Ok((recovery, trajectory));
        }
        let cost = out.cost.as_ref().ok_or_else(|| Error::InvalidInput {
            what: "route search",
            reason: "the frame's costmap was not read back".into(),
        })?;
        let path = route::route_cpu(
            cfg,
            &out.occupancy,
            cost,
            out.posterior.as_ref(),
            out.local_goal,
            self.cfg.samples as usize,
        )?;
        Ok(match path {
            Some(p) => (Recovery::Route, p),
            None => (recovery, trajectory),
        })
    }

    /// The obstacle memory's cells in this frame's robot frame (empty: off, or no odometry) and
    /// the collision memory's contacts there (empty without odometry).
    fn remembered_in_frame(
        &mut self,
        odom: Option<Pose2>,
        memory: Option<&[(Vec2, u64)]>,
    ) -> (Vec<u32>, Vec<Vec2>) {
        let mut memory_mask = std::mem::take(&mut self.memory_mask);
        match odom.filter(|_| self.cfg.obstacle_frames > 0) {
            Some(pose) => self.obstacles.mask(
                &self.cfg.geometry.grid,
                pose,
                self.frame,
                self.cfg.obstacle_frames,
                &mut memory_mask,
            ),
            None => memory_mask.clear(),
        }
        let contacts: Vec<Vec2> = match (odom, memory) {
            (Some(pose), Some(m)) => m.iter().map(|(q, _)| pose.to_robot(*q)).collect(),
            _ => Vec::new(),
        };
        (memory_mask, contacts)
    }

    /// Commits a successful frame's collision memory and its occupied cells to the obstacle
    /// memory.
    fn commit_memories(
        &mut self,
        memory: Option<Vec<(Vec2, u64)>>,
        odom: Option<Pose2>,
        seen_occupied: &[u32],
    ) {
        if let Some(m) = memory {
            self.contacts = m;
        }
        if let Some(pose) = odom.filter(|_| self.cfg.obstacle_frames > 0) {
            self.obstacles.commit(
                &self.cfg.geometry.grid,
                pose,
                self.frame,
                self.cfg.obstacle_frames,
                seen_occupied,
            );
        }
    }

    /// The egress head's conditioning: the goal's features, and per patch its ray's normalised
    /// position and bearing relative to the goal (zeros where heads trained without the goal,
    /// for no-goal exploration, would read it).
    fn egress_features(&self, goal: Vec2) -> ([f32; 8], Vec<f32>) {
        let cam = self.cfg.geometry.camera;
        let half_fov = cam
            .intrinsics
            .half_fov_left()
            .max(cam.intrinsics.half_fov_right());
        let inputs = self.heads.inputs;
        let gf = if inputs.goal {
            goal_features(goal, half_fov)
        } else {
            [0.0; 8]
        };
        let goal_bearing = goal.y.atan2(goal.x);
        let mut pf = Vec::with_capacity(self.patches.len() * 4);
        for pr in &self.patches {
            let b = pr.bearing - goal_bearing;
            let (c, s) = if inputs.goal {
                (b.cos(), b.sin())
            } else {
                (0.0, 0.0)
            };
            pf.extend_from_slice(&[pr.uv[0], pr.uv[1], c, s]);
        }
        (gf, pf)
    }

    /// The collision memory after this frame: expired contacts dropped and a new one added (in
    /// the odometry frame); `None` without odometry (the memory stays as it is). The caller
    /// commits it once the frame has succeeded.
    fn next_contacts(
        &self,
        odom: Option<Pose2>,
        contact: ContactReport,
        v: f32,
    ) -> Option<Vec<(Vec2, u64)>> {
        let pose = odom?;
        let frame = self.frame;
        let mut memory: Vec<(Vec2, u64)> = self
            .contacts
            .iter()
            .copied()
            .filter(|(_, until)| *until > frame)
            .collect();
        let off = self.cfg.contact_offset;
        let at = match contact {
            ContactReport::None => None,
            ContactReport::Ahead if v < 0.0 => Some(Vec2::new(-off, 0.0)),
            ContactReport::Ahead => Some(Vec2::new(off, 0.0)),
            ContactReport::Towards(d) => Some(d.normalize() * off),
        };
        // collision_frames = 0 switches the memory off (not even the current frame is marked).
        if let Some(p) = at.filter(|_| self.cfg.collision_frames > 0) {
            let until = frame + self.cfg.collision_frames as u64;
            // At most one contact per frame, each alive `collision_frames` frames: never more
            // than the GPU pipeline's `nav.contacts` capacity.
            memory.push((pose.to_odom(p), until));
        }
        Some(memory)
    }

    /// One frame on the navigator's backend (see [`Navigator::plan_cpu`] and `GpuPipeline::run`).
    fn run_engine(&self, inputs: &FrameInputs<'_>, timings: &mut StageTimings) -> Result<FrameOut> {
        match &self.engine {
            Engine::Gpu(g) => {
                let f = g.run(inputs)?;
                if let Some(s) = f.stage_ms {
                    [
                        timings.encoder,
                        timings.egress,
                        timings.geometry,
                        timings.navpred,
                        timings.generator,
                        timings.critic,
                    ] = s;
                }
                Ok(f)
            }
            Engine::Cpu(e) => crate::nn::in_pool(|| self.plan_cpu(e, inputs, timings)),
        }
    }
}

impl Navigator {
    /// Forgets the collision and obstacle memories and restarts the frame counter (a new episode): the next
    /// plans repeat those of a freshly built navigator.
    pub fn reset(&mut self) {
        self.contacts.clear();
        self.obstacles.clear();
        self.frame = 0;
        self.recovery = RecoveryState::default();
    }

    /// Obstacle points currently remembered (odometry frame), see [`memory`].
    pub fn remembered_obstacles(&self) -> Vec<Vec2> {
        self.obstacles.points()
    }

    /// Contacts currently remembered (odometry frame).
    pub fn remembered_contacts(&self) -> Vec<Vec2> {
        self.contacts.iter().map(|(q, _)| *q).collect()
    }
}

/// The refinement's basis matrix for `cfg` (empty when it is off).
fn refine_basis(cfg: &NavigatorConfig) -> Vec<f32> {
    if cfg.refine_clearance > 0.0 && cfg.refine_iters > 0 {
        bspline::basis_matrix(8, cfg.samples)
    } else {
        Vec::new()
    }
}

/// The side a fallback frame rotates to (see [`Plan::turn`]).
fn turn_side(occupancy: &Grid<u32>, goal: Vec2) -> f32 {
    let grid = occupancy.spec();
    let (mut left, mut right) = (0u32, 0u32);
    for (i, &s) in occupancy.iter().enumerate() {
        let p = grid.cell_centre(i as u32 / grid.cols, i as u32 % grid.cols);
        if s == OCCUPIED && p.length() < 2.0 {
            if p.y > 0.0 {
                left += 1;
            } else {
                right += 1;
            }
        }
    }
    match left.cmp(&right) {
        std::cmp::Ordering::Less => 1.0,
        std::cmp::Ordering::Greater => -1.0,
        std::cmp::Ordering::Equal if goal.y < 0.0 => -1.0,
        std::cmp::Ordering::Equal => 1.0,
    }
}

/// The egress head's goal features (twin of `goal_features` in the training package): x/10, y/10,
/// d/10, cos b, sin b, in-FOV, log1p d, 1.
pub fn goal_features(goal: Vec2, half_fov: f32) -> [f32; 8] {
    let d = goal.length().max(1e-6);
    let b = goal.y.atan2(goal.x);
    [
        goal.x / 10.0,
        goal.y / 10.0,
        d / 10.0,
        b.cos(),
        b.sin(),
        (b.abs() <= half_fov) as u32 as f32,
        d.ln_1p(),
        1.0,
    ]
}

/// Refuses a frame's goal, velocity, odometry and contact direction that cannot be right (not
/// finite, a goal at the robot or absurdly far, speeds no robot this size makes).
fn check_frame_inputs(
    goal: Vec2,
    velocity: [f32; 2],
    odom: Option<Pose2>,
    contact: ContactReport,
) -> Result<()> {
    if !(goal.is_finite() && velocity.iter().all(|v| v.is_finite())) {
        return Err(Error::InvalidInput {
            what: "goal/velocity",
            reason: "must be finite".into(),
        });
    }
    if goal.length() < 1e-3 {
        return Err(Error::InvalidInput {
            what: "goal",
            reason: "at the robot (closer than 1 mm)".into(),
        });
    }
    if goal.length() > MAX_GOAL_DISTANCE {
        return Err(Error::InvalidInput {
            what: "goal",
            reason: format!(
                "{} m away, farther than {MAX_GOAL_DISTANCE} m (a unit or frame mix-up?)",
                goal.length()
            ),
        });
    }
    if velocity.iter().any(|v| v.abs() > MAX_SPEED) {
        return Err(Error::InvalidInput {
            what: "velocity",
            reason: format!(
                "({}, {}) exceeds {MAX_SPEED} m/s or rad/s (a unit mix-up?)",
                velocity[0], velocity[1]
            ),
        });
    }
    if let Some(pose) = odom
        && !(pose.x.is_finite() && pose.y.is_finite() && pose.yaw.is_finite())
    {
        return Err(Error::InvalidInput {
            what: "odometry",
            reason: "must be finite".into(),
        });
    }
    if let ContactReport::Towards(d) = contact
        && !(d.is_finite() && d.length() > 1e-6)
    {
        return Err(Error::InvalidInput {
            what: "contact direction",
            reason: "must be finite and non-zero".into(),
        });
    }
    Ok(())
}

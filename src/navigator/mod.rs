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
//! 6. B-spline decoding (origin and `g_t` pinned) → critic → best candidate, or a stop/rotate
//!    fallback when every candidate crosses an occupied cell.

use std::sync::Arc;
use std::time::Instant;

use glam::Vec2;

use crate::diffusion::ddpm::{self, DdpmConfig, DdpmSchedule};
use crate::encoder::InputSize;
use crate::encoder::Precision;
use crate::encoder::cpu::CpuEncoder;
use crate::encoder::weights::EncoderWeights;
use crate::error::{Error, Result};
use crate::geometry::bspline::{self, BsplineParams};
use crate::geometry::critic::{self, CriticParams};
use crate::geometry::occupancy::{FREE, OCCUPIED};
use crate::geometry::refine::{self, RefineParams};
use crate::geometry::stage::{GeometryOutput, geometry_cpu_marked};
use crate::geometry::{GeometryConfig, GridSpec};
use crate::gpu::GpuContext;
use crate::heads::{GeneratorInput, HeadsWeights};

pub mod builder;
mod depth;
mod gpu;
pub mod local_goal;
pub mod memory;
pub mod panel;
pub mod recovery;
pub use depth::DepthImage;
use gpu::{FrameInputs, FrameOut, GpuPipeline, PipelineSpec};
pub use gpu::{NavFrame, NavParams, SHADER};
use local_goal::LocalGoal;
use recovery::RecoveryState;
pub use recovery::{Recovery, RecoveryConfig};

/// Navigator settings.
#[derive(Clone, Debug, PartialEq)]
pub struct NavigatorConfig {
    /// Camera, grid, occupancy and costmap settings.
    pub geometry: GeometryConfig,
    /// Long side of the encoder input (multiples of 14 are kept per side).
    pub encoder_long_side: usize,
    /// DDPM settings.
    pub ddpm: DdpmConfig,
    /// Candidates per frame.
    pub candidates: u32,
    /// Samples per candidate for the critic.
    pub samples: u32,
    /// Standard deviation of the goal heat-map (m).
    pub goal_sigma: f32,
    /// Seed of the sampler's noise (the frame counter is mixed in per call).
    pub seed: u64,
    /// Collision memory: cells within this radius (m) of a reported contact are occupied...
    pub collision_radius: f32,
    /// ... for this many frames, the current one included (0 = no collision memory).
    pub collision_frames: u32,
    /// Distance from the robot centre to a contact point (robot radius + margin, m).
    pub contact_offset: f32,
    /// Obstacle memory: a cell the depth saw occupied stays occupied for this many later frames
    /// where the current frame's cell is unknown (out of view, occluded), given odometry (0 =
    /// off; see [`memory`]).
    pub obstacle_frames: u32,
    /// Where `g_t` comes from: the egress head (the system) or, for the paper's "no egress
    /// predictor" ablation, the episode goal clamped along its bearing into the BEV window.
    pub goal_source: GoalSource,
    /// A `g_t` from the egress head closer than this (m) says nothing about where to go — the
    /// chosen pixel lies in the camera's blind zone or the depth clamp pulled it onto the robot
    /// (an obstacle right ahead) — so the navigator aims at the episode goal clamped into the
    /// window instead. 0 = never; the default 0.5 m is the dataset's blind zone (no walk label
    /// is closer), and lifted SR on 60 Home / Cluttered-Hard episodes from 63 % (off) to 70 %
    /// (BENCHMARKS.md).
    pub min_local_goal: f32,
    /// The critic also rejects a candidate with a sample closer than this (m) to an obstacle
    /// (the EDT at its cell); 0 = the paper's critic (only samples in occupied cells reject).
    pub critic_clearance: f32,
    /// The critic scores candidates on the costmap `C = max(exp(−d/λ), ρ)` — A*'s cost, where
    /// leaving the camera's view costs — instead of the paper's `exp(−d/λ)` alone.
    pub critic_view_cost: bool,
    /// Clearance refinement of the candidates before the critic
    /// ([`crate::geometry::refine`]): samples closer than this (m) to an obstacle push their
    /// control points away. 0 = the paper's planner.
    pub refine_clearance: f32,
    /// Rounds of the clearance refinement (0 = off).
    pub refine_iters: u32,
    /// A frame whose share of valid depth pixels (finite, ≥ the occupancy's `min_depth`) is
    /// below this is planned blind — every cell unknown — so its plan is a stop
    /// ([`Plan::fallback`] with `turn` 0, [`Plan::depth_valid_fraction`] says why). 0 = never.
    pub min_valid_depth: f32,
    /// What a frame without a trajectory asks for: back up after a contact ahead, else spin
    /// ([`Plan::recovery`]).
    pub recovery: RecoveryConfig,
}

/// The most rounds of the clearance refinement ([`NavigatorConfig::refine_iters`]).
pub const MAX_REFINE_ITERS: u32 = 1000;
/// The most candidates a navigator may sample per frame (the design uses 16).
pub const MAX_CANDIDATES: u32 = 1024;
/// The most critic samples per candidate (the design uses 32).
pub const MAX_SAMPLES: u32 = 1024;
/// The farthest goal a frame accepts (m): farther is a unit or frame mix-up, not a goal.
pub const MAX_GOAL_DISTANCE: f32 = 10_000.0;
/// The largest |v| (m/s) and |ω| (rad/s) a frame accepts as the last command.
pub const MAX_SPEED: f32 = 100.0;
/// The longest collision memory in frames (the GPU pipeline keeps one contact slot per frame).
pub const MAX_COLLISION_FRAMES: u32 = 10_000;
/// The longest obstacle memory in frames (the points it keeps are bounded anyway, by
/// [`memory::MAX_OBSTACLE_POINTS`]).
pub const MAX_OBSTACLE_FRAMES: u32 = 10_000;

impl NavigatorConfig {
    /// Checks every field against its range and documented limit ([`MAX_CANDIDATES`],
    /// [`MAX_SAMPLES`], [`MAX_COLLISION_FRAMES`], the geometry's and the sampler's own): both
    /// backends call it at construction, so a bad value is one typed error naming the field, not
    /// an abort in an allocation or a plan built on NaN.
    pub fn validate(&self) -> Result<()> {
        self.geometry.validate()?;
        self.ddpm.validate()?;
        self.recovery.validate()?;
        if !(14..=8192).contains(&self.encoder_long_side) {
            return Err(Error::config(
                "navigator.encoder_long_side",
                format!(
                    "must be in 14..=8192 pixels, got {}",
                    self.encoder_long_side
                ),
            ));
        }
        if !(1..=MAX_CANDIDATES).contains(&self.candidates) {
            return Err(Error::config(
                "navigator.candidates",
                format!("must be in 1..={MAX_CANDIDATES}, got {}", self.candidates),
            ));
        }
        if !(2..=MAX_SAMPLES).contains(&self.samples) {
            return Err(Error::config(
                "navigator.samples",
                format!("must be in 2..={MAX_SAMPLES}, got {}", self.samples),
            ));
        }
        if self.collision_frames > MAX_COLLISION_FRAMES {
            return Err(Error::config(
                "navigator.collision_frames",
                format!(
                    "must be in 0..={MAX_COLLISION_FRAMES}, got {}",
                    self.collision_frames
                ),
            ));
        }
        if self.obstacle_frames > MAX_OBSTACLE_FRAMES {
            return Err(Error::config(
                "navigator.obstacle_frames",
                format!(
                    "must be in 0..={MAX_OBSTACLE_FRAMES}, got {}",
                    self.obstacle_frames
                ),
            ));
        }
        if self.refine_iters > MAX_REFINE_ITERS {
            return Err(Error::config(
                "navigator.refine_iters",
                format!(
                    "must be in 0..={MAX_REFINE_ITERS}, got {}",
                    self.refine_iters
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_valid_depth) {
            return Err(Error::config(
                "navigator.min_valid_depth",
                format!("must be a fraction in [0, 1], got {}", self.min_valid_depth),
            ));
        }
        for (field, v, lo_open) in [
            ("navigator.goal_sigma", self.goal_sigma, true),
            ("navigator.collision_radius", self.collision_radius, false),
            ("navigator.contact_offset", self.contact_offset, false),
            ("navigator.min_local_goal", self.min_local_goal, false),
            ("navigator.critic_clearance", self.critic_clearance, false),
            ("navigator.refine_clearance", self.refine_clearance, false),
        ] {
            let ok = v.is_finite() && v <= 100.0 && if lo_open { v > 0.0 } else { v >= 0.0 };
            if !ok {
                let range = if lo_open { "(0, 100]" } else { "[0, 100]" };
                return Err(Error::config(
                    field,
                    format!("must be finite, in {range} metres, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// See [`NavigatorConfig::goal_source`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GoalSource {
    /// The egress head's soft arg-max → ray ∩ ground → depth clamp ([`local_goal`]).
    #[default]
    Egress,
    /// Ablation: a patch sampled from the egress distribution (its centre pixel) instead of
    /// the soft arg-max (CPU backend).
    EgressSample,
    /// Ablation: the episode goal itself, clamped along its bearing into the window (CPU backend).
    EpisodeGoal,
}

/// A planar pose in the odometry frame (x, y in m, yaw in rad).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose2 {
    /// x (m).
    pub x: f32,
    /// y (m).
    pub y: f32,
    /// Heading (rad).
    pub yaw: f32,
}

impl Pose2 {
    /// A robot-frame point expressed in the odometry frame.
    pub fn to_odom(&self, p: Vec2) -> Vec2 {
        let (s, c) = self.yaw.sin_cos();
        Vec2::new(self.x + c * p.x - s * p.y, self.y + s * p.x + c * p.y)
    }

    /// An odometry-frame point expressed in this pose's robot frame.
    pub fn to_robot(&self, q: Vec2) -> Vec2 {
        let (s, c) = self.yaw.sin_cos();
        let d = q - Vec2::new(self.x, self.y);
        Vec2::new(c * d.x + s * d.y, -s * d.x + c * d.y)
    }
}

impl Default for NavigatorConfig {
    fn default() -> Self {
        Self {
            geometry: GeometryConfig::default(),
            encoder_long_side: 224,
            ddpm: DdpmConfig::default(),
            candidates: 16,
            samples: 32,
            goal_sigma: 0.3,
            seed: 0,
            collision_radius: 0.3,
            collision_frames: 20,
            contact_offset: 0.3,
            obstacle_frames: 0,
            goal_source: GoalSource::Egress,
            min_local_goal: 0.5,
            critic_clearance: 0.0,
            critic_view_cost: false,
            refine_clearance: 0.0,
            refine_iters: 8,
            min_valid_depth: 0.05,
            recovery: RecoveryConfig::default(),
        }
    }
}

/// What the robot knows of a collision this cycle (for the collision memory).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum ContactReport {
    /// No contact.
    #[default]
    None,
    /// A contact of unknown direction (a bump sensor): remembered ahead of the robot, behind it
    /// when reversing.
    Ahead,
    /// A contact in this robot-frame direction from the robot's centre (a bumper ring, the contact
    /// normal): remembered `contact_offset` along it.
    Towards(Vec2),
}

impl From<bool> for ContactReport {
    fn from(hit: bool) -> Self {
        if hit {
            ContactReport::Ahead
        } else {
            ContactReport::None
        }
    }
}

/// Wall time of each stage of one call (ms). On the CPU the geometry runs beside the encoder and
/// egress (one pool), so those three overlap and the stages can sum to more than `total`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimings {
    /// Encoder (with preprocessing).
    pub encoder: f64,
    /// Egress head, argmax and ray ∩ ground.
    pub egress: f64,
    /// Geometry stage.
    pub geometry: f64,
    /// Navigation predictor.
    pub navpred: f64,
    /// Generator and DDPM sampling.
    pub generator: f64,
    /// B-spline decoding and critic.
    pub critic: f64,
    /// Whole call.
    pub total: f64,
}

/// One frame's plan, robot frame (x forward, y left, metres).
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Samples of the chosen trajectory (empty when `fallback`).
    pub trajectory: Vec<Vec2>,
    /// Its control points.
    pub control_points: Vec<Vec2>,
    /// All candidates' samples (`candidates × samples`).
    pub candidates: Vec<Vec<Vec2>>,
    /// Critic score per candidate (`+∞` = rejected).
    pub scores: Vec<f32>,
    /// Index of the chosen candidate.
    pub best: Option<usize>,
    /// The egress patch (row, col) in the encoder grid.
    pub egress_cell: (usize, usize),
    /// The local goal `g_t`.
    pub local_goal: Vec2,
    /// True when every candidate was rejected, or the depth was too sparse to plan on
    /// ([`NavigatorConfig::min_valid_depth`]): do what `recovery` says.
    pub fallback: bool,
    /// With `fallback`: back up (the last contact lay ahead), spin (`turn`'s side) or stop (too
    /// little valid depth); [`Recovery::None`] otherwise.
    pub recovery: Recovery,
    /// Share of the frame's depth pixels that were valid (finite, ≥ the occupancy's
    /// `min_depth`). Below [`NavigatorConfig::min_valid_depth`] the plan is a stop.
    pub depth_valid_fraction: f32,
    /// With a [`Recovery::Spin`]: the side to rotate in place to, +1 = left (counter-clockwise),
    /// −1 = right; else 0 (a back-up, a stop, a trajectory). The first spin
    /// frame picks the side with fewer occupied cells within
    /// 2 m (the goal's side on a tie), and later ones keep it until a candidate is accepted —
    /// turning towards the goal instead faces the same obstacle again (a deadlock where the goal
    /// lies straight behind a wall).
    pub turn: f32,
    /// The posterior P_K over the BEV grid.
    pub posterior: Vec<f32>,
    /// Occupancy states of this frame.
    pub occupancy: Vec<u32>,
    /// Costmap of this frame.
    pub cost: Vec<f32>,
    /// Stage timings.
    pub timings: StageTimings,
}

/// The navigator (CPU backend).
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

/// The CPU frame's geometry branch: the filtered depth, the geometry stage's output, the depth's
/// own occupied cells (for the obstacle memory; empty when it is off) and its time (ms).
struct GeometryBranch<'a> {
    depth: std::borrow::Cow<'a, [f32]>,
    geo: GeometryOutput,
    seen_occupied: Vec<u32>,
    ms: f64,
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
        Self::check(&encoder, &heads, &cfg)?;
        let schedule = DdpmSchedule::new(cfg.ddpm)?;
        let cam = cfg.geometry.camera;
        let (iw, ih) = (
            cam.intrinsics.width as usize,
            cam.intrinsics.height as usize,
        );
        let size = InputSize::for_image(iw, ih, cfg.encoder_long_side, encoder.config.patch)?;
        size.validate(encoder.config.patch)?;
        let patches = patch_rays(&cam, size, encoder.config.patch);
        let refine_basis = refine_basis(&cfg);
        Ok(Self {
            size,
            local_goal: {
                let (gh, gw) = size.grid(encoder.config.patch);
                LocalGoal::new(&cfg.geometry.camera, cfg.geometry.grid, gh, gw)
            },
            patches,
            patch: encoder.config.patch,
            engine: Engine::Cpu(CpuEncoder::with_precision(Arc::new(encoder), precision)?),
            heads: {
                // The navigation predictor's convolutions follow the encoder onto the bf16 units.
                let mut heads = heads;
                if precision == Precision::Bf16Weights {
                    heads.use_bf16();
                }
                heads
            },
            schedule,
            cfg,
            frame: 0,
            contacts: Vec::new(),
            obstacles: memory::ObstacleMemory::new(),
            memory_mask: Vec::new(),
            recovery: RecoveryState::default(),
            depth_scratch: Vec::new(),
            refine_basis,
        })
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
        Self::check(&encoder, &heads, &cfg)?;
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
        let schedule = DdpmSchedule::new(cfg.ddpm)?;
        let cam = cfg.geometry.camera.intrinsics;
        let (iw, ih) = (cam.width as usize, cam.height as usize);
        let size = InputSize::for_image(iw, ih, cfg.encoder_long_side, encoder.config.patch)?;
        size.validate(encoder.config.patch)?;
        let patches = patch_rays(&cfg.geometry.camera, size, encoder.config.patch);
        let refine_basis = refine_basis(&cfg);
        let pipeline = GpuPipeline::new(
            ctx,
            &encoder,
            &heads,
            PipelineSpec {
                cfg: &cfg,
                size,
                patch_pixels: patches.iter().map(|p| p.pixel).collect(),
                schedule: &schedule,
                precision,
                refine_basis: &refine_basis,
            },
        )?;
        Ok(Self {
            size,
            local_goal: {
                let (gh, gw) = size.grid(encoder.config.patch);
                LocalGoal::new(&cfg.geometry.camera, cfg.geometry.grid, gh, gw)
            },
            patches,
            patch: encoder.config.patch,
            engine: Engine::Gpu(Box::new(pipeline)),
            heads,
            schedule,
            cfg,
            frame: 0,
            contacts: Vec::new(),
            obstacles: memory::ObstacleMemory::new(),
            memory_mask: Vec::new(),
            recovery: RecoveryState::default(),
            depth_scratch: Vec::new(),
            refine_basis,
        })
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
        let memory = self.next_contacts(odom, contact, velocity[0]);
        // The obstacle memory's cells in this frame's robot frame (empty: off, or no odometry).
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
        let contacts: Vec<Vec2> = match (odom, &memory) {
            (Some(pose), Some(m)) => m.iter().map(|(q, _)| pose.to_robot(*q)).collect(),
            _ => Vec::new(),
        };
        // Egress features: the goal's, and per patch its ray's normalised position and bearing
        // relative to the goal.
        let half_fov = cam
            .intrinsics
            .half_fov_left()
            .max(cam.intrinsics.half_fov_right());
        // Heads trained without the goal (no-goal exploration) get zeros where it would be.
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
        // Heads trained without velocity conditioning get zeros (the collision memory above
        // still used the real command).
        let velocity = if inputs.velocity { velocity } else { [0.0; 2] };
        let seed = self.cfg.seed ^ self.frame.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mut timings = StageTimings::default();
        let out = self.run_engine(
            rgb,
            depth,
            goal,
            &gf,
            &pf,
            velocity,
            &contacts,
            &memory_mask,
            seed,
            &mut timings,
        );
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
        let candidates: Vec<Vec<Vec2>> = out
            .samples
            .chunks_exact(self.cfg.samples as usize * 2)
            .map(pts)
            .collect();
        // Too little valid depth: every cell is unknown, so no candidate means anything — stop.
        let depth_valid_fraction =
            valid_depth_fraction(depth, self.cfg.geometry.occupancy.min_depth);
        let blind = depth_valid_fraction < self.cfg.min_valid_depth;
        let best = if blind { None } else { out.best };
        let (trajectory, control_points) = match best {
            Some(b) => (candidates[b].clone(), pts(&out.ctrl[b * 16..(b + 1) * 16])),
            None => (Vec::new(), Vec::new()),
        };
        let fallback = best.is_none();
        let (recovery, recovery_state) = self.recovery.next(
            &self.cfg.recovery,
            contact,
            velocity[0],
            !fallback,
            blind,
            || turn_side(&self.cfg.geometry.grid, &out.occupancy, goal),
        );
        let turn = match recovery {
            Recovery::Spin(side) => side,
            _ => 0.0,
        };
        // The frame succeeded: commit its collision memory and recovery state.
        if let Some(m) = memory {
            self.contacts = m;
        }
        if let Some(pose) = odom.filter(|_| self.cfg.obstacle_frames > 0) {
            self.obstacles.commit(
                &self.cfg.geometry.grid,
                pose,
                self.frame,
                self.cfg.obstacle_frames,
                &out.seen_occupied,
            );
        }
        self.recovery = recovery_state;
        self.frame += 1;
        timings.total = ms(t_all);
        Ok(Plan {
            turn,
            recovery,
            trajectory,
            control_points,
            candidates,
            scores: out.scores,
            best,
            egress_cell: (best_patch / gw, best_patch % gw),
            local_goal: out.local_goal,
            fallback,
            depth_valid_fraction,
            posterior: out.posterior,
            occupancy: out.occupancy,
            cost: out.cost,
            timings,
        })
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
    #[allow(clippy::too_many_arguments)]
    fn run_engine(
        &self,
        rgb: &[u8],
        depth: &[f32],
        goal: Vec2,
        gf: &[f32],
        pf: &[f32],
        velocity: [f32; 2],
        contacts: &[Vec2],
        memory: &[u32],
        seed: u64,
        timings: &mut StageTimings,
    ) -> Result<FrameOut> {
        match &self.engine {
            Engine::Gpu(g) => {
                let f = g.run(&FrameInputs {
                    rgb,
                    depth,
                    goal_feat: gf,
                    patch_feat: pf,
                    velocity,
                    contacts,
                    memory,
                    seed,
                    min_local_goal: self.cfg.min_local_goal,
                    fallback_goal: local_goal::clamp_into_window(&self.cfg.geometry.grid, goal),
                })?;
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
            Engine::Cpu(e) => crate::nn::in_pool(|| {
                self.plan_cpu(
                    e, rgb, depth, goal, gf, pf, velocity, contacts, memory, seed, timings,
                )
            }),
        }
    }

    /// The CPU backend's frame: every stage's CPU reference in turn, timed per stage.
    #[allow(clippy::too_many_arguments)]
    fn plan_cpu(
        &self,
        encoder: &CpuEncoder,
        rgb: &[u8],
        depth: &[f32],
        goal: Vec2,
        gf: &[f32],
        pf: &[f32],
        velocity: [f32; 2],
        contacts: &[Vec2],
        memory: &[u32],
        seed: u64,
        timings: &mut StageTimings,
    ) -> Result<FrameOut> {
        let cam = self.cfg.geometry.camera;
        let (iw, ih) = (
            cam.intrinsics.width as usize,
            cam.intrinsics.height as usize,
        );
        // 1–2. Encoder → egress logits, and beside them 3. geometry (it reads only the depth and
        // the contacts): the two branches share the pool, so the geometry fills the cores the
        // encoder leaves idle in its serial stretches. Each branch times itself, so on the CPU
        // the encoder, egress and geometry times overlap (their sum can exceed `total`).
        let grid = self.cfg.geometry.grid;
        let (logits, geo) = rayon::join(
            || -> Result<(Vec<f32>, f64, f64)> {
                let t = Instant::now();
                let enc = encoder.encode_rgb(rgb, iw, ih, self.size)?;
                let t_enc = ms(t);
                let t = Instant::now();
                let (gh, gw) = enc.grid;
                let logits = self.heads.egress(&enc.tokens, gf, pf, gh, gw)?;
                Ok((logits, t_enc, ms(t)))
            },
            || -> Result<GeometryBranch<'_>> {
                let t = Instant::now();
                // The configured depth filter runs once: the depth clamp of g_t and the geometry
                // stage read the same (filtered) depth, as on the GPU.
                let depth = crate::geometry::depth_filter::apply_cpu(
                    self.cfg.geometry.depth_filter,
                    depth,
                    &cam.params(),
                )?;
                // Memory first (on the depth's own cells), then the contacts.
                let mut seen = Vec::new();
                let geo = geometry_cpu_marked(&self.cfg.geometry, &depth, |occ| {
                    if !memory.is_empty() {
                        seen = memory::mark_remembered_cpu(occ, memory);
                    }
                    self.mark_contacts(contacts, occ);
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
        let GeometryBranch {
            depth,
            geo,
            seen_occupied,
            ms: t_geo,
        } = geo?;
        timings.encoder = t_enc;
        timings.geometry = t_geo;
        // The local goal g_t from the logits and the filtered depth.
        let t = Instant::now();
        let soft = match self.cfg.goal_source {
            GoalSource::EgressSample => {
                // A uniform from its own philox stream of the frame's seed (the DDPM noise uses
                // streams from 0 up).
                let r = crate::diffusion::rng::philox4x32(
                    [0, 0, u32::MAX, 0],
                    [seed as u32, (seed >> 32) as u32],
                );
                let u = (r[0] >> 8) as f32 * (1.0 / 16_777_216.0);
                self.local_goal.sample(&logits, u, &depth)
            }
            _ => self.local_goal.from_logits(&logits, &depth),
        };
        let best_patch = soft.map(|(b, _, _)| b);
        let gt = match self.cfg.goal_source {
            GoalSource::Egress | GoalSource::EgressSample => soft.map_or(Vec2::ZERO, |(_, _, g)| g),
            GoalSource::EpisodeGoal => local_goal::clamp_into_window(&grid, goal),
        };
        let gt = if gt.length() < self.cfg.min_local_goal {
            local_goal::clamp_into_window(&grid, goal)
        } else {
            gt
        };
        timings.egress = t_egress + ms(t);
        // 4. Navigation predictor (or, for heads trained on the occupancy instead, its map).
        let t = Instant::now();
        let n = grid.cells();
        let posterior = match self.heads.inputs.generator {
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
        timings.navpred = ms(t);
        // 5. Generator + DDPM.
        let t = Instant::now();
        let nc = self.cfg.candidates;
        let code = self.heads.encode_posterior(&posterior)?;
        let mut x = ddpm::initial_noise(seed, nc, 12);
        for st in &self.schedule.steps {
            let x0 = self
                .heads
                .generator(&x, st.t, &code, [gt.x, gt.y], velocity)?;
            ddpm::step_cpu(st, self.cfg.ddpm.clip, &x0, &mut x, 12, seed);
        }
        timings.generator = ms(t);
        // 6. Decode, critic.
        let t = Instant::now();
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
        timings.critic = ms(t);
        Ok(FrameOut {
            local_goal: gt,
            best_patch,
            posterior,
            occupancy: geo.occupancy,
            seen_occupied,
            cost: geo.cost,
            samples,
            ctrl,
            scores: cr.scores,
            best: cr.best,
            stage_ms: None,
        })
    }
}

impl Navigator {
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
fn turn_side(grid: &GridSpec, occupancy: &[u32], goal: Vec2) -> f32 {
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

//! The closed-loop PointNav benchmark: the [`Planner`] trait, episodes, the episode runner,
//! suites and metrics (NavDP wheeled protocol, `../shared/DESIGN.md` §6). The episode and its
//! driving loop are here; the suites and their runner in `suite`, the metrics and tables in
//! `metrics`.

use std::time::Instant;

use glam::Vec2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::control::{Command, Controller, Limits};
use crate::error::{Error, Result};
use crate::geometry::Camera;
use crate::navigator::Pose2;
use crate::sim::Rng;
use crate::sim::gridplan::{self, TrueMap};
use crate::sim::render::{self, Renderer, SensorNoise};
use crate::sim::robot::{self, PurePursuit, RobotSpec};
use crate::sim::scene::{Family, Scene};

mod metrics;
mod suite;
pub use metrics::*;
pub use suite::*;

/// What a planner sees each replanning step.
pub struct Observation<'a> {
    /// `H × W × 3` u8 RGB (empty unless [`Planner::needs_rgb`]).
    pub rgb: &'a [u8],
    /// `H × W` z-depth in metres (empty unless [`Planner::needs_depth`]).
    pub depth: &'a [f32],
    /// The episode goal in the robot frame (m).
    pub goal: Vec2,
    /// Last command (v, ω).
    pub velocity: [f32; 2],
    /// Odometry pose: the true world pose here (no drift). Planners should use it only
    /// relatively, as they would a robot's odometry.
    pub pose: Pose2,
    /// The robot touched an obstacle since the last replanning step.
    pub collision: bool,
    /// Robot-frame unit direction from the robot's centre towards the last such contact (what a
    /// bumper ring or the contact normal tells); `None` without a contact.
    pub contact_direction: Option<Vec2>,
    /// Simulated time (s).
    pub time: f32,
    /// Privileged information: only the oracle baseline may read it.
    pub privileged: &'a Privileged,
}

/// Ground truth handed to the oracle baseline (honest planners ignore it).
#[derive(Clone, Debug)]
pub struct Privileged {
    /// Reference path, world frame.
    pub reference: Vec<Vec2>,
}

/// A planner's answer: what the tracker should do until the next replanning step.
#[derive(Clone, Debug, PartialEq)]
pub enum PlannerOutput {
    /// Follow this trajectory (robot frame at the time of the observation, from the robot on).
    Trajectory(Vec<Vec2>),
    /// Rotate in place towards the goal.
    Rotate,
    /// Rotate in place to this side (+1 left, −1 right).
    Turn(f32),
    /// Stand still.
    Stop,
    /// Drive straight backwards at this speed (m/s, positive; clamped to the robot's reverse
    /// limit): a recovery after a contact ahead.
    Reverse(f32),
}

/// A navigation policy under test.
pub trait Planner {
    /// Name (tables, files).
    fn name(&self) -> String;
    /// True if it reads RGB (the runner renders only what is needed).
    fn needs_rgb(&self) -> bool {
        false
    }
    /// True if it reads depth.
    fn needs_depth(&self) -> bool {
        false
    }
    /// Called at the start of each episode.
    fn reset(&mut self) {}
    /// Plans from one observation.
    fn plan(&mut self, obs: &Observation<'_>) -> Result<PlannerOutput>;
    /// What the last [`plan`](Planner::plan) weighed (robot frame), for pictures and diagnosis;
    /// planners without candidates leave it `None`.
    fn detail(&self) -> Option<PlannerDetail> {
        None
    }
}

/// A planner's view of one step beyond its answer (robot frame at the observation).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlannerDetail {
    /// Candidate trajectories.
    pub candidates: Vec<Vec<Vec2>>,
    /// Per candidate: rejected by the planner's critic.
    pub rejected: Vec<bool>,
    /// The intermediate goal the planner aimed at (tinynav: `g_t`).
    pub local_goal: Option<Vec2>,
    /// The answer is a route search's instead of a candidate (tinynav's
    /// [`crate::navigator::Recovery::Route`]).
    pub routed: bool,
    /// The candidate the critic chose (`None`: every one rejected, or no candidates).
    pub best: Option<usize>,
}

/// One replanning step as the runner saw it (world frame), kept when
/// [`RunConfig::record_plans`] is set.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanRecord {
    /// Simulated time (s).
    pub time: f32,
    /// Robot pose at the observation.
    pub pose: Pose2,
    /// The answer, its trajectory in the world frame.
    pub output: PlannerOutput,
    /// [`Planner::detail`], candidates and local goal in the world frame.
    pub detail: Option<PlannerDetail>,
}

impl PlanRecord {
    pub(crate) fn new(
        time: f32,
        pose: Pose2,
        output: &PlannerOutput,
        detail: Option<PlannerDetail>,
    ) -> Self {
        let world = |v: &[Vec2]| v.iter().map(|p| pose.to_odom(*p)).collect::<Vec<_>>();
        Self {
            time,
            pose,
            output: match output {
                PlannerOutput::Trajectory(t) => PlannerOutput::Trajectory(world(t)),
                o => o.clone(),
            },
            detail: detail.map(|d| PlannerDetail {
                candidates: d.candidates.iter().map(|c| world(c)).collect(),
                rejected: d.rejected,
                local_goal: d.local_goal.map(|g| pose.to_odom(g)),
                routed: d.routed,
                best: d.best,
            }),
        }
    }
}

/// One episode: a scene, a start pose and a goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Scene family.
    pub family: Family,
    /// Scene seed.
    pub scene_seed: u64,
    /// Index within the scene.
    pub index: u32,
    /// Start pose.
    pub start: Pose2Ser,
    /// Goal (world frame).
    pub goal: Vec2,
    /// Straight-line start–goal distance (m).
    pub straight: f32,
    /// Geodesic start–goal distance on the inflated true map (m).
    pub geodesic: f32,
    /// Reference path (world frame).
    #[serde(skip)]
    pub reference: Vec<Vec2>,
}

/// Serialisable pose.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2Ser {
    /// x (m).
    pub x: f32,
    /// y (m).
    pub y: f32,
    /// Heading (rad).
    pub yaw: f32,
}

impl From<Pose2> for Pose2Ser {
    fn from(p: Pose2) -> Self {
        Self {
            x: p.x,
            y: p.y,
            yaw: p.yaw,
        }
    }
}

impl From<Pose2Ser> for Pose2 {
    fn from(p: Pose2Ser) -> Self {
        Self {
            x: p.x,
            y: p.y,
            yaw: p.yaw,
        }
    }
}

/// Map resolution of the ground-truth planner (m).
pub const MAP_RES: f32 = 0.05;
/// Planning inflation beyond the robot radius (m).
pub const INFLATE_MARGIN: f32 = 0.05;

impl Episode {
    /// Samples episode `index` of `scene`: a start with clearance, a goal at a straight-line
    /// distance in `range` that is reachable on the inflated map. Deterministic in (scene seed,
    /// index); `None` if 400 tries found nothing.
    pub fn sample(
        scene: &Scene,
        map: &TrueMap,
        index: u32,
        range: (f32, f32),
        spec: &RobotSpec,
    ) -> Option<Episode> {
        let mut rng = Rng::new(scene.seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ index as u64);
        let need = spec.radius + 0.2;
        let inflate = spec.radius + INFLATE_MARGIN;
        let inside = |p: Vec2| {
            p.x > scene.min.x + need
                && p.y > scene.min.y + need
                && p.x < scene.max.x - need
                && p.y < scene.max.y - need
        };
        for _ in 0..400 {
            let s = Vec2::new(
                rng.range(scene.min.x, scene.max.x),
                rng.range(scene.min.y, scene.max.y),
            );
            if !inside(s) || scene.clearance(s) < need {
                continue;
            }
            let d = rng.range(range.0, range.1);
            let a = rng.range(0.0, std::f32::consts::TAU);
            let g = s + Vec2::new(a.cos(), a.sin()) * d;
            if !inside(g) || scene.clearance(g) < need {
                continue;
            }
            let Some(r) = gridplan::route(map, s, g, inflate) else {
                continue;
            };
            let yaw = rng.range(-std::f32::consts::PI, std::f32::consts::PI);
            return Some(Episode {
                family: scene.family,
                scene_seed: scene.seed,
                index,
                start: Pose2 {
                    x: s.x,
                    y: s.y,
                    yaw,
                }
                .into(),
                goal: g,
                straight: d,
                geodesic: r.geodesic,
                reference: r.path,
            });
        }
        None
    }
}

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Termination {
    /// Within the arrival radius and stopped.
    Arrived,
    /// Moved less than the stuck distance over the stuck window.
    Stuck,
    /// Ran out of time.
    Timeout,
}

/// Runner settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// The robot.
    pub robot: RobotSpec,
    /// The tracker.
    pub tracker: PurePursuit,
    /// Camera (render size, intrinsics, mounting).
    #[serde(skip)]
    pub camera: Camera,
    /// Replanning rate in simulated time (Hz).
    pub replan_hz: f32,
    /// Episode time limit (s).
    pub time_limit: f32,
    /// Arrival radius (m): the robot stops and the episode ends inside it.
    pub arrival: f32,
    /// Success radius (m) on the final distance.
    pub success: f32,
    /// Stuck window (s) and distance (m).
    pub stuck_window: f32,
    /// See `stuck_window`.
    pub stuck_dist: f32,
    /// The stuck rule applies from this time on (s): a robot that starts facing away needs up to
    /// π / ω_max = 6.3 s to turn round before it can move.
    pub stuck_grace: f32,
    /// Sensor corruption.
    pub noise: SensorNoise,
    /// Keep every replanning step in [`EpisodeResult::plans`] (pictures, diagnosis).
    #[serde(default)]
    pub record_plans: bool,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            robot: RobotSpec::default(),
            tracker: PurePursuit::default(),
            camera: Camera::default(),
            replan_hz: 2.0,
            time_limit: 120.0,
            arrival: 1.0,
            success: 1.5,
            stuck_window: 4.5,
            stuck_dist: 0.1,
            stuck_grace: std::f32::consts::PI / 0.5,
            noise: SensorNoise::default(),
            record_plans: false,
        }
    }
}

impl RunConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        let pos = [
            self.replan_hz,
            self.time_limit,
            self.arrival,
            self.success,
            self.stuck_window,
            self.stuck_grace.max(1e-3),
            self.robot.radius,
            self.robot.v_max,
            self.robot.dt,
            self.robot.max_substep,
        ];
        let reverse = self.robot.v_reverse;
        if !pos.iter().all(|v| v.is_finite() && *v > 0.0)
            || self.robot.w_max < 0.0
            || !(reverse.is_finite() && reverse >= 0.0)
        {
            return Err(Error::config(
                "run config",
                "rates, limits and sizes must be > 0",
            ));
        }
        self.noise.validate()
    }
}

/// The kind of a planner's answer ([`PlannerOutput`] without its data).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DriveMode {
    /// Following a trajectory.
    Trajectory,
    /// Rotating towards the goal.
    Rotate,
    /// Rotating to one side.
    Turn,
    /// Standing still.
    Stop,
    /// Backing up.
    Reverse,
}

/// One contact onset.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Contact {
    /// Where the robot centre was (world).
    pub at: Vec2,
    /// Approach speed along the contact normal (m/s).
    pub speed: f32,
    /// At or above the hard-contact speed.
    pub hard: bool,
    /// Simulated time (s).
    pub time: f32,
    /// What the robot was doing (the planner's last answer); `None` in older records.
    #[serde(default)]
    pub mode: Option<DriveMode>,
    /// Where the obstacle was, robot frame (degrees, 0 = straight ahead, + = left): within the
    /// camera's half field of view the planner could have seen it.
    /// `None` when the contact had no normal, or in older records.
    #[serde(default)]
    pub bearing_deg: Option<f32>,
    /// The trajectory being followed: its least true clearance (m, from the robot centre to the
    /// nearest obstacle surface) — below the robot's radius the plan itself ran into the
    /// obstacle, above it the robot left the plan. `None` outside trajectory mode.
    #[serde(default)]
    pub plan_clearance: Option<f32>,
    /// How far the robot centre was from the trajectory being followed (m): the tracking error
    /// behind a "left the plan" contact. `None` outside trajectory mode or in older records.
    #[serde(default)]
    pub off_plan: Option<f32>,
    /// Seconds since the answer being followed was planned; `None` in older records.
    #[serde(default)]
    pub plan_age: Option<f32>,
    /// The answer being followed was the route search's way (not a learned candidate); `None`
    /// for planners without detail or in older records.
    #[serde(default)]
    pub routed: Option<bool>,
    /// The answer before it was a route (`Some(true)`), a candidate or another planner's
    /// trajectory (`Some(false)`), or a fallback / nothing (`None`): the hand-over a contact
    /// followed.
    #[serde(default)]
    pub previous_routed: Option<bool>,
}

/// Result of one episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// The episode.
    pub episode: Episode,
    /// How it ended.
    pub termination: Termination,
    /// Final distance < success radius.
    pub success: bool,
    /// Final distance to the goal (m).
    pub final_distance: f32,
    /// Path length driven (m).
    pub path_length: f32,
    /// SPL with the straight-line distance (NavDP).
    pub spl_straight: f32,
    /// SPL with the geodesic distance (Anderson et al.).
    pub spl_geodesic: f32,
    /// Contact onsets.
    pub contacts: Vec<Contact>,
    /// Simulated duration (s).
    pub time: f32,
    /// Planner calls.
    pub planner_calls: u32,
    /// Planner wall time per call (ms, mean).
    pub planner_ms: f64,
    /// Replanning steps answered with "rotate in place" or "stop" (tinynav: every candidate
    /// rejected).
    #[serde(default)]
    pub fallbacks: u32,
    /// Replanning steps whose planner showed two or more candidates ([`Planner::detail`]).
    #[serde(default)]
    pub candidate_plans: u32,
    /// Sum over those steps of the candidates' spread: the largest distance between two
    /// candidates at half their length (m). A collapsed generator's is ~0.
    #[serde(default)]
    pub candidate_spread_sum: f32,
    /// Those steps where the critic kept some candidates and rejected others (a critic that
    /// chooses; with collapsed candidates it keeps all or none).
    #[serde(default)]
    pub mixed_plans: u32,
    /// Those steps with candidates more than [`SIDE_OFFSET`] left *and* right of the straight
    /// line to the local goal at half their length ([`candidates_on_both_sides`]): a generator
    /// that offers both ways round an obstacle.
    #[serde(default)]
    pub both_sides_plans: u32,
    /// Those steps where the critic chose another candidate than the first: with candidates that
    /// differ, the choice is the critic's, not the sampler's order.
    #[serde(default)]
    pub picked_other_plans: u32,
    /// Replanning steps whose candidates were all rejected and that followed the route
    /// search's way instead ([`PlannerDetail::routed`]).
    #[serde(default)]
    pub route_plans: u32,
    /// Every replanning step, when [`RunConfig::record_plans`] is set.
    #[serde(skip)]
    pub plans: Vec<PlanRecord>,
    /// Robot positions every control step (world).
    #[serde(skip)]
    pub robot_path: Vec<Vec2>,
}

/// Running candidate-diversity counts of an episode (see [`EpisodeResult::candidate_plans`]).
#[derive(Default)]
struct Diversity {
    plans: u32,
    spread_sum: f32,
    mixed: u32,
    both_sides: u32,
    picked_other: u32,
}

impl Diversity {
    fn add(&mut self, d: &PlannerDetail) {
        if d.candidates.len() < 2 {
            return;
        }
        self.plans += 1;
        self.spread_sum += candidate_spread(&d.candidates);
        let kept = d.rejected.iter().filter(|&&r| !r).count();
        self.mixed += (kept > 0 && kept < d.rejected.len()) as u32;
        self.picked_other += d.best.is_some_and(|b| b != 0) as u32;
        if let Some(g) = d.local_goal {
            self.both_sides += candidates_on_both_sides(&d.candidates, Vec2::ZERO, g) as u32;
        }
    }
}

/// The driving state both runners share (point goal here, [`crate::sim::explore`]): the pose
/// and clock, the replanning schedule, the planner's answer in the world frame, its timing and
/// records, and the driven path with the history the stuck rule reads.
pub(crate) struct Drive {
    /// Robot pose (world).
    pub pose: Pose2,
    /// Simulated time (s).
    pub t: f32,
    /// Path length driven (m).
    pub length: f32,
    /// Last command (v, ω).
    pub vel: [f32; 2],
    /// The planner's last answer.
    pub mode: PlannerOutput,
    /// Positions every control step (world).
    pub robot_path: Vec<Vec2>,
    /// Every replanning step, when [`RunConfig::record_plans`] is set.
    pub plans: Vec<PlanRecord>,
    /// Planner calls.
    pub calls: u32,
    /// Tracks the last trajectory (the library's controller, with the run's limits and tracker).
    tracker: Controller,
    /// (time, position) per control step, for the stuck test.
    history: Vec<(f32, Vec2)>,
    plan_ms: f64,
    next_plan: f32,
    frame_no: u64,
    /// The pose the last answer was planned from (its trajectory's frame).
    plan_pose: Pose2,
    /// When the last answer was planned (s).
    plan_t: f32,
    /// Whether the last answer, and the one before, were routes (see [`Contact::routed`]).
    routed: Option<bool>,
    previous_routed: Option<bool>,
}

impl Drive {
    pub(crate) fn new(start: Pose2) -> Self {
        let p = Vec2::new(start.x, start.y);
        Self {
            pose: start,
            t: 0.0,
            length: 0.0,
            vel: [0.0; 2],
            mode: PlannerOutput::Stop,
            plan_pose: start,
            plan_t: 0.0,
            routed: None,
            previous_routed: None,
            robot_path: vec![p],
            plans: Vec::new(),
            calls: 0,
            tracker: Controller::new(Limits::default()),
            history: vec![(0.0, p)],
            plan_ms: 0.0,
            next_plan: 0.0,
            frame_no: 0,
        }
    }

    /// The robot's position.
    pub(crate) fn here(&self) -> Vec2 {
        Vec2::new(self.pose.x, self.pose.y)
    }

    /// True when a replanning step is due (then the schedule moves on by one period).
    pub(crate) fn plan_due(&mut self, cfg: &RunConfig) -> bool {
        let due = self.t + 1e-4 >= self.next_plan;
        if due {
            self.next_plan += 1.0 / cfg.replan_hz;
        }
        due
    }

    /// Renders what `planner` reads (the depth also when `depth`), corrupted with this frame's
    /// seed of episode `ep`.
    pub(crate) fn observe(
        &mut self,
        planner: &dyn Planner,
        renderer: &Renderer,
        scene: &Scene,
        ep: &Episode,
        cfg: &RunConfig,
        depth: bool,
    ) -> render::Frame {
        let mut frame = if planner.needs_rgb() {
            renderer.render(scene, self.pose)
        } else if depth || planner.needs_depth() {
            render::Frame {
                rgb: Vec::new(),
                depth: renderer.render_depth(scene, self.pose),
            }
        } else {
            render::Frame::default()
        };
        let seed = ep.scene_seed ^ ((ep.index as u64) << 32) ^ self.frame_no;
        render::corrupt(&mut frame, &cfg.noise, seed);
        self.frame_no += 1;
        frame
    }

    /// Asks `planner` (timed, recorded when configured) and keeps a trajectory in the world
    /// frame for the tracker.
    /// The last answer's kind, for the contact records.
    pub(crate) fn drive_mode(&self) -> DriveMode {
        match self.mode {
            PlannerOutput::Trajectory(_) => DriveMode::Trajectory,
            PlannerOutput::Rotate => DriveMode::Rotate,
            PlannerOutput::Turn(_) => DriveMode::Turn,
            PlannerOutput::Stop => DriveMode::Stop,
            PlannerOutput::Reverse(_) => DriveMode::Reverse,
        }
    }

    /// The least true clearance along the trajectory being followed (see
    /// [`Contact::plan_clearance`]).
    pub(crate) fn plan_clearance(&self, scene: &Scene) -> Option<f32> {
        let PlannerOutput::Trajectory(tr) = &self.mode else {
            return None;
        };
        tr.iter()
            .map(|q| scene.clearance(self.plan_pose.to_odom(*q)))
            .reduce(f32::min)
    }

    /// The robot centre's distance from the trajectory being followed (world frame).
    pub(crate) fn off_plan(&self) -> Option<f32> {
        let path = self.tracker.path();
        if !matches!(self.mode, PlannerOutput::Trajectory(_)) || path.is_empty() {
            return None;
        }
        Some(crate::control::closest_on_path(path, self.here()).distance)
    }

    /// Returns the planner's detail of this answer (asked once: it copies the candidates).
    pub(crate) fn plan(
        &mut self,
        planner: &mut dyn Planner,
        obs: &Observation<'_>,
        cfg: &RunConfig,
    ) -> Result<Option<PlannerDetail>> {
        let t0 = Instant::now();
        self.mode = planner.plan(obs)?;
        self.plan_ms += t0.elapsed().as_secs_f64() * 1e3;
        let detail = planner.detail();
        self.plan_pose = self.pose;
        self.plan_t = self.t;
        self.previous_routed = self.routed;
        self.routed = match &self.mode {
            PlannerOutput::Trajectory(_) => Some(detail.as_ref().is_some_and(|d| d.routed)),
            _ => None,
        };
        self.calls += 1;
        if cfg.record_plans {
            self.plans.push(PlanRecord::new(
                self.t,
                self.pose,
                &self.mode,
                detail.clone(),
            ));
        }
        if let PlannerOutput::Trajectory(tr) = &self.mode {
            // The library's controller holds it in the odometry (here: world) frame.
            self.tracker.limits = cfg.robot.limits();
            self.tracker.tracker = cfg.tracker;
            self.tracker.set(Command::Follow(tr.clone()), self.pose);
        }
        Ok(detail)
    }

    /// One control step of the last answer (`PlannerOutput::Rotate` turns to `rotate_side`);
    /// moves the pose and the clock on and returns the step's outcome.
    pub(crate) fn step(
        &mut self,
        scene: &Scene,
        cfg: &RunConfig,
        rotate_side: f32,
    ) -> robot::StepOutcome {
        let spec = &cfg.robot;
        let (v, w) = match &self.mode {
            PlannerOutput::Trajectory(_) => self.tracker.step(self.pose),
            PlannerOutput::Rotate => (0.0, spec.w_max * rotate_side),
            PlannerOutput::Turn(side) => (0.0, spec.w_max * side.signum()),
            PlannerOutput::Stop => (0.0, 0.0),
            PlannerOutput::Reverse(speed) => (-speed.max(0.0), 0.0),
        };
        let (np, out) = robot::step(scene, spec, self.pose, v, w);
        self.pose = np;
        self.vel = [v, w];
        self.t += spec.dt;
        self.length += out.travelled;
        let p = self.here();
        self.robot_path.push(p);
        self.history.push((self.t, p));
        out
    }

    /// Stuck: less than `stuck_dist` from where the robot was `stuck_window` ago (after the
    /// initial grace).
    pub(crate) fn stuck(&self, cfg: &RunConfig) -> bool {
        let t = self.t;
        if t < cfg.stuck_window.max(cfg.stuck_grace) {
            return false;
        }
        let h = &self.history;
        let k = h.partition_point(|(ht, _)| *ht < t - cfg.stuck_window - 1e-4);
        let old = h[k.saturating_sub(1).min(h.len() - 1)].1;
        (self.here() - old).length() < cfg.stuck_dist
    }

    /// Mean planner wall time per call (ms).
    pub(crate) fn planner_ms(&self) -> f64 {
        if self.calls > 0 {
            self.plan_ms / self.calls as f64
        } else {
            0.0
        }
    }
}

/// Runs one episode.
pub fn run_episode(
    scene: &Scene,
    ep: &Episode,
    planner: &mut dyn Planner,
    renderer: &Renderer,
    cfg: &RunConfig,
) -> Result<EpisodeResult> {
    planner.reset();
    let spec = &cfg.robot;
    let privileged = Privileged {
        reference: ep.reference.clone(),
    };
    let mut d = Drive::new(ep.start.into());
    let mut in_contact = false;
    let mut contact_since_plan = false;
    let mut contact_normal: Option<Vec2> = None;
    let mut contacts = Vec::new();
    let mut fallbacks = 0u32;
    let mut route_plans = 0u32;
    let mut diversity = Diversity::default();
    let steps_max = (cfg.time_limit / spec.dt).ceil() as usize;
    let termination = loop {
        if (ep.goal - d.here()).length() < cfg.arrival {
            break Termination::Arrived;
        }
        if d.robot_path.len() > steps_max {
            break Termination::Timeout;
        }
        if d.plan_due(cfg) {
            let frame = d.observe(planner, renderer, scene, ep, cfg, false);
            let pose = d.pose;
            let obs = Observation {
                rgb: &frame.rgb,
                depth: &frame.depth,
                goal: pose.to_robot(ep.goal),
                velocity: d.vel,
                pose,
                collision: contact_since_plan,
                contact_direction: contact_normal
                    .filter(|_| contact_since_plan)
                    .map(|n| pose.to_robot(Vec2::new(pose.x, pose.y) - n)),
                time: d.t,
                privileged: &privileged,
            };
            let detail = d.plan(planner, &obs, cfg)?;
            if !matches!(d.mode, PlannerOutput::Trajectory(_)) {
                fallbacks += 1;
            }
            if let Some(det) = detail {
                diversity.add(&det);
                route_plans += det.routed as u32;
            }
            contact_since_plan = false;
            contact_normal = None;
        }
        let g = d.pose.to_robot(ep.goal);
        let t = d.t;
        let out = d.step(scene, cfg, g.y.atan2(g.x).signum());
        let p = d.here();
        if out.contact && !in_contact {
            contacts.push(Contact {
                at: p,
                speed: out.approach_speed,
                hard: out.approach_speed >= spec.hard_speed,
                time: t,
                mode: Some(d.drive_mode()),
                bearing_deg: out.contact_normal.map(|n| {
                    let to = d.pose.to_robot(p - n);
                    to.y.atan2(to.x).to_degrees()
                }),
                plan_clearance: d.plan_clearance(scene),
                off_plan: d.off_plan(),
                plan_age: Some(t - d.plan_t),
                routed: d.routed,
                previous_routed: d.previous_routed,
            });
        }
        contact_since_plan |= out.contact;
        if out.contact {
            contact_normal = out.contact_normal.or(contact_normal);
        }
        // Hysteresis: a contact lasts until the robot is 1 cm clear again, so sliding along a wall
        // is one contact, not one per step.
        in_contact = out.contact || (in_contact && scene.clearance(p) < spec.radius + 0.01);
        if d.stuck(cfg) {
            break Termination::Stuck;
        }
    };
    let final_distance = (ep.goal - d.here()).length();
    let success = final_distance < cfg.success;
    Ok(EpisodeResult {
        episode: ep.clone(),
        termination,
        success,
        final_distance,
        path_length: d.length,
        spl_straight: spl(success, ep.straight, d.length),
        spl_geodesic: spl(success, ep.geodesic, d.length),
        contacts,
        time: d.t,
        planner_calls: d.calls,
        planner_ms: d.planner_ms(),
        fallbacks,
        candidate_plans: diversity.plans,
        candidate_spread_sum: diversity.spread_sum,
        mixed_plans: diversity.mixed,
        picked_other_plans: diversity.picked_other,
        both_sides_plans: diversity.both_sides,
        route_plans,
        plans: d.plans,
        robot_path: d.robot_path,
    })
}

//! [`NavigatorConfig`]: the navigator's settings, their limits and their checks.

use crate::diffusion::ddpm::DdpmConfig;
use crate::error::{Error, Result};
use crate::geometry::GeometryConfig;

use super::recovery::RecoveryConfig;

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
    /// off, the paper's single-frame map; see [`super::memory`]). 20 = 10 s at the simulator's
    /// 2 Hz replanning; with the refinement and the critic's clearance it halves the closed
    /// loop's contacts (BENCHMARKS "Obstacle memory").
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
    /// The default is the simulated robot's radius: on with the obstacle memory (without it, it
    /// rejected too much of what the view had forgotten and cost SR).
    pub critic_clearance: f32,
    /// The critic scores candidates on the costmap `C = max(exp(−d/λ), ρ)` — A*'s cost, where
    /// leaving the camera's view costs — instead of the paper's `exp(−d/λ)` alone.
    pub critic_view_cost: bool,
    /// Clearance refinement of the candidates before the critic
    /// ([`crate::geometry::refine`]): samples closer than this (m) to an obstacle push their
    /// control points away. 0 = the paper's planner; the default 0.35 m is the robot's radius
    /// plus a 0.1 m margin.
    pub refine_clearance: f32,
    /// Rounds of the clearance refinement (0 = off).
    pub refine_iters: u32,
    /// Side-conditioned candidates: this many of the candidates are generated from the
    /// posterior's half left of the straight line robot → `g_t`, as many from its right half
    /// (each renormalised; [`super::sides`]), the rest from the whole posterior — so that a
    /// posterior with a way round either side of an obstacle yields candidates on both sides
    /// for the critic to choose from instead of one averaged curve. At most half the
    /// candidates go to each side (a larger value is that). 0 = the paper's sampler; the default
    /// 8 (of 16, none on the whole P) spread the candidates 5×, lifted SR on 120 val episodes
    /// from 77.5 to 84.2 % and cut contacts; on the standard suite SR is level (78.3 vs 80.8 %,
    /// inside the intervals) with fewer contacts (BENCHMARKS "Candidates on both sides").
    pub side_candidates: u32,
    /// Every plan carries its grids and candidates ([`super::PlanDetail`]); off, a plan is
    /// what a controller needs (and the GPU reads back only that and the occupancy).
    pub plan_detail: bool,
    /// A frame whose share of valid depth pixels (finite, ≥ the occupancy's `min_depth`) is
    /// below this is planned blind — every cell unknown — so its plan is a stop
    /// ([`super::Plan::fallback`] with `turn` 0, [`super::Plan::depth_valid_fraction`] says why). 0 = never.
    pub min_valid_depth: f32,
    /// What a frame without a trajectory asks for: back up after a contact ahead, else spin
    /// ([`super::Plan::recovery`]).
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
/// [`super::memory::MAX_OBSTACLE_POINTS`]).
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
        for (name, value, max) in [
            (
                "navigator.collision_frames",
                self.collision_frames,
                MAX_COLLISION_FRAMES,
            ),
            (
                "navigator.obstacle_frames",
                self.obstacle_frames,
                MAX_OBSTACLE_FRAMES,
            ),
            (
                "navigator.refine_iters",
                self.refine_iters,
                MAX_REFINE_ITERS,
            ),
        ] {
            if value > max {
                return Err(Error::config(
                    name,
                    format!("must be in 0..={max}, got {value}"),
                ));
            }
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
    /// The egress head's soft arg-max → ray ∩ ground → depth clamp ([`super::local_goal`]).
    #[default]
    Egress,
    /// Ablation: a patch sampled from the egress distribution (its centre pixel) instead of
    /// the soft arg-max (CPU backend).
    EgressSample,
    /// Ablation: the episode goal itself, clamped along its bearing into the window (CPU backend).
    EpisodeGoal,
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
            obstacle_frames: 20,
            goal_source: GoalSource::Egress,
            min_local_goal: 0.5,
            critic_clearance: 0.25,
            critic_view_cost: false,
            refine_clearance: 0.35,
            refine_iters: 8,
            side_candidates: 8,
            plan_detail: false,
            min_valid_depth: 0.05,
            recovery: RecoveryConfig::default(),
        }
    }
}

//! What the navigator takes beside the images and gives back: the odometry pose, a bumper's
//! contact report, the per-stage timings and the [`Plan`] (lean, with its [`PlanDetail`] on
//! request).

use glam::Vec2;

use super::Recovery;
use crate::error::{Error, Result};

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

/// One frame's plan, robot frame (x forward, y left, metres): what a controller needs. The
/// frame's grids and every candidate are in [`Plan::detail`] when the config asks for them
/// ([`NavigatorConfig::plan_detail`](super::NavigatorConfig::plan_detail)), so a fast loop does not
/// copy the ~52 KB it never reads (three 64×64 grids, 16 × 32 samples).
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Samples of the chosen trajectory: a candidate's, or with [`Recovery::Route`] the route
    /// search's (empty on any other fallback).
    pub trajectory: Vec<Vec2>,
    /// The chosen candidate's control points (empty on a fallback, a route included).
    pub control_points: Vec<Vec2>,
    /// Critic score per candidate (`+∞` = rejected): how many the critic kept.
    pub scores: Vec<f32>,
    /// Index of the chosen candidate.
    pub best: Option<usize>,
    /// The egress patch (row, col) in the encoder grid.
    pub egress_cell: (usize, usize),
    /// The local goal `g_t`.
    pub local_goal: Vec2,
    /// True when every candidate was rejected, or the depth was too sparse to plan on
    /// ([`NavigatorConfig::min_valid_depth`](super::NavigatorConfig::min_valid_depth)): do what
    /// `recovery` says.
    pub fallback: bool,
    /// With `fallback`: follow the route search's `trajectory` (when it is on and found a way),
    /// back up (the last contact lay ahead), spin (`turn`'s side) or stop (too little valid
    /// depth); [`Recovery::None`] otherwise.
    pub recovery: Recovery,
    /// Share of the frame's depth pixels that were valid (finite, ≥ the occupancy's
    /// `min_depth`). Below
    /// [`NavigatorConfig::min_valid_depth`](super::NavigatorConfig::min_valid_depth) the plan is a
    /// stop.
    pub depth_valid_fraction: f32,
    /// With a [`Recovery::Spin`]: the side to rotate in place to, +1 = left (counter-clockwise),
    /// −1 = right; else 0 (a back-up, a stop, a trajectory). The first spin
    /// frame picks the side with fewer occupied cells within
    /// 2 m (the goal's side on a tie), and later ones keep it until a candidate is accepted —
    /// turning towards the goal instead faces the same obstacle again (a deadlock where the goal
    /// lies straight behind a wall).
    pub turn: f32,
    /// Stage timings.
    pub timings: StageTimings,
    /// The frame's grids and candidates, with
    /// [`NavigatorConfig::plan_detail`](super::NavigatorConfig::plan_detail) (recording, replay,
    /// the panels and the benchmark ask for them); `None` otherwise.
    pub detail: Option<PlanDetail>,
}

/// What a [`Plan`] carries on request
/// ([`NavigatorConfig::plan_detail`](super::NavigatorConfig::plan_detail)): the frame's BEV grids
/// (the config's grid, row-major) and every candidate the critic scored.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlanDetail {
    /// All candidates' samples (`candidates × samples`), in [`Plan::scores`]' order.
    pub candidates: Vec<Vec<Vec2>>,
    /// The posterior P_K over the BEV grid.
    pub posterior: Vec<f32>,
    /// Occupancy states of this frame (after the collision and obstacle memories).
    pub occupancy: Vec<u32>,
    /// Costmap of this frame.
    pub cost: Vec<f32>,
}

impl Plan {
    /// The frame's grids and candidates, or the typed error that says how to ask for them.
    pub fn detail(&self) -> Result<&PlanDetail> {
        self.detail.as_ref().ok_or_else(|| {
            Error::config(
                "navigator.plan_detail",
                "this plan has no grids or candidates: build the navigator with \
                 NavigatorConfig::plan_detail = true",
            )
        })
    }
}

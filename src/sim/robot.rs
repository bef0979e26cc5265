//! The disk robot: unicycle motion with contact handling (the tracker is the library's
//! [`crate::control::PurePursuit`]).
//!
//! Motion is integrated in sub-steps of at most `max_substep` metres (a fraction of the radius),
//! and a sub-step whose end pose would overlap an obstacle is replaced by its slide along the
//! contact tangent, or by no translation at all — so the robot never tunnels, whatever the speed.

use glam::Vec2;
use serde::{Deserialize, Serialize};

use crate::control::Limits;
pub use crate::control::PurePursuit;
use crate::navigator::Pose2;
use crate::sim::scene::Scene;

/// Robot and control settings (the NavDP wheeled defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotSpec {
    /// Disk radius (m).
    pub radius: f32,
    /// Forward speed limit (m/s).
    pub v_max: f32,
    /// Reverse speed limit (m/s, ≥ 0; 0 = the robot cannot reverse). Only a recovery backs up.
    #[serde(default = "default_v_reverse")]
    pub v_reverse: f32,
    /// Turn-rate limit (rad/s).
    pub w_max: f32,
    /// Control step (s).
    pub dt: f32,
    /// Longest translation of one collision sub-step (m).
    pub max_substep: f32,
    /// Approach speed (m/s, along the contact normal) from which a contact counts as hard.
    pub hard_speed: f32,
}

impl Default for RobotSpec {
    fn default() -> Self {
        Self {
            radius: 0.25,
            v_max: 0.5,
            v_reverse: default_v_reverse(),
            w_max: 0.5,
            dt: 0.15,
            max_substep: 0.02,
            hard_speed: 0.2,
        }
    }
}

fn default_v_reverse() -> f32 {
    Limits::default().v_reverse
}

impl RobotSpec {
    /// Its speed limits, as the library's controller takes them.
    pub fn limits(&self) -> Limits {
        Limits {
            v_max: self.v_max,
            v_reverse: self.v_reverse,
            w_max: self.w_max,
        }
    }
}

/// What one control step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepOutcome {
    /// The robot touched an obstacle during the step.
    pub contact: bool,
    /// Largest approach speed along a contact normal (m/s).
    pub approach_speed: f32,
    /// Distance actually travelled (m).
    pub travelled: f32,
    /// Unit normal of the last contact (world frame, from the obstacle towards the robot).
    pub contact_normal: Option<Vec2>,
}

/// Applies command `(v, ω)` for one control step from `pose`; returns the new pose and what
/// happened. Commands are clamped to the limits.
pub fn step(scene: &Scene, spec: &RobotSpec, pose: Pose2, v: f32, w: f32) -> (Pose2, StepOutcome) {
    let (v, w) = spec.limits().clamp(v, w);
    let dist = v * spec.dt;
    let n = ((dist / spec.max_substep).ceil() as usize).max(1);
    let (h, dyaw) = (spec.dt / n as f32, w * spec.dt / n as f32);
    let mut p = pose;
    let mut out = StepOutcome::default();
    for _ in 0..n {
        // Midpoint heading for the translation of this sub-step.
        let yaw_mid = p.yaw + 0.5 * dyaw;
        let delta = Vec2::new(yaw_mid.cos(), yaw_mid.sin()) * (v * h);
        let here = Vec2::new(p.x, p.y);
        let target = here + delta;
        let moved = if scene.clearance(target) >= spec.radius {
            target
        } else {
            out.contact = true;
            let (_, i) = scene.nearest(target).expect("a contact needs an obstacle");
            let nrm = scene.obstacles[i].normal(target);
            out.contact_normal = Some(nrm);
            let into = -delta.dot(nrm) / h;
            out.approach_speed = out.approach_speed.max(into);
            // Slide: drop the component into the obstacle.
            let slide = delta - nrm * delta.dot(nrm).min(0.0);
            let cand = here + slide;
            if slide.length() > 1e-6 && scene.clearance(cand) >= spec.radius {
                cand
            } else {
                here
            }
        };
        out.travelled += (moved - here).length();
        p = Pose2 {
            x: moved.x,
            y: moved.y,
            yaw: crate::sim::render::wrap(p.yaw + dyaw),
        };
    }
    // A robot already in contact (touching, not moving in) still counts as in contact.
    if !out.contact && v != 0.0 {
        let ahead = Vec2::new(p.x, p.y) + Vec2::new(p.yaw.cos(), p.yaw.sin()) * (0.01 * v.signum());
        if scene.clearance(ahead) < spec.radius {
            out.contact = true;
            if let Some((_, i)) = scene.nearest(ahead) {
                out.contact_normal = Some(scene.obstacles[i].normal(ahead));
            }
        }
    }
    (p, out)
}

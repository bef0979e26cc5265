//! The disk robot: unicycle motion with contact handling, and a pure-pursuit trajectory tracker.
//!
//! Motion is integrated in sub-steps of at most `max_substep` metres (a fraction of the radius),
//! and a sub-step whose end pose would overlap an obstacle is replaced by its slide along the
//! contact tangent, or by no translation at all — so the robot never tunnels, whatever the speed.

use glam::Vec2;
use serde::{Deserialize, Serialize};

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
    0.2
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
    let v = if v.is_finite() {
        v.clamp(-spec.v_reverse.max(0.0), spec.v_max)
    } else {
        0.0
    };
    let w = if w.is_finite() {
        w.clamp(-spec.w_max, spec.w_max)
    } else {
        0.0
    };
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

/// Pure-pursuit tracking of a world-frame polyline.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PurePursuit {
    /// Look-ahead distance (m).
    pub lookahead: f32,
    /// Heading error (rad) above which the robot turns in place.
    pub turn_in_place: f32,
    /// Deceleration gain near the path's end (v ≤ gain · remaining distance).
    pub stop_gain: f32,
}

impl Default for PurePursuit {
    fn default() -> Self {
        Self {
            lookahead: 0.6,
            turn_in_place: 0.9,
            stop_gain: 0.8,
        }
    }
}

impl PurePursuit {
    /// Command `(v, ω)` that tracks `path` (world frame, from near the robot onwards).
    pub fn command(&self, spec: &RobotSpec, pose: Pose2, path: &[Vec2]) -> (f32, f32) {
        if path.is_empty() {
            return (0.0, 0.0);
        }
        let here = Vec2::new(pose.x, pose.y);
        // Closest point on the polyline, then walk `lookahead` along it.
        let (mut seg, mut best_d, mut best_s) = (0usize, f32::INFINITY, 0.0f32);
        for k in 0..path.len().saturating_sub(1) {
            let (a, b) = (path[k], path[k + 1]);
            let ab = b - a;
            let s = ((here - a).dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
            let d = (a + ab * s - here).length();
            if d < best_d {
                (seg, best_d, best_s) = (k, d, s);
            }
        }
        let mut remaining = 0.0;
        let target = if path.len() == 1 {
            path[0]
        } else {
            let mut left = self.lookahead;
            let mut p = path[seg] + (path[seg + 1] - path[seg]) * best_s;
            let mut k = seg;
            let mut tgt = *path.last().unwrap();
            loop {
                let next = path[k + 1];
                let l = (next - p).length();
                if l >= left {
                    tgt = p + (next - p) * (left / l.max(1e-9));
                    break;
                }
                left -= l;
                p = next;
                k += 1;
                if k + 1 >= path.len() {
                    break;
                }
            }
            // Remaining path length from the closest point.
            let mut q = path[seg] + (path[seg + 1] - path[seg]) * best_s;
            for &n in &path[seg + 1..] {
                remaining += (n - q).length();
                q = n;
            }
            tgt
        };
        if path.len() == 1 {
            remaining = (target - here).length();
        }
        let local = pose.to_robot(target);
        let dist = local.length();
        if dist < 1e-3 {
            return (0.0, 0.0);
        }
        let alpha = local.y.atan2(local.x);
        if alpha.abs() > self.turn_in_place {
            return (0.0, spec.w_max * alpha.signum());
        }
        let kappa = 2.0 * alpha.sin() / dist;
        let mut v = spec.v_max * (1.0 - 0.5 * alpha.abs() / self.turn_in_place);
        v = v.min(self.stop_gain * remaining);
        let mut w = v * kappa;
        if w.abs() > spec.w_max {
            w = spec.w_max * w.signum();
            v = (w / kappa).abs().min(v);
        }
        (v, w)
    }
}
